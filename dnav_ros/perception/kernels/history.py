"""Eq. 2 on the numba backend: a scan levelled by the full attitude, truncated to the keep
radius and stored into the ring slots of a
:class:`~dnav_ros.perception.history.ScanHistory` (:func:`store`, :func:`level_one`)."""

from __future__ import annotations

import numba as nb
import numpy as np
import torch
from torch import Tensor

from dnav_ros.jit import JIT, launch


@nb.njit(**JIT)
def level_frame(points_body, valid, rotation, keep_radius2, far, out):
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


def valid_mask(valid: Tensor | None, *batch: int) -> np.ndarray:
    """The validity mask for the kernels; an empty last axis stands for "all valid" (no mask
    to build)."""
    return np.empty((*batch, 0), np.bool_) if valid is None else valid.numpy()


def level_one(
    points_body: Tensor, valid: Tensor | None, rotation: Tensor, keep_radius: float, far: float
) -> Tensor:
    """The kept levelled points [3,n] of one scan (points_body [N,3], valid [N] or None,
    rotation [3,3]); see :meth:`dnav_ros.perception.history.ScanHistory.push`."""
    out = np.empty((3, points_body.shape[0]), np.float32)
    n = level_frame(points_body.float().numpy(), valid_mask(valid), rotation.float().numpy(),
                     keep_radius**2, far, out)
    return torch.from_numpy(out[:, :n])


@nb.njit(**JIT)
def _store_frames(lo, hi, points_body, valid, rotation, keep_radius2, far, slot, fill, points,
                  counts):
    for b in range(lo, hi):
        if slot[b] < 0:
            continue
        n = level_frame(points_body[b], valid[b], rotation[b], keep_radius2, far,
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
    args = (points_body.float().numpy(), valid_mask(valid, b), rotation.float().numpy(),
            keep_radius**2, far, slot.numpy(), fill.numpy(), points.numpy(), counts.numpy())
    launch(_store_frames, _store_parallel, b, args)
