"""Output integrity against concurrency, mistakes and hostile files (issue 11): the hostile corpus.

Every case asserts its exact outcome: the refusal line and exit code, or the data left intact.
Files of the corpus live in tests/hostile/ (see its README); cases that need a tree or a built
dataset are made here from the session's small synthetic tree.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from helpers import SMALL_BUILD_CONFIG, SMALL_SHORT_SIDE, SMALL_SQUARE, batch_records, cli, dataset_files, one_error_line, tree_files
from zod_sam_dataset.builders.build import build_zod
from zod_sam_dataset.builders.lock import LOCK_NAME
from zod_sam_dataset.builders.manifest import verify
from zod_sam_dataset.builders.work import BuildError
from zod_sam_dataset.cli import main
from zod_sam_dataset.splits import FrameListError

HOSTILE = Path(__file__).parent / "hostile"


def _expected(path: Path) -> str:
    first = path.read_text(encoding="utf-8", errors="replace").splitlines()[0]
    assert first.startswith("# expect: "), path
    return first[len("# expect: ") :]


def _wait_for(condition, process: subprocess.Popen, what: str, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert process.poll() is None, f"the build ended before {what}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


# --- the corpus files: configs and frame lists refused with one line and exit code 2 ---------------


@pytest.mark.parametrize("config", sorted((HOSTILE / "configs").glob("*.yaml")), ids=lambda p: p.stem)
def test_hostile_configs_are_refused_in_one_line(config, small_zod_tree, tmp_path, capsys):
    root, _ = small_zod_tree
    assert main(["build", "zod", str(tmp_path / "out"), "--zod-root", str(root), "--config", str(config)]) == 2
    err = one_error_line(capsys.readouterr().err)
    assert _expected(config) in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("frames", sorted((HOSTILE / "frame_lists").glob("*.txt")), ids=lambda p: p.stem)
def test_hostile_frame_lists_are_refused_in_one_line(frames, small_zod_tree, small_build_config_file, tmp_path, capsys):
    root, _ = small_zod_tree
    argv = ["build", "zod", str(tmp_path / "out"), "--zod-root", str(root), "--config", str(small_build_config_file), "--frames", str(frames)]
    assert main(argv) == 2
    err = one_error_line(capsys.readouterr().err)
    assert _expected(frames) in err and str(frames) in err


def test_unicode_digit_ids_are_refused_by_the_library_too(small_build_config, small_zod_tree, tmp_path):
    root, _ = small_zod_tree
    with pytest.raises(FrameListError, match="'٠٠٠٠٠١' is not a 6-digit ZOD frame id"):
        build_zod(tmp_path / "out", small_build_config, zod_root=root, frames=["٠٠٠٠٠١"])


def test_frame_ids_not_in_the_tree_are_refused_before_any_work(small_zod_tree, small_build_config_file, tmp_path, capsys):
    root, ids = small_zod_tree
    frames = tmp_path / "frames.txt"
    frames.write_text(f"{ids[0]}\n999998\n999999\n")
    out = tmp_path / "out"
    argv = ["build", "zod", str(out), "--zod-root", str(root), "--config", str(small_build_config_file), "--frames", str(frames)]
    assert main(argv) == 2
    assert one_error_line(capsys.readouterr().err) == (
        "zod-sam: error: 2 frame id(s) of the frame list are not in trainval-frames-mini.json of the tree: 999998, 999999; nothing was built\n"
    )
    assert not (out / "_work").exists()


def test_an_oversized_frame_list_is_refused_unread(small_zod_tree, small_build_config_file, tmp_path, capsys):
    from zod_sam_dataset.splits import MAX_FRAME_LIST_BYTES

    root, _ = small_zod_tree
    frames = tmp_path / "huge.txt"
    with open(frames, "wb") as handle:
        handle.truncate(MAX_FRAME_LIST_BYTES + 1)  # sparse: no disk used
    argv = ["build", "zod", str(tmp_path / "out"), "--zod-root", str(root), "--config", str(small_build_config_file), "--frames", str(frames)]
    assert main(argv) == 2
    assert f"is larger than {MAX_FRAME_LIST_BYTES} bytes" in one_error_line(capsys.readouterr().err)


@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="the machine has a CUDA GPU")
def test_cuda_device_without_a_gpu_is_a_clear_error(small_zod_tree, tmp_path, capsys):
    root, _ = small_zod_tree
    config = tmp_path / "cuda.yaml"
    config.write_text("predictor:\n  backend: sam\n  sam_checkpoint: /nonexistent.pth\n  device: cuda\n")
    assert main(["build", "zod", str(tmp_path / "out"), "--zod-root", str(root), "--config", str(config)]) == 2
    assert one_error_line(capsys.readouterr().err) == (
        "zod-sam: error: predictor.device is 'cuda' but torch sees no CUDA GPU on this machine; use predictor.device: cpu\n"
    )


# --- 11.1: the output folder lock, with real processes -------------------------------------------


def _main(*args) -> tuple[int, str]:
    """``zod-sam ARGS`` in this process: (exit code, stderr)."""
    import contextlib
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main([str(a) for a in args])
    return code, err.getvalue()


def test_a_second_build_or_resume_into_a_folder_in_use_is_refused_naming_the_pid(
    built_zod_sam, small_zod_tree, small_build_config_file, tmp_path
):
    reference, _ = built_zod_sam
    root, _ = small_zod_tree
    out = tmp_path / "out"
    build = ["build", "zod", out, "--zod-root", root, "--frames", "all", "--config", small_build_config_file]
    first = subprocess.Popen(
        [sys.executable, "-m", "zod_sam_dataset.cli", *map(str, build), "--batch-frames", "1"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    try:
        _wait_for(lambda: (out / "_work" / "plan.json").is_file(), first, "the first build planned")
        os.kill(first.pid, signal.SIGSTOP)  # the first build holds the lock, frozen mid-build
        expected = f"zod-sam: error: {out} is in use by another zod-sam process (pid {first.pid}); {{}} refused: wait for it to end\n"
        for extra in (["--overwrite"], ["--resume"], []):
            assert _main(*build, *extra) == (2, expected.format("build"))
    finally:
        os.kill(first.pid, signal.SIGCONT)
    assert first.wait(timeout=120) == 0, first.stderr.read().decode()
    assert dataset_files(out) == dataset_files(reference)  # the first build was not disturbed
    assert not (out / LOCK_NAME).exists()


_HOLD_LOCK = "import sys, time; from zod_sam_dataset.builders.lock import folder_lock\nwith folder_lock(sys.argv[1]):\n    print('locked', flush=True); time.sleep(120)\n"


def _lock_holder(folder: Path) -> subprocess.Popen:
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK, str(folder)], stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline() == "locked\n"
    return holder


def test_merge_into_a_locked_folder_and_of_a_locked_shard_is_refused(shard_folders, tmp_path):
    out = tmp_path / "merged"
    for locked, in_use in ((out, out), (shard_folders[1], shard_folders[1])):
        holder = _lock_holder(locked)
        try:
            assert _main("merge", out, *shard_folders) == (
                2, f"zod-sam: error: {in_use} is in use by another zod-sam process (pid {holder.pid}); merge refused: wait for it to end\n"
            )
        finally:
            holder.kill()
            holder.wait()
    assert not (out / "manifest.json").exists()


def test_a_lock_left_by_a_killed_process_is_taken_over(small_build_config, small_zod_tree, tmp_path):
    root, ids = small_zod_tree
    out = tmp_path / "out"
    holder = _lock_holder(out)
    holder.kill()  # SIGKILL: the lock file stays, naming a dead process
    holder.wait()
    assert (out / LOCK_NAME).read_text() == f"{holder.pid}\n"
    report = build_zod(out, small_build_config, zod_root=root, frames=ids[:2], geometries=("frames-384",))
    assert report["built"] == 2 and verify(out) == [] and not (out / LOCK_NAME).exists()


# --- 11.2: never delete what we did not write ------------------------------------------------------


@pytest.fixture(scope="module")
def shard_folders(small_zod_tree, tmp_path_factory) -> list[Path]:
    """Two shard folders of the small tree's full build (SMALL_BUILD_CONFIG). Read only."""
    root, _ = small_zod_tree
    base = tmp_path_factory.mktemp("shards")
    folders = [base / f"shard{i}" for i in range(2)]
    for index, folder in enumerate(folders):
        build_zod(folder, SMALL_BUILD_CONFIG, zod_root=root, shard=(index, 2), batch_frames=2)
    return folders


def _foreign_folder(path: Path) -> dict[str, bytes]:
    """A user's folder that happens to use our names (README.md, data/): returns its files."""
    (path / "data").mkdir(parents=True)
    (path / "data" / "measurements.csv").write_text("a,b\n1,2\n")
    (path / "README.md").write_text("my notes\n")
    (path / "thesis.tex").write_text("\\documentclass{article}\n")
    return tree_files(path)


def test_merge_into_a_folder_that_is_not_a_dataset_is_refused_and_nothing_is_touched(shard_folders, tmp_path):
    out = tmp_path / "mine"
    before = _foreign_folder(out)
    for extra in ([], ["--overwrite"]):
        assert _main("merge", out, *shard_folders, *extra) == (
            2,
            f"zod-sam: error: {out} holds files zod-sam did not write (thesis.tex); nothing was changed: build into an empty or new folder\n",
        )
        assert tree_files(out) == before


def test_build_and_overwrite_of_a_foreign_folder_are_refused_without_recommending_overwrite(
    small_zod_tree, small_build_config_file, tmp_path
):
    root, _ = small_zod_tree
    out = tmp_path / "mine"
    before = _foreign_folder(out)
    (out / "thesis.tex").unlink()  # only names we use: README.md and data/ are still the user's
    before.pop("thesis.tex")
    for extra in ([], ["--overwrite"], ["--resume"]):
        code, err = _main("build", "zod", out, "--zod-root", root, "--frames", "all", "--config", small_build_config_file, *extra)
        assert code == 2
        assert err == f"zod-sam: error: {out} holds files zod-sam did not write (README.md, data); nothing was changed: build into an empty or new folder\n"
        assert "--overwrite" not in err and tree_files(out) == before


def test_a_dataset_with_a_file_we_did_not_list_is_not_overwritten(built_zod_sam, small_build_config, small_zod_tree, tmp_path):
    reference, _ = built_zod_sam
    root, _ = small_zod_tree
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    (out / "data" / SMALL_SQUARE / "my-extra.parquet").write_bytes(b"mine")
    before = tree_files(out)
    with pytest.raises(BuildError, match=rf"holds files zod-sam did not write \(data/{SMALL_SQUARE}/my-extra.parquet\)"):
        build_zod(out, small_build_config.model_copy(update={"split_seed": 9}), zod_root=root, overwrite=True)
    assert tree_files(out) == before


def test_an_interrupted_overwrite_leaves_the_old_dataset_intact(built_zod_sam, small_zod_tree, small_build_config_file, tmp_path):
    reference, _ = built_zod_sam
    root, _ = small_zod_tree
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({**json.loads(small_build_config_file.read_text()), "split_seed": 5}))
    build = ["build", "zod", out, "--zod-root", root, "--frames", "all", "--config", other, "--overwrite"]
    process = subprocess.Popen([sys.executable, "-m", "zod_sam_dataset.cli", *map(str, build), "--batch-frames", "1"], stderr=subprocess.DEVNULL)
    _wait_for(lambda: batch_records(out), process, "a batch was committed")
    os.kill(process.pid, signal.SIGKILL)
    process.wait(timeout=30)
    assert verify(out) == []  # the old dataset, untouched, beside the new build's work folder
    kept = {p: b for p, b in dataset_files(out).items() if not p.startswith("_work/") and p != LOCK_NAME}
    assert kept == dataset_files(reference)
    assert (out / "_work" / "plan.json").is_file()
    resume_only = [a for a in build if a != "--overwrite"] + ["--resume"]  # finishing it replaces the dataset: --overwrite too
    message = f"{out} holds a dataset and an unfinished build that would replace it; pass --resume --overwrite to finish replacing it"
    assert _main(*resume_only) == (2, f"zod-sam: error: {message}\n")
    assert {p: b for p, b in dataset_files(out).items() if not p.startswith("_work/") and p != LOCK_NAME} == kept
    assert _main(*build)[0] == 0  # starts over
    assert json.loads((out / "manifest.json").read_text())["config"]["split_seed"] == 5
    assert verify(out) == [] and not (out / "_work").exists() and not (out / LOCK_NAME).exists()
    assert not list(tmp_path.glob(".copy.*")), "the staging or old folder was left behind"


def test_interrupted_merge_does_not_suggest_resume(shard_folders, tmp_path, monkeypatch, capsys):
    import zod_sam_dataset.builders.build as build

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(build, "merge_shards", interrupted)
    assert main(["merge", str(tmp_path / "out"), *map(str, shard_folders)]) == 130
    assert capsys.readouterr().err == "zod-sam: interrupted\n"


# --- 11.3: identity: resume and reruns decide by content ------------------------------------------


def test_resume_of_a_finished_build_with_another_frame_list_of_the_same_size_is_refused(
    small_build_config, small_zod_tree, tmp_path
):
    root, ids = small_zod_tree
    out = tmp_path / "out"
    build_zod(out, small_build_config, zod_root=root, frames=ids[:2], geometries=("frames-384",))
    before = tree_files(out)
    with pytest.raises(BuildError, match="holds a dataset of another config, version, frame list or source tree; pass --overwrite"):
        build_zod(out, small_build_config, zod_root=root, frames=ids[2:4], geometries=("frames-384",), resume=True)
    assert build_zod(out, small_build_config, zod_root=root, frames=ids[:2], geometries=("frames-384",), resume=True)["built"] == 2
    assert tree_files(out) == before


def _tree_with_one_changed_image(root: Path, target: Path, frame_id: str) -> Path:
    shutil.copytree(root, target)
    jpeg = next((target / "single_frames" / frame_id / "camera_front_blur").glob("*.jpg"))
    jpeg.write_bytes(jpeg.read_bytes() + b"\x00")  # still a valid JPEG, other bytes
    return jpeg


def test_resume_on_another_tree_with_the_same_index_is_refused(small_build_config, small_zod_tree, tmp_path):
    root, ids = small_zod_tree
    out = tmp_path / "out"
    build_zod(out, small_build_config, zod_root=root, frames=ids[:2], geometries=("frames-384",))
    jpeg = _tree_with_one_changed_image(root, tmp_path / "other", ids[0])
    with pytest.raises(BuildError, match=f"holds this build of other input files \\(changed input {jpeg}"):
        build_zod(out, small_build_config, zod_root=tmp_path / "other", frames=ids[:2], geometries=("frames-384",), resume=True)


def test_resume_of_an_unfinished_build_on_another_tree_is_refused(small_build_config, small_zod_tree, tmp_path):
    root, ids = small_zod_tree
    out = tmp_path / "out"
    build_zod(out, small_build_config, zod_root=root, shard=(0, 3), batch_frames=2)  # frames 0 and 1 committed
    jpeg = _tree_with_one_changed_image(root, tmp_path / "other", ids[1])
    with pytest.raises(BuildError, match=f"holds an unfinished build of other input files \\(changed input {jpeg}"):
        build_zod(out, small_build_config, zod_root=tmp_path / "other", resume=True, batch_frames=2)
    with pytest.raises(BuildError, match="unfinished build of another config, frame list or source tree"):
        build_zod(out, small_build_config, zod_root=root, frames=ids[:4], resume=True, batch_frames=2)
    assert build_zod(out, small_build_config, zod_root=root, resume=True)["built"] == 6


def test_a_build_that_failed_to_start_can_simply_be_rerun(small_build_config, small_zod_tree, tmp_path):
    from zod_sam_dataset.config import SamPredictorConfig
    from zod_sam_dataset.predictors import CheckpointError

    root, ids = small_zod_tree
    out = tmp_path / "out"
    garbage = tmp_path / "sam.pth"
    garbage.write_bytes(b"not a checkpoint")
    sam = small_build_config.model_copy(update={"predictor": SamPredictorConfig(sam_model="vit_b", sam_checkpoint=str(garbage))})
    with pytest.raises(CheckpointError):
        build_zod(out, sam, zod_root=root, frames=ids[:2])
    assert (out / "_work" / "plan.json").is_file() and not batch_records(out)
    report = build_zod(out, small_build_config, zod_root=root, frames=ids[:2], geometries=("frames-384",))  # no flag needed
    assert report["built"] == 2 and verify(out) == []


# --- 11.4: a NaN box is dropped and recorded, not silently turned into a zero-width box ------------


def test_nan_box_corners_are_dropped_and_recorded(small_build_config, small_zod_tree, tmp_path):
    root, ids = small_zod_tree
    tree = tmp_path / "zod"
    shutil.copytree(root, tree)
    only_nan, one_nan = ids[0], ids[1]
    for frame_id, rows in ((only_nan, None), (one_nan, [0])):
        path = tree / "single_frames" / frame_id / "annotations" / "object_detection.json"
        objects = json.loads(path.read_text())
        for row in range(len(objects)) if rows is None else rows:
            objects[row]["geometry"]["coordinates"] = [[float("nan"), 5], [9, 5], [9, 9], [float("nan"), 9]]
        path.write_text(json.dumps(objects))  # json writes the NaN literal, as a broken exporter would
        if rows is None:
            count = len(objects)
    report = build_zod(tmp_path / "out", small_build_config, zod_root=tree, frames=ids[:2], geometries=("frames-384",))
    assert report["built"] == 2
    rows = ", ".join(map(str, range(count)))
    assert report["notes"][only_nan] == [f"{count} object(s) dropped for NaN, infinite or malformed box coordinates (annotation rows {rows})"]
    assert report["notes"][one_nan] == ["1 object(s) dropped for NaN, infinite or malformed box coordinates (annotation rows 0)"]


# --- 11.5: verify misses nothing ------------------------------------------------------------------


def _edited_copy(reference: Path, target: Path, edit) -> Path:
    shutil.copytree(reference, target)
    manifest = json.loads((target / "manifest.json").read_text())
    edit(manifest)  # edits in place
    (target / "manifest.json").write_text(json.dumps(manifest))
    return target


def _verify_cli(out: Path) -> tuple[int, str, str]:
    done = cli("verify", out)
    return done.returncode, done.stdout, done.stderr


def test_verify_flags_an_extra_parquet_file(built_zod_sam, tmp_path):
    reference, _ = built_zod_sam
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    shard = next((out / "data" / SMALL_SQUARE).glob("train-*.parquet"))
    shutil.copy(shard, shard.with_name("train-extra.parquet"))
    code, stdout, _ = _verify_cli(out)
    assert (code, stdout) == (1, f"unlisted file data/{SMALL_SQUARE}/train-extra.parquet: not in the manifest (not written by this build)\n")


def test_verify_flags_a_symlink_out_of_the_folder(built_zod_sam, tmp_path):
    reference, _ = built_zod_sam
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    (out / "figures" / "host.png").symlink_to("/etc/hostname")
    assert verify(out) == ["unlisted symlink figures/host.png: not a regular file or folder (not read)"]


@pytest.mark.parametrize(
    "edit, problems",
    [
        (lambda m: m["outputs"].pop("README.md"), ["the manifest does not list README.md"]),
        (lambda m: m.update(fingerprint="0" * 64), ["the fingerprint does not match the manifest's config and weights (one of them was edited)"]),
        (lambda m: m["config"].update(split_seed=7), ["the fingerprint does not match the manifest's config and weights (one of them was edited)"]),
        (lambda m: m["weights"].update(sam_checkpoint="1" * 64), ["the fingerprint does not match the manifest's config and weights (one of them was edited)"]),
        (lambda m: m["config"]["prompts"].update(top_k=0), ["invalid config manifest.json config: prompts.top_k: Input should be greater than or equal to 1"]),
        (lambda m: m["outputs"].update({"../../etc/hostname": "0" * 64}), ["unsafe output path '../../etc/hostname': leaves {out} (not followed)"]),
        (lambda m: m["outputs"].update({"/etc/hostname": "0" * 64}), ["unsafe output path '/etc/hostname': leaves {out} (not followed)"]),
    ],
    ids=["lost-readme", "edited-fingerprint", "edited-config", "edited-weights", "invalid-config", "dotdot-path", "absolute-path"],
)
def test_verify_names_each_problem_of_an_edited_manifest(built_zod_sam, tmp_path, edit, problems):
    reference, _ = built_zod_sam
    out = _edited_copy(reference, tmp_path / "copy", edit)
    code, stdout, stderr = _verify_cli(out)
    assert code == 1 and stdout.splitlines() == [p.format(out=out) for p in problems]
    assert stderr == f"{out}: {len(problems)} problem(s) against the manifest\n"


def test_verify_names_lost_outputs(built_zod_sam, tmp_path):
    reference, _ = built_zod_sam
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    for shard in (out / "data" / SMALL_SHORT_SIDE).glob("*.parquet"):
        shard.unlink()
    (out / "build_report.json").unlink()
    problems = verify(out)
    assert f"missing output {out / 'build_report.json'}" in problems
    assert sum(p.startswith(f"missing output {out / 'data' / SMALL_SHORT_SIDE}") for p in problems) >= 1 and len(problems) >= 2


@pytest.mark.parametrize(
    "manifest, message",
    [
        ("[1, 2]", "is not a zod-sam manifest: a JSON list, not an object"),
        ('{"format": "zod-sam-manifest/1"', "unreadable manifest"),
        ("LOST_OUTPUTS", "outputs: Field required"),
        ("EMPTY_OUTPUTS", "outputs: Dictionary should have at least 1 item"),
        ('{"format": "other"}', "is not a zod-sam manifest (format 'other')"),
    ],
    ids=["json-list", "truncated", "lost-outputs", "empty-outputs", "other-format"],
)
def test_verify_of_a_broken_manifest_is_one_line_exit_2(built_zod_sam, tmp_path, manifest, message):
    reference, _ = built_zod_sam
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    data = json.loads((out / "manifest.json").read_text())
    if manifest == "LOST_OUTPUTS":
        data.pop("outputs")
        manifest = json.dumps(data)
    elif manifest == "EMPTY_OUTPUTS":
        manifest = json.dumps({**data, "outputs": {}})
    (out / "manifest.json").write_text(manifest)
    done = cli("verify", out)
    assert done.returncode == 2 and message in one_error_line(done)


def test_stats_on_an_undecodable_png_is_one_line(built_zod_sam, tmp_path):
    reference, _ = built_zod_sam
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    shard = next((out / "data" / SMALL_SQUARE).glob("train-*.parquet"))
    table = pq.read_table(shard)
    labels = table.column("camera_label").to_pylist()
    labels[0] = {**labels[0], "bytes": b"\x89PNG\r\n\x1a\n garbage"}
    index = table.schema.get_field_index("camera_label")
    pq.write_table(table.set_column(index, table.schema.field(index), pa.array(labels, type=table.schema.field(index).type)), shard)
    done = cli("stats", out)
    last = done.stderr.splitlines()[-1]  # before it, OpenCV's native decoder may log its own warning lines
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert last == f"zod-sam: error: {shard} (row group 0): camera_label: bytes are not a decodable PNG image (truncated before the end of its IHDR chunk)"


def test_verify_accepts_a_folder_of_an_older_version_whose_files_match(built_zod_sam, tmp_path):
    """0.2.0 manifests had no identity/runtime and another config schema: their files are still checked."""
    reference, _ = built_zod_sam

    def older(manifest):
        manifest.pop("identity"), manifest.pop("runtime")
        manifest["versions"]["zod-sam-dataset"] = "0.2.0"
        manifest["config"]["predictor"].update(device="cpu", grabcut_iterations=3)  # the old flat PredictorConfig

    out = _edited_copy(reference, tmp_path / "copy", older)
    assert verify(out) == []
    (out / "README.md").write_text("changed\n")
    assert verify(out) == [f"changed output {out / 'README.md'}: sha256 differs from the manifest"]


def test_exchange_swaps_two_folders_atomically_or_by_renames(tmp_path, monkeypatch):
    from zod_sam_dataset.builders import output

    a, b = tmp_path / "a", tmp_path / "b"
    for folder, text in ((a, "new"), (b, "old")):
        folder.mkdir()
        (folder / "file").write_text(text)
    output.exchange(a, b)  # renameat2(RENAME_EXCHANGE)
    assert ((a / "file").read_text(), (b / "file").read_text()) == ("old", "new")
    monkeypatch.setattr(output.ctypes, "CDLL", lambda *args, **kwargs: object())  # a libc without renameat2
    output.exchange(a, b)
    assert ((a / "file").read_text(), (b / "file").read_text()) == ("new", "old")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]
