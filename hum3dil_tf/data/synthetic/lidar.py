"""The rig's TOP LiDAR, ray cast: 64 real beam inclinations, 2,650 azimuth steps a revolution.

Only the beams and columns that can see the pedestrian's enlarged 3D box are cast. Returns get
Gaussian range noise and drop out at random, more often at grazing incidence; the points kept
are those inside the enlarged box, as WOD crops keep them. The sweep is treated as
instantaneous at the frame time, so points are in the frame's vehicle frame.
"""

import numpy as np

from hum3dil_tf.data.synthetic import raycast

AZIMUTH_STEPS = 2650


def box_frame(points, box_3d):
    """Points [n, 3] (vehicle frame) -> the frame of box_3d [7] (centre, rotated by -heading)."""
    c, s = np.cos(box_3d[6]), np.sin(box_3d[6])
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return (points - box_3d[:3]) @ rotation


def inside_box(points, box_3d, margin_m=0.0):
    """Boolean [n]: points [n, 3] inside box_3d [7] grown by margin_m on every side."""
    local = np.abs(box_frame(points, box_3d))
    return np.all(local <= np.asarray(box_3d[3:6]) / 2 + margin_m, axis=-1)


def box_corners(box_3d, margin_m=0.0):
    """[8, 3] corners of box_3d grown by margin_m (vehicle frame)."""
    half = np.asarray(box_3d[3:6]) / 2 + margin_m
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    c, s = np.cos(box_3d[6]), np.sin(box_3d[6])
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return (signs * half) @ rotation.T + box_3d[:3]


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


def scan(solids, laser, box_3d, rng, margin_m, range_noise_m=0.02, dropout=0.05):
    """LiDAR points [n, 3] (vehicle frame, m) inside box_3d [7] grown by margin_m.

    solids: everything the laser can hit; laser: the rig's TOP laser dict (beam_inclinations
    [64] rad, extrinsic [4, 4] laser -> vehicle).
    """
    rotation, origin = laser["extrinsic"][:3, :3], laser["extrinsic"][:3, 3]
    corners = (box_corners(box_3d, margin_m) - origin) @ rotation
    centre_azimuth = np.arctan2(*((np.asarray(box_3d[:3]) - origin) @ rotation)[1::-1])
    azimuth = _wrap(np.arctan2(corners[:, 1], corners[:, 0]) - centre_azimuth)
    elevation = np.arctan2(corners[:, 2], np.hypot(corners[:, 0], corners[:, 1]))
    step = 2 * np.pi / AZIMUTH_STEPS
    # WOD range image columns: column 0 looks backwards (azimuth pi), azimuth decreasing.
    column_azimuth = np.pi - (np.arange(AZIMUTH_STEPS) + 0.5) * step
    relative = _wrap(column_azimuth - centre_azimuth)
    columns = column_azimuth[(relative >= azimuth.min() - step) & (relative <= azimuth.max() + step)]
    inclinations = np.asarray(laser["beam_inclinations"])
    beams = inclinations[(inclinations >= elevation.min() - 0.005)
                         & (inclinations <= elevation.max() + 0.005)]
    if not len(columns) or not len(beams):
        return np.zeros((0, 3))
    el, az = np.meshgrid(beams, columns, indexing="ij")
    directions_laser = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
    directions = directions_laser @ rotation.T
    tiles = raycast.to_tiles(directions, 4, 8)
    distance, index = raycast.first_hit(solids, np.broadcast_to(origin, tiles.shape), tiles)
    shape = (len(beams), len(columns), 4, 8)
    distance = raycast.from_tiles(distance, *shape).reshape(-1)
    index = raycast.from_tiles(index, *shape).reshape(-1)
    directions = directions.reshape(-1, 3)
    hit = np.isfinite(distance)
    distance, index, directions = distance[hit], index[hit], directions[hit]
    points = origin + distance[:, None] * directions
    cos_incidence = np.abs(np.einsum("ij,ij->i", raycast.hit_normals(solids, index, points),
                                     directions))
    keep = rng.random(len(points)) >= dropout + 0.3 * (1 - cos_incidence) ** 2
    noisy = distance + rng.normal(0, range_noise_m, len(distance))
    points = (origin + noisy[:, None] * directions)[keep]
    return points[inside_box(points, box_3d, margin_m)]
