"""The rest of a tick on the numba backend: the samples reordered into the goal-aligned frame
(:func:`goal_frame`), the terminal D_t of one scan (:func:`scan_depth`) and the action as a
velocity command (:func:`action_velocity`), as :mod:`dnav_ros.perception.observation` does
them in torch."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch
from torch import Tensor

from dnav_ros.jit import INLINE, JIT
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.kernels.history import level_frame, valid_mask
from dnav_ros.perception.kernels.projection import grid_frame, grid_tables
from dnav_ros.perception.kernels.waygoal import reference_frame


@nb.njit(**JIT)
def _goal_frame(points, mask, order, cos_psi, sin_psi, out, out_mask):
    """Slot-ordered samples [B,T,K,S,3] -> time-ordered [B,K,T,S,3] in the goal-aligned frame
    (eq. 2's R_z(-psi_0)), masks likewise."""
    n_b, n_t, n_k, n_s = mask.shape
    for b in range(n_b):
        c, s = cos_psi[b], sin_psi[b]
        for k in range(n_t):
            slot = order[b, k]
            for r in range(n_k):
                for q in range(n_s):
                    x, y = points[b, slot, r, q, 0], points[b, slot, r, q, 1]
                    out[b, r, k, q, 0] = c * x + s * y
                    out[b, r, k, q, 1] = c * y - s * x
                    out[b, r, k, q, 2] = points[b, slot, r, q, 2]
                    out_mask[b, r, k, q] = mask[b, slot, r, q]


def goal_frame(
    points: Tensor, mask: Tensor, order: Tensor, psi0: Tensor
) -> tuple[Tensor, Tensor]:
    """What observe does with the sampled points of sample_bins: frames into time order, points
    into the goal-aligned frame; [B,K,T,S,3] and [B,K,T,S]."""
    b, t, k, s = mask.shape
    out = np.empty((b, k, t, s, 3), np.float32)
    out_mask = np.empty((b, k, t, s), np.bool_)
    angle = psi0.double().numpy()
    _goal_frame(points.numpy(), mask.numpy(), order.numpy(), np.cos(angle).astype(np.float32),
                np.sin(angle).astype(np.float32), out, out_mask)
    return torch.from_numpy(out), torch.from_numpy(out_mask)


@nb.njit(**JIT)
def _scan_depths(points_body, valid, rotation, keep_radius2, far, scan_position, position, target,
                 consts, ints, cell_bin, depth):
    """Per env: its scan levelled as a history stores it, then gridded from the current pose
    as a one-frame history's newest frame is -- the same helpers, so the same bits."""
    n_b, n = points_body.shape[0], points_body.shape[1]
    psi0, offsets = np.empty(n_b, np.float32), np.empty((n_b, 1, 3), np.float32)
    levelled = np.empty((3, n), np.float32)
    point_bin, cell, dist = np.empty(n, np.int32), np.empty(n, np.int32), np.empty(n, np.float32)
    for b in range(n_b):
        count = level_frame(points_body[b], valid[b], rotation[b], keep_radius2, far, levelled)
        reference_frame(b, position, target, scan_position, psi0, offsets)
        beta = math.pi - np.float64(psi0[b])  # float64 trigonometry, float32 per point (grid)
        grid_frame(levelled, count, offsets[b, 0], np.float32(math.cos(beta)),
                    np.float32(math.sin(beta)), consts, ints, cell_bin, depth[b], point_bin,
                    cell, dist)


def scan_depth(
    cfg: PerceptionConfig,
    points_body: Tensor,
    valid: Tensor | None,
    rotation: Tensor,
    keep_radius: float,
    far: float,
    scan_position: Tensor,
    position: Tensor,
    target: Tensor,
) -> Tensor:
    """The backends' ``scan_depth`` (:func:`dnav_ros.perception.backends.torch.scan_depth`) in
    one call: [B,H,W]."""
    b = points_body.shape[0]
    h, w = cfg.n_elevation, cfg.n_azimuth
    consts, ints, cell_bin = grid_tables(cfg)
    depth = np.full((b, h * w + 1), cfg.sensing_radius, np.float32)
    _scan_depths(points_body.float().numpy(), valid_mask(valid, b), rotation.float().numpy(),
                 keep_radius**2, far, scan_position.float().numpy()[:, None],
                 position.float().numpy(), target.float().numpy(), consts, ints, cell_bin, depth)
    return torch.from_numpy(depth[:, : h * w].reshape(b, h, w))


@nb.njit(**INLINE)
def _unit_clamp(a):
    """Clamp to [-1, 1] keeping NaN a NaN (as torch.clamp), so a broken policy output still
    reads as non-finite downstream."""
    return np.float32(-1.0) if a < -1.0 else np.float32(1.0) if a > 1.0 else a


@nb.njit(**JIT)
def _action_velocity(action, psi0, max_speed, out):
    vmax = np.float32(max_speed)
    for b in range(action.shape[0]):
        x, y, z = _unit_clamp(action[b, 0]) * vmax, _unit_clamp(action[b, 1]) * vmax, \
            _unit_clamp(action[b, 2]) * vmax
        c, s = math.cos(psi0[b]), math.sin(psi0[b])
        vx, vy = c * x - s * y, s * x + c * y
        k = vmax / max(math.sqrt(vx * vx + vy * vy + z * z), vmax)
        out[b, 0], out[b, 1], out[b, 2] = vx * k, vy * k, z * k


def action_velocity(action: Tensor, psi0: Tensor, max_speed: float) -> Tensor:
    """:func:`~dnav_ros.perception.observation.action_to_velocity` in one call."""
    out = np.empty((action.shape[0], 3), np.float32)
    _action_velocity(action.float().numpy(), psi0.float().numpy(), max_speed, out)
    return torch.from_numpy(out)
