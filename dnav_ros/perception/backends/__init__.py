"""The perception's two implementations of one interface (see :mod:`dnav_ros.backend`).

Each backend module (``numba``, ``torch``) defines the same functions with the same arguments:
the per-tick work a :class:`~dnav_ros.perception.history.ScanHistory` and its callers hand to
whichever implementation they were built with.

- ``store(history, points_body, valid, rotation, take, fill)``: eq. 2's levelled scans written
  into the history's ring slots (the head slot of each env in ``take``, every slot of each env
  in ``fill``);
- ``level_one(points_body, valid, rotation, keep_radius)``: one scan's kept levelled points;
- ``observe(cfg, history, position, velocity, acceleration, target, target_is_final)``:
  eqs. 2-8 for one tick (:func:`~dnav_ros.perception.observation.observe`);
- ``scan_depth(cfg, points_body, valid, rotation, scan_position, position, target)``: one
  scan's D_t seen from the current pose;
- ``action_to_velocity(action, psi0, max_speed)``, ``quaternion_to_matrix(q_xyzw)``,
  ``advance_target(position, targets, n_targets, active, threshold)``.
"""

from __future__ import annotations

import importlib
from types import ModuleType


def get(name: str) -> ModuleType:
    """The backend module ``name`` (one of :data:`dnav_ros.backend.BACKENDS`, as
    :func:`dnav_ros.backend.choose` returns). Imported on first use: the torch module builds
    on the equation modules, which build on :class:`ScanHistory`, which asks for a backend."""
    return importlib.import_module(f"{__name__}.{name}")
