"""``dnav sim render`` (a picture of an episode) and ``dnav bench sim`` (full-step throughput)."""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import TYPE_CHECKING

from dnav_ros.cli import print_report

if TYPE_CHECKING:  # torch and the simulator load only when a subcommand runs
    import torch
    from torch import Tensor

    from dnav_ros.sim.env import NavEnv


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    sim = sub.add_parser("sim", help="the vectorised UAV + LiDAR simulator")
    sim_sub = sim.add_subparsers(dest="sim", required=True, metavar="WHAT")
    p = sim_sub.add_parser(
        "render", help="PNG: top-down world + trajectory, depth grids and salient bins of a tick"
    )
    p.add_argument("--scenario", default="medium_dynamic", help="preset name or YAML path")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output .png path")
    p.add_argument("--steps", type=int, default=1500, help="at most this many ticks")
    p.add_argument("--tick", type=int, default=-1, help="tick whose perception is shown (-1: last)")
    p.set_defaults(func=_render)

    b = bench_sub.add_parser("sim", help="simulator env-steps/s (physics+LiDAR+perception+reward)")
    b.add_argument("--envs", type=int, default=256)
    b.add_argument("--scenario", default="medium_dynamic", help="preset name or YAML path")
    b.add_argument("--rays", type=int, default=None, help="rays per scan (default: the preset's)")
    b.add_argument("--scan-rate", type=float, default=None, help="LiDAR Hz (10 or 20)")
    b.add_argument("--steps", type=int, default=40, help="steps per timed run")
    b.add_argument("--repeats", type=int, default=5, help="timed runs (the median is reported)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--torch-threads", type=int, default=None, help="torch intra-op threads")
    b.add_argument("--workers", type=int, default=None,
                   help="simulator worker processes (default: one per core, >= 32 envs each; "
                        "1: a single NavEnv)")
    b.add_argument("--json", action="store_true", help="print one JSON line")
    b.set_defaults(func=_bench)


def _render(args: argparse.Namespace) -> int:
    from dnav_ros.sim.config import load_scenario
    from dnav_ros.sim.env import NavEnv
    from dnav_ros.sim.render import render

    env = NavEnv(load_scenario(args.scenario), batch_size=1, seed=args.seed, device="cpu",
                 full_range_scans=True)
    print(render(env, args.out, steps=args.steps, tick=args.tick))
    return 0


def _bench(args: argparse.Namespace) -> int:
    import dataclasses

    import torch

    from dnav_ros.sim.config import load_scenario
    from dnav_ros.sim.parallel import ParallelNavEnv, make_env

    if args.torch_threads is not None:
        torch.set_num_threads(args.torch_threads)
    cfg = load_scenario(args.scenario)
    lidar = cfg.lidar
    if args.rays is not None:
        lidar = dataclasses.replace(lidar, n_rays=args.rays)
    if args.scan_rate is not None:
        lidar = dataclasses.replace(lidar, scan_rate_hz=args.scan_rate)
    cfg = dataclasses.replace(cfg, lidar=lidar)
    env = make_env(cfg, batch_size=args.envs, seed=args.seed, workers=args.workers)
    parallel = isinstance(env, ParallelNavEnv)

    def cpu_seconds() -> float:  # this process's, plus its workers'
        return time.process_time() + (sum(env.call(_cpu_seconds)) if parallel else 0.0)

    gen = torch.Generator().manual_seed(args.seed)
    env.reset()
    for _ in range(5):  # warm-up: kernel compilation / cache load, allocator
        env.step(_random_actions(gen, args.envs).to(env.device))
    rates, cpu_rates, finished = [], [], 0
    for _ in range(args.repeats):
        start, cpu = time.perf_counter(), cpu_seconds()
        for _ in range(args.steps):
            result = env.step(_random_actions(gen, args.envs).to(env.device))
            finished += int(result.done.sum())
        rates.append(args.envs * args.steps / (time.perf_counter() - start))
        cpu_rates.append(args.envs * args.steps / (cpu_seconds() - cpu))
    sim_only = []
    for k in range(args.repeats):
        # Every worker at once: env-steps over the slowest one's wall time.
        parts = env.call(_sim_only, args.steps, k) if parallel else [_sim_only(env, args.steps, k)]
        steps = sum(p[0] for p in parts)
        sim_only.append((steps / max(p[1] for p in parts), steps / sum(p[2] for p in parts)))
    sim_only_wall = statistics.median(r[0] for r in sim_only)
    sim_only_cpu = statistics.median(r[1] for r in sim_only)
    workers = env.workers if parallel else 1
    if parallel:
        env.close()
    report = {
        "bench": "sim",
        "scenario": cfg.name,
        "envs": args.envs,
        "workers": workers,
        "rays_per_scan": cfg.lidar.n_rays,
        "scan_rate_hz": cfg.lidar.scan_rate_hz,
        "env_steps_per_s": round(statistics.median(rates), 1),
        "env_steps_per_s_min": round(min(rates), 1),
        "env_steps_per_s_max": round(max(rates), 1),
        # Per CPU-second of the simulating processes (all their threads): robust to other jobs
        # on the machine. Unloaded, wall env_steps_per_s lies between this and cores x this.
        "env_steps_per_cpu_s": round(statistics.median(cpu_rates), 1),
        # The same ticks without perception (ScanHistory.push + observe) and reward:
        # vehicle, obstacle motion, collision distances and the LiDAR casts only.
        "sim_only_env_steps_per_s": round(sim_only_wall, 1),
        "sim_only_env_steps_per_cpu_s": round(sim_only_cpu, 1),
        "repeats": args.repeats,
        "steps_per_run": args.steps,
        "episodes_finished": finished,
        "device": str(env.device),
        "load_avg_1m": round(os.getloadavg()[0], 2),  # other jobs on the machine skew timings
        "threads": torch.get_num_threads(),
        # torch's OpenMP threads spin while idle unless PASSIVE: on a busy machine that costs
        # about 3x (docs/simulator.md).
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"),
    }
    print_report(report, args.json)
    return 0


def _random_actions(gen: torch.Generator, n: int) -> Tensor:
    """Random actions biased toward the goal: episodes end and auto-reset at a realistic rate."""
    import torch

    a = torch.rand(n, 3, generator=gen) * 2 - 1
    a[:, 0] = a[:, 0].abs()
    return a


def _cpu_seconds(env: NavEnv) -> float:
    return time.process_time()


def _sim_only(env: NavEnv, steps: int, seed: int) -> tuple[int, float, float]:
    """(env-steps, wall s, CPU s) of the simulator's own part of ``NavEnv.step``: no
    perception, no resets."""
    import torch

    v, world, cfg = env.vehicle, env.world, env.cfg
    b = env.batch_size
    gen = torch.Generator().manual_seed(seed)
    start, cpu = time.perf_counter(), time.process_time()
    for k in range(steps):
        action = _random_actions(gen, b).to(env.device)
        v.step(action * cfg.vehicle.max_speed, v.yaw, cfg.dt)
        position = v.position.detach().to("cpu", torch.float64).numpy()
        world.advance(cfg.dt, position, world.goal)
        world.surface_distance(position)
        due = (env.phase + k) % env.scan_every == 0
        rotation = v.rotation.detach().to("cpu", torch.float64).numpy()
        env.lidar.scan(world, position, rotation, due, env.tick + k)
    return b * steps, time.perf_counter() - start, time.process_time() - cpu
