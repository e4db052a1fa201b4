"""NavEnv's reset and step with its B environments split over worker processes.

A 256-env NavEnv step runs its ray casting and perception in compiled kernels on every core,
but about a third of it is Python and small tensor ops (resets, world motion, rewards, the
glue between kernels), during which the other cores idle, and the kernels' own parallel launches
cost their share too. Worker processes, each a NavEnv of its share of the envs on one thread,
overlap all of it (docs/simulator.md has the measurements).

The results travel through shared-memory tensors allocated here (observation, reward, done
flags, reward terms); a pipe per worker carries the commands and the few finished episodes.
A worker's envs keep their global indices (``NavEnv(env_offset=...)``), so every episode's world
layout is the one a single NavEnv of the same seed would lay out; the batches' other random
streams (vehicle randomisation, obstacle motion, LiDAR noise) are per worker, so a run is
reproducible for a given (seed, workers). CPU only: on CUDA a single NavEnv keeps its state on
the device.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import traceback
import weakref
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any
from unittest import mock

import numpy as np
import torch
import torch.multiprocessing as mp
from torch import Tensor

from dnav_ros.perception import Observation, PerceptionConfig
from dnav_ros.perception.observation import observation_shapes
from dnav_ros.sim.config import SimConfig
from dnav_ros.sim.env import NavEnv, StepResult, default_device
from dnav_ros.sim.rewards import TERMS

# Below this many envs per worker the pipes' round trip outweighs the overlap.
MIN_ENVS_PER_WORKER = 32


def default_workers(batch_size: int, device: torch.device | str | None = None) -> int:
    """Worker processes for a batch: one per CPU core this process may use, each with at least
    MIN_ENVS_PER_WORKER envs; 1 (a plain NavEnv, no workers) on CUDA."""
    device = torch.device(device) if device is not None else default_device()
    if device.type != "cpu":
        return 1
    return max(1, min(len(os.sched_getaffinity(0)), batch_size // MIN_ENVS_PER_WORKER))


def make_env(
    cfg: SimConfig | Sequence[SimConfig],
    perception: PerceptionConfig | None = None,
    batch_size: int = 1,
    seed: int = 0,
    device: torch.device | str | None = None,
    workers: int | None = None,
) -> NavEnv | ParallelNavEnv:
    """A NavEnv, or a ParallelNavEnv when ``workers`` (default: :func:`default_workers`) > 1.
    Several configurations (a scenario mixture) always get a ParallelNavEnv, one worker each."""
    device = torch.device(device) if device is not None else default_device()
    mixture = not isinstance(cfg, SimConfig)
    if mixture:
        if device.type != "cpu":
            raise ValueError("a scenario mixture simulates in CPU worker processes, one per "
                             "scenario; train it with device 'cpu'")
        workers = len(cfg)
    workers = default_workers(batch_size, device) if workers is None else workers
    if workers <= 1 and not mixture:
        return NavEnv(cfg, perception, batch_size, seed, device)
    if device.type != "cpu":
        raise ValueError("simulator workers run on the CPU; use workers=1 (or device='cpu')")
    return ParallelNavEnv(cfg, perception, batch_size, seed, workers)


# Observation field dtypes (observe's): float32 except the sample mask and the Top-K bin ids.
_DTYPES = Observation(*([torch.float32] * 7))._replace(point_mask=torch.bool, top_bins=torch.long)


def _observation_buffers(p: PerceptionConfig, b: int) -> Observation:
    return Observation(*(torch.zeros(b, *shape, dtype=dtype)
                         for shape, dtype in zip(observation_shapes(p), _DTYPES, strict=True)))


class _Shared:
    """The shared-memory tensors: actions in; observation, reward, flags, terms out."""

    def __init__(self, pcfg: PerceptionConfig, b: int) -> None:
        self.action = torch.zeros(b, 3).share_memory_()
        self.obs = Observation(*(x.share_memory_() for x in _observation_buffers(pcfg, b)))
        self.reward = torch.zeros(b).share_memory_()
        self.flags = torch.zeros(3, b, dtype=torch.bool).share_memory_()  # done, term., trunc.
        self.terms = torch.zeros(len(TERMS), b).share_memory_()

    def write(self, envs: slice, obs: Observation, result: StepResult | None = None) -> None:
        for buffer, value in zip(self.obs, obs, strict=True):
            buffer[envs] = value
        if result is not None:
            self.reward[envs] = result.reward
            for row, flag in enumerate((result.done, result.terminated, result.truncated)):
                self.flags[row, envs] = flag
            for row, name in enumerate(TERMS):
                self.terms[row, envs] = result.terms[name]


# One numba and one OpenMP thread in the worker processes: the variables are read when numba and
# torch load, before _serve runs (a numba pool of one thread launches no helper per kernel).
# patch.dict sets them for the spawns only and restores the parent's environment after.
_SINGLE_THREADED = dict.fromkeys(("NUMBA_NUM_THREADS", "OMP_NUM_THREADS"), "1")


# A worker's tensors never meet autograd (its results leave through shared memory), so it runs
# in inference mode: no version counters or view tracking, ~3 % of a step.
@torch.inference_mode()
def _serve(
    conn: Connection, cfg: SimConfig, pcfg: PerceptionConfig, seed: int, lo: int, hi: int,
    shared: _Shared,
) -> None:
    """A worker: NavEnv of envs lo..hi-1 on one thread, answering the parent's commands."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    torch.set_num_threads(1)
    envs = slice(lo, hi)
    try:
        env = NavEnv(cfg, pcfg, hi - lo, seed, device="cpu", env_offset=lo)
        conn.send(("ok", None))
    except Exception:
        conn.send(("error", traceback.format_exc()))
        return
    while True:
        try:
            command, arg = conn.recv()  # inside: a message that cannot be unpickled is reported
            if command == "close":
                conn.send(("ok", None))
                return
            if command == "reset":
                shared.write(envs, env.reset())
                reply: Any = None
            elif command == "step":
                result = env.step(shared.action[envs])
                shared.write(envs, result.obs, result)
                reply = {k: v.numpy() for k, v in result.episodes.items()}
                if reply:
                    reply["env"] = reply["env"] + lo
            else:  # "call"
                function, args = arg
                reply = function(env, *args)
            conn.send(("ok", reply))
        except EOFError:  # the parent is gone
            return
        except Exception:
            conn.send(("error", traceback.format_exc()))


def _shutdown(conns: list[Connection], procs: list[Any]) -> None:
    for conn in conns:
        with contextlib.suppress(OSError):  # a worker that died has closed its end
            conn.send(("close", None))
    for proc in procs:
        proc.join(timeout=5.0)
        if proc.is_alive():
            proc.terminate()
            proc.join()


class ParallelNavEnv:
    """NavEnv's ``reset``/``step`` (auto-reset, batched tensors) over B envs split into
    ``workers`` contiguous shares, each a NavEnv in its own process on one CPU thread.

    ``cfg`` may also be a sequence of configurations, a scenario mixture: one share (and
    worker) each, equal in size, on the same perception; ``self.cfg`` is then the first.

    Steps return copies, so results stay valid after the next step. No snapshot/restore and no
    access to the workers' state beyond :meth:`call`; ``close`` (or leaving a ``with`` block,
    or garbage collection) stops the workers.
    """

    def __init__(
        self,
        cfg: SimConfig | Sequence[SimConfig],
        perception: PerceptionConfig | None = None,
        batch_size: int = 1,
        seed: int = 0,
        workers: int = 2,
    ) -> None:
        mixture = not isinstance(cfg, SimConfig)
        configs = list(cfg) if mixture else [cfg] * workers
        if mixture and (not configs or len(configs) != workers or batch_size % workers):
            raise ValueError(f"a mixture of {len(configs)} scenarios needs as many workers "
                             f"(not {workers}) and a batch divisible by them (not {batch_size})")
        if not 1 <= workers <= batch_size:
            raise ValueError(f"workers must be in 1..batch_size ({batch_size}), not {workers}")
        self.cfg = configs[0]
        self.pcfg = perception or self.cfg.perception()
        for c in configs:
            c.check_perception(self.pcfg)
        self.batch_size = batch_size
        self.seed = seed
        self.device = torch.device("cpu")
        self.workers = workers
        self._shared = _Shared(self.pcfg, batch_size)
        bounds = np.linspace(0, batch_size, workers + 1).round().astype(int).tolist()
        self.shares = list(itertools.pairwise(bounds))
        # spawn, not fork: the parent's numba/OpenMP thread pools do not survive a fork.
        ctx = mp.get_context("spawn")
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        with mock.patch.dict(os.environ, _SINGLE_THREADED):
            for (lo, hi), share_cfg in zip(self.shares, configs, strict=True):
                parent, child = ctx.Pipe()
                proc = ctx.Process(
                    target=_serve, args=(child, share_cfg, self.pcfg, seed, lo, hi, self._shared),
                    name=f"dnav-sim-{lo}-{hi}", daemon=True,
                )
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
        self._close = weakref.finalize(self, _shutdown, self._conns, self._procs)
        try:
            self._gather()  # each worker has built its NavEnv (or reports why not)
        except BaseException:
            self.close()
            raise

    def _gather(self, on_reply: Callable[[int], None] | None = None) -> list[Any]:
        """The workers' replies in share order, taken as they arrive; ``on_reply(share)`` runs
        on each good one meanwhile (copying a share's results while the slower worker
        finishes)."""
        replies: list[Any] = [None] * len(self._conns)
        errors: dict[int, str] = {}
        waiting = {conn: share for share, conn in enumerate(self._conns)}
        while waiting:
            for conn in wait(list(waiting)):
                share = waiting.pop(conn)
                try:
                    status, replies[share] = conn.recv()
                except EOFError:
                    status, replies[share] = "error", "the worker process died"
                lo, hi = self.shares[share]
                if status == "error":
                    errors[share] = f"simulator worker for envs {lo}..{hi - 1}:\n{replies[share]}"
                elif on_reply is not None:
                    on_reply(share)
        if errors:
            raise RuntimeError("\n".join(errors[share] for share in sorted(errors)))
        return replies

    def _all(
        self, command: str, arg: Any = None, on_reply: Callable[[int], None] | None = None
    ) -> list[Any]:
        """Send ``command`` to every worker and collect the replies (see _gather). Any failure
        on the way (a worker's error or death, an interrupt while waiting) closes the pool:
        replies left unread would otherwise answer the next command."""
        if not self._close.alive:
            raise RuntimeError("ParallelNavEnv is closed")
        try:
            for (lo, hi), conn in zip(self.shares, self._conns, strict=True):
                try:
                    conn.send((command, arg))
                except OSError:  # its end of the pipe is gone with it
                    raise RuntimeError(
                        f"simulator worker for envs {lo}..{hi - 1}:\nthe worker process died"
                    ) from None
            return self._gather(on_reply)
        except BaseException:
            self.close()
            raise

    def _copied(
        self, command: str, sources: Sequence[Tensor], batch_axes: Sequence[int]
    ) -> tuple[list[Any], list[Tensor]]:
        """Run ``command`` and copy the shared ``sources`` out, each share's slice (along its
        batch axis) as soon as its worker replies, so results stay valid after the next step.
        numpy copies, on this thread: torch's clone of the larger results (0.3-0.7 MB at 256
        envs) runs on the OpenMP pool, whose threads sleep through the wait for the workers,
        and waking them cost 0.2-0.4 ms per tensor."""
        copies = [np.empty(x.shape, x.numpy().dtype) for x in sources]

        def copy_share(share: int) -> None:
            lo, hi = self.shares[share]
            for src, dst, axis in zip(sources, copies, batch_axes, strict=True):
                index = (slice(None),) * axis + (slice(lo, hi),)
                dst[index] = src.numpy()[index]

        replies = self._all(command, on_reply=copy_share)
        return replies, [torch.from_numpy(x) for x in copies]

    def reset(self) -> Observation:
        """Start a new episode in every env and return the first observation."""
        obs = self._shared.obs
        return Observation(*self._copied("reset", obs, [0] * len(obs))[1])

    def step(self, action: Tensor) -> StepResult:
        """NavEnv.step over all the shares at once."""
        shared = self._shared
        shared.action.copy_(action.detach())
        sources = (*shared.obs, shared.reward, shared.flags, shared.terms)
        replies, copies = self._copied("step", sources, [0] * (len(shared.obs) + 1) + [1, 1])
        *obs, reward, (done, terminated, truncated), terms = copies
        return StepResult(
            Observation(*obs),
            reward,
            done,
            terminated,
            truncated,
            dict(zip(TERMS, terms, strict=True)),
            _merge([e for e in replies if e]),
        )

    def call(self, function: Callable[..., Any], *args: Any) -> list[Any]:
        """``function(env, *args)`` in every worker at once (a module-level function, since it
        is pickled), with that worker's NavEnv; the results in share order. It runs in the
        worker's inference mode: tensors it creates cannot be used for autograd."""
        return self._all("call", (function, args))

    def close(self) -> None:
        self._close()

    def __enter__(self) -> ParallelNavEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _merge(parts: Sequence[dict[str, np.ndarray]]) -> dict[str, Tensor]:
    """The workers' finished episodes as one NavEnv-style dict, in env order."""
    if not parts:
        return {}
    return {k: torch.from_numpy(np.concatenate([p[k] for p in parts])) for k in parts[0]}
