"""Box noise: evaluation on boxes perturbed as a 3D detector's boxes are (eval.py --box-noise).

A test box [center_x, center_y, center_z, length, width, height, heading] (vehicle frame) is
perturbed by `perturb_box` with six standard normal draws ε (`unit_draws`, from the seed and
the example's id only, so every model sees the same boxes and the draws do not depend on the
level: a level scaled by f moves each box f times as far):

- centre x and y: + centre_m · ε (m), each horizontal axis of the vehicle frame on its own;
- vertically the box keeps its bottom (the ground under the feet, which a LiDAR detector sees
  well): center_z moves by half the height error, and by nothing else;
- heading: + heading_deg · ε (degrees, added in radians, not wrapped);
- length, width, height: each × max(1 + size_frac · ε, MIN_SIZE_FACTOR).

A record only holds what its writer stored (the generator and the WOD converters alike): the
LiDAR points inside the labelled box grown by BOX_MARGIN_M on every side, and the crop of the
camera box grown by 10% of its size (at native resolution, or scaled down by the generator).
`perturb_example` re-takes the model's inputs from those with the perturbed box:

- points: the stored points inside the perturbed box grown by BOX_MARGIN_M (+ POINT_SLACK_M
  for the float32 rounding of the stored values), as predict.py keeps a user's box's points.
  The points of the scene beyond the labelled box's margin were not stored: a perturbed box
  reaching past it finds nothing there (a detector's box on a frame would find the ground or
  a neighbour's points), so this is kinder than a frame in that respect;
- crop: the stored crop moved and scaled as the rectangle of the box's 8 projected corners
  (camera.project_points) moves and scales from the labelled box to the perturbed one, clipped
  to the image and rounded outwards to whole stored pixels. What falls outside the stored crop
  is black (zeros, as a crop box beyond the image edge is padded in serving); when a corner
  of either box does not project (behind the camera, beyond the lens model) the stored crop
  is kept;
- box_3d: the perturbed box (the model's box frame); `labelled_box_3d` keeps the label's, for
  the metrics' object scale. The labels themselves are unchanged: the error is measured
  against them in the vehicle frame.

With a zero level the perturbed box is the labelled box bit for bit, and so are the points,
the crop and the predictions.
"""

import dataclasses
import math

import tensorflow as tf

from hum3dil_tf import camera, geometry
from hum3dil_tf.data.wod.examples import ExampleOptions

BOX_MARGIN_M = ExampleOptions.box_margin_m  # the writers' margin (and predict.py's)
POINT_SLACK_M = 1e-3
MIN_SIZE_FACTOR = 0.1
NUM_DRAWS = 6  # centre x, centre y, heading, length, width, height
_NOISE_STREAM = 0x626F78  # folded into the seed: draws apart from the point sample's
_CORNER_SIGNS = [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
FLAG_FORMAT = "CENTRE_M,HEADING_DEG,SIZE_FRAC"


@dataclasses.dataclass(frozen=True)
class BoxNoise:
    """A noise level: std of the centre (m, per horizontal axis), of the heading (degrees)
    and of the relative size error; seed of the draws (with the example's id)."""

    centre_m: float
    heading_deg: float
    size_frac: float
    seed: int = 0

    def __post_init__(self):
        for field in ("centre_m", "heading_deg", "size_frac"):
            value = getattr(self, field)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{field}: expected a finite number >= 0, got {value!r}")

    @classmethod
    def parse(cls, text, seed=0):
        """BoxNoise of 'CENTRE_M,HEADING_DEG,SIZE_FRAC'; ValueError saying what is expected."""
        try:
            values = [float(part) for part in text.split(",")]
        except ValueError:
            values = []
        if len(values) != 3 or not all(math.isfinite(v) and v >= 0 for v in values):
            raise ValueError(f"expected three non-negative finite numbers {FLAG_FORMAT}, "
                             f"got {text!r}")
        return cls(*values, seed=seed)

    def scaled(self, fraction):
        """This level times fraction (>= 0), same seed."""
        return BoxNoise(self.centre_m * fraction, self.heading_deg * fraction,
                        self.size_frac * fraction, self.seed)

    def text(self):
        return f"{self.centre_m:g} m, {self.heading_deg:g}°, {100 * self.size_frac:g}%"


# A typical LiDAR pedestrian detector's box error, the end of the report's curve: a choice of
# that order, not a published figure (docs/usage.md says where it comes from).
DETECTOR_LEVEL = BoxNoise(centre_m=0.10, heading_deg=20.0, size_frac=0.08)


def unit_draws(example_id, seed):
    """float32 [NUM_DRAWS] standard normal draws of example_id (string scalar) and seed
    (int): the same for the same pair, whatever else is drawn."""
    id_seed = tf.strings.to_hash_bucket_fast(example_id, 2**62)
    pair = tf.stack([tf.constant(seed, tf.int64), id_seed])
    return tf.random.stateless_normal(
        [NUM_DRAWS], tf.random.experimental.stateless_fold_in(pair, _NOISE_STREAM))


def perturb_box(box_3d, noise, draws):
    """box_3d [..., 7] (vehicle frame) perturbed by noise (a BoxNoise) with the standard
    normal draws [..., NUM_DRAWS] (module docstring)."""
    centre_xy = box_3d[..., :2] + noise.centre_m * draws[..., :2]
    heading = box_3d[..., 6:] + math.radians(noise.heading_deg) * draws[..., 2:3]
    size = box_3d[..., 3:6] * tf.maximum(1.0 + noise.size_frac * draws[..., 3:6],
                                         MIN_SIZE_FACTOR)
    centre_z = box_3d[..., 2:3] + (size[..., 2:3] - box_3d[..., 5:6]) / 2
    return tf.concat([centre_xy, centre_z, size, heading], axis=-1)


def points_in_box(points_vehicle, box_3d, margin_m):
    """The rows of points_vehicle [N, 3] inside box_3d [7] grown by margin_m on every side
    (their order kept)."""
    local = tf.abs(geometry.vehicle_to_box(points_vehicle, box_3d))
    inside = tf.reduce_all(local <= box_3d[3:6] / 2 + margin_m, axis=-1)
    return tf.boolean_mask(points_vehicle, inside)


def _projected_rect(box_3d, example):
    """(x_min, y_min, x_max, y_max) [4] of box_3d's 8 projected corners (px), and whether all
    of them project."""
    corners = geometry.box_to_vehicle(
        tf.constant(_CORNER_SIGNS, tf.float32) * box_3d[3:6] / 2, box_3d)
    uv_px, _, valid = camera.project_into_image(corners, example["camera"])
    rect = tf.concat([tf.reduce_min(uv_px, 0), tf.reduce_max(uv_px, 0)], 0)
    return rect, tf.reduce_all(valid) & tf.reduce_all(rect[2:] > rect[:2])


def moved_crop(example, labelled_box_3d, box_3d):
    """The crop box [4] (full-image px) of example's crop_box moved and scaled as the
    projected rectangle of labelled_box_3d moves to that of box_3d, clipped to the image (or
    to the stored crop where it reaches beyond the image); the stored crop_box when a corner
    of either does not project."""
    crop_box = example["crop_box"]
    rect_from, ok_from = _projected_rect(labelled_box_3d, example)
    rect_to, ok_to = _projected_rect(box_3d, example)
    scale = (rect_to[2:] - rect_to[:2]) / (rect_from[2:] - rect_from[:2])
    # crop + shift + (crop - origin) (scale - 1): exactly crop_box when the rectangles agree.
    moved = (crop_box + tf.tile(rect_to[:2] - rect_from[:2], [2])
             + (crop_box - tf.tile(rect_from[:2], [2])) * (tf.tile(scale, [2]) - 1.0))
    # Clipped to the image as the writers clip, or to the stored crop where that reaches out.
    image_size = tf.stack([example["camera"]["width"], example["camera"]["height"]])
    moved = tf.clip_by_value(moved, tf.tile(tf.minimum(crop_box[:2], 0.0), [2]),
                             tf.tile(tf.maximum(crop_box[2:], image_size), [2]))
    return tf.where(ok_from & ok_to, moved, crop_box)


def recut(image, crop_box, new_crop_box):
    """(image [h', w', 3], its crop box [4]): the stored crop image [h, w, 3] of crop_box
    (full-image px) cut to new_crop_box, rounded outwards to whole pixels of the stored image
    (at least one), zeros where it leaves the stored crop."""
    size_px = tf.cast(tf.shape(image)[1::-1], tf.float32)  # [w, h]
    extent = crop_box[2:] - crop_box[:2]
    low = tf.floor((new_crop_box[:2] - crop_box[:2]) / extent * size_px)
    high = tf.maximum(tf.math.ceil((new_crop_box[2:] - crop_box[:2]) / extent * size_px),
                      low + 1.0)
    before = tf.cast(tf.maximum(-low, 0.0), tf.int32)
    after = tf.cast(tf.maximum(high - size_px, 0.0), tf.int32)
    padded = tf.pad(image, [[before[1], after[1]], [before[0], after[0]], [0, 0]])
    start = tf.cast(low, tf.int32) + before
    stop = tf.cast(high, tf.int32) + before
    cut = padded[start[1]:stop[1], start[0]:stop[0]]
    t_low, t_high = low / size_px, high / size_px
    # Linear interpolation that gives the stored crop's corners exactly at t = 0 and 1.
    cut_box = tf.concat([crop_box[:2] * (1.0 - t_low) + crop_box[2:] * t_low,
                         crop_box[:2] * (1.0 - t_high) + crop_box[2:] * t_high], 0)
    return cut, cut_box


def perturb_example(example, noise):
    """An example of decoding.decode_stored_example (image at its stored size) with its box
    perturbed by noise and its points and crop re-taken with it (module docstring); adds
    `labelled_box_3d` [7], the record's box."""
    labelled = example["box_3d"]
    box_3d = perturb_box(labelled, noise, unit_draws(example["id"], noise.seed))
    image, crop_box = recut(example["image"], example["crop_box"],
                            moved_crop(example, labelled, box_3d))
    return dict(example, box_3d=box_3d, labelled_box_3d=labelled, image=image,
                crop_box=crop_box,
                points=points_in_box(example["points"], box_3d, BOX_MARGIN_M + POINT_SLACK_M))
