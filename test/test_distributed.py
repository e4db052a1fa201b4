"""Training on two CPU ranks (gloo over 127.0.0.1), as torchrun starts them: identical weights
after a DAgger and a PPO update, a 2-rank DAgger step equal to one step on the union of the
ranks' minibatches, a 2-rank checkpoint resumed on two ranks and on one, a rank that dies or is
stopped. No real training: a few steps of a few envs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from dnav_ros.train import distributed

REPO = Path(__file__).resolve().parents[1]
WORKER = Path(__file__).with_name("distributed_worker.py")
# A tiny DAgger run: 4 envs per rank, a fit every 2 steps on minibatches of 16 labels.
TINY = ["--stage", "imitate", "--scenario", "simple_dynamic", "--envs", "4", "--rollouts", "2",
        "--mini-batches", "2", "--dagger-batch", "16", "--dagger-buffer", "2000",
        "--threads", "1", "--no-compile", "--log-seconds", "0"]


def launch(argv: list[str], world: int) -> list[subprocess.Popen]:
    return distributed.launch_local(argv, world, cwd=REPO, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True,
                                    env={"PYTHONPATH": str(REPO)})


def finish(procs: list[subprocess.Popen], timeout: float = 240.0) -> list[str]:
    """Every rank's output, each having exited 0 (the others killed if one did not)."""
    outputs = []
    try:
        for proc in procs:
            out, _ = proc.communicate(timeout=timeout)
            assert proc.returncode == 0, out[-3000:]
            outputs.append(out)
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()
    return outputs


def train(run: Path, world: int, *extra: str) -> list[str]:
    return finish(launch(["-m", "dnav_ros.cli", "train", "--run", str(run), *TINY, *extra],
                         world))


def test_a_dagger_step_on_two_ranks_is_one_step_on_the_union_of_their_minibatches(tmp_path):
    finish(launch([str(WORKER), "fit", str(tmp_path)], 2))
    finish(launch([str(WORKER), "fit", str(tmp_path), "--union"], 1))
    ranks = [torch.load(tmp_path / f"fit_rank{r}.pt") for r in (0, 1)]
    union = torch.load(tmp_path / "fit_rank0_union.pt")
    for name, value in ranks[0]["after"].items():
        assert torch.equal(value, ranks[1]["after"][name]), name  # bit-identical ranks
        torch.testing.assert_close(value, union["after"][name], rtol=0, atol=1e-5)
    # The broadcast made differently seeded networks alike, and the step changed them.
    assert all(torch.equal(v, union["before"][k]) for k, v in ranks[1]["before"].items())
    assert any(not torch.equal(v, ranks[0]["before"][k]) for k, v in ranks[0]["after"].items())
    assert ranks[0]["loss"] == ranks[1]["loss"] == pytest.approx(union["loss"], rel=1e-5)


def test_two_ppo_ranks_hold_the_same_weights_after_an_update(tmp_path):
    finish(launch([str(WORKER), "ppo", str(tmp_path)], 2))
    ranks = [torch.load(tmp_path / f"ppo_rank{r}.pt") for r in (0, 1)]
    changed = 0
    for name, value in ranks[0]["after"].items():
        assert torch.equal(value, ranks[1]["after"][name]), name
        changed += not torch.equal(value, ranks[0]["before"][name])
    assert changed > 0  # it trained
    # The value standardiser learned from both ranks' returns, alike on both.
    scalers = [r["value_scaler"] for r in ranks]
    assert scalers[0]["current_count"] > 1.0
    for name, value in scalers[0].items():
        assert torch.equal(value, scalers[1][name]), name
    # Rank 0 alone writes: one TensorBoard file, one progress log.
    assert len(list((tmp_path / "run").glob("events.out.tfevents.*"))) == 1


def test_the_ranks_pooled_moments_are_the_moments_of_the_union_of_their_batches():
    """What RankScaler all-reduces: each rank's (count, mean, unbiased variance) as sums; their
    total gives the union's statistics, and one rank's its own."""
    gen = torch.Generator().manual_seed(4)
    parts = [torch.randn(n, 2, generator=gen) * 3 + 1 for n in (5, 11)]
    sums = sum(distributed.moment_sums(p.mean(0), p.var(0), p.shape[0]) for p in parts)
    mean, var, count = distributed.pooled_moments(sums)
    union = torch.cat(parts).double()
    assert count == 16
    torch.testing.assert_close(mean, union.mean(0))
    torch.testing.assert_close(var, union.var(0))
    alone = distributed.pooled_moments(distributed.moment_sums(parts[0].mean(0),
                                                               parts[0].var(0), 5))
    torch.testing.assert_close(alone[1], parts[0].double().var(0))


def test_a_two_rank_checkpoint_resumes_on_two_ranks_and_on_one(tmp_path):
    from dnav_ros.policy.export import checkpoint_extra

    run = tmp_path / "run"
    out = train(run, 2, "--timesteps", "4")
    assert "4 envs on each of 2 ranks" in out[0] and "[dnav train]" not in out[1]
    extra = checkpoint_extra(run / "checkpoint.pt")
    assert (extra["step"], extra["labels"]) == (4, 4 * 4 * 2)  # both ranks' labels
    train(run, 2, "--resume", "--timesteps", "6")
    extra = checkpoint_extra(run / "checkpoint.pt")
    assert (extra["step"], extra["labels"]) == (6, 6 * 4 * 2)
    train(run, 1, "--resume", "--timesteps", "8")
    extra = checkpoint_extra(run / "checkpoint.pt")
    assert (extra["step"], extra["labels"]) == (8, 6 * 4 * 2 + 2 * 4)


def _wait_for_steps(proc: subprocess.Popen, lines: list[str], steps: int, limit: float) -> None:
    """Read rank 0's output until it has logged ``steps`` steps."""
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        if line.startswith("[dnav train] step") and int(line.split()[3]) >= steps:
            return
    raise AssertionError("".join(lines)[-3000:])


@pytest.mark.parametrize("how", ["killed", "stopped"])
def test_a_rank_that_dies_or_is_stopped_ends_every_rank(tmp_path, how):
    """Killed (SIGKILL on rank 1): rank 0 exits at once with an error that says so, and its
    checkpoint is still written. Stopped (SIGTERM on rank 1 only): every rank stops at one step
    and exits cleanly, rank 0 having checkpointed."""
    run = tmp_path / "run"
    procs = launch(["-m", "dnav_ros.cli", "train", "--run", str(run), *TINY,
                    "--timesteps", "100000"], 2)
    lines: list[str] = []
    try:
        _wait_for_steps(procs[0], lines, 3, limit=180.0)
        procs[1].send_signal(signal.SIGKILL if how == "killed" else signal.SIGTERM)
        started = time.monotonic()
        out, _ = procs[0].communicate(timeout=60.0)
        took = time.monotonic() - started
        other, _ = procs[1].communicate(timeout=60.0)
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()
    out = "".join(lines) + out
    # Both ranks' last words, so that a failure says what the other one did.
    both = f"rank 0 ({procs[0].returncode}):\n{out[-3000:]}\nrank 1 ({procs[1].returncode}):\n" \
           f"{other[-3000:]}"
    assert took < 30.0, both  # bounded, far below the collectives' 300 s timeout
    from dnav_ros.policy.export import checkpoint_extra

    assert checkpoint_extra(run / "checkpoint.pt")["step"] >= 3
    if how == "killed":
        assert procs[0].returncode == 1, both
        assert "rank 0 of 2: the ranks lost each other" in out, both
    else:
        assert procs[0].returncode == 0 and procs[1].returncode == 0, both
        assert "stopped (a signal on another rank)" in out, both


def test_the_benchmark_refuses_to_train_under_torchrun():
    """`dnav benchmark --train` trains in-process: under torchrun every rank would train and
    write the same stages, so it says what to use instead."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "WORLD_SIZE": "2", "RANK": "1",
           "LOCAL_RANK": "1"}
    out = subprocess.run([sys.executable, "-m", "dnav_ros.cli", "benchmark", "--train", "Top-1"],
                         env=env, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "dnav train under torchrun" in out.stderr, out.stderr
