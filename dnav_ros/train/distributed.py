"""Training on N ranks (``torchrun``): the process group, skrl's part of it, and the stop signal.

Each rank simulates its own worlds (seeds offset by its rank), collects its own samples or
labels, and averages its gradients with the others before every optimizer step, so every rank
holds the same weights; rank 0 alone writes logs, TensorBoard, checkpoints and exports.

skrl reads torchrun's variables when it is imported and, with ``WORLD_SIZE`` > 1, opens the
process group itself with NCCL, which a CPU build of torch lacks. So this module imports skrl
first with ``WORLD_SIZE`` hidden from it (``dnav_ros.train`` imports this module before
anything imports skrl), :func:`init` opens the group with the backend the device needs (gloo on
CPU, NCCL on CUDA), and then tells skrl's configuration the ranks. skrl then does what it does
distributed -- its PPO broadcasts the initial parameters, all-reduces the gradients and the KL
of its learning-rate schedule, and rank > 0 writes no TensorBoard -- and the DAgger learner
reduces its own gradients (:func:`reduce_gradients`).
"""

from __future__ import annotations

import datetime
import os
import socket
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist

_HIDDEN = ("WORLD_SIZE", "RANK", "LOCAL_RANK")


def _import_skrl_undistributed() -> None:
    saved = {name: os.environ.pop(name) for name in _HIDDEN if name in os.environ}
    try:
        import skrl  # noqa: F401  (its configuration is read once, at this import)
    finally:
        os.environ.update(saved)


_import_skrl_undistributed()

from skrl.resources.preprocessors.torch import RunningStandardScaler  # noqa: E402  (after it)


@dataclass(frozen=True)
class Ranks:
    """Where this process stands: its rank, its rank on this node, and how many there are."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def main(self) -> bool:
        """Rank 0: the one that writes."""
        return self.rank == 0


def from_environment() -> Ranks:
    """The ranks torchrun (or any launcher with its variables) gave this process."""
    return Ranks(int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0")),
                 int(os.environ.get("WORLD_SIZE", "1")))


def current() -> Ranks:
    """The ranks of the open process group, or a single process without one."""
    if not dist.is_available() or not dist.is_initialized():
        return Ranks()
    return Ranks(dist.get_rank(), from_environment().local_rank, dist.get_world_size())


def init(device: str | None = None, timeout_s: float = 300.0) -> Ranks:
    """Open the process group that torchrun's variables describe (nothing for one process):
    NCCL when this rank trains on CUDA, gloo otherwise, and point skrl at it. ``timeout_s``
    bounds how long a collective waits for a rank that stopped answering, so that the others
    end with an error instead of hanging. Returns this process's ranks."""
    ranks = from_environment()
    if not ranks.distributed or dist.is_initialized():
        return current() if ranks.distributed else ranks
    cuda = torch.cuda.is_available() and (device is None or str(device).startswith("cuda"))
    backend = "nccl" if cuda else "gloo"
    if cuda:
        torch.cuda.set_device(ranks.local_rank)
    dist.init_process_group(backend, rank=ranks.rank, world_size=ranks.world_size,
                            timeout=datetime.timedelta(seconds=timeout_s))
    from skrl import config as skrl_config

    # skrl exposes these read-only; they are what its own set-up would have stored.
    torch_cfg = skrl_config.torch
    torch_cfg._rank, torch_cfg._local_rank = ranks.rank, ranks.local_rank
    torch_cfg._world_size, torch_cfg._is_distributed = ranks.world_size, True
    return ranks


def close() -> None:
    """Leave the process group (every rank, at the end of a run)."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def reduce_gradients(parameters: list[torch.nn.Parameter]) -> None:
    """Sum the gradients of ``parameters`` over the ranks in one flat all-reduce (the loss is
    already divided by the whole batch's weight: :func:`global_sum`), so that every rank takes
    the step one process would on the union of the ranks' minibatches."""
    if not current().distributed:
        return
    grads = [p.grad for p in parameters if p.grad is not None]
    flat = torch.cat([g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    offset = 0
    for g in grads:
        g.copy_(flat[offset: offset + g.numel()].view_as(g))
        offset += g.numel()


def global_sum(value: torch.Tensor) -> torch.Tensor:
    """``value`` summed over the ranks (itself for one process); not part of the graph."""
    if not current().distributed:
        return value
    total = value.detach().clone()
    dist.all_reduce(total)
    return total


def moment_sums(mean: torch.Tensor, var: torch.Tensor, count: int) -> torch.Tensor:
    """A batch's statistics as sums that add over ranks: [n, n mean, sum of squares] (``var``
    unbiased, as ``torch.var`` gives it; float64)."""
    n = torch.tensor([float(count)], dtype=torch.float64, device=mean.device)
    mean, var = mean.double().reshape(-1), var.double().reshape(-1)
    return torch.cat((n, n * mean, (n - 1.0) * var + n * mean * mean))


def pooled_moments(sums: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
    """The (mean, unbiased variance, count) of the union of the batches whose
    :func:`moment_sums` add up to ``sums``."""
    k = (sums.shape[0] - 1) // 2
    n = sums[0]
    mean = sums[1: 1 + k] / n
    var = (sums[1 + k:] - n * mean * mean) / (n - 1.0).clamp(min=1.0)
    return mean, var, round(float(n))


class RankScaler(RunningStandardScaler):
    """skrl's running standardiser (PPO's value and privileged-state preprocessors) updated
    with the statistics of every rank's batch: ranks that start alike stay alike, as their
    weights do. skrl updates each rank's from its own samples only, so the ranks' value targets
    would drift apart while the averaged gradients kept their weights equal. One process:
    skrl's own update, unchanged."""

    def _parallel_variance(self, input_mean: torch.Tensor, input_var: torch.Tensor,
                           input_count: int) -> None:
        if current().distributed:
            shape = input_mean.shape
            mean, var, input_count = pooled_moments(
                global_sum(moment_sums(input_mean, input_var, input_count)))
            input_mean = mean.reshape(shape).to(input_mean.dtype)
            input_var = var.reshape(shape).to(input_var.dtype)
        super()._parallel_variance(input_mean, input_var, input_count)


def _flag_tensor(flag: bool) -> torch.Tensor:
    """A one-element tensor where the backend can reduce it (NCCL: on this rank's GPU)."""
    device = f"cuda:{torch.cuda.current_device()}" if dist.get_backend() == "nccl" else "cpu"
    return torch.tensor([1.0 if flag else 0.0], device=device)


def any_rank(flag: bool) -> bool:
    """Whether ``flag`` is set on any rank: every rank calls it at the same point of its loop
    (one tiny all-reduce), so a stop requested on one rank ends all of them at one step."""
    if not current().distributed:
        return flag
    value = _flag_tensor(flag)
    dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return bool(value.item() > 0.0)


def broadcast_flag(flag: bool) -> bool:
    """Rank 0's ``flag`` on every rank (a choice all ranks must make alike)."""
    if not current().distributed:
        return flag
    value = _flag_tensor(flag)
    dist.broadcast(value, 0)
    return bool(value.item() > 0.0)


def broadcast_module(module: torch.nn.Module) -> None:
    """Rank 0's parameters and buffers in ``module`` on every rank."""
    if not current().distributed:
        return
    for tensor in [*module.parameters(), *module.buffers()]:
        dist.broadcast(tensor.data, 0)


def launch_local(argv: Sequence[str], world: int, cwd: str | Path | None = None,
                 env: dict[str, str] | None = None, **popen: object) -> list[subprocess.Popen]:
    """``world`` ranks of ``python argv`` on this machine with the variables torchrun sets
    (and ``env``'s), meeting on 127.0.0.1 (gloo over the loopback only, a free port): what
    ``dnav bench train --ranks`` and the tests start, without torchrun's agent between."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    procs = []
    for rank in range(world):
        variables = {**os.environ, "OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo",
                     "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port), **(env or {})}
        if world > 1:
            variables.update(WORLD_SIZE=str(world), RANK=str(rank), LOCAL_RANK=str(rank))
        procs.append(subprocess.Popen([sys.executable, *argv], env=variables, cwd=cwd,
                                      **popen))
    return procs
