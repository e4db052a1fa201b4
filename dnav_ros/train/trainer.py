"""``dnav train``: the two-stage PPO procedure of Sec. III.F on the vectorised simulator.

skrl does the PPO (GAE, clipped surrogate, value normalisation, KL-adaptive learning rate,
TensorBoard). This module wires it to the simulator and adds what a long CPU run needs: a
wall-clock checkpoint every few minutes in the dnav checkpoint format (exportable at any time),
an skrl agent checkpoint for ``--resume``, and a one-line progress log.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import statistics
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import torch
from skrl.agents.torch import ExperimentCfg
from skrl.agents.torch.ppo import PPO, PPO_CFG
from skrl.memories.torch import RandomMemory
from skrl.resources.schedulers.torch import KLAdaptiveLR
from skrl.trainers.torch import SequentialTrainer, SequentialTrainerCfg
from torch import Tensor, nn

from dnav_ros.config import overlaid, to_dict
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.policy.config import NetworkConfig
from dnav_ros.policy.export import load_checkpoint, save_checkpoint, written_atomically
from dnav_ros.policy.network import DNavNetwork
from dnav_ros.sim.config import SimConfig, load_scenario
from dnav_ros.sim.parallel import make_env
from dnav_ros.train import distributed
from dnav_ros.train.config import AGENT_STATE, CHECKPOINT, PROGRESS, TrainConfig, randomisation
from dnav_ros.train.skrl_adapter import PolicyValueModel, PrivilegedValue, SkrlNavEnv


class DNavPPO(PPO):
    """skrl's PPO plus wall-clock checkpoints, a progress line with the time split, and an
    optional critic warm-up (the algorithm itself is skrl's)."""

    def setup_run(
        self,
        run: Path,
        tcfg: TrainConfig,
        pcfg: PerceptionConfig,
        ncfg: NetworkConfig,
        env: SkrlNavEnv,
        start_step: int,
        init: str | None,
    ) -> None:
        """``init``: what the run started from (recorded in every checkpoint)."""
        self.run, self.tcfg, self.pcfg, self.ncfg, self.env = run, tcfg, pcfg, ncfg, env
        # What the simulators were built with, recorded as read then (the file may change).
        self.ranges = randomisation(tcfg)
        self.start_step, self.init_from = start_step, init
        self.started = self.last_log = self.last_checkpoint = time.monotonic()
        self.logged_step = 0
        self.done_steps = 0  # vectorised steps completed in this process

    def act(self, observations: torch.Tensor, states: torch.Tensor | None, *, timestep: int,
            timesteps: int) -> tuple[torch.Tensor, dict]:
        with self.env.split("inference"):
            return super().act(observations, states, timestep=timestep, timesteps=timesteps)

    def update(self, *, timestep: int, timesteps: int) -> None:
        with self.env.split("update"):
            self._update(timestep, timesteps)

    def _update(self, timestep: int, timesteps: int) -> None:
        """skrl's update; during the critic warm-up (TrainConfig.critic_warmup_steps) with
        everything but the critic (head) frozen, the learning rate schedule held (the KL of a
        frozen actor is zero, which would drive the KL-adaptive rate to its maximum) and no
        value clipping: skrl clips the prediction to within value_clip of the rollout's value
        re-normalised by the updated running scaler, so a critic that starts far from the
        returns gets no gradient at all."""
        if self.start_step + timestep >= self.tcfg.critic_warmup_steps:
            super().update(timestep=timestep, timesteps=timesteps)
            return
        if self.value is self.policy:  # the shared trunk waits with the actor
            frozen = [p for name, p in self.policy.network.named_parameters()
                      if not name.startswith("critic.") and p.requires_grad]
        else:  # a critic of its own: the whole policy network waits
            frozen = [p for p in self.policy.parameters() if p.requires_grad]
        rates = [group["lr"] for group in self.optimizer.param_groups]
        schedule = self.scheduler.state_dict() if self.scheduler else None
        value_clip = self.cfg.value_clip
        for p in frozen:
            p.requires_grad_(False)
        self.cfg.value_clip = 0.0
        try:
            super().update(timestep=timestep, timesteps=timesteps)
        finally:
            self.cfg.value_clip = value_clip
            for p in frozen:
                p.requires_grad_(True)
            for group, lr in zip(self.optimizer.param_groups, rates, strict=True):
                group["lr"] = lr
            if self.scheduler:
                self.scheduler.load_state_dict(schedule)

    def post_interaction(self, *, timestep: int, timesteps: int) -> None:
        super().post_interaction(timestep=timestep, timesteps=timesteps)
        self.done_steps = timestep + 1
        stop_point()
        if not distributed.current().main:
            return  # rank 0 logs and checkpoints the weights every rank shares
        now = time.monotonic()
        if now - self.last_log >= self.tcfg.log_seconds or timestep == timesteps - 1:
            self.log_progress(timestep, now)
        if now - self.last_checkpoint >= 60 * self.tcfg.checkpoint_minutes:
            self.save_run()

    def log_progress(self, timestep: int, now: float) -> None:
        """One line of progress: env-steps of all ranks (every rank steps alike), the rest
        (time split, episodes) this rank's."""
        envs = self.env.num_envs * distributed.current().world_size
        env_steps = (timestep + 1) * envs
        rate = (timestep - self.logged_step) * envs / max(now - self.last_log, 1e-9)
        line = {
            "step": self.start_step + timestep + 1,
            "env_steps": (self.start_step + timestep + 1) * envs,
            "env_steps_per_s": round(rate, 1),
            "ranks": distributed.current().world_size,
            "elapsed_s": round(now - self.started, 3),
            "lr": self.scheduler.get_last_lr()[0] if self.scheduler else self.tcfg.learning_rate,
            "split_s": self.env.split.summary(),
            **self.env.stats.summary(),
        }
        with open(self.run / PROGRESS, "a") as fh:
            fh.write(json.dumps(line) + "\n")
        print(
            f"[dnav train] step {line['step']:>7}  env-steps {env_steps:>9}  "
            f"{line['env_steps_per_s']:>7.0f} steps/s  episodes {line['episodes']:>5}  "
            f"return {line['mean_return']:7.2f}  success {line['success_rate']:.2f}  "
            f"collision {line['collision_rate']:.2f}",
            flush=True,
        )
        self.last_log, self.logged_step = now, timestep

    def save_run(self) -> None:
        """Checkpoint at the last completed step (also after an interruption); rank 0 only."""
        if not distributed.current().main:
            return
        network = self.policy.network
        save_checkpoint(
            self.run / CHECKPOINT,
            network,
            self.pcfg,
            self.ncfg,
            {
                "step": self.start_step + self.done_steps,
                "train": to_dict(self.tcfg),
                "randomise": self.ranges,
                "init": self.init_from,
                **self.env.stats.summary(),
            },
        )
        with written_atomically(self.run / AGENT_STATE) as tmp:
            self.save(str(tmp))
        self.last_checkpoint = time.monotonic()


def set_threads(threads: int) -> None:
    """Intra-op threads of torch and of the numba ray caster."""
    import numba

    torch.set_num_threads(threads)
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))


# The run directory's record of compile_network's choice and timings (dnav bench train reads it).
COMPILE_CHOICE = "compile.json"
# Compiled must beat eager by this fraction to be kept: within it the two are the same on a
# shared machine's timings, and eager then has nothing more to compile (the no-grad inference
# graph) and slowed down less under a neighbour's load (docs/performance.md).
COMPILE_MARGIN = 0.05


@dataclass(frozen=True)
class CompileChoice:
    """What :func:`compile_network` chose, why, and what its start-up check measured: the
    median forward+backward of one learner minibatch each way, and the check's wall time (the
    compilation included)."""

    compiled: bool
    why: str
    eager_ms: float | None = None
    compiled_ms: float | None = None
    check_s: float = 0.0


UpdateTimer = Callable[[nn.Module, Sequence[Tensor]], float]


def time_update(module: nn.Module, inputs: Sequence[Tensor]) -> float:
    """Seconds of one forward and backward pass of ``module`` on ``inputs`` (the part of a
    learner update that compilation changes; the loss and optimizer step are the same either
    way). Leaves its gradients in the parameters."""
    start = time.perf_counter()
    outputs = module(*inputs)
    sum(out.sum() for out in outputs).backward()
    if outputs[0].is_cuda:  # kernels run asynchronously there
        torch.cuda.synchronize()
    return time.perf_counter() - start


def compile_network(network: DNavNetwork, enabled: bool, inputs: Sequence[Tensor], *,
                    repeats: int = 7, timer: UpdateTimer = time_update,
                    record: Path | None = None) -> CompileChoice:
    """``torch.compile`` the network's forward in place if that makes the learner's update
    faster here, measured, not assumed: a fresh machine's compilation takes 30-70 s on two
    shared cores, and compiled ran 0-16 % slower than eager at two threads under a neighbour's
    load, 0-14 % faster at one (docs/performance.md). ``inputs``: a minibatch shaped,
    strided and typed as the learner's, whose forward+backward is timed eager and compiled
    (``timer``, alternating, ``repeats`` each after a warm-up); compiled is kept only when
    faster by COMPILE_MARGIN. The state_dict keeps its keys either way (checkpoints are
    unchanged) and the gradients are cleared. Inductor's CPU code is C++: without a compiler
    on the PATH, or if compilation fails, the network stays eager. Logs the choice in one line
    and writes it to ``record`` (JSON)."""
    choice = _choose(network, enabled, inputs, repeats, timer)
    # Every rank runs what rank 0 measured, so that all ranks compute alike.
    agreed = distributed.broadcast_flag(choice.compiled)
    if agreed != choice.compiled:
        choice = replace(choice, compiled=agreed, why=f"{choice.why}; rank 0's choice kept")
    for p in network.parameters():
        p.grad = None
    if choice.compiled:
        network.compile(dynamic=False)  # reuses the check's compiled graph (same code, guards)
    main = distributed.current().main
    if enabled and main:
        print(f"[dnav train] torch.compile: {'compiled' if choice.compiled else 'eager'} "
              f"network kept, {choice.why}", flush=True)
    if record is not None and main:
        record.parent.mkdir(parents=True, exist_ok=True)
        record.write_text(json.dumps(asdict(choice)) + "\n")
    return choice


def _choose(network: DNavNetwork, enabled: bool, inputs: Sequence[Tensor], repeats: int,
            timer: UpdateTimer) -> CompileChoice:
    """The start-up check of :func:`compile_network`; leaves the network itself eager."""
    if not enabled:
        return CompileChoice(False, "off (--no-compile)")
    if not any(shutil.which(cc) for cc in (os.environ.get("CXX", "g++"), "c++")):
        return CompileChoice(False, "no C++ compiler found")
    started = time.monotonic()
    candidate = torch.compile(network, dynamic=False)  # a wrapper sharing the parameters
    timer(network, inputs)  # first allocations
    try:
        timer(candidate, inputs)  # the compilation
        eager, compiled = [], []
        for _ in range(repeats):  # alternating, so that a change of load hits both alike
            eager.append(timer(network, inputs))
            compiled.append(timer(candidate, inputs))
    except Exception as error:  # any inductor failure: eager still trains
        first_line = (str(error).splitlines() or [""])[0][:200]
        return CompileChoice(False, f"compilation failed: {type(error).__name__} {first_line}",
                             check_s=round(time.monotonic() - started, 2))
    eager_ms, compiled_ms = (round(1e3 * statistics.median(t), 2) for t in (eager, compiled))
    faster = compiled_ms < (1.0 - COMPILE_MARGIN) * eager_ms
    check_s = round(time.monotonic() - started, 2)
    why = (f"an update's forward+backward {compiled_ms:.1f} ms compiled against {eager_ms:.1f} ms "
           f"eager: {'' if faster else 'not '}more than {COMPILE_MARGIN:.0%} faster (check "
           f"{check_s:.1f} s)")
    return CompileChoice(faster, why, eager_ms, compiled_ms, check_s)


def success_hold_value(tcfg: TrainConfig, sim: SimConfig) -> float:
    """What holding at the goal would earn after arriving, discounted: sum_k>=1 gamma^k (1 +
    R_g) -- eq. 13's constant and goal terms on every later step (TrainConfig.success_hold)."""
    gamma = tcfg.discount_factor
    return gamma * (1.0 + sim.reward.goal) / (1.0 - gamma)


def training_scenario(tcfg: TrainConfig, name: str | None = None, *,
                      randomised: bool = True) -> SimConfig:
    """The simulator configuration a training run of ``tcfg`` flies: its stage's scenario (or
    ``name``, one of a mixture's) as its YAML defines it -- ring_crossing's turns on the way-goal
    targets and R_cross (eq. 14), which ``tcfg.way_goal`` / ``tcfg.cross_reward`` may turn off
    -- with roofs drawn with ``tcfg.ceiling_probability`` and (``randomised``) the ranges of
    ``tcfg.randomise`` laid over it."""
    sim = load_scenario(name or tcfg.scenario_name)
    sim = replace(
        sim,
        way_goal=sim.way_goal and tcfg.way_goal,
        reward=replace(sim.reward, crossing=sim.reward.crossing and tcfg.cross_reward),
        world=replace(sim.world, ceiling_probability=tcfg.ceiling_probability),
    )
    return overlaid(sim, randomisation(tcfg), where=tcfg.randomise) if randomised else sim


def build(
    tcfg: TrainConfig,
    run: Path,
    pcfg: PerceptionConfig | None = None,
    ncfg: NetworkConfig | None = None,
    device: str | None = None,
) -> tuple[DNavPPO, SkrlNavEnv, SequentialTrainerCfg, PerceptionConfig, NetworkConfig]:
    # A mixture: one simulator worker per scenario, the envs split evenly, one reward.
    sims = [training_scenario(tcfg, name) for name in tcfg.scenario_names]
    sim = sims[0]
    if any(s.reward != sim.reward for s in sims):
        raise ValueError(f"the scenarios of {tcfg.scenario} define different rewards; a PPO "
                         "mixture learns one")
    pcfg = pcfg or sim.perception()
    ncfg = ncfg or NetworkConfig()
    # Under torchrun (distributed.init) each rank trains on cuda:LOCAL_RANK, or the CPU, and
    # simulates its own worlds.
    ranks = distributed.current()
    if device is None:
        device = f"cuda:{ranks.local_rank}" if torch.cuda.is_available() else "cpu"
    seed = tcfg.seed + ranks.rank
    env = SkrlNavEnv(
        make_env(sims if len(sims) > 1 else sim, pcfg, tcfg.envs, seed, device,
                 workers=tcfg.sim_workers),
        success_value=success_hold_value(tcfg, sim) if tcfg.success_hold else 0.0,
        privileged=tcfg.privileged_critic,
    )
    torch.manual_seed(seed)
    model = PolicyValueModel(env.observation_space, env.action_space, env.device, pcfg, ncfg)
    # Timed on a synthetic minibatch of skrl's shape (rows of the flat observation, unpacked as
    # the model does), drawn from its own generator so the run's random stream is untouched.
    minibatch = torch.rand(tcfg.envs * tcfg.rollouts // tcfg.mini_batches, model.layout.size,
                           generator=torch.Generator().manual_seed(0)).to(env.device)
    compile_network(model.network, tcfg.compile, model.layout.unpack(minibatch),
                    record=run / COMPILE_CHOICE)
    value: PolicyValueModel | PrivilegedValue = model
    states: dict = {}
    if tcfg.privileged_critic:
        value = PrivilegedValue(env.observation_space, env.action_space, env.state_space,
                                env.device)
        states = {"state_preprocessor": distributed.RankScaler,
                  "state_preprocessor_kwargs": {"size": env.state_space, "device": env.device}}
    cfg = PPO_CFG(
        rollouts=tcfg.rollouts,
        learning_epochs=tcfg.learning_epochs,
        mini_batches=tcfg.mini_batches,
        discount_factor=tcfg.discount_factor,
        gae_lambda=tcfg.gae_lambda,
        learning_rate=tcfg.learning_rate,
        learning_rate_scheduler=KLAdaptiveLR,
        learning_rate_scheduler_kwargs={"kl_threshold": tcfg.kl_target},
        value_preprocessor=distributed.RankScaler,
        value_preprocessor_kwargs={"size": 1, "device": env.device},
        **states,
        grad_norm_clip=tcfg.grad_norm_clip,
        ratio_clip=tcfg.ratio_clip,
        value_clip=tcfg.value_clip,
        entropy_loss_scale=tcfg.entropy_loss_scale,
        value_loss_scale=tcfg.value_loss_scale,
        time_limit_bootstrap=True,  # the 1,500-step horizon is a truncation, not a failure
        experiment=ExperimentCfg(
            directory=str(run.parent),
            experiment_name=run.name,
            write_interval=max(1, tcfg.rollouts),
            checkpoint_interval=0,  # ours are wall-clock based (DNavPPO.save_run)
        ),
    )
    memory = RandomMemory(memory_size=tcfg.rollouts, num_envs=tcfg.envs, device=env.device)
    agent = DNavPPO(
        models={"policy": model, "value": value},
        memory=memory,
        observation_space=env.observation_space,
        state_space=env.state_space,
        action_space=env.action_space,
        device=env.device,
        cfg=cfg,
    )
    trainer_cfg = SequentialTrainerCfg(
        timesteps=tcfg.timesteps,
        headless=True,
        disable_progressbar=True,  # our log line carries steps/s, return and success instead
        close_environment_at_exit=False,  # train() closes it (simulator workers); no atexit log
    )
    return agent, env, trainer_cfg, pcfg, ncfg


def train(
    tcfg: TrainConfig,
    run: Path,
    *,
    init: str | Path | None = None,
    resume: bool = False,
    device: str | None = None,
) -> Path:
    """Train into ``run/``; returns the final dnav checkpoint path.

    ``init``: start from another run's checkpoint (stage 2 from stage 1) or an exported model
    (``builtin:dnav_base``); its perception and network configurations are adopted.
    ``resume``: continue ``run/`` where it stopped.
    """
    run.mkdir(parents=True, exist_ok=True)
    set_threads(tcfg.threads)
    pcfg = ncfg = None
    start_step = 0
    init_label = None if init is None else str(init)
    source = run / CHECKPOINT if resume else init
    if source is not None:
        network, pcfg, ncfg, extra = load_checkpoint(source)
        if resume:
            start_step, init_label = int(extra.get("step", 0)), extra.get("init")
    agent, env, trainer_cfg, pcfg, ncfg = build(tcfg, run, pcfg, ncfg, device)
    if source is not None:
        agent.policy.network.load_state_dict(network.state_dict())
    if tcfg.exploration_std > 0.0 and not resume:
        with torch.no_grad():
            agent.policy.network.log_std.fill_(math.log(tcfg.exploration_std))
    if resume:
        agent.load(str(run / AGENT_STATE))
    remaining = max(0, tcfg.timesteps - start_step)
    trainer_cfg = replace(trainer_cfg, timesteps=remaining)
    agent.setup_run(run, tcfg, pcfg, ncfg, env, start_step, init_label)
    ranks = distributed.current()
    if ranks.main:
        (run / "train_config.json").write_text(json.dumps(to_dict(tcfg), indent=2) + "\n")
        print(
            f"[dnav train] stage {tcfg.stage}, scenario {tcfg.scenario_name}, {tcfg.envs} envs"
            f"{f' on each of {ranks.world_size} ranks' if ranks.distributed else ''}, "
            f"{remaining} steps ({remaining * tcfg.envs * ranks.world_size} env-steps) -> {run}",
            flush=True,
        )
    trainer = SequentialTrainer(env=env, agents=agent, cfg=trainer_cfg)
    with interruptible():
        try:
            trainer.train()
        except KeyboardInterrupt as stop:
            if ranks.main:
                print(f"[dnav train] stopped ({stop}); continue with --resume", flush=True)
        finally:
            agent.save_run()  # also on Ctrl-C / kill: the run stays exportable and resumable
            env.close()  # stops the simulator's worker processes, if any
    return run / CHECKPOINT


# The signal a distributed rank received, until every rank stops at the same step.
_requested: list[int] = []


def _stop(signum: int, frame: object) -> None:
    # Once: a second signal (kill right after Ctrl-C, or both from a job control) would raise
    # again inside the checkpointing ``finally`` and lose the checkpoint it is writing.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    if distributed.current().distributed:
        # Not here, inside whatever collective this rank is in: the others would wait in it
        # for this one until the timeout. At the next step, on every rank (stop_point).
        _requested.append(signum)
        return
    raise KeyboardInterrupt(f"signal {signum}")


def stop_point() -> None:
    """Every training loop calls this once per step, at the same point on every rank: a signal
    received by any rank (SIGINT, SIGTERM) ends all of them here, through their checkpointing
    ``finally`` (rank 0 writes). One process raises at the signal itself instead."""
    if distributed.any_rank(bool(_requested)):
        raise KeyboardInterrupt(f"signal {_requested[0]}" if _requested
                                else "a signal on another rank")


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """SIGINT and SIGTERM end training through the checkpointing ``finally``. A job started
    in the background (``nohup ... &``) inherits SIGINT ignored, and ``kill`` sends SIGTERM:
    without this both would lose everything since the last wall-clock checkpoint."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _requested.clear()
    previous = {sig: signal.signal(sig, _stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
