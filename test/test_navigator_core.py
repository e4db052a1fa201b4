"""The navigator's ROS-free logic with a fake clock: state machine, staleness, waypoints,
cloud frames and extrinsics, odometry estimation, the model/parameter check."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from ros_helpers import REPO, one_torch_thread, untrained_model  # noqa: F401 (autouse)

from dnav_ros.navigator import NavigatorConfig, NavigatorCore
from dnav_ros.perception import ScanHistory, euler_to_matrix, observe
from dnav_ros.perception.motion import MotionEstimator
from dnav_ros.policy import ModelMismatchError, load_policy

IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    return load_policy(untrained_model(tmp_path_factory.mktemp("model")))


def make_core(policy, **overrides) -> NavigatorCore:
    return NavigatorCore(NavigatorConfig(model=str(policy.path), **overrides), policy)


def cloud(seed: int = 0, n: int = 2000) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.uniform(-4, 4, (n, 3)) * [1, 1, 0.5]).astype(np.float32)


def feed(core: NavigatorCore, t: float, position=(0.0, 0.0, 1.5), points=None) -> None:
    core.on_odom(t, t, "camera_init", np.array(position), IDENTITY_Q)
    if points is not None:
        core.on_cloud(t, t, "body", points)


def test_states_and_stale_inputs_stop_within_one_tick(policy):
    cfg_period, stale = 0.05, 0.3
    core = make_core(policy)
    assert core.tick(0.0).state == "no_goal"
    core.set_targets(np.array([[20.0, 0.0, 1.5]]), "")
    assert core.tick(0.0).state == "no_odometry"
    feed(core, 0.0)
    assert core.tick(0.0).state == "no_cloud"
    feed(core, 0.05, points=cloud())
    result = core.tick(0.05)
    assert result.state == "navigating" and np.linalg.norm(result.velocity) > 0
    assert set(result.latency_ms) == {"push_ms", "perception_ms", "policy_ms", "shield_ms"}
    # Odometry keeps coming, the cloud stops: the first tick past stale_timeout holds still.
    t = 0.05
    while t < 0.05 + stale + 2 * cfg_period:
        t = round(t + cfg_period, 6)
        feed(core, t)
        result = core.tick(t)
        age = t - 0.05
        if age > stale:
            assert result.state == "stale_cloud" and not result.velocity.any(), (age, result)
            break
        assert result.state == "navigating"
    else:
        pytest.fail("cloud never went stale")
    # Odometry stops too; it is reported before the cloud.
    result = core.tick(t + stale + 0.01)
    assert result.state == "stale_odometry" and not result.velocity.any()
    assert result.odom_age == pytest.approx(stale + 0.01)


def test_an_odometry_gap_restarts_the_scan_history(policy):
    """Scans on either side of a gap longer than stale_timeout are not differenced: the
    history restarts from the next scan (all its frames that scan, zero saliency), as the
    simulator's does at a new episode; shorter gaps keep it."""
    core = make_core(policy, stale_timeout=0.3)
    core.set_targets(np.array([[20.0, 0.0, 1.5]]), "")
    for k in range(3):
        feed(core, 0.1 * k, points=cloud(k))
    assert core.tick(0.2).state == "navigating"
    assert int(core.tick(0.2).obs.bin_saliency.count_nonzero()) > 0  # three different scans
    feed(core, 0.45, points=cloud(5))  # 0.25 s gap: kept
    assert int(core.tick(0.45).obs.bin_saliency.count_nonzero()) > 0
    feed(core, 1.5, position=(30.0, 0.0, 1.5), points=cloud(6))  # 1.05 s gap: restarted
    result = core.tick(1.5)
    assert result.state == "navigating"
    assert int(result.obs.bin_saliency.count_nonzero()) == 0
    assert not core.motion.velocity.any()  # no velocity from differencing across the jump


def test_goal_reached_latches_until_a_new_goal(policy):
    core = make_core(policy, goal_tolerance=0.5)
    core.set_targets(np.array([[1.0, 0.0, 1.5]]), "camera_init")
    feed(core, 0.0, position=(0.7, 0.0, 1.5), points=cloud())
    assert core.tick(0.0).state == "goal_reached"
    feed(core, 0.05, position=(0.0, 0.0, 1.5), points=cloud())  # drifted away: still reached
    assert core.tick(0.05).state == "goal_reached"
    assert not core.set_targets(np.array([[1.0, 0.0, 1.5]]), "")  # the same goal again
    assert core.tick(0.05).state == "goal_reached"
    assert core.set_targets(np.array([[5.0, 0.0, 1.5]]), "")
    assert core.tick(0.05).state == "navigating"
    core.set_targets(np.zeros((0, 3)), "")  # an empty path cancels
    assert core.tick(0.05).state == "no_goal"


def test_waypoint_switching(policy):
    core = make_core(policy)
    threshold = policy.perception.waypoint_threshold
    targets = np.array([[2.0, 0.0, 1.5], [4.0, 0.0, 1.5], [6.0, 0.0, 1.5]])
    core.set_targets(targets, "")
    seen = []
    for i, x in enumerate(np.arange(0.0, 6.01, 0.1)):
        t = i * 0.05
        feed(core, t, position=(x, 0.0, 1.5), points=cloud(i % 3) if i % 2 == 0 else None)
        r = core.tick(t)
        seen.append((round(x, 2), r.active, r.state))
    switch_1 = next(x for x, a, _ in seen if a == 1)
    switch_2 = next(x for x, a, _ in seen if a == 2)
    assert switch_1 == pytest.approx(2.0 - threshold + 0.1, abs=0.11)
    assert switch_2 == pytest.approx(4.0 - threshold + 0.1, abs=0.11)
    assert [s for x, _, s in seen if x < 5.4] == ["navigating"] * sum(x < 5.4 for x, _, _ in seen)
    assert seen[-1][2] == "goal_reached" and seen[-1][1] == 2
    # Re-publishing the same list keeps the progress; the active index never goes back.
    core.set_targets(targets, "")
    assert core.tick(seen[-1][0]).active == 2


def test_clouds_in_lidar_and_world_frames_equal_the_body_frame(policy):
    extrinsic = (0.1, -0.05, 0.2, 0.0, 0.3, math.pi / 2)
    points_body = cloud(1)
    position = np.array([3.0, -2.0, 1.2])
    quat = np.array([0.0, 0.0, math.sin(0.4), math.cos(0.4)])  # yaw 0.8 rad
    x, y, z, roll, pitch, yaw = extrinsic
    r_ext = euler_to_matrix(torch.tensor(roll), torch.tensor(pitch), torch.tensor(yaw)).numpy()
    points_lidar = (points_body - np.array([x, y, z])) @ r_ext  # inverse of R p + t
    r_body = euler_to_matrix(torch.tensor(0.0), torch.tensor(0.0), torch.tensor(0.8)).numpy()
    points_world = points_body @ r_body.T + position

    histories = []
    for frame, pts in (("body", points_body), ("livox_frame", points_lidar),
                       ("camera_init", points_world)):
        core = make_core(policy, lidar_extrinsic=extrinsic)
        core.on_odom(0.0, 0.0, "camera_init", position, quat)
        assert core.on_cloud(0.0, 0.0, frame, pts.astype(np.float32))
        histories.append(core.history)
    ref = histories[0].points[0, 0]
    for other in histories[1:]:
        np.testing.assert_allclose(other.points[0, 0], ref, atol=2e-4)
    with pytest.raises(ValueError, match="frame_id 'map'"):
        make_core(policy).on_cloud(0.0, 0.0, "map", points_body)


def test_cloud_waits_for_its_odometry_pose(policy):
    core = make_core(policy, pose_wait=0.1)
    feed(core, 0.0, position=(0.0, 0.0, 1.5))
    assert not core.on_cloud(0.05, 0.05, "body", cloud())  # newer than any pose: waits
    assert core.on_odom(0.06, 0.05, "camera_init", np.array([1.0, 0.0, 1.5]), IDENTITY_Q)
    assert float(core.history.positions[0, 0, 0]) == pytest.approx(1.0)  # its own pose
    # A cloud whose odometry never comes is pushed with the latest pose after pose_wait.
    assert not core.on_cloud(0.2, 0.5, "body", cloud())
    core.tick(0.25)
    assert core.pending is not None
    core.tick(0.31)
    assert core.pending is None and core.cloud_received == 0.2


def test_matches_the_batched_perception(policy):
    """The core's tick is exactly ScanHistory + observe + the module on the same inputs."""
    core = make_core(policy)
    goal = np.array([[10.0, 3.0, 1.5]])
    core.set_targets(goal, "")
    points = cloud(2)
    feed(core, 0.0, position=(0.0, 0.0, 1.5), points=points)
    result = core.tick(0.0)
    history = ScanHistory(policy.perception)
    history.push(torch.from_numpy(points)[None], None, torch.eye(3)[None],
                 torch.tensor([[0.0, 0.0, 1.5]]))
    obs = observe(policy.perception, history, torch.tensor([[0.0, 0.0, 1.5]]),
                  torch.zeros(1, 3), torch.zeros(1, 3), torch.tensor(goal, dtype=torch.float32),
                  torch.tensor([True]))
    torch.testing.assert_close(result.obs.depth, obs.depth)
    torch.testing.assert_close(result.obs.state, obs.state)


def test_speed_cap_only_lowers_the_models_v_max(policy):
    """v_max is the sidecar's; speed_cap clips the command's norm below it, keeps its direction,
    and is refused above it."""
    with pytest.raises(ModelMismatchError, match=r"speed_cap=3.5 exceeds .* max_speed=3.0"):
        make_core(policy, speed_cap=3.5)
    assert make_core(policy).speed_limit == policy.perception.max_speed == 3.0
    velocities = []
    for cap in (0.0, 0.01):
        core = make_core(policy, speed_cap=cap)
        core.set_targets(np.array([[10.0, 3.0, 1.5]]), "")
        feed(core, 0.0, position=(0.0, 0.0, 1.5), points=cloud(2))
        velocities.append(core.tick(0.0).velocity)
    free, capped = velocities
    assert np.linalg.norm(free) > 0.01
    np.testing.assert_allclose(capped, free * 0.01 / np.linalg.norm(free), rtol=1e-6)


def test_invalid_parameters_are_refused():
    with pytest.raises(ValueError, match="tick_source"):
        NavigatorConfig(tick_source="cloud")
    with pytest.raises(ValueError, match="lidar_extrinsic"):
        NavigatorConfig(lidar_extrinsic=(0.0, 1.0))


def test_bad_odometry_is_rejected_without_corrupting_state(policy):
    core = make_core(policy)
    feed(core, 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        core.on_odom(0.05, 0.05, "camera_init", np.array([np.nan, 0, 0]), IDENTITY_Q)
    with pytest.raises(ValueError, match="zero quaternion"):
        core.on_odom(0.05, 0.05, "camera_init", np.zeros(3), np.zeros(4))
    assert np.isfinite(core.motion.position).all()
    with pytest.raises(ValueError, match="frame"):
        core.set_targets(np.array([[1.0, 2.0, 3.0]]), "map")


def test_motion_estimator_differentiates_and_filters():
    est = MotionEstimator(velocity_tau=0.1, accel_tau=0.2, max_gap=0.3)
    v = np.array([1.0, -2.0, 0.5])
    for i in range(60):  # 3 s of 20 Hz FAST-LIO odometry: pose only, twist all zero
        t = i * 0.05
        est.update(t, v * t, np.zeros(3))
    np.testing.assert_allclose(est.velocity[0], v, atol=1e-3)
    np.testing.assert_allclose(est.acceleration[0], 0.0, atol=1e-2)
    assert not est.twist_seen
    # Constant acceleration is tracked (with the filters' lag).
    est = MotionEstimator(0.05, 0.05, 0.3)
    a = np.array([0.0, 1.0, 0.0])
    for i in range(100):
        t = i * 0.02
        est.update(t, 0.5 * a * t * t)
    np.testing.assert_allclose(est.acceleration[0], a, atol=0.05)
    # A gap restarts: no velocity spike from differencing across it.
    est.update(10.0, np.array([100.0, 0.0, 0.0]))
    assert not est.velocity.any()


def test_motion_estimator_uses_a_filled_twist():
    est = MotionEstimator(velocity_tau=0.0, accel_tau=0.0, max_gap=0.3)
    est.update(0.0, np.zeros(3), np.array([2.0, 0.0, 0.0]))
    est.update(0.05, np.zeros(3), np.array([2.0, 0.0, 0.0]))  # the pose disagrees: twist wins
    assert est.twist_seen
    np.testing.assert_allclose(est.velocity[0], [2.0, 0.0, 0.0])


def test_motion_estimator_is_batched_with_independent_envs():
    """The simulator's use: B vehicles in one call, a restart of one leaves the others alone,
    a repeated stamp is ignored, and each env matches a batch-of-one estimator fed its data."""
    v = np.array([[1.0, 0.0, 0.0], [0.0, -2.0, 1.0], [0.5, 0.5, 0.0]])
    batch = MotionEstimator(0.1, 0.2, max_gap=0.3, batch_size=3)
    single = [MotionEstimator(0.1, 0.2, max_gap=0.3) for _ in range(3)]
    for i in range(40):
        t = i * 0.05
        stamps = np.array([t, t, 0.0 if i < 20 else t])  # env 2: a duplicate stamp for 1 s
        positions = v * stamps[:, None]
        if i == 30:
            batch.reset(np.array([False, True, False]))
            single[1].reset()
        batch.update(stamps, positions)
        for e in range(3):
            single[e].update(stamps[e], positions[e])
    for e in range(3):
        np.testing.assert_array_equal(batch.velocity[e], single[e].velocity[0])
        np.testing.assert_array_equal(batch.acceleration[e], single[e].acceleration[0])
    np.testing.assert_allclose(batch.velocity[0], v[0], atol=1e-3)
    # env 1 restarted 0.45 s ago: at rest then, the filter has caught up most of the way.
    assert 0.9 * 2.0 < -batch.velocity[1, 1] < 2.0
    # env 2 sat on one stamp (no spike), then moved for a second.
    np.testing.assert_allclose(batch.velocity[2], v[2], atol=0.05)


def test_config_defaults_are_one_source():
    cfg = NavigatorConfig()
    assert cfg.rate_hz == 20.0 and cfg.stale_timeout == 0.3
    for f in dataclasses.fields(NavigatorConfig):
        assert f.metadata["doc"], f"{f.name} has no description"


def test_warm_up_touches_no_navigation_state(policy):
    """The start-up warm-up (kernel compilation, TorchScript passes) runs on its own scans:
    the core still has no cloud and holds still for that reason."""
    core = make_core(policy)
    assert core.warm_up() > 0
    assert int(core.history.filled.sum()) == 0 and core.cloud_received is None
    core.set_targets(np.array([[5.0, 0.0, 1.0]]), "")
    core.on_odom(0.0, 0.0, "camera_init", np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(3))
    assert core.tick(0.01).state == "no_cloud"


def test_after_the_warm_up_a_flight_meets_no_kernel_it_has_not_got_ready():
    """The shipped model's core in a fresh process: after warm_up, a flight through waypoints,
    every cloud frame, the shield's wall and mover, an odometry gap and a clock jump needs no
    numba kernel the warm-up did not compile or load (one compiled in flight stalls that tick
    for a second or more on this machine, and a stop request waiting behind it)."""
    probe = subprocess.run([sys.executable, str(Path(__file__).with_name("warm_up_probe.py"))],
                           capture_output=True, text=True, timeout=300, cwd=REPO,
                           env={**os.environ, "PYTHONPATH": str(REPO)})
    assert probe.returncode == 0, probe.stderr[-3000:]
    flight = json.loads(probe.stdout.splitlines()[-1])
    # The flight went where it was meant to: through the waypoints to the goal, the shield
    # slowing it and seeing the face move.
    assert flight["kernels"] > 20 and flight["active"] == 2, flight
    assert {"navigating", "goal_reached"} <= set(flight["states"]), flight
    assert flight["interventions"] > 0 and flight["moving"] > 0, flight
    assert flight["late"] == [], flight


def test_a_body_frame_twist_is_rotated_into_the_world(policy):
    """REP-105: an Odometry twist is in the child frame. Yawed 90 deg, 2 m/s body-forward is
    2 m/s world +y; the same numbers flagged as world-frame stay +x."""
    yaw90 = np.array([0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    for in_body, expected in ((True, [0.0, 2.0, 0.0]), (False, [2.0, 0.0, 0.0])):
        core = make_core(policy)
        core.on_odom(0.0, 0.0, "camera_init", np.zeros(3), yaw90, np.array([2.0, 0.0, 0.0]),
                     twist_in_body=in_body)
        np.testing.assert_allclose(core.motion.velocity[0], expected, atol=1e-6)


def patch(x: float, half: float = 0.3, step: float = 0.03) -> np.ndarray:
    """A square of points facing the UAV at x metres ahead (a box's face)."""
    g = np.arange(-half, half + 1e-9, step)
    y, z = np.meshgrid(g, g)
    return np.stack((np.full(y.size, x), y.ravel(), z.ravel()), 1).astype(np.float32)


def fixed_policy(core: NavigatorCore, action) -> None:
    """The policy replaced by one that always asks for ``action`` (goal-aligned, normalised),
    so that what the shield does to a known command can be checked."""
    policy = core.policy
    core.policy = type("Fixed", (), {"perception": policy.perception, "path": policy.path,
                                     "act": lambda self, obs: torch.tensor([action])})()


@pytest.mark.parametrize("on", [True, False])
def test_the_shield_slows_a_command_into_a_wall_and_off_passes_it_exactly(policy, on):
    """Flying 3 m/s at a wall 1.2 m ahead, the policy asking for full speed on: the shield
    sends a slower command along the same line (the policy's kept beside it); off, the node
    sends exactly the policy's command."""
    core = make_core(policy, shield=on)
    fixed_policy(core, [1.0, 0.0, 0.0])
    core.set_targets(np.array([[20.0, 0.0, 1.5]]), "")
    wall = patch(1.2, half=2.0, step=0.05)
    for t in (0.0, 0.1, 0.2):
        core.on_odom(t, t, "camera_init", np.array([0.0, 0, 1.5]), IDENTITY_Q,
                     np.array([3.0, 0, 0]))
        core.on_cloud(t, t, "body", wall)
    result = core.tick(0.21)
    assert result.state == "navigating"
    if not on:
        assert result.shield is None and result.policy_velocity is None
        np.testing.assert_array_equal(result.velocity, [3.0, 0.0, 0.0])
        return
    np.testing.assert_allclose(result.policy_velocity, [3.0, 0.0, 0.0], atol=1e-6)
    assert result.shield.reason in ("adjusted", "no_safe_command")
    assert result.velocity[0] < 3.0 - 0.5 and core.interventions == 1
    assert "shield" in result.reason and result.latency_ms["shield_ms"] > 0


def test_the_shield_passes_a_command_in_open_space_unchanged(policy):
    core = make_core(policy)
    fixed_policy(core, [0.7, 0.2, 0.0])
    core.set_targets(np.array([[20.0, 0.0, 1.5]]), "")
    far = cloud() * 3 + np.float32([30.0, 0.0, 0.0])  # nothing within 4 m
    for t in (0.0, 0.1, 0.2):
        feed(core, t, points=far)
    result = core.tick(0.2)
    assert result.shield.reason == "clear" and core.interventions == 0
    np.testing.assert_array_equal(result.velocity, result.policy_velocity)


def test_the_shield_sees_what_moves_between_the_historys_scans(policy):
    """A face coming head-on at 2 m/s over three 10 Hz scans: the shield's motion estimate,
    run on the history's current scan and the one two back with their stamps' interval,
    takes its points as moving; the same face standing still moves nothing."""
    for speed, moving in ((2.0, True), (0.0, False)):
        core = make_core(policy)
        fixed_policy(core, [0.0, 0.0, 0.0])
        core.set_targets(np.array([[20.0, 0.0, 1.5]]), "")
        for t in (0.0, 0.1, 0.2):
            feed(core, t, points=patch(3.0 - speed * t))
        info = core.tick(0.2).shield
        assert (info.moving > 0) == moving, (speed, info)
