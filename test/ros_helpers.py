"""Shared pieces of the node tests: the model under test, a private rclpy context, waiting.

Waiting is always on a condition with a deadline (spin the executor until it holds), never a
fixed sleep: DDS discovery takes anywhere from milliseconds to ~3 s.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import pytest
import rclpy
import torch
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from dnav_ros.perception import PerceptionConfig
from dnav_ros.policy import DNavNetwork, NetworkConfig, export_policy, resolve_model

REPO = Path(__file__).resolve().parents[1]
# The model the closed-loop and replay tests fly. The shipped base model once it exists; until
# then an untrained network of the default architecture (plumbing only: it will not reach goals).
SHIPPED_MODEL = "builtin:dnav_base"
# Deep receive queues for test sinks, sensor-like and reliable: a Python callback that stalls for
# a moment on a loaded machine must not lose what a faster-than-real-time sender sent meanwhile.
DEEP_SENSOR = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
DEEP_RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """The navigator runs torch on one thread (its ``threads`` default); two threads on this
    shared 2-core machine are ~50x slower per tick, not faster."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def model_under_test(folder: Path) -> str:
    """SHIPPED_MODEL if it is shipped, else an untrained export written into ``folder``."""
    try:
        resolve_model(SHIPPED_MODEL)
        return SHIPPED_MODEL
    except FileNotFoundError:
        return untrained_model(folder)


def untrained_model(folder: Path, max_speed: float = 3.0, seed: int = 0) -> str:
    path = folder / f"untrained_v{max_speed:g}_s{seed}.pt"
    if not path.exists():
        pcfg, ncfg = PerceptionConfig(max_speed=max_speed), NetworkConfig()
        torch.manual_seed(seed)
        export_policy(DNavNetwork(pcfg, ncfg), pcfg, ncfg, path, onnx=False)
    return str(path)


class RosHarness:
    """A private rclpy context with one executor; nodes added to it spin together."""

    def __init__(self, domain_id: int | None = None) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes: list[Node] = []

    def node(self, name: str, **kwargs: Any) -> Node:
        node = Node(name, context=self.context, **kwargs)
        return self.add(node)

    def add(self, node: Node) -> Node:
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, condition: Callable[[], bool], timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def close(self) -> None:
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)

    def __enter__(self) -> RosHarness:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def own_domain(offset: int) -> int:
    """A DDS domain of its own for one test module (this run's domain + offset): endpoints of
    nodes that other modules destroyed a moment ago can linger in discovery and be counted as
    matched, which breaks "wait until matched"."""
    return (int(os.environ["ROS_DOMAIN_ID"]) + offset) % 232


def stop_process(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """SIGTERM and wait; a node still running after ``timeout`` first prints its threads'
    stacks (SIGUSR1, nodes/entry.py) into the test's output, is killed, and fails the test."""
    proc.terminate()
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGUSR1)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(2.0)  # time to write the stacks; it does not exit on SIGUSR1
        proc.kill()
        proc.wait()
        raise


def dnav_process(args: Sequence[str], domain_id: int | None = None, **kwargs: Any
                 ) -> subprocess.Popen:
    """``dnav ARGS`` in a child process with this test run's DDS isolation and domain."""
    env = dict(os.environ)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return subprocess.Popen(
        [sys.executable, "-m", "dnav_ros.cli", *args], env=env, cwd=REPO, **kwargs
    )
