"""Each perception equation (eqs. 2-8) against small hand-computed cases."""

import math

import pytest
import torch

from dnav_ros.perception import (
    PerceptionConfig,
    ScanHistory,
    euler_to_matrix,
    kernels,
    observe,
    way_goal_state,
)
from dnav_ros.perception import backends as perception_backends
from dnav_ros.perception.frames import yaw_matrix
from dnav_ros.perception.projection import Projection, project
from dnav_ros.perception.saliency import (
    BinSamples,
    bin_saliency,
    cell_saliency,
    sample_bins,
    top_bins,
)

pytestmark = pytest.mark.usefixtures("per_point_path")
CFG = PerceptionConfig()
EYE = torch.eye(3)[None]
ZERO3 = torch.zeros(1, 3)


def grid_of(points_body, rotation=EYE, position=None, target=(10.0, 0.0, 1.0), cfg=CFG):
    """Depth grid of the current frame for one scan (all history slots filled with it)."""
    position = torch.tensor([[0.0, 0.0, 1.0]]) if position is None else position
    history = ScanHistory(cfg)
    history.push(torch.tensor(points_body, dtype=torch.float32)[None], None, rotation, position)
    obs = observe(
        cfg, history, position, ZERO3, ZERO3, torch.tensor([target]), torch.tensor([True])
    )
    return obs


def cell_of(azimuth_deg: float, elevation_deg: float, cfg=CFG) -> tuple[int, int]:
    """(v, u) by eq. 5 for a goal-aligned direction, computed by hand."""
    u = math.floor((math.radians(azimuth_deg) + math.pi) / cfg.azimuth_step) % cfg.n_azimuth
    v = math.floor(math.radians(elevation_deg - cfg.elevation_min_deg) / cfg.elevation_step)
    return v, u


def test_eq2_yaw_into_goal_frame():
    # UAV yawed +90 deg; a point 2 m ahead of its nose is at world +y. The goal is also at +y,
    # so psi_0 = 90 deg and the point lies straight ahead in the goal-aligned frame (u = W/2).
    rotation = euler_to_matrix(
        torch.tensor([0.0]), torch.tensor([0.0]), torch.tensor([math.pi / 2])
    )
    obs = grid_of([[2.0, 0.0, 0.0]], rotation, target=(0.0, 10.0, 1.0))
    assert obs.psi0.item() == pytest.approx(math.pi / 2)
    v, u = cell_of(0.0, 0.0)
    assert (v, u) == (0, 18)
    assert obs.depth[0, 0, v, u].item() == pytest.approx(2.0, abs=1e-5)
    assert (obs.depth[0, 0] < CFG.sensing_radius).sum() == 1


def test_eq2_attitude_compensation():
    # Pitched nose-down by 20 deg (positive pitch about y in FLU), a body point 3 m ahead is
    # seen below the horizon: world elevation -20 deg -> outside the [-7, 52] FOV; pitched
    # nose-up instead it sits at +20 deg elevation.
    up = euler_to_matrix(
        torch.tensor([0.0]), torch.tensor([-math.radians(20)]), torch.tensor([0.0])
    )
    obs = grid_of([[3.0, 0.0, 0.0]], up)
    v, u = cell_of(0.0, 20.0)
    assert obs.depth[0, 0, v, u].item() == pytest.approx(3.0, abs=1e-5)
    down = euler_to_matrix(
        torch.tensor([0.0]), torch.tensor([math.radians(20)]), torch.tensor([0.0])
    )
    assert (grid_of([[3.0, 0.0, 0.0]], down).depth < CFG.sensing_radius).sum() == 0


def test_quaternion_matches_euler(per_point_path):
    roll, pitch, yaw = torch.tensor([0.1]), torch.tensor([-0.2]), torch.tensor([2.5])
    cy, sy = math.cos(1.25), math.sin(1.25)
    cp, sp = math.cos(-0.1), math.sin(-0.1)
    cr, sr = math.cos(0.05), math.sin(0.05)
    q = torch.tensor([[
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]])
    expected = euler_to_matrix(roll, pitch, yaw)
    to_matrix = perception_backends.get(per_point_path).quaternion_to_matrix
    assert torch.allclose(to_matrix(q), expected, atol=1e-6)
    # Normalised first: a denormalised message (x2) gives the same rotation.
    assert torch.allclose(to_matrix(2 * q[0]), expected[0], atol=1e-6)


def test_truncation_at_sensing_radius():
    obs = grid_of([[4.9, 0.0, 0.0], [5.1, 1.0, 0.0]])
    assert (obs.depth[0, 0] < CFG.sensing_radius).sum() == 1


def test_eq3_history_alignment_is_a_translation():
    # Scan 1 taken at x = 0 sees a point at world x = 3; the UAV then moves to x = 1. In the
    # current frame that old point is 2 m ahead.
    history = ScanHistory(CFG)
    history.push(torch.tensor([[[3.0, 0.0, 0.0]]]), None, EYE, torch.tensor([[0.0, 0.0, 1.0]]))
    history.push(torch.tensor([[[1.0, 0.0, 0.0]]]), None, EYE, torch.tensor([[1.0, 0.0, 1.0]]))
    pos = torch.tensor([[1.0, 0.0, 1.0]])
    goal = torch.tensor([[10.0, 0.0, 1.0]])
    obs = observe(CFG, history, pos, ZERO3, ZERO3, goal, torch.tensor([True]))
    v, u = cell_of(0.0, 0.0)
    assert obs.depth[0, 0, v, u].item() == pytest.approx(1.0, abs=1e-5)  # current scan
    assert obs.depth[0, 1, v, u].item() == pytest.approx(2.0, abs=1e-5)  # aligned previous
    assert obs.depth[0, 2, v, u].item() == pytest.approx(2.0, abs=1e-5)  # filled at start


def test_eq4_eq5_cell_indices_and_min_range():
    # Two points in one cell (az 45 deg, el 30 deg): the cell keeps the nearer one.
    def at(r, az, el):
        a, e = math.radians(az), math.radians(el)
        return [r * math.cos(e) * math.cos(a), r * math.cos(e) * math.sin(a), r * math.sin(e)]

    obs = grid_of([at(3.0, 45.0, 30.0), at(2.0, 46.0, 31.0), at(4.0, -165.0, 50.0)])
    v, u = cell_of(45.0, 30.0)
    assert obs.depth[0, 0, v, u].item() == pytest.approx(2.0, abs=1e-5)
    v2, u2 = cell_of(-165.0, 50.0)
    assert (v2, u2) == (5, 1)
    assert obs.depth[0, 0, v2, u2].item() == pytest.approx(4.0, abs=1e-5)
    assert (obs.depth[0, 0] < CFG.sensing_radius).sum() == 2
    assert torch.all(obs.depth[0, 0][obs.depth[0, 0] >= CFG.sensing_radius] == CFG.sensing_radius)


@pytest.mark.parametrize("elevation", [-8.0, 53.0, 89.0, -60.0])
def test_vertical_fov_filter(elevation):
    e = math.radians(elevation)
    obs = grid_of([[2 * math.cos(e), 0.0, 2 * math.sin(e)]])
    assert (obs.depth < CFG.sensing_radius).sum() == 0


def test_eq6_two_term_saliency():
    d = torch.full((1, 3, 6, 36), 5.0)
    d[0, 0, 2, 3], d[0, 1, 2, 3], d[0, 2, 2, 3] = 1.0, 2.0, 4.0
    s = cell_saliency(d)
    assert s[0, 2, 3].item() == pytest.approx(abs(1 - 2) + abs(2 - 4))
    assert s.sum().item() == pytest.approx(3.0)


def test_eq7_bin_max_and_top_k():
    s = torch.zeros(1, 6, 36)
    s[0, 0, 0] = 1.0  # bin (n=0, m=0) -> index 0
    s[0, 1, 7] = 0.5  # bin (0, 1) -> 1
    s[0, 1, 8] = 3.0  # same bin, max wins
    s[0, 5, 35] = 2.0  # bin (1, 5) -> 11
    bins = bin_saliency(CFG, s)
    assert bins.shape == (1, 2, 6)
    assert bins[0, 0, 1].item() == 3.0
    empty = torch.full((1, 6, 36), CFG.sensing_radius)
    assert top_bins(CFG, bins, empty).tolist() == [[1, 11, 0]]
    k1 = PerceptionConfig(top_k=1)
    assert top_bins(k1, bins, empty).tolist() == [[1]]
    # Among equally salient (zero) bins the one with the nearest return comes first.
    near = empty.clone()
    near[0, 4, 30] = 1.0  # bin (n=1, m=5) = 11
    near[0, 0, 13] = 2.0  # bin (0, 2) = 2
    assert top_bins(CFG, torch.zeros(1, 2, 6), near).tolist() == [[11, 2, 0]]


def gridding(backend: str):
    """(project, sample_bins) on one backend: the numba kernels take the same arguments."""
    if backend == "numba":
        return (lambda cfg, *args: Projection(*kernels.grid(cfg, *args)),
                lambda cfg, *args: BinSamples(*kernels.sample(cfg, *args)))
    return project, sample_bins


def test_centroid_nearest_sampling_matches_brute_force(per_point_path):
    gen = torch.Generator().manual_seed(3)
    cfg = PerceptionConfig(history=1)
    # 40 points in the bin ahead-left (az 0..60 deg, low elevation) and 5 in another bin.
    az = torch.rand(40, generator=gen) * 50 + 5
    r = 1 + 3 * torch.rand(40, generator=gen)
    pts = torch.stack((r * torch.cos(torch.deg2rad(az)), r * torch.sin(torch.deg2rad(az)),
                       0.3 * torch.rand(40, generator=gen)), 1)
    few = torch.tensor([[-2.0, -0.5 - 0.1 * i, 0.2] for i in range(5)])
    cloud = torch.cat((pts, few))
    xyz = cloud.T[None, None]  # [1,1,3,N]
    project, sample_bins = gridding(per_point_path)
    proj = project(cfg, xyz, torch.zeros(1, 1, 3), torch.zeros(1))
    bin_a = 0 * cfg.n_bins_azimuth + 3  # azimuth 0..60 deg is columns 18..23 -> m = 3
    bin_b = 0 * cfg.n_bins_azimuth + 0  # azimuth ~ -166 deg -> m = 0
    out = sample_bins(cfg, xyz, torch.zeros(1, 1, 3), proj.point_bin,
                      torch.tensor([[bin_a, bin_b, 5]]))
    centroid = pts.mean(0)
    nearest = pts[(pts - centroid).norm(dim=1).argsort()[:16]]
    assert out.mask[0, 0, 0].all()
    got = out.points[0, 0, 0]
    assert torch.allclose(got, nearest, atol=1e-5)
    # Five points only: five valid samples, the rest zero with a false mask.
    assert out.mask[0, 0, 1].sum() == 5
    assert torch.all(out.points[0, 0, 1][~out.mask[0, 0, 1]] == 0)
    assert out.mask[0, 0, 2].sum() == 0  # an empty bin


def test_eq8_way_goal_state():
    pos = torch.tensor([[1.0, 1.0, 1.0]])
    target = torch.tensor([[4.0, 5.0, 2.0]])  # 3-4-5 in the plane, +1 up
    psi0 = torch.tensor([math.atan2(4.0, 3.0)])
    vel = torch.tensor([[0.0, 2.0, 0.5]])
    acc = torch.tensor([[1.0, 0.0, 0.0]])
    s = way_goal_state(pos, vel, acc, target, torch.tensor([False]), yaw_matrix(psi0), 3.0)[0]
    norm = math.sqrt(26.0)
    assert s[:3].tolist() == pytest.approx([5 / norm, 0.0, 1 / norm], abs=1e-6)
    assert s[3].item() == pytest.approx(5.0)
    assert s[4].item() == pytest.approx(1.0)
    c, sn = 3 / 5, 4 / 5  # R_z(-psi0) applied to v and a
    assert s[5:8].tolist() == pytest.approx([c * 0 + sn * 2, -sn * 0 + c * 2, 0.5], abs=1e-6)
    assert s[8:11].tolist() == pytest.approx([c, -sn, 0.0], abs=1e-6)
    assert s[11].item() == 3.0 and s[12].item() == 0.0


def test_active_target_switch_and_final_flag(per_point_path):
    def advance(position, active):
        return perception_backends.get(per_point_path).advance_target(
            torch.tensor([position]), targets, n, torch.tensor([active]), 0.5).item()

    targets = torch.tensor([[[1.0, 0, 1], [2.0, 0, 1], [5.0, 0, 1]]])
    n = torch.tensor([3])
    assert advance([0.7, 0, 1], 0) == 1  # 0.3 m from waypoint 0 < 0.5 m
    assert advance([0.7, 0, 1], 1) == 1  # 1.3 m from waypoint 1: stays
    assert advance([4.9, 0, 1], 2) == 2  # the final goal is never left
    assert advance([4.9, 0, 1], 1) == 1  # 2.9 m from waypoint 1: no skipping ahead
