"""Parameters of the navigator node (``config/navigator.yaml`` repeats these defaults).

Every perception parameter -- v_max included -- comes from the model's sidecar: the network
was trained with them. What is here is how the node runs the model on a vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dnav_ros.config import documented

TICK_SOURCES = ("timer", "odom")


@dataclass(frozen=True)
class NavigatorConfig:
    """How the navigator node runs a model (``config/navigator.yaml`` repeats the defaults)."""

    model: str = documented(
        "builtin:dnav_base", "TorchScript policy: a .pt path (its .json sidecar next to it) or "
        "builtin:NAME for a model shipped in dnav_ros/models")
    rate_hz: float = documented(20.0, "Hz, control rate: one perception + policy tick per period")
    speed_cap: float = documented(
        0.0, "m/s, 0: fly at the model's v_max (its sidecar's max_speed). A lower value caps the "
        "commanded speed (the network still acts at its trained scale); above the model's v_max "
        "the node refuses to start")
    stale_timeout: float = documented(
        0.3, "s, a cloud or odometry older than this stops the vehicle (zero velocity)")
    goal_tolerance: float = documented(
        0.5, "m, the final goal counts as reached within this distance; then zero velocity")
    lidar_extrinsic: tuple[float, ...] = documented(
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), "LiDAR pose in the body frame: x, y, z (m), roll, pitch, "
        "yaw (rad); applied to clouds whose frame_id is lidar_frame")
    lidar_frame: str = documented(
        "livox_frame", "cloud frame_id meaning the LiDAR frame (lidar_extrinsic is applied)")
    body_frame: str = documented(
        "body", "cloud frame_id meaning the body frame (FAST-LIO /cloud_registered_body); a "
        "cloud in the odometry frame (FAST-LIO /cloud_registered) is taken as world-frame")
    tick_source: str = documented(
        "timer", "'timer': tick every 1/rate_hz (and at once when a cloud arrives, see "
        "tick_on_cloud); 'odom': tick on every odometry message (lock-step simulation), with the "
        "timer only as a watchdog")
    tick_on_cloud: bool = documented(
        True, "timer mode: tick as soon as a new cloud is in the history and restart the timer "
        "from there, so a cloud waits for perception only, not for the timer phase")
    pose_wait: float = documented(
        0.1, "s, how long a cloud waits for odometry with its stamp before the latest pose is used")
    shield: bool = documented(
        True, "filter every command through the safety shield on the raw cloud: the policy's "
        "command unchanged when the vehicle can still stop short of every point and keeps clear "
        "of what moves, else the nearest safe velocity, else the brake (docs/shield.md). False: "
        "the pure policy")
    shield_config: str = documented(
        "", "YAML file of the shield's settings (ShieldConfig fields: the vehicle's lag tau, "
        "acceleration limit max_accel, command latency hold, clearance margin, ...); empty: the "
        "defaults, which are the simulator's vehicle. Its speed is the node's speed limit")
    threads: int = documented(1, "torch intra-op threads for perception and policy")
    warn_period: float = documented(2.0, "s, minimum period of repeated warnings")

    def __post_init__(self) -> None:
        checks = {
            "rate_hz": self.rate_hz > 0,
            "speed_cap": self.speed_cap >= 0,
            "stale_timeout": self.stale_timeout > 0,
            "goal_tolerance": self.goal_tolerance > 0,
            "lidar_extrinsic": len(self.lidar_extrinsic) == 6
            and all(math.isfinite(v) for v in self.lidar_extrinsic),
            "tick_source": self.tick_source in TICK_SOURCES,
            "pose_wait": self.pose_wait >= 0,
            "threads": self.threads >= 1,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"NavigatorConfig: invalid {bad} in {self}")

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz
