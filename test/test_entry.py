"""run_node: Ctrl-C racing the executor is a clean exit; a real rcl error is not."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from dnav_ros.nodes.entry import run_node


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
