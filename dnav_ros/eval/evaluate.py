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

import torch
from torch import Tensor

from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.observation import Observation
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
    obs = env.reset()
    with torch.inference_mode():
        while not finished.all():
            result = env.step(act(obs))
            obs = result.obs
            if not result.episodes:
                continue
            first = ~finished[result.episodes["env"]]
            for key in sums:
                sums[key] += float(result.episodes[key][first].float().sum())
            finished[result.episodes["env"][first]] = True
    return sums


def model_controller(module: torch.jit.ScriptModule) -> Controller:
    def act(obs: Observation) -> Tensor:
        return module(obs.depth, obs.points, obs.point_mask, obs.state)

    return act
