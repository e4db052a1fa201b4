"""Eq. 8 on the numba backend: psi_0, the frame offsets and the way-goal state in one call
(:func:`goal_state`, as :func:`~dnav_ros.perception.waygoal.way_goal_state` and
:func:`~dnav_ros.perception.frames.reference_yaw` do in torch), and the active-target switch
(:func:`advance_target`)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch
from torch import Tensor

from dnav_ros.jit import JIT
from dnav_ros.perception.config import PerceptionConfig


@nb.njit(**JIT)
def reference_frame(b, position, target, positions, psi0, offsets):
    """Env b's psi_0 (Sec. III.C, float32) and eq. 3's offsets p_t-k - p_t of its frames."""
    psi0[b] = math.atan2(target[b, 1] - position[b, 1], target[b, 0] - position[b, 0])
    for k in range(positions.shape[1]):
        for j in range(3):
            offsets[b, k, j] = positions[b, k, j] - position[b, j]


@nb.njit(**JIT)
def _goal_state(position, velocity, acceleration, target, final, positions, head, max_speed,
                psi0, offsets, order, state):
    """Per env: psi_0 (Sec. III.C), eq. 3's offsets p_t-k - p_t, the slot of each frame, and
    eq. 8's s_t = [e_hat, d_xy, d_z, v', a', v_max, c] in the goal-aligned frame."""
    n_t = positions.shape[1]
    for b in range(position.shape[0]):
        reference_frame(b, position, target, positions, psi0, offsets)
        dx, dy, dz = (target[b, 0] - position[b, 0], target[b, 1] - position[b, 1],
                      target[b, 2] - position[b, 2])
        angle = psi0[b]
        c, s = math.cos(angle), math.sin(angle)
        for k in range(n_t):
            order[b, k] = (head[b] - k) % n_t
        # Row vectors times R_z(psi_0), as way_goal_state: (x c + y s, y c - x s, z).
        rx, ry = dx * c + dy * s, dy * c - dx * s
        norm = math.sqrt(rx * rx + ry * ry + dz * dz)
        scale = 1.0 / norm if norm > 1e-6 else 0.0
        state[b, 0], state[b, 1], state[b, 2] = rx * scale, ry * scale, dz * scale
        state[b, 3] = math.sqrt(rx * rx + ry * ry)
        state[b, 4] = dz
        for j, vec in enumerate((velocity, acceleration)):
            x, y = vec[b, 0], vec[b, 1]
            state[b, 5 + 3 * j] = x * c + y * s
            state[b, 6 + 3 * j] = y * c - x * s
            state[b, 7 + 3 * j] = vec[b, 2]
        state[b, 11] = max_speed
        state[b, 12] = 1.0 if final[b] else 0.0


def goal_state(
    cfg: PerceptionConfig,
    history_positions: Tensor,
    head: Tensor,
    position: Tensor,
    velocity: Tensor,
    acceleration: Tensor,
    target: Tensor,
    target_is_final: Tensor,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """psi0 [B], offsets [B,T,3], the frame order [B,T] (slot of frame k) and the way-goal
    state [B,13]: what observe computes with reference_yaw, ScanHistory.order and
    way_goal_state, in one call."""
    b, t, _ = history_positions.shape
    psi0 = np.empty(b, np.float32)
    offsets = np.empty((b, t, 3), np.float32)
    order = np.empty((b, t), np.int64)
    state = np.empty((b, cfg.state_dim), np.float32)
    _goal_state(position.float().numpy(), velocity.float().numpy(),
                acceleration.float().numpy(), target.float().numpy(), target_is_final.numpy(),
                history_positions.numpy(), head.numpy(), cfg.max_speed, psi0, offsets, order,
                state)
    return (torch.from_numpy(psi0), torch.from_numpy(offsets), torch.from_numpy(order),
            torch.from_numpy(state))


@nb.njit(**JIT)
def _advance(position, targets, n_targets, active, threshold, out):
    for b in range(position.shape[0]):
        a = active[b]
        d2 = 0.0
        for j in range(3):
            d = targets[b, a, j] - position[b, j]
            d2 += d * d
        out[b] = a + 1 if math.sqrt(d2) < threshold and a < n_targets[b] - 1 else a


def advance_target(position: Tensor, targets: Tensor, n_targets: Tensor, active: Tensor,
                   threshold: float) -> Tensor:
    """:func:`~dnav_ros.perception.waygoal.advance_target` in one call (float32 distances)."""
    out = np.empty(position.shape[0], np.int64)
    _advance(position.float().numpy(), targets.float().numpy(), n_targets.numpy(),
             active.numpy(), np.float32(threshold), out)
    return torch.from_numpy(out)
