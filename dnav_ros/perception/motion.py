"""Velocity and acceleration of eq. 8's state, estimated from odometry positions (batched).

FAST-LIO fills the pose of nav_msgs/Odometry but never the twist (docs/architecture.md), so v and
a come from differentiating positions through first-order low-pass filters. The simulator runs
the same estimator on its odometry, so a policy is trained on the lag and noise of the estimate
it gets onboard rather than on the true velocity: trained on the truth, the shipped model left
the arena twice as often when fed this estimate (empty arena, 50 held-out episodes: 32 % against
16 %). The time constants travel with the model (PerceptionConfig.velocity_tau, accel_tau).

A twist is used instead of the position difference only once one has been seen that is really
filled: an all-zero twist is what an estimator that does not fill it sends, whereas a real one
is never exactly zero in flight (after the first non-zero twist, zeros are trusted as a hover).
"""

from __future__ import annotations

import numpy as np


class MotionEstimator:
    """World-frame velocity and acceleration of B vehicles from timestamped positions."""

    def __init__(
        self, velocity_tau: float, accel_tau: float, max_gap: float, batch_size: int = 1
    ) -> None:
        """``*_tau``: low-pass time constants (s); ``max_gap``: a longer silence (or a stamp
        going back) restarts an estimate, as differencing across it would be meaningless."""
        self.velocity_tau = velocity_tau
        self.accel_tau = accel_tau
        self.max_gap = max_gap
        self.stamp = np.full(batch_size, np.nan)  # NaN: no sample yet
        self.position = np.zeros((batch_size, 3))
        self.velocity = np.zeros((batch_size, 3))
        self.acceleration = np.zeros((batch_size, 3))
        self.twist_seen = np.zeros(batch_size, bool)

    def reset(self, envs: np.ndarray | None = None) -> None:
        """Forget the estimates of the vehicles in bool mask ``envs`` (default: all); the
        twist-seen flag stays, as it describes the odometry source."""
        envs = slice(None) if envs is None else envs
        self.stamp[envs] = np.nan
        self.velocity[envs] = 0.0
        self.acceleration[envs] = 0.0

    def update(
        self, stamp: np.ndarray | float, position: np.ndarray, twist: np.ndarray | None = None
    ) -> None:
        """One sample per vehicle: ``stamp`` [B] (s), ``position`` [B,3], ``twist`` [B,3]
        world-frame linear velocity where the messages carry one. A repeated stamp is a
        duplicate and ignored."""
        stamp = np.broadcast_to(np.asarray(stamp, np.float64), self.stamp.shape)
        position = np.asarray(position, np.float64).reshape(self.position.shape)
        dt = stamp - self.stamp
        restart = ~(dt >= 0.0) | (dt > self.max_gap)  # also where there is no sample yet (NaN)
        step = (dt > 0.0) & ~restart
        safe_dt = np.where(step, dt, 1.0)[:, None]
        raw = (position - self.position) / safe_dt
        if twist is not None:
            twist = np.asarray(twist, np.float64).reshape(self.velocity.shape)
            self.twist_seen |= (twist != 0.0).any(-1)
            raw = np.where(self.twist_seen[:, None], twist, raw)
        # Restarted estimates begin at rest, or at the measured twist.
        start = np.where(self.twist_seen[:, None], raw, 0.0) if twist is not None else 0.0
        alpha = safe_dt / (self.velocity_tau + safe_dt)
        velocity = self.velocity + alpha * (raw - self.velocity)
        beta = safe_dt / (self.accel_tau + safe_dt)
        acceleration = self.acceleration + beta * (
            (velocity - self.velocity) / safe_dt - self.acceleration
        )
        self.velocity = np.where(step[:, None], velocity,
                                 np.where(restart[:, None], start, self.velocity))
        self.acceleration = np.where(step[:, None], acceleration,
                                     np.where(restart[:, None], 0.0, self.acceleration))
        moved = step | restart
        self.stamp = np.where(moved, stamp, self.stamp)
        self.position = np.where(moved[:, None], position, self.position)
