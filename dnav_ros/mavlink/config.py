"""Bridge limits and timeouts. The defaults here are the single source of truth.

``config/mavlink_bridge.yaml`` repeats them for ROS (a test keeps the two equal) and the node
declares every field as a ROS parameter, with the ``doc`` text below as its description.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dnav_ros.config import documented

# Fixed rates, deliberately not parameters: the setpoint period enters the watchdog's timing
# guarantee (see ``cmd_timeout``) and 1 Hz is the MAVLink heartbeat convention peers expect.
SETPOINT_RATE_HZ = 20.0
SETPOINT_PERIOD_S = 1.0 / SETPOINT_RATE_HZ
HEARTBEAT_PERIOD_S = 1.0


@dataclass(frozen=True)
class BridgeConfig:
    """Everything the MAVLink bridge can be told; the defaults are safe on a real vehicle."""

    connection: str = documented(
        "udpin:0.0.0.0:14540",
        "pymavlink connection string: udpin:0.0.0.0:14540 for PX4 SITL, /dev/ttyTHS1 for a "
        "Jetson UART (needs pyserial)",
    )
    baud: int = documented(921600, "serial baud rate (ignored for UDP)")
    vehicle_system_id: int = documented(
        0, "MAVLink system id of the vehicle; 0 adopts the first PX4 heartbeat's id. "
        "The bridge always sends with the vehicle's system id")
    component_id: int = documented(
        191, "our MAVLink component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)"
    )
    body_frame_id: str = documented(
        "base_link", "cmd_vel header.frame_id meaning a body (FLU) command, sent as "
        "MAV_FRAME_BODY_NED; any other frame id is taken as the world (ENU) frame -> LOCAL_NED")
    max_horizontal_speed: float = documented(
        3.0, "m/s, limit on the norm of the horizontal velocity (direction is kept)")
    max_climb_speed: float = documented(1.0, "m/s, limit on upward velocity")
    max_descent_speed: float = documented(0.5, "m/s, limit on downward velocity")
    max_yaw_rate: float = documented(1.0, "rad/s, limit on the magnitude of the yaw rate")
    cmd_timeout: float = documented(
        0.25, "s, longest a navigator command stays in effect: a command is streamed only while it "
        "will still be younger than this when the next setpoint replaces it, else zero velocity")
    hold_timeout: float = documented(
        1.0, "s, command age after which the bridge requests Hold (AUTO.LOITER) once and latches")
    odom_timeout: float = documented(
        0.5, "s, odometry age counted as stale: blocks OFFBOARD requests and, while in OFFBOARD, "
        "requests Hold")
    link_timeout: float = documented(3.0, "s without a vehicle heartbeat before the link is 'lost'")
    request_offboard: bool = documented(
        False, "let the bridge request OFFBOARD itself (at start and after each ~/engage); "
        "if false only the pilot selects OFFBOARD")
    allow_arm: bool = documented(
        False, "let the bridge arm the vehicle after OFFBOARD is entered; if false OFFBOARD is "
        "only requested once the pilot has armed")
    offboard_min_stream_s: float = documented(
        1.0, "s of setpoint stream before OFFBOARD may be requested (PX4 needs about 1 s; >= 1)")
    mode_confirm_timeout: float = documented(
        2.5, "s after an accepted OFFBOARD request within which the heartbeat must show OFFBOARD")
    command_ack_timeout: float = documented(
        0.5, "s to wait for COMMAND_ACK before resending; also the delay before retrying a "
        "temporarily rejected command")
    command_retries: int = documented(3, "resends of a COMMAND_LONG after the first attempt")
    geofence_enabled: bool = documented(
        False, "soft geofence: at a face of the box the outward velocity component is zeroed")
    geofence_min: tuple[float, float, float] = documented(
        (-50.0, -50.0, -1.0), "m, odom-frame (ENU) lower corner x, y, z of the soft geofence box")
    geofence_max: tuple[float, float, float] = documented(
        (50.0, 50.0, 20.0), "m, odom-frame (ENU) upper corner x, y, z of the soft geofence box")

    def __post_init__(self) -> None:
        positive = ("max_horizontal_speed", "max_climb_speed", "max_descent_speed", "max_yaw_rate",
                    "odom_timeout", "link_timeout", "mode_confirm_timeout", "command_ack_timeout")
        bad = [n for n in positive if not (math.isfinite(v := getattr(self, n)) and v > 0)]
        checks = {
            # A timeout shorter than one period would zero every command.
            "cmd_timeout": self.cmd_timeout > SETPOINT_PERIOD_S,
            "hold_timeout": self.hold_timeout > self.cmd_timeout,
            "offboard_min_stream_s": self.offboard_min_stream_s >= 1.0,
            "vehicle_system_id": 0 <= self.vehicle_system_id <= 255,
            "component_id": 1 <= self.component_id <= 255,
            "command_retries": self.command_retries >= 0,
            "baud": self.baud > 0,
            "geofence_min": len(self.geofence_min) == 3 and len(self.geofence_max) == 3
            and all(lo < hi for lo, hi in zip(self.geofence_min, self.geofence_max, strict=True)),
        }
        bad += [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"BridgeConfig: invalid {bad} in {self}")

