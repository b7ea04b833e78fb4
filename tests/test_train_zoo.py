"""Trained checkpoints in the model zoo: ensemble bundles (zod-sam bundle), the user weights registry
(zod-sam weights add -> torch.hub.load(..., weights=NAME)), and the train command line."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file

from helpers import CHECKOUT, SMALL_CLFT, needs_checkout, small_train_config, train_quietly
from zod_sam_dataset.cli import main
from zod_sam_dataset.errors import CheckpointError
from zod_sam_dataset.model_zoo.user_registry import REGISTRY_ENV, read_registry
from zod_sam_dataset.training.bundle import bundle_specialists
from zod_sam_dataset.training.checkpoints import read_sidecar
from zod_sam_dataset.training.registry import add_weights

REPOSITORY = CHECKOUT
pytestmark = pytest.mark.slow  # every test trains or needs the trained specialists


@pytest.fixture(scope="module")
def specialists(built_zod_sam, hf_cache, rgb_run, tmp_path_factory) -> dict[str, str]:
    """member -> best checkpoint of a one-epoch rgb specialist run of its preset (one step, on the 2-frame
    validation split), and "baseline" -> the session's rgb_run (zod-baseline)."""
    folder = tmp_path_factory.mktemp("specialists")
    checkpoints = {"baseline": rgb_run[1]["best"]["checkpoint"]}
    for member in ("vehicle", "sign", "human"):
        config = small_train_config(epochs=1, preset=f"zod-{member}", seed=len(member), train_split="validation")
        checkpoints[member] = train_quietly(config, built_zod_sam[0], folder / member, hf_cache)["best"]["checkpoint"]
    return checkpoints


@needs_checkout  # torch.hub loads the checkout's hubconf.py
def test_bundle_loads_through_the_hub_and_equals_its_specialists(specialists, tmp_path):
    bundle = tmp_path / "ensemble.safetensors"
    assert main([
        "bundle", specialists["vehicle"], specialists["sign"], specialists["human"], "--output", str(bundle)
    ]) == 0
    hub_kwargs = {"source": "local", "trust_repo": True}
    from_bundle = torch.hub.load(str(REPOSITORY), "ensemble", weights=str(bundle), **hub_kwargs).eval()
    from_members = torch.hub.load(
        str(REPOSITORY), "ensemble", architecture="clft_tiny", mode="rgb", img_size=96, **SMALL_CLFT,
        vehicle=specialists["vehicle"], sign=specialists["sign"], human=specialists["human"], **hub_kwargs,
    ).eval()
    rgb = torch.rand(2, 3, 96, 96)
    with torch.no_grad():
        torch.testing.assert_close(from_bundle(rgb=rgb), from_members(rgb=rgb), rtol=0, atol=0)
    for member in ("vehicle", "sign", "human"):
        stored = load_file(specialists[member])
        assert all(torch.equal(getattr(from_bundle, member).state_dict()[k], stored[k]) for k in stored)


def test_bundle_refuses_wrong_presets(specialists, tmp_path):
    with pytest.raises(CheckpointError, match="preset 'zod-sign'; the vehicle slot needs 'zod-vehicle'"):
        bundle_specialists(specialists["sign"], specialists["vehicle"], specialists["human"], tmp_path / "x.safetensors")
    assert main(["bundle", specialists["vehicle"], specialists["sign"], specialists["baseline"], "--output", str(tmp_path / "y")]) == 2
    assert not (tmp_path / "x.safetensors").exists() and not (tmp_path / "y").exists()


@needs_checkout  # torch.hub loads the checkout's hubconf.py
def test_weights_add_then_hub_load_by_name(specialists, tmp_path, monkeypatch):
    registry = tmp_path / "registry.json"
    monkeypatch.setenv(REGISTRY_ENV, str(registry))
    # the registered file:// weights are copied into <torch hub>/checkpoints under their file name: not the user's
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    checkpoint = specialists["baseline"]
    assert main(["weights", "add", checkpoint, "--name", "tiny-baseline-test"]) == 0
    ((group, entry),) = read_registry(registry)
    sidecar = read_sidecar(checkpoint)
    assert group == "clft_tiny" and entry.sha256 == sidecar["weights_sha256"]
    assert entry.meta.classes == ("background", "vehicle", "sign", "human") and entry.meta.mode == "rgb"
    assert entry.meta.transforms.size == 96 and entry.meta.metrics["validation/miou"] == sidecar["metrics"]["validation/miou"]
    model = torch.hub.load(str(REPOSITORY), "clft_tiny", source="local", trust_repo=True, weights="tiny-baseline-test",
                           img_size=96, **SMALL_CLFT)
    stored = load_file(checkpoint)
    assert all(torch.equal(value, stored[key]) for key, value in model.state_dict().items())
    # a specialist goes into its specialist group; names are unique; Hub entries must be pinned
    group, _, _ = add_weights(specialists["vehicle"], "tiny-vehicle-test")
    assert group == "clft_tiny_vehicle"
    with pytest.raises(CheckpointError, match="already registered"):
        add_weights(specialists["sign"], "tiny-vehicle-test")
    with pytest.raises(CheckpointError, match="--revision"):
        add_weights(specialists["sign"], "tiny-sign-test", hf_repo="someone/zod-sam-models")
    assert len(read_registry(registry)) == 2


def test_weights_add_takes_the_metrics_of_an_evaluation_record(built_zod_sam, specialists, tmp_path, monkeypatch):
    monkeypatch.setenv(REGISTRY_ENV, str(tmp_path / "registry.json"))
    records = {}
    for member, preset in (("baseline", "zod-baseline"), ("vehicle", "zod-vehicle")):
        records[member] = tmp_path / f"{member}.json"
        assert main(["eval", "--dataset", str(built_zod_sam[0]), "--split", "train", "--preset", preset, "--model", "clft_tiny",
                     "--weights", specialists[member], "--num-workers", "0", "--output", str(records[member])]) == 0
    _, entry, _ = add_weights(specialists["baseline"], "tiny-evaluated-test", record=records["baseline"])
    scored = json.loads(records["baseline"].read_text())["groups"]
    assert entry.meta.metrics["train/all/miou"] == scored["all"]["miou"]
    assert {k for k in entry.meta.metrics if k.endswith("/miou")} == {f"train/{group}/miou" for group in scored}
    with pytest.raises(CheckpointError, match="scored other weights"):
        add_weights(specialists["baseline"], "tiny-misrecorded-test", record=records["vehicle"])


def test_train_command_line(built_zod_sam, tmp_path, capsys):
    recipe = tmp_path / "recipe.json"
    recipe.write_text(json.dumps({"model": "clft_tiny", "model_options": SMALL_CLFT, "mode": "rgb"}))
    output = tmp_path / "run"
    argv = ["train", "--dataset", str(built_zod_sam[0]), "--recipe", str(recipe), "--epochs", "1", "--batch-size", "2",
            "--num-workers", "0", "--no-progress", "--output", str(output)]
    assert main(argv) == 0
    assert "best validation mIoU" in capsys.readouterr().out
    record = json.loads((output / "config.json").read_text())["config"]
    assert (record["model"], record["mode"], record["epochs"], record["batch_size"]) == ("clft_tiny", "rgb", 1, 2)
    assert main(argv) == 2 and "already holds a training run" in capsys.readouterr().err
    assert main([*argv[:-2], "--output", str(tmp_path / "other"), "--preset", "zod-bicycle"]) == 2
    assert "unknown training preset" in capsys.readouterr().err
