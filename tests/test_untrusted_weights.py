"""Untrusted weights, checkpoints and ensemble bundles: damage, hostile metadata, foreign dtypes.

Every malformed file must end in the library's own error type (:class:`ZodSamError`), never an
IndexError/KeyError/struct.error from the parsers, and a bundle's metadata must be refused by its schema
before any constructor runs.
"""

from __future__ import annotations

import json
import random

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file
from torch import nn

from sam_fixtures import TEST_BUILDERS, build_tiny_sam
from zod_sam_dataset.errors import ZodSamError
from zod_sam_dataset.model_zoo import ensemble as ensemble_module
from zod_sam_dataset.model_zoo.convert import read_reference_checkpoint
from zod_sam_dataset.model_zoo.ensemble import SpecialistEnsemble, load_ensemble_bundle, save_ensemble_bundle
from zod_sam_dataset.model_zoo.errors import EnsembleBundleError, StateDictMismatchError
from zod_sam_dataset.model_zoo.variants import create_model
from zod_sam_dataset.model_zoo.weights import load_weights
from zod_sam_dataset.errors import CheckpointError
from zod_sam_dataset.predictors.checkpoints import load_sam

pytestmark = [  # torch's own notes on the damaged files this module makes
    pytest.mark.filterwarnings("ignore:Detected pickle protocol"),
    pytest.mark.filterwarnings("ignore:Validating sparse tensor invariants"),
]
TINY = {"img_size": 32, "encoder": {"embed_dim": 32, "depth": 4, "num_heads": 2, "hooks": [0, 1, 2, 3]}}


class Net(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, 4, 3)
        self.norm = nn.BatchNorm2d(4)  # an int64 buffer (num_batches_tracked) beside float32 ones


def _mutations(data: bytes, seeds: range, flip_region: int | None = None):
    """(label, bytes): truncations, byte flips (within the first ``flip_region`` bytes, default anywhere)
    and random garbage, reproducibly from each seed."""
    for seed in seeds:
        rng = random.Random(seed)
        kind = seed % 3
        if kind == 0:
            yield f"truncated-{seed}", data[: rng.randrange(len(data))]
        elif kind == 1:
            damaged = bytearray(data)
            for _ in range(rng.randint(1, 8)):
                damaged[rng.randrange(flip_region or len(damaged))] = rng.randrange(256)
            yield f"flipped-{seed}", bytes(damaged)
        else:
            header = data[: rng.randrange(0, 64)]  # sometimes a real magic number, then garbage
            yield f"garbage-{seed}", header + rng.randbytes(rng.randrange(0, 4096))


def _assert_own_errors(load, data: bytes, path, seeds: range, flip_region: int | None = None) -> int:
    """Run ``load(path)`` on every mutation of ``data``; returns how many were refused (the rest loaded)."""
    refused = 0
    for label, damaged in _mutations(data, seeds, flip_region):
        path.write_bytes(damaged)
        try:
            load(path)
        except ZodSamError as error:
            assert str(path) in str(error), (label, error)  # the message names the file
            refused += 1
        except Exception as error:  # noqa: BLE001 - the point of the test
            pytest.fail(f"{label}: {type(error).__name__} escaped: {error}")
    return refused


@pytest.mark.parametrize("fmt", ["safetensors", "pth", "pth-legacy"])
def test_damaged_weights_files_end_in_the_library_error(tmp_path, fmt):
    torch.manual_seed(0)
    state = Net().state_dict()
    source = tmp_path / f"source.{fmt.split('-')[0]}"
    if fmt == "safetensors":
        save_file(state, str(source))
    else:
        torch.save(state, source, _use_new_zipfile_serialization=fmt == "pth")
    target = tmp_path / f"damaged{source.suffix}"
    refused = _assert_own_errors(lambda p: load_weights(Net(), p, model_name="net"), source.read_bytes(), target, range(240))
    assert refused >= 150  # most damage is detected; a flip inside tensor data legitimately loads


def test_damaged_reference_checkpoints_and_sam_checkpoints_end_in_the_library_error(tmp_path):
    checkpoint = tmp_path / "reference.pth"
    torch.save({"epoch": 3, "model_state_dict": Net().state_dict()}, checkpoint)
    assert _assert_own_errors(read_reference_checkpoint, checkpoint.read_bytes(), tmp_path / "damaged.pth", range(120)) >= 60
    sam = tmp_path / "sam.pth"
    torch.save(build_tiny_sam().state_dict(), sam)
    load = lambda p: load_sam(p, "tiny", builders=TEST_BUILDERS)  # noqa: E731
    assert _assert_own_errors(load, sam.read_bytes(), tmp_path / "damaged_sam.pth", range(30)) >= 15


@pytest.fixture(scope="module")
def bundle_path(tmp_path_factory):
    """A valid ensemble bundle of three small CLFT-Base rgb specialists (read only)."""
    torch.manual_seed(0)
    members = {m: create_model("clft_base", preset=p, mode="rgb", **TINY) for m, p in ensemble_module.ENSEMBLE_MEMBERS.items()}
    path = tmp_path_factory.mktemp("bundle") / "ensemble.safetensors"
    save_ensemble_bundle(SpecialistEnsemble(**members), path, {"architecture": "clft_base", "mode": "rgb", "options": TINY})
    return path


@pytest.fixture(scope="module")
def bundle_bytes(bundle_path) -> bytes:
    return bundle_path.read_bytes()


@pytest.fixture(scope="module")
def bundle_contents(bundle_path) -> tuple[dict, dict]:
    """(tensors, header metadata) of ``bundle_path``, read once for the tests that re-save it edited. Read only."""
    with safe_open(str(bundle_path), framework="pt") as handle:
        return {key: handle.get_tensor(key) for key in handle.keys()}, handle.metadata()


@pytest.mark.slow  # each mutation rewrites the 138 MB bundle of three CLFT decoders
def test_damaged_bundles_end_in_the_library_error(tmp_path, bundle_bytes):
    header = 8 + int.from_bytes(bundle_bytes[:8], "little")  # flips in the JSON header, not in tensor data
    refused = _assert_own_errors(load_ensemble_bundle, bundle_bytes, tmp_path / "damaged.safetensors", range(50), header)
    assert refused >= 35


def _rewrite_metadata(bundle_contents: tuple[dict, dict], tmp_path, edit) -> object:
    """The bundle re-saved with ``edit(record)`` applied to its metadata record; returns its path."""
    tensors, header = bundle_contents
    record = json.loads(header["zod_sam_ensemble"])
    edit(record)
    path = tmp_path / "hostile.safetensors"
    save_file(tensors, str(path), metadata={**header, "zod_sam_ensemble": json.dumps(record)})
    return path


class _ConstructorReached(BaseException):
    """Raised by the patched constructor: no handler of the library catches it."""


HOSTILE_METADATA = [
    ("pretrained_backbone", lambda r: r["options"].update(pretrained_backbone=True), r"options.pretrained_backbone: Extra inputs"),
    ("checkpoint_path", lambda r: r["options"]["encoder"].update(checkpoint_path="/etc/passwd"), r"options.encoder.checkpoint_path"),
    ("pretrained_cfg", lambda r: r["options"]["encoder"].update(pretrained_cfg_overlay={"file": "/x"}), r"pretrained_cfg_overlay"),
    ("huge image", lambda r: r["options"].update(img_size=262144), r"options.img_size: Input should be less than or equal to 1024"),
    ("odd image", lambda r: r["options"].update(img_size=100), r"options.img_size: Input should be a multiple of 32"),
    ("huge encoder", lambda r: r["options"]["encoder"].update(embed_dim=65536), r"options.encoder.embed_dim"),
    ("deep encoder", lambda r: r["options"]["encoder"].update(depth=10**6), r"options.encoder.depth"),
    ("hooks", lambda r: r["options"]["encoder"].update(hooks=[0, 1, 2, 99]), r"options.encoder.hooks.3"),
    ("float size", lambda r: r["options"].update(img_size=64.0), r"options.img_size: Input should be a valid integer"),
    ("string flag", lambda r: r.update(reference_forward="yes"), r"reference_forward: Input should be a valid boolean"),
    ("architecture", lambda r: r.update(architecture="timm/anything"), r"architecture: Value error, unknown architecture"),
    ("mode", lambda r: r.update(mode="depth"), r"mode: Input should be 'rgb', 'lidar' or 'fusion'"),
    ("members", lambda r: r["members"].update(vehicle="zod-human"), r"classes and members must be"),
    ("deeplab options", lambda r: r.update(architecture="deeplabv3plus"), r"deeplabv3plus takes no constructor options"),
    ("options type", lambda r: r.update(options=["img_size", 32]), r"options: Input should be an object"),
    ("huge record", lambda r: r.update(notes="x" * (1 << 20)), r"bundle metadata is 1,04\d,\d{3} characters"),
]


@pytest.mark.parametrize("label,edit,message", HOSTILE_METADATA, ids=[case[0] for case in HOSTILE_METADATA])
def test_hostile_bundle_metadata_is_refused_before_any_constructor(tmp_path, monkeypatch, bundle_contents, label, edit, message):
    path = _rewrite_metadata(bundle_contents, tmp_path, edit)

    def constructor_reached(*args, **kwargs):
        raise _ConstructorReached(label)

    monkeypatch.setattr(ensemble_module, "create_model", constructor_reached)
    with pytest.raises(EnsembleBundleError, match=message) as info:
        load_ensemble_bundle(path)
    assert str(path) in str(info.value)


def test_metadata_within_the_schema_that_builds_nothing_is_still_our_error(tmp_path, bundle_contents):
    path = _rewrite_metadata(bundle_contents, tmp_path, lambda r: r["options"]["encoder"].update(num_heads=3))  # 32 % 3
    with pytest.raises(EnsembleBundleError, match="describes no buildable model"):
        load_ensemble_bundle(path)


@pytest.mark.parametrize("dtype", [torch.int8, torch.float64, torch.float16, torch.bfloat16])
def test_tensors_of_another_dtype_are_refused_not_cast(tmp_path, dtype):
    state = {k: (v.to(dtype) if v.is_floating_point() else v) for k, v in Net().state_dict().items()}
    path = tmp_path / "cast.safetensors"
    save_file(state, str(path))
    net = Net()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    with pytest.raises(StateDictMismatchError, match=rf"dtype/layout mismatches \(first conv.weight: {dtype} vs torch.float32"):
        load_weights(net, path, model_name="net")
    assert all(torch.equal(before[k], v) for k, v in net.state_dict().items())  # nothing was loaded


def test_a_bundle_member_of_another_dtype_is_refused(tmp_path, bundle_contents):
    stored, header = bundle_contents
    tensors = {**stored, "sign.head.4.weight": stored["sign.head.4.weight"].double()}
    path = tmp_path / "double.safetensors"
    save_file(tensors, str(path), metadata=header)
    with pytest.raises(StateDictMismatchError, match=r"\[sign\].*head.4.weight: torch.float64 vs torch.float32"):
        load_ensemble_bundle(path)


def test_sparse_tensors_and_half_sam_checkpoints_are_refused(tmp_path):
    state = Net().state_dict()
    state["conv.weight"] = state["conv.weight"].to_sparse()
    path = tmp_path / "sparse.pth"
    torch.save(state, path)
    with pytest.raises(StateDictMismatchError, match=r"conv.weight: torch.sparse_coo layout vs torch.float32"):
        load_weights(Net(), path, model_name="net")
    half = tmp_path / "sam_half.pth"
    torch.save({k: v.half() if v.is_floating_point() else v for k, v in build_tiny_sam().state_dict().items()}, half)
    with pytest.raises(CheckpointError, match=r"another dtype or layout than the model .*torch.float16 vs torch.float32"):
        load_sam(half, "tiny", builders=TEST_BUILDERS)
