"""Rotations on the numba backend: :func:`quaternion_to_matrix`, as
:func:`dnav_ros.perception.frames.quaternion_to_matrix` does it in torch (the navigator converts
every odometry message's attitude, ~25 small tensor ops in torch)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import torch
from torch import Tensor

from dnav_ros.jit import JIT


@nb.njit(**JIT)
def _quaternion_matrix(q, out):
    for b in range(q.shape[0]):
        x, y, z, w = q[b, 0], q[b, 1], q[b, 2], q[b, 3]
        n = max(math.sqrt(x * x + y * y + z * z + w * w), 1e-12)
        x, y, z, w = x / n, y / n, z / n, w / n
        out[b, 0, 0] = 1 - 2 * (y * y + z * z)
        out[b, 0, 1] = 2 * (x * y - z * w)
        out[b, 0, 2] = 2 * (x * z + y * w)
        out[b, 1, 0] = 2 * (x * y + z * w)
        out[b, 1, 1] = 1 - 2 * (x * x + z * z)
        out[b, 1, 2] = 2 * (y * z - x * w)
        out[b, 2, 0] = 2 * (x * z - y * w)
        out[b, 2, 1] = 2 * (y * z + x * w)
        out[b, 2, 2] = 1 - 2 * (x * x + y * y)


def quaternion_to_matrix(q_xyzw: Tensor) -> Tensor:
    """Body->world rotations [...,3,3] from quaternions [...,4] (x, y, z, w), normalised."""
    q = np.ascontiguousarray(q_xyzw.detach().float().numpy().reshape(-1, 4))
    out = np.empty((q.shape[0], 3, 3), np.float32)
    _quaternion_matrix(q, out)
    return torch.from_numpy(out).reshape(*q_xyzw.shape[:-1], 3, 3)
