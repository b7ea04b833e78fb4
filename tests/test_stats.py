"""Table I statistics against counts made independently with numpy."""

from __future__ import annotations

import numpy as np
import pytest

from zod_sam_dataset.stats import TABLE_CLASSES, format_table, label_pixel_counts, table_one


def test_label_pixel_counts_equals_per_id_sums():
    label = np.random.default_rng(0).integers(0, 6, size=(37, 53), dtype=np.uint8)
    counts = label_pixel_counts(label)
    assert counts.dtype == np.int64 and counts.shape == (6,)
    assert counts.tolist() == [int((label == i).sum()) for i in range(6)]


def test_label_pixel_counts_rejects_ids_outside_the_taxonomy():
    with pytest.raises(ValueError, match="id 9"):
        label_pixel_counts(np.array([[0, 9]], dtype=np.uint8))


def test_table_one_merges_human_and_sums_per_condition():
    rng = np.random.default_rng(1)
    labels = [rng.integers(0, 6, size=(16, 16), dtype=np.uint8) for _ in range(5)]
    conditions = ["day_fair", "snow", "day_fair", "night_rain", "day_fair"]
    table = table_one((c, label_pixel_counts(m)) for c, m in zip(conditions, labels))
    assert list(table) == ["day_fair", "night_rain", "snow", "all"]
    day = np.stack([m for c, m in zip(conditions, labels) if c == "day_fair"])
    assert table["day_fair"]["frames"] == 3
    assert table["day_fair"]["pixels"]["human"] == int(np.isin(day, (4, 5)).sum())
    assert table["day_fair"]["pixels"]["vehicle"] == int((day == 2).sum())
    assert table["all"]["frames"] == 5
    assert sum(table["all"]["pixels"].values()) == 5 * 256
    assert table["all"]["percent"]["background"] == round(100 * sum(int((m == 0).sum()) for m in labels) / (5 * 256), 2)
    assert abs(sum(table["snow"]["percent"].values()) - 100.0) < 0.05


def test_format_table_has_one_row_per_condition():
    table = table_one([("day_fair", np.array([90, 2, 4, 2, 1, 1]))])
    text = format_table(table)
    lines = text.splitlines()
    assert len(lines) == 2 + 2 and all(name in lines[0] for name in TABLE_CLASSES)
    assert "| day_fair | 1 | 90 (90.00 %) | 4 (4.00 %) | 2 (2.00 %) | 2 (2.00 %) | 2 (2.00 %) |" in text
