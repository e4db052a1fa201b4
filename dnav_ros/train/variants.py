"""The models behind the trained rows of Tables I-III, and the one recipe that trains them all.

A variant is the D-Nav network with one part switched -- a branch off (``use_global`` /
``use_local``), another number of stacked frames (``history``) or of refined bins (``top_k``)
-- or, for Table II, a mission stage without the way-goal state or without R_cross. Every
variant is trained by the same stages of one pipeline file (``config/pipeline.yaml``: the same
expert, DAgger settings, PPO fine-tuning, env-steps and seeds), so that the rows differ only by
what the variant switches. ``dnav benchmark --train ROW`` runs it; a stage already complete is
skipped and one that was interrupted resumes, so the same command continues after a ``kill``.

Variants of one network shape share their first stage (Table II's four start from the same
student), so a shape is trained once.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from dnav_ros.config import ConfigError, from_dict, to_dict
from dnav_ros.policy.config import NetworkConfig
from dnav_ros.policy.export import export_policy, load_checkpoint, save_checkpoint
from dnav_ros.policy.network import DNavNetwork
from dnav_ros.train.config import TrainConfig
from dnav_ros.train.trainer import CHECKPOINT, training_scenario

# The pipeline's stages in order: every variant is distilled from the expert; Table II's then
# go on to stage 2 (Sec. III.F: R_func on ring_crossing).
FIRST, MISSION = "imitate", "mission"
DEFAULT_PIPELINE = "config/pipeline.yaml"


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


def load_pipeline(path: str | Path = DEFAULT_PIPELINE) -> dict[str, TrainConfig]:
    """The pipeline file's stages as TrainConfigs (``imitate`` and ``mission``, each a mapping
    of TrainConfig fields). A relative ``expert`` path is read from the pipeline's folder."""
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
        if values.get("expert") and not Path(values["expert"]).is_absolute():
            values["expert"] = str(path.parent / values["expert"])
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
    stopped (calling it again resumes)."""
    variant = VARIANTS[name]
    stages = load_pipeline(pipeline)
    if variant.mission and MISSION not in stages:
        raise ConfigError(f"{pipeline}: variant {name} needs a {MISSION!r} stage")
    first = stages[FIRST]
    run = work / stage_owner(variant) / FIRST
    checkpoint = run_stage(first, run, _fresh_network(variant, first, run.parent), log)
    done = [{"stage": FIRST, "run": str(run), "train": to_dict(first)}]
    if variant.mission:
        mission = replace(stages[MISSION], way_goal=variant.way_goal,
                          cross_reward=variant.cross_reward)
        run = work / name / MISSION
        checkpoint = run_stage(mission, run, checkpoint, log)
        done.append({"stage": MISSION, "run": str(run), "train": to_dict(mission)})
    network, pcfg, ncfg, _ = load_checkpoint(checkpoint)
    out = models / f"{name}.pt"
    export_policy(network, pcfg, ncfg, out, onnx=False,
                  metadata={"variant": name, "pipeline": str(pipeline), "stages": done})
    log(f"[dnav benchmark] {name}: exported {out}")
    return out


def run_stage(tcfg: TrainConfig, run: Path, init: Path, log: Callable[[str], None]) -> Path:
    """One stage into ``run/``: skipped when its checkpoint has reached ``tcfg.timesteps``,
    resumed when it has one short of that, else started from ``init``."""
    checkpoint = run / CHECKPOINT
    started = checkpoint.exists()
    if started and _step(checkpoint) >= tcfg.timesteps:
        log(f"[dnav benchmark] {run}: complete ({tcfg.timesteps} steps)")
        return checkpoint
    if tcfg.stage == FIRST:
        from dnav_ros.train.dagger import imitate

        imitate(tcfg, run, init=init, resume=started)
    else:
        from dnav_ros.train.trainer import train

        train(tcfg, run, init=init, resume=started)
    if _step(checkpoint) < tcfg.timesteps:
        raise Interrupted(f"{run} stopped at step {_step(checkpoint)} of {tcfg.timesteps}; "
                          "run the same command again to resume")
    return checkpoint


def _fresh_network(variant: Variant, tcfg: TrainConfig, folder: Path) -> Path:
    """A newly initialised network of the variant's shape (seeded by the stage), saved once as
    the first stage's starting checkpoint."""
    path = folder / "init.pt"
    if path.exists():
        return path
    pcfg = training_scenario(tcfg, tcfg.scenario_names[0]).perception(**variant.perception)
    ncfg = from_dict(NetworkConfig, dict(variant.network), where=f"variant {variant.name}")
    torch.manual_seed(tcfg.seed)
    folder.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, DNavNetwork(pcfg, ncfg), pcfg, ncfg, {"variant": variant.name})
    return path


def _step(checkpoint: Path) -> int:
    return int(load_checkpoint(checkpoint)[3].get("step", 0))
