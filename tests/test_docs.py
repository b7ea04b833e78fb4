"""Every ``docs/...`` reference in the repository points at an existing file and section heading."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from helpers import CHECKOUT, require_checkout

require_checkout("docs/ and the references in every tracked file")
REPO = CHECKOUT
DOCS = REPO / "docs"

#: ``docs/method.md section 7.1``, ``docs/method.md sections 7.6 and 8``, ``docs/format.md`` ("Versions").
_REFERENCE = re.compile(
    r"docs/(?P<file>[\w/-]+\.md)`{0,2}"
    r"(?:,?\s+sections?\s+(?P<sections>\d+(?:\.\d+)*(?:(?:, | and | or |-)\d+(?:\.\d+)*)*)"
    r"|`{0,2},? \(\"(?P<heading>[^\"]+)\"\))?"
)
_NUMBER = re.compile(r"\d+(?:\.\d+)*")
_HEADING = re.compile(r"^#{1,6} (?P<text>.+?)\s*$", re.M)


def _tracked_text_files() -> list[Path]:
    listed = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO, capture_output=True, text=True, check=True)
    paths = [REPO / p for p in listed.stdout.splitlines() if p.endswith((".py", ".md", ".toml", ".txt", ".yaml", ".yml"))]
    return [p for p in paths if p.is_file() and p != Path(__file__).resolve()]


def _references() -> list[tuple[str, str, str | None, str | None]]:
    found = []
    for path in _tracked_text_files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for match in _REFERENCE.finditer(text):
            found.append((str(path.relative_to(REPO)), match["file"], match["sections"], match["heading"]))
    return found


def _headings(doc: Path) -> list[str]:
    return [m["text"] for m in _HEADING.finditer(doc.read_text(encoding="utf-8"))]


def test_the_repository_cites_the_docs():
    cited = {file for _, file, _, _ in _references()}
    assert {"method.md", "format.md"} <= cited


@pytest.mark.parametrize("where, file, sections, heading", _references())
def test_reference_points_at_a_file_and_heading(where, file, sections, heading):
    doc = DOCS / file
    assert doc.is_file(), f"{where} cites docs/{file}, which does not exist"
    headings = _headings(doc)
    for number in _NUMBER.findall(sections or ""):
        assert any(re.match(rf"{re.escape(number)}[. ]", h) for h in headings), f"{where}: docs/{file} has no section {number}"
    if heading is not None:
        assert heading in headings, f"{where}: docs/{file} has no heading {heading!r}"


def test_the_matcher_reads_section_lists_and_headings():
    text = 'see docs/method.md sections 7.6 and 8, ``docs/format.md`` ("Versions"), docs/method.md\nsection 2 and docs/method.md section 12'
    matches = [(m["file"], _NUMBER.findall(m["sections"] or ""), m["heading"]) for m in _REFERENCE.finditer(text)]
    assert matches == [
        ("method.md", ["7.6", "8"], None),
        ("format.md", [], "Versions"),
        ("method.md", ["2"], None),
        ("method.md", ["12"], None),
    ]
    assert not any(h.startswith("12") for h in _headings(DOCS / "method.md"))  # such a reference fails


def test_method_keeps_the_specification_numbering():
    headings = _headings(DOCS / "method.md")
    for number in [str(n) for n in range(1, 11)] + [f"3.{n}" for n in range(1, 7)] + [f"7.{n}" for n in range(1, 8)]:
        assert any(re.match(rf"{re.escape(number)}[. ]", h) for h in headings), f"docs/method.md lacks section {number}"


def test_no_citation_points_outside_the_repository():
    """The specification files the project started from are not in the repository: cite docs/ instead."""
    stale = re.compile(r"\bSPEC\b|ARCHITECTURE\.md|ZOD_FORMAT\.md")
    hits = [
        f"{path.relative_to(REPO)}:{number}"
        for path in _tracked_text_files()
        for number, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), start=1)
        if stale.search(line)
    ]
    assert not hits, f"cite docs/method.md, docs/format.md or docs/zod_format.md instead: {hits}"
