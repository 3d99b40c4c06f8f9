"""The fp32-vs-bf16 curves table: window means, each precision's gap to fp32 on its seed beside the seeds' gap, and
steps/s against fp32 on the same seed."""

from __future__ import annotations

from prismatic.bench.train_curves import SETTINGS, curves_table, settings_table, window_means


def test_window_means_cover_every_step() -> None:
    assert window_means([1.0, 2.0, 3.0, 4.0, 5.0], 2) == [1.5, 3.5, 5.0]


def test_the_table_reads_the_precision_gap_against_the_seed_gap() -> None:
    runs = [{"precision": "fp32", "seed": 7, "losses": [4.0, 2.0], "step_s": 0.4},
            {"precision": "bf16", "seed": 7, "losses": [4.0, 2.1], "step_s": 0.2},
            {"precision": "fp32", "seed": 8, "losses": [4.5, 2.5], "step_s": 0.4},
            {"precision": "bf16", "seed": 8, "losses": [4.5, 2.4], "step_s": 0.25}]
    lines = curves_table(runs, window=1).splitlines()
    assert lines[0].startswith("| run | loss, steps 1-1 | loss, steps 2-2 |")
    assert lines[3] == "| bf16, seed 7 | 4.0000 | 2.1000 | 0.200 | 2.00x |"
    assert lines[5] == "| bf16, seed 8 | 4.5000 | 2.4000 | 0.250 | 1.60x |"
    assert lines[6] == "| fp32 seed 7 - seed 8 (the noise) | -0.5000 | -0.5000 | | |"
    assert lines[7] == "| bf16 - fp32, seed 7 | +0.0000 | +0.1000 | | |"
    assert lines[8] == "| bf16 - fp32, seed 8 | +0.0000 | -0.1000 | | |"


def test_the_settings_table_compares_against_the_old_settings() -> None:
    first = next(iter(SETTINGS.values()))
    assert "--single_process_fsdp" in first and "1" in first  # before: FSDP2 at world size 1, one thread
    rows = [{"name": "before", "step_s": 0.8, "round_step_s": [0.8, 0.9], "last_loss": 2.5},
            {"name": "now", "step_s": 0.4, "round_step_s": [0.4, 0.41], "last_loss": 2.5}]
    lines = settings_table(rows).splitlines()
    assert lines[2] == "| before | 0.800 | 0.800 / 0.900 | 1.25 | 40.0 | 1.00x | 2.5000 |"
    assert lines[3] == "| now | 0.400 | 0.400 / 0.410 | 2.50 | 80.0 | 2.00x | 2.5000 |"
