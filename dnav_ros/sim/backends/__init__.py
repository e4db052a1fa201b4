"""The simulator's two implementations of one interface (see :mod:`dnav_ros.backend`).

Each backend module (``numba``, ``torch``) defines the same functions with the same arguments:

- ``vehicle_step(cfg, tau, max_accel, drag, position, velocity, yaw, command, yaw_target,
  dt)``: the vehicle's new (position, velocity, acceleration, yaw, rotation), fresh tensors
  (:func:`~dnav_ros.sim.vehicle.kinematics`);
- the reward terms of :mod:`dnav_ros.sim.rewards` that run every step: ``progress(cfg,
  velocity, position, target)``, ``depth_terms(cfg, depth, sensing_radius)`` and
  ``smoothness(cfg, command, command_1, command_2, accel, accel_1)``.
"""

from __future__ import annotations

import importlib
from types import ModuleType


def get(name: str) -> ModuleType:
    """The backend module ``name`` (one of :data:`dnav_ros.backend.BACKENDS`). Imported on
    first use, as :func:`dnav_ros.perception.backends.get` is."""
    return importlib.import_module(f"{__name__}.{name}")
