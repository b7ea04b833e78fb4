"""Training: recipe, augmentation, determinism, resume after a kill, transfer init, run-folder safety.

The small runs are the ones of tests/helpers.py; the session's ``rgb_run`` (conftest) is the uninterrupted
run of the resume test, the TensorBoard test's run and the transfer tests' source.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file
from torch.nn import functional as F

from helpers import SMALL_CLFT, checkpoint_weights, log_without_times, rgb_run_config, small_train_config, train_quietly
from zod_sam_dataset.config import ConfigError, parse_config
from zod_sam_dataset.errors import CheckpointError, ZodSamError
from zod_sam_dataset.model_zoo.variants import create_model
from zod_sam_dataset.training.augment import augment_example, make_transform
from zod_sam_dataset.training.checkpoints import read_sidecar
from zod_sam_dataset.training.config import AugmentConfig, TrainConfig
from zod_sam_dataset.training.loop import World, Trainer, train


@pytest.fixture(scope="module")
def dataset(built_zod_sam) -> Path:
    return built_zod_sam[0]


# -- config and augmentation ----------------------------------------------------------------------


def test_config_defaults_are_the_recipe():
    config = TrainConfig()
    assert (config.batch_size, config.schedule, config.initial_lr, config.ignore_policy) == (8, "step", 2e-4, "ignore")
    assert (config.step_epochs, config.step_gamma) == (50, 0.1)
    assert TrainConfig(schedule="exponential").initial_lr == 8e-5
    assert TrainConfig(init="a.safetensors").initial_lr == 1e-5 and 1e-6 <= config.transfer_lr <= 3e-5
    augment = config.augment
    assert (augment.hflip_p, augment.crop_p, augment.crop_scale, augment.rotate_p, augment.rotate_degrees) == (0.5, 0.3, (0.2, 1.0), 0.4, 20.0)
    with pytest.raises(ConfigError, match="preset"):
        parse_config(TrainConfig, {"preset": "zod-bicycle"})
    with pytest.raises(ConfigError, match="model"):
        parse_config(TrainConfig, {"model": "resnet"})


def test_augmentation_is_seeded_and_keeps_label_ids():
    image = torch.randint(0, 256, (3, 64, 64), dtype=torch.uint8)
    label = torch.randint(0, 6, (1, 64, 64), dtype=torch.uint8)
    lidar = torch.where(torch.rand(3, 64, 64) < 0.1, torch.randint(1, 256, (3, 64, 64)), 0).to(torch.uint8)
    transform = make_transform(AugmentConfig(hflip_p=1.0, crop_p=1.0, rotate_p=1.0), (64, 64))
    first = augment_example(transform, 7, image, label, lidar)
    again = augment_example(transform, 7, image, label, lidar)
    other = augment_example(transform, 8, image, label, lidar)
    assert all(torch.equal(a, b) for a, b in zip(first, again))
    assert not torch.equal(first[1], other[1])
    assert [t.shape for t in first] == [image.shape, label.shape, lidar.shape] and all(t.dtype == torch.uint8 for t in first)
    # nearest resampling: no new label ids, no blended LiDAR values; uncovered corners filled with 0
    assert set(first[1].unique().tolist()) <= set(range(6))
    assert set(first[2].unique().tolist()) <= set(lidar.unique().tolist()) | {0}
    assert (first[1][0, [0, 0, -1, -1], [0, -1, 0, -1]] == 0).any()
    flip_only = make_transform(AugmentConfig(hflip_p=1.0, crop_p=0.0, rotate_p=0.0), (64, 64))
    flipped = augment_example(flip_only, 0, image, label, None)
    assert torch.equal(flipped[0], image.flip(-1)) and torch.equal(flipped[1], label.flip(-1)) and flipped[2] is None


# -- the loop -------------------------------------------------------------------------------------


def test_loss_is_the_weighted_cross_entropy_with_ignore(dataset, hf_cache, tmp_path):
    config = small_train_config()
    job = Trainer(config, dataset, tmp_path / "run", World(),
               torch.device("cpu"), 0, False, hf_cache, print)
    batch = next(iter(job.train_loader))
    assert torch.equal(batch["target"] == 255, batch["label"] == 1)
    with torch.no_grad():
        logits = job.model(**job._inputs(batch))
    expected = F.cross_entropy(logits, batch["target"], weight=torch.tensor([0.1, 10.0, 15.0, 20.0]), ignore_index=255)
    loss_sum, weight_sum = job.step(batch)
    torch.testing.assert_close(loss_sum / weight_sum, expected)


@pytest.mark.slow
def test_same_seed_same_checkpoints_and_sidecar(dataset, hf_cache, tmp_path):
    config = small_train_config(mode="fusion", schedule="exponential", exponential_gamma=0.5, keep_best=2)
    first = train_quietly(config, dataset, tmp_path / "a", hf_cache)
    second = train_quietly(config, dataset, tmp_path / "b", hf_cache)
    a, b = checkpoint_weights(tmp_path / "a"), checkpoint_weights(tmp_path / "b")
    assert a.keys() == b.keys() and a
    for name in a:
        assert all(torch.equal(a[name][k], b[name][k]) for k in a[name]), name
    assert log_without_times(tmp_path / "a") == log_without_times(tmp_path / "b")
    assert [line["lr"] for line in log_without_times(tmp_path / "a")] == pytest.approx([8e-5, 4e-5])
    sidecar = read_sidecar(first["best"]["checkpoint"])
    assert sidecar["model"] == "clft_tiny" and sidecar["mode"] == "fusion" and sidecar["preset"] == "zod-baseline"
    assert sidecar["seed"] == 0 and sidecar["epoch"] == first["best"]["epoch"] and sidecar["options"]["img_size"] == 96
    assert sidecar["dataset"]["manifest_sha256"] and sidecar["package_version"] and sidecar["config"]["exponential_gamma"] == 0.5
    assert sidecar["metrics"]["validation/miou"] == first["best"]["miou"] == second["best"]["miou"]
    # the checkpoint is a plain state dict the model zoo loads (strictly, sha256-checked)
    loaded = create_model("clft_tiny", weights=first["best"]["checkpoint"], weights_sha256=sidecar["weights_sha256"],
                          mode="fusion", img_size=96, **SMALL_CLFT)
    best = load_file(first["best"]["checkpoint"])
    assert all(torch.equal(value, best[key]) for key, value in loaded.state_dict().items())


@pytest.mark.slow
def test_resume_after_a_kill_repeats_the_uninterrupted_run(rgb_run, dataset, hf_cache, tmp_path, monkeypatch):
    straight_run, _ = rgb_run  # the uninterrupted run of this config
    config = rgb_run_config()
    validate = Trainer.validate
    calls = {"n": 0}

    def killed_in_epoch_two(self):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return validate(self)

    monkeypatch.setattr(Trainer, "validate", killed_in_epoch_two)
    with pytest.raises(KeyboardInterrupt):
        train_quietly(config, dataset, tmp_path / "killed", hf_cache)
    monkeypatch.setattr(Trainer, "validate", validate)
    assert len(log_without_times(tmp_path / "killed")) == 1
    with pytest.raises(CheckpointError, match="already holds a training run"):
        train_quietly(config, dataset, tmp_path / "killed", hf_cache)
    with pytest.raises(CheckpointError, match="differs in lr"):
        train_quietly(config.model_copy(update={"lr": 1e-3}), dataset, tmp_path / "killed", hf_cache, resume=True)
    train_quietly(config, dataset, tmp_path / "killed", hf_cache, resume=True)
    straight, resumed = checkpoint_weights(straight_run), checkpoint_weights(tmp_path / "killed")
    assert straight.keys() == resumed.keys() and len(straight) == 2
    for name in straight:
        assert all(torch.equal(straight[name][k], resumed[name][k]) for k in straight[name]), name
    assert log_without_times(straight_run) == log_without_times(tmp_path / "killed")


@pytest.mark.slow
def test_early_stopping_and_best_k(dataset, hf_cache, tmp_path):
    # trained on the 2-frame validation split: one step an epoch (the lr leaves the weights as they are)
    config = small_train_config(epochs=5, lr=1e-12, patience=2, keep_best=1, train_split="validation")
    summary = train_quietly(config, dataset, tmp_path / "run", hf_cache)
    assert summary["stopped"] == "early stopping" and summary["epochs"] == 3
    assert len(checkpoint_weights(tmp_path / "run")) == 1 and summary["best"]["epoch"] == 1


def test_a_non_empty_folder_is_refused(dataset, hf_cache, tmp_path):
    (tmp_path / "mine.txt").write_text("not a run")
    with pytest.raises(CheckpointError, match="not empty"):
        train_quietly(small_train_config(), dataset, tmp_path, hf_cache)
    assert [p.name for p in tmp_path.iterdir()] == ["mine.txt"]


# -- transfer learning ----------------------------------------------------------------------------


@pytest.mark.slow
def test_init_loads_weights_and_reinitialises_another_head(rgb_run, dataset, hf_cache, tmp_path):
    source = rgb_run[1]["best"]["checkpoint"]
    messages = []
    config = small_train_config(epochs=1, preset="zod-vehicle", init=source)
    assert config.initial_lr == config.transfer_lr
    train(config, dataset, tmp_path / "vehicle", cache_dir=hf_cache, report=messages.append)
    record = json.loads((tmp_path / "vehicle" / "config.json").read_text())
    state = torch.load(tmp_path / "vehicle" / "resume.pt", weights_only=True)
    report = state["init_report"]
    assert report["reinitialised"] == ["head.4.bias", "head.4.weight"]
    assert report["loaded"] == len(state["model"]) - 2 and record["config"]["init"] == source
    assert "tensors loaded, 2 re-initialised" in messages[0]
    # really loaded: before any step, the encoder equals the source's
    job = Trainer(config, dataset, tmp_path / "probe", World(),
               torch.device("cpu"), 0, False, hf_cache, print)
    job._prepare_folder(resume=False)
    baseline = load_file(source)
    loaded = job.model.state_dict()
    assert all(torch.equal(loaded[k], baseline[k]) for k in loaded if not k.startswith("head.4."))


@pytest.mark.slow
def test_init_refuses_another_architecture(rgb_run, dataset, hf_cache, tmp_path):
    source = rgb_run[1]["best"]["checkpoint"]
    with pytest.raises(ZodSamError, match="clft_tiny rgb checkpoint"):
        train_quietly(small_train_config(init=source, mode="fusion"), dataset, tmp_path / "fusion", hf_cache)
    deeper = small_train_config(init=source, model_options={"encoder": {**SMALL_CLFT["encoder"], "depth": 5, "hooks": [0, 1, 2, 4]}})
    with pytest.raises(ZodSamError, match="another architecture"):
        train_quietly(deeper, dataset, tmp_path / "deeper", hf_cache)
    assert not (tmp_path / "fusion" / "config.json").exists()


# -- DistributedDataParallel ----------------------------------------------------------------------

#: Largest weight difference accepted between 2 gloo processes and 1 process after the same 2 steps
#: (measured: 6.5e-6, while training moved the weights by 0.31): the all-reduce sums the gradients in
#: another order, and Adam's normalised steps carry the float32 rounding into the weights.
DDP_TOLERANCE = 1e-4


@pytest.mark.slow
def test_two_gloo_processes_equal_one_process(dataset, hf_cache, tmp_path):
    # an even training split (the 2 validation frames), so that DistributedSampler pads nothing
    config = small_train_config(mode="fusion", train_split="validation", val_split="train")
    recipe = tmp_path / "recipe.json"
    recipe.write_text(config.model_dump_json())
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
               "-m", "zod_sam_dataset.cli", "train", "--dataset", str(dataset), "--recipe", str(recipe),
               "--output", str(tmp_path / "ddp"), "--num-workers", "0", "--no-progress", "--device", "cpu"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HF_DATASETS_CACHE": hf_cache}
    finished = subprocess.run(command, env=env, capture_output=True, text=True, timeout=600)
    assert finished.returncode == 0, finished.stderr[-3000:]
    train_quietly(config, dataset, tmp_path / "single", hf_cache)
    assert json.loads((tmp_path / "ddp" / "config.json").read_text())["world_size"] == 2
    two = torch.load(tmp_path / "ddp" / "resume.pt", weights_only=True)["model"]
    one = torch.load(tmp_path / "single" / "resume.pt", weights_only=True)["model"]
    start = create_model("clft_tiny", mode="fusion", img_size=96, **SMALL_CLFT).state_dict()
    moved = max(float((one[k] - start[k]).abs().max()) for k in one if k in start and one[k].is_floating_point())
    difference = max(float((one[k] - two[k]).abs().max()) for k in one)
    assert difference < DDP_TOLERANCE < moved, (difference, moved)
    losses = [[line["train/loss"] for line in log_without_times(tmp_path / name)] for name in ("ddp", "single")]
    assert losses[0] == pytest.approx(losses[1], rel=1e-4)


@pytest.mark.slow
def test_tensorboard_events_when_installed(rgb_run):
    event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    folder, _ = rgb_run
    events = event_accumulator.EventAccumulator(str(folder / "tensorboard"))
    events.Reload()
    logged = log_without_times(folder)
    for key in ("train/loss", "validation/miou", "lr"):
        scalars = events.Scalars(key)
        assert [s.step for s in scalars] == [1, 2]
        assert [s.value for s in scalars] == pytest.approx([line[key] for line in logged], rel=1e-6)
