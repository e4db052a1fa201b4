"""DAgger (``dnav train --stage imitate``): labels, beta mixing, the bounded buffer, a smoke run."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from dnav_ros.expert import Expert
from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.policy.export import load_checkpoint, load_policy
from dnav_ros.sim.config import load_scenario
from dnav_ros.sim.env import NavEnv
from dnav_ros.train.config import TrainConfig
from dnav_ros.train.dagger import LabelBuffer, beta, label_weights


def test_buffer_keeps_the_expert_labels_and_stays_bounded() -> None:
    pcfg = PerceptionConfig()
    env = NavEnv(load_scenario("medium_dynamic"), pcfg, batch_size=4, seed=3, device="cpu")
    obs = env.reset()
    expert = Expert()
    buffer = LabelBuffer(pcfg, capacity=10)
    labels = []
    for _ in range(4):  # 16 labels into a ring of 10
        label = expert.act(env)
        buffer.add(obs, label)
        labels.append(label)
        stored, obs = obs, env.step(label).obs
    assert buffer.size == 10 and buffer.next == 6
    # The ring holds the newest 10, in place: labels 6..15 at slots 6..9, 0..5.
    newest = torch.cat(labels)[6:]
    np.testing.assert_array_equal(buffer.labels[6:].numpy(), newest[:4].numpy())
    np.testing.assert_array_equal(buffer.labels[:6].numpy(), newest[4:].numpy())
    # The last batch (slots 2..5) in float16 agrees with the float32 original to its precision.
    np.testing.assert_allclose(buffer.data["depth"][2:6].float().numpy(),
                               stored.depth.numpy(), rtol=1e-3, atol=5e-3)
    np.testing.assert_array_equal(buffer.data["point_mask"][2:6].numpy(),
                                  stored.point_mask.numpy())
    inputs, sampled, weights = buffer.sample(32, torch.Generator().manual_seed(0))
    assert sampled.shape == (32, 3) and inputs[0].dtype == torch.float32
    assert torch.equal(weights, torch.ones(32))  # stored without weights: each weighs 1
    assert inputs[2].dtype == torch.bool
    # Every sampled label is one of the stored ones.
    stored = {tuple(x) for x in buffer.labels.tolist()}
    assert all(tuple(x) in stored for x in sampled.tolist())
    assert buffer.nbytes < 10 * 3000


def test_labels_near_obstacles_weigh_more_and_the_buffer_keeps_their_weights() -> None:
    tcfg = TrainConfig(stage="imitate", dagger_near_weight=4.0, dagger_near_distance=1.5)
    clearance = np.array([0.3, 0.9, 1.5, 3.0, 0.1])
    weights = label_weights(tcfg, clearance, collision_radius=0.3)
    # 1 + 4 at the collision radius (and inside it), halfway at 0.9 m, 1 from 1.5 m on.
    np.testing.assert_allclose(weights.numpy(), [5.0, 3.0, 1.0, 1.0, 5.0], rtol=1e-6)
    off = label_weights(TrainConfig(stage="imitate"), clearance, collision_radius=0.3)
    assert torch.equal(off, torch.ones(5))
    pcfg = PerceptionConfig()
    env = NavEnv(load_scenario("dense_static"), pcfg, batch_size=5, seed=3, device="cpu")
    obs = env.reset()
    buffer = LabelBuffer(pcfg, capacity=5)
    buffer.add(obs, torch.zeros(5, 3), weights)
    _, _, sampled = buffer.sample(64, torch.Generator().manual_seed(0))
    assert set(sampled.tolist()) <= {5.0, 3.0, 1.0}
    with pytest.raises(ValueError, match="dagger_near"):
        TrainConfig(stage="imitate", dagger_near_weight=-1.0)


def test_the_teacher_is_configured_from_a_yaml_file(tmp_path) -> None:
    from dnav_ros.config import ConfigError
    from dnav_ros.train.dagger import expert_config

    pcfg = PerceptionConfig()
    assert expert_config(TrainConfig(stage="imitate"), pcfg).visible_radius == pcfg.sensing_radius
    path = tmp_path / "expert.yaml"
    path.write_text("previous: velocity\nroute_blocked_cost: 1.0\n")
    cfg = expert_config(TrainConfig(stage="imitate", expert=str(path)), pcfg)
    assert (cfg.previous, cfg.route_blocked_cost) == ("velocity", 1.0)
    assert cfg.visible_radius == pcfg.sensing_radius  # the student's radius unless the file says
    path.write_text("previuos: velocity\n")  # a typo is an error, not a silent default
    with pytest.raises(ConfigError, match="previuos"):
        expert_config(TrainConfig(stage="imitate", expert=str(path)), pcfg)


def test_beta_decays_from_one_to_zero() -> None:
    tcfg = TrainConfig(stage="imitate", dagger_beta_labels=1000)
    assert beta(tcfg, 0) == 1.0
    assert beta(tcfg, 250) == pytest.approx(0.75)
    assert beta(tcfg, 1000) == 0.0 and beta(tcfg, 5000) == 0.0
    assert beta(TrainConfig(stage="imitate", dagger_beta_labels=0), 0) == 0.0


def test_imitate_smoke_run_checkpoints_exports_and_resumes(tmp_path) -> None:
    run = tmp_path / "run"
    common = [sys.executable, "-m", "dnav_ros.cli", "train", "--stage", "imitate", "--run",
              str(run), "--envs", "4", "--rollouts", "4", "--dagger-buffer", "500",
              "--dagger-batch", "16", "--dagger-beta-labels", "40", "--log-seconds", "0",
              "--dagger-near-weight", "2", "--no-compile",
              "--threads", "1"]
    out = subprocess.run([*common, "--timesteps", "24", "--export", str(tmp_path / "s.pt")],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    lines = [json.loads(x) for x in (run / "progress.jsonl").read_text().splitlines()]
    assert lines[-1]["env_steps"] == 96 and np.isfinite(lines[-1]["imitation_mse"])
    assert lines[0]["beta"] > lines[-1]["beta"] == 0.0
    _, _, _, extra = load_checkpoint(run / "checkpoint.pt")
    assert extra["step"] == 24 and extra["labels"] == 96
    policy = load_policy(tmp_path / "s.pt")
    obs = NavEnv(load_scenario("empty"), policy.perception, 2, 0, "cpu").reset()
    assert torch.isfinite(policy.act(obs)).all()
    out = subprocess.run([*common, "--timesteps", "32", "--resume"], capture_output=True,
                         text=True, timeout=600)
    assert out.returncode == 0, out.stdout + out.stderr
    assert load_checkpoint(run / "checkpoint.pt")[3]["step"] == 32


def test_bench_train_reports_both_learners_and_their_split():
    from dnav_ros.train.bench import bench_train

    # 512 labels: a fit. Eager: the compiled network has its own test.
    report = bench_train(envs=16, rollouts=1, sim_workers=1, threads=1, compile=False)
    assert report["ppo_env_steps_per_s"] > 0 and report["dagger_env_steps_per_s"] > 0
    assert {"simulator", "inference", "update"} <= set(report["ppo_split"])
    assert {"simulator", "expert", "inference", "update"} <= set(report["dagger_split"])
    # Fractions of the timed wall time: parts of one loop, so they cannot add up to more.
    for split in (report["ppo_split"], report["dagger_split"]):
        assert all(v >= 0 for v in split.values()) and sum(split.values()) <= 1.05


def test_bench_train_times_both_learners_on_two_ranks_beside_one_process():
    from dnav_ros.train.bench import bench_train

    report = bench_train(envs=16, rollouts=1, sim_workers=1, threads=2, compile=False, ranks=2)
    for name in ("ppo", "dagger"):
        assert report[f"ranks_{name}_env_steps_per_s"] > 0
        assert report[f"ranks_{name}_speedup"] == pytest.approx(
            report[f"ranks_{name}_env_steps_per_s"] / report[f"{name}_env_steps_per_s"],
            rel=1e-2)


@pytest.mark.parametrize("beta_labels, pilot", [(10**9, "expert"), (0, "student")])
def test_beta_decides_who_flies_each_episode(tmp_path, beta_labels, pilot):
    """beta ~1: every episode is the expert's; beta 0: every one the student's (10-step
    episodes in the empty arena, so that a short run finishes several)."""
    from dnav_ros.train.dagger import imitate

    scenario = tmp_path / "tiny.yaml"
    scenario.write_text("name: tiny\nhorizon: 10\nworld:\n  n_static: 0\n")
    tcfg = TrainConfig(stage="imitate", scenario=str(scenario), envs=4, timesteps=24,
                       rollouts=4, mini_batches=4, dagger_buffer=200, dagger_batch=8,
                       log_seconds=0.0, dagger_beta_labels=beta_labels, compile=False)
    imitate(tcfg, tmp_path / "run")
    last = json.loads((tmp_path / "run" / "progress.jsonl").read_text().splitlines()[-1])
    other = "student" if pilot == "expert" else "expert"
    assert last["episodes"] >= 8
    assert np.isfinite(last[f"{pilot}_success_rate"])
    assert np.isnan(last[f"{other}_success_rate"])


def test_a_scenario_mixture_splits_the_envs_and_reports_each(tmp_path):
    """Two scenarios of four envs each: both fly episodes (10- and 6-step horizons, so a short
    run ends several in each), every tick labels all eight envs, and the progress line gives
    each scenario's rates."""
    from dnav_ros.train.dagger import imitate

    names = []
    for name, horizon in (("short", 6), ("long", 10)):
        (tmp_path / f"{name}.yaml").write_text(
            f"name: {name}\nhorizon: {horizon}\nworld:\n  n_static: 0\n")
        names.append(str(tmp_path / f"{name}.yaml"))
    tcfg = TrainConfig(stage="imitate", scenario=",".join(names), envs=8, timesteps=24,
                       rollouts=4, mini_batches=4, dagger_buffer=400, dagger_batch=8,
                       log_seconds=0.0, dagger_beta_labels=0, compile=False)
    imitate(tcfg, tmp_path / "run")
    last = json.loads((tmp_path / "run" / "progress.jsonl").read_text().splitlines()[-1])
    assert last["env_steps"] == last["buffer"] == 8 * 24
    assert set(last["scenarios"]) == set(names)
    short, long = (last["scenarios"][n]["episodes"] for n in names)
    assert short == 4 * (24 // 6) and long == 4 * (24 // 10)
    assert last["episodes"] == short + long


@pytest.mark.parametrize("stage", ["base", "imitate"])
def test_a_mixture_needs_an_even_split(stage):
    with pytest.raises(ValueError, match="mixture"):
        TrainConfig(stage=stage, scenario="dense_static,medium_dynamic", envs=9, rollouts=16,
                    mini_batches=1, dagger_batch=8)
    TrainConfig(stage=stage, scenario="dense_static,medium_dynamic", envs=8, rollouts=16,
                mini_batches=1, dagger_batch=8)


def test_no_fit_before_the_buffer_holds_the_warm_up_labels(tmp_path):
    """dagger_warmup_labels: the student is not fitted (nor owed fits) until the buffer holds
    that many labels; then it is."""
    from dnav_ros.train.dagger import imitate

    scenario = tmp_path / "tiny.yaml"
    scenario.write_text("name: tiny\nhorizon: 10\nworld:\n  n_static: 0\n")
    with pytest.raises(ValueError, match="warmup"):
        TrainConfig(stage="imitate", dagger_buffer=100, dagger_warmup_labels=200)
    mse = {}
    for warmup in (0, 96, 200):
        tcfg = TrainConfig(stage="imitate", scenario=str(scenario), envs=4, timesteps=24,
                           rollouts=4, mini_batches=4, dagger_buffer=200, dagger_batch=8,
                           log_seconds=0.0, dagger_beta_labels=0, compile=False,
                           dagger_warmup_labels=warmup)
        imitate(tcfg, tmp_path / f"run{warmup}")
        lines = (tmp_path / f"run{warmup}" / "progress.jsonl").read_text().splitlines()
        mse[warmup] = [json.loads(x)["imitation_mse"] for x in lines]
    assert np.isfinite(mse[0][4]) and np.isfinite(mse[96][-1])  # fits every 4 ticks
    assert np.isnan(mse[96][-2]) and all(np.isnan(x) for x in mse[200])


def test_the_teachers_altitude_band_comes_in_over_the_first_band_labels(tmp_path):
    """dagger_band_labels: the teacher's altitude_weight rises linearly from 0 to the
    configured one (ExpertConfig's 8) over that many labels; 0 gives it all from the start."""
    from dnav_ros.train.dagger import imitate

    scenario = tmp_path / "tiny.yaml"
    scenario.write_text("name: tiny\nhorizon: 10\nworld:\n  n_static: 0\n")
    with pytest.raises(ValueError, match="band"):
        TrainConfig(stage="imitate", dagger_band_labels=-1)
    weights = {}
    for band in (0, 48):
        tcfg = TrainConfig(stage="imitate", scenario=str(scenario), envs=4, timesteps=16,
                           dagger_buffer=200, dagger_batch=8, log_seconds=0.0,
                           dagger_beta_labels=0, compile=False, dagger_band_labels=band)
        imitate(tcfg, tmp_path / f"band{band}")
        lines = (tmp_path / f"band{band}" / "progress.jsonl").read_text().splitlines()
        weights[band] = [json.loads(x)["teacher_altitude_weight"] for x in lines]
    assert weights[0] == [8.0] * 16
    # Each tick labels 4 envs: the weight of tick k is 8 * 4k / 48, then 8.
    assert weights[48] == pytest.approx([8.0 * min(1.0, 4 * k / 48) for k in range(16)],
                                        abs=1e-4)


def test_the_learning_rate_warms_up_over_the_first_fit_steps_and_stays_warm_on_resume():
    """dagger_lr_warmup_steps 4: the fit steps run at 1/4, 2/4, 3/4 of the rate, then all of
    it, counted over the run (a resumed run's counters), not over the process."""
    from collections import deque

    from dnav_ros.policy.config import NetworkConfig
    from dnav_ros.policy.network import DNavNetwork
    from dnav_ros.train.dagger import _fit

    pcfg = PerceptionConfig()
    env = NavEnv(load_scenario("simple_dynamic"), pcfg, batch_size=8, seed=0, device="cpu")
    buffer = LabelBuffer(pcfg, capacity=8)
    buffer.add(env.reset(), torch.zeros(8, 3))
    tcfg = TrainConfig(stage="imitate", dagger_batch=8, dagger_learning_rate=1e-3,
                       dagger_lr_warmup_steps=4, compile=False)
    network = DNavNetwork(pcfg, NetworkConfig())
    optimizer = torch.optim.Adam(network.parameters(), lr=tcfg.dagger_learning_rate)
    rates = []
    step = optimizer.step

    def record(*args, **kwargs):
        rates.append(optimizer.param_groups[0]["lr"])
        return step(*args, **kwargs)

    optimizer.step = record
    counters = {"samples": 0, "owed": 8 * 6.0}
    _fit(tcfg, network, optimizer, buffer, torch.Generator().manual_seed(0), counters, deque())
    assert rates == pytest.approx([2.5e-4, 5e-4, 7.5e-4, 1e-3, 1e-3, 1e-3])
    rates.clear()
    resumed = {"samples": 2 * 8, "owed": 8.0}  # two steps done before a resume
    _fit(tcfg, network, optimizer, buffer, torch.Generator().manual_seed(0), resumed, deque())
    assert rates == pytest.approx([7.5e-4])


def test_the_ranges_come_in_over_their_labels_from_the_first_label_flown_with_them(
        tmp_path, monkeypatch):
    """dagger_randomise_labels: the episodes' draws go from the scenario's own values to the
    ranges of randomise linearly over that many labels, counted from the first label flown
    with them: a resume that adds them starts there."""
    from dnav_ros.train.dagger import imitate

    scenario = tmp_path / "tiny.yaml"
    scenario.write_text("name: tiny\nhorizon: 10\nworld:\n  n_static: 0\n")
    ranges = tmp_path / "ranges.yaml"
    ranges.write_text("vehicle:\n  tau_min: 0.2\n  tau_max: 0.8\nlidar:\n  dropout: [0.0, 0.4]\n")
    with pytest.raises(ValueError, match="randomise"):
        TrainConfig(stage="imitate", dagger_randomise_labels=100)
    common = dict(stage="imitate", scenario=str(scenario), envs=4, dagger_buffer=200,
                  dagger_batch=8, log_seconds=0.0, dagger_beta_labels=0, compile=False)
    drawn = []  # the lag ranges the simulator is told to draw new episodes from
    draw_from = NavEnv.draw_from
    monkeypatch.setattr(NavEnv, "draw_from", lambda env, cfg: (
        drawn.append((cfg.vehicle.tau_min, cfg.vehicle.tau_max)), draw_from(env, cfg)))
    run = tmp_path / "run"
    imitate(TrainConfig(timesteps=4, **common), run)  # 16 labels without the ranges
    assert drawn == []
    imitate(TrainConfig(timesteps=20, randomise=str(ranges), dagger_randomise_labels=32,
                        **common), run, resume=True)
    lines = [json.loads(x) for x in (run / "progress.jsonl").read_text().splitlines()]
    # Resumed at 16 labels: tick k of the resume draws 4k / 32 of the way from the scenario's
    # 0.45 s to 0.2-0.8 s, then all of it (one call per change of the way).
    ways = [min(1.0, 4 * k / 32) for k in range(16)]
    assert [x["randomise_scale"] for x in lines[4:]] == pytest.approx(ways, abs=1e-4)
    assert np.allclose(drawn, [(0.45 - 0.25 * w, 0.45 + 0.35 * w) for w in ways[:9]])
    assert load_checkpoint(run / "checkpoint.pt")[3]["randomise_scale"] == 1.0
