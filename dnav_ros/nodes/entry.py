"""The console entry points' shared lifecycle: init, build the node, spin, clean shutdown."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node


def run_node(
    name: str,
    factory: Callable[[], Node],
    args: Sequence[str] | None = None,
    spin: Callable[[Node], None] = rclpy.spin,
) -> None:
    """Run one node until Ctrl-C, a launch shutdown, or ``spin`` returning.

    A configuration problem at start-up (a missing model, a sidecar or parameter mismatch, an
    invalid value: FileNotFoundError or ValueError and its ConfigError/ModelMismatchError
    subclasses) is one fatal log line and exit status 1, not a traceback. Ctrl-C and
    ``ros2 launch`` stopping us are normal exits; the node is destroyed and rclpy shut down
    whichever way ``spin`` ends.
    """
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = factory()
        except (FileNotFoundError, ValueError) as exc:
            rclpy.logging.get_logger(name).fatal(f"cannot start: {exc}")
            raise SystemExit(1) from None
        spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
