"""Ids and paths taken from input files (issue 18): nothing outside a tree is read, nothing outside OUT written.

Each case builds a hostile ZOD or Iseauto tree from the synthetic writers and runs the real CLI
(``python -m zod_sam_dataset.cli``) in a child process whose Python audit hook logs every file or
folder it opens under the test's ``outside/`` folder (``sitecustomize.py`` below: it runs before the
CLI, in the build's worker processes too). Each asserts the exact outcome (the refusal line and exit
code, or the recorded skip), that nothing was opened outside the tree, that the outside file's content
is nowhere in the dataset, and that the file system around OUT is unchanged.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from helpers import SMALL_SQUARE
from zod_sam_dataset.paths import MAX_STEM, PathEscapeError, UnsafeNameError, file_name, resolve_inside
from zod_sam_dataset.sources.iseauto import frame_id_of_path, frame_path, parse_frame_list, split_frame_id
from zod_sam_dataset.sources.synthetic_iseauto import write_synthetic_iseauto

INDEX = "trainval-frames-mini.json"
AUDIT_HOOK = '''
import os, sys
_log = os.open(os.environ["HOSTILE_OPEN_LOG"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
_watched = os.environ["HOSTILE_WATCHED"]
def _hook(event, args):
    if event in ("open", "os.listdir", "os.scandir") and args and isinstance(args[0], (str, bytes, os.PathLike)):
        path = os.path.realpath(os.fsdecode(args[0]))
        if path == _watched or path.startswith(_watched + os.sep):
            os.write(_log, f"{event} {path}\\n".encode())
sys.addaudithook(_hook)
'''


class Area:
    """``tmp/area/``: the tree (``zod/`` or ``iseauto/``), ``outside/`` (files the tree must not reach) and
    OUT deep inside (``a/b/c/out``: a ``../`` five levels up from ``OUT/_work/batches`` lands in ``a/``)."""

    def __init__(self, tmp_path: Path, tree_name: str):
        self.tmp = tmp_path
        self.area = tmp_path / "area"
        self.root = self.area / tree_name
        self.outside = self.area / "outside"
        self.out = self.area / "a" / "b" / "c" / "out"
        self.outside.mkdir(parents=True)
        self.out.parent.mkdir(parents=True)
        hook = tmp_path / "hook"
        hook.mkdir()
        (hook / "sitecustomize.py").write_text(AUDIT_HOOK)
        self.log = tmp_path / "opened.log"
        self.config: Path | None = None

    def snapshot(self) -> dict[str, object]:
        """Every entry of the area but OUT: relative path -> file bytes, link target or ``<dir>``."""
        entries = {}
        for path in sorted(self.area.rglob("*")):
            if path == self.out or self.out in path.parents:
                continue
            relative = path.relative_to(self.area).as_posix()
            entries[relative] = os.readlink(path) if path.is_symlink() else "<dir>" if path.is_dir() else path.read_bytes()
        return entries

    def cli(self, *args: object, timeout: float = 300) -> subprocess.CompletedProcess:
        """The real CLI in a child process, its opens under ``outside/`` logged to :attr:`log`."""
        self.log.write_text("")
        env = dict(os.environ, HOSTILE_OPEN_LOG=str(self.log), HOSTILE_WATCHED=os.path.realpath(self.outside))
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(self.tmp / "hook"), env.get("PYTHONPATH")]))
        env.update(HF_DATASETS_CACHE=str(self.tmp / "hf-cache"), HF_DATASETS_DISABLE_PROGRESS_BARS="1")
        command = [sys.executable, "-m", "zod_sam_dataset.cli", *map(str, args)]
        return subprocess.run(command, capture_output=True, text=True, timeout=timeout, env=env)

    def control(self, config: Path) -> Path:
        """Make :attr:`config` a copy of ``config`` in ``outside/``: each build is given it and opens it,
        which shows that the hook logs (see :meth:`opened_outside`)."""
        self.config = self.outside / f"control{config.suffix}"
        shutil.copy(config, self.config)
        return self.config

    def opened_outside(self) -> list[str]:
        """What the last :meth:`cli` opened under ``outside/``, less the :meth:`control` file (which it must have opened)."""
        lines = self.log.read_text().splitlines()
        if self.config is not None:
            control = f"open {os.path.realpath(self.config)}"
            assert control in lines, f"the audit hook did not log the config: {lines}"
            lines = [line for line in lines if line != control]
        return lines


def _one_error_line(done: subprocess.CompletedProcess) -> str:
    assert done.returncode == 2, (done.returncode, done.stdout, done.stderr)
    assert done.stderr.startswith("zod-sam: error: ") and done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
    return done.stderr[len("zod-sam: error: ") : -1]


def _frame_ids_built(out: Path) -> set[str]:
    ids = set()
    for shard in sorted((out / "data").rglob("*.parquet")):
        ids |= set(pq.read_table(shard, columns=["frame_id"]).column("frame_id").to_pylist())
    return ids


# --- ZOD ---------------------------------------------------------------------------------------------


@pytest.fixture
def zod_area(small_zod_tree, small_build_config_file, tmp_path) -> tuple[Area, list[str]]:
    """A copy of the small synthetic tree (six frames) and its ids."""
    area = Area(tmp_path, "zod")
    area.control(small_build_config_file)
    shutil.copytree(small_zod_tree[0], area.root, symlinks=True)
    return area, small_zod_tree[1]


def _edit_index(root: Path, edit) -> None:
    """``edit(infos)`` on the index's entries by frame id, written back."""
    index = json.loads((root / INDEX).read_text())
    edit({info["id"]: info for info in index["train"] + index["val"]})
    (root / INDEX).write_text(json.dumps(index))


def _zod_build(area: Area) -> subprocess.CompletedProcess:
    return area.cli("build", "zod", area.out, "--zod-root", area.root, "--frames", "all", "--config", area.config)


def _nothing_written(out: Path) -> bool:
    """OUT holds no file (the build's lock may have made the folder)."""
    return not out.exists() or list(out.rglob("*")) == []


def _index_refusal(area: Area, shown: str) -> str:
    return f"ZOD index {area.root / INDEX}: frame id {shown} is not six ASCII digits (1 such id(s)); the index is refused"


def test_an_index_with_an_escaping_id_is_refused_before_anything_is_written(zod_area):
    """The issue's case: the id ``../../../../../x/ESCAPED`` made the build write ``a/x/ESCAPED_*`` beside OUT."""
    area, ids = zod_area
    _edit_index(area.root, lambda infos: infos[ids[1]].update(id="../../../../../x/ESCAPED"))
    before = area.snapshot()
    done = _zod_build(area)
    assert _one_error_line(done) == _index_refusal(area, "'../../../../../x/ESCAPED'")
    assert area.snapshot() == before and _nothing_written(area.out)
    assert area.opened_outside() == []


def test_index_ids_of_another_form_are_refused(zod_area, capsys):
    """Each id the devkit takes and our pattern does not, through the CLI's ``main`` (in this process)."""
    from zod_sam_dataset.cli import main

    area, ids = zod_area
    original = (area.root / INDEX).read_text()
    cases = [
        ("/tmp/ESCAPED", "'/tmp/ESCAPED'"),
        ("１２３４５６", "'１２３４５６'"),  # fullwidth digits: \\d would take them
        ("00001\n", "'00001\\n'"),
        ("0000001", "'0000001'"),
        ("0" * 5000, f"{'0' * 80!r}... (5000 characters)"),
        (7, "'7'"),  # the devkit makes it "7" in its infos
        (123456, "123456"),  # "123456" in the devkit's infos, but the integer in its train split
    ]
    for bad_id, shown in cases:
        (area.root / INDEX).write_text(original)
        _edit_index(area.root, lambda infos: infos[ids[1]].update(id=bad_id))
        before = area.snapshot()
        assert main(["build", "zod", str(area.out), "--zod-root", str(area.root), "--frames", "all", "--config", str(area.config)]) == 2
        assert capsys.readouterr().err == f"zod-sam: error: {_index_refusal(area, shown)}\n"
        assert area.snapshot() == before and _nothing_written(area.out)


def _jpeg(colour: tuple[int, int, int], size=(640, 360)) -> bytes:
    return cv2.imencode(".jpg", np.full((size[1], size[0], 3), colour, np.uint8))[1].tobytes()


def _built_and_skipped(area: Area, done: subprocess.CompletedProcess, planned: int) -> dict[str, dict]:
    assert done.returncode == 0, done.stderr
    report = json.loads((area.out / "build_report.json").read_text())
    assert report["planned"] == planned
    return {s["frame_id"]: s for s in report["skipped"]}


def _link_out(inside: Path, outside: Path) -> Path:
    """Move the tree's file ``inside`` to the folder ``outside`` and leave a symlink to it; the moved file."""
    target = outside / inside.name
    shutil.move(inside, target)
    inside.symlink_to(target)
    return target


def test_index_paths_and_symlinks_leading_out_of_the_tree_skip_their_frame_unread(zod_area):
    """One build, five hostile frames and a good one. Each outside file is a valid one (read, its frame
    would build with it), so a frame skipped and no open logged show that it was refused, not broken.
    A LiDAR sweep the build does not aggregate counts too: every file an index entry names is checked."""
    area, ids = zod_area
    climbing, absolute, annotation, lidar, nul, good = ids
    secret = area.outside / "secret.jpg"
    secret.write_bytes(_jpeg((250, 10, 200)))
    metadata = area.outside / "metadata.json"
    shutil.copy(area.root / "single_frames" / absolute / "metadata.json", metadata)

    def edit(infos):
        for frame in infos[climbing]["camera_frames"]["front_blur"]:
            frame["filepath"] = "../outside/secret.jpg"
        infos[absolute]["metadata_path"] = str(metadata)
        infos[nul]["calibration_path"] = "single_frames/x\u0000/calibration.json"

    _edit_index(area.root, edit)
    linked_annotation = area.root / "single_frames" / annotation / "annotations" / "object_detection.json"
    linked_sweep = sorted((area.root / "single_frames" / lidar / "lidar_velodyne").glob("*.npy"))[0]
    annotation_target, sweep_target = (_link_out(p, area.outside) for p in (linked_annotation, linked_sweep))
    before = area.snapshot()
    done = _zod_build(area)
    skipped = _built_and_skipped(area, done, planned=len(ids))
    expected = {
        climbing: ("front_blur camera", f"to {secret}", f"{area.root}/../outside/secret.jpg"),
        absolute: ("metadata", f"to {metadata}", str(metadata)),
        annotation: ("object_detection annotation", f"to {annotation_target}", linked_annotation.relative_to(area.root).as_posix()),
        lidar: ("velodyne LiDAR", f"to {sweep_target}", linked_sweep.relative_to(area.root).as_posix()),
        nul: ("calibration", "a NUL byte", "single_frames/x\u0000/calibration.json"),
    }
    assert skipped == {
        frame_id: {"frame_id": frame_id, "reason": f"the index's {what} path leads outside the ZOD root ({where})", "file": file}
        for frame_id, (what, where, file) in expected.items()
    }
    assert f"skipped {climbing} ({area.root}/../outside/secret.jpg): the index's front_blur camera path leads outside" in done.stdout
    assert _frame_ids_built(area.out) == {good}  # what the outside files hold reached no row
    assert area.opened_outside() == []
    assert area.snapshot() == before
    manifest = json.loads((area.out / "manifest.json").read_text())
    assert all(not p.startswith(("/", "..")) and "/../" not in p for p in manifest["inputs"])


def test_symlinks_inside_the_tree_and_a_symlinked_root_are_read(zod_area, tmp_path):
    """The check resolves both sides: a root reached through a symlink, and a file linked to another file
    of the tree, are inside (the frame builds, with the linked frame's pixels)."""
    area, ids = zod_area
    index = json.loads((area.root / INDEX).read_text())
    (area.root / INDEX).write_text(json.dumps({"train": index["train"][:2], "val": []}))
    ids = [info["id"] for info in index["train"][:2]]
    link_root = tmp_path / "zod-link"
    link_root.symlink_to(area.root)
    blur = lambda frame_id: next((area.root / "single_frames" / frame_id / "camera_front_blur").glob("*.jpg"))
    mine = blur(ids[0])
    mine.unlink()
    mine.symlink_to(os.path.relpath(blur(ids[1]), mine.parent))
    done = area.cli("build", "zod", area.out, "--zod-root", link_root, "--frames", "all", "--config", area.config)
    assert _built_and_skipped(area, done, planned=2) == {}
    shards = sorted((area.out / "data" / SMALL_SQUARE).glob("*.parquet"))
    table = pa.concat_tables(pq.read_table(shard, columns=["frame_id", "image"]) for shard in shards)
    images = dict(zip(table.column("frame_id").to_pylist(), (i["bytes"] for i in table.column("image").to_pylist())))
    assert images[ids[0]] == images[ids[1]]


# --- Iseauto -----------------------------------------------------------------------------------------

ISEAUTO_SIZE = (96, 64)


@pytest.fixture(scope="module")
def iseauto_tree(tmp_path_factory) -> tuple[Path, list[str]]:
    root = tmp_path_factory.mktemp("iseauto-paths") / "iseauto"
    return root, sorted(write_synthetic_iseauto(root, frames=4, seed=2, image_size=ISEAUTO_SIZE))


@pytest.fixture
def iseauto_area(iseauto_tree, tmp_path) -> tuple[Area, list[str]]:
    area = Area(tmp_path, "iseauto")
    shutil.copytree(iseauto_tree[0], area.root, symlinks=True)
    config = tmp_path / "iseauto.yaml"
    config.write_text("geometry: {output_short_side: 48, square_size: 32}\n")
    area.control(config)
    return area, iseauto_tree[1]


def _iseauto_build(area: Area) -> subprocess.CompletedProcess:
    return area.cli("build", "iseauto", area.out, "--iseauto-root", area.root, "--frames", "all", "--predictor", "box", "--config", area.config)


def test_iseauto_files_linked_out_of_the_tree_skip_their_frame_unread(iseauto_area):
    """One build: the camera image, the annotation and the pickle of three frames are symlinks to files
    outside the tree (valid ones); each frame is skipped naming its file, the fourth builds."""
    area, ids = iseauto_area
    kinds = {ids[0]: "camera", ids[1]: "annotation", ids[2]: "pkl"}
    targets = {frame_id: _link_out(area.root / frame_path(frame_id, kind), area.outside) for frame_id, kind in kinds.items()}
    before = area.snapshot()
    skipped = _built_and_skipped(area, _iseauto_build(area), planned=len(ids))
    assert skipped == {
        frame_id: {"frame_id": frame_id, "reason": f"{kind} file leads outside the Iseauto root (to {targets[frame_id]})", "file": frame_path(frame_id, kind)}
        for frame_id, kind in kinds.items()
    }
    assert _frame_ids_built(area.out) == set(ids) - set(kinds)
    assert area.opened_outside() == []
    assert area.snapshot() == before


def test_an_iseauto_camera_folder_linked_out_of_the_tree_is_refused_unlisted(iseauto_area):
    area, ids = iseauto_area
    condition = split_frame_id(ids[0])[0]
    folder = area.root / "labeled" / condition / "camera"
    target = area.outside / "camera"
    shutil.move(folder, target)
    folder.symlink_to(target)
    before = area.snapshot()
    done = _iseauto_build(area)
    assert _one_error_line(done) == f"{folder} leads outside the Iseauto root (to {target}); its files are not read"
    assert area.opened_outside() == [] and area.snapshot() == before and not area.out.exists()


def _name_refusal(folder: Path, name: str) -> str:
    return (
        f"{folder}: {name!r} is not a frame file name <seq>_<n>.png (<seq>: 1-32 ASCII letters or digits, "
        "<n>: 1-16 ASCII digits); move it out of the tree"
    )


def test_iseauto_camera_files_of_another_name_are_refused(iseauto_area, capsys):
    """The listing of a camera folder is the tree's index: a name outside the pattern refuses the build
    (the first through the real CLI, the others through its ``main``)."""
    from zod_sam_dataset.cli import main

    area, ids = iseauto_area
    folder = area.root / "labeled" / split_frame_id(ids[0])[0] / "camera"
    names = ["sq01_12\n.png", "sq01_١٢.png", "..png", "sq01_12 (copy).png", f"{'s' * 33}_1.png", "sq01_.png", "sq01_1.PNG.png"]
    for number, name in enumerate(names):
        shutil.copy(area.root / frame_path(ids[0]), folder / name)
        if number == 0:
            assert _one_error_line(_iseauto_build(area)) == _name_refusal(folder, name)
        else:
            argv = ["build", "iseauto", str(area.out), "--iseauto-root", str(area.root), "--frames", "all", "--predictor", "box"]
            assert main([*argv, "--config", str(area.config)]) == 2
            assert capsys.readouterr().err == f"zod-sam: error: {_name_refusal(folder, name)}\n"
        assert _nothing_written(area.out)
        (folder / name).unlink()


@pytest.mark.parametrize(
    "line",
    [
        "labeled/day_fair/camera/../../../../outside/sq01_000001.png",
        "/labeled/day_fair/camera/sq01_000001.png",
        "labeled/day_fair/camera/sq01_٠٠٠٠٠١.png",  # Arabic-Indic digits: \d took them before 0.4
        "labeled/day_fair/camera/sq01/000001.png",
    ],
)
def test_iseauto_frame_list_paths_leaving_the_layout_are_refused(line):
    with pytest.raises(Exception, match="is not of the form labeled/<condition>/camera/<seq>_<n>.png") as caught:
        parse_frame_list(f"{line}\n", "list.txt")
    assert type(caught.value).__name__ == "IseautoSourceError" and str(caught.value).startswith("list.txt:1: ")


def test_iseauto_id_pattern_is_ascii_and_whole():
    assert frame_id_of_path("labeled/night_rain/camera/sq06_001797.png") == "night_rain-sq06_001797"
    assert split_frame_id("day_fair-sq02_000758") == ("day_fair", "sq02_000758")
    for bad in ["day_fair-sq02_000758\n", "day_fair-sq02_٠٠٠٧٥٨", "day_fair-../x_1", "day_fair-sq02_000758/..", 5, "snow-sq01_1"]:
        with pytest.raises(ValueError, match="is not an Iseauto frame id"):
            split_frame_id(bad)


# --- the writers: names made from ids ---------------------------------------------------------------


def test_file_name_allow_list_is_pinned():
    """Exactly ASCII letters and digits, then also '_' and '-': every other character of the first 0x3000
    code points is refused in either position."""
    letters_digits = {chr(c) for c in range(0x3000) if chr(c).isascii() and chr(c).isalnum()}
    first = {chr(c) for c in range(0x3000) if _accepts(chr(c))}
    later = {chr(c) for c in range(0x3000) if _accepts("a" + chr(c))}
    assert first == letters_digits and len(first) == 62
    assert later == letters_digits | {"_", "-"}
    assert file_name("000123", ".png") == "000123.png"
    assert file_name("day_fair-sq02_000758") == "day_fair-sq02_000758"
    assert _accepts("a" * MAX_STEM) and not _accepts("a" * (MAX_STEM + 1))
    for bad in ["", ".", "..", "../x", "a/b", "a\\b", "a\x00", "-x", "a\n", None, 123]:
        assert not _accepts(bad), bad


def _accepts(stem) -> bool:
    try:
        file_name(stem)
    except UnsafeNameError:
        return False
    return True


def test_resolve_inside(tmp_path):
    root = tmp_path / "root"
    (root / "sub").mkdir(parents=True)
    (root / "sub" / "out").symlink_to(tmp_path)
    (root / "sub" / "in").symlink_to(root / "sub")
    assert resolve_inside(root, "sub/../sub/x") == root.resolve() / "sub" / "x"
    assert resolve_inside(root, "sub/in/x") == root.resolve() / "sub" / "x"
    assert resolve_inside(root, root / "sub") == root.resolve() / "sub"
    for escaping, real in [("..", tmp_path), ("sub/../../x", tmp_path / "x"), ("/etc/hostname", Path("/etc/hostname")), ("sub/out/x", tmp_path / "x")]:
        with pytest.raises(PathEscapeError, match="leads outside") as caught:
            resolve_inside(root, escaping)
        assert caught.value.real == str(real.resolve())
    with pytest.raises(PathEscapeError, match="NUL byte"):
        resolve_inside(root, "a\x00b")


def test_a_plan_whose_ids_cannot_name_files_is_refused_and_writes_nothing(small_build_config, tmp_path):
    from zod_sam_dataset.builders.run import read_plan
    from zod_sam_dataset.builders.work import BuildError, BuildPlan, batch_stem, commit_batch, figure_name, make_plan
    from zod_sam_dataset.builders.zod_schema import rows_schema

    with pytest.raises(UnsafeNameError, match=r"frame id '\.\./\.\./x/ESCAPED' cannot name a file"):
        make_plan(small_build_config, ["000001", "../../x/ESCAPED"], ["frames-384"], split_mode="stratified", synthetic=False)
    with pytest.raises(UnsafeNameError, match="batch '000001_a/b' cannot name a file"):
        batch_stem(("000001", "a/b"))
    with pytest.raises(UnsafeNameError, match=r"frame id '\.\.' cannot name a file"):
        figure_name("..")
    work = tmp_path / "out" / "_work"
    with pytest.raises(UnsafeNameError):
        commit_batch(work, rows_schema(), ("../../../ESCAPED",), {"frames-384": []}, [])
    assert list(tmp_path.rglob("*")) == []
    plan = make_plan(small_build_config, ["000001", "000002"], ["frames-384"], split_mode="stratified", synthetic=False)
    data = json.loads(plan.to_json())
    data["frame_ids"][1] = "../../../../x/ESCAPED"  # an edited plan.json
    work.mkdir(parents=True)
    (work / "plan.json").write_text(json.dumps(data))
    with pytest.raises(BuildError, match=r"unreadable build plan .*frame id '\.\./\.\./\.\./\.\./x/ESCAPED' cannot name a file"):
        BuildPlan.from_file(work / "plan.json")
    assert read_plan(work) is None  # a resume takes it as another build's plan, and refuses


def _rewrite_frame_id(out: Path, geometry: str, split: str, frame_id: str) -> str:
    """Replace the first frame id of ``split``'s first shard by ``frame_id``; returns the one replaced."""
    shard = next((out / "data" / geometry).glob(f"{split}-*.parquet"))
    table = pq.read_table(shard)
    ids = table.column("frame_id").to_pylist()
    replaced, ids[0] = ids[0], frame_id
    table = table.set_column(table.schema.get_field_index("frame_id"), "frame_id", pa.array(ids, pa.string()))
    pq.write_table(table, shard)
    return replaced


def test_eval_never_reads_or_writes_a_prediction_outside_its_folder(built_zod_sam, tmp_path):
    """A dataset whose frame_id column holds ``../../ESCAPED``: ``--save-predictions`` refuses before any
    work (no file beside the folder), ``--predictions`` refuses without opening ``../../ESCAPED.png``."""
    area = Area(tmp_path, "dataset")
    shutil.copytree(built_zod_sam[0], area.root)
    _rewrite_frame_id(area.root, SMALL_SQUARE, "train", "../../ESCAPED")
    saved = area.out / "predictions"
    before = area.snapshot()
    done = area.cli("eval", "--dataset", area.root, "--split", "train", "--model", "clft_tiny", "--mode", "rgb",
                    "--save-predictions", saved, "--output", area.out / "record.json")
    line = "frame id '../../ESCAPED' cannot name a file: only ASCII letters, digits, '_' and '-' (first a letter or a digit, at most 200)"
    assert _one_error_line(done) == line
    assert area.snapshot() == before and not saved.exists()
    predictions = area.outside / "predictions" / "sub"
    predictions.mkdir(parents=True)
    (area.outside / "ESCAPED.png").write_bytes(cv2.imencode(".png", np.zeros((96, 96), np.uint8))[1].tobytes())
    done = area.cli("eval", "--dataset", area.root, "--split", "train", "--predictions", predictions, "--output", area.out / "record.json")
    assert _one_error_line(done) == line
    assert [entry for entry in area.opened_outside() if entry.endswith("ESCAPED.png")] == []


# --- manifests: verify re-hashes inputs inside the root only ------------------------------------------


def test_verify_does_not_follow_manifest_inputs_out_of_the_root(built_zod_sam, small_zod_tree, tmp_path):
    area = Area(tmp_path, "zod")
    shutil.copytree(small_zod_tree[0], area.root)
    dataset = tmp_path / "dataset"
    shutil.copytree(built_zod_sam[0], dataset)
    secret = area.outside / "secret.json"
    secret.write_text("{}")
    (area.root / "linked.json").symlink_to(secret)
    manifest = json.loads((dataset / "manifest.json").read_text())
    digest = "0" * 64
    manifest["inputs"].update({"../outside/secret.json": digest, str(secret): digest, "linked.json": digest})
    (dataset / "manifest.json").write_text(json.dumps(manifest))
    done = area.cli("verify", dataset, "--zod-root", area.root)
    assert done.returncode == 1, done.stderr
    for path in ["../outside/secret.json", str(secret), "linked.json"]:
        assert f"unsafe input path {path!r}: leaves {area.root} (not followed)" in done.stdout + done.stderr
    assert area.opened_outside() == []
