"""The onboard 20 Hz tick, timed: scan in -> perception (eqs. 2-8) -> TorchScript action.

Used by ``dnav bench perception`` and ``dnav demo``. It runs the same objects the navigator
node runs (ScanHistory, observe, LoadedPolicy) on a batch of one.
"""

from __future__ import annotations

import itertools
import statistics
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import torch

from dnav_ros.eval.scan_sequence import Scan, scan_sequence
from dnav_ros.navigator.shield import ScanMemory, ShieldConfig, shield_history
from dnav_ros.perception import PerceptionConfig, ScanHistory, observe
from dnav_ros.policy import DNavNetwork, LoadedPolicy, NetworkConfig, export_policy, load_policy


@dataclass
class TickTimes:
    data_process_ms: list[float] = field(default_factory=list)
    action_ms: list[float] = field(default_factory=list)
    total_ms: list[float] = field(default_factory=list)
    shield_ms: list[float] = field(default_factory=list)  # after the tick, when it runs
    # The shield's memory taking in each new scan: in the node, once per cloud in its callback
    # (push), not in the tick; here every tick has a new scan.
    shield_memory_ms: list[float] = field(default_factory=list)


TIMED = ("data_process_ms", "action_ms", "total_ms", "shield_ms", "shield_memory_ms")


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


def open_policy(spec: str | None) -> tuple[LoadedPolicy, str]:
    """The named model, else the shipped base model, else an untrained network of the default
    architecture (same cost per tick; said so in the output)."""
    if spec is None:
        try:
            return load_policy("builtin:dnav_base"), "builtin:dnav_base"
        except FileNotFoundError:
            pcfg, ncfg = PerceptionConfig(), NetworkConfig()
            torch.manual_seed(0)
            out = Path(tempfile.mkdtemp(prefix="dnav-untrained-")) / "untrained.pt"
            export_policy(DNavNetwork(pcfg, ncfg), pcfg, ncfg, out, onnx=False)
            return load_policy(out), "untrained (no shipped model yet)"
    return load_policy(spec), spec


def run_ticks(
    policy: LoadedPolicy,
    scans: Iterator[Scan],
    ticks: int,
    goal: torch.Tensor,
    on_tick: Callable[[int, Scan, torch.Tensor], None] | None = None,
    backend: str | None = None,
    shield_cfg: ShieldConfig | None = None,
) -> TickTimes:
    """Push one scan and compute one action per tick; time each stage with perf_counter.
    ``backend``: the perception's implementation (default by device: numba on CPU);
    ``shield_cfg``: the safety shield on the action as the navigator runs it, timed apart."""
    cfg = policy.perception
    history = ScanHistory(cfg, backend=backend)
    times = TickTimes()
    stamps: list[float] = []
    memory = None if shield_cfg is None else ScanMemory(shield_cfg)
    final = torch.tensor([True])
    zero = torch.zeros(1, 3)
    with torch.inference_mode():
        for i, scan in enumerate(itertools.islice(scans, ticks)):
            t0 = time.perf_counter()
            position = scan.position[None]
            history.push(scan.points_body[None], None, scan.rotation[None], position)
            obs = observe(cfg, history, position, scan.velocity[None], zero, goal[None], final)
            t1 = time.perf_counter()
            action = policy.module(obs.depth, obs.points, obs.point_mask, obs.state)
            t2 = time.perf_counter()
            times.data_process_ms.append((t1 - t0) * 1e3)
            times.action_ms.append((t2 - t1) * 1e3)
            times.total_ms.append((t2 - t0) * 1e3)
            velocity = history.ops.action_to_velocity(action, obs.psi0, cfg.max_speed)[0]
            if shield_cfg is not None:
                stamps.append(scan.stamp)
                back = min(shield_cfg.previous_frame, cfg.history - 1, i)
                t3 = time.perf_counter()
                memory.remember_newest(history, 0, scan.stamp)  # as the node does
                t4 = time.perf_counter()
                times.shield_memory_ms.append((t4 - t3) * 1e3)
                velocity = torch.from_numpy(shield_history(
                    velocity, scan.velocity, history, 0, scan.position, back, memory,
                    shield_cfg, dt=scan.stamp - stamps[i - back]).command)
                times.shield_ms.append((time.perf_counter() - t4) * 1e3)
            if on_tick is not None:
                on_tick(i, scan, velocity)
    return times


def summarise(times: TickTimes, warmup: int) -> dict[str, float]:
    out: dict[str, float] = {}
    for name in TIMED:
        values = getattr(times, name)[warmup:]
        if not values:
            continue
        out[f"{name}_median"] = round(statistics.median(values), 4)
        out[f"{name}_p99"] = round(percentile(values, 99), 4)
    return out


REFERENCE_ROUNDS = 5  # alternating blocks per path when timing the torch reference too


def bench_perception(
    points: int, ticks: int, warmup: int, model: str | None, seed: int, reference: bool = False
) -> dict:
    """One JSON-able record of the onboard tick. ``reference`` also times the torch
    implementation of the per-point work, in rounds alternating with the default path so that
    drifting machine speed hits both alike, and reports the ratio of the medians."""
    policy, label = open_policy(model)
    goal = torch.tensor([30.0, 0.0, 1.5])
    shield_cfg = ShieldConfig(max_speed=policy.perception.max_speed)  # the node's default
    paths = (None, "torch") if reference else (None,)
    rounds = REFERENCE_ROUNDS if reference else 1
    times = {path: TickTimes() for path in paths}
    for r in range(rounds):
        for path in paths:
            scans = scan_sequence(points=points, seed=seed + r)
            block = run_ticks(policy, scans, ticks // rounds + warmup, goal, backend=path,
                              shield_cfg=shield_cfg)
            for name in TIMED:
                getattr(times[path], name).extend(getattr(block, name)[warmup:])
    out = {
        "benchmark": "perception",
        "points": points,
        "frames": policy.perception.history,
        "ticks": ticks,
        "threads": torch.get_num_threads(),
        "model": label,
        **summarise(times[None], 0),
    }
    if reference:
        torch_path = summarise(times["torch"], 0)
        out.update({f"torch_{k}": v for k, v in torch_path.items()})
        out["speedup_vs_torch"] = round(torch_path["total_ms_median"] / out["total_ms_median"], 3)
    return out

