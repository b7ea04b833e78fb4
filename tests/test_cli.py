"""The zod-sam CLI: help, one-line errors with exit code 2, kill -9 + --resume, verify and stats."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

from helpers import SMALL_SHORT_SIDE, batch_records, cli, dataset_files
from zod_sam_dataset.cli import main, make_parser


def test_building_the_parser_and_its_help_imports_no_torch():
    code = (
        "import contextlib, io, sys; from zod_sam_dataset.cli import make_parser; parser = make_parser()\n"
        "for argv in ([], ['build', 'zod'], ['eval'], ['train'], ['bench'], ['triage'], ['weights', 'add']):\n"
        "    with contextlib.suppress(SystemExit), contextlib.redirect_stdout(io.StringIO()):\n"
        "        parser.parse_args([*argv, '--help'])\n"
        "print('torch' in sys.modules)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == "False", done.stderr


@pytest.mark.parametrize(
    "argv", [["build", "zod", "OUT"], ["stats", "OUT"], ["eval", "--dataset", "D", "--model", "M", "--output", "R"], ["train", "--dataset", "D"], ["triage", "D", "--output", "R"]]
)
def test_the_geometry_option_takes_any_geometry_name(argv, capsys):
    """Any ``frames-<N>`` parses (the folder decides whether it has it); anything else is one usage line."""
    assert make_parser().parse_args([*argv, "--geometry", "frames-1024"]).geometry == "frames-1024"
    with pytest.raises(SystemExit) as exit_info:
        make_parser().parse_args([*argv, "--geometry", "frames-1024px"])
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert exit_info.value.code == 2
    assert error.endswith("error: argument --geometry: 'frames-1024px' is not a geometry name (frames-<size>, e.g. frames-384)"), error


@pytest.mark.parametrize(
    "argv", [[], ["synth"], ["synth", "zod"], ["build"], ["build", "zod"], ["merge"], ["verify"], ["stats"]]
)
def test_every_command_has_help(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        make_parser().parse_args([*argv, "--help"])
    assert exit_info.value.code == 0
    assert "usage: zod-sam" in capsys.readouterr().out


@pytest.mark.parametrize("argv", [["eval", "--dataset", "D", "--model", "M", "--output", "R"], ["train", "--dataset", "D"], ["stats", "OUT"]])
def test_config_meaning_geometry_is_a_deprecated_alias_of_geometry(argv, capsys):
    assert make_parser().parse_args(argv).geometry == ("frames-384" if argv[0] != "train" else None)
    assert make_parser().parse_args([*argv, "--geometry", "frames-768"]).geometry == "frames-768"
    assert capsys.readouterr().err == ""
    assert make_parser().parse_args([*argv, "--config", "frames-768"]).geometry == "frames-768"
    assert capsys.readouterr().err == f"zod-sam: warning: zod-sam {argv[0]} --config is deprecated, use --geometry\n"


def test_train_geometry_reaches_the_train_config():
    from zod_sam_dataset.training.commands import train_config_from_args

    assert train_config_from_args(make_parser().parse_args(["train", "--dataset", "D"])).geometry == "frames-384"
    assert train_config_from_args(make_parser().parse_args(["train", "--dataset", "D", "--geometry", "frames-768"])).geometry == "frames-768"


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["build", "zod", "OUT", "--zod-root", "/no/such/zod"], "--zod-root /no/such/zod is not a folder"),
        (["build", "zod", "OUT", "--zod-root", ".", "--predictor", "sam"], "--sam-checkpoint"),
        (["build", "zod", "OUT", "--frames", "/no/such/list.txt", "--zod-root", ".", "--predictor", "box"], "/no/such/list.txt"),
        (["build", "zod", "OUT", "--config", "/no/such/config.yaml"], "/no/such/config.yaml"),
        (["build", "zod", "OUT", "--zod-root", ".", "--predictor", "box", "--sam-checkpoint", "x.pth"], "--sam-checkpoint applies to --predictor sam, hq_sam, sam2 only (the predictor is box)"),
        (["verify", "/no/such/dataset"], "no manifest.json"),
        (["stats", "/no/such/dataset"], "no built frames-384"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(argv, fragment, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("zod-sam: error: ") and fragment in err and err.count("\n") == 1


@pytest.mark.parametrize("argv", [["build", "zod", "OUT", "--shard", "3/2"], ["build", "zod", "OUT", "--num-proc", "0"], ["frobnicate"]])
def test_bad_usage_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert "error:" in capsys.readouterr().err


def test_bad_config_field_is_named_without_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("prompts:\n  top_k: 0\n")
    done = cli("build", "zod", str(tmp_path / "out"), "--zod-root", str(tmp_path), "--config", str(bad))
    assert done.returncode == 2
    assert "prompts.top_k" in done.stderr and "Traceback" not in done.stderr


def test_build_errors_are_one_line(built_zod_sam, small_zod_tree, small_build_config_file, capsys):
    out, _ = built_zod_sam
    root, _ = small_zod_tree
    argv = ["build", "zod", str(out), "--zod-root", str(root), "--frames", "all", "--config", str(small_build_config_file)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err == f"zod-sam: error: {out} already holds this build; pass --overwrite to rebuild it\n"


def test_synth_zod_writes_a_tree_the_devkit_reads(tmp_path, capsys):
    from zod_sam_dataset.config import ZodSourceConfig
    from zod_sam_dataset.sources.zod import ZodSource

    out = tmp_path / "tree"
    assert main(["synth", "zod", str(out), "--frames", "2", "--seed", "4", "--image-size", "320x180"]) == 0
    assert "2 frames" in capsys.readouterr().out
    source = ZodSource(out, ZodSourceConfig(version="mini"))
    assert len(source.frame_ids()) == 2
    assert source.read(source.frame_ids()[0], with_lidar=False).image.shape == (180, 320, 3)


def test_without_zod_root_builds_the_embedded_tree_with_grabcut(small_zod_tree, tmp_path, monkeypatch, capsys):
    """The embedded default path: the cached synthetic tree (pre-seeded here with the small test tree
    so that the test stays fast) and the grabcut predictor unless one is named."""
    root, ids = small_zod_tree
    cache = tmp_path / "cache"
    from zod_sam_dataset.sources.synthetic_zod import tree_name

    shutil.copytree(root, cache / tree_name(8, 0))
    monkeypatch.setenv("ZOD_SAM_CACHE", str(cache))
    config = tmp_path / "small.yaml"
    config.write_text("predictor:\n  working_long_side: 160\ngeometry:\n  output_short_side: 90\n  square_size: 48\n")
    frames = tmp_path / "frames.txt"
    frames.write_text(f"{ids[0]}\n{ids[1]}\n")
    out = tmp_path / "out"
    assert main(["build", "zod", str(out), "--config", str(config), "--geometry", "frames-384", "--frames", str(frames)]) == 0
    assert "built 2 of 2 frames" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["config"]["predictor"]["backend"] == "grabcut" and manifest["synthetic"] is True
    readme = (out / "README.md").read_text()
    assert "license: mit" in readme and "This build is synthetic" in readme
    assert {p.parent.name for p in (out / "data").rglob("*.parquet")} == {"frames-48"}  # the square config, named after its size


def test_sigkill_then_resume_gives_the_uninterrupted_bytes(built_zod_sam, small_zod_tree, small_build_config_file, tmp_path, capsys):
    reference, _ = built_zod_sam
    root, _ = small_zod_tree
    out = tmp_path / "killed"
    argv = [sys.executable, "-m", "zod_sam_dataset.cli", "build", "zod", str(out), "--zod-root", str(root), "--frames", "all"]
    argv += ["--config", str(small_build_config_file), "--batch-frames", "1"]
    process = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not batch_records(out) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    os.kill(process.pid, signal.SIGKILL)
    process.wait(timeout=30)
    assert not (out / "manifest.json").exists(), "the build finished before it could be killed"
    committed = len(batch_records(out))
    assert 1 <= committed < 6

    argv = ["build", "zod", str(out), "--zod-root", str(root), "--frames", "all", "--config", str(small_build_config_file)]
    assert main(argv) == 2
    assert "--resume" in capsys.readouterr().err
    assert main([*argv, "--resume"]) == 0
    assert "built 6 of 6 frames" in capsys.readouterr().out
    assert dataset_files(out) == dataset_files(reference)


def test_verify_and_stats_commands(built_zod_sam, tmp_path, capsys):
    reference, report = built_zod_sam
    out = tmp_path / "copy"
    shutil.copytree(reference, out)
    assert main(["verify", str(out)]) == 0
    assert "match the manifest" in capsys.readouterr().out
    target = tmp_path / "table.json"
    assert main(["stats", str(out), "--json", str(target)]) == 0
    printed = capsys.readouterr().out
    assert "| condition | frames |" in printed and "| all |" in printed
    assert json.loads(target.read_text())["rows"] == report["table_one"]["rows"]
    assert main(["stats", str(out), "--geometry", "frames-768"]) == 0  # default target: OUT/table_one.<geometry>.json
    assert json.loads((out / f"table_one.{SMALL_SHORT_SIDE}.json").read_text())["geometry"] == SMALL_SHORT_SIDE  # the short-side config
    assert main(["stats", str(out), "--config", "frames-384", "--json", str(target)]) == 0  # the old spelling still works
    assert "zod-sam stats --config is deprecated, use --geometry" in capsys.readouterr().err
    (out / f"table_one.{SMALL_SHORT_SIDE}.json").unlink()  # not an output of the build
    (out / "README.md").write_text("changed\n")
    assert main(["verify", str(out)]) == 1
    assert "README.md" in capsys.readouterr().out


def test_a_file_field_of_another_backend_is_named_when_the_command_line_switches_backend(tmp_path, capsys):
    config = tmp_path / "grabcut.yaml"
    config.write_text("predictor:\n  backend: grabcut\n  grabcut_iterations: 5\n")
    assert main(["build", "zod", str(tmp_path / "out"), "--zod-root", str(tmp_path), "--config", str(config), "--predictor", "box"]) == 2
    err = capsys.readouterr().err
    assert err == f"zod-sam: error: invalid config {config} with --predictor box: predictor.box.grabcut_iterations: Extra inputs are not permitted\n"
