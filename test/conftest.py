"""Suite-wide set-up: DDS isolation before anything can import rclpy."""

import os
import sys
from pathlib import Path

import pytest

from dnav_ros.dds import isolate_dds

isolate_dds()
# A distinct domain per run so parallel CI jobs on one host never see each other's nodes.
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
# pytest-xdist workers (``make test`` runs two) inherit that domain from the controller; each
# takes its own block of ten above it, so that two modules' nodes never meet either.
_WORKER = os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw")
os.environ["ROS_DOMAIN_ID"] = str((int(os.environ["ROS_DOMAIN_ID"]) + 10 * int(_WORKER)) % 232)
# ament_index lookups need the venv prefix (the ROS wheels install their index there).
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def choose_path(monkeypatch):
    """``choose_path("numba" | "torch")`` sets the backend that ScanHistory, NavEnv, Vehicle
    and the navigator choose when built from then on in the test (``DNAV_BACKEND``, the one
    override): to compare the two implementations within one test."""
    from dnav_ros.backend import OVERRIDE

    def choose(path: str) -> None:
        monkeypatch.setenv(OVERRIDE, path)

    return choose


@pytest.fixture(params=["numba", "torch"])
def per_point_path(request, choose_path):
    """Run a test on both backends: the numba kernels (the CPU default) and the torch ops (the
    reference and CUDA path). One semantics, one set of tests. The value is the backend's name,
    for the tests that call a backend's functions themselves."""
    choose_path(request.param)
    return request.param
