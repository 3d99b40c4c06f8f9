"""Every recipe in ``configs/`` launches, and none can drift from the registry (``prismatic/conf/vla.py``).

The registry is the one source of truth for an experiment's hyperparameters. A training file names a registered
experiment (``vla: {type: ID}``) and sets run-level fields (paths, run_id, wandb); any ``vla`` field it sets
besides ``type`` is an override it states on purpose, so each must differ from the registered default (a file that
restates a registry value would silently keep the old value when the registry changes), and the parsed ``vla`` must
equal the registered experiment with exactly those fields replaced.

All files parse (the 7B ones build their model on the ``meta`` device); the tiny and Meta-World files train two
steps through ``vla_scripts/train.py --config_path``; the launch scripts are valid shell and name existing files.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import draccus
import pytest
import yaml

from prismatic.conf.models import ModelConfig
from prismatic.conf.vla import VLAConfig
from prismatic.serving.deploy import DeployConfig, parse_config
from prismatic.training.train import TrainConfig

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
TRAIN_FILES = sorted(p for p in CONFIGS.rglob("*.yaml") if p.parent.name != "serve")
DEPLOY_FILES = sorted((CONFIGS / "serve").glob("*.yaml"))

#: the recipes the configs/ folder promises (issue 12): registered experiment -> file
PROMISED = {
    "prism-dinosiglip-224px+mx-oxe-magic-soup-plus": "pretrain/openvla-7b-oxe-magic-soup-plus.yaml",
    "prism-dinosiglip-224px+mx-bridge": "ablations/bridge-dinosiglip.yaml",
    "siglip-224px+mx-bridge": "ablations/bridge-siglip.yaml",
    **{f"openvla-7b+lora-libero-{s}": f"finetune/lora-libero-{s}.yaml" for s in ("spatial", "object", "goal", "10")},
    "tiny+mx-tiny-bridge": "tiny/tiny-bridge.yaml",
    "tiny+mx-tiny-mix": "tiny/tiny-mix.yaml",
    "tiny+mx-metaworld": "tiny/metaworld.yaml",
    "tiny+mx-metaworld-l1-k8-wrist": "tiny/metaworld-l1-k8-wrist.yaml",
    "tiny+mx-metaworld-tokens-parallel-k8-wrist": "tiny/metaworld-tokens-parallel-k8-wrist.yaml",
    "tiny+mx-libero-object": "tiny/libero-object.yaml",
    "tiny+mx-libero-object-proprio": "tiny/libero-object-proprio.yaml",
}


def _rel(path: Path) -> str:
    return str(path.relative_to(CONFIGS))


def _raw(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


def _parse_train(path: Path, *args: str) -> TrainConfig:
    return draccus.parse(TrainConfig, args=["--config_path", str(path), *args])


def test_every_promised_recipe_has_its_file() -> None:
    assert {_rel(p) for p in TRAIN_FILES} >= set(PROMISED.values())
    assert "finetune/lora-my-rlds-dataset.yaml" in {_rel(p) for p in TRAIN_FILES}
    assert [p.name for p in DEPLOY_FILES] == ["policy-server.yaml"]
    for rel_path, vla_id in {v: k for k, v in PROMISED.items()}.items():
        assert _raw(CONFIGS / rel_path)["vla"]["type"] == vla_id


@pytest.mark.parametrize("path", TRAIN_FILES, ids=_rel)
def test_train_file_is_the_registered_experiment_plus_its_stated_overrides(path: Path) -> None:
    raw = _raw(path)
    assert set(raw) <= {f.name for f in dataclasses.fields(TrainConfig)}, "unknown top-level fields"
    vla_raw = dict(raw["vla"])
    vla_id = vla_raw.pop("type")
    assert vla_id in VLAConfig.get_known_choices(), f"{_rel(path)} names an unregistered experiment {vla_id!r}"
    assert "vla_id" not in vla_raw, "the experiment is named by vla.type alone"
    registered = VLAConfig.named(vla_id)
    for name, value in vla_raw.items():
        assert hasattr(registered, name), f"{_rel(path)}: vla.{name} is not a VLAConfig field"
        assert value != getattr(registered, name), (
            f"{_rel(path)}: vla.{name} restates the registry's value {value!r}; drop it (the registry is the source)")

    cfg = _parse_train(path)
    assert type(cfg.vla) is type(registered)
    assert cfg.vla == dataclasses.replace(registered, **vla_raw)
    for name, value in raw.items():
        if name != "vla":
            parsed = getattr(cfg, name)
            assert (str(parsed) if isinstance(parsed, Path) else parsed) == value or parsed == value, name


@pytest.mark.parametrize("path", TRAIN_FILES, ids=_rel)
def test_train_file_builds_its_model_on_meta(path: Path) -> None:
    from prismatic.models.materialize import build_vla, vla_config

    vla = _parse_train(path).vla
    model = build_vla(vla_config(ModelConfig.named(vla.base_vlm), action_head=vla.action_head,
                                 action_chunk=vla.action_chunk, action_dim=vla.action_dim), device="meta")
    n_params = sum(p.numel() for p in model.parameters())
    if vla.base_vlm.endswith("+7b"):
        assert 7.0e9 < n_params < 8.0e9, n_params
    assert next(model.parameters()).device.type == "meta"


def test_command_line_overrides_the_file() -> None:
    path = CONFIGS / "pretrain/openvla-7b-oxe-magic-soup-plus.yaml"
    cfg = _parse_train(path, "--run_id", "mine", "--vla.per_device_batch_size", "16", "--vla.llm_weights", "/l")
    assert (cfg.run_id, cfg.vla.per_device_batch_size, cfg.vla.llm_weights) == ("mine", 16, "/l")
    assert cfg.vla.vision_weights == _raw(path)["vla"]["vision_weights"]  # the rest of the file holds
    assert cfg.vla.global_batch_size == 2048  # and the rest of the registry
    # another experiment on the command line keeps the file's run-level fields and overrides
    other = _parse_train(path, "--vla.type", "prism-dinosiglip-224px+mx-oxe-magic-soup")
    assert other.vla.data_mix == "oxe_magic_soup" and other.run_id == "openvla-7b-oxe-magic-soup-plus"


@pytest.mark.parametrize("path", DEPLOY_FILES, ids=_rel)
def test_deploy_file_parses_and_is_overridable(path: Path) -> None:
    raw = _raw(path)
    cfg = parse_config(["--config_path", str(path)])
    assert isinstance(cfg, DeployConfig)
    assert {k: getattr(cfg, k) for k in raw} == raw
    assert "api_key" not in raw  # keys belong in $OPENVLA_API_KEY, not in a file
    cfg = parse_config(["--config_path", str(path), "--port", "8001", "--center_crop"])  # bare flags still work
    assert (cfg.port, cfg.center_crop, cfg.openvla_path) == (8001, True, raw["openvla_path"])


@pytest.mark.parametrize("script", ["torchrun_multinode.sh", "slurm.sbatch"])
def test_launch_examples_are_valid_shell_and_name_existing_files(script: str) -> None:
    path = CONFIGS / "launch" / script
    subprocess.run(["bash", "-n", str(path)], check=True)
    text = path.read_text()
    assert "vla_scripts/train.py --config_path" in text
    for ref in re.findall(r"configs/[\w./+-]+\.yaml", text):
        assert (ROOT / ref).is_file(), ref


def _train_two_steps(config: Path, tmp_path: Path, *overrides: str) -> Path:
    cmd = [sys.executable, str(ROOT / "vla_scripts/train.py"), "--config_path", str(config),
           "--run_root_dir", str(tmp_path / "runs"), "--vla.max_steps", "2", "--data_threads", "1", *overrides]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-4000:]
    run_id = _raw(config)["run_id"]
    rows = (tmp_path / "runs" / run_id / "metrics.jsonl").read_text().splitlines()
    assert len(rows) == 2
    assert (tmp_path / "runs" / run_id / "hf" / "config.json").is_file()
    return tmp_path / "runs" / run_id


def test_tiny_file_trains_two_steps(tmp_path: Path) -> None:
    from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

    write_tiny_datasets(tmp_path / "data", episodes=2, steps=6, size=64, seed=0, which=("bridge_orig",))
    _train_two_steps(CONFIGS / "tiny/tiny-bridge.yaml", tmp_path, "--data_root_dir", str(tmp_path / "data"))


def test_quickstart_default_is_the_named_config() -> None:
    """The registered default recipe is what the quick start trains by default: ``tiny+mx-metaworld`` plus the
    default variant's overrides, so the recipe file and ``quickstart.py`` cannot drift apart."""
    from prismatic.eval.metaworld.variants import QUICKSTART_DEFAULT

    via_quickstart = draccus.parse(TrainConfig, args=["--vla.type", "tiny+mx-metaworld",
                                                      *QUICKSTART_DEFAULT.train_args()]).vla
    named = VLAConfig.named("tiny+mx-metaworld-tokens-parallel-k8-wrist")
    assert dataclasses.asdict(via_quickstart) | {"vla_id": named.vla_id} == dataclasses.asdict(named)
    assert (named.action_head, named.action_chunk, named.camera_views) == ("tokens-parallel", 8, ("primary", "wrist"))


@pytest.mark.slow
@pytest.mark.parametrize("recipe", ["tiny/metaworld.yaml", "tiny/metaworld-l1-k8-wrist.yaml",
                                    "tiny/metaworld-tokens-parallel-k8-wrist.yaml"])
def test_metaworld_file_trains_two_steps(tmp_path: Path, recipe: str) -> None:
    from prismatic.eval.metaworld.dataset import write_dataset
    from prismatic.eval.metaworld.experts import expert_episodes

    write_dataset(expert_episodes("button-press-topdown-v3", 1, seed=0, size=64), tmp_path / "data", size=64,
                  progress=False)
    run_dir = _train_two_steps(CONFIGS / recipe, tmp_path, "--data_root_dir", str(tmp_path / "data"),
                               "--export_dtype", "fp32")
    assert "metaworld_mt" in (run_dir / "dataset_statistics.json").read_text()
    named = VLAConfig.named(_raw(CONFIGS / recipe)["vla"]["type"])
    config = json.loads((run_dir / "hf" / "config.json").read_text())
    assert (config["action_head"], config["action_chunk"], config["num_images_in_input"]) == (
        named.action_head, named.action_chunk, len(named.camera_views))


@pytest.mark.slow
def test_tiny_mix_file_trains_on_two_torchrun_ranks(tmp_path: Path) -> None:
    """The two-rank recipe through torchrun, as its header prints it (gloo, gradient accumulation 2)."""
    import socket

    from prismatic.vla.datasets.rlds.tiny_datasets import write_tiny_datasets

    write_tiny_datasets(tmp_path / "data", episodes=2, steps=6, size=64, seed=0)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--master_port", str(port),
           str(ROOT / "vla_scripts/train.py"), "--config_path", str(CONFIGS / "tiny/tiny-mix.yaml"),
           "--data_root_dir", str(tmp_path / "data"), "--run_root_dir", str(tmp_path / "runs"), "--vla.max_steps", "2"]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=600, cwd=tmp_path,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert len((tmp_path / "runs/tiny-mix/metrics.jsonl").read_text().splitlines()) == 2
