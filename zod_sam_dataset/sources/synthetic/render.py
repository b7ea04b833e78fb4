"""Camera rendering of a synthetic scene: image and exact per-pixel object index from the same rays.

For every object the envelope's edges are projected with ``cv2.fisheye.projectPoints`` to find a pixel
region of interest; the region's pixel rays (un-projected once per rig with
``cv2.fisheye.undistortPoints``) are intersected with the object's boxes, and a z-buffer over the ground
and all objects keeps the nearest hit per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .raycast import Box, face_normals, intersect_box_faces, intersect_ground
from .sensors import SensorRig, project_to_image
from .world import MARKING, ROAD, SIDEWALK, VERGE, Scene, WorldObject, ground_material

_MAX_GROUND_DISTANCE = 400.0
_MAX_VIEW_ANGLE = np.deg2rad(88.0)  # beyond it the fisheye polynomial is not used for regions of interest
_ROI_MARGIN = 2  # pixels around the projected envelope
_HEADLIGHT_REACH_M = 25.0
_SKY_CODE = 4  # pixel code of the sky in the colour table (after the four ground materials)


@dataclass(frozen=True)
class CameraRender:
    """Output of :func:`render_camera`.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        instances: (H, W) uint16, 0 for ground and sky, k for ``scene.objects[k - 1]``.
        full_pixels: (K,) int64 pixels each object would cover without occluders (inside the image).
        extents: (K, 4) float64 unclipped [x1, y1, x2, y2] of each object's projected envelope, NaN
            where the object is not (fully) in front of the camera.
    """

    image: np.ndarray
    instances: np.ndarray
    full_pixels: np.ndarray
    extents: np.ndarray


@dataclass(frozen=True)
class _Look:
    """How a condition looks: light levels, colours and sensor noise."""

    brightness: float
    headlights: float  # extra light near the ego, decaying with distance
    sky_horizon: tuple[float, float, float]
    sky_zenith: tuple[float, float, float]
    haze: tuple[float, float, float]
    visibility_m: float
    ground: dict[int, tuple[float, float, float]]
    noise: float


_DRY = {ROAD: (0.30, 0.30, 0.32), MARKING: (0.85, 0.85, 0.82), SIDEWALK: (0.55, 0.54, 0.52), VERGE: (0.25, 0.38, 0.16)}
_WET = {ROAD: (0.17, 0.17, 0.19), MARKING: (0.65, 0.65, 0.64), SIDEWALK: (0.38, 0.38, 0.38), VERGE: (0.18, 0.28, 0.13)}
_SNOWY = {ROAD: (0.52, 0.52, 0.55), MARKING: (0.70, 0.70, 0.72), SIDEWALK: (0.88, 0.88, 0.90), VERGE: (0.93, 0.93, 0.95)}


def _look(scene: Scene) -> _Look:
    night = scene.time_of_day == "night"
    twilight = scene.time_of_day == "twilight"
    weather = scene.scraped_weather
    ground = _SNOWY if scene.condition == "snow" else (_WET if "rain" in weather else _DRY)
    visibility = {"fog": 70.0, "rain": 180.0, "snow": 140.0}.get(weather, 900.0)
    if night:
        dark = ((0.05, 0.05, 0.08), (0.01, 0.01, 0.03), (0.04, 0.04, 0.06))
        return _Look(0.10, 0.85, *dark, min(visibility, 250.0), ground, 0.035)
    if twilight:
        return _Look(0.45, 0.25, (0.75, 0.45, 0.35), (0.20, 0.25, 0.45), (0.45, 0.40, 0.42), visibility, ground, 0.02)
    overcast = weather in ("rain", "snow", "cloudy", "fog")
    horizon, zenith = ((0.72, 0.74, 0.76), (0.55, 0.57, 0.60)) if overcast else ((0.78, 0.85, 0.95), (0.30, 0.50, 0.85))
    return _Look(0.8 if overcast else 1.0, 0.0, horizon, zenith, horizon, visibility, ground, 0.012)


def _project_box(box: Box, rig: SensorRig, world_to_camera: np.ndarray) -> np.ndarray | None:
    """Unclipped pixel extent [u1, v1, u2, v2] of a box's projected edges; None when behind the camera,
    all NaN when part of it is beyond the projection's usable angle (its region is then the whole image)."""
    samples = box.edge_samples() @ world_to_camera[:3, :3].T + world_to_camera[:3, 3]
    if (samples[:, 2] <= 0).all():
        return None
    angle = np.arctan2(np.hypot(samples[:, 0], samples[:, 1]), samples[:, 2])
    if (angle >= _MAX_VIEW_ANGLE).any():
        return np.full(4, np.nan)
    uv = project_to_image(samples, rig)
    return np.concatenate([uv.min(axis=0), uv.max(axis=0)])


def _pixel_window(extent: np.ndarray, size: tuple[int, int]) -> tuple[int, int, int, int] | None:
    """Integer (v0, v1, u0, u1) pixel window covering ``extent`` plus a margin, clipped; None if empty."""
    width, height = size
    if np.isnan(extent).any():
        return 0, height, 0, width
    u0, v0 = np.maximum(np.floor(extent[:2]).astype(int) - _ROI_MARGIN, 0)
    u1, v1 = np.minimum(np.ceil(extent[2:]).astype(int) + _ROI_MARGIN, (width, height))
    return (int(v0), int(v1), int(u0), int(u1)) if u0 < u1 and v0 < v1 else None


def _trace_object(
    obj: WorldObject, origin: np.ndarray, directions: np.ndarray, rig: SensorRig, world_to_camera: np.ndarray, first_part: int
) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray, np.ndarray] | None:
    """Nearest hit of the object's parts inside its pixel window.

    Returns:
        None when no part can be seen, else (window (v0, v1, u0, u1), distance (h, w) float32 with inf
        for misses, global part index (h, w) int32, entry face (h, w) int8).
    """
    part_extents = [_project_box(part, rig, world_to_camera) for part in obj.parts]
    windows = [None if extent is None else _pixel_window(extent, rig.image_size) for extent in part_extents]
    boxes = np.array([w for w in windows if w is not None])
    if len(boxes) == 0:
        return None
    v0, u0 = boxes[:, 0].min(), boxes[:, 2].min()
    v1, u1 = boxes[:, 1].max(), boxes[:, 3].max()
    distance = np.full((v1 - v0, u1 - u0), np.inf, dtype=np.float32)
    part_index = np.zeros(distance.shape, dtype=np.int32)
    face = np.zeros(distance.shape, dtype=np.int8)
    for offset, (part, window) in enumerate(zip(obj.parts, windows)):
        if window is None:
            continue
        pv0, pv1, pu0, pu1 = window
        rays = directions[pv0:pv1, pu0:pu1].reshape(-1, 3)
        hit_distance, hit_face = intersect_box_faces(origin, rays, part)
        local = (slice(pv0 - v0, pv1 - v0), slice(pu0 - u0, pu1 - u0))
        hit_distance, hit_face = hit_distance.reshape(pv1 - pv0, pu1 - pu0), hit_face.reshape(pv1 - pv0, pu1 - pu0)
        closer = hit_distance < distance[local]
        distance[local][closer] = hit_distance[closer]
        part_index[local][closer] = first_part + offset
        face[local][closer] = hit_face[closer]
    return (int(v0), int(v1), int(u0), int(u1)), distance, part_index, face


def render_camera(scene: Scene, rig: SensorRig, rays: np.ndarray, rng: np.random.Generator) -> CameraRender:
    """Render the key camera image of ``scene`` with its exact object index map.

    Args:
        scene: the world (its frame is the ego frame at the key time).
        rig: the sensor rig; the camera pose is ``rig.camera_to_ego``.
        rays: (H, W, 3) float32 pixel rays in the ego frame (:func:`sensors.pixel_rays`, computed once per rig).
        rng: source of the sensor noise.
    """
    height, width = rays.shape[:2]
    origin = rig.camera_to_ego[:3, 3]
    world_to_camera = np.linalg.inv(rig.camera_to_ego)
    depth = intersect_ground(origin, rays, _MAX_GROUND_DISTANCE)
    instances = np.zeros((height, width), dtype=np.uint16)
    part_map = np.zeros((height, width), dtype=np.int32)
    face_map = np.zeros((height, width), dtype=np.int8)
    count = len(scene.objects)
    full_pixels, extents = np.zeros(count, dtype=np.int64), np.full((count, 4), np.nan)
    first_part = 1
    for index, obj in enumerate(scene.objects):
        envelope_extent = _project_box(obj.envelope, rig, world_to_camera)
        if envelope_extent is not None:
            extents[index] = envelope_extent
        traced = _trace_object(obj, origin, rays, rig, world_to_camera, first_part)
        first_part += len(obj.parts)
        if traced is None:
            continue
        (v0, v1, u0, u1), distance, part_index, face = traced
        full_pixels[index] = np.isfinite(distance).sum()
        window = (slice(v0, v1), slice(u0, u1))
        nearest = distance < depth[window]
        depth[window][nearest] = distance[nearest]
        instances[window][nearest] = index + 1
        part_map[window][nearest] = part_index[nearest]
        face_map[window][nearest] = face[nearest]
    image = _shade(scene, origin, rays, depth, part_map, face_map, rng)
    return CameraRender(image=image, instances=instances, full_pixels=full_pixels, extents=extents)


def _colour_table(scene: Scene, look: _Look) -> np.ndarray:
    """Base colour per pixel code: ground materials 0..3, sky 4, then 6 faces per part (Lambert-shaded).

    Returns:
        (5 + 6 P, 3) float32 RGB in [0, 1]; part p (1-based, scene order) face f is row 5 + 6 (p - 1) + f.
    """
    ground_light = 0.35 + 0.65 * max(scene.light_direction[2], 0.0)
    rows = [np.array([look.ground[m] for m in (ROAD, MARKING, SIDEWALK, VERGE)]) * ground_light, np.array([look.sky_horizon])]
    for obj in scene.objects:
        for part, albedo in zip(obj.parts, obj.albedo):
            lambert = 0.35 + 0.65 * np.clip(face_normals(part) @ scene.light_direction, 0.0, 1.0)
            rows.append(lambert[:, None] * albedo[None, :])
    return np.concatenate(rows).astype(np.float32)


def _shade(
    scene: Scene,
    origin: np.ndarray,
    directions: np.ndarray,
    depth: np.ndarray,
    part_map: np.ndarray,
    face_map: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """Colour every pixel: ground materials, Lambert-shaded boxes, light and haze by distance, a sky
    gradient, sensor noise. Works channel by channel on contiguous planes (fast).

    Args:
        directions: (H, W, 3) float32 ego-frame pixel rays; depth: (H, W) float32 (``inf`` for sky);
        part_map: (H, W) int32 global part index (0: none); face_map: (H, W) int8 entry face.
    Returns:
        (H, W, 3) uint8 RGB.
    """
    look = _look(scene)
    sky = ~np.isfinite(depth)
    distance = np.where(sky, np.float32(0.0), depth)
    x0, y0 = np.float32(origin[0]), np.float32(origin[1])
    code = ground_material(x0 + distance * directions[..., 0], y0 + distance * directions[..., 1]).astype(np.int32)
    code[sky] = _SKY_CODE
    np.copyto(code, _SKY_CODE + 6 * (part_map - 1) + 1 + face_map, where=part_map > 0)
    table = _colour_table(scene, look) * np.float32(255.0)
    fog = 1.0 - np.exp(distance * np.float32(-1.0 / look.visibility_m))
    headlights = np.float32(look.headlights) * np.exp(distance * np.float32(-1.0 / _HEADLIGHT_REACH_M))
    gain = (np.float32(look.brightness) + headlights) * (1.0 - fog)
    gain[sky] = 1.0
    up = np.where(sky, np.sqrt(np.clip(directions[..., 2], 0.0, 1.0)), np.float32(0.0))
    noise = rng.random(depth.shape, dtype=np.float32)
    noise -= np.float32(0.5)
    noise *= np.float32(255.0 * look.noise * np.sqrt(12.0))  # uniform noise with standard deviation look.noise
    noise += np.float32(0.5)  # rounding
    gradient = (np.array(look.sky_zenith) - np.array(look.sky_horizon)) * 255.0
    planes = []
    for channel in range(3):
        plane = table[:, channel][code]
        plane *= gain
        plane += fog * np.float32(look.haze[channel] * 255.0)
        plane += up * np.float32(gradient[channel])
        plane += noise
        np.clip(plane, 0.0, 255.0, out=plane)
        planes.append(plane.astype(np.uint8))
    return np.stack(planes, axis=-1)
