"""Eqs. 3-5 and 7 on the numba backend: every stored scan shifted to the current pose and gridded
in the goal-aligned frame (:func:`grid`, the kernel of
:func:`~dnav_ros.perception.projection.project`).

Cell indices come from a branch-free polynomial atan2 in float32, so the point loop vectorises
(8 lanes); torch decides cells with its own float32 atan2/asin. The two backends can therefore
differ for a point within ~1e-6 rad of a cell edge, and only there.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch
from torch import Tensor

from dnav_ros.jit import JIT, launch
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
def grid_frame(points, count, offset, cos_b, sin_b, consts, ints, cell_bin, depth, point_bin,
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
        grid_frame(points[b, t], counts[b, t], offsets[b, t], cos_b[b], sin_b[b], consts,
                    ints, cell_bin, depth[b, t], point_bin[b, t], cell, dist)


@nb.njit(parallel=True, **JIT)
def _grid_parallel(chunks, points, counts, offsets, cos_b, sin_b, consts, ints, cell_bin, depth,
                   point_bin):
    frames = points.shape[0] * points.shape[1]
    for c in nb.prange(chunks):
        _grid_frames(c * frames // chunks, (c + 1) * frames // chunks, points, counts, offsets,
                     cos_b, sin_b, consts, ints, cell_bin, depth, point_bin)


_TABLES: dict[PerceptionConfig, tuple[np.ndarray, ...]] = {}


def grid_tables(cfg: PerceptionConfig) -> tuple[np.ndarray, ...]:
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


def frame_counts(points: Tensor, counts: Tensor | None) -> np.ndarray:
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
    consts, ints, cell_bin = grid_tables(cfg)
    beta = math.pi - psi0.double().numpy()  # float64 trigonometry, float32 per point
    depth = np.full((b, t, h * w + 1), cfg.sensing_radius, np.float32)
    point_bin = np.empty((b, t, n), np.int32)
    args = (points.numpy(), frame_counts(points, counts), offsets.float().numpy(),
            np.cos(beta).astype(np.float32), np.sin(beta).astype(np.float32), consts, ints,
            cell_bin, depth, point_bin)
    launch(_grid_frames, _grid_parallel, b * t, args)
    return torch.from_numpy(depth[..., : h * w].reshape(b, t, h, w)), torch.from_numpy(point_bin)
