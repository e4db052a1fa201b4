"""The privileged expert: a sampling planner that reads the simulator's ground truth.

It sees what no onboard policy can -- obstacle geometry, the movers' true velocities, the bars'
rates, the balls, the vehicle's true state and lag -- so it is a teacher for imitation (DAgger)
and an upper reference in the tables, not a deployable method. What it may see is bounded by
:attr:`ExpertConfig.visible_radius` (the student's sensing radius by default). The planning
itself is :mod:`dnav_ros.expert.kernels`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch
from torch import Tensor

from dnav_ros.expert import kernels, route
from dnav_ros.expert.config import ExpertConfig
from dnav_ros.perception import rotate_z, velocity_to_action
from dnav_ros.perception.observation import Observation
from dnav_ros.sim.env import NavEnv
from dnav_ros.sim.vehicle import Vehicle


class Expert:
    """Plans for every env of a :class:`~dnav_ros.sim.env.NavEnv` from its true state.

    The previous choice (a candidate, and the smoothness term's reference) is the command the
    env's vehicle was sent last tick (it flies it once its command delay has passed), whoever
    chose it: when the expert flies that is its own last plan; when a student flies (DAgger) the
    label then depends only on what the student's observation reflects (its velocity and
    acceleration), not on a plan nobody executed. With ``ExpertConfig.previous = "velocity"`` it
    is the vehicle's velocity instead. A new episode (the env's step counter at 0) starts
    without one.
    """

    def __init__(self, cfg: ExpertConfig | None = None) -> None:
        self.cfg = cfg = cfg or ExpertConfig()
        headings = sorted({math.radians(s * h) for h in cfg.headings_deg for s in (1, -1)})
        # Full turn-around (+-180 deg) is one direction.
        headings = [h for h in headings if h > -math.pi + 1e-9]
        grid = np.array([(h, math.radians(c), s) for h in headings for c in cfg.climbs_deg
                         for s in cfg.speeds]).T
        self.grid_heading, self.grid_climb, self.grid_speed = (np.ascontiguousarray(g)
                                                               for g in grid)
        self.speeds = np.asarray(cfg.speeds, np.float64)
        self.previous: np.ndarray | None = None
        self.fields: np.ndarray | None = None  # [B, targets, ny, nx] cost-to-go, per episode
        # route_map "seen" / "visible", per env over its static boxes then cylinders: their
        # footprints' centres [B,N,2] and radii [B,N] (the circle round each, as the kernel's
        # visibility test takes it), those in sight by the route_map's rule [B,N], those the
        # current route was built from [B,N], and the plans since it was [B].
        self.footprints: tuple[np.ndarray, np.ndarray] | None = None
        self.in_sight: np.ndarray | None = None
        self.known: np.ndarray | None = None
        self.route_age: np.ndarray | None = None
        self.free: np.ndarray | None = None  # whether each env's last plan had a free candidate

    @property
    def n_candidates(self) -> int:
        """Candidates per env and tick: the grid, straight at the target per speed, hover and
        the previous choice."""
        return len(self.grid_heading) + len(self.speeds) + 2

    def plan(self, env: NavEnv) -> np.ndarray:
        """World (ENU) velocity commands [B,3] for the env's current state; ``free`` tells
        where a collision-free candidate existed."""
        b = env.batch_size
        if self.fields is not None and self.fields.shape != (b, *self._field_shape(env)):
            self.fields = None  # another batch, arena or target count: every route anew
        new = env.steps == 0
        # The last command sent is in the odometry's frame; the plan is in the true one.
        sent = rotate_z(env.commands[0], -env.vehicle.yaw_drift[1])
        flown = env.vehicle.velocity if self.cfg.previous == "velocity" else sent
        self.previous = host_f64(flown)
        self.previous[new] = np.nan
        self._route(env, np.ones(b, bool) if self.fields is None else new)
        command, _, worst = self._run(env, np.full((b, 3), np.nan))
        self.free = worst <= 0.0
        return command

    def score(self, env: NavEnv, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The plan's scoring of given world commands [B,3]: cost and worst clearance
        violation [B] (> 0: the command's rollout collides). The smoothness term refers to the
        last :meth:`plan`'s choices (which it leaves as they are), so a planned command's cost
        here is not the one it was chosen with; its violation is."""
        if self.previous is None or len(self.previous) != env.batch_size:
            raise RuntimeError("Expert.score needs a plan of the same env first")
        _, cost, worst = self._run(env, np.ascontiguousarray(commands, np.float64))
        return cost, worst

    def _run(self, env: NavEnv, forced: np.ndarray) -> tuple[np.ndarray, ...]:
        b = env.batch_size
        world, vehicle, sim = env.world, env.vehicle, env.cfg
        active = env.active.cpu().numpy()
        axes = np.zeros((b, 3))
        if sim.way_goal and sim.world.n_rings:
            at_ring = active < env.n_targets.cpu().numpy() - 1
            axes[at_ring] = world.ring_normal[np.flatnonzero(at_ring), active[at_ring]]
        c = self.cfg
        substeps = max(1, round(c.check_s / sim.dt))  # rollout checks on control ticks
        check_s = substeps * sim.dt
        checks, commit = (max(1, round(x / check_s)) for x in (c.horizon_s, c.commit_s))
        arrive = min(sim.success_radius, env.pcfg.waypoint_threshold)
        command, cost, worst = np.zeros((b, 3)), np.empty(b), np.empty(b)
        kernels.plan((
            host_f64(vehicle.position), host_f64(vehicle.velocity), *in_flight(vehicle),
            host_f64(vehicle.tau),
            host_f64(vehicle.max_accel), host_f64(env.altitude_band), host_f64(env.target),
            axes, active, self.fields, c.route_cell, world.ceiling,
            self.previous, world.boxes, world.cylinders, world.spheres, world.capsules,
            world.lin_boxes.start, world.lin_cyl.start, world.rot_boxes.start,
            world.mover_target, world.mover_speed, world.rot_rate, world.ball_velocity,
            np.asarray(sim.world.size, np.float64), self.speeds, self.grid_heading,
            self.grid_climb, self.grid_speed, sim.dt, substeps, checks, commit, check_s,
            sim.vehicle.max_speed, c.visible_radius, sim.collision_radius + c.margin,
            c.clear_below, c.margin_growth, c.influence, arrive, c.barrier_weight,
            c.altitude_weight, c.smooth_weight, c.axis_weight, forced, command, cost,
            worst,
        ))
        return command, cost, worst

    def _field_shape(self, env: NavEnv) -> tuple[int, int, int]:
        """(targets, ny, nx) of an env's route fields."""
        nx, ny = (max(2, math.ceil(extent / self.cfg.route_cell))
                  for extent in env.cfg.world.size[:2])
        return env.targets.shape[1], ny, nx

    def _route(self, env: NavEnv, new: np.ndarray) -> None:
        """Cost-to-go fields toward every target of the envs in bool mask ``new`` (new
        episodes) and, with ``route_map`` "seen" / "visible", of the envs whose known
        obstacles changed at least ``route_every_s`` after their last route."""
        c, world = self.cfg, env.world
        shape = self._field_shape(env)
        targets = env.targets.cpu().numpy().astype(np.float64)
        if self.fields is None:
            self.fields = np.zeros((env.batch_size, *shape), np.float32)
        nb, nc = world.n_static_boxes, world.n_static_cyl
        boxes, cylinders = world.boxes[:, :nb], world.cylinders[:, :nc]
        if c.route_map != "map":
            new = self._in_sight(env, new, boxes, cylinders)
        _, ny, nx = shape
        out = np.empty((ny, nx))
        for b in np.flatnonzero(new):
            env_boxes, env_cyl = boxes[b], cylinders[b]
            if c.route_map != "map":
                self.known[b], self.route_age[b] = self.in_sight[b], 0
                env_boxes = env_boxes[self.known[b, :nb]]  # (a mask's copy is contiguous)
                env_cyl = env_cyl[self.known[b, nb:]]
            for j in range(targets.shape[1]):
                route.cost_to_go(env_boxes, len(env_boxes), env_cyl, len(env_cyl),
                                 targets[b, j, 0], targets[b, j, 1], c.route_cell, nx, ny,
                                 c.route_inflation, c.route_blocked_cost, out)
                self.fields[b, j] = out

    def _in_sight(self, env: NavEnv, new: np.ndarray, boxes: np.ndarray,
                  cylinders: np.ndarray) -> np.ndarray:
        """Update which static obstacles are in sight for route_map "seen" (had within
        visible_radius this episode, every tick) or "visible" (within it now); return the
        envs whose route is due: new episodes, and those whose obstacles in sight changed at
        least route_every_s after their last route."""
        b, n = env.batch_size, boxes.shape[1] + cylinders.shape[1]
        if self.known is None or self.known.shape != (b, n):
            self.known, self.in_sight = np.zeros((b, n), bool), np.zeros((b, n), bool)
            self.route_age = np.zeros(b, np.int64)
            new = np.ones(b, bool)
        if self.footprints is None or self.footprints[1].shape != (b, n):
            self.footprints = np.zeros((b, n, 2)), np.zeros((b, n))
        centres, radii = self.footprints
        # The static layout is drawn once per episode: its footprints only when one starts.
        centres[new] = np.concatenate((boxes[new, :, :2], cylinders[new, :, :2]), 1)
        radii[new] = np.concatenate((np.hypot(boxes[new, :, 3], boxes[new, :, 4]),
                                     cylinders[new, :, 4]), 1)
        uav = env.vehicle.position.cpu().numpy()[:, None, :2]
        now = np.linalg.norm(centres - uav, axis=-1) - radii <= self.cfg.visible_radius
        if self.cfg.route_map == "seen":
            now |= self.in_sight & ~new[:, None]
        self.in_sight = now
        every = round(self.cfg.route_every_s / env.cfg.dt)
        self.route_age += 1
        return new | ((now != self.known).any(1) & (self.route_age > every))

    def act(self, env: NavEnv) -> Tensor:
        """The plan as the policy's normalised action [B,3] (goal-aligned frame of the env's
        latest observation, as :func:`~dnav_ros.perception.action_to_velocity` reads it)."""
        command = torch.as_tensor(self.plan(env), dtype=torch.float32, device=env.device)
        # The plan is in the true world frame, an action in the odometry's (yawed by its drift).
        command = rotate_z(command, env.vehicle.yaw_drift[1])
        return velocity_to_action(command, env.psi0, env.pcfg.max_speed)

    def controller(self, env: NavEnv) -> Callable[[Observation], Tensor]:
        """An evaluation controller (observation -> action, as dnav_ros.eval takes them)
        bound to ``env``."""

        def act(obs: Observation) -> Tensor:
            del obs  # privileged: the env's true state, not the observation
            return self.act(env)

        return act


def in_flight(vehicle: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """The commands each env's vehicle will still fly before a new one takes effect: [B,D,3]
    world (true frame) velocities in the order they take effect, clamped to v_max as the
    vehicle clamps them, and their count [B] (its command delay)."""
    sent = vehicle.sent.detach().to("cpu", torch.float64)  # [D+1,B,3], newest first
    delay = vehicle.delay.cpu().numpy()
    b, slots = sent.shape[1], max(1, sent.shape[0] - 1)
    pending = torch.zeros(b, slots, 3, dtype=torch.float64)
    for k in range(sent.shape[0] - 1):
        envs = np.flatnonzero(delay > k)
        pending[envs, k] = sent[delay[envs] - 1 - k, envs]
    yaw = -vehicle.yaw_drift[1].detach().to("cpu", torch.float64)
    pending = rotate_z(pending, yaw)  # odometry frame -> true frame, as the vehicle flies them
    speed = pending.norm(dim=-1, keepdim=True)
    pending = pending * (vehicle.cfg.max_speed / speed.clamp_min(vehicle.cfg.max_speed))
    return np.ascontiguousarray(pending.numpy()), delay.astype(np.int64)


def host_f64(t: Tensor) -> np.ndarray:
    """A tensor on any device as the contiguous float64 numpy array the kernels read."""
    return np.ascontiguousarray(t.detach().to("cpu", torch.float64).numpy())
