"""One rank of test_distributed.py's runs (started with torchrun's variables, or alone): a
DAgger fit step or a PPO update on this rank's own data, then the weights it ends with.

    python distributed_worker.py fit OUT [--union]   # --union: one process, both ranks' data
    python distributed_worker.py ppo OUT
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

from dnav_ros.train import distributed

BATCH = 16  # labels per rank


def rank_batch(pcfg, rank: int) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
    """Rank ``rank``'s minibatch: the same on every run, different on every rank."""
    from dnav_ros.perception.observation import observation_shapes

    shapes, gen = observation_shapes(pcfg), torch.Generator().manual_seed(1000 + rank)
    depth, points, mask, state = (torch.rand(BATCH, *getattr(shapes, name), generator=gen)
                                  for name in ("depth", "points", "point_mask", "state"))
    labels = torch.rand(BATCH, 3, generator=gen) * 2 - 1
    weights = 1.0 + 4.0 * torch.rand(BATCH, generator=gen)  # unequal: the weighted mean
    return [depth, points, mask < 0.5, state], labels, weights


def fit(out: Path, union: bool) -> None:
    from dnav_ros.policy.config import NetworkConfig
    from dnav_ros.policy.network import DNavNetwork
    from dnav_ros.sim.config import load_scenario
    from dnav_ros.train.dagger import fit_step

    ranks = distributed.init("cpu")
    pcfg = load_scenario("simple_dynamic").perception()
    torch.manual_seed(ranks.rank)  # unlike on purpose: the broadcast makes them alike
    network = DNavNetwork(pcfg, NetworkConfig())
    distributed.broadcast_module(network)
    if union:
        torch.manual_seed(0)
        network = DNavNetwork(pcfg, NetworkConfig())
        parts = [rank_batch(pcfg, r) for r in (0, 1)]
        inputs = [torch.cat([p[0][i] for p in parts]) for i in range(4)]
        labels, weights = (torch.cat([p[k] for p in parts]) for k in (1, 2))
    else:
        inputs, labels, weights = rank_batch(pcfg, ranks.rank)
    optimizer = torch.optim.Adam(network.parameters(), lr=1e-3)
    before = {k: v.clone() for k, v in network.state_dict().items()}
    loss = fit_step(network, optimizer, inputs, labels, weights, grad_norm_clip=1.0)
    torch.save({"before": before, "after": network.state_dict(), "loss": loss},
               out / f"fit_rank{ranks.rank}{'_union' if union else ''}.pt")
    distributed.close()


def ppo(out: Path) -> None:
    from skrl.trainers.torch import SequentialTrainer

    from dnav_ros.train.config import TrainConfig
    from dnav_ros.train.trainer import build, set_threads

    ranks = distributed.init("cpu")
    set_threads(1)
    tcfg = TrainConfig(stage="base", scenario="simple_dynamic", envs=4, rollouts=4,
                       mini_batches=2, learning_epochs=1, timesteps=4, compile=False,
                       sim_workers=1)
    agent, env, trainer_cfg, pcfg, ncfg = build(tcfg, out / "run", device="cpu")
    before = {k: v.clone() for k, v in agent.policy.network.state_dict().items()}
    agent.setup_run(out / "run", tcfg, pcfg, ncfg, env, 0, None)
    try:
        SequentialTrainer(env=env, agents=agent, cfg=trainer_cfg).train()  # one update
    finally:
        env.close()
    torch.save({"before": before, "after": agent.policy.network.state_dict(),
                "value_scaler": agent._value_preprocessor.state_dict()},
               out / f"ppo_rank{ranks.rank}.pt")
    distributed.close()


if __name__ == "__main__":
    mode, folder = sys.argv[1], Path(sys.argv[2])
    if mode == "fit":
        fit(folder, "--union" in sys.argv)
    else:
        ppo(folder)
