"""Compiled (numba) CPU path of the perception: the per-point work -- levelling and storing a
scan (eq. 2), gridding the aligned history (eqs. 3-5, 7), centroid-nearest sampling (Sec.
III.D) -- and the small per-tick steps around it -- psi_0 and the way-goal state (eq. 8),
saliency and Top-K (eqs. 6-7), the goal-frame reordering of the samples.

Same semantics as the torch implementation (:mod:`~dnav_ros.perception.history`,
``projection``, ``saliency``, ``waygoal``, ``observation``), which stays the reference and the
CUDA path; the perception tests run on both, and ``test_perception_kernels`` compares them
piece by piece. On a CPU the torch version is bound by per-op dispatch (~200 ops of 3-10 us per
onboard tick) and by a dozen passes over the points; here each point is touched two or three
times and a tick is a handful of calls.

Cell indices come from a branch-free polynomial atan2 in float32, so the point loop vectorises
(8 lanes); torch decides cells with its own float32 atan2/asin. The two paths can therefore
differ for a point within ~1e-6 rad of a cell edge, and only there.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch
from torch import Tensor

from dnav_ros.jit import INLINE, JIT, launch
from dnav_ros.perception.config import PerceptionConfig

EDGE_TOLERANCE = 1e-6  # rad: about float32 resolution; see _cells_frame


# atan(a) = a * P(a^2) on [0, 1], least squares on Chebyshev nodes: max error 1e-9 rad in float64,
# float32 rounding (~1e-7 rad) in the float32 loop below.
_ATAN = tuple(np.float32(c) for c in (
    0.9999999841273958, -0.33333194735780913, 0.19996625981582908, -0.14248418055929127,
    0.10882235116624223, -0.08222721954404717, 0.055144646947767134, -0.028581811716049312,
    0.009606519305872476, -0.0015164396580299548,
))
_F0, _PI, _TWO_PI, _HALF_PI = (np.float32(v) for v in (0.0, math.pi, 2 * math.pi, math.pi / 2))
_TOLERANCE = np.float32(EDGE_TOLERANCE)


@nb.njit(**JIT)
def _atan2_abs(ay, ax):
    """atan2(ay, ax) for float32 ay, ax >= 0, in [0, pi/2]: branch-free so the point loop
    vectorises (8 lanes of float32)."""
    a = min(ay, ax) / max(max(ay, ax), np.float32(1e-30))
    s = a * a
    c = _ATAN
    p = c[9]
    for k in range(8, -1, -1):
        p = p * s + c[k]
    r = a * p
    return _HALF_PI - r if ay > ax else r


@nb.njit(**JIT)
def _cells_frame(points, count, offset, cos_b, sin_b, r2_max, phi_scale, theta_min,
                 theta_scale, n_elevation, n_azimuth, cell, dist):
    """Eqs. 3-5 per point, vectorised float32: the cell v * W + u (H * W: dropped) and d.

    u = floor((phi_h - psi_0 + pi) / d_phi) mod W with phi_h - psi_0 + pi the angle of (x, y)
    rotated by beta = pi - psi_0; v = floor((theta_v - theta_min) / d_theta) with theta_v from
    atan2(z, |xy|) (= asin(z / d)). EDGE_TOLERANCE is added before each floor: a point that
    close to a cell edge counts as on it and takes the cell the edge starts, as floor does for
    a point exactly on it. Without it, rounding would decide -- a point straight at the goal
    (on the edge of column W/2) would land on either side depending on how psi_0 was rounded.
    """
    ox, oy, oz = offset[0], offset[1], offset[2]
    dropped = n_elevation * n_azimuth
    for i in range(count):
        x = points[0, i] + ox
        y = points[1, i] + oy
        z = points[2, i] + oz
        rho2 = x * x + y * y
        range2 = rho2 + z * z
        origin = rho2 == _F0  # atan2(0, 0) = 0: phi_h = 0, the direction (cos, sin)(beta)
        xr = cos_b if origin else cos_b * x - sin_b * y
        yr = sin_b if origin else sin_b * x + cos_b * y
        alpha = _atan2_abs(abs(yr), abs(xr))
        alpha = _PI - alpha if xr < _F0 else alpha
        alpha = _TWO_PI - alpha if yr < _F0 else alpha  # [0, 2 pi]
        u = np.int32((alpha + _TOLERANCE) * phi_scale)
        u = u - n_azimuth if u >= n_azimuth else u
        theta = _atan2_abs(abs(z), np.sqrt(rho2))
        theta = -theta if z < _F0 else theta
        v = np.int32(np.floor((theta - theta_min + _TOLERANCE) * theta_scale))
        keep = (range2 <= r2_max) & (v >= 0) & (v < n_elevation)
        cell[i] = v * n_azimuth + u if keep else dropped
        dist[i] = np.sqrt(range2)


@nb.njit(**JIT)
def _grid_frame(points, count, offset, cos_b, sin_b, consts, ints, cell_bin, depth, point_bin,
                cell, dist):
    """One frame of ``count`` stored points (the padding after them is never gridded):
    per-point cells (vectorised pass), then the min-range scatter of eq. 5 and each point's bin
    (eq. 7) through the cell -> bin table (a scalar pass, branch-free). ``cell`` and ``dist``
    are scratch of at least ``count`` entries."""
    n_elevation, n_azimuth = ints[0], ints[1]
    _cells_frame(points, count, offset, cos_b, sin_b, consts[0], consts[1], consts[2],
                 consts[3], n_elevation, n_azimuth, cell, dist)
    flat = depth.reshape(-1)  # H * W cells plus one that collects the dropped points
    for i in range(count):
        c = cell[i]
        flat[c] = min(flat[c], dist[i])
        point_bin[i] = cell_bin[c]
    point_bin[count:] = cell_bin[-1]


@nb.njit(**JIT)
def _grid_frames(lo, hi, points, counts, offsets, cos_b, sin_b, consts, ints, cell_bin, depth,
                 point_bin):
    """Frames lo..hi-1 of the flattened B x T, with one scratch allocation for all of them
    (numba's allocator costs about a microsecond, as much as gridding 200 points)."""
    n_t = points.shape[1]
    cell = np.empty(points.shape[3], np.int32)
    dist = np.empty(points.shape[3], np.float32)
    for f in range(lo, hi):
        b, t = f // n_t, f % n_t
        _grid_frame(points[b, t], counts[b, t], offsets[b, t], cos_b[b], sin_b[b], consts,
                    ints, cell_bin, depth[b, t], point_bin[b, t], cell, dist)


@nb.njit(parallel=True, **JIT)
def _grid_parallel(chunks, points, counts, offsets, cos_b, sin_b, consts, ints, cell_bin, depth,
                   point_bin):
    frames = points.shape[0] * points.shape[1]
    for c in nb.prange(chunks):
        _grid_frames(c * frames // chunks, (c + 1) * frames // chunks, points, counts, offsets,
                     cos_b, sin_b, consts, ints, cell_bin, depth, point_bin)


_TABLES: dict[PerceptionConfig, tuple[np.ndarray, ...]] = {}


def _tables(cfg: PerceptionConfig) -> tuple[np.ndarray, ...]:
    """Scalars of eqs. 4-5 and the cell -> bin table of eq. 7 (the extra dropped cell maps to
    n_bins)."""
    if cfg not in _TABLES:
        consts = np.array(
            [
                cfg.sensing_radius**2,
                1.0 / cfg.azimuth_step,
                math.radians(cfg.elevation_min_deg),
                1.0 / cfg.elevation_step,
            ],
            dtype=np.float32,
        )
        ints = np.array([cfg.n_elevation, cfg.n_azimuth], dtype=np.int32)
        v, u = np.divmod(np.arange(cfg.n_elevation * cfg.n_azimuth), cfg.n_azimuth)
        cell_bin = (v // cfg.bin_elevation_cells) * cfg.n_bins_azimuth + u // cfg.bin_azimuth_cells
        cell_bin = np.append(cell_bin, cfg.n_bins).astype(np.int32)
        _TABLES[cfg] = (consts, ints, cell_bin)
    return _TABLES[cfg]


def _counts(points: Tensor, counts: Tensor | None) -> np.ndarray:
    """Points to visit per frame [B,T]: the stored counts, or every column."""
    b, t, _, n = points.shape
    if counts is None:
        return np.full((b, t), n, np.int64)
    return np.minimum(counts.numpy(), n)


def grid(
    cfg: PerceptionConfig,
    points: Tensor,
    offsets: Tensor,
    psi0: Tensor,
    counts: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Depth grids [B,T,H,W] and each point's bin [B,T,N] (int32, n_bins for none); the
    arguments and meaning of :func:`dnav_ros.perception.projection.project`."""
    b, t, _, n = points.shape
    h, w = cfg.n_elevation, cfg.n_azimuth
    consts, ints, cell_bin = _tables(cfg)
    beta = math.pi - psi0.double().numpy()  # float64 trigonometry, float32 per point
    depth = np.full((b, t, h * w + 1), cfg.sensing_radius, np.float32)
    point_bin = np.empty((b, t, n), np.int32)
    args = (points.numpy(), _counts(points, counts), offsets.float().numpy(),
            np.cos(beta).astype(np.float32), np.sin(beta).astype(np.float32), consts, ints,
            cell_bin, depth, point_bin)
    launch(_grid_frames, _grid_parallel, b * t, args)
    return torch.from_numpy(depth[..., : h * w].reshape(b, t, h, w)), torch.from_numpy(point_bin)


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
    args = (points.numpy(), _counts(points, counts), offsets.float().numpy(), point_bin.numpy(),
            ranks, out, mask)
    launch(_sample_frames, _sample_parallel, b * t, args)
    return torch.from_numpy(out), torch.from_numpy(mask)


@nb.njit(**JIT)
def _level_frame(points_body, valid, rotation, keep_radius2, far, out):
    """Eq. 2 without the final yaw for one scan: body -> levelled world axes, the points kept
    (finite, valid, within keep_radius) moved to the front in order, the rest set to ``far``.
    An empty ``valid`` means every point is valid."""
    all_valid = valid.shape[0] == 0
    n = 0
    for i in range(points_body.shape[0]):
        px, py, pz = points_body[i, 0], points_body[i, 1], points_body[i, 2]
        x = rotation[0, 0] * px + rotation[0, 1] * py + rotation[0, 2] * pz
        y = rotation[1, 0] * px + rotation[1, 1] * py + rotation[1, 2] * pz
        z = rotation[2, 0] * px + rotation[2, 1] * py + rotation[2, 2] * pz
        # NaN fails the comparison, inf exceeds the radius: both are dropped. Branch-free
        # compaction: every point is written at n, n advances only past the kept ones.
        keep = (all_valid or valid[i]) & (x * x + y * y + z * z <= keep_radius2)
        out[0, n], out[1, n], out[2, n] = x, y, z
        n += keep
    out[:, n:] = far
    return n


def _valid(valid: Tensor | None, *batch: int) -> np.ndarray:
    """The validity mask for the kernels; an empty last axis stands for "all valid" (no mask
    to build)."""
    return np.empty((*batch, 0), np.bool_) if valid is None else valid.numpy()


def level_one(
    points_body: Tensor, valid: Tensor | None, rotation: Tensor, keep_radius: float, far: float
) -> Tensor:
    """The kept levelled points [3,n] of one scan (points_body [N,3], valid [N] or None,
    rotation [3,3]); see :meth:`dnav_ros.perception.history.ScanHistory.push`."""
    out = np.empty((3, points_body.shape[0]), np.float32)
    n = _level_frame(points_body.float().numpy(), _valid(valid), rotation.float().numpy(),
                     keep_radius**2, far, out)
    return torch.from_numpy(out[:, :n])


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


@nb.njit(**JIT)
def _goal_frame(points, mask, order, cos_psi, sin_psi, out, out_mask):
    """Slot-ordered samples [B,T,K,S,3] -> time-ordered [B,K,T,S,3] in the goal-aligned frame
    (eq. 2's R_z(-psi_0)), masks likewise."""
    n_b, n_t, n_k, n_s = mask.shape
    for b in range(n_b):
        c, s = cos_psi[b], sin_psi[b]
        for k in range(n_t):
            slot = order[b, k]
            for r in range(n_k):
                for q in range(n_s):
                    x, y = points[b, slot, r, q, 0], points[b, slot, r, q, 1]
                    out[b, r, k, q, 0] = c * x + s * y
                    out[b, r, k, q, 1] = c * y - s * x
                    out[b, r, k, q, 2] = points[b, slot, r, q, 2]
                    out_mask[b, r, k, q] = mask[b, slot, r, q]


def goal_frame(
    points: Tensor, mask: Tensor, order: Tensor, psi0: Tensor
) -> tuple[Tensor, Tensor]:
    """What observe does with the sampled points of sample_bins: frames into time order, points
    into the goal-aligned frame; [B,K,T,S,3] and [B,K,T,S]."""
    b, t, k, s = mask.shape
    out = np.empty((b, k, t, s, 3), np.float32)
    out_mask = np.empty((b, k, t, s), np.bool_)
    angle = psi0.double().numpy()
    _goal_frame(points.numpy(), mask.numpy(), order.numpy(), np.cos(angle).astype(np.float32),
                np.sin(angle).astype(np.float32), out, out_mask)
    return torch.from_numpy(out), torch.from_numpy(out_mask)


@nb.njit(**JIT)
def _store_frames(lo, hi, points_body, valid, rotation, keep_radius2, far, slot, fill, points,
                  counts):
    for b in range(lo, hi):
        if slot[b] < 0:
            continue
        n = _level_frame(points_body[b], valid[b], rotation[b], keep_radius2, far,
                         points[b, slot[b]])
        counts[b, slot[b]] = n
        if fill[b]:
            for t in range(points.shape[1]):
                if t != slot[b]:
                    points[b, t] = points[b, slot[b]]
                    counts[b, t] = n


@nb.njit(parallel=True, **JIT)
def _store_parallel(chunks, points_body, valid, rotation, keep_radius2, far, slot, fill, points,
                    counts):
    n = points_body.shape[0]
    for c in nb.prange(chunks):
        _store_frames(c * n // chunks, (c + 1) * n // chunks, points_body, valid, rotation,
                      keep_radius2, far, slot, fill, points, counts)


def store(
    points_body: Tensor,
    valid: Tensor | None,
    rotation: Tensor,
    keep_radius: float,
    far: float,
    slot: Tensor,
    fill: Tensor,
    points: Tensor,
    counts: Tensor,
) -> None:
    """:func:`level` written straight into a history's ring buffer: env b's scan into
    points[b, slot[b]] (slot -1: no scan this tick), and into every slot when fill[b]; counts
    [B,T] updated. ``points`` must hold at least N columns (the caller checks)."""
    b = points_body.shape[0]
    args = (points_body.float().numpy(), _valid(valid, b), rotation.float().numpy(),
            keep_radius**2, far, slot.numpy(), fill.numpy(), points.numpy(), counts.numpy())
    launch(_store_frames, _store_parallel, b, args)


@nb.njit(**JIT)
def _reference(b, position, target, positions, psi0, offsets):
    """Env b's psi_0 (Sec. III.C, float32) and eq. 3's offsets p_t-k - p_t of its frames."""
    psi0[b] = math.atan2(target[b, 1] - position[b, 1], target[b, 0] - position[b, 0])
    for k in range(positions.shape[1]):
        for j in range(3):
            offsets[b, k, j] = positions[b, k, j] - position[b, j]


@nb.njit(**JIT)
def _scan_depths(points_body, valid, rotation, keep_radius2, far, scan_position, position, target,
                 consts, ints, cell_bin, depth):
    """Per env: its scan levelled as a history stores it, then gridded from the current pose
    as a one-frame history's newest frame is -- the same helpers, so the same bits."""
    n_b, n = points_body.shape[0], points_body.shape[1]
    psi0, offsets = np.empty(n_b, np.float32), np.empty((n_b, 1, 3), np.float32)
    levelled = np.empty((3, n), np.float32)
    point_bin, cell, dist = np.empty(n, np.int32), np.empty(n, np.int32), np.empty(n, np.float32)
    for b in range(n_b):
        count = _level_frame(points_body[b], valid[b], rotation[b], keep_radius2, far, levelled)
        _reference(b, position, target, scan_position, psi0, offsets)
        beta = math.pi - np.float64(psi0[b])  # float64 trigonometry, float32 per point (grid)
        _grid_frame(levelled, count, offsets[b, 0], np.float32(math.cos(beta)),
                    np.float32(math.sin(beta)), consts, ints, cell_bin, depth[b], point_bin,
                    cell, dist)


def scan_depth(
    cfg: PerceptionConfig,
    points_body: Tensor,
    valid: Tensor | None,
    rotation: Tensor,
    keep_radius: float,
    far: float,
    scan_position: Tensor,
    position: Tensor,
    target: Tensor,
) -> Tensor:
    """:func:`~dnav_ros.perception.observation.scan_depth` in one call: [B,H,W]."""
    b = points_body.shape[0]
    h, w = cfg.n_elevation, cfg.n_azimuth
    consts, ints, cell_bin = _tables(cfg)
    depth = np.full((b, h * w + 1), cfg.sensing_radius, np.float32)
    _scan_depths(points_body.float().numpy(), _valid(valid, b), rotation.float().numpy(),
                 keep_radius**2, far, scan_position.float().numpy()[:, None],
                 position.float().numpy(), target.float().numpy(), consts, ints, cell_bin, depth)
    return torch.from_numpy(depth[:, : h * w].reshape(b, h, w))


@nb.njit(**INLINE)
def _unit_clamp(a):
    """Clamp to [-1, 1] keeping NaN a NaN (as torch.clamp), so a broken policy output still
    reads as non-finite downstream."""
    return np.float32(-1.0) if a < -1.0 else np.float32(1.0) if a > 1.0 else a


@nb.njit(**JIT)
def _action_velocity(action, psi0, max_speed, out):
    vmax = np.float32(max_speed)
    for b in range(action.shape[0]):
        x, y, z = _unit_clamp(action[b, 0]) * vmax, _unit_clamp(action[b, 1]) * vmax, \
            _unit_clamp(action[b, 2]) * vmax
        c, s = math.cos(psi0[b]), math.sin(psi0[b])
        vx, vy = c * x - s * y, s * x + c * y
        k = vmax / max(math.sqrt(vx * vx + vy * vy + z * z), vmax)
        out[b, 0], out[b, 1], out[b, 2] = vx * k, vy * k, z * k


def action_velocity(action: Tensor, psi0: Tensor, max_speed: float) -> Tensor:
    """:func:`~dnav_ros.perception.observation.action_to_velocity` in one call."""
    out = np.empty((action.shape[0], 3), np.float32)
    _action_velocity(action.float().numpy(), psi0.float().numpy(), max_speed, out)
    return torch.from_numpy(out)


@nb.njit(**JIT)
def _goal_state(position, velocity, acceleration, target, final, positions, head, max_speed,
                psi0, offsets, order, state):
    """Per env: psi_0 (Sec. III.C), eq. 3's offsets p_t-k - p_t, the slot of each frame, and
    eq. 8's s_t = [e_hat, d_xy, d_z, v', a', v_max, c] in the goal-aligned frame."""
    n_t = positions.shape[1]
    for b in range(position.shape[0]):
        _reference(b, position, target, positions, psi0, offsets)
        dx, dy, dz = (target[b, 0] - position[b, 0], target[b, 1] - position[b, 1],
                      target[b, 2] - position[b, 2])
        angle = psi0[b]
        c, s = math.cos(angle), math.sin(angle)
        for k in range(n_t):
            order[b, k] = (head[b] - k) % n_t
        # Row vectors times R_z(psi_0), as way_goal_state: (x c + y s, y c - x s, z).
        rx, ry = dx * c + dy * s, dy * c - dx * s
        norm = math.sqrt(rx * rx + ry * ry + dz * dz)
        scale = 1.0 / norm if norm > 1e-6 else 0.0
        state[b, 0], state[b, 1], state[b, 2] = rx * scale, ry * scale, dz * scale
        state[b, 3] = math.sqrt(rx * rx + ry * ry)
        state[b, 4] = dz
        for j, vec in enumerate((velocity, acceleration)):
            x, y = vec[b, 0], vec[b, 1]
            state[b, 5 + 3 * j] = x * c + y * s
            state[b, 6 + 3 * j] = y * c - x * s
            state[b, 7 + 3 * j] = vec[b, 2]
        state[b, 11] = max_speed
        state[b, 12] = 1.0 if final[b] else 0.0


def goal_state(
    cfg: PerceptionConfig,
    history_positions: Tensor,
    head: Tensor,
    position: Tensor,
    velocity: Tensor,
    acceleration: Tensor,
    target: Tensor,
    target_is_final: Tensor,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """psi0 [B], offsets [B,T,3], the frame order [B,T] (slot of frame k) and the way-goal
    state [B,13]: what observe computes with reference_yaw, ScanHistory.order and
    way_goal_state, in one call."""
    b, t, _ = history_positions.shape
    psi0 = np.empty(b, np.float32)
    offsets = np.empty((b, t, 3), np.float32)
    order = np.empty((b, t), np.int64)
    state = np.empty((b, cfg.state_dim), np.float32)
    _goal_state(position.float().numpy(), velocity.float().numpy(),
                acceleration.float().numpy(), target.float().numpy(), target_is_final.numpy(),
                history_positions.numpy(), head.numpy(), cfg.max_speed, psi0, offsets, order,
                state)
    return (torch.from_numpy(psi0), torch.from_numpy(offsets), torch.from_numpy(order),
            torch.from_numpy(state))
