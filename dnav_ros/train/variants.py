"""The models behind the trained rows of Tables I-III, and the one recipe that trains them all.

A variant is the D-Nav network with one part switched -- a branch off (``use_global`` /
``use_local``), the depth grid's optical flow as extra input (``flow``), another number of
stacked frames (``history``) or of refined bins (``top_k``) -- or, for Table II, a mission
stage without the way-goal state or without R_cross. Every variant is trained by the same
stages of one pipeline file (``config/pipeline.yaml``: the same expert, DAgger settings, PPO
fine-tuning, env-steps and seeds), so that the rows differ only by what the variant switches.
``dnav benchmark --train ROW`` runs it; a stage already complete is skipped and one that was
interrupted resumes, so the same command continues after a ``kill``.

Variants of one network shape share their first stage (Table II's four start from the same
student), so a shape is trained once. A stage's run folder is locked while it trains, so two
commands that share a stage fail fast instead of overwriting each other's checkpoints.
"""

from __future__ import annotations

import fcntl
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from dnav_ros.config import ConfigError, from_dict, to_dict
from dnav_ros.policy.config import NetworkConfig
from dnav_ros.policy.export import (
    checkpoint_extra,
    export_policy,
    load_checkpoint,
    save_checkpoint,
)
from dnav_ros.policy.network import DNavNetwork
from dnav_ros.train.config import (
    AGENT_STATE,
    CHECKPOINT,
    OPTIMIZER,
    TrainConfig,
    randomisation,
)

# The pipeline's stages in order: every variant is distilled from the expert; Table II's then
# go on to stage 2 (Sec. III.F: R_func on ring_crossing).
FIRST, MISSION = "imitate", "mission"
DEFAULT_PIPELINE = "config/pipeline.yaml"
# Where the variants' models go: results artefacts, rebuilt by the same command, not part of
# the package (gitignored).
DEFAULT_MODELS = Path("results/models")
# TrainConfig fields that change how fast or how often a stage runs, not what it learns: a
# complete stage may be rerun with other values of these and still count as the recipe's.
_PACING = {"timesteps", "threads", "compile", "checkpoint_minutes", "log_seconds",
           "rank_timeout_s"}


@dataclass(frozen=True)
class Variant:
    name: str  # the exported model's file stem
    perception: Mapping[str, Any] = field(default_factory=dict)  # PerceptionConfig overrides
    network: Mapping[str, Any] = field(default_factory=dict)  # NetworkConfig overrides
    mission: bool = False  # trained on in the mission stage (Table II)
    way_goal: bool = True  # mission stage: the way-goal state (Sec. III.E)
    cross_reward: bool = True  # mission stage: R_cross (eq. 14)


VARIANTS = {v.name: v for v in (
    # The unchanged network through the same pipeline: the ablations' comparator.
    Variant("dnav_pipeline"),
    Variant("dnav_global_only", network={"use_local": False}),
    # The global branch on depth and its optical flow: Table I's flow-aided baseline.
    Variant("dnav_flow", network={"use_local": False, "flow": True}),
    Variant("dnav_local_only", network={"use_global": False}),
    Variant("dnav_single_frame", perception={"history": 1}),
    Variant("dnav_history6", perception={"history": 6}),
    Variant("dnav_top1", perception={"top_k": 1}),
    Variant("dnav_top6", perception={"top_k": 6}),
    Variant("dnav_ring_base", mission=True, way_goal=False, cross_reward=False),
    Variant("dnav_ring_way_goal", mission=True, cross_reward=False),
    Variant("dnav_ring_cross", mission=True, way_goal=False),
    Variant("dnav_ring_full", mission=True),
)}


class Interrupted(RuntimeError):
    """A stage stopped before its last step (SIGINT/SIGTERM); its checkpoint resumes it."""


def variant_model(models: Path, name: str) -> Path:
    """The exported model of variant ``name`` in the models folder."""
    return models / f"{name}.pt"


def load_pipeline(path: str | Path = DEFAULT_PIPELINE) -> dict[str, TrainConfig]:
    """The pipeline file's stages as TrainConfigs (``imitate`` and ``mission``, each a mapping
    of TrainConfig fields). A relative ``expert`` or ``randomise`` path is read from the
    pipeline's folder."""
    import yaml

    path = Path(path)
    data = yaml.safe_load(path.read_text()) or {}
    unknown = sorted(set(data) - {FIRST, MISSION})
    if unknown or FIRST not in data:
        raise ConfigError(f"{path}: stages {FIRST!r} (and {MISSION!r} for Table II) expected, "
                          f"got {sorted(data)}")
    stages = {}
    for name, values in data.items():
        values = dict(values or {})
        for key in ("expert", "randomise"):
            if values.get(key) and not Path(values[key]).is_absolute():
                values[key] = str(path.parent / values[key])
        stages[name] = from_dict(TrainConfig, values, where=f"{path}:{name}")
    return stages


def stage_owner(variant: Variant) -> str:
    """The variant whose first-stage run ``variant`` shares: the first of its network shape."""
    return next(v.name for v in VARIANTS.values()
                if v.perception == variant.perception and v.network == variant.network)


def train_variant(
    name: str,
    pipeline: str | Path,
    work: Path,
    models: Path,
    log: Callable[[str], None] = print,
) -> Path:
    """Train variant ``name`` with the pipeline's stages into ``work/`` and export it as
    ``models/<name>.pt``; returns that path. Raises :class:`Interrupted` when a stage was
    stopped (calling it again resumes) and ConfigError when a run on disk was trained with
    other settings than the pipeline's (it names the folder to delete)."""
    variant = VARIANTS[name]
    stages = load_pipeline(pipeline)
    if variant.mission and MISSION not in stages:
        raise ConfigError(f"{pipeline}: variant {name} needs a {MISSION!r} stage")
    first_run = work / stage_owner(variant) / FIRST
    checkpoint = run_stage(stages[FIRST], first_run, lambda: fresh_network(
        variant, stages[FIRST], first_run.parent), log)
    runs = [first_run]
    if variant.mission:
        mission = replace(stages[MISSION], way_goal=variant.way_goal,
                          cross_reward=variant.cross_reward)
        run = work / name / MISSION
        trained = run / CHECKPOINT
        if trained.exists() and trained.stat().st_mtime < checkpoint.stat().st_mtime:
            raise ConfigError(f"{run} was trained from an earlier state of {first_run}: "
                              "delete it to train it again from the current student")
        first_checkpoint = checkpoint
        checkpoint = run_stage(mission, run, lambda: first_checkpoint, log)
        runs.append(run)
    network, pcfg, ncfg, _ = load_checkpoint(checkpoint)
    stages_done = []
    for run in runs:  # as each stage was trained, from its own checkpoint
        extra = checkpoint_extra(run / CHECKPOINT)
        stages_done.append({"run": str(run), "step": extra.get("step"),
                            "init": extra.get("init"), "train": extra.get("train")})
    out = variant_model(models, name)
    export_policy(network, pcfg, ncfg, out, onnx=False,
                  metadata={"variant": name, "pipeline": str(pipeline), "stages": stages_done})
    log(f"[dnav benchmark] {name}: exported {out}")
    return out


def run_stage(
    tcfg: TrainConfig, run: Path, init: Callable[[], Path], log: Callable[[str], None],
) -> Path:
    """One stage into ``run/``: skipped when its checkpoint has reached ``tcfg.timesteps``,
    resumed when it has not, else started from ``init()``."""
    checkpoint = run / CHECKPOINT
    run.mkdir(parents=True, exist_ok=True)
    with _locked(run):
        started = checkpoint.exists()
        if started:
            _check_recipe(tcfg, run)
            if _step(checkpoint) >= tcfg.timesteps:
                log(f"[dnav benchmark] {run}: complete ({tcfg.timesteps} steps)")
                return checkpoint
        if tcfg.stage == FIRST:
            from dnav_ros.train.dagger import imitate

            imitate(tcfg, run, init=None if started else init(), resume=started)
        else:
            from dnav_ros.train.trainer import train

            train(tcfg, run, init=None if started else init(), resume=started)
    if _step(checkpoint) < tcfg.timesteps:
        raise Interrupted(f"{run} stopped at step {_step(checkpoint)} of {tcfg.timesteps}; "
                          "run the same command again to resume")
    return checkpoint


def _check_recipe(tcfg: TrainConfig, run: Path) -> None:
    """Refuse to continue or reuse a run trained with other settings than the pipeline's now,
    or one whose resume state is missing."""
    state = run / (OPTIMIZER if tcfg.stage == FIRST else AGENT_STATE)
    if not state.exists():
        raise ConfigError(f"{run} has a checkpoint but no {state.name} to resume from: "
                          "delete the folder to train the stage again")
    # Through TrainConfig, so that a field added since the run was trained reads as its
    # default: the behaviour the run had.
    trained = to_dict(from_dict(TrainConfig, checkpoint_extra(run / CHECKPOINT)["train"]))
    wanted = to_dict(tcfg)
    # The ranges by what they say, not by the file's path (which moves with the checkout).
    changed = sorted(k for k in wanted
                     if k not in (*_PACING, "randomise") and trained[k] != wanted[k])
    if checkpoint_extra(run / CHECKPOINT).get("randomise", {}) != randomisation(tcfg):
        changed.append("the contents of randomise")
    if changed:
        raise ConfigError(f"{run} was trained with other settings than the pipeline's "
                          f"({', '.join(changed)}): delete the folder to train it again")


@contextmanager
def _locked(run: Path) -> Iterator[None]:
    with open(run / ".lock", "w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConfigError(f"another process is training {run}") from None
        yield


def fresh_network(variant: Variant, tcfg: TrainConfig, folder: Path) -> Path:
    """A newly initialised network of the variant's shape (seeded by the stage, without
    touching the caller's random state), saved as the first stage's starting checkpoint."""
    from dnav_ros.train.trainer import training_scenario

    pcfg = training_scenario(tcfg, tcfg.scenario_names[0]).perception(**variant.perception)
    ncfg = from_dict(NetworkConfig, dict(variant.network), where=f"variant {variant.name}")
    with torch.random.fork_rng():
        torch.manual_seed(tcfg.seed)
        network = DNavNetwork(pcfg, ncfg)
    path = folder / "init.pt"
    save_checkpoint(path, network, pcfg, ncfg, {"variant": variant.name})
    return path


def _step(checkpoint: Path) -> int:
    return int(checkpoint_extra(checkpoint).get("step", 0))
