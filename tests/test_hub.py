"""torch.hub entry points, loaded from this checkout with ``torch.hub.load(..., source="local")``."""

from __future__ import annotations

import importlib
import inspect
import subprocess
import sys

import pytest
import torch
from safetensors.torch import save_file

from helpers import CHECKOUT, require_checkout

require_checkout("hubconf.py (torch.hub loads it)")
REPO = CHECKOUT
TINY = {"img_size": 32, "encoder": {"embed_dim": 32, "depth": 4, "num_heads": 2, "hooks": [0, 1, 2, 3]}}


def hub_load(entry: str, **kwargs):
    return torch.hub.load(str(REPO), entry, source="local", verbose=False, **kwargs)


def _checkout_module(name: str):
    """A module as the checkout holds it (the repository root first on sys.path, as torch.hub puts it for hubconf)."""
    sys.path.insert(0, str(REPO))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(REPO))


@pytest.fixture(scope="module")
def inputs():
    generator = torch.Generator().manual_seed(3)
    return torch.randn(1, 3, 32, 32, generator=generator), torch.randn(1, 3, 32, 32, generator=generator)


def _run(model, inputs):
    rgb, lidar = inputs
    with torch.no_grad():
        return model.eval()(rgb=rgb, lidar=lidar)


def test_entry_points_hubconf_and_cards_derive_from_the_one_registry():
    variants, hub = _checkout_module("zod_sam_dataset.model_zoo.variants"), _checkout_module("zod_sam_dataset.model_zoo.hub")
    specialists = _checkout_module("zod_sam_dataset.model_zoo.specialists")
    expected = ["clft_base", "clft_hybrid", "clft_hybrid_vehicle", "clft_hybrid_sign", "clft_hybrid_human", "clft_large",
                "deeplabv3plus", "clft_tiny", "specialist", "ensemble"]
    assert list(hub.ENTRY_POINTS) == expected
    derived = [n for v in variants.MODEL_VARIANTS.values() for n in (v.name, *(specialists.specialist_group(p, v.name) for p in v.specialists))]
    assert derived + ["specialist", "ensemble"] == expected
    assert list(_checkout_module("zod_sam_dataset.model_zoo.cards").CARD_ENTRIES) == [n for n in expected if n != "specialist"]
    for name, function in hub.ENTRY_POINTS.items():
        parameters = inspect.signature(function).parameters
        assert function.__name__ == name and "reference_forward" in parameters and "weights" in parameters
        assert all(p.kind in (p.KEYWORD_ONLY, p.VAR_KEYWORD) for p in parameters.values() if p.name != "name")
        assert "reference_forward" in function.__doc__, name
    assert hub.ENTRY_POINTS["clft_tiny"].__doc__.startswith(variants.MODEL_VARIANTS["clft_tiny"].summary)
    assert "num_classes" not in inspect.signature(hub.ENTRY_POINTS["clft_hybrid_sign"]).parameters


def test_hubconf_exports_exactly_the_entry_points():
    hubconf = _checkout_module("hubconf")
    exported = {name for name in dir(hubconf) if callable(getattr(hubconf, name)) and not name.startswith("_")}
    assert exported == set(_checkout_module("zod_sam_dataset.model_zoo.hub").ENTRY_POINTS)
    assert set(hubconf.dependencies) >= {"torch", "torchvision", "timm", "safetensors"}
    assert all(getattr(hubconf, name).__doc__ for name in exported)


@pytest.mark.slow
def test_hub_checkout_needs_only_the_hubconf_dependencies():
    heavy = ("zod", "segment_anything", "datasets", "cv2", "pyarrow")
    script = (
        f"import sys; sys.modules.update(dict.fromkeys({heavy!r}))\n"  # makes importing them fail
        "import torch\n"
        f"m = torch.hub.load({str(REPO)!r}, 'clft_base', source='local', verbose=False, mode='rgb', **{TINY!r})\n"
        "print(type(m).__module__, m(rgb=torch.zeros(1, 3, 32, 32)).shape[1])\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd="/", timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["zod_sam_dataset.model_zoo.clft", "4"]


@pytest.mark.parametrize("entry", ["clft_base", "clft_hybrid", "clft_large"])
def test_clft_entry_points_build_tiny_fusion_models(entry, inputs):
    model = hub_load(entry, mode="fusion", num_classes=3, **TINY)
    assert model.mode == "fusion" and model.num_classes == 3
    assert _run(model, inputs).shape == (1, 3, 32, 32)


def test_clft_tiny_is_the_clft_design_on_vit_tiny_at_small_inputs():
    model = hub_load("clft_tiny", mode="fusion", num_classes=3, img_size=96)
    encoder = model.encoder
    assert model.hooks == (2, 5, 8, 11) and encoder.embed_dim == 192 and encoder.blocks[0].attn.num_heads == 3
    assert len(encoder.blocks) == 12 and model.img_size == (96, 96)
    generator = torch.Generator().manual_seed(0)
    rgb, lidar = torch.randn(2, 2, 3, 96, 96, generator=generator)
    assert _run(model, (rgb, lidar)).shape == (2, 3, 96, 96)
    variants = _checkout_module("zod_sam_dataset.model_zoo.variants")
    assert not variants.get_variant("clft_tiny").in_paper and variants.get_variant("clft_base").in_paper
    assert "NOT one of the paper's models" in _checkout_module("hubconf").clft_tiny.__doc__


def test_single_modality_entry_point_holds_only_its_branch(inputs):
    model = hub_load("clft_base", mode="lidar", **TINY)
    assert not any(".rgb." in key for key in model.state_dict())
    assert _run(model, inputs).shape == (1, 4, 32, 32)


def test_deeplab_entry_point(inputs):
    model = hub_load("deeplabv3plus", mode="rgb", num_classes=2)
    assert _run(model, inputs).shape == (1, 2, 32, 32)


def test_generic_specialist_entry_point(inputs):
    model = hub_load("specialist", name="iseauto-human", architecture="clft_base", mode="rgb", **TINY)
    assert model.num_classes == 2 and model.mode == "rgb"
    assert _run(model, inputs).shape == (1, 2, 32, 32)


@pytest.mark.slow
@pytest.mark.parametrize("entry", ["clft_hybrid_vehicle", "clft_hybrid_sign", "clft_hybrid_human"])
def test_hybrid_specialist_entry_points(entry):
    model = hub_load(entry, mode="rgb", **TINY)
    assert model.num_classes == 2 and model.mode == "rgb" and model.head[-1].out_channels == 2
    assert type(model.encoder).__name__ == "VisionTransformer" and hasattr(model.encoder.patch_embed, "backbone")
    with pytest.raises(ValueError, match="a specialist has 2 classes"):
        hub_load(entry, num_classes=4, **TINY)


@pytest.fixture(scope="module")
def tiny_rgb():
    torch.manual_seed(0)
    return hub_load("clft_base", mode="rgb", num_classes=3, **TINY).eval()


@pytest.mark.parametrize("suffix", [".safetensors", ".pth"])
def test_weights_path_round_trip_and_errors(tmp_path, suffix, tiny_rgb, inputs):
    sha256 = _checkout_module("zod_sam_dataset.hashing").sha256_file
    state = {k: v.contiguous() for k, v in tiny_rgb.state_dict().items()}
    path = tmp_path / f"clft_base_rgb{suffix}"
    save_file(state, str(path)) if suffix == ".safetensors" else torch.save(state, path)
    digest = sha256(path)
    loaded = hub_load("clft_base", mode="rgb", num_classes=3, weights=str(path), weights_sha256=digest, **TINY)
    torch.testing.assert_close(_run(loaded, inputs), _run(tiny_rgb, inputs), rtol=0, atol=0)

    with pytest.raises(RuntimeError, match="does not fit CLFT.*missing keys \\(first reassemble.lidar"):
        hub_load("clft_base", mode="fusion", num_classes=3, weights=str(path), **TINY)  # another architecture
    with pytest.raises(RuntimeError, match=r"head.4.weight: \(3, 32, 1, 1\) vs \(4, 32, 1, 1\)"):
        hub_load("clft_base", mode="rgb", num_classes=4, weights=str(path), **TINY)
    data = bytearray(path.read_bytes())
    data[-5] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(RuntimeError, match="sha256 mismatch"):
        hub_load("clft_base", mode="rgb", num_classes=3, weights=str(path), weights_sha256=digest, **TINY)
    with pytest.raises(RuntimeError, match="neither a registered name .* nor an existing file"):
        hub_load("clft_base", weights=str(tmp_path / "missing.pth"), **TINY)


def test_registered_weights_name_through_torch_hub(tmp_path, monkeypatch, tiny_rgb, inputs):
    zoo_weights = _checkout_module("zod_sam_dataset.model_zoo.weights")
    source = tmp_path / "clft_base_rgb_test.safetensors"
    save_file({k: v.contiguous() for k, v in tiny_rgb.state_dict().items()}, str(source))
    meta = zoo_weights.WeightsMeta(
        classes=("background", "vehicle", "human"),
        mode="rgb",
        dataset="test",
        dataset_revision="0",
        license="MIT",
        transforms=zoo_weights.Transforms(size=64, mean=(0.5,) * 3, std=(0.5,) * 3),
    )
    record = zoo_weights.Weights(name="CLFT_BASE_TEST", sha256=_checkout_module("zod_sam_dataset.hashing").sha256_file(source), meta=meta, url=source.as_uri())
    monkeypatch.setattr(torch.hub, "_hub_dir", str(tmp_path / "hub"))
    zoo_weights.register_weights("clft_base", record)
    try:
        model = hub_load("clft_base", weights="CLFT_BASE_TEST", **TINY)  # mode and classes come from the meta
        assert model.mode == "rgb" and model.num_classes == 3
        torch.testing.assert_close(_run(model, inputs), _run(tiny_rgb, inputs), rtol=0, atol=0)
        assert (tmp_path / "hub" / "checkpoints" / record.sha256[:16] / source.name).is_file()
        with pytest.raises(ValueError, match="trained with mode='rgb', not 'fusion'"):
            hub_load("clft_base", weights="CLFT_BASE_TEST", mode="fusion", **TINY)
        with pytest.raises(RuntimeError, match="belong to model 'clft_base', not 'clft_large'"):
            hub_load("clft_large", weights="CLFT_BASE_TEST", **TINY)
    finally:
        zoo_weights.unregister_weights("CLFT_BASE_TEST")


def test_ensemble_from_specialists_and_from_a_bundle(tmp_path, inputs):
    ensemble_module = _checkout_module("zod_sam_dataset.model_zoo.ensemble")
    torch.manual_seed(1)
    vehicle = hub_load("specialist", name="zod-vehicle", architecture="clft_base", mode="fusion", **TINY).eval()
    vehicle_path = tmp_path / "vehicle.safetensors"
    save_file({k: v.contiguous() for k, v in vehicle.state_dict().items()}, str(vehicle_path))

    model = hub_load("ensemble", vehicle=str(vehicle_path), architecture="clft_base", mode="fusion", **TINY)
    probabilities = _run(model, inputs)
    assert probabilities.shape == (1, 4, 32, 32)
    rgb, lidar = inputs
    with torch.no_grad():
        p_vehicle = vehicle(rgb=rgb, lidar=lidar).softmax(dim=1)[:, 1]
    torch.testing.assert_close(probabilities[:, 1], p_vehicle, rtol=0, atol=0)  # the given weights were loaded
    torch.testing.assert_close(probabilities[:, 0], 1 - probabilities[:, 1:].amax(dim=1))

    bundle = tmp_path / "ensemble.safetensors"
    ensemble_module.save_ensemble_bundle(model, bundle, {"architecture": "clft_base", "mode": "fusion", "options": TINY})
    digest = _checkout_module("zod_sam_dataset.hashing").sha256_file(bundle)
    restored = hub_load("ensemble", weights=str(bundle), weights_sha256=digest)
    torch.testing.assert_close(_run(restored, inputs), probabilities, rtol=0, atol=0)
    with pytest.raises(ValueError, match="a bundle .* fixes the specialists"):
        hub_load("ensemble", weights=str(bundle), vehicle=str(vehicle_path))
    with pytest.raises(RuntimeError, match="sha256 mismatch"):
        hub_load("ensemble", weights=str(bundle), weights_sha256="0" * 64)


class _OneConv(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 5, kernel_size=3, padding=1)

    def forward(self, rgb=None, lidar=None):
        return self.conv(rgb)


def test_count_flops_counts_two_flops_per_multiply_accumulate():
    cards = _checkout_module("zod_sam_dataset.model_zoo.cards")
    macs = 5 * 3 * 3 * 3 * 16 * 20  # out x in x k x k x H x W
    assert cards.count_flops(_OneConv(), {"rgb": torch.zeros(1, 3, 16, 20)}) == 2 * macs


def test_model_card_of_a_tiny_model_reports_its_own_numbers(tmp_path, monkeypatch, tiny_rgb, inputs):
    cards = _checkout_module("zod_sam_dataset.model_zoo.cards")
    zoo_weights = _checkout_module("zod_sam_dataset.model_zoo.weights")
    card = cards.render_model_card("clft_base", mode="rgb", input_size=32, num_classes=3, **TINY)
    params = sum(p.numel() for p in tiny_rgb.parameters())
    flops = cards.count_flops(tiny_rgb, {"rgb": inputs[0]})  # a real CPU run, the card used the meta device
    assert f"| parameters (this implementation) | {params / 1e6:.2f} M ({params:,}) |" in card
    assert f"| FLOPs per forward pass, batch 1 | {flops / 1e9:.2f} GFLOPs at 32x32 |" in card
    assert f"{flops / 2e9:.2f} GMACs" in card
    assert "0 background, 1 vehicle, 2 sign" in card and "Not yet available" in card and "$" not in card
    assert card.startswith("---\nlicense: mit\n")

    meta = zoo_weights.WeightsMeta(
        classes=("background", "vehicle", "sign", "human"), mode="rgb", dataset="ZOD-SAM", dataset_revision="r1",
        license="CC-BY-SA-4.0", transforms=zoo_weights.Transforms(64, (0.5,) * 3, (0.5,) * 3),
        metrics={"validation/mIoU": 0.123},
    )
    record = zoo_weights.Weights(name="CARD_TEST", sha256="a" * 64, meta=meta, url="https://example.org/card.pth")
    zoo_weights.register_weights("clft_base", record)
    try:
        card = cards.render_model_card("clft_base", mode="rgb", input_size=32, **TINY)
    finally:
        zoo_weights.unregister_weights("CARD_TEST")
    assert "| `CARD_TEST` | validation/mIoU | 0.123 |" in card and "a" * 64 in card
    assert "Not yet available" not in card and "CC-BY-SA-4.0" in card


def test_full_size_card_compares_with_the_published_count():
    cards = _checkout_module("zod_sam_dataset.model_zoo.cards")
    variants = _checkout_module("zod_sam_dataset.model_zoo.variants")
    with torch.device("meta"):
        ours = variants.count_parameters(variants.create_model("clft_hybrid", mode="fusion"))
    card = cards.render_model_card("clft_hybrid_sign")
    two_classes = ours - 2 * (32 + 1)  # the last 1x1 conv has 2 output channels instead of 4
    assert f"| parameters (this implementation) | {two_classes / 1e6:.2f} M ({two_classes:,}) |" in card
    card = cards.render_model_card("clft_hybrid")
    unused = variants.reference_unused_parameters("clft_hybrid")
    assert f"| parameters (this implementation) | {ours / 1e6:.2f} M ({ours:,}) |" in card
    assert f"127.61 M, including {unused / 1e6:.2f} M of timm modules" in card
    with pytest.raises(KeyError, match="no model card"):
        cards.render_model_card("specialist")
