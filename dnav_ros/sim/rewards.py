"""Reward terms of eqs. 9-14, each returned separately so training can log them.

All inputs are batched tensors [B, ...] in world ENU; ``depth`` is the current spherical depth
grid D_t [B,H,W] in metres from perception (empty cells = r_s). This torch code is the
reference and the CUDA path; the terms a step computes are also in the numba backend
(:mod:`dnav_ros.sim.backends`), which the env calls.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dnav_ros.sim.config import RewardConfig

TERMS = (
    "constant",
    "progress",
    "safety",
    "clearance",
    "smoothness",
    "altitude",
    "out_of_bounds",
    "goal",
    "cross",
)


def progress(cfg: RewardConfig, velocity: Tensor, position: Tensor, target: Tensor) -> Tensor:
    """Eq. 9: R_v = v' . e_hat, scaled by 0.01 within 3 m of the (active) target.

    The dot product is rotation-invariant, so it is taken in the world frame; v' . e_hat equals
    the goal-aligned one of eq. 8.
    """
    delta = target - position
    dist = delta.norm(dim=-1)
    e_hat = delta / dist.clamp_min(1e-6)[:, None]
    r = (velocity * e_hat).sum(-1)
    return torch.where(dist <= cfg.near_goal_radius, cfg.near_goal_scale * r, r)


def safety(depth: Tensor, sensing_radius: float) -> Tensor:
    """Eq. 10, signed as the text states it: more open volume -> higher reward.

    The printed formula r_s - mean(D_t) would *reward* proximity when D_t holds metres (as eq.
    11's min(D_t) <= 0.5 m requires). The paper's prose ("promoting trajectories through more
    open volumes") fixes the sign, so R_s = -(r_s - mean(D_t)): 0 in open space, down to -r_s
    when every cell is blocked at the sensor.
    """
    return depth.flatten(1).mean(-1) - sensing_radius


def clearance(cfg: RewardConfig, depth: Tensor) -> Tensor:
    """Eq. 11: -3 (e^{0.5 - min D_t} - 1) / (e^{0.2} - 1) when min D_t <= 0.5 m, else 0
    (exactly -3 at the 0.3 m collision distance)."""
    nearest = depth.flatten(1).amin(-1)
    buffer = cfg.safety_buffer
    penalty = -cfg.collision_scale * (torch.exp(buffer - nearest) - 1.0) / (math.exp(0.2) - 1.0)
    return torch.where(nearest <= buffer, penalty, torch.zeros_like(penalty))


def depth_terms(cfg: RewardConfig, depth: Tensor, sensing_radius: float
                ) -> tuple[Tensor, Tensor]:
    """(R_s, R_c) of eqs. 10-11 from one D_t: :func:`safety` and :func:`clearance` (the numba
    backend's ``depth_terms`` does both in one pass over the grids)."""
    return safety(depth, sensing_radius), clearance(cfg, depth)


def smoothness(
    cfg: RewardConfig,
    command: Tensor,
    command_1: Tensor,
    command_2: Tensor,
    accel: Tensor,
    accel_1: Tensor,
) -> Tensor:
    """Eq. 12: -lambda_v (|v_t - v_{t-1}| + |v_{t-1} - v_{t-2}|) - lambda_a |a_t - a_{t-1}|.

    v is the velocity command (the control input the penalty is meant to smooth), a the
    vehicle's acceleration.
    """
    dv = (command - command_1).norm(dim=-1) + (command_1 - command_2).norm(dim=-1)
    return -cfg.lambda_v * dv - cfg.lambda_a * (accel - accel_1).norm(dim=-1)


def altitude(cfg: RewardConfig, position: Tensor, band: Tensor) -> Tensor:
    """R_alt, an addition to eq. 13 from the public D-Nav training code: -altitude_weight x
    the squared height above band[:, 1] or below band[:, 0] (each episode's start and targets'
    heights, widened by altitude_margin), 0 inside the band."""
    z = position[:, 2]
    excess = (z - band[:, 1]).clamp_min(0.0) + (band[:, 0] - z).clamp_min(0.0)
    return -cfg.altitude_weight * excess.square()


def total(terms: dict[str, Tensor]) -> Tensor:
    """Eq. 13 (R_base, with R_alt) plus R_cross (eq. 14; zero unless the mission stage is
    on)."""
    return torch.stack([terms[k] for k in TERMS]).sum(0)
