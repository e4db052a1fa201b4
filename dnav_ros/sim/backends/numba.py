"""The simulator's numba backend: the interface of :mod:`dnav_ros.sim.backends` over the
one-loop kernels of :mod:`dnav_ros.sim.kernels` (in torch, a step's ~40 small reward ops
cost about 1 ms on a CPU), equal to the torch code to float32 rounding."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from dnav_ros.sim.config import RewardConfig, VehicleConfig
from dnav_ros.sim.kernels import rewards, vehicle
from dnav_ros.sim.vehicle import GRAVITY

__all__ = ["depth_terms", "progress", "smoothness", "vehicle_step"]


def _np(t: Tensor) -> np.ndarray:
    """What a kernel reads: float32, outside autograd (nothing here is differentiated)."""
    return t.detach().float().numpy()


def vehicle_step(cfg: VehicleConfig, tau: Tensor, max_accel: Tensor, drag: Tensor,
                 position: Tensor, velocity: Tensor, yaw: Tensor, command: Tensor,
                 yaw_target: Tensor, dt: float) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    # New tensors, as the torch path returns, because callers keep the previous ones (the
    # env's prev_accel is the last step's acceleration).
    position, velocity, yaw = position.clone(), velocity.clone(), yaw.clone()
    acceleration = torch.empty_like(velocity)
    rotation = torch.empty(*velocity.shape, 3)
    vehicle.step(_np(command), _np(yaw_target), dt, cfg.max_speed, cfg.max_yaw_rate, GRAVITY,
                 tau.numpy(), _np(max_accel), _np(drag), position.numpy(), velocity.numpy(),
                 acceleration.numpy(), yaw.numpy(), rotation.numpy())
    return position, velocity, acceleration, yaw, rotation


def progress(cfg: RewardConfig, velocity: Tensor, position: Tensor, target: Tensor) -> Tensor:
    return torch.from_numpy(rewards.progress(_np(velocity), _np(position), _np(target),
                                             cfg.near_goal_radius, cfg.near_goal_scale))


def depth_terms(cfg: RewardConfig, depth: Tensor, sensing_radius: float
                ) -> tuple[Tensor, Tensor]:
    safety, clearance = rewards.depth_terms(_np(depth), sensing_radius, cfg.safety_buffer,
                                            cfg.collision_scale)
    return torch.from_numpy(safety), torch.from_numpy(clearance)


def smoothness(cfg: RewardConfig, command: Tensor, command_1: Tensor, command_2: Tensor,
               accel: Tensor, accel_1: Tensor) -> Tensor:
    return torch.from_numpy(rewards.smoothness(_np(command), _np(command_1), _np(command_2),
                                               _np(accel), _np(accel_1), cfg.lambda_v,
                                               cfg.lambda_a))
