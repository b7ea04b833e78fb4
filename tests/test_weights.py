"""Weights registry, checksummed loading, download through torch.hub into its cache."""

from __future__ import annotations

import hashlib
import os

import pytest
import torch
from safetensors.torch import save_file
from torch import nn

from zod_sam_dataset.hashing import sha256_file
from zod_sam_dataset.model_zoo.weights import (
    ChecksumError,
    CorruptWeightsError,
    HubFile,
    StateDictMismatchError,
    Transforms,
    UnknownWeightsError,
    UnsafeCheckpointError,
    Weights,
    WeightsError,
    WeightsMeta,
    download_weights,
    load_state_dict_file,
    load_weights,
    register_weights,
    resolve_weights,
    unregister_weights,
)


class TinyNet(nn.Module):
    """A conv + batch norm + linear net: parameters and buffers (running stats) to round-trip."""

    def __init__(self, width: int = 4) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, width, 3, padding=1)
        self.norm = nn.BatchNorm2d(width)
        self.fc = nn.Linear(width, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.norm(self.conv(x)).mean(dim=(2, 3)))


def _trained_tiny(seed: int = 0) -> TinyNet:
    torch.manual_seed(seed)
    net = TinyNet()
    net.train()
    net(torch.randn(4, 3, 8, 8))  # moves the batch-norm running statistics off their defaults
    return net.eval()


def _meta() -> WeightsMeta:
    return WeightsMeta(
        classes=("background", "vehicle"),
        mode="rgb",
        dataset="test",
        dataset_revision="0",
        license="MIT",
        transforms=Transforms(size=8, mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5)),
    )


@pytest.fixture(params=["safetensors", "pth"])
def saved(tmp_path, request):
    """(net, path) of a tiny net's state dict saved in both supported formats."""
    net = _trained_tiny()
    path = tmp_path / f"tiny.{request.param}"
    state = {k: v.contiguous() for k, v in net.state_dict().items()}
    if request.param == "safetensors":
        save_file(state, str(path))
    else:
        torch.save(state, path)
    return net, path


def _flip_byte(path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def test_sha256_matches_hashlib(saved):
    _, path = saved
    assert sha256_file(path) == hashlib.sha256(path.read_bytes()).hexdigest()


def test_round_trip_gives_identical_outputs(saved):
    net, path = saved
    state = load_state_dict_file(path, sha256_file(path))
    assert set(state) == set(net.state_dict())
    fresh = TinyNet().eval()
    x = torch.randn(2, 3, 8, 8)
    assert not torch.allclose(fresh(x), net(x))
    load_weights(fresh, path, model_name="tiny", sha256=sha256_file(path))
    torch.testing.assert_close(fresh(x), net(x), rtol=0, atol=0)
    torch.testing.assert_close(fresh.norm.running_var, net.norm.running_var, rtol=0, atol=0)


def test_flipped_byte_fails_the_checksum(saved):
    _, path = saved
    expected = sha256_file(path)
    _flip_byte(path, path.stat().st_size - 3)  # inside the tensor data: only the hash can notice
    with pytest.raises(ChecksumError, match=str(path.name)):
        load_state_dict_file(path, expected)


def test_truncated_file_is_a_clear_error(saved):
    _, path = saved
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CorruptWeightsError, match="truncated or corrupt"):
        load_state_dict_file(path, None)


def test_other_architecture_names_keys_and_shapes(saved):
    _, path = saved
    with pytest.raises(StateDictMismatchError) as info:
        load_weights(TinyNet(width=6), path, model_name="tiny")
    message = str(info.value)
    assert "shape mismatches (first conv.weight: (4, 3, 3, 3) vs (6, 3, 3, 3)" in message
    assert message.endswith("and 2 more); file vs model")
    other = nn.Sequential(nn.Linear(2, 2))
    with pytest.raises(StateDictMismatchError, match=r"2 missing keys \(first 0.weight, 0.bias\).*9 unexpected keys \(first conv.bias, conv.weight, fc.bias"):
        load_weights(other, path, model_name="tiny")


def test_missing_file_unknown_suffix_and_training_checkpoint(tmp_path):
    with pytest.raises(WeightsError, match="does not exist"):
        load_state_dict_file(tmp_path / "nothing.pth", None)
    odd = tmp_path / "weights.npz"
    odd.write_bytes(b"x")
    with pytest.raises(WeightsError, match="unknown suffix '.npz'"):
        load_state_dict_file(odd, None)
    checkpoint = tmp_path / "checkpoint.pth"
    torch.save({"epoch": 1, "model_state_dict": TinyNet().state_dict()}, checkpoint)
    with pytest.raises(WeightsError, match="training checkpoint.*convert_reference_checkpoint"):
        load_state_dict_file(checkpoint, None)


class _Payload:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy-pickle"])
def test_pickled_code_is_refused_not_run(tmp_path, legacy):
    path = tmp_path / "evil.pth"
    torch.save({"weight": torch.ones(1), "payload": _Payload()}, path, _use_new_zipfile_serialization=not legacy)
    with pytest.raises(UnsafeCheckpointError, match=r"allowlist \(posix.system\)|allowlist \(nt.system\)"):
        load_state_dict_file(path, None)


def test_records_validate_their_fields():
    with pytest.raises(ValueError, match="exactly one of url or hf"):
        Weights(name="x", sha256="0" * 64, meta=_meta())
    with pytest.raises(ValueError, match="64 lower-case hex"):
        Weights(name="x", sha256="abc", meta=_meta(), url="https://example.org/x.pth")
    record = Weights(name="x", sha256="0" * 64, meta=_meta(), hf=HubFile("org/repo", "dir/x.safetensors", "abc123"))
    assert record.filename == "x.safetensors"
    with pytest.raises(TypeError):
        record.meta.metrics["mIoU"] = 1.0  # meta is read-only


@pytest.fixture
def registered(tmp_path, monkeypatch):
    """A record with a file:// URL registered for model "tiny", torch.hub's cache in tmp_path."""
    net = _trained_tiny(seed=1)
    source = tmp_path / "published" / "tiny-v1.safetensors"
    source.parent.mkdir()
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(source))
    monkeypatch.setattr(torch.hub, "_hub_dir", str(tmp_path / "hub"))
    record = Weights(name="TINY_V1", sha256=sha256_file(source), meta=_meta(), url=source.as_uri())
    register_weights("tiny", record)
    yield net, source, record
    unregister_weights("TINY_V1")


def test_registered_name_downloads_into_the_hub_cache_once(registered, tmp_path):
    net, source, record = registered
    fresh = TinyNet().eval()
    assert load_weights(fresh, "TINY_V1", model_name="tiny", progress=False) is record
    cached = tmp_path / "hub" / "checkpoints" / record.sha256[:16] / "tiny-v1.safetensors"
    assert cached.read_bytes() == source.read_bytes()
    x = torch.randn(1, 3, 8, 8)
    torch.testing.assert_close(fresh(x), net(x), rtol=0, atol=0)
    source.unlink()  # a second load must come from the cache
    load_weights(TinyNet().eval(), "TINY_V1", model_name="tiny", progress=False)


def test_cached_file_with_wrong_hash_is_an_error(registered, tmp_path):
    _, _, record = registered
    load_weights(TinyNet(), "TINY_V1", model_name="tiny", progress=False)
    cached = tmp_path / "hub" / "checkpoints" / record.sha256[:16] / "tiny-v1.safetensors"
    _flip_byte(cached, cached.stat().st_size - 1)
    with pytest.raises(ChecksumError, match="delete it"):
        load_weights(TinyNet(), "TINY_V1", model_name="tiny", progress=False)


def test_two_files_of_one_name_do_not_meet_in_the_cache(tmp_path, monkeypatch):
    """Every training run writes ``epoch-0001.safetensors``: registering two of them loads each one's weights."""
    monkeypatch.setattr(torch.hub, "_hub_dir", str(tmp_path / "hub"))
    nets = {}
    for seed in (1, 2):
        nets[seed] = _trained_tiny(seed=seed)
        source = tmp_path / f"run{seed}" / "epoch-0001.safetensors"
        source.parent.mkdir()
        save_file({k: v.contiguous() for k, v in nets[seed].state_dict().items()}, str(source))
        register_weights("tiny", Weights(name=f"RUN{seed}", sha256=sha256_file(source), meta=_meta(), url=source.as_uri()))
    try:
        x = torch.randn(1, 3, 8, 8)
        for seed in (1, 2, 1):
            fresh = TinyNet().eval()
            load_weights(fresh, f"RUN{seed}", model_name="tiny", progress=False)
            torch.testing.assert_close(fresh(x), nets[seed].eval()(x), rtol=0, atol=0)
    finally:
        unregister_weights("RUN1")
        unregister_weights("RUN2")


def test_corrupt_download_never_enters_the_cache(tmp_path, monkeypatch):
    source = tmp_path / "bad.pth"
    torch.save(TinyNet().state_dict(), source)
    record = Weights(name="BAD", sha256="0" * 64, meta=_meta(), url=source.as_uri())
    with pytest.raises(ChecksumError, match="BAD"):
        download_weights(record, cache_dir=tmp_path / "cache", progress=False)
    assert not (tmp_path / "cache" / record.sha256[:16] / "bad.pth").exists()


def test_resolution_of_names_paths_and_none(registered, tmp_path):
    _, source, record = registered
    assert resolve_weights(None, model="tiny") is None
    assert resolve_weights("TINY_V1", model="tiny") is record
    assert resolve_weights(str(source), model="tiny") == source
    with pytest.raises(UnknownWeightsError, match="belong to model 'tiny', not 'clft_base'"):
        resolve_weights("TINY_V1", model="clft_base")
    with pytest.raises(UnknownWeightsError, match=r"known: TINY_V1\)"):
        resolve_weights("TINY_V2", model="tiny")
    with pytest.raises(ValueError, match="already registered"):
        register_weights("other", record)



def _modules_after_import(*modules: str) -> set[str]:
    """The modules a fresh interpreter holds after importing ``modules`` (nothing else imported first)."""
    import json
    import subprocess
    import sys

    code = f"import json, sys\nfor name in {list(modules)!r}: __import__(name)\nprint(json.dumps(sorted(sys.modules)))"
    return set(json.loads(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout))


def test_the_user_registry_and_sidecars_need_neither_torch_nor_the_weights_loader():
    loaded = _modules_after_import("zod_sam_dataset.model_zoo.user_registry", "zod_sam_dataset.model_zoo.sidecars")
    assert "zod_sam_dataset.model_zoo.weights_meta" in loaded
    assert not loaded & {"torch", "zod_sam_dataset.model_zoo.weights"}


def test_evaluation_and_model_loading_import_no_training_code():
    loaded = _modules_after_import("zod_sam_dataset.evaluation.run", "zod_sam_dataset.model_zoo.loading", "zod_sam_dataset.benchmark")
    assert not {name for name in loaded if name.startswith("zod_sam_dataset.training")}


def test_transforms_round_trip_json_and_fill_lidar_defaults():
    from zod_sam_dataset.model_zoo.weights_meta import DEFAULT_LIDAR_MEAN, DEFAULT_LIDAR_STD, Transforms
    from zod_sam_dataset.training.config import TrainConfig

    camera_only = Transforms(224, (0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    assert camera_only.to_json() == {"size": 224, "mean": [0.5] * 3, "std": [0.25] * 3, "lidar_mean": None, "lidar_std": None}
    assert Transforms.from_json(camera_only.to_json()) == camera_only
    assert camera_only.statistics("lidar") == (DEFAULT_LIDAR_MEAN, DEFAULT_LIDAR_STD)
    assert camera_only.statistics("rgb") == ((0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    config = TrainConfig(model="clft_tiny", preset="zod-baseline")
    assert config.input_transforms(96) == Transforms.defaults(96)
    with pytest.raises(TypeError):
        Transforms.from_json({"size": 8, "mean": [0.0] * 3, "std": [1.0] * 3, "scale": 2})
