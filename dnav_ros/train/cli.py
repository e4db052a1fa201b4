"""``dnav train``."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from dnav_ros.train.config import STAGES, TrainConfig


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    b = bench_sub.add_parser("train", help="PPO and DAgger env-steps/s, their time split, and "
                             "the first update apart from the steady state")
    b.add_argument("--envs", type=int, default=256)
    b.add_argument("--rollouts", type=int, default=2, help="timed rollouts of 32 steps each")
    b.add_argument("--sim-workers", type=int, default=2, help="PPO's simulator processes")
    b.add_argument("--threads", type=int, default=2, help="torch/numba threads")
    b.add_argument("--compile", action=argparse.BooleanOptionalAction, default=True,
                   help="check torch.compile against eager and keep the faster, as training "
                   "does (TrainConfig.compile)")
    b.add_argument("--ranks", type=int, default=1,
                   help="also train on this many local ranks (gloo), the envs and threads "
                   "shared between them, and report the ratio to one process")
    b.add_argument("--json", action="store_true", help="print one JSON line")
    b.set_defaults(func=_bench)
    p = sub.add_parser(
        "train",
        help="train the policy: DAgger from the expert (stage imitate), then PPO (base, mission)",
        description="DAgger warm start from the privileged expert (--stage imitate), then "
        "two-stage PPO (Sec. III.F). Runs for hours on a CPU: start it with nohup and a log "
        "file; it checkpoints every --checkpoint-minutes and resumes with --resume.",
    )
    p.add_argument("--stage", choices=STAGES, default=None,
                   help="default: the resumed run's stage, else base")
    p.add_argument("--run", required=True, help="run directory (checkpoints, TensorBoard, log)")
    p.add_argument("--config", help="YAML with TrainConfig fields (CLI flags override it)")
    p.add_argument("--init", help="start from this dnav checkpoint (mission stage: the base "
                   "run's) or exported model (builtin:dnav_base, a .pt with its sidecar)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --run with its own settings (flags override them)")
    p.add_argument("--device", default=None, help="torch device (default: cuda if available)")
    p.add_argument("--export", help="export the final policy here (.pt + sidecar + .onnx)")
    p.add_argument("--curves", help="write the training curves of the run to this PNG")
    for field in dataclasses.fields(TrainConfig):
        if field.name == "stage":
            continue  # --stage above: a choice, not a free string
        p.add_argument(
            "--" + field.name.replace("_", "-"), default=None, help=f"default {field.default!r}",
            **({"action": argparse.BooleanOptionalAction} if isinstance(field.default, bool)
               else {"type": type(field.default)}),
        )
    p.set_defaults(func=_train)


def train_config(args: argparse.Namespace) -> TrainConfig:
    """The run's settings: a resumed run's own train_config.json, then --config, then flags
    (so ``--resume`` alone continues a run to the length it was started with)."""
    from dnav_ros.config import from_dict

    values: dict = {"stage": "base"}
    saved = Path(args.run) / "train_config.json"
    if args.resume and saved.exists():
        values.update(json.loads(saved.read_text()))
    if args.config:
        import yaml

        values.update(yaml.safe_load(Path(args.config).read_text()) or {})
    for field in dataclasses.fields(TrainConfig):
        given = getattr(args, field.name, None)
        if given is not None:
            values[field.name] = given
    return from_dict(TrainConfig, values)


def _bench(args: argparse.Namespace) -> int:
    from dnav_ros.cli import print_report
    from dnav_ros.train.bench import bench_train

    print_report(bench_train(args.envs, args.rollouts, args.sim_workers, args.threads,
                             args.compile, args.ranks), args.json)
    return 0


def _train(args: argparse.Namespace) -> int:
    """One run; under torchrun, this rank's part of it (docs/training.md, Distributed)."""
    from dnav_ros.train import distributed

    tcfg = train_config(args)
    if tcfg.stage == "imitate" and args.device not in (None, "cpu"):
        raise SystemExit("dnav train --stage imitate: the expert runs on the CPU "
                         "(--device cpu)")
    ranks = distributed.init(args.device if tcfg.stage != "imitate" else "cpu",
                             tcfg.rank_timeout_s)
    try:
        checkpoint = _run(tcfg, args)
    except RuntimeError as error:
        if not ranks.distributed:
            raise
        # A collective that failed: another rank died (its sockets closed) or stopped
        # answering for rank_timeout_s. This rank ends too, after rank 0 has checkpointed.
        first = (str(error).splitlines() or [""])[0][:300]
        raise SystemExit(f"[dnav train] rank {ranks.rank} of {ranks.world_size}: the ranks "
                         f"lost each other ({type(error).__name__}: {first}); continue the "
                         "run with --resume") from error
    finally:
        distributed.close()
    if not ranks.main:
        return 0
    if args.export:
        from dnav_ros.policy import export_policy, load_checkpoint

        network, pcfg, ncfg, extra = load_checkpoint(checkpoint)
        export_policy(network, pcfg, ncfg, args.export, metadata={"checkpoint": str(checkpoint),
                                                                   **extra})
        print(f"[dnav train] exported {args.export}")
    if args.curves:
        from dnav_ros.train.curves import plot_curves

        plot_curves(Path(args.run), Path(args.curves), f"dnav train --stage {tcfg.stage}")
        print(f"[dnav train] curves {args.curves}")
    return 0


def _run(tcfg: TrainConfig, args: argparse.Namespace) -> Path:
    if tcfg.stage == "imitate":
        from dnav_ros.train.dagger import imitate

        return imitate(tcfg, Path(args.run), init=args.init, resume=args.resume)
    from dnav_ros.train.trainer import train

    return train(tcfg, Path(args.run), init=args.init, resume=args.resume, device=args.device)
