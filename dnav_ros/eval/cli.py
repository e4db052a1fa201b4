"""``dnav bench perception`` and ``dnav demo``."""

from __future__ import annotations

import argparse
import json

import torch

from dnav_ros.cli import print_report


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    from dnav_ros.train.config import TEST_SEEDS, VALIDATION_SEEDS
    from dnav_ros.train.variants import DEFAULT_MODELS, DEFAULT_PIPELINE

    p = bench_sub.add_parser(
        "perception",
        help="time one onboard tick: projection + saliency + sampling + TorchScript forward",
    )
    p.add_argument("--points", type=int, default=20000, help="points per LiDAR frame")
    p.add_argument("--ticks", type=int, default=1000, help="timed ticks (after warm-up)")
    p.add_argument("--warmup", type=int, default=50, help="untimed ticks first")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--model", default=None, help="model path or builtin:NAME")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--torch-reference", action="store_true",
        help="also time the torch implementation of the per-point work (alternating rounds) "
        "and report speedup_vs_torch",
    )
    p.add_argument("--json", action="store_true", help="print one JSON line")
    p.set_defaults(func=_bench_perception)

    e = sub.add_parser("eval", help="success/collision/timeout rates on held-out worlds")
    who = e.add_mutually_exclusive_group(required=True)
    who.add_argument("--model", help="model path or builtin:NAME (e.g. builtin:dnav_base)")
    who.add_argument("--baseline", help="a baseline instead of a model: apf, expert "
                     "(privileged: the simulator's ground truth within r_s), expert_omniscient")
    e.add_argument("--scenario", required=True, help="preset name or scenario YAML")
    e.add_argument("--episodes", type=int, default=100)
    e.add_argument("--seed", type=int, default=0, help="evaluation seed (worlds never trained on)")
    e.add_argument("--way-goal", choices=("on", "off"), help="override the way-goal targets")
    e.add_argument("--odom-noise", type=float,
                   help="LIO-like odometry error, RMS of its slowly wandering offset, m, with a "
                   "proportional yaw drift and 5 mm jitter (Table III ablation: 0.3)")
    e.add_argument("--odom-white-noise", type=float,
                   help="stress test: white noise of this std (m) on every odometry position")
    e.add_argument("--range-noise", type=float, help="LiDAR range noise std, m (ablation: 0.3)")
    e.add_argument("--shield", action="store_true",
                   help="fly the model behind the navigator's safety shield, set for the "
                   "scenario's vehicle (docs/shield.md); reports its intervention rate")
    e.add_argument("--teacher", metavar="YAML",
                   help="instead: fly the model --episodes envs x --ticks ticks, label every "
                   "tick with this DAgger teacher (ExpertConfig YAML, 'default' for the "
                   "defaults) and report their disagreement and the teacher's reversals")
    e.add_argument("--ticks", type=int, default=300, help="ticks per env with --teacher")
    e.add_argument("--json", action="store_true", help="print one JSON line")
    e.set_defaults(func=_eval)

    bm = sub.add_parser("benchmark", help="Tables I-III: every scenario, seeds x episodes")
    bm.add_argument("--episodes", type=int, default=100)
    bm.add_argument("--seeds", type=int, nargs="+", default=list(TEST_SEEDS),
                    help="evaluation seeds (default: the test seeds; models are chosen on the "
                    f"validation seeds {', '.join(map(str, VALIDATION_SEEDS))}, never reported)")
    bm.add_argument("--tables", nargs="+", default=["I", "II", "III"], choices=["I", "II", "III"])
    bm.add_argument("--only", nargs="+", help="rows whose label contains one of these")
    bm.add_argument("--out", default="docs/results.md")
    bm.add_argument("--train", nargs="+", metavar="ROW",
                    help="first train the variants of the rows (of --tables) whose label "
                    "contains one of these, resuming where a previous run stopped, then "
                    "measure every row those variants fly")
    bm.add_argument("--pipeline", default=DEFAULT_PIPELINE,
                    help="the training recipe of every variant (--train)")
    bm.add_argument("--models", default=str(DEFAULT_MODELS),
                    help="folder of the trained variants' models (written by --train)")
    bm.add_argument("--work", default="results/runs",
                    help="the variants' training runs (--train; checkpoints)")
    bm.set_defaults(func=_benchmark)

    d = sub.add_parser("demo", help="run the perception + policy pipeline and print actions")
    d.add_argument("--ticks", type=int, default=60)
    d.add_argument("--points", type=int, default=20000)
    d.add_argument("--model", default=None, help="model path or builtin:NAME")
    d.set_defaults(func=_demo)


def _bench_perception(args: argparse.Namespace) -> int:
    from dnav_ros.eval.tick_bench import bench_perception

    torch.set_num_threads(args.threads)
    result = bench_perception(
        args.points, args.ticks, args.warmup, args.model, args.seed, args.torch_reference
    )
    print_report(result, args.json)
    return 0


def _eval(args: argparse.Namespace) -> int:
    import sys

    from dnav_ros.eval.benchmark import Row, run_row

    torch.set_num_threads(max(1, torch.get_num_threads()))
    if args.teacher:
        return _teacher(args)
    row = Row("-", args.model or args.baseline, args.scenario, model=args.model,
              baseline=args.baseline,
              way_goal=None if args.way_goal is None else args.way_goal == "on",
              odom_noise=args.odom_noise, range_noise=args.range_noise,
              odom_white_noise=args.odom_white_noise, shield=args.shield)
    if args.shield and args.model is None:
        print("dnav eval: --shield filters a model's commands (--model)", file=sys.stderr)
        return 2
    try:
        result = run_row(row, args.episodes, [args.seed],
                         log=lambda s: print(s, file=sys.stderr))
    except FileNotFoundError as missing:
        print(f"dnav eval: {missing}", file=sys.stderr)
        return 2
    line = {
        "scenario": args.scenario,
        "episodes": args.episodes,
        "seed": args.seed,
        "model": result["model"],
        "success_rate": result["success"]["mean"],
        "collision_rate": result["collision"]["mean"],
        "timeout_rate": result["timeout"]["mean"],
        "out_of_bounds_rate": result["out_of_bounds"]["mean"],
        "mean_speed": result["mean_speed"]["mean"],
        "cross_rate": result["crossed"]["mean"],
    }
    if args.shield:
        line["shield_rate"] = result["shield_rate"]["mean"]
    print_report(line, args.json)
    return 0


def _teacher(args: argparse.Namespace) -> int:
    import sys

    from dnav_ros.eval.evaluate import scenario_for_eval
    from dnav_ros.eval.teacher import teacher_agreement
    from dnav_ros.policy import load_policy

    if args.model is None:
        print("dnav eval: --teacher compares a model's flights with a teacher (--model)",
              file=sys.stderr)
        return 2
    policy = load_policy(args.model)
    sim = scenario_for_eval(args.scenario, args.odom_noise, args.range_noise,
                            args.odom_white_noise)
    teacher = "" if args.teacher == "default" else args.teacher
    line = {"scenario": args.scenario, "model": args.model, "teacher": args.teacher,
            "envs": args.episodes, "ticks": args.ticks, "seed": args.seed,
            **teacher_agreement(policy.module, policy.perception, sim, teacher, args.episodes,
                                args.ticks, args.seed)}
    print_report(line, args.json)
    return 0


def _benchmark(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from dnav_ros.eval.benchmark import protocol, run_benchmark, select_rows

    tables, models = tuple(args.tables), Path(args.models)
    if args.train:
        from dnav_ros.config import ConfigError
        from dnav_ros.train import distributed
        from dnav_ros.train.variants import Interrupted, train_variant

        if distributed.from_environment().distributed:
            # Each rank would train and write the same stages on its own.
            print("dnav benchmark --train runs in one process; to train a stage on several "
                  "ranks use dnav train under torchrun (docs/training.md)", file=sys.stderr)
            return 2

        if args.only:
            print("dnav benchmark: --train measures the rows it trains; --only does not apply",
                  file=sys.stderr)
            return 2
        names = list(dict.fromkeys(
            row.variant for row in select_rows(tables, args.train, variants_only=True)))
        if not names:
            print(f"dnav benchmark --train: no trained row of tables {' '.join(tables)} "
                  f"matches {args.train}", file=sys.stderr)
            return 2
        try:
            for name in names:
                train_variant(name, args.pipeline, Path(args.work), models)
        except Interrupted as stop:
            print(f"dnav benchmark: {stop}", file=sys.stderr)
            return 130  # interrupted, as after Ctrl-C: the same command resumes
        except ConfigError as refused:  # a run trained otherwise, or one in use
            print(f"dnav benchmark: {refused}", file=sys.stderr)
            return 2
        # Every row the retrained models fly, whatever --tables said: a row left out would
        # keep showing the previous model's figures.
        rows = [row for row in protocol() if row.variant in names]
    else:
        rows = select_rows(tables, args.only)
    run_benchmark(rows, args.episodes, args.seeds, Path(args.out), models)
    print(f"wrote {args.out}")
    return 0


def _demo(args: argparse.Namespace) -> int:
    from dnav_ros.eval.scan_sequence import scan_sequence
    from dnav_ros.eval.tick_bench import open_policy, run_ticks, summarise

    torch.set_num_threads(1)
    policy, label = open_policy(args.model)
    goal = torch.tensor([30.0, 0.0, 1.5])
    print(f"D-Nav pipeline demo: model {label}, {args.points} points/frame, goal {goal.tolist()}")

    def show(i: int, scan, velocity: torch.Tensor) -> None:
        if i % 10 == 0:
            p = ", ".join(f"{x:5.2f}" for x in scan.position.tolist())
            v = ", ".join(f"{x:+5.2f}" for x in velocity.tolist())
            print(f"  t={scan.stamp:5.2f}s  pos=({p})  cmd_vel ENU=({v}) m/s")

    times = run_ticks(policy, scan_sequence(points=args.points), args.ticks, goal, show)
    print("timings (ms): " + json.dumps(summarise(times, warmup=min(10, args.ticks // 2))))
    return 0
