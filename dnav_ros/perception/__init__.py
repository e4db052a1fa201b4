"""Dual-resolution spatio-temporal perception (Sec. III.C-E): torch, and numba kernels for
the same steps on CPU (same semantics, tested against each other); no ROS.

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
    scan_depth,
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
    "scan_depth",
    "way_goal_state",
]
