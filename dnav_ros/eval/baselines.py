"""Baselines evaluated in the same simulator on the same sensor data.

``apf``: a classical reactive planner -- an artificial potential field over the current
spherical depth grid (the same point cloud, min-pooled per cell): the goal attracts, every
occupied cell within the influence radius repels horizontally with the classic
(1/d - 1/d0)/d^2 law. It needs no training, so its budget equals D-Nav's trivially.

``expert`` / ``expert_omniscient``: the privileged planner of :mod:`dnav_ros.expert` (DAgger's
teacher), which reads the simulator's ground truth -- within the student's sensing radius, or
all of it. An upper reference in the tables, not a deployable method.

Learned baselines (global-only / FHD-style, single-frame) are D-Nav network ablations
(``NetworkConfig(use_local=False)``, ``PerceptionConfig(history=1)``): they are trained with
``dnav train`` like the main policy and evaluated as models.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from dnav_ros.expert import Expert, ExpertConfig
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.observation import Observation


@dataclass(frozen=True)
class PotentialFieldConfig:
    influence: float = 2.5  # m, d0: cells nearer than this repel
    repulsion: float = 1.2  # gain of the repulsive term
    attraction: float = 1.0  # gain of the unit goal direction
    cruise: float = 0.8  # commanded speed / v_max in free space


class PotentialField:
    """APF on D_t in the goal-aligned frame; returns normalised actions like the policy."""

    def __init__(self, pcfg: PerceptionConfig, cfg: PotentialFieldConfig | None = None) -> None:
        self.pcfg, self.cfg = pcfg, cfg or PotentialFieldConfig()
        h, w = pcfg.n_elevation, pcfg.n_azimuth
        az = -math.pi + (torch.arange(w) + 0.5) * pcfg.azimuth_step
        el = math.radians(pcfg.elevation_min_deg) + (torch.arange(h) + 0.5) * pcfg.elevation_step
        el, az = torch.meshgrid(el, az, indexing="ij")
        # Unit vectors of the cell centres, goal-aligned frame (the grid's own frame).
        self.directions = torch.stack(
            (torch.cos(el) * torch.cos(az), torch.cos(el) * torch.sin(az), torch.sin(el)), -1
        ).reshape(-1, 3)

    def __call__(self, obs: Observation) -> Tensor:
        c = self.cfg
        depth = obs.depth[:, 0].reshape(obs.depth.shape[0], -1).clamp_min(0.05)  # [B,HW]
        d0 = c.influence
        magnitude = torch.where(depth < d0, (1.0 / depth - 1.0 / d0) / depth.square(), 0.0)
        repulse = -(magnitude[..., None] * self.directions).sum(1)  # away from obstacles
        # Horizontal only: the [-7, 52] deg FOV sees mostly upward cells (and the ceiling), so a
        # 3-D sum pushes the vehicle into the floor it cannot see; height follows the goal.
        repulse[:, 2] = 0.0
        attract = obs.state[:, :3] * c.attraction  # e_hat, goal-aligned
        force = attract + c.repulsion * repulse
        direction = force / force.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        # Slow down near the goal (d_xy, d_z from the state) so it is not overshot.
        distance = obs.state[:, 3:5].norm(dim=-1, keepdim=True)
        speed = c.cruise * (distance / 2.0).clamp(max=1.0)
        return direction * speed


BASELINES = ("apf", "expert", "expert_omniscient")


def make_baseline(name: str, pcfg: PerceptionConfig) -> PotentialField | Expert:
    if name == "apf":
        return PotentialField(pcfg)
    if name == "expert":
        return Expert(ExpertConfig(visible_radius=pcfg.sensing_radius))
    if name == "expert_omniscient":
        return Expert(ExpertConfig(visible_radius=math.inf))
    raise ValueError(f"unknown baseline {name!r}; available: {BASELINES}")
