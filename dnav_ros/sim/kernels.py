"""Compiled (numba) ray casting and surface distances against the world's analytic primitives,
the obstacles' motion, and the CPU paths of the vehicle step and the reward terms (float32, one
loop each; the torch code in ``vehicle.py`` and ``rewards.py`` is their reference).

Primitive rows (float64, one array per kind, [B, n, cols], every env the same counts):

* box      ``cx cy cz hx hy hz cos(yaw) sin(yaw)`` -- centre, half extents, yaw about z
* cylinder ``cx cy z0 z1 r`` -- vertical, from z0 to z1
* sphere   ``cx cy cz r``
* capsule  ``ax ay az bx by bz r`` -- segment a-b swept by r (thin wires)

The floor (z = 0) is hit by rays too, and so is an env's ceiling (z = ceilings[b]) where its
episode has one (inf: no roof, as outdoors). Rays are culled per environment first by range,
then by azimuth: each obstacle's horizontal footprint circle (centre, r_xy) subtends an azimuth
interval seen from the sensor, and a ray is only tested against the obstacles whose interval
covers its azimuth sector. This is exact, not approximate: every point of an obstacle
lies within r_xy of its centre horizontally, so its azimuth from the sensor is inside the
interval. ``n_sectors = 1`` disables the angular culling (the reference used in the tests).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dnav_ros.jit import EXACT, INLINE, JIT, launch
from dnav_ros.sim.layout import mover_targets

BOX_COLS, CYL_COLS, SPH_COLS, CAP_COLS = 8, 5, 4, 7
_EPS = 1e-9
_TWO_PI = 2.0 * math.pi


@nb.njit(**INLINE)
def _slab(o, d, h, tnear, tfar):
    """Clip the interval (tnear, tfar) to the slab |o + t d| <= h; empty -> tnear > tfar."""
    if abs(d) < _EPS:
        return (tnear, tfar) if abs(o) <= h else (np.inf, -np.inf)
    t1, t2 = (-h - o) / d, (h - o) / d
    if t1 > t2:
        t1, t2 = t2, t1
    return max(tnear, t1), min(tfar, t2)


@nb.njit(**INLINE)
def _entry(tnear, tfar):
    """First positive t of a convex interval (the exit point when the origin is inside)."""
    if tnear > tfar or tfar <= _EPS:
        return np.inf
    return tnear if tnear > _EPS else tfar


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
    if a < _EPS:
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
    if a > _EPS:
        t = (-b - math.sqrt(disc)) / a
        y = baoa + t * bard
        if 0.0 < y < baba:
            return t if t > _EPS else np.inf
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
def _hit(kind, ox, oy, oz, dx, dy, dz, rows, i):
    if kind == 0:
        return ray_box(ox, oy, oz, dx, dy, dz, rows, i)
    if kind == 1:
        return ray_cylinder(ox, oy, oz, dx, dy, dz, rows, i)
    if kind == 2:
        return ray_sphere(ox, oy, oz, dx, dy, dz, rows, i)
    return ray_capsule(ox, oy, oz, dx, dy, dz, rows, i)


@nb.njit(**INLINE)
def _splitmix(x):
    """Counter-based hash: noise that depends only on (seed, tick, env, ray), not on threads."""
    x = x + np.uint64(0x9E3779B97F4A7C15)
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@nb.njit(**INLINE)
def fast_atan2(y, x):
    """atan2 to within 1e-5 rad, a few times cheaper than libm's on this CPU (one per ray).
    Branch-free (selects only; atan2(0, 0) = 0), so a loop over rays vectorises."""
    ax, ay = abs(x), abs(y)
    a = min(ax, ay) / max(max(ax, ay), 1e-300)
    s = a * a
    r = ((-0.0464964749 * s + 0.15931422) * s - 0.327622764) * s * a + a
    r = 0.5 * math.pi - r if ay > ax else r
    r = math.pi - r if x < 0.0 else r
    return -r if y < 0.0 else r


_ATAN_MARGIN = 1e-4  # rad added to each culling interval: covers fast_atan2's error


@nb.njit(**JIT)
def _cull(arrays, counts, b, ox, oy, max_range, n_sectors):
    """Range + azimuth culling for one env: the obstacles that can return a point, as one
    candidate list per azimuth sector (CSR: sector s is rows start[s] .. start[s + 1] - 1),
    each sorted by the nearest possible horizontal distance and copied so that a ray reads its
    sector contiguously. Returns start, kind, near, far, z_lo, z_hi, circle (footprint centre
    relative to the sensor, radius) and the primitive rows."""
    total = counts.sum()
    sector_scale = n_sectors / _TWO_PI
    kind = np.empty(total, np.int64)
    index = np.empty(total, np.int64)
    near = np.empty(total)
    far = np.empty(total)
    circle = np.empty((total, 3))
    lo = np.empty(total, np.int64)  # obstacle c covers sectors lo[c] .. lo[c] + span[c] - 1
    span = np.empty(total, np.int64)
    n_cand = 0
    for k in range(4):
        arr = arrays[k][b]
        for j in range(counts[k]):
            cx, cy, rxy = footprint(k, arr, j)
            ex, ey = cx - ox, cy - oy
            dxy = math.sqrt(ex * ex + ey * ey)
            if dxy - rxy > max_range:
                continue
            kind[n_cand], index[n_cand], near[n_cand] = k, j, max(dxy - rxy, 0.0)
            far[n_cand] = dxy + rxy
            circle[n_cand, 0], circle[n_cand, 1], circle[n_cand, 2] = ex, ey, rxy
            if dxy <= rxy or n_sectors == 1:
                lo[n_cand], span[n_cand] = 0, n_sectors
            else:
                half = math.asin(rxy / dxy) + _ATAN_MARGIN
                az = fast_atan2(ey, ex) + math.pi
                s0 = math.floor((az - half) * sector_scale)
                s1 = math.floor((az + half) * sector_scale)
                lo[n_cand], span[n_cand] = s0 % n_sectors, min(s1 - s0 + 1, n_sectors)
            n_cand += 1
    start = np.zeros(n_sectors + 1, np.int64)
    for c in range(n_cand):
        for q in range(span[c]):
            start[(lo[c] + q) % n_sectors + 1] += 1
    for s in range(n_sectors):
        start[s + 1] += start[s]
    fill = start[:-1].copy()
    n = start[n_sectors]
    m_kind, m_near, m_far = np.empty(n, np.int64), np.empty(n), np.empty(n)
    m_zlo, m_zhi = np.empty(n), np.empty(n)
    m_circle, m_rows = np.empty((n, 3)), np.empty((n, BOX_COLS))
    for c in np.argsort(near[:n_cand]):
        k, j = kind[c], index[c]
        src = arrays[k][b]
        zlo, zhi = z_extent(k, src, j)
        for q in range(span[c]):
            s = (lo[c] + q) % n_sectors
            m = fill[s]
            m_kind[m], m_near[m], m_far[m], m_zlo[m], m_zhi[m] = k, near[c], far[c], zlo, zhi
            for col in range(3):
                m_circle[m, col] = circle[c, col]
            for col in range(src.shape[1]):
                m_rows[m, col] = src[j, col]
            fill[s] += 1
    return start, m_kind, m_near, m_far, m_zlo, m_zhi, m_circle, m_rows


@nb.njit(**JIT)
def _ray_geometry(rot, dirs_body, oz, ceiling, max_range, n_sectors, ray_d, ray_t, ray_horiz,
                  ray_sector):
    """World directions, floor/ceiling range (capped at max_range; an inf ceiling is never
    reached), horizontal length and world azimuth sector of every ray (branch-free:
    vectorises)."""
    r00, r01, r02 = rot[0, 0], rot[0, 1], rot[0, 2]
    r10, r11, r12 = rot[1, 0], rot[1, 1], rot[1, 2]
    r20, r21, r22 = rot[2, 0], rot[2, 1], rot[2, 2]
    floor_ok, ceiling_ok = oz > 0.0, oz < ceiling
    sector_scale = n_sectors / _TWO_PI
    for i in range(dirs_body.shape[1]):
        bx, by, bz = dirs_body[0, i], dirs_body[1, i], dirs_body[2, i]
        dx = r00 * bx + r01 * by + r02 * bz
        dy = r10 * bx + r11 * by + r12 * bz
        dz = r20 * bx + r21 * by + r22 * bz
        t_floor = -oz / dz if dz < -_EPS and floor_ok else max_range
        t_ceiling = (ceiling - oz) / dz if dz > _EPS and ceiling_ok else max_range
        ray_t[i] = min(max_range, min(t_floor, t_ceiling))
        ray_d[0, i], ray_d[1, i], ray_d[2, i] = dx, dy, dz
        ray_horiz[i] = math.sqrt(dx * dx + dy * dy)
        s = int((fast_atan2(dy, dx) + math.pi) * sector_scale)
        ray_sector[i] = min(max(s, 0), n_sectors - 1)


@nb.njit(**JIT)
def _walk(order, ox, oy, oz, culled, ray_d, ray_t, ray_horiz, ray_sector, ray_hit):
    """Obstacle hits: each ray (in cast order) walks its sector's candidates front to back and
    stops once their nearest distance exceeds the horizontal reach of its best hit so far."""
    start, m_kind, m_near, m_far, m_zlo, m_zhi, m_circle, m_rows = culled
    for i in order:
        s = ray_sector[i]
        if start[s] == start[s + 1]:
            continue
        dx, dy, dz = ray_d[0, i], ray_d[1, i], ray_d[2, i]
        t, horiz = ray_t[i], ray_horiz[i]
        slope = dz / max(horiz, _EPS)  # height gained per horizontal metre
        hit = False
        for m in range(start[s], start[s + 1]):
            if m_near[m] > t * horiz:
                break
            z_near = oz + slope * m_near[m]
            z_far = oz + slope * m_far[m]
            if min(z_near, z_far) > m_zhi[m] or max(z_near, z_far) < m_zlo[m]:
                continue
            cross = dx * m_circle[m, 1] - dy * m_circle[m, 0]
            reach = m_circle[m, 2] * horiz
            if cross * cross > reach * reach:
                continue
            th = _hit(m_kind[m], ox, oy, oz, dx, dy, dz, m_rows, m)
            if th < t:
                t, hit = th, True
        if hit:
            ray_t[i], ray_hit[i] = t, True


@nb.njit(**JIT)
def _returns(dirs_body, ray_t, ray_hit, min_range, noise_std, dropout, key, first, points,
             valid):
    """Range noise along the ray (approximately Gaussian: a sum of three uniforms from one
    counter-based hash of ray ``first + i``), dropout and min range; body-frame points."""
    noisy = noise_std > 0.0 or dropout > 0.0
    for i in range(dirs_body.shape[1]):  # branch-free: vectorises
        h = _splitmix(key ^ _splitmix(np.uint64(first + i)))
        # Four 16-bit uniforms (through int64: converts in vector registers).
        u1 = float(np.int64(h & np.uint64(0xFFFF))) / 65536.0
        u2 = float(np.int64((h >> np.uint64(16)) & np.uint64(0xFFFF))) / 65536.0
        u3 = float(np.int64((h >> np.uint64(32)) & np.uint64(0xFFFF))) / 65536.0
        u4 = float(np.int64(h >> np.uint64(48))) / 65536.0
        hit = ray_hit[i]
        # Irwin-Hall(3) has variance 1/4: scale by 2 for unit variance.
        t = ray_t[i] + noise_std * 2.0 * (u1 + u2 + u3 - 1.5) if hit and noisy else ray_t[i]
        hit = hit and (u4 >= dropout or not noisy) and t >= min_range
        valid[i] = hit
        ray_t[i] = t if hit else 0.0
    for i in range(dirs_body.shape[1]):  # interleaved stores: kept out of the loop above
        points[i, 0] = dirs_body[0, i] * ray_t[i]
        points[i, 1] = dirs_body[1, i] * ray_t[i]
        points[i, 2] = dirs_body[2, i] * ray_t[i]


@nb.njit(**JIT)
def _cast_env(b, origins, rotations, dirs_body, order, arrays, counts, ceilings, min_range,
              max_range, noise_std, dropout, key, n_sectors, out_points, out_valid, ray_d,
              ray_t, ray_horiz, ray_sector, ray_hit):
    """One env's scan; ray_d [3,N], ray_t/ray_horiz/ray_sector/ray_hit [N]: scratch."""
    n_rays = dirs_body.shape[1]
    ox, oy, oz = origins[b, 0], origins[b, 1], origins[b, 2]
    culled = _cull(arrays, counts, b, ox, oy, max_range, n_sectors)
    _ray_geometry(rotations[b], dirs_body, oz, ceilings[b], max_range, n_sectors, ray_d, ray_t,
                  ray_horiz, ray_sector)
    for i in range(n_rays):
        ray_hit[i] = ray_t[i] < max_range
    _walk(order, ox, oy, oz, culled, ray_d, ray_t, ray_horiz, ray_sector, ray_hit)
    _returns(dirs_body, ray_t, ray_hit, min_range, noise_std, dropout, key, b * n_rays,
             out_points[b], out_valid[b])


@nb.njit(**JIT)
def _cast_envs(lo, hi, origins, rotations, dirs_body, order, scan_mask, boxes, cylinders,
               spheres, capsules, ceilings, min_range, max_range, noise_std, dropout, key,
               n_sectors, out_points, out_valid):
    """The scans of envs lo .. hi - 1 (those with ``scan_mask``), with one scratch allocation
    for all of them."""
    arrays = (boxes, cylinders, spheres, capsules)
    counts = np.array([a.shape[1] for a in arrays])
    n_rays = dirs_body.shape[1]
    ray_d, ray_t = np.empty((3, n_rays)), np.empty(n_rays)
    ray_horiz, ray_sector = np.empty(n_rays), np.empty(n_rays, np.int64)
    ray_hit = np.empty(n_rays, np.bool_)
    for b in range(lo, hi):
        if scan_mask[b]:
            _cast_env(b, origins, rotations, dirs_body, order, arrays, counts, ceilings,
                      min_range, max_range, noise_std, dropout, key, n_sectors, out_points,
                      out_valid, ray_d, ray_t, ray_horiz, ray_sector, ray_hit)


@nb.njit(parallel=True, **JIT)
def _cast_parallel(chunks, origins, rotations, dirs_body, order, scan_mask, boxes, cylinders,
                   spheres, capsules, ceilings, min_range, max_range, noise_std, dropout, key,
                   n_sectors, out_points, out_valid):
    n_env = out_valid.shape[0]
    for c in nb.prange(chunks):
        _cast_envs(c * n_env // chunks, (c + 1) * n_env // chunks, origins, rotations,
                   dirs_body, order, scan_mask, boxes, cylinders, spheres, capsules, ceilings,
                   min_range, max_range, noise_std, dropout, key, n_sectors, out_points,
                   out_valid)


def cast_scans(
    origins: np.ndarray,
    rotations: np.ndarray,
    dirs_body: np.ndarray,
    order: np.ndarray,
    scan_mask: np.ndarray,
    boxes: np.ndarray,
    cylinders: np.ndarray,
    spheres: np.ndarray,
    capsules: np.ndarray,
    ceilings: np.ndarray,
    min_range: float,
    max_range: float,
    noise_std: float,
    dropout: float,
    key: np.uint64,
    n_sectors: int,
    out_points: np.ndarray,
    out_valid: np.ndarray,
) -> None:
    """One LiDAR scan for every env with ``scan_mask``: body-frame points and validity.

    origins [B,3] sensor positions (world), rotations [B,3,3] body->world, dirs_body [3,N] unit
    ray directions (body frame; one row per axis, the layout the ray loops vectorise over),
    cast in the sequence ``order`` [N] (any permutation gives the same output; see
    :func:`~dnav_ros.sim.lidar.ray_order`); ceilings [B] float64 is each env's roof height (inf:
    none). A return needs min_range <= range < max_range; range noise is applied along the ray
    (approximately Gaussian: a sum of three uniforms from one hash) and a return is dropped with
    probability ``dropout``. out_points [B,N,3] float32
    (zeros where invalid) and out_valid [B,N] bool are written for the scanned envs only.

    Per env: obstacles within range are bucketed into azimuth sectors, each sector's list sorted
    by the obstacle's nearest possible horizontal distance, so a ray walks its sector front to
    back and stops as soon as that distance exceeds the horizontal reach of its best hit so far
    (the floor, or a ceiling where there is one, bounds many rays to a few metres). Within the
    footprint's distance band [near, far] a ray's height is monotonic, so one that passes wholly
    above or below an obstacle's z extent there is skipped without an intersection test, and so
    is one whose horizontal line misses the footprint circle.

    Per ray, three passes (:func:`_ray_geometry`, :func:`_walk`, :func:`_returns`): the first
    and last are branch-free and vectorise over the rays in index order, which with the
    direction rows contiguous made the cast 1.6x faster than one branchy loop per ray.
    """
    launch(_cast_envs, _cast_parallel, len(out_valid), (
        origins, rotations, dirs_body, order, scan_mask, boxes, cylinders, spheres, capsules,
        ceilings, min_range, max_range, noise_std, dropout, key, n_sectors, out_points,
        out_valid))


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
    h = 0.0 if baba < _EPS else min(max((pax * bax + pay * bay + paz * baz) / baba, 0.0), 1.0)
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


_PI32, _TWO_PI32 = np.float32(math.pi), np.float32(2.0 * math.pi)


@nb.njit(**INLINE)
def _wrap(a):
    """wrap_angle: (a + pi) mod 2 pi - pi, the divisor's sign (torch.remainder's)."""
    return (a + _PI32) % _TWO_PI32 - _PI32


@nb.njit(**JIT)
def vehicle_step(command, yaw_target, dt, max_speed, max_accel, max_yaw_rate, gravity, tau,
                 position, velocity, acceleration, yaw, rotation):
    """:meth:`~dnav_ros.sim.vehicle.Vehicle.step` on the CPU, float32 in place: one loop
    instead of ~55 tensor ops (the torch code is the reference and the CUDA path; the vehicle
    tests run on both, and agree to float32 rounding)."""
    dt, vmax, amax = np.float32(dt), np.float32(max_speed), np.float32(max_accel)
    turn_max, g = np.float32(max_yaw_rate * dt), np.float32(gravity)
    for b in range(command.shape[0]):
        cx, cy, cz = command[b, 0], command[b, 1], command[b, 2]
        k = vmax / max(math.sqrt(cx * cx + cy * cy + cz * cz), vmax)
        ax = (cx * k - velocity[b, 0]) / tau[b]
        ay = (cy * k - velocity[b, 1]) / tau[b]
        az = (cz * k - velocity[b, 2]) / tau[b]
        k = amax / max(math.sqrt(ax * ax + ay * ay + az * az), amax)
        ax, ay, az = ax * k, ay * k, az * k
        acceleration[b, 0], acceleration[b, 1], acceleration[b, 2] = ax, ay, az
        for j, a in enumerate((ax, ay, az)):
            velocity[b, j] += a * dt
            position[b, j] += velocity[b, j] * dt
        turn = min(max(_wrap(yaw_target[b] - yaw[b]), -turn_max), turn_max)
        psi = _wrap(yaw[b] + turn)
        yaw[b] = psi
        # attitude(): thrust along a + g z_hat, R = R_z(yaw) R_y(pitch) R_x(roll).
        c, s = math.cos(psi), math.sin(psi)
        a_fwd, a_left, up = c * ax + s * ay, c * ay - s * ax, g + az
        pitch = math.atan2(a_fwd, up)
        roll = math.atan2(-a_left, math.sqrt(a_fwd * a_fwd + up * up))
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        r = rotation[b]
        r[0, 0], r[0, 1], r[0, 2] = c * cp, c * sp * sr - s * cr, c * sp * cr + s * sr
        r[1, 0], r[1, 1], r[1, 2] = s * cp, s * sp * sr + c * cr, s * sp * cr - c * sr
        r[2, 0], r[2, 1], r[2, 2] = -sp, cp * sr, cp * cr


# Reward terms of eqs. 9-12 on the CPU, float32, one loop each (the torch functions of
# :mod:`dnav_ros.sim.rewards` are the reference and the CUDA path; the reward tests run both).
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
