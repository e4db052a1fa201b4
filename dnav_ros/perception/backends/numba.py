"""The perception's numba backend: the interface of :mod:`dnav_ros.perception.backends` over
the compiled kernels of :mod:`dnav_ros.perception.kernels`, a handful of calls per tick."""

from __future__ import annotations

import torch
from torch import Tensor

from dnav_ros.perception import kernels
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.history import FAR, ScanHistory
from dnav_ros.perception.kernels import advance_target, quaternion_to_matrix
from dnav_ros.perception.observation import Observation

__all__ = ["action_to_velocity", "advance_target", "level_one", "observe", "quaternion_to_matrix",
           "scan_depth", "store"]


def store(history: ScanHistory, points_body: Tensor, valid: Tensor | None, rotation: Tensor,
          take: Tensor, fill: Tensor) -> None:
    kernels.store(points_body, valid, rotation, history.cfg.keep_radius, FAR,
                  torch.where(take, history.head, -1), fill, history.points, history.counts)


def level_one(points_body: Tensor, valid: Tensor | None, rotation: Tensor, keep_radius: float
              ) -> Tensor:
    return kernels.level_one(points_body, valid, rotation, keep_radius, FAR)


def observe(cfg: PerceptionConfig, history: ScanHistory, position: Tensor, velocity: Tensor,
            acceleration: Tensor, target: Tensor, target_is_final: Tensor) -> Observation:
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


def scan_depth(cfg: PerceptionConfig, points_body: Tensor, valid: Tensor | None,
               rotation: Tensor, scan_position: Tensor, position: Tensor, target: Tensor
               ) -> Tensor:
    return kernels.scan_depth(cfg, points_body, valid, rotation, cfg.keep_radius, FAR,
                              scan_position, position, target)


def action_to_velocity(action: Tensor, psi0: Tensor, max_speed: float) -> Tensor:
    return kernels.action_velocity(action.detach(), psi0, max_speed)
