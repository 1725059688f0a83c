"""One's own frames (camera + LiDAR + 3D boxes, with COCO 2D keypoint labels) -> a dataset of
the example schema: `python -m hum3dil_tf.data.own --frames DIR --out DATA`.

coco: COCO's 17 keypoints against the project's 14 and the keypoints_2d.json file (NumPy
only); folder: one frame folder read with its labels; convert: the dataset. Importing this
package imports no TensorFlow (the CLI starts quiet).
"""

from hum3dil_tf.data.own.coco import (FORMS, camera_keypoints_from_coco,  # noqa: F401
                                      coco_keypoints_from_camera, read_keypoints_2d,
                                      write_keypoints_2d)
