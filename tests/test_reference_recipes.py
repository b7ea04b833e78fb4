"""Recipes (ours and the authors'), their documentation, the reference augmentation and train-only augmentation."""

from __future__ import annotations

import argparse
import json
import re
import pytest
import torch

from helpers import CHECKOUT, SMALL_CLFT, needs_checkout
from zod_sam_dataset.config import ConfigError
from zod_sam_dataset.reading import open_split, with_torch_images
from zod_sam_dataset.taxonomy import TRAINING_PRESETS, id2label
from zod_sam_dataset.training.augment import augment_example, make_transform
from zod_sam_dataset.training.checkpoints import read_sidecar
from zod_sam_dataset.training.commands import add_train_options, train_config_from_args
from zod_sam_dataset.training.config import AugmentConfig, TrainConfig
from zod_sam_dataset.training.data import TrainingSplit
from zod_sam_dataset.training.loop import Trainer, World, train
from zod_sam_dataset.training.recipes import RECIPES, recipe_config

METHOD = CHECKOUT / "docs" / "method.md"


def _table_after(marker: str) -> list[list[str]]:
    """The cells of the first Markdown table after the line ``marker`` of docs/method.md (header included)."""
    lines = METHOD.read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(marker))
    rows = []
    for line in lines[start + 1:]:
        if line.startswith("|"):
            rows.append([cell.strip() for cell in line.strip().strip("|").split("|")])
        elif rows:
            break
    return [rows[0], *rows[2:]]


def _documented(value) -> str:
    return value if isinstance(value, str) else json.dumps(value)


@needs_checkout  # docs/method.md
def test_the_recipe_table_of_the_docs_is_the_code():
    header, *rows = _table_after("#### Recipes")
    names = [cell.strip("`") for cell in header[1:-1]]
    assert names == list(RECIPES)
    configs = {name: recipe_config(name) for name in names}
    for field, *values, _ in rows:
        for name, cell in zip(names, values):
            value = configs[name]
            for part in field.strip("`").split("."):
                value = getattr(value, part)
            assert cell.strip("`") == _documented(value), (field, name)
    assert configs["paper"] == TrainConfig(recipe="paper")  # ours is the defaults


def _trainer_notation(preset) -> str:
    """A preset's classes as the authors' configs write them: every dataset id, the ignore id as background."""
    table = preset.lookup_table(ignore_policy="background")
    ids = list(id2label(preset.dataset))
    return "; ".join(f"{index} {c.name} {c.weight:g} {{{', '.join(str(i) for i in ids if table[i] == index)}}}"
                     for index, c in enumerate(preset.classes))


@needs_checkout  # docs/method.md
def test_the_preset_table_of_the_docs_is_the_code():
    _, *rows = _table_after("#### Presets and the authors' configs")
    documented = {row[0].strip("`"): row[-1] for row in rows}
    assert set(documented) == set(TRAINING_PRESETS)
    for name, cell in documented.items():
        assert cell == _trainer_notation(TRAINING_PRESETS[name]), name


def _args(*flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_train_options(parser)
    return parser.parse_args(["--dataset", "x", *flags])


def test_a_named_recipe_with_flags_on_top():
    config = train_config_from_args(_args("--recipe", "reference:deeplab-zod", "--epochs", "3", "--no-pretrained-backbone"))
    assert (config.recipe, config.model, config.epochs, config.pretrained_backbone) == ("reference:deeplab-zod", "deeplabv3plus", 3, False)
    assert (config.schedule, config.initial_lr, config.step_epochs, config.step_gamma, config.amp) == ("step", 1e-4, 15, 0.5, False)
    assert train_config_from_args(_args("--recipe", "reference:clft-zod")).pretrained_backbone is True
    assert train_config_from_args(_args()).recipe is None
    with pytest.raises(ConfigError, match="unknown recipe 'reference:clft-waymo'; known: paper, reference:clft-zod"):
        train_config_from_args(_args("--recipe", "reference:clft-waymo"))


# -- the reference augmentation -------------------------------------------------------------------


def _stripes() -> tuple[torch.Tensor, torch.Tensor]:
    """A 64x64 image and label of 1-pixel vertical stripes: any downscale-and-back destroys them."""
    image = torch.zeros(3, 64, 64, dtype=torch.uint8)
    image[:, :, ::2] = 255
    return image, (image[:1] // 255).to(torch.uint8) + 2


def test_crop_then_resize_passes_through_a_smaller_size():
    """With the whole image as the box, ``resized`` is the identity; ``crop-then-resize`` goes through a
    side of at most 63 px and back, so the stripes blur (image) or shift (nearest label), and the
    label keeps its ids. ``crop_side_min: 1`` leaves no smaller side to draw: the identity again."""
    image, label = _stripes()
    whole = {"hflip_p": 0.0, "crop_p": 1.0, "crop_scale": (1.0, 1.0), "rotate_p": 0.0}
    for seed in range(5):
        ours = augment_example(make_transform(AugmentConfig(**whole), (64, 64)), seed, image, label, None)
        assert torch.equal(ours[0], image) and torch.equal(ours[1], label)
        theirs = augment_example(make_transform(AugmentConfig(**whole, crop_mode="crop-then-resize"), (64, 64)), seed, image, label, None)
        assert theirs[0].shape == image.shape and theirs[1].shape == label.shape
        assert (theirs[0].int() - image.int()).abs().max() > 64 and not torch.equal(theirs[1], label)
        assert set(theirs[1].unique().tolist()) <= {2, 3}
        full = AugmentConfig(**whole, crop_mode="crop-then-resize", crop_side_min=1.0)
        assert torch.equal(augment_example(make_transform(full, (64, 64)), seed, image, label, None)[0], image)


@pytest.mark.parametrize("interpolation, new_values", [("nearest", False), ("bilinear", True)])
def test_nearest_image_rotation_invents_no_values(interpolation, new_values):
    image, label = _stripes()
    image = image // 2 + 10  # values 10 and 137; 0 is the fill
    config = AugmentConfig(hflip_p=0.0, crop_p=0.0, rotate_p=1.0, image_rotate_interpolation=interpolation)
    rotated = augment_example(make_transform(config, (64, 64)), 4, image, label, None)
    assert (not set(rotated[0].unique().tolist()) <= {0, 10, 137}) is new_values
    assert set(rotated[1].unique().tolist()) <= {0, 2, 3}  # labels stay nearest either way


# -- the trainer ----------------------------------------------------------------------------------


def test_augmentation_reaches_the_training_split_only(built_zod_sam, hf_cache, tmp_path):
    """Both splits are the train split, augmented by an always-on flip: the validation loader must
    give the rows as stored, the training split their mirror images."""
    dataset = built_zod_sam[0]
    config = TrainConfig(model="clft_tiny", model_options=SMALL_CLFT, mode="fusion", batch_size=2, val_split="train",
                         augment=AugmentConfig(hflip_p=1.0, crop_p=0.0, rotate_p=0.0))
    job = Trainer(config, dataset, tmp_path / "run", World(), torch.device("cpu"), 0, False, hf_cache, print)
    stored = with_torch_images(open_split(dataset, "frames-384", "train", hf_cache), ["image", "lidar_image", "camera_label"])
    batch = next(iter(job.val_loader))
    for position, index in enumerate(batch["index"].tolist()):
        row = stored[index]
        assert torch.equal(batch["rgb"][position], row["image"]) and torch.equal(batch["lidar"][position], row["lidar_image"])
        assert torch.equal(batch["label"][position], row["camera_label"][0])
        augmented = job.train_split[(0, index)]
        assert torch.equal(augmented["rgb"], row["image"].flip(-1)) and torch.equal(augmented["label"], row["camera_label"][0].flip(-1))


@pytest.mark.slow
def test_a_reference_recipe_trains_with_its_schedule_and_ignore_policy(built_zod_sam, hf_cache, tmp_path):
    # two epochs of one step each (trained on the 2-frame validation split)
    config = recipe_config("reference:clft-zod", model="clft_tiny", model_options=SMALL_CLFT, mode="rgb", epochs=2,
                           batch_size=2, pretrained_backbone=False, train_split="validation")
    example = TrainingSplit(open_split(built_zod_sam[0], "frames-384", "train", hf_cache), config, augment=False)[0]
    ignored = example["label"] == 1
    assert ignored.any() and (example["target"][ignored] == 0).all()  # the ignore id trained as background
    summary = train(config, built_zod_sam[0], tmp_path / "run", cache_dir=hf_cache, report=lambda message: None)
    log = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [line["lr"] for line in log] == pytest.approx([8e-5, 8e-5 * 0.99])
    assert len(list((tmp_path / "run" / "checkpoints").glob("*.safetensors"))) == 2  # keep_best 2
    sidecar = read_sidecar(summary["best"]["checkpoint"])
    assert sidecar["config"]["recipe"] == "reference:clft-zod" and sidecar["config"]["augment"]["crop_mode"] == "crop-then-resize"


@needs_checkout  # docs/method.md
def test_reference_recipes_cite_their_configs_in_the_docs():
    text = " ".join(METHOD.read_text(encoding="utf-8").split())
    for name, recipe in RECIPES.items():
        assert (recipe.source is None) == (name == "paper"), name
        if recipe.source:
            path, commit = recipe.source.split(" @ ")
            assert re.fullmatch(r"[0-9a-f]{40}", commit) and f"`{name}` is `{path}`" in text and commit[:12] in text, name
