"""Spherical depth grid of the aligned history (eqs. 2-5), with each point's bin (eq. 7).

Works on the levelled scans of :class:`~dnav_ros.perception.history.ScanHistory` in storage
(slot) order; callers put the small per-frame results in time order, never the point tensors.
The per-point work is a fixed chain of contiguous elementwise ops with no boolean masks (those
are several times slower than float maths on CPU): points to drop are steered into spill cells
of an extended grid instead, and the grid is cropped afterwards.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from dnav_ros.perception.config import PerceptionConfig

# The extended grid: rows 0 and H+1 catch points below/above the vertical FOV; three copies of
# the W azimuth columns absorb phi_h - psi_0 + 3 pi in [pi, 5 pi) without a per-point modulo;
# a second half catches points beyond r_s.
_AZIMUTH_COPIES = 3


class Projection(NamedTuple):
    """Per-frame results in slot order: depth [B,T,H,W] (m) and each point's bin [B,T,N]
    (eq. 7's n * n_bins_azimuth + m; n_bins for a point outside r_s or the FOV)."""

    depth: Tensor
    point_bin: Tensor


_BIN_LUT: dict[tuple[PerceptionConfig, torch.device], Tensor] = {}


def bin_lookup(cfg: PerceptionConfig, device: torch.device) -> Tensor:
    """Extended cell -> bin index (m = u // du_bin, n = v // dv_bin; eq. 7), spill -> n_bins."""
    key = (cfg, device)
    if key not in _BIN_LUT:
        h, w = cfg.n_elevation, cfg.n_azimuth
        row = torch.arange(h + 2)[:, None].expand(h + 2, _AZIMUTH_COPIES * w)
        col = torch.arange(_AZIMUTH_COPIES * w)[None, :].expand(h + 2, -1) % w
        v = row - 1
        bins = (v // cfg.bin_elevation_cells) * cfg.n_bins_azimuth + col // cfg.bin_azimuth_cells
        bins = torch.where((v >= 0) & (v < h), bins, cfg.n_bins).reshape(-1)
        spill = torch.full_like(bins, cfg.n_bins)
        _BIN_LUT[key] = torch.cat((bins, spill)).to(device)
    return _BIN_LUT[key]


def project(
    cfg: PerceptionConfig,
    points: Tensor,
    offsets: Tensor,
    psi0: Tensor,
) -> Projection:
    """Align every stored scan to the current goal-aligned frame and grid it.

    points [B,T,3,N] levelled scans, offsets [B,T,3] = p_{t-k} - p_t (eq. 3's translation),
    psi0 [B] the reference yaw. Eq. 2's final rotation R_z(-psi_0) is a rotation about z, so it
    leaves ranges and elevations unchanged and only shifts the azimuth by -psi_0: it is applied
    to phi_h here, and to coordinates only for the few sampled points.

    Eq. 4: d = |p|, phi_h = atan2(y, x), theta_v = asin(z / d). Points with d > r_s are
    truncated and points with theta_v outside [theta_min, theta_max) dropped. Eq. 5:
    u = floor((phi_h - psi_0 + pi) / d_phi) mod W, so column W/2 looks along psi_0 (at the goal),
    v = floor((theta_v - theta_min) / d_theta). Cell depth = min d of its points, r_s if empty.

    Torch (:mod:`~dnav_ros.perception.backends`); ``kernels.grid`` is the numba one,
    which also takes ``counts`` [B,T], the stored points of each scan, to skip the padding that
    the range test drops here.
    """
    b, t, _, n = points.shape
    h, w = cfg.n_elevation, cfg.n_azimuth
    r_s = cfg.sensing_radius
    wide = _AZIMUTH_COPIES * w
    ext = (h + 2) * wide

    xyz = points + offsets[..., None]
    x, y, z = xyz.unbind(2)
    range2 = torch.addcmul(torch.addcmul(x * x, y, y), z, z)
    dist = range2.sqrt()
    elevation = torch.asin((z / dist.clamp_min(1e-9)).clamp_(-1.0, 1.0))
    v = ((elevation - math.radians(cfg.elevation_min_deg)) / cfg.elevation_step).floor_()
    v = v.clamp_(-1.0, float(h)).add_(1.0)  # 0 and H+1 are the spill rows
    u = torch.atan2(y, x).sub_((psi0 - 3.0 * math.pi)[:, None, None]).div_(cfg.azimuth_step)
    u = u.floor_().clamp_(0.0, float(wide - 1))
    # 1.0 for d > r_s, else 0.0: the scaled difference saturates for any positive margin.
    beyond = (range2 - r_s * r_s).mul_(1e30).clamp_(0.0, 1.0)
    cell = v.mul_(wide).add_(u).add_(beyond.mul_(ext)).long()

    grid = torch.full((b * t, 2 * ext), r_s, dtype=points.dtype, device=points.device)
    grid.scatter_reduce_(1, cell.reshape(b * t, n), dist.reshape(b * t, n), reduce="amin")
    depth = grid[:, wide : wide + h * wide].reshape(b, t, h, _AZIMUTH_COPIES, w).amin(3)
    return Projection(depth, bin_lookup(cfg, points.device)[cell.reshape(b, t, n)])
