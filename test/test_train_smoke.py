"""A few PPO iterations on 4 envs: finite losses, a checkpoint that round-trips and exports."""

import json
import math

import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from dnav_ros.policy import load_checkpoint, load_policy
from dnav_ros.train.config import AGENT_STATE, CHECKPOINT, PROGRESS, TrainConfig
from dnav_ros.train.layout import ObservationLayout
from dnav_ros.train.trainer import (
    COMPILE_CHOICE,
    build,
    compile_network,
    time_update,
    train,
    training_scenario,
)


def test_layout_pack_unpack_round_trip():
    from dnav_ros.perception import PerceptionConfig
    from dnav_ros.policy.export import example_inputs

    cfg = PerceptionConfig()
    layout = ObservationLayout(cfg)
    depth, points, mask, state = example_inputs(cfg, batch=3)

    class Obs:  # the four fields pack() reads
        pass

    obs = Obs()
    obs.depth, obs.points, obs.point_mask, obs.state = depth, points, mask, state
    flat = layout.pack(obs)
    assert flat.shape == (3, layout.size)
    for a, b in zip(layout.unpack(flat), (depth, points, mask, state), strict=True):
        assert torch.equal(a, b)


def test_smoke_training_run(tmp_path):
    tcfg = TrainConfig(
        scenario="empty", envs=4, timesteps=48, rollouts=16, mini_batches=4, log_seconds=0.0,
        compile=False,
    )
    run = tmp_path / "run"
    checkpoint = train(tcfg, run)
    lines = [json.loads(x) for x in (run / PROGRESS).read_text().splitlines()]
    assert lines and lines[-1]["step"] == 48
    assert (run / AGENT_STATE).exists()

    network, pcfg, ncfg, extra = load_checkpoint(checkpoint)
    assert extra["step"] == 48 and extra["train"]["envs"] == 4
    assert all(torch.isfinite(p).all() for p in network.parameters())
    # The update really ran: weights moved away from a fresh build with the same seed.
    agent, env, *_ = build(tcfg, tmp_path / "fresh")
    assert env._env.cfg == training_scenario(tcfg)  # roofs drawn in training
    fresh = agent.policy.network.state_dict()
    assert any(not torch.equal(v, fresh[k]) for k, v in network.state_dict().items())
    # ... and its losses, as logged to TensorBoard, are finite.
    events = EventAccumulator(str(run))
    events.Reload()
    loss_tags = [t for t in events.Tags()["scalars"] if t.startswith("Loss")]
    assert {"Loss / Policy loss", "Loss / Value loss"} <= set(loss_tags)
    values = [e.value for tag in loss_tags for e in events.Scalars(tag)]
    assert values and all(math.isfinite(v) for v in values)

    # Resume continues from the saved step, then the result exports and loads.
    tcfg2 = TrainConfig(
        scenario="empty", envs=4, timesteps=64, rollouts=16, mini_batches=4, log_seconds=0.0,
        compile=False,
    )
    train(tcfg2, run, resume=True)
    _, _, _, extra = load_checkpoint(run / CHECKPOINT)
    assert extra["step"] == 64

    from dnav_ros.policy import export_policy

    export_policy(network, pcfg, ncfg, tmp_path / "m.pt", onnx=False)
    assert load_policy(tmp_path / "m.pt", pcfg).module is not None


def test_training_with_simulator_workers(tmp_path, monkeypatch):
    from dnav_ros.sim.parallel import ParallelNavEnv
    from dnav_ros.train import trainer

    built = []

    def make_env(*args, **kwargs):
        built.append(trainer_make_env(*args, **kwargs))
        return built[-1]

    trainer_make_env = trainer.make_env
    monkeypatch.setattr(trainer, "make_env", make_env)
    tcfg = TrainConfig(scenario="empty", envs=4, timesteps=16, rollouts=16, mini_batches=4,
                       log_seconds=0.0, sim_workers=2, compile=False)
    _, _, _, extra = load_checkpoint(train(tcfg, tmp_path / "run"))
    assert extra["step"] == 16 and extra["train"]["sim_workers"] == 2
    (env,) = built
    assert isinstance(env, ParallelNavEnv) and env.workers == 2
    assert not any(p.is_alive() for p in env._procs)  # train() stopped its workers


def test_ppo_on_a_scenario_mixture_gives_each_scenario_a_worker(tmp_path, monkeypatch):
    """Two scenarios of 4 envs each (6- and 10-step horizons): one worker per scenario, whatever
    sim_workers says, each flying its own scenario."""
    from dnav_ros.sim.parallel import ParallelNavEnv
    from dnav_ros.train import trainer

    names = []
    for name, horizon in (("short", 6), ("long", 10)):
        (tmp_path / f"{name}.yaml").write_text(
            f"name: {name}\nhorizon: {horizon}\nworld:\n  n_static: 0\n")
        names.append(str(tmp_path / f"{name}.yaml"))
    built = []
    trainer_make_env = trainer.make_env
    monkeypatch.setattr(trainer, "make_env",
                        lambda *a, **k: built.append(trainer_make_env(*a, **k)) or built[-1])
    tcfg = TrainConfig(scenario=",".join(names), envs=8, timesteps=20, rollouts=10,
                       mini_batches=4, log_seconds=0.0, compile=False, sim_workers=3)
    _, _, _, extra = load_checkpoint(train(tcfg, tmp_path / "run"))
    (env,) = built
    assert isinstance(env, ParallelNavEnv) and env.workers == 2 and env.shares == [(0, 4), (4, 8)]
    # Each share ended episodes at its own horizon: 4 x 3 short ones and 4 x 2 long ones.
    assert extra["episodes"] == 4 * (20 // 6) + 4 * (20 // 10)


def test_resume_keeps_the_runs_own_settings(tmp_path):
    """`dnav train --run R --resume` continues R to the length (and stage) it was started
    with; flags given with it still win."""
    from dnav_ros.cli import build_parser
    from dnav_ros.config import to_dict
    from dnav_ros.train.cli import train_config

    started = TrainConfig(stage="mission", envs=8, timesteps=100_000, learning_rate=2e-4)
    (tmp_path / "train_config.json").write_text(json.dumps(to_dict(started)))
    parser = build_parser()
    resumed = train_config(parser.parse_args(["train", "--run", str(tmp_path), "--resume"]))
    assert resumed == started
    overridden = train_config(parser.parse_args(
        ["train", "--run", str(tmp_path), "--resume", "--timesteps", "200000"]))
    assert overridden.timesteps == 200_000 and overridden.stage == "mission"
    fresh = train_config(parser.parse_args(["train", "--run", str(tmp_path)]))
    assert fresh == TrainConfig()  # without --resume the run's file is not read


def test_kill_saves_a_resumable_checkpoint(tmp_path):
    """A run started in the background (SIGINT ignored, as `nohup ... &` leaves it) and
    stopped with `kill` (SIGTERM) checkpoints the step it reached and exits cleanly."""
    import os
    import signal
    import subprocess
    import sys

    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "dnav_ros.cli", "train", "--run", str(run), "--scenario",
           "empty", "--envs", "4", "--timesteps", "100000", "--rollouts", "16",
           "--mini-batches", "4", "--log-seconds", "0", "--no-compile"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        for _line in proc.stdout:  # until two progress records: training is under way
            if (run / PROGRESS).exists() and len((run / PROGRESS).read_text().splitlines()) >= 2:
                break
        proc.send_signal(signal.SIGINT)  # ignored, as in a background job
        os.kill(proc.pid, signal.SIGTERM)
        out, _ = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, out
    assert "continue with --resume" in out
    _, _, _, extra = load_checkpoint(run / CHECKPOINT)
    assert 0 < extra["step"] < 100000
    assert (run / AGENT_STATE).exists()


def test_training_draws_roofs_that_the_evaluation_presets_lack():
    """The presets are roofless (evaluation flies them as they are); training lays a roof over
    ceiling_probability of its episodes, so that low indoor halls still work."""
    from dataclasses import replace

    from dnav_ros.sim.config import load_scenario

    base = load_scenario("medium_dynamic")
    assert base.world.ceiling_probability == 0.0
    assert TrainConfig().ceiling_probability == 0.3
    assert training_scenario(TrainConfig()) == replace(
        base, world=replace(base.world, ceiling_probability=0.3))
    ring = load_scenario("ring_crossing")
    mission = training_scenario(TrainConfig(stage="mission", ceiling_probability=0.5))
    assert mission.way_goal and mission.reward.crossing
    assert mission.world == replace(ring.world, ceiling_probability=0.5)
    with pytest.raises(ValueError, match="ceiling"):
        training_scenario(TrainConfig(ceiling_probability=2.0))
    # Table II's ablation switches turn the mission stage's parts off, one at a time, and
    # cannot turn on what a scenario lacks.
    no_way_goal = training_scenario(TrainConfig(stage="mission", way_goal=False))
    assert not no_way_goal.way_goal and no_way_goal.reward.crossing
    no_cross = training_scenario(TrainConfig(stage="mission", cross_reward=False))
    assert no_cross.way_goal and not no_cross.reward.crossing
    assert no_cross.reward == replace(ring.reward, crossing=False)
    plain = training_scenario(TrainConfig(way_goal=True, cross_reward=True))
    assert not plain.way_goal and not plain.reward.crossing


def test_success_pays_the_learner_the_value_of_holding_at_the_goal():
    """A success ends the simulated episode (a terminal); the learner's reward for that step
    adds gamma (1 + R_g) / (1 - gamma), what eq. 13 would pay for staying at the goal. Other
    envs' rewards, the simulator's own reward and its logged terms are untouched."""
    from dnav_ros.sim.config import load_scenario
    from dnav_ros.sim.env import NavEnv, toward_target
    from dnav_ros.train.skrl_adapter import SkrlNavEnv
    from dnav_ros.train.trainer import success_hold_value

    sim = load_scenario("empty")
    value = success_hold_value(TrainConfig(), sim)
    assert value == pytest.approx(0.99 * (1.0 + sim.reward.goal) / 0.01)
    env = SkrlNavEnv(NavEnv(sim, batch_size=2, seed=3), success_value=value)
    env.reset()
    for _ in range(1500):
        result = env._env.step(toward_target(env._env))
        if result.episodes:
            break
    arrived = result.episodes["env"][result.episodes["success"]]
    assert len(arrived) >= 1 and bool(result.terminated[arrived].all())
    learned = env.learning_reward(result)
    np.testing.assert_allclose(learned[arrived], result.reward[arrived] + value, rtol=1e-6)
    others = torch.ones(2, dtype=torch.bool)
    others[arrived] = False
    assert torch.equal(learned[others], result.reward[others])
    assert torch.equal(SkrlNavEnv(env._env).learning_reward(result), result.reward)  # off


def test_boolean_train_flags_parse():
    import argparse

    from dnav_ros.train import cli

    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(), argparse.ArgumentParser().add_subparsers())
    args = parser.parse_args(["train", "--run", "r", "--no-success-hold"])
    assert cli.train_config(args).success_hold is False
    args = parser.parse_args(["train", "--run", "r"])
    assert cli.train_config(args).success_hold is True


def test_critic_warmup_moves_only_the_critic_then_everything(tmp_path):
    """A warm start from DAgger: the first updates train the critic head on frozen features,
    the actor untouched and the learning rate held; after the warm-up all of it learns."""
    init = tmp_path / "init.pt"
    agent, _, _, pcfg, ncfg = build(TrainConfig(scenario="empty", envs=4, compile=False),
                                    tmp_path / "build")
    from dnav_ros.policy.export import save_checkpoint

    network = agent.policy.network
    save_checkpoint(init, network, pcfg, ncfg)
    start = {k: v.clone() for k, v in network.state_dict().items()}
    tcfg = TrainConfig(scenario="empty", envs=4, timesteps=32, rollouts=16, mini_batches=4,
                       log_seconds=0.0, critic_warmup_steps=32, learning_rate=1e-3,
                       compile=False, exploration_std=0.15)
    warm, _, _, extra = load_checkpoint(train(tcfg, tmp_path / "run", init=init))
    assert extra["init"] == str(init)
    # The exploration noise starts where TrainConfig.exploration_std puts it (frozen with the
    # actor during the warm-up), not at the init's.
    assert torch.allclose(warm.log_std, torch.full((3,), math.log(0.15)))
    assert not torch.allclose(start["log_std"], warm.log_std)
    moved = {k for k, v in warm.state_dict().items()
             if not torch.equal(v, start[k]) and k != "log_std"}
    assert moved and all(k.startswith("critic.") for k in moved)
    lr = [json.loads(x)["lr"] for x in (tmp_path / "run" / PROGRESS).read_text().splitlines()]
    assert lr[-1] == pytest.approx(1e-3)
    tcfg = TrainConfig(scenario="empty", envs=4, timesteps=64, rollouts=16, mini_batches=4,
                       log_seconds=0.0, critic_warmup_steps=32, learning_rate=1e-3,
                       compile=False)
    after, _, _, extra = load_checkpoint(train(tcfg, tmp_path / "run", resume=True))
    assert extra["init"] == str(init)  # kept through the resume
    assert not torch.equal(after.actor.weight, start["actor.weight"])


def test_the_compiled_network_computes_what_the_eager_one_does(monkeypatch, capsys):
    """TrainConfig.compile: the same outputs and gradients on real observations, the same
    state_dict keys (checkpoints unchanged); without a C++ compiler it stays eager."""
    import copy
    import shutil

    from dnav_ros.perception import PerceptionConfig
    from dnav_ros.policy.config import NetworkConfig
    from dnav_ros.policy.network import DNavNetwork
    from dnav_ros.sim.config import load_scenario
    from dnav_ros.sim.env import NavEnv

    pcfg = PerceptionConfig()
    env = NavEnv(load_scenario("medium_dynamic"), pcfg, batch_size=8, seed=5, device="cpu")
    obs = env.reset()
    for _ in range(12):
        obs = env.step(torch.zeros(8, 3)).obs
    inputs = (obs.depth, obs.points, obs.point_mask, obs.state)
    torch.manual_seed(0)
    eager = DNavNetwork(pcfg, NetworkConfig())
    compiled = copy.deepcopy(eager)
    # The check's timings injected (compiled faster), so the compilation below is this test's.
    faster = compile_network(compiled, True, inputs,
                             timer=lambda module, _inputs: 1.0 if module is compiled else 0.5)
    assert faster.compiled and not compile_network(eager, False, inputs).compiled
    grads = []
    for network in (eager, compiled):
        mean, value = network(*inputs)
        (mean.square().sum() + value.sum()).backward()
        grads.append({k: p.grad.clone() for k, p in network.named_parameters()
                      if p.grad is not None})  # log_std: the Gaussian's, not the forward's
        if network is eager:
            reference = mean.detach(), value.detach()
    torch.testing.assert_close(mean.detach(), reference[0], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(value.detach(), reference[1], rtol=1e-4, atol=1e-5)
    assert compiled.state_dict().keys() == eager.state_dict().keys()
    assert grads[0].keys() == grads[1].keys() and len(grads[0]) > 20
    for name, grad in grads[0].items():
        torch.testing.assert_close(grads[1][name], grad, rtol=1e-3, atol=1e-5)
    monkeypatch.setattr(shutil, "which", lambda _name: None)
    assert not compile_network(DNavNetwork(pcfg, NetworkConfig()), True, inputs).compiled
    assert "no C++ compiler" in capsys.readouterr().out


class _Tiny(torch.nn.Module):
    """Two outputs like DNavNetwork's; records whether dynamo traced each call."""

    def __init__(self) -> None:
        super().__init__()
        self.layer = torch.nn.Linear(4, 2)
        self.traced: list[bool] = []

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        self.traced.append(torch.compiler.is_compiling())
        y = self.layer(x)
        return y.tanh(), y


@pytest.mark.parametrize("eager_s, compiled_s, kept", [
    (1.0, 2.0, False),  # compiled slower: eager
    (1.0, 0.97, False),  # within COMPILE_MARGIN: eager
    (1.0, 0.5, True),  # clearly faster: compiled
])
def test_compilation_is_kept_only_when_it_times_faster(tmp_path, capsys, eager_s, compiled_s,
                                                       kept):
    """TrainConfig.compile: the start-up check times the update both ways (timings injected;
    the compiled path is never run here) and keeps the faster, logged in one line and recorded
    in the run directory."""
    network, inputs = _Tiny(), (torch.ones(8, 4),)
    choice = compile_network(network, True, inputs, record=tmp_path / "run" / COMPILE_CHOICE,
                             timer=lambda module, _x: eager_s if module is network else compiled_s)
    assert choice.compiled is kept
    assert (choice.eager_ms, choice.compiled_ms) == pytest.approx((1e3 * eager_s, 1e3 * compiled_s))
    log = [line for line in capsys.readouterr().out.splitlines() if "torch.compile" in line]
    assert len(log) == 1 and f"{'compiled' if kept else 'eager'} network kept" in log[0]
    assert json.loads((tmp_path / "run" / COMPILE_CHOICE).read_text())["compiled"] is kept
    assert list(network.state_dict()) == ["layer.weight", "layer.bias"]  # checkpoints unchanged
    if not kept:  # nothing left compiling: the network's calls are plain eager ones
        network(*inputs)
        assert network.traced == [False]


def test_the_compile_check_leaves_no_gradients_and_falls_back_on_failure(capsys):
    """The check's forward+backward passes (real ones for eager) leave no gradient behind for
    the first optimizer step; a compilation that raises keeps the network eager."""
    network, inputs = _Tiny(), (torch.ones(8, 4),)

    def timer(module: torch.nn.Module, x: tuple[torch.Tensor, ...]) -> float:
        if module is not network:
            raise RuntimeError("inductor failed\ndetails")
        return time_update(module, x)

    choice = compile_network(network, True, inputs, timer=timer)
    assert not choice.compiled and choice.why == "compilation failed: RuntimeError inductor failed"
    assert all(p.grad is None for p in network.parameters())
    assert "eager network kept, compilation failed" in capsys.readouterr().out
    assert time_update(network, inputs) > 0 and network.layer.weight.grad is not None
    assert network.traced == [False, False]
    assert not compile_network(network, False, inputs).compiled  # --no-compile: no check
    assert capsys.readouterr().out == ""
