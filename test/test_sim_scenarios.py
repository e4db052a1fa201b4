"""The scenario definitions (the paper's text and its public code) and what training randomises:
static heights in the public code's bands, complex_dynamic without balls and projectile with
them, the LIO-like odometry error, each randomised range drawn inside its bounds."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dnav_ros.sim import layout
from dnav_ros.sim.config import (
    LidarConfig,
    OdometryErrorConfig,
    RewardConfig,
    VehicleConfig,
    WorldConfig,
    load_scenario,
)
from dnav_ros.sim.env import NavEnv
from dnav_ros.sim.lidar import Lidar
from dnav_ros.sim.rewards import altitude
from dnav_ros.sim.vehicle import GRAVITY, Vehicle
from dnav_ros.sim.world import World


def _within_binomial(count: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    return abs(count / n - p) <= sigmas * math.sqrt(p * (1.0 - p) / n)


def test_static_heights_follow_the_public_code_bands() -> None:
    """Band frequencies within binomial error of 0.10 / 0.15 / 0.20 / 0.55, uniform inside a
    band (mean and spread of the position in it)."""
    wc = WorldConfig()
    edges, weights = np.asarray(wc.static_height_bands), wc.static_height_weights
    n = 200_000
    heights = layout.static_heights(np.random.default_rng(3), wc.static_height_bands,
                                    wc.static_height_weights, n)
    band = np.searchsorted(edges, heights, side="right") - 1
    assert ((band >= 0) & (band < len(weights))).all()
    for k, p in enumerate(weights):
        assert _within_binomial(int((band == k).sum()), n, p), (k, (band == k).mean())
        inside = (heights[band == k] - edges[k]) / (edges[k + 1] - edges[k])
        assert inside.mean() == pytest.approx(0.5, abs=0.01)
        assert inside.std() == pytest.approx(math.sqrt(1 / 12), abs=0.01)  # uniform


def test_world_heights_are_the_bands_cut_at_the_flight_volume() -> None:
    """In a generated world the 4-6 m band stands as tall as the volume (4.5 m): its share of
    the static obstacles at the top, the lower bands below it."""
    wc = load_scenario("dense_static").world
    world = World(wc, 32, seed=4)
    world.generate(np.arange(32))
    tops = np.concatenate((2 * world.boxes[:, : world.n_static_boxes, 5],
                           world.cylinders[:, : world.n_static_cyl, 3]), 1).ravel()
    n = tops.size
    assert tops.min() >= 1.0 and tops.max() <= wc.size[2]
    assert _within_binomial(int((tops >= 4.0).sum()), n, 0.55)
    assert _within_binomial(int((tops < 1.5).sum()), n, 0.10)
    assert _within_binomial(int(((tops >= 2.0) & (tops < 4.0)).sum()), n, 0.20)


def test_complex_dynamic_has_no_balls_and_projectile_is_medium_with_them() -> None:
    complex_, medium = load_scenario("complex_dynamic"), load_scenario("medium_dynamic")
    projectile = load_scenario("projectile")
    assert complex_.world.n_balls == 0
    assert complex_.world.dynamic_speed == (1.0, 2.0)  # larger and faster than medium
    assert projectile.world.n_balls == 2
    assert projectile == dataclasses.replace(
        medium, name="projectile", world=dataclasses.replace(medium.world, n_balls=2))
    world = World(complex_.world, 2, seed=0)
    world.generate(np.arange(2))
    assert world.spheres.shape[1] == 0


def test_lio_like_odometry_error_std_and_correlation_time() -> None:
    """A long draw of the drift: its 3-D RMS is the configured one, its autocorrelation that of
    the second-order Gauss-Markov process ((1 + t/T) e^{-t/T}: 2/e at one time constant), and
    the velocity it adds is about rms / (sqrt 3 T) per axis, far below white noise's."""
    odo = OdometryErrorConfig(drift_rms=(0.3, 0.3), drift_tau=2.0, yaw_rms_deg=(2.0, 2.0))
    b, dt, steps = 200, 0.05, 1200  # 60 s each, 30 drift time constants
    v = Vehicle(VehicleConfig(odometry=odo), b, torch.device("cpu"),
                torch.Generator().manual_seed(5))
    v.reset(torch.arange(b), torch.zeros(b, 3), torch.zeros(b))
    offsets, yaws = [], []
    for _ in range(steps):
        v.step(torch.zeros(b, 3), torch.zeros(b), dt)
        offsets.append(v.odom_position - v.position)
        yaws.append(v.yaw_drift[1].clone())
    offset = torch.stack(offsets).double()  # [T,B,3]
    rms = offset.square().sum(-1).mean().sqrt().item()
    assert rms == pytest.approx(0.3, rel=0.07)
    lag = round(odo.drift_tau / dt)
    x = offset.reshape(steps, -1)
    corr = (x[lag:] * x[:-lag]).mean() / x.square().mean()
    assert corr.item() == pytest.approx(2.0 / math.e, abs=0.05)
    velocity = (offset[1:] - offset[:-1]) / dt
    expected = 0.3 / math.sqrt(3.0) / odo.drift_tau
    assert velocity.std().item() == pytest.approx(expected, rel=0.15)
    yaw = torch.stack(yaws).double()
    assert math.degrees(yaw.square().mean().sqrt().item()) == pytest.approx(2.0, rel=0.15)
    # The pose the policy reads is yawed by the drift; the vehicle's own attitude is not.
    angle = torch.atan2(v.odom_rotation[:, 1, 0], v.odom_rotation[:, 0, 0])
    torch.testing.assert_close(angle, v.yaw + v.yaw_drift[1], atol=1e-5, rtol=0)


def test_lio_preset_of_eval_and_the_noise_scenario() -> None:
    lio = OdometryErrorConfig.lio(0.3)
    assert lio.drift_rms == (0.3, 0.3) and lio.yaw_rms_deg == pytest.approx((0.3, 0.3))
    assert lio.jitter_std == 0.005 and not OdometryErrorConfig.lio(0.0).active
    noisy = load_scenario("medium_dynamic_noisy")
    assert noisy.vehicle.odometry == lio and noisy.lidar.range_noise_std == (0.3, 0.3)
    assert noisy.vehicle.odom_white_std == 0.0


RANDOMISED = VehicleConfig(tau_min=0.2, tau_max=0.8, max_accel=(2.5, 8.0), command_delay=(0, 3),
                           drag=(0.0, 0.6),
                           odometry=OdometryErrorConfig(drift_rms=(0.0, 0.3),
                                                        yaw_rms_deg=(0.0, 2.0)))


def test_each_randomised_vehicle_range_is_drawn_inside_its_bounds() -> None:
    b = 4000
    v = Vehicle(RANDOMISED, b, torch.device("cpu"), torch.Generator().manual_seed(1))
    v.reset(torch.arange(b), torch.zeros(b, 3), torch.zeros(b))
    cfg = RANDOMISED
    for values, (lo, hi) in ((v.tau, (cfg.tau_min, cfg.tau_max)), (v.max_accel, cfg.max_accel),
                             (v.drag, cfg.drag),
                             (v.drift_std * math.sqrt(3.0), cfg.odometry.drift_rms),
                             (torch.rad2deg(v.yaw_std), cfg.odometry.yaw_rms_deg)):
        assert values.min().item() >= lo - 1e-6 and values.max().item() <= hi + 1e-6
        # Spread over the range, not stuck at one end.
        assert values.min().item() < lo + 0.05 * (hi - lo) < values.max().item()
    assert set(v.delay.tolist()) == set(range(cfg.command_delay[0], cfg.command_delay[1] + 1))
    # One severity draws both: a worse odometry drifts in position and in yaw.
    ratio = torch.rad2deg(v.yaw_std) / (v.drift_std * math.sqrt(3.0)).clamp_min(1e-9)
    torch.testing.assert_close(ratio, torch.full((b,), 2.0 / 0.3), rtol=1e-4, atol=0)


def test_lidar_noise_and_dropout_are_drawn_per_episode() -> None:
    cfg = LidarConfig(range_noise_std=(0.02, 0.3), dropout=(0.0, 0.5))
    lidar = Lidar(cfg, 3000, seed=0)
    lidar.reset(np.arange(3000), torch.Generator().manual_seed(2))
    for values, (lo, hi) in ((lidar.noise_std, cfg.range_noise_std), (lidar.dropout, cfg.dropout)):
        assert values.min() >= lo and values.max() <= hi
        assert values.min() < lo + 0.01 * (hi - lo) and values.max() > hi - 0.01 * (hi - lo)
    # The dropout drawn is the share of returns each env loses.
    world = World(WorldConfig(n_static=0), 2, seed=0)
    world.ceiling[:] = 3.0  # a roof: nearly every ray returns, so the share is sharp
    rays = Lidar(dataclasses.replace(cfg, n_rays=20000), 2, seed=0)
    rays.noise_std[:], rays.dropout[:] = 0.0, (0.0, 0.5)
    rays.scan(world, np.array([[20.0, 20.0, 1.0]] * 2), np.repeat(np.eye(3)[None], 2, 0),
               np.ones(2, bool), 0)
    kept = rays.valid.mean(1)
    assert kept[1] / kept[0] == pytest.approx(0.5, abs=0.02)


def test_command_delay_holds_the_command_back_its_ticks() -> None:
    cfg = VehicleConfig(command_delay=(2, 2))
    v = Vehicle(cfg, 1, torch.device("cpu"), torch.Generator().manual_seed(0))
    v.reset(torch.arange(1), torch.zeros(1, 3), torch.zeros(1))
    command = torch.tensor([[1.0, 0.0, 0.0]])
    speeds = []
    for _ in range(4):
        v.step(command, torch.zeros(1), 0.05)
        speeds.append(v.velocity[0, 0].item())
    assert speeds[:2] == [0.0, 0.0] and speeds[2] > 0.0 and speeds[3] > speeds[2]


def test_drag_tilts_the_vehicle_at_constant_velocity() -> None:
    """Cruising at 3 m/s forward with drag 0.3/s the thrust holds 0.9 m/s^2 against it: the
    body pitches forward by atan(0.9 / g); without drag it flies level."""
    pitches = []
    for drag in (0.0, 0.3):
        v = Vehicle(VehicleConfig(drag=(drag, drag)), 1, torch.device("cpu"),
                    torch.Generator().manual_seed(0))
        v.reset(torch.arange(1), torch.zeros(1, 3), torch.zeros(1))
        v.velocity = torch.tensor([[3.0, 0.0, 0.0]])
        v.step(torch.tensor([[3.0, 0.0, 0.0]]), torch.zeros(1), 0.05)
        pitches.append(math.asin(v.rotation[0, 0, 2].item()))
    assert pitches[0] == pytest.approx(0.0, abs=1e-6)
    assert pitches[1] == pytest.approx(math.atan(0.9 / GRAVITY), abs=1e-4)


def test_altitude_term_penalises_leaving_the_band() -> None:
    """R_alt: 0 inside [lowest - 0.2, highest + 0.2] of start and targets, -8 x the squared
    excess outside; the env's band comes from the episode's start and goal."""
    rc = RewardConfig()
    band = torch.tensor([[0.8, 2.2]] * 3)
    z = torch.tensor([[0, 0, 1.5], [0, 0, 2.7], [0, 0, 0.3]])
    torch.testing.assert_close(altitude(rc, z, band), torch.tensor([0.0, -2.0, -2.0]))
    env = NavEnv(load_scenario("dense_static"), batch_size=8, seed=3, device="cpu")
    env.reset()
    start, goal = env.world.start[:, 2], env.world.goal[:, 2]
    expected = np.stack((np.minimum(start, goal) - 0.2, np.maximum(start, goal) + 0.2), 1)
    np.testing.assert_allclose(env.altitude_band.numpy(), expected, atol=1e-5)


def test_training_lays_the_randomisation_over_every_scenario_and_records_it(tmp_path) -> None:
    """TrainConfig.randomise's ranges replace the scenario's own (the rest of the scenario
    untouched), an unknown key is refused, and a DAgger run records what it drew from."""
    from dnav_ros.config import ConfigError
    from dnav_ros.policy.export import load_checkpoint
    from dnav_ros.train.config import TrainConfig
    from dnav_ros.train.dagger import imitate
    from dnav_ros.train.trainer import training_scenario

    shipped = Path(__file__).resolve().parents[1] / "config" / "randomise.yaml"
    tcfg = TrainConfig(stage="imitate", scenario="projectile", randomise=str(shipped))
    sim, plain = training_scenario(tcfg), training_scenario(replace(tcfg, randomise=""))
    assert sim.vehicle.max_accel == (2.5, 8.0) and sim.vehicle.command_delay == (0, 2)
    assert sim.lidar.dropout == (0.0, 0.4) and sim.vehicle.odometry.drift_rms == (0.0, 0.3)
    assert sim.world.n_poles == 20 and sim.world.n_balls == plain.world.n_balls == 2
    assert replace(sim, vehicle=plain.vehicle, lidar=plain.lidar,
                   world=replace(sim.world, n_poles=0)) == plain
    bad = tmp_path / "bad.yaml"
    bad.write_text("vehicle:\n  max_acel: [1, 2]\n")
    with pytest.raises(ConfigError, match="max_acel"):
        training_scenario(replace(tcfg, randomise=str(bad)))
    small = tmp_path / "small.yaml"
    small.write_text("vehicle:\n  command_delay: [1, 2]\nlidar:\n  dropout: [0.1, 0.2]\n")
    run = replace(tcfg, envs=4, timesteps=4, rollouts=4, dagger_buffer=64, dagger_batch=16,
                  log_seconds=0.0, compile=False, randomise=str(small))
    imitate(run, tmp_path / "run")
    extra = load_checkpoint(tmp_path / "run" / "checkpoint.pt")[3]
    assert extra["randomise"] == {"vehicle": {"command_delay": [1, 2]},
                                  "lidar": {"dropout": [0.1, 0.2]}}
    assert extra["train"]["randomise"] == str(small)


def test_the_altitude_band_spans_the_rings_with_or_without_way_goal_targets() -> None:
    for way_goal in (True, False):
        cfg = dataclasses.replace(load_scenario("ring_crossing"), way_goal=way_goal)
        env = NavEnv(cfg, batch_size=8, seed=2, device="cpu")
        env.reset()
        heights = np.concatenate((env.world.start[:, None, 2], env.world.goal[:, None, 2],
                                  env.world.ring_centre[..., 2]), 1)
        expected = np.stack((heights.min(1) - 0.2, heights.max(1) + 0.2), 1)
        np.testing.assert_allclose(env.altitude_band.numpy(), expected, atol=1e-5)


def test_the_odometry_frame_is_yawed_by_the_drift_about_the_start() -> None:
    """With a yaw drift only, the reported displacement since the start is the true one turned
    by the drift, and a command sent in that frame is flown turned back: the vehicle reports
    flying where it was told."""
    odo = OdometryErrorConfig(yaw_rms_deg=(5.0, 5.0), yaw_tau=1e6)  # a frozen drift
    v = Vehicle(VehicleConfig(odometry=odo, tau_min=0.05, tau_max=0.05, max_accel=(1e3, 1e3)),
                4, torch.device("cpu"), torch.Generator().manual_seed(3))
    start = torch.tensor([[5.0, 5.0, 1.0]]).repeat(4, 1)
    v.reset(torch.arange(4), start, torch.zeros(4))
    yaw = v.yaw_drift[1].clone()
    assert yaw.abs().min() > 1e-3
    for _ in range(20):
        v.step(torch.tensor([[2.0, 0.0, 0.0]]).repeat(4, 1), torch.zeros(4), 0.05)
    reported = v.odom_position - start
    true = v.position - start
    c, s = torch.cos(yaw), torch.sin(yaw)
    turned = torch.stack((c * true[:, 0] - s * true[:, 1], s * true[:, 0] + c * true[:, 1],
                          true[:, 2]), 1)
    torch.testing.assert_close(reported, turned, atol=1e-4, rtol=0)
    # In the odometry's frame the vehicle went along +x, as commanded.
    assert (reported[:, 1].abs() < 1e-3).all() and (reported[:, 0] > 1.5).all()
