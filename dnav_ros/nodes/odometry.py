"""Velocity and acceleration from odometry poses (ROS-free, unit-tested with plain numbers).

FAST-LIO fills the pose of nav_msgs/Odometry but never the twist (REFERENCE.md sec. 5), so the
state vector's v and a (eq. 8) come from differentiating positions through first-order low-pass
filters. A twist is used instead only once one has been seen that is really filled: an all-zero
twist is what an estimator that does not fill it sends, whereas a real one is never exactly zero
in flight (after the first non-zero twist, zeros are trusted as a real hover).
"""

from __future__ import annotations

import numpy as np


class MotionEstimator:
    """World-frame velocity and acceleration of the UAV from timestamped positions."""

    def __init__(self, velocity_tau: float, accel_tau: float, max_gap: float) -> None:
        """``*_tau``: low-pass time constants (s); ``max_gap``: a longer silence (or a stamp
        going back) restarts the estimate, as differencing across it would be meaningless."""
        self.velocity_tau = velocity_tau
        self.accel_tau = accel_tau
        self.max_gap = max_gap
        self.twist_seen = False
        self.reset()

    def reset(self) -> None:
        self.stamp: float | None = None
        self.position = np.zeros(3)
        self.velocity = np.zeros(3)
        self.acceleration = np.zeros(3)

    def update(self, stamp: float, position: np.ndarray, twist: np.ndarray | None = None) -> None:
        """Add one sample; ``twist`` is the world-frame linear velocity if the message has one."""
        position = np.asarray(position, np.float64)
        if twist is not None and np.any(twist != 0.0):
            self.twist_seen = True
        measured = np.asarray(twist, np.float64) if twist is not None and self.twist_seen else None
        if self.stamp is None or not 0.0 <= stamp - self.stamp <= self.max_gap:
            if self.stamp is not None and stamp == self.stamp:
                return  # a duplicate: nothing new to difference
            self.reset()
            self.stamp, self.position = stamp, position
            if measured is not None:
                self.velocity = measured
            return
        dt = stamp - self.stamp
        if dt == 0.0:
            return
        raw_velocity = measured if measured is not None else (position - self.position) / dt
        alpha = dt / (self.velocity_tau + dt)
        velocity = self.velocity + alpha * (raw_velocity - self.velocity)
        beta = dt / (self.accel_tau + dt)
        self.acceleration = self.acceleration + beta * (
            (velocity - self.velocity) / dt - self.acceleration
        )
        self.velocity = velocity
        self.stamp, self.position = stamp, position
