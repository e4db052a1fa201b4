"""One perception tick: scan history + pose + target -> the policy's input tensors (Fig. 2)."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import torch
from torch import Tensor

from dnav_ros.perception import kernels
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.frames import reference_yaw, rotate_z, yaw_matrix
from dnav_ros.perception.history import FAR, ScanHistory
from dnav_ros.perception.projection import project
from dnav_ros.perception.saliency import bin_saliency, cell_saliency, sample_bins, top_bins
from dnav_ros.perception.waygoal import way_goal_state


class Observation(NamedTuple):
    """Policy inputs plus what the debug views and rewards need.

    depth [B,T,H,W] metres, frame 0 the current one (global branch; R_s and R_c of eqs. 10-11
    use depth[:, 0]); points [B,K,T,S,3] goal-aligned metres and point_mask [B,K,T,S] (local
    branch); state [B,13] (eq. 8); psi0 [B]; top_bins [B,K]; bin_saliency [B,H/dv,W/du].
    """

    depth: Tensor
    points: Tensor
    point_mask: Tensor
    state: Tensor
    psi0: Tensor
    top_bins: Tensor
    bin_saliency: Tensor


def observation_shapes(cfg: PerceptionConfig) -> Observation:
    """Each field's shape for one env (the batch axis left out): what observe returns per env."""
    t, k, s = cfg.history, cfg.top_k, cfg.n_sample
    return Observation(
        depth=(t, cfg.n_elevation, cfg.n_azimuth),
        points=(k, t, s, 3),
        point_mask=(k, t, s),
        state=(cfg.state_dim,),
        psi0=(),
        top_bins=(k,),
        bin_saliency=(cfg.n_bins_elevation, cfg.n_bins_azimuth),
    )


def observe(
    cfg: PerceptionConfig,
    history: ScanHistory,
    position: Tensor,
    velocity: Tensor,
    acceleration: Tensor,
    target: Tensor,
    target_is_final: Tensor,
) -> Observation:
    """Eqs. 2-8 for one control tick, batched over B environments (B = 1 onboard), on the
    history's backend.

    Frames are processed in ring-buffer order; only the small per-frame results (grids and
    sampled points) are put in time order, so no stored point is copied per tick.
    """
    if history.backend == "numba":  # a handful of kernel calls instead of ~100 torch ops
        psi0, offsets, order, state = kernels.goal_state(
            cfg, history.positions, history.head, position, velocity, acceleration, target,
            target_is_final,
        )
        # The kernels stop at each scan's count and want the contiguous buffer.
        cell_depth, point_bin = kernels.grid(cfg, history.points, offsets, psi0, history.counts)
        depth, bins, selected = kernels.saliency(cfg, cell_depth, order)
        points, mask = kernels.sample(cfg, history.points, offsets, point_bin, selected,
                                      history.counts)
        sampled, mask = kernels.goal_frame(points, mask, order, psi0)
        return Observation(depth, sampled, mask, state, psi0, selected, bins)

    psi0 = reference_yaw(position, target)
    offsets = history.positions - position[:, None, :]
    order = history.order()  # [B,T]: slot of frame k
    points = history.stored()  # torch ops would pay for every padding column
    proj = project(cfg, points, offsets, psi0)
    b, t = order.shape
    h, w = proj.depth.shape[2:]
    depth = proj.depth.gather(1, order[:, :, None, None].expand(b, t, h, w))
    bins = bin_saliency(cfg, cell_saliency(depth))
    selected = top_bins(cfg, bins, depth[:, 0])
    samples = sample_bins(cfg, points, offsets, proj.point_bin, selected)
    k, s = cfg.top_k, cfg.n_sample
    idx = order[:, :, None, None]
    sampled = samples.points.gather(1, idx[..., None].expand(b, t, k, s, 3))
    mask = samples.mask.gather(1, idx.expand(b, t, k, s)).transpose(1, 2)
    # [B,T,K,S,3] -> [B,K,T,S,3], rotated into the goal-aligned frame (eq. 2's R_z(-psi_0)):
    # row vectors times R_z(psi_0), the matrix the state of eq. 8 uses too.
    yaw = yaw_matrix(psi0)
    sampled = torch.bmm(sampled.transpose(1, 2).reshape(b, k * t * s, 3), yaw)
    sampled = sampled.reshape(b, k, t, s, 3)
    state = way_goal_state(
        position, velocity, acceleration, target, target_is_final, yaw, cfg.max_speed
    )
    return Observation(depth, sampled, mask, state, psi0, selected, bins)


def scan_depth(
    cfg: PerceptionConfig,
    points_body: Tensor,
    valid: Tensor | None,
    rotation: Tensor,
    scan_position: Tensor,
    position: Tensor,
    target: Tensor,
    *,
    backend: str,
) -> Tensor:
    """D_t [B,H,W] of one scan per env, seen from the current pose: :func:`observe`'s
    ``depth[:, 0]`` for a history whose newest frame is that scan (points_body [B,N,3] body
    frame, valid [B,N] or None, taken at body->world ``rotation`` [B,3,3] and
    ``scan_position`` [B,3]; the current ``position`` and ``target`` [B,3]). The terminal
    step's D_t of a finished simulated episode. ``backend``: the numba kernel (one call) or
    torch, through a one-frame ScanHistory."""
    if backend == "numba":
        return kernels.scan_depth(cfg, points_body, valid, rotation, cfg.keep_radius, FAR,
                                  scan_position, position, target)
    one = dataclasses.replace(cfg, history=1)
    history = ScanHistory(one, points_body.shape[0], max_points=points_body.shape[1],
                          device=points_body.device, backend="torch")
    history.push(points_body, valid, rotation, scan_position)
    offsets = history.positions - position[:, None, :]  # eq. 3's p_t-k - p_t, of the one frame
    return project(one, history.stored(), offsets, reference_yaw(position, target)).depth[:, 0]


def action_to_velocity(action: Tensor, psi0: Tensor, max_speed: float, *, backend: str
                       ) -> Tensor:
    """Normalised action [B,3] in [-1,1] (goal-aligned frame) -> world ENU velocity [B,3].

    Scaled by v_max (Sec. III.F), with the norm clamped to v_max too: three axes at full scale
    would otherwise ask for sqrt(3) v_max. ``backend``: the numba kernel (one call) or torch.
    """
    if backend == "numba":
        return kernels.action_velocity(action.detach(), psi0, max_speed)
    v = rotate_z(action.clamp(-1.0, 1.0) * max_speed, psi0)  # goal-aligned -> ENU
    speed = v.norm(dim=-1, keepdim=True)
    return v * (max_speed / speed.clamp_min(max_speed))
