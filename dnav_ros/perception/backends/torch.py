"""The perception's torch backend: the interface of :mod:`dnav_ros.perception.backends` as
tensor ops, the reference the numba kernels are tested against and the CUDA path. The
equations themselves live in their modules (frames, projection, saliency, waygoal); this one
composes them."""

from __future__ import annotations

import dataclasses

import torch
from torch import Tensor

from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.frames import quaternion_to_matrix, reference_yaw, yaw_matrix
from dnav_ros.perception.history import FAR, ScanHistory, level
from dnav_ros.perception.observation import Observation, action_to_velocity
from dnav_ros.perception.projection import project
from dnav_ros.perception.saliency import bin_saliency, cell_saliency, sample_bins, top_bins
from dnav_ros.perception.waygoal import advance_target, way_goal_state

__all__ = ["action_to_velocity", "advance_target", "level_one", "observe", "quaternion_to_matrix",
           "scan_depth", "store"]


def store(history: ScanHistory, points_body: Tensor, valid: Tensor | None, rotation: Tensor,
          take: Tensor, fill: Tensor) -> None:
    levelled, count = level(points_body, valid, rotation, history.cfg.keep_radius)
    n = points_body.shape[1]
    env = take.nonzero().squeeze(1)
    slot = history.head[env]
    # The newest scan into the head slot of every env that took one, ...
    history.points[env, slot, :, :n] = levelled[env]
    history.points[env, slot, :, n:] = FAR
    history.counts[env, slot] = count[env]
    # ... and into every slot of the envs starting afresh.
    if bool(fill.any()):
        history.points[fill, :, :, :n] = levelled[fill][:, None]
        history.points[fill, :, :, n:] = FAR
        history.counts[fill] = count[fill][:, None]


def level_one(points_body: Tensor, valid: Tensor | None, rotation: Tensor, keep_radius: float
              ) -> Tensor:
    levelled, count = level(points_body[None], None if valid is None else valid[None],
                            rotation[None], keep_radius)
    return levelled[0, :, : int(count[0])]


def observe(cfg: PerceptionConfig, history: ScanHistory, position: Tensor, velocity: Tensor,
            acceleration: Tensor, target: Tensor, target_is_final: Tensor) -> Observation:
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


def scan_depth(cfg: PerceptionConfig, points_body: Tensor, valid: Tensor | None,
               rotation: Tensor, scan_position: Tensor, position: Tensor, target: Tensor
               ) -> Tensor:
    # Through a one-frame history, so the levelling and gridding are the tick's own.
    one = dataclasses.replace(cfg, history=1)
    history = ScanHistory(one, points_body.shape[0], max_points=points_body.shape[1],
                          device=points_body.device, backend="torch")
    history.push(points_body, valid, rotation, scan_position)
    offsets = history.positions - position[:, None, :]  # eq. 3's p_t-k - p_t, of the one frame
    return project(one, history.stored(), offsets, reference_yaw(position, target)).depth[:, 0]
