"""The reward terms of eqs. 9-12 on the numba backend, float32, one loop each (the torch
functions of :mod:`dnav_ros.sim.rewards` are the reference and the CUDA path; the reward tests
run both)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dnav_ros.jit import INLINE, JIT


@nb.njit(**JIT)
def progress(velocity, position, target, near_radius, near_scale):
    out = np.empty(velocity.shape[0], np.float32)
    for b in range(velocity.shape[0]):
        dx, dy, dz = (target[b, 0] - position[b, 0], target[b, 1] - position[b, 1],
                      target[b, 2] - position[b, 2])
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        r = (velocity[b, 0] * dx + velocity[b, 1] * dy + velocity[b, 2] * dz) / max(
            dist, np.float32(1e-6))
        out[b] = np.float32(near_scale) * r if dist <= near_radius else r
    return out


@nb.njit(**INLINE)
def _distance(a, b, i):
    dx, dy, dz = a[i, 0] - b[i, 0], a[i, 1] - b[i, 1], a[i, 2] - b[i, 2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@nb.njit(**JIT)
def smoothness(command, command_1, command_2, accel, accel_1, lambda_v, lambda_a):
    out = np.empty(command.shape[0], np.float32)
    lv, la = np.float32(lambda_v), np.float32(lambda_a)
    for b in range(command.shape[0]):
        dv = _distance(command, command_1, b) + _distance(command_1, command_2, b)
        out[b] = -lv * dv - la * _distance(accel, accel_1, b)
    return out


@nb.njit(**JIT)
def depth_terms(depth, sensing_radius, safety_buffer, collision_scale):
    """Eq. 10's R_s and eq. 11's R_c of each grid D_t [B,H,W]."""
    n_b = depth.shape[0]
    safety, clearance = np.empty(n_b, np.float32), np.empty(n_b, np.float32)
    buffer = np.float32(safety_buffer)
    scale = np.float32(collision_scale / (math.exp(0.2) - 1.0))
    for b in range(n_b):
        total, nearest = np.float32(0.0), np.float32(np.inf)
        for v in range(depth.shape[1]):
            for u in range(depth.shape[2]):
                total += depth[b, v, u]
                # min() skips a NaN cell where torch's amin would return NaN; the grids
                # never hold NaN (empty cells are r_s).
                nearest = min(nearest, depth[b, v, u])
        safety[b] = total / np.float32(depth.shape[1] * depth.shape[2]) - np.float32(
            sensing_radius)
        clearance[b] = -scale * (math.exp(buffer - nearest) - np.float32(1.0)) if (
            nearest <= buffer) else np.float32(0.0)
    return safety, clearance
