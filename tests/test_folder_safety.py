"""Never lose a dataset, clean our own leftovers, refuse hostile entries (issue 18: items 3, 4, 6 and 8).

Sequences of commands through the real CLI (``python -m zod_sam_dataset.cli``, or its ``main`` in this
process where the tiny SAM must be registered), the box predictor and the session's small synthetic
tree: a failed ``--overwrite`` then plain reruns (an interrupted one is in tests/test_integrity.py), kills at every write of a build and of an overwrite
then ``--resume`` (``tests/kill_sweep.py``), the leftovers of kills, a running build's staging folder,
FIFOs, sockets, symlinks, duplicate manifest keys and 1,500 nested folders in verify, push --dry-run
and build --overwrite, and ``synth`` over an existing tree.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers import SMALL_BUILD_CONFIG, SMALL_SQUARE, cli, dataset_files
from zod_sam_dataset.builders.build import build_zod
from zod_sam_dataset.builders.lock import LOCK_NAME
from zod_sam_dataset.builders.manifest import verify
from zod_sam_dataset.builders.work import BuildError
from zod_sam_dataset.filetree import remove_tree, walk
from zod_sam_dataset.hashing import sha256_file

TESTS = Path(__file__).parent
GEOMETRY = "frames-384"  # requested by its default name: the square config, named frames-<its size> in the folder


def _error(done: subprocess.CompletedProcess) -> str:
    """The one error line of a refused command (exit code 2)."""
    lines = [line[line.find("zod-sam: "):] if "zod-sam: " in line else line for line in done.stderr.splitlines()]
    lines = [line for line in lines if line.strip() and not line.startswith("building:")]  # the progress bar
    assert done.returncode == 2 and len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    return lines[0]


def _kept(folder: Path) -> dict[str, bytes]:
    """The dataset files of ``folder`` (not the work folder, the lock or temporary files)."""
    return {p: b for p, b in dataset_files(folder).items() if not p.startswith(("_work/", "."))}


def _beside(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.parent.iterdir() if p.name.startswith(f".{folder.name}."))


def _frames_file(path: Path, ids) -> Path:
    path.write_text("".join(f"{i}\n" for i in ids))
    return path


def _config_file(path: Path, **fields) -> Path:
    from zod_sam_dataset.config import canonical_json

    path.write_text(json.dumps({**json.loads(canonical_json(SMALL_BUILD_CONFIG)), **fields}))
    return path


# --- item 3: a finished dataset is replaced only with --overwrite ---------------------------------


@pytest.fixture
def tiny_as_vit_b(monkeypatch, tmp_path):
    from sam_fixtures import build_tiny_sam
    from zod_sam_dataset.predictors.checkpoints import SAM_BUILDERS

    monkeypatch.setitem(SAM_BUILDERS, "vit_b", build_tiny_sam)
    monkeypatch.setenv("ZOD_SAM_CACHE", str(tmp_path / "cache"))


def test_a_failed_overwrite_keeps_the_dataset_and_the_folder_usable(
    built_zod_sam, small_zod_tree, small_build_config_file, tmp_path, tiny_as_vit_b
):
    from sam_fixtures import write_tiny_checkpoint
    from zod_sam_dataset.cli import main

    reference, _ = built_zod_sam
    root, ids = small_zod_tree
    out = tmp_path / "k"
    shutil.copytree(reference, out)
    not_a_checkpoint = tmp_path / "passwd"
    not_a_checkpoint.write_text("root:x:0:0:root:/root:/bin/bash\n")
    same = ["build", "zod", out, "--zod-root", root, "--frames", "all", "--config", small_build_config_file]
    failed = cli(*same, "--predictor", "sam", "--sam-checkpoint", not_a_checkpoint, "--overwrite")
    assert _error(failed).startswith(f"zod-sam: error: SAM checkpoint {not_a_checkpoint} cannot be read")
    assert _kept(out) == dataset_files(reference) and verify(out) == []

    four, other = _frames_file(tmp_path / "four.txt", ids[:4]), _config_file(tmp_path / "other.json", split_seed=5)
    plain_other = cli("build", "zod", out, "--zod-root", root, "--frames", four, "--config", other)
    assert _error(plain_other) == (
        f"zod-sam: error: {out} holds a dataset of another config, version, frame list or source tree; pass --overwrite to replace it"
    )
    assert dataset_files(out) == dataset_files(reference)  # the failed run's empty work folder is gone too
    assert _error(cli(*same)) == f"zod-sam: error: {out} already holds this build; pass --overwrite to rebuild it"
    assert cli(*same, "--resume").returncode == 0 and dataset_files(out) == dataset_files(reference)

    checkpoint = write_tiny_checkpoint(tmp_path / "sam.pth")
    sam = ["--predictor", "sam", "--sam-model", "vit_b", "--sam-checkpoint", checkpoint, "--frames", four, "--geometry", GEOMETRY]
    assert main([str(a) for a in (*same[:5], "--config", small_build_config_file, *sam, "--overwrite")]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["weights"] == {"sam_checkpoint": sha256_file(checkpoint)} and manifest["frames"]["built"] == 4
    assert verify(out) == [] and not (out / "_work").exists() and not (out / LOCK_NAME).exists() and _beside(out) == []


def test_iseauto_a_failed_overwrite_keeps_the_dataset(tmp_path):
    from zod_sam_dataset.builders.iseauto_sam import build_iseauto
    from zod_sam_dataset.config import GeometryConfig, GrabCutPredictorConfig, IseautoBuildConfig, SamPredictorConfig
    from zod_sam_dataset.predictors import CheckpointError
    from zod_sam_dataset.sources.synthetic_iseauto import write_synthetic_iseauto

    root = tmp_path / "tree"
    write_synthetic_iseauto(root, frames=2, seed=1, image_size=(64, 48))
    config = IseautoBuildConfig(geometry=GeometryConfig(output_short_side=48, square_size=32), predictor=GrabCutPredictorConfig(working_long_side=64))
    out = tmp_path / "out"
    build_iseauto(out, config, iseauto_root=root, synthetic=True, geometries=(GEOMETRY,))
    before = dataset_files(out)
    garbage = tmp_path / "sam.pth"
    garbage.write_bytes(b"not a checkpoint")
    sam = config.model_copy(update={"predictor": SamPredictorConfig(sam_model="vit_b", sam_checkpoint=str(garbage))})
    with pytest.raises(CheckpointError):
        build_iseauto(out, sam, iseauto_root=root, synthetic=True, geometries=(GEOMETRY,), overwrite=True)
    assert _kept(out) == before and (out / "_work" / "plan.json").is_file()
    with pytest.raises(BuildError, match=f"^{re.escape(str(out))} holds a dataset of another config"):
        build_iseauto(out, config.model_copy(update={"split_seed": 4}), iseauto_root=root, synthetic=True, geometries=(GEOMETRY,))
    with pytest.raises(BuildError, match=f"^{re.escape(str(out))} already holds this build; pass --overwrite to rebuild it$"):
        build_iseauto(out, config, iseauto_root=root, synthetic=True, geometries=(GEOMETRY,))
    assert dataset_files(out) == before


# --- item 3: kills at every write, then --resume ---------------------------------------------------


def _sweep(tmp_path: Path, **spec) -> dict:
    spec_file = tmp_path / "spec.json"
    (tmp_path / "tries").mkdir()
    spec_file.write_text(json.dumps({"base": str(tmp_path / "tries"), **{k: v if k == "every" else _strings(v) for k, v in spec.items()}}))
    done = subprocess.run([sys.executable, str(TESTS / "kill_sweep.py"), str(spec_file)], capture_output=True, text=True, timeout=900, cwd=TESTS)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _strings(value):
    return [str(v) for v in value] if isinstance(value, list) else str(value)


def _covered(result: dict) -> set[int]:
    """The write indices whose state some try killed in (a try also covers the writes after no-op ones)."""
    writes, covered = result["writes"], set()
    for attempt in result["tries"]:
        point = attempt["point"]
        covered.add(point)
        while point + 1 < len(writes) and writes[point][2]:
            point += 1
            covered.add(point)
    return covered


def _top_level_writes(result: dict, name: str) -> list[int]:
    """Indices of the writes of a top-level file (a temporary file created or renamed) of the output or staging folder."""
    return [
        i
        for i, (event, path, _) in enumerate(result["writes"])
        if event in ("open", "os.rename") and path.count("/") == 1 and (path.startswith(f"{name}/") or path.startswith(f".{name}.new-"))
    ]


@pytest.fixture(scope="module")
def two_frame_builds(small_zod_tree, tmp_path_factory) -> dict:
    """Two-frame, one-config clean builds of the small tree: ``a`` (SMALL_BUILD_CONFIG) and ``b`` (split seed 5),
    with the CLI arguments that build them (``{out}`` for the folder)."""
    root, ids = small_zod_tree
    base = tmp_path_factory.mktemp("two-frames")
    frames = _frames_file(base / "two.txt", ids[:2])
    builds = {}
    for name, fields in (("a", {}), ("b", {"split_seed": 5})):
        config = SMALL_BUILD_CONFIG.model_copy(update=fields)
        build_zod(base / name, config, zod_root=root, frames=ids[:2], geometries=(GEOMETRY,), batch_frames=1)
        argv = ["build", "zod", "{out}", "--zod-root", root, "--frames", frames, "--config", _config_file(base / f"{name}.json", **fields)]
        builds[name] = (base / name, [*argv, "--geometry", GEOMETRY, "--batch-frames", "1"])
    return builds


def _assert_every_try_resumed(result: dict, name: str) -> None:
    assert result["count_run"] == "exit 0" and result["count_run_equal"]
    assert _covered(result) == set(range(len(result["writes"])))
    assert set(_top_level_writes(result, name)) <= _covered(result) and len(_top_level_writes(result, name)) >= 6  # report, card, manifest
    bad = [t for t in result["tries"] if (t["killed"], t["finish"], t["equal"], t["left"]) != ("SIGKILL", "exit 0", True, [])]
    assert not bad, bad


@pytest.mark.slow  # about 50 tries of a two-frame build, each a fork: 20 s of CPU
def test_a_build_killed_at_any_write_is_finished_by_resume(two_frame_builds, tmp_path):
    reference, argv = two_frame_builds["a"]
    result = _sweep(tmp_path, reference=reference, build=argv, finish=[*argv, "--resume"])
    _assert_every_try_resumed(result, "count")
    assert len(result["tries"]) >= 40


@pytest.mark.slow  # about 60 tries, each a fork: 25 s of CPU
def test_an_overwrite_killed_at_any_write_keeps_a_dataset_and_is_finished(two_frame_builds, tmp_path):
    old, _ = two_frame_builds["a"]
    reference, argv = two_frame_builds["b"]
    result = _sweep(tmp_path, reference=reference, start=old, build=[*argv, "--overwrite"], finish=[*argv, "--resume", "--overwrite"])
    _assert_every_try_resumed(result, "count")
    kept = {t["dataset_after_kill"] for t in result["tries"]}
    assert kept == {"0", "1"}  # the old dataset intact until the swap, the new one complete after it: never none or a mix
    swap = next(i for i, (event, path, _) in enumerate(result["writes"]) if event == "os.chmod" and path.startswith(".count.new-"))
    assert {t["dataset_after_kill"] for t in result["tries"] if t["point"] <= swap} == {"0"}


# --- item 3: leftovers of kills are ours, recognised by exact names, and cleaned ---------------------


def _leftovers(out: Path) -> tuple[list[Path], list[Path]]:
    """Add what kills leave (ours) and look-alikes that are not ours; returns (ours, not ours)."""
    (out / "_work" / "batches").mkdir(parents=True)
    ours = [
        out / ".build_report.json.k2j_x9ab.tmp",  # a 0.3 mkstemp name
        out / ".manifest.json.0123abcd.tmp",
        out / ".table_one.frames-384.json.deadbeef.tmp",
        out / "_work" / "batches" / ".000000_000001.json.00ff00ff.tmp",
        out.parent / f".{out.name}.new-ab12cd_9",
    ]
    not_ours = [
        out.parent / f".{out.name}.new-notes.txt",
        out.parent / f".{out.name}.new-ABCDEFGH",
        out.parent / f".{out.name}2.new-ab12cd34",
        out.parent / f"{out.name}.new-ab12cd34",
    ]
    for path in ours[:4] + not_ours[:1]:
        path.write_bytes(b"partial")
    for folder in (ours[4], *not_ours[1:]):
        (folder / "data").mkdir(parents=True)
        (folder / "data" / "big.parquet").write_bytes(bytes(1 << 20))
    return ours, not_ours


@pytest.mark.parametrize("command", ["resume", "plain", "overwrite", "merge"])
def test_leftovers_of_kills_are_cleaned_by_the_next_run(command, built_zod_sam, small_zod_tree, small_build_config_file, tmp_path):
    reference, _ = built_zod_sam
    root, _ = small_zod_tree
    out = tmp_path / "k"
    shutil.copytree(reference, out)
    ours, not_ours = _leftovers(out)
    before = {p: p.read_bytes() if p.is_file() else sorted(p.rglob("*")) for p in not_ours}
    build = ["build", "zod", out, "--zod-root", root, "--frames", "all", "--config", small_build_config_file]
    if command == "merge":
        shards = [tmp_path / "s0", tmp_path / "s1"]
        for index, shard in enumerate(shards):
            build_zod(shard, SMALL_BUILD_CONFIG, zod_root=root, shard=(index, 2), batch_frames=2)
        done = cli("merge", out, *shards, "--overwrite")
    else:
        done = cli(*build, *{"resume": ["--resume"], "plain": [], "overwrite": ["--overwrite"]}[command])
    if command == "plain":
        assert _error(done) == f"zod-sam: error: {out} already holds this build; pass --overwrite to rebuild it"
    else:
        assert done.returncode == 0, done.stderr
    assert [p for p in ours if p.exists()] == []
    assert {p: p.read_bytes() if p.is_file() else sorted(p.rglob("*")) for p in not_ours} == before
    assert dataset_files(out) == dataset_files(reference) and verify(out) == []


def test_a_temporary_name_in_a_foreign_folder_is_not_touched(small_zod_tree, small_build_config_file, tmp_path):
    root, _ = small_zod_tree
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / ".README.md.abcdefgh.tmp").write_text("also mine")
    for extra in ([], ["--overwrite"], ["--resume"]):
        done = cli("build", "zod", out, "--zod-root", root, "--frames", "all", "--config", small_build_config_file, *extra)
        assert _error(done) == f"zod-sam: error: {out} holds files zod-sam did not write (notes.txt); nothing was changed: build into an empty or new folder"
    assert sorted(p.name for p in out.iterdir()) == [".README.md.abcdefgh.tmp", "notes.txt"]


#: ``python -c`` program: ``zod-sam ARGV`` that SIGSTOPs itself, once, as it creates its (AFTER + 1)-th file under PREFIX.
_STOP_AT_WRITE = """
import os, signal, sys
prefix, after = sys.argv[1], int(sys.argv[2])
seen = []
def hook(event, args):
    if event == "open" and isinstance(args[0], (str, bytes)) and isinstance(args[2], int) and args[2] & os.O_CREAT:
        if os.fsdecode(args[0]).startswith(prefix):
            seen.append(args[0])
            if len(seen) == after + 1:
                os.kill(os.getpid(), signal.SIGSTOP)
sys.addaudithook(hook)
from zod_sam_dataset.cli import main
sys.exit(main(sys.argv[3:]))
"""


def _run_stopped_at(argv, prefix: Path, after: int) -> subprocess.Popen:
    """Start ``zod-sam argv`` and wait until it stops itself (``_STOP_AT_WRITE``); returns the stopped process."""
    process = subprocess.Popen([sys.executable, "-c", _STOP_AT_WRITE, str(prefix), str(after), *map(str, argv)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while Path(f"/proc/{process.pid}/stat").read_text().rsplit(") ", 1)[1][0] != "T":
        assert process.poll() is None, process.stderr.read().decode()
        assert time.monotonic() < deadline, "the build did not reach the write"
        time.sleep(0.02)
    return process


def test_a_running_builds_staging_folder_is_not_removed_by_another_run(two_frame_builds, tmp_path):
    (old, _), (reference, argv) = two_frame_builds["a"], two_frame_builds["b"]
    out = tmp_path / "k"
    shutil.copytree(old, out)
    argv = [a.replace("{out}", str(out)) if isinstance(a, str) else a for a in argv]
    running = _run_stopped_at([*argv, "--overwrite"], tmp_path / f".{out.name}.new-", after=1)  # stopped in its staging folder
    try:
        staging = _beside(out)
        assert len(staging) == 1 and staging[0].startswith(".k.new-")
        for extra in (["--overwrite"], ["--resume"], []):
            assert _error(cli(*argv, *extra)) == (
                f"zod-sam: error: {out} is in use by another zod-sam process (pid {running.pid}); build refused: wait for it to end"
            )
        assert _beside(out) == staging and any((tmp_path / staging[0] / "data").rglob("*.parquet"))
    finally:
        running.send_signal(signal.SIGCONT)
    assert running.wait(timeout=120) == 0, running.stderr.read().decode()
    assert dataset_files(out) == dataset_files(reference) and _beside(out) == []


# --- item 4: verify and push --dry-run refuse special files, duplicate keys; no recursion on depth ---


def _push_dry_run(out: Path) -> subprocess.CompletedProcess:
    return cli("push", out, "--repo-id", "org/zod-sam", "--dry-run", timeout=60)


def _copy(reference: Path, target: Path) -> Path:
    shutil.copytree(reference, target)
    return target


def _socket_at(path: Path) -> None:
    cwd = os.getcwd()
    os.chdir(path.parent)  # a socket path is limited to 107 bytes: bind by name
    try:
        socket.socket(socket.AF_UNIX).bind(path.name)
    finally:
        os.chdir(cwd)


def _special_entries(out: Path) -> list[str]:
    """A FIFO, a socket and a symlink to a device under data/ and figures/, and a listed output replaced by a FIFO."""
    os.mkfifo(out / "data" / SMALL_SQUARE / "pipe.parquet")
    _socket_at(out / "figures" / "sock")
    (out / "data" / "null").symlink_to("/dev/null")
    figure = sorted((out / "figures").glob("*.png"))[0]
    figure.unlink()
    os.mkfifo(figure)
    return [
        f"output {figure} is a FIFO, not a regular file (not read)",
        "unlisted symlink data/null: not a regular file or folder (not read)",
        f"unlisted FIFO data/{SMALL_SQUARE}/pipe.parquet: not a regular file or folder (not read)",
        "unlisted socket figures/sock: not a regular file or folder (not read)",
    ]


def test_verify_and_push_refuse_fifos_sockets_and_symlinks_without_reading_them(built_zod_sam, tmp_path):
    reference, _ = built_zod_sam
    out = _copy(reference, tmp_path / "copy")
    problems = _special_entries(out)
    done = cli("verify", out, timeout=60)  # a FIFO opened for reading would block until the timeout
    assert (done.returncode, done.stdout) == (1, "".join(f"{line}\n" for line in problems))
    assert done.stderr == f"{out}: {len(problems)} problem(s) against the manifest\n"
    assert _error(_push_dry_run(out)) == f"zod-sam: error: {out} does not match its manifest, nothing pushed: {problems[0]} (and 3 more; run zod-sam verify)"


def test_a_listed_output_replaced_by_a_symlink_is_a_problem(built_zod_sam, tmp_path):
    reference, _ = built_zod_sam
    out = _copy(reference, tmp_path / "copy")
    (out / "README.md").unlink()
    shutil.copy(out / "build_report.json", out / "report-copy.json")
    (out / "README.md").symlink_to("report-copy.json")
    assert verify(out) == [f"output {out / 'README.md'} is a symlink, not a regular file (not read)"]


def _duplicate_key(text: str, key: str, value: str) -> str:
    """The manifest text with ``key`` given twice in ``outputs``: first ``value``, then the real one."""
    return text.replace('"outputs": {\n', f'"outputs": {{\n    "{key}": "{value}",\n', 1)


@pytest.mark.parametrize("edit", ["outputs", "top-level"])
def test_a_manifest_with_a_key_given_twice_is_refused(edit, built_zod_sam, tmp_path):
    reference, _ = built_zod_sam
    out = _copy(reference, tmp_path / "copy")
    text = (out / "manifest.json").read_text()
    if edit == "outputs":  # json would keep the last, true, digest: the folder passed verify
        text, key = _duplicate_key(text, "README.md", "0" * 64), "README.md"
    else:
        text, key = text.replace('{\n  "config"', '{\n  "dataset": "iseauto-sam",\n  "config"', 1), "dataset"
    (out / "manifest.json").write_text(text)
    message = f"unreadable manifest {out / 'manifest.json'}: key {key!r} is given twice"
    assert _error(cli("verify", out)) == f"zod-sam: error: {message}"
    assert _error(_push_dry_run(out)) == f"zod-sam: error: {out} is not a verifiable dataset folder: {message}"


DEPTH = 1500


def _deep_folders(top: Path, depth: int = DEPTH) -> Path:
    """``depth`` nested folders ``top/d/d/...``; returns the deepest."""
    top.mkdir(exist_ok=True)
    folder = top
    for _ in range(depth):  # Path.mkdir(parents=True) recurses per level
        folder = folder / "d"
        folder.mkdir()
    return folder


def test_walk_and_remove_tree_go_deep_and_never_follow_symlinks(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "keep.txt").write_text("not ours")
    tree = tmp_path / "tree"
    deepest = _deep_folders(tree)
    (deepest / "link").symlink_to(outside)
    os.mkfifo(tree / "pipe")
    (tree / "file").write_text("ours")
    entries = list(walk(tree))
    assert entries[:3] == [("d", "folder"), ("file", "file"), ("pipe", "FIFO")]
    assert entries[-1] == ("/".join(["d"] * DEPTH + ["link"]), "symlink") and len(entries) == DEPTH + 3
    remove_tree(tree)
    assert not tree.exists() and (outside / "keep.txt").read_text() == "not ours"


def test_deep_folders_in_verify_push_and_overwrite_are_no_recursion_error(built_zod_sam, small_zod_tree, tmp_path, request):
    reference, _ = built_zod_sam
    root, _ = small_zod_tree
    out = _copy(reference, tmp_path / "copy")
    request.addfinalizer(lambda: remove_tree(out / "data" / "d"))  # pytest's own cleanup of old runs would recurse
    deepest = _deep_folders(out / "data")
    (deepest / "x.parquet").write_bytes(b"mine")
    relative = (deepest / "x.parquet").relative_to(out).as_posix()
    done = cli("verify", out)
    assert (done.returncode, done.stdout) == (1, f"unlisted file {relative}: not in the manifest (not written by this build)\n")
    assert _error(_push_dry_run(out)).endswith(f"nothing pushed: unlisted file {relative}: not in the manifest (not written by this build)")
    other = _config_file(tmp_path / "other.json", split_seed=5)
    build = ["build", "zod", out, "--zod-root", root, "--frames", "all", "--config", other, "--geometry", GEOMETRY, "--overwrite"]
    assert _error(cli(*build)) == f"zod-sam: error: {out} holds files zod-sam did not write ({relative}); nothing was changed: build into an empty or new folder"
    (deepest / "x.parquet").unlink()  # only empty folders now: ours to replace with the old dataset
    assert cli("verify", out).returncode == 0
    done = cli(*build)
    assert done.returncode == 0, done.stderr
    assert not (out / "data" / "d").exists() and _beside(out) == [] and verify(out) == []


# --- item 6: synth over an existing tree ------------------------------------------------------------


def _synth(kind: str, out: Path, *extra) -> subprocess.CompletedProcess:
    size = "320x180" if kind == "zod" else "64x48"
    return cli("synth", kind, out, "--image-size", size, *extra)


def _tree(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("kind", ["zod", "iseauto"])
def test_synth_refuses_an_existing_tree_without_overwrite_and_replaces_only_its_own(kind, tmp_path):
    from zod_sam_dataset.sources.synthetic.folder import MARKER_NAME

    out = tmp_path / "tree"
    assert _synth(kind, out, "--frames", "2").returncode == 0
    first = _tree(out)
    marker = json.loads(first[MARKER_NAME])
    assert marker["files"] == sorted(set(first) - {MARKER_NAME}) and (marker["kind"], marker["frames"]) == (kind, 2)
    assert _error(_synth(kind, out, "--frames", "1")) == f"zod-sam: error: {out} already holds a tree written by zod-sam synth; pass --overwrite to replace it"
    assert _tree(out) == first
    assert _synth(kind, out, "--frames", "1", "--overwrite").returncode == 0
    second = _tree(out)
    assert json.loads(second[MARKER_NAME])["frames"] == 1 and len(second) < len(first)
    fresh = tmp_path / "fresh"
    assert _synth(kind, fresh, "--frames", "1").returncode == 0
    assert _tree(fresh) == second  # exactly the new tree: nothing of the old one left
    (out / "truth" / "mine.txt").write_text("my notes")
    mine = _tree(out)
    assert _error(_synth(kind, out, "--frames", "2", "--overwrite")) == (
        f"zod-sam: error: {out} holds files zod-sam synth did not write (truth/mine.txt); nothing was changed: write into an empty or new folder"
    )
    assert _tree(out) == mine and _beside(out) == []


def test_synth_never_touches_a_tree_it_did_not_write(small_zod_tree, tmp_path):
    root, _ = small_zod_tree
    out = tmp_path / "zod"
    shutil.copytree(root, out)
    before = _tree(out)
    for extra in ([], ["--overwrite"]):
        assert _error(_synth("zod", out, "--frames", "1", *extra)) == (
            f"zod-sam: error: {out} is not empty and holds no tree written by zod-sam synth; nothing was changed: write into an empty or new folder"
        )
    assert _tree(out) == before
    assert _error(_synth("zod", out / "trainval-frames-mini.json")) == f"zod-sam: error: {out / 'trainval-frames-mini.json'} is not a folder; nothing was changed"
    assert _tree(out) == before


def test_synth_overwrite_keeps_the_old_tree_when_the_new_one_fails_and_cleans_dead_staging(tmp_path):
    out = tmp_path / "tree"
    assert _synth("iseauto", out, "--frames", "2").returncode == 0
    before = _tree(out)
    dead, live = tmp_path / f".{out.name}.synth-0123abcd", tmp_path / f".{out.name}.synth-89abcdef"
    for staging in (dead, live):
        (staging / "labeled").mkdir(parents=True)
        (staging / "labeled" / "x.png").write_bytes(b"partial")
    holder = os.open(live, os.O_RDONLY | os.O_DIRECTORY)
    fcntl.flock(holder, fcntl.LOCK_EX)  # a synth still writing it
    try:
        assert _error(_synth("iseauto", out, "--frames", "3000", "--overwrite")) == "zod-sam: error: a synthetic tree has at most 2400 frames (the published split), got 3000"
        assert _tree(out) == before and not dead.exists() and (live / "labeled" / "x.png").is_file()
    finally:
        os.close(holder)
    assert _synth("iseauto", out, "--frames", "1", "--overwrite").returncode == 0 and not live.exists()
