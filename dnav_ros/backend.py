"""Which implementation runs the perception's and the simulator's per-tick work: chosen once.

Two implementations of one interface, with the same function names on each:
:mod:`dnav_ros.perception.backends` and :mod:`dnav_ros.sim.backends`, each with a ``numba``
and a ``torch`` module. ``"numba"``: the compiled kernels (:mod:`dnav_ros.perception.kernels`,
:mod:`dnav_ros.sim.kernels`), the CPU default -- a few passes over the points and a handful of
calls per tick instead of ~200 dispatches of small torch ops. ``"torch"``: the tensor ops, the
reference the tests hold the kernels to, and the CUDA path.

A :class:`~dnav_ros.perception.history.ScanHistory`, a :class:`~dnav_ros.sim.env.NavEnv` (its
vehicle and rewards) and the navigator choose here when they are built, from their device, and
keep the chosen modules; nothing decides per call. The one override, for comparisons and
tests: the constructors' ``backend`` argument, or ``DNAV_BACKEND=numba|torch`` in the
environment.
"""

from __future__ import annotations

import os

import torch

BACKENDS = ("numba", "torch")
OVERRIDE = "DNAV_BACKEND"


def choose(device: torch.device | str, requested: str | None = None) -> str:
    """The backend for work on ``device``: ``requested``, else ``$DNAV_BACKEND``, else numba
    on the CPU and torch anywhere else."""
    device = torch.device(device)
    name = requested or os.environ.get(OVERRIDE) or ("numba" if device.type == "cpu" else "torch")
    if name not in BACKENDS:
        raise ValueError(f"backend {name!r}: expected one of {BACKENDS}")
    if name == "numba" and device.type != "cpu":
        raise ValueError(f"the numba backend runs on CPU tensors, not on {device}")
    return name
