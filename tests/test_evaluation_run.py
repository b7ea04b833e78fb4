"""zod-sam eval: predictions folder and model routes, their errors, and model score == saved-predictions score."""

from __future__ import annotations

import json

import cv2
import datasets
import numpy as np
import pytest

from helpers import SMALL_SQUARE
from zod_sam_dataset.cli import main
from zod_sam_dataset.evaluation.predictions import PredictionsError
from zod_sam_dataset.evaluation.run import evaluate_split, open_eval_split
from zod_sam_dataset.reading import with_torch_images
from zod_sam_dataset.records import format_table, read_record
from zod_sam_dataset.taxonomy import training_preset

SPLIT = "train"  # three frames of the small build


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("hf-eval"))


@pytest.fixture(scope="module")
def truth_predictions(built_zod_sam, tmp_path_factory, cache):
    """(folder, ignore pixels): each frame's camera_label mapped through zod-baseline (ignore -> background)."""
    out, _ = built_zod_sam
    data = open_eval_split(out, "frames-384", SPLIT, cache_dir=cache)
    table = training_preset("zod-baseline").lookup_table(0, "background")
    folder = tmp_path_factory.mktemp("truth-predictions")
    ignored = 0
    for row in with_torch_images(data.dataset, ["frame_id", "camera_label"]):
        label = row["camera_label"][0].numpy()
        cv2.imwrite(str(folder / f"{row['frame_id']}.png"), table[label])
        ignored += int(np.count_nonzero(label == 1))
    return folder, ignored


@pytest.fixture(autouse=True)
def _hf_cache(monkeypatch, cache):
    monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", cache)


def _evaluate(out, cache, **options):
    return evaluate_split(out, geometry="frames-384", split=SPLIT, cache_dir=cache, **options)


@pytest.mark.parametrize("protocol", ["clft", "standard"])
def test_truth_as_predictions_scores_perfectly(built_zod_sam, truth_predictions, cache, protocol):
    out, _ = built_zod_sam
    assert truth_predictions[1] > 0  # the build has ignore pixels, so the protocols differ
    record = _evaluate(out, cache, predictions=truth_predictions[0], protocol=protocol)
    everything = record.groups["all"]
    assert everything.frames == 3 and record.source.kind == "predictions" and len(record.source.predictions_sha256) == 64
    present = [name for name, value in everything.iou.items() if value is not None]
    assert "vehicle" in present and all(everything.iou[name] == 1.0 for name in present)
    if protocol == "standard":
        assert everything.miou == 1.0 and everything.aacc == 1.0
    else:  # an absent class counts 0 in the clft mIoU
        assert everything.miou == pytest.approx(len(present) / 3)
        assert record.overall is not None and set(record.groups) >= {"all", *record.conditions}
    matrix = np.array(everything.confusion)
    ignored = truth_predictions[1] if protocol == "standard" else 0
    assert matrix.sum() == 3 * 96 * 96 - ignored and np.count_nonzero(matrix - np.diag(np.diag(matrix))) == 0


def test_model_score_equals_its_saved_predictions(built_zod_sam, cache, tmp_path):
    out, _ = built_zod_sam
    saved = tmp_path / "saved"
    from_model = _evaluate(out, cache, model="clft_tiny", mode="rgb", batch_size=2, num_workers=0, save_predictions=saved)
    assert sorted(p.stem for p in saved.iterdir()) == sorted(open_eval_split(out, "frames-384", SPLIT, cache_dir=cache).frame_ids)
    from_files = _evaluate(out, cache, predictions=saved)
    assert from_model.groups == from_files.groups and from_model.overall == from_files.overall
    assert from_model.source.kind == "model" and from_model.source.weights_sha256 is None
    assert from_model.environment["device"] == "cpu" and "torch" in from_model.environment


def test_cli_eval_writes_the_record_and_prints_table_three(built_zod_sam, truth_predictions, tmp_path, capsys):
    out, _ = built_zod_sam
    record_path = tmp_path / "record.json"
    code = main(["eval", "--dataset", str(out), "--split", SPLIT, "--predictions", str(truth_predictions[0]), "--output", str(record_path)])
    assert code == 0
    record = read_record(record_path)
    assert record.dataset.geometry == SMALL_SQUARE  # the default --geometry frames-384 scored the folder's square config
    assert list(json.loads(record_path.read_text())) == [
        "schema_version", "protocol", "classes", "preset", "source", "dataset", "frame_selection", "groups", "overall",
        "environment",
    ]
    printed = capsys.readouterr().out
    assert format_table(record) in printed
    assert "| condition | vehicle | sign | human | mIoU |" in printed


def test_the_old_config_spellings_still_work_with_a_deprecation_warning(built_zod_sam, truth_predictions, cache, tmp_path, capsys):
    out, _ = built_zod_sam
    current = _evaluate(out, cache, predictions=truth_predictions[0])
    with pytest.warns(DeprecationWarning, match=r"evaluate_split\(config=\.\.\.\) is deprecated, use geometry=\.\.\."):
        old = evaluate_split(out, config="frames-384", split=SPLIT, cache_dir=cache, predictions=truth_predictions[0])
    assert old.dataset == current.dataset and old.groups == current.groups
    with pytest.raises(TypeError, match="got both config= and geometry="):
        evaluate_split(out, config="frames-384", geometry="frames-384", predictions=truth_predictions[0])
    with pytest.warns(DeprecationWarning, match=r"open_eval_split\(config=\.\.\.\)"):
        assert open_eval_split(out, config="frames-384", split=SPLIT, cache_dir=cache).geometry == SMALL_SQUARE
    record_path = tmp_path / "record.json"
    argv = ["eval", "--dataset", str(out), "--split", SPLIT, "--config", "frames-384", "--predictions", str(truth_predictions[0])]
    assert main([*argv, "--output", str(record_path)]) == 0
    assert capsys.readouterr().err == "zod-sam: warning: zod-sam eval --config is deprecated, use --geometry\n"
    assert json.loads(record_path.read_text())["dataset"]["geometry"] == SMALL_SQUARE  # the square config, frames-96


def _copy(folder, tmp_path):
    target = tmp_path / "predictions"
    target.mkdir()
    for path in folder.iterdir():
        (target / path.name).write_bytes(path.read_bytes())
    return target


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda path: path.unlink(), "missing"),
        (lambda path: cv2.imwrite(str(path), np.zeros((48, 96), np.uint8)), "is 96x48, the split's labels are 96x96"),
        (lambda path: cv2.imwrite(str(path), np.full((96, 96), 4, np.uint8)), "holds the value 4, outside the preset's classes 0..3"),
        (lambda path: cv2.imwrite(str(path), np.zeros((96, 96, 3), np.uint8)), "single-channel 8-bit"),
        (lambda path: path.write_bytes(b"not a png"), "not a decodable PNG"),
    ],
)
def test_bad_predictions_exit_2_naming_the_file(built_zod_sam, truth_predictions, tmp_path, capsys, damage, message):
    out, _ = built_zod_sam
    folder = _copy(truth_predictions[0], tmp_path)
    victim = sorted(folder.iterdir())[1]
    damage(victim)
    code = main(["eval", "--dataset", str(out), "--split", SPLIT, "--predictions", str(folder), "--output", str(tmp_path / "r.json")])
    error = capsys.readouterr().err
    assert code == 2 and str(victim) in error and message in error and "Traceback" not in error
    assert not (tmp_path / "r.json").exists()


def test_model_and_preset_must_agree(built_zod_sam, cache, tmp_path, capsys):
    out, _ = built_zod_sam
    code = main(["eval", "--dataset", str(out), "--split", SPLIT, "--model", "clft_tiny", "--preset", "zod-nothing",
                 "--output", str(tmp_path / "r.json")])
    assert code == 2 and "unknown training preset 'zod-nothing'" in capsys.readouterr().err
    with pytest.raises(PredictionsError, match="no such predictions folder"):
        _evaluate(out, cache, predictions=tmp_path / "absent")


def test_input_transforms_resize_then_normalise_like_the_reverse_order():
    import torch
    import torch.nn.functional as F

    from zod_sam_dataset.model_zoo.weights import Transforms
    from zod_sam_dataset.reading import normalise

    transforms = Transforms.defaults(32)
    images = torch.randint(0, 256, (2, 3, 96, 96), dtype=torch.uint8)
    expected = F.interpolate(normalise(images, transforms.mean, transforms.std), size=(32, 32), mode="bilinear")
    assert torch.allclose(transforms.prepare("rgb", images), expected, atol=1e-5)
    lidar = transforms.prepare("lidar", images)
    assert lidar.shape == (2, 3, 32, 32) and torch.equal(lidar, normalise(images[:, :, ::3, ::3], *transforms.statistics("lidar")))


def test_preset_of_another_dataset_and_missing_target_are_refused(built_zod_sam, cache):
    from zod_sam_dataset.evaluation.run import EvaluationError

    out, _ = built_zod_sam
    with pytest.raises(EvaluationError, match="use a zod-\\* preset"):
        _evaluate(out, cache, model="clft_tiny", preset="iseauto-baseline")
    with pytest.raises(EvaluationError, match="no 'refined_label' column; its label columns: camera_label, sam_label, lidar_label"):
        _evaluate(out, cache, model="clft_tiny", target="refined_label")


def test_a_damaged_or_missing_target_names_the_frame(tmp_path):
    from zod_sam_dataset.evaluation.run import EvalSplit, EvaluationError, score_predictions
    from zod_sam_dataset.evaluation import SegmentationEvaluator

    features = datasets.Features({"frame_id": datasets.Value("string"), "camera_label": datasets.Image()})
    good = cv2.imencode(".png", np.zeros((4, 4), np.uint8))[1].tobytes()
    for cell, message in (({"bytes": b"junk", "path": None}, "not a decodable PNG"), (None, "no PNG bytes")):
        dataset = datasets.Dataset.from_dict(
            {"frame_id": ["000001", "000002"], "camera_label": [{"bytes": good, "path": None}, cell]}, features=features
        )
        data = EvalSplit(path=tmp_path, geometry="frames-384", split="test", target="camera_label", dataset=dataset,
                         frame_ids=["000001", "000002"], conditions=["snow", "snow"], size=(4, 4), manifest_sha256=None)
        for frame_id in data.frame_ids:
            cv2.imwrite(str(tmp_path / f"{frame_id}.png"), np.zeros((4, 4), np.uint8))
        with pytest.raises(EvaluationError, match=f"frame 000002: camera_label: .*{message}"):
            score_predictions(data, tmp_path, SegmentationEvaluator.from_preset("zod-baseline"))


def test_a_train_checkpoint_brings_its_mode_options_and_transforms(built_zod_sam, cache, tmp_path):
    import torch

    from zod_sam_dataset.evaluation import SegmentationEvaluator
    from zod_sam_dataset.evaluation.run import build_record, score_model
    from zod_sam_dataset.model_zoo.errors import ModelLoadError
    from zod_sam_dataset.model_zoo.hub import ENTRY_POINTS
    from zod_sam_dataset.model_zoo.weights import Transforms
    from zod_sam_dataset.records import Source
    from zod_sam_dataset.training.checkpoints import save_checkpoint

    out, _ = built_zod_sam
    torch.manual_seed(3)
    model = ENTRY_POINTS["clft_tiny"](mode="rgb", num_classes=4, img_size=64).eval()
    transforms = Transforms(64, (0.4, 0.4, 0.4), (0.2, 0.25, 0.3), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    stem = tmp_path / "epoch-3"
    save_checkpoint(model, stem, {
        "model": "clft_tiny", "mode": "rgb", "preset": "zod-baseline", "classes": ["background", "vehicle", "sign", "human"],
        "options": {"img_size": 64},
        "transforms": {"size": 64, "mean": [0.4] * 3, "std": [0.2, 0.25, 0.3], "lidar_mean": [0.0] * 3, "lidar_std": [1.0] * 3},
    })
    weights = str(stem.with_suffix(".safetensors"))
    record = _evaluate(out, cache, model="clft_tiny", weights=weights, num_workers=0)
    data = open_eval_split(out, "frames-384", SPLIT, cache_dir=cache)
    evaluator = SegmentationEvaluator.from_preset("zod-baseline")
    score_model(data, model, evaluator, modalities=("rgb",), transforms=transforms)
    direct = build_record(data, evaluator, Source(kind="model", name="clft_tiny"), device="cpu")
    assert record.groups == direct.groups and len(record.source.weights_sha256) == 64
    with pytest.raises(ModelLoadError, match="trained with mode 'rgb', not 'fusion'"):
        _evaluate(out, cache, model="clft_tiny", weights=weights, mode="fusion")


def test_a_geometry_the_folder_lacks_is_one_line(built_zod_sam, truth_predictions, tmp_path, capsys):
    out, _ = built_zod_sam
    argv = ["eval", "--dataset", str(out), "--geometry", "frames-500", "--predictions", str(truth_predictions[0]), "--output", str(tmp_path / "r.json")]
    assert main(argv) == 2 and not (tmp_path / "r.json").exists()
    assert capsys.readouterr().err == f"zod-sam: error: no geometry 'frames-500' in {out}; it has: frames-180, {SMALL_SQUARE}\n"
