"""Training parameters. Defaults: the paper (lr 5e-4, v_max 3 m/s, 1,500-step horizon in the
scenario) and the public D-NAV/NavRL PPO settings."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

# "imitate": DAgger from the privileged expert (train/dagger.py), the warm start of the PPO stages.
STAGES = ("base", "mission", "imitate")
STAGE_SCENARIO = {"base": "medium_dynamic", "mission": "ring_crossing", "imitate": "medium_dynamic"}


@dataclass(frozen=True)
class TrainConfig:
    stage: str = "base"  # Sec. III.F: "base" (medium_dynamic, R_base) or "mission" (ring_crossing,
    # whose YAML sets R_func and the way-goal targets);
    # "imitate": DAgger (of the PPO settings below it uses rollouts, the fit period, and
    # grad_norm_clip; it simulates in its own process, sim_workers does not apply)
    # Empty: the stage's scenario (medium_dynamic / ring_crossing). Also a comma-separated
    # mixture ("dense_static,complex_dynamic"): the envs are split evenly, one simulator per
    # scenario (for PPO one CPU simulator worker each, so sim_workers does not apply, and
    # one reward for all); DAgger's labels share one buffer, PPO's rollouts one update.
    scenario: str = ""
    envs: int = 64  # parallel simulated UAVs (use many more on a GPU)
    timesteps: int = 20_000  # vectorised steps (env-steps = timesteps * envs)
    seed: int = 1  # training worlds; evaluation uses seeds >= EVAL_SEED_BASE
    rollouts: int = 32  # frames per rollout (NavRL)
    learning_epochs: int = 4
    mini_batches: int = 16
    learning_rate: float = 5e-4  # paper
    kl_target: float = 0.01  # KL-adaptive learning rate
    discount_factor: float = 0.99
    gae_lambda: float = 0.95
    ratio_clip: float = 0.1
    value_clip: float = 0.1
    entropy_loss_scale: float = 1e-3
    value_loss_scale: float = 1.0
    grad_norm_clip: float = 5.0
    # Eq. 13 pays 1 + R_g on every step the UAV is at the goal (the paper's episodes go on
    # there); ours end on arrival, so the learner is also paid what holding at the goal would
    # have earned, gamma (1 + R_g) / (1 - gamma). Without it hovering beside the goal at +1 a
    # step out-earns arriving (docs/training.md). False: success is a plain terminal.
    success_hold: bool = True
    # Vectorised steps at the start of a PPO run (counted from its first step, resumes too)
    # during which only the critic head learns, the actor (and the trunk it shares) frozen: a
    # policy distilled by DAgger arrives with an untrained critic, whose first advantages would
    # otherwise wreck it. The learning rate is held at its value meanwhile.
    critic_warmup_steps: int = 0
    # > 0: a PPO run started from --init explores with this std of the actor's Gaussian (in
    # action units, 1 = v_max) instead of the init's own. A DAgger student never trains its
    # std, so it keeps the fresh network's exp(-0.5) = 0.61 (1.8 m/s per axis at v_max 3),
    # which crashes the vehicle more often than its mean does and drags the distilled actor
    # with it; its imitation error, ~0.15 per axis, is the noise it is already used to.
    # 0: the init's std. A resumed run keeps its own.
    exploration_std: float = 0.0
    # PPO's critic reads the simulator's ground truth (expert/privileged.py: the UAV's true
    # motion toward its target, the nearest obstacles' position, extent and motion) through an
    # MLP of its own, instead of sharing the D-Nav network's trunk: an asymmetric critic, for
    # training only (the exported policy is the same network either way).
    privileged_critic: bool = False
    # Chance that a training episode has a roof (at 3.0-4.5 m, WorldConfig.ceiling_height). The
    # evaluation presets are roofless, like outdoor flights, so a policy must not count on one;
    # low indoor halls must still work, so some episodes have one.
    ceiling_probability: float = 0.3
    # YAML file of SimConfig fields laid over every training scenario: the ranges a real flight
    # varies and the evaluation presets hold fixed (vehicle lag, acceleration limit, drag
    # tilt, command delay, odometry error, range noise, dropout, thin poles), drawn per
    # episode. Its contents are recorded in the checkpoint. Empty: the scenarios as they are.
    randomise: str = ""
    # Table II's ablations of the mission stage: False turns off the scenario's way-goal
    # targets (Sec. III.E: the policy sees only the final goal) or its R_cross (eq. 14). Neither
    # turns on what the scenario does not define.
    way_goal: bool = True
    cross_reward: bool = True
    threads: int = 1  # torch/numba threads: on a shared 2-core machine more threads spin and
    # thrash (observed here: a 64-env observation 27x slower with 2 OpenMP threads under load)
    # Simulator worker processes (sim/parallel.py, CPU only), each a NavEnv of envs / sim_workers
    # on one thread: 2 on a 2-core machine overlaps the simulator's Python with its kernels
    # (docs/simulator.md). 1: one NavEnv in the training process.
    sim_workers: int = 1
    # DAgger (stage imitate): ring buffer of labelled states (~2.4 kB each: 1 M is 2.4 GB),
    # labels over which the expert's share of episodes decays 1 -> 0, sampled labels trained
    # per collected label, minibatch and learning rate of the actor-mean MSE fit.
    dagger_buffer: int = 1_000_000
    dagger_beta_labels: int = 300_000
    dagger_updates_per_label: float = 2.0
    dagger_batch: int = 512
    dagger_learning_rate: float = 3e-4
    # Labels the buffer holds before the first fit (and before fits are owed; again after a
    # resume, whose buffer starts empty). Every env resets together, so the first ticks'
    # labels all come from the first seconds of episodes: fitting a trained student on those
    # alone pulls it toward take-off states and away from everything else it had learnt.
    dagger_warmup_labels: int = 0
    # Fit steps over which the learning rate rises linearly from 0 to dagger_learning_rate
    # (counted over the whole run, resumes included). Adam's first steps move every parameter
    # by about the learning rate whatever its gradient (the moment estimates start at that
    # gradient), which perturbs a trained student everywhere at once; 0: no warm-up.
    dagger_lr_warmup_steps: int = 0
    # Labels over which the teacher's altitude band comes in: its ExpertConfig.altitude_weight
    # rises linearly from 0 to the configured value (counted over the whole run, resumes
    # included). A student trained without the band and continued with it at full weight is
    # asked to unlearn its altitude at once, and every such continuation lost much of its
    # success (docs/training.md); 0: the full weight from the first label.
    dagger_band_labels: int = 0
    # Labels over which the ranges of ``randomise`` come in: each new episode draws its vehicle
    # and sensor (SimConfig.partway) s of the way from the scenario's own values to the
    # ranges, s rising linearly from 0 to 1 over this many labels counted from the first label
    # flown with the ranges (so a resume that adds --randomise starts its ramp there). The
    # ranges all at once cost a student trained without them much of its success
    # (docs/training.md); the world's additions (thin poles) are there from the start, since
    # a world's obstacles are laid out when it is built. 0: the full ranges at once.
    dagger_randomise_labels: int = 0
    # YAML file of ExpertConfig fields for the imitate stage's teacher (empty: the defaults,
    # with the visible radius = the student's sensing radius).
    expert: str = ""
    # Labels near obstacles weigh more in the fit: weight 1 + dagger_near_weight * (1 at the
    # collision distance, falling linearly to 0 at dagger_near_distance m from the nearest true
    # surface). Most labels are open-air cruising that the student already matches; the few
    # ticks before a collision carry the avoidance it gets wrong. 0: every label weighs 1.
    dagger_near_weight: float = 0.0
    dagger_near_distance: float = 1.5
    # torch.compile the network for the learner's forward and backward passes (PPO and DAgger;
    # the exported policy is unaffected) only if it proves faster: at start each learner times
    # one minibatch's forward+backward compiled and eager and keeps compiled only when it is
    # more than 5 % faster (one log line; compile.json in the run). Not assumed, because here
    # it often buys nothing for a high price: a fresh machine's first compilation (empty
    # inductor cache) takes 40-70 s on this shared 2-core machine (27-31 s quieter; 4-6 s cached),
    # and compiled ran 0-16 % slower at 2 threads under a neighbour's load, 0-14 % faster at
    # 1 thread (docs/performance.md). Without a C++ compiler it stays eager.
    compile: bool = True
    checkpoint_minutes: float = 10.0  # wall-clock checkpoint period (also on exit)
    log_seconds: float = 30.0  # period of the progress log line
    # s a rank waits in a collective for the others (torchrun): a rank that stopped answering
    # ends every rank with an error after this long instead of hanging them (one that died is
    # noticed at once: its connections close).
    rank_timeout_s: float = 300.0

    def __post_init__(self) -> None:
        if self.stage not in STAGES:
            raise ValueError(f"TrainConfig.stage must be one of {STAGES}, not {self.stage!r}")
        if self.envs * self.rollouts % self.mini_batches:
            raise ValueError("envs * rollouts must be divisible by mini_batches")
        if self.dagger_batch < 1 or self.dagger_updates_per_label < 0:
            raise ValueError("TrainConfig: dagger_batch >= 1, dagger_updates_per_label >= 0")
        if self.dagger_warmup_labels > self.dagger_buffer:
            raise ValueError("TrainConfig: dagger_warmup_labels must fit in dagger_buffer")
        if self.dagger_band_labels < 0 or self.dagger_randomise_labels < 0:
            raise ValueError("TrainConfig: dagger_band_labels, dagger_randomise_labels >= 0")
        if self.dagger_randomise_labels and not self.randomise:
            raise ValueError("TrainConfig: dagger_randomise_labels brings in the ranges of "
                             "randomise, and none is given")
        if self.dagger_near_weight < 0 or self.dagger_near_distance <= 0:
            raise ValueError("TrainConfig: dagger_near_weight >= 0, dagger_near_distance > 0")
        if self.exploration_std < 0:
            raise ValueError("TrainConfig: exploration_std >= 0 (0: the init's own)")
        names = self.scenario_names
        if len(names) > 1 and self.envs % len(names):
            raise ValueError(f"TrainConfig: a scenario mixture ({self.scenario}) needs envs "
                             "divisible by the number of scenarios")
        if self.dagger_buffer < max(self.envs, self.dagger_batch):
            # Smaller, and a tick's labels would overwrite each other or no minibatch fit.
            raise ValueError("TrainConfig: dagger_buffer must hold a tick's labels (envs) and "
                             "a minibatch (dagger_batch)")

    @property
    def scenario_name(self) -> str:
        return self.scenario or STAGE_SCENARIO[self.stage]

    @property
    def scenario_names(self) -> tuple[str, ...]:
        """The scenarios trained in (several for a mixture)."""
        return tuple(name.strip() for name in self.scenario_name.split(","))


def randomisation(tcfg: TrainConfig) -> dict:
    """The SimConfig fields of the ``tcfg.randomise`` YAML file (none without one)."""
    if not tcfg.randomise:
        return {}
    import yaml

    return yaml.safe_load(Path(tcfg.randomise).read_text()) or {}


# A run folder's files.
CHECKPOINT = "checkpoint.pt"  # dnav-checkpoint/1: weights + configs, exportable
AGENT_STATE = "agent.pt"  # PPO: the skrl agent (optimizer, preprocessors) for --resume
OPTIMIZER = "dagger_optimizer.pt"  # DAgger: optimizer state and counters for --resume
PROGRESS = "progress.jsonl"  # one JSON line per log period: the training curve

# Evaluation worlds are drawn from seeds no training run uses (training seeds stay below this).
EVAL_SEED_BASE = 1_000_000
# Of the evaluation seeds: models and settings are chosen on the validation seeds, which no
# reported figure uses; the tables report the test seeds, which no choice used.
VALIDATION_SEEDS = (100, 101, 102)
TEST_SEEDS = (0, 1, 2)
