"""One definition of the geometry names and the name <-> size helpers (issue 18 item 7, issue 19 item 3)."""

from __future__ import annotations

import argparse
import ast
import json
import re
from pathlib import Path

import pytest

import zod_sam_dataset
from zod_sam_dataset.argtypes import geometry_arg, geometry_arg_or_all
from zod_sam_dataset.config import GeometryConfig
from zod_sam_dataset.geometry_names import (
    GEOMETRIES,
    SHORT_SIDE,
    SQUARE,
    GeometryError,
    check_geometry_name,
    dataset_geometry,
    folder_geometry,
    geometry_kind,
    geometry_names,
    geometry_of_kind,
    size_of,
)

SMALL = GeometryConfig(output_short_side=180, square_size=96)


def test_the_default_names_follow_the_default_sizes():
    assert GEOMETRIES == ("frames-768", "frames-384")
    assert geometry_names(GeometryConfig()) == dict(zip((SHORT_SIDE, SQUARE), GEOMETRIES))
    assert geometry_names(SMALL) == {SHORT_SIDE: "frames-180", SQUARE: "frames-96"}


def test_a_name_is_its_real_size_or_the_default_name_of_its_kind():
    assert [geometry_kind(name, SMALL) for name in ("frames-180", "frames-96", "frames-768", "frames-384")] == [SHORT_SIDE, SQUARE, SHORT_SIDE, SQUARE]
    swapped = GeometryConfig(output_short_side=384, square_size=96)  # a real name wins over a default one
    assert geometry_kind("frames-384", swapped) == SHORT_SIDE
    with pytest.raises(GeometryError, match=r"unknown geometry 'frames-500'; known: frames-180, frames-96, frames-768, frames-384"):
        geometry_kind("frames-500", SMALL)
    assert geometry_of_kind(("frames-96",), SHORT_SIDE, SMALL) is None
    assert geometry_of_kind(("frames-180", "frames-96"), SQUARE, SMALL) == "frames-96"


@pytest.mark.parametrize("bad", ["frames-0", "frames-", "frames-07", "frames-384 ", "frame-384", "frames-1234567"])
def test_only_frames_and_a_size_is_a_geometry_name(bad):
    with pytest.raises(GeometryError, match="is not a geometry name"):
        check_geometry_name(bad)
    assert check_geometry_name("frames-96") == "frames-96" and size_of("frames-1363") == 1363


def test_the_default_names_are_defined_once():
    """No module but geometry_names spells the default names as a tuple of both."""
    package = Path(zod_sam_dataset.__file__).parent
    offenders = []
    for path in sorted(package.rglob("*.py")):
        if path.name == "geometry_names.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Tuple) and {getattr(e, "value", None) for e in node.elts} == set(GEOMETRIES):
                offenders.append(path.relative_to(package).as_posix())
    assert offenders == [], offenders


SMALL_SIZES = {"output_short_side": 180, "square_size": 96}


def test_a_default_name_reads_the_folders_config_of_its_kind():
    built = ["frames-180", "frames-96"]
    assert [folder_geometry(name, built, SMALL_SIZES) for name in ("frames-384", "frames-768", "frames-96", "frames-180")] == [
        "frames-96", "frames-180", "frames-96", "frames-180"]
    assert folder_geometry("frames-384", GEOMETRIES, {"output_short_side": 768, "square_size": 384}) == "frames-384"
    assert folder_geometry("frames-384", GEOMETRIES, SMALL_SIZES) == "frames-384"  # a folder built before names followed sizes
    with pytest.raises(GeometryError, match=r"^no geometry 'frames-768' in this dataset; it has: frames-96$"):
        folder_geometry("frames-768", ["frames-96"], SMALL_SIZES)  # the short-side config was not built
    with pytest.raises(GeometryError, match=r"^no geometry 'frames-500' in DIR; it has: frames-180, frames-96$"):
        folder_geometry("frames-500", built, SMALL_SIZES, "DIR")
    with pytest.raises(GeometryError, match="no geometry 'frames-384'"):
        folder_geometry("frames-384", built, None)  # sizes unknown: only the folder's own names


def test_dataset_geometry_reads_the_manifest(tmp_path):
    assert dataset_geometry(tmp_path, "frames-384") == "frames-384"  # no manifest: the caller's own check speaks
    (tmp_path / "manifest.json").write_text(json.dumps({"geometries": ["frames-180", "frames-96"], "config": {"geometry": SMALL_SIZES}}))
    assert dataset_geometry(tmp_path, "frames-384") == "frames-96"
    with pytest.raises(GeometryError, match=f"^no geometry 'frames-97' in {re.escape(str(tmp_path))}; it has: frames-180, frames-96$"):
        dataset_geometry(tmp_path, "frames-97")


def test_the_geometry_option_is_checked_by_pattern():
    assert geometry_arg("frames-96") == "frames-96" and geometry_arg_or_all("all") == "all"
    with pytest.raises(argparse.ArgumentTypeError, match=r"^'frames-07' is not a geometry name \(frames-<size>, e\.g\. frames-384\)$"):
        geometry_arg("frames-07")
    with pytest.raises(argparse.ArgumentTypeError):
        geometry_arg_or_all("everything")
