"""Box-frame and rigid-transform maths in NumPy, for data writers and tools
(hum3dil_tf.geometry is the TF twin of the box frame).

Box frame: origin at the 3D box centre, rotated by -heading, so x is the box's forward.
Boxes are [center_x, center_y, center_z, length, width, height, heading] in the vehicle frame
(m, rad).
"""

import numpy as np


def rotation_z(heading):
    """[3, 3] rotation about z by heading (rad): box -> vehicle."""
    c, s = np.cos(heading), np.sin(heading)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rigid_inverse(transform):
    """The inverse [4, 4] of a rigid transform [4, 4] (rotation and translation)."""
    inverse = np.eye(4)
    inverse[:3, :3] = transform[:3, :3].T
    inverse[:3, 3] = -transform[:3, :3].T @ transform[:3, 3]
    return inverse


def transformed(points, transform):
    """Points [n, 3] moved by a transform [4, 4] (its rotation, then its translation)."""
    return points @ transform[:3, :3].T + transform[:3, 3]


def vehicle_to_box(points, box_3d):
    """Points [n, 3] in the vehicle frame -> the box frame of box_3d [7]."""
    box_3d = np.asarray(box_3d)
    # p_box = R^T (p - c); with row vectors that is (p - c) @ R.
    return (points - box_3d[:3]) @ rotation_z(box_3d[6])


def box_to_vehicle(points, box_3d):
    """Points [n, 3] in the box frame of box_3d [7] -> the vehicle frame."""
    box_3d = np.asarray(box_3d)
    return points @ rotation_z(box_3d[6]).T + box_3d[:3]


def inside_box(points, box_3d, margin_m=0.0):
    """Boolean [n]: points [n, 3] (vehicle frame) inside box_3d [7] grown by margin_m on every
    side."""
    box_3d = np.asarray(box_3d)
    local = np.abs(vehicle_to_box(points, box_3d))
    return np.all(local <= box_3d[3:6] / 2 + margin_m, axis=-1)


def box_corners(box_3d, margin_m=0.0):
    """[8, 3] corners (vehicle frame) of box_3d [7] grown by margin_m on every side."""
    box_3d = np.asarray(box_3d)
    half = box_3d[3:6] / 2 + margin_m
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return box_to_vehicle(signs * half, box_3d)
