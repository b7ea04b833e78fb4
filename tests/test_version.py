"""Versions: the package's (``zod-sam --version``), a built dataset's (card, manifest, DatasetInfo), the CLI clash."""

from __future__ import annotations

import json
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from helpers import SMALL_SQUARE, card_front_matter
import zod_sam_dataset
from zod_sam_dataset.cli import main
from zod_sam_dataset.version import DatasetVersion, installed_version, package_version

tomllib = pytest.importorskip("tomllib")  # Python 3.11+; the library itself supports 3.10

REPO = Path(__file__).resolve().parents[1]


def test_package_version_is_the_installed_one_and_the_source_one():
    declared = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]["version"]
    assert package_version() == metadata.version("zod-sam-dataset") == zod_sam_dataset.__version__ == declared


def test_installed_version_of_a_missing_distribution_is_none():
    assert installed_version("zod-sam-no-such-distribution") is None
    assert installed_version("numpy") == metadata.version("numpy")


def test_dataset_version_label_and_tag():
    fingerprint = "0123456789abcdef" * 4
    version = DatasetVersion("1.2.3", fingerprint)
    assert version.label == "1.2.3+0123456789ab"
    assert version.tag == "v1.2.3+0123456789ab"
    assert version.to_dict() == {"version": version.label, "package_version": "1.2.3", "fingerprint": fingerprint}
    with pytest.raises(ValueError, match="hex"):
        DatasetVersion("1.2.3", "not-a-fingerprint")


def test_cli_version_prints_the_package_version():
    result = subprocess.run([sys.executable, "-m", "zod_sam_dataset.cli", "--version"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"zod-sam {package_version()}"


def test_build_version_is_renamed_to_zod_version(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["build", "zod", "out", "--version", "mini"])
    assert exit_info.value.code == 2
    assert "--zod-version" in capsys.readouterr().err


def test_zod_version_reaches_the_source_config(monkeypatch):
    from zod_sam_dataset import cli
    from zod_sam_dataset.builders.commands import build_config

    args = cli.make_parser().parse_args(["build", "zod", "out", "--zod-version", "mini", "--predictor", "box"])
    assert build_config(args, default_backend="box").source.version == "mini"


def test_a_build_carries_its_version_in_card_manifest_and_builder_info(built_zod_sam):
    import datasets

    out, _ = built_zod_sam
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    version = DatasetVersion(package_version(), manifest["fingerprint"])
    assert manifest["dataset_version"] == version.label
    card = card_front_matter(out / "README.md")
    assert card["dataset_version"] == version.label
    assert card["package_version"] == version.package
    assert card["build_fingerprint"] == manifest["fingerprint"]
    assert all(config["version"] == version.package for config in card["configs"])
    text = (out / "README.md").read_text(encoding="utf-8")
    assert f'revision="{version.tag}"' in text
    builder = datasets.load_dataset_builder(str(out), SMALL_SQUARE)
    assert str(builder.info.version) == version.package  # was 0.0.0 before versions reached the card


def test_builder_dataset_info_is_complete(small_build_config):
    from zod_sam_dataset.builders.dataset_info import HOMEPAGE, LICENSE_REAL
    from zod_sam_dataset.citation import CITATION
    from zod_sam_dataset.builders.zod_sam import ZodSam

    builder = ZodSam(zod_root=REPO, config=small_build_config, config_name="frames-384")
    info = builder.info
    assert str(info.version) == package_version()
    assert f"ZOD-SAM {DatasetVersion.of_build(builder.fingerprint).label} " in info.description
    assert info.citation == CITATION and "Tahves, Toomas" in info.citation
    assert info.license == LICENSE_REAL and info.homepage == HOMEPAGE and info.description
    urls = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]["urls"]
    assert HOMEPAGE == urls["Homepage"]
