"""``dnav bench train``: env-steps/s of the two learners and where their time goes."""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path

import torch

from dnav_ros.train.config import PROGRESS, TrainConfig


def _rate(run: Path, envs: int, warmup_steps: int) -> tuple[float, dict[str, float]]:
    """env-steps/s and the split (each part's share of the wall time) after the first
    ``warmup_steps`` (kernel compilation, first allocations), from the run's per-step progress
    lines."""
    lines = [json.loads(x) for x in (run / PROGRESS).read_text().splitlines()]
    first = next(x for x in lines if x["step"] >= warmup_steps)
    last = lines[-1]
    steps = (last["step"] - first["step"]) * envs
    wall = last["elapsed_s"] - first["elapsed_s"]
    split = {part: (s - first["split_s"].get(part, 0.0)) / wall
             for part, s in last["split_s"].items()}
    return steps / wall, split


def bench_train(envs: int, rollouts: int, sim_workers: int, threads: int,
                compile: bool = True) -> dict:
    """A short PPO run (stage base, the paper's PPO settings) and a short DAgger run at
    ``envs``, each timed over ``rollouts`` rollouts after a first, untimed one (which also
    compiles the network when ``compile``, TrainConfig.compile)."""
    from dnav_ros.train.dagger import imitate
    from dnav_ros.train.trainer import train

    if rollouts < 1:
        raise ValueError("bench_train: time at least one rollout")
    base = TrainConfig(envs=envs, timesteps=32 * (rollouts + 1), log_seconds=0.0,
                       threads=threads, checkpoint_minutes=1e9, compile=compile)
    report: dict = {"bench": "train", "envs": envs, "rollouts_timed": rollouts}
    with tempfile.TemporaryDirectory() as tmp:
        ppo = dataclasses.replace(base, sim_workers=sim_workers)
        train(ppo, Path(tmp) / "ppo", device="cpu")
        rate, split = _rate(Path(tmp) / "ppo", envs, ppo.rollouts)
        report["ppo_env_steps_per_s"] = round(rate, 1)
        report["ppo_split"] = {k: round(v, 3) for k, v in split.items()}  # s per wall s
        dagger = dataclasses.replace(base, stage="imitate", dagger_buffer=100_000)
        imitate(dagger, Path(tmp) / "dagger")
        rate, split = _rate(Path(tmp) / "dagger", envs, dagger.rollouts)
        report["dagger_env_steps_per_s"] = round(rate, 1)
        report["dagger_split"] = {k: round(v, 3) for k, v in split.items()}
    report.update(sim_workers=sim_workers, threads=threads, compile=compile,
                  torch_threads=torch.get_num_threads(), load_avg_1m=round(os.getloadavg()[0], 2))
    return report
