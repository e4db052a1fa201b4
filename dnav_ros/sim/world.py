"""Worlds for B environments: generation of the Sec. IV.A scenarios and their obstacle motion.

Geometry lives in numpy arrays in the row layouts of :mod:`dnav_ros.sim.kernels.geometry` (the
compiled ray caster reads them directly), CPU-side whatever device the vehicle state is on. Row
order per kind, every env the same counts:

* boxes: static | linear movers | rotating bars | ring bars (4 per ring)
* cylinders: static | thin poles | linear movers
* spheres: thrown balls
* capsules: thin wires (static)

Above the floor there is no roof (``ceiling`` inf) unless the episode drew one
(``WorldConfig.ceiling_probability``): a horizontal surface at ``ceiling[b]``.

Each episode's layout (:mod:`dnav_ros.sim.layout`) comes from its own generator seeded with
(seed, env, episode), so an episode is reproducible whatever the other environments do;
obstacle motion draws from one world-wide generator seeded with the seed, so a run is
reproducible as a whole. A batch that is
one worker's share of a larger one (:mod:`dnav_ros.sim.parallel`) numbers its envs from
``env_offset``, so its layouts are those of the whole batch, and seeds its motion stream with
:func:`batch_seed`.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from dnav_ros.sim import layout
from dnav_ros.sim.config import WorldConfig
from dnav_ros.sim.kernels import geometry, motion
from dnav_ros.sim.layout import PARK_Z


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
        self._params = layout.layout_params(cfg)
        self.n_static_boxes, self.n_static_cyl = layout.split(cfg.n_static)
        self.n_static_cyl += cfg.n_poles
        self.nlin_boxes, self.nlin_cyl = layout.split(cfg.n_linear)
        n_boxes = self.n_static_boxes + self.nlin_boxes + cfg.n_rotating + 4 * cfg.n_rings
        self.boxes = np.zeros((b, n_boxes, geometry.BOX_COLS))
        self.cylinders = np.zeros((b, self.n_static_cyl + self.nlin_cyl, geometry.CYL_COLS))
        self.spheres = np.zeros((b, cfg.n_balls, geometry.SPH_COLS))
        self.capsules = np.zeros((b, cfg.n_wires, geometry.CAP_COLS))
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
        self.ceiling = np.full(b, np.inf)  # roof height per env, inf: none
        # The episode's progress through its rings: 0, 1 (first checkpoint), 2 (crossed).
        self.ring_stage = np.zeros((b, cfg.n_rings), np.int64)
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
        """Lay out a new episode for each env index in ``envs``, its roof (or none) included."""
        cfg = self.cfg
        for b in envs.tolist():
            rng = np.random.default_rng([self.seed, self.env_offset + b, int(self.episode[b])])
            self.episode[b] += 1
            layout.draw(
                rng, self._params, self.boxes[b], self.cylinders[b], self.spheres[b],
                self.capsules[b], self.start[b], self.goal[b], self.ring_centre[b],
                self.ring_normal[b], self.mover_anchor[b], self.mover_target[b],
                self.mover_speed[b], self.mover_timer[b], self.rot_yaw[b], self.rot_rate[b],
                self.ball_velocity[b], self.ball_travelled[b], self.ball_wait[b],
            )
            # Drawn after the layout, so the layouts are those of a world without roofs, and
            # always two draws, so the stream does not depend on the probability.
            has_roof, height = rng.random(), rng.uniform(*cfg.ceiling_height)
            self.ceiling[b] = height if has_roof < cfg.ceiling_probability else np.inf
            self.ring_stage[b] = 0

    # ------------------------------------------------------------------------------ motion
    def advance(self, dt: float, uav_position: np.ndarray, uav_goal: np.ndarray) -> None:
        """Move every dynamic obstacle by one tick; balls are thrown at the UAV's path."""
        p = self._params
        motion.move_obstacles(
            self.rng, dt, self.boxes, self.lin_boxes.start, self.cylinders, self.lin_cyl.start,
            self.rot_boxes.start, self.mover_anchor, self.mover_target, self.mover_speed,
            self.mover_timer, p.dynamic_speed, p.speed_resample_s, p.dynamic_box, p.size,
            self.rot_yaw, self.rot_rate,
        )
        if self.cfg.n_balls:
            self._advance_balls(dt, self.rng, uav_position, uav_goal)

    def _advance_balls(
        self, dt: float, rng: np.random.Generator, uav_position: np.ndarray, uav_goal: np.ndarray
    ) -> None:
        cfg = self.cfg
        centre = self.spheres[..., :3]  # a view: written in place
        flying = centre[..., 2] > PARK_Z / 2
        centre[flying] += self.ball_velocity[flying] * dt
        self.ball_travelled[flying] += np.linalg.norm(self.ball_velocity[flying], axis=-1) * dt
        landed = flying & (self.ball_travelled > 2.0 * cfg.ball_throw_distance)
        centre[landed] = (0.0, 0.0, PARK_Z)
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
        """Distance [B] from each UAV centre to the nearest true surface (obstacles, floor and
        the episode's ceiling if it has one)."""
        out = np.empty(self.batch_size)
        geometry.surface_distance(
            np.ascontiguousarray(positions, dtype=np.float64), *self.arrays(), self.ceiling, out
        )
        return out

    def outside(self, positions: np.ndarray) -> np.ndarray:
        """Whether each UAV centre [B,3] has left the flight volume [0, size]."""
        return ((positions < 0.0) | (positions > np.asarray(self.cfg.size))).any(-1)

    def pass_rings(self, previous: np.ndarray, positions: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The ring checkpoints passed on the segment ``previous`` -> ``positions`` [B,3],
        [B,R] bool each (first, second), recorded in ``ring_stage``.

        A checkpoint (``checkpoint_offset`` before / after the ring plane, on its axis) counts
        as reached when the UAV crosses its plane in the travel direction inside the aperture,
        which a fast UAV cannot skip between ticks as it could a distance threshold. The second
        counts only after the first.
        """
        cfg = self.cfg
        if cfg.n_rings == 0:
            empty = np.zeros((self.batch_size, 0), bool)
            return empty, empty
        centre, normal = self.ring_centre, self.ring_normal
        lateral = np.stack((-normal[..., 1], normal[..., 0]), -1)
        rel0 = previous[:, None] - centre
        rel1 = positions[:, None] - centre
        s0 = (rel0 * normal).sum(-1)
        s1 = (rel1 * normal).sum(-1)

        def passed(offset: float) -> np.ndarray:
            f = np.clip((offset - s0) / np.where(s1 == s0, 1.0, s1 - s0), 0.0, 1.0)[..., None]
            at = rel0 + f * (rel1 - rel0)
            inside = (np.abs((at[..., :2] * lateral).sum(-1)) < cfg.ring_inner_half) & (
                np.abs(at[..., 2]) < cfg.ring_inner_half
            )
            return (s0 < offset) & (s1 >= offset) & inside

        first = passed(-cfg.checkpoint_offset) & (self.ring_stage == 0)
        self.ring_stage[first] = 1
        second = passed(cfg.checkpoint_offset) & (self.ring_stage == 1)
        self.ring_stage[second] = 2
        return first, second

    @property
    def crossed(self) -> np.ndarray:
        """[B] bool: every ring of the episode crossed (vacuously true without rings)."""
        return (self.ring_stage == 2).all(-1)

    def snapshot(self) -> dict[str, Any]:
        """Everything that determines the world's future, deep-copied."""
        return copy.deepcopy({k: v for k, v in vars(self).items() if k != "cfg"})

    def restore(self, snap: dict[str, Any]) -> None:
        for k, v in copy.deepcopy(snap).items():
            setattr(self, k, v)
