"""Frame conversions, setpoint masks, PX4 mode packing, clamps, geofence and the bridge config."""

from __future__ import annotations

import dataclasses
import math

import pytest
import yaml

from dnav_ros.config import from_dict, to_dict
from dnav_ros.mavlink import frames
from dnav_ros.mavlink.config import BridgeConfig
from dnav_ros.mavlink.frames import Px4Mode, VelocityCommand
from dnav_ros.mavlink.limits import apply_geofence, clamp_command
from dnav_ros.mavlink.link import mavutil

REPO_YAML = "config/mavlink_bridge.yaml"
M = mavutil.mavlink


def test_constants_match_pymavlink() -> None:
    """frames.py hard-codes MAVLink numbers so it needs no pymavlink; they must agree with it."""
    assert frames.MAV_FRAME_LOCAL_NED == M.MAV_FRAME_LOCAL_NED
    assert frames.MAV_FRAME_BODY_NED == M.MAV_FRAME_BODY_NED
    assert frames.MAV_TYPE_ONBOARD_CONTROLLER == M.MAV_TYPE_ONBOARD_CONTROLLER
    assert frames.MAV_AUTOPILOT_INVALID == M.MAV_AUTOPILOT_INVALID
    assert frames.MAV_AUTOPILOT_PX4 == M.MAV_AUTOPILOT_PX4
    assert frames.MAV_COMP_ID_ONBOARD_COMPUTER == M.MAV_COMP_ID_ONBOARD_COMPUTER
    assert frames.MAV_COMP_ID_AUTOPILOT1 == M.MAV_COMP_ID_AUTOPILOT1
    assert frames.MAV_CMD_DO_SET_MODE == M.MAV_CMD_DO_SET_MODE
    assert frames.MAV_CMD_COMPONENT_ARM_DISARM == M.MAV_CMD_COMPONENT_ARM_DISARM
    assert frames.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED == M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert frames.MAV_MODE_FLAG_SAFETY_ARMED == M.MAV_MODE_FLAG_SAFETY_ARMED
    for value, name in frames.MAV_RESULT_NAMES.items():
        assert getattr(M, f"MAV_RESULT_{name}") == value
    assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "2.0"


def test_type_mask_is_velocity_plus_yaw_rate() -> None:
    ignore = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
              | M.POSITION_TARGET_TYPEMASK_Z_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
              | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
              | M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)
    assert frames.TYPE_MASK_VELOCITY_YAW_RATE == ignore == 1479 == 0x05C7
    mask = frames.TYPE_MASK_VELOCITY_YAW_RATE
    for used in (frames.IGNORE_VX, frames.IGNORE_VY, frames.IGNORE_VZ, frames.IGNORE_YAW_RATE):
        assert not mask & used


def test_enu_to_ned_and_flu_to_frd() -> None:
    assert frames.enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert frames.flu_to_frd(1.0, 2.0, 3.0) == (1.0, -2.0, -3.0)


def test_to_setpoint_world_and_body() -> None:
    world = frames.to_setpoint(VelocityCommand(1.0, 2.0, 0.5, 0.3))
    assert (world.frame, world.vx, world.vy, world.vz, world.yaw_rate) == (
        frames.MAV_FRAME_LOCAL_NED, 2.0, 1.0, -0.5, -0.3)
    body = frames.to_setpoint(VelocityCommand(1.0, 2.0, 0.5, 0.3, body=True))
    assert (body.frame, body.vx, body.vy, body.vz, body.yaw_rate) == (
        frames.MAV_FRAME_BODY_NED, 1.0, -2.0, -0.5, -0.3)
    assert world.type_mask == body.type_mask == 1479


def test_px4_custom_mode_packing() -> None:
    assert frames.OFFBOARD.encode() == 0x00060000
    assert frames.HOLD.encode() == 4 << 16 | 3 << 24
    assert Px4Mode.decode(0x00060000) == frames.OFFBOARD and frames.OFFBOARD.is_offboard
    assert Px4Mode.decode(frames.HOLD.encode()).name == "AUTO.LOITER"
    assert Px4Mode.decode(3 << 16).name == "POSCTL"
    assert Px4Mode(4, 99).name == "AUTO.SUB99" and Px4Mode(42).name == "MAIN42"
    for main in range(1, 11):
        for sub in range(0, 11):
            assert Px4Mode.decode(Px4Mode(main, sub).encode()) == Px4Mode(main, sub)
    assert frames.set_mode_params(frames.OFFBOARD) == (1.0, 6.0, 0.0)
    assert frames.set_mode_params(frames.HOLD) == (1.0, 4.0, 3.0)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, math.pi / 2])
def test_yaw_from_quaternion(yaw: float) -> None:
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    assert frames.yaw_from_quaternion(*q) == pytest.approx(yaw)


@pytest.mark.parametrize("vx,vy", [(10.0, 0.0), (3.0, 4.0), (-300.0, 1000.0), (-1000.0, -1.0)])
def test_horizontal_clamp_keeps_direction(vx: float, vy: float) -> None:
    cfg = BridgeConfig()
    out, clamped = clamp_command(VelocityCommand(vx, vy, 0.0, 0.0), cfg)
    assert clamped
    assert math.hypot(out.vx, out.vy) == pytest.approx(cfg.max_horizontal_speed)
    assert math.atan2(out.vy, out.vx) == pytest.approx(math.atan2(vy, vx))


def test_vertical_and_yaw_clamps_and_pass_through() -> None:
    cfg = BridgeConfig()
    up, _ = clamp_command(VelocityCommand(0.0, 0.0, 9.0, 9.0), cfg)
    down, _ = clamp_command(VelocityCommand(0.0, 0.0, -9.0, -9.0, body=True), cfg)
    assert (up.vz, up.yaw_rate) == (cfg.max_climb_speed, cfg.max_yaw_rate)
    assert (down.vz, down.yaw_rate, down.body) == (-cfg.max_descent_speed, -cfg.max_yaw_rate, True)
    cmd = VelocityCommand(1.0, -1.0, 0.2, 0.1)
    assert clamp_command(cmd, cfg) == (cmd, False)


def test_geofence_zeroes_only_the_outward_component() -> None:
    lo, hi = (-5.0, -5.0, 0.0), (5.0, 5.0, 3.0)
    cmd = VelocityCommand(1.0, 1.0, 1.0, 0.2)
    assert apply_geofence(cmd, (0.0, 0.0, 1.0), 0.0, lo, hi) == cmd  # inside: untouched
    at_east = apply_geofence(cmd, (5.0, 0.0, 1.0), 0.0, lo, hi)
    assert (at_east.vx, at_east.vy, at_east.vz, at_east.yaw_rate) == (0.0, 1.0, 1.0, 0.2)
    back = VelocityCommand(-1.0, 0.0, -1.0, 0.0)
    assert apply_geofence(back, (6.0, 0.0, 3.5), 0.0, lo, hi) == back  # inward always allowed
    top = apply_geofence(cmd, (0.0, 0.0, 3.0), 0.0, lo, hi)
    assert top.vz == 0.0 and top.vx == 1.0


def test_geofence_body_frame_uses_heading() -> None:
    """Facing north (yaw pi/2) at the north face, 'forward' is outward and 'left' is west."""
    lo, hi = (-5.0, -5.0, 0.0), (5.0, 5.0, 3.0)
    cmd = VelocityCommand(1.0, 1.0, 0.0, 0.0, body=True)
    out = apply_geofence(cmd, (0.0, 5.0, 1.0), math.pi / 2, lo, hi)
    assert out.body and out.vx == pytest.approx(0.0, abs=1e-12) and out.vy == pytest.approx(1.0)


@pytest.mark.parametrize("bad", [
    {"max_horizontal_speed": 0.0}, {"max_yaw_rate": math.nan}, {"cmd_timeout": 0.05},
    {"hold_timeout": 0.2}, {"offboard_min_stream_s": 0.5}, {"component_id": 0},
    {"command_retries": -1}, {"geofence_min": (60.0, 0.0, 0.0)}, {"geofence_max": (1.0, 2.0)},
])
def test_config_rejects_unsafe_values(bad: dict) -> None:
    with pytest.raises(ValueError):
        BridgeConfig(**bad)


def test_yaml_equals_dataclass_defaults() -> None:
    """The YAML is for ROS users; the dataclass is the source of truth. They must agree."""
    with open(REPO_YAML) as fh:
        params = yaml.safe_load(fh)["mavlink_bridge"]["ros__parameters"]
    assert params == to_dict(BridgeConfig())
    assert from_dict(BridgeConfig, params) == BridgeConfig()
    for name, value in params.items():  # ROS parameters are typed: 3 would not be a double
        assert type(value) is type(to_dict(BridgeConfig())[name])


def test_every_field_documented() -> None:
    for f in dataclasses.fields(BridgeConfig):
        assert len(f.metadata["doc"]) > 10, f.name
