"""Time the safety shield on LiDAR-like scans of 20,000 points (not a test: run it directly).

    .venv/bin/python test/shield_timing.py [--calls 1000]

Each scan casts random rays over the Mid-360's field of view (360 deg x [-7, 52] deg) against
boxes and a floor, from the UAV and, for the previous frame, from 0.3 m behind it with other
rays (3 m/s over the 0.1 s between scans). Cases: clutter with a free command (the usual tick),
clutter with a command into a box (the shield adjusts it), and the worst case for the point
passes, a wall 1.2 m ahead filling the forward half of the scan, with and without the previous
frame. Prints the median and p99 of one call (wall and thread CPU time), single-threaded, as
JSON lines.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the source tree, not an install
from dnav_ros.navigator.shield import shield


def boxes_hit(origins: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Range along each ray [R] to the nearest of the boxes [B,3] (slab test), inf for none."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs[:, None, :]
        t0 = (lo[None] - origins[:, None]) * inv
        t1 = (hi[None] - origins[:, None]) * inv
    near = np.nanmax(np.minimum(t0, t1), axis=2)
    far = np.nanmin(np.maximum(t0, t1), axis=2)
    hit = (far >= np.maximum(near, 0.0)) & (near > 0.1)
    return np.where(hit, near, np.inf).min(axis=1)


def scan(lo: np.ndarray, hi: np.ndarray, eye: np.ndarray, rng: np.random.Generator,
         n: int = 20_000, floor: float = -1.5, max_range: float = 10.0) -> np.ndarray:
    """n returns [n,3] relative to ``eye`` from random rays over the Mid-360's FOV."""
    out = []
    while sum(len(o) for o in out) < n:
        k = 8192
        azimuth = rng.uniform(0.0, 2.0 * math.pi, k)
        bottom, top = math.sin(math.radians(-7.0)), math.sin(math.radians(52.0))
        elevation = np.arcsin(rng.uniform(bottom, top, k))  # uniform over the solid angle
        dirs = np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                         np.sin(elevation)], 1)
        origins = np.broadcast_to(eye, dirs.shape)
        r = boxes_hit(origins, dirs, lo, hi)
        with np.errstate(divide="ignore"):
            ground = np.where(dirs[:, 2] < 0, (floor - eye[2]) / dirs[:, 2], np.inf)
        r = np.minimum(r, ground)
        keep = r < max_range
        out.append(dirs[keep] * r[keep, None])
    return np.concatenate(out)[:n].astype(np.float32)


def clutter(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """30 tall boxes 1.5-9 m around, none within 1 m of the +x axis (a free corridor)."""
    lo, hi = [], []
    while len(lo) < 30:
        c = rng.uniform(-9, 9, 2)
        w = rng.uniform(0.2, 0.55)
        if not 1.5 < np.linalg.norm(c) < 9 or (c[0] > 0 and abs(c[1]) < 1.0 + w):
            continue
        lo.append([c[0] - w, c[1] - w, -1.5])
        hi.append([c[0] + w, c[1] + w, 3.0])
    return np.array(lo), np.array(hi)


def measure(calls: int, args: tuple, kwargs: dict) -> dict:
    result = shield(*args, **kwargs)  # compiled (or loaded from numba's cache) before timing
    wall, cpu = np.empty(calls), np.empty(calls)
    for i in range(calls):
        start, start_cpu = time.perf_counter(), time.thread_time()
        shield(*args, **kwargs)
        wall[i], cpu[i] = time.perf_counter() - start, time.thread_time() - start_cpu
    # Wall time is what a tick waits; the thread's CPU time leaves out the time the scheduler
    # gave the core to other processes (on a shared machine, what sets the p99).
    ms = {f"{kind}_{name}_ms": round(float(np.percentile(times, q)) * 1e3, 3)
          for kind, times in (("wall", wall), ("cpu", cpu)) for name, q in (("median", 50),
                                                                             ("p99", 99))}
    return {**ms, "calls": calls, "reason": result.info.reason,
            "points_used": result.info.points, "moving": result.info.moving}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=1000)
    calls = parser.parse_args().calls
    numba.set_num_threads(1)
    rng = np.random.default_rng(0)
    here, before = np.array([0.0, 0.0, 0.0]), np.array([-0.3, 0.0, 0.0])
    velocity = np.array([3.0, 0.0, 0.0])
    lo, hi = clutter(rng)
    box = (np.array([[1.3, -0.3, -1.5]]), np.array([[1.9, 0.3, 3.0]]))  # in the way
    wall = (np.array([[1.2, -20.0, -1.5]]), np.array([[1.4, 20.0, 20.0]]))
    scenes = {
        "clutter, free command": ((lo, hi), [3.0, 0.0, 0.0]),
        "clutter, command into a box": ((np.vstack([lo, box[0]]), np.vstack([hi, box[1]])),
                                        [3.0, 0.0, 0.0]),
        "wall 1.2 m ahead, command into it": (wall, [3.0, 0.0, 0.0]),
    }
    for name, ((blo, bhi), command) in scenes.items():
        now, then = scan(blo, bhi, here, rng), scan(blo, bhi, before, rng)
        within = int((np.linalg.norm(now, axis=1) < 4.0).sum())
        for previous in (False, True):
            extra = {"previous": then, "offset": before - here, "dt": 0.1} if previous else {}
            row = {"case": name, "previous": previous, "points": len(now), "within_4m": within,
                   **measure(calls, (command, velocity, now), extra)}
            print(json.dumps(row))


if __name__ == "__main__":
    main()
