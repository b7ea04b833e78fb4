"""Result records: schema round trip, Table III and leaderboard tables, refusals, Hugging Face model-index."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from huggingface_hub import ModelCard, ModelCardData
from huggingface_hub.repocard_data import model_index_to_eval_results

from zod_sam_dataset.cli import main
from zod_sam_dataset.evaluation import SegmentationEvaluator
from zod_sam_dataset.records import (
    DatasetRef, EvaluationRecord, RecordError, Source, eval_results, format_table, leaderboard, model_index, model_index_yaml,
    read_record, write_record,
)

CONDITIONS = ["day_fair", "night_rain", "day_fair", "snow"]


def _record(seed: int, name: str, *, accuracy: float = 0.7, protocol: str = "clft", split: str = "test", manifest: str = "a" * 64,
            geometry: str = "frames-384"):
    rng = np.random.default_rng(seed)
    labels = torch.from_numpy(rng.integers(0, 6, size=(4, 16, 16)).astype(np.uint8))
    truth = torch.tensor([0, 0, 1, 2, 3, 3], dtype=torch.long)[labels.long()]
    noise = torch.from_numpy(rng.integers(0, 4, size=(4, 16, 16)))
    prediction = torch.where(torch.from_numpy(rng.random((4, 16, 16)) < accuracy), truth, noise)
    evaluator = SegmentationEvaluator.from_preset("zod-baseline", protocol)
    evaluator.process(prediction, labels, CONDITIONS)
    scores = evaluator.evaluate()
    return EvaluationRecord(
        protocol=protocol, classes=list(evaluator.class_names), preset="zod-baseline",
        source=Source(kind="model", name=name, weights_sha256="b" * 64),
        dataset=DatasetRef(path="/data/zod-sam", geometry=geometry, split=split, target="camera_label", manifest_sha256=manifest),
        groups=scores["groups"], overall=scores["overall"], environment={"torch": torch.__version__, "device": "cpu"},
    )


@pytest.mark.parametrize("protocol", ["clft", "standard"])
def test_record_round_trips_through_json(tmp_path, protocol):
    record = _record(0, "m", protocol=protocol)
    path = write_record(record, tmp_path / "sub" / "r.json")
    assert read_record(path) == record
    data = json.loads(path.read_text())
    assert data["schema_version"] == 2 and data["classes"] == ["background", "vehicle", "sign", "human"]
    assert data["dataset"]["geometry"] == "frames-384" and "config" not in data["dataset"]
    group_keys = {"frames", "confusion", "miou", "iou", "precision", "recall", "fwiou"}
    assert set(data["groups"]["all"]) == (group_keys if protocol == "clft" else group_keys | {"aacc", "macc"})
    assert list(data["groups"]) == ["all", "day_fair", "night_rain", "snow"]
    assert data["groups"]["day_fair"]["frames"] == 2


def test_invalid_records_are_refused_naming_the_file(tmp_path):
    data = json.loads(_record(0, "m").to_json())
    cases = {
        "version.json": {**data, "schema_version": 3},
        "old_key.json": {**data, "dataset": _renamed(data["dataset"], "geometry", "config")},
        "both_keys.json": {**data, "schema_version": 1, "dataset": {**data["dataset"], "config": "frames-384"}},
        "fraction.json": {**data, "groups": {**data["groups"], "all": {**data["groups"]["all"], "miou": 48.1}}},
        "keys.json": {**data, "groups": {**data["groups"], "all": {**data["groups"]["all"], "aacc": 0.5, "macc": 0.5}}},
        "no_all.json": {**data, "groups": {"snow": data["groups"]["snow"]}},
    }
    for name, content in cases.items():
        (tmp_path / name).write_text(json.dumps(content))
        with pytest.raises(RecordError, match=name):
            read_record(tmp_path / name)
    (tmp_path / "garbage.json").write_text("{")
    with pytest.raises(RecordError, match="garbage.json"):
        read_record(tmp_path / "garbage.json")


def _renamed(mapping: dict, old: str, new: str) -> dict:
    """``mapping`` with the key ``old`` renamed ``new``, in place (key order kept)."""
    return {(new if key == old else key): value for key, value in mapping.items()}


def test_a_schema_1_record_reads_as_schema_2_and_shares_a_leaderboard(tmp_path):
    record = _record(0, "old")
    data = json.loads(record.to_json())
    old = tmp_path / "old.json"  # as eval wrote it before the geometry was called so: dataset.config, schema 1
    old.write_text(json.dumps({**data, "schema_version": 1, "dataset": _renamed(data["dataset"], "geometry", "config")}))
    read = read_record(old)
    assert read == record and read.dataset.geometry == "frames-384"
    again = json.loads(write_record(read, tmp_path / "again.json").read_text())
    assert again["schema_version"] == 2 and again["dataset"] == data["dataset"]
    new = write_record(_record(1, "new"), tmp_path / "new.json")
    assert "Leaderboard: frames-384/test" in leaderboard({"old": read, "new": read_record(new)})


def test_table_three_layout():
    record = _record(1, "clft_hybrid")
    lines = format_table(record).splitlines()
    assert lines[2] == "| condition | vehicle | sign | human | mIoU |"
    rows = {line.split(" | ")[0].strip("| "): line for line in lines[4:]}
    assert list(rows) == ["day_fair", "night_rain", "snow", "overall", "all"]
    assert rows["overall"].endswith(f"| {100 * record.overall.miou:.1f} |")


def test_leaderboard_sorts_by_mIoU(tmp_path, capsys):
    paths = []
    for seed, (name, accuracy) in enumerate([("weak", 0.3), ("strong", 0.9), ("middle", 0.6)]):
        paths.append(str(write_record(_record(seed, name, accuracy=accuracy), tmp_path / f"{name}.json")))
    board = tmp_path / "board.md"
    assert main(["leaderboard", *paths, "--output", str(board)]) == 0
    lines = board.read_text().splitlines()
    assert [line.split(" | ")[1] for line in lines[4:]] == ["strong (model)", "middle (model)", "weak (model)"]
    assert "overall mIoU" in lines[2] and board.read_text().strip() in capsys.readouterr().out


@pytest.mark.parametrize(
    "change, message",
    [
        ({"split": "validation"}, "different split"),
        ({"geometry": "frames-768"}, "different geometry"),
        ({"protocol": "standard"}, "different protocol"),
        ({"manifest": "c" * 64}, "different dataset build"),
    ],
)
def test_leaderboard_refuses_incomparable_records(tmp_path, capsys, change, message):
    first = write_record(_record(0, "a"), tmp_path / "a.json")
    other = write_record(_record(1, "b", **change), tmp_path / "b.json")
    assert main(["leaderboard", str(first), str(other)]) == 2
    error = capsys.readouterr().err
    assert message in error and "b.json" in error and "Traceback" not in error
    with pytest.raises(RecordError, match=message):
        leaderboard({"a": read_record(first), "b": read_record(other)})


def test_model_index_holds_every_defined_value_and_reads_back():
    record = _record(2, "clft_hybrid")
    index = model_index(record)
    assert index[0]["name"] == "clft_hybrid" and len(index[0]["results"]) == 1
    dataset = index[0]["results"][0]["dataset"]
    assert dataset["config"] == "frames-384" and dataset["split"] == "test" and dataset["args"]["protocol"] == "clft"
    _, results = model_index_to_eval_results(index)
    by_name = {r.metric_name: r.metric_value for r in results}
    assert by_name["test/all/mIoU"] == record.groups["all"].miou
    assert by_name["test/overall/mIoU"] == record.overall.miou
    assert by_name["test/snow/IoU/vehicle"] == record.groups["snow"].iou["vehicle"]
    defined = sum(
        (g.miou is not None) + (g.fwiou is not None)
        + sum(v is not None for values in (g.iou, g.precision, g.recall) for v in values.values())
        for g in record.groups.values()
    ) + 1 + sum(v is not None for v in record.overall.iou.values())
    assert len(results) == defined


def test_model_index_yaml_is_valid_card_metadata():
    records = [_record(3, "clft_hybrid"), _record(4, "clft_hybrid", split="validation")]
    text = f"---\n{model_index_yaml(records, model_name='clft_hybrid')}\n---\n\n# card\n"
    card = ModelCard(text)
    assert isinstance(card.data, ModelCardData) and card.data.model_name == "clft_hybrid"
    assert len(card.data.eval_results) == sum(len(eval_results(r)) for r in records)
    assert {r.dataset_split for r in card.data.eval_results} == {"test", "validation"}


def test_model_card_carries_the_records_model_index(tmp_path):
    from zod_sam_dataset.model_zoo.cards import write_model_cards

    record = _record(5, "clft_tiny")
    with_records, = write_model_cards(tmp_path, ["clft_tiny"], {"clft_tiny": [record]}, input_size=96, img_size=96)
    without, = write_model_cards(tmp_path / "plain", ["clft_tiny"], input_size=96, img_size=96)
    card = ModelCard(with_records.read_text())
    assert len(card.data.eval_results) == len(eval_results(record)) and card.data.license == "mit"
    assert format_table(record) in card.text
    assert ModelCard(without.read_text()).data.eval_results is None
