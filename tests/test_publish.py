"""``zod-sam push``: verified plans, one commit of exactly the manifest's files, the version tag, no token in output.

The Hub is replaced at ``HfApi``'s method boundary: each test patches the methods a push calls with
recorders, so everything above them (planning, operations, ordering, error handling) is the real code.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from huggingface_hub import CommitOperationAdd, HfApi
from huggingface_hub.errors import HfHubHTTPError
from safetensors.numpy import save_file

from helpers import SMALL_SQUARE
from zod_sam_dataset.cli import main
from zod_sam_dataset.publish import PublishError, plan_push, push

TOKEN = "hf_h8SentinelTokenNeverPrinted0123456789"
COMMIT = "c0ffee" * 6 + "beef"


@pytest.fixture
def hub(monkeypatch):
    """Recorders in place of every HfApi method a push may call; ``hub.calls`` lists (method, args, kwargs)."""
    monkeypatch.setenv("HF_TOKEN", TOKEN)
    state = SimpleNamespace(calls=[], private=False, fail=None)

    def recorder(name, result=None):
        def method(self, *args, **kwargs):
            state.calls.append((name, args, kwargs))
            if state.fail == name:
                raise ConnectionError(f"connection reset while talking to the Hub (Authorization: Bearer {TOKEN})")
            return result() if callable(result) else result

        return method

    monkeypatch.setattr(HfApi, "create_repo", recorder("create_repo"))
    monkeypatch.setattr(HfApi, "repo_info", recorder("repo_info", lambda: SimpleNamespace(private=state.private)))
    monkeypatch.setattr(HfApi, "create_branch", recorder("create_branch"))
    monkeypatch.setattr(
        HfApi, "create_commit", recorder("create_commit", SimpleNamespace(oid=COMMIT, commit_url=f"https://hub/commit/{COMMIT}"))
    )
    monkeypatch.setattr(HfApi, "create_tag", recorder("create_tag"))
    return state


@pytest.fixture
def dataset(built_zod_sam, tmp_path) -> Path:
    """A private copy of the session's built folder (tests may damage it)."""
    out = tmp_path / "zod-sam"
    shutil.copytree(built_zod_sam[0], out)
    return out


def _manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text(encoding="utf-8"))


def _names(calls) -> list[str]:
    return [name for name, _, _ in calls]


def test_dataset_push_is_one_commit_of_the_manifest_files_then_the_version_tag(hub, dataset):
    manifest = _manifest(dataset)
    plan = plan_push(dataset, "org/zod-sam")
    url = push(plan)
    assert url.endswith(COMMIT)
    assert _names(hub.calls) == ["create_repo", "create_commit", "create_tag"]
    _, args, kwargs = hub.calls[1]
    operations = args[1]
    assert all(isinstance(op, CommitOperationAdd) for op in operations)
    assert sorted(op.path_in_repo for op in operations) == sorted([*manifest["outputs"], "manifest.json"])
    for op in operations:  # every operation uploads exactly the bytes the manifest vouches for
        digest = hashlib.sha256(Path(op.path_or_fileobj).read_bytes()).hexdigest()
        assert digest == manifest["outputs"].get(op.path_in_repo, digest)
    assert any(p.startswith(f"data/{SMALL_SQUARE}/") for p in manifest["outputs"]) and "README.md" in manifest["outputs"]
    assert kwargs["repo_type"] == "dataset" and kwargs["revision"] == "main"
    _, tag_args, tag_kwargs = hub.calls[2]
    assert tag_kwargs["tag"] == f"v{manifest['dataset_version']}" and tag_kwargs["revision"] == COMMIT
    assert hub.calls[0][2] == {"repo_type": "dataset", "private": False, "exist_ok": True}


def test_a_file_that_differs_from_the_manifest_is_refused_by_name(hub, dataset):
    shard = sorted((dataset / "data" / SMALL_SQUARE).glob("*.parquet"))[0]
    shard.write_bytes(shard.read_bytes()[:-10])
    with pytest.raises(PublishError, match=rf"does not match its manifest.*{shard.name}"):
        plan_push(dataset, "org/zod-sam")
    (dataset / "README.md").unlink()
    with pytest.raises(PublishError, match="README.md"):
        plan_push(dataset, "org/zod-sam")
    assert hub.calls == []


def test_dry_run_prints_the_plan_and_calls_nothing(hub, dataset, capsys):
    assert main(["push", str(dataset), "--repo-id", "org/zod-sam", "--revision", "v1", "--tag", "v9.9.9", "--dry-run"]) == 0
    out = capsys.readouterr().out
    manifest = _manifest(dataset)
    assert "org/zod-sam (dataset" in out and "revision:   v1" in out and "tag:        v9.9.9" in out
    for relative, digest in manifest["outputs"].items():
        size = (dataset / relative).stat().st_size
        assert f"{size:>14,}  {digest}  {relative}" in out
    assert hub.calls == [] and TOKEN not in out


def test_a_network_failure_mid_upload_is_one_clear_line_and_no_tag(hub, dataset, capsys):
    hub.fail = "create_commit"
    assert main(["push", str(dataset), "--repo-id", "org/zod-sam"]) == 2
    captured = capsys.readouterr()
    assert "push to the dataset repository org/zod-sam failed, nothing was tagged: ConnectionError" in captured.err
    assert captured.err.count("\n") == 1
    assert TOKEN not in captured.out + captured.err
    assert _names(hub.calls) == ["create_repo", "create_commit"]  # no create_tag


def test_an_http_error_of_the_hub_is_reported_too(hub, dataset, monkeypatch):
    response = SimpleNamespace(status_code=403, headers={}, request=None)  # what HfHubHTTPError reads of a response

    def refuse(self, *args, **kwargs):
        raise HfHubHTTPError("403 Forbidden: you cannot write to org/zod-sam", response=response)

    monkeypatch.setattr(HfApi, "create_commit", refuse)
    with pytest.raises(PublishError, match="nothing was tagged: HfHubHTTPError: 403 Forbidden"):
        push(plan_push(dataset, "org/zod-sam"))
    assert "create_tag" not in _names(hub.calls)


def test_a_branch_is_created_and_a_private_push_refuses_a_public_repository(hub, dataset):
    push(plan_push(dataset, "org/zod-sam", revision="release"))
    assert _names(hub.calls) == ["create_repo", "create_branch", "create_commit", "create_tag"]
    assert hub.calls[1][2] == {"branch": "release", "repo_type": "dataset", "exist_ok": True}
    assert hub.calls[2][2]["revision"] == "release"
    hub.calls.clear()
    with pytest.raises(PublishError, match="exists and is public"):
        push(plan_push(dataset, "org/zod-sam", private=True))
    assert "create_commit" not in _names(hub.calls)
    hub.private = True
    hub.calls.clear()
    push(plan_push(dataset, "org/zod-sam", private=True))
    assert hub.calls[0][2]["private"] is True and "create_commit" in _names(hub.calls)


def test_model_checkpoint_is_pushed_with_its_card(hub, tmp_path):
    checkpoint = tmp_path / "clft_tiny_rgb.safetensors"
    save_file({"head.weight": np.ones((4, 2), dtype=np.float32)}, str(checkpoint))
    (tmp_path / "clft_tiny_rgb.md").write_text("---\nlicense: mit\n---\n# clft_tiny\n", encoding="utf-8")
    push(plan_push(checkpoint, "org/clft-tiny", tag="v0.1.0"))
    _, args, kwargs = hub.calls[1]
    assert kwargs["repo_type"] == "model"
    assert {op.path_in_repo: Path(op.path_or_fileobj).name for op in args[1]} == {
        "README.md": "clft_tiny_rgb.md",
        "clft_tiny_rgb.safetensors": "clft_tiny_rgb.safetensors",
    }
    assert hub.calls[2][2]["tag"] == "v0.1.0"


def _train_checkpoint(folder: Path) -> Path:
    """A checkpoint with the sidecar ``zod-sam train`` writes beside it (format and sha256 are what is checked)."""
    from zod_sam_dataset.training.checkpoints import CHECKPOINT_FORMAT

    checkpoint = folder / "epoch-0001.safetensors"
    save_file({"head.weight": np.ones((4, 2), dtype=np.float32)}, str(checkpoint))
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    (folder / "epoch-0001.json").write_text(json.dumps({"format": CHECKPOINT_FORMAT, "weights_sha256": digest, "model": "clft_tiny"}))
    (folder / "epoch-0001.md").write_text("# clft_tiny\n", encoding="utf-8")
    return checkpoint


def test_a_train_checkpoint_is_pushed_with_its_sidecar(hub, tmp_path, capsys):
    checkpoint = _train_checkpoint(tmp_path)
    assert main(["push", str(checkpoint), "--repo-id", "org/clft-tiny", "--dry-run"]) == 0
    assert "epoch-0001.json" in capsys.readouterr().out and hub.calls == []
    push(plan_push(checkpoint, "org/clft-tiny"))
    (_, args, kwargs), = [call for call in hub.calls if call[0] == "create_commit"]
    assert {op.path_in_repo: Path(op.path_or_fileobj).name for op in args[1]} == {
        "README.md": "epoch-0001.md", "epoch-0001.safetensors": "epoch-0001.safetensors", "epoch-0001.json": "epoch-0001.json",
    }
    assert kwargs["commit_message"] == "epoch-0001.safetensors and its card and sidecar"


def test_a_sidecar_of_other_weights_or_foreign_format_refuses_the_push(hub, tmp_path):
    checkpoint = _train_checkpoint(tmp_path)
    sidecar = tmp_path / "epoch-0001.json"
    record = json.loads(sidecar.read_text())
    sidecar.write_text(json.dumps({**record, "weights_sha256": "0" * 64}))
    with pytest.raises(PublishError, match=f"{sidecar} describes other weights \\(sha256 0{{64}}\\) than epoch-0001.safetensors"):
        plan_push(checkpoint, "org/clft-tiny")
    sidecar.write_text(json.dumps({"format": "something/else"}))
    with pytest.raises(PublishError, match="is not a zod-sam train checkpoint sidecar.*nothing pushed"):
        plan_push(checkpoint, "org/clft-tiny")
    assert hub.calls == []


def test_model_push_refuses_a_missing_card_and_a_broken_checkpoint(hub, tmp_path):
    checkpoint = tmp_path / "model.safetensors"
    save_file({"w": np.zeros(3, dtype=np.float32)}, str(checkpoint))
    with pytest.raises(PublishError, match="no model card"):
        plan_push(checkpoint, "org/model")
    card = tmp_path / "card.md"
    card.write_text("# card\n", encoding="utf-8")
    assert plan_push(checkpoint, "org/model", card=card).tag is None  # a model has no default tag
    broken = tmp_path / "broken.safetensors"
    broken.write_bytes(checkpoint.read_bytes()[:20])
    with pytest.raises(PublishError, match="not a readable safetensors checkpoint"):
        plan_push(broken, "org/model", card=card)
    with pytest.raises(PublishError, match="neither a dataset folder"):
        plan_push(tmp_path / "weights.pth", "org/model", card=card)
    assert hub.calls == []


@pytest.mark.parametrize("repo_id", ["noslash", "a/b/c", "org/../x", "-org/name", "org/name.git"])
def test_bad_repo_ids_are_refused(repo_id, tmp_path):
    with pytest.raises(PublishError, match="ORG/NAME"):
        plan_push(tmp_path, repo_id)
