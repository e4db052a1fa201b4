"""The vectorised navigation environment: world + LiDAR + vehicle + perception + rewards.

``NavEnv.step`` takes the policy's normalised action [B,3] in [-1,1] (goal-aligned frame, Sec.
III.F) and returns the perception observation, the eq. 13/14 reward, and done flags; finished
environments are reset inside the step (their returned observation is the new episode's first).

One tick (dt = 0.05 s): command -> vehicle lag -> obstacles move -> collision / bounds / goal /
ring checks on the true geometry -> LiDAR scan (the envs whose scan is due) -> perception.
R_s and R_c use D_t, the current depth grid: for the others it is frame 0 of the returned
observation; for an env that just finished (whose returned observation already belongs to its
next episode) it is perceived from its last scan at the terminal pose, before the reset.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from dnav_ros import backend as backends
from dnav_ros.perception import (
    MotionEstimator,
    Observation,
    PerceptionConfig,
    ScanHistory,
    observe,
    rotate_z,
)
from dnav_ros.perception.frames import reference_yaw
from dnav_ros.sim import backends as sim_backends
from dnav_ros.sim import rewards
from dnav_ros.sim.config import EPISODE_DRAWS, SimConfig, episode_draws, with_draws
from dnav_ros.sim.lidar import Lidar
from dnav_ros.sim.vehicle import Vehicle
from dnav_ros.sim.world import World, batch_seed

METRICS = ("success", "collision", "out_of_bounds", "timeout", "reached_goal", "crossed")


class StepResult(NamedTuple):
    """obs (after auto-reset), reward [B], done [B], terminated [B] (collision, out of bounds
    or goal), truncated [B] (horizon), terms (eq. 13/14 terms, [B] each), episodes (metrics of
    the episodes that ended this step: ``env`` ids plus one [n] tensor per metric)."""

    obs: Observation
    reward: Tensor
    done: Tensor
    terminated: Tensor
    truncated: Tensor
    terms: dict[str, Tensor]
    episodes: dict[str, Tensor]


class Dones(NamedTuple):
    """One tick's episode rules, [B] bool each (numpy: judged on the world's geometry), and the
    ring checkpoints passed [B,R]."""

    collision: np.ndarray
    out: np.ndarray
    reached: np.ndarray
    crossed: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    done: np.ndarray
    first_cp: np.ndarray
    second_cp: np.ndarray


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class NavEnv:
    """B simulated UAVs, each in its own world; state tensors on ``device`` (the world geometry
    and the ray caster stay on the CPU, where the compiled kernel runs)."""

    def __init__(
        self,
        cfg: SimConfig,
        perception: PerceptionConfig | None = None,
        batch_size: int = 1,
        seed: int = 0,
        device: torch.device | str | None = None,
        full_range_scans: bool = False,
        env_offset: int = 0,
        backend: str | None = None,
    ) -> None:
        """``full_range_scans``: cast the LiDAR to its max_range (what the sim_bridge
        publishes). By default rays reach only as far as perception keeps points, r_s +
        history_margin plus the largest range noise (3 sigma: it is bounded) and 1 cm for float32
        rounding: the observations are exactly the same, the casts about a fifth cheaper.

        ``env_offset``: the global index of the first env when this batch is one worker's share
        of a larger one (:class:`~dnav_ros.sim.parallel.ParallelNavEnv`): world layouts and the
        scan stagger follow the global index, the batch's other random streams are its own
        (:func:`~dnav_ros.sim.world.batch_seed`).

        ``backend`` (:mod:`dnav_ros.backend`; default by device) runs the vehicle, the rewards
        and the perception of every step."""
        self.cfg = self.built = cfg  # cfg: as new episodes draw now (draw_from)
        self.pcfg = perception or cfg.perception()
        cfg.check_perception(self.pcfg)
        self.batch_size = b = batch_size
        self.device = torch.device(device) if device is not None else default_device()
        self.backend = backends.choose(self.device, backend)
        self.sim_ops = sim_backends.get(self.backend)
        self.seed = seed
        self.scan_every = cfg.scan_every
        self.world = World(cfg.world, b, seed, env_offset)
        noise = 3.0 * cfg.lidar.range_noise_std[1] + 0.01
        cull = None if full_range_scans else self.pcfg.keep_radius + noise
        own_seed = batch_seed(seed, env_offset)
        self.lidar = Lidar(cfg.lidar, b, own_seed, cull)
        self.gen = torch.Generator().manual_seed(own_seed)
        self.vehicle = Vehicle(cfg.vehicle, b, self.device, self.gen, self.backend)
        self.history = ScanHistory(self.pcfg, b, max_points=cfg.lidar.n_rays, device=self.device,
                                   backend=self.backend)
        # The policy sees v and a as estimated from odometry positions, as onboard (eq. 8).
        self.motion = MotionEstimator(self.pcfg.velocity_tau, self.pcfg.accel_tau, math.inf, b)
        # Pose of each env's latest scan (its points stay in the LiDAR's buffers): terminal D_t.
        self.scan_rotation = self.vehicle.odom_rotation.clone()
        self.scan_position = self.vehicle.odom_position.clone()
        n_rings = cfg.world.n_rings
        n_targets = n_rings + 1 if cfg.way_goal else 1
        dev = self.device
        self.targets = torch.zeros(b, n_targets, 3, device=dev)
        self.n_targets = torch.full((b,), n_targets, dtype=torch.long, device=dev)
        self.active = torch.zeros(b, dtype=torch.long, device=dev)
        # Each episode's altitude band [B,2] (R_alt): its start and targets' heights, widened.
        self.altitude_band = torch.zeros(b, 2, device=dev)
        self.steps = np.zeros(b, np.int64)
        # Scans are staggered over the envs so each tick casts about B / scan_every of them.
        self.phase = (env_offset + np.arange(b)) % self.scan_every
        self.tick = 0
        self.commands = torch.zeros(3, b, 3, device=dev)  # v_cmd at t, t-1, t-2 (eq. 12)
        self.prev_accel = torch.zeros(b, 3, device=dev)
        self.episode_return = torch.zeros(b, device=dev)
        self.speed_sum = torch.zeros(b, device=dev)
        self.psi0 = torch.zeros(b, device=dev)
        self.obs: Observation | None = None

    def draw_from(self, cfg: SimConfig) -> None:
        """New episodes draw their vehicle and sensor (EPISODE_DRAWS: lag, acceleration
        limit, delay, drag, odometry drift, range noise, dropout) from ``cfg``'s ranges from
        now on; running episodes keep theirs and the worlds stay as built. For ranges brought
        in over a training run: ``cfg`` may differ from the built configuration only in those
        fields, and reach no further than it in what the simulator was sized or switched on
        for (the delay line, the odometry error's processes, the rays' reach for noise)."""
        built = self.built
        if with_draws(cfg, episode_draws(built)) != built:
            raise ValueError("NavEnv.draw_from: only the ranges drawn per episode may change "
                             f"({EPISODE_DRAWS})")
        v, b = cfg.vehicle, built.vehicle
        if (v.command_delay[1] > b.command_delay[1]
                or v.odometry.drift_rms[1] > b.odometry.drift_rms[1]
                or v.odometry.yaw_rms_deg[1] > b.odometry.yaw_rms_deg[1]
                or cfg.lidar.range_noise_std[1] > built.lidar.range_noise_std[1]):
            raise ValueError("NavEnv.draw_from: a longer delay, more odometry error or more "
                             "range noise than the simulator was built for")
        self.cfg = cfg
        self.vehicle.cfg, self.lidar.cfg = cfg.vehicle, cfg.lidar

    # ------------------------------------------------------------------------------ helpers
    def _np(self, t: Tensor) -> np.ndarray:
        return t.detach().to("cpu", torch.float64).numpy()

    def _t(self, a: np.ndarray, dtype: torch.dtype = torch.float32) -> Tensor:
        return torch.as_tensor(a, dtype=dtype).to(self.device)

    @property
    def target(self) -> Tensor:
        """Active target [B,3] (waypoint or final goal)."""
        return self.targets.gather(1, self.active[:, None, None].expand(-1, 1, 3))[:, 0]

    @property
    def target_is_final(self) -> Tensor:
        return self.active == self.n_targets - 1

    @property
    def goal(self) -> Tensor:
        return self.targets[:, -1]

    def _cast(self, envs: np.ndarray) -> None:
        """LiDAR scan of the envs in bool mask ``envs`` into the LiDAR's buffers."""
        v = self.vehicle
        self.lidar.scan(self.world, self._np(v.position), self._np(v.rotation), envs, self.tick)
        envs_t = self._t(envs, torch.bool)[:, None]  # where, not masked copies: no nonzero
        self.scan_rotation = torch.where(envs_t[..., None], v.odom_rotation, self.scan_rotation)
        self.scan_position = torch.where(envs_t, v.odom_position, self.scan_position)

    def _push(self, envs: np.ndarray, reset: np.ndarray | None = None) -> None:
        """Hand the buffered scans of ``envs`` to perception (one push per tick: it is costly)."""
        v = self.vehicle
        self.history.push(
            self._t(self.lidar.points),
            self._t(self.lidar.valid, torch.bool),
            v.odom_rotation,
            v.odom_position,
            scanned=self._t(envs, torch.bool),
            reset=None if reset is None else self._t(reset, torch.bool),
        )

    def _observe(self) -> Observation:
        position = self.vehicle.odom_position
        # Episode time as the stamp: a new episode's first sample restarts its estimate.
        self.motion.update(self.steps * self.cfg.dt, self._np(position))
        self.obs = observe(
            self.pcfg,
            self.history,
            position,
            self._t(self.motion.velocity),
            self._t(self.motion.acceleration),
            self.target,
            self.target_is_final,
        )
        self.psi0 = self.obs.psi0
        return self.obs

    def _reset_envs(self, envs: np.ndarray) -> None:
        """New episodes for the envs in bool mask ``envs`` (world, vehicle, targets, counters)."""
        ids = np.flatnonzero(envs)
        self.world.generate(ids)
        index = self._t(ids, torch.long)  # index writes: a masked one finds its envs each time
        start = self._t(self.world.start[ids])
        if self.cfg.way_goal:
            points = np.concatenate((self.world.ring_centre[ids], self.world.goal[ids, None]), 1)
        else:
            points = self.world.goal[ids, None]
        self.targets.index_copy_(0, index, self._t(points))
        self.active.index_fill_(0, index, 0)
        # Rings count whether or not they are targets (an ablation without the way-goal
        # state still flies through them).
        rings = self._t(self.world.ring_centre[ids, :, 2])
        heights = torch.cat((start[:, None, 2], self.targets[index, :, 2], rings), 1)
        margin = self.cfg.reward.altitude_margin
        band = torch.stack((heights.amin(1) - margin, heights.amax(1) + margin), 1)
        self.altitude_band.index_copy_(0, index, band)
        first = self.targets[index, 0]
        yaw = reference_yaw(start, first)  # the UAV starts facing its first target
        self.vehicle.reset(index, start, yaw)
        self.lidar.reset(ids, self.gen)
        self.motion.reset(envs)
        self.steps[ids] = 0
        self.commands.index_fill_(1, index, 0.0)
        for counter in (self.prev_accel, self.episode_return, self.speed_sum):
            counter.index_fill_(0, index, 0.0)

    # ---------------------------------------------------------------------------------- API
    def reset(self) -> Observation:
        """Start a new episode in every env and return the first observation."""
        every = np.ones(self.batch_size, bool)
        self._reset_idx(every)
        return self._get_observations(every, reset=every)

    def step(self, action: Tensor) -> StepResult:
        """Apply normalised actions [B,3] for one control tick; auto-reset finished envs.

        Laid out as Isaac Lab's ``DirectRLEnv``: apply the action, judge the episode rules,
        the reward terms, reset the finished envs, observe. The order inside matters: the
        rewards use the target of the tick that was flown, the terminal D_t the last scan."""
        target = self.target
        previous = self._apply_action(action, target)
        dones = self._get_dones(previous)
        terms = self._get_rewards(dones, target)
        self.active = self.history.ops.advance_target(
            self.vehicle.odom_position, self.targets, self.n_targets, self.active,
            self.pcfg.waypoint_threshold,
        )
        scanned = (self.steps + self.phase) % self.scan_every == 0
        self._cast(scanned)
        done = dones.done
        terminal_depth = self._terminal_depth(done) if done.any() else None
        self.speed_sum += self.vehicle.velocity.norm(dim=-1)
        episodes = self._episode_metrics(dones)
        finished_return = self.episode_return.clone()  # the reset below zeroes it
        self._reset_idx(done)
        obs = self._get_observations(scanned | done, reset=done)

        done_t = self._t(done, torch.bool)
        depth = obs.depth[:, 0]
        if terminal_depth is not None:  # a finished episode's D_t is its last scan's
            depth = depth.clone()
            depth[done_t] = terminal_depth
        terms["safety"], terms["clearance"] = self.sim_ops.depth_terms(
            self.cfg.reward, depth, self.pcfg.sensing_radius)
        reward = sum(terms.values())
        if episodes:
            episodes["return"] = finished_return[done_t] + reward[done_t]
        self.episode_return = torch.where(done_t, 0.0, self.episode_return + reward)
        return StepResult(
            obs,
            reward,
            done_t,
            self._t(dones.terminated, torch.bool),
            self._t(dones.truncated, torch.bool),
            {name: terms[name] for name in rewards.TERMS},  # one order, as the log shows them
            episodes,
        )

    def _apply_action(self, action: Tensor, target: Tensor) -> np.ndarray:
        """Fly one tick: the action as a velocity command (v_max norm clamp), the vehicle's
        step toward it facing ``target`` (the active one), the obstacles' motion. Returns the
        positions before the tick (the ring crossings are judged on the segment flown)."""
        v = self.vehicle
        command = self.history.ops.action_to_velocity(action.to(self.device), self.psi0,
                                                         self.pcfg.max_speed)
        self.commands = torch.stack((command, self.commands[0], self.commands[1]))
        previous = self._np(v.position)
        v.step(command, reference_yaw(v.odom_position, target), self.cfg.dt)
        self.steps += 1
        self.tick += 1
        self.world.advance(self.cfg.dt, self._np(v.position), self.world.goal)
        return previous

    def _get_dones(self, previous: np.ndarray) -> Dones:
        """The episode rules on the true geometry (collision, out of the flight volume, goal,
        horizon) and the ring checkpoints passed this tick."""
        cfg = self.cfg
        position = self._np(self.vehicle.position)
        collision = self.world.surface_distance(position) < cfg.collision_radius
        out = self.world.outside(position)
        first_cp, second_cp = self.world.pass_rings(previous, position)
        crossed = self.world.crossed
        reached = np.linalg.norm(position - self.world.goal, axis=-1) < cfg.success_radius
        terminated = collision | out | reached
        truncated = ~terminated & (self.steps >= cfg.horizon)
        return Dones(collision, out, reached, crossed, terminated, truncated,
                     terminated | truncated, first_cp, second_cp)

    def _get_rewards(self, dones: Dones, target: Tensor) -> dict[str, Tensor]:
        """The reward terms of eqs. 9-14 that need no depth grid (safety and clearance follow
        once D_t is known), toward ``target``, the target of the tick just flown."""
        rc, v = self.cfg.reward, self.vehicle
        goal_ok = dones.reached & ~dones.collision & (dones.crossed | (not rc.crossing))
        cross = ((dones.first_cp * rc.cross[0] + dones.second_cp * rc.cross[1]).sum(-1)
                 if rc.crossing else 0.0)
        terms = {
            "constant": torch.ones(self.batch_size, device=self.device),
            "progress": self.sim_ops.progress(rc, v.velocity, v.position, target),
            "smoothness": self.sim_ops.smoothness(
                rc,
                self.commands[0],
                self.commands[1],
                self.commands[2],
                v.acceleration,
                self.prev_accel,
            ),
            "altitude": rewards.altitude(rc, v.position, self.altitude_band),
            "out_of_bounds": self._t(dones.out * rc.out_of_bounds),
            "goal": self._t(goal_ok * rc.goal),
            "cross": self._t(np.broadcast_to(cross, (self.batch_size,)).copy()),
        }
        self.prev_accel = v.acceleration
        return terms

    def _reset_idx(self, envs: np.ndarray) -> None:
        """New episodes for the envs in bool mask ``envs``, their first scan cast (it replaces
        the terminal one in the history)."""
        if envs.any():
            self._reset_envs(envs)
            self._cast(envs)

    def _get_observations(self, envs: np.ndarray, reset: np.ndarray) -> Observation:
        """Hand the new scans of ``envs`` to perception (a fresh history where ``reset``) and
        observe every env."""
        self._push(envs, reset=reset)
        return self._observe()

    def close(self) -> None:
        """Nothing to release (the same call stops a ParallelNavEnv's workers)."""

    # --------------------------------------------------------------------------- internals
    def _terminal_depth(self, done: np.ndarray) -> Tensor:
        """D_t [n,H,W] of the envs in bool mask ``done``: their latest scan, seen from the
        current pose (D_t does not depend on older frames)."""
        ids = np.flatnonzero(done)
        index = self._t(ids, torch.long)
        return self.history.ops.scan_depth(
            self.pcfg,
            self._t(self.lidar.points[ids]),
            self._t(self.lidar.valid[ids], torch.bool),
            self.scan_rotation[index],
            self.scan_position[index],
            self.vehicle.odom_position[index],
            self.target[index],
        )

    def _episode_metrics(self, dones: Dones) -> dict[str, Tensor]:
        """Outcome, length and mean speed of the episodes that ended this tick."""
        if not dones.done.any():
            return {}
        ids = np.flatnonzero(dones.done)
        has_rings = self.cfg.world.n_rings > 0
        values = {
            "success": dones.reached & ~dones.collision & (dones.crossed | (not has_rings)),
            "collision": dones.collision,
            "out_of_bounds": dones.out,
            "timeout": dones.truncated,
            "reached_goal": dones.reached,
            "crossed": dones.crossed & has_rings,
        }
        metrics = {k: self._t(values[k][ids], torch.bool) for k in METRICS}
        metrics["env"] = self._t(ids, torch.long)
        metrics["length"] = self._t(self.steps[ids], torch.long)
        metrics["mean_speed"] = self.speed_sum[self._t(ids, torch.long)] / metrics["length"]
        return metrics

    # ---------------------------------------------------------------------- snapshot/restore
    def snapshot(self) -> dict[str, Any]:
        """A deep copy of everything that determines the future (world, vehicles, history,
        episode bookkeeping, random generators): ``restore`` + the same actions replays it."""
        return {
            "world": self.world.snapshot(),
            "gen": self.gen.get_state(),
            "vehicle": _copy_state(self.vehicle),
            "motion": _copy_state(self.motion),
            "history": _copy_state(self.history),
            "lidar": _copy_state(self.lidar),  # latest scans: terminal D_t reads them
            "env": _copy_state(self),
        }

    def restore(self, snap: dict[str, Any]) -> None:
        self.world.restore(snap["world"])
        self.gen.set_state(snap["gen"])
        parts = (
            (self.vehicle, "vehicle"),
            (self.motion, "motion"),
            (self.history, "history"),
            (self.lidar, "lidar"),
            (self, "env"),
        )
        for obj, key in parts:
            for k, val in _copy_state_dict(snap[key]).items():
                setattr(obj, k, val)


def toward_target(env: NavEnv) -> Tensor:
    """Scripted policy: full speed straight at each env's active target (normalised action in
    the goal-aligned frame). For tests, pictures and benchmarks."""
    rel = rotate_z(env.target - env.vehicle.odom_position, -env.psi0)
    return rel / rel.norm(dim=-1, keepdim=True).clamp_min(1e-6)


_PLAIN = (Tensor, np.ndarray, int, float, Observation)


def _copy_state(obj: object) -> dict[str, Any]:
    return _copy_state_dict({k: v for k, v in vars(obj).items() if isinstance(v, _PLAIN)})


def _copy_state_dict(state: dict[str, Any]) -> dict[str, Any]:
    def copy(v: Any) -> Any:
        if isinstance(v, Tensor):
            return v.clone()
        if isinstance(v, np.ndarray):
            return v.copy()
        if isinstance(v, Observation):
            return Observation(*(x.clone() for x in v))
        return v

    return {k: copy(v) for k, v in state.items()}
