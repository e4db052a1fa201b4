"""The batched environment: episode rules, rewards, determinism, snapshot/restore."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from dnav_ros.perception.config import PerceptionConfig
from dnav_ros.sim import backends as sim_backends
from dnav_ros.sim import rewards
from dnav_ros.sim.config import RewardConfig, SimConfig, WorldConfig, load_scenario
from dnav_ros.sim.env import NavEnv, StepResult, toward_target


def run_until_done(env: NavEnv, policy: object, max_steps: int = 1500) -> list[StepResult]:
    results = []
    for _ in range(max_steps):
        results.append(env.step(policy(env)))
        if bool(results[-1].done.all()) or bool(results[-1].done.any() and env.batch_size == 1):
            break
    return results


def test_scripted_straight_flight_in_empty_arena_reaches_goal() -> None:
    env = NavEnv(load_scenario("empty"), batch_size=1, seed=3, device="cpu")
    env.reset()
    goal = env.goal.clone()
    start = env.vehicle.position.clone()
    results = run_until_done(env, toward_target)
    last = results[-1]
    assert bool(last.done[0]) and bool(last.terminated[0])
    ep = last.episodes
    assert ep["success"].tolist() == [True] and ep["collision"].tolist() == [False]
    assert ep["reached_goal"].tolist() == [True] and not ep["timeout"].any()
    assert last.terms["goal"][0].item() == pytest.approx(3.0)
    # Mostly at full speed: length ~ distance / v_max (+ the 0.45 s lag spin-up).
    dist = (goal - start).norm().item()
    assert ep["length"][0].item() * 0.05 == pytest.approx(dist / 3.0, abs=1.5)
    assert 2.5 < ep["mean_speed"][0].item() <= 3.0
    # Progress reward ~ speed toward the target while far from it (eq. 9).
    mid = results[len(results) // 2].terms["progress"][0].item()
    assert mid == pytest.approx(3.0, abs=0.1)
    # The returned observation is already the next episode's first.
    assert not torch.equal(env.goal, goal)


def test_episode_return_is_the_sum_of_its_rewards() -> None:
    env = NavEnv(load_scenario("empty"), batch_size=2, seed=5, device="cpu")
    env.reset()
    running = torch.zeros(2)
    ended: set[int] = set()
    for _ in range(1500):
        result = env.step(toward_target(env))
        running += result.reward
        if result.episodes:
            ids = result.episodes["env"]
            assert torch.allclose(result.episodes["return"], running[ids], rtol=1e-5)
            running[ids] = 0.0
            ended |= set(ids.tolist())
            if len(ended) == 2:
                break
    else:
        pytest.fail(f"only envs {ended} finished an episode")


def test_scripted_flight_into_a_wall_collides() -> None:
    cfg = dataclasses.replace(SimConfig(), world=WorldConfig(n_static=2))
    env = NavEnv(cfg, batch_size=1, seed=4, device="cpu")
    env.reset()
    w = env.world
    start, goal = w.start[0], w.goal[0]
    mid = 0.5 * (start + goal)
    yaw = math.atan2(goal[1] - start[1], goal[0] - start[0])
    # A 0.4 m thick, 20 m wide, full-height wall across the path; the cylinder out of the way.
    w.boxes[0, 0] = (mid[0], mid[1], 2.25, 0.2, 10.0, 2.25, math.cos(yaw), math.sin(yaw))
    w.cylinders[0, 0] = (-50.0, -50.0, 0.0, 1.0, 0.3)
    results = run_until_done(env, toward_target)
    ep = results[-1].episodes
    assert ep["collision"].tolist() == [True] and ep["success"].tolist() == [False]
    # It stopped at the wall (the vehicle itself is already reset: use the episode length).
    travelled = ep["length"][0].item() * 0.05 * 3.0
    assert travelled < np.linalg.norm(mid - start) + 1.0
    # The LiDAR saw the wall coming: R_c (eq. 11) fired before the collision.
    assert min(r.terms["clearance"][0].item() for r in results) <= -3.0 + 1e-6


def test_flying_away_leaves_the_arena_out_of_bounds() -> None:
    env = NavEnv(load_scenario("empty"), batch_size=1, seed=5, device="cpu")
    env.reset()
    results = run_until_done(env, lambda e: -toward_target(e))
    last = results[-1]
    assert last.episodes["out_of_bounds"].tolist() == [True]
    assert last.terms["out_of_bounds"][0].item() == -5.0
    assert last.episodes["success"].tolist() == [False]


def test_climbing_leaves_the_flight_volume_or_hits_the_drawn_roof() -> None:
    """The presets have no roof: climbing past the 4.5 m top of the flight volume is out of
    bounds. An episode that drew a roof ends in a collision 0.3 m below it instead."""
    cfg = load_scenario("empty")
    up = torch.tensor([[0.0, 0.0, 1.0]])
    for probability, outcome, other in ((0.0, "out_of_bounds", "collision"),
                                        (1.0, "collision", "out_of_bounds")):
        world = dataclasses.replace(cfg.world, ceiling_probability=probability)
        env = NavEnv(dataclasses.replace(cfg, world=world), batch_size=1, seed=5, device="cpu")
        env.reset()
        roof = float(env.world.ceiling[0])
        assert math.isinf(roof) == (probability == 0.0)
        limit = min(cfg.world.size[2], roof - cfg.collision_radius)
        for _ in range(100):
            height = float(env.vehicle.position[0, 2])
            result = env.step(up)
            if bool(result.done[0]):
                break
        ep = result.episodes
        assert ep[outcome].tolist() == [True] and ep[other].tolist() == [False]
        # It ended on the tick that crossed the limit (at most 3 m/s: 0.15 m a tick).
        assert limit - 0.2 < height <= limit


def test_ring_crossing_rewards_checkpoints_and_gates_the_goal() -> None:
    cfg = load_scenario("ring_crossing")
    cfg = dataclasses.replace(cfg, world=dataclasses.replace(cfg.world, n_static=0, n_linear=0))
    env = NavEnv(cfg, batch_size=1, seed=6, device="cpu")
    env.reset()
    assert env.targets.shape[1] == 2 and not bool(env.target_is_final[0])
    results = run_until_done(env, toward_target)
    cross = [r.terms["cross"][0].item() for r in results]
    assert sorted(c for c in cross if c) == [3.0, 10.0]
    assert cross.index(3.0) < cross.index(10.0)
    ep = results[-1].episodes
    assert ep["crossed"].tolist() == [True] and ep["success"].tolist() == [True]
    assert results[-1].terms["goal"][0].item() == 3.0
    # The observation's way-goal flag c_t (last state entry) switched at the ring centre.
    flags = [r.obs.state[0, -1].item() for r in results[:-1]]
    assert flags[0] == 0.0 and flags[-1] == 1.0


def test_goal_without_crossing_is_no_success_and_no_goal_reward() -> None:
    cfg = load_scenario("ring_crossing")
    cfg = dataclasses.replace(
        cfg, way_goal=False, world=dataclasses.replace(cfg.world, n_static=0, n_linear=0)
    )
    env = NavEnv(cfg, batch_size=1, seed=6, device="cpu")
    env.reset()
    # Remove the ring's bars (keep its checkpoints) and fly around it: 3 m sideways first.
    env.world.boxes[0, :, 2] = -50.0
    side = torch.tensor([[0.0, 1.0, 0.0]])
    for _ in range(25):
        env.step(side)
    results = run_until_done(env, toward_target)
    ep = results[-1].episodes
    assert ep["reached_goal"].tolist() == [True]
    assert ep["crossed"].tolist() == [False] and ep["success"].tolist() == [False]
    assert results[-1].terms["goal"][0].item() == 0.0
    assert all(r.terms["cross"][0].item() == 0.0 for r in results)


def test_horizon_truncates_and_auto_resets() -> None:
    cfg = dataclasses.replace(load_scenario("empty"), horizon=5)
    env = NavEnv(cfg, batch_size=3, seed=0, device="cpu")
    env.reset()
    hover = torch.zeros(3, 3)
    for _ in range(4):
        assert not env.step(hover).done.any()
    r = env.step(hover)
    assert r.done.all() and r.truncated.all() and not r.terminated.any()
    assert r.episodes["timeout"].all() and r.episodes["env"].tolist() == [0, 1, 2]
    assert (env.steps == 0).all()


def _rollout(env: NavEnv, steps: int, seed: int) -> list[tuple[torch.Tensor, ...]]:
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(steps):
        r = env.step(torch.rand(env.batch_size, 3, generator=gen) * 2 - 1)
        out.append((r.obs.depth, r.obs.state, r.reward, env.vehicle.position.clone()))
    return out


def test_same_seed_identical_episodes_and_snapshot_restore_replays() -> None:
    cfg = load_scenario("complex_dynamic")
    a = NavEnv(cfg, batch_size=3, seed=9, device="cpu")
    b = NavEnv(cfg, batch_size=3, seed=9, device="cpu")
    torch.testing.assert_close(a.reset().depth, b.reset().depth, rtol=0, atol=0)
    ra, rb = _rollout(a, 25, 1), _rollout(b, 25, 1)
    for x, y in zip(ra, rb, strict=True):
        for u, v in zip(x, y, strict=True):
            torch.testing.assert_close(u, v, rtol=0, atol=0)
    c = NavEnv(cfg, batch_size=3, seed=10, device="cpu")
    c.reset()
    assert not torch.equal(_rollout(c, 1, 1)[0][3], ra[0][3])

    snap = a.snapshot()
    first = _rollout(a, 15, 2)
    a.restore(snap)
    again = _rollout(a, 15, 2)
    for x, y in zip(first, again, strict=True):
        for u, v in zip(x, y, strict=True):
            torch.testing.assert_close(u, v, rtol=0, atol=0)


def test_reward_terms_on_hand_made_states(per_point_path) -> None:
    """Eqs. 9-12 on states worked by hand, on both backends (the torch terms, the kernels)."""
    backend = sim_backends.get(per_point_path)
    cfg = RewardConfig()
    pos = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    target = torch.tensor([[10.0, 0.0, 1.0], [2.0, 0.0, 1.0]])
    vel = torch.tensor([[2.0, 1.0, 0.0], [2.0, 1.0, 0.0]])
    r_v = backend.progress(cfg, vel, pos, target)
    torch.testing.assert_close(r_v, torch.tensor([2.0, 0.02]))  # eq. 9: x0.01 within 3 m

    r_s = 5.0
    open_space = torch.full((1, 6, 36), r_s)
    walls = torch.full((1, 6, 36), 1.0)
    assert rewards.safety(open_space, r_s).item() == 0.0
    assert rewards.safety(walls, r_s).item() == pytest.approx(-4.0)  # eq. 10: -(r_s - mean D)

    grid = torch.full((3, 6, 36), r_s)
    grid[0, 2, 7], grid[1, 0, 0], grid[2, 5, 35] = 0.3, 0.6, 0.0
    r_c = rewards.clearance(cfg, grid)
    expected_zero = -3.0 * (math.exp(0.5) - 1.0) / (math.exp(0.2) - 1.0)
    torch.testing.assert_close(r_c, torch.tensor([-3.0, 0.0, expected_zero]))  # eq. 11
    both = torch.cat((grid, open_space, walls))
    r_s_all, r_c_all = backend.depth_terms(cfg, both, r_s)
    torch.testing.assert_close(r_s_all, torch.cat([rewards.safety(g[None], r_s) for g in both]))
    torch.testing.assert_close(r_c_all, torch.tensor([-3.0, 0.0, expected_zero, 0.0, 0.0]))

    v_t, v_1, v_2 = (
        torch.tensor([[1.0, 0, 0]]),
        torch.tensor([[0.0, 0, 0]]),
        torch.tensor([[0.0, 3, 4]]),
    )
    a_t, a_1 = torch.tensor([[0.0, 0, 2]]), torch.tensor([[0.0, 0, 0]])
    r_m = backend.smoothness(cfg, v_t, v_1, v_2, a_t, a_1)
    assert r_m.item() == pytest.approx(-cfg.lambda_v * (1 + 5) - cfg.lambda_a * 2)  # eq. 12

    terms = {k: torch.tensor([float(i)]) for i, k in enumerate(rewards.TERMS)}
    assert rewards.total(terms).item() == sum(range(len(rewards.TERMS)))


def test_reward_kernels_match_torch() -> None:
    """The CPU kernels of eqs. 9-12 against the torch terms on random states."""
    cfg = RewardConfig()
    gen = torch.Generator().manual_seed(4)
    b = 3000
    pos, vel, target = (torch.randn(b, 3, generator=gen) * 3 for _ in range(3))
    commands = torch.randn(3, b, 3, generator=gen) * 2
    accel, accel_1 = torch.randn(2, b, 3, generator=gen) * 4
    depth = (torch.rand(b, 6, 36, generator=gen) * 6).clamp(0.2, 5.0)
    depth[::4] = depth[::4].clamp_min(0.6)  # no cell within the 0.5 m buffer
    out = {}
    for path in ("numba", "torch"):
        backend = sim_backends.get(path)
        out[path] = (
            backend.progress(cfg, vel, pos, target),
            backend.smoothness(cfg, *commands, accel, accel_1),
            *backend.depth_terms(cfg, depth, 5.0),
        )
    for k, t in zip(out["numba"], out["torch"], strict=True):
        torch.testing.assert_close(k, t, atol=1e-5, rtol=1e-5)
    near = (target - pos).norm(dim=-1) <= cfg.near_goal_radius
    assert near.any() and (~near).any()  # both sides of eq. 9's 3 m switch
    assert (out["torch"][3] < 0).any() and (out["torch"][3] == 0).any()  # eq. 11 on and off


def test_env_reward_is_the_sum_of_its_logged_terms_and_scans_are_staggered() -> None:
    env = NavEnv(load_scenario("medium_dynamic"), batch_size=4, seed=2, device="cpu")
    env.reset()
    gen = torch.Generator().manual_seed(0)
    for _ in range(6):
        r = env.step(torch.rand(4, 3, generator=gen) * 2 - 1)
        torch.testing.assert_close(r.reward, rewards.total(r.terms))
        assert set(r.terms) == set(rewards.TERMS)
    assert env.scan_every == 2
    due = (env.steps + env.phase) % env.scan_every == 0
    assert 0 < due.sum() < 4  # half the envs scan each tick at 10 Hz


def test_scan_rate_20_hz_scans_every_env_every_tick() -> None:
    cfg = load_scenario("empty")
    fast = dataclasses.replace(cfg, lidar=dataclasses.replace(cfg.lidar, scan_rate_hz=20.0))
    assert fast.scan_every == 1 and cfg.scan_every == 2
    with pytest.raises(ValueError, match="must divide"):
        _ = dataclasses.replace(
            cfg, lidar=dataclasses.replace(cfg.lidar, scan_rate_hz=15.0)
        ).scan_every
    env = NavEnv(fast, batch_size=2, seed=0, device="cpu")
    env.reset()
    heads = env.history.head.clone()
    env.step(torch.zeros(2, 3))
    assert (env.history.head != heads).all()  # every env pushed a new scan


def test_policy_sees_velocity_estimated_from_odometry() -> None:
    """Eq. 8's v and a come from the odometry positions through the onboard estimator (with
    its lag), not from the simulator's true state."""
    from dnav_ros.perception.frames import yaw_matrix
    from dnav_ros.perception.waygoal import way_goal_state

    env = NavEnv(load_scenario("empty"), batch_size=2, seed=0)
    env.reset()
    lag = []
    for _ in range(60):
        result = env.step(toward_target(env))
        estimate = torch.as_tensor(env.motion.velocity, dtype=torch.float32)
        lag.append(float((estimate - env.vehicle.velocity).norm(dim=-1).max()))
        expected = way_goal_state(
            env.vehicle.odom_position, estimate,
            torch.as_tensor(env.motion.acceleration, dtype=torch.float32), env.target,
            env.target_is_final, yaw_matrix(result.obs.psi0), env.pcfg.max_speed,
        )
        assert torch.allclose(result.obs.state, expected, atol=1e-5)
    assert max(lag[:10]) > 0.2  # accelerating: the filtered estimate trails the truth
    assert lag[-1] < 0.05  # steady flight: it has caught up


@pytest.mark.parametrize("scenario", ["medium_dynamic", "complex_dynamic"])
def test_culled_scans_give_exactly_the_full_range_observations(scenario: str) -> None:
    """Casting only as far as perception keeps points changes nothing the policy or the
    rewards see (resets included), only the unused far returns."""
    cfg = load_scenario(scenario)
    envs = [NavEnv(cfg, batch_size=6, seed=4, full_range_scans=full) for full in (True, False)]
    assert envs[1].lidar.max_range < envs[0].lidar.max_range
    for env in envs:
        env.reset()
    gen = torch.Generator().manual_seed(0)
    far_dropped = 0
    for _ in range(80):
        action = torch.rand(6, 3, generator=gen) * 2 - 1
        results = [e.step(action) for e in envs]
        for a, b in zip(results[0].obs, results[1].obs, strict=True):
            assert torch.equal(a, b)
        assert torch.equal(results[0].reward, results[1].reward)
        assert torch.equal(results[0].done, results[1].done)
        far_dropped += int(envs[0].lidar.valid.sum() - envs[1].lidar.valid.sum())
    assert far_dropped > 0  # the culled scans did miss far returns


def test_perception_comes_from_the_simulator_or_is_refused() -> None:
    """v_max and the field of view are set once, by the vehicle and the LiDAR; a perception
    configuration (a model's sidecar) that disagrees stops the env at construction."""
    sim = load_scenario("medium_dynamic")
    replace = dataclasses.replace
    lidar = replace(sim.lidar, elevation_min_deg=-15.0, elevation_max_deg=15.0)
    narrow = replace(sim, lidar=lidar, vehicle=replace(sim.vehicle, max_speed=2.0))
    pcfg = narrow.perception()
    assert (pcfg.max_speed, pcfg.elevation_min_deg, pcfg.elevation_max_deg) == (2.0, -15.0, 15.0)
    assert NavEnv(narrow, batch_size=1, seed=0, device="cpu").pcfg == pcfg
    with pytest.raises(ValueError, match=r"max_speed 3\.0 \(simulator: 2\.0\).*elevation_min_deg"):
        NavEnv(narrow, PerceptionConfig(), batch_size=1, seed=0, device="cpu")


def test_ranges_brought_in_partway_are_what_new_episodes_draw() -> None:
    """SimConfig.partway moves every per-episode range linearly from the scenario's own value
    (s = 0) to the randomised one (s = 1), an integer range rounding; NavEnv.draw_from makes
    the next episodes draw from it and refuses anything the built simulator cannot follow."""
    from dnav_ros.config import ConfigError, interpolated
    from dnav_ros.sim.config import OdometryErrorConfig

    nominal = load_scenario("medium_dynamic")
    odometry = OdometryErrorConfig(drift_rms=(0.0, 0.3), yaw_rms_deg=(0.0, 0.5), jitter_std=0.005)
    full = dataclasses.replace(
        nominal,
        vehicle=dataclasses.replace(nominal.vehicle, tau_min=0.2, tau_max=0.8,
                                    max_accel=(2.5, 8.0), command_delay=(0, 3),
                                    odometry=odometry),
        lidar=dataclasses.replace(nominal.lidar, range_noise_std=(0.02, 0.3), dropout=(0.0, 0.4)))
    assert full.partway(nominal, 0.0).lidar == nominal.lidar
    assert full.partway(nominal, 1.0) == full
    half = full.partway(nominal, 0.5)
    assert (half.vehicle.tau_min, half.vehicle.tau_max) == pytest.approx((0.325, 0.625))
    assert half.vehicle.max_accel == pytest.approx((4.25, 7.0))
    assert half.vehicle.command_delay == (0, 2)  # 1.5 rounds half up
    assert half.vehicle.odometry.drift_rms == pytest.approx((0.0, 0.15))
    assert half.vehicle.odometry.yaw_rms_deg == pytest.approx((0.0, 0.25))
    # Read on every tick, not drawn per episode: as built, so running episodes keep theirs.
    assert half.vehicle.odometry.jitter_std == 0.005
    assert half.lidar.range_noise_std == pytest.approx((0.02, 0.16))
    assert half.lidar.dropout == pytest.approx((0.0, 0.2))
    with pytest.raises(ConfigError, match="no value between"):
        interpolated(nominal, dataclasses.replace(nominal, name="other"), 0.5)
    with pytest.raises(ValueError, match="0, 1"):
        interpolated(1.0, 2.0, 1.5)

    env = NavEnv(full, batch_size=64, seed=5, device="cpu")
    for cfg in (full.partway(nominal, 0.0), half):
        env.draw_from(cfg)
        env.reset()
        v, lidar, tau, dropout = cfg.vehicle, cfg.lidar, env.vehicle.tau, env.lidar.dropout
        assert v.tau_min - 1e-6 <= tau.min() <= tau.max() <= v.tau_max + 1e-6
        assert int(env.vehicle.delay.max()) <= v.command_delay[1]
        assert lidar.dropout[0] <= dropout.min() <= dropout.max() <= lidar.dropout[1]
    assert env.vehicle.tau.max() - env.vehicle.tau.min() > 0.2  # the half range, not a value
    assert 0.02 <= env.lidar.noise_std.min() < 0.1 < env.lidar.noise_std.max() <= 0.16
    assert float(env.vehicle.drift_std.max()) * math.sqrt(3.0) <= 0.15 + 1e-6
    # Narrowed to none while episodes run: those that drew a delay still fly it.
    env.draw_from(full)
    env.reset()
    delayed = env.vehicle.delay.clone()
    assert int(delayed.max()) > 0
    env.step(torch.rand(64, 3))
    line = env.vehicle.sent.clone()
    env.draw_from(full.partway(nominal, 0.0))
    env.step(torch.rand(64, 3))
    assert torch.equal(env.vehicle.delay, delayed)
    assert torch.equal(env.vehicle.sent[1:], line[:-1])  # the delay line still moves on
    with pytest.raises(ValueError, match="drawn per episode"):
        env.draw_from(dataclasses.replace(half, world=dataclasses.replace(
            half.world, n_linear=half.world.n_linear + 1)))
    for wider in (dict(command_delay=(0, 4)),
                  dict(odometry=dataclasses.replace(odometry, drift_rms=(0.0, 0.4)))):
        with pytest.raises(ValueError, match="built for"):
            env.draw_from(dataclasses.replace(full, vehicle=dataclasses.replace(full.vehicle,
                                                                                **wider)))
    with pytest.raises(ValueError, match="built for"):
        env.draw_from(dataclasses.replace(full, lidar=dataclasses.replace(
            full.lidar, range_noise_std=(0.02, 0.4))))
