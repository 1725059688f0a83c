"""The world around the pedestrian (or pedestrians): ground, buildings, trees, parked cars,
street clutter, occluders between the camera and the person, other people, and the lighting.

One scene serves both sensors, so an occluder that hides a leg from the camera also takes the
LiDAR points off it, and clutter next to the person leaves points inside the person's box.
All positions are in the frame's rig (vehicle) frame (m).
"""

import dataclasses

import numpy as np

from hum3dil_tf.data.synthetic import body, materials, raycast

_WALLS = np.array([[0.72, 0.66, 0.56], [0.55, 0.30, 0.22], [0.62, 0.62, 0.60],
                   [0.85, 0.84, 0.80], [0.30, 0.30, 0.32], [0.75, 0.60, 0.42]])
_GLASS = np.array([[0.10, 0.13, 0.18], [0.30, 0.38, 0.45], [0.05, 0.05, 0.06]])
_CARS = np.array([[0.85, 0.85, 0.85], [0.08, 0.08, 0.09], [0.50, 0.50, 0.52],
                  [0.55, 0.08, 0.08], [0.12, 0.20, 0.45], [0.75, 0.72, 0.65]])
_FOLIAGE = np.array([[0.16, 0.30, 0.10], [0.25, 0.38, 0.14], [0.10, 0.20, 0.08]])


@dataclasses.dataclass
class Lighting:
    """sun_direction: unit vector towards the sun; colours RGB; haze_m: visibility distance."""

    sun_direction: np.ndarray
    sun_rgb: np.ndarray
    ambient_rgb: np.ndarray
    sky_horizon_rgb: np.ndarray
    sky_zenith_rgb: np.ndarray
    haze_m: float


@dataclasses.dataclass
class Scene:
    """solids: the pedestrians' body parts and props first (num_person_solids in all; the first
    pedestrian's body parts first, num_body_parts of them), then the surroundings, and last the
    num_occluder_solids of an occluder placed between the camera and the person; ground_z_m:
    height of the ground."""

    solids: list
    num_body_parts: int
    num_person_solids: int
    num_occluder_solids: int
    ground_z_m: float
    lighting: Lighting

    def without_occluder(self):
        keep = len(self.solids) - self.num_occluder_solids
        return dataclasses.replace(self, solids=self.solids[:keep], num_occluder_solids=0)


def _plain(rng, rgb, frequency=8.0):
    return materials.Material("plain", np.clip(rgb + rng.normal(0, 0.03, 3), 0, 1)[None],
                              materials.random_waves(rng, 3, frequency))


def _pick(rng, palette):
    return np.clip(palette[rng.integers(len(palette))] + rng.normal(0, 0.04, 3), 0.02, 0.98)


def _yaw_axes(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def prop_material(rng):
    """The material of a carried bag or box, or of a bicycle frame."""
    return _plain(rng, _pick(rng, np.concatenate([_CARS, _WALLS])))


def sample_lighting(rng):
    """Sun, overcast or dusk light."""
    condition = rng.choice(["sun", "overcast", "dusk"], p=[0.55, 0.33, 0.12])
    if condition == "sun":
        elevation = rng.uniform(0.25, 1.2)
        sun = rng.uniform(0.75, 1.05) * np.array([1.0, 0.96, 0.88])
        ambient = rng.uniform(0.3, 0.45) * np.array([0.85, 0.9, 1.0])
        horizon, zenith = np.array([0.78, 0.85, 0.92]), np.array([0.35, 0.55, 0.85])
    elif condition == "overcast":
        elevation = 1.0
        sun = rng.uniform(0.05, 0.2) * np.ones(3)
        ambient = rng.uniform(0.6, 0.85) * np.ones(3)
        horizon, zenith = np.array([0.8, 0.8, 0.82]), np.array([0.65, 0.67, 0.7])
    else:
        elevation = rng.uniform(0.05, 0.2)
        sun = rng.uniform(0.3, 0.55) * np.array([1.0, 0.7, 0.45])
        ambient = rng.uniform(0.15, 0.3) * np.array([0.8, 0.8, 1.0])
        horizon, zenith = np.array([0.85, 0.6, 0.45]), np.array([0.25, 0.3, 0.5])
    azimuth = rng.uniform(-np.pi, np.pi)
    direction = np.array([np.cos(elevation) * np.cos(azimuth),
                          np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    return Lighting(direction, sun, ambient, horizon, zenith, rng.uniform(150.0, 1500.0))


def _ground(rng, ground_z):
    asphalt = rng.uniform(0.22, 0.42) * np.ones(3) + rng.normal(0, 0.015, 3)
    marking = np.array([0.9, 0.9, 0.88]) if rng.random() < 0.7 else np.array([0.85, 0.7, 0.2])
    sidewalk = rng.uniform(0.5, 0.68) * np.array([1.0, 0.97, 0.92])
    yaw = rng.uniform(-np.pi, np.pi)
    material = materials.Material(
        "ground", np.stack([asphalt, marking, sidewalk]), materials.random_waves(rng, 5, 4.0),
        rng.uniform(0.8, 1.2), np.array([np.cos(yaw), np.sin(yaw), 0.0]))
    return raycast.GroundPlane(ground_z, material)


def _building(rng, anchor, view_dir, ground_z):
    """A block with a windowed facade behind anchor, facing roughly against view_dir."""
    side = np.array([-view_dir[1], view_dir[0], 0.0])
    centre_front = anchor + view_dir * rng.uniform(3.0, 40.0) + side * rng.uniform(-15, 15)
    width, depth, height = rng.uniform(10, 40), rng.uniform(6, 15), rng.uniform(3.5, 25)
    yaw = np.arctan2(view_dir[1], view_dir[0]) + rng.uniform(-0.6, 0.6)
    axes = _yaw_axes(yaw)
    centre = centre_front + axes[:, 0] * depth / 2
    centre[2] = ground_z + height / 2
    material = materials.Material("facade", np.stack([_pick(rng, _WALLS), _pick(rng, _GLASS)]),
                                  materials.random_waves(rng, 4, 1.5), rng.uniform(1.6, 3.5))
    return raycast.Box(centre, axes, np.array([depth, width, height]) / 2, material)


def _tree(rng, position, ground_z):
    trunk_height = rng.uniform(1.8, 3.5)
    base = np.array([position[0], position[1], ground_z])
    trunk = raycast.Capsule(base, base + [0, 0, trunk_height], rng.uniform(0.1, 0.25),
                            _plain(rng, np.array([0.3, 0.22, 0.15])))
    radius = rng.uniform(1.2, 3.0)
    crown = raycast.Ellipsoid(base + [0, 0, trunk_height + 0.7 * radius], np.eye(3),
                              radius * rng.uniform(0.8, 1.2, 3),
                              materials.Material("pattern", np.stack([_pick(rng, _FOLIAGE),
                                                                      _pick(rng, _FOLIAGE)]),
                                                 materials.random_waves(rng, 5, 6.0)))
    return [trunk, crown]


def _car(rng, position, yaw, ground_z):
    size = np.array([rng.uniform(4.0, 5.0), rng.uniform(1.7, 2.0), rng.uniform(1.4, 1.8)])
    centre = np.array([position[0], position[1], ground_z + size[2] / 2])
    material = materials.Material("car", np.stack([_pick(rng, _CARS), _GLASS[0],
                                                   np.array([0.04, 0.04, 0.04])]),
                                  materials.random_waves(rng, 3, 3.0), size[2])
    return raycast.Box(centre, _yaw_axes(yaw), size / 2, material)


def _street_object(rng, position, ground_z):
    """A pole, a bin, a bush or a low wall at position (xy)."""
    base = np.array([position[0], position[1], ground_z])
    kind = rng.choice(["pole", "bin", "bush", "wall"])
    if kind == "pole":
        return raycast.Capsule(base, base + [0, 0, rng.uniform(2.5, 5.0)], rng.uniform(0.04, 0.14),
                               _plain(rng, _pick(rng, _WALLS[[2, 4]])))
    if kind == "bin":
        half = np.array([0.3, 0.3, 0.5]) * rng.uniform(0.7, 1.3, 3)
        return raycast.Box(base + [0, 0, half[2]], _yaw_axes(rng.uniform(0, np.pi)), half,
                           _plain(rng, _pick(rng, _CARS)))
    if kind == "bush":
        radii = np.array([0.6, 0.6, 0.5]) * rng.uniform(0.6, 1.5, 3)
        return raycast.Ellipsoid(base + [0, 0, 0.6 * radii[2]], np.eye(3), radii,
                                 materials.Material("pattern", np.stack([_pick(rng, _FOLIAGE),
                                                                         _pick(rng, _FOLIAGE)]),
                                                    materials.random_waves(rng, 5, 15.0)))
    half = np.array([rng.uniform(0.15, 0.3), rng.uniform(0.8, 2.0), rng.uniform(0.3, 0.6)])
    return raycast.Box(base + [0, 0, half[2]], _yaw_axes(rng.uniform(0, np.pi)), half,
                       _plain(rng, _pick(rng, _WALLS)))


def _person(rng, position, ground_z):
    subject = body.sample_subject(rng)
    posed = body.build_body(subject, body.sample_pose(rng))
    where = np.array([position[0], position[1], ground_z])
    return body.placed(posed, rng.uniform(-np.pi, np.pi), where).solids()


def _clear_of(position, radius, keep_out):
    """Whether a disc (position xy, radius) stays clear of every (centre xy, radius) disc."""
    return all(np.linalg.norm(position[:2] - c[:2]) > radius + r for c, r in keep_out)


def _blocks_view(solids, sensors, targets):
    """Whether any solid cuts a line of sight from a sensor [3] to a target [3]."""
    for sensor in sensors:
        offset = targets - sensor
        distance = np.linalg.norm(offset, axis=-1)
        directions = offset / distance[:, None]
        origins = np.broadcast_to(sensor, offset.shape)
        if any(np.any(s.intersect(origins, directions) < distance) for s in solids):
            return True
    return False


def _too_close(box, points, margin_m):
    """Whether any point [3] is within margin_m of the box (in its local frame)."""
    return any(np.all(np.abs(box.to_local(p[None])[0]) <= box.half_size_m + margin_m)
               for p in points)


def _seat(rng, person, ground_z):
    """A block under a sitting person's hips, its top at person.seat_height_m."""
    points = person.points
    hips = (points["left_hip"] + points["right_hip"]) / 2
    forward = points["nose"] - points["head_center"]
    axes = _yaw_axes(np.arctan2(forward[1], forward[0]))
    half = np.array([0.24, 0.3, (person.seat_height_m - ground_z) / 2])
    seat_centre = hips + axes[:, 0] * 0.06
    seat_centre[2] = ground_z + half[2]
    return raycast.Box(seat_centre, axes, half, _plain(rng, _pick(rng, _WALLS)))


def sample_scene(rng, people, sensors, ground_z, occluder_prob=0.25, clutter_prob=0.35,
                 ego_discs_m=()):
    """The scene around placed pedestrians (body.Body list, rig frame; the first is the one
    the scene is built for) seen from the sensors [k, 3] (the camera's centre first, then the
    LiDAR's): background objects are placed around the people's common centre, outside the ego
    vehicle's discs (x, y, radius; m) and never cut the lines of sight to any of them; an
    occluder (with occluder_prob) does, partly."""
    sensors = np.asarray(sensors)
    camera_centre = sensors[0]
    extents = [person.extent() for person in people]
    lo, hi = np.min([e[0] for e in extents], axis=0), np.max([e[1] for e in extents], axis=0)
    centre = (lo + hi) / 2
    to_person = centre - camera_centre
    to_person[2] = 0.0
    distance = np.linalg.norm(to_person)
    view_dir = to_person / distance
    side_dir = np.array([-view_dir[1], view_dir[0], 0.0])
    targets = np.concatenate([
        np.stack([p["head_center"], (p["left_hip"] + p["right_hip"]) / 2,
                  (p["left_ankle"] + p["right_ankle"]) / 2])
        for p in (person.points for person in people)])
    # The people, the camera, and the ego vehicle.
    centres = [(a + b) / 2 for a, b in extents]
    keep_out = [(c, np.linalg.norm(high[:2] - low[:2]) / 2 + 0.15)
                for c, (low, high) in zip(centres, extents)]
    keep_out += [(camera_centre, 1.5)] + [(np.array([x, y, 0.0]), radius)
                                          for x, y, radius in ego_discs_m]
    others = [_ground(rng, ground_z)]

    def add_background(solids):
        if not _blocks_view(solids, sensors, targets):
            others.extend(solids)

    for _ in range(rng.integers(1, 4)):
        building = _building(rng, centre, view_dir, ground_z)
        if not _too_close(building, np.concatenate([centres, sensors]), 2.0):
            add_background([building])
    for person in people:
        if person.seat_height_m is not None:
            others.append(_seat(rng, person, ground_z))

    def place(kind_radius, near_m, far_m, lateral_m, tries=6):
        for _ in range(tries):
            p = centre + view_dir * rng.uniform(near_m, far_m) + side_dir * rng.uniform(
                -lateral_m, lateral_m)
            if _clear_of(p, kind_radius, keep_out):
                keep_out.append((p, kind_radius))
                return p
        return None

    for _ in range(rng.integers(0, 3)):
        p = place(3.0, 4.0, 25.0, 12.0)
        if p is not None:
            add_background(_tree(rng, p, ground_z))
    for _ in range(rng.integers(0, 3)):
        p = place(2.6, -3.0, 12.0, 8.0)
        if p is not None:
            add_background([_car(rng, p, np.arctan2(side_dir[1], side_dir[0])
                                 + rng.normal(0, 0.2), ground_z)])
    if rng.random() < clutter_prob:
        p = place(0.5, -1.5, 1.5, 1.8)
        if p is not None:
            others.append(_street_object(rng, p, ground_z))
    if rng.random() < 0.3:
        p = place(0.6, 1.0, 12.0, 6.0)
        if p is not None:
            add_background(_person(rng, p, ground_z))
    occluder = []
    if rng.random() < occluder_prob:
        # Between the camera and the person, offset sideways so that it hides part of them.
        kind = rng.choice(["car", "street", "person"], p=[0.35, 0.4, 0.25])
        radius = {"car": 2.6, "street": 0.6, "person": 0.5}[kind]
        near, far = -(distance - 1.5 - radius), -(radius + 0.7)
        p = place(radius, near, far, 0.35 + 0.3 * radius) if near < far else None
        if p is not None:
            if kind == "car":
                occluder = [_car(rng, p, np.arctan2(side_dir[1], side_dir[0]), ground_z)]
            elif kind == "street":
                occluder = [_street_object(rng, p, ground_z)]
            else:
                occluder = _person(rng, p, ground_z)
    parts = [solid for person in people for solid in person.solids()]
    return Scene(parts + others + occluder, len(people[0].parts), len(parts), len(occluder),
                 ground_z, sample_lighting(rng))
