"""The subset of Waymo's v1 `Frame` proto (proto2, package waymo.open_dataset) that the
converter reads, built as descriptors in code (no protoc or grpcio-tools build step).

Field numbers are Waymo's (dataset.proto, label.proto, protos/keypoint.proto, vector.proto);
fields the converter does not read are left out and kept as unknown fields when parsing.
Enums are declared as int32: the wire format is the same varint, and unknown enum values
stay readable. Repeated numbers parse whether they were written packed or not (protobuf
accepts both); `MatrixFloat.data` is declared packed as in Waymo's file, so records written
with these classes lay it out as the released ones do.
"""

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

PACKAGE = "waymo.open_dataset"

# message -> [(field, number, type, repeated)]; a type that is not a scalar is a message name.
_MESSAGES = {
    "MatrixShape": [("dims", 1, "int32", True)],
    "MatrixFloat": [("data", 1, "float", True), ("shape", 2, "MatrixShape", False)],
    "Transform": [("transform", 1, "double", True)],
    "Velocity": [
        ("v_x", 1, "float", False), ("v_y", 2, "float", False), ("v_z", 3, "float", False),
        ("w_x", 4, "double", False), ("w_y", 5, "double", False), ("w_z", 6, "double", False),
    ],
    "CameraCalibration": [
        ("name", 1, "int32", False), ("intrinsic", 2, "double", True),
        ("extrinsic", 3, "Transform", False), ("width", 4, "int32", False),
        ("height", 5, "int32", False), ("rolling_shutter_direction", 6, "int32", False),
    ],
    "LaserCalibration": [
        ("name", 1, "int32", False), ("beam_inclinations", 2, "double", True),
        ("beam_inclination_min", 3, "double", False),
        ("beam_inclination_max", 4, "double", False), ("extrinsic", 5, "Transform", False),
    ],
    "Context": [
        ("name", 1, "string", False), ("camera_calibrations", 2, "CameraCalibration", True),
        ("laser_calibrations", 3, "LaserCalibration", True),
    ],
    "RangeImage": [
        ("range_image_compressed", 2, "bytes", False),
        ("range_image_pose_compressed", 4, "bytes", False),
    ],
    "CameraImage": [
        ("name", 1, "int32", False), ("image", 2, "bytes", False),
        ("pose", 3, "Transform", False), ("velocity", 4, "Velocity", False),
        ("pose_timestamp", 5, "double", False), ("shutter", 6, "double", False),
        ("camera_trigger_time", 7, "double", False),
        ("camera_readout_done_time", 8, "double", False),
    ],
    "Laser": [
        ("name", 1, "int32", False), ("ri_return1", 2, "RangeImage", False),
        ("ri_return2", 3, "RangeImage", False),
    ],
    "Vector2d": [("x", 1, "double", False), ("y", 2, "double", False)],
    "Vector3d": [("x", 1, "double", False), ("y", 2, "double", False), ("z", 3, "double", False)],
    "KeypointVisibility": [("is_occluded", 1, "bool", False)],
    "Keypoint2d": [
        ("location_px", 1, "Vector2d", False), ("visibility", 2, "KeypointVisibility", False),
    ],
    "Keypoint3d": [
        ("location_m", 1, "Vector3d", False), ("visibility", 2, "KeypointVisibility", False),
    ],
    "CameraKeypoint": [
        ("type", 1, "int32", False), ("keypoint_2d", 2, "Keypoint2d", False),
        ("keypoint_3d", 3, "Keypoint3d", False),
    ],
    "CameraKeypoints": [("keypoint", 1, "CameraKeypoint", True)],
    "LaserKeypoint": [("type", 1, "int32", False), ("keypoint_3d", 2, "Keypoint3d", False)],
    "LaserKeypoints": [("keypoint", 1, "LaserKeypoint", True)],
    # Label.Box: width is field 4 and length field 5 (length is the box's x extent).
    "Box": [
        ("center_x", 1, "double", False), ("center_y", 2, "double", False),
        ("center_z", 3, "double", False), ("width", 4, "double", False),
        ("length", 5, "double", False), ("height", 6, "double", False),
        ("heading", 7, "double", False),
    ],
    "Association": [("laser_object_id", 1, "string", False)],
    "Label": [
        ("box", 1, "Box", False), ("type", 3, "int32", False), ("id", 4, "string", False),
        ("laser_keypoints", 8, "LaserKeypoints", False),
        ("camera_keypoints", 9, "CameraKeypoints", False),
        ("association", 10, "Association", False),
    ],
    "CameraLabels": [("name", 1, "int32", False), ("labels", 2, "Label", True)],
    "Frame": [
        ("context", 1, "Context", False), ("timestamp_micros", 2, "int64", False),
        ("pose", 3, "Transform", False), ("images", 4, "CameraImage", True),
        ("lasers", 5, "Laser", True), ("laser_labels", 6, "Label", True),
        ("camera_labels", 8, "CameraLabels", True),
    ],
}

_PACKED = {("MatrixFloat", "data")}

_FieldProto = descriptor_pb2.FieldDescriptorProto
_SCALARS = {
    "double": _FieldProto.TYPE_DOUBLE, "float": _FieldProto.TYPE_FLOAT,
    "int32": _FieldProto.TYPE_INT32, "int64": _FieldProto.TYPE_INT64,
    "bool": _FieldProto.TYPE_BOOL, "string": _FieldProto.TYPE_STRING,
    "bytes": _FieldProto.TYPE_BYTES,
}


def _file_proto():
    file_proto = descriptor_pb2.FileDescriptorProto(
        name="hum3dil_wod_subset.proto", package=PACKAGE, syntax="proto2")
    for message_name, fields in _MESSAGES.items():
        message = file_proto.message_type.add(name=message_name)
        for name, number, kind, repeated in fields:
            field = message.field.add(name=name, number=number)
            field.label = _FieldProto.LABEL_REPEATED if repeated else _FieldProto.LABEL_OPTIONAL
            if kind in _SCALARS:
                field.type = _SCALARS[kind]
            else:
                field.type = _FieldProto.TYPE_MESSAGE
                field.type_name = f".{PACKAGE}.{kind}"
            if (message_name, name) in _PACKED:
                field.options.packed = True
    return file_proto


def _message_classes():
    pool = descriptor_pool.DescriptorPool()
    file_proto = _file_proto()
    pool.Add(file_proto)
    classes = message_factory.GetMessageClassesForFiles([file_proto.name], pool)
    return {name.rsplit(".", 1)[-1]: cls for name, cls in classes.items()}


_CLASSES = _message_classes()
Frame = _CLASSES["Frame"]
MatrixFloat = _CLASSES["MatrixFloat"]
Label = _CLASSES["Label"]
Transform = _CLASSES["Transform"]
