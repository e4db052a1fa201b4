"""Flat observation vectors for the RL library: one row per env, the perception tensors packed.

skrl stores and samples observations as [B, D] tensors; the network wants the four perception
tensors. ``pack`` and ``unpack`` are exact inverses (the mask travels as 0.0/1.0).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.observation import Observation, observation_shapes

POLICY_INPUTS = ("depth", "points", "point_mask", "state")  # the Observation fields packed


class ObservationLayout:
    """Shapes and offsets of depth | points | point_mask | state in the flat vector."""

    def __init__(self, cfg: PerceptionConfig) -> None:
        shapes = observation_shapes(cfg)
        self.shapes = {name: getattr(shapes, name) for name in POLICY_INPUTS}
        self.sizes = {name: math.prod(shape) for name, shape in self.shapes.items()}
        self.size = sum(self.sizes.values())

    def pack(self, obs: Observation) -> Tensor:
        b = obs.state.shape[0]
        return torch.cat(
            (
                obs.depth.reshape(b, -1),
                obs.points.reshape(b, -1),
                obs.point_mask.reshape(b, -1).to(obs.state.dtype),
                obs.state,
            ),
            dim=1,
        )

    def unpack(self, flat: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(depth, points, point_mask, state): the network's inputs."""
        b = flat.shape[0]
        parts = torch.split(flat, list(self.sizes.values()), dim=1)
        depth, points, mask, state = (
            p.reshape(b, *shape) for p, shape in zip(parts, self.shapes.values(), strict=True)
        )
        return depth, points, mask > 0.5, state
