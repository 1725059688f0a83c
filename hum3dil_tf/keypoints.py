"""The 14 WOD human keypoints as data: order, names, type ids, pairs, skeleton, OKS scales.

Laser order (3D) is WOD's canonical order. Camera order (2D) is the same except that index 13
is the forehead instead of the head center. Left/right are the person's own.
"""

NUM_JOINTS = 14

LASER_NAMES = (
    "nose", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee",
    "right_knee", "left_ankle", "right_ankle", "head_center",
)
CAMERA_NAMES = LASER_NAMES[:13] + ("forehead",)

# WOD KeypointType ids, by name.
WOD_TYPE_IDS = {
    "nose": 1, "left_shoulder": 5, "left_elbow": 6, "left_wrist": 7, "left_hip": 8,
    "left_knee": 9, "left_ankle": 10, "right_shoulder": 13, "right_elbow": 14,
    "right_wrist": 15, "right_hip": 16, "right_knee": 17, "right_ankle": 18,
    "forehead": 19, "head_center": 20,
}
LASER_TYPE_IDS = tuple(WOD_TYPE_IDS[n] for n in LASER_NAMES)
CAMERA_TYPE_IDS = tuple(WOD_TYPE_IDS[n] for n in CAMERA_NAMES)

# Index of each joint's mirror image (left <-> right); the same for both orders.
FLIP_INDEX = (0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 13)

# Joints shared by both orders: L2D compares these (index 13 differs: head center vs forehead).
SHARED_2D_3D = tuple(range(13))

# Skeleton edges (laser order) for drawing.
SKELETON_EDGES = (
    (13, 0), (1, 2), (1, 3), (3, 5), (2, 4), (4, 6), (1, 7), (2, 8), (7, 8),
    (7, 9), (9, 11), (8, 10), (10, 12), (0, 1), (0, 2),
)

# Visibility codes.
NOT_LABELLED, OCCLUDED, VISIBLE = 0, 1, 2

# WOD per-type OKS scales, by name (keypoint_metrics in Waymo's repository).
OKS_SCALES = {
    "nose": 0.052, "left_shoulder": 0.158, "right_shoulder": 0.158, "left_elbow": 0.144,
    "right_elbow": 0.144, "left_wrist": 0.124, "right_wrist": 0.124, "left_hip": 0.214,
    "right_hip": 0.214, "left_knee": 0.174, "right_knee": 0.174, "left_ankle": 0.178,
    "right_ankle": 0.178, "forehead": 0.158, "head_center": 0.158,
}
LASER_OKS_SCALES = tuple(OKS_SCALES[n] for n in LASER_NAMES)
CAMERA_OKS_SCALES = tuple(OKS_SCALES[n] for n in CAMERA_NAMES)
