"""Companion-side limits on velocity commands.

PX4 does not bounds-check velocity setpoints well (a -1000 m/s setpoint has crashed a vehicle),
so every command is bounded here before it can reach the wire. Horizontal speed is clamped by
the vector norm so the direction the navigator chose is kept; clamping each axis separately
would turn the vehicle towards the diagonal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from dnav_ros.mavlink.config import BridgeConfig
from dnav_ros.mavlink.frames import VelocityCommand


def clamp_command(cmd: VelocityCommand, cfg: BridgeConfig) -> tuple[VelocityCommand, bool]:
    """``cmd`` bounded by the configured limits, and whether any limit was active.

    The caller must have rejected non-finite commands (a NaN compares false to every bound).
    """
    vx, vy = cmd.vx, cmd.vy
    horizontal = math.hypot(vx, vy)
    if horizontal > cfg.max_horizontal_speed:
        scale = cfg.max_horizontal_speed / horizontal
        vx, vy = vx * scale, vy * scale
    vz = min(max(cmd.vz, -cfg.max_descent_speed), cfg.max_climb_speed)
    yaw_rate = min(max(cmd.yaw_rate, -cfg.max_yaw_rate), cfg.max_yaw_rate)
    out = VelocityCommand(vx, vy, vz, yaw_rate, cmd.body)
    return out, (horizontal > cfg.max_horizontal_speed or vz != cmd.vz or yaw_rate != cmd.yaw_rate)


def apply_geofence(
    cmd: VelocityCommand,
    position: Sequence[float],
    yaw: float,
    box_min: Sequence[float],
    box_max: Sequence[float],
) -> VelocityCommand:
    """Zero each velocity component that points out of the box at (or beyond) one of its faces.

    ``position`` and the box are in the odom (ENU) frame; ``yaw`` is the vehicle heading in that
    frame, used to express a body-frame command in the world and back. Motion along a face and
    back inside is untouched, so the navigator can always leave the fence.
    """
    if cmd.body:
        c, s = math.cos(yaw), math.sin(yaw)
        world = [c * cmd.vx - s * cmd.vy, s * cmd.vx + c * cmd.vy, cmd.vz]
    else:
        world = [cmd.vx, cmd.vy, cmd.vz]
    for axis in range(3):
        at_max = position[axis] >= box_max[axis] and world[axis] > 0.0
        at_min = position[axis] <= box_min[axis] and world[axis] < 0.0
        if at_max or at_min:
            world[axis] = 0.0
    if cmd.body:
        return VelocityCommand(c * world[0] + s * world[1], -s * world[0] + c * world[1],
                               world[2], cmd.yaw_rate, body=True)
    return VelocityCommand(world[0], world[1], world[2], cmd.yaw_rate)
