"""LiDAR projection, LiDAR image and LiDAR-only labels (docs/method.md section 7).

Three pure stages over numpy arrays, each one vectorised pass (no Python loop over points or pixels):

1. :func:`project_to_camera`: aggregated LiDAR points -> camera frame -> z > 0 and field-of-view cut ->
   Kannala-Brandt projection (equal to the devkit's ``project_3d_to_2d_kannala``) -> image-margin cut.
2. :func:`rasterise`: projected points -> the X, Y, Z LiDAR image at output resolution (nearest point
   wins per pixel) and the exact points table (u, v at output scale, x, y, z).
3. :func:`lidar_labels`: LiDAR image + fused SAM map -> LiDAR-only label map.

:func:`lidar_products` chains them for the pipeline.

Precision: the LiDAR -> camera transform and the cheap cuts (z > 0 on all points, then the field of
view as ``|x| < tan(h/2) z`` on those in front) run in float32; the projection runs in float64 on the
survivors only, so ``uv`` equals the devkit's projection of the
returned ``xyz`` to ~1e-9 px. Points within a relative 1e-5 band of a field-of-view edge are decided
with the devkit's own test (``atan2`` in degrees, float64), so the kept set equals
``zod.utils.geometry.get_points_in_camera_fov`` applied to ``xyz``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import taxonomy
from .config import LidarConfig
from .labels import border_rows
from .sources.frame import CameraCalibration

#: Relative half-width of the band around a field-of-view edge decided with trigonometry.
_FOV_EDGE_BAND = 1e-5


@dataclass(frozen=True)
class ProjectedPoints:
    """LiDAR points that land inside the camera image.

    Attributes:
        uv: (K, 2) float64 pixel coordinates (u right, v down) in original image pixels.
        xyz: (K, 3) float32 camera-frame coordinates (x right, y down, z forward), metres.
        num_input: M, the number of points given.
        num_nonfinite: points dropped because a coordinate was NaN or infinite.
    """

    uv: np.ndarray
    xyz: np.ndarray
    num_input: int
    num_nonfinite: int

    @property
    def num_projected(self) -> int:
        """K, the number of points kept."""
        return int(self.uv.shape[0])


@dataclass(frozen=True)
class LidarProducts:
    """Everything the pipeline stores from one frame's LiDAR.

    Attributes:
        image: (H, W, 3) uint8 LiDAR image at output resolution, channels X, Y, Z.
        label: (H, W) uint8 LiDAR-only label map (ids of docs/method.md section 1).
        points: (K, 5) float32 rows u, v (output pixels, unfloored), x, y, z (camera frame, metres).
        num_input, num_nonfinite, num_projected: point counts (given, dropped as non-finite, in image).
    """

    image: np.ndarray
    label: np.ndarray
    points: np.ndarray
    num_input: int
    num_nonfinite: int
    num_projected: int


def _where(frame_id: str | None) -> str:
    return f"frame {frame_id}: " if frame_id is not None else ""


def _check_array(value: object, name: str, shapes: tuple[tuple[int, ...], ...], frame_id: str | None) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape not in shapes:
        expected = " or ".join("x".join(map(str, shape)) for shape in shapes)
        raise ValueError(f"{_where(frame_id)}{name} must have shape {expected}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{_where(frame_id)}{name} holds NaN or infinite values")
    return array


def _check_pair(value: object, name: str, frame_id: str | None) -> tuple[float, float]:
    pair = _check_array(value, name, ((2,),), frame_id)
    if not (pair > 0).all():
        raise ValueError(f"{_where(frame_id)}{name} must be two positive numbers, got {tuple(pair)}")
    return float(pair[0]), float(pair[1])


def _check_points(points_lidar: object, frame_id: str | None) -> np.ndarray:
    points = np.asarray(points_lidar)
    if points.ndim != 2 or points.shape[1] != 3 or not np.issubdtype(points.dtype, np.number):
        raise ValueError(
            f"{_where(frame_id)}points_lidar must be an (M, 3) array of numbers, got shape {points.shape} "
            f"dtype {points.dtype}"
        )
    return points.astype(np.float32, copy=False)


def _finite_rows(points: np.ndarray) -> np.ndarray:
    """Rows of an (M, 3) float32 array whose three coordinates are finite (the array itself when all are)."""
    if np.isfinite(points).all():
        return points
    finite = np.isfinite(points[:, 0]) & np.isfinite(points[:, 1]) & np.isfinite(points[:, 2])
    return points[finite]


def count_nonfinite_points(points: np.ndarray) -> int:
    """How many rows of an (M, 3) float array :func:`project_to_camera` drops as non-finite (NaN or inf)."""
    return int(points.shape[0] - _finite_rows(points).shape[0])


def _within_half_angle(a: np.ndarray, z: np.ndarray, half_angle_deg: float) -> np.ndarray:
    """Mask of ``|atan2(a, z)| < half_angle_deg`` for (N,) float32 ``a`` and ``z > 0``.

    Decided by ``|a| < tan(half) z`` away from the edge and by the devkit's degree test in float64
    within a relative band of the edge (and everywhere when the half angle reaches 90 degrees).
    """
    if half_angle_deg >= 90.0:
        undecided = np.arange(a.shape[0])
        inside = np.zeros(a.shape[0], dtype=bool)
    else:
        limit = np.float32(np.tan(np.radians(half_angle_deg))) * z
        magnitude = np.abs(a)
        inside = magnitude < limit * np.float32(1.0 - _FOV_EDGE_BAND)
        undecided = np.flatnonzero(~inside & (magnitude < limit * np.float32(1.0 + _FOV_EDGE_BAND)))
    if undecided.size:
        angle = np.rad2deg(np.arctan2(a[undecided].astype(np.float64), z[undecided].astype(np.float64)))
        inside[undecided] = (angle > -half_angle_deg) & (angle < half_angle_deg)
    return inside


def _kannala_brandt_columns(
    x: np.ndarray, y: np.ndarray, z: np.ndarray, intrinsics: np.ndarray, distortion: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) camera-frame coordinates -> (N,) float64 u, v (see :func:`kannala_brandt`)."""
    x, y, z = (np.asarray(c, dtype=np.float64) for c in (x, y, z))
    radius = np.hypot(x, y)
    theta = np.arctan2(radius, z)
    theta2 = theta * theta
    k1, k2, k3, k4 = distortion
    theta_d = theta * (1.0 + theta2 * (k1 + theta2 * (k2 + theta2 * (k3 + theta2 * k4))))
    scale = np.divide(theta_d, radius, out=np.zeros_like(theta_d), where=radius > 0)
    return intrinsics[0, 0] * (x * scale) + intrinsics[0, 2], intrinsics[1, 1] * (y * scale) + intrinsics[1, 2]


def kannala_brandt(xyz: np.ndarray, intrinsics: np.ndarray, distortion: np.ndarray) -> np.ndarray:
    """Kannala-Brandt projection of camera-frame points, in float64.

    Args:
        xyz: (N, 3) float camera-frame points with z > 0.
        intrinsics: (3, 3) or (3, 4) camera matrix (fx, fy, cx, cy used, like the devkit).
        distortion: (4,) k1..k4.

    Returns:
        (N, 2) float64 pixel coordinates. ``theta = atan2(r, z)``, ``r = hypot(x, y)``,
        ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
        ``u = fx x theta_d / r + cx``; an on-axis point (r = 0) projects to the principal point.
    """
    points = np.asarray(xyz)
    u, v = _kannala_brandt_columns(points[:, 0], points[:, 1], points[:, 2], intrinsics, distortion)
    return np.column_stack([u, v])


def _affine_row(points: np.ndarray, row: np.ndarray) -> np.ndarray:
    """``points @ row[:3] + row[3]`` for (M, 3) points, as column multiply-adds.

    Not a BLAS call on purpose: OpenBLAS spreads a matrix-vector product over every core and spins its
    threads, so two build processes doing this slowed each other down (benchmarks/bench_build.py).
    """
    return points[:, 0] * row[0] + points[:, 1] * row[1] + points[:, 2] * row[2] + row[3]


def project_to_camera(
    points_lidar: np.ndarray,
    calibration: CameraCalibration,
    config: LidarConfig,
    *,
    frame_id: str | None = None,
) -> ProjectedPoints:
    """Project LiDAR points into the front camera image (docs/method.md sections 7.2-7.5).

    Args:
        points_lidar: (M, 3) float32 xyz in the LiDAR frame (aggregated sweeps). Rows with NaN or
            infinite coordinates are dropped and counted.
        calibration: camera and LiDAR calibration; shapes are checked.
        config: ``margin_px`` is used.
        frame_id: named in error messages.

    Returns:
        The points with z > 0, inside the field of view and at least ``margin_px`` inside the image
        (``margin <= u < W - margin``, same for v), in input order.

    Raises:
        ValueError: a calibration field or ``points_lidar`` has the wrong shape or non-finite values;
            the message names the field (and the frame when ``frame_id`` is given).
    """
    points = _check_points(points_lidar, frame_id)
    intrinsics = _check_array(calibration.intrinsics, "calibration.intrinsics", ((3, 3), (3, 4)), frame_id)
    distortion = _check_array(calibration.distortion, "calibration.distortion", ((4,),), frame_id)
    extrinsics = _check_array(calibration.extrinsics, "calibration.extrinsics", ((4, 4),), frame_id)
    _check_array(calibration.lidar_extrinsics, "calibration.lidar_extrinsics", ((4, 4),), frame_id)
    width, height = _check_pair(calibration.image_size, "calibration.image_size", frame_id)
    h_fov, v_fov = _check_pair(calibration.field_of_view, "calibration.field_of_view", frame_id)
    if abs(np.linalg.det(extrinsics[:3, :3])) < 1e-9:
        raise ValueError(f"{_where(frame_id)}calibration.extrinsics is not invertible")

    finite = _finite_rows(points)
    transform = calibration.lidar_to_camera().astype(np.float32)
    z = _affine_row(finite, transform[2])
    in_front = np.flatnonzero(z > 0)
    front = finite[in_front]
    x, y, z = _affine_row(front, transform[0]), _affine_row(front, transform[1]), z[in_front]
    in_fov = np.flatnonzero(_within_half_angle(x, z, h_fov / 2.0) & _within_half_angle(y, z, v_fov / 2.0))
    x, y, z = x[in_fov], y[in_fov], z[in_fov]
    u, v = _kannala_brandt_columns(x, y, z, intrinsics, distortion)
    margin = config.margin_px
    inside = np.flatnonzero((u >= margin) & (u < width - margin) & (v >= margin) & (v < height - margin))
    return ProjectedPoints(
        uv=np.column_stack([u[inside], v[inside]]),
        xyz=np.column_stack([x[inside], y[inside], z[inside]]),
        num_input=int(points.shape[0]),
        num_nonfinite=int(points.shape[0] - finite.shape[0]),
    )


def _channel_bytes(values: np.ndarray, value_range: tuple[float, float]) -> np.ndarray:
    """(N,) float -> (N,) uint8: linear over ``value_range``, clipped to [0, 1], x255, truncated."""
    low, high = value_range
    unit = values.astype(np.float64)
    unit -= low
    unit /= high - low
    np.clip(unit, 0.0, 1.0, out=unit)
    unit *= 255.0
    return unit.astype(np.uint8)


def rasterise(
    projected: ProjectedPoints,
    image_size: tuple[int, int],
    output_size: tuple[int, int],
    config: LidarConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Rasterise projected points into the LiDAR image (docs/method.md sections 7.5-7.6).

    Args:
        projected: output of :func:`project_to_camera`.
        image_size: (W, H) of the original camera image (the frame of ``projected.uv``).
        output_size: (W_out, H_out) of the LiDAR image.
        config: ``x_range``, ``y_range``, ``z_range`` are used.

    Returns:
        ``lidar_image``: (H_out, W_out, 3) uint8, channels X, Y, Z; a pixel holds the point with the
        smallest z among those falling on it (ties: the earliest point); empty pixels are 0.
        ``lidar_points``: (K, 5) float32 rows u, v (output pixels, unfloored), x, y, z, in the order
        of ``projected``. The pixel of a row is ``floor`` of its float32 u, v, so re-rasterising the
        table at the same size gives the same image.
    """
    width, height = image_size
    out_width, out_height = output_size
    count = projected.num_projected
    points = np.empty((count, 5), dtype=np.float32)
    points[:, 0] = projected.uv[:, 0] * (out_width / width)
    points[:, 1] = projected.uv[:, 1] * (out_height / height)
    points[:, 2:] = projected.xyz
    image = np.zeros((out_height, out_width, 3), dtype=np.uint8)
    if count == 0:
        return image, points

    # Truncation equals floor once clipped to the image.
    columns = np.clip(points[:, 0], 0, out_width - 1).astype(np.int32)
    rows = np.clip(points[:, 1], 0, out_height - 1).astype(np.int32)
    pixel = rows * np.int32(out_width) + columns
    depth = projected.xyz[:, 2]
    nearest_depth = np.full(out_height * out_width, np.inf, dtype=np.float32)
    np.minimum.at(nearest_depth, pixel, depth)
    candidates = np.flatnonzero(depth == nearest_depth[pixel]).astype(np.int32)
    owner = np.full(out_height * out_width, count, dtype=np.int32)
    np.minimum.at(owner, pixel[candidates], candidates)
    winners = candidates[owner[pixel[candidates]] == candidates]

    flat = image.reshape(-1, 3)
    winner_pixel = pixel[winners]
    for channel, value_range in enumerate((config.x_range, config.y_range, config.z_range)):
        flat[:, channel][winner_pixel] = _channel_bytes(projected.xyz[:, channel][winners], value_range)
    return image, points


def lidar_labels(lidar_image: np.ndarray, sam_label: np.ndarray, config: LidarConfig) -> np.ndarray:
    """LiDAR-only labels from the LiDAR image and the fused SAM map (docs/method.md section 7.7).

    Args:
        lidar_image: (H, W, 3) uint8, channels X, Y, Z (as made by :func:`rasterise`).
        sam_label: (H, W) uint8 fused SAM map at the same resolution (ids of docs/method.md section 1).
        config: the thresholds of docs/method.md section 7.7.

    Returns:
        (H, W) uint8. With depth = decoded Z channel, covered = any channel > ``coverage_threshold``
        and depth < ``max_depth``, density = mean of covered over a ``density_window`` square box
        (zero padded):

        * not covered -> 0 (background), including the border rows: an empty sweep gives all 0;
        * covered and ignore (density < 0.25, depth > 90 m, or one of the first / last
          e = max(int(0.005 H), 3) rows) -> 1;
        * covered pixels of object class c with density >= 0.12, depth <= 60 m and not ignore -> c,
          when there are at least ``min_object_pixels`` of them (such pixels are a subset of c's
          covered overlap, so the overlap's own minimum is implied);
        * other covered pixels -> 0.
    """
    if lidar_image.ndim != 3 or lidar_image.shape[2] != 3 or lidar_image.dtype != np.uint8:
        raise ValueError(f"lidar_image must be (H, W, 3) uint8, got {lidar_image.shape} {lidar_image.dtype}")
    if sam_label.shape != lidar_image.shape[:2] or sam_label.dtype != np.uint8:
        raise ValueError(
            f"sam_label must be (H, W) uint8 matching lidar_image {lidar_image.shape[:2]}, "
            f"got {sam_label.shape} {sam_label.dtype}"
        )
    height, width = sam_label.shape
    z_low, z_high = config.z_range
    depth_of_byte = z_low + np.arange(256) / 255.0 * (z_high - z_low)

    depth_byte = lidar_image[..., 2]
    brightest = np.maximum(np.maximum(lidar_image[..., 0], lidar_image[..., 1]), depth_byte)
    shallow_bytes = int(np.count_nonzero(depth_of_byte < config.max_depth))  # depth grows with the byte
    covered = (brightest > config.coverage_threshold) & (depth_byte < shallow_bytes)
    window = (config.density_window, config.density_window)
    density = cv2.boxFilter(
        covered.astype(np.float32), -1, window, normalize=True, borderType=cv2.BORDER_CONSTANT
    )

    index = np.flatnonzero(covered)
    density_c = density.reshape(-1)[index]
    depth_c = depth_of_byte[depth_byte.reshape(-1)[index]]
    row_c = index // width
    border = border_rows(height, config.border_fraction, config.border_min_rows)
    ignore_c = (
        (density_c < config.ignore_density_below)
        | (depth_c > config.ignore_depth_above)
        | (row_c < border)
        | (row_c >= height - border)
    )
    sam_c = sam_label.reshape(-1)[index]
    is_object = np.zeros(256, dtype=bool)
    is_object[list(taxonomy.OBJECT_LABEL_IDS)] = True
    final_c = (
        is_object[sam_c]
        & (density_c >= config.object_density_min)
        & (depth_c <= config.object_depth_max)
        & ~ignore_c
    )
    class_accepted = np.bincount(sam_c[final_c], minlength=256) >= config.min_object_pixels
    labelled_c = final_c & class_accepted[sam_c]

    label = np.zeros((height, width), dtype=np.uint8)
    label.reshape(-1)[index] = np.where(labelled_c, sam_c, np.where(ignore_c, taxonomy.Label.IGNORE, 0))
    return label


def lidar_products(
    points_lidar: np.ndarray,
    calibration: CameraCalibration,
    sam_label_out: np.ndarray,
    config: LidarConfig,
    *,
    frame_id: str | None = None,
) -> LidarProducts:
    """Projection, LiDAR image, points table and LiDAR-only labels of one frame.

    Args:
        points_lidar: (M, 3) float32 aggregated LiDAR xyz in the LiDAR frame.
        calibration: the frame's calibration (``image_size`` is the original camera size).
        sam_label_out: (H, W) uint8 fused SAM map at output resolution; fixes the output size.
        config: LiDAR config.
        frame_id: named in error messages.
    """
    projected = project_to_camera(points_lidar, calibration, config, frame_id=frame_id)
    output_size = (int(sam_label_out.shape[1]), int(sam_label_out.shape[0]))
    image, points = rasterise(projected, tuple(calibration.image_size), output_size, config)
    return LidarProducts(
        image=image,
        label=lidar_labels(image, sam_label_out, config),
        points=points,
        num_input=projected.num_input,
        num_nonfinite=projected.num_nonfinite,
        num_projected=projected.num_projected,
    )
