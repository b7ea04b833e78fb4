"""Helpers shared by the test modules: ``from helpers import cli, dataset_files``.

``tests/`` is on the import path through pytest's ``pythonpath`` setting (pyproject.toml); conftest.py
holds only fixtures and takes its constants from here. This module imports no torch at import time.

- the repository checkout, when the tests run from it: :data:`CHECKOUT`, :data:`needs_checkout`,
  :func:`require_checkout` (``.ci/run`` also runs a copy of tests/ outside it, against a wheel install);
- the command line in a subprocess: :func:`cli_command`, :func:`cli`, :func:`one_error_line`;
- snapshots of folders: :func:`tree_files`, :func:`dataset_files`, :func:`batch_records`,
  :func:`card_front_matter`;
- the small synthetic trees and their build configs: :data:`SMALL_BUILD_CONFIG`, :func:`write_small_tree`
  (ZOD); :func:`iseauto_config`, :func:`write_iseauto_tree` (Iseauto); their config names
  :data:`SMALL_SHORT_SIDE`, :data:`SMALL_SQUARE`, :data:`ISEAUTO_SHORT_SIDE`, :data:`ISEAUTO_SQUARE`;
- small training runs: :data:`SMALL_CLFT`, :func:`small_train_config`, :func:`rgb_run_config`, :func:`train_quietly`,
  :func:`checkpoint_weights`, :func:`log_without_times`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from zod_sam_dataset.config import BoxPredictorConfig, GeometryConfig, GrabCutPredictorConfig, IseautoBuildConfig, ZodBuildConfig, ZodSourceConfig
from zod_sam_dataset.geometry_names import KINDS, geometry_names

# -- the repository checkout --------------------------------------------------------------------

#: The repository root above this tests/ folder. The library itself is imported from wherever Python
#: finds it (the checkout, an editable or a wheel install); only the checkout's own files (hubconf.py,
#: README.md, docs/, benchmarks/, pyproject.toml) are read from here.
CHECKOUT = Path(__file__).resolve().parents[1]
_IN_CHECKOUT = (CHECKOUT / "hubconf.py").is_file() and (CHECKOUT / "zod_sam_dataset" / "__init__.py").is_file()
_NOT_IN_CHECKOUT = "tests a file of the repository checkout; these tests run from a copy of tests/ outside it"

#: Mark of a test that reads a checkout file: skipped, with the reason, outside the checkout.
needs_checkout = pytest.mark.skipif(not _IN_CHECKOUT, reason=_NOT_IN_CHECKOUT)


def require_checkout(what: str) -> None:
    """Skip the calling test module outside the checkout (call it before its module-level code reads
    checkout files); ``what`` names the files it tests, for the skip reason."""
    if not _IN_CHECKOUT:
        pytest.skip(f"tests {what} of the repository checkout; these tests run from a copy of tests/ outside it",
                    allow_module_level=True)


# -- the command line ----------------------------------------------------------------------------


def cli_command(*args) -> list[str]:
    """``python -m zod_sam_dataset.cli ARGS`` as an argv list (arguments made strings)."""
    return [sys.executable, "-m", "zod_sam_dataset.cli", *map(str, args)]


def cli(*args, timeout: float = 300, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """Run ``zod-sam ARGS`` in a subprocess (``env`` on top of this process's environment); stdout and
    stderr captured as text."""
    return subprocess.run(cli_command(*args), capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})})


def one_error_line(done_or_err: subprocess.CompletedProcess | str) -> str:
    """The stderr of a run (or the text itself), asserted to be one ``zod-sam: error:`` line without traceback."""
    err = done_or_err if isinstance(done_or_err, str) else done_or_err.stderr
    assert err.startswith("zod-sam: error: ") and err.count("\n") == 1 and "Traceback" not in err, err
    return err


# -- snapshots of folders ------------------------------------------------------------------------


def tree_files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder``: relative POSIX path -> bytes."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def dataset_files(folder: Path) -> dict[str, bytes]:
    """:func:`tree_files` of a dataset folder, the manifest without its ``runtime`` record (device,
    processes and shards of the runs: the one part that may differ between builds of the same dataset)."""
    files = tree_files(folder)
    if "manifest.json" in files:
        manifest = json.loads(files["manifest.json"])
        manifest.pop("runtime", None)
        files["manifest.json"] = json.dumps(manifest, sort_keys=True).encode()
    return files


def batch_records(out: Path) -> list[Path]:
    """The committed batch records of a build in progress in ``out`` (none before the first)."""
    folder = out / "_work" / "batches"
    return list(folder.glob("*.json")) if folder.is_dir() else []


def card_front_matter(readme: Path) -> dict:
    """The YAML front matter of a dataset card (asserted to start with ``---``)."""
    text = readme.read_text(encoding="utf-8")
    assert text.startswith("---\n"), readme
    return yaml.safe_load(text.split("---\n")[1])


# -- small synthetic trees -----------------------------------------------------------------------

#: Small and fast (the synthetic trees carry a mini index): box predictor at a 320 px working size, 180 px short side, 96x96 squares.
SMALL_BUILD_CONFIG = ZodBuildConfig(
    source=ZodSourceConfig(version="mini"),
    predictor=BoxPredictorConfig(working_long_side=320),
    geometry=GeometryConfig(output_short_side=180, square_size=96),
)
SMALL_TREE_FRAMES = 6
#: The names of the small ZOD builds' configs (``frames-<size>``): ``frames-180`` and ``frames-96``.
SMALL_SHORT_SIDE, SMALL_SQUARE = (geometry_names(SMALL_BUILD_CONFIG.geometry)[kind] for kind in KINDS)


def write_small_tree(root: Path, frames: int = SMALL_TREE_FRAMES, seed: int = 3) -> list[str]:
    """A devkit-readable 640x360 synthetic ZOD tree with few LiDAR rays; returns its frame ids."""
    from zod_sam_dataset.sources.synthetic_zod import write_synthetic_zod

    return write_synthetic_zod(root, frames=frames, seed=seed, image_size=(640, 360), lidar_beams=16, lidar_azimuth_steps=256)


#: The small Iseauto tree: 12 frames (every condition in every published split) of 96x64 pixels.
ISEAUTO_SIZE = (96, 64)
ISEAUTO_FRAMES = 12
ISEAUTO_SEED = 5
#: Iseauto outputs of a 48 px short side and 32x32 squares.
ISEAUTO_GEOMETRY = GeometryConfig(output_short_side=48, square_size=32)
#: The names of the small Iseauto builds' configs: ``frames-48`` and ``frames-32``.
ISEAUTO_SHORT_SIDE, ISEAUTO_SQUARE = (geometry_names(ISEAUTO_GEOMETRY)[kind] for kind in KINDS)


def write_iseauto_tree(root: Path, frames: int = ISEAUTO_FRAMES, seed: int = ISEAUTO_SEED, image_size: tuple[int, int] = ISEAUTO_SIZE) -> list[str]:
    """A synthetic Iseauto tree (released layout) under ``root``; returns its frame ids."""
    from zod_sam_dataset.sources.synthetic_iseauto import write_synthetic_iseauto

    return write_synthetic_iseauto(root, frames=frames, seed=seed, image_size=image_size)


def iseauto_config(**fields) -> IseautoBuildConfig:
    """The small Iseauto build config: GrabCut at the tree's full width and ISEAUTO_GEOMETRY, ``fields`` on top."""
    fields.setdefault("predictor", GrabCutPredictorConfig(working_long_side=ISEAUTO_SIZE[0]))
    return IseautoBuildConfig(geometry=ISEAUTO_GEOMETRY, **fields)


# -- small training runs -------------------------------------------------------------------------

#: clft_tiny with a 4-block, 48-wide encoder: the real CLFT code path, fast on 2 cores.
SMALL_CLFT = {"encoder": {"embed_dim": 48, "depth": 4, "num_heads": 2, "hooks": [0, 1, 2, 3]}}


def small_train_config(**fields):
    """A TrainConfig: 2 epochs of the small clft_tiny, rgb (fusion where a test needs the LiDAR path), batch 2."""
    from zod_sam_dataset.training.config import TrainConfig

    return TrainConfig(**{"model": "clft_tiny", "model_options": SMALL_CLFT, "mode": "rgb", "epochs": 2, "batch_size": 2, **fields})


def rgb_run_config():
    """The config of the session's ``rgb_run`` (conftest): :func:`small_train_config` keeping both checkpoints."""
    return small_train_config(keep_best=2)


def train_quietly(config, dataset: Path, output: Path, cache: str, **options) -> dict:
    """``training.loop.train`` without progress messages; returns its summary."""
    from zod_sam_dataset.training.loop import train

    return train(config, dataset, output, cache_dir=cache, report=lambda message: None, **options)


def checkpoint_weights(folder: Path) -> dict:
    """checkpoint file name -> its tensors, for every kept checkpoint of a training run folder."""
    from safetensors.torch import load_file

    return {p.name: load_file(str(p)) for p in sorted((folder / "checkpoints").glob("*.safetensors"))}


def log_without_times(folder: Path) -> list[dict]:
    """The lines of a run's log.jsonl without their wall-clock ``seconds``."""
    return [{k: v for k, v in json.loads(line).items() if k != "seconds"} for line in (folder / "log.jsonl").read_text().splitlines()]
