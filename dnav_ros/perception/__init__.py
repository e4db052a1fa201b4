"""Dual-resolution spatio-temporal perception (Sec. III.C-E); no ROS. The equations in torch,
and two backends for the per-tick work (:mod:`dnav_ros.perception.backends`): numba kernels on
the CPU, the torch ops elsewhere (same semantics, tested against each other).

One implementation, batched over environments: training runs it on B simulated envs, the
navigator on a batch of one.
"""

from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.frames import euler_to_matrix, quaternion_to_matrix, rotate_z
from dnav_ros.perception.history import ScanHistory
from dnav_ros.perception.motion import MotionEstimator
from dnav_ros.perception.observation import (
    Observation,
    action_to_velocity,
    observe,
    velocity_to_action,
)
from dnav_ros.perception.waygoal import advance_target, way_goal_state

__all__ = [
    "MotionEstimator",
    "Observation",
    "PerceptionConfig",
    "ScanHistory",
    "action_to_velocity",
    "advance_target",
    "euler_to_matrix",
    "observe",
    "quaternion_to_matrix",
    "rotate_z",
    "velocity_to_action",
    "way_goal_state",
]
