"""Box-frame transforms in TensorFlow (differentiable, batched).

Box frame: origin at the 3D box centre, rotated by -heading, so x is the box's forward.
Boxes are [center_x, center_y, center_z, length, width, height, heading] in the vehicle frame.
"""

import tensorflow as tf


def _rotation_z(heading):
    """[..., 3, 3] rotation about z by `heading` (rad)."""
    c, s = tf.cos(heading), tf.sin(heading)
    zero, one = tf.zeros_like(heading), tf.ones_like(heading)
    rows = [tf.stack([c, -s, zero], -1), tf.stack([s, c, zero], -1),
            tf.stack([zero, zero, one], -1)]
    return tf.stack(rows, -2)


def vehicle_to_box(points_vehicle, box_3d):
    """Points [..., N, 3] in the vehicle frame -> the box frame of box_3d [..., 7]."""
    box_3d = tf.convert_to_tensor(box_3d, points_vehicle.dtype)
    rotation = _rotation_z(box_3d[..., 6])  # box -> vehicle
    centred = points_vehicle - box_3d[..., None, :3]
    # p_box = R^T (p - c); with row vectors that is (p - c) @ R.
    return tf.linalg.matmul(centred, rotation)


def box_to_vehicle(points_box, box_3d):
    """Points [..., N, 3] in the box frame of box_3d [..., 7] -> the vehicle frame."""
    box_3d = tf.convert_to_tensor(box_3d, points_box.dtype)
    rotation = _rotation_z(box_3d[..., 6])
    return tf.linalg.matmul(points_box, rotation, transpose_b=True) + box_3d[..., None, :3]
