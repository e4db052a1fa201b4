"""Suite-wide set-up: DDS isolation before anything can import rclpy."""

import os
import sys
from pathlib import Path

import pytest

from dnav_ros.dds import isolate_dds

isolate_dds()
# A distinct domain per run so parallel CI jobs on one host never see each other's nodes.
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
# ament_index lookups need the venv prefix (the ROS wheels install their index there).
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def choose_path(monkeypatch):
    """``choose_path("kernel" | "torch")`` switches the CPU work with two implementations (the
    perception's per-point work, the simulator's vehicle step and reward terms) for the rest
    of the test: to compare the two paths within one test."""
    from dnav_ros.perception import kernels

    def choose(path: str) -> None:
        monkeypatch.setattr(kernels, "wanted", lambda points, compiled: path == "kernel")

    return choose


@pytest.fixture(params=["kernel", "torch"])
def per_point_path(request, choose_path):
    """Run a test on both implementations: the numba kernels (the CPU default) and the torch
    ops (the reference and CUDA path). One semantics, one set of tests."""
    choose_path(request.param)
    return request.param
