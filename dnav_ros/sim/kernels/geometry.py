"""Ray hits and signed distances against the world's analytic primitives, and the UAV's
clearance (the distance to the nearest true surface).

Primitive rows (float64, one array per kind, [B, n, cols], every env the same counts):

* box      ``cx cy cz hx hy hz cos(yaw) sin(yaw)`` -- centre, half extents, yaw about z
* cylinder ``cx cy z0 z1 r`` -- vertical, from z0 to z1
* sphere   ``cx cy cz r``
* capsule  ``ax ay az bx by bz r`` -- segment a-b swept by r (thin wires)

The floor (z = 0) counts as a surface, and so does an env's ceiling (z = ceilings[b]) where its
episode has one (inf: no roof, as outdoors).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dnav_ros.jit import INLINE, JIT, launch

BOX_COLS, CYL_COLS, SPH_COLS, CAP_COLS = 8, 5, 4, 7
EPS = 1e-9


@nb.njit(**INLINE)
def _slab(o, d, h, tnear, tfar):
    """Clip the interval (tnear, tfar) to the slab |o + t d| <= h; empty -> tnear > tfar."""
    if abs(d) < EPS:
        return (tnear, tfar) if abs(o) <= h else (np.inf, -np.inf)
    t1, t2 = (-h - o) / d, (h - o) / d
    if t1 > t2:
        t1, t2 = t2, t1
    return max(tnear, t1), min(tfar, t2)


@nb.njit(**INLINE)
def _entry(tnear, tfar):
    """First positive t of a convex interval (the exit point when the origin is inside)."""
    if tnear > tfar or tfar <= EPS:
        return np.inf
    return tnear if tnear > EPS else tfar


@nb.njit(**INLINE)
def ray_box(ox, oy, oz, dx, dy, dz, rows, i):
    """First t > 0 where the ray meets a yawed box (slab test in the box frame); inf if none."""
    c, s = rows[i, 6], rows[i, 7]
    px, py = ox - rows[i, 0], oy - rows[i, 1]
    tnear, tfar = _slab(c * px + s * py, c * dx + s * dy, rows[i, 3], -np.inf, np.inf)
    tnear, tfar = _slab(-s * px + c * py, -s * dx + c * dy, rows[i, 4], tnear, tfar)
    tnear, tfar = _slab(oz - rows[i, 2], dz, rows[i, 5], tnear, tfar)
    return _entry(tnear, tfar)


@nb.njit(**INLINE)
def ray_cylinder(ox, oy, oz, dx, dy, dz, rows, i):
    """Vertical capped cylinder = infinite cylinder intersected with the slab z0 <= z <= z1."""
    px, py = ox - rows[i, 0], oy - rows[i, 1]
    r = rows[i, 4]
    a = dx * dx + dy * dy
    cc = px * px + py * py - r * r
    if a < EPS:
        if cc > 0.0:
            return np.inf
        tnear, tfar = -np.inf, np.inf
    else:
        b = px * dx + py * dy
        disc = b * b - a * cc
        if disc < 0.0:
            return np.inf
        sq = math.sqrt(disc)
        tnear, tfar = (-b - sq) / a, (-b + sq) / a
    half = 0.5 * (rows[i, 3] - rows[i, 2])
    tnear, tfar = _slab(oz - rows[i, 2] - half, dz, half, tnear, tfar)
    return _entry(tnear, tfar)


@nb.njit(**INLINE)
def _sphere_t(px, py, pz, dx, dy, dz, r):
    """Unit-direction ray from p (relative to the centre) against a sphere of radius r."""
    b = px * dx + py * dy + pz * dz
    disc = b * b - (px * px + py * py + pz * pz - r * r)
    if disc < 0.0:
        return np.inf
    sq = math.sqrt(disc)
    return _entry(-b - sq, -b + sq)


@nb.njit(**INLINE)
def ray_sphere(ox, oy, oz, dx, dy, dz, rows, i):
    """Unit-direction ray against a sphere."""
    return _sphere_t(ox - rows[i, 0], oy - rows[i, 1], oz - rows[i, 2], dx, dy, dz, rows[i, 3])


@nb.njit(**INLINE)
def ray_capsule(ox, oy, oz, dx, dy, dz, rows, i):
    """Unit-direction ray against a capsule (a thin wire): the swept cylinder, then the end caps."""
    bax, bay, baz = rows[i, 3] - rows[i, 0], rows[i, 4] - rows[i, 1], rows[i, 5] - rows[i, 2]
    oax, oay, oaz = ox - rows[i, 0], oy - rows[i, 1], oz - rows[i, 2]
    r = rows[i, 6]
    baba = bax * bax + bay * bay + baz * baz
    bard = bax * dx + bay * dy + baz * dz
    baoa = bax * oax + bay * oay + baz * oaz
    rdoa = dx * oax + dy * oay + dz * oaz
    oaoa = oax * oax + oay * oay + oaz * oaz
    a = baba - bard * bard
    b = baba * rdoa - baoa * bard
    c = baba * oaoa - baoa * baoa - r * r * baba
    disc = b * b - a * c
    if disc < 0.0:
        return np.inf
    if a > EPS:
        t = (-b - math.sqrt(disc)) / a
        y = baoa + t * bard
        if 0.0 < y < baba:
            return t if t > EPS else np.inf
    # Otherwise the ray can only enter through one of the hemispherical caps.
    return min(
        _sphere_t(oax, oay, oaz, dx, dy, dz, r),
        _sphere_t(ox - rows[i, 3], oy - rows[i, 4], oz - rows[i, 5], dx, dy, dz, r),
    )


@nb.njit(**INLINE)
def footprint(kind, rows, i):
    """(cx, cy, r_xy): a horizontal circle containing the primitive's footprint."""
    if kind == 0:
        return rows[i, 0], rows[i, 1], math.sqrt(rows[i, 3] * rows[i, 3] + rows[i, 4] * rows[i, 4])
    if kind == 1:
        return rows[i, 0], rows[i, 1], rows[i, 4]
    if kind == 2:
        return rows[i, 0], rows[i, 1], rows[i, 3]
    hx, hy = 0.5 * (rows[i, 3] - rows[i, 0]), 0.5 * (rows[i, 4] - rows[i, 1])
    return rows[i, 0] + hx, rows[i, 1] + hy, math.sqrt(hx * hx + hy * hy) + rows[i, 6]


@nb.njit(**INLINE)
def z_extent(kind, rows, i):
    """(z_min, z_max) of a primitive."""
    if kind == 0:
        return rows[i, 2] - rows[i, 5], rows[i, 2] + rows[i, 5]
    if kind == 1:
        return rows[i, 2], rows[i, 3]
    if kind == 2:
        return rows[i, 2] - rows[i, 3], rows[i, 2] + rows[i, 3]
    return min(rows[i, 2], rows[i, 5]) - rows[i, 6], max(rows[i, 2], rows[i, 5]) + rows[i, 6]


@nb.njit(**INLINE)
def ray_primitive(kind, ox, oy, oz, dx, dy, dz, rows, i):
    """Ray distance to row i of a primitive of ``kind`` (0 box, 1 cylinder, 2 sphere, 3
    capsule), inf on a miss."""
    if kind == 0:
        return ray_box(ox, oy, oz, dx, dy, dz, rows, i)
    if kind == 1:
        return ray_cylinder(ox, oy, oz, dx, dy, dz, rows, i)
    if kind == 2:
        return ray_sphere(ox, oy, oz, dx, dy, dz, rows, i)
    return ray_capsule(ox, oy, oz, dx, dy, dz, rows, i)


@nb.njit(**INLINE)
def sdf(kind, px, py, pz, rows, i):
    """Signed distance from a point to a primitive's surface (negative inside)."""
    if kind == 0:
        c, s = rows[i, 6], rows[i, 7]
        ex, ey = px - rows[i, 0], py - rows[i, 1]
        q0 = abs(c * ex + s * ey) - rows[i, 3]
        q1 = abs(-s * ex + c * ey) - rows[i, 4]
        q2 = abs(pz - rows[i, 2]) - rows[i, 5]
        outside = math.sqrt(max(q0, 0.0) ** 2 + max(q1, 0.0) ** 2 + max(q2, 0.0) ** 2)
        return outside + min(max(q0, max(q1, q2)), 0.0)
    if kind == 1:
        ex, ey = px - rows[i, 0], py - rows[i, 1]
        qr = math.sqrt(ex * ex + ey * ey) - rows[i, 4]
        qz = max(rows[i, 2] - pz, pz - rows[i, 3])
        return math.sqrt(max(qr, 0.0) ** 2 + max(qz, 0.0) ** 2) + min(max(qr, qz), 0.0)
    if kind == 2:
        ex, ey, ez = px - rows[i, 0], py - rows[i, 1], pz - rows[i, 2]
        return math.sqrt(ex * ex + ey * ey + ez * ez) - rows[i, 3]
    bax, bay, baz = rows[i, 3] - rows[i, 0], rows[i, 4] - rows[i, 1], rows[i, 5] - rows[i, 2]
    pax, pay, paz = px - rows[i, 0], py - rows[i, 1], pz - rows[i, 2]
    baba = bax * bax + bay * bay + baz * baz
    h = 0.0 if baba < EPS else min(max((pax * bax + pay * bay + paz * baz) / baba, 0.0), 1.0)
    ex, ey, ez = pax - h * bax, pay - h * bay, paz - h * baz
    return math.sqrt(ex * ex + ey * ey + ez * ez) - rows[i, 6]


@nb.njit(**JIT)
def _surface_distances(lo, hi, positions, boxes, cylinders, spheres, capsules, ceilings, out):
    arrays = (boxes, cylinders, spheres, capsules)
    for b in range(lo, hi):
        px, py, pz = positions[b, 0], positions[b, 1], positions[b, 2]
        best = min(pz, ceilings[b] - pz)  # inf - pz = inf: no ceiling, the floor's distance
        for k in range(4):
            arr = arrays[k][b]
            for j in range(arr.shape[0]):
                cx, cy, rxy = footprint(k, arr, j)
                if math.sqrt((cx - px) ** 2 + (cy - py) ** 2) - rxy >= best:
                    continue
                best = min(best, sdf(k, px, py, pz, arr, j))
        out[b] = best


@nb.njit(parallel=True, **JIT)
def _surface_parallel(chunks, positions, boxes, cylinders, spheres, capsules, ceilings, out):
    n = positions.shape[0]
    for c in nb.prange(chunks):
        _surface_distances(c * n // chunks, (c + 1) * n // chunks, positions, boxes, cylinders,
                           spheres, capsules, ceilings, out)


def surface_distance(
    positions: np.ndarray,
    boxes: np.ndarray,
    cylinders: np.ndarray,
    spheres: np.ndarray,
    capsules: np.ndarray,
    ceilings: np.ndarray,
    out: np.ndarray,
) -> None:
    """out[b] = distance from positions[b] to the nearest true surface: the obstacles, the floor
    and env b's ceiling at height ceilings[b] (float64 [B]; inf: none).

    Obstacles whose footprint circle is farther than the best distance so far are skipped.
    """
    launch(_surface_distances, _surface_parallel, len(positions),
           (positions, boxes, cylinders, spheres, capsules, ceilings, out))
