"""Confusion matrices and both protocols' metrics against torchmetrics and direct per-class counts."""

import numpy as np
import pytest
import torch
from torchmetrics.classification import MulticlassAccuracy, MulticlassConfusionMatrix, MulticlassJaccardIndex

from zod_sam_dataset.metrics import confusion_matrix, grouped_confusion, iou_per_class, protocol_metrics

NAMES = ("background", "vehicle", "sign", "human")


def _noisy(seed: int, shape=(4, 40, 50), classes=4, ignore_share=0.1):
    rng = np.random.default_rng(seed)
    truth = rng.integers(0, classes, size=shape)
    prediction = np.where(rng.random(shape) < 0.7, truth, rng.integers(0, classes, size=shape))
    truth = np.where(rng.random(shape) < ignore_share, 255, truth)
    return prediction, truth


def test_confusion_matrix_matches_torchmetrics_for_numpy_and_torch():
    prediction, truth = _noisy(3)
    ours = confusion_matrix(prediction, truth, 4, ignore_index=255)
    theirs = MulticlassConfusionMatrix(num_classes=4, ignore_index=255)(torch.from_numpy(prediction), torch.from_numpy(truth))
    assert isinstance(ours, np.ndarray) and np.array_equal(ours, theirs.numpy())
    as_tensor = confusion_matrix(torch.from_numpy(prediction).to(torch.uint8), torch.from_numpy(truth).to(torch.uint8), 4, 255)
    assert isinstance(as_tensor, torch.Tensor) and np.array_equal(as_tensor.numpy(), ours)


def test_grouped_confusion_splits_samples_by_group():
    prediction, truth = _noisy(4)
    groups = torch.tensor([1, 0, 1, 2])
    matrices = grouped_confusion(torch.from_numpy(prediction), torch.from_numpy(truth), 4, 255, groups, 3)
    for g in range(3):
        pick = (groups == g).numpy()
        assert np.array_equal(matrices[g].numpy(), confusion_matrix(prediction[pick], truth[pick], 4, 255))


def test_opencv_and_bincount_paths_agree_with_groups():
    prediction, truth = _noisy(7, shape=(5, 24, 30), ignore_share=0.2)
    groups = torch.tensor([2, 0, 2, 1, 0])
    as_uint8 = [torch.from_numpy(a.astype(np.uint8)) for a in (prediction, truth)]  # the calcHist path
    as_int64 = [torch.from_numpy(a) for a in (prediction, truth)]  # the bincount path
    fast = grouped_confusion(*as_uint8, 4, 255, groups, 3)
    assert torch.equal(fast, grouped_confusion(*as_int64, 4, 255, groups, 3))
    assert torch.equal(grouped_confusion(*as_uint8, 4, 255)[0], fast.sum(dim=0))
    for dtype in (torch.uint8, torch.int64):
        for wrong in (4, 43, 255):  # each would land in another row's bins of the uint8 code unless refused
            with pytest.raises(ValueError, match="prediction holds"):
                grouped_confusion(torch.full((2, 3, 3), wrong, dtype=dtype), torch.zeros(2, 3, 3, dtype=dtype), 4)
        truth = torch.tensor([[0, 1], [7, 255]], dtype=dtype)
        with pytest.raises(ValueError, match=r"ignore value: \[7\]"):
            grouped_confusion(torch.zeros(2, 2, dtype=dtype), truth, 4, ignore_index=255)


def test_opencv_path_counts_a_sample_larger_than_float32_bins_hold_exactly():
    width = 4096
    height = (1 << 24) // width + 3  # more than 2**24 pixels in one sample: counted in pieces
    truth = torch.zeros(1, height, width, dtype=torch.uint8)
    prediction = torch.zeros_like(truth)
    prediction[0, -1, :5] = 1
    matrix = grouped_confusion(prediction, truth, 2)[0]
    assert matrix.tolist() == [[height * width - 5, 5], [0, 0]]


def test_standard_protocol_matches_torchmetrics():
    prediction, truth = _noisy(5)
    prediction[prediction == 2] = 1  # class 2 never predicted: its IoU and recall are 0
    matrix = confusion_matrix(prediction, truth, 4, 255)
    scores = protocol_metrics(matrix, "standard", NAMES)
    p, t = torch.from_numpy(prediction), torch.from_numpy(truth)
    per_class = MulticlassJaccardIndex(num_classes=4, average="none", ignore_index=255)(p, t)
    assert list(scores["iou"].values()) == pytest.approx(per_class.tolist())
    assert scores["miou"] == pytest.approx(MulticlassJaccardIndex(num_classes=4, average="macro", ignore_index=255)(p, t).item())
    assert scores["fwiou"] == pytest.approx(MulticlassJaccardIndex(num_classes=4, average="weighted", ignore_index=255)(p, t).item())
    assert scores["aacc"] == pytest.approx(MulticlassAccuracy(num_classes=4, average="micro", ignore_index=255)(p, t).item())
    assert scores["macc"] == pytest.approx(MulticlassAccuracy(num_classes=4, average="macro", ignore_index=255)(p, t).item())


def test_standard_miou_skips_empty_classes_like_torchmetrics():
    truth = torch.tensor([0, 0, 1, 1, 255])
    prediction = torch.tensor([0, 1, 1, 1, 3])  # class 2: empty union; class 3 only predicted on an ignored pixel
    scores = protocol_metrics(confusion_matrix(prediction, truth, 4, 255).numpy(), "standard", NAMES)
    assert scores["iou"]["sign"] is None and scores["iou"]["human"] is None
    expected = MulticlassJaccardIndex(num_classes=4, average="macro", ignore_index=255)(prediction, truth).item()
    assert scores["miou"] == pytest.approx(expected) == pytest.approx((0.5 + 2 / 3) / 2)


def _direct_clft(prediction: np.ndarray, truth: np.ndarray, classes: int) -> dict:
    """The paper's scoring written out per class on the pixel arrays (ignore 255 -> background)."""
    truth = np.where(truth == 255, 0, truth)
    iou, precision, recall, support = {}, {}, {}, {}
    for c in range(1, classes):
        tp = np.sum((prediction == c) & (truth == c))
        fp = np.sum((prediction == c) & (truth != c))
        fn = np.sum((prediction != c) & (truth == c))
        iou[c] = tp / (tp + fp + fn) if tp + fp + fn else 0.0
        precision[c] = tp / (tp + fp) if tp + fp else None
        recall[c] = tp / (tp + fn) if tp + fn else None
        support[c] = tp + fn
    total = sum(support.values())
    return {
        "miou": sum(iou.values()) / (classes - 1),
        "fwiou": sum(support[c] / total * iou[c] for c in iou),
        "iou": iou,
        "precision": precision,
        "recall": recall,
    }


def test_clft_protocol_matches_a_direct_per_class_computation():
    prediction, truth = _noisy(6)
    prediction[prediction == 3] = 0  # human never predicted: precision undefined
    truth_bg = np.where(truth == 255, 0, truth)
    scores = protocol_metrics(confusion_matrix(prediction, truth_bg, 4), "clft", NAMES)
    direct = _direct_clft(prediction, truth, 4)
    assert scores["miou"] == pytest.approx(direct["miou"])
    assert scores["fwiou"] == pytest.approx(direct["fwiou"])
    assert set(scores["iou"]) == {"vehicle", "sign", "human"}
    for c, name in enumerate(NAMES[1:], start=1):
        assert scores["iou"][name] == pytest.approx(direct["iou"][c])
        assert scores["recall"][name] == pytest.approx(direct["recall"][c])
    assert scores["precision"]["human"] is None and scores["precision"]["vehicle"] == pytest.approx(direct["precision"][1])


def test_clft_counts_an_empty_class_as_zero():
    matrix = confusion_matrix(np.array([0, 0, 2]), np.array([0, 0, 2]), 4)
    assert np.isnan(iou_per_class(matrix)[1])
    scores = protocol_metrics(matrix, "clft", NAMES)
    assert scores["iou"] == {"vehicle": None, "sign": 1.0, "human": None}
    assert scores["miou"] == pytest.approx(1 / 3)
    assert protocol_metrics(matrix, "standard", NAMES)["miou"] == pytest.approx(1.0)


def test_all_ignore_input():
    truth = np.full((2, 8, 8), 255)
    prediction = np.ones((2, 8, 8), dtype=np.int64)
    matrix = confusion_matrix(prediction, truth, 4, 255)
    assert matrix.sum() == 0
    standard = protocol_metrics(matrix, "standard", NAMES)
    assert standard["miou"] is None and standard["aacc"] is None and standard["fwiou"] is None
    assert set(standard["iou"].values()) == {None}
    clft = protocol_metrics(matrix, "clft", NAMES)
    assert clft["miou"] == 0.0 and clft["fwiou"] is None


def test_bad_inputs_are_rejected():
    with pytest.raises(ValueError, match="differ"):
        confusion_matrix(np.zeros(3), np.zeros(4), 2)
    with pytest.raises(ValueError, match="prediction holds"):
        confusion_matrix(np.array([5]), np.array([0]), 2)
    with pytest.raises(ValueError, match="truth holds"):
        confusion_matrix(np.array([0]), np.array([7]), 2, ignore_index=255)
    with pytest.raises(ValueError, match="unknown protocol"):
        protocol_metrics(np.zeros((2, 2)), "voc", ("a", "b"))


def test_opencv_path_takes_up_to_fifteen_classes_and_agrees_with_the_bincount_path():
    rng = np.random.default_rng(11)
    for classes in (2, 15, 16):  # 16 classes no longer fit a byte's codes: the bincount path counts them
        prediction = rng.integers(0, classes, size=(3, 20, 26))
        truth = np.where(rng.random(prediction.shape) < 0.1, 255, rng.integers(0, classes, size=prediction.shape))
        as_uint8 = [torch.from_numpy(a.astype(np.uint8)) for a in (prediction, truth)]
        expected = grouped_confusion(*(torch.from_numpy(a) for a in (prediction, truth)), classes, 255)
        assert torch.equal(grouped_confusion(*as_uint8, classes, 255), expected)
