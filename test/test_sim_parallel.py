"""ParallelNavEnv: the worker processes' step is the in-process NavEnv's, share by share."""

from __future__ import annotations

import dataclasses
import os
import signal

import numpy as np
import pytest
import torch

from dnav_ros.sim.config import load_scenario
from dnav_ros.sim.env import NavEnv
from dnav_ros.sim.parallel import ParallelNavEnv, default_workers, make_env
from dnav_ros.sim.rewards import TERMS


def _scenario():
    cfg = load_scenario("complex_dynamic")  # every obstacle kind, thrown balls included
    return dataclasses.replace(cfg, lidar=dataclasses.replace(cfg.lidar, n_rays=600))


def test_workers_step_exactly_as_their_shares_in_process() -> None:
    cfg = _scenario()
    shares = [(0, 4), (4, 7)]  # unequal: 7 envs over 2 workers
    with ParallelNavEnv(cfg, batch_size=7, seed=4, workers=2) as par:
        assert par.shares == shares
        local = [NavEnv(cfg, batch_size=hi - lo, seed=4, device="cpu", env_offset=lo)
                 for lo, hi in shares]
        first = par.reset()
        expect = [env.reset() for env in local]
        for got, *want in zip(first, *expect, strict=True):
            assert got.dtype == want[0].dtype and torch.equal(got, torch.cat(want))
        gen = torch.Generator().manual_seed(0)
        finished = 0
        for _ in range(150):
            action = torch.rand(7, 3, generator=gen) * 2 - 1
            action[:, 0] = action[:, 0].abs()
            got = par.step(action)
            want = [env.step(action[lo:hi]) for env, (lo, hi) in zip(local, shares, strict=True)]
            for field in ("reward", "done", "terminated", "truncated"):
                expected = torch.cat([getattr(w, field) for w in want])
                assert torch.equal(getattr(got, field), expected)
            for a, *b in zip(got.obs, *(w.obs for w in want), strict=True):
                assert torch.equal(a, torch.cat(b))
            assert list(got.terms) == list(want[0].terms) == list(TERMS)
            for name, value in got.terms.items():
                assert torch.equal(value, torch.cat([w.terms[name] for w in want]))
            ended = [(w.episodes, lo) for w, (lo, _) in zip(want, shares, strict=True)
                     if w.episodes]
            assert bool(got.episodes) == bool(ended)
            for key, value in got.episodes.items():
                parts = [e[key] + (lo if key == "env" else 0) for e, lo in ended]
                assert torch.equal(value, torch.cat(parts))
            finished += len(got.episodes.get("env", []))
        assert finished >= 3  # resets inside the workers were exercised


def test_shares_keep_the_whole_batchs_layouts_but_not_its_streams() -> None:
    cfg = _scenario()
    whole = NavEnv(cfg, batch_size=4, seed=9, device="cpu")
    head = NavEnv(cfg, batch_size=2, seed=9, device="cpu", env_offset=0)
    tail = NavEnv(cfg, batch_size=2, seed=9, device="cpu", env_offset=2)
    for env in (whole, head, tail):
        env.reset()
    for a, b, c in zip(whole.world.arrays(), head.world.arrays(), tail.world.arrays(), strict=True):
        assert np.array_equal(a, np.concatenate((b, c)))
    assert np.array_equal(whole.world.start, np.concatenate((head.world.start, tail.world.start)))
    # Offset 0 keeps the whole batch's streams; another share seeds its own.
    assert head.gen.initial_seed() == whole.gen.initial_seed() == head.lidar.seed == 9
    assert tail.gen.initial_seed() == tail.lidar.seed != 9
    seeds = [env.world.rng.bit_generator.seed_seq.entropy for env in (whole, head, tail)]
    assert seeds[0] == seeds[1] != seeds[2]


def _fail(env: NavEnv, message: str) -> None:
    raise ValueError(message)


def test_a_worker_error_is_raised_with_its_traceback_and_closes_the_pool() -> None:
    par = ParallelNavEnv(_scenario(), batch_size=2, seed=0, workers=2)
    with pytest.raises(RuntimeError, match=r"envs 0\.\.0") as info:
        par.call(_fail, "no such thing")
    assert "ValueError: no such thing" in str(info.value)
    with pytest.raises(RuntimeError, match="closed"):
        par.reset()
    assert not any(p.is_alive() for p in par._procs)


def test_a_dead_worker_is_reported_and_the_pool_closed() -> None:
    par = ParallelNavEnv(_scenario(), batch_size=4, seed=0, workers=2)
    par.reset()
    os.kill(par._procs[1].pid, signal.SIGKILL)
    par._procs[1].join()
    with pytest.raises(RuntimeError, match=r"envs 2\.\.3:\nthe worker process died"):
        par.step(torch.zeros(4, 3))
    with pytest.raises(RuntimeError, match="closed"):
        par.step(torch.zeros(4, 3))
    assert not any(p.is_alive() for p in par._procs)


def test_default_workers_and_make_env() -> None:
    assert default_workers(16, "cpu") == 1  # too few envs to share
    assert default_workers(4096, "meta") == 1  # not the CPU: one NavEnv on the device
    assert 1 <= default_workers(4096, "cpu") <= len(os.sched_getaffinity(0))
    assert isinstance(make_env(_scenario(), batch_size=2, device="cpu", workers=1), NavEnv)
    with pytest.raises(ValueError, match=r"1\.\.batch_size"):
        ParallelNavEnv(_scenario(), batch_size=2, workers=3)
