"""The LiDAR scan: rays cast against the primitives of :mod:`~dnav_ros.sim.kernels.geometry`,
the floor and the ceiling, with range noise and dropout.

Rays are culled per environment first by range, then by azimuth: each obstacle's horizontal
footprint circle (centre, r_xy) subtends an azimuth interval seen from the sensor, and a ray is
only tested against the obstacles whose interval covers its azimuth sector. This is exact, not
approximate: every point of an obstacle lies within r_xy of its centre horizontally, so its
azimuth from the sensor is inside the interval. ``n_sectors = 1`` disables the angular culling
(the reference used in the tests).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dnav_ros.jit import INLINE, JIT, launch
from dnav_ros.sim.kernels.geometry import BOX_COLS, EPS, footprint, ray_primitive, z_extent

_TWO_PI = 2.0 * math.pi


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
        t_floor = -oz / dz if dz < -EPS and floor_ok else max_range
        t_ceiling = (ceiling - oz) / dz if dz > EPS and ceiling_ok else max_range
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
        slope = dz / max(horiz, EPS)  # height gained per horizontal metre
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
            th = ray_primitive(m_kind[m], ox, oy, oz, dx, dy, dz, m_rows, m)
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
    _returns(dirs_body, ray_t, ray_hit, min_range, noise_std[b], dropout[b], key, b * n_rays,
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
    noise_std: np.ndarray,
    dropout: np.ndarray,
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
    none). A return needs min_range <= range < max_range; range noise of std ``noise_std[b]`` is
    applied along the ray (approximately Gaussian: a sum of three uniforms from one hash) and a
    return is dropped with probability ``dropout[b]`` (float64 [B] each: an episode's own).
    out_points [B,N,3] float32 (zeros where invalid) and out_valid [B,N] bool are written for
    the scanned envs only.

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
