"""ZOD-style 2D object annotations derived from the exact truth, with realistic clutter.

A box is the extent of the object's visible pixels ([x1, y1, x2, y2] with exclusive x2, y2 in pixel
edges). Clutter: a few jittered duplicate boxes, some border boxes left unclamped (their hidden side
taken from the projected 3D envelope, outside the image, as a few real ZOD boxes are), unclear flags
for tiny or nearly hidden objects, artificial / emergency flags, occlusion levels from the visible
fraction, and 3D boxes in the lidar frame.
"""

from __future__ import annotations

import uuid

import numpy as np
from pyquaternion import Quaternion
from scipy import ndimage

from .render import CameraRender
from .sensors import SensorRig
from .world import Scene, WorldObject

#: Objects with fewer visible pixels get no annotation.
MIN_VISIBLE_PIXELS = 3
#: (upper bound of the hidden fraction, ZOD occlusion_ratio).
OCCLUSION_LEVELS = ((0.05, "None"), (0.30, "Light"), (0.60, "Medium"), (0.85, "Heavy"), (1.01, "VeryHeavy"))
_UNCLAMPED_PROBABILITY = 0.35
_DUPLICATES_PER_FRAME = 2
_DUPLICATE_JITTER = 0.05  # of the box side
_UNCLEAR_BELOW_PX_AT_FULL_WIDTH = 10.0


def _uuid(rng: np.random.Generator) -> str:
    return str(uuid.UUID(bytes=rng.bytes(16), version=4))


def _occlusion(visible: int, full: int) -> str:
    hidden = 1.0 - visible / full if full > 0 else 1.0
    return next(name for bound, name in OCCLUSION_LEVELS if hidden < bound)


def _geometry(box: np.ndarray) -> dict:
    x1, y1, x2, y2 = (round(float(c), 2) for c in box)
    return {"type": "MultiPoint", "coordinates": [[x1, y1], [x2, y1], [x2, y2], [x1, y2]]}


def _box_3d(obj: WorldObject, rig: SensorRig) -> dict:
    """3D box properties in the lidar frame at the key time (the world frame is the key ego frame)."""
    ego_to_lidar = np.linalg.inv(rig.lidar_to_ego)
    centre = ego_to_lidar[:3, :3] @ obj.envelope.center + ego_to_lidar[:3, 3]
    orientation = Quaternion(matrix=ego_to_lidar[:3, :3] @ obj.envelope.rotation, atol=1e-6)
    length, width, height = (round(float(2 * h), 3) for h in obj.envelope.half_size)
    return {
        "location_3d": {"type": "Point", "coordinates": [round(float(c), 3) for c in centre]},
        "size_3d_length": length,
        "size_3d_width": width,
        "size_3d_height": height,
        "orientation_3d_qw": float(orientation.w),
        "orientation_3d_qx": float(orientation.x),
        "orientation_3d_qy": float(orientation.y),
        "orientation_3d_qz": float(orientation.z),
    }


def _properties(obj: WorldObject, unclear: bool, occlusion: str, rig: SensorRig, rng: np.random.Generator) -> dict:
    """ZOD ``properties`` of one annotation (unclear ones carry only class, uuid and the flag)."""
    properties: dict = {"annotation_uuid": _uuid(rng), "class": obj.zod_class, "unclear": unclear}
    if unclear:
        return properties
    properties.update(occlusion_ratio=occlusion, artificial=obj.artificial)
    if obj.zod_class == "Vehicle":
        properties.update(type=obj.vehicle_type, emergency=obj.emergency)
    elif obj.zod_class == "VulnerableVehicle":
        properties.update(type=obj.vehicle_type, with_rider=str(bool(obj.with_rider)))
    elif obj.zod_class in ("TrafficSign", "TrafficSignal"):
        towards_camera = rig.camera_to_ego[:3, 3] - obj.envelope.center
        properties["traffic_content_visible"] = str(bool(obj.envelope.rotation[:, 0] @ towards_camera > 0))
    properties.update(_box_3d(obj, rig))
    return properties


def _unclamp(box: np.ndarray, extent: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Replace the sides of ``box`` lying on the image border by the projected extent beyond it."""
    width, height = size
    result = box.copy()
    on_border = np.array([box[0] <= 0, box[1] <= 0, box[2] >= width, box[3] >= height])
    beyond = np.array([extent[0] < 0, extent[1] < 0, extent[2] > width, extent[3] > height])
    replace = on_border & beyond
    result[replace] = extent[replace]
    return result


def _mask_boxes(instances: np.ndarray, count: int) -> list[np.ndarray | None]:
    """[x1, y1, x2, y2] (exclusive ends) of each object's visible pixels, None for hidden objects."""
    windows = ndimage.find_objects(instances.astype(np.int32), max_label=count)
    return [None if w is None else np.array([w[1].start, w[0].start, w[1].stop, w[0].stop], dtype=np.float64) for w in windows]


def _duplicates(features: list[dict], annotations: list[dict], size: tuple[int, int], rng: np.random.Generator) -> None:
    """Append jittered copies of a few clear annotations (same class and flags, new uuid), in place."""
    width, height = size
    clear = [i for i, feature in enumerate(features) if not feature["properties"]["unclear"]]
    if not clear:
        return
    for source in rng.choice(clear, size=min(_DUPLICATES_PER_FRAME, len(clear)), replace=False):
        corners = np.array(features[source]["geometry"]["coordinates"])
        box = np.concatenate([corners[0], corners[2]])
        side = np.tile(box[2:] - box[:2], 2)
        jittered = np.clip(box + rng.normal(0.0, _DUPLICATE_JITTER, 4) * side, 0.0, [width, height, width, height])
        properties = dict(features[source]["properties"], annotation_uuid=_uuid(rng))
        features.append({"geometry": _geometry(jittered), "properties": properties})
        index = annotations[source]["object_index"]
        annotations.append({"uuid": properties["annotation_uuid"], "object_index": index, "role": "duplicate", "clamped": True})


def annotate(
    scene: Scene, render: CameraRender, rig: SensorRig, rng: np.random.Generator
) -> tuple[list[dict], list[dict], list[dict]]:
    """Object-detection features plus the truth records behind them.

    Returns:
        features: the ``object_detection.json`` list.
        objects: one truth record per scene object (index k = instance id, visible and full pixel
            counts, visible mask box, ZOD class, truth label).
        annotations: one record per feature (uuid, object index, role primary/duplicate, clamped).
    """
    count = len(scene.objects)
    visible = np.bincount(render.instances.ravel(), minlength=count + 1)[1:]
    small = _UNCLEAR_BELOW_PX_AT_FULL_WIDTH * rig.image_size[0] / 3848.0
    features: list[dict] = []
    objects: list[dict] = []
    annotations: list[dict] = []
    for index, (obj, mask_box) in enumerate(zip(scene.objects, _mask_boxes(render.instances, count)), start=1):
        seen, full = int(visible[index - 1]), int(render.full_pixels[index - 1])
        objects.append(
            {
                "index": index,
                "kind": obj.kind,
                "zod_class": obj.zod_class,
                "label": obj.label,
                "visible_pixels": seen,
                "full_pixels": full,
                "mask_box": None if mask_box is None else mask_box.astype(int).tolist(),
            }
        )
        if mask_box is None or seen < MIN_VISIBLE_PIXELS:
            continue
        occlusion = _occlusion(seen, full)
        tiny = min(mask_box[2] - mask_box[0], mask_box[3] - mask_box[1]) < small
        unclear = obj.zod_class == "Inconclusive" or ((tiny or occlusion == "VeryHeavy") and rng.random() < 0.5)
        box = mask_box
        if np.isfinite(render.extents[index - 1]).all() and rng.random() < _UNCLAMPED_PROBABILITY:
            box = _unclamp(mask_box, render.extents[index - 1], rig.image_size)
        properties = _properties(obj, unclear, occlusion, rig, rng)
        features.append({"geometry": _geometry(box), "properties": properties})
        clamped = bool(np.array_equal(box, mask_box))
        annotations.append({"uuid": properties["annotation_uuid"], "object_index": index, "role": "primary", "clamped": clamped})
    _duplicates(features, annotations, rig.image_size, rng)
    return features, objects, annotations
