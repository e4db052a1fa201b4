"""The D-Nav network of Fig. 2: global CNN + saliency-refined local branch + state encoder.

Inputs are the perception tensors of :class:`dnav_ros.perception.Observation` (metres); the
network normalises them itself so that an exported model is self-contained. Output: the actor's
mean action in [-1, 1]^3 (goal-aligned velocity / v_max) and the critic's value.

Deviation from the public D-NAV code, on purpose: the actor is a tanh-squashed Gaussian mean
with a state-independent log-std instead of a Beta distribution, because the PPO library used
for training (skrl) provides Gaussian policies; the deterministic action is the mean either way.
"""

from __future__ import annotations

import itertools

import torch
from torch import Tensor, nn

from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.policy.config import NetworkConfig
from dnav_ros.policy.flow import depth_flow


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear -> LeakyReLU -> LayerNorm blocks (the D-NAV code's MLP layer)."""
    layers: list[nn.Module] = []
    for fan_in, fan_out in itertools.pairwise(sizes):
        layers += [nn.Linear(fan_in, fan_out), nn.LeakyReLU(), nn.LayerNorm(fan_out)]
    return nn.Sequential(*layers)


class GlobalBranch(nn.Module):
    """Spatio-temporal global encoding (Sec. III.C): stacked grids V in R^{T x H x W} -> F_global.

    Depth enters as inverse depth (r_s - d) / r_s in [0, 1], near obstacles large, as in D-NAV.
    With ``flow`` the CNN also gets the flow of each consecutive pair of grids (policy/flow.py).
    """

    __constants__ = ("flow",)

    def __init__(self, pcfg: PerceptionConfig, ncfg: NetworkConfig) -> None:
        super().__init__()
        if ncfg.flow and pcfg.history < 2:
            raise ValueError("NetworkConfig.flow needs at least two stacked frames (history >= 2)")
        self.sensing_radius = float(pcfg.sensing_radius)
        self.flow = ncfg.flow
        layers: list[nn.Module] = []
        channels = pcfg.history + (2 * (pcfg.history - 1) if ncfg.flow else 0)
        h, w = pcfg.n_elevation, pcfg.n_azimuth
        kh, kw = ncfg.cnn_kernel
        for out, (sh, sw) in zip(ncfg.cnn_channels, ncfg.cnn_strides, strict=True):
            layers += [nn.Conv2d(channels, out, (kh, kw), (sh, sw), (kh // 2, kw // 2)), nn.ELU()]
            channels = out
            h = (h + 2 * (kh // 2) - kh) // sh + 1
            w = (w + 2 * (kw // 2) - kw) // sw + 1
        self.cnn = nn.Sequential(*layers, nn.Flatten())
        self.head = nn.Sequential(
            nn.Linear(channels * h * w, ncfg.global_features), nn.LayerNorm(ncfg.global_features)
        )

    def forward(self, depth: Tensor) -> Tensor:
        inverse = (self.sensing_radius - depth) / self.sensing_radius
        if self.flow:
            inverse = torch.cat((inverse, depth_flow(inverse)), dim=1)
        return self.head(self.cnn(inverse))


class LocalBranch(nn.Module):
    """Saliency-driven local encoding (Sec. III.D): Top-K bins x T frames of sampled points.

    Shared point MLP, max-pooled over each bin's valid points -> F_t, F_{t-1}, ...; Diff-MLP
    over the concatenated frame features -> F_diff; per bin F_local = [F_diff, F_t]; the K bins
    are concatenated.
    """

    def __init__(self, pcfg: PerceptionConfig, ncfg: NetworkConfig) -> None:
        super().__init__()
        self.sensing_radius = float(pcfg.sensing_radius)
        self.point_mlp = mlp([3, *ncfg.point_mlp])
        frame_features = ncfg.point_mlp[-1]
        self.diff_mlp = mlp([pcfg.history * frame_features, *ncfg.diff_mlp])
        self.features = pcfg.top_k * (ncfg.diff_mlp[-1] + frame_features)

    def forward(self, points: Tensor, point_mask: Tensor) -> Tensor:
        b, k = points.shape[:2]
        f = self.point_mlp(points / self.sensing_radius)  # [B,K,T,S,F]
        # Max over valid points only; a bin-frame with no points gives zeros, not -inf.
        f = f.masked_fill(~point_mask.unsqueeze(-1), -1e9).amax(3)
        f = f * point_mask.any(-1, keepdim=True)
        f_diff = self.diff_mlp(f.reshape(b, k, -1))  # [B,K,F_diff]
        return torch.cat((f_diff, f[:, :, 0]), dim=-1).reshape(b, -1)


class DNavNetwork(nn.Module):
    """Actor-critic on F_total = [F_global, F_local, F_state] (Sec. III.F)."""

    # Constants to TorchScript, so a disabled branch is never compiled (ablations script too).
    __constants__ = ("use_global", "use_local")

    def __init__(self, pcfg: PerceptionConfig, ncfg: NetworkConfig) -> None:
        super().__init__()
        self.use_global = ncfg.use_global
        self.use_local = ncfg.use_local
        self.global_branch = GlobalBranch(pcfg, ncfg) if ncfg.use_global else nn.Identity()
        self.local_branch = LocalBranch(pcfg, ncfg) if ncfg.use_local else nn.Identity()
        self.state_encoder = mlp([pcfg.state_dim, *ncfg.state_mlp])
        total = ncfg.state_mlp[-1]
        if ncfg.use_global:
            total += ncfg.global_features
        if ncfg.use_local:
            total += self.local_branch.features
        self.trunk = mlp([total, *ncfg.action_mlp])
        self.actor = nn.Linear(ncfg.action_mlp[-1], 3)
        self.critic = nn.Linear(ncfg.action_mlp[-1], 1)
        self.log_std = nn.Parameter(torch.full((3,), ncfg.init_log_std))
        self._init_weights()

    def _init_weights(self) -> None:
        """Orthogonal init as in D-NAV; small actor gain so the first actions are gentle."""
        for module in self.modules():
            if isinstance(module, (nn.Linear, nn.Conv2d)):
                nn.init.orthogonal_(module.weight, gain=2**0.5)
                nn.init.zeros_(module.bias)
        nn.init.orthogonal_(self.actor.weight, gain=0.01)
        nn.init.orthogonal_(self.critic.weight, gain=1.0)

    def features(self, depth: Tensor, points: Tensor, point_mask: Tensor, state: Tensor) -> Tensor:
        parts = [self.state_encoder(state)]
        if self.use_global:
            parts.append(self.global_branch(depth))
        if self.use_local:
            parts.append(self.local_branch(points, point_mask))
        return self.trunk(torch.cat(parts, dim=-1))

    def forward(
        self, depth: Tensor, points: Tensor, point_mask: Tensor, state: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Mean action in [-1,1]^3 [B,3] and value [B,1]."""
        z = self.features(depth, points, point_mask, state)
        return torch.tanh(self.actor(z)), self.critic(z)


class DeterministicActor(nn.Module):
    """What ships: the mean action only, inputs = the perception tensors (for TorchScript/ONNX)."""

    def __init__(self, network: DNavNetwork) -> None:
        super().__init__()
        self.network = network

    def forward(self, depth: Tensor, points: Tensor, point_mask: Tensor, state: Tensor) -> Tensor:
        z = self.network.features(depth, points, point_mask, state)
        return torch.tanh(self.network.actor(z))
