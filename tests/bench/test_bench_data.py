"""The data benchmark measures both formats on the same episodes: LeRobot reports its video-decode share."""

from __future__ import annotations

from pathlib import Path

from prismatic.bench.data import build_pipeline, measure, write_format_twins


def test_format_twins_and_decode_share(tmp_path: Path) -> None:
    paths = write_format_twins(tmp_path, episodes=3, steps=4, size=64)
    assert (paths["bench_lerobot"] / "meta/info.json").is_file() and (paths["bench_rlds"] / "1.0.0").is_dir()
    shares = {}
    for name in ("bench_rlds", "bench_lerobot"):
        dataset, loader, _ = build_pipeline(tmp_path, name, batch_size=4, image_size=32, shuffle_buffer=8, threads=1)
        rows = list(measure(loader, 3, 3))
        assert len(rows) == 1 and rows[0]["frames"] == 12 and rows[0]["peak_rss_mib"] >= rows[0]["rss_mib"] > 0
        shares[name] = rows[0]["decode_share"]
    assert shares["bench_rlds"] == 0.0 and 0.0 < shares["bench_lerobot"] < 1.0
