"""The model backends sam, hq_sam and sam2 in the one batched flow (issue 21), each against its package.

Tiny randomly initialised models of each package's own classes (tests/sam_fixtures.py,
tests/backend_fixtures.py) are saved to checkpoint files and loaded through the real loader. SAM 2's
tests skip where the sam2 extra is not installed.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import torch
from pydantic import ValidationError

from backend_fixtures import HQ_TEST_BUILDERS, build_tiny_hq_sam, build_tiny_sam2, sam2_test_builders, write_checkpoint
from helpers import CHECKOUT, SMALL_BUILD_CONFIG, dataset_files, needs_checkout
from sam_fixtures import TEST_BUILDERS, build_tiny_sam
from zod_sam_dataset.builders.build import build_zod, merge_shards
from zod_sam_dataset.builders.work import BuildError
from zod_sam_dataset.cli import main
from zod_sam_dataset.config import (
    HqSamPredictorConfig,
    Sam2PredictorConfig,
    SamPredictorConfig,
    identity_dict,
    predictor_config,
    runtime_dict,
)
from zod_sam_dataset.hashing import sha256_file
from zod_sam_dataset.predictors import BackendNotInstalledError, CheckpointError, SamMaskPredictor, make_predictor
from zod_sam_dataset.predictors.checkpoints import SAM_BUILDERS, load_model, require_package
from zod_sam_dataset.predictors.hq_sam import HQ_SAM_BUILDERS

NEAR_THRESHOLD = 1e-4
WORKING = (256, 144)  # working size of the 481x271 test image at working_long_side 256
MODEL_OF = {"sam": "vit_b", "hq_sam": "vit_b", "sam2": "sam2.1_hiera_tiny"}


def _sam2():
    return pytest.importorskip("sam2", reason="the sam2 extra is not installed")


@pytest.fixture(scope="module", params=["sam", "hq_sam", "sam2"])
def backend(request):
    if request.param == "sam2":
        _sam2()
    return request.param


def _builders(backend: str) -> dict:
    return {"sam": TEST_BUILDERS, "hq_sam": HQ_TEST_BUILDERS}.get(backend) or sam2_test_builders()


def _build(backend: str, seed: int = 1234) -> torch.nn.Module:
    return {"sam": build_tiny_sam, "hq_sam": build_tiny_hq_sam, "sam2": build_tiny_sam2}[backend](seed)


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """backend -> checkpoint file of its tiny model (made on first use; SAM 2's wrapped as the released files)."""
    folder, made = tmp_path_factory.mktemp("backends"), {}

    def checkpoint(backend: str, seed: int = 1234):
        if (backend, seed) not in made:
            made[backend, seed] = write_checkpoint(folder / f"{backend}_{seed}.pth", _build(backend, seed), wrapped=backend == "sam2")
        return made[backend, seed]

    return checkpoint


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(21)
    image = np.clip(rng.normal(110, 40, (271, 481, 3)), 0, 255).astype(np.uint8)
    image[60:200, 100:260] = (200, 40, 40)
    image[20:250, 330:350] = (240, 240, 240)  # a pole
    boxes = np.array([[90, 50, 270, 210], [320, 10, 360, 260], [0, 0, 80, 81.5], [200, 100, 470, 240], [5, 150, 240, 268]])
    return image, boxes


@pytest.fixture(scope="module")
def loaded(backend, checkpoints):
    """(backend, our predictor loaded from its checkpoint file, batch size 3)."""
    config = predictor_config(
        backend=backend, sam_model=MODEL_OF[backend], sam_checkpoint=str(checkpoints(backend)), working_long_side=256, batch_size=3
    )
    return backend, SamMaskPredictor.from_checkpoint(config, model_type="tiny", builders=_builders(backend))


def reference_predictor(backend: str, model: torch.nn.Module):
    """A fresh image predictor of the backend's own package on ``model``."""
    if backend == "sam":
        from segment_anything import SamPredictor

        return SamPredictor(model)
    if backend == "hq_sam":
        from segment_anything_hq import SamPredictor as HqSamPredictor

        return HqSamPredictor(model)
    from sam2.sam2_image_predictor import SAM2ImagePredictor

    return SAM2ImagePredictor(model)


def reference_loop(backend, model, image, prompts, kind="box", **options):
    """The package's own one-prompt-at-a-time ``predict`` on the working image: (N, h, w) logits, (N,) scores."""
    predictor = reference_predictor(backend, model)
    predictor.set_image(cv2.resize(image, WORKING, interpolation=cv2.INTER_LINEAR))
    scale = WORKING[0] / image.shape[1]
    logits, scores = [], []
    for prompt in prompts * scale:
        arguments = {"box": prompt} if kind == "box" else {"point_coords": prompt[None], "point_labels": np.array([1])}
        logit, score, _ = predictor.predict(**arguments, multimask_output=False, return_logits=True, **options)
        logits.append(logit[0])
        scores.append(score[0])
    return np.stack(logits), np.array(scores, np.float32)


def assert_equal_to_reference(prediction, logits, scores):
    differing = prediction.masks != (logits > 0)
    assert not (differing & (np.abs(logits) >= NEAR_THRESHOLD)).any()
    np.testing.assert_allclose(prediction.scores, scores, rtol=0, atol=1e-5)
    coverage = prediction.masks.mean(axis=(1, 2))  # not vacuous: neither empty nor full, all different
    assert ((coverage > 0) & (coverage < 1)).all()
    assert len({mask.tobytes() for mask in prediction.masks}) == len(prediction.masks)


# --- the flow against each package -----------------------------------------------------------------


def test_batched_boxes_equal_the_packages_own_per_box_predict(loaded, scene):
    backend, predictor = loaded
    image, boxes = scene
    prediction = predictor.predict(image, boxes)
    assert prediction.masks.shape == (len(boxes), WORKING[1], WORKING[0])
    logits, scores = reference_loop(backend, _build(backend), image, boxes, **_options(backend))
    assert_equal_to_reference(prediction, logits, scores)


def test_point_prompts_equal_the_packages_own_per_point_predict(loaded, scene):
    backend, predictor = loaded
    image, _ = scene
    points = np.array([[180.0, 130.0], [340.0, 140.0], [40.0, 40.0]])
    prediction = predictor.predict_points(image, points)
    logits, scores = reference_loop(backend, _build(backend), image, points, kind="point", **_options(backend))
    assert_equal_to_reference(prediction, logits, scores)


def _options(backend: str) -> dict:
    return {"hq_token_only": False} if backend == "hq_sam" else {}


def test_frames_share_one_encoder_forward_and_get_their_own_masks(loaded, scene):
    backend, alone = loaded
    image, boxes = scene
    other = np.ascontiguousarray(image[::-1, ::-1])
    batched = SamMaskPredictor(alone.sam_predictor.model, alone.config.model_copy(update={"encoder_batch": 2}))
    encoder = batched.sam_predictor.model.image_encoder
    forwards = []
    hook = encoder.register_forward_hook(lambda module, inputs, output: forwards.append(inputs[0].shape[0]))
    try:
        batched.set_frames([image, other])
        predictions = [batched.predict(image, boxes), batched.predict(other, boxes)]
    finally:
        hook.remove()
    assert forwards == [2]  # both frames in one forward, none for the second predict
    for frame, prediction in zip((image, other), predictions):
        single = alone.predict(frame, boxes)
        np.testing.assert_array_equal(prediction.masks, single.masks)
        np.testing.assert_allclose(prediction.scores, single.scores, rtol=0, atol=1e-5)
    assert not np.array_equal(predictions[0].masks, predictions[1].masks)


def test_hq_token_only_gives_the_hq_masks_of_the_package(checkpoints, scene):
    image, boxes = scene
    masks = {}
    for hq_token_only in (False, True):
        config = HqSamPredictorConfig(sam_checkpoint=str(checkpoints("hq_sam")), working_long_side=256, hq_token_only=hq_token_only)
        prediction = SamMaskPredictor.from_checkpoint(config, model_type="tiny", builders=HQ_TEST_BUILDERS).predict(image, boxes)
        logits, scores = reference_loop("hq_sam", build_tiny_hq_sam(), image, boxes, hq_token_only=hq_token_only)
        assert_equal_to_reference(prediction, logits, scores)
        masks[hq_token_only] = prediction.masks
    assert not np.array_equal(masks[False], masks[True])


# --- checkpoints of another backend or size, missing packages --------------------------------------


def _counting(builders: dict) -> tuple[dict, list]:
    calls = []

    def counted(name, builder):
        def build():
            calls.append(name)
            return builder()

        return build

    return {name: counted(name, builder) for name, builder in builders.items()}, calls


@pytest.mark.parametrize(
    "made_for, given_to, title",
    [("hq_sam", "sam", "HQ-SAM"), ("sam", "hq_sam", "SAM"), ("sam2", "hq_sam", "SAM 2"), ("hq_sam", "sam2", "HQ-SAM")],
)
def test_a_checkpoint_of_another_backend_is_refused_naming_both_before_any_model_is_built(checkpoints, made_for, given_to, title):
    if "sam2" in (made_for, given_to):
        _sam2()
    builders, calls = _counting(_builders(given_to))
    path = checkpoints(made_for)
    given_title = {"sam": "SAM", "hq_sam": "HQ-SAM", "sam2": "SAM 2"}[given_to]
    expected = (
        f"SAM checkpoint {path} is a {title} checkpoint (backend {made_for}), not {given_title} tiny (backend {given_to}): "
        f"pass --predictor {made_for} or another checkpoint"
    )
    with pytest.raises(CheckpointError) as error:
        load_model(path, given_to, "tiny", builders=builders)
    assert str(error.value) == expected
    assert calls == []  # told from the keys alone: no architecture was built, not even on the meta device


def test_a_checkpoint_of_another_size_names_the_size_it_looks_like(checkpoints):
    with pytest.raises(CheckpointError, match=r"does not fit HQ-SAM model type vit_b: it looks like a tiny checkpoint \(.*shape mismatches"):
        load_model(checkpoints("hq_sam"), "hq_sam", "vit_b", builders=HQ_TEST_BUILDERS)


def test_sam2_checkpoints_load_wrapped_as_released_or_as_a_plain_state_dict(checkpoints, tmp_path):
    _sam2()
    plain = write_checkpoint(tmp_path / "plain.pt", build_tiny_sam2())
    for path in (checkpoints("sam2"), plain):
        model = load_model(path, "sam2", "tiny", builders=sam2_test_builders())
        torch.testing.assert_close(model.state_dict(), build_tiny_sam2().state_dict(), rtol=0, atol=0)


def test_a_missing_package_names_the_pip_install(monkeypatch, checkpoints, small_zod_tree, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "segment_anything_hq", None)  # import segment_anything_hq now fails
    with pytest.raises(BackendNotInstalledError, match=r'install it with: pip install "zod-sam-dataset\[hq\]"'):
        require_package("hq_sam")
    with pytest.raises(BackendNotInstalledError, match="predictor backend hq_sam needs the segment_anything_hq package"):
        make_predictor(HqSamPredictorConfig(sam_checkpoint=str(checkpoints("hq_sam"))))
    root, _ = small_zod_tree
    argv = ["build", "zod", str(tmp_path / "out"), "--zod-root", str(root), "--predictor", "hq_sam", "--sam-checkpoint", str(checkpoints("hq_sam"))]
    assert main(argv) == 2
    assert 'pip install "zod-sam-dataset[hq]"' in capsys.readouterr().err
    assert not (tmp_path / "out" / "_work").exists()


def test_a_plain_install_imports_neither_optional_package():
    code = (
        "import sys; from zod_sam_dataset import cli; from zod_sam_dataset.builders import build; "
        "from zod_sam_dataset.predictors import make_predictor; from zod_sam_dataset.config import predictor_config; "
        "make_predictor(predictor_config(backend='grabcut')); make_predictor(predictor_config(backend='box')); "
        "print(sorted(m for m in ('torch', 'segment_anything', 'segment_anything_hq', 'sam2', 'hydra') if m in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"


# --- configs and the command line ------------------------------------------------------------------


def test_each_backend_has_only_its_own_fields_and_sizes():
    assert predictor_config(backend="sam2").sam_model == "sam2.1_hiera_large"
    assert predictor_config(backend="hq_sam", sam_model="vit_tiny").hq_token_only is False
    for fields in (
        {"backend": "sam", "hq_token_only": True},
        {"backend": "sam2", "encoder": "fast"},
        {"backend": "hq_sam", "sam_model": "sam2.1_hiera_large"},
        {"backend": "sam", "sam_model": "vit_tiny"},
        {"backend": "hq_sam", "sam_model": "vit_tiny", "encoder": "fast"},
    ):
        with pytest.raises(ValidationError):
            predictor_config(**fields)


def test_encoder_batch_size_and_threads_are_part_of_the_identity_the_paths_are_not():
    config = SamPredictorConfig(sam_checkpoint="/a/sam.pth", encoder="fast", encoder_batch=4, batch_size=8, threads=2)
    identity = identity_dict(config)
    assert (identity["encoder"], identity["encoder_batch"], identity["batch_size"], identity["threads"]) == ("fast", 4, 8, 2)
    assert set(runtime_dict(config)) == {"sam_checkpoint", "sam_checkpoint_sha256", "device"}


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["--predictor", "hq_sam", "--sam-model", "vit_tiny"], "predictor.hq_sam.sam_model"),
        (["--predictor", "sam2", "--sam-model", "vit_b"], "predictor.sam2.sam_model"),
        (["--predictor", "sam", "--sam-model", "sam2.1_hiera_large"], "predictor.sam.sam_model"),
    ],
)
def test_the_command_line_takes_each_backends_size_names(argv, expected, tmp_path, capsys, checkpoints):
    checkpoint = str(checkpoints("hq_sam"))
    base = ["build", "zod", str(tmp_path / "out"), "--zod-root", str(tmp_path), "--sam-checkpoint", checkpoint]
    code = main([*base, *argv])
    error = capsys.readouterr().err
    if argv[1] == "hq_sam":  # accepted: fails later, on the empty tree, not on the size
        assert code == 2 and "sam_model" not in error
    else:
        assert code == 2 and expected in error


# --- builds ----------------------------------------------------------------------------------------


@pytest.fixture
def tiny_as_vit_b(monkeypatch, tmp_path):
    """The tiny SAM and HQ-SAM answer for ``vit_b``; the sha256 cache lives in the test's folder."""
    monkeypatch.setitem(SAM_BUILDERS, "vit_b", build_tiny_sam)
    monkeypatch.setitem(HQ_SAM_BUILDERS, "vit_b", build_tiny_hq_sam)
    monkeypatch.setenv("ZOD_SAM_CACHE", str(tmp_path / "cache"))


def _config(backend, checkpoint, **fields):
    predictor = predictor_config(backend=backend, sam_model="vit_b", sam_checkpoint=str(checkpoint), working_long_side=320, **fields)
    return SMALL_BUILD_CONFIG.model_copy(update={"predictor": predictor})


@pytest.mark.slow  # about a minute: two HQ-SAM builds and two shards of six small frames
def test_hq_sam_builds_are_identified_by_content_deterministic_and_refuse_to_merge_with_sam(tiny_as_vit_b, checkpoints, small_zod_tree, tmp_path):
    root, _ = small_zod_tree
    checkpoint = checkpoints("hq_sam")
    config = _config("hq_sam", checkpoint, encoder_batch=2)
    one = build_zod(tmp_path / "one", config, zod_root=root, geometries=("frames-384",))
    two = build_zod(tmp_path / "two", config, zod_root=root, geometries=("frames-384",), batch_frames=3)  # batches of 4
    assert one["built"] == two["built"] > 0
    assert dataset_files(tmp_path / "one") == dataset_files(tmp_path / "two")
    manifest = json.loads((tmp_path / "one" / "manifest.json").read_text())
    assert manifest["weights"] == {"sam_checkpoint": sha256_file(checkpoint)}
    shards = [tmp_path / "shard0", tmp_path / "shard1"]
    build_zod(shards[0], _config("sam", checkpoints("sam")), zod_root=root, geometries=("frames-384",), shard=(0, 3))
    build_zod(shards[1], _config("hq_sam", checkpoint), zod_root=root, geometries=("frames-384",), shard=(1, 3))
    with pytest.raises(BuildError, match="different plans \\(predictor backends sam vs hq_sam\\)"):
        merge_shards(tmp_path / "merged", shards)


# --- the label-quality benchmark -------------------------------------------------------------------


def _label_quality_bench():
    sys.path.insert(0, str(CHECKOUT / "benchmarks"))
    import bench_label_quality

    return bench_label_quality


@needs_checkout  # the checkout's benchmarks/bench_label_quality.py
def test_label_quality_bench_compares_predictors_side_by_side_with_their_checkpoints(tiny_as_vit_b, checkpoints, monkeypatch, capsys):
    bench = _label_quality_bench()
    argv = ["--frames", "2", "--width", "320", "--height", "180", "--predictor", "box"]
    argv += ["--predictor", "sam:vit_b", "--checkpoint", str(checkpoints("sam")), "--predictor", "hq_sam:vit_b", "--checkpoint", str(checkpoints("hq_sam"))]
    names = ["box", "sam:vit_b", "hq_sam:vit_b"]
    if importlib.util.find_spec("sam2") is not None:
        from zod_sam_dataset.predictors.sam2 import SAM2_BUILDERS

        monkeypatch.setitem(SAM2_BUILDERS, "sam2.1_hiera_tiny", build_tiny_sam2)
        argv += ["--predictor", "sam2:sam2.1_hiera_tiny", "--checkpoint", str(checkpoints("sam2"))]
        names.append("sam2:sam2.1_hiera_tiny")
    report = bench.main(argv)
    assert json.loads(capsys.readouterr().out) == report
    assert list(report["predictors"]) == names
    assert report["checkpoints"]["hq_sam:vit_b"] == checkpoints("hq_sam").name
    table = report["side_by_side"]
    assert list(table) == ["vehicle", "sign", "cyclist", "pedestrian", "miou"]
    for row, values in table.items():
        assert list(values) == names
        for name, value in values.items():
            expected = report["predictors"][name]["quality"]["all"]
            assert value == (expected["miou"] if row == "miou" else expected["iou"][row])
            assert value is None or 0 <= value <= 100
    assert table["miou"]["box"] > 0
    with pytest.raises(SystemExit, match="2 model predictor\\(s\\) \\(sam:vit_b, hq_sam:vit_b\\) but 1 --checkpoint"):
        bench.main(["--frames", "1", "--predictor", "sam:vit_b", "--predictor", "hq_sam:vit_b", "--checkpoint", "a.pth"])


@pytest.mark.slow  # about 30 s: an Iseauto build of four small frames with the tiny HQ-SAM
def test_an_iseauto_build_with_hq_sam_point_prompts_equals_the_refinement_of_each_frame(tiny_as_vit_b, checkpoints, tmp_path):
    import datasets

    from zod_sam_dataset.builders.iseauto_sam import build_iseauto, geometry_size
    from zod_sam_dataset.config import GeometryConfig, IseautoBuildConfig
    from zod_sam_dataset.geometry import resize_label
    from zod_sam_dataset.refine import refine_label
    from zod_sam_dataset.sources.iseauto import IseautoSource
    from zod_sam_dataset.sources.synthetic_iseauto import write_synthetic_iseauto

    root = tmp_path / "tree"
    ids = write_synthetic_iseauto(root, frames=4, seed=5, image_size=(96, 64))
    predictor = HqSamPredictorConfig(sam_model="vit_b", sam_checkpoint=str(checkpoints("hq_sam")), working_long_side=96)
    config = IseautoBuildConfig(geometry=GeometryConfig(output_short_side=48, square_size=32), predictor=predictor.model_copy(update={"encoder_batch": 2}))
    report = build_iseauto(tmp_path / "out", config, iseauto_root=root, synthetic=True, frames=ids)
    assert report["built"] == 4 and config.refine.prompt == "point"
    source, alone = IseautoSource(root), make_predictor(predictor)  # frame by frame, encoder_batch 1
    rows = datasets.load_dataset(str(tmp_path / "out"), "frames-32", cache_dir=str(tmp_path / "hf"))
    changed = 0
    for split in rows:
        for row in rows[split]:
            frame = source.read(row["frame_id"])
            refinement = refine_label(frame.image, frame.annotation, alone, config.refine)
            size = geometry_size(frame.image_size, "frames-384", config)
            np.testing.assert_array_equal(np.asarray(row["refined_label"]), resize_label(refinement.label, size))
            assert row["refine_changes"] == {"added": refinement.added, "removed": refinement.removed}
            changed += refinement.added + refinement.removed
    assert changed > 0  # the tiny model's masks did change the labels
