"""Rotations between the body, world (ENU) and goal-aligned frames (eqs. 2, 3, 8).

All functions are batched over a leading dimension and differentiable-free: plain tensor maths.
"""

from __future__ import annotations

import torch
from torch import Tensor


def quaternion_to_matrix(q_xyzw: Tensor) -> Tensor:
    """Body->world rotation matrices [B,3,3] from unit quaternions [B,4] in ROS (x, y, z, w) order.

    The quaternion is normalised first, so a slightly denormalised odometry message is harmless.
    """
    q = q_xyzw / q_xyzw.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    x, y, z, w = q.unbind(-1)
    return torch.stack(
        (
            1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
            2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
            2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
        ),
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def euler_to_matrix(roll: Tensor, pitch: Tensor, yaw: Tensor) -> Tensor:
    """R = R_z(yaw) R_y(pitch) R_x(roll): body->world, the attitude that eq. 2 undoes."""
    cr, sr = torch.cos(roll), torch.sin(roll)
    cp, sp = torch.cos(pitch), torch.sin(pitch)
    cy, sy = torch.cos(yaw), torch.sin(yaw)
    return torch.stack(
        (
            cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr,
            sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr,
            -sp, cp * sr, cp * cr,
        ),
        dim=-1,
    ).reshape(*roll.shape, 3, 3)


def reference_yaw(position: Tensor, target: Tensor) -> Tensor:
    """psi_0 [B]: direction UAV -> active target in the XY plane (Sec. III.C).

    A target straight above or at the UAV gives atan2(0, 0) = 0: a valid, if arbitrary, frame.
    """
    delta = target - position
    return torch.atan2(delta[..., 1], delta[..., 0])


def yaw_matrix(angle: Tensor) -> Tensor:
    """R_z(angle) [B,3,3] for angles [B]."""
    c, s = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack((c, -s, zero, s, c, zero, zero, zero, one), dim=-1).reshape(-1, 3, 3)


def rotate_z(vectors: Tensor, angle: Tensor) -> Tensor:
    """Rotate [B,...,3] vectors by R_z(angle [B]) about the vertical axis.

    With ``angle = -psi_0`` this maps world (ENU) vectors into the goal-aligned frame
    (eqs. 2 and 8); with ``+psi_0`` it maps goal-aligned actions back to the world.
    """
    shape = (angle.shape[0],) + (1,) * (vectors.dim() - 2)
    c = torch.cos(angle).reshape(shape)
    s = torch.sin(angle).reshape(shape)
    x, y, z = vectors[..., 0], vectors[..., 1], vectors[..., 2]
    return torch.stack((c * x - s * y, s * x + c * y, z), dim=-1)
