"""``dnav train --stage imitate``: DAgger from the privileged expert into the D-Nav network.

The student is the unchanged network on exactly the observation the navigator computes (the
simulator's perception: LiDAR noise, odometry-estimated v and a). Each episode is flown by the
expert with probability beta (decaying linearly from 1 to 0 over ``dagger_beta_labels``
labels), else by the student's mean action; every visited state is labelled with the expert's
action and stored in a bounded ring buffer (float16 observations: depths and point
coordinates of at most a few metres keep ~3 significant digits, far below the LiDAR's noise),
and the actor mean is fitted to the labels by a weighted MSE (labels near obstacles may weigh
more: :func:`label_weights`), ``dagger_updates_per_label`` sampled labels per collected one,
once the buffer holds ``dagger_warmup_labels``.
The critic is left alone here: the PPO stage that follows warms it up with the actor frozen
(``--critic-warmup-steps``).

A short torch loop rather than the ``imitation`` package: its DAgger is built around gymnasium
environments and Stable-Baselines3 policies, while the expert here must read the batched
simulator's state in place and label all envs in one compiled call.
"""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from dnav_ros.config import from_dict, to_dict
from dnav_ros.expert import Expert, ExpertConfig
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.perception.observation import Observation, observation_shapes
from dnav_ros.policy.config import NetworkConfig
from dnav_ros.policy.export import load_checkpoint, save_checkpoint, written_atomically
from dnav_ros.policy.network import DNavNetwork
from dnav_ros.sim.config import SimConfig
from dnav_ros.sim.env import NavEnv
from dnav_ros.train import distributed
from dnav_ros.train.config import CHECKPOINT, OPTIMIZER, PROGRESS, TrainConfig, randomisation
from dnav_ros.train.split import Split
from dnav_ros.train.trainer import (
    COMPILE_CHOICE,
    compile_network,
    interruptible,
    set_threads,
    stop_point,
    training_scenario,
)

INPUTS = ("depth", "points", "point_mask", "state")  # what the network reads
RANK_SEED = 1_000_003  # a rank's worlds and draws are seeded this far from the previous rank's


class LabelBuffer:
    """The aggregated data set: a ring of (observation, expert action) pairs, oldest replaced.

    Depth and points in float16, the sample mask as bool, the state in float32 (its entries
    span 1e-2 .. 1e2). About 2.4 kB a label at the paper's perception sizes.
    """

    def __init__(self, pcfg: PerceptionConfig, capacity: int) -> None:
        shapes = observation_shapes(pcfg)
        dtypes = {"depth": torch.float16, "points": torch.float16, "point_mask": torch.bool,
                  "state": torch.float32}
        self.data = {name: torch.zeros(capacity, *getattr(shapes, name), dtype=dtypes[name])
                     for name in INPUTS}
        self.labels = torch.zeros(capacity, 3)
        self.weights = torch.ones(capacity)
        self.capacity = capacity
        self.size = 0
        self.next = 0

    @property
    def nbytes(self) -> int:
        tensors = [*self.data.values(), self.labels, self.weights]
        return sum(t.element_size() * t.nelement() for t in tensors)

    def add(self, obs: Observation, labels: Tensor, weights: Tensor | None = None) -> None:
        """Store a tick's labels; ``weights`` [n] their weight in the fit (default 1)."""
        n = len(labels)
        index = (self.next + torch.arange(n)) % self.capacity
        for name in INPUTS:
            self.data[name][index] = getattr(obs, name).to(self.data[name].dtype)
        self.labels[index] = labels.float()
        self.weights[index] = 1.0 if weights is None else weights.float()
        self.next = int((self.next + n) % self.capacity)
        self.size = min(self.capacity, self.size + n)

    def sample(self, n: int, generator: torch.Generator
               ) -> tuple[list[Tensor], Tensor, Tensor]:
        """``n`` labels drawn uniformly (with replacement): network inputs (float32), the
        expert's actions and their weights."""
        index = torch.randint(self.size, (n,), generator=generator)
        inputs = [self.data[name][index] for name in INPUTS]
        inputs = [x if x.dtype == torch.bool else x.float() for x in inputs]
        return inputs, self.labels[index], self.weights[index]


def label_weights(tcfg: TrainConfig, clearance: np.ndarray, collision_radius: float) -> Tensor:
    """Weight [B] of each label in the fit from the UAV's true clearance [B] (m to the nearest
    surface): 1 + dagger_near_weight at the collision radius, falling linearly to 1 at
    dagger_near_distance."""
    span = max(tcfg.dagger_near_distance - collision_radius, 1e-6)
    near = np.clip((tcfg.dagger_near_distance - clearance) / span, 0.0, 1.0)
    return torch.from_numpy(1.0 + tcfg.dagger_near_weight * near).float()


def expert_config(tcfg: TrainConfig, pcfg: PerceptionConfig) -> ExpertConfig:
    """The teacher: ExpertConfig's defaults seeing what the student's sensing radius covers
    (and the static map's route), then the fields of the ``tcfg.expert`` YAML file."""
    values = {"visible_radius": pcfg.sensing_radius}
    if tcfg.expert:
        import yaml

        values.update(yaml.safe_load(Path(tcfg.expert).read_text()) or {})
    return from_dict(ExpertConfig, values, where=tcfg.expert)


def band_weight(tcfg: TrainConfig, full: float, labels: int) -> float:
    """The teacher's altitude-band weight after ``labels`` labels: 0 -> ``full`` (the
    configured ExpertConfig.altitude_weight) over the first ``dagger_band_labels``."""
    if tcfg.dagger_band_labels <= 0:
        return full
    return full * min(1.0, labels / tcfg.dagger_band_labels)


def randomise_scale(tcfg: TrainConfig, counters: dict[str, float]) -> float:
    """How far the episodes' draws are from the scenario's own values to the ranges of
    ``tcfg.randomise`` (SimConfig.partway): 0 -> 1 over ``dagger_randomise_labels`` from the
    first label flown with them (``counters["randomise_from"]``)."""
    if tcfg.dagger_randomise_labels <= 0:
        return 1.0
    since = counters["labels"] - counters["randomise_from"]
    return min(1.0, since / tcfg.dagger_randomise_labels)


def beta(tcfg: TrainConfig, labels: int) -> float:
    """Probability that a new episode is flown by the expert: 1 -> 0 over the first
    ``dagger_beta_labels`` labels."""
    if tcfg.dagger_beta_labels <= 0:
        return 0.0
    return max(0.0, 1.0 - labels / tcfg.dagger_beta_labels)


class Outcomes:
    """Rolling success / collision rates of the episodes each pilot flew."""

    def __init__(self, window: int = 200) -> None:
        self.rates = {pilot: {"success": deque(maxlen=window), "collision": deque(maxlen=window)}
                      for pilot in ("student", "expert")}
        self.episodes = 0

    def add(self, episodes: dict[str, Tensor], by_expert: Tensor) -> None:
        for i, expert in enumerate(by_expert.tolist()):
            pilot = self.rates["expert" if expert else "student"]
            pilot["success"].append(float(episodes["success"][i]))
            pilot["collision"].append(float(episodes["collision"][i]))
        self.episodes += len(by_expert)

    def summary(self) -> dict[str, float]:
        out: dict[str, float] = {"episodes": self.episodes}
        for pilot, rates in self.rates.items():
            for key, values in rates.items():
                out[f"{pilot}_{key}_rate"] = float(np.mean(values)) if values else float("nan")
        return out


@dataclass
class _Part:
    """One scenario of the training mixture: its simulator and teacher, the latest observation,
    and which of its envs the expert flies this episode."""

    name: str
    env: NavEnv
    expert: Expert
    nominal: SimConfig  # the scenario without tcfg.randomise's ranges: where a ramp starts
    scale: float = 1.0  # of the ranges, as the simulator draws new episodes now
    obs: Observation | None = None
    by_expert: Tensor | None = None


def imitate(
    tcfg: TrainConfig,
    run: Path,
    *,
    init: str | Path | None = None,
    resume: bool = False,
) -> Path:
    """DAgger into ``run/`` (CPU: the expert reads the simulator's state in this process);
    returns the final dnav checkpoint path. ``init``: start the student from a checkpoint or an
    exported model (``builtin:dnav_base``); ``resume``: continue ``run/`` (the network, its
    optimizer and the counters; the label buffer starts empty again and refills).

    On N ranks (:mod:`~dnav_ros.train.distributed`) each rank flies ``tcfg.envs`` envs of its
    own worlds, labels them into its own buffer and fits on its own minibatches, the gradients
    summed over the ranks (:func:`fit_step`): one step of the union's minibatch. The label
    count (and so beta) is all ranks'; rank 0 writes."""
    run.mkdir(parents=True, exist_ok=True)
    set_threads(tcfg.threads)
    source = run / CHECKPOINT if resume else init
    pcfg: PerceptionConfig | None = None
    ncfg = NetworkConfig()
    network: DNavNetwork | None = None
    extra: dict = {}
    if source is not None:
        network, pcfg, ncfg, extra = load_checkpoint(source)
    names = tcfg.scenario_names
    pcfg = pcfg or training_scenario(tcfg, names[0]).perception()
    ranks = distributed.current()
    torch.manual_seed(tcfg.seed)
    network = network or DNavNetwork(pcfg, ncfg)
    distributed.broadcast_module(network)  # the same student on every rank
    # Timed on a synthetic minibatch as LabelBuffer.sample returns it (float32, a bool mask),
    # drawn from its own generator so the run's random stream is untouched.
    shapes, draw = observation_shapes(pcfg), torch.Generator().manual_seed(0)
    depth, points, mask, state = (torch.rand(tcfg.dagger_batch, *getattr(shapes, name),
                                             generator=draw) for name in INPUTS)
    compile_network(network, tcfg.compile, (depth, points, mask < 0.5, state),
                    record=run / COMPILE_CHOICE)
    optimizer = torch.optim.Adam(network.parameters(), lr=tcfg.dagger_learning_rate)
    # samples: trained so far; owed: samples still to train for the labels collected (each
    # label adds dagger_updates_per_label), so a resume with another ratio applies it from then.
    counters = {"step": 0, "labels": 0, "samples": 0, "owed": 0.0}
    if resume:
        state = torch.load(run / OPTIMIZER, weights_only=True)
        optimizer.load_state_dict(state["optimizer"])
        for group in optimizer.param_groups:  # a resume may lower it (--dagger-learning-rate)
            group["lr"] = tcfg.dagger_learning_rate
        counters.update(state["counters"])
    envs = tcfg.envs // len(names)
    ranges = randomisation(tcfg)  # recorded as the simulators below read it
    if tcfg.randomise:  # where a ramp of the ranges counts from (kept over resumes)
        counters.setdefault("randomise_from", counters["labels"])
    # Each scenario of a mixture its own simulator and teacher (seeded apart), each rank its own.
    offset = tcfg.seed + counters["step"] + RANK_SEED * ranks.rank
    teacher = expert_config(tcfg, pcfg)
    parts = [_Part(name, NavEnv(training_scenario(tcfg, name), pcfg, envs,
                                offset + 100_003 * k, device="cpu"), Expert(teacher),
                   training_scenario(tcfg, name, randomised=False))
             for k, name in enumerate(names)]

    def draw_ranges() -> None:
        scale = randomise_scale(tcfg, counters)
        for part in parts:
            if part.scale != scale:
                part.env.draw_from(part.env.built.partway(part.nominal, scale))
                part.scale = scale

    buffer = LabelBuffer(pcfg, tcfg.dagger_buffer)
    gen = torch.Generator().manual_seed(offset)
    outcomes = {name: Outcomes() for name in ("all", *names)}
    losses: deque[float] = deque(maxlen=200)
    split = Split()
    init_label = extra.get("init") if resume else None if init is None else str(init)
    if ranks.main:
        (run / "train_config.json").write_text(json.dumps(to_dict(tcfg), indent=2) + "\n")
        print(f"[dnav train] stage imitate, scenario {', '.join(names)}, {tcfg.envs} envs"
              f"{f' on each of {ranks.world_size} ranks' if ranks.distributed else ''}, "
              f"{max(0, tcfg.timesteps - counters['step'])} steps, buffer {tcfg.dagger_buffer} "
              f"labels ({buffer.nbytes / 2**30:.1f} GiB) -> {run}", flush=True)

    def save() -> None:
        if not ranks.main:
            return  # every rank holds the same network and optimizer state
        save_checkpoint(run / CHECKPOINT, network, pcfg, ncfg, {
            "step": counters["step"], "labels": counters["labels"], "train": to_dict(tcfg),
            "randomise": ranges, "randomise_scale": parts[0].scale, "init": init_label,
            **outcomes["all"].summary()})
        with written_atomically(run / OPTIMIZER) as tmp:
            torch.save({"optimizer": optimizer.state_dict(), "counters": counters}, tmp)

    started = last_log = last_checkpoint = time.monotonic()
    logged_labels = counters["labels"]
    draw_ranges()
    for part in parts:
        part.obs = part.env.reset()
        part.by_expert = torch.rand(envs, generator=gen) < beta(tcfg, counters["labels"])
    with interruptible():
        try:
            while counters["step"] < tcfg.timesteps:
                band = band_weight(tcfg, teacher.altitude_weight, counters["labels"])
                draw_ranges()
                for part in parts:
                    with split("expert"):
                        if part.expert.cfg.altitude_weight != band:
                            part.expert.cfg = replace(teacher, altitude_weight=band)
                        label = part.expert.act(part.env)
                    with split("inference"), torch.no_grad():
                        student = network(*(getattr(part.obs, name) for name in INPUTS))[0]
                    weights = None
                    if tcfg.dagger_near_weight:
                        weights = label_weights(tcfg, part.env.world.surface_distance(
                            part.env.vehicle.position.numpy()), part.env.cfg.collision_radius)
                    buffer.add(part.obs, label, weights)
                    with split("simulator"):
                        result = part.env.step(torch.where(part.by_expert[:, None], label,
                                                           student))
                    part.obs = result.obs
                    if result.episodes:
                        ended = result.episodes["env"]
                        for key in ("all", part.name):
                            outcomes[key].add(result.episodes, part.by_expert[ended])
                        part.by_expert[ended] = (torch.rand(len(ended), generator=gen)
                                                 < beta(tcfg, counters["labels"]))
                counters["step"] += 1
                counters["labels"] += tcfg.envs * ranks.world_size
                if buffer.size >= tcfg.dagger_warmup_labels:
                    counters["owed"] += tcfg.envs * tcfg.dagger_updates_per_label
                if counters["step"] % tcfg.rollouts == 0:
                    with split("update"):
                        _fit(tcfg, network, optimizer, buffer, gen, counters, losses)
                stop_point()
                now = time.monotonic()
                if not ranks.main:
                    continue
                if now - last_log >= tcfg.log_seconds or counters["step"] >= tcfg.timesteps:
                    line = {
                        "step": counters["step"], "env_steps": counters["labels"],
                        "env_steps_per_s": round((counters["labels"] - logged_labels)
                                                 / max(now - last_log, 1e-9), 1),
                        "elapsed_s": round(now - started, 3),
                        "beta": round(beta(tcfg, counters["labels"]), 4),
                        "teacher_altitude_weight": round(parts[0].expert.cfg.altitude_weight, 4),
                        "randomise_scale": round(parts[0].scale, 4),
                        "imitation_mse": float(np.mean(losses)) if losses else float("nan"),
                        "buffer": buffer.size, "split_s": split.summary(),
                        "ranks": ranks.world_size,
                        **outcomes["all"].summary(),
                    }
                    if len(parts) > 1:  # the student's rates in each scenario of the mixture
                        line["scenarios"] = {name: outcomes[name].summary() for name in names}
                    with open(run / PROGRESS, "a") as fh:
                        fh.write(json.dumps(line) + "\n")
                    print(f"[dnav train] step {line['step']:>7}  labels {line['env_steps']:>9}  "
                          f"{line['env_steps_per_s']:>6.0f}/s  beta {line['beta']:.2f}  "
                          f"mse {line['imitation_mse']:.4f}  student SR "
                          f"{line['student_success_rate']:.2f} CR "
                          f"{line['student_collision_rate']:.2f}  expert SR "
                          f"{line['expert_success_rate']:.2f}", flush=True)
                    last_log, logged_labels = now, counters["labels"]
                if now - last_checkpoint >= 60 * tcfg.checkpoint_minutes:
                    save()
                    last_checkpoint = now
        except KeyboardInterrupt as stop:
            if ranks.main:
                print(f"[dnav train] stopped ({stop}); continue with --resume", flush=True)
        finally:
            save()
    return run / CHECKPOINT


def _fit(
    tcfg: TrainConfig,
    network: DNavNetwork,
    optimizer: torch.optim.Optimizer,
    buffer: LabelBuffer,
    gen: torch.Generator,
    counters: dict[str, float],
    losses: deque[float],
) -> None:
    """Minibatch steps (:func:`fit_step`) for the samples owed: ``dagger_updates_per_label``
    per label this rank collected, ``dagger_batch`` per step on each rank (every rank takes the
    same number of steps: they collect alike), the learning rate warmed up over the run's first
    ``dagger_lr_warmup_steps`` steps."""
    batch, world = tcfg.dagger_batch, distributed.current().world_size
    while counters["owed"] >= batch and buffer.size >= batch:
        if tcfg.dagger_lr_warmup_steps:
            done = counters["samples"] / (batch * world)  # fit steps so far
            for group in optimizer.param_groups:
                group["lr"] = tcfg.dagger_learning_rate * min(
                    1.0, (done + 1) / tcfg.dagger_lr_warmup_steps)
        inputs, labels, weights = buffer.sample(batch, gen)
        losses.append(fit_step(network, optimizer, inputs, labels, weights, tcfg.grad_norm_clip))
        counters["samples"] += batch * world
        counters["owed"] -= batch


def fit_step(network: DNavNetwork, optimizer: torch.optim.Optimizer, inputs: list[Tensor],
             labels: Tensor, weights: Tensor, grad_norm_clip: float) -> float:
    """One optimizer step of the actor mean toward the labels: the squared error summed over
    the action's axes, averaged over the minibatch with the labels' weights (equal weights: the
    plain MSE). On N ranks the average is over all ranks' minibatches (each rank's share of the
    loss divided by the whole weight, the gradients summed), so the step is the one a single
    process would take on their union. Returns that loss."""
    mean = network(*inputs)[0]
    total = distributed.global_sum(weights.sum())
    loss = (weights * (mean - labels).square().mean(-1)).sum() / total
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    distributed.reduce_gradients(list(network.parameters()))
    torch.nn.utils.clip_grad_norm_(network.parameters(), grad_norm_clip)
    optimizer.step()
    return float(distributed.global_sum(loss.detach()))
