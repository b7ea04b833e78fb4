"""benchmarks/bench_reference_generator.py on one real-size frame with the tiny SAM: our build's
``sam_label`` equals the authors' per-box call pattern's, and the record is complete.

In a subprocess: without ``--checkpoint`` the script registers the tiny SAM as ``vit_b`` in its process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_reference_generator.py"


@pytest.mark.slow  # 12-20 s: one 3848x2168 synthetic frame, the reference and two builds
def test_our_build_labels_equal_the_reference_call_pattern(tmp_path):
    env = {**os.environ, "ZOD_SAM_CACHE": str(tmp_path / "cache")}
    done = subprocess.run([sys.executable, str(SCRIPT), "--frames", "1", "--threads", "1,2"], capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout)
    assert result["frames"] == 1 and result["image_size"] == [3848, 2168] and list(result["prompts_per_frame"].values())[0] > 0
    assert [run["threads"] for run in result["ours"]] == [1, 2]
    for run in result["ours"]:
        assert run["pixel_agreement"] == 1.0 and set(run["differing_pixels"].values()) == {0}
        assert run["seconds"] > 0 and run["speed_ratio"] == pytest.approx(result["reference"]["seconds"] / run["seconds"])
