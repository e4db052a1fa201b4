"""A route around the static clutter: a cost-to-go field per env and target.

A sampling planner with a 2 s horizon stalls behind a cluster of static obstacles: no short
rollout gets closer to the target than hovering does. The expert therefore measures progress
on a horizontal cost-to-go field instead of the straight-line distance -- Dijkstra (8-connected)
from the target over a grid of the arena, in which the cells within ``inflation`` of a static
box or cylinder (the layout's static rows) cost ``blocked_cost`` times their length to cross.
The field is finite everywhere, so it can be interpolated anywhere the rollouts reach. It is
a map prior of the static world, computed once per episode; moving obstacles are left to the
rollouts.
"""

from __future__ import annotations

import heapq
import math

import numba as nb
import numpy as np

from dnav_ros.jit import EXACT

_SQRT2 = math.sqrt(2.0)


@nb.njit(**EXACT)
def _blocked(boxes, n_boxes, cylinders, n_cyl, cell, nx, ny, inflation):
    """Cells [ny, nx] whose centre lies within ``inflation`` of a static footprint."""
    out = np.zeros((ny, nx), np.bool_)
    for kind in range(2):
        count = n_boxes if kind == 0 else n_cyl
        for i in range(count):
            if kind == 0:
                cx, cy, hx, hy = boxes[i, 0], boxes[i, 1], boxes[i, 3], boxes[i, 4]
                c, s = boxes[i, 6], boxes[i, 7]
                reach = math.sqrt(hx * hx + hy * hy) + inflation
            else:
                cx, cy, r = cylinders[i, 0], cylinders[i, 1], cylinders[i, 4]
                reach = r + inflation
            x0, x1 = max(0, int((cx - reach) / cell)), min(nx - 1, int((cx + reach) / cell) + 1)
            y0, y1 = max(0, int((cy - reach) / cell)), min(ny - 1, int((cy + reach) / cell) + 1)
            for yi in range(y0, y1 + 1):
                for xi in range(x0, x1 + 1):
                    ex, ey = (xi + 0.5) * cell - cx, (yi + 0.5) * cell - cy
                    if kind == 0:
                        qx = abs(c * ex + s * ey) - hx
                        qy = abs(-s * ex + c * ey) - hy
                        d = math.sqrt(max(qx, 0.0) ** 2 + max(qy, 0.0) ** 2) + min(max(qx, qy), 0.0)
                    else:
                        d = math.sqrt(ex * ex + ey * ey) - r
                    if d < inflation:
                        out[yi, xi] = True
    return out


@nb.njit(**EXACT)
def cost_to_go(boxes, n_boxes, cylinders, n_cyl, target_x, target_y, cell, nx, ny, inflation,
               blocked_cost, out):
    """Dijkstra from the target's cell over the grid into ``out`` [ny, nx] (metres)."""
    blocked = _blocked(boxes, n_boxes, cylinders, n_cyl, cell, nx, ny, inflation)
    out[:] = np.inf
    tx = min(max(int(target_x / cell), 0), nx - 1)
    ty = min(max(int(target_y / cell), 0), ny - 1)
    out[ty, tx] = math.hypot((tx + 0.5) * cell - target_x, (ty + 0.5) * cell - target_y)
    heap = [(out[ty, tx], ty * nx + tx)]
    done = np.zeros((ny, nx), np.bool_)
    while heap:
        d, index = heapq.heappop(heap)
        yi, xi = index // nx, index % nx
        if done[yi, xi]:
            continue
        done[yi, xi] = True
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                if dx == 0 and dy == 0:
                    continue
                y, x = yi + dy, xi + dx
                if y < 0 or y >= ny or x < 0 or x >= nx or done[y, x]:
                    continue
                step = cell * (_SQRT2 if dx != 0 and dy != 0 else 1.0)
                if blocked[y, x] or blocked[yi, xi]:
                    step *= blocked_cost
                if d + step < out[y, x]:
                    out[y, x] = d + step
                    heapq.heappush(heap, (d + step, y * nx + x))


@nb.njit(**EXACT)
def field_at(field, cell, x, y):
    """Bilinear interpolation of a [ny, nx] field at (x, y), clamped to the grid."""
    ny, nx = field.shape
    u = min(max(x / cell - 0.5, 0.0), nx - 1.0)
    v = min(max(y / cell - 0.5, 0.0), ny - 1.0)
    x0, y0 = min(int(u), nx - 2), min(int(v), ny - 2)
    fu, fv = u - x0, v - y0
    top = field[y0, x0] * (1.0 - fu) + field[y0, x0 + 1] * fu
    bottom = field[y0 + 1, x0] * (1.0 - fu) + field[y0 + 1, x0 + 1] * fu
    return top * (1.0 - fv) + bottom * fv
