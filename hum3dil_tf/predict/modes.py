"""The three things `python predict.py` does, each writing into an output folder:

* own_frame: one frame of one's own rig, from its files (image, points, calibration, boxes):
  OUT/predictions.json, OUT/overlay.png (every skeleton on the image) and OUT/box-<id>.png
  (each box's points and skeleton in 3D, in the box's frame);
* dataset: the first n examples of a dataset split: OUT/predictions.json and OUT/gallery.png
  (predictions beside the labels);
* demo: a generated frame written as own-frame files in OUT/frame/, then own_frame on them,
  its labels drawn beside the predictions.
"""

import json
import os
import re

import numpy as np
from PIL import Image, UnidentifiedImageError

from hum3dil_tf import camera, geometry_np, keypoints, metrics, plots
from hum3dil_tf.data import schema
from hum3dil_tf.frames import FrameInputError
from hum3dil_tf.frames.boxes import box_to_vehicle_array, points_in_box, read_boxes
from hum3dil_tf.frames.calibration import project_opencv, read_calibration
from hum3dil_tf.frames.points import read_points
from hum3dil_tf.json_file import write_json
from hum3dil_tf.predict import frame_rows
from hum3dil_tf.serve.rows import inputs_from_example, read_examples

IMAGE_FORMATS = (".png", ".jpg", ".jpeg")


def read_image(path):
    """The RGB image of a PNG or JPEG file: uint8 [H, W, 3]; FrameInputError naming it."""
    if not os.path.isfile(path):
        raise FrameInputError(f"{path}: no such image file")
    if os.path.splitext(path)[1].lower() not in IMAGE_FORMATS:
        raise FrameInputError(f"{path}: expected a PNG or JPEG image ({', '.join(IMAGE_FORMATS)})")
    try:
        with Image.open(path) as image:
            return np.asarray(image.convert("RGB"))
    except (UnidentifiedImageError, OSError) as error:
        raise FrameInputError(f"{path}: cannot read it as an image ({error})") from error


def _file_name(box_id):
    return "box-" + re.sub(r"[^A-Za-z0-9_.-]", "_", box_id) + ".png"


def own_frame(predictor, image_path, points_path, calibration_path, boxes_path, out_dir,
              labels=None):
    """Predicts every box of one frame from its files and writes OUT (module docstring).

    labels: optional {box id: keypoints_3d [14, 3] in the points' frame}, drawn beside the
    predictions. Returns the BoxPrediction list. Raises FrameInputError (one line naming the
    file and field) for a file that cannot be used; a box that cannot be predicted is reported
    in predictions.json (`skipped`) and the others are still predicted.
    """
    calibration = read_calibration(calibration_path)
    image = read_image(image_path)
    points = read_points(points_path)
    boxes = read_boxes(boxes_path)
    predictions = predictor.predict_frame(image, points, calibration, boxes)
    os.makedirs(out_dir, exist_ok=True)
    write_json(os.path.join(out_dir, "predictions.json"), {
        "model": predictor.model_path, "image": image_path, "points": points_path,
        "calibration": calibration_path, "boxes": boxes_path,
        "frames": "keypoints_3d in the points' frame (m); keypoints_2d in image px, OpenCV's "
                  "projection of keypoints_3d with the calibration",
        "predictions": [p.as_json() for p in predictions]})
    drawn, true_2d = [], {}
    for box, prediction in zip(boxes, predictions):
        corners_uv_px = frame_rows.projected_corners(box, calibration)
        drawn.append({"id": box.id, "note": "skipped" if prediction.skipped else "",
                      "corners_uv_px": None if isinstance(corners_uv_px, frame_rows.Skipped)
                      else corners_uv_px,
                      "keypoints_2d": prediction.keypoints_2d,
                      "keypoints_2d_valid": prediction.keypoints_2d_valid})
        true_3d = None if labels is None else labels.get(box.id)
        if true_3d is not None:
            true_2d[box.id] = project_opencv(np.asarray(true_3d), calibration)[0]
        if prediction.skipped:
            continue
        box_7 = box_to_vehicle_array(box)
        plots.box_view(
            os.path.join(out_dir, _file_name(box.id)),
            geometry_np.vehicle_to_box(points[points_in_box(points, box,
                                                            frame_rows.BOX_MARGIN_M), :3], box_7),
            geometry_np.vehicle_to_box(prediction.keypoints_3d, box_7),
            None if true_3d is None else geometry_np.vehicle_to_box(np.asarray(true_3d), box_7),
            title=f"{box.id}: {prediction.num_points} points")
    plots.frame_overlay(os.path.join(out_dir, "overlay.png"), image, drawn,
                        true_2d if labels is not None else None)
    return predictions


def dataset(predictor, data_dir, split, count, out_dir):
    """Predicts the first count examples of data_dir/split and writes OUT (module docstring);
    returns the MPJPE 3D (cm) over their labelled joints, or None when none is labelled."""
    examples = read_examples(data_dir, split, count)
    rows = [inputs_from_example(e) for e in examples]
    answers = predictor.predict_rows(rows)
    crops, points_uv, pred, true, visibility, records = [], [], [], [], [], []
    for example, row, answer in zip(examples, rows, answers):
        values = {key: value.numpy() for key, value in example.items()}
        crop = row["image"]
        lidar_m = values["lidar/points"].reshape(-1, 3)
        uv_px, _, valid = (t.numpy() for t in camera.project_into_image(
            lidar_m, schema.camera_inputs(example)))
        box = values["image/crop_box"]
        scale = np.array([crop.shape[1], crop.shape[0]]) / (box[2:] - box[:2])
        crops.append(crop)
        points_uv.append(((uv_px - box[:2]) * scale)[valid])
        pred.append(answer["keypoints_3d"])
        true.append(values["keypoints/3d"].reshape(-1, 3))
        visibility.append(values["keypoints/3d_visibility"])
        records.append({"id": values["id"].decode(), "joint_names": list(keypoints.LASER_NAMES),
                        "keypoints_3d": answer["keypoints_3d"].tolist(),
                        "keypoints_3d_label": true[-1].tolist(),
                        "keypoints_3d_visibility": visibility[-1].tolist(),
                        "keypoints_2d": answer["keypoints_2d"].tolist(),
                        "keypoints_2d_valid": answer["keypoints_2d_valid"].tolist()})
    os.makedirs(out_dir, exist_ok=True)
    write_json(os.path.join(out_dir, "predictions.json"), {
        "model": predictor.model_path, "data": data_dir, "split": split,
        "frames": "keypoints_3d in the example's vehicle frame (m); keypoints_2d in image px",
        "predictions": records})
    plots.gallery(os.path.join(out_dir, "gallery.png"), crops, points_uv, np.array(pred),
                  np.array(true), np.array(visibility),
                  titles=[r["id"] for r in records])
    error_m, _ = metrics.mpjpe(np.array(pred), np.array(true), np.array(visibility))
    return None if error_m is None else metrics.CM_PER_M * error_m


def demo(predictor, out_dir, seed=0, rig=None, camera=None):
    """Writes a generated frame, seen through rig (a rigs.Rig; None: the Waymo rig) and its
    camera (None: its first), as own-frame files into OUT/frame/ and predicts on them
    (own_frame, labels drawn beside). Returns (the files, the BoxPredictions, the MPJPE 3D in
    cm of the predicted boxes against the generator's joints)."""
    from hum3dil_tf.data.synthetic import frame as synthetic_frame  # only the demo needs it

    frame = synthetic_frame.make_frame(seed, rig=rig, camera=camera)
    files = synthetic_frame.write_frame(os.path.join(out_dir, "frame"), frame)
    with open(files["labels"], encoding="utf-8") as f:
        labels = {key: np.asarray(value["keypoints_3d"]) for key, value in json.load(f).items()}
    predictions = own_frame(predictor, files["image"], files["points_npy"], files["calibration"],
                            files["boxes"], out_dir, labels)
    done = [p for p in predictions if not p.skipped]
    error_cm = None
    if done:
        pred = np.array([p.keypoints_3d for p in done])
        true = np.array([labels[p.id] for p in done])
        error_m, _ = metrics.mpjpe(pred, true, np.full(pred.shape[:2], keypoints.VISIBLE))
        error_cm = metrics.CM_PER_M * error_m
    return files, predictions, error_cm
