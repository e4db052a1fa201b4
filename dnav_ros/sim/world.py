"""Worlds for B environments: generation of the Sec. IV.A scenarios and their obstacle motion.

Geometry lives in numpy arrays in the row layouts of :mod:`dnav_ros.sim.kernels` (the compiled
ray caster reads them directly), CPU-side whatever device the vehicle state is on. Row order per
kind, every env the same counts:

* boxes: static | linear movers | rotating bars | ring bars (4 per ring)
* cylinders: static | linear movers
* spheres: thrown balls
* capsules: thin wires (static)

Each episode's layout comes from its own generator seeded with (seed, env, episode), so an
episode is reproducible whatever the other environments do; obstacle motion draws from one
world-wide generator seeded with the seed, so a run is reproducible as a whole. A batch that is
one worker's share of a larger one (:mod:`dnav_ros.sim.parallel`) numbers its envs from
``env_offset``, so its layouts are those of the whole batch, and seeds its motion stream with
:func:`batch_seed`.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

from dnav_ros.sim import kernels
from dnav_ros.sim.config import WorldConfig

_PARK_Z = -10.0  # a waiting ball sits below the floor: no ray reaches it, nothing collides


def batch_seed(seed: int, env_offset: int) -> int:
    """Seed of a batch's own random streams (obstacle motion, vehicle randomisation, LiDAR
    noise): the seed itself for a whole batch, one drawn from (seed, env_offset) for a worker's
    share, so that no two shares repeat each other's streams."""
    if env_offset == 0:
        return seed
    return int(np.random.SeedSequence([seed, env_offset]).generate_state(1, np.uint64)[0])


class World:
    """Obstacle geometry and motion state of B environments (global env indices
    env_offset .. env_offset + B - 1)."""

    def __init__(self, cfg: WorldConfig, batch_size: int, seed: int, env_offset: int = 0) -> None:
        self.cfg = cfg
        self.batch_size = batch_size
        self.seed = seed
        self.env_offset = env_offset
        b = batch_size
        self.n_static_boxes = cfg.n_static // 2
        self.n_static_cyl = cfg.n_static - self.n_static_boxes
        self.nlin_boxes = cfg.n_linear // 2
        self.nlin_cyl = cfg.n_linear - self.nlin_boxes
        n_boxes = self.n_static_boxes + self.nlin_boxes + cfg.n_rotating + 4 * cfg.n_rings
        self.boxes = np.zeros((b, n_boxes, kernels.BOX_COLS))
        self.cylinders = np.zeros((b, self.n_static_cyl + self.nlin_cyl, kernels.CYL_COLS))
        self.spheres = np.zeros((b, cfg.n_balls, kernels.SPH_COLS))
        self.capsules = np.zeros((b, cfg.n_wires, kernels.CAP_COLS))
        self.start = np.zeros((b, 3))
        self.goal = np.zeros((b, 3))
        self.ring_centre = np.zeros((b, cfg.n_rings, 3))
        self.ring_normal = np.zeros((b, cfg.n_rings, 3))  # horizontal, along start -> goal
        # Linear movers (boxes then cylinders, one list): anchor, target xy, speed, resample timer.
        n_lin = cfg.n_linear
        self.mover_anchor = np.zeros((b, n_lin, 2))
        self.mover_target = np.zeros((b, n_lin, 2))
        self.mover_speed = np.zeros((b, n_lin))
        self.mover_timer = np.zeros((b, n_lin))
        self.rot_yaw = np.zeros((b, cfg.n_rotating))
        self.rot_rate = np.zeros((b, cfg.n_rotating))
        self.ball_velocity = np.zeros((b, cfg.n_balls, 3))
        self.ball_travelled = np.zeros((b, cfg.n_balls))
        self.ball_wait = np.zeros((b, cfg.n_balls))
        self.episode = np.zeros(b, np.int64)
        self.rng = np.random.default_rng([batch_seed(seed, env_offset), 0x5EED])

    # ------------------------------------------------------------------ slices of the row arrays
    @property
    def lin_boxes(self) -> slice:
        return slice(self.n_static_boxes, self.n_static_boxes + self.nlin_boxes)

    @property
    def rot_boxes(self) -> slice:
        s = self.n_static_boxes + self.nlin_boxes
        return slice(s, s + self.cfg.n_rotating)

    @property
    def ring_boxes(self) -> slice:
        return slice(self.boxes.shape[1] - 4 * self.cfg.n_rings, self.boxes.shape[1])

    @property
    def lin_cyl(self) -> slice:
        return slice(self.n_static_cyl, self.cylinders.shape[1])

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        return self.boxes, self.cylinders, self.spheres, self.capsules

    # ---------------------------------------------------------------------------- generation
    def generate(self, envs: np.ndarray) -> None:
        """Lay out a new episode for each env index in ``envs``."""
        for b in envs.tolist():
            rng = np.random.default_rng([self.seed, self.env_offset + b, int(self.episode[b])])
            self.episode[b] += 1
            self._generate_one(b, rng)

    def _generate_one(self, b: int, rng: np.random.Generator) -> None:
        cfg = self.cfg
        size = np.asarray(cfg.size)
        self.start[b], self.goal[b] = _start_and_goal(cfg, rng)
        keep_clear = [self.start[b, :2], self.goal[b, :2]]
        self._place_rings(b, rng)
        keep_clear += list(self.ring_centre[b, :, :2])
        clear = np.asarray(keep_clear)
        ring_clear = cfg.ring_inner_half + cfg.ring_bar
        radii = np.full(len(clear), cfg.clearance)
        radii[2:] += ring_clear

        def free_xy(n: int, footprint: np.ndarray) -> np.ndarray:
            return _sample_free_xy(rng, n, size[:2], clear, radii, footprint)

        # Static boxes and cylinders.
        nb_, nc = self.n_static_boxes, self.n_static_cyl
        half = 0.5 * rng.uniform(*cfg.static_width, (nb_, 2))
        height = np.minimum(rng.uniform(*cfg.static_height, nb_), size[2])
        xy = free_xy(nb_, np.hypot(half[:, 0], half[:, 1]))
        self.boxes[b, :nb_] = _box_rows(
            xy, 0.5 * height, half, 0.5 * height, rng.uniform(0, np.pi, nb_)
        )
        radius = 0.5 * rng.uniform(*cfg.static_width, nc)
        height = np.minimum(rng.uniform(*cfg.static_height, nc), size[2])
        self.cylinders[b, :nc] = _cylinder_rows(free_xy(nc, radius), height, radius)

        # Linear movers: cuboids then cylinders, anchored clear of start and goal.
        nlb, nlc = self.nlin_boxes, self.nlin_cyl
        height = np.minimum(rng.uniform(*cfg.dynamic_height, cfg.n_linear), size[2])
        half = 0.5 * rng.uniform(*cfg.dynamic_width, (nlb, 2))
        xy_b = free_xy(nlb, np.hypot(half[:, 0], half[:, 1]))
        self.boxes[b, self.lin_boxes] = _box_rows(
            xy_b, 0.5 * height[:nlb], half, 0.5 * height[:nlb], np.zeros(nlb)
        )
        radius = 0.5 * rng.uniform(*cfg.dynamic_width, nlc)
        xy_c = free_xy(nlc, radius)
        self.cylinders[b, self.lin_cyl] = _cylinder_rows(xy_c, height[nlb:], radius)
        self.mover_anchor[b] = np.concatenate((xy_b, xy_c))
        self.mover_target[b] = self._mover_targets(self.mover_anchor[b], rng)
        self.mover_speed[b] = rng.uniform(*cfg.dynamic_speed, cfg.n_linear)
        self.mover_timer[b] = rng.uniform(0.0, cfg.speed_resample_s, cfg.n_linear)

        # Rotating bars / baffles about the vertical axis through their centre.
        nr = cfg.n_rotating
        length = rng.uniform(*cfg.bar_length, nr)
        half = np.stack((0.5 * length, 0.5 * rng.uniform(*cfg.bar_thickness, nr)), axis=1)
        height = np.minimum(rng.uniform(*cfg.dynamic_height, nr), size[2])
        self.rot_yaw[b] = rng.uniform(-np.pi, np.pi, nr)
        self.rot_rate[b] = rng.uniform(*cfg.rotation_rate, nr) * rng.choice((-1.0, 1.0), nr)
        self.boxes[b, self.rot_boxes] = _box_rows(
            free_xy(nr, 0.5 * length), 0.5 * height, half, 0.5 * height, self.rot_yaw[b]
        )

        # Thin wires: capsules, horizontal or slanted.
        nw = cfg.n_wires
        length = rng.uniform(*cfg.wire_length, nw)
        centre = np.concatenate(
            (free_xy(nw, 0.5 * length), rng.uniform(*cfg.wire_height, (nw, 1))), axis=1
        )
        yaw = rng.uniform(-np.pi, np.pi, nw)
        slant = np.radians(rng.uniform(-cfg.wire_max_slant_deg, cfg.wire_max_slant_deg, nw))
        axis = np.stack(
            (np.cos(slant) * np.cos(yaw), np.cos(slant) * np.sin(yaw), np.sin(slant)), axis=1
        )
        a = centre - 0.5 * length[:, None] * axis
        e = centre + 0.5 * length[:, None] * axis
        self.capsules[b] = np.concatenate((a, e, rng.uniform(*cfg.wire_radius, (nw, 1))), axis=1)

        # Balls wait a random time (parked below the floor) before their first throw.
        self.spheres[b, :, :3] = (0.0, 0.0, _PARK_Z)
        self.spheres[b, :, 3] = rng.uniform(*cfg.ball_radius, cfg.n_balls)
        self.ball_velocity[b] = 0.0
        self.ball_travelled[b] = 0.0
        self.ball_wait[b] = rng.uniform(0.0, cfg.ball_wait[1], cfg.n_balls)

    def _place_rings(self, b: int, rng: np.random.Generator) -> None:
        """Box-ring gates across the start -> goal line, evenly spread along it."""
        cfg = self.cfg
        n = cfg.n_rings
        if n == 0:
            return
        line = self.goal[b] - self.start[b]
        normal = np.array((line[0], line[1], 0.0)) / math.hypot(line[0], line[1])
        frac = (np.arange(n) + 1 + rng.uniform(-0.2, 0.2, n)) / (n + 1)
        centre = self.start[b] + frac[:, None] * line
        centre[:, 2] = rng.uniform(*cfg.ring_height, n)
        self.ring_centre[b] = centre
        self.ring_normal[b] = normal
        lateral = np.array((-normal[1], normal[0], 0.0))
        up = np.array((0.0, 0.0, 1.0))
        a, w = cfg.ring_inner_half, cfg.ring_bar
        off = a + 0.5 * w
        rows = []
        for c in centre:
            # Local box x is the ring normal (depth w), y the lateral axis.
            for shift, half in (
                (off * up, (0.5 * w, a + w, 0.5 * w)),
                (-off * up, (0.5 * w, a + w, 0.5 * w)),
                (off * lateral, (0.5 * w, 0.5 * w, a)),
                (-off * lateral, (0.5 * w, 0.5 * w, a)),
            ):
                p = c + shift
                rows.append((*p, *half, normal[0], normal[1]))
        self.boxes[b, self.ring_boxes] = np.asarray(rows)

    def _mover_targets(self, anchor: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        box = self.cfg.dynamic_box
        size = np.asarray(self.cfg.size[:2])
        return np.clip(anchor + rng.uniform(-box, box, anchor.shape), 0.0, size)

    # ------------------------------------------------------------------------------ motion
    def advance(self, dt: float, uav_position: np.ndarray, uav_goal: np.ndarray) -> None:
        """Move every dynamic obstacle by one tick; balls are thrown at the UAV's path."""
        cfg = self.cfg
        rng = self.rng
        if cfg.n_linear:
            self._advance_movers(dt, rng)
        if cfg.n_rotating:
            self.rot_yaw += self.rot_rate * dt
            rows = self.boxes[:, self.rot_boxes]  # a view: written in place
            rows[..., 6], rows[..., 7] = np.cos(self.rot_yaw), np.sin(self.rot_yaw)
        if cfg.n_balls:
            self._advance_balls(dt, rng, uav_position, uav_goal)

    def _advance_movers(self, dt: float, rng: np.random.Generator) -> None:
        cfg = self.cfg
        self.mover_timer -= dt
        resample = self.mover_timer <= 0.0
        if resample.any():
            self.mover_speed[resample] = rng.uniform(*cfg.dynamic_speed, int(resample.sum()))
            self.mover_timer[resample] += cfg.speed_resample_s
        arrive = np.empty(self.mover_speed.shape, bool)
        kernels.move_linear(self.boxes, self.lin_boxes.start, self.cylinders, self.lin_cyl.start,
                            self.mover_target, self.mover_speed, dt, arrive)
        if arrive.any():
            self.mover_target[arrive] = self._mover_targets(self.mover_anchor[arrive], rng)

    def _advance_balls(
        self, dt: float, rng: np.random.Generator, uav_position: np.ndarray, uav_goal: np.ndarray
    ) -> None:
        cfg = self.cfg
        centre = self.spheres[..., :3]  # a view: written in place
        flying = centre[..., 2] > _PARK_Z / 2
        centre[flying] += self.ball_velocity[flying] * dt
        self.ball_travelled[flying] += np.linalg.norm(self.ball_velocity[flying], axis=-1) * dt
        landed = flying & (self.ball_travelled > 2.0 * cfg.ball_throw_distance)
        centre[landed] = (0.0, 0.0, _PARK_Z)
        self.ball_wait[landed] = rng.uniform(*cfg.ball_wait, int(landed.sum()))
        self.ball_wait[~flying] -= dt
        throw = ~flying & (self.ball_wait <= 0.0)
        if throw.any():
            env, _ = np.nonzero(throw)
            n = len(env)
            heading = uav_goal[env, :2] - uav_position[env, :2]
            heading /= np.maximum(np.linalg.norm(heading, axis=-1, keepdims=True), 1e-9)
            aim = uav_position[env].copy()
            aim[:, :2] += heading * rng.uniform(*cfg.ball_lead, (n, 1))
            side = rng.choice((-1.0, 1.0), (n, 1)) * np.stack((-heading[:, 1], heading[:, 0]), 1)
            spawn = aim.copy()
            spawn[:, :2] += side * cfg.ball_throw_distance
            spawn[:, 2] = rng.uniform(*cfg.height_range, n)
            direction = aim - spawn
            direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
            centre[throw] = spawn
            self.ball_velocity[throw] = direction * rng.uniform(*cfg.ball_speed, (n, 1))
            self.ball_travelled[throw] = 0.0

    # ------------------------------------------------------------------------------ queries
    def surface_distance(self, positions: np.ndarray) -> np.ndarray:
        """Distance [B] from each UAV centre to the nearest true surface (floor, ceiling too)."""
        out = np.empty(self.batch_size)
        kernels.surface_distance(
            np.ascontiguousarray(positions, dtype=np.float64), *self.arrays(), self.cfg.size[2], out
        )
        return out

    def snapshot(self) -> dict[str, Any]:
        """Everything that determines the world's future, deep-copied."""
        return copy.deepcopy({k: v for k, v in vars(self).items() if k != "cfg"})

    def restore(self, snap: dict[str, Any]) -> None:
        for k, v in copy.deepcopy(snap).items():
            setattr(self, k, v)


def _start_and_goal(cfg: WorldConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Start on one arena edge, goal on a different one, at least half the arena apart."""
    lx, ly, _ = cfg.size
    inset = cfg.edge_inset

    def on_edge(edge: int) -> np.ndarray:
        u = rng.uniform(2.0 * inset, (lx if edge >= 2 else ly) - 2.0 * inset)
        x, y = {
            0: (inset, u),
            1: (lx - inset, u),
            2: (u, inset),
            3: (u, ly - inset),
        }[edge]
        return np.array((x, y, rng.uniform(*cfg.height_range)))

    start_edge = int(rng.integers(4))
    goal_edge = int((start_edge + rng.integers(1, 4)) % 4)
    start = on_edge(start_edge)
    goal = on_edge(goal_edge)
    for _ in range(32):
        if np.linalg.norm(goal[:2] - start[:2]) >= 0.5 * min(lx, ly):
            break
        goal = on_edge(goal_edge)
    return start, goal


def _sample_free_xy(
    rng: np.random.Generator,
    n: int,
    size: np.ndarray,
    clear: np.ndarray,
    radii: np.ndarray,
    footprint: np.ndarray,
) -> np.ndarray:
    """n uniform xy positions whose footprint keeps ``radii`` clear of the points ``clear``."""
    xy = rng.uniform(0.0, 1.0, (n, 2)) * size
    for _ in range(64):
        gap = np.linalg.norm(xy[:, None] - clear[None], axis=-1) - footprint[:, None]
        bad = (gap < radii[None]).any(axis=1)
        if not bad.any():
            break
        xy[bad] = rng.uniform(0.0, 1.0, (int(bad.sum()), 2)) * size
    return xy


def _box_rows(
    xy: np.ndarray, cz: np.ndarray, half_xy: np.ndarray, half_z: np.ndarray, yaw: np.ndarray
) -> np.ndarray:
    return np.concatenate(
        (xy, cz[:, None], half_xy, half_z[:, None], np.cos(yaw)[:, None], np.sin(yaw)[:, None]),
        axis=1,
    )


def _cylinder_rows(xy: np.ndarray, height: np.ndarray, radius: np.ndarray) -> np.ndarray:
    return np.concatenate((xy, np.zeros((len(xy), 1)), height[:, None], radius[:, None]), axis=1)
