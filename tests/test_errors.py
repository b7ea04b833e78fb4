"""One base class for user-facing errors; the CLI maps it to one line + exit 2 and anything else to a bug report."""

from __future__ import annotations

import logging

import pytest

from helpers import SMALL_SQUARE
from zod_sam_dataset import cli
from zod_sam_dataset.builders import commands as builders_commands
from zod_sam_dataset.errors import UsageError, ZodSamError


def _user_error_classes() -> list[type[BaseException]]:
    from zod_sam_dataset.builders.manifest import ManifestError
    from zod_sam_dataset.builders.work import BuildError
    from zod_sam_dataset.config import ConfigError
    from zod_sam_dataset.model_zoo.errors import ModelLoadError
    from zod_sam_dataset.model_zoo.weights import WeightsError
    from zod_sam_dataset.errors import CheckpointError, CheckpointNotFoundError
    from zod_sam_dataset.sources.frame import FrameError
    from zod_sam_dataset.sources.zod import SourceError
    from zod_sam_dataset.splits import FrameListError

    return [BuildError, ManifestError, ConfigError, WeightsError, ModelLoadError, CheckpointError, CheckpointNotFoundError, FrameError, SourceError, FrameListError, UsageError]


@pytest.mark.parametrize("error_class", _user_error_classes(), ids=lambda c: c.__name__)
def test_every_user_facing_error_is_a_zod_sam_error(error_class):
    assert issubclass(error_class, ZodSamError)


def test_builtin_bases_are_kept_for_callers_that_catch_them():
    from zod_sam_dataset.config import ConfigError
    from zod_sam_dataset.errors import CheckpointNotFoundError

    assert issubclass(ConfigError, ValueError)
    assert issubclass(CheckpointNotFoundError, FileNotFoundError)
    assert issubclass(UsageError, ValueError)


def test_sam_and_training_checkpoints_raise_one_checkpoint_error_family(tmp_path):
    """A missing SAM checkpoint and a training checkpoint without its sidecar are caught by one ``except``."""
    from zod_sam_dataset.errors import CheckpointError, CheckpointNotFoundError
    from zod_sam_dataset.predictors.checkpoints import load_sam
    from zod_sam_dataset.training.checkpoints import read_sidecar

    with pytest.raises(CheckpointNotFoundError, match="sam_vit_b.pth does not exist"):
        load_sam(tmp_path / "sam_vit_b.pth", "vit_b")
    (tmp_path / "epoch-0001.safetensors").write_bytes(b"")
    with pytest.raises(CheckpointError, match="no sidecar epoch-0001.json"):
        read_sidecar(tmp_path / "epoch-0001.safetensors")


def _run_with_handler(monkeypatch, handler, argv=("verify", "somewhere")) -> int:
    """``main(argv)`` with ``verify``'s implementation replaced by ``handler``."""
    monkeypatch.setattr(builders_commands, "cmd_verify", handler)
    return cli.main(list(argv))


def test_a_library_error_is_one_line_with_exit_2(monkeypatch, capsys):
    from zod_sam_dataset.sources.frame import FrameError

    def handler(args):
        raise FrameError("000123", "object_detection.json is not valid JSON\nsecond line", path="single_frames/000123/x.json")

    assert _run_with_handler(monkeypatch, handler) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err == "zod-sam: error: frame 000123 (single_frames/000123/x.json): object_detection.json is not valid JSON\n"


def test_an_unwrapped_os_error_names_its_file(monkeypatch, capsys):
    def handler(args):
        raise PermissionError(13, "Permission denied", "/data/out/manifest.json")

    assert _run_with_handler(monkeypatch, handler) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith("zod-sam: error: ") and "/data/out/manifest.json" in err and err.count("\n") == 1


def test_any_other_exception_is_a_bug_with_traceback_and_exit_70(monkeypatch, capsys):
    def handler(args):
        return {}["missing key"]

    assert _run_with_handler(monkeypatch, handler) == cli.EXIT_BUG == 70
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "KeyError: 'missing key'" in err
    assert err.rstrip().splitlines()[-1] == cli.BUG_REPORT


def test_a_plain_value_error_is_a_bug_not_a_user_error(monkeypatch, capsys):
    def handler(args):
        raise ValueError("operands could not be broadcast together")

    assert _run_with_handler(monkeypatch, handler) == cli.EXIT_BUG
    assert "Traceback" in capsys.readouterr().err


@pytest.mark.parametrize("flags, level", [((), logging.WARNING), (("-v",), logging.INFO), (("-vv",), logging.DEBUG)])
def test_verbose_flag_sets_the_library_log_level(monkeypatch, capsys, request, flags, level):
    request.addfinalizer(lambda: cli.configure_logging(0))  # later tests see the default level
    def handler(args):
        logging.getLogger("zod_sam_dataset.sources.zod").info("read frame 000001")
        logging.getLogger("zod_sam_dataset.lidar").debug("kept 10 points")
        return 0

    assert _run_with_handler(monkeypatch, handler, (*flags, "verify", "x")) == 0
    assert logging.getLogger("zod_sam_dataset").level == level
    err = capsys.readouterr().err
    assert ("read frame 000001" in err) == (level <= logging.INFO)
    assert ("kept 10 points" in err) == (level <= logging.DEBUG)
    assert err.count("read frame 000001") <= 1  # repeated main() calls do not stack handlers


@pytest.mark.parametrize("damage", ["garbage bytes", "foreign ids"])
def test_stats_on_a_damaged_shard_is_one_line_naming_the_shard(built_zod_sam, tmp_path, capsys, damage):
    import shutil

    import cv2
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = tmp_path / "copy"
    shutil.copytree(built_zod_sam[0], out)
    shard = sorted((out / "data" / SMALL_SQUARE).glob("*.parquet"))[0]
    table = pq.read_table(shard)
    labels = table.column("camera_label").to_pylist()
    bad = b"\x89PNG garbage" if damage == "garbage bytes" else cv2.imencode(".png", np.full((4, 4), 9, np.uint8))[1].tobytes()
    labels[0] = {**labels[0], "bytes": bad}
    index = table.schema.get_field_index("camera_label")
    table = table.set_column(index, table.schema.field(index), pa.array(labels, table.schema.field(index).type))
    pq.write_table(table, shard)
    assert cli.main(["stats", str(out)]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith(f"zod-sam: error: {shard} (row group 0): camera_label: ") and err.count("\n") == 1
    assert ("not a decodable PNG" if damage == "garbage bytes" else "label map holds id 9") in err


def _all_subclasses(cls: type) -> list[type]:
    return [cls] + [s for sub in cls.__subclasses__() for s in _all_subclasses(sub)]


def test_every_user_error_survives_pickling_across_processes():
    """Build workers and DataLoader workers send errors to the parent by pickling them."""
    import pickle

    from zod_sam_dataset.sources.frame import FrameError

    error = pickle.loads(pickle.dumps(FrameError("000123", "missing camera image file", "single_frames/000123/x.jpg")))
    assert (error.frame_id, error.reason, error.path) == ("000123", "missing camera image file", "single_frames/000123/x.jpg")
    assert str(error) == "frame 000123 (single_frames/000123/x.jpg): missing camera image file"
    _user_error_classes()  # import the modules that define them
    classes = _all_subclasses(ZodSamError)
    own_init = [c for c in classes if any("__init__" in vars(k) for k in c.__mro__ if issubclass(k, ZodSamError))]
    assert FrameError in own_init and len(classes) > 10
    for error_class in set(classes) - set(own_init):  # those take the message only
        copy = pickle.loads(pickle.dumps(error_class("what went wrong")))
        assert type(copy) is error_class and str(copy) == "what went wrong", error_class
