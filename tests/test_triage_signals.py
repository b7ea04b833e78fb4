"""The per-mask quality signals (zod_sam_dataset.triage.signals) against independent computations, and as builds store them."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import SMALL_SHORT_SIDE
from zod_sam_dataset.predictors.base import box_pixel_bounds
from zod_sam_dataset.taxonomy import LABEL_NAMES
from zod_sam_dataset.predictors.base import STABILITY_OFFSET
from zod_sam_dataset.triage.signals import MIN_DEPTH_POINTS, depth_signals, geometry_signals, mask_regions


def random_masks(rng, count=12, size=(96, 64)):
    """Blobby masks with holes, empty and full ones, and their (N, 4) float boxes (some not fitting)."""
    width, height = size
    masks = np.zeros((count, height, width), dtype=bool)
    boxes = np.zeros((count, 4))
    for k in range(count):
        x0, y0 = rng.integers(0, width - 10), rng.integers(0, height - 10)
        x1, y1 = rng.integers(x0 + 2, width + 1), rng.integers(y0 + 2, height + 1)
        masks[k, y0:y1, x0:x1] = rng.random((y1 - y0, x1 - x0)) < 0.7
        boxes[k] = (x0 + rng.normal(0, 2), y0 + rng.normal(0, 2), x1 + rng.normal(0, 2), y1 + rng.normal(0, 2))
    masks[0] = False  # an empty mask
    masks[1] = True  # one covering the frame
    return masks, boxes


def brute_force(masks, bounds, labels, fused):
    """box_fit, fill, visible per mask with whole-frame numpy, no crops."""
    out = {"box_fit": [], "fill": [], "visible": []}
    for mask, (u0, v0, u1, v1), label in zip(masks, bounds, labels):
        area = mask.sum()
        box_area = (u1 - u0) * (v1 - v0)
        out["fill"].append(area / box_area if box_area else np.nan)
        if not area:
            out["box_fit"].append(0.0)
            out["visible"].append(np.nan)
            continue
        rows, columns = np.nonzero(mask)
        tight = (columns.min(), rows.min(), columns.max() + 1, rows.max() + 1)
        inter = max(0, min(tight[2], u1) - max(tight[0], u0)) * max(0, min(tight[3], v1) - max(tight[1], v0))
        union = (tight[2] - tight[0]) * (tight[3] - tight[1]) + box_area - inter
        out["box_fit"].append(inter / union)
        out["visible"].append((mask & (fused == label)).sum() / area)
    return {k: np.array(v, dtype=np.float64) for k, v in out.items()}


def test_geometry_signals_equal_a_whole_frame_computation():
    rng = np.random.default_rng(0)
    masks, boxes = random_masks(rng)
    labels = rng.choice([2, 3, 4, 5], len(masks))
    fused = np.zeros(masks.shape[1:], np.uint8)
    for mask, label in sorted(zip(masks, labels), key=lambda pair: pair[1]):  # higher ids painted last win
        fused[mask] = label
    bounds = box_pixel_bounds(boxes, (masks.shape[2], masks.shape[1]))
    got = geometry_signals(mask_regions(masks), bounds, labels, fused)
    want = brute_force(masks, bounds, labels, fused)
    for name in want:
        np.testing.assert_allclose(got[name], want[name], rtol=1e-6, equal_nan=True)
    assert got["box_fit"][0] == 0.0 and np.isnan(got["visible"][0])  # the empty mask
    assert ((got["visible"] > 0) & (got["visible"] < 1)).any()  # some masks lose pixels to higher-priority ones


def test_depth_signals_equal_a_per_point_loop():
    rng = np.random.default_rng(1)
    masks, _ = random_masks(rng, count=6)
    fused = masks.any(axis=0).astype(np.uint8) * 2
    points = rng.uniform([-5, -5], [101, 69], (4000, 2))  # some fall outside the grid
    depth = rng.uniform(2, 60, len(points))
    got = depth_signals(mask_regions(masks), fused, points, depth)
    for k, mask in enumerate(masks):
        hits = [d for (u, v), d in zip(points, depth)
                if 0 <= u < mask.shape[1] and 0 <= v < mask.shape[0] and mask[int(np.floor(v)), int(np.floor(u))]]
        assert got["depth_points"][k] == len(hits)
        if len(hits) >= MIN_DEPTH_POINTS:
            q25, median, q75 = np.percentile(hits, (25, 50, 75))
            assert got["depth_spread"][k] == pytest.approx((q75 - q25) / median, rel=1e-5)
        else:
            assert np.isnan(got["depth_spread"][k])
    assert got["depth_points"][0] == 0 and np.isnan(got["depth_spread"][0])


def test_sam_stability_is_the_iou_of_the_logits_thresholded_around_the_mask_threshold():
    import cv2
    from segment_anything import SamPredictor

    from sam_fixtures import build_tiny_sam
    from zod_sam_dataset.config import SamPredictorConfig
    from zod_sam_dataset.predictors import SamMaskPredictor

    rng = np.random.default_rng(6)
    image = rng.integers(0, 255, (271, 481, 3), dtype=np.uint8)
    boxes = np.array([[10, 20, 200, 150], [150, 40, 470, 260], [300, 10, 340, 90]], dtype=np.float64)
    config = SamPredictorConfig(working_long_side=256, mask_threshold=0.1, batch_size=2)
    prediction = SamMaskPredictor(build_tiny_sam(), config).predict(image, boxes)
    reference = SamPredictor(build_tiny_sam())
    reference.set_image(cv2.resize(image, (256, 144), interpolation=cv2.INTER_LINEAR))
    for k, box in enumerate(boxes * (256 / 481)):
        logits = reference.predict(box=box, multimask_output=False, return_logits=True)[0][0]
        inner, outer = (logits > 0.1 + STABILITY_OFFSET).sum(), (logits > 0.1 - STABILITY_OFFSET).sum()
        assert prediction.stability[k] == pytest.approx(inner / outer, abs=0.01)
    assert prediction.stability.dtype == np.float32 and (prediction.stability < 1).any()


def test_builds_store_every_signal_with_each_prompt(built_zod_sam):
    import datasets

    from zod_sam_dataset.reading import with_torch_images
    from zod_sam_dataset.triage.signals import SIGNAL_FIELDS

    out, _ = built_zod_sam
    split = datasets.load_dataset(str(out), SMALL_SHORT_SIDE, split="train")
    prompts = [p for row in split for p in row["prompts"]]
    assert prompts and all(set(p) == {"box", "label", *SIGNAL_FIELDS} for p in prompts)
    # the box predictor: its mask is its box, so it fits it exactly and fills it; no SAM stability
    assert all(p["box_fit"] == 1.0 and p["fill"] == 1.0 and p["stability"] is None for p in prompts)
    assert all(0.0 < p["visible"] <= 1.0 for p in prompts)
    with_depth = [p for p in prompts if p["depth_spread"] is not None]
    assert with_depth and all(p["depth_points"] >= MIN_DEPTH_POINTS and p["depth_spread"] >= 0 for p in with_depth)
    assert all(p["depth_points"] < MIN_DEPTH_POINTS for p in prompts if p["depth_spread"] is None)
    # torch rows carry them too (a null stability reads as NaN)
    row = with_torch_images(split, ["prompts"])[0]
    assert set(row["prompts"]) == {"box", "label", *SIGNAL_FIELDS}
    assert row["prompts"]["stability"].isnan().all() and (row["prompts"]["fill"] == 1).all()


def test_builds_store_the_unprompted_boxes_with_why(built_zod_sam, small_zod_tree):
    """Every stored unprompted box is a raw box of its frame (clipped) that broke the rule it names."""
    import datasets

    from zod_sam_dataset.config import PromptConfig, ZodSourceConfig
    from zod_sam_dataset.prompts import DROP_REASONS
    from zod_sam_dataset.reading import with_torch_images
    from zod_sam_dataset.sources.zod import ZodSource

    out, _ = built_zod_sam
    split = datasets.load_dataset(str(out), SMALL_SHORT_SIDE, split="train")
    assert split.features["unprompted"].feature["reason"].names == list(DROP_REASONS)
    rules = PromptConfig()
    source = ZodSource(small_zod_tree[0], ZodSourceConfig(version="mini"))
    reasons = []
    for row in split:
        for box in row["unprompted"]:
            x1, y1, x2, y2 = box["box"]
            w, h = x2 - x1, y2 - y1
            reason = DROP_REASONS[box["reason"]]
            reasons.append(reason)
            smallest = rules.min_size[LABEL_NAMES[box["label"]]]
            if reason == "too_small":
                assert min(w, h) < smallest
            elif reason == "too_large":
                assert min(w, h) >= smallest and (w > 0.4 * 640 or h > 0.4 * 360)
            elif reason == "aspect":
                assert max(w, h) / min(w, h) > rules.max_aspect
            elif reason == "merged":  # inside the union prompt box of its class it grew
                assert any(p["label"] == box["label"] and p["box"][0] <= x1 + 1e-3 and p["box"][1] <= y1 + 1e-3
                           and p["box"][2] >= x2 - 1e-3 and p["box"][3] >= y2 - 1e-3 for p in row["prompts"])
            else:
                pytest.fail(f"reason {reason} cannot occur with the default prompt config")
            assert 0 <= x1 < x2 <= 640 and 0 <= y1 < y2 <= 360
        frame = source.read(row["frame_id"], with_lidar=False)
        raw = {tuple(np.round(b, 2)) for b in np.clip(frame.boxes, 0, [640, 360, 640, 360])}
        assert {tuple(np.round(u["box"], 2)) for u in row["unprompted"]} <= raw
    assert {"too_small"} <= set(reasons)  # the small camera drops boxes: the test says something
    row = with_torch_images(split, ["unprompted"])[0]
    assert set(row["unprompted"]) == {"box", "label", "reason"} and row["unprompted"]["box"].shape[1:] == (4,)


def test_grabcut_signals_follow_its_fill_and_fallback(small_zod_tree):
    from zod_sam_dataset.config import GrabCutPredictorConfig, ZodBuildConfig, ZodSourceConfig
    from zod_sam_dataset.pipeline import annotate_frame, render_examples
    from zod_sam_dataset.predictors import make_predictor
    from zod_sam_dataset.sources.zod import ZodSource

    root, ids = small_zod_tree
    config = ZodBuildConfig(source=ZodSourceConfig(version="mini"), predictor=GrabCutPredictorConfig(working_long_side=320))
    source = ZodSource(root, config.source, config.lidar)
    predictor = make_predictor(config.predictor)
    prompts = []
    for frame_id in ids[:3]:
        frame = source.read(frame_id)
        prompts += render_examples(frame, annotate_frame(frame, config, predictor), config, ("frames-768",))["frames-768"]["prompts"]
    kept = [p for p in prompts if p["score"] >= config.predictor.grabcut_min_fill and p["score"] < 1]
    fallback = [p for p in prompts if p["score"] < config.predictor.grabcut_min_fill]
    assert kept, "no GrabCut mask was kept: the test would say nothing"
    # a kept GrabCut mask lies inside its box: its fill is its score (the box's foreground fraction)
    assert all(p["fill"] == pytest.approx(p["score"], abs=1e-6) and p["box_fit"] <= 1 for p in kept)
    assert all(p["fill"] == 1.0 for p in fallback)  # replaced by the box


def test_a_sam_build_stores_its_stability(small_zod_tree):
    from sam_fixtures import build_tiny_sam
    from zod_sam_dataset.config import SamPredictorConfig, ZodBuildConfig, ZodSourceConfig
    from zod_sam_dataset.pipeline import annotate_frame, render_examples
    from zod_sam_dataset.predictors import SamMaskPredictor
    from zod_sam_dataset.sources.zod import ZodSource

    root, ids = small_zod_tree
    config = ZodBuildConfig(source=ZodSourceConfig(version="mini"), predictor=SamPredictorConfig(working_long_side=256))
    predictor = SamMaskPredictor(build_tiny_sam(), config.predictor)
    frame = ZodSource(root, config.source, config.lidar).read(ids[0])
    annotation = annotate_frame(frame, config, predictor)
    prompts = render_examples(frame, annotation, config, ("frames-768",))["frames-768"]["prompts"]
    direct = predictor.predict(frame.image, annotation.boxes)
    assert prompts and [p["stability"] for p in prompts] == pytest.approx(direct.stability.tolist(), nan_ok=True)
    assert any(p["stability"] is not None for p in prompts)
    assert [p["score"] for p in prompts] == pytest.approx(direct.scores.tolist())
