"""``dnav bench perception`` and ``dnav demo``."""

from __future__ import annotations

import argparse
import json

import torch


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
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
    p.add_argument("--json", action="store_true", help="print one JSON line")
    p.set_defaults(func=_bench_perception)

    d = sub.add_parser("demo", help="run the perception + policy pipeline and print actions")
    d.add_argument("--ticks", type=int, default=60)
    d.add_argument("--points", type=int, default=20000)
    d.add_argument("--model", default=None, help="model path or builtin:NAME")
    d.set_defaults(func=_demo)


def _bench_perception(args: argparse.Namespace) -> int:
    from dnav_ros.eval.tick_bench import bench_perception

    torch.set_num_threads(args.threads)
    result = bench_perception(args.points, args.ticks, args.warmup, args.model, args.seed)
    if args.json:
        print(json.dumps(result))
    else:
        for key, value in result.items():
            print(f"{key:>24}: {value}")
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
