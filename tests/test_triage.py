"""``zod-sam triage``: scoring, the review folder, the accept list rebuilt, calibration, bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy import stats

from helpers import SMALL_SHORT_SIDE, SMALL_SQUARE
from zod_sam_dataset.cli import main
from zod_sam_dataset.config import ConfigError, load_config
from zod_sam_dataset.taxonomy import LABEL_NAMES
from zod_sam_dataset.triage.config import FEATURES, FrameQualityConfig, MaskWeights, TriageConfig
from zod_sam_dataset.prompts import DROP_REASONS
from zod_sam_dataset.triage.scoring import COVERAGE_CELLS, DEPTH_SPREAD_CAP, frame_quality, mask_quality, missed_pixels

CAMERA = ["--camera-size", "640x360"]  # the small test tree's camera


def test_q_is_the_documented_sigmoid():
    weights = MaskWeights(bias=-0.5, class_bias={"sign": -1.0}, score=2.0, stability=1.5, box_fit=0.7, fill=-0.3, visible=0.4,
                          depth_spread=-0.8, depth_missing=0.25, log_area=0.1)
    prompts = [
        {"box": [0, 0, 100, 50], "label": 3, "score": 0.9, "stability": 0.8, "box_fit": 0.95, "fill": 0.6, "visible": 1.0,
         "depth_spread": 5.0, "depth_points": 40},
        {"box": [10, 10, 20, 30], "label": 2, "score": 0.4, "stability": None, "box_fit": 0.5, "fill": 0.9, "visible": 0.2,
         "depth_spread": None, "depth_points": 3},
    ]
    first = -0.5 - 1.0 + 2.0 * 0.9 + 1.5 * 0.8 + 0.7 * 0.95 - 0.3 * 0.6 + 0.4 - 0.8 * DEPTH_SPREAD_CAP + 0.1 * np.log10(5000)
    second = -0.5 + 2.0 * 0.4 + 0.7 * 0.5 - 0.3 * 0.9 + 0.4 * 0.2 + 0.25 + 0.1 * np.log10(200)
    np.testing.assert_allclose(mask_quality(prompts, weights), 1 / (1 + np.exp(-np.array([first, second]))), rtol=1e-12)


def test_frame_quality_pools_classes_by_area_then_min_and_mean():
    prompts = [
        {"box": [0, 0, 10, 10], "label": 2, "fill": 1.0, "visible": 1.0},    # vehicle, 100 px
        {"box": [0, 0, 30, 10], "label": 2, "fill": 0.5, "visible": 0.5},    # vehicle, 75 px
        {"box": [0, 0, 10, 10], "label": 5, "fill": 0.4, "visible": None},   # pedestrian, 40 px
    ]
    q = np.array([0.9, 0.2, 0.6])
    vehicle, pedestrian = (0.9 * 100 + 0.2 * 75) / 175, 0.6
    assert frame_quality(prompts, q, FrameQualityConfig(worst_weight=1.0)) == pytest.approx(min(vehicle, pedestrian))
    assert frame_quality(prompts, q, FrameQualityConfig(worst_weight=0.0)) == pytest.approx((vehicle + pedestrian) / 2)
    assert frame_quality(prompts, q, FrameQualityConfig(classes=("pedestrian",))) == pytest.approx(0.6)
    assert frame_quality(prompts, q, FrameQualityConfig(classes=("sign",))) == 1.0  # no critical-class mask


def test_frame_quality_discounts_each_class_by_its_missed_pixels():
    reason = {name: code for code, name in enumerate(DROP_REASONS)}
    prompts = [
        {"box": [0, 0, 100, 100], "label": 2, "fill": 1.0, "visible": 1.0},  # vehicle, 10000 px
        {"box": [300, 0, 400, 50], "label": 5, "fill": 0.5, "visible": 1.0},  # pedestrian, 2500 px
    ]
    unprompted = [
        {"box": [50, 0, 250, 100], "label": 2, "reason": reason["too_large"]},  # a quarter under the vehicle box: 15000 px uncovered
        {"box": [10, 10, 90, 90], "label": 2, "reason": reason["merged"]},  # inside the prompt it merged into: nothing missed
        {"box": [500, 0, 510, 100], "label": 3, "reason": reason["aspect"]},  # the frame's only sign: 1000 px
        {"box": [320, 10, 330, 20], "label": 5, "reason": reason["too_small"]},  # inside the pedestrian box
    ]
    q = np.array([0.8, 0.6])
    config = FrameQualityConfig(missed_weight={"too_large": 0.5, "aspect": 2.0})
    vehicle, sign, pedestrian = 0.8 * 10000 / (10000 + 0.5 * 15000), 0.0, 0.6
    # the coverage grid has cells of 510 / COVERAGE_CELLS px here: counts within a percent
    missed = missed_pixels(prompts, unprompted)
    np.testing.assert_allclose(missed[[0, 1]][:, [reason["too_large"], reason["aspect"]]], [[15000, 0], [0, 1000]], rtol=0.01)
    assert missed.sum() == pytest.approx(16000, rel=0.01)
    assert frame_quality(prompts, q, config, unprompted) == pytest.approx((vehicle + sign + pedestrian) / 3, rel=0.01)
    assert frame_quality(prompts, q, config.model_copy(update={"worst_weight": 1.0}), unprompted) == 0.0  # the sign class is missed
    assert frame_quality(prompts, q, config) == pytest.approx((0.8 + 0.6) / 2)  # without them: the masks alone
    ignore_signs = config.model_copy(update={"missed_weight": {**config.missed_weight, "aspect": 0.0}})
    assert frame_quality(prompts, q, ignore_signs, unprompted) == pytest.approx((vehicle + pedestrian) / 2, rel=0.01)
    assert frame_quality([], np.zeros(0), config, unprompted[2:3]) == 0.0  # only a missed object: its class IoU is 0
    for bad, message in (({"reason": 7}, "not a drop reason"), ({"reason": -1}, "not a drop reason"), ({"label": 1}, "not an object class"),
                         ({"box": [0, float("nan"), 5, 5]}, "non-finite")):
        with pytest.raises(ValueError, match=message):
            missed_pixels(prompts, [{**unprompted[0], **bad}])


def test_missed_pixels_count_the_uncovered_pixels_exactly_on_a_pixel_grid():
    """Integer boxes over an extent of COVERAGE_CELLS pixels: one cell is one pixel, so the count is exact."""
    rng = np.random.default_rng(4)
    size = COVERAGE_CELLS
    for _ in range(20):
        def boxes(count):
            corners = rng.integers(0, size, (count, 2, 2))
            return np.concatenate([corners.min(axis=1), corners.max(axis=1) + 1], axis=1)

        prompt_boxes, dropped = boxes(rng.integers(0, 8)), boxes(rng.integers(1, 8))
        dropped[0] = [size - 40, size - 30, size, size]  # the extent reaches the grid's size
        labels, reasons = rng.choice([2, 3, 4, 5], len(dropped)), rng.integers(0, len(DROP_REASONS), len(dropped))
        covered = np.zeros((size, size), dtype=bool)
        for x0, y0, x1, y1 in prompt_boxes:
            covered[y0:y1, x0:x1] = True
        want = np.zeros((4, len(DROP_REASONS)))
        for (x0, y0, x1, y1), label, reason in zip(dropped, labels, reasons):
            want[label - 2, reason] += np.count_nonzero(~covered[y0:y1, x0:x1])
        prompts = [{"box": b.tolist(), "label": 2} for b in prompt_boxes]
        unprompted = [{"box": b.tolist(), "label": int(l), "reason": int(r)} for b, l, r in zip(dropped, labels, reasons)]
        np.testing.assert_allclose(missed_pixels(prompts, unprompted), want)


def test_fit_frame_recovers_the_missed_weights_that_made_the_mious():
    from zod_sam_dataset.triage.calibrate import FrameSample, fit_frame

    rng = np.random.default_rng(2)
    reason = {name: code for code, name in enumerate(DROP_REASONS)}
    truth = FrameQualityConfig(missed_weight={"too_large": 0.4, "aspect": 2.5, "too_small": 0.0})
    weights = MaskWeights(bias=0.5)  # every q is sigmoid(0.5)
    samples = []
    for index in range(40):
        prompts = [{"box": [0, 0, float(rng.integers(50, 200)), 100.0], "label": int(label), "fill": 1.0, "visible": 1.0}
                   for label in rng.choice([2, 3, 5], 3, replace=False)]
        unprompted = [{"box": [300.0, 0.0, 300.0 + float(rng.integers(10, 300)), 100.0], "label": int(rng.choice([2, 3, 5])),
                       "reason": reason[name]} for name in rng.choice(["too_large", "aspect", "too_small"], 2)]
        miou = frame_quality(prompts, mask_quality(prompts, weights), truth, unprompted)
        samples.append(FrameSample(f"{index:06d}", "day_fair", prompts, unprompted, np.zeros(3), miou, 0))
    fitted = fit_frame(samples, weights, FrameQualityConfig())
    assert fitted.worst_weight == 0.0
    assert fitted.missed_weight["too_large"] == pytest.approx(0.4, abs=0.02) and fitted.missed_weight["aspect"] == pytest.approx(2.5, abs=0.05)
    assert fitted.missed_weight["too_small"] < 0.02
    assert fitted.missed_weight["top_k"] == 1.0  # no frame shows it: the ridge keeps 1


def test_triage_config_is_strict_and_round_trips(tmp_path):
    from zod_sam_dataset.triage.run import write_triage_config

    for bad in ({"weights": {"grabcut": {"scor": 1.0}}}, {"weights": {"yolo": {}}}, {"frame": {"box": {"worst_weight": 2}}},
                {"weights": {"box": {"class_bias": {"tree": 1.0}}}}, {"low_q": float("nan")}, {"frame": {"box": {"classes": []}}},
                {"frame": {"worst_weight": 0.5}}, {"frame": {"sam": {"missed_weight": {"occluded": 1.0}}}},
                {"frame": {"grabcut": {"missed_weight": {"aspect": -0.1}}}}):
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(bad).replace("NaN", "NaN"))
        with pytest.raises(ConfigError):
            load_config(path, TriageConfig)
    config = TriageConfig(weights={"box": MaskWeights(bias=0.3)}, threshold=0.62)
    write_triage_config(config, tmp_path / "triage.yaml")
    loaded = load_config(tmp_path / "triage.yaml", TriageConfig)
    assert loaded == config and loaded.weights["grabcut"] == TriageConfig().weights["grabcut"]  # defaults fill the rest


@pytest.fixture(scope="module")
def triaged(built_zod_sam, tmp_path_factory):
    """(dataset folder, review folder, review.json) of ``zod-sam triage`` on the session build, keeping 3 frames."""
    out, _ = built_zod_sam
    review = tmp_path_factory.mktemp("triage") / "review"
    assert main(["triage", str(out), "--output", str(review), "--keep", "3", *CAMERA]) == 0
    return out, review, json.loads((review / "review.json").read_text())


def test_review_json_ranks_every_frame_with_every_mask(triaged):
    out, review, document = triaged
    rows = {}
    for shard in sorted((out / "data" / SMALL_SHORT_SIDE).glob("*.parquet")):
        split = shard.name.split("-")[0]
        for row in pq.read_table(shard, columns=["frame_id", "prompts", "unprompted"]).to_pylist():
            rows[row["frame_id"]] = (split, row["prompts"], row["unprompted"])
    assert document["schema_version"] == 1 and document["dataset"]["predictor"] == "box" and document["missing_signals"] == []
    assert any(f["unprompted"] for f in document["frames"])  # the small camera drops boxes: the checks below say something
    frames = document["frames"]
    assert sorted(f["frame_id"] for f in frames) == sorted(rows)
    assert [f["quality"] for f in frames] == sorted(f["quality"] for f in frames)  # worst first
    weights, pooling = TriageConfig().weights["box"], TriageConfig().frame["box"]
    for frame in frames:
        split, prompts, unprompted = rows[frame["frame_id"]]
        assert frame["split"] == split and [m["index"] for m in frame["masks"]] == list(range(len(prompts)))
        np.testing.assert_allclose([m["q"] for m in frame["masks"]], mask_quality(prompts, weights), atol=1e-6)
        assert frame["quality"] == pytest.approx(frame_quality(prompts, mask_quality(prompts, weights), pooling, unprompted), abs=1e-6)
        assert [(u["label"], u["reason"]) for u in frame["unprompted"]] == [(LABEL_NAMES[u["label"]], DROP_REASONS[u["reason"]]) for u in unprompted]
        for mask, prompt in zip(frame["masks"], prompts):
            assert mask["label"] == LABEL_NAMES[prompt["label"]] and mask["depth_points"] == prompt["depth_points"]
    accepted = (review / "accept.txt").read_text().split()
    rejected = (review / "reject.txt").read_text().split()
    best = sorted(frames, key=lambda f: -f["quality"])[:3]
    assert accepted == sorted(f["frame_id"] for f in best) and sorted(accepted + rejected) == sorted(rows)
    assert sorted(p.name for p in (review / "thumbnails").iterdir()) == sorted(f"{f}.jpg" for f in rows)
    html = (review / "index.html").read_text()
    assert "http://" not in html.replace("http://www.w3.org/2000/svg", "") and "https://" not in html  # nothing to fetch


def test_accept_list_rebuilds_the_accepted_subset_and_a_second_triage_keeps_foreign_files(triaged, small_zod_tree, small_build_config_file, tmp_path):
    out, review, _ = triaged
    root, _ = small_zod_tree
    rebuilt = tmp_path / "accepted"
    argv = ["build", "zod", str(rebuilt), "--zod-root", str(root), "--config", str(small_build_config_file), "--frames", str(review / "accept.txt")]
    assert main(argv) == 0
    built = sorted(json.loads((rebuilt / "manifest.json").read_text())["frames"].items())
    assert dict(built)["built"] == 3
    kept = tmp_path / "review-again"
    shutil.copytree(review, kept)
    (kept / "notes.txt").write_text("mine")
    (kept / "thumbnails" / "999999.jpg").write_bytes(b"stale")  # a frame the new review does not show
    assert main(["triage", str(rebuilt), "--output", str(kept), "--threshold", "0", *CAMERA]) == 0
    again = json.loads((kept / "review.json").read_text())
    assert sorted(f["frame_id"] for f in again["frames"]) == (review / "accept.txt").read_text().split()
    assert (kept / "accept.txt").read_text() == (review / "accept.txt").read_text()  # threshold 0 accepts all three
    assert (kept / "notes.txt").read_text() == "mine" and not (kept / "thumbnails" / "999999.jpg").exists()
    assert len(list((kept / "thumbnails").iterdir())) == 3


def _strip_signals(folder):
    """Rewrite every shard as a build before the signals wrote it: prompts of box, label and score only, no unprompted column."""
    for shard in folder.glob("data/*/*.parquet"):
        table = pq.read_table(shard)
        old_type = pa.list_(pa.struct([f for f in table.schema.field("prompts").type.value_type if f.name in ("box", "label", "score")]))
        prompts = pa.array([[{k: p[k] for k in ("box", "label", "score")} for p in row] for row in table.column("prompts").to_pylist()], old_type)
        metadata = dict(table.schema.metadata)
        metadata.pop(b"huggingface", None)
        table = table.set_column(table.schema.get_field_index("prompts"), pa.field("prompts", old_type), prompts).replace_schema_metadata(metadata)
        table = table.drop_columns(["unprompted"])
        pq.write_table(table, shard)


def test_a_dataset_without_signals_is_refused_with_the_rebuild_line_or_recomputed(built_zod_sam, triaged, tmp_path, capsys):
    out, _, document = triaged
    old = tmp_path / "old"
    shutil.copytree(out, old)
    _strip_signals(old)
    review = tmp_path / "review"
    assert main(["triage", str(old), "--output", str(review), *CAMERA]) == 2
    error = capsys.readouterr().err.strip()
    assert error.count("\n") == 0 and "built before the triage signals" in error and "stability" in error
    assert "zod-sam build zod" in error and "--recompute-signals" in error and "unprompted boxes" in error and "cannot be recomputed" in error
    assert not (review / "review.json").exists()
    assert main(["triage", str(old), "--output", str(review), "--recompute-signals", *CAMERA]) == 0
    recomputed = json.loads((review / "review.json").read_text())
    assert set(recomputed["missing_signals"]) == {"stability", "box_fit", "fill", "visible", "depth_spread", "depth_points", "unprompted"}
    assert all(f["unprompted"] == [] for f in recomputed["frames"])  # not in the rows: the masks alone
    stored = {f["frame_id"]: f["masks"] for f in document["frames"]}
    for frame in recomputed["frames"]:
        for mask, original in zip(frame["masks"], stored[frame["frame_id"]]):
            assert mask["stability"] is None and mask["score"] == original["score"]
            # box masks: recomputed from the 768 label map, within the resampling of a working-grid box
            assert mask["visible"] == pytest.approx(original["visible"], abs=0.15)
            assert mask["fill"] == pytest.approx(1.0, abs=0.35)
    points = [(m["depth_points"], o["depth_points"]) for f in recomputed["frames"] for m, o in zip(f["masks"], stored[f["frame_id"]])]
    assert stats.spearmanr(*zip(*points)).statistic > 0.8  # the same LiDAR points, on a slightly other grid
    assert main(["stats", str(old), "--json", str(tmp_path / "stats.json")]) == 0  # Table I still; quality: why not
    assert "Frame quality (triage): not available" in capsys.readouterr().out

    # a build with the signals but no unprompted column: only that is missing, and the masks alone score the frames
    signals_only = tmp_path / "signals-only"
    shutil.copytree(out, signals_only)
    for shard in signals_only.glob("data/*/*.parquet"):
        pq.write_table(pq.read_table(shard).drop_columns(["unprompted"]), shard)
    assert main(["triage", str(signals_only), "--output", str(review), *CAMERA]) == 2
    error = capsys.readouterr().err
    assert "it has no unprompted column" in error and "prompts lack" not in error
    assert main(["triage", str(signals_only), "--output", str(review), "--recompute-signals", *CAMERA]) == 0
    assert "no unprompted column" in capsys.readouterr().out
    alone = json.loads((review / "review.json").read_text())
    assert alone["missing_signals"] == ["unprompted"]
    config = TriageConfig()
    def masks_only(frame):
        prompts = [{**m, "label": LABEL_NAMES.index(m["label"])} for m in frame["masks"]]
        return frame_quality(prompts, np.array([m["q"] for m in frame["masks"]]), config.frame["box"])

    masks_only = {f["frame_id"]: masks_only(f) for f in document["frames"]}
    assert {f["frame_id"]: f["quality"] for f in alone["frames"]} == pytest.approx(masks_only, abs=1e-5)


def test_bad_folders_are_refused_in_one_line(built_zod_sam, tmp_path, capsys):
    out, _ = built_zod_sam
    hostile = tmp_path / "hostile"
    shutil.copytree(out, hostile)
    shard = sorted((hostile / "data" / SMALL_SHORT_SIDE).glob("train-*.parquet"))[0]
    table = pq.read_table(shard)
    ids = table.column("frame_id").to_pylist()
    table = table.set_column(table.schema.get_field_index("frame_id"), "frame_id", pa.array(["../../escape"] + ids[1:]))
    pq.write_table(table, shard)
    bad_reason = tmp_path / "bad-reason"
    shutil.copytree(out, bad_reason)
    for shard in sorted((bad_reason / "data" / SMALL_SHORT_SIDE).glob("*.parquet")):
        table = pq.read_table(shard)
        rows = table.column("unprompted").to_pylist()
        if any(rows):
            rows = [[{**u, "reason": 99} for u in row] for row in rows]
            column = table.schema.get_field_index("unprompted")
            pq.write_table(table.set_column(column, table.schema.field(column), pa.array(rows, table.schema.field(column).type)), shard)
    old_names = tmp_path / "old-names"  # built before the names followed the sizes: frames-768 at a 180 px short side
    shutil.copytree(out, old_names)
    (old_names / "data" / SMALL_SHORT_SIDE).rename(old_names / "data" / "frames-768")
    manifest = json.loads((old_names / "manifest.json").read_text())
    (old_names / "manifest.json").write_text(json.dumps({**manifest, "geometries": ["frames-768"]}))
    iseauto = tmp_path / "iseauto"
    iseauto.mkdir()
    (iseauto / "manifest.json").write_text(json.dumps({"dataset": "iseauto-sam", "config": {"predictor": {"backend": "grabcut"}}}))
    cases = [
        (["triage", str(iseauto), "--output", str(tmp_path / "r")], "Iseauto-SAM build"),
        (["triage", str(hostile), "--output", str(tmp_path / "r"), *CAMERA], "'../../escape' is not a 6-digit ZOD frame id"),
        (["triage", str(bad_reason), "--output", str(tmp_path / "r"), *CAMERA], "reason 99 is not a drop reason id"),
        (["triage", str(tmp_path), "--output", str(tmp_path / "r")], "no manifest.json"),
        (["triage", str(out), "--output", str(out / "review")], "inside the dataset folder"),
        (["triage", str(out), "--output", str(tmp_path / "r")], "pass --camera-size"),  # the default ZOD camera does not fit
        (["triage", str(old_names), "--output", str(tmp_path / "r")], "pass --camera-size"),
        (["triage", str(out), "--output", str(tmp_path / "r"), "--calibrate", str(tmp_path)], "takes no dataset folder"),
        (["triage", "--output", str(tmp_path / "r")], "name the built dataset folder"),
        (["triage", str(out), "--geometry", "frames-500", "--output", str(tmp_path / "r")], f"no geometry 'frames-500' in {out}; it has: {SMALL_SHORT_SIDE}, {SMALL_SQUARE}"),
    ]
    for argv, message in cases:
        assert main(argv) == 2, argv
        error = capsys.readouterr().err.strip()
        assert error.startswith("zod-sam: error:") and message in error and "\n" not in error
    assert not (tmp_path / "escape.jpg").exists() and not (tmp_path / "r" / "review.json").exists()


def test_calibration_fits_weights_that_track_the_true_iou(small_zod_tree, tmp_path, capsys):
    from helpers import write_small_tree
    from zod_sam_dataset.config import BoxPredictorConfig, ZodBuildConfig, ZodSourceConfig
    from zod_sam_dataset.predictors import make_predictor
    from zod_sam_dataset.triage.calibrate import collect, fit_weights, mask_metrics

    build = tmp_path / "build.json"
    config = ZodBuildConfig(source=ZodSourceConfig(version="mini"), predictor=BoxPredictorConfig(working_long_side=320))
    build.write_text(config.model_dump_json())
    output = tmp_path / "triage.yaml"
    small_root, _ = small_zod_tree  # 6 frames: too few masks to fit 13 weights
    assert main(["triage", "--calibrate", str(small_root), "--build-config", str(build), "--output", str(output)]) == 2
    assert "calibrating needs at least 20" in capsys.readouterr().err and not output.exists()
    root = tmp_path / "tree"
    write_small_tree(root, frames=16, seed=8)
    assert main(["triage", "--calibrate", str(root), "--build-config", str(build), "--output", str(output)]) == 0
    fitted = load_config(output, TriageConfig)
    assert fitted.weights["box"] != TriageConfig().weights["box"] and str(root) in fitted.calibration
    printed = json.loads(capsys.readouterr().out.rsplit("\nwrote", 1)[0])
    assert printed["backend"] == "box" and printed["frames"] == 16
    samples = collect(root, config, make_predictor(config.predictor))
    truth = np.concatenate([s.true_iou for s in samples])
    assert 0.2 < truth.mean() < 1.0 and truth.std() > 0.05  # box masks are neither perfect nor alike
    q = np.concatenate([mask_quality(s.prompts, fitted.weights["box"]) for s in samples])
    untrained = np.mean((0.5 - truth) ** 2)
    assert np.mean((q - truth) ** 2) < 0.6 * untrained  # the fit explains a good part of the error
    assert mask_metrics(samples, fit_weights(samples))["spearman"] > 0.3
    assert set(FEATURES) <= set(MaskWeights.model_fields)


def test_truth_without_instances_is_the_class_inside_the_box(small_zod_tree, tmp_path):
    """A hand-checked tree has label truth only: a box mask's true IoU is then the class's share of its box."""
    import cv2

    from zod_sam_dataset.config import BoxPredictorConfig, ZodBuildConfig, ZodSourceConfig
    from zod_sam_dataset.pipeline import annotate_frame
    from zod_sam_dataset.predictors import make_predictor
    from zod_sam_dataset.predictors.base import box_pixel_bounds
    from zod_sam_dataset.sources.zod import ZodSource
    from zod_sam_dataset.triage.truth import prompt_truth_iou

    root, ids = small_zod_tree
    labels_only = tmp_path / "tree"
    shutil.copytree(root, labels_only, ignore=shutil.ignore_patterns("*_instances.png"))
    config = ZodBuildConfig(source=ZodSourceConfig(version="mini"), predictor=BoxPredictorConfig(working_long_side=320))
    frame = ZodSource(labels_only, config.source).read(ids[1], with_lidar=False)
    annotation = annotate_frame(frame, config, make_predictor(config.predictor))
    grid = (annotation.fused.shape[1], annotation.fused.shape[0])
    iou = prompt_truth_iou(labels_only, ids[1], annotation.regions, annotation.boxes, annotation.labels, annotation.rows,
                           len(frame.boxes), annotation.working_scale, grid)
    truth = cv2.resize(cv2.imread(str(labels_only / "truth" / f"{ids[1]}.png"), cv2.IMREAD_UNCHANGED), grid, interpolation=cv2.INTER_NEAREST)
    bounds = box_pixel_bounds(annotation.boxes * annotation.working_scale, grid)
    want = [np.mean(truth[v0:v1, u0:u1] == label) for (u0, v0, u1, v1), label in zip(bounds, annotation.labels)]
    np.testing.assert_allclose(iou, want, rtol=1e-9)
    assert len(iou) and (np.array(want) < 1).all()
    with_instances = prompt_truth_iou(root, ids[1], annotation.regions, annotation.boxes, annotation.labels, annotation.rows,
                                      len(frame.boxes), annotation.working_scale, grid)
    assert (with_instances <= np.array(want) + 1e-9).all()  # the object alone is a part of its class in the box


def test_card_and_stats_carry_the_quality_section(triaged, tmp_path, capsys):
    out, _, document = triaged
    card = (out / "README.md").read_text()
    assert "## Label quality (triage)" in card and "](figures/quality.png)" in card
    manifest = json.loads((out / "manifest.json").read_text())
    assert "figures/quality.png" in manifest["outputs"]
    qualities = [f["quality"] for f in document["frames"]]
    assert main(["stats", str(out), "--geometry", "frames-768", "--json", str(tmp_path / "stats.json")]) == 0
    printed = capsys.readouterr().out
    assert "Frame quality (triage, box predictor" in printed and "| all |" in printed
    quality = json.loads((tmp_path / "stats.json").read_text())["quality"]
    assert quality["conditions"]["all"]["frames"] == len(qualities)
    assert quality["conditions"]["all"]["mean"] == pytest.approx(np.mean(qualities), abs=1e-4)
    assert sum(quality["conditions"]["all"]["histogram"]) == len(qualities)
    # the square geometry holds the same prompts; one split only
    review = tmp_path / "square"
    assert main(["triage", str(out), "--geometry", "frames-384", "--split", "train", "--output", str(review), *CAMERA]) == 0
    square = json.loads((review / "review.json").read_text())
    assert square["dataset"]["geometry"] == SMALL_SQUARE  # the default name read the folder's square config
    assert {f["split"] for f in square["frames"]} == {"train"}
    by_id = {f["frame_id"]: f["quality"] for f in document["frames"]}
    assert all(f["quality"] == pytest.approx(by_id[f["frame_id"]]) for f in square["frames"])
