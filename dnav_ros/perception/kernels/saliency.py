"""Eqs. 6-7 and Sec. III.D on the numba backend: temporal saliency and Top-K bins
(:func:`saliency`), centroid-nearest sampling of the selected bins (:func:`sample`, the
kernel of :func:`~dnav_ros.perception.saliency.sample_bins`)."""

from __future__ import annotations

import numba as nb
import numpy as np
import torch
from torch import Tensor

from dnav_ros.jit import JIT, launch
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.kernels.projection import frame_counts


@nb.njit(**JIT)
def _sample_frame(points, count, offset, point_bin, rank, out, mask, total, member, best_d,
                  best_i, member_rank):
    """Centroid-nearest sampling in one frame for every selected bin (rank[bin] = its slot,
    K for the others): one pass over the points lists the members and their ranks, the next
    ones sum and rank only those. total [K,4], member/member_rank [>= count], best_d/best_i
    [K,S]: scratch."""
    k, s = out.shape[0], out.shape[1]
    ox, oy, oz = offset[0], offset[1], offset[2]
    # Members first, by branch-free compaction (membership is as random as the scan pattern,
    # so a branch per point would mispredict often), then their sums.
    m = 0
    for i in range(count):
        r = rank[point_bin[i]]
        member[m] = i
        member_rank[m] = r
        m += r < k
    total[:] = 0.0  # x, y, z, count
    for j in range(m):
        i = member[j]
        r = member_rank[j]
        total[r, 0] += points[0, i] + ox
        total[r, 1] += points[1, i] + oy
        total[r, 2] += points[2, i] + oz
        total[r, 3] += 1.0
    for r in range(k):
        total[r, :3] /= max(total[r, 3], 1.0)
    best_d[:] = np.inf
    best_i[:] = 0
    for j in range(m):
        i = member[j]
        r = member_rank[j]
        dx = points[0, i] + ox - total[r, 0]
        dy = points[1, i] + oy - total[r, 1]
        dz = points[2, i] + oz - total[r, 2]
        d = dx * dx + dy * dy + dz * dz
        if d >= best_d[r, s - 1]:
            continue
        # Insertion into the sorted S nearest after every entry <= d (equal distances keep
        # point order): the slot by counting and the shift without a data-dependent exit, which
        # mispredicted on most insertions.
        q = 0
        for p in range(s - 1):
            q += best_d[r, p] <= d
        for p in range(s - 1, 0, -1):
            if p > q:
                best_d[r, p] = best_d[r, p - 1]
                best_i[r, p] = best_i[r, p - 1]
        best_d[r, q] = d
        best_i[r, q] = i
    for r in range(k):
        for q in range(s):
            valid = q < total[r, 3]
            mask[r, q] = valid
            i = best_i[r, q]
            out[r, q, 0] = points[0, i] + ox if valid else 0.0
            out[r, q, 1] = points[1, i] + oy if valid else 0.0
            out[r, q, 2] = points[2, i] + oz if valid else 0.0


@nb.njit(**JIT)
def _ranks(selected, n_bins):
    """rank[b, bin] = the bin's slot among env b's selected, K for the others (and none)."""
    ranks = np.full((selected.shape[0], n_bins + 1), selected.shape[1], np.int64)
    for b in range(selected.shape[0]):
        for r in range(selected.shape[1]):
            ranks[b, selected[b, r]] = r
    return ranks


@nb.njit(**JIT)
def _sample_frames(lo, hi, points, counts, offsets, point_bin, ranks, out, mask):
    """Frames lo..hi-1 of the flattened B x T, with one scratch allocation for all of them."""
    n_t, k, s = points.shape[1], out.shape[2], out.shape[3]
    total, member = np.empty((k, 4)), np.empty(points.shape[3], np.int64)
    best_d, best_i = np.empty((k, s)), np.empty((k, s), np.int64)
    member_rank = np.empty(points.shape[3], np.int64)
    for f in range(lo, hi):
        b, t = f // n_t, f % n_t
        _sample_frame(points[b, t], counts[b, t], offsets[b, t], point_bin[b, t], ranks[b],
                      out[b, t], mask[b, t], total, member, best_d, best_i, member_rank)


@nb.njit(parallel=True, **JIT)
def _sample_parallel(chunks, points, counts, offsets, point_bin, ranks, out, mask):
    frames = points.shape[0] * points.shape[1]
    for c in nb.prange(chunks):
        _sample_frames(c * frames // chunks, (c + 1) * frames // chunks, points, counts, offsets,
                       point_bin, ranks, out, mask)


def sample(
    cfg: PerceptionConfig,
    points: Tensor,
    offsets: Tensor,
    point_bin: Tensor,
    selected: Tensor,
    counts: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Sampled points [B,T,K,S,3] (shifted levelled axes) and mask [B,T,K,S]; the arguments and
    meaning of :func:`dnav_ros.perception.saliency.sample_bins`."""
    b, t = points.shape[:2]
    k, s = cfg.top_k, cfg.n_sample
    ranks = _ranks(selected.numpy(), cfg.n_bins)
    out = np.empty((b, t, k, s, 3), np.float32)
    mask = np.empty((b, t, k, s), np.bool_)
    args = (points.numpy(), frame_counts(points, counts), offsets.float().numpy(),
            point_bin.numpy(), ranks, out, mask)
    launch(_sample_frames, _sample_parallel, b * t, args)
    return torch.from_numpy(out), torch.from_numpy(mask)


@nb.njit(**JIT)
def _saliency(depth_slots, order, bin_rows, bin_cols, top_k, r_s, depth, bins, selected):
    """Eqs. 6-7 and the Top-K choice of :func:`~dnav_ros.perception.saliency.top_bins` for
    each env: the grids in time order, S = sum_k |D_k - D_k+1| per cell, its max per bin, and
    the K bins of highest S (ties to the nearest return, then the lowest index)."""
    n_b, n_t, n_h, n_w = depth_slots.shape
    n_be, n_ba = bins.shape[1], bins.shape[2]
    score = np.empty(n_be * n_ba, np.float32)
    for b in range(n_b):
        for k in range(n_t):
            depth[b, k] = depth_slots[b, order[b, k]]
        bins[b] = 0.0  # S >= 0, so 0 is the identity of the max (and S = 0 for one frame)
        for v in range(n_h):
            for u in range(n_w):
                sal = np.float32(0.0)
                for k in range(n_t - 1):
                    sal += abs(depth[b, k, v, u] - depth[b, k + 1, v, u])
                n, m = v // bin_rows, u // bin_cols
                bins[b, n, m] = max(bins[b, n, m], sal)
        for n in range(n_be):
            for m in range(n_ba):
                nearest = depth[b, 0, n * bin_rows, m * bin_cols]
                for v in range(n * bin_rows, (n + 1) * bin_rows):
                    for u in range(m * bin_cols, (m + 1) * bin_cols):
                        nearest = min(nearest, depth[b, 0, v, u])
                index = n * n_ba + m
                # The float32 expression of top_bins, so equal saliencies break ties alike.
                nearness = np.float32(1.0) - nearest / r_s
                score[index] = (bins[b, n, m] + np.float32(1e-4) * nearness) - np.float32(
                    1e-7
                ) * np.float32(index)
        for r in range(top_k):
            best = 0
            for j in range(1, score.shape[0]):
                if score[j] > score[best]:
                    best = j
            selected[b, r] = best
            score[best] = -np.inf


def saliency(
    cfg: PerceptionConfig, depth_slots: Tensor, order: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Time-ordered depth [B,T,H,W], bin saliency [B,H/dv,W/du] and the Top-K bins [B,K]: the
    results of cell_saliency, bin_saliency and top_bins in one pass over the small grids."""
    b, t, h, w = depth_slots.shape
    depth = np.empty((b, t, h, w), np.float32)
    bins = np.empty((b, cfg.n_bins_elevation, cfg.n_bins_azimuth), np.float32)
    selected = np.empty((b, cfg.top_k), np.int64)
    _saliency(depth_slots.numpy(), order.numpy(), cfg.bin_elevation_cells, cfg.bin_azimuth_cells,
              cfg.top_k, np.float32(cfg.sensing_radius), depth, bins, selected)
    return torch.from_numpy(depth), torch.from_numpy(bins), torch.from_numpy(selected)
