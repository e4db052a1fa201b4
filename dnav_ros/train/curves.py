"""Training curves of a run: success/collision rates, episode return (PPO) or imitation loss
(DAgger), throughput.

Rates, loss and throughput come from the run's progress.jsonl; a PPO run's return from skrl's
own TensorBoard scalar ("Reward / Total reward (mean)"), which it accumulates itself per episode.
"""

from __future__ import annotations

import json
from pathlib import Path

from dnav_ros.train.config import PROGRESS


def plot_curves(run: Path, out: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    lines = [json.loads(x) for x in (run / PROGRESS).read_text().splitlines() if x.strip()]
    config = json.loads((run / "train_config.json").read_text())
    steps = [r["env_steps"] / 1e6 for r in lines]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    if config["stage"] == "imitate":  # the student's own episodes; the loss
        axes[0].plot(steps, [r["student_success_rate"] for r in lines], label="student success")
        axes[0].plot(steps, [r["student_collision_rate"] for r in lines],
                     label="student collision")
        axes[0].plot(steps, [r["expert_success_rate"] for r in lines], label="expert success")
        axes[1].plot(steps, [r["imitation_mse"] for r in lines])
        axes[1].set_ylabel("imitation MSE (actor mean)")
    else:
        events = EventAccumulator(str(run))
        events.Reload()
        returns = events.Scalars("Reward / Total reward (mean)")
        axes[0].plot(steps, [r["success_rate"] for r in lines], label="success")
        axes[0].plot(steps, [r["collision_rate"] for r in lines], label="collision")
        axes[1].plot([e.step * config["envs"] / 1e6 for e in returns], [e.value for e in returns])
        axes[1].set_ylabel("mean episode return")
    axes[0].set_ylim(0, 1)
    axes[0].set_ylabel("rate (last 200 episodes)")
    axes[0].legend()
    axes[2].plot(steps, [r["env_steps_per_s"] for r in lines])
    axes[2].set_ylabel("env-steps (labels) / s")
    for ax in axes:
        ax.set_xlabel("env-steps (millions)")
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
