"""SegmentationEvaluator: batches, groups, presets and protocols over the one bincount matrix."""

import numpy as np
import pytest
import torch
from torchmetrics.classification import MulticlassJaccardIndex

from zod_sam_dataset.evaluation import SegmentationEvaluator
from zod_sam_dataset.metrics import confusion_matrix, protocol_metrics
from zod_sam_dataset.taxonomy import training_preset


def _batch(seed: int, batch=6, size=(24, 32)):
    """Dataset label ids 0..5 (with ignore id 1) and predictions of the zod-baseline classes."""
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 6, size=(batch, 1, *size)).astype(np.uint8)
    table = training_preset("zod-baseline").lookup_table(0, "background")
    prediction = np.where(rng.random((batch, *size)) < 0.6, table[labels[:, 0]], rng.integers(0, 4, size=(batch, *size)))
    return torch.from_numpy(prediction), torch.from_numpy(labels)


def preset_targets(labels: torch.Tensor, preset) -> torch.Tensor:
    """Dataset ids -> the preset's training indices, its ignore ids -> 255 (as training targets are)."""
    return torch.from_numpy(preset.lookup_table(255, "ignore"))[labels.long()]


CONDITIONS = ["night_rain", "day_fair", "day_fair", "snow", "night_rain", "day_fair"]


def test_groups_pool_into_all_and_batches_accumulate():
    prediction, labels = _batch(0)
    evaluator = SegmentationEvaluator.from_preset("zod-baseline", "standard")
    evaluator.process(prediction[:4], labels[:4], CONDITIONS[:4])
    evaluator.process(prediction[4:], labels[4:], CONDITIONS[4:])
    matrices = evaluator.confusion()
    assert list(matrices) == ["all", "day_fair", "night_rain", "snow"]
    assert np.array_equal(matrices["all"], matrices["day_fair"] + matrices["night_rain"] + matrices["snow"])
    day = [i for i, c in enumerate(CONDITIONS) if c == "day_fair"]
    mapped = preset_targets(labels[day, 0], training_preset("zod-baseline"))
    assert np.array_equal(matrices["day_fair"], confusion_matrix(prediction[day], mapped, 4, 255).numpy())
    scores = evaluator.evaluate()
    assert {g: s["frames"] for g, s in scores["groups"].items()} == {"all": 6, "day_fair": 3, "night_rain": 2, "snow": 1}
    assert scores["overall"]["miou"] == pytest.approx(np.mean([scores["groups"][g]["miou"] for g in ("day_fair", "night_rain", "snow")]))


def test_standard_protocol_excludes_ignore_like_torchmetrics():
    prediction, labels = _batch(1)
    evaluator = SegmentationEvaluator.from_preset("zod-baseline", "standard")
    evaluator.process(prediction, labels)
    target = preset_targets(labels[:, 0], training_preset("zod-baseline")).long()
    expected = MulticlassJaccardIndex(num_classes=4, average="macro", ignore_index=255)(prediction, target)
    scores = evaluator.evaluate()
    assert scores["groups"]["all"]["miou"] == pytest.approx(expected.item())
    assert scores["overall"] is None
    assert scores["groups"]["all"]["frames"] == 6


def test_clft_protocol_counts_ignore_as_background():
    prediction, labels = _batch(2)
    evaluator = SegmentationEvaluator.from_preset("zod-baseline", "clft")
    evaluator.process(prediction, labels)
    table = training_preset("zod-baseline").lookup_table(0, "background")  # the authors' {0, 1} -> 0
    expected = protocol_metrics(confusion_matrix(prediction.numpy(), table[labels[:, 0].numpy()], 4), "clft", ("b", "v", "s", "h"))
    assert evaluator.evaluate()["groups"]["all"]["miou"] == pytest.approx(expected["miou"])
    assert evaluator.confusion()["all"].sum() == labels.numel()  # no pixel left out


def test_mapped_targets_and_numpy_inputs_give_the_same_scores():
    prediction, labels = _batch(3)
    preset = training_preset("zod-baseline")
    raw = SegmentationEvaluator.from_preset(preset, "clft")
    raw.process(prediction, labels, CONDITIONS)
    mapped = SegmentationEvaluator(4, "clft", ignore_index=255, class_names=preset.class_names)
    targets = preset_targets(labels, preset).numpy()
    for i in range(6):  # one (H, W) numpy frame at a time
        mapped.process(prediction[i].numpy(), targets[i, 0], [CONDITIONS[i]])
    assert raw.evaluate() == mapped.evaluate()


def test_reset_and_all_ignore_batch():
    evaluator = SegmentationEvaluator(4, "standard")
    evaluator.process(torch.ones(2, 5, 5, dtype=torch.long), torch.full((2, 5, 5), 255))
    all_group = evaluator.evaluate()["groups"]["all"]
    assert all_group["miou"] is None and all_group["frames"] == 2 and np.sum(all_group["confusion"]) == 0
    evaluator.reset()
    assert evaluator.evaluate()["groups"]["all"]["frames"] == 0


def test_bad_batches_are_refused():
    evaluator = SegmentationEvaluator(4, "clft")
    with pytest.raises(ValueError, match="prediction holds"):
        evaluator.process(torch.full((1, 3, 3), 4), torch.zeros(1, 3, 3, dtype=torch.long))
    with pytest.raises(ValueError, match="group names"):
        evaluator.process(torch.zeros(2, 3, 3, dtype=torch.long), torch.zeros(2, 3, 3, dtype=torch.long), ["snow"])
    with pytest.raises(ValueError, match="unknown protocol"):
        SegmentationEvaluator(4, "voc")


def test_predicted_classes_equal_argmax_with_ties_and_any_layout():
    from zod_sam_dataset.evaluation import predicted_classes

    logits = torch.randint(0, 3, (3, 5, 17, 19)).float()  # many ties: argmax takes the first maximum
    logits[0, :, 0, 0] = 7.0  # all channels equal
    for layout in (logits, logits.contiguous(memory_format=torch.channels_last), logits.bfloat16()):
        assert torch.equal(predicted_classes(layout), layout.argmax(1))
    assert predicted_classes(logits)[0, 0, 0] == 0
