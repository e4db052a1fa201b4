"""The expert's compiled planner: candidate rollouts scored against predicted obstacles.

One call plans every env of a batch (a chunk of envs per numba thread). For each env:

1. *What it sees*: the obstacles whose horizontal footprint circle (the simulator's own
   :func:`~dnav_ros.sim.kernels.geometry.footprint`) lies within ``visible_radius`` of the UAV,
   copied with their ground-truth motion -- linear movers' velocity (speed toward their current
   target), balls' velocity, bars' yaw rate. Parked balls (below the floor) are left out.
2. *Prediction*: each visible obstacle's row at every check time t_k = k * check_s, k = 1..K
   (constant velocity, constant rate), shared by all candidates.
3. *Rollouts*: each candidate velocity command is held for ``commit_s`` (by default the whole
   horizon; when shorter, a zero command brakes the vehicle for the rest, so that a free
   candidate leaves a way to stop), after the commands still in the vehicle's delay line (a
   vehicle with a command delay flies those first, whatever is chosen now), flown through the
   vehicle's lag model (the same semi-implicit Euler, speed and acceleration limits as the
   simulator's vehicle, at the control dt) and checked every ``check_s``: the clearance is the
   least, over obstacles and the flight volume's faces (floor, ceiling where there is one, the
   arena's walls and top), of the signed distance (:func:`~dnav_ros.sim.kernels.geometry.sdf`)
   minus the required distance -- collision radius + margin, + margin_growth * t for moving
   obstacles -- taken at the vehicle and, with ``clear_below``, that far under it (a column of
   clear air: see ExpertConfig).
4. *Score* (lower is better): time to go -- the first t_k within ``arrive`` of the target,
   else T + remaining distance at the horizon's end / v_max (ring waypoints add
   ``axis_weight`` x the distance off the ring's axis; horizontally the remaining distance is
   the route's cost-to-go, :mod:`dnav_ros.expert.route`); + the clearance barrier,
   barrier_weight * sum_k check_s ((influence - clearance_k) / influence)^2 over the points
   closer than the influence; + the altitude term, altitude_weight * sum_k check_s excess_k^2,
   excess_k the metres outside the episode's altitude band (R_alt's band: the start and
   targets' heights +- the reward's margin); + smooth_weight * |v_c - v_previous| / v_max. A
   candidate whose clearance goes negative at any check is *colliding*. The best non-colliding
   candidate is chosen; when every candidate collides, the one with the smallest worst
   violation.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dnav_ros.expert.route import field_at
from dnav_ros.jit import JIT, launch
from dnav_ros.sim.kernels.geometry import footprint, sdf, z_extent

_ROW = 8  # widest primitive row (box)


@nb.njit(**JIT)
def _add(kind, rows, i, vx, vy, vz, rate, px, py, radius, n, vis_kind, vis_rows, vis_motion):
    """Append primitive ``i`` of ``rows`` to the visible list when its footprint is near."""
    cx, cy, rxy = footprint(kind, rows, i)
    if math.sqrt((cx - px) ** 2 + (cy - py) ** 2) - rxy > radius:
        return n
    if z_extent(kind, rows, i)[1] < 0.0:  # parked below the floor
        return n
    vis_kind[n] = kind
    for c in range(rows.shape[1]):
        vis_rows[n, c] = rows[i, c]
    vis_motion[n, 0], vis_motion[n, 1], vis_motion[n, 2], vis_motion[n, 3] = vx, vy, vz, rate
    return n + 1


@nb.njit(**JIT)
def _gather(b, boxes, cylinders, spheres, capsules, lin_box, lin_cyl, rot_box, mover_target,
            mover_speed, rot_rate, ball_velocity, px, py, radius, vis_kind, vis_rows,
            vis_motion):
    """Visible obstacles of env b with their motion (vx, vy, vz, yaw rate); returns the count."""
    n = 0
    n_rot = rot_rate.shape[1]
    n_lin_box = mover_speed.shape[1] - (cylinders.shape[1] - lin_cyl)
    for i in range(boxes.shape[1]):
        vx = vy = rate = 0.0
        if lin_box <= i < lin_box + n_lin_box:
            vx, vy = _mover_velocity(boxes[b], i, mover_target[b], mover_speed[b], i - lin_box)
        elif rot_box <= i < rot_box + n_rot:
            rate = rot_rate[b, i - rot_box]
        n = _add(0, boxes[b], i, vx, vy, 0.0, rate, px, py, radius, n, vis_kind, vis_rows,
                 vis_motion)
    for i in range(cylinders.shape[1]):
        vx = vy = 0.0
        if i >= lin_cyl:
            vx, vy = _mover_velocity(cylinders[b], i, mover_target[b], mover_speed[b],
                                     n_lin_box + i - lin_cyl)
        n = _add(1, cylinders[b], i, vx, vy, 0.0, 0.0, px, py, radius, n, vis_kind, vis_rows,
                 vis_motion)
    for i in range(spheres.shape[1]):
        n = _add(2, spheres[b], i, ball_velocity[b, i, 0], ball_velocity[b, i, 1],
                 ball_velocity[b, i, 2], 0.0, px, py, radius, n, vis_kind, vis_rows, vis_motion)
    for i in range(capsules.shape[1]):
        n = _add(3, capsules[b], i, 0.0, 0.0, 0.0, 0.0, px, py, radius, n, vis_kind, vis_rows,
                 vis_motion)
    return n


@nb.njit(**JIT)
def _mover_velocity(rows, i, target, speed, m):
    """Ground-truth velocity of linear mover m (row i): its speed toward its current target."""
    dx, dy = target[m, 0] - rows[i, 0], target[m, 1] - rows[i, 1]
    dist = math.sqrt(dx * dx + dy * dy)
    if dist < 1e-9:
        return 0.0, 0.0
    return speed[m] * dx / dist, speed[m] * dy / dist


@nb.njit(**JIT)
def _predict(n, k_checks, check_s, growth, vis_kind, vis_rows, vis_motion, pred, pred_xy,
             vis_rxy, vis_growth):
    """Rows of the visible obstacles at t_k = (k + 1) check_s, their footprint centres, and
    the margin growth each gets (moving ones only)."""
    for i in range(n):
        kind = vis_kind[i]
        vx, vy, vz, rate = vis_motion[i, 0], vis_motion[i, 1], vis_motion[i, 2], vis_motion[i, 3]
        cx, cy, rxy = footprint(kind, vis_rows, i)
        vis_rxy[i] = rxy
        vis_growth[i] = growth if (vx != 0.0 or vy != 0.0 or vz != 0.0 or rate != 0.0) else 0.0
        for k in range(k_checks):
            t = (k + 1) * check_s
            row = pred[k, i]
            for c in range(_ROW):
                row[c] = vis_rows[i, c]
            if kind == 3:  # wires are static
                pred_xy[k, i, 0], pred_xy[k, i, 1] = cx, cy
                continue
            row[0] += vx * t
            row[1] += vy * t
            if kind != 1:
                row[2] += vz * t
            if rate != 0.0:  # box yaw: (cos, sin) turned by rate * t
                c0, s0 = vis_rows[i, 6], vis_rows[i, 7]
                cw, sw = math.cos(rate * t), math.sin(rate * t)
                row[6], row[7] = c0 * cw - s0 * sw, s0 * cw + c0 * sw
            pred_xy[k, i, 0], pred_xy[k, i, 1] = cx + vx * t, cy + vy * t


@nb.njit(**JIT)
def _rollout(ux, uy, uz, p0, v0, pending, n_pending, tau, dt, substeps, k_checks, commit,
             check_s, max_speed, max_accel,
             target, axis, axis_weight, field, cell, n, vis_kind, vis_growth, pred, pred_xy,
             vis_rxy, size, ceiling, base, below, influence, arrive, barrier_weight, band_lo,
             band_hi, altitude_weight, give_up, bound):
    """(time to go, penalties, worst violation) of one command; the penalties are the
    weighted clearance barrier and altitude terms, in seconds. The first ``n_pending`` ticks
    fly the commands already sent and still in the vehicle's delay line (``pending``, in the
    order they take effect), then the candidate.

    Stops early when ``give_up`` (a free candidate exists) and it collides (a positive
    violation), or once its cost can no longer beat ``bound`` (time to go is at least
    t_k + (distance - arrive) / v_max; the penalties only grow): then time to go is inf."""
    k_cmd = max_speed / max(math.sqrt(ux * ux + uy * uy + uz * uz), max_speed)
    ux, uy, uz = ux * k_cmd, uy * k_cmd, uz * k_cmd
    px, py, pz = p0[0], p0[1], p0[2]
    vx, vy, vz = v0[0], v0[1], v0[2]
    top = min(ceiling, size[2])
    togo, barrier, altitude, worst = np.inf, 0.0, 0.0, -np.inf
    tick = 0
    for k in range(k_checks):
        if k == commit:
            ux = uy = uz = 0.0  # then brake: a candidate must leave a way to stop
        for _ in range(substeps):
            cx, cy, cz = ux, uy, uz
            if tick < n_pending:
                cx, cy, cz = pending[tick, 0], pending[tick, 1], pending[tick, 2]
            tick += 1
            ax, ay, az = (cx - vx) / tau, (cy - vy) / tau, (cz - vz) / tau
            k_acc = max_accel / max(math.sqrt(ax * ax + ay * ay + az * az), max_accel)
            vx += ax * k_acc * dt
            vy += ay * k_acc * dt
            vz += az * k_acc * dt
            px += vx * dt
            py += vy * dt
            pz += vz * dt
        t = (k + 1) * check_s
        excess = max(0.0, pz - band_hi) + max(0.0, band_lo - pz)
        altitude += excess * excess
        penalty = (barrier_weight * barrier + altitude_weight * altitude) * check_s
        ex, ey, ez = px - target[0], py - target[1], pz - target[2]
        distance = math.sqrt(ex * ex + ey * ey + ez * ez)
        if togo == np.inf and distance < arrive:
            togo = t
        elif togo == np.inf and t + penalty + max(0.0, distance - arrive) / max_speed >= bound:
            return np.inf, penalty, worst
        # The flight volume's faces; values beyond the influence change nothing, so they cap.
        clear = min(influence, min(pz, top - pz, px, size[0] - px, py, size[1] - py) - base)
        for i in range(n):
            req = base + vis_growth[i] * t
            reach = clear + req + vis_rxy[i]
            if reach > 0.0:
                dx, dy = px - pred_xy[k, i, 0], py - pred_xy[k, i, 1]
                if dx * dx + dy * dy >= reach * reach:
                    continue  # the footprint circle is farther than the clearance so far
            clear = min(clear, sdf(vis_kind[i], px, py, pz, pred[k], i) - req)
            if below > 0.0:  # the column of clear air under the vehicle
                clear = min(clear, sdf(vis_kind[i], px, py, pz - below, pred[k], i) - req)
        if clear < influence:
            barrier += ((influence - clear) / influence) ** 2
        worst = max(worst, -clear)
        if give_up and worst > 0.0:
            break
    if togo == np.inf:
        # Around the static clutter: the route's horizontal cost-to-go, not the line.
        horizontal = field_at(field, cell, px, py)
        remaining = math.sqrt(horizontal * horizontal + ez * ez)
        if axis_weight > 0.0:
            along = ex * axis[0] + ey * axis[1] + ez * axis[2]
            lx, ly, lz = ex - along * axis[0], ey - along * axis[1], ez - along * axis[2]
            remaining += axis_weight * math.sqrt(lx * lx + ly * ly + lz * lz)
        togo = k_checks * check_s + remaining / max_speed
    return togo, (barrier_weight * barrier + altitude_weight * altitude) * check_s, worst


@nb.njit(**JIT)
def _plan_envs(lo, hi, positions, velocities, pending, n_pending, tau, max_accel, bands,
               targets, axes, active, fields, cell, ceilings, previous,
               boxes, cylinders, spheres, capsules, lin_box, lin_cyl, rot_box, mover_target,
               mover_speed, rot_rate, ball_velocity, size, speeds, grid_heading, grid_climb,
               grid_speed, dt, substeps, k_checks, commit, check_s, max_speed, radius, base,
               below, growth, influence, arrive, barrier_weight, altitude_weight,
               smooth_weight, axis_weight, forced, out_command, out_cost, out_worst):
    total = boxes.shape[1] + cylinders.shape[1] + spheres.shape[1] + capsules.shape[1]
    vis_kind = np.empty(total, np.int64)
    vis_rows = np.zeros((total, _ROW))
    vis_motion = np.empty((total, 4))
    vis_rxy = np.empty(total)
    vis_growth = np.empty(total)
    pred = np.zeros((k_checks, total, _ROW))
    pred_xy = np.empty((k_checks, total, 2))
    n_grid = grid_heading.shape[0]
    n_speeds = speeds.shape[0]
    for b in range(lo, hi):
        out_command[b, 0] = out_command[b, 1] = out_command[b, 2] = 0.0
        out_cost[b], out_worst[b] = np.inf, np.inf
        p0, v0, target = positions[b], velocities[b], targets[b]
        finite = math.isfinite(tau[b]) and tau[b] > 0.0
        for j in range(3):
            finite = finite and math.isfinite(p0[j]) and math.isfinite(v0[j])
            finite = finite and math.isfinite(target[j]) and math.isfinite(axes[b, j])
        if not finite:
            continue  # hover: nothing sound to plan from
        n = _gather(b, boxes, cylinders, spheres, capsules, lin_box, lin_cyl, rot_box,
                    mover_target, mover_speed, rot_rate, ball_velocity, p0[0], p0[1], radius,
                    vis_kind, vis_rows, vis_motion)
        _predict(n, k_checks, check_s, growth, vis_kind, vis_rows, vis_motion, pred, pred_xy,
                 vis_rxy, vis_growth)
        tx, ty, tz = target[0] - p0[0], target[1] - p0[1], target[2] - p0[2]
        dist = math.sqrt(tx * tx + ty * ty + tz * tz)
        yaw0 = math.atan2(ty, tx)
        ring_axis = axes[b, 0] != 0.0 or axes[b, 1] != 0.0 or axes[b, 2] != 0.0
        w_axis = axis_weight if ring_axis else 0.0
        # Through a ring's 1.2 m aperture the bottom bar is closer than any column of air.
        column = 0.0 if ring_axis else below
        prev = previous[b]
        has_prev = math.isfinite(prev[0]) and math.isfinite(prev[1]) and math.isfinite(prev[2])
        best_cost, best_worst = np.inf, np.inf
        have_free = False
        forcing = math.isfinite(forced[b, 0])
        # Order: the previous choice, hover, straight at the target, then the grid; a free
        # candidate found early lets the colliding ones stop at their first collision.
        for c in range(1 if forcing else 2 + n_speeds + n_grid):
            if forcing:
                ux, uy, uz = forced[b, 0], forced[b, 1], forced[b, 2]
            elif c == 0:
                if not has_prev:
                    continue
                ux, uy, uz = prev[0], prev[1], prev[2]
            elif c == 1:
                ux = uy = uz = 0.0
            elif c < 2 + n_speeds:
                s = speeds[c - 2] / max(dist, 1e-9)
                ux, uy, uz = tx * s, ty * s, tz * s
            else:
                g = c - 2 - n_speeds
                yaw, climb, s = yaw0 + grid_heading[g], grid_climb[g], grid_speed[g]
                ux = s * math.cos(climb) * math.cos(yaw)
                uy = s * math.cos(climb) * math.sin(yaw)
                uz = s * math.sin(climb)
            change = 0.0
            if has_prev:
                change = math.sqrt((ux - prev[0]) ** 2 + (uy - prev[1]) ** 2 + (uz - prev[2]) ** 2)
            smooth = smooth_weight * change / max_speed
            bound = best_cost - smooth if have_free else np.inf
            togo, penalty, worst = _rollout(
                ux, uy, uz, p0, v0, pending[b], n_pending[b], tau[b], dt, substeps, k_checks,
                commit, check_s, max_speed,
                max_accel[b], target, axes[b], w_axis, fields[b, active[b]], cell, n, vis_kind,
                vis_growth, pred, pred_xy, vis_rxy, size, ceilings[b], base, column, influence,
                arrive, barrier_weight, bands[b, 0], bands[b, 1], altitude_weight, have_free,
                bound)
            cost = togo + penalty + smooth
            if worst <= 0.0:
                better = not have_free or cost < best_cost
                have_free = True
            else:
                better = not have_free and (worst < best_worst or (
                    worst == best_worst and cost < best_cost))
            if better or forcing:
                best_cost, best_worst = cost, worst
                out_command[b, 0], out_command[b, 1], out_command[b, 2] = ux, uy, uz
        out_cost[b], out_worst[b] = best_cost, best_worst


@nb.njit(parallel=True, **JIT)
def _plan_parallel(chunks, positions, velocities, pending, n_pending, tau, max_accel, bands,
                   targets, axes, active, fields, cell, ceilings, previous, boxes, cylinders,
                   spheres,
                   capsules, lin_box, lin_cyl, rot_box, mover_target, mover_speed, rot_rate,
                   ball_velocity, size, speeds, grid_heading, grid_climb, grid_speed, dt,
                   substeps, k_checks, commit, check_s, max_speed, radius, base, below, growth,
                   influence, arrive, barrier_weight, altitude_weight, smooth_weight,
                   axis_weight, forced, out_command, out_cost, out_worst):
    n = positions.shape[0]
    for c in nb.prange(chunks):
        _plan_envs(c * n // chunks, (c + 1) * n // chunks, positions, velocities, pending,
                   n_pending, tau, max_accel, bands, targets, axes, active, fields, cell,
                   ceilings, previous, boxes, cylinders, spheres, capsules, lin_box, lin_cyl,
                   rot_box, mover_target, mover_speed, rot_rate, ball_velocity, size, speeds,
                   grid_heading, grid_climb, grid_speed, dt, substeps, k_checks, commit,
                   check_s, max_speed, radius, base, below, growth, influence, arrive,
                   barrier_weight, altitude_weight, smooth_weight, axis_weight, forced,
                   out_command, out_cost, out_worst)


def plan(args: tuple) -> None:
    """Plan every env (``args``: the argument list of ``_plan_envs`` after lo, hi): writes the
    chosen world velocity commands [B,3], their cost and worst violation [B] (> 0: no
    candidate was collision-free). Where ``forced`` [B,3] is finite only that command is
    scored (the plan's own scoring, for checks)."""
    launch(_plan_envs, _plan_parallel, len(args[0]), args)
