"""Ray casting against analytic solids: capsules, ellipsoids, oriented boxes, a horizontal plane.

Every solid carries a `material` (any object; the renderer reads it) and a bounding `sphere`
[4] (centre, radius_m; None when unbounded), and answers
`intersect(origins [n, 3], directions [n, 3] unit) -> distance_m [n]` (np.inf on a miss; only
hits in front of the origin count) and `normal(points [n, 3]) -> [n, 3]` (unit, outward).
Bounded solids also give `extent()`, `support_points(directions)` and
`moved(rotation, translation)`; ellipsoids and boxes map points `to_local` for textures.

`first_hit` casts bundles of rays. Rays come in tiles ([T, M] rays, e.g. 8 x 8 pixel blocks of
an image): each solid is tested only against the tiles whose bounding cone meets the solid's
bounding sphere, which keeps a camera render at a few milliseconds.
"""

import dataclasses

import numpy as np

_EPS_M = 1e-6


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def _in_front(t):
    """t where it is a finite distance > _EPS_M, else np.inf."""
    return np.where(np.isfinite(t) & (t > _EPS_M), t, np.inf)


@dataclasses.dataclass
class Capsule:
    """Points within radius_m of the segment a -> b (m)."""

    a: np.ndarray
    b: np.ndarray
    radius_m: float
    material: object

    def __post_init__(self):
        self.sphere = np.array([*(self.a + self.b) / 2,
                                np.linalg.norm(self.b - self.a) / 2 + self.radius_m])

    def intersect(self, origins, directions):
        # Infinite cylinder first, then the end sphere on the hit's side (Inigo Quilez's
        # formulation); only rays that meet the infinite cylinder go past the first test.
        ba = self.b - self.a
        baba = ba @ ba
        oa = origins - self.a
        bard = directions @ ba
        baoa = oa @ ba
        k2 = baba - bard * bard
        k1 = baba * _dot(directions, oa) - baoa * bard
        k0 = baba * _dot(oa, oa) - baoa * baoa - self.radius_m**2 * baba
        h = k1 * k1 - k2 * k0
        t = np.full(len(origins), np.inf)
        rows = np.flatnonzero(h >= 0)
        if not len(rows):
            return t
        k2, k1, bard, baoa = k2[rows], k1[rows], bard[rows], baoa[rows]
        # Rays parallel to the axis meet only the end sphere on their own side.
        parallel = k2 <= _EPS_M
        t_side = (-k1 - np.sqrt(h[rows])) / np.where(parallel, 1.0, k2)
        y = np.where(parallel, baoa, baoa + t_side * bard)
        on_side = ~parallel & (y > 0) & (y < baba)
        cap_oc = np.where((y <= 0)[:, None], oa[rows], origins[rows] - self.b)
        cap_b = _dot(directions[rows], cap_oc)
        cap_h = cap_b * cap_b - (_dot(cap_oc, cap_oc) - self.radius_m**2)
        t_cap = np.where(cap_h > 0, -cap_b - np.sqrt(np.maximum(cap_h, 0.0)), np.inf)
        t[rows] = np.where(on_side, t_side, t_cap)
        return _in_front(t)

    def moved(self, rotation, translation):
        """The capsule after x -> rotation @ x + translation."""
        return dataclasses.replace(
            self, a=rotation @ self.a + translation, b=rotation @ self.b + translation)

    def extent(self):
        """Axis-aligned bounds (lo [3], hi [3]) in the current frame."""
        r = self.radius_m
        return np.minimum(self.a, self.b) - r, np.maximum(self.a, self.b) + r

    def support_points(self, directions):
        """Points of the surface farthest along each unit direction [k, 3] (both ends)."""
        offsets = self.radius_m * directions
        return np.concatenate([self.a + offsets, self.b + offsets])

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

    def __post_init__(self):
        self.sphere = np.array([*self.centre, np.max(self.radii_m)])

    def moved(self, rotation, translation):
        """The ellipsoid after x -> rotation @ x + translation."""
        return dataclasses.replace(
            self, centre=rotation @ self.centre + translation, axes=rotation @ self.axes)

    def extent(self):
        """Axis-aligned bounds (lo [3], hi [3]) in the current frame."""
        half = np.sqrt(((self.axes * self.radii_m) ** 2).sum(axis=1))
        return self.centre - half, self.centre + half

    def support_points(self, directions):
        """Points of the surface farthest along each unit direction [k, 3]."""
        shape = (self.axes * self.radii_m**2) @ self.axes.T
        stretched = directions @ shape
        return self.centre + stretched / np.sqrt(_dot(stretched, directions))[:, None]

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
        return _in_front(t)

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

    def __post_init__(self):
        self.sphere = np.array([*self.centre, np.linalg.norm(self.half_size_m)])

    def moved(self, rotation, translation):
        """The box after x -> rotation @ x + translation."""
        return dataclasses.replace(
            self, centre=rotation @ self.centre + translation, axes=rotation @ self.axes)

    def extent(self):
        """Axis-aligned bounds (lo [3], hi [3]) in the current frame."""
        half = (np.abs(self.axes) * self.half_size_m).sum(axis=1)
        return self.centre - half, self.centre + half

    def support_points(self, directions):
        """The 8 corners (they contain the farthest point along any direction)."""
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        return self.centre + (signs * self.half_size_m) @ self.axes.T

    def to_local(self, points):
        """Points [n, 3] -> local coordinates in metres (origin at the centre)."""
        return (points - self.centre) @ self.axes

    def intersect(self, origins, directions):
        # Slabs; a ray parallel to a slab gets -inf/+inf bounds inside it and a miss outside
        # (fmin/fmax skip the NaN of a ray starting exactly on a face).
        o = self.to_local(origins)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / (directions @ self.axes)
            t1 = (-self.half_size_m - o) * inv
            t2 = (self.half_size_m - o) * inv
        t_enter = np.fmax.reduce(np.fmin(t1, t2), axis=-1)
        t_exit = np.fmin.reduce(np.fmax(t1, t2), axis=-1)
        hit = (t_enter <= t_exit) & (t_enter > _EPS_M)
        return np.where(hit, t_enter, np.inf)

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
    sphere = None

    def intersect(self, origins, directions):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.height_m - origins[:, 2]) / directions[:, 2]
        return _in_front(np.where(directions[:, 2] < 0, t, np.inf))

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


def _near_tiles(spheres, cones):
    """[S, T] booleans: whether tile t's cone can meet sphere s; spheres [S, 4] (centre,
    radius). Also the distance [S, T] from each tile's apex to the near side of each sphere."""
    apex, axis, half_angle, spread = cones
    to_centre = spheres[:, None, :3] - apex
    distance = np.linalg.norm(to_centre, axis=-1)
    reach = spheres[:, 3:] + spread
    inside = distance <= reach
    safe = np.where(inside, 1.0, distance)
    angle = np.arccos(np.clip(_dot(to_centre, axis) / safe, -1.0, 1.0))
    margin = np.arcsin(np.clip(reach / safe, 0.0, 1.0))
    return inside | (angle <= half_angle + margin), distance - reach


def first_hit(solids, origins, directions):
    """Nearest hit of each ray among solids.

    origins, directions: [T, M, 3] tiles of rays (directions unit length).
    Returns distance_m [T, M] (np.inf on a miss) and solid index [T, M] (-1 on a miss).
    Solids are visited nearest first, and a solid is skipped on tiles whose rays all hit
    something nearer than it.
    """
    num_tiles, per_tile = origins.shape[:2]
    distance = np.full((num_tiles, per_tile), np.inf)
    index = np.full((num_tiles, per_tile), -1)
    cones = _tile_cones(origins, directions)
    bounded = [k for k, solid in enumerate(solids) if solid.sphere is not None]
    near, near_m = _near_tiles(np.array([solids[k].sphere for k in bounded]).reshape(-1, 4), cones)
    nearest = np.where(near, near_m, np.inf).min(axis=1, initial=np.inf)
    candidates = {k: (near[i], near_m[i], nearest[i])
                  for i, k in enumerate(bounded) if np.isfinite(nearest[i])}
    order = [k for k, solid in enumerate(solids) if solid.sphere is None]
    order += sorted(candidates, key=lambda k: candidates[k][2])
    farthest = np.full(num_tiles, np.inf)  # per tile, the farthest current hit
    for k in order:
        if k in candidates:
            tiles = np.flatnonzero(candidates[k][0] & (farthest > candidates[k][1]))
        else:
            tiles = np.arange(num_tiles)
        if not len(tiles):
            continue
        t = solids[k].intersect(origins[tiles].reshape(-1, 3), directions[tiles].reshape(-1, 3))
        t = t.reshape(len(tiles), per_tile)
        closer = t < distance[tiles]
        distance[tiles] = np.where(closer, t, distance[tiles])
        index[tiles] = np.where(closer, k, index[tiles])
        farthest[tiles] = distance[tiles].max(axis=1)
    return distance, index


def grouped(index):
    """(k, rows) for each solid index k >= 0 in index [n]: rows are where index == k."""
    order = np.argsort(index, kind="stable")
    values, starts = np.unique(index[order], return_index=True)
    for k, rows in zip(values, np.split(order, starts[1:])):
        if k >= 0:
            yield k, rows


def hit_normals(solids, index, points):
    """Unit normals [n, 3] at points [n, 3] on the solids index [n] (-1: zeros)."""
    normals = np.zeros_like(points)
    for k, rows in grouped(index):
        normals[rows] = solids[k].normal(points[rows])
    return normals


def to_tiles(grid, tile_h, tile_w):
    """[H, W, ...] -> [T, tile_h * tile_w, ...] row-major tiles (edges padded by repetition)."""
    h, w = grid.shape[:2]
    rows, cols = -(-h // tile_h), -(-w // tile_w)
    pad = [(0, rows * tile_h - h), (0, cols * tile_w - w)] + [(0, 0)] * (grid.ndim - 2)
    padded = np.pad(grid, pad, mode="edge")
    tiled = padded.reshape(rows, tile_h, cols, tile_w, *grid.shape[2:]).swapaxes(1, 2)
    return tiled.reshape(rows * cols, tile_h * tile_w, *grid.shape[2:])


def from_tiles(tiled, h, w, tile_h, tile_w):
    """Inverse of to_tiles: [T, tile_h * tile_w, ...] -> [h, w, ...]."""
    rows, cols = -(-h // tile_h), -(-w // tile_w)
    grid = tiled.reshape(rows, cols, tile_h, tile_w, *tiled.shape[2:]).swapaxes(1, 2)
    return grid.reshape(rows * tile_h, cols * tile_w, *tiled.shape[2:])[:h, :w]
