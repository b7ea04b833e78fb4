"""One tiny-SAM ZOD-SAM build made four ways, for tests/test_sam_determinism.py (run as a script).

``python tests/sam_determinism_build.py TREE CHECKPOINT OUT`` writes under OUT: ``one`` (``num_proc=1``),
``two`` (``num_proc=2``, one frame per batch), ``shard0`` (in this process) and ``shard1`` (two
processes), and ``merged`` (the two shards merged). The predictor is the tiny SAM of sam_fixtures,
answering for ``vit_b``; it is registered at module level because the build's forkserver workers import
this file as ``__mp_main__`` (a monkeypatch in a pytest process would not reach them). This process
runs torch on more threads than each worker (a build's workers get ``cpu_count // num_proc``), so a
forward that followed the process's thread count would show in the bytes: with one prompt per decoder
call the tiny SAM's predicted IoUs (the rows' prompt scores) differ between 1 and 2 torch threads in
most prompts (its masks hardly ever: its logits rarely sit within rounding of the threshold).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch

from helpers import SMALL_BUILD_CONFIG
from sam_fixtures import build_tiny_sam
from zod_sam_dataset.builders.build import build_zod, merge_shards
from zod_sam_dataset.config import SamPredictorConfig
from zod_sam_dataset.predictors.checkpoints import SAM_BUILDERS

SAM_BUILDERS["vit_b"] = build_tiny_sam  # type: ignore[index]  (a dict; this process and its workers only)
GEOMETRY = ("frames-384",)


def build_four_ways(tree: Path, checkpoint: str, out: Path) -> None:
    """The builds listed in the module docstring, of the six-frame ``tree`` with the tiny SAM of ``checkpoint``."""
    torch.set_num_threads(max(2, (os.cpu_count() or 1) // 2 + 1))
    predictor = SamPredictorConfig(sam_model="vit_b", sam_checkpoint=checkpoint, working_long_side=320, batch_size=1)
    config = SMALL_BUILD_CONFIG.model_copy(update={"predictor": predictor})
    build_zod(out / "one", config, zod_root=tree, geometries=GEOMETRY)
    build_zod(out / "two", config, zod_root=tree, geometries=GEOMETRY, num_proc=2, batch_frames=1)
    build_zod(out / "shard0", config, zod_root=tree, geometries=GEOMETRY, shard=(0, 2))
    build_zod(out / "shard1", config, zod_root=tree, geometries=GEOMETRY, shard=(1, 2), num_proc=2)
    merge_shards(out / "merged", [out / "shard0", out / "shard1"])


if __name__ == "__main__":
    build_four_ways(Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3]))
