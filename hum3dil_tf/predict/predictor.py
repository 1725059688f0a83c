"""Predictor: a trained HUM3DIL model (the shipped one by default, an exported SavedModel or a
.keras file) answering serving rows, one frame of one's own rig, or dataset examples.

Every path goes through the serving signature (hum3dil_tf.serve.signature): the same
preprocessing TF Serving runs, whatever the file.
"""

import functools
import os

import tensorflow as tf

from hum3dil_tf import pretrained
from hum3dil_tf.predict import frame_rows
from hum3dil_tf.run import load_model
from hum3dil_tf.serve import signature
from hum3dil_tf.serve.rows import stack_rows

# The repository's saved_models/ (the shipped model lives there, not in the package).
_REPOSITORY = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SHIPPED_MODEL = os.path.join(_REPOSITORY, pretrained.shipped_saved_model_path())


class ModelFileError(ValueError):
    """A model path that is neither a SavedModel folder nor a .keras file that loads."""


def _serving_function(path):
    """serving batch (NumPy dict of INPUT_SPECS) -> {output name: NumPy} for a SavedModel
    folder or a .keras file."""
    if os.path.isdir(path):
        if not os.path.isfile(os.path.join(path, "saved_model.pb")):
            raise ModelFileError(f"{path}: a folder without saved_model.pb, expected an "
                                 "exported SavedModel (python export.py)")
        try:
            served = tf.saved_model.load(path).signatures[signature.SIGNATURE_NAME]
        except (KeyError, ValueError, OSError) as error:
            raise ModelFileError(f"{path}: cannot load its {signature.SIGNATURE_NAME} "
                                 f"signature ({str(error).splitlines()[0]})") from error
    elif path.endswith(".keras"):
        try:
            model = load_model(path)
        except Exception as error:  # FileNotFoundError, RunError: both one line already
            raise ModelFileError(str(error)) from error
        function = tf.function(functools.partial(signature.serving_outputs, model),
                               input_signature=[signature.INPUT_SPECS])

        def served(**inputs):  # called as the SavedModel's signature is
            return function(inputs)
    else:
        raise ModelFileError(f"{path}: expected a SavedModel folder or a .keras file")
    return lambda batch: {name: value.numpy() for name, value in served(
        **{key: tf.constant(value) for key, value in batch.items()}).items()}


class Predictor:
    """A trained model behind the serving signature.

    Args:
        model_path: a SavedModel folder (e.g. saved_models/hum3dil-synthetic/1) or a .keras
            file; default: the shipped model, SHIPPED_MODEL.

    Raises ModelFileError (one line, naming the path) when it cannot be loaded.
    """

    def __init__(self, model_path=None):
        self.model_path = model_path or SHIPPED_MODEL
        if not os.path.exists(self.model_path):
            raise ModelFileError(f"{self.model_path}: no such model (the shipped model is made "
                                 "by python -m hum3dil_tf.pretrained)")
        self._serve = _serving_function(self.model_path)

    def predict_rows(self, rows):
        """Serving rows (hum3dil_tf.serve.rows: the signature's inputs without the batch axis)
        -> one {keypoints_3d [14, 3] (the rows' vehicle frame, m), keypoints_2d [14, 2] (px),
        keypoints_2d_valid [14]} per row. Rows are answered one at a time: crops differ in
        size."""
        answers = []
        for row in rows:
            out = self._serve(stack_rows([row]))
            answers.append({name: value[0] for name, value in out.items()})
        return answers

    def predict_frame(self, image, points, calibration, boxes):
        """Predictions for every box of one frame of any camera + LiDAR rig.

        Args:
            image: uint8 [H, W, 3], the full camera image (its size the calibration's).
            points: [N, >= 3] LiDAR points, x, y, z first (m), in the points' frame.
            calibration: a hum3dil_tf.frames.calibration.Calibration.
            boxes: hum3dil_tf.frames.boxes.Box3D list, in the points' frame (z up).

        Returns one frame_rows.BoxPrediction per box, in order: its keypoints in the points'
        frame and their OpenCV projection, or, for a box that cannot be predicted (behind the
        camera, outside the image, holding no point), the reason and no keypoints. Raises
        frames.FrameInputError naming `image` or `points` when those do not fit.
        """
        predictions = []
        for box, row in frame_rows.rows_for_boxes(image, points, calibration, boxes):
            if isinstance(row, frame_rows.Skipped):
                predictions.append(frame_rows.BoxPrediction.skipped_box(box, row))
                continue
            answer = self.predict_rows([row])[0]
            predictions.append(frame_rows.BoxPrediction.from_answer(
                box, row, answer["keypoints_3d"], calibration))
        return predictions
