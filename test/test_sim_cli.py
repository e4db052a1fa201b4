"""`dnav sim render` writes a picture; `dnav bench sim --json` prints one JSON line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dnav_ros.cli import main


def test_render_writes_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "episode.png"
    assert (
        main(
            [
                "sim",
                "render",
                "--scenario",
                "ring_crossing",
                "--seed",
                "1",
                "--steps",
                "40",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert capsys.readouterr().out.strip() == str(out)


def test_bench_sim_prints_one_json_line(capsys: pytest.CaptureFixture[str]) -> None:
    argv = [
        "bench",
        "sim",
        "--envs",
        "4",
        "--steps",
        "3",
        "--repeats",
        "2",
        "--rays",
        "500",
        "--json",
    ]
    assert main(argv) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    report = json.loads(lines[0])
    assert report["envs"] == 4 and report["rays_per_scan"] == 500
    assert report["env_steps_per_s"] > 0 and report["sim_only_env_steps_per_s"] > 0


def test_bench_sim_with_workers_reports_all_of_them(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["bench", "sim", "--envs", "4", "--workers", "2", "--steps", "3", "--repeats", "2",
            "--rays", "500", "--json"]
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["workers"] == 2 and report["envs"] == 4
    assert report["env_steps_per_cpu_s"] > 0 and report["sim_only_env_steps_per_s"] > 0
