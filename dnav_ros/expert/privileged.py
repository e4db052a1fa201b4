"""The simulator's ground truth as a short state vector: what an asymmetric critic reads.

PPO's critic only has to value states during training, so it may read what the deployed
policy never sees (skrl's ``state_space``): here the UAV's true motion relative to its target
and the nearest obstacles' relative position, extent and true motion -- the same gathering of
nearby obstacles with their velocities and rates that the privileged expert plans on
(:func:`dnav_ros.expert.kernels._gather`). Everything is in the frame of the heading to the
active target (x toward it, z up), so that the values do not depend on where in the arena an
encounter happens.

Layout of one env's row (:func:`state_size`): the UAV's 7 entries (horizontal and vertical
distance to the target; forward, left and up velocity; height above the floor; room below the
flight volume's top), then ``n_near`` obstacles by increasing signed distance, 11 entries each:
present (1, or 0 for an empty slot), signed distance, centre forward and left, bottom and top
relative to the UAV's height, footprint radius, forward, left and up velocity, yaw rate. An
empty slot is zeros with the signed distance at the gathering radius (or at the farthest present
obstacle's, if that is farther: obstacles are gathered by their footprint circle, so a long bar
may be present beyond the radius), so that empty always reads farthest. A row with a non-finite
position, velocity or target is all zeros.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dnav_ros.expert.kernels import _ROW, _gather
from dnav_ros.expert.planner import host_f64
from dnav_ros.jit import JIT, launch
from dnav_ros.sim.env import NavEnv
from dnav_ros.sim.kernels.geometry import footprint, sdf, z_extent

UAV_ENTRIES = 7
OBSTACLE_ENTRIES = 11


def state_size(n_near: int) -> int:
    return UAV_ENTRIES + n_near * OBSTACLE_ENTRIES


@nb.njit(**JIT)
def _state_envs(lo, hi, positions, velocities, targets, boxes, cylinders, spheres, capsules,
                lin_box, lin_cyl, rot_box, mover_target, mover_speed, rot_rate, ball_velocity,
                top, radius, n_near, out):
    total = boxes.shape[1] + cylinders.shape[1] + spheres.shape[1] + capsules.shape[1]
    vis_kind = np.empty(total, np.int64)
    vis_rows = np.zeros((total, _ROW))
    vis_motion = np.empty((total, 4))
    dist = np.empty(total)
    for b in range(lo, hi):
        row = out[b]
        row[:] = 0.0
        px, py, pz = positions[b, 0], positions[b, 1], positions[b, 2]
        finite = True
        for j in range(3):
            finite = finite and math.isfinite(positions[b, j]) and math.isfinite(targets[b, j])
            finite = finite and math.isfinite(velocities[b, j])
        if not finite:
            continue  # zeros: nothing sound to describe
        tx, ty = targets[b, 0] - px, targets[b, 1] - py
        yaw = math.atan2(ty, tx)
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy = velocities[b, 0], velocities[b, 1]
        row[0] = math.sqrt(tx * tx + ty * ty)
        row[1] = targets[b, 2] - pz
        row[2], row[3], row[4] = c * vx + s * vy, -s * vx + c * vy, velocities[b, 2]
        row[5], row[6] = pz, top[b] - pz
        n = _gather(b, boxes, cylinders, spheres, capsules, lin_box, lin_cyl, rot_box,
                    mover_target, mover_speed, rot_rate, ball_velocity, px, py, radius,
                    vis_kind, vis_rows, vis_motion)
        for i in range(n):
            dist[i] = sdf(vis_kind[i], px, py, pz, vis_rows, i)
        order = np.argsort(dist[:n])
        farthest = max(radius, dist[order[n - 1]]) if n else radius
        for slot in range(n_near):
            k = UAV_ENTRIES + slot * OBSTACLE_ENTRIES
            if slot >= n:
                row[k + 1] = farthest
                continue
            i = order[slot]
            kind = vis_kind[i]
            cx, cy, rxy = footprint(kind, vis_rows, i)
            z_lo, z_hi = z_extent(kind, vis_rows, i)
            ex, ey = cx - px, cy - py
            mx, my = vis_motion[i, 0], vis_motion[i, 1]
            row[k], row[k + 1] = 1.0, dist[i]
            row[k + 2], row[k + 3] = c * ex + s * ey, -s * ex + c * ey
            row[k + 4], row[k + 5], row[k + 6] = z_lo - pz, z_hi - pz, rxy
            row[k + 7], row[k + 8] = c * mx + s * my, -s * mx + c * my
            row[k + 9], row[k + 10] = vis_motion[i, 2], vis_motion[i, 3]


@nb.njit(parallel=True, **JIT)
def _state_parallel(chunks, positions, velocities, targets, boxes, cylinders, spheres, capsules,
                    lin_box, lin_cyl, rot_box, mover_target, mover_speed, rot_rate,
                    ball_velocity, top, radius, n_near, out):
    n = positions.shape[0]
    for c in nb.prange(chunks):
        _state_envs(c * n // chunks, (c + 1) * n // chunks, positions, velocities, targets,
                    boxes, cylinders, spheres, capsules, lin_box, lin_cyl, rot_box,
                    mover_target, mover_speed, rot_rate, ball_velocity, top, radius, n_near,
                    out)


def privileged_state(env: NavEnv, n_near: int, radius: float = 6.0) -> np.ndarray:
    """[B, state_size(n_near)] float32 ground truth of every env now (the layout above); the
    obstacles are those whose footprint lies within ``radius`` m of the UAV horizontally."""
    world, vehicle = env.world, env.vehicle
    top = np.minimum(np.asarray(world.ceiling, np.float64), env.cfg.world.size[2])
    out = np.empty((env.batch_size, state_size(n_near)))
    launch(_state_envs, _state_parallel, env.batch_size, (
        host_f64(vehicle.position), host_f64(vehicle.velocity), host_f64(env.target),
        world.boxes, world.cylinders, world.spheres, world.capsules, world.lin_boxes.start,
        world.lin_cyl.start, world.rot_boxes.start, world.mover_target, world.mover_speed,
        world.rot_rate, world.ball_velocity, top, float(radius), n_near, out,
    ))
    return out.astype(np.float32)
