"""ROS (ENU / FLU) to PX4 (NED / FRD) conversion, setpoint masks and PX4 custom modes.

Pure functions and numbers (PX4's MAVLink rules, docs/mavlink_bridge.md), no pymavlink import,
so they can be tested on their own; a test checks every constant against pymavlink's generated
enums.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# MAV_FRAME: PX4 accepts only these two for SET_POSITION_TARGET_LOCAL_NED; others are dropped.
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_NED = 8

# POSITION_TARGET_TYPEMASK bits (a set bit means "ignore this field").
IGNORE_X, IGNORE_Y, IGNORE_Z = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048
# Velocity + yaw rate: position, acceleration and yaw ignored (what MAVROS sends for cmd_vel).
TYPE_MASK_VELOCITY_YAW_RATE = (
    IGNORE_X | IGNORE_Y | IGNORE_Z | IGNORE_AX | IGNORE_AY | IGNORE_AZ | IGNORE_YAW
)
assert TYPE_MASK_VELOCITY_YAW_RATE == 1479  # 0x05C7: velocity + yaw rate, what MAVROS sends

# Companion identity and the commands the bridge sends.
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_COMP_ID_AUTOPILOT1 = 1  # PX4's flight controller component, the setpoints' target
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400

# MAV_RESULT values the bridge distinguishes.
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_IN_PROGRESS = 5
MAV_RESULT_NAMES = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY",
}

# PX4 custom modes (px4_custom_mode.h): main mode and, for AUTO, the sub mode.
PX4_MAIN_MODES = {
    1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
    7: "STABILIZED", 8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION",
}
PX4_AUTO_SUB_MODES = {
    1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
    8: "FOLLOW_TARGET", 9: "PRECLAND", 10: "VTOL_TAKEOFF",
}
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_AUTO = 4
PX4_SUB_AUTO_LOITER = 3


@dataclass(frozen=True)
class Px4Mode:
    """A PX4 flight mode as packed in HEARTBEAT.custom_mode: main << 16 | sub << 24."""

    main: int
    sub: int = 0

    @classmethod
    def decode(cls, custom_mode: int) -> Px4Mode:
        return cls(main=(custom_mode >> 16) & 0xFF, sub=(custom_mode >> 24) & 0xFF)

    def encode(self) -> int:
        return (self.main & 0xFF) << 16 | (self.sub & 0xFF) << 24

    @property
    def name(self) -> str:
        main = PX4_MAIN_MODES.get(self.main, f"MAIN{self.main}")
        if self.main == PX4_MAIN_AUTO:
            return f"{main}.{PX4_AUTO_SUB_MODES.get(self.sub, f'SUB{self.sub}')}"
        return main

    @property
    def is_offboard(self) -> bool:
        return self.main == PX4_MAIN_OFFBOARD


OFFBOARD = Px4Mode(PX4_MAIN_OFFBOARD)
HOLD = Px4Mode(PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)
POSCTL = Px4Mode(3)
assert OFFBOARD.encode() == 0x00060000


def set_mode_params(mode: Px4Mode) -> tuple[float, float, float]:
    """COMMAND_LONG DO_SET_MODE param1..3: custom-mode flag, PX4 main mode, PX4 sub mode."""
    return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode.main), float(mode.sub)


@dataclass(frozen=True)
class VelocityCommand:
    """A velocity command in ROS conventions (REP 103).

    ``body`` False: world frame, ENU (x east, y north, z up), yaw rate about up.
    ``body`` True: body frame, FLU (x forward, y left, z up), yaw rate about up.
    """

    vx: float
    vy: float
    vz: float
    yaw_rate: float
    body: bool = False

    def is_finite(self) -> bool:
        return all(math.isfinite(v) for v in (self.vx, self.vy, self.vz, self.yaw_rate))


ZERO_WORLD = VelocityCommand(0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Setpoint:
    """The fields of one SET_POSITION_TARGET_LOCAL_NED velocity setpoint (PX4 conventions)."""

    frame: int
    vx: float
    vy: float
    vz: float
    yaw_rate: float
    type_mask: int = TYPE_MASK_VELOCITY_YAW_RATE


def enu_to_ned(x: float, y: float, z: float) -> tuple[float, float, float]:
    """ENU vector -> NED vector: (north, east, down) = (y, x, -z)."""
    return y, x, -z


def flu_to_frd(x: float, y: float, z: float) -> tuple[float, float, float]:
    """FLU vector -> FRD vector: (x, -y, -z)."""
    return x, -y, -z


def to_setpoint(cmd: VelocityCommand) -> Setpoint:
    """The PX4 setpoint for ``cmd``; both conversions flip the yaw-rate sign (up vs down axis)."""
    if cmd.body:
        vx, vy, vz = flu_to_frd(cmd.vx, cmd.vy, cmd.vz)
        return Setpoint(MAV_FRAME_BODY_NED, vx, vy, vz, -cmd.yaw_rate)
    vx, vy, vz = enu_to_ned(cmd.vx, cmd.vy, cmd.vz)
    return Setpoint(MAV_FRAME_LOCAL_NED, vx, vy, vz, -cmd.yaw_rate)


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about the vertical axis) of a unit quaternion, radians."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
