"""Rigs: the cameras and LiDARs of a vehicle or robot, from a rig file (rig_file has the
format) or shipped with the package (SHIPPED_RIGS: waymo, kitti, nuscenes; each a file a user
can copy from hum3dil_tf/rigs/)."""

from hum3dil_tf.rigs.rig_file import (SHIPPED_RIGS, Rig, RigCamera, RigFileError, RigLidar,
                                      read_rig, rig_from_dict)

__all__ = ["SHIPPED_RIGS", "Rig", "RigCamera", "RigFileError", "RigLidar", "read_rig",
           "rig_from_dict"]
