"""The moving obstacles: linear movers toward redrawn targets at redrawn speeds, rotating bars
at constant rates, thrown balls (numpy's rounding, draw for draw, as the layouts)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dnav_ros.jit import EXACT
from dnav_ros.sim.layout import mover_targets


@nb.njit(**EXACT)
def _move_rows(rows, b, first, count, target, speed, dt, offset, arrived):
    """Rows first .. first + count - 1 of env b are movers offset .. offset + count - 1."""
    for j in range(count):
        m, row = offset + j, first + j
        px, py = rows[b, row, 0], rows[b, row, 1]
        dx, dy = target[b, m, 0] - px, target[b, m, 1] - py
        dist = math.sqrt(dx * dx + dy * dy)
        step = speed[b, m] * dt
        arrived[b, m] = dist <= step
        if arrived[b, m]:
            rows[b, row, 0], rows[b, row, 1] = target[b, m, 0], target[b, m, 1]
        else:  # dist > step >= 0
            f = step / dist
            rows[b, row, 0], rows[b, row, 1] = px + dx * f, py + dy * f


@nb.njit(**EXACT)
def move_obstacles(rng, dt, boxes, lin_box_start, cylinders, lin_cyl_start, rot_box_start,
                   mover_anchor, mover_target, mover_speed, mover_timer, speed_range, resample_s,
                   target_box, size, rot_yaw, rot_rate):
    """One tick of the dynamic obstacles but the balls, rows updated in place.

    Linear movers (the boxes from row ``lin_box_start``, then the cylinders from
    ``lin_cyl_start`` to the end; state [B,M]): each speed is redrawn from ``speed_range`` when
    its timer runs out (every ``resample_s``), each mover moves ``speed * dt`` straight toward
    its target, landing on it when that is closer, and one that lands gets a new target
    (:func:`~dnav_ros.sim.layout.mover_targets`). Rotating bars (the boxes from
    ``rot_box_start``) turn by ``rot_rate * dt``. Draws from ``rng`` as numpy's masked
    assignments would, in row-major order; no fastmath: numpy's arithmetic, as the numpy code
    it replaced (bit for bit)."""
    n_b, n_mov = mover_speed.shape
    n_redraw = 0
    for b in range(n_b):
        for m in range(n_mov):
            mover_timer[b, m] -= dt
            n_redraw += mover_timer[b, m] <= 0.0
    if n_redraw:
        speed = rng.uniform(speed_range[0], speed_range[1], n_redraw)
        k = 0
        for b in range(n_b):
            for m in range(n_mov):
                if mover_timer[b, m] <= 0.0:
                    mover_speed[b, m] = speed[k]
                    mover_timer[b, m] += resample_s
                    k += 1
    arrived = np.empty((n_b, n_mov), np.bool_)
    n_cyl = cylinders.shape[1] - lin_cyl_start
    for b in range(n_b):
        _move_rows(boxes, b, lin_box_start, n_mov - n_cyl, mover_target, mover_speed, dt, 0,
                   arrived)
        _move_rows(cylinders, b, lin_cyl_start, n_cyl, mover_target, mover_speed, dt,
                   n_mov - n_cyl, arrived)
    n_arrived = arrived.sum()
    if n_arrived:
        anchor = np.empty((n_arrived, 2))
        k = 0
        for b in range(n_b):
            for m in range(n_mov):
                if arrived[b, m]:
                    anchor[k, 0], anchor[k, 1] = mover_anchor[b, m, 0], mover_anchor[b, m, 1]
                    k += 1
        target = mover_targets(rng, anchor, target_box, size)
        k = 0
        for b in range(n_b):
            for m in range(n_mov):
                if arrived[b, m]:
                    mover_target[b, m, 0], mover_target[b, m, 1] = target[k, 0], target[k, 1]
                    k += 1
    for b in range(n_b):
        for i in range(rot_yaw.shape[1]):
            rot_yaw[b, i] += rot_rate[b, i] * dt
            row = boxes[b, rot_box_start + i]
            row[6], row[7] = math.cos(rot_yaw[b, i]), math.sin(rot_yaw[b, i])
