"""The console entry points' shared lifecycle: init, build the node, spin, clean shutdown."""

from __future__ import annotations

import contextlib
import ctypes
import faulthandler
import logging
import os
import signal
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

# s: the longest the executor waits before it looks at the context again.
WAKE_PERIOD = 0.1


def spin(node: Node, until: Callable[[], bool] = lambda: False) -> None:
    """Run ``node``'s callbacks until the context shuts down (SIGINT, SIGTERM, a launch
    shutdown) or ``until()`` is true.

    The executor never waits longer than :data:`WAKE_PERIOD`, so stopping does not depend on
    something waking its wait set: ``rclpy.spin`` waits without a timeout, and with
    ``use_sim_time`` after a bag's ``/clock`` has stopped nothing does -- the node's timers run
    on the stopped clock, and the shutdown's wake-up can land before the context reads as shut
    down, so the executor goes back to waiting for good (a replayed node ignoring SIGTERM).
    """
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        while node.context.ok() and not until():
            executor.spin_once(timeout_sec=WAKE_PERIOD)
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=0.0)


def run_node(
    name: str,
    factory: Callable[[], Node],
    args: Sequence[str] | None = None,
    spin: Callable[[Node], None] = spin,
) -> None:
    """Run one node until Ctrl-C, a launch shutdown, or ``spin`` returning.

    A configuration problem at start-up (a missing model, a sidecar or parameter mismatch, an
    invalid value: FileNotFoundError or ValueError and its ConfigError/ModelMismatchError
    subclasses) is one fatal log line and exit status 1, not a traceback. Ctrl-C and
    ``ros2 launch`` stopping us are normal exits; the node is destroyed and rclpy shut down
    whichever way ``spin`` ends.
    """
    # `kill -USR1 <pid>` prints every thread's Python stack to stderr: where a node that does
    # not stop, or stops responding, is stuck.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    # SIGTERM as Ctrl-C. rclpy shuts the context down on either, and passes the signal on to
    # the Python handler it finds installed: only SIGINT has one by default, which raises in
    # this thread. Without one for SIGTERM, a node asked to stop while it is still starting
    # (the navigator's warm-up compiles for half a minute on a cold cache) stops only once
    # start-up is over, long after a supervisor has given up on it.
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    rclpy.init(args=args)  # its own errors (bad arguments) are not a stop: outside the try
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
    except _rclpy.RCLError:
        # Ctrl-C shuts the context down from rclpy's signal handler; if that lands while the
        # executor builds its wait set, spin raises this instead of ExternalShutdownException
        # (seen once in ~300 starts). Only an error while the context is still up is one.
        if rclpy.ok():
            raise
    finally:
        # rclpy's Ctrl-C handler shuts the context down and then raises KeyboardInterrupt in
        # this thread: spin may already have returned on the shut-down context, so the
        # exception can land here, and must not turn a clean stop into a traceback.
        with contextlib.suppress(KeyboardInterrupt):
            if node is not None:
                node.destroy_node()
        with contextlib.suppress(KeyboardInterrupt):
            try:
                rclpy.try_shutdown()
            except _rclpy.RCLError:
                # rclpy's signal thread shutting the context down at the same moment.
                if rclpy.ok():
                    raise


def node_main(
    name: str,
    factory: Callable[[], Node],
    args: Sequence[str] | None = None,
    spin: Callable[[Node], None] = spin,
) -> NoReturn:
    """A console entry point's whole life: :func:`run_node`, then :func:`exit_process`."""
    # A stop signal can also land between run_node's clean-up steps or just after them.
    with contextlib.suppress(KeyboardInterrupt):
        run_node(name, factory, args, spin)
    exit_process(0)


def exit_process(status: int) -> NoReturn:
    """End the process of a node that has stopped, without the interpreter's finalisation.

    By now run_node has destroyed the node and shut rclpy down: DDS participants closed,
    shared-memory segments released, the MAVLink link stopped. What the interpreter would still
    do is tear down torch, numba and rclpy module by module, which takes seconds on a loaded
    machine (docs/performance.md), where exiting without it takes a tenth of one. A supervisor
    (``ros2 launch``) sends SIGKILL to a node that takes too long to exit after SIGTERM. Only
    the stdio and logging buffers are left to flush: Python's, and the C library's that rcutils
    writes the console log through (``os._exit`` skips ``exit()``'s flush).
    """
    # Stopping already: a second Ctrl-C or SIGTERM (a supervisor escalating) must not raise
    # in the middle of the flush below.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:  # None: started without that file descriptor
            with contextlib.suppress(OSError, ValueError):  # closed or broken: nothing to save
                stream.flush()
    ctypes.CDLL(None).fflush(None)
    os._exit(status)
