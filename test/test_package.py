"""The package as installed: ament index marker, share/ files, the dnav CLI contract."""

import importlib.metadata
import json
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from dnav_ros.cli import build_parser

REPO = Path(__file__).resolve().parents[1]


def installed() -> bool:
    """pip-installed into this interpreter's site-packages (as `make test` does). Only that
    folder is searched: the build leaves a dnav_ros.egg-info in the source tree, on sys.path."""
    site = sysconfig.get_paths()["purelib"]
    return any(importlib.metadata.distributions(name="dnav_ros", path=[site]))


@pytest.mark.skipif(not installed(), reason="dnav_ros is not pip-installed in this interpreter")
def test_ament_index_and_share_files():
    share = Path(sys.prefix) / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "dnav_ros").is_file()
    assert (share / "dnav_ros" / "package.xml").is_file()
    assert (share / "dnav_ros" / "config" / "navigator.yaml").is_file()


def test_package_xml_declares_the_ros_dependencies():
    text = (REPO / "package.xml").read_text()
    assert '<package format="3">' in text
    for dep in ("rclpy", "sensor_msgs", "nav_msgs", "geometry_msgs", "std_msgs",
                "visualization_msgs"):
        assert f"<exec_depend>{dep}</exec_depend>" in text
    assert "<build_type>ament_python</build_type>" in text


def test_setup_cfg_puts_executables_where_ros2_run_looks():
    text = (REPO / "setup.cfg").read_text()
    assert "script_dir=$base/lib/dnav_ros" in text
    assert "install_scripts=$base/lib/dnav_ros" in text


def test_every_command_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, command in sub.choices.items():
        text = command.format_help()
        assert "usage:" in text, name


def test_bench_perception_prints_one_json_line():
    out = subprocess.run(
        [sys.executable, "-m", "dnav_ros.cli", "bench", "perception", "--points", "2000",
         "--ticks", "20", "--warmup", "5", "--json"],
        capture_output=True, text=True, check=True, cwd=REPO, timeout=300,
    ).stdout.strip().splitlines()
    result = json.loads(out[-1])
    for key in ("data_process_ms_median", "data_process_ms_p99", "action_ms_median",
                "total_ms_median", "total_ms_p99", "shield_ms_median", "shield_ms_p99",
                "shield_memory_ms_median", "shield_memory_ms_p99"):
        assert result[key] > 0
    assert result["threads"] == 1 and result["points"] == 2000


def test_export_untrained_writes_checked_onnx(tmp_path):
    out = subprocess.run(
        [sys.executable, "-m", "dnav_ros.cli", "export", "--untrained", "--out",
         str(tmp_path / "m.pt")],
        capture_output=True, text=True, check=True, cwd=REPO, timeout=300,
    ).stdout
    report = json.loads(out.strip().splitlines()[-1])
    assert report["onnx_max_abs_diff"] <= 1e-5
    for suffix in (".pt", ".json", ".onnx"):
        assert (tmp_path / f"m{suffix}").is_file()
