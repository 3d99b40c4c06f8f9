"""The command lines are thin layers over the library and still work as ``python scripts/x.py``: every script
answers ``--help``, and the cheap ones run for real. (The library behind each is tested where it lives.)"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from repo_scripts import load_script

ROOT = Path(__file__).resolve().parents[2]

# script -> a flag its --help must show (vla_scripts/train.py is tested in tests/vla_scripts/test_train.py)
HELP = {
    "scripts/bench_data.py": "--tiny-episodes",
    "scripts/bench_fast.py": "--scales",
    "scripts/bench_inference.py": "--precisions",
    "scripts/bench_memory.py": "--check-tiny",
    "scripts/bench_train.py": "--batch-size",
    "scripts/collect_metaworld.py": "--episodes-per-task",
    "scripts/convert_lerobot.py": "to-lerobot",
    "scripts/convert_to_rlds.py": "--episodes",
    "scripts/count_params.py": "--lora-rank",
    "scripts/eval_inference_variants.py": "--variants",
    "scripts/eval_libero.py": "--trials",
    "scripts/export_hf.py": "--checkpoint",
    "scripts/libero_experts.py": "--seed-start",
    "scripts/collect_libero.py": "--episodes-per-task",
    "scripts/make_tiny_rlds.py": "--size",
    "scripts/make_tiny_tokenizer.py": "--vocab-size",
    "scripts/merge_lora.py": "--base",
    "scripts/run_metaworld_experiments.py": "--phase",
    "vla_scripts/deploy.py": "--openvla_path",
    "vla_scripts/quickstart.py": "--policy-url",
    "vla_scripts/libero_quickstart.py": "--split",
}


def run(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, check=check, timeout=300)


def run_main(capsys: pytest.CaptureFixture, script: str, *args: str) -> tuple[int, str, str]:
    """``script``'s ``main(args)`` in this process (no interpreter and TensorFlow start per call): exit code, out, err."""
    module = load_script(script)
    capsys.readouterr()
    try:
        code = module.main(list(args)) or 0
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err


def test_every_script_is_listed() -> None:
    scripts = {str(p.relative_to(ROOT)) for p in [*ROOT.glob("scripts/*.py"), *ROOT.glob("vla_scripts/*.py")]}
    assert scripts - {"vla_scripts/train.py"} == set(HELP)


# Runs every script's ``--help`` as ``__main__`` in one fresh interpreter (one torch / TensorFlow import for all of
# them, not one each) and prints {script: [exit code, stdout]} as JSON. Each runs with its own folder first on
# sys.path, as ``python scripts/x.py`` has it (scripts/run_metaworld_experiments.py imports its sibling package).
_HELP_ALL = """
import contextlib, io, json, os, runpy, sys
out, path = {}, list(sys.path)
for script in sys.argv[1:]:
    sys.argv, buf, code = [script, "--help"], io.StringIO(), None
    sys.path[:] = [os.path.dirname(os.path.abspath(script)), *path]
    with contextlib.redirect_stdout(buf):
        try:
            runpy.run_path(script, run_name="__main__")
        except SystemExit as e:
            code = e.code
        except Exception as e:  # reported against this script only
            code = repr(e)
    out[script] = [code, buf.getvalue()]
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def help_texts() -> dict[str, list]:
    proc = run("-c", _HELP_ALL, *sorted(HELP))
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("script", sorted(HELP))
def test_help(script: str, help_texts: dict[str, list]) -> None:
    code, text = help_texts[script]
    assert code in (0, None), f"{script} --help exited with {code}: {text}"
    assert "usage" in text and HELP[script] in text, text


def test_count_params_prints_one_json_object() -> None:
    out = run("scripts/count_params.py", "--model", "siglip-224px+7b", "--strategy", "frozen-vision")
    counts = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(counts) >= {"total_params", "trainable_params"}
    assert counts["trainable_params"] == pytest.approx(6760.4e6, rel=0.005)


def test_convert_to_rlds_writes_and_prints_the_registration(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    episode = tmp_path / "episodes" / "episode_000"
    episode.mkdir(parents=True)
    for t in range(3):
        Image.new("RGB", (16, 12), (40 * t, 0, 0)).save(episode / f"{t:03d}.png")
    np.save(episode / "actions.npy", np.zeros((3, 4), np.float32))
    (episode / "instruction.txt").write_text("push the button\n")
    args = ["scripts/convert_to_rlds.py", "--episodes", str(tmp_path / "episodes"), "--out", str(tmp_path / "data")]
    code, out, err = run_main(capsys, *args, "--name", "my_robot")
    assert code == 0 and (tmp_path / "data" / "my_robot" / "1.0.0").is_dir(), out + err
    assert "register_dataset(" in out and "'my_robot'" in out
    code, _, err = run_main(capsys, *args, "--name", "my_robot")  # the version folder exists, no --overwrite
    assert code == 2 and "error: " in err and "exists" in err
    code, _, err = run_main(capsys, *args, "--name", "My-Robot")
    assert code == 2 and "snake_case" in err


def test_convert_lerobot_both_ways_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from prismatic.vla.datasets.lerobot.writer import write_lerobot_dataset

    frames = np.zeros((3, 16, 16, 3), np.uint8)
    write_lerobot_dataset([{"observation.images.top": frames, "action": np.zeros((3, 4), np.float32),
                            "task": "push the button"}], tmp_path / "lr", fps=10, video_codec=None)
    code, out, err = run_main(capsys, "scripts/convert_lerobot.py", "to-rlds", "--lerobot", str(tmp_path / "lr"),
                              "--out", str(tmp_path / "rlds"), "--name", "pushed")
    assert code == 0 and (tmp_path / "rlds" / "pushed" / "1.0.0").is_dir(), out + err
    code, out, err = run_main(capsys, "scripts/convert_lerobot.py", "to-lerobot", "--data-dir", str(tmp_path / "rlds"),
                              "--name", "pushed", "--out", str(tmp_path / "again"))
    assert code == 0 and (tmp_path / "again" / "meta" / "info.json").is_file(), out + err
    assert "register_lerobot_dataset(" in out and "'observation.images.top'" in out
    code, _, err = run_main(capsys, "scripts/convert_lerobot.py", "snippet", "--lerobot", str(tmp_path), "--name", "x")
    assert code == 2 and "meta/info.json is missing" in err


def test_the_stage_benchmark_compares_with_bf16_eager_wherever_it_is_listed(tmp_path: Path) -> None:
    out = run("scripts/bench_inference.py", "--stages", "--variants", "w8a8,bf16", "--batch-sizes", "1", "--iters",
              "1", "--warmup", "0", "--threads", "1", "--json", str(tmp_path / "rows.json"))
    assert "| vs bf16 |" in out.stdout, out.stdout + out.stderr
    rows = json.loads((tmp_path / "rows.json").read_text())
    assert [r["variant"] for r in rows] == ["w8a8", "bf16"] and all(r["predict_s"] > 0 for r in rows)
