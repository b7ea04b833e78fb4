"""The synthetic sensor rig: a ZOD-like Kannala-Brandt front camera, a roof Velodyne and the ego motion.

Frames (ZOD conventions): ego x forward, y left, z up, origin on the ground; camera x right, y down,
z forward; raw Velodyne x right, y forward, z up. ``camera_to_ego`` and ``lidar_to_ego`` are the
sensor-to-ego poses ZOD stores as ``extrinsics`` and ``lidar_extrinsics``. The world frame of a
synthetic frame is the ego frame at the key (camera) time; the ego drives straight along x.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

#: Size of the real ZOD front camera (W, H).
FULL_IMAGE_SIZE: tuple[int, int] = (3848, 2168)
_FULL_FOCAL = 1919.0  # pixels at 3848x2168: about 120 deg horizontal field of view with _DISTORTION
_FULL_PRINCIPAL_OFFSET = (6.4, -4.2)  # pixels from the image centre at full size
_DISTORTION = np.array([-0.0405, 0.0021, -0.0011, 0.0002])
#: Camera axes expressed in the ego frame (columns: camera x, y, z).
_CAMERA_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
#: Raw Velodyne axes expressed in the ego frame (columns: lidar x, y, z).
_LIDAR_AXES = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
_CAMERA_POSITION = (2.05, 0.02, 1.42)
_CAMERA_TILT_DEG = (1.2, 0.3, -0.2)  # pitch down, yaw, roll: small mounting errors
_LIDAR_POSITION = (1.10, 0.0, 2.00)
_LIDAR_TILT_DEG = (0.4, -0.3, 0.6)
#: Velodyne VLS-128-like vertical field of view (degrees).
LIDAR_ELEVATION_RANGE_DEG: tuple[float, float] = (-25.0, 15.0)
#: Sweep period and point time span relative to the sweep's file time (microseconds). The span is
#: chosen so that the devkit's core time (0.75 max + 0.25 min) equals the file time exactly.
SWEEP_PERIOD_S = 0.1
SWEEP_TIME_SPAN_US: tuple[int, int] = (-75_000, 25_000)


@dataclass(frozen=True)
class SensorRig:
    """Calibration of one synthetic recording.

    Attributes:
        image_size: (W, H) of the camera image.
        intrinsics: (3, 3) float64 camera matrix.
        distortion: (4,) float64 Kannala-Brandt k1..k4 (angle -> distorted angle polynomial).
        undistortion: (4,) float64 inverse polynomial as the devkit's ``unproject_2d_to_3d_kannala`` uses it.
        camera_to_ego: (4, 4) float64 camera pose in the ego frame.
        lidar_to_ego: (4, 4) float64 lidar pose in the ego frame.
        field_of_view: (horizontal, vertical) degrees covered by the image.
        beam_elevations: (B,) float64 radians, ascending.
        azimuth_steps: LiDAR firings per sweep and beam.
    """

    image_size: tuple[int, int]
    intrinsics: np.ndarray
    distortion: np.ndarray
    undistortion: np.ndarray
    camera_to_ego: np.ndarray
    lidar_to_ego: np.ndarray
    field_of_view: tuple[float, float]
    beam_elevations: np.ndarray
    azimuth_steps: int


def _pose(axes: np.ndarray, tilt_deg: tuple[float, float, float], position: tuple[float, float, float]) -> np.ndarray:
    """(4, 4) sensor -> ego pose: nominal axes, then a small pitch/yaw/roll about the ego axes."""
    pitch, yaw, roll = tilt_deg
    tilt = Rotation.from_euler("yzx", [pitch, yaw, roll], degrees=True).as_matrix()
    pose = np.eye(4)
    pose[:3, :3] = tilt @ axes
    pose[:3, 3] = position
    return pose


def _distorted_angle(theta: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Kannala-Brandt theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)."""
    t2 = theta * theta
    return theta * (1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))


def _fit_undistortion(k: np.ndarray, max_theta: float) -> np.ndarray:
    """Least-squares k'1..k'4 with theta ~= rho (1 + k'1 rho^2 + ... + k'4 rho^8), rho = theta_d."""
    theta = np.linspace(1e-3, max_theta, 400)
    rho = _distorted_angle(theta, k)
    design = np.stack([rho ** (2 * i + 3) for i in range(4)], axis=1)
    coefficients, *_ = np.linalg.lstsq(design, theta - rho, rcond=None)
    return coefficients


def _angle_at(rho: float, k: np.ndarray) -> float:
    """Undistorted angle whose distorted angle is ``rho`` (the polynomial is monotone on [0, pi/2])."""
    theta = np.linspace(0.0, np.pi / 2, 20001)
    return float(np.interp(rho, _distorted_angle(theta, k), theta))


def make_rig(image_size: tuple[int, int], lidar_beams: int, lidar_azimuth_steps: int) -> SensorRig:
    """The ZOD-like rig for an image of ``image_size`` = (W, H); intrinsics scale with the size."""
    width, height = image_size
    if width < 16 or height < 16:
        raise ValueError(f"image_size must be at least 16x16, got {image_size}")
    if not 1 <= lidar_beams <= 256 or lidar_azimuth_steps < 8:
        raise ValueError(
            f"lidar_beams must be in [1, 256] and lidar_azimuth_steps >= 8, got {lidar_beams}, {lidar_azimuth_steps}"
        )
    scale_x, scale_y = width / FULL_IMAGE_SIZE[0], height / FULL_IMAGE_SIZE[1]
    intrinsics = np.array(
        [
            [_FULL_FOCAL * scale_x, 0.0, width / 2 + _FULL_PRINCIPAL_OFFSET[0] * scale_x],
            [0.0, _FULL_FOCAL * scale_y, height / 2 + _FULL_PRINCIPAL_OFFSET[1] * scale_y],
            [0.0, 0.0, 1.0],
        ]
    )
    half_h = _angle_at(width / 2 / intrinsics[0, 0], _DISTORTION)
    half_v = _angle_at(height / 2 / intrinsics[1, 1], _DISTORTION)
    return SensorRig(
        image_size=(int(width), int(height)),
        intrinsics=intrinsics,
        distortion=_DISTORTION.copy(),
        undistortion=_fit_undistortion(_DISTORTION, np.deg2rad(75.0)),
        camera_to_ego=_pose(_CAMERA_AXES, _CAMERA_TILT_DEG, _CAMERA_POSITION),
        lidar_to_ego=_pose(_LIDAR_AXES, _LIDAR_TILT_DEG, _LIDAR_POSITION),
        field_of_view=(float(np.rad2deg(2 * half_h)), float(np.rad2deg(2 * half_v))),
        beam_elevations=np.deg2rad(np.linspace(*LIDAR_ELEVATION_RANGE_DEG, lidar_beams)),
        azimuth_steps=int(lidar_azimuth_steps),
    )


def pixel_rays(rig: SensorRig) -> np.ndarray:
    """Unit viewing rays of every pixel centre (u + 0.5, v + 0.5), rotated into the ego frame.

    Returns:
        (H, W, 3) float32 directions (the camera orientation of ``rig.camera_to_ego`` applied).
    """
    width, height = rig.image_size
    pixels = np.empty((height, width, 2), dtype=np.float64)
    pixels[..., 0] = np.arange(width) + 0.5
    pixels[..., 1] = (np.arange(height) + 0.5)[:, None]
    normalised = cv2.fisheye.undistortPoints(pixels.reshape(-1, 1, 2), rig.intrinsics, rig.distortion)
    normalised = normalised.reshape(height, width, 2)
    x, y = normalised[..., 0].astype(np.float32), normalised[..., 1].astype(np.float32)
    inverse_norm = 1.0 / np.sqrt(x * x + y * y + np.float32(1.0))
    rotation = rig.camera_to_ego[:3, :3].astype(np.float32)
    rays = np.empty((height, width, 3), dtype=np.float32)
    for axis in range(3):  # ego component = rotation row . (x, y, 1) / norm, one plane at a time
        rays[..., axis] = (rotation[axis, 0] * x + rotation[axis, 1] * y + rotation[axis, 2]) * inverse_norm
    return rays


def project_to_image(points_camera: np.ndarray, rig: SensorRig) -> np.ndarray:
    """Fisheye projection of camera-frame points (``cv2.fisheye.projectPoints``).

    Args:
        points_camera: (N, 3) float64 points with z > 0.
    Returns:
        (N, 2) float64 pixel coordinates (u, v).
    """
    projected, _ = cv2.fisheye.projectPoints(
        points_camera.reshape(-1, 1, 3).astype(np.float64), np.zeros(3), np.zeros(3), rig.intrinsics, rig.distortion
    )
    return projected.reshape(-1, 2)


def ego_pose(time_offset_s: float, speed_mps: float) -> np.ndarray:
    """(4, 4) ego -> world pose ``time_offset_s`` after the key time, driving straight at ``speed_mps``."""
    pose = np.eye(4)
    pose[0, 3] = speed_mps * time_offset_s
    return pose


def lidar_directions(rig: SensorRig) -> np.ndarray:
    """Unit firing directions in the raw Velodyne frame, firing order (azimuth-major, then beam).

    Azimuth phi runs over [-pi, pi) (0 = forward +y, positive to the right +x), one column per firing.

    Returns:
        (A, B, 3) float32 with A = ``azimuth_steps`` and B = number of beams.
    """
    phi = -np.pi + (np.arange(rig.azimuth_steps) + 0.5) * (2 * np.pi / rig.azimuth_steps)
    elevation = rig.beam_elevations
    directions = np.empty((len(phi), len(elevation), 3), dtype=np.float32)
    directions[..., 0] = np.sin(phi)[:, None] * np.cos(elevation)
    directions[..., 1] = np.cos(phi)[:, None] * np.cos(elevation)
    directions[..., 2] = np.sin(elevation)
    return directions


def firing_time_offsets_us(rig: SensorRig) -> np.ndarray:
    """(A,) int64 time of each azimuth column relative to the sweep's file time, in microseconds."""
    low, high = SWEEP_TIME_SPAN_US
    return np.round(np.linspace(low, high, rig.azimuth_steps)).astype(np.int64)
