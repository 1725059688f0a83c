"""Synthetic Waymo-like pedestrian and cyclist examples: one example from (seed, index), and
the dataset.

An example is one person seen by one camera of a rig (`hum3dil_tf.rigs`: the Waymo rig by
default, or any rig file) in one frame: a pedestrian, or a cyclist riding a bicycle (a share
cyclist_frac of the examples, the plan's choice: `labels`), whose 3D and 2D boxes hold the rider
and the bicycle as WOD's do. The camera is drawn by the rig's camera weights (or forced by
SyntheticConfig.camera); the person is placed in its view at a random distance from the rig's
reference LiDAR (and off the ego vehicle's keep-out box), the scene is built around them,
every LiDAR of the rig is ray cast, the 2D box and keypoints come from
`hum3dil_tf.camera.project_points`, keypoint occlusion from depth tests, and the crop around
the 2D box is rendered and stored as JPEG. Everything an example holds is drawn from a NumPy
generator seeded by (seed, index) (and the person by (seed, subject)), so a dataset's bytes do
not depend on how many workers write it.

Labels carry annotation error (`annotation`, scaled by SyntheticConfig.label_noise; 0: the
exact labels), drawn from a stream of their own (seed, ANNOTATION_STREAM, index), and the
LiDAR sweep's randomness has its own too (seed, LIDAR_STREAM, index): one seed gives the same
scene, sweep and image whatever the label noise. As in WOD, the example's points are those
inside the annotated 3D box; the crop is around the 2D box, which is not perturbed. The exact
labels are kept under schema.CLEAN_FEATURES.
"""

import concurrent.futures
import dataclasses
import functools
import math
import multiprocessing
import os

from hum3dil_tf.quiet import quiet_worker

# In the fork server of a quiet CLI's workers (serialized_examples), which imports this module
# before any initializer runs: TensorFlow starts as quietly as in the CLI. Elsewhere a no-op.
quiet_worker()

import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402
import tqdm  # noqa: E402

from hum3dil_tf import camera, geometry_np, keypoints, rigs  # noqa: E402
from hum3dil_tf.data import schema  # noqa: E402
from hum3dil_tf.data.synthetic import (annotation, body, ego, labels, lidar,  # noqa: E402
                                       raycast, render, scene)

# 2: annotation error in the labels, the exact ones kept (schema.CLEAN_FEATURES); points from
# the annotated box; the LiDAR's randomness drawn per sweep from its own stream; cyclists
# (object/class), and pedestrians no longer ride bicycles.
GENERATOR_VERSION = 2
# Random streams: numpy generators seeded by (seed, stream, index); 0 is the example's, 1 the
# subject's (by subject), 2 the plan's (labels.plan).
ANNOTATION_STREAM = 3
LIDAR_STREAM = 4
_BOX_PADDING_M = 0.03  # WOD boxes sit a little loose around the person
_OCCLUSION_SLACK_M = 0.04
_MIN_BOX_HEIGHT_PX = 10.0
_PLACEMENT_TRIES = 100
_SUPERSAMPLE_BELOW_PX = 64  # crops this small get 2 x 2 rays a pixel (distant pedestrians)
_MIN_VISIBLE_WITH_OCCLUDER = 6  # an occluder hiding more is taken out again


@dataclasses.dataclass(frozen=True)
class SyntheticConfig:
    """How the synthetic dataset is drawn.

    rig: a shipped rig's name (hum3dil_tf.rigs.SHIPPED_RIGS) or a rig file's path; camera: the
    one rig camera every example is seen by ("": each example draws one by the rig's weights).
    Distances (from the rig's reference LiDAR, m) follow min + (max - min) * Beta(distance_shape,
    b) with b set so that the mean is mean_distance_m; a LiDAR that reaches less far than
    max_distance_m shrinks the range to its max_range_m, the mean in proportion. box_margin_m
    enlarges the 3D box on every side for the LiDAR crop. The crop is the 2D box grown by
    crop_margin of its size on each side; the stored JPEG is the crop at native resolution,
    scaled down so that its long side is at most max_crop_side_px (image/crop_box stays in
    full-image px). label_noise scales the annotation error of the labels
    (hum3dil_tf.data.synthetic.annotation; 0: exact labels). cyclist_frac: the share of
    examples (in expectation) that are cyclists (docs/usage.md says why 0.06).
    """

    val_frac: float = 0.1
    test_frac: float = 0.1
    train_mix: tuple = tuple(labels.WHKP_TRAIN_MIX[k] for k in labels.LABEL_KINDS)
    eval_mix: tuple = tuple(labels.BOTH_MIX[k] for k in labels.LABEL_KINDS)
    examples_per_subject: int = 8
    examples_per_shard: int = 2048
    min_distance_m: float = 2.0
    max_distance_m: float = 45.0
    mean_distance_m: float = 14.5
    distance_shape: float = 2.0
    max_speed_mps: float = 15.0
    max_yaw_rate_rad_s: float = 0.3
    box_margin_m: float = 0.15
    crop_margin: float = 0.1
    max_crop_side_px: int = 192
    occluder_prob: float = 0.25
    clutter_prob: float = 0.35
    child_fraction: float = 0.08
    label_noise: float = 1.0
    cyclist_frac: float = 0.06
    rig: str = "waymo"
    camera: str = ""

    def __post_init__(self):
        if not self.min_distance_m < self.mean_distance_m < self.max_distance_m:
            raise ValueError(
                f"distances: expected min_distance_m < mean_distance_m < max_distance_m, got "
                f"{self.min_distance_m}, {self.mean_distance_m}, {self.max_distance_m}")
        if self.examples_per_shard < 1:
            raise ValueError(f"examples_per_shard: expected >= 1, got {self.examples_per_shard}")
        if not (math.isfinite(self.label_noise) and self.label_noise >= 0):
            raise ValueError(f"label_noise: expected a finite number >= 0, got "
                             f"{self.label_noise}")
        if not 0.0 <= self.cyclist_frac <= 1.0:
            raise ValueError(f"cyclist_frac: expected a fraction in [0, 1], got "
                             f"{self.cyclist_frac}")
        if self.max_crop_side_px < 16:
            raise ValueError(f"max_crop_side_px: expected >= 16, got {self.max_crop_side_px}")
        for name in ("train_mix", "eval_mix"):
            if len(getattr(self, name)) != len(labels.LABEL_KINDS):
                raise ValueError(f"{name}: expected weights for {labels.LABEL_KINDS}, got "
                                 f"{getattr(self, name)}")


class _Projector:
    """hum3dil_tf.camera.project_points traced once, for float64 points [N, 3] and one camera."""

    def __init__(self):
        def spec(*shape):
            return tf.TensorSpec(shape, tf.float64)

        calib = {"intrinsic": spec(9), "extrinsic": spec(4, 4), "width": spec(),
                 "height": spec(), "rolling_shutter_direction": spec()}
        meta = {k: spec() for k in camera.IMAGE_METADATA_KEYS}
        meta.update(pose=spec(4, 4), frame_pose=spec(4, 4), velocity=spec(6))
        self._project = tf.function(camera.project_points,
                                    input_signature=[spec(None, 3), calib, meta])

    def __call__(self, points, calib, meta):
        calib, meta = ({k: np.asarray(v, np.float64) for k, v in d.items()} for d in (calib, meta))
        uv, depth, valid = self._project(np.asarray(points, np.float64), calib, meta)
        return uv.numpy(), depth.numpy(), valid.numpy()


_PROJECTOR = None


def _projector():
    global _PROJECTOR
    if _PROJECTOR is None:
        _PROJECTOR = _Projector()
    return _PROJECTOR


def _silhouette_points(solids, camera_centre):
    """Points on the outline of each convex solid as seen from camera_centre [3]."""
    view = np.array([s.sphere[:3] for s in solids]) - camera_centre
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    left = np.stack([-view[:, 1], view[:, 0], np.zeros(len(view))], -1)  # z x view
    left /= np.linalg.norm(left, axis=-1, keepdims=True)
    up = np.cross(view, left)
    return np.concatenate([s.support_points(np.stack([lft, -lft, u, -u]))
                           for s, lft, u in zip(solids, left, up)])


def distance_range_m(config, lidar):
    """(min, mean, max) distance of a person from the reference RigLidar (m): config's, with a
    max beyond the LiDAR's max_range_m brought down to it and the mean in proportion."""
    low, mean, high = config.min_distance_m, config.mean_distance_m, config.max_distance_m
    if high <= lidar.max_range_m:
        return low, mean, high
    if lidar.max_range_m <= low:
        raise ValueError(f"distances: expected min_distance_m ({low}) below the reference "
                         f"LiDAR {lidar.name}'s max_range_m ({lidar.max_range_m})")
    scale = (lidar.max_range_m - low) / (high - low)
    return low, low + (mean - low) * scale, lidar.max_range_m


def _sample_position(rng, rig, cam, config):
    """A ground position (x, y) in the view of the RigCamera cam, off the ego vehicle."""
    axis = cam.extrinsic[:3, 0]
    camera_yaw = np.arctan2(axis[1], axis[0])
    f_u, c_u, width = cam.intrinsic[0], cam.intrinsic[2], cam.width
    half_fov = np.arctan(max(c_u, width - c_u) / f_u)
    laser_xy = rig.reference.extrinsic[:2, 3]
    low, mean_m, high = distance_range_m(config, rig.reference)
    span = high - low
    mean = (mean_m - low) / span
    b = config.distance_shape * (1 - mean) / mean
    for _ in range(_PLACEMENT_TRIES):
        distance = low + span * rng.beta(config.distance_shape, b)
        yaw = camera_yaw + rng.uniform(-1.05, 1.05) * half_fov
        xy = laser_xy + distance * np.array([np.cos(yaw), np.sin(yaw)])
        if rig.ego_keep_out_m is None:
            return xy
        x_min, x_max, y_min, y_max = rig.ego_keep_out_m
        if not (x_min < xy[0] < x_max and y_min < xy[1] < y_max):
            return xy
    raise ValueError(f"distances: no ground position off the ego vehicle in view of "
                     f"{cam.name} in {_PLACEMENT_TRIES} tries; raise min_distance_m "
                     f"({config.min_distance_m}) or max_distance_m ({config.max_distance_m})")


def _box_3d(posed, heading, position):
    lo, hi = posed.extent()
    size = hi - lo + 2 * _BOX_PADDING_M
    centre = geometry_np.rotation_z(heading) @ ((lo + hi) / 2) + position
    return np.array([*centre, size[0], size[1], size[2], heading])


def _in_image(uv, valid, width, height):
    return valid & (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)


def _visibility(the_scene, origins, directions, distance_m, slack_m):
    """VISIBLE or OCCLUDED [k, n] for points at distance_m [k, n] along rays (origins,
    unit directions [k, n, 3]): occluded when a surface lies slack_m [k, n] nearer."""
    hit, _ = raycast.first_hit(the_scene.solids, origins, directions)
    return np.where(hit < distance_m - slack_m, keypoints.OCCLUDED, keypoints.VISIBLE)


def _place(rng, rig, cam, posed, calib, meta, config):
    """Places posed in view of the RigCamera cam: (person, heading, position, the amodal 2D box
    clipped to the image [4], and the projected camera keypoints: uv [14, 2], depth [14],
    valid [14])."""
    width, height = calib["width"], calib["height"]
    camera_centre = calib["extrinsic"][:3, 3]
    for _ in range(_PLACEMENT_TRIES):
        xy = _sample_position(rng, rig, cam, config)
        heading = rng.uniform(-np.pi, np.pi)
        position = np.array([xy[0], xy[1], rng.normal(0.0, 0.05)])
        person = body.placed(posed, heading, position)
        outline = np.concatenate([_silhouette_points(person.solids(), camera_centre),
                                  person.camera_keypoints()])
        uv, depth, valid = _projector()(outline, calib, meta)
        if not valid.any():
            continue
        full = np.concatenate([uv[valid].min(0), uv[valid].max(0)])
        box_2d = np.clip(full, 0, [width, height, width, height])
        # Tall enough, and at least 40% of it inside the image.
        if (box_2d[3] - box_2d[1] >= _MIN_BOX_HEIGHT_PX and np.prod(
                np.maximum(box_2d[2:] - box_2d[:2], 0)) >= 0.4 * np.prod(full[2:] - full[:2])):
            joints = slice(-keypoints.NUM_JOINTS, None)
            return person, heading, position, box_2d, uv[joints], depth[joints], valid[joints]
    raise RuntimeError(f"no placement in view of {cam.name} after {_PLACEMENT_TRIES} tries; "
                       f"check the distance settings of {config}")


def _keypoint_visibility(world, person, laser_origin, uv, depth, calib, meta):
    """VISIBLE or OCCLUDED of the camera keypoints [14] (projected at uv [14, 2], camera depth
    [14]) and of the laser keypoints [14], by depth tests along the camera's rays through the
    projected keypoints and the reference LiDAR's rays to them, allowing for each joint's depth
    under the skin."""
    cam_origins, cam_dirs, depth_per_m = render.unit_rays(uv[:, 0], uv[:, 1], calib, meta)
    laser_dirs = person.laser_keypoints() - laser_origin
    laser_distance = np.linalg.norm(laser_dirs, axis=-1)
    slack_2d = np.array([person.depth_m[n] for n in keypoints.CAMERA_NAMES])
    slack_3d = np.array([person.depth_m[n] for n in keypoints.LASER_NAMES])
    return _visibility(
        world, np.stack([cam_origins, np.broadcast_to(laser_origin, laser_dirs.shape)]),
        np.stack([cam_dirs, laser_dirs / laser_distance[:, None]]),
        np.stack([depth / depth_per_m, laser_distance]),
        np.stack([slack_2d / depth_per_m, slack_3d]) + _OCCLUSION_SLACK_M)


def _crop(box_2d, width, height, config):
    """The crop [4] (integer full-image px) around box_2d, the stored image size (width,
    height) and the rays per pixel along each axis."""
    size = box_2d[2:] - box_2d[:2]
    crop = np.concatenate([np.floor(box_2d[:2] - config.crop_margin * size - 2),
                           np.ceil(box_2d[2:] + config.crop_margin * size + 2)])
    crop = np.clip(crop, 0, [width, height, width, height])
    crop_size = crop[2:] - crop[:2]
    scale = min(1.0, config.max_crop_side_px / crop_size.max())
    out_size = tuple(max(1, int(round(s * scale))) for s in crop_size)
    return crop, out_size, 2 if max(out_size) <= _SUPERSAMPLE_BELOW_PX else 1


def _draw_camera(rng, rig, config):
    """The RigCamera of an example: drawn by the rig's weights, or config.camera (drawn all
    the same, so that forcing a camera changes nothing else of the example)."""
    names = list(rig.cameras)
    weights = np.array([cam.weight for cam in rig.cameras.values()])
    drawn = names[rng.choice(len(names), p=weights / weights.sum())]
    return rig.camera(config.camera or drawn)


def make_example(spec, seed, config, rig=None):
    """The schema values (NumPy, float64 poses and times) of example spec.index, seen through
    rig (a rigs.Rig; None: config.rig's)."""
    rig = rig or load_rig(config.rig)
    rng = np.random.default_rng([seed, 0, spec.index])
    subject = body.sample_subject(np.random.default_rng([seed, 1, spec.subject]),
                                  config.child_fraction)
    cam = _draw_camera(rng, rig, config)
    camera_name = cam.name
    calib = cam.calibration()
    width, height = calib["width"], calib["height"]
    meta = ego.image_metadata(cam, ego.sample_ego(
        rng, config.max_speed_mps, config.max_yaw_rate_rad_s))
    pose = (body.sample_riding_pose(rng) if spec.object_class == "cyclist"
            else body.sample_pose(rng))
    posed = body.build_body(subject, pose, scene.prop_material(rng))
    person, heading, position, box_2d, uv_kp, depth_kp, valid_kp = _place(
        rng, rig, cam, posed, calib, meta, config)
    box_3d = _box_3d(posed, heading, position)
    laser_origin = rig.reference.extrinsic[:3, 3]
    world = scene.sample_scene(rng, [person], [calib["extrinsic"][:3, 3], laser_origin],
                               position[2], config.occluder_prob, config.clutter_prob,
                               rig.ego_discs_m)
    in_image = _in_image(uv_kp, valid_kp, width, height)
    vis_2d, vis_3d = _keypoint_visibility(world, person, laser_origin, uv_kp, depth_kp, calib,
                                          meta)
    if world.num_occluder_solids and np.sum(in_image & (vis_2d == keypoints.VISIBLE)) < \
            _MIN_VISIBLE_WITH_OCCLUDER:
        world = world.without_occluder()
        vis_2d, vis_3d = _keypoint_visibility(world, person, laser_origin, uv_kp, depth_kp,
                                              calib, meta)
    vis_2d = np.where(in_image, vis_2d, keypoints.NOT_LABELLED)
    box_2d = np.concatenate([np.minimum(box_2d[:2], uv_kp[in_image].min(0, initial=np.inf)),
                             np.maximum(box_2d[2:], uv_kp[in_image].max(0, initial=-np.inf))])
    exact = annotation.Labels(box_3d, person.laser_keypoints(), uv_kp, vis_2d)
    annotated = annotation.annotate(np.random.default_rng([seed, ANNOTATION_STREAM, spec.index]),
                                    exact, box_2d, config.label_noise)
    points = lidar.scan(world.solids, list(rig.lidars.values()), annotated.box_3d,
                        [seed, LIDAR_STREAM, spec.index], config.box_margin_m)

    crop, out_size, supersample = _crop(box_2d, width, height, config)
    image = render.render_crop(world, calib, meta, crop, out_size, rng, supersample)
    jpeg = render.encode_jpeg(image, rng.integers(75, 96))

    meta_global = ego.to_global(meta, ego.sample_global_offset(rng))
    clean = {schema.CLEAN_FEATURES[name]: value
             for name, value in _label_values(exact, spec).items()}
    return {
        "id": f"synthetic-{seed}/{spec.index:08d}/0/{camera_name}",
        "subject_id": f"synthetic-{seed}/subject-{spec.subject:06d}",
        "image/encoded": jpeg,
        "image/crop_box": crop,
        "camera/name": cam.camera_id,
        "camera/intrinsic": calib["intrinsic"],
        "camera/extrinsic": calib["extrinsic"].reshape(-1),
        "camera/width": int(width),
        "camera/height": int(height),
        "camera/rolling_shutter_direction": calib["rolling_shutter_direction"],
        "camera/pose": meta_global["pose"].reshape(-1),
        "camera/velocity": meta_global["velocity"],
        "camera/timing": np.array([meta_global["pose_timestamp"], meta_global["shutter"],
                                   meta_global["camera_trigger_time"],
                                   meta_global["camera_readout_done_time"]]),
        "frame/pose": meta_global["frame_pose"].reshape(-1),
        "lidar/points": points.reshape(-1),
        "box/2d": box_2d,
        "keypoints/3d_visibility": vis_3d if spec.has_3d else np.zeros_like(vis_3d),
        **_label_values(annotated, spec),
        **clean,
        "object/class": spec.object_class,
    }


def _label_values(labels, spec):
    """The schema values of labels (annotation.Labels) that have clean twins
    (schema.CLEAN_FEATURES), zeros for the keypoints spec does not label."""
    joints = keypoints.NUM_JOINTS
    return {
        "box/3d": labels.box_3d,
        "keypoints/3d": (labels.keypoints_3d_m.reshape(-1) if spec.has_3d
                         else np.zeros(joints * 3)),
        "keypoints/2d": labels.keypoints_2d_px.reshape(-1) if spec.has_2d else np.zeros(joints * 2),
        "keypoints/2d_visibility": (labels.visibility_2d if spec.has_2d
                                    else np.zeros(joints, np.int64)),
    }


class GenerationError(RuntimeError):
    """A worker could not start or could not make an example; the dataset is not written."""


def _encode(job):
    spec, seed, config = job
    if _INIT_ERROR is not None:
        raise GenerationError(f"synthetic worker failed to start: {_INIT_ERROR}")
    try:
        return schema.encode_example(make_example(spec, seed, config, load_rig(config.rig)))
    except Exception as error:
        # The message alone crosses the process boundary: say which example and why.
        raise GenerationError(f"synthetic example {spec.index} ({spec.split}, seed {seed}) "
                              f"failed: {type(error).__name__}: {error}") from error


_INIT_ERROR = None  # "Type: message" of a failed _init_worker, raised by the worker's first job


@functools.lru_cache(maxsize=4)
def load_rig(name_or_path):
    """The rigs.Rig of a shipped name or a rig file, read once per process."""
    return rigs.read_rig(name_or_path)


def _init_worker(rig_name):
    """Per worker process: one TensorFlow thread (the workers are the parallelism).

    multiprocessing imports the caller's main module in each worker; when that import already
    ran TensorFlow (train.py, a notebook cell saved as a script), the thread counts are fixed
    and the worker keeps TensorFlow's defaults. Any other failure is kept and raised by the
    worker's first job: a failing initializer would otherwise end the worker before it can
    report anything."""
    global _INIT_ERROR
    try:
        try:
            tf.config.threading.set_intra_op_parallelism_threads(1)
            tf.config.threading.set_inter_op_parallelism_threads(1)
        except RuntimeError as error:
            if "after initialization" not in str(error):
                raise
        load_rig(rig_name)
    except Exception as error:  # reported by _encode, see the docstring
        _INIT_ERROR = f"{type(error).__name__}: {error}"


def serialized_examples(specs, seed, config, workers=2):
    """Serialized examples of specs, in order, made by `workers` processes (1: this one).

    The first example that fails, or a worker that dies, ends the generation with a
    GenerationError (concurrent.futures does not replace dead workers, unlike
    multiprocessing.Pool, which respawns them for ever)."""
    if workers < 1:
        raise ValueError(f"workers: expected >= 1, got {workers}")
    jobs = [(spec, seed, config) for spec in specs]
    if workers == 1:
        yield from map(_encode, jobs)
        return
    # A fork server that has imported this module (and TensorFlow) once: workers fork from it
    # ready, instead of each importing TensorFlow (forking this process is unsafe once its
    # TensorFlow runtime runs).
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload([__name__])
    executor = concurrent.futures.ProcessPoolExecutor(workers, mp_context=context,
                                                      initializer=_init_worker,
                                                      initargs=(config.rig,))
    try:
        yield from executor.map(_encode, jobs, chunksize=4)
    except concurrent.futures.process.BrokenProcessPool as error:
        raise GenerationError(f"a synthetic worker process died: {error}") from error
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


def plan(num_examples, seed, config):
    """The ExampleSpecs of a dataset of num_examples drawn with config."""
    return labels.plan(num_examples, seed, config.val_frac, config.test_frac,
                       config.examples_per_subject, dict(zip(labels.LABEL_KINDS, config.train_mix)),
                       dict(zip(labels.LABEL_KINDS, config.eval_mix)), config.cyclist_frac)


# Fewer examples than this are made in the calling process when no number of workers is
# given: starting the pool (a fork server importing TensorFlow) costs what about 100 examples
# cost in one process (40 examples: 6.1 s in one, 21.5 s with 2 workers; 2-core AMD EPYC,
# 2026-12-17).
POOL_MIN_EXAMPLES = 200


def generate_dataset(out_dir, num_examples, seed, workers=None, config=None, progress=True):
    """Writes out_dir/{train,val,test}/*.tfrecord and out_dir/dataset.json; returns the info
    written to dataset.json. Deterministic for a seed whatever the number of workers
    (None: 2, or 1 for fewer than POOL_MIN_EXAMPLES examples).

    With workers > 1 the workers import the calling script's main module, as multiprocessing
    does: call this from under `if __name__ == "__main__":` in a script."""
    config = config or SyntheticConfig()
    rig = load_rig(config.rig)  # a bad rig file or camera is named before any work
    if config.camera:
        rig.camera(config.camera)
    if workers is None:
        workers = 2 if num_examples >= POOL_MIN_EXAMPLES else 1
    specs = plan(num_examples, seed, config)
    counts = labels.counts(specs)
    writers = _ShardWriters(out_dir, counts, config.examples_per_shard)
    examples = serialized_examples(specs, seed, config, workers)
    try:
        for spec, serialized in tqdm.tqdm(zip(specs, examples), total=len(specs),
                                          desc="synthetic examples", unit="ex",
                                          disable=not progress):
            writers.write(spec.split, serialized)
    finally:
        writers.close()
    info = {"source": "synthetic", "generator_version": GENERATOR_VERSION, "seed": seed,
            "label_noise": config.label_noise, "counts": counts,
            "config": dataclasses.asdict(config), "rig": rig.values}
    schema.write_dataset_info(out_dir, info)
    return info


class _ShardWriters:
    """TFRecord shards of each split, filled in example order."""

    def __init__(self, root, counts, per_shard):
        self._root, self._per_shard = root, per_shard
        self._num_shards = {s: math.ceil(c["examples"] / per_shard) for s, c in counts.items()}
        self._written = {s: 0 for s in counts}
        self._open = {}
        for split in schema.SPLITS:
            if schema.split_files(root, split):
                raise FileExistsError(f"{os.path.join(root, split)}: already holds shards; "
                                      f"remove them or write the dataset to another folder")
            os.makedirs(os.path.join(root, split), exist_ok=True)

    def write(self, split, serialized):
        shard, offset = divmod(self._written[split], self._per_shard)
        if offset == 0:
            if split in self._open:
                self._open.pop(split).close()
            path = schema.shard_path(os.path.join(self._root, split), split, shard,
                                     self._num_shards[split])
            self._open[split] = tf.io.TFRecordWriter(path)
        self._open[split].write(serialized)
        self._written[split] += 1

    def close(self):
        for writer in self._open.values():
            writer.close()
        self._open.clear()
