"""Invariances of the perception (hypothesis) and robustness to bad input."""

import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dnav_ros.perception import (
    PerceptionConfig,
    ScanHistory,
    euler_to_matrix,
    observe,
)

pytestmark = pytest.mark.usefixtures("per_point_path")
# per_point_path only selects an implementation, so sharing it across examples is intended.
settings.register_profile(
    "per_point_path", max_examples=25, deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
CFG = PerceptionConfig()
ZERO3 = torch.zeros(1, 3)
FINAL = torch.tensor([True])


def run(scans, cfg=CFG, target=(8.0, 3.0, 1.5), velocity=None, max_points=None):
    """scans: list of (points_body [N,3], rotation [3,3], position [3]); returns last obs."""
    history = ScanHistory(cfg, max_points=max_points)
    for pts, rot, pos in scans:
        valid = None if max_points is None else torch.ones(1, pts.shape[0], dtype=torch.bool)
        history.push(pts[None], valid, rot[None], pos[None])
    pos = scans[-1][2][None]
    vel = ZERO3 if velocity is None else velocity
    return observe(cfg, history, pos, vel, ZERO3, torch.tensor([target]), FINAL)


def world_to_body(world, rot, pos):
    return (world - pos) @ rot


def pose(yaw, pitch=0.0, roll=0.0):
    return euler_to_matrix(torch.tensor(roll), torch.tensor(pitch), torch.tensor(yaw))


def static_world(seed, n=600):
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(n, 3, generator=gen) * torch.tensor([10.0, 10.0, 4.0]) - torch.tensor(
        [3.0, 5.0, 0.0]
    )


seeds = st.integers(0, 10_000)


@settings(settings.get_profile("per_point_path"))
@given(seeds)
def test_permuting_points_changes_nothing(seed):
    world = static_world(seed)
    rot, pos = pose(0.3, 0.05), torch.tensor([0.5, 0.2, 1.2])
    pts = world_to_body(world, rot, pos)
    perm = torch.randperm(len(pts), generator=torch.Generator().manual_seed(seed))
    a, b = run([(pts, rot, pos)]), run([(pts[perm], rot, pos)])
    assert torch.equal(a.depth, b.depth)
    assert torch.equal(a.top_bins, b.top_bins)
    assert torch.equal(a.point_mask, b.point_mask)
    # Samples are the same sets (order among equidistant points may differ).
    sa = a.points[a.point_mask].sort(0).values
    sb = b.points[b.point_mask].sort(0).values
    assert torch.allclose(sa, sb)


@settings(settings.get_profile("per_point_path"))
@given(seeds, st.floats(5.01, 50.0))
def test_points_beyond_sensing_radius_change_nothing(seed, far):
    world = static_world(seed)
    rot, pos = pose(-0.4), torch.tensor([0.0, 0.0, 1.5])
    pts = world_to_body(world, rot, pos)
    gen = torch.Generator().manual_seed(seed + 1)
    direction = torch.nn.functional.normalize(torch.randn(50, 3, generator=gen), dim=1)
    extra = direction * far
    a, b = run([(pts, rot, pos)]), run([(torch.cat((pts, extra)), rot, pos)])
    assert torch.equal(a.depth, b.depth)
    assert torch.equal(a.points, b.points)
    assert torch.equal(a.point_mask, b.point_mask)


@settings(settings.get_profile("per_point_path"))
@given(seeds, st.floats(-math.pi, math.pi))
def test_rotating_world_and_uav_yaw_together_leaves_grid_unchanged(seed, alpha):
    world = static_world(seed)
    target = torch.tensor([8.0, 3.0, 1.5])
    pos = torch.tensor([0.5, -0.5, 1.5])
    rz = pose(alpha)
    rot = pose(0.2, 0.1, -0.05)
    a = run([(world_to_body(world, rot, pos), rot, pos)], target=tuple(target.tolist()))
    # Same body-frame scan, everything in the world rotated by alpha about z.
    rot2, pos2, target2 = rz @ rot, rz @ pos, rz @ target
    b = run([(world_to_body(world, rot, pos), rot2, pos2)], target=tuple(target2.tolist()))
    assert torch.allclose(a.depth, b.depth, atol=1e-4)
    assert torch.allclose(a.state, b.state, atol=1e-4)


@settings(max_examples=15, deadline=None)
@given(seeds)
def test_static_scene_from_moving_uav_has_near_zero_saliency(seed):
    world = static_world(seed, n=3000)
    gen = torch.Generator().manual_seed(seed)
    scans = []
    for k in range(3):
        yaw, pitch, roll = (0.4 * torch.rand(3, generator=gen) - 0.2).tolist()
        rot = pose(yaw, pitch, roll)
        pos = torch.tensor([0.3 * k, 0.1 * k, 1.5 + 0.05 * k])
        scans.append((world_to_body(world, rot, pos), rot, pos))
    obs = run(scans)
    salient = obs.bin_saliency > 1e-4
    if salient.any():
        # The one exception is float rounding at a cell edge: the same world point, aligned
        # from three poses, can land on either side of an edge it sits on (to ~1e-6 rad). Each
        # salient bin must then border such a point (exact angles in float64).
        edge_bins = bins_with_edge_points(world, scans[-1][2], (8.0, 3.0, 1.5), 1e-5)
        assert set(map(tuple, salient[0].nonzero().tolist())) <= edge_bins, (
            obs.bin_saliency.max().item())


def bins_with_edge_points(world, position, target, tolerance) -> set[tuple[int, int]]:
    """Bins (n, m) on either side of every cell edge that a world point within r_s lies
    within ``tolerance`` rad of, in the goal-aligned frame of ``position`` -> ``target``."""
    p = (world.double() - position.double()).numpy()
    psi0 = math.atan2(target[1] - float(position[1]), target[0] - float(position[0]))
    near = np.linalg.norm(p, axis=1) <= CFG.sensing_radius
    u = (np.arctan2(p[:, 1], p[:, 0]) - psi0 + math.pi) / CFG.azimuth_step % CFG.n_azimuth
    v = (np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1])) - math.radians(CFG.elevation_min_deg))
    v = v / CFG.elevation_step
    out = set()
    for uu, vv, ok in zip(u, v, near, strict=True):
        on_u = abs(uu - round(uu)) * CFG.azimuth_step < tolerance
        on_v = abs(vv - round(vv)) * CFG.elevation_step < tolerance
        if not ok or not (on_u or on_v):
            continue
        for du in (-0.5, 0.5) if on_u else (0.0,):
            for dv in (-0.5, 0.5) if on_v else (0.0,):
                cu, cv = int((uu + du) // 1) % CFG.n_azimuth, int((vv + dv) // 1)
                if 0 <= cv < CFG.n_elevation:
                    out.add((cv // CFG.bin_elevation_cells, cu // CFG.bin_azimuth_cells))
    return out


def test_single_moving_obstacle_makes_its_bin_top_1():
    world = static_world(7, n=3000)
    rot, pos = pose(0.0), torch.tensor([0.0, 0.0, 1.5])
    scans = []
    for k in range(3):
        # A small box moving left across the view, at azimuth ~ -90 deg (bin m = 1, n = 0).
        box = torch.rand(60, 3, generator=torch.Generator().manual_seed(k)) * 0.3
        box += torch.tensor([0.2 * k, -2.0, 1.6])
        scans.append((world_to_body(torch.cat((world, box)), rot, pos), rot, pos))
    obs = run(scans, target=(8.0, 0.0, 1.5))
    # The box's cells changed from "far static background" to ~2 m: its bin is the most salient.
    top = obs.top_bins[0, 0].item()
    sampled = obs.points[0, 0, 0][obs.point_mask[0, 0, 0]]
    assert len(sampled) > 0
    assert torch.all((sampled[:, 1] < -1.5) & (sampled[:, 2] > -0.1)), (top, sampled)


def test_batched_matches_single_env_runs():
    scans_per_env = []
    for env in range(3):
        world = static_world(env, n=900)
        seq = []
        for k in range(4):
            rot = pose(0.1 * env + 0.05 * k, 0.02 * k)
            pos = torch.tensor([0.2 * k, 0.1 * env, 1.4])
            seq.append((world_to_body(world, rot, pos), rot, pos))
        scans_per_env.append(seq)
    singles = [run(seq) for seq in scans_per_env]
    history = ScanHistory(CFG, batch_size=3, max_points=900)
    for k in range(4):
        pts = torch.stack([seq[k][0] for seq in scans_per_env])
        rot = torch.stack([seq[k][1] for seq in scans_per_env])
        pos = torch.stack([seq[k][2] for seq in scans_per_env])
        history.push(pts, None, rot, pos)
    pos = torch.stack([seq[-1][2] for seq in scans_per_env])
    target = torch.tensor([[8.0, 3.0, 1.5]] * 3)
    batched = observe(CFG, history, pos, torch.zeros(3, 3), torch.zeros(3, 3), target,
                      torch.ones(3, dtype=torch.bool))
    for i, single in enumerate(singles):
        assert torch.allclose(batched.depth[i], single.depth[0], atol=1e-5)
        assert torch.equal(batched.top_bins[i], single.top_bins[0])
        assert torch.equal(batched.point_mask[i], single.point_mask[0])
        assert torch.allclose(batched.points[i], single.points[0], atol=1e-5)
        assert torch.allclose(batched.state[i], single.state[0], atol=1e-6)


def test_scan_depth_is_observes_newest_grid():
    """scan_depth (the terminal-step D_t, from the scan alone) is observe's depth[:, 0] for a
    history whose newest frame is that scan, to the bit on each path."""
    envs = 3
    history = ScanHistory(CFG, batch_size=envs, max_points=900)
    for k in range(5):
        rot = torch.stack([pose(0.1 * env + 0.05 * k, 0.02 * k) for env in range(envs)])
        scan_pos = torch.tensor([[0.2 * k, 0.1 * env, 1.4] for env in range(envs)])
        pts = torch.stack([world_to_body(static_world(env + k, n=900), rot[env], scan_pos[env])
                           for env in range(envs)])
        history.push(pts, None, rot, scan_pos)
    pos = scan_pos + torch.tensor([0.3, -0.2, 0.1])  # moved since the newest scan
    target = torch.tensor([[8.0, 3.0, 1.5], [-4.0, 6.0, 2.0], [1.0, -9.0, 0.5]])
    obs = observe(CFG, history, pos, torch.zeros(envs, 3), torch.zeros(envs, 3), target,
                  torch.ones(envs, dtype=torch.bool))
    depth = history.ops.scan_depth(CFG, pts, None, rot, scan_pos, pos, target)
    assert (depth < CFG.sensing_radius).sum() > 20 * envs  # the scenes are in range
    assert torch.equal(depth, obs.depth[:, 0])


def test_scanned_and_reset_masks_keep_envs_independent():
    history = ScanHistory(CFG, batch_size=2, max_points=1)
    near, far = torch.tensor([[[1.0, 0, 0]]] * 2), torch.tensor([[[3.0, 0, 0]]] * 2)
    rot, pos = torch.eye(3).expand(2, 3, 3), torch.tensor([[0.0, 0, 1.0]] * 2)
    history.push(near, None, rot, pos)
    history.push(far, None, rot, pos, scanned=torch.tensor([True, False]))
    obs = observe(CFG, history, pos, torch.zeros(2, 3), torch.zeros(2, 3),
                  torch.tensor([[9.0, 0, 1]] * 2), torch.ones(2, dtype=torch.bool))
    ahead = obs.depth[:, :, 0, 18]
    assert ahead[0].tolist() == [3.0, 1.0, 1.0]  # env 0 took the new scan
    assert ahead[1].tolist() == [1.0, 1.0, 1.0]  # env 1 kept its history
    history.push(near, None, rot, pos, reset=torch.tensor([True, False]))
    obs = observe(CFG, history, pos, torch.zeros(2, 3), torch.zeros(2, 3),
                  torch.tensor([[9.0, 0, 1]] * 2), torch.ones(2, dtype=torch.bool))
    assert obs.depth[0, :, 0, 18].tolist() == [1.0, 1.0, 1.0]  # fresh episode: no stale frames


def assert_valid(obs, cfg=CFG):
    for name, tensor in obs._asdict().items():
        if tensor.is_floating_point():
            assert torch.isfinite(tensor).all(), name
    b, t = 1, cfg.history
    assert obs.depth.shape == (b, t, cfg.n_elevation, cfg.n_azimuth)
    assert obs.points.shape == (b, cfg.top_k, t, cfg.n_sample, 3)
    assert obs.point_mask.shape == (b, cfg.top_k, t, cfg.n_sample)
    assert obs.state.shape == (b, cfg.state_dim)
    assert ((obs.depth >= 0) & (obs.depth <= cfg.sensing_radius)).all()


ROT, POS = torch.eye(3), torch.tensor([0.0, 0.0, 1.0])


def test_empty_cloud():
    obs = run([(torch.zeros(0, 3), ROT, POS)])
    assert_valid(obs)
    assert torch.all(obs.depth == CFG.sensing_radius)
    assert not obs.point_mask.any()


def test_all_points_beyond_sensing_radius():
    obs = run([(torch.randn(500, 3) * 100 + 200, ROT, POS)])
    assert_valid(obs)
    assert torch.all(obs.depth == CFG.sensing_radius)


def test_nan_and_inf_points_are_dropped():
    pts = torch.tensor([[1.0, 0, 0], [math.nan, 0, 0], [math.inf, 1, 1], [0, -math.inf, 0]])
    obs = run([(pts, ROT, POS)])
    assert_valid(obs)
    assert (obs.depth[0, 0] < CFG.sensing_radius).sum() == 1


def test_single_point():
    obs = run([(torch.tensor([[0.5, 0.5, 0.2]]), ROT, POS)])
    assert_valid(obs)
    assert obs.point_mask.sum() == CFG.history  # one point, once per frame of its bin


def test_point_at_the_sensor_origin():
    assert_valid(run([(torch.zeros(3, 3), ROT, POS)]))


def test_one_million_points():
    pts = torch.randn(1_000_000, 3) * 4
    obs = run([(pts, ROT, POS)])
    assert_valid(obs)
    assert obs.point_mask.all()


def test_goal_at_uav_position():
    obs = run([(torch.randn(100, 3), ROT, POS)], target=tuple(POS.tolist()))
    assert_valid(obs)
    assert torch.all(obs.state[0, :5] == 0)


def test_history_six_and_top_k_variants():
    for cfg in (PerceptionConfig(history=6), PerceptionConfig(top_k=1), PerceptionConfig(top_k=6)):
        scans = [(torch.randn(300, 3) * 2, ROT, POS + 0.1 * k) for k in range(7)]
        assert_valid(run(scans, cfg=cfg), cfg)


def test_varying_cloud_sizes_resize_the_buffer():
    history = ScanHistory(CFG)
    for n in (10, 5000, 20, 20, 20, 3):
        history.push(torch.randn(1, n, 3), None, torch.eye(3)[None], POS[None])
    # The 5,000-point scan left the window: the buffer shrank to the largest one in it (+25 %).
    assert history.capacity == 25
    assert sorted(history.counts[0].tolist()) == [3, 20, 20]


def test_slowly_growing_clouds_do_not_reallocate_every_scan():
    history = ScanHistory(CFG)
    capacities = set()  # every reallocation changes the capacity
    for k in range(40):  # 1 % more points every scan
        n = int(2000 * 1.01**k)
        history.push(torch.rand(1, n, 3), None, torch.eye(3)[None], POS[None])
        capacities.add(history.capacity)
    assert len(capacities) <= 4
    assert history.capacity >= n


def test_scan_wider_than_a_fixed_history_is_refused():
    history = ScanHistory(CFG, 2, max_points=10)
    with pytest.raises(ValueError, match="20 points"):
        history.push(torch.rand(2, 20, 3), None, torch.eye(3).expand(2, 3, 3), torch.zeros(2, 3))
