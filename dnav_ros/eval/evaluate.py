"""``dnav eval``: success, collision, timeout, speed and crossing rates on held-out worlds.

Exactly ``episodes`` episodes are run, one per simulated env, all in parallel, and each env's
first episode counts. (Counting the first N episodes to *finish* from auto-resetting envs would
over-sample short ones -- collisions -- and bias every rate.) World seeds are offset by
:data:`~dnav_ros.train.config.EVAL_SEED_BASE`, so evaluation never sees a training world.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

from dnav_ros.navigator.shield import ScanMemory, ShieldConfig, shield_history
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.observation import (
    Observation,
    action_to_velocity,
    velocity_to_action,
)
from dnav_ros.sim.config import OdometryErrorConfig, SimConfig, load_scenario
from dnav_ros.sim.env import NavEnv
from dnav_ros.train.config import EVAL_SEED_BASE

Controller = Callable[[Observation], Tensor]  # observation -> normalised action [B,3]


@runtime_checkable
class Privileged(Protocol):
    """A controller that reads the simulator's true state (the expert): bound to each env."""

    def controller(self, env: NavEnv) -> Controller: ...


def scenario_for_eval(name: str, odom_noise: float | None = None,
                      range_noise: float | None = None,
                      odom_white_noise: float | None = None) -> SimConfig:
    """A preset, optionally with the paper's sensing-noise ablation (Table III: 0.3 m).

    ``odom_noise``: the LIO-like odometry error of that RMS (:meth:`OdometryErrorConfig.lio`:
    a slowly wandering offset, a yaw drift, millimetre jitter); ``range_noise``: the std of the
    LiDAR's range noise; ``odom_white_noise``: white noise of that std on every position, a
    stress test (no odometry errs like that)."""
    cfg = load_scenario(name)
    vehicle, lidar = cfg.vehicle, cfg.lidar
    if odom_noise is not None:
        vehicle = dataclasses.replace(vehicle, odometry=OdometryErrorConfig.lio(odom_noise))
    if odom_white_noise is not None:
        vehicle = dataclasses.replace(vehicle, odom_white_std=odom_white_noise)
    if range_noise is not None:
        lidar = dataclasses.replace(lidar, range_noise_std=range_noise)
    return dataclasses.replace(cfg, vehicle=vehicle, lidar=lidar)


def vehicle_shield(sim: SimConfig, max_speed: float) -> ShieldConfig:
    """The shield configured for the scenario's vehicle as a builder would set it for theirs:
    its slowest lag, its lowest acceleration limit, and the longest command delay on top of the
    default hold (a tick until the shield acts again and one of latency); its site's flight
    volume (leaving it ends an episode) as the geofence."""
    v = sim.vehicle
    return dataclasses.replace(ShieldConfig(), tau=v.tau_max, max_accel=v.max_accel[0],
                               max_speed=max_speed, period=sim.dt,
                               hold=ShieldConfig.hold + v.command_delay[1] * sim.dt,
                               geofence_min=(0.0, 0.0, 0.0),
                               geofence_max=tuple(map(float, sim.world.size)))


class Shielded:
    """A controller with the navigator's safety shield behind it: each env's command goes
    through :func:`~dnav_ros.navigator.shield.shield` on the env's own perception history and
    odometry-estimated velocity, as the node runs it. ``cfg`` None: :func:`vehicle_shield` of
    each env's scenario."""

    def __init__(self, inner: Controller | Privileged, cfg: ShieldConfig | None = None) -> None:
        self.inner, self.cfg = inner, cfg

    def controller(self, env: NavEnv) -> ShieldedController:
        inner = self.inner.controller(env) if isinstance(self.inner, Privileged) else self.inner
        cfg = self.cfg or vehicle_shield(env.cfg, env.pcfg.max_speed)
        return ShieldedController(inner, env, cfg)


class ShieldedController:
    """One env batch's shielded controller; ``ticks`` and ``interventions`` [B] count each
    env's current episode (the shield's intervention rate is their ratio)."""

    def __init__(self, inner: Controller, env: NavEnv, cfg: ShieldConfig) -> None:
        self.inner, self.env, self.cfg = inner, env, cfg
        self.ticks = np.zeros(env.batch_size)
        self.interventions = np.zeros(env.batch_size)
        self.memory = [ScanMemory(cfg) for _ in range(env.batch_size)]

    def __call__(self, obs: Observation) -> Tensor:
        env, cfg = self.env, self.cfg
        action = self.inner(obs)
        vmax = env.pcfg.max_speed
        velocity = action_to_velocity(action, env.psi0, vmax).double().numpy()
        fresh = env.steps == 0  # a new episode: its counts start again
        self.ticks[fresh] = self.interventions[fresh] = 0.0
        # The scan each env's history holds was cast this many ticks ago (scans are staggered).
        age = ((env.steps + env.phase) % env.scan_every) * env.cfg.dt
        position = env.vehicle.odom_position.numpy()
        changed = np.zeros(env.batch_size, bool)
        # A new episode's history holds copies of its first scan until it has filled (the
        # oldest frame is then that scan, so the interval is the frames actually between).
        back = np.minimum(np.minimum(cfg.previous_frame, env.pcfg.history - 1),
                          (env.steps + env.phase) // env.scan_every)
        for i in range(env.batch_size):
            if fresh[i]:
                self.memory[i].clear()
            if age[i] == 0 or fresh[i]:  # a new scan this tick
                self.memory[i].remember_newest(env.history, i, env.steps[i] * env.cfg.dt)
            out = shield_history(velocity[i], env.motion.velocity[i], env.history, i,
                                 position[i], int(back[i]), self.memory[i], cfg,
                                 dt=back[i] * env.scan_every * env.cfg.dt, age=age[i])
            changed[i] = out.intervened
            velocity[i] = out.command
        self.ticks += 1.0
        self.interventions += changed
        if not changed.any():
            return action
        shielded = velocity_to_action(torch.from_numpy(velocity).to(action.dtype), env.psi0, vmax)
        return torch.where(torch.from_numpy(changed)[:, None], shielded, action)


def evaluate(
    controller: Controller | Privileged,
    sim: SimConfig,
    episodes: int,
    seed: int,
    perception: PerceptionConfig | None = None,
    max_batch: int = 100,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, float]:
    """Run ``episodes`` episodes (in batches of at most ``max_batch`` envs) and average them.

    ``perception`` must be the controller's (a model's sidecar configuration): the env's
    observations are built with it.
    """
    totals: dict[str, float] = {}
    done_episodes = 0
    batch_index = 0
    while done_episodes < episodes:
        b = min(max_batch, episodes - done_episodes)
        env = NavEnv(sim, perception, batch_size=b,
                     seed=EVAL_SEED_BASE + 1000 * seed + batch_index, device="cpu")
        for key, value in _run_batch(env, controller).items():
            totals[key] = totals.get(key, 0.0) + value
        done_episodes += b
        batch_index += 1
        if progress is not None:
            progress(done_episodes, episodes)
    return {key: value / episodes for key, value in totals.items()}


def _run_batch(env: NavEnv, controller: Controller | Privileged) -> dict[str, float]:
    """Sums of the metrics of each env's first episode."""
    act = controller.controller(env) if isinstance(controller, Privileged) else controller
    b = env.batch_size
    finished = torch.zeros(b, dtype=torch.bool)
    sums = {"success": 0.0, "collision": 0.0, "timeout": 0.0, "out_of_bounds": 0.0,
            "crossed": 0.0, "mean_speed": 0.0}
    shielded = isinstance(act, ShieldedController)
    if shielded:
        sums["shield_rate"] = 0.0  # the fraction of an episode's ticks the shield changed
    obs = env.reset()
    with torch.inference_mode():
        while not finished.all():
            result = env.step(act(obs))
            obs = result.obs
            if not result.episodes:
                continue
            first = ~finished[result.episodes["env"]]
            for key in sums.keys() - {"shield_rate"}:
                sums[key] += float(result.episodes[key][first].float().sum())
            ended = result.episodes["env"][first]
            if shielded:  # counts of the episode just ended (reset at the env's next tick)
                ids = ended.numpy()
                sums["shield_rate"] += float((act.interventions[ids]
                                              / np.maximum(act.ticks[ids], 1.0)).sum())
            finished[ended] = True
    return sums


def model_controller(module: torch.jit.ScriptModule) -> Controller:
    def act(obs: Observation) -> Tensor:
        return module(obs.depth, obs.points, obs.point_mask, obs.state)

    return act
