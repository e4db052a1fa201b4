"""run_node: Ctrl-C racing the executor is a clean exit; a real rcl error is not; spin stops on
a shutdown that nothing else wakes it for; SIGTERM stops a node that is still starting."""

from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from ros_helpers import REPO

from dnav_ros.nodes.entry import WAKE_PERIOD, run_node, spin


def _node() -> Node:
    return Node("entry_probe")


def _shutdown_then_fail(node: Node) -> None:
    """What rclpy's SIGINT handler and a spin caught mid-wait-set do together."""
    rclpy.shutdown()
    raise _rclpy.RCLError("failed to initialize wait set: the given context is not valid")


def _fail(node: Node) -> None:
    raise _rclpy.RCLError("a genuine failure")


def test_an_rcl_error_after_the_shutdown_is_a_clean_exit() -> None:
    run_node("entry_probe", _node, [], spin=_shutdown_then_fail)
    assert not rclpy.ok()


def test_an_rcl_error_while_running_propagates() -> None:
    with pytest.raises(_rclpy.RCLError, match="genuine"):
        run_node("entry_probe", _node, [], spin=_fail)
    assert not rclpy.ok()  # shut down all the same


def test_spin_stops_when_the_context_shuts_down_and_nothing_wakes_it() -> None:
    """The replay case: a timer on a sim clock that no /clock drives never fires, and the
    shutdown reaches rcl without the executor's wake-up (what a lost wake-up looks like).
    ``rclpy.spin`` waits forever there; ``spin`` notices within its wake period."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node("entry_probe", context=context,
                parameter_overrides=[rclpy.parameter.Parameter("use_sim_time", value=True)])
    node.create_timer(0.01, lambda: None)
    done = threading.Event()

    def run() -> None:
        with contextlib.suppress(ExternalShutdownException):  # run_node's normal stop
            spin(node)
        done.set()

    threading.Thread(target=run, daemon=True).start()
    time.sleep(0.3)
    assert not done.is_set()  # the timer is on the stopped clock: nothing ran, nothing ended
    started = time.monotonic()
    context.handle.shutdown()  # rcl only: no on_shutdown callbacks, no guard condition
    assert done.wait(2.0), "spin did not return after the context shut down"
    assert time.monotonic() - started < 3 * WAKE_PERIOD
    node.destroy_node()


class _LateInterrupt(Node):
    """A node whose clean-up is hit by the KeyboardInterrupt of a Ctrl-C that arrives after
    the context shut down (rclpy's handler does both, in that order)."""

    def __init__(self) -> None:
        super().__init__("entry_probe")
        self.interrupted = False

    def destroy_node(self) -> None:
        if not self.interrupted:
            self.interrupted = True
            raise KeyboardInterrupt
        super().destroy_node()


def test_a_ctrl_c_landing_in_the_clean_up_is_still_a_clean_exit() -> None:
    nodes = []

    def factory() -> Node:
        nodes.append(_LateInterrupt())
        return nodes[-1]

    run_node("entry_probe", factory, [], spin=lambda node: rclpy.shutdown())
    assert nodes[0].interrupted and not rclpy.ok()


# A node whose start-up stays busy in Python for a minute, as numba's compiler keeps the
# navigator's warm-up on a cold cache.
SLOW_START = """
import time
from rclpy.node import Node
from dnav_ros.nodes.entry import node_main

def factory():
    node = Node("slow_start_probe")
    print("starting", flush=True)
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        sum(range(1000))
    return node

node_main("slow_start_probe", factory, [])
"""


def test_sigterm_stops_a_node_that_is_still_starting() -> None:
    proc = subprocess.Popen([sys.executable, "-c", SLOW_START], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        ready, _, _ = select.select([proc.stdout], [], [], 60.0)
        assert ready and proc.stdout.readline().strip() == "starting"
        time.sleep(0.5)
        started = time.monotonic()
        proc.terminate()
        proc.wait(10.0)
        took = time.monotonic() - started
    finally:
        proc.kill()
        out = proc.communicate()[0]
    assert proc.returncode == 0 and took < 2.0, (proc.returncode, took, out[-2000:])
