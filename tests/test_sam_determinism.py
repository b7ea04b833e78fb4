"""SAM builds are identical whatever the process count, shard split or the caller's thread count (issue 23).

The tiny random SAM of tests/sam_fixtures.py builds the session's six synthetic frames at ``num_proc``
1 and 2 and as two merged shards (tests/sam_determinism_build.py, in a subprocess: its workers must
load the tiny SAM too); ``sam_label`` is compared pixel by pixel (the count of differing pixels per
frame is the failure message), then every byte of the datasets (the prompts' float32 scores are the
bytes that follow the thread count with this model). The predictor-level tests show why: the
forwards run on ``predictor.threads`` torch threads whatever the process's own count.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from helpers import dataset_files
from sam_fixtures import build_tiny_sam, write_tiny_checkpoint
from zod_sam_dataset.config import SamPredictorConfig
from zod_sam_dataset.png import decode_png
from zod_sam_dataset.predictors.sam import SamMaskPredictor, torch_threads

SCRIPT = Path(__file__).with_name("sam_determinism_build.py")


def sam_labels(folder: Path) -> dict[str, np.ndarray]:
    """frame id -> (h, w) uint8 ``sam_label`` of every row of the dataset at ``folder``."""
    labels = {}
    for shard in sorted((folder / "data").rglob("*.parquet")):
        for row in pq.read_table(shard, columns=["frame_id", "sam_label"]).to_pylist():
            labels[row["frame_id"]] = decode_png(row["sam_label"]["bytes"])
    return labels


@pytest.fixture(scope="module")
def four_builds(small_zod_tree, tmp_path_factory) -> Path:
    """The folder of tests/sam_determinism_build.py's builds (one, two, shard0, shard1, merged)."""
    root, _ = small_zod_tree
    out = tmp_path_factory.mktemp("sam-determinism")
    checkpoint = write_tiny_checkpoint(out / "sam.pth")
    env = {**os.environ, "ZOD_SAM_CACHE": str(out / "cache")}
    subprocess.run([sys.executable, str(SCRIPT), str(root), str(checkpoint), str(out)], check=True, env=env, timeout=600)
    return out


@pytest.mark.slow  # 40-75 s: four tiny-SAM builds of six frames (two with two processes) in a subprocess
@pytest.mark.parametrize("variant", ["two", "merged"])
def test_two_processes_and_merged_shards_give_the_single_process_bytes(four_builds, variant):
    one, other = sam_labels(four_builds / "one"), sam_labels(four_builds / variant)
    assert sorted(other) == sorted(one) and len(one) == 6
    differing = {frame: int((one[frame] != other[frame]).sum()) for frame in one}
    assert differing == dict.fromkeys(one, 0), f"sam_label pixels differing from the one-process build: {differing}"
    assert dataset_files(four_builds / variant) == dataset_files(four_builds / "one")


def test_torch_threads_sets_the_count_inside_and_restores_it():
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        with pytest.raises(RuntimeError, match="inside"):
            with torch_threads(1):
                assert torch.get_num_threads() == 1
                raise RuntimeError("inside")
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_predictions_do_not_follow_the_callers_thread_count():
    """Masks, scores and stability of one frame, the caller at 1 and at 2 threads: the same bytes (the
    scores are float32 predicted IoUs: with one prompt per decoder call most of them differ by ~1e-7
    when the decoder's thread count does)."""
    rng = np.random.default_rng(7)
    image = rng.integers(0, 256, (180, 320, 3), dtype=np.uint8)
    x1, y1 = rng.uniform(0, 200, 9), rng.uniform(0, 100, 9)
    boxes = np.stack([x1, y1, x1 + rng.uniform(8, 120, 9), y1 + rng.uniform(8, 80, 9)], axis=1)
    predictor = SamMaskPredictor(build_tiny_sam(), SamPredictorConfig(working_long_side=320, batch_size=1))
    before, outputs = torch.get_num_threads(), []
    try:
        for caller in (1, 2):
            torch.set_num_threads(caller)
            outputs.append(predictor.predict(image, boxes))
            assert torch.get_num_threads() == caller
    finally:
        torch.set_num_threads(before)
    first, second = outputs
    assert first.masks.tobytes() == second.masks.tobytes()
    assert first.scores.tobytes() == second.scores.tobytes() and first.stability.tobytes() == second.stability.tobytes()
