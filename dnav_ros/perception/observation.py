"""One perception tick: scan history + pose + target -> the policy's input tensors (Fig. 2)."""

from __future__ import annotations

from typing import NamedTuple

from torch import Tensor

from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.frames import rotate_z
from dnav_ros.perception.history import ScanHistory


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
    """Eqs. 2-8 for one control tick, batched over B environments (B = 1 onboard), by the
    history's backend (:mod:`dnav_ros.perception.backends`).

    Frames are processed in ring-buffer order; only the small per-frame results (grids and
    sampled points) are put in time order, so no stored point is copied per tick.
    """
    return history.ops.observe(cfg, history, position, velocity, acceleration, target,
                               target_is_final)


def action_to_velocity(action: Tensor, psi0: Tensor, max_speed: float) -> Tensor:
    """Normalised action [B,3] in [-1,1] (goal-aligned frame) -> world ENU velocity [B,3].

    Scaled by v_max (Sec. III.F), with the norm clamped to v_max too: three axes at full scale
    would otherwise ask for sqrt(3) v_max.
    """
    v = rotate_z(action.clamp(-1.0, 1.0) * max_speed, psi0)  # goal-aligned -> ENU
    speed = v.norm(dim=-1, keepdim=True)
    return v * (max_speed / speed.clamp_min(max_speed))


def velocity_to_action(velocity: Tensor, psi0: Tensor, max_speed: float) -> Tensor:
    """World ENU velocity [B,3] -> the normalised goal-aligned action: the inverse of
    :func:`action_to_velocity` for any velocity within v_max (how a command that did not come
    from the policy, a planner's or a pilot's, is fed to the simulator)."""
    return rotate_z(velocity, -psi0) / max_speed
