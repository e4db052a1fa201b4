"""Way-goal condition (Sec. III.E, eq. 8): the state vector and the active-target switch."""

from __future__ import annotations

import torch
from torch import Tensor


def way_goal_state(
    position: Tensor,
    velocity: Tensor,
    acceleration: Tensor,
    target: Tensor,
    target_is_final: Tensor,
    yaw: Tensor,
    max_speed: float,
) -> Tensor:
    """s_t = [e_hat, d_xy, d_z, v', a', v_max, c] in the goal-aligned frame, [B,13].

    Eq. 8: p~ = R_z(-psi_0)(g_t - p_t); e_hat = p~/|p~| (the zero vector when the UAV sits on
    its target, so no NaN), d_xy = |p~_xy|, d_z = p~_z; v', a' rotated likewise; c = 1 for the
    final goal, 0 for an intermediate waypoint. ``yaw`` is R_z(psi_0) [B,3,3]
    (:func:`~dnav_ros.perception.frames.yaw_matrix`); the three vectors share one matmul.
    """
    world = torch.stack((target - position, velocity, acceleration), dim=1)  # [B,3,3]
    rel, v_rot, a_rot = torch.bmm(world, yaw).unbind(1)  # row vectors x R_z(psi0)
    norm = rel.norm(dim=-1, keepdim=True)
    e_hat = rel / norm.clamp_min(1e-6) * (norm > 1e-6)
    d_xy = rel[:, :2].norm(dim=-1, keepdim=True)
    extra = torch.stack(
        (torch.full_like(d_xy[:, 0], max_speed), target_is_final.to(position.dtype)), dim=-1
    )
    return torch.cat((e_hat, d_xy, rel[:, 2:3], v_rot, a_rot, extra), dim=-1)


def advance_target(
    position: Tensor, targets: Tensor, n_targets: Tensor, active: Tensor, threshold: float
) -> Tensor:
    """Switch to the next target when the active one is within ``threshold`` (Sec. III.E).

    targets [B,M,3] (waypoints then the final goal, padded), n_targets [B], active [B] index.
    The final goal is never left: reaching it is success, judged by the caller. One switch per
    call, so a run of waypoints closer than the threshold is consumed one tick at a time.
    """
    current = targets.gather(1, active[:, None, None].expand(-1, 1, 3))[:, 0]
    near = (current - position).norm(dim=-1) < threshold
    return torch.where(near & (active < n_targets - 1), active + 1, active)
