"""Ray casting against the synthetic world: oriented boxes (slab test), the ground plane, silhouettes.

The camera renderer and the LiDAR scanner both use these functions, so image, truth and point cloud
come from the same geometry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_UNIT_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
#: Corner index pairs of the 12 edges (corners differing in exactly one coordinate).
_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8) if np.abs(_UNIT_CORNERS[i] - _UNIT_CORNERS[j]).sum() == 2])


@dataclass(frozen=True)
class Box:
    """An oriented box in the world frame.

    Attributes:
        center: (3,) float64 centre.
        rotation: (3, 3) float64 box -> world rotation (columns: the box's length, width, height axes).
        half_size: (3,) float64 half length, half width, half height.
    """

    center: np.ndarray
    rotation: np.ndarray
    half_size: np.ndarray

    def corners(self) -> np.ndarray:
        """(8, 3) float64 world corners."""
        return self.center + (_UNIT_CORNERS * self.half_size) @ self.rotation.T

    def edge_samples(self, per_edge: int = 24) -> np.ndarray:
        """(12 * per_edge, 3) float64 world points along the 12 edges (the silhouette lies on them)."""
        corners = self.corners()
        fractions = np.linspace(0.0, 1.0, per_edge)[None, :, None]
        start, end = corners[_EDGES[:, 0]][:, None, :], corners[_EDGES[:, 1]][:, None, :]
        return (start + fractions * (end - start)).reshape(-1, 3)


def intersect_box(origin: np.ndarray, directions: np.ndarray, box: Box) -> np.ndarray:
    """Nearest entry of rays into an oriented box (slab test); the origin must lie outside the box.

    Args:
        origin: (3,) float64 common ray origin (world).
        directions: (N, 3) float32 unit ray directions (world).
        box: the box.
    Returns:
        (N,) float32 ray parameter of the entry point, ``inf`` where the ray misses.
    """
    t_near, t_far, _ = _slabs(origin, directions, box)
    entry = t_near.max(axis=1)
    hit = (entry <= t_far.min(axis=1)) & (entry > 0)
    return np.where(hit, entry, np.float32(np.inf)).astype(np.float32)


def intersect_box_faces(origin: np.ndarray, directions: np.ndarray, box: Box) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`intersect_box`, plus the entry face of every ray.

    Returns:
        distance: (N,) float32, ``inf`` where the ray misses.
        face: (N,) int8 ``2 * axis + (direction component along the axis > 0)``: the face whose outward
            normal is ``-sign(d_axis) * rotation[:, axis]`` (see :func:`face_normals`).
    """
    t_near, t_far, local_directions = _slabs(origin, directions, box)
    axis = np.argmax(t_near, axis=1)
    rows = np.arange(len(axis))
    entry = t_near[rows, axis]
    hit = (entry <= t_far.min(axis=1)) & (entry > 0)
    distance = np.where(hit, entry, np.float32(np.inf)).astype(np.float32)
    return distance, (2 * axis + (local_directions[rows, axis] > 0)).astype(np.int8)


def _slabs(origin: np.ndarray, directions: np.ndarray, box: Box) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per ray and box axis: near and far slab parameters (N, 3) and the box-frame directions (N, 3)."""
    local_origin = ((origin - box.center) @ box.rotation).astype(np.float32)
    local_directions = directions @ box.rotation.astype(np.float32)
    half = box.half_size.astype(np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse = 1.0 / local_directions
        t_low = (-half - local_origin) * inverse
        t_high = (half - local_origin) * inverse
    return np.minimum(t_low, t_high), np.maximum(t_low, t_high), local_directions


def may_hit(origin: np.ndarray, directions: np.ndarray, box: Box, max_distance: np.ndarray) -> np.ndarray:
    """Cheap bounding-sphere pre-test: (N,) bool, False where a ray cannot reach ``box`` before ``max_distance``.

    Args:
        directions: (N, 3) float32 unit directions.
        max_distance: (N,) ray lengths.
    """
    radius = float(np.linalg.norm(box.half_size))
    offset = (box.center - origin).astype(np.float32)
    along = directions @ offset
    across_squared = float(offset @ offset) - along * along
    return (across_squared < radius * radius) & (along > -radius) & (along - radius < max_distance)


def face_normals(box: Box) -> np.ndarray:
    """(6, 3) float64 outward world normals indexed by the ``face`` code of :func:`intersect_box`."""
    return np.stack([box.rotation.T, -box.rotation.T], axis=1).reshape(6, 3)


def intersect_ground(origin: np.ndarray, directions: np.ndarray, max_distance: float) -> np.ndarray:
    """Ray parameter of the ground plane z = 0 (``inf`` for rays not reaching it within ``max_distance``).

    Args:
        origin: (3,) float64 ray origin above the ground.
        directions: (..., 3) float32 unit directions.
    Returns:
        (...) float32 distances.
    """
    down = directions[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        distance = np.float32(-origin[2]) / down
    return np.where((down < 0) & (distance <= max_distance), distance, np.float32(np.inf)).astype(np.float32)
