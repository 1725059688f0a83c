"""Camera rendering of a crop by ray casting its pixels, and the keypoint occlusion test.

Ray casting rather than splatting surface samples: every crop pixel gets its exact Waymo ray
(real distortion, rolling shutter with ego motion; `camera_rays.pixel_rays`), so silhouettes,
depth order, the ground and the background come out exact and hole-free, and the cost is set
by the number of pixels (capped by the caller), not by surface area. Tile culling in
`raycast.first_hit` tests each solid only against the 8 x 8 pixel tiles it can reach.

Shading: albedo x (sky ambient + sun Lambert, with the shadow the pedestrian casts on the ground
and on objects nearby), sky gradient where nothing is hit, haze with distance; then
exposure, white balance, defocus blur and sensor noise.
"""

import io

import numpy as np
from PIL import Image
from scipy import ndimage

from hum3dil_tf.data.synthetic import camera_rays, materials, raycast

_TILE = 8
_SHADOW_OFFSET_M = 2e-3


def unit_rays(u_px, v_px, calibration, metadata):
    """Rays through pixels [...]: origins [..., 3], unit directions [..., 3] (vehicle frame)
    and the camera depth per metre along each ray [...]."""
    origins, directions = camera_rays.pixel_rays(u_px, v_px, calibration, metadata)
    depth_per_m = 1.0 / np.linalg.norm(directions, axis=-1)
    return origins, directions * depth_per_m[..., None], depth_per_m


def _albedo(solids, index, points):
    colour = np.zeros_like(points)
    for k, rows in raycast.grouped(index):
        solid = solids[k]
        local = solid.to_local(points[rows]) if hasattr(solid, "to_local") else None
        colour[rows] = materials.albedo(solid.material, points[rows], local)
    return colour


def _sky(lighting, directions):
    up = np.clip(directions[:, 2], 0.0, 1.0) ** 0.6
    return lighting.sky_horizon_rgb + up[:, None] * (lighting.sky_zenith_rgb
                                                     - lighting.sky_horizon_rgb)


def _in_shadow(casters, points, normals, sun):
    """Boolean [n]: whether casters block the sun from points [n, 3] (normals [n, 3]).

    Only the pedestrian and their props cast shadows, on the rest of the scene. Rays that
    miss the casters' common bounding sphere are settled at once; the rest are cast in groups
    of 64 consecutive (so nearby) pixels."""
    spheres = np.array([c.sphere for c in casters])
    centre = spheres[:, :3].mean(axis=0)
    radius = np.max(np.linalg.norm(spheres[:, :3] - centre, axis=-1) + spheres[:, 3])
    to_centre = centre - points
    along = to_centre @ sun
    miss = (along < -radius) | (np.einsum("ij,ij->i", to_centre, to_centre) - along**2 > radius**2)
    rows = np.flatnonzero(~miss)
    shadowed = np.zeros(len(points), bool)
    if len(rows):
        groups = -(-len(rows) // 64)
        grouped_rows = np.resize(rows, groups * 64).reshape(groups, 64)
        origins = points[grouped_rows] + _SHADOW_OFFSET_M * normals[grouped_rows]
        blocked, _ = raycast.first_hit(casters, origins, np.broadcast_to(sun, origins.shape))
        shadowed[grouped_rows[np.isfinite(blocked)]] = True
    return shadowed


def _shade(scene, origins, directions):
    """Colour [T, M, 3] seen along tiled unit rays."""
    lighting = scene.lighting
    distance, index = raycast.first_hit(scene.solids, origins, directions)
    shape = distance.shape
    distance, index = distance.reshape(-1), index.reshape(-1)
    flat_dirs = directions.reshape(-1, 3)
    hit = np.isfinite(distance)
    points = origins.reshape(-1, 3) + np.where(hit, distance, 0.0)[:, None] * flat_dirs
    normals = raycast.hit_normals(scene.solids, index, points)
    albedo = _albedo(scene.solids, index, points)

    sun = lighting.sun_direction
    lambert = np.clip(normals @ sun, 0.0, 1.0)
    lit = np.flatnonzero(hit & (lambert > 0) & (index >= scene.num_person_solids))
    shadowed = _in_shadow(scene.solids[:scene.num_person_solids], points[lit], normals[lit], sun)
    lambert[lit[shadowed]] = 0.0
    light = (lighting.ambient_rgb * (0.65 + 0.35 * normals[:, 2:3])
             + lighting.sun_rgb * lambert[:, None])
    colour = albedo * light
    haze = 1.0 - np.exp(-np.where(hit, distance, 0.0) / lighting.haze_m)
    colour = colour + haze[:, None] * (lighting.sky_horizon_rgb - colour)
    colour = np.where(hit[:, None], colour, _sky(lighting, flat_dirs))
    return colour.reshape(*shape, 3)


def render_crop(scene, calibration, metadata, crop_box, size_px, rng, supersample=1):
    """RGB uint8 [height, width, 3] of the crop crop_box [4] (full-image px, x_min, y_min,
    x_max, y_max) rendered at size_px (width, height), supersample^2 rays a pixel."""
    width, height = size_px
    x_min, y_min, x_max, y_max = crop_box
    k = supersample
    u = x_min + (np.arange(width * k) + 0.5) * (x_max - x_min) / (width * k)
    v = y_min + (np.arange(height * k) + 0.5) * (y_max - y_min) / (height * k)
    u_px, v_px = np.meshgrid(u, v)
    origins, directions, _ = unit_rays(u_px, v_px, calibration, metadata)
    colour = raycast.from_tiles(
        _shade(scene, raycast.to_tiles(origins, _TILE, _TILE),
               raycast.to_tiles(directions, _TILE, _TILE)),
        height * k, width * k, _TILE, _TILE)
    if k > 1:
        colour = colour.reshape(height, k, width, k, 3).mean(axis=(1, 3))
    return _camera_response(colour, rng)


def _camera_response(colour, rng):
    """Auto exposure, white balance error, gamma, defocus blur and sensor noise -> uint8."""
    # Auto exposure towards a random mean level, a white balance error, a gamma.
    target = rng.uniform(0.3, 0.55)
    gain = np.clip(target / max(colour.mean(), 1e-3), 0.6, 3.0) * np.exp(rng.normal(0, 0.05, 3))
    image = np.clip(colour * gain, 0.0, 1.0) ** (1 / rng.uniform(1.0, 1.25))
    sigma = rng.uniform(0.0, 1.0) ** 2 * 1.4
    if sigma > 0.2:
        image = ndimage.gaussian_filter(image, (sigma, sigma, 0))
    image = image + rng.normal(0, rng.uniform(0.003, 0.02), image.shape)
    return (np.clip(image, 0.0, 1.0) * 255 + 0.5).astype(np.uint8)


def encode_jpeg(image, quality):
    """JPEG bytes of an RGB uint8 image."""
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="JPEG", quality=int(quality))
    return buffer.getvalue()
