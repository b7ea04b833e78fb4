"""The distribution's metadata: every package folder is shipped, every import is declared."""

from __future__ import annotations

import ast
import re
import sys

import pytest

from helpers import CHECKOUT, require_checkout

tomllib = pytest.importorskip("tomllib")  # Python 3.11+; the library itself supports 3.10
require_checkout("pyproject.toml and the source tree it packages")

ROOT = CHECKOUT
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
#: Import names whose distribution is called otherwise.
DISTRIBUTION_OF = {"PIL": "pillow", "cv2": "opencv-python-headless", "yaml": "pyyaml", "segment_anything": "segment-anything", "hydra": "hydra-core"}


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _declared() -> set[str]:
    project = PYPROJECT["project"]
    requirements = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        requirements += extra
    return {_normalise(re.split(r"[<>=!~;\[ ]", r, maxsplit=1)[0]) for r in requirements}


def test_every_package_folder_is_listed():
    """A folder with an ``__init__.py`` missing from ``packages`` would be absent from a wheel install."""
    tool = PYPROJECT["tool"]["setuptools"]
    assert "package-dir" not in tool  # the checkout is laid out as the package installs
    found = {".".join(init.parent.relative_to(ROOT).parts) for init in (ROOT / "zod_sam_dataset").rglob("__init__.py")}
    assert found - set(tool["packages"]) == set()


def test_every_third_party_import_is_declared():
    """Library, tests and benchmarks import only what a fresh ``pip install -e ".[test]"`` (or an extra) brings."""
    local = {"zod_sam_dataset", "hubconf", "sam_fixtures", "conftest", "hostile"}
    local |= {path.stem for folder in ("tests", "benchmarks") for path in (ROOT / folder).glob("*.py")}
    declared = _declared()
    undeclared = {}
    for folder in ("zod_sam_dataset", "benchmarks", "tests"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top in sys.stdlib_module_names or top in local or top == "__future__":
                        continue
                    if _normalise(DISTRIBUTION_OF.get(top, top)) not in declared:
                        undeclared.setdefault(top, str(path.relative_to(ROOT)))
    assert undeclared == {}
