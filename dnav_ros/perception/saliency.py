"""Saliency-driven refinement for the local branch (Sec. III.D, eqs. 6-7).

Temporal saliency per cell, max-aggregation into bins, Top-K bins, and centroid-nearest sampling
of raw points from each selected bin in each history frame, retrieved by the bin index assigned
during projection (no clustering).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from dnav_ros.perception.config import PerceptionConfig


def cell_saliency(depth: Tensor) -> Tensor:
    """Eq. 6 generalised to T frames: S = sum_k |D_{t-k} - D_{t-k-1}|, [B,T,H,W] -> [B,H,W].

    depth is ordered current first. For T = 3 this is exactly the paper's two-term sum; with a
    single frame there is no temporal difference and S = 0 everywhere.
    """
    if depth.shape[1] < 2:
        return torch.zeros_like(depth[:, 0])
    return (depth[:, :-1] - depth[:, 1:]).abs().sum(1)


def bin_saliency(cfg: PerceptionConfig, saliency: Tensor) -> Tensor:
    """Eq. 7: S_{m,n} = max over the cells of bin B_{m,n}; [B,H,W] -> [B, H/dv, W/du]."""
    return F.max_pool2d(
        saliency[:, None], kernel_size=(cfg.bin_elevation_cells, cfg.bin_azimuth_cells)
    )[:, 0]


def top_bins(cfg: PerceptionConfig, bins: Tensor, current_depth: Tensor) -> Tensor:
    """Indices [B,K] (n * n_bins_azimuth + m) of the K most salient bins, highest first.

    Ties -- a static scene has S = 0 everywhere -- go to the bins with the nearest return in
    the current grid [B,H,W], then to the lowest index, so the local branch looks at the
    closest structure rather than at an arbitrary bin. The tie-breakers are scaled far below
    any real depth difference (1e-4 m), so they never reorder bins of different saliency.
    """
    b = bins.shape[0]
    nearness = 1.0 - bin_saliency(cfg, -current_depth).neg() / cfg.sensing_radius  # [0, 1]
    index = torch.arange(cfg.n_bins, device=bins.device, dtype=bins.dtype)
    score = bins.reshape(b, -1) + 1e-4 * nearness.reshape(b, -1) - 1e-7 * index
    return torch.topk(score, cfg.top_k, dim=1).indices


class BinSamples(NamedTuple):
    """Sampled points [B,T,K,S,3] (slot order, shifted-levelled axes) and validity [B,T,K,S]."""

    points: Tensor
    mask: Tensor


_PENALTY = 1.0e12  # m^2 added to the distance of a point outside the bin being sampled


def sample_bins(
    cfg: PerceptionConfig,
    points: Tensor,
    offsets: Tensor,
    point_bin: Tensor,
    selected: Tensor,
) -> BinSamples:
    """Centroid-nearest sampling (Sec. III.D): per selected bin and frame, the N_sample points
    nearest the centroid c_B of that bin's points in that frame; zero-padded, with a mask, when
    the bin holds fewer.

    points [B,T,3,N] levelled scans and offsets [B,T,3] as for
    :func:`~dnav_ros.perception.projection.project`, point_bin [B,T,N] its per-point bins,
    selected [B,K]. The torch backend; ``kernels.sample`` is the numba one.

    In torch, a per-env bin -> rank table gives every point its bin's rank among the selected in
    one gather; membership is a float weight and distances use |x|^2 - 2 x.c + |c|^2, so the
    per-bin work is two batched matmuls and one top-k.
    """
    b, t, _, n = points.shape
    k, s = cfg.top_k, cfg.n_sample
    flat_xyz = (points + offsets[..., None]).reshape(b * t, 3, n)
    x, y, z = flat_xyz.unbind(1)
    range2 = torch.addcmul(torch.addcmul(x * x, y, y), z, z)[:, None]  # [BT,1,N], no reduction
    # Rank of each bin among the selected ones (K for the rest), looked up per point.
    rank = torch.full((b, cfg.n_bins + 1), k, dtype=points.dtype, device=points.device)
    arange_k = torch.arange(k, dtype=points.dtype, device=points.device)
    rank.scatter_(1, selected, arange_k.expand(b, k))
    point_rank = rank.gather(1, point_bin.reshape(b, t * n).long()).reshape(b * t, 1, n)
    outside = (point_rank - arange_k.reshape(1, k, 1)).abs_().clamp_(max=1.0)  # 0 member
    weight = 1.0 - outside
    count = weight.sum(-1, keepdim=True)  # [BT,K,1]
    centroid = torch.bmm(weight, flat_xyz.transpose(1, 2)) / count.clamp_min(1.0)  # [BT,K,3]
    dist2 = torch.baddbmm(range2, centroid, flat_xyz, alpha=-2.0)
    dist2.add_(centroid.square().sum(-1, keepdim=True)).add_(outside.mul_(_PENALTY))
    if n < s:  # fewer stored points than samples: pad so that topk is defined
        dist2 = F.pad(dist2, (0, s - n), value=_PENALTY)
        flat_xyz = F.pad(flat_xyz, (0, s - n))
    nearest = torch.topk(dist2, s, dim=-1, largest=False, sorted=True)
    # The j-th nearest is a member iff the bin holds more than j points.
    mask = torch.arange(s, device=points.device) < count
    idx = nearest.indices.reshape(b * t, 1, k * s).expand(-1, 3, -1)
    picked = flat_xyz.gather(2, idx).reshape(b * t, 3, k, s).permute(0, 2, 3, 1)
    picked = picked * mask[..., None]
    return BinSamples(picked.reshape(b, t, k, s, 3), mask.reshape(b, t, k, s))
