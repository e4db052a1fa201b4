"""``dnav bench train``: env-steps/s of the two learners, where their time goes, and what the
first update costs beside the steady state (a cold ``torch.compile`` lands there)."""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import os
import statistics
import subprocess
import tempfile
from pathlib import Path

import torch

from dnav_ros.train.config import PROGRESS, TrainConfig


def _learner(run: Path, envs: int, warmup_steps: int) -> dict:
    """A run's figures from its per-step progress lines (``log_seconds`` 0): env-steps/s and the
    split (each part's share of the wall time) after the first ``warmup_steps`` (compilation,
    first allocations); the median steady-state update, and the first one with the start-up
    compile check added (both pay the compilation); the check's choice and timings."""
    from dnav_ros.train.trainer import COMPILE_CHOICE

    lines = [json.loads(x) for x in (run / PROGRESS).read_text().splitlines()]
    first = next(x for x in lines if x["step"] >= warmup_steps)
    last = lines[-1]
    steps = (last["step"] - first["step"]) * envs
    wall = last["elapsed_s"] - first["elapsed_s"]
    split = {part: (s - first["split_s"].get(part, 0.0)) / wall
             for part, s in last["split_s"].items()}
    # One line a step, so each rise of the cumulative update time is one update.
    totals = [0.0] + [x["split_s"].get("update", 0.0) for x in lines]
    updates = [b - a for a, b in itertools.pairwise(totals) if b > a]
    choice = json.loads((run / COMPILE_CHOICE).read_text())
    return {
        "env_steps_per_s": round(steps / wall, 1),
        "split": {k: round(v, 3) for k, v in split.items()},  # s per wall s
        "update_s": round(statistics.median(updates[1:]), 3) if len(updates) > 1 else None,
        "first_update_s": round(choice["check_s"] + updates[0], 3),
        # The first rollout whole, check included: the no-grad graph of the rollout's
        # inference compiles there too when the compiled network was kept.
        "first_rollout_s": round(choice["check_s"] + first["elapsed_s"], 3),
        "compile": choice,
    }


def bench_train(envs: int, rollouts: int, sim_workers: int, threads: int,
                compile: bool = True, ranks: int = 1) -> dict:
    """A short PPO run (stage base, the paper's PPO settings) and a short DAgger run at
    ``envs``, each timed over ``rollouts`` rollouts after a first, untimed one. With
    ``compile`` each learner first checks whether ``torch.compile`` makes its update faster
    (TrainConfig.compile); ``*_first_update_s`` is that check plus the first update, apart from
    the steady-state ``*_update_s`` and ``*_env_steps_per_s``.

    ``ranks`` > 1: each learner also on that many ranks of this machine (gloo), sharing the
    same envs and threads between them (``envs // ranks`` and ``threads // ranks``, at least
    one, each), reported as ``ranks_*`` with the ratio of their env-steps/s to one process's:
    what distributing gains over threading on the same cores."""
    from dnav_ros.train.dagger import imitate
    from dnav_ros.train.trainer import train

    if rollouts < 1:
        raise ValueError("bench_train: time at least one rollout")
    if envs % ranks:
        raise ValueError(f"bench_train: {envs} envs do not split over {ranks} ranks")
    base = TrainConfig(envs=envs, timesteps=32 * (rollouts + 1), log_seconds=0.0,
                       threads=threads, checkpoint_minutes=1e9, compile=compile)
    report: dict = {"bench": "train", "envs": envs, "rollouts_timed": rollouts}
    with tempfile.TemporaryDirectory() as tmp:
        ppo = dataclasses.replace(base, sim_workers=sim_workers)
        dagger = dataclasses.replace(base, stage="imitate", dagger_buffer=100_000)
        for name, tcfg, learn in (("ppo", ppo, functools.partial(train, device="cpu")),
                                  ("dagger", dagger, imitate)):
            learn(tcfg, Path(tmp) / name)
            figures = _learner(Path(tmp) / name, envs, tcfg.rollouts)
            report.update({f"{name}_{key}": value for key, value in figures.items()})
            if ranks > 1:
                run = Path(tmp) / f"{name}_ranks"
                _on_ranks(dataclasses.replace(
                    tcfg, envs=envs // ranks, threads=max(1, threads // ranks),
                    sim_workers=max(1, tcfg.sim_workers // ranks)), run, ranks)
                split = _learner(run, envs, tcfg.rollouts)
                report[f"ranks_{name}_env_steps_per_s"] = split["env_steps_per_s"]
                report[f"ranks_{name}_update_s"] = split["update_s"]
                report[f"ranks_{name}_speedup"] = round(
                    split["env_steps_per_s"] / figures["env_steps_per_s"], 3)
    report.update(sim_workers=sim_workers, threads=threads, compile=compile, ranks=ranks,
                  torch_threads=torch.get_num_threads(), load_avg_1m=round(os.getloadavg()[0], 2))
    return report


def _on_ranks(tcfg: TrainConfig, run: Path, ranks: int) -> None:
    """``dnav train`` of ``tcfg`` on ``ranks`` local ranks (:func:`distributed.launch_local`)
    of this very package (not another installed copy), waiting for all of them."""
    import dnav_ros
    from dnav_ros.train import distributed

    flags = ["--stage", tcfg.stage, "--run", str(run)]
    for name in ("envs", "timesteps", "threads", "sim_workers", "log_seconds",
                 "checkpoint_minutes", "dagger_buffer"):
        flags += ["--" + name.replace("_", "-"), str(getattr(tcfg, name))]
    flags.append("--compile" if tcfg.compile else "--no-compile")
    here = str(Path(dnav_ros.__file__).resolve().parents[1])
    path = os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p)
    procs = distributed.launch_local(["-m", "dnav_ros.cli", "train", *flags], ranks,
                                     env={"PYTHONPATH": path}, stdout=subprocess.DEVNULL)
    codes = [proc.wait() for proc in procs]
    if any(codes):
        raise RuntimeError(f"bench train on {ranks} ranks: exit codes {codes}")
