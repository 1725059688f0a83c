"""Surface appearance: procedural albedo textures for the solids of a synthetic scene.

Colours are RGB in [0, 1] (the renderer multiplies them by the light). A texture is a function
of the hit point, in the world frame (clothing, ground, foliage) or in the solid's local frame
(faces, facades, cars).
"""

import dataclasses

import numpy as np

KINDS = ("plain", "stripes", "pattern", "head", "facade", "car", "ground")


@dataclasses.dataclass
class Material:
    """kind: one of KINDS; colours [k, 3] (the first stands for the whole surface where one
    colour is needed, e.g. LiDAR reflectance); waves [n, 4]: spatial frequencies (rad/m) and
    phases of the noise; scale_m: the pattern's size: stripe period ("stripes"), window spacing
    ("facade"), box height ("car"), lane unit ("ground"), or the hairline's height on the unit
    sphere ("head"); axis [3]: stripes run across it, lane markings along it.

    Colours by kind: plain, stripes, pattern: 1-2 fabric colours; head: skin, hair; facade:
    wall, glass; car: body, glass, tyres; ground: asphalt, markings, sidewalk."""

    kind: str
    colours: np.ndarray
    waves: np.ndarray
    scale_m: float = 1.0
    axis: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"kind: expected one of {KINDS}, got {self.kind!r}")


def random_waves(rng, count, frequency_rad_per_m):
    """[count, 4] random noise waves with frequencies around frequency_rad_per_m."""
    direction = rng.normal(size=(count, 3))
    direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
    frequency = frequency_rad_per_m * np.exp(rng.uniform(-0.7, 0.7, size=(count, 1)))
    return np.concatenate([direction * frequency, rng.uniform(0, 2 * np.pi, (count, 1))], -1)


def noise(waves, points):
    """Smooth noise in about [-1, 1] at points [n, 3]: a sum of random plane waves."""
    phase = points @ waves[:, :3].T + waves[:, 3]
    return np.sin(phase).sum(axis=-1) / np.sqrt(len(waves))


def _mix(a, b, weight):
    return a + (b - a) * weight[:, None]


def _head(material, local):
    """Face skin in front, hair on the back and top (local: unit-sphere coordinates)."""
    skin, hair = material.colours[0], material.colours[1]
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    hair_line = material.scale_m  # height of the hairline on the face, unit-sphere units
    is_hair = (x < -0.15 + 0.5 * np.maximum(z, 0)) | (z > hair_line)
    colour = np.where(is_hair[:, None], hair, skin)
    eyes = (x > 0.75) & (np.abs(np.abs(y) - 0.33) < 0.11) & (np.abs(z - 0.22) < 0.07)
    mouth = (x > 0.8) & (np.abs(y) < 0.22) & (np.abs(z + 0.38) < 0.04)
    colour = np.where(eyes[:, None], 0.05, colour)
    return np.where(mouth[:, None], skin * 0.55, colour)


def _facade(material, local):
    """Wall with a grid of windows on the vertical faces (local: metres from the box centre)."""
    wall, glass = material.colours[0], material.colours[1]
    along = np.where(np.abs(local[:, 0]) > np.abs(local[:, 1]), local[:, 1], local[:, 0])
    u = np.mod(along / material.scale_m, 1.0)
    v = np.mod(local[:, 2] / (1.2 * material.scale_m), 1.0)
    window = (np.abs(u - 0.5) < 0.28) & (np.abs(v - 0.55) < 0.3)
    return np.where(window[:, None], glass, wall)


def _car(material, local):
    """Body colour, a band of dark windows above, dark wheels below (local: metres)."""
    body, glass, tyre = material.colours[0], material.colours[1], material.colours[2]
    height = material.scale_m
    z = local[:, 2] / (height / 2)
    colour = np.where((z > 0.25)[:, None], glass, body)
    return np.where((z < -0.6)[:, None], tyre, colour)


def _ground(material, points):
    """Asphalt with lane markings along axis; sidewalk beyond a kerb line."""
    asphalt, marking, sidewalk = material.colours[0], material.colours[1], material.colours[2]
    across = points[:, :2] @ np.array([-material.axis[1], material.axis[0]])
    along = points[:, :2] @ material.axis[:2]
    lane = np.mod(across, material.scale_m * 3.5)
    dashes = np.mod(along, material.scale_m * 9.0) < material.scale_m * 3.0
    is_marking = (lane < 0.12) & dashes
    colour = np.where(is_marking[:, None], marking, asphalt)
    return np.where((across > material.scale_m * 7.0)[:, None], sidewalk, colour)


def albedo(material, points, local=None):
    """Albedo [n, 3] of material at world points [n, 3]; local [n, 3] for local-frame kinds."""
    grain = noise(material.waves, points)
    kind = material.kind
    if kind == "plain":
        colour = np.broadcast_to(material.colours[0], points.shape)
    elif kind == "stripes":
        phase = np.mod(points @ material.axis / material.scale_m, 1.0)
        colour = np.where((phase < 0.5)[:, None], material.colours[0], material.colours[1])
    elif kind == "pattern":
        colour = _mix(material.colours[0], material.colours[1], (grain > 0.2).astype(float))
    elif kind == "head":
        colour = _head(material, local)
    elif kind == "facade":
        colour = _facade(material, local)
    elif kind == "car":
        colour = _car(material, local)
    else:
        colour = _ground(material, points)
    shade = 1.0 + 0.12 * grain if kind != "pattern" else 1.0 + 0.05 * grain
    return np.clip(colour * shade[:, None], 0.0, 1.0)
