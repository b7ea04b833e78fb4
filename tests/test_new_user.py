"""A new user's first day (issue 18, item 7): each rough edge, through the real command line where a command
is involved, asserting the exact message and exit code.

fwIoU of exact predictions, a device the machine lacks, registered weights built at their trained size,
the curated/published-list refusal on a synthetic tree, the card of a synthetic tree, model-index per
protocol, rank 0 alone printing under torchrun, the hubconf docstring, "did you mean" for typos. (The
checkpoint push with its sidecar is in tests/test_publish.py.)
"""

from __future__ import annotations

import argparse
import ast
import json
import logging
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from safetensors.torch import load_file, save_file

from helpers import CHECKOUT, SMALL_CLFT, cli, needs_checkout, small_train_config, train_quietly
from zod_sam_dataset.builders.dataset_info import LICENSE_REAL, LICENSE_SYNTHETIC
from zod_sam_dataset.cli import main, make_parser
from zod_sam_dataset.evaluation import SegmentationEvaluator
from zod_sam_dataset.metrics import protocol_metrics
from zod_sam_dataset.model_zoo.errors import ModelArgumentError
from zod_sam_dataset.model_zoo.user_registry import REGISTRY_ENV, REGISTRY_FORMAT
from zod_sam_dataset.model_zoo.variants import create_model
from zod_sam_dataset.records import ClftGroup, DatasetRef, EvaluationRecord, Source, StandardGroup, model_index_yaml, read_record
from zod_sam_dataset.sources.iseauto import frame_path, published_splits
from zod_sam_dataset.sources.synthetic.marker import MARKER_NAME, synthetic_inputs
from zod_sam_dataset.sources.synthetic_iseauto import write_synthetic_iseauto
from zod_sam_dataset.sources.synthetic_zod import write_synthetic_zod
from zod_sam_dataset.splits import curated_frame_ids

REPOSITORY = CHECKOUT


def _error(done: subprocess.CompletedProcess) -> str:
    """The one ``zod-sam: error:`` line of a refused command (exit code 2, no traceback)."""
    assert done.returncode == 2 and "Traceback" not in done.stderr, (done.returncode, done.stderr[-2000:])
    lines = [line for line in done.stderr.splitlines() if line.startswith("zod-sam: error:")]
    assert len(lines) == 1, done.stderr
    return lines[0]


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> str:
    return str(tmp_path_factory.mktemp("hf-new-user"))


# -- 1. fwIoU and every fraction within [0, 1] ------------------------------------------------------

#: Truth pixels per class whose shares sum to 1.0000000000000002 in float64: exact predictions of them
#: scored fwIoU = sum(pixels / total * IoU) > 1, which the record schema refused (exit 70).
TRAP = [906484, 136544, 171488, 312596]
NAMES = ["background", "vehicle", "sign", "human"]


def test_exact_predictions_of_the_trap_counts_score_exactly_one_and_make_a_record():
    counts = np.array(TRAP)
    assert float(np.sum(counts / counts.sum())) > 1  # the trap is real (independent of our code)
    truth = torch.from_numpy(np.repeat(np.arange(4, dtype=np.uint8), counts)).view(1, 1, -1)
    evaluator = SegmentationEvaluator(4, "standard", ignore_index=None, class_names=NAMES)
    evaluator.process(truth[0], truth[0])
    scores = evaluator.evaluate()
    assert scores["groups"]["all"]["fwiou"] == 1.0 and scores["groups"]["all"]["aacc"] == 1.0
    record = EvaluationRecord(
        protocol="standard", classes=NAMES, preset="zod-baseline", source=Source(kind="predictions", name="exact"),
        dataset=DatasetRef(path="x", geometry="frames-384", split="test", target="camera_label", manifest_sha256=None),
        groups=scores["groups"], overall=scores["overall"], environment={},
    )
    assert record.groups["all"].fwiou == 1.0
    clft = protocol_metrics(np.diag([5, *TRAP]), "clft", ["background", *NAMES])  # the clft weights: shares of the objects
    assert clft["fwiou"] == 1.0


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 7).flatmap(lambda n: st.lists(st.lists(st.integers(0, 10**7), min_size=n, max_size=n), min_size=n, max_size=n)),
       st.sampled_from(["clft", "standard"]))
def test_every_fraction_of_any_confusion_matrix_is_within_zero_and_one(rows, protocol):
    matrix = np.array(rows, dtype=np.int64)
    names = [f"c{i}" for i in range(len(rows))]
    result = protocol_metrics(matrix, protocol, names)
    scalars = [result[k] for k in ("miou", "fwiou", "aacc", "macc") if k in result]
    values = scalars + [v for k in ("iou", "precision", "recall") for v in result[k].values()]
    assert all(v is None or 0.0 <= v <= 1.0 for v in values), result
    # the schema of a record group accepts it (what refused 1.0000000000000002)
    (StandardGroup if protocol == "standard" else ClftGroup)(frames=1, confusion=rows, **result)
    # fwIoU against an independent computation: the pixel-share weighted IoU, over the scored classes
    diagonal, truth, predicted = np.diag(matrix), matrix.sum(1), matrix.sum(0)
    union = truth + predicted - diagonal
    iou = np.divide(diagonal, union, out=np.zeros(len(rows)), where=union > 0)
    scored = slice(1, None) if protocol == "clft" else slice(None)
    if truth[scored].sum() and (protocol == "standard" or len(rows) > 1):
        assert result["fwiou"] == pytest.approx(float((truth[scored] * iou[scored]).sum() / truth[scored].sum()), rel=1e-12)


def test_eval_standard_on_exact_predictions_writes_fwiou_one(built_zod_sam, cache, tmp_path):
    import cv2

    from zod_sam_dataset.evaluation.run import open_eval_split
    from zod_sam_dataset.reading import with_torch_images
    from zod_sam_dataset.taxonomy import training_preset

    out, _ = built_zod_sam
    folder = tmp_path / "exact"
    folder.mkdir()
    table = training_preset("zod-baseline").lookup_table(0, "background")
    for row in with_torch_images(open_eval_split(out, "frames-384", "train", cache_dir=cache).dataset, ["frame_id", "camera_label"]):
        cv2.imwrite(str(folder / f"{row['frame_id']}.png"), table[row["camera_label"][0].numpy()])
    record = tmp_path / "standard.json"
    done = cli("eval", "--dataset", out, "--split", "train", "--protocol", "standard", "--predictions", folder,
                "--output", record, env={"HF_DATASETS_CACHE": cache})
    assert done.returncode == 0, done.stderr[-2000:]
    assert all(group.fwiou == 1.0 and group.aacc == 1.0 for group in read_record(record).groups.values())


# -- 2. a device the machine lacks: one line, exit 2, in every command -----------------------------


def _device_refusal(device: str, setting: str = "--device") -> str | None:
    """The refusal expected on this machine (None: the machine has the device)."""
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if device.startswith("cuda"):
        if count == 0:
            return f"zod-sam: error: {setting} is {device!r} but torch sees no CUDA GPU on this machine; use {setting}{' ' if setting.startswith('-') else ': '}cpu"
        index = int(device.partition(":")[2] or 0)
        return None if index < count else f"zod-sam: error: {setting} is {device!r} but this machine has {count} CUDA GPU(s): cuda:0 to cuda:{count - 1}"
    if torch.backends.mps.is_available():
        return None
    return f"zod-sam: error: {setting} is {device!r} but torch sees no Apple MPS device on this machine; use {setting}{' ' if setting.startswith('-') else ': '}cpu"


def _device_arguments(command: str, device: str, tmp_path: Path, zod_root: Path) -> list:
    """``command`` with ``device`` and no dataset (the device is checked before anything is read)."""
    if command == "build":
        config = tmp_path / "device.yaml"
        config.write_text(f"predictor:\n  backend: sam\n  sam_checkpoint: /nonexistent.pth\n  device: '{device}'\n")
        return ["build", "zod", tmp_path / "out", "--zod-root", zod_root, "--config", config]
    return {
        "eval": ["eval", "--dataset", tmp_path / "none", "--model", "clft_tiny", "--device", device, "--output", tmp_path / "r.json"],
        "train": ["train", "--dataset", tmp_path / "none", "--model", "clft_tiny", "--device", device, "--output", tmp_path / "run"],
        "bench": ["bench", "--model", "clft_tiny", "--device", device, "--runs", "1"],
    }[command]


@pytest.mark.parametrize("device", ["cuda", "cuda:7", "mps"])
@pytest.mark.parametrize("command", ["eval", "train", "bench", "build"])
def test_a_device_the_machine_lacks_is_one_line_in_every_command(command, device, tmp_path, small_zod_tree, capsys):
    expected = _device_refusal(device, "predictor.device" if command == "build" else "--device")
    if expected is None:
        pytest.skip(f"this machine has {device}")
    assert main([str(a) for a in _device_arguments(command, device, tmp_path, small_zod_tree[0])]) == 2
    assert capsys.readouterr().err == expected + "\n"
    assert not (tmp_path / "run").exists() and not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["eval", "train"])
def test_the_device_refusal_through_the_real_command_line(command, tmp_path, small_zod_tree):
    expected = _device_refusal("cuda")
    if expected is None:
        pytest.skip("this machine has a CUDA GPU")
    assert _error(cli(*_device_arguments(command, "cuda", tmp_path, small_zod_tree[0]))) == expected


def test_the_cpu_check_imports_no_torch():
    code = "import sys; from zod_sam_dataset.devices import check_device; check_device('cpu'); print('torch' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == "False", done.stderr


# -- 3. registered weights carry their input size and options ---------------------------------------


@pytest.fixture(scope="module")
def tiny_checkpoint(built_zod_sam, cache, tmp_path_factory) -> str:
    """The best checkpoint of one epoch of the small clft_tiny (96 px, 4-block encoder) on the session build."""
    summary = train_quietly(small_train_config(epochs=1), built_zod_sam[0], tmp_path_factory.mktemp("tiny-run") / "run", cache)
    return summary["best"]["checkpoint"]


@needs_checkout  # torch.hub loads the checkout's hubconf.py
def test_the_printed_hub_hint_runs_as_printed(tiny_checkpoint, tmp_path, monkeypatch):
    registry = tmp_path / "registry.json"
    done = cli("weights", "add", tiny_checkpoint, "--name", "my-tiny", env={REGISTRY_ENV: str(registry)})
    assert done.returncode == 0, done.stderr[-2000:]
    hint = re.search(r"torch\.hub\.load\(\.\.\., 'clft_tiny', weights='my-tiny'\)$", done.stdout.strip())
    assert hint, done.stdout
    # what it prints, from this checkout: "..." is the repository, which for a checkout needs source="local"
    monkeypatch.setenv(REGISTRY_ENV, str(registry))
    monkeypatch.setattr(torch.hub, "_hub_dir", str(tmp_path / "hub"))  # the file:// entry is cached there
    expression = hint.group(0).replace("...", "repository")[:-1] + ", source='local')"
    model = eval(expression, {"torch": torch, "repository": str(REPOSITORY)}).eval()  # noqa: S307 - our own printed line
    stored = load_file(tiny_checkpoint)
    assert model.state_dict().keys() == stored.keys()
    assert all(torch.equal(value, stored[key]) for key, value in model.state_dict().items())
    with torch.no_grad():
        assert model(rgb=torch.rand(1, 3, 96, 96)).shape == (1, 4, 96, 96)
    entry = json.loads(registry.read_text())["weights"][0]
    assert entry["meta"]["options"] == {"img_size": 96, **SMALL_CLFT}
    with pytest.raises(ModelArgumentError, match="weights 'my-tiny' were trained with img_size=96, not 128"):
        create_model("clft_tiny", weights="my-tiny", img_size=128)


def test_an_entry_of_0_3_0_without_options_is_built_at_its_input_size(tmp_path, monkeypatch):
    model = create_model("clft_tiny", mode="rgb", img_size=96)  # the default encoder: nothing but the size to recover
    weights = tmp_path / "old.safetensors"
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(weights))
    from zod_sam_dataset.hashing import sha256_file

    meta = {"classes": NAMES, "mode": "rgb", "dataset": "x", "dataset_revision": "unknown", "license": "mit",
            "transforms": {"size": 96, "mean": [0.5] * 3, "std": [0.5] * 3, "lidar_mean": None, "lidar_std": None}, "metrics": {}}
    registry = tmp_path / "registry.json"
    registry.write_text(json.dumps({"format": REGISTRY_FORMAT, "weights": [
        {"model": "clft_tiny", "name": "old-tiny", "sha256": sha256_file(weights), "url": weights.as_uri(), "meta": meta}]}))
    monkeypatch.setenv(REGISTRY_ENV, str(registry))
    monkeypatch.setattr(torch.hub, "_hub_dir", str(tmp_path / "hub"))
    loaded = create_model("clft_tiny", weights="old-tiny")
    assert all(torch.equal(value, model.state_dict()[key]) for key, value in loaded.state_dict().items())


# -- 4. the curated / published list on a synthetic or small tree names --frames all ----------------


def _curated_refusal(tree_ids: list[str], index: str, tail: str) -> str:
    missing = sorted(set(curated_frame_ids()) - set(tree_ids))
    shown = ", ".join(missing[:5]) + f" and {len(missing) - 5} more"
    return f"zod-sam: error: {len(missing)} frame id(s) of the curated list are not in {index} of the tree: {shown}; nothing was built {tail}"


def test_zod_curated_refusal_names_frames_all_then_frames_all_builds(small_zod_tree, small_build_config_file, tmp_path):
    root, ids = small_zod_tree
    out = tmp_path / "out"
    refused = cli("build", "zod", out, "--zod-root", root, "--config", small_build_config_file)
    tail = f"(a synthetic tree of {len(ids)} frames: build them all with --frames all)"
    assert _error(refused) == _curated_refusal(ids, "trainval-frames-mini.json", tail)
    real = tmp_path / "real"  # the same frames without the marker: a small (real) tree
    shutil.copytree(root, real)
    (real / MARKER_NAME).unlink()
    tail = f"(a small tree of {len(ids)} frames: build them all with --frames all)"
    assert _error(cli("build", "zod", out, "--zod-root", real, "--config", small_build_config_file)) == _curated_refusal(ids, "trainval-frames-mini.json", tail)
    built = cli("build", "zod", out, "--zod-root", root, "--config", small_build_config_file, "--frames", "all")
    assert built.returncode == 0 and built.stdout.startswith(f"built {len(ids)} of {len(ids)} frames"), built.stderr[-2000:]


@pytest.fixture(scope="module")
def iseauto_tree(tmp_path_factory) -> tuple[Path, list[str]]:
    root = tmp_path_factory.mktemp("iseauto-new-user") / "tree"
    return root, write_synthetic_iseauto(root, frames=4, seed=2, image_size=(96, 64))


def test_iseauto_published_refusal_names_the_fix_then_the_fix_builds(iseauto_tree, tmp_path):
    root, ids = iseauto_tree
    missing = sorted(set(published_splits()) - set(ids))
    refusal = f"zod-sam: error: {len(missing)} frame(s) of the published list are not in {root} (first: {missing[0]}); nothing was built"
    options = ["--predictor", "box"]
    assert _error(cli("build", "iseauto", tmp_path / "a", "--iseauto-root", root, *options)) == (
        f"{refusal} (a synthetic tree of 4 frames: build them all with --frames all)"
    )
    # a tree that also holds a frame the published split does not list (and so no valid marker)
    other = tmp_path / "other"
    shutil.copytree(root, other)
    for kind in ("camera", "annotation", "pkl"):
        shutil.copy(other / frame_path(ids[0], kind), other / frame_path("day_fair-sq99_000001", kind))
    fix = "--frames all --split sequence-disjoint"
    refusal = refusal.replace(str(root), str(other))
    refused = cli("build", "iseauto", tmp_path / "b", "--iseauto-root", other, *options)
    assert _error(refused) == f"{refusal} (a small tree of 5 frames: build them all with {fix})"
    assert refused.stderr.splitlines()[0] == (
        f"zod-sam: WARNING zod_sam_dataset.sources.synthetic.marker: {other / MARKER_NAME} does not match this tree "
        "(it lists 4 defining file(s), the tree holds 5): building it as real Iseauto data, not as a synthetic tree"
    )
    built = cli("build", "iseauto", tmp_path / "b", "--iseauto-root", other, *options, *fix.split())
    assert built.returncode == 0 and built.stdout.startswith("built 5 of 5 frames"), built.stderr[-2000:]
    built = cli("build", "iseauto", tmp_path / "a", "--iseauto-root", root, *options, "--frames", "all")
    assert built.returncode == 0 and built.stdout.startswith("built 4 of 4 frames"), built.stderr[-2000:]
    card = (tmp_path / "a" / "README.md").read_text()
    assert card.startswith("---\nlicense: mit\n") and "(a tree generated by `zod-sam synth iseauto`, not real recordings)" in card
    assert (tmp_path / "b" / "README.md").read_text().startswith("---\nlicense: other\n")  # its marker no longer matches


# -- 5. the card of a synthetic tree ----------------------------------------------------------------


def test_a_build_of_a_synth_tree_is_carded_synthetic_and_verifies(built_zod_sam, small_zod_tree):
    out, _ = built_zod_sam
    root, _ = small_zod_tree
    card = (out / "README.md").read_text()
    assert card.startswith(f"---\nlicense: {LICENSE_SYNTHETIC}\n")
    assert "**This build is synthetic** (a tree generated by `zod-sam synth zod`, not real recordings)" in card
    assert "This build holds no ZOD data" in card and "The images and boxes are ZOD's" not in card
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["synthetic"] is True and manifest["inputs"][MARKER_NAME] == synthetic_inputs(root, "zod")[MARKER_NAME]
    done = cli("verify", out, "--zod-root", root)
    assert done.returncode == 0 and done.stdout.strip() == f"{out}: all outputs and inputs match the manifest", done.stderr


def test_the_embedded_default_card_keeps_its_words(small_build_config):
    from test_card import _card

    card = _card(small_build_config, synthetic=True, split_mode="stratified")  # a synthetic plan without the marker
    assert "**This build is synthetic** (the embedded default: a small generated ZOD tree, not real recordings); " in card


def _tampered(root: Path, tmp_path: Path, change) -> Path:
    tree = tmp_path / "tree"
    shutil.copytree(root, tree)
    change(tree)
    return tree


@pytest.mark.parametrize("change, reason", [
    (lambda t: (t / "trainval-frames-mini.json").write_text((t / "trainval-frames-mini.json").read_text() + " "),
     "trainval-frames-mini.json changed after zod-sam synth wrote it"),
    (lambda t: (t / MARKER_NAME).write_text((t / MARKER_NAME).read_text().replace('"mit"', '"cc0-1.0"')), "its license is 'cc0-1.0', not 'mit'"),
    (lambda t: (t / MARKER_NAME).write_text((t / MARKER_NAME).read_text().replace('"zod"', '"iseauto"')), "its dataset is 'iseauto', not 'zod'"),
    (lambda t: (t / MARKER_NAME).write_text("{}"), "not a marker of format zod-sam-synthetic-tree/1"),
    (lambda t: (t / MARKER_NAME).write_text("not json"), "unreadable"),
    (lambda t: (t / "trainval-frames-full.json").unlink(), "it lists 2 defining file(s), the tree holds 1"),
])
def test_a_marker_that_does_not_match_is_a_warning_and_the_tree_counts_as_real(small_zod_tree, tmp_path, caplog, change, reason):
    from zod_sam_dataset.builders.zod_sam import ZodSam

    tree = _tampered(small_zod_tree[0], tmp_path, change)
    with caplog.at_level(logging.WARNING, logger="zod_sam_dataset"):
        assert synthetic_inputs(tree, "zod") == {}
    assert f"{tree / MARKER_NAME} does not match this tree ({reason}" in caplog.text and "building it as real ZOD data" in caplog.text
    info = ZodSam(zod_root=tree, config_name="frames-384", cache_dir=str(tmp_path / "hf")).info
    assert info.license == LICENSE_REAL and "Synthetic" not in info.description


def test_a_marker_copied_into_another_tree_does_not_make_it_synthetic(small_zod_tree, tmp_path, small_build_config_file):
    from zod_sam_dataset.builders.zod_sam import ZodSam

    root, _ = small_zod_tree
    other = tmp_path / "other"  # stands for a real tree: its own index, the synthetic tree's marker
    write_synthetic_zod(other, frames=2, seed=9, image_size=(640, 360), lidar_beams=16, lidar_azimuth_steps=256)
    shutil.copy(root / MARKER_NAME, other / MARKER_NAME)
    assert ZodSam(zod_root=other, config_name="frames-384", cache_dir=str(tmp_path / "hf")).info.license == LICENSE_REAL
    done = cli("build", "zod", tmp_path / "out", "--zod-root", other, "--config", small_build_config_file, "--frames", "all")
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"{other / MARKER_NAME} does not match this tree (trainval-frames-full.json changed after zod-sam synth wrote it)" in done.stderr
    card = (tmp_path / "out" / "README.md").read_text()
    assert card.startswith(f"---\nlicense: {LICENSE_REAL}\n") and "The images and boxes are ZOD's" in card
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["synthetic"] is False
    synthetic = ZodSam(zod_root=root, config_name="frames-384", cache_dir=str(tmp_path / "hf")).info
    assert synthetic.license == LICENSE_SYNTHETIC and "Synthetic: built from a tree generated by zod-sam-dataset" in synthetic.description


def test_the_writers_mark_only_what_they_alone_wrote(tmp_path):
    kwargs = {"image_size": (64, 48), "lidar_beams": 4, "lidar_azimuth_steps": 32}
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    write_synthetic_zod(foreign, frames=1, **kwargs)
    assert not (foreign / MARKER_NAME).exists()  # a folder that held something else is never marked
    tree = tmp_path / "tree"
    write_synthetic_zod(tree, frames=1, **kwargs)
    write_synthetic_zod(tree, frames=1, first_frame_id=5, **kwargs)  # extending a synthetic tree re-marks it
    assert synthetic_inputs(tree, "zod") and json.loads((tree / MARKER_NAME).read_text())["license"] == "mit"


# -- 6. model-index keeps protocols apart -----------------------------------------------------------


def test_a_clft_and_a_standard_record_of_one_model_are_two_model_index_blocks():
    import yaml
    from huggingface_hub import ModelCard
    from test_leaderboard import _record

    records = {p: _record(3, "clft_hybrid", protocol=p) for p in ("clft", "standard")}
    text = model_index_yaml(list(records.values()), model_name="clft_hybrid")
    blocks = yaml.safe_load(text)["model-index"][0]["results"]
    assert [block["dataset"]["args"]["protocol"] for block in blocks] == ["clft", "standard"]
    assert [sum(m["name"] == "test/all/mIoU" for m in block["metrics"]) for block in blocks] == [1, 1]
    card = ModelCard(f"---\n{text}\n---\n\n# card\n")  # and the Hub's reader sees each value under its protocol
    results = [r for r in card.data.eval_results if r.metric_name == "test/all/mIoU"]
    assert sorted((r.dataset_args["protocol"], r.metric_value) for r in results) == sorted(
        (p, record.groups["all"].miou) for p, record in records.items()
    )


# -- 8. under torchrun, rank 0 alone prints ---------------------------------------------------------


@pytest.mark.slow
def test_two_processes_print_the_trained_line_once(built_zod_sam, cache, tmp_path):
    recipe = tmp_path / "recipe.json"
    recipe.write_text(small_train_config(epochs=1, train_split="validation", val_split="train").model_dump_json())
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
               "-m", "zod_sam_dataset.cli", "train", "--dataset", str(built_zod_sam[0]), "--recipe", str(recipe),
               "--output", str(tmp_path / "ddp"), "--num-workers", "0", "--no-progress", "--device", "cpu"]
    done = subprocess.run(command, env={**os.environ, "OMP_NUM_THREADS": "1", "HF_DATASETS_CACHE": cache},
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert [line for line in done.stdout.splitlines() if line.startswith("trained ")] == [
        line for line in done.stdout.splitlines() if line.startswith(f"trained 1 epochs into {tmp_path / 'ddp'}")
    ]
    assert sum(line.startswith("trained ") for line in done.stdout.splitlines()) == 1, done.stdout


# -- 9. the hubconf docstring's calls run as written ------------------------------------------------


@needs_checkout  # the checkout's hubconf.py
def test_the_hubconf_docstring_calls_run_as_documented(tmp_path, monkeypatch, capsys):
    from zod_sam_dataset.model_zoo.hub import ENTRY_POINTS

    docstring = ast.get_docstring(ast.parse((REPOSITORY / "hubconf.py").read_text()))
    calls = [line.strip() for line in docstring.splitlines() if line.startswith("    ")]
    assert len(calls) == 7
    # the GitHub form, offline: torch.hub finds "owner_repo_ref" in its folder (a downloaded repository is trusted)
    monkeypatch.setattr(torch.hub, "_hub_dir", str(tmp_path / "hub"))
    (tmp_path / "hub").mkdir()
    (tmp_path / "hub" / "zod-sam-dataset_zod-sam-dataset_main").symlink_to(REPOSITORY)
    namespace, values = {"torch": torch}, []
    for call in calls:
        code = call.replace("/path/to/checkout", str(REPOSITORY))
        try:
            values.append(eval(compile(code, "hubconf", "eval"), namespace))  # noqa: S307 - our docstring
        except SyntaxError:
            exec(compile(code, "hubconf", "exec"), namespace)  # noqa: S102 - an import line of our docstring
    listed, _, from_github, from_checkout, _, _ = values
    assert listed == sorted(ENTRY_POINTS)
    printed = capsys.readouterr().out
    assert ENTRY_POINTS["clft_tiny"].__doc__ in printed and str(sorted(ENTRY_POINTS)) in printed
    with torch.no_grad():
        rgb = torch.rand(1, 3, 96, 96)
        assert from_github.eval()(rgb=rgb).shape == from_checkout.eval()(rgb=rgb).shape == (1, 4, 96, 96)
    # what the docstring warns about: torch.hub.list takes no source and no local path
    with pytest.raises(TypeError):
        torch.hub.list(str(REPOSITORY), source="local")
    with pytest.raises(ValueError):
        torch.hub.list(str(REPOSITORY))


# -- 10. "did you mean" for mistyped flags and subcommands ------------------------------------------


def _leaves(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(command path, parser) of every (sub)command that takes flags, and of every parser with subcommands."""
    sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
    if sub is None:
        yield path, parser, None
        return
    yield path, parser, sub
    for name, child in sub.choices.items():
        yield from _leaves(child, (*path, name))


def _required(parser: argparse.ArgumentParser) -> list[str]:
    """Arguments that satisfy ``parser``'s required positionals, options and groups."""
    grouped = {a for g in parser._mutually_exclusive_groups if g.required for a in g._group_actions[1:]}
    values = []
    for action in parser._actions:
        value = str(next(iter(action.choices))) if action.choices else "x"
        if not action.option_strings and action.nargs not in ("?", "*", argparse.SUPPRESS) and not isinstance(action, argparse._SubParsersAction):
            values.append(value)
        elif action.option_strings and (action.required or any(action in g._group_actions[:1] for g in parser._mutually_exclusive_groups if g.required)):
            if action not in grouped:
                values += [action.option_strings[-1], value]
    return values


def _typo(flag: str) -> str:
    """``flag`` with two neighbouring letters after ``--`` swapped (``--geometry`` -> ``--geomtery``)."""
    i = 2 + (len(flag) - 2) // 2
    return flag[: i - 1] + flag[i] + flag[i - 1] + flag[i + 1 :]


def _flags(parser):
    return [f for a in parser._actions if a.help != argparse.SUPPRESS for f in a.option_strings if f.startswith("--") and len(f) >= 6]


CASES = [(path, flag) for path, parser, sub in _leaves(make_parser()) if sub is None for flag in _flags(parser)
         if len(set(_typo(flag)[2:])) > 1 and _typo(flag) != flag]


@pytest.mark.parametrize("path, flag", CASES, ids=[" ".join(p) + " " + f for p, f in CASES])
def test_every_mistyped_flag_of_every_command_gets_its_suggestion(path, flag, capsys):
    parser = dict((p, q) for p, q, _ in _leaves(make_parser()))[path]
    typo = _typo(flag)
    assert not any(f.startswith(typo) for f in _flags(parser) + ["--help"])  # not an abbreviation argparse would accept
    with pytest.raises(SystemExit) as exit_code:
        main([*path, *_required(parser), typo])
    assert exit_code.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == f"{parser.prog}: error: unrecognized arguments: {typo} (did you mean {flag}?)"


SUBCOMMANDS = [(path, name) for path, _, sub in _leaves(make_parser()) if sub is not None for name in sub.choices if len(name) >= 3]


@pytest.mark.parametrize("path, name", SUBCOMMANDS, ids=[" ".join((*p, n)) for p, n in SUBCOMMANDS])
def test_every_mistyped_subcommand_gets_its_suggestion(path, name, capsys):
    parser, sub = next((q, s) for p, q, s in _leaves(make_parser()) if p == path)
    typo = name[: len(name) // 2] + name[len(name) // 2 + 1 :]  # one letter dropped: "build" -> "buld"
    with pytest.raises(SystemExit) as exit_code:
        main([*path, typo])
    assert exit_code.value.code == 2
    choices = ", ".join(repr(c) for c in sub.choices)
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"{parser.prog}: error: argument {sub.metavar}: invalid choice: {typo!r}; did you mean {name!r}? (choose from {choices})"
    )


def test_the_brief_s_typo_through_the_real_command_line(tmp_path):
    done = cli("build", "zod", tmp_path / "out", "--geomtry", "frames-384")
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.splitlines()[-1] == "zod-sam build zod: error: unrecognized arguments: --geomtry frames-384 (did you mean --geometry?)"
    done = cli("eval", "--dataset", tmp_path, "--predictions", tmp_path, "--output", tmp_path / "r.json", "--protocol", "standrad")
    assert done.returncode == 2 and done.stderr.splitlines()[-1] == (
        "zod-sam eval: error: argument --protocol: invalid choice: 'standrad'; did you mean 'standard'? (choose from 'clft', 'standard')"
    )
    assert not (tmp_path / "out").exists()
