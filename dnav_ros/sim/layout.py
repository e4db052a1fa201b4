"""Episode layouts of the Sec. IV.A scenarios, drawn in one compiled call per episode.

A layout is start and goal on two different arena edges, rings on the line between them, then
static boxes and cylinders, thin poles, linear movers, rotating bars, thin wires and balls,
each placed clear of start, goal and rings by rejection sampling. numba runs numpy's own
Generator (bit generator and distributions), so the draws are numpy's; the arithmetic is
numpy's too (no fastmath). One compiled call instead of ~150 small numpy calls, which dominated
an episode reset (docs/simulator.md); ``test_layouts_are_pinned`` holds every preset to its
digests, so a seed's worlds change only when a definition is meant to.

Rows are written in the layouts of :mod:`dnav_ros.sim.kernels.geometry`, in the row order
documented in :mod:`dnav_ros.sim.world`.
"""

from __future__ import annotations

import dataclasses
import math
from collections import namedtuple

import numba as nb
import numpy as np

from dnav_ros.jit import EXACT
from dnav_ros.sim.config import WorldConfig

PARK_Z = -10.0  # a waiting ball sits below the floor: no ray reaches it, nothing collides

# WorldConfig as numba takes it: a namedtuple of the same fields.
LayoutParams = namedtuple("LayoutParams", [f.name for f in dataclasses.fields(WorldConfig)])


def layout_params(cfg: WorldConfig) -> LayoutParams:
    """The config's values as a LayoutParams, typed as the dataclass declares them (a YAML
    ``5`` for a float field would otherwise compile an integer variant)."""
    values = []
    for f in dataclasses.fields(cfg):
        v, default = getattr(cfg, f.name), f.default
        values.append(tuple(map(float, v)) if isinstance(default, tuple) else type(default)(v))
    return LayoutParams(*values)


@nb.njit(**EXACT)
def split(n):
    """How n obstacles of a class divide into boxes and cylinders: (boxes, cylinders)."""
    return n // 2, n - n // 2


@nb.njit(**EXACT)
def draw(rng, p, boxes, cylinders, spheres, capsules, start, goal, ring_centre, ring_normal,
         mover_anchor, mover_target, mover_speed, mover_timer, rot_yaw, rot_rate, ball_velocity,
         ball_travelled, ball_wait):
    """One env's new episode from ``rng`` into its rows (the arrays of World, at index b).

    Plain loops throughout: numba compiles numpy array expressions and slice assignments many
    times slower, and the first layout of a fresh install waits for that."""
    size = p.size
    _start_and_goal(rng, size, p.edge_inset, p.height_range, start, goal)
    _place_rings(rng, p.ring_height, p.ring_inner_half, p.ring_bar, start, goal, ring_centre,
                 ring_normal, boxes)
    n_clear = 2 + p.n_rings
    clear = np.empty((n_clear, 2))
    radii = np.empty(n_clear)
    for c, point in enumerate((start, goal)):
        clear[c, 0], clear[c, 1], radii[c] = point[0], point[1], p.clearance
    for k in range(p.n_rings):
        clear[2 + k, 0], clear[2 + k, 1] = ring_centre[k, 0], ring_centre[k, 1]
        radii[2 + k] = p.clearance + (p.ring_inner_half + p.ring_bar)

    # Static boxes and cylinders, then the thin poles (static cylinders too).
    nb_, nc = split(p.n_static)
    half = rng.uniform(p.static_width[0], p.static_width[1], (nb_, 2))
    height = static_heights(rng, p.static_height_bands, p.static_height_weights, nb_)
    reach = np.empty(nb_)
    for i in range(nb_):
        half[i, 0], half[i, 1] = 0.5 * half[i, 0], 0.5 * half[i, 1]
        height[i] = min(height[i], size[2])
        reach[i] = math.hypot(half[i, 0], half[i, 1])
    xy = _free_xy(rng, size, nb_, clear, radii, reach)
    yaw = rng.uniform(0.0, np.pi, nb_)
    for i in range(nb_):
        _box_row(boxes[i], xy[i], 0.5 * height[i], half[i], 0.5 * height[i], yaw[i])
    radius = rng.uniform(p.static_width[0], p.static_width[1], nc)
    height = static_heights(rng, p.static_height_bands, p.static_height_weights, nc)
    for i in range(nc):
        radius[i], height[i] = 0.5 * radius[i], min(height[i], size[2])
    xy = _free_xy(rng, size, nc, clear, radii, radius)
    for i in range(nc):
        _cylinder_row(cylinders[i], xy[i], height[i], radius[i])
    npl = p.n_poles
    radius = rng.uniform(p.pole_radius[0], p.pole_radius[1], npl)
    height = rng.uniform(p.pole_height[0], p.pole_height[1], npl)
    for i in range(npl):
        height[i] = min(height[i], size[2])
    xy = _free_xy(rng, size, npl, clear, radii, radius)
    for i in range(npl):
        _cylinder_row(cylinders[nc + i], xy[i], height[i], radius[i])
    nc += npl  # the linear movers' cylinders follow every static one

    # Linear movers: cuboids then cylinders, anchored clear of start and goal.
    nlb, nlc = split(p.n_linear)
    height = rng.uniform(p.dynamic_height[0], p.dynamic_height[1], p.n_linear)
    half = rng.uniform(p.dynamic_width[0], p.dynamic_width[1], (nlb, 2))
    reach = np.empty(nlb)
    for i in range(p.n_linear):
        height[i] = min(height[i], size[2])
    for i in range(nlb):
        half[i, 0], half[i, 1] = 0.5 * half[i, 0], 0.5 * half[i, 1]
        reach[i] = math.hypot(half[i, 0], half[i, 1])
    xy = _free_xy(rng, size, nlb, clear, radii, reach)
    for i in range(nlb):
        mover_anchor[i, 0], mover_anchor[i, 1] = xy[i, 0], xy[i, 1]
        _box_row(boxes[nb_ + i], xy[i], 0.5 * height[i], half[i], 0.5 * height[i], 0.0)
    radius = rng.uniform(p.dynamic_width[0], p.dynamic_width[1], nlc)
    for i in range(nlc):
        radius[i] = 0.5 * radius[i]
    xy = _free_xy(rng, size, nlc, clear, radii, radius)
    for i in range(nlc):
        mover_anchor[nlb + i, 0], mover_anchor[nlb + i, 1] = xy[i, 0], xy[i, 1]
        _cylinder_row(cylinders[nc + i], xy[i], height[nlb + i], radius[i])
    target = mover_targets(rng, mover_anchor, p.dynamic_box, size)
    speed = rng.uniform(p.dynamic_speed[0], p.dynamic_speed[1], p.n_linear)
    timer = rng.uniform(0.0, p.speed_resample_s, p.n_linear)
    for i in range(p.n_linear):
        mover_target[i, 0], mover_target[i, 1] = target[i, 0], target[i, 1]
        mover_speed[i], mover_timer[i] = speed[i], timer[i]

    # Rotating bars / baffles about the vertical axis through their centre.
    nr, first = p.n_rotating, nb_ + nlb
    length = rng.uniform(p.bar_length[0], p.bar_length[1], nr)
    thickness = rng.uniform(p.bar_thickness[0], p.bar_thickness[1], nr)
    height = rng.uniform(p.dynamic_height[0], p.dynamic_height[1], nr)
    yaw = rng.uniform(-np.pi, np.pi, nr)
    rate = rng.uniform(p.rotation_rate[0], p.rotation_rate[1], nr)
    sense = rng.integers(0, 2, nr)  # numpy's choice((-1.0, 1.0), nr), draw for draw
    half = np.empty((nr, 2))
    for i in range(nr):
        half[i, 0], half[i, 1] = 0.5 * length[i], 0.5 * thickness[i]
        height[i] = min(height[i], size[2])
    xy = _free_xy(rng, size, nr, clear, radii, 0.5 * length)
    for i in range(nr):
        rot_yaw[i], rot_rate[i] = yaw[i], rate[i] * (2.0 * sense[i] - 1.0)
        _box_row(boxes[first + i], xy[i], 0.5 * height[i], half[i], 0.5 * height[i], yaw[i])

    # Thin wires: capsules, horizontal or slanted.
    nw = p.n_wires
    length = rng.uniform(p.wire_length[0], p.wire_length[1], nw)
    reach = np.empty(nw)
    for i in range(nw):
        reach[i] = 0.5 * length[i]
    xy = _free_xy(rng, size, nw, clear, radii, reach)
    cz = rng.uniform(p.wire_height[0], p.wire_height[1], nw)
    yaw = rng.uniform(-np.pi, np.pi, nw)
    slant = rng.uniform(-p.wire_max_slant_deg, p.wire_max_slant_deg, nw)
    radius = rng.uniform(p.wire_radius[0], p.wire_radius[1], nw)
    for i in range(nw):
        s = math.radians(slant[i])
        axis = (math.cos(s) * math.cos(yaw[i]), math.cos(s) * math.sin(yaw[i]), math.sin(s))
        for j, c in enumerate((xy[i, 0], xy[i, 1], cz[i])):
            capsules[i, j] = c - reach[i] * axis[j]
            capsules[i, 3 + j] = c + reach[i] * axis[j]
        capsules[i, 6] = radius[i]

    # Balls wait a random time (parked below the floor) before their first throw.
    radius = rng.uniform(p.ball_radius[0], p.ball_radius[1], p.n_balls)
    wait = rng.uniform(0.0, p.ball_wait[1], p.n_balls)
    for i in range(p.n_balls):
        spheres[i, 0], spheres[i, 1], spheres[i, 2], spheres[i, 3] = 0.0, 0.0, PARK_Z, radius[i]
        for j in range(3):
            ball_velocity[i, j] = 0.0
        ball_travelled[i], ball_wait[i] = 0.0, wait[i]


@nb.njit(**EXACT)
def static_heights(rng, edges, weights, n):
    """n heights [n]: a band between consecutive ``edges`` chosen with probability
    ``weights``, then uniform inside it (the public D-Nav code's static obstacles)."""
    band = rng.uniform(0.0, 1.0, n)
    inside = rng.uniform(0.0, 1.0, n)
    out = np.empty(n)
    for i in range(n):
        k, cumulative = 0, weights[0]
        while band[i] >= cumulative and k < len(weights) - 1:
            k += 1
            cumulative += weights[k]
        out[i] = edges[k] + inside[i] * (edges[k + 1] - edges[k])
    return out


@nb.njit(**EXACT)
def mover_targets(rng, anchor, box, size):
    """A new target per linear mover [n,2]: uniform within +-dynamic_box of its anchor, in the
    arena."""
    offset = rng.uniform(-box, box, anchor.shape)
    out = np.empty(anchor.shape)
    for i in range(anchor.shape[0]):
        for j in range(2):
            out[i, j] = min(max(anchor[i, j] + offset[i, j], 0.0), size[j])
    return out


@nb.njit(**EXACT)
def _on_edge(rng, size, inset, heights, edge, out):
    """A point ``edge_inset`` inside arena edge 0 (x = 0), 1 (x = max), 2 (y = 0), 3 (y = max)."""
    lx, ly = size[0], size[1]
    u = rng.uniform(2.0 * inset, (lx if edge >= 2 else ly) - 2.0 * inset)
    if edge == 0:
        out[0], out[1] = inset, u
    elif edge == 1:
        out[0], out[1] = lx - inset, u
    elif edge == 2:
        out[0], out[1] = u, inset
    else:
        out[0], out[1] = u, ly - inset
    out[2] = rng.uniform(heights[0], heights[1])


@nb.njit(**EXACT)
def _start_and_goal(rng, size, inset, heights, start, goal):
    """Start on one arena edge, goal on a different one, at least half the arena apart."""
    start_edge = rng.integers(0, 4)
    goal_edge = (start_edge + rng.integers(1, 4)) % 4
    _on_edge(rng, size, inset, heights, start_edge, start)
    _on_edge(rng, size, inset, heights, goal_edge, goal)
    for _ in range(32):
        dx, dy = goal[0] - start[0], goal[1] - start[1]
        if math.sqrt(dx * dx + dy * dy) >= 0.5 * min(size[0], size[1]):
            break
        _on_edge(rng, size, inset, heights, goal_edge, goal)


@nb.njit(**EXACT)
def _place_rings(rng, heights, a, w, start, goal, ring_centre, ring_normal, boxes):
    """Box-ring gates across the start -> goal line, evenly spread along it: 4 bars each,
    local box x along the ring normal (depth ring_bar), y the lateral axis."""
    n = ring_centre.shape[0]
    if n == 0:
        return
    lx, ly = goal[0] - start[0], goal[1] - start[1]
    h = math.hypot(lx, ly)
    nx, ny = lx / h, ly / h
    jitter = rng.uniform(-0.2, 0.2, n)
    height = rng.uniform(heights[0], heights[1], n)
    for k in range(n):
        frac = (k + 1.0 + jitter[k]) / (n + 1)
        ring_centre[k, 0], ring_centre[k, 1] = start[0] + frac * lx, start[1] + frac * ly
        ring_centre[k, 2] = height[k]
        ring_normal[k, 0], ring_normal[k, 1], ring_normal[k, 2] = nx, ny, 0.0
    off = a + 0.5 * w
    first = boxes.shape[0] - 4 * n
    for k in range(n):
        cx, cy, cz = ring_centre[k, 0], ring_centre[k, 1], ring_centre[k, 2]
        bars = (
            (cx, cy, cz + off, 0.5 * w, a + w, 0.5 * w),  # top and bottom
            (cx, cy, cz - off, 0.5 * w, a + w, 0.5 * w),
            (cx - off * ny, cy + off * nx, cz, 0.5 * w, 0.5 * w, a),  # the two sides
            (cx + off * ny, cy - off * nx, cz, 0.5 * w, 0.5 * w, a),
        )
        for j in range(4):
            row = boxes[first + 4 * k + j]
            for c in range(6):
                row[c] = bars[j][c]
            row[6], row[7] = nx, ny


@nb.njit(**EXACT)
def _free_xy(rng, size, n, clear, radii, footprint):
    """n uniform xy positions [n,2] whose footprint keeps ``radii`` clear of the points
    ``clear``: the ones too close are redrawn, in order, up to 64 rounds."""
    xy = rng.uniform(0.0, 1.0, (n, 2))
    for i in range(n):
        xy[i, 0] *= size[0]
        xy[i, 1] *= size[1]
    bad = np.empty(n, np.bool_)
    for _ in range(64):
        n_bad = 0
        for i in range(n):
            near = False
            for c in range(clear.shape[0]):
                dx, dy = xy[i, 0] - clear[c, 0], xy[i, 1] - clear[c, 1]
                near |= math.sqrt(dx * dx + dy * dy) - footprint[i] < radii[c]
            bad[i] = near
            n_bad += near
        if n_bad == 0:
            break
        redraw = rng.uniform(0.0, 1.0, (n_bad, 2))
        j = 0
        for i in range(n):
            if bad[i]:
                xy[i, 0], xy[i, 1] = redraw[j, 0] * size[0], redraw[j, 1] * size[1]
                j += 1
    return xy


@nb.njit(**EXACT)
def _box_row(row, xy, cz, half_xy, half_z, yaw):
    row[0], row[1], row[2] = xy[0], xy[1], cz
    row[3], row[4], row[5] = half_xy[0], half_xy[1], half_z
    row[6], row[7] = math.cos(yaw), math.sin(yaw)


@nb.njit(**EXACT)
def _cylinder_row(row, xy, height, radius):
    row[0], row[1], row[2], row[3], row[4] = xy[0], xy[1], 0.0, height, radius
