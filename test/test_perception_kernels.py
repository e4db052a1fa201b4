"""The numba kernels (CPU default) against the torch reference on LiDAR-sized inputs.

The hand-computed and property tests run on both paths already (the per_point_path fixture);
this checks the two agree point for point on realistic clouds, through the serial (a batch of
one) and the parallel (many envs) launches.
"""

import dataclasses
import itertools
import math

import numpy as np
import pytest
import torch

from dnav_ros.eval.scan_sequence import scan_sequence
from dnav_ros.perception import (
    PerceptionConfig,
    ScanHistory,
    kernels,
    observe,
)
from dnav_ros.perception.backends import numba as numba_backend
from dnav_ros.perception.backends import torch as torch_backend
from dnav_ros.perception.frames import reference_yaw, yaw_matrix
from dnav_ros.perception.history import FAR
from dnav_ros.perception.projection import Projection, project
from dnav_ros.perception.saliency import BinSamples, sample_bins

CFG = PerceptionConfig()


def filled_history(envs: int, compact: bool) -> tuple[ScanHistory, torch.Tensor, torch.Tensor]:
    """Three 20,000-point scans per env (a different scene each), and the tick's offsets and
    reference yaws."""
    history = ScanHistory(CFG, envs, max_points=None if compact else 20000)
    seqs = [list(itertools.islice(scan_sequence(20000, seed=i), 3)) for i in range(envs)]
    for k in range(3):
        history.push(
            torch.stack([s[k].points_body for s in seqs]), None,
            torch.stack([s[k].rotation for s in seqs]), torch.stack([s[k].position for s in seqs]),
        )
    position = torch.stack([s[-1].position for s in seqs])
    goal = position + torch.tensor([[30.0, 0.0, 0.0]]) + torch.linspace(-20, 20, envs)[:, None]
    return history, history.positions - position[:, None], reference_yaw(position, goal)


def distance_to_cell_edge(xyz: np.ndarray, psi0: float) -> np.ndarray:
    """Angular distance (rad) of each point [3,N] to its nearest azimuth or elevation edge."""
    x, y, z = xyz.astype(np.float64)
    azimuth = (np.arctan2(y, x) - psi0 + math.pi) / CFG.azimuth_step
    elevation = (np.arctan2(z, np.hypot(x, y)) - math.radians(CFG.elevation_min_deg))
    elevation /= CFG.elevation_step
    to_edge = np.minimum(
        np.abs(azimuth - np.round(azimuth)) * CFG.azimuth_step,
        np.abs(elevation - np.round(elevation)) * CFG.elevation_step,
    )
    return to_edge


@pytest.mark.parametrize("envs,compact", [(1, True), (4, False)], ids=["serial", "parallel"])
def test_grid_matches_torch(envs, compact):
    history, offsets, psi0 = filled_history(envs, compact)
    fast = Projection(*kernels.grid(CFG, history.points, offsets, psi0))
    ref = project(CFG, history.points, offsets, psi0)
    # Stopping at the stored counts (what observe does) skips only padding.
    counted = Projection(*kernels.grid(CFG, history.points, offsets, psi0, history.counts))
    assert torch.equal(counted.depth, fast.depth) and torch.equal(counted.point_bin, fast.point_bin)
    assert fast.depth.shape == ref.depth.shape
    assert torch.allclose(fast.depth, ref.depth, atol=1e-5)
    differ = (fast.point_bin.long() != ref.point_bin).nonzero().tolist()
    gridded = int((ref.point_bin < CFG.n_bins).sum())
    assert gridded > 10_000 * envs  # a good share of the points lies inside r_s and the FOV
    assert len(differ) <= 1e-4 * history.points[..., 0, :].numel()
    for b, t, i in differ:  # only float rounding at a cell edge may disagree
        xyz = (history.points[b, t, :, i] + offsets[b, t]).numpy()[:, None]
        assert distance_to_cell_edge(xyz, float(psi0[b]))[0] < 1e-5


@pytest.mark.parametrize("envs,compact", [(1, True), (4, False)], ids=["serial", "parallel"])
def test_sampling_matches_torch(envs, compact):
    history, offsets, psi0 = filled_history(envs, compact)
    point_bin = kernels.grid(CFG, history.points, offsets, psi0)[1]
    gen = torch.Generator().manual_seed(envs)
    selected = torch.stack([torch.randperm(CFG.n_bins, generator=gen)[: CFG.top_k]
                            for _ in range(envs)])
    fast = BinSamples(*kernels.sample(CFG, history.points, offsets, point_bin, selected))
    ref = sample_bins(CFG, history.points, offsets, point_bin, selected)
    counted = BinSamples(*kernels.sample(CFG, history.points, offsets, point_bin, selected,
                                         history.counts))
    assert torch.equal(counted.points, fast.points) and torch.equal(counted.mask, fast.mask)
    assert torch.equal(fast.mask, ref.mask)
    assert fast.mask.any(-1).sum() >= envs * 3  # some selected bins hold points
    xyz = (history.points + offsets[..., None]).double()
    for b, t, k in itertools.product(range(envs), range(3), range(CFG.top_k)):
        members = xyz[b, t][:, point_bin[b, t] == selected[b, k]].T
        centroid = members.mean(0) if len(members) else torch.zeros(3)
        nearest = members[(members - centroid).norm(dim=1).argsort()[: CFG.n_sample]]
        n = len(nearest)
        assert int(fast.mask[b, t, k].sum()) == n
        # The kernel picks exactly the brute-force N_sample nearest, nearest first ...
        assert torch.allclose(fast.points[b, t, k, :n].double(), nearest, atol=1e-6)
        assert not fast.points[b, t, k, n:].any()
        # ... and torch the same up to near-ties, which its float32 |x|^2 - 2x.c + |c|^2 can
        # swap: its points are as near, rank by rank.
        near_ref = (ref.points[b, t, k, :n].double() - centroid).norm(dim=1).sort().values
        assert torch.allclose(near_ref, (nearest - centroid).norm(dim=1), atol=1e-5)


def test_levelled_history_matches_torch(choose_path):
    """Eq. 2's levelling, NaN/inf and radius drops of ScanHistory.push on both paths."""
    cloud = next(iter(scan_sequence(20000, seed=5)))
    body = cloud.points_body.clone()
    body[::97] = float("nan")
    body[1::89, 2] = float("inf")
    valid = torch.rand(1, len(body), generator=torch.Generator().manual_seed(0)) > 0.1
    stored = {}
    for path in ("numba", "torch"):
        choose_path(path)
        for envs, compact in ((1, True), (2, False)):
            history = ScanHistory(CFG, envs, max_points=None if compact else 20000)
            history.push(body.expand(envs, -1, -1), valid.expand(envs, -1),
                         cloud.rotation.expand(envs, 3, 3), cloud.position.expand(envs, 3))
            # Both paths store the kept points first and the sentinel after them.
            for b in range(envs):
                count = int(history.counts[b, 0])
                assert (history.points[b, 0, :, :count] < FAR).all()
                assert (history.points[b, 0, :, count:] == FAR).all()
            kept = history.points[0, 0][:, history.points[0, 0, 0] < FAR]
            order = kept[0].argsort()  # the kernel keeps order, torch's batched path positions
            stored[path, envs] = (kept[:, order], history.counts.clone())
    for envs in (1, 2):
        fast, ref = stored["numba", envs], stored["torch", envs]
        assert torch.equal(fast[1], ref[1])
        assert 0 < int(fast[1][0, 0]) < len(body) * 0.9
        assert torch.allclose(fast[0], ref[0], atol=1e-5)


@pytest.mark.parametrize("history", [1, 3, 6])
def test_saliency_and_top_k_match_torch(history):
    """Eqs. 6-7 and the Top-K choice, including the all-ties case of a static scene."""
    from dnav_ros.perception.saliency import bin_saliency, cell_saliency, top_bins

    cfg = PerceptionConfig(history=history)
    gen = torch.Generator().manual_seed(history)
    depth_slots = (torch.rand(5, history, 6, 36, generator=gen) * 5.0).clamp(max=5.0)
    depth_slots[0] = depth_slots[0, :1]  # env 0: a static scene, S = 0 everywhere
    depth_slots[1] = 5.0  # env 1: nothing in range either
    order = torch.stack([torch.roll(torch.arange(history), -j) for j in range(5)])
    depth, bins, selected = kernels.saliency(cfg, depth_slots, order)
    ref_depth = depth_slots.gather(1, order[:, :, None, None].expand(-1, -1, 6, 36))
    ref_bins = bin_saliency(cfg, cell_saliency(ref_depth))
    assert torch.equal(depth, ref_depth)
    assert torch.allclose(bins, ref_bins, atol=1e-6)
    assert torch.equal(selected, top_bins(cfg, ref_bins, ref_depth[:, 0]))


def test_goal_frame_matches_torch():
    gen = torch.Generator().manual_seed(0)
    points = torch.randn(2, 3, 3, 16, 3, generator=gen)
    mask = torch.rand(2, 3, 3, 16, generator=gen) > 0.3
    order = torch.tensor([[2, 1, 0], [0, 2, 1]])
    psi0 = torch.tensor([0.7, -2.9])
    out, out_mask = kernels.goal_frame(points, mask, order, psi0)
    idx = order[:, :, None, None]
    ref = points.gather(1, idx[..., None].expand(2, 3, 3, 16, 3)).transpose(1, 2)
    ref = torch.bmm(ref.reshape(2, -1, 3), yaw_matrix(psi0)).reshape(2, 3, 3, 16, 3)
    assert torch.allclose(out, ref, atol=1e-5)
    assert torch.equal(out_mask, mask.gather(1, idx.expand(2, 3, 3, 16)).transpose(1, 2))


def test_goal_state_matches_torch():
    """psi_0, eq. 3's offsets, the frame order and eq. 8's state, incl. a target reached."""
    from dnav_ros.perception.waygoal import way_goal_state

    gen = torch.Generator().manual_seed(1)
    position = torch.randn(4, 3, generator=gen) * 10
    velocity, acceleration = torch.randn(2, 4, 3, generator=gen)
    target = torch.randn(4, 3, generator=gen) * 10
    target[3] = position[3]  # on its target: e_hat = 0, no NaN
    final = torch.tensor([True, False, True, False])
    history = ScanHistory(CFG, 4, max_points=8)
    history.positions = torch.randn(4, 3, 3, generator=gen)
    history.head = torch.tensor([0, 1, 2, 1])
    psi0, offsets, order, state = kernels.goal_state(
        CFG, history.positions, history.head, position, velocity, acceleration, target, final)
    ref_psi0 = reference_yaw(position, target)
    assert torch.allclose(psi0, ref_psi0, atol=1e-6)
    assert torch.allclose(offsets, history.positions - position[:, None], atol=1e-6)
    assert torch.equal(order, history.order())
    ref = way_goal_state(position, velocity, acceleration, target, final,
                         yaw_matrix(ref_psi0), CFG.max_speed)
    assert torch.allclose(state, ref, atol=1e-5)
    assert not state[3, :3].any() and torch.isfinite(state).all()


def test_scan_depth_matches_a_one_frame_history():
    """The terminal-step D_t: the kernel's one call gives observe's grid of a one-frame
    history holding that scan, to the bit, and the torch path's up to cell-edge rounding."""
    one = dataclasses.replace(CFG, history=1)
    seqs = [next(iter(scan_sequence(20000, seed=i))) for i in range(3)]
    body = torch.stack([s.points_body for s in seqs])
    valid = torch.rand(body.shape[:2], generator=torch.Generator().manual_seed(2)) > 0.2
    rotation = torch.stack([s.rotation for s in seqs])
    scan_position = torch.stack([s.position for s in seqs])
    position = scan_position + torch.tensor([[0.4, -0.3, 0.1], [0.0, 0.0, 0.0], [-1.0, 0.5, 0.2]])
    target = position + torch.tensor([[20.0, 5.0, 0.0], [-3.0, -9.0, 1.0], [0.0, 30.0, -0.5]])
    history = ScanHistory(one, 3, max_points=20000, backend="numba")
    history.push(body, valid, rotation, scan_position)
    expected = observe(one, history, position, torch.zeros(3, 3), torch.zeros(3, 3), target,
                       torch.ones(3, dtype=torch.bool)).depth[:, 0]
    fast = numba_backend.scan_depth(CFG, body, valid, rotation, scan_position, position, target)
    ref = torch_backend.scan_depth(CFG, body, valid, rotation, scan_position, position, target)
    assert (expected < CFG.sensing_radius).sum() > 40 * 3  # the scenes are in range
    assert torch.equal(fast, expected)
    # torch's float32 atan2/asin may put a point within ~1e-6 rad of a cell edge across it.
    assert int((~torch.isclose(ref, fast, atol=1e-5)).sum()) <= 3


def test_action_to_velocity_matches_torch():
    """Sec. III.F's scaling on both paths: per-axis clamp, the norm clamp to v_max, the
    rotation by psi_0, and NaN kept (the navigator holds on a non-finite command)."""
    gen = torch.Generator().manual_seed(5)
    action = torch.randn(500, 3, generator=gen) * 1.5  # many beyond [-1, 1]
    action[7, 1] = float("nan")
    psi0 = (torch.rand(500, generator=gen) * 2 - 1) * math.pi
    out = {}
    for path, backend in (("numba", numba_backend), ("torch", torch_backend)):
        out[path] = backend.action_to_velocity(action, psi0, 3.0)
    torch.testing.assert_close(out["numba"], out["torch"], atol=1e-5, rtol=1e-5, equal_nan=True)
    assert out["numba"][7].isnan().all() and torch.isfinite(out["numba"][8:]).all()
    speed = out["torch"].norm(dim=-1)
    assert speed[8:].max() <= 3.0 + 1e-5 and (speed[8:] > 2.999).any()


def test_the_backend_is_chosen_once_by_device_with_one_override(monkeypatch):
    from dnav_ros.backend import OVERRIDE, choose

    monkeypatch.delenv(OVERRIDE, raising=False)
    assert choose("cpu") == "numba" and choose("cuda:0") == "torch"
    assert choose("cpu", "torch") == "torch"
    monkeypatch.setenv(OVERRIDE, "torch")
    assert choose("cpu") == "torch" and ScanHistory(CFG).backend == "torch"
    assert choose("cpu", "numba") == "numba"  # the constructor's argument wins
    with pytest.raises(ValueError, match="CPU tensors"):
        choose("cuda:0", "numba")
    with pytest.raises(ValueError, match="expected one of"):
        choose("cpu", "jax")
