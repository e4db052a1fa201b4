"""The ``dnav`` command line. Each sub-package registers its own subcommands here."""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence


def build_parser() -> argparse.ArgumentParser:
    from dnav_ros.eval import cli as eval_cli
    from dnav_ros.expert import cli as expert_cli
    from dnav_ros.nodes import cli as nodes_cli
    from dnav_ros.policy import cli as policy_cli
    from dnav_ros.sim import cli as sim_cli
    from dnav_ros.train import cli as train_cli

    parser = argparse.ArgumentParser(prog="dnav", description="D-Nav LiDAR navigation tools.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bench = sub.add_parser("bench", help="speed benchmarks (medians and p99 over many runs)")
    bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")

    eval_cli.register(sub, bench_sub)
    policy_cli.register(sub, bench_sub)
    nodes_cli.register(sub, bench_sub)
    train_cli.register(sub, bench_sub)
    sim_cli.register(sub, bench_sub)
    expert_cli.register(sub, bench_sub)
    return parser


def print_report(report: dict, as_json: bool) -> None:
    """A command's result: one JSON line (``--json``, for scripts and notes) or aligned lines."""
    if as_json:
        print(json.dumps(report))
    else:
        width = max((len(k) for k in report), default=0)
        for key, value in report.items():
            print(f"{key:>{width}}: {value}")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
