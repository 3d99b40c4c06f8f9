"""Checkpoints by hub id from a local hub cache, offline; a missing id fails clearly; pushing writes a model card and
hands the folder to ``HfApi.upload_folder`` (both patched: no network)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from prismatic.models import hub
from prismatic.models.checkpoint import check_checkpoint_dir, load_checkpoint

REPO_ID = "test-org/tiny-openvla"
SHA = "0123456789abcdef0123456789abcdef01234567"


def lay_out_hub_cache(cache: Path, repo_id: str, src: Path, sha: str = SHA) -> Path:
    """``src`` laid out as huggingface_hub's cache holds a downloaded model repo: ``models--org--name/`` with
    ``refs/main`` naming the commit and the files under ``snapshots/<commit>/`` (copies, where the hub links blobs)."""
    repo = cache / ("models--" + repo_id.replace("/", "--"))
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(sha)
    snapshot = repo / "snapshots" / sha
    shutil.copytree(src, snapshot)
    return snapshot


@pytest.fixture
def hub_cache(tmp_path, monkeypatch, tiny_vla_dir) -> Path:
    cache = tmp_path / "hub-cache"
    lay_out_hub_cache(cache, REPO_ID, tiny_vla_dir)
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    return cache


def test_hub_id_resolves_to_the_cached_snapshot_offline(hub_cache) -> None:
    assert hub.resolve_checkpoint(REPO_ID) == hub_cache / "models--test-org--tiny-openvla" / "snapshots" / SHA
    assert hub.resolve_checkpoint(f"{REPO_ID}@{SHA}").name == SHA
    assert check_checkpoint_dir(REPO_ID).name == SHA


def test_directories_are_taken_as_they_are(tiny_vla_dir, tmp_path) -> None:
    assert hub.resolve_checkpoint(tiny_vla_dir) == tiny_vla_dir
    assert hub.resolve_checkpoint(str(tmp_path / "missing")) == tmp_path / "missing"  # the caller's error says why


def test_load_checkpoint_by_hub_id_equals_by_directory(hub_cache, tiny_vla_dir) -> None:
    by_id, processor = load_checkpoint(REPO_ID)
    by_dir, _ = load_checkpoint(tiny_vla_dir)
    assert by_id.norm_stats == by_dir.norm_stats
    a, b = by_id.state_dict(), by_dir.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert processor.tokenizer is not None


def test_a_missing_hub_id_fails_clearly_naming_the_id_and_the_cache(hub_cache) -> None:
    with pytest.raises(FileNotFoundError) as error:
        load_checkpoint("test-org/not-downloaded")
    assert "test-org/not-downloaded" in str(error.value) and str(hub_cache) in str(error.value)
    assert "HF_HUB_OFFLINE" in str(error.value)


def test_the_trainer_starts_from_a_hub_id(hub_cache) -> None:
    from prismatic.conf.vla import VLAConfig
    from prismatic.training.model_init import starting_config, starting_weights

    vla = VLAConfig.named("tiny+mx-tiny-bridge")
    config, processor = starting_config(vla, Path(REPO_ID))  # TrainConfig.pretrained_checkpoint is a Path
    model = starting_weights(vla, Path(REPO_ID), config)
    assert model.config.text_config.vocab_size == config.text_config.vocab_size and processor.tokenizer is not None


def test_the_server_loads_a_hub_id_and_names_it(hub_cache) -> None:
    pytest.importorskip("fastapi")
    from prismatic.serving.deploy import DeployConfig, load_policy

    policy = load_policy(DeployConfig(openvla_path=REPO_ID, device="cpu", warmup=False))
    assert policy.name == REPO_ID


def _exported(tmp_path: Path) -> tuple[Path, Path]:
    folder = tmp_path / "export"
    folder.mkdir()
    (folder / "config.json").write_text("{}")
    (folder / "dataset_statistics.json").write_text(json.dumps({"bridge_orig": {}, "metaworld_mt10": {}}))
    run_dir = tmp_path / "runs" / "my-run"
    run_dir.mkdir(parents=True)
    (run_dir / "run_config.json").write_text(json.dumps({
        "run_id": "my-run", "seed": 7, "pretrained_checkpoint": "openvla/openvla-7b",
        "vla": {"vla_id": "tiny+mx-tiny-bridge", "data_mix": "bridge", "stage": "lora", "action_head": "tokens",
                "action_chunk": 1}}))
    return folder, run_dir


def test_model_card_states_the_run_the_data_mix_and_the_unnorm_keys(tmp_path) -> None:
    folder, run_dir = _exported(tmp_path)
    card = hub.model_card(folder, run_dir, "me/my-vla")
    assert "# me/my-vla" in card and "`my-run`" in card and "`tiny+mx-tiny-bridge`" in card
    assert "data mix: `bridge`" in card
    assert "- `bridge_orig`" in card and "- `metaworld_mt10`" in card
    assert "openvla/openvla-7b" in card


def test_push_to_hub_uploads_the_folder_with_its_card(tmp_path, monkeypatch) -> None:
    from huggingface_hub import HfApi

    calls: dict[str, dict] = {}
    monkeypatch.setattr(HfApi, "create_repo", lambda self, repo_id, **kw: calls.setdefault("create", {
        "repo_id": repo_id, **kw}))
    monkeypatch.setattr(HfApi, "upload_folder", lambda self, **kw: calls.setdefault("upload", kw) and "url")
    folder, run_dir = _exported(tmp_path)
    assert hub.push_to_hub(folder, "me/my-vla", run_dir=run_dir, private=True) == "url"
    assert calls["create"]["repo_id"] == "me/my-vla" and calls["create"]["private"] is True
    upload = calls["upload"]
    assert upload["repo_id"] == "me/my-vla" and Path(upload["folder_path"]) == folder
    assert upload["repo_type"] == "model"
    assert "data mix: `bridge`" in (folder / "README.md").read_text()


def test_export_hf_has_the_push_flag() -> None:
    import subprocess
    import sys

    from repo_scripts import REPO

    out = subprocess.run([sys.executable, "scripts/export_hf.py", "--help"], cwd=REPO, capture_output=True,
                         text=True, check=True).stdout
    assert "--push_to_hub REPO_ID" in out and "--private" in out
