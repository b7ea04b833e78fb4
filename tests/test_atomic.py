"""One atomic writer (issue 19 item 4): unique temporary names, fsync of file and folder, used everywhere."""

from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

from zod_sam_dataset import atomic
from zod_sam_dataset.atomic import TEMP_NAME, replacing, temp_of, write_atomic

PACKAGE = Path(atomic.__file__).parent


@pytest.fixture
def fsynced(monkeypatch) -> list[str]:
    """The paths of the descriptors the atomic module fsyncs, in order (the real fsync still runs)."""
    calls: list[str] = []
    real = os.fsync

    def recording(fd: int) -> None:
        calls.append(os.readlink(f"/proc/self/fd/{fd}"))
        real(fd)

    monkeypatch.setattr(atomic.os, "fsync", recording)
    return calls


def test_write_atomic_flushes_the_file_then_its_folder(tmp_path, fsynced):
    target = tmp_path / "sub" / "report.json"
    write_atomic(target, b"{}\n")
    assert target.read_bytes() == b"{}\n"
    assert len(fsynced) == 2
    assert temp_of(Path(fsynced[0]).name) == "report.json"  # the temporary file, before its rename
    assert fsynced[1] == str(target.parent)
    assert sorted(p.name for p in target.parent.iterdir()) == ["report.json"]


def test_replacing_hands_a_unique_temporary_name_and_flushes(tmp_path, fsynced):
    target = tmp_path / "shard.parquet"
    names = set()
    for payload in (b"one", b"two"):
        with replacing(target) as temp:
            assert temp.parent == tmp_path and temp.is_file() and temp_of(temp.name) == "shard.parquet"
            names.add(temp.name)
            temp.write_bytes(payload)
        assert target.read_bytes() == payload
    assert len(names) == 2  # a fresh random part each time
    assert fsynced[-1] == str(tmp_path)


def test_a_failed_write_leaves_neither_the_file_nor_a_temporary(tmp_path):
    target = tmp_path / "model.safetensors"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="writer failed"):
        with replacing(target) as temp:
            temp.write_bytes(b"half")
            raise RuntimeError("writer failed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.safetensors"]
    assert target.read_bytes() == b"old"


@pytest.mark.parametrize(
    "name, stands_for",
    [(".manifest.json.0123abcd.tmp", "manifest.json"), (".x.parquet.k2j_x9ab.tmp", "x.parquet"), (".manifest.json.tmp", None), ("manifest.json", None)],
)
def test_temp_names_are_recognised(name, stands_for):
    assert temp_of(name) == stands_for


def _string_constants(tree: ast.AST) -> list[str]:
    parts = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            parts.append(node.value)
    return parts


def test_no_writer_uses_a_fixed_temporary_name_or_its_own_rename():
    """Outside atomic.py no module spells a ``.tmp`` name or calls ``os.replace`` (the folder swap and the
    synthetic tree's staging rename are renames of folders, ``os.rename``)."""
    offenders = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "atomic.py":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        if any(s.endswith(".tmp") for s in _string_constants(tree)):
            offenders.append(f"{path.relative_to(PACKAGE)}: a .tmp name")
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr == "replace" and isinstance(node.value, ast.Name) and node.value.id == "os":
                offenders.append(f"{path.relative_to(PACKAGE)}:{node.lineno}: os.replace")
    assert offenders == []


def test_the_temporary_names_are_the_pattern_the_builders_clean(tmp_path):
    with replacing(tmp_path / "README.md") as temp:
        assert TEMP_NAME.fullmatch(temp.name)
