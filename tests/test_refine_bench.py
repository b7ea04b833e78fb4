"""benchmarks/bench_refinement.py on two tiny frames: its quality and speed records are complete and consistent."""

from __future__ import annotations

import importlib.util
import sys

import pytest

from zod_sam_dataset.config import BoxPredictorConfig, RefineConfig, SamPredictorConfig
from zod_sam_dataset.predictors import BoxPredictor, SamMaskPredictor
from zod_sam_dataset.sources.iseauto import IseautoSource
from zod_sam_dataset.sources.synthetic_iseauto import write_synthetic_iseauto

from helpers import CHECKOUT, require_checkout
from sam_fixtures import build_tiny_sam

require_checkout("benchmarks/bench_refinement.py")


@pytest.fixture(scope="module")
def bench():
    path = CHECKOUT / "benchmarks" / "bench_refinement.py"
    spec = importlib.util.spec_from_file_location("bench_refinement", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_bench_records(bench, tmp_path):
    ids = write_synthetic_iseauto(tmp_path, frames=2, seed=1, image_size=(96, 64))
    source = IseautoSource(tmp_path)
    sam = SamMaskPredictor(build_tiny_sam(), SamPredictorConfig(working_long_side=96))
    quality = bench.measure_quality(source, tmp_path, ids, {"box": BoxPredictor(BoxPredictorConfig(working_long_side=96)), "sam": sam}, RefineConfig())
    assert set(quality["manual"]) == {"all", "day_fair"}
    for name in ("box", "sam"):
        record = quality["refined"][name]
        assert record["gain"]["all"]["miou"] == pytest.approx(record["scores"]["all"]["miou"] - quality["manual"]["all"]["miou"], abs=0.011)
        assert 0 <= record["scores"]["all"]["boundary_miou"] <= 100
    speed = bench.measure_speed(source, ids, sam, repeats=1)
    assert speed["masks_identical"] and speed["frames"] == 2 and speed["speedup"] > 0


def test_boundary_iou_of_identical_and_shifted_maps(bench):
    import numpy as np

    truth = np.zeros((100, 100), np.uint8)
    truth[20:60, 20:60] = 1
    meter = bench.BoundaryIoU()
    meter.process(truth, truth, "day_fair")
    assert meter.evaluate()["all"]["vehicle"] == 1.0 and meter.evaluate()["all"]["human"] is None
    shifted = bench.BoundaryIoU()
    shifted.process(np.roll(truth, 3, axis=1), truth, "day_fair")
    assert 0.2 < shifted.evaluate()["all"]["vehicle"] < 0.8
