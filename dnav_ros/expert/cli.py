"""``dnav bench expert``: how fast the privileged expert labels states."""

from __future__ import annotations

import argparse
import os
import statistics
import time


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    del sub
    b = bench_sub.add_parser("expert", help="expert labels/s (one plan per env and tick)")
    b.add_argument("--envs", type=int, default=256)
    b.add_argument("--scenario", default="medium_dynamic", help="preset name or YAML path")
    b.add_argument("--ticks", type=int, default=60, help="timed plans (after 5 untimed)")
    b.add_argument("--threads", type=int, default=2, help="numba threads (envs split over them)")
    b.add_argument("--omniscient", action="store_true", help="see every obstacle, not r_s")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--json", action="store_true", help="print one JSON line")
    b.set_defaults(func=_bench)


def _bench(args: argparse.Namespace) -> int:
    import math

    import numba
    import numpy as np
    import torch

    from dnav_ros.cli import print_report
    from dnav_ros.expert import Expert, ExpertConfig
    from dnav_ros.sim.config import load_scenario
    from dnav_ros.sim.env import NavEnv

    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    torch.set_num_threads(1)
    env = NavEnv(load_scenario(args.scenario), batch_size=args.envs, seed=args.seed,
                 device="cpu")
    expert = Expert(ExpertConfig(visible_radius=math.inf) if args.omniscient else None)
    env.reset()
    times, cpu, free = [], [], []
    with torch.inference_mode():
        for tick in range(5 + args.ticks):  # the expert flies: realistic states and resets
            start, start_cpu = time.perf_counter(), time.process_time()
            action = expert.act(env)
            if tick >= 5:
                times.append(time.perf_counter() - start)
                cpu.append(time.process_time() - start_cpu)
                free.append(float(expert.free.mean()))
            env.step(action)
    median = statistics.median(times)
    report = {
        "bench": "expert",
        "scenario": env.cfg.name,
        "envs": args.envs,
        "omniscient": args.omniscient,
        "candidates": expert.n_candidates,
        "labels_per_s": round(args.envs / median, 1),
        # Per CPU-second of this process (all its threads): robust to other jobs on the
        # machine; unloaded, labels_per_s lies between this and threads x this.
        "labels_per_cpu_s": round(args.envs / statistics.median(cpu), 1),
        "plan_ms_median": round(1e3 * median, 2),
        "plan_ms_p99": round(1e3 * float(np.percentile(times, 99)), 2),
        "free_fraction": round(statistics.fmean(free), 4),
        "ticks": args.ticks,
        "threads": numba.get_num_threads(),
        "load_avg_1m": round(os.getloadavg()[0], 2),  # other jobs on the machine skew timings
    }
    print_report(report, args.json)
    return 0
