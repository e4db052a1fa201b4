"""``dnav eval --teacher``: how far a model's own flights are from what a DAgger teacher would
label them, and how consistent the teacher's labels are along them.

The model flies its mean action; every tick the privileged expert (the teacher of ``dnav train
--stage imitate``) labels the same state. Two figures say what a DAgger run from this model
would ask of it: the squared difference of the normalised actions per axis (goal-aligned
forward, left, up), and how often the teacher's horizontal label turns by more than 90 deg from
one tick to the next within an episode -- pairs of labels the student, which sees nearly the
same thing at both ticks, can only average.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from dnav_ros.expert import Expert
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.sim.config import SimConfig
from dnav_ros.sim.env import NavEnv
from dnav_ros.train.config import EVAL_SEED_BASE, TrainConfig
from dnav_ros.train.dagger import expert_config

MOVING = 0.2  # a label slower than this fraction of v_max horizontally has no direction to turn


def teacher_agreement(module: Callable[..., torch.Tensor], pcfg: PerceptionConfig, sim: SimConfig,
                      teacher: str, envs: int, ticks: int, seed: int) -> dict[str, object]:
    """Fly ``module`` (observation -> normalised action) in ``envs`` envs of ``sim`` for
    ``ticks`` ticks (evaluation worlds of ``seed``), each tick labelled by the teacher of
    ``teacher`` (an ExpertConfig YAML, "" for the defaults)."""
    expert = Expert(expert_config(TrainConfig(stage="imitate", expert=teacher), pcfg))
    env = NavEnv(sim, pcfg, envs, EVAL_SEED_BASE + 1000 * seed, device="cpu")
    obs = env.reset()
    squared, turns = [], []
    previous = previous_speed = None
    with torch.inference_mode():
        for _ in range(ticks):
            label = expert.act(env)
            action = module(obs.depth, obs.points, obs.point_mask, obs.state)
            squared.append(((label - action) ** 2).numpy())
            horizontal = label[:, :2].numpy()
            speed = np.linalg.norm(horizontal, axis=1)
            if previous is not None:
                same = np.asarray(env.steps) > 0  # the previous label is this episode's
                moving = same & (speed > MOVING) & (previous_speed > MOVING)
                # More than 90 deg between them: a negative dot product.
                turns.append((horizontal * previous).sum(1)[moving] < 0.0)
            previous, previous_speed = horizontal, speed
            obs = env.step(action).obs
    per_axis = np.concatenate(squared).mean(0)
    reversals = np.concatenate(turns)
    return {
        "disagreement": round(float(per_axis.sum()), 4),
        "disagreement_forward_left_up": [round(float(x), 4) for x in per_axis],
        "reversal_rate": round(float(reversals.mean()), 4) if reversals.size else None,
        "labels": envs * ticks,
    }
