"""A rig's LiDARs, ray cast (hum3dil_tf.rigs.RigLidar: beams, azimuth steps, range and
azimuth window; the Waymo rig's TOP laser has 64 real beam inclinations, 2,650 azimuth steps a
revolution and 75 m, its four short-range lasers 200 beams spread evenly between the rig's
inclination limits, 600 steps, 20 m, and the half-space in front of each: the car hides the
rest). Like the WOD converter, a person's points are those of every LiDAR in the enlarged box.

`scan` casts only the beams and columns that can see the enlarged 3D box; `sweep` casts a
whole sweep of one LiDAR (a whole frame's points). Returns get Gaussian range noise and drop
out at random (each LiDAR's range_noise_m and dropout), more often at grazing incidence and on
dark surfaces (the first colour of a solid's material stands for its reflectance); returns
nearer than min_range_m or beyond max_range_m are lost. `scan` draws the randomness of every
beam and column of a sweep from a seed of its own, so two boxes of one scene (say the exact and
the annotated box) get their points from the same sweep. A sweep is treated as instantaneous at
the frame time, so points are in the frame's rig (vehicle) frame.
"""

import numpy as np

from hum3dil_tf import geometry_np
from hum3dil_tf.data.synthetic import raycast


def _wrap(angle):
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _laser_rays(laser, box_3d, margin_m):
    """The rays of one RigLidar that can meet the enlarged box: unit directions [b, c, 3]
    (rig frame), and the indices of their beams [b] (in beam_inclinations_rad) and columns
    [c] (in _column_azimuths); or None."""
    steps, max_range_m = laser.azimuth_steps, laser.max_range_m
    rotation, origin = laser.extrinsic[:3, :3], laser.extrinsic[:3, 3]
    corners = (geometry_np.box_corners(box_3d, margin_m) - origin) @ rotation
    centre = (np.asarray(box_3d[:3]) - origin) @ rotation
    if np.hypot(*centre[:2]) > max_range_m + np.linalg.norm(box_3d[3:5]):
        return None
    centre_azimuth = np.arctan2(centre[1], centre[0])
    azimuth = _wrap(np.arctan2(corners[:, 1], corners[:, 0]) - centre_azimuth)
    elevation = np.arctan2(corners[:, 2], np.hypot(corners[:, 0], corners[:, 1]))
    step = 2 * np.pi / steps
    column_azimuth = _column_azimuths(steps)
    relative = _wrap(column_azimuth - centre_azimuth)
    seen = ((relative >= azimuth.min() - step) & (relative <= azimuth.max() + step)
            & (np.abs(column_azimuth) <= laser.azimuth_half_window_rad))
    columns = np.flatnonzero(seen)
    inclinations = laser.beam_inclinations_rad
    beams = np.flatnonzero((inclinations >= elevation.min() - 0.005)
                           & (inclinations <= elevation.max() + 0.005))
    if not len(columns) or not len(beams):
        return None
    return _directions(laser, inclinations[beams], column_azimuth[columns]), beams, columns


def _column_azimuths(steps):
    """[steps] azimuths (rad, laser frame) of a revolution's columns, WOD range image order:
    column 0 looks backwards (azimuth pi), azimuth decreasing."""
    return np.pi - (np.arange(steps) + 0.5) * (2 * np.pi / steps)


def _directions(laser, beams, columns):
    """Unit directions [beams, columns, 3] (rig frame) of a RigLidar at inclinations beams [b]
    and azimuths columns [c] (rad, LiDAR frame)."""
    el, az = np.meshgrid(beams, columns, indexing="ij")
    directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
    return directions @ laser.extrinsic[:3, :3].T


def _draws(rng, shape):
    """Per ray of a grid of shape: a uniform draw in [0, 1) (dropout) and a standard normal
    one (range noise), each of shape."""
    return rng.random(shape), rng.standard_normal(shape)


def _returns(solids, laser, unit, distance, index, draws):
    """The returns of rays of a RigLidar along unit [n, 3] (rig frame) that hit solids index
    [n] at distance [n] (m): points [m, 3] (rig frame, m) and intensity [m] (the hit's
    reflectance x cos incidence, 0..1), with the LiDAR's range limits, range noise and random
    dropout from the rays' draws (uniform [n], standard normal [n])."""
    origin, range_noise_m, dropout = laser.extrinsic[:3, 3], laser.range_noise_m, laser.dropout
    reflectance = np.array([solid.material.colours[0].mean() for solid in solids])
    hit = distance <= laser.max_range_m
    if laser.min_range_m > 0:
        hit &= distance >= laser.min_range_m
    t, k, unit = distance[hit], index[hit], unit[hit]
    surface = origin + t[:, None] * unit
    cos_incidence = np.abs(np.einsum("ij,ij->i", raycast.hit_normals(solids, k, surface), unit))
    drop = dropout + 0.15 * (1 - cos_incidence) ** 2 + 0.15 * (1 - reflectance[k]) ** 2
    uniform, normal = (d[hit] for d in draws)
    keep = uniform >= drop
    noisy = t + range_noise_m * normal
    return (origin + noisy[:, None] * unit)[keep], (reflectance[k] * cos_incidence)[keep]


def scan(solids, lasers, box_3d, sweep_seed, margin_m):
    """LiDAR points [n, 3] (rig frame, m) of every LiDAR inside box_3d [7] grown by margin_m.
    solids: everything the LiDARs can hit; lasers: the rig's RigLidars, in the rig's order
    (the k-th draws from seed [*sweep_seed, k]). sweep_seed (a sequence of ints) seeds the
    draws of the whole sweep, whatever the box. All LiDARs' rays are cast together, in 4 x 8
    tiles."""
    origins, directions, ranges, draws = [], [], [], []
    for number, laser in enumerate(lasers):
        cast = _laser_rays(laser, box_3d, margin_m)
        if cast is None:
            continue
        rays, beams, columns = cast
        sweep_shape = (len(laser.beam_inclinations_rad), laser.azimuth_steps)
        draws.append([d[np.ix_(beams, columns)].reshape(-1) for d in _draws(
            np.random.default_rng([*sweep_seed, number]), sweep_shape)])
        tiles = raycast.to_tiles(rays, 4, 8)
        origins.append(np.broadcast_to(laser.extrinsic[:3, 3], tiles.shape))
        directions.append(tiles)
        ranges.append((rays.shape[:2], laser))
    if not directions:
        return np.zeros((0, 3))
    distance, index = raycast.first_hit(solids, np.concatenate(origins), np.concatenate(directions))
    points, start = [], 0
    for d, ((rows, cols), laser), ray_draws in zip(directions, ranges, draws):
        end = start + len(d)
        grid = (rows, cols, 4, 8)
        t = raycast.from_tiles(distance[start:end], *grid).reshape(-1)
        k = raycast.from_tiles(index[start:end], *grid).reshape(-1)
        unit = raycast.from_tiles(d, *grid).reshape(-1, 3)
        start = end
        points.append(_returns(solids, laser, unit, t, k, ray_draws)[0])
    points = np.concatenate(points)
    return points[geometry_np.inside_box(points, box_3d, margin_m)]


def sweep(solids, laser, rng):
    """A whole sweep of a RigLidar over its azimuth window, with scan's noise and dropout:
    points [n, 3] (rig frame, m) and intensity [n] (0..1)."""
    azimuths = _column_azimuths(laser.azimuth_steps)
    rays = _directions(laser, laser.beam_inclinations_rad,
                       azimuths[np.abs(azimuths) <= laser.azimuth_half_window_rad])
    tiles = raycast.to_tiles(rays, 4, 8)
    origins = np.broadcast_to(laser.extrinsic[:3, 3], tiles.shape)
    distance, index = raycast.first_hit(solids, origins, tiles)
    grid = (*rays.shape[:2], 4, 8)
    return _returns(solids, laser, raycast.from_tiles(tiles, *grid).reshape(-1, 3),
                    raycast.from_tiles(distance, *grid).reshape(-1),
                    raycast.from_tiles(index, *grid).reshape(-1),
                    [d.reshape(-1) for d in _draws(rng, rays.shape[:2])])
