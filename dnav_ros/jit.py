"""What every numba kernel of the package shares: JIT options, the threading layer, launches.

Importing this module before any kernel module is what sets the threading layer: numba's
OpenMP pool and torch's (a separate libgomp) spin-wait against each other when kernels and
tensor ops alternate, as they do every tick (the test suite ran 5x slower), while the workqueue
layer's threads sleep between launches. ``NUMBA_THREADING_LAYER`` in the environment wins.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numba as nb

if "NUMBA_THREADING_LAYER" not in os.environ:
    nb.config.THREADING_LAYER = "workqueue"  # before the first parallel launch

# Cached on disk (seconds of compilation once, not per process); nogil so that simulator workers
# and ROS callbacks overlap. fastmath without "nnan"/"ninf": the kernels use inf as "no hit",
# "no ceiling", an empty sample slot or a bin already taken.
JIT = {"cache": True, "nogil": True, "fastmath": {"nsz", "arcp", "contract", "afn", "reassoc"}}
# Kernels that must round as numpy does, draw for draw (the episode layouts), or that need no
# float reordering (the route search): no fastmath.
EXACT = {"cache": True, "nogil": True}
# Small per-ray / per-primitive helpers, inlined at numba's IR level rather than left to LLVM,
# which left the ray casts measurably slower (docs/simulator.md).
INLINE = {"inline": "always", **JIT}

PARALLEL_MIN = 8  # below this many items a parallel launch costs more than it saves


def launch(
    serial_kernel: Callable[..., None], parallel_kernel: Callable[..., None], items: int,
    args: tuple,
) -> None:
    """Run ``serial_kernel(lo, hi, *args)`` over items 0 .. items - 1 (frames, envs) in the
    calling thread for small batches (the onboard B = 1) or a single numba thread (each
    simulator worker), else ``parallel_kernel(chunks, *args)``: one chunk of items per thread.
    The serial call also skips the parallel launch's code path, measurably slower even on one
    thread."""
    if items < PARALLEL_MIN or nb.get_num_threads() == 1:
        serial_kernel(0, items, *args)
    else:
        parallel_kernel(min(nb.get_num_threads(), items), *args)
