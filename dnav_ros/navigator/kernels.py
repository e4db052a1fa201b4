"""The safety shield's numba kernel, behind :func:`dnav_ros.navigator.shield.shield`.

One call per tick, serial (the onboard tick runs on one thread), in four passes:

1. **Buckets** (:func:`_crop`, :func:`_grid`): the levelled scan cropped to ``radius`` (beyond
   the static reach thinned to about MAX_POINTS) and counting-sorted into a cube of
   ``cell``-sized buckets (CSR: ``start[b] .. start[b+1]``), with each bucket's bounding box, so
   a clearance query reads the few buckets its sphere overlaps and skips those whose box is
   farther.
2. **Motion** (:func:`_motion`): the previous scan, shifted to the current position, bucketed
   the same way, with a cube map of its nearest return per direction as seen from where it was
   taken. Up to SAMPLES points per current bucket are tested: one with a previous point within
   MATCH is the same surface resampled; one where the previous scan saw something at or in
   front of it was revealed, not arrived; the others are displaced from their nearest previous
   point. A bucket whose displacements are many, fast enough and agree in direction moves, all
   its points at one velocity.
3. **Movers** (:func:`_movers`): the moving points thinned to one per MOVER_VOXEL cell, grouped
   by bucket with each group's bounding box of positions and velocities (a swept box at any
   time t bounds the group's points extrapolated to t).
4. **Selection** (:func:`shield_kernel`): the command, then the candidates nearest to it first,
   each rolled out through the vehicle's lag and acceleration limit (:func:`_violation`): held
   for HOLD and then braked until stopped, against every point where it is now (moving ones
   too: the static rule does not depend on the motion estimate); held for MOVER_HORIZON against
   the moving points extrapolated, and inside the geofence. The first safe ones are refined by
   bisection toward the command, the nearest result wins. If none is safe and something moves,
   the same with the moving points' clearance without its growth (TIGHT); if still none, the
   candidate whose static rollout fails latest, of those the least deep into what moves
   (:func:`_mover_depth`), ties to the brake.

Parameters come as one float64 vector laid out by the index constants below
(:meth:`~dnav_ros.navigator.shield.ShieldConfig.kernel_params`). Clouds come coordinate-major
[3,N] with a count of the columns that hold points, as the perception history stores a scan:
the navigator's shield reads the history's storage and the memory's points where they are,
with no per-tick copy or concatenation (about a sixth of the shield's time at 20,000 points).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dnav_ros.jit import INLINE, JIT

# Layout of the parameter vector.
(TAU, ACCEL, VMAX, PERIOD, HOLD, STEP, HORIZON, CLEARANCE, RADIUS, CELL, MATCH, SEE_THROUGH,
 OBJECT_SPEED, MIN_SPEED, COHERENCE, MIN_POINTS, SAMPLES, MOVER_HORIZON, GROWTH, MAX_MOVERS,
 MOVER_VOXEL, REFINE, STARTS, UNTRUSTED, MAX_POINTS, CUBE_SIDE, UNKNOWN_ARRIVES,
 N_PARAMS) = range(28)

ESCAPE = 0.01  # m, see shield_kernel: inside the clearance, each step must gain this much

# Return codes of shield_kernel.
CLEAR, ADJUSTED, NO_SAFE, UNTRUSTED_CLOUD, TIGHT = 0, 1, 2, 3, 4

# Layout of the statistics vector shield_kernel fills.
(S_POINTS, S_INVALID, S_MOVING, S_MOVING_CELLS, S_MOVERS, S_EVALUATED, S_VIOLATION,
 S_NEAREST, N_STATS) = range(9)



@nb.njit(**INLINE)
def _span(c, r, radius, inv, g):
    """Bucket indices lo..hi along one axis that the interval [c - r, c + r] overlaps (hi < lo:
    none), for a grid of g buckets of 1/inv metres from -radius."""
    lo = int(max(c - r + radius, 0.0) * inv)
    hi = min(int(max(c + r + radius, 0.0) * inv), g - 1)
    return lo, hi


@nb.njit(**INLINE)
def _cube_cell(x, y, z, side):
    """Cube-map cell of direction (x, y, z) (float32) on a map of ``side`` x ``side`` cells per
    face: the face of its largest component (ties to x, then y) and the other two divided by
    it. No trigonometry and no branches -- the choices are 0/1 factors -- so that a loop over
    points vectorises (4x faster than with conditionals); the zero vector gets a cell."""
    one, zero = np.float32(1.0), np.float32(0.0)
    ax, ay, az = abs(x), abs(y), abs(z)
    mx = np.float32((ax >= ay) & (ax >= az))
    my = np.float32((ay > ax) & (ay >= az))
    mz = one - mx - my
    w = max(ax * mx + ay * my + az * mz, np.float32(1e-9))
    u = y * mx + x * (one - mx)
    v = z * (mx + my) + y * mz
    face = (mx * np.float32(x <= 0) + my * (np.float32(2.0) + np.float32(y <= 0))
            + mz * (np.float32(4.0) + np.float32(z <= 0)))
    half = np.float32(0.5 * side)
    last = np.float32(side - 1)
    iu = np.floor(min(max(u * (half / w) + half, zero), last))
    iv = np.floor(min(max(v * (half / w) + half, zero), last))
    return np.int32((face * side + iv) * side + iu)


@nb.njit(**INLINE)
def _thinning(total, cap):
    """The mask of :func:`_crop`'s "every k-th" beyond ``near``: k - 1 for k the largest power
    of two with k cap <= total, so that fewer than 2 cap points remain beyond it however dense
    the scan (a power of two, so that "every k-th" is a mask)."""
    stride = 1
    while 2 * stride * max(cap, 1) <= total:
        stride *= 2
    return stride - 1


@nb.njit(**JIT)
def _crop(points, count, sx, sy, sz, near, far, mask, index, kept, at, base):
    """The points that matter of the first ``count`` columns of ``points`` [3,>=count]
    (coordinate-major, as the perception history stores a scan): finite and within ``far`` of
    the origin once shifted by s; beyond ``near`` only those whose column has no bit of
    ``mask`` (:func:`_thinning`; the motion estimate and the moving points need no more, the
    static rollouts read within ``near``, at full density). Written into ``kept`` [3,*] from
    column ``at`` on, their column plus ``base`` into ``index`` (and the mask applied to that
    index: clouds cropped one after another are thinned as one). One branch-free pass.
    Returns (the columns of ``kept`` now filled, non-finite points)."""
    far2, near2 = np.float32(far * far), np.float32(near * near)
    fx, fy, fz = np.float32(sx), np.float32(sy), np.float32(sz)
    xs, ys, zs = points[0], points[1], points[2]
    n, invalid = at, 0
    for i in range(count):
        x, y, z = xs[i] + fx, ys[i] + fy, zs[i] + fz
        d2 = x * x + y * y + z * z
        # Every point is written at n, n advances past the kept ones. NaN fails the
        # comparisons, inf exceeds the radius.
        index[n] = i + base
        kept[0, n], kept[1, n], kept[2, n] = x, y, z
        n += (d2 <= far2) & ((d2 <= near2) | (((i + base) & mask) == 0))
        invalid += not abs(x) + abs(y) + abs(z) < np.inf  # d2 overflows for finite 1e20
    return n, invalid


@nb.njit(**JIT)
def _grid(kept, index, sx, sy, sz, radius, cell, g, reach, cube):
    """The points ``kept`` [3,n] (:func:`_crop`, input indices ``index``) counting-sorted into
    the g^3 buckets of ``cell`` metres spanning [-radius, radius]^3 (beyond it: the edge
    bucket).

    Returns (sorted points [3,n] float32, their input indices [n], start [g^3+1], the occupied
    buckets [m], bounding boxes [g^3,6] (lo xyz, hi xyz), valid for the occupied buckets within
    ``reach`` of the origin, where clearance queries go). With a non-empty ``cube`` it also
    records each direction's nearest squared range, less the shift s: as seen from where the
    scan was taken (see :func:`_cube_cell`)."""
    n = index.shape[0]
    m = g * g * g
    inv, r = np.float32(1.0 / cell), np.float32(radius)
    zero, top = np.float32(0.0), np.float32(g - 1)
    xs, ys, zs = kept[0, :n], kept[1, :n], kept[2, :n]
    keys = np.empty(n, np.int32)
    for j in range(n):
        ix = min(max(xs[j] + r, zero) * inv, top)
        iy = min(max(ys[j] + r, zero) * inv, top)
        iz = min(max(zs[j] + r, zero) * inv, top)
        keys[j] = (np.int32(iz) * g + np.int32(iy)) * g + np.int32(ix)
    start = np.zeros(m + 1, np.int32)
    for j in range(n):
        start[keys[j] + 1] += 1
    n_occupied = 0
    for k in range(m):
        n_occupied += start[k + 1] > 0
        start[k + 1] += start[k]
    occupied = np.empty(n_occupied, np.int32)
    o = 0
    for k in range(m):
        if start[k + 1] > start[k]:
            occupied[o] = k
            o += 1
    out = np.empty((3, n), np.float32)
    src = np.empty(n, np.int32)
    fill = start[:-1].copy()
    for j in range(n):
        k = keys[j]
        at = fill[k]
        fill[k] = at + 1
        out[0, at], out[1, at], out[2, at] = xs[j], ys[j], zs[j]
        src[at] = index[j]
    if cube.shape[0] > 0:
        # The cells and squared ranges in a loop that vectorises, then the minima.
        side = int(math.sqrt(cube.shape[0] / 6) + 0.5)
        fx, fy, fz = np.float32(sx), np.float32(sy), np.float32(sz)
        cells = np.empty(n, np.int32)
        ranges = np.empty(n, np.float32)
        for j in range(n):
            x, y, z = xs[j] - fx, ys[j] - fy, zs[j] - fz
            cells[j] = _cube_cell(x, y, z, side)
            ranges[j] = x * x + y * y + z * z
        for j in range(n):
            cube[cells[j]] = min(cube[cells[j]], ranges[j])
    box = np.empty((m, 6), np.float32)
    for o in range(n_occupied):
        b = occupied[o]
        # The bucket's distance from the origin: only those within reach are ever queried.
        bx = (b % g) * cell - radius
        by = ((b // g) % g) * cell - radius
        bz = (b // (g * g)) * cell - radius
        dx = max(bx, -(bx + cell), 0.0)
        dy = max(by, -(by + cell), 0.0)
        dz = max(bz, -(bz + cell), 0.0)
        if dx * dx + dy * dy + dz * dz > reach * reach:
            continue
        lo, hi = start[b], start[b + 1]
        for a in range(3):
            box[b, a] = box[b, a + 3] = out[a, lo]
        for j in range(lo + 1, hi):
            for a in range(3):
                box[b, a] = min(box[b, a], out[a, j])
                box[b, a + 3] = max(box[b, a + 3], out[a, j])
    return out, src, start, occupied, box


@nb.njit(**JIT)
def _nearest(px, py, pz, r, stop2, pts, start, radius, inv, g):
    """The point of a bucketed cloud nearest (px, py, pz) within r: (index, squared distance),
    index -1 for none; the search ends at the first point closer than sqrt(stop2)."""
    best, found = r * r, -1
    x0, x1 = _span(px, r, radius, inv, g)
    y0, y1 = _span(py, r, radius, inv, g)
    z0, z1 = _span(pz, r, radius, inv, g)
    for iz in range(z0, z1 + 1):
        for iy in range(y0, y1 + 1):
            base = (iz * g + iy) * g
            for ix in range(x0, x1 + 1):
                b = base + ix
                for j in range(start[b], start[b + 1]):
                    dx, dy, dz = pts[0, j] - px, pts[1, j] - py, pts[2, j] - pz
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 < best:
                        best, found = d2, j
                        if d2 < stop2:
                            return found, best
    return found, best


@nb.njit(**JIT)
def _distance(px, py, pz, r, pts, start, box, radius, inv, g, first):
    """Distance from (px, py, pz) to the nearest point closer than r (r if none); with ``first``
    it returns at the first one found (only "closer than r?" is asked). Buckets whose bounding
    box lies r or more away are skipped unread."""
    best2 = r * r
    x0, x1 = _span(px, r, radius, inv, g)
    y0, y1 = _span(py, r, radius, inv, g)
    z0, z1 = _span(pz, r, radius, inv, g)
    for iz in range(z0, z1 + 1):
        for iy in range(y0, y1 + 1):
            base = (iz * g + iy) * g
            for ix in range(x0, x1 + 1):
                b = base + ix
                lo, hi = start[b], start[b + 1]
                if lo == hi:
                    continue
                dx = max(box[b, 0] - px, px - box[b, 3], 0.0)
                dy = max(box[b, 1] - py, py - box[b, 4], 0.0)
                dz = max(box[b, 2] - pz, pz - box[b, 5], 0.0)
                if dx * dx + dy * dy + dz * dz >= best2:
                    continue
                for j in range(lo, hi):
                    dx, dy, dz = pts[0, j] - px, pts[1, j] - py, pts[2, j] - pz
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 < best2:
                        best2 = d2
                        if first:
                            return math.sqrt(d2)
    return math.sqrt(best2)


@nb.njit(**INLINE)
def _reach(dt, prm):
    """How far a tracked surface can have come from in dt: OBJECT_SPEED dt, at most two
    buckets (a longer interval does not make the nearest-point search read the whole grid)."""
    return min(prm[OBJECT_SPEED] * dt, 2.0 * prm[CELL])


@nb.njit(**JIT)
def _motion(cur, cstart, occupied, prev, pstart, cube, ox, oy, oz, dt, prm, g, moving, vel):
    """Flag the points of the current buckets that move (moving[j] = 1) and set their velocity
    (vel[j], m/s) from the previous scan; see the module docstring. ``o`` is where the previous
    scan was taken, relative to the current position. Returns the number of moving buckets."""
    radius, cell = prm[RADIUS], prm[CELL]
    inv = 1.0 / cell
    match, see_through = prm[MATCH], prm[SEE_THROUGH]
    reach = _reach(dt, prm)
    samples, min_points = int(prm[SAMPLES]), int(prm[MIN_POINTS])
    min_shift, coherence = prm[MIN_SPEED] * dt, prm[COHERENCE]
    side, unknown_arrives = int(prm[CUBE_SIDE]), prm[UNKNOWN_ARRIVES] > 0
    shifts = np.empty((samples, 3))
    n_moving = 0
    for o in range(occupied.shape[0]):
        b = occupied[o]
        lo, hi = cstart[b], cstart[b + 1]
        size = hi - lo
        tests = min(size, samples)
        if tests < min_points:
            continue  # too few points to ever agree on a motion
        sx = sy = sz = length = 0.0
        arrived = 0
        per = (tests + 3) // 4
        for t in range(4 * per):
            # Spread over the bucket's points (in scan order), two a quarter apart first: a
            # bucket neither of which arrived is static without testing the rest.
            if t == 2 and arrived == 0:
                break
            q = (t % 4) * per + t // 4
            if q >= tests:
                continue
            j = lo + (q * size) // tests
            px, py, pz = np.float64(cur[0, j]), np.float64(cur[1, j]), np.float64(cur[2, j])
            found, _ = _nearest(px, py, pz, match, match * match, prev, pstart, radius, inv, g)
            if found >= 0:
                continue  # the same surface, sampled by other rays
            qx, qy, qz = px - ox, py - oy, pz - oz
            c = _cube_cell(np.float32(qx), np.float32(qy), np.float32(qz), side)
            if cube[c] == np.inf and not unknown_arrives:
                continue  # no return in that direction: no evidence that it was free
            if math.sqrt(cube[c]) <= math.sqrt(qx * qx + qy * qy + qz * qz) + see_through:
                continue  # the previous scan saw something at or in front of it: revealed
            found, d2 = _nearest(px, py, pz, reach, 0.0, prev, pstart, radius, inv, g)
            if found < 0:
                continue  # nothing it can have come from: a new surface, or faster than tracked
            shifts[arrived, 0] = px - prev[0, found]
            shifts[arrived, 1] = py - prev[1, found]
            shifts[arrived, 2] = pz - prev[2, found]
            sx += shifts[arrived, 0]
            sy += shifts[arrived, 1]
            sz += shifts[arrived, 2]
            length += math.sqrt(d2)
            arrived += 1
        if arrived < min_points:
            continue
        mx, my, mz = sx / arrived, sy / arrived, sz / arrived
        shift = math.sqrt(mx * mx + my * my + mz * mz)
        # Fast enough, and the displacements agree: resampling noise points every way.
        if shift < min_shift or shift < coherence * length / arrived:
            continue
        # The direction is the mean's, the distance the largest displacement along it: a point's
        # displacement from its nearest previous point is a lower bound (a crossing surface's
        # leading strip is nearest to the old edge, not to where each of its points was).
        ex, ey, ez = mx / shift, my / shift, mz / shift
        for a in range(arrived):
            shift = max(shift, shifts[a, 0] * ex + shifts[a, 1] * ey + shifts[a, 2] * ez)
        speed = shift / dt
        for j in range(lo, hi):
            moving[j] = 1
            vel[j, 0], vel[j, 1], vel[j, 2] = ex * speed, ey * speed, ez * speed
        n_moving += 1
    return n_moving


@nb.njit(**JIT)
def _movers(cur, cstart, occupied, moving, vel, prm, g):
    """The moving points thinned to one per MOVER_VOXEL cell of each bucket, grouped by bucket,
    at most MAX_MOVERS: a bucket that no longer fits is left out (its points are then only held
    where they are, as every point is by the static rollouts).

    Returns (positions [m,3], velocities [m,3], group starts [k+1], group boxes [k,12]: position
    lo xyz, hi xyz, velocity lo xyz, hi xyz). Clears ``moving`` where a bucket did not fit."""
    radius, cell, voxel = prm[RADIUS], prm[CELL], prm[MOVER_VOXEL]
    cap = int(prm[MAX_MOVERS])
    side = max(math.ceil(cell / voxel - 1e-9), 1)
    seen = np.zeros(side * side * side, np.bool_)
    pos = np.empty((cap, 3), np.float32)
    mvel = np.empty((cap, 3), np.float32)
    gstart = np.zeros(occupied.shape[0] + 1, np.int32)
    gbox = np.empty((occupied.shape[0], 12), np.float32)
    m = k = 0
    for o in range(occupied.shape[0]):
        b = occupied[o]
        lo, hi = cstart[b], cstart[b + 1]
        bx = (b % g) * cell - radius
        by = ((b // g) % g) * cell - radius
        bz = (b // (g * g)) * cell - radius
        seen[:] = False
        first, full = m, False
        for j in range(lo, hi):
            if not moving[j]:
                continue
            ix = min(max(int((cur[0, j] - bx) / voxel), 0), side - 1)
            iy = min(max(int((cur[1, j] - by) / voxel), 0), side - 1)
            iz = min(max(int((cur[2, j] - bz) / voxel), 0), side - 1)
            v = (iz * side + iy) * side + ix
            if seen[v]:
                continue
            if m == cap:
                full = True
                break
            seen[v] = True
            for a in range(3):
                pos[m, a] = cur[a, j]
                mvel[m, a] = vel[j, a]
            m += 1
        if full:
            m = first
            for j in range(lo, hi):
                moving[j] = 0
            continue
        if m == first:
            continue
        for a in range(3):
            gbox[k, a] = gbox[k, a + 3] = pos[first, a]
            gbox[k, a + 6] = gbox[k, a + 9] = mvel[first, a]
        for j in range(first + 1, m):
            for a in range(3):
                gbox[k, a] = min(gbox[k, a], pos[j, a])
                gbox[k, a + 3] = max(gbox[k, a + 3], pos[j, a])
                gbox[k, a + 6] = min(gbox[k, a + 6], mvel[j, a])
                gbox[k, a + 9] = max(gbox[k, a + 9], mvel[j, a])
        k += 1
        gstart[k] = m
    return pos[:m], mvel[:m], gstart[: k + 1], gbox[:k]


@nb.njit(**INLINE)
def _brake(vx, vy, vz, tau, accel, period):
    """The braking command: decelerate at the limit along the velocity, never by more than stops
    within one period (a longer reverse command would overshoot into reverse)."""
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    if speed < 1e-9:
        return 0.0, 0.0, 0.0
    keep = 1.0 - min(accel * tau, speed * tau / period) / speed
    return vx * keep, vy * keep, vz * keep


@nb.njit(**INLINE)
def _fly(vx, vy, vz, cx, cy, cz, tau, accel, vmax, dt):
    """One vehicle step (the simulator's kinematics): the command's norm clamped to v_max,
    a = clamp((v_cmd - v) / tau, |a| <= a_max), v += a dt (the caller then moves by v dt)."""
    speed = math.sqrt(cx * cx + cy * cy + cz * cz)
    if speed > vmax:
        cx, cy, cz = cx * (vmax / speed), cy * (vmax / speed), cz * (vmax / speed)
    ax, ay, az = (cx - vx) / tau, (cy - vy) / tau, (cz - vz) / tau
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    if norm > accel:
        ax, ay, az = ax * (accel / norm), ay * (accel / norm), az * (accel / norm)
    return vx + ax * dt, vy + ay * dt, vz + az * dt


@nb.njit(**JIT)
def _violation(v0, c, prm, statics, movers, g, clearance, limit, age):
    """First rollout step (1, 2, ...) at which command c is unsafe, 0 when it is safe.

    Held for HOLD, then braked until stopped: never within ``clearance`` of a point of
    ``statics`` (points, start, box, fence) and never nearer the geofence's faces than its
    clearance (``fence``, see :func:`_fence_distance`). Held for MOVER_HORIZON: never within
    CLEARANCE + GROWTH t (at most ``limit``) of a point of ``movers`` (positions, velocities,
    group starts, group boxes) extrapolated to t, counted from when the scan was taken, ``age``
    seconds ago."""
    pts, start, box, fence = statics
    gbox = movers[3]
    tau, accel, vmax, period = prm[TAU], prm[ACCEL], prm[VMAX], prm[PERIOD]
    dt, radius = prm[STEP], prm[RADIUS]
    inv = 1.0 / prm[CELL]
    hold = int(prm[HOLD] / dt + 0.5)
    steps = int(prm[HORIZON] / dt + 0.5)
    hit = 0
    fenced = fence[6] < np.inf
    if pts.shape[1] > 0 or fenced:
        vx, vy, vz = v0[0], v0[1], v0[2]
        x = y = z = 0.0
        for s in range(1, steps + 1):
            if s <= hold:
                cx, cy, cz = c[0], c[1], c[2]
            else:
                cx, cy, cz = _brake(vx, vy, vz, tau, accel, period)
            vx, vy, vz = _fly(vx, vy, vz, cx, cy, cz, tau, accel, vmax, dt)
            x, y, z = x + vx * dt, y + vy * dt, z + vz * dt
            if fenced and _fence_distance(x, y, z, fence) < fence[6]:
                hit = s
                break
            if _distance(x, y, z, clearance, pts, start, box, radius, inv, g, True) < clearance:
                hit = s
                break
            if s > hold and vx * vx + vy * vy + vz * vz < 1e-6:
                break  # stopped
    if gbox.shape[0] == 0:
        return hit
    steps = int(prm[MOVER_HORIZON] / dt + 0.5)
    if hit > 0:
        steps = hit - 1  # only an earlier violation changes the answer
    vx, vy, vz = v0[0], v0[1], v0[2]
    x = y = z = 0.0
    for s in range(1, steps + 1):
        vx, vy, vz = _fly(vx, vy, vz, c[0], c[1], c[2], tau, accel, vmax, dt)
        x, y, z = x + vx * dt, y + vy * dt, z + vz * dt
        t = s * dt + age
        r = min(prm[CLEARANCE] + prm[GROWTH] * t, limit)
        if _mover_nearest(x, y, z, t, movers, r * r, True) < r * r:
            return s
    return hit


@nb.njit(**JIT)
def _mover_depth(v0, c, prm, movers, limit, age):
    """How deep command c, held for MOVER_HORIZON (as :func:`_violation` flies it), comes into
    the clearance of the moving points: the largest shortfall of its distance to one below
    what it must keep (0: none). Groups whose swept box is out of reach are not read."""
    tau, accel, vmax, dt = prm[TAU], prm[ACCEL], prm[VMAX], prm[STEP]
    worst = 0.0
    vx, vy, vz = v0[0], v0[1], v0[2]
    x = y = z = 0.0
    for s in range(1, int(prm[MOVER_HORIZON] / dt + 0.5) + 1):
        vx, vy, vz = _fly(vx, vy, vz, c[0], c[1], c[2], tau, accel, vmax, dt)
        x, y, z = x + vx * dt, y + vy * dt, z + vz * dt
        t = s * dt + age
        r = min(prm[CLEARANCE] + prm[GROWTH] * t, limit)
        near = _mover_nearest(x, y, z, t, movers, r * r, False)
        worst = max(worst, r - math.sqrt(near))
    return worst


@nb.njit(**JIT)
def _mover_nearest(x, y, z, t, movers, bound2, first):
    """Squared distance from (x, y, z) to the nearest moving point extrapolated to t, if below
    ``bound2`` (else ``bound2``); with ``first`` it returns at the first one found. Groups
    whose swept box at t (which bounds every one of their extrapolated points) is that far are
    not read."""
    mpos, mvel, gstart, gbox = movers
    near = bound2
    for k in range(gbox.shape[0]):
        dx = max(gbox[k, 0] + t * gbox[k, 6] - x, x - gbox[k, 3] - t * gbox[k, 9], 0.0)
        dy = max(gbox[k, 1] + t * gbox[k, 7] - y, y - gbox[k, 4] - t * gbox[k, 10], 0.0)
        dz = max(gbox[k, 2] + t * gbox[k, 8] - z, z - gbox[k, 5] - t * gbox[k, 11], 0.0)
        if dx * dx + dy * dy + dz * dz >= near:
            continue
        for j in range(gstart[k], gstart[k + 1]):
            dx = mpos[j, 0] + t * mvel[j, 0] - x
            dy = mpos[j, 1] + t * mvel[j, 1] - y
            dz = mpos[j, 2] + t * mvel[j, 2] - z
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < near:
                near = d2
                if first:
                    return near
    return near


@nb.njit(**INLINE)
def _fence_distance(x, y, z, fence):
    """Signed distance from (x, y, z) (relative to the UAV now) to the nearest face of the
    geofence box ``fence`` [lo x, y, z, hi x, y, z, required clearance], its corners relative to
    the UAV now too: positive inside, negative outside; inf for a fence open on every side."""
    return min(x - fence[0], y - fence[1], z - fence[2], fence[3] - x, fence[4] - y,
               fence[5] - z)


@nb.njit(**JIT)
def _mover_distance(mpos, mvel, age):
    """Distance from the vehicle to the nearest moving point where it is now (``age`` after the
    scan); inf without moving points."""
    best = np.inf
    for j in range(mpos.shape[0]):
        dx = mpos[j, 0] + age * mvel[j, 0]
        dy = mpos[j, 1] + age * mvel[j, 1]
        dz = mpos[j, 2] + age * mvel[j, 2]
        best = min(best, dx * dx + dy * dy + dz * dz)
    return math.sqrt(best)


@nb.njit(**JIT)
def static_reach(speed, prm):
    """How far from the vehicle a static point can matter: the clearance beyond the farthest a
    candidate's rollout goes, held for HOLD (at most at the larger of the speed and v_max) and
    then braked at the acceleration limit, plus one step."""
    top = max(speed, prm[VMAX])
    return prm[CLEARANCE] + top * (prm[HOLD] + prm[STEP]) + top * top / (2.0 * prm[ACCEL])


@nb.njit(**JIT)
def _classify(scan, count, shift, unseen, prev, prev_count, offset, dt, point_velocity, speed,
              prm):
    """Passes 1-3 (module docstring): the current scan cropped and bucketed, its moving points
    flagged and given a velocity (from ``point_velocity`` [3,count] when given, else from
    ``prev``), the movers thinned and grouped.

    Clouds are coordinate-major, as the perception history stores them, and only their first
    columns count: the current scan is ``scan`` [3,>=count] levelled and relative to the UAV
    when taken, ``shift`` [3] that position relative to the UAV now (eq. 3); ``unseen`` [3,K]
    static points relative to the UAV now, in both scans (the memory's, out of sight); ``prev``
    [3,>=prev_count] (0: none) the earlier scan relative to where it was taken, ``offset`` that
    position relative to now; ``speed`` the vehicle's (m/s), which sets how far the static
    points matter. Returns the bucketed points and all their flags (input indices: the scan's
    columns, then count + the unseen ones'), the movers, the number of non-finite points and of
    moving buckets, and the grid's size g."""
    radius, cell, cap = prm[RADIUS], prm[CELL], int(prm[MAX_POINTS])
    g = max(math.ceil(2.0 * radius / cell - 1e-9), 1)
    reach = min(static_reach(speed, prm), radius)
    k = unseen.shape[1]
    index, kept = np.empty(count + k, np.int32), np.empty((3, count + k), np.float32)
    mask = _thinning(count + k, cap)
    n, invalid = _crop(scan, count, shift[0], shift[1], shift[2], reach, radius, mask, index,
                       kept, 0, 0)
    n, bad = _crop(unseen, k, 0.0, 0.0, 0.0, reach, radius, mask, index, kept, n, count)
    invalid += bad
    none = np.empty(0, np.float32)
    pts, src, start, occupied, box = _grid(kept, index[:n], 0.0, 0.0, 0.0, radius, cell, g,
                                           reach, none)
    moving = np.zeros(n, np.uint8)
    vel = np.zeros((n, 3), np.float32)
    n_cells = 0
    if point_velocity.shape[1] == count and count > 0 and n > 0:
        for j in range(n):
            i = src[j]
            if i >= count:  # an unseen point: static
                continue
            ux, uy, uz = point_velocity[0, i], point_velocity[1, i], point_velocity[2, i]
            u = math.sqrt(ux * ux + uy * uy + uz * uz)
            if u >= prm[MIN_SPEED] and u < np.inf:
                moving[j] = 1
                vel[j, 0], vel[j, 1], vel[j, 2] = ux, uy, uz
    elif prev_count > 0 and n > 0 and dt > 0.0:
        ox, oy, oz = offset[0], offset[1], offset[2]
        side = int(prm[CUBE_SIDE])
        cube = np.full(6 * side * side, np.inf, np.float32)
        pindex = np.empty(prev_count + k, np.int32)
        pkept = np.empty((3, prev_count + k), np.float32)
        # Previous points a current one within the radius can have come from.
        far = radius + _reach(dt, prm)
        pmask = _thinning(prev_count + k, cap)
        m, _ = _crop(prev, prev_count, ox, oy, oz, 0.0, far, pmask, pindex, pkept, 0, 0)
        m, _ = _crop(unseen, k, 0.0, 0.0, 0.0, 0.0, far, pmask, pindex, pkept, m, prev_count)
        ppts, _, pstart, _, _ = _grid(pkept, pindex[:m], ox, oy, oz, radius, cell, g, 0.0, cube)
        n_cells = _motion(pts, start, occupied, ppts, pstart, cube, ox, oy, oz, dt, prm, g,
                          moving, vel)
    mpos, mvel, gstart, gbox = _movers(pts, start, occupied, moving, vel, prm, g)
    return (pts, src, start, occupied, box, invalid, moving, vel, mpos, mvel, gstart, gbox,
            n_cells, g)


@nb.njit(**JIT)
def motion_kernel(scan, count, prev, prev_count, offset, dt, prm, out):
    """The velocity (m/s) pass 2 gives each of the first ``count`` points of ``scan`` [3,*]
    (relative to the UAV now; ``prev`` as for :func:`_classify`) into ``out`` [count,3] (input
    order; 0 for static points and for those not considered). Returns the number of moving
    buckets."""
    zero = np.zeros(3)
    pts, src, _, _, _, _, moving, vel, _, _, _, _, n_cells, _ = _classify(
        scan, count, zero, np.empty((3, 0), np.float32), prev, prev_count, offset, dt,
        np.empty((3, 0), np.float32), 0.0, prm)
    out[:] = 0.0
    for j in range(pts.shape[1]):
        if moving[j]:
            out[src[j], 0], out[src[j], 1], out[src[j], 2] = vel[j, 0], vel[j, 1], vel[j, 2]
    return n_cells


@nb.njit(**JIT)
def shield_kernel(command, velocity, scan, count, shift, unseen, prev, prev_count, offset, dt,
                  age, point_velocity, fence, fixed, scales, prm, out, stats):
    """The shielded command into ``out`` [3] and the statistics into ``stats`` [N_STATS];
    returns CLEAR (out = command), ADJUSTED, NO_SAFE or UNTRUSTED_CLOUD (out = the brake).

    command, velocity [3] float64 (levelled axes, m/s); the clouds float32 as for
    :func:`_classify` (scan, count, shift, unseen, prev, prev_count, offset); dt the scans'
    interval and age the current scan's (s); point_velocity [3,count] float32 or [3,0]; fence
    [6] the geofence's low and high corners relative to the UAV now (inf: open); fixed
    [K,3] the candidates that do not depend on the command, scales [S] the factors of the
    command's slowed-down candidates."""
    tau, accel, vmax, period = prm[TAU], prm[ACCEL], prm[VMAX], prm[PERIOD]
    speed = math.sqrt(velocity[0] ** 2 + velocity[1] ** 2 + velocity[2] ** 2)
    (pts, _, start, _, box, invalid, moving, _, mpos, mvel, gstart, gbox, n_cells,
     g) = _classify(scan, count, shift, unseen, prev, prev_count, offset, dt, point_velocity,
                    speed, prm)
    stats[:] = 0.0
    stats[S_POINTS] = pts.shape[1]
    stats[S_INVALID] = invalid
    stats[S_MOVING_CELLS] = n_cells
    stats[S_MOVERS] = mpos.shape[0]
    vx, vy, vz = velocity[0], velocity[1], velocity[2]
    total = count + unseen.shape[1]
    if total > 0 and invalid > prm[UNTRUSTED] * total:
        out[0], out[1], out[2] = _brake(vx, vy, vz, tau, accel, period)
        return UNTRUSTED_CLOUD
    n_moving = 0
    for j in range(pts.shape[1]):
        n_moving += moving[j]
    stats[S_MOVING] = n_moving
    # Already inside the clearance (braking's rounding, resampled points, a surface that came
    # closer): the command must take the vehicle out, every step at least ESCAPE farther from
    # the nearest point than it is now. "No closer than now" would not do: the nearest sample
    # of a surface is farther than the surface by up to the points' spacing, so the vehicle
    # could creep in by the noise every tick. A moving point already inside its clearance caps
    # the mover clearance at its distance instead (it comes at the vehicle; not closer is all
    # the vehicle can do about it).
    clearance = prm[CLEARANCE]
    inv = 1.0 / prm[CELL]
    nearest = _distance(0.0, 0.0, 0.0, clearance, pts, start, box, prm[RADIUS], inv, g, False)
    stats[S_NEAREST] = nearest
    clearance = min(clearance, nearest + ESCAPE)
    # The geofence the same way: outside it or nearer a face than the clearance, every step
    # must take the vehicle ESCAPE farther in (a face is a surface that does not move).
    walls = np.empty(7)
    walls[:6] = fence
    walls[6] = np.inf
    inside = _fence_distance(0.0, 0.0, 0.0, walls)
    if inside < np.inf:
        walls[6] = min(prm[CLEARANCE], inside + ESCAPE)
    limit = _mover_distance(mpos, mvel, age)
    statics, movers = (pts, start, box, walls), (mpos, mvel, gstart, gbox)
    speed = math.sqrt(command[0] ** 2 + command[1] ** 2 + command[2] ** 2)
    c = command.copy()  # the command as the vehicle flies it
    if speed > vmax:
        c *= vmax / speed
    first = _violation(velocity, c, prm, statics, movers, g, clearance, limit, age)
    evaluated = 1
    if first == 0:
        out[:] = command
        stats[S_EVALUATED] = evaluated
        return CLEAR
    stats[S_VIOLATION] = first * prm[STEP]
    # The candidates: the fixed set, the command slowed down, hover and the brake.
    k_fixed = fixed.shape[0]
    cand = np.empty((k_fixed + scales.shape[0] + 2, 3))
    cand[:k_fixed] = fixed
    for i in range(scales.shape[0]):
        cand[k_fixed + i] = c * scales[i]
    cand[-2] = 0.0
    cand[-1, 0], cand[-1, 1], cand[-1, 2] = _brake(vx, vy, vz, tau, accel, period)
    gap = np.empty(cand.shape[0])
    for i in range(cand.shape[0]):
        gap[i] = (cand[i, 0] - c[0]) ** 2 + (cand[i, 1] - c[1]) ** 2 + (cand[i, 2] - c[2]) ** 2
    order = np.argsort(gap, kind="mergesort")  # stable: equal gaps keep the listed order
    brake = cand.shape[0] - 1
    starts = np.empty(max(int(prm[STARTS]), 1), np.int64)
    n_safe, n = _search(velocity, cand, order, prm, statics, movers, g, clearance, limit, age,
                        starts)
    evaluated += n
    code = ADJUSTED
    if n_safe == 0 and gbox.shape[0] > 0:
        # Nothing keeps the growing clearance from what moves (a fast mover close by: the
        # clearance grows by GROWTH per second of extrapolation, the estimate's error).
        # Braking in its path is the worst answer to something that comes at the vehicle, so
        # before it the nearest command that keeps the clearance without the growth.
        code = TIGHT
        limit = min(limit, prm[CLEARANCE])
        n_safe, n = _search(velocity, cand, order, prm, statics, movers, g, clearance, limit,
                            age, starts)
        evaluated += n
    if n_safe == 0:
        # Nothing is safe: the command whose rollout meets a static point or the geofence
        # latest, and of those the one that comes least deep into what moves; ties go to the
        # brake, not to the command's neighbours. Not the one whose first violation of all
        # comes latest: from a mover faster than the vehicle that is running away, which it
        # catches in full, where sidestepping comes close but is not hit.
        still = (mpos[:0], mvel[:0], gstart[:1], gbox[:0])
        steps = int(prm[HORIZON] / prm[STEP] + 0.5) + 1
        best_hit, best_depth = -1, np.inf
        for k in range(cand.shape[0]):
            i = brake if k == 0 else order[k - 1]
            if k > 0 and i == brake:
                continue
            hit = _violation(velocity, cand[i], prm, statics, still, g, clearance, limit, age)
            hit = steps if hit == 0 else hit
            depth = _mover_depth(velocity, cand[i], prm, movers, limit, age)
            if hit > best_hit or (hit == best_hit and depth < best_depth):
                best_hit, best_depth = hit, depth
                out[:] = cand[i]
        stats[S_EVALUATED] = evaluated + cand.shape[0]
        return NO_SAFE
    # Bisection along the segment from each of the nearest safe candidates toward the command;
    # the nearest result wins (the nearest candidate need not give the nearest point).
    gap_best = np.inf
    for k in range(n_safe):
        s = cand[starts[k]]
        lo, hi = 0.0, 1.0
        for _ in range(int(prm[REFINE])):
            mid = 0.5 * (lo + hi)
            hit = _violation(velocity, s + mid * (c - s), prm, statics, movers, g, clearance,
                             limit, age)
            evaluated += 1
            if hit == 0:
                lo = mid
            else:
                hi = mid
        r = s + lo * (c - s)
        d = (r[0] - c[0]) ** 2 + (r[1] - c[1]) ** 2 + (r[2] - c[2]) ** 2
        if d < gap_best:
            gap_best = d
            out[:] = r
    stats[S_EVALUATED] = evaluated
    return code


@nb.njit(**JIT)
def _search(velocity, cand, order, prm, statics, movers, g, clearance, limit, age, starts):
    """The candidates in ``order`` until ``starts`` [S] holds S safe ones: the number found
    and the rollouts run."""
    n_safe = evaluated = 0
    for i in order:
        evaluated += 1
        if _violation(velocity, cand[i], prm, statics, movers, g, clearance, limit, age) == 0:
            starts[n_safe] = i
            n_safe += 1
            if n_safe == starts.shape[0]:
                break
    return n_safe, evaluated


# Bits per axis of a memory voxel's key (world voxel indices modulo 2^KEY_BITS, three in one
# key): 1,024 voxels of 0.1 m span 102 m, far more than the memory spans (ShieldConfig checks
# it), so its voxels' keys never collide, and a key is sorted in one counting pass per axis
# (:func:`_radix_order`).
KEY_BITS = 10


@nb.njit(**JIT)
def _radix_order(keys):
    """The order that sorts ``keys`` (non-negative, below 2^(3 KEY_BITS)): an LSD radix sort
    in three stable counting passes, one per axis, linear in the keys (a comparison sort of a
    scan's ~7,000 keys took most of the memory's intake). Equal keys keep their input order."""
    n, size = keys.shape[0], 1 << KEY_BITS
    mask = size - 1
    order = np.arange(n)
    spare = np.empty(n, np.int64)
    count = np.empty(size + 1, np.int64)
    for shift in (0, KEY_BITS, 2 * KEY_BITS):
        count[:] = 0
        for i in range(n):
            count[((keys[order[i]] >> shift) & mask) + 1] += 1
        for d in range(size):
            count[d + 1] += count[d]
        for i in range(n):
            d = (keys[order[i]] >> shift) & mask
            spare[count[d]] = order[i]
            count[d] += 1
        order, spare = spare, order
    return order


@nb.njit(**JIT)
def memory_remember(scan, count, position, radius, voxel, keys, held, stamps, stamp, memory_s):
    """:meth:`~dnav_ros.navigator.shield.ScanMemory.remember`: the new scan's points (the first
    ``count`` columns of ``scan`` [3,*], as the history stores it) within ``radius`` of the
    UAV, moved to the world by ``position`` [3], one per ``voxel`` cube, merged with the held
    voxels [M] (sorted ``keys``, world points ``held`` [M,3], ``stamps``) that are younger than
    ``memory_s`` at ``stamp``; where both have a voxel, the new scan's point. Returns the new
    (keys, points, stamps), sorted by key."""
    r2 = radius * radius
    m = 0
    xs, ys, zs = scan[0], scan[1], scan[2]
    for i in range(count):  # false for non-finite points too
        if xs[i] ** 2 + ys[i] ** 2 + zs[i] ** 2 < r2:
            m += 1
    mask, inv = (1 << KEY_BITS) - 1, 1.0 / voxel
    world = np.empty((m, 3), np.float32)
    new = np.empty(m, np.int64)
    m = 0
    for i in range(count):
        x, y, z = xs[i], ys[i], zs[i]
        if x * x + y * y + z * z < r2:
            wx, wy, wz = x + position[0], y + position[1], z + position[2]
            world[m, 0], world[m, 1], world[m, 2] = wx, wy, wz
            new[m] = (((np.int64(math.floor(wx * inv)) & mask) << (2 * KEY_BITS))
                      | ((np.int64(math.floor(wy * inv)) & mask) << KEY_BITS)
                      | (np.int64(math.floor(wz * inv)) & mask))
            m += 1
    order = _radix_order(new)
    total = m + keys.shape[0]
    out_keys = np.empty(total, np.int64)
    out_points = np.empty((total, 3), np.float32)
    out_stamps = np.empty(total)
    t, j, i = 0, 0, 0
    oldest = stamp - memory_s
    while j < m or i < keys.shape[0]:  # merge two sorted lists, the new one first on ties
        if i < keys.shape[0] and stamps[i] < oldest:
            i += 1
            continue
        if j < m and (i == keys.shape[0] or new[order[j]] <= keys[i]):
            src, k = order[j], new[order[j]]
            j += 1
            if t > 0 and out_keys[t - 1] == k:
                continue  # the new scan's voxel has a point already
            out_points[t, 0], out_points[t, 1], out_points[t, 2] = (
                world[src, 0], world[src, 1], world[src, 2])
            out_stamps[t] = stamp
        else:
            k = keys[i]
            if t > 0 and out_keys[t - 1] == k:  # seen again by the new scan
                i += 1
                continue
            out_points[t, 0], out_points[t, 1], out_points[t, 2] = (
                held[i, 0], held[i, 1], held[i, 2])
            out_stamps[t] = stamps[i]
            i += 1
        out_keys[t] = k
        t += 1
    return out_keys[:t], out_points[:t], out_stamps[:t]


@nb.njit(**JIT)
def memory_unseen(held, stamps, newest, position, radius, slope):
    """:meth:`~dnav_ros.navigator.shield.ScanMemory.unseen`: the held world points [M,3] not
    seen by the newest scan (stamp < ``newest``), relative to ``position`` [3], within
    ``radius`` and below the elevation whose tangent is ``slope``; coordinate-major [3,K], as
    the shield's kernel reads them."""
    out = np.empty((3, held.shape[0]), np.float32)
    n = 0
    r2 = radius * radius
    for i in range(held.shape[0]):
        if stamps[i] >= newest:
            continue
        x, y, z = held[i, 0] - position[0], held[i, 1] - position[1], held[i, 2] - position[2]
        h2 = x * x + y * y
        if h2 + z * z < r2 and z < math.sqrt(h2) * slope:
            out[0, n], out[1, n], out[2, n] = x, y, z
            n += 1
    return out[:, :n].copy()
