"""Ray casting against analytic solids: capsules, ellipsoids, oriented boxes, a horizontal plane.

Every solid carries a `material` (any object; the renderer reads it) and answers
`intersect(origins [n, 3], directions [n, 3] unit) -> distance_m [n]` (np.inf on a miss; only
hits in front of the origin count), `normal(points [n, 3]) -> [n, 3]` (unit, outward) and
`bounding_sphere() -> (centre [3], radius_m)` (None for unbounded solids).

`first_hit` casts bundles of rays. Rays come in tiles ([T, M] rays, e.g. 8 x 8 pixel blocks of
an image): each solid is tested only against the tiles whose bounding cone meets the solid's
bounding sphere, which keeps a camera render at a few milliseconds.
"""

import dataclasses

import numpy as np

_EPS_M = 1e-6


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _nearest_positive(*candidates):
    """Elementwise smallest candidate > _EPS_M, np.inf when there is none."""
    best = np.full(np.shape(candidates[0]), np.inf)
    for t in candidates:
        t = np.where(np.isfinite(t) & (t > _EPS_M), t, np.inf)
        best = np.minimum(best, t)
    return best


@dataclasses.dataclass
class Capsule:
    """Points within radius_m of the segment a -> b (m)."""

    a: np.ndarray
    b: np.ndarray
    radius_m: float
    material: object

    def bounding_sphere(self):
        return (self.a + self.b) / 2, np.linalg.norm(self.b - self.a) / 2 + self.radius_m

    def intersect(self, origins, directions):
        # Infinite cylinder first, then the two end spheres (Inigo Quilez's formulation).
        ba = self.b - self.a
        oa = origins - self.a
        baba = ba @ ba
        bard = directions @ ba
        baoa = oa @ ba
        rdoa = _dot(directions, oa)
        oaoa = _dot(oa, oa)
        k2 = baba - bard * bard
        k1 = baba * rdoa - baoa * bard
        k0 = baba * oaoa - baoa * baoa - self.radius_m**2 * baba
        h = k1 * k1 - k2 * k0
        hit = h >= 0
        sqrt_h = np.sqrt(np.where(hit, h, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            t_side = (-k1 - sqrt_h) / k2
        # Rays parallel to the axis meet only the end sphere on their own side.
        y = np.where(k2 > _EPS_M, baoa + t_side * bard, baoa)
        on_side = hit & (k2 > _EPS_M) & (y > 0) & (y < baba)
        cap_oc = np.where((y <= 0)[:, None], oa, origins - self.b)
        cap_b = _dot(directions, cap_oc)
        cap_h = cap_b * cap_b - (_dot(cap_oc, cap_oc) - self.radius_m**2)
        t_cap = np.where(hit & (cap_h > 0), -cap_b - np.sqrt(np.maximum(cap_h, 0.0)), np.inf)
        return _nearest_positive(np.where(on_side, t_side, t_cap))

    def normal(self, points):
        ba = self.b - self.a
        s = np.clip(((points - self.a) @ ba) / (ba @ ba), 0.0, 1.0)
        offset = points - (self.a + s[:, None] * ba)
        return offset / np.maximum(np.linalg.norm(offset, axis=-1, keepdims=True), _EPS_M)


@dataclasses.dataclass
class Ellipsoid:
    """centre [3] (m), axes [3, 3] (columns: the local x, y, z axes), radii_m [3]."""

    centre: np.ndarray
    axes: np.ndarray
    radii_m: np.ndarray
    material: object

    def bounding_sphere(self):
        return self.centre, float(np.max(self.radii_m))

    def to_local(self, points):
        """Points [n, 3] -> local coordinates scaled by the radii (the unit sphere's)."""
        return ((points - self.centre) @ self.axes) / self.radii_m

    def intersect(self, origins, directions):
        o = ((origins - self.centre) @ self.axes) / self.radii_m
        d = (directions @ self.axes) / self.radii_m
        a = _dot(d, d)
        b = _dot(o, d)
        c = _dot(o, o) - 1.0
        h = b * b - a * c
        t = np.where(h >= 0, (-b - np.sqrt(np.maximum(h, 0.0))) / a, np.inf)
        return _nearest_positive(t)

    def normal(self, points):
        gradient = (self.to_local(points) / self.radii_m) @ self.axes.T
        return gradient / np.linalg.norm(gradient, axis=-1, keepdims=True)


@dataclasses.dataclass
class Box:
    """centre [3] (m), axes [3, 3] (columns: the local x, y, z axes), half_size_m [3]."""

    centre: np.ndarray
    axes: np.ndarray
    half_size_m: np.ndarray
    material: object

    def bounding_sphere(self):
        return self.centre, float(np.linalg.norm(self.half_size_m))

    def to_local(self, points):
        """Points [n, 3] -> local coordinates in metres (origin at the centre)."""
        return (points - self.centre) @ self.axes

    def intersect(self, origins, directions):
        o = self.to_local(origins)
        d = directions @ self.axes
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t1 = (-self.half_size_m - o) * inv
            t2 = (self.half_size_m - o) * inv
        # Rays parallel to a slab: inside it for every t, or never.
        inside = np.abs(o) <= self.half_size_m
        t_near = np.where(d == 0, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
        t_far = np.where(d == 0, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
        t_enter = t_near.max(axis=-1)
        t_exit = t_far.min(axis=-1)
        hit = (t_enter <= t_exit) & (t_exit > _EPS_M)
        return _nearest_positive(np.where(hit, t_enter, np.inf))

    def normal(self, points):
        local = self.to_local(points) / self.half_size_m
        face = np.argmax(np.abs(local), axis=-1)
        normal_local = np.zeros_like(local)
        rows = np.arange(len(local))
        normal_local[rows, face] = np.sign(local[rows, face])
        return normal_local @ self.axes.T


@dataclasses.dataclass
class GroundPlane:
    """The horizontal plane z = height_m, seen from above."""

    height_m: float
    material: object

    def bounding_sphere(self):
        return None

    def intersect(self, origins, directions):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.height_m - origins[:, 2]) / directions[:, 2]
        return _nearest_positive(np.where(directions[:, 2] < 0, t, np.inf))

    def normal(self, points):
        return np.broadcast_to(np.array([0.0, 0.0, 1.0]), points.shape)


def _tile_cones(origins, directions):
    """Bounding cones of ray tiles [T, M, 3]: apex [T, 3], axis [T, 3], half-angle [T] (rad),
    origin spread [T] (m)."""
    apex = origins.mean(axis=1)
    spread = np.linalg.norm(origins - apex[:, None], axis=-1).max(axis=1)
    axis = directions.mean(axis=1)
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    cos_angle = np.clip(_dot(directions, axis[:, None]), -1.0, 1.0)
    return apex, axis, np.arccos(cos_angle.min(axis=1)), spread


def _tiles_near(sphere, cones):
    """Boolean [T]: the tiles whose cone can meet the sphere (centre, radius)."""
    apex, axis, half_angle, spread = cones
    centre, radius = sphere
    to_centre = centre - apex
    distance = np.linalg.norm(to_centre, axis=-1)
    reach = radius + spread
    inside = distance <= reach
    safe = np.where(inside, 1.0, distance)
    angle = np.arccos(np.clip(_dot(to_centre, axis) / safe, -1.0, 1.0))
    margin = np.arcsin(np.clip(reach / safe, 0.0, 1.0))
    return inside | (angle <= half_angle + margin)


def first_hit(solids, origins, directions):
    """Nearest hit of each ray among solids.

    origins, directions: [T, M, 3] tiles of rays (directions unit length).
    Returns distance_m [T, M] (np.inf on a miss) and solid index [T, M] (-1 on a miss).
    """
    num_tiles, per_tile = origins.shape[:2]
    distance = np.full((num_tiles, per_tile), np.inf)
    index = np.full((num_tiles, per_tile), -1)
    cones = _tile_cones(origins, directions)
    for k, solid in enumerate(solids):
        sphere = solid.bounding_sphere()
        tiles = np.arange(num_tiles) if sphere is None else np.flatnonzero(_tiles_near(sphere, cones))
        if not len(tiles):
            continue
        t = solid.intersect(origins[tiles].reshape(-1, 3), directions[tiles].reshape(-1, 3))
        t = t.reshape(len(tiles), per_tile)
        closer = t < distance[tiles]
        distance[tiles] = np.where(closer, t, distance[tiles])
        index[tiles] = np.where(closer, k, index[tiles])
    return distance, index


def hit_normals(solids, index, points):
    """Unit normals [n, 3] at points [n, 3] on the solids index [n] (-1: zeros)."""
    normals = np.zeros_like(points)
    for k in np.unique(index[index >= 0]):
        rows = index == k
        normals[rows] = solids[k].normal(points[rows])
    return normals
