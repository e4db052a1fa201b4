"""World generation, obstacle motion, LiDAR model, vehicle model."""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
import pytest
import torch

from dnav_ros.sim.config import PRESETS, LidarConfig, VehicleConfig, WorldConfig, load_scenario
from dnav_ros.sim.lidar import Lidar, scan_pattern
from dnav_ros.sim.vehicle import Vehicle, attitude
from dnav_ros.sim.world import World


def _edge(p: np.ndarray, size: tuple[float, float, float], inset: float) -> int:
    for edge, (axis, value) in enumerate(
        ((0, inset), (0, size[0] - inset), (1, inset), (1, size[1] - inset))
    ):
        if abs(p[axis] - value) < 1e-9:
            return edge
    raise AssertionError(f"{p} is on no edge")


@pytest.mark.parametrize("scenario", PRESETS)
def test_presets_start_and_goal_on_different_edges_clear_of_obstacles(scenario: str) -> None:
    cfg = load_scenario(scenario)
    b = 8
    world = World(cfg.world, b, seed=11)
    world.generate(np.arange(b))
    wc = cfg.world
    for e in range(b):
        assert _edge(world.start[e], wc.size, wc.edge_inset) != _edge(
            world.goal[e], wc.size, wc.edge_inset
        )
        for p in (world.start[e], world.goal[e]):
            assert wc.height_range[0] <= p[2] <= wc.height_range[1]
    assert (world.surface_distance(world.start) > cfg.collision_radius).all()
    assert (world.surface_distance(world.goal) > cfg.collision_radius).all()
    counts = {
        "boxes": world.boxes.shape[1],
        "cylinders": world.cylinders.shape[1],
        "spheres": world.spheres.shape[1],
        "wires": world.capsules.shape[1],
    }
    assert (
        sum(counts.values())
        == wc.n_static + wc.n_poles + wc.n_linear + wc.n_rotating + 4 * wc.n_rings + wc.n_balls
        + wc.n_wires
    )
    if wc.n_wires:
        assert (world.capsules[..., 6] <= 0.02).all()


def test_layout_population_follows_the_config() -> None:
    """Each obstacle class within its configured ranges, placed clear of start, goal and rings;
    rings on the start-goal line (projectile plus poles and rings: every class at once)."""
    wc = dataclasses.replace(load_scenario("projectile").world, n_rings=2, n_poles=20)
    b = 16
    world = World(wc, b, seed=9)
    world.generate(np.arange(b))
    lo, hi = wc.static_width
    static = world.boxes[:, : world.n_static_boxes]
    assert ((2 * static[..., 3:5] >= lo) & (2 * static[..., 3:5] <= hi)).all()
    assert (static[..., 2] == static[..., 5]).all()  # standing on the floor
    assert np.allclose(static[..., 6] ** 2 + static[..., 7] ** 2, 1.0)
    cyl = world.cylinders[:, : world.n_static_cyl - wc.n_poles]
    assert ((2 * cyl[..., 4] >= lo) & (2 * cyl[..., 4] <= hi)).all()
    tops = np.concatenate((cyl[..., 3], 2 * static[..., 5]), 1)
    assert ((tops >= wc.static_height_bands[0]) & (tops <= wc.size[2])).all()
    poles = world.cylinders[:, world.n_static_cyl - wc.n_poles: world.n_static_cyl]
    assert ((poles[..., 4] >= wc.pole_radius[0]) & (poles[..., 4] <= wc.pole_radius[1])).all()
    assert (poles[..., 2] == 0.0).all()
    assert ((poles[..., 3] >= wc.pole_height[0]) & (poles[..., 3] <= wc.size[2])).all()
    # Footprints clear of start and goal by `clearance`, of the rings by their half width too.
    for rows, reach in (
        (world.boxes[:, : world.n_static_boxes], np.hypot(static[..., 3], static[..., 4])),
        (world.cylinders, world.cylinders[..., 4]),
    ):
        for point, radius in ((world.start, wc.clearance), (world.goal, wc.clearance)):
            gap = np.linalg.norm(rows[..., :2] - point[:, None, :2], axis=-1) - reach
            assert (gap >= radius).all()
        ring = wc.clearance + wc.ring_inner_half + wc.ring_bar
        gap = np.linalg.norm(rows[:, :, None, :2] - world.ring_centre[:, None, :, :2], axis=-1)
        assert (gap - reach[..., None] >= ring).all()
    offset = world.mover_target - world.mover_anchor
    assert (np.abs(offset) <= wc.dynamic_box).all()
    assert ((world.mover_target >= 0.0) & (world.mover_target <= wc.size[:2])).all()
    speed = world.mover_speed
    assert ((speed >= wc.dynamic_speed[0]) & (speed <= wc.dynamic_speed[1])).all()
    np.testing.assert_array_equal(world.boxes[:, world.lin_boxes, :2],
                                  world.mover_anchor[:, : world.nlin_boxes])
    rate = np.abs(world.rot_rate)
    assert ((rate >= wc.rotation_rate[0]) & (rate <= wc.rotation_rate[1])).all()
    assert (world.rot_rate > 0).any() and (world.rot_rate < 0).any()  # both senses
    rot = world.boxes[:, world.rot_boxes]
    # numba's cos and numpy's may differ in the last bit (SIMD builds).
    np.testing.assert_allclose(rot[..., 6], np.cos(world.rot_yaw), rtol=0, atol=1e-15)
    assert ((2 * rot[..., 3] >= wc.bar_length[0]) & (2 * rot[..., 3] <= wc.bar_length[1])).all()
    axis = world.capsules[..., 3:6] - world.capsules[..., :3]
    length = np.linalg.norm(axis, axis=-1)
    assert ((length >= wc.wire_length[0] - 1e-9) & (length <= wc.wire_length[1] + 1e-9)).all()
    slant = np.degrees(np.arcsin(np.abs(axis[..., 2]) / length))
    assert (slant <= wc.wire_max_slant_deg + 1e-9).all()
    assert (world.spheres[..., 2] < 0.0).all() and (world.ball_wait <= wc.ball_wait[1]).all()
    # Ring centres on the start-goal line (in xy), normals along it, their bars around them.
    line = world.goal[:, None, :2] - world.start[:, None, :2]
    rel = world.ring_centre[..., :2] - world.start[:, None, :2]
    assert np.allclose(line[..., 0] * rel[..., 1] - line[..., 1] * rel[..., 0], 0.0, atol=1e-9)
    assert np.allclose(world.ring_normal[..., :2] * np.linalg.norm(line, axis=-1, keepdims=True),
                       line)
    bars = world.boxes[:, world.ring_boxes].reshape(b, 2, 4, -1)
    span = wc.ring_inner_half + 0.5 * wc.ring_bar
    offset = bars[..., :3] - world.ring_centre[:, :, None]
    assert np.allclose(np.linalg.norm(offset, axis=-1), span)
    assert np.allclose((offset * world.ring_normal[:, :, None]).sum(-1), 0.0)  # in its plane


def test_layout_params_take_the_dataclass_types() -> None:
    from dnav_ros.sim.layout import layout_params

    params = layout_params(dataclasses.replace(WorldConfig(), dynamic_box=5, size=[40, 30, 4]))
    assert type(params.dynamic_box) is float and params.size == (40.0, 30.0, 4.0)
    assert type(params.n_static) is int


def test_generation_is_seeded_per_env_and_episode() -> None:
    cfg = load_scenario("medium_dynamic").world
    a, b = World(cfg, 3, seed=4), World(cfg, 3, seed=4)
    a.generate(np.arange(3))
    b.generate(np.array([2, 0, 1]))  # order of generation does not matter
    np.testing.assert_array_equal(a.boxes, b.boxes)
    np.testing.assert_array_equal(a.capsules, b.capsules)
    first = a.boxes.copy()
    a.generate(np.array([0]))  # next episode of env 0: a new layout
    assert not np.array_equal(first[0], a.boxes[0])
    np.testing.assert_array_equal(first[1:], a.boxes[1:])
    c = World(cfg, 3, seed=5)
    c.generate(np.arange(3))
    assert not np.array_equal(c.boxes, first)


# sha256 (first 16 hex) of two episodes of 4 envs, seed 7, of each preset. Set when the static
# obstacles took the public D-Nav code's height bands, complex_dynamic lost its balls to
# projectile, and forest was added.
LAYOUT_DIGESTS = {
    "dense_static": "61c6da23e7c4821f",
    "simple_dynamic": "48c7f7c17b1ffe83",
    "medium_dynamic": "b46e4b6c7d78c998",
    "complex_dynamic": "d216287dc9c95ac7",
    "projectile": "dd6d02ed0caeaed5",
    "ring_crossing": "57056df35dbf869f",
    "forest": "c739a5aa50910a2f",
    "empty": "dd144f40f7dcf5fe",
}


@pytest.mark.parametrize("scenario", sorted(LAYOUT_DIGESTS))
def test_layouts_are_pinned(scenario: str) -> None:
    """A seed's episodes do not change with the code (evaluation seeds and the tables in
    docs/results.md are tied to them). Change a digest only when the layouts are meant to
    change, and say so."""
    fields = ("boxes", "cylinders", "spheres", "capsules", "start", "goal", "ring_centre",
              "ring_normal", "mover_anchor", "mover_target", "mover_speed", "mover_timer",
              "rot_yaw", "rot_rate", "ball_velocity", "ball_travelled", "ball_wait")
    world = World(load_scenario(scenario).world, 4, seed=7)
    digest = hashlib.sha256()
    for _ in range(2):
        world.generate(np.arange(4))
        for name in fields:
            digest.update(np.ascontiguousarray(getattr(world, name), np.float64).tobytes())
    assert digest.hexdigest()[:16] == LAYOUT_DIGESTS[scenario]


def _obstacle_top(world: World) -> np.ndarray:
    """Height [B] of each env's highest obstacle point (0: no obstacle above the floor)."""
    tops = (
        world.boxes[..., 2] + world.boxes[..., 5],
        world.cylinders[..., 3],
        world.spheres[..., 2] + world.spheres[..., 3],
        np.maximum(world.capsules[..., 2], world.capsules[..., 5]) + world.capsules[..., 6],
    )
    return np.max([t.max(-1, initial=0.0) for t in tops], axis=0)


@pytest.mark.parametrize("scenario", ["empty", "dense_static", "complex_dynamic"])
def test_presets_have_no_roof(scenario: str) -> None:
    """Outdoor and tall-hall flights have no roof within range, nor do the presets: no return
    above the tallest obstacle, and in the empty arena every return is on the floor."""
    cfg = load_scenario(scenario)
    b = 4
    world = World(cfg.world, b, seed=3)
    world.generate(np.arange(b))
    world.advance(0.05, world.start, world.goal)
    assert np.isinf(world.ceiling).all()
    lidar = Lidar(dataclasses.replace(cfg.lidar, n_rays=6000), b, seed=0)
    rot = np.repeat(np.eye(3)[None], b, 0)
    # At the starts (clear of obstacles), 1 m up: low enough for the -7 deg rays to reach the
    # floor within range.
    origins = world.start.copy()
    origins[:, 2] = 1.0
    points, valid = lidar.scan(world, origins, rot, np.ones(b, bool), frame=0)
    top = _obstacle_top(world)
    if scenario == "empty":
        assert (top == 0.0).all()
    for e in range(b):
        z = points[e][valid[e]][:, 2] + 1.0
        assert len(z) > 50
        assert z.max() < top[e] + 0.1  # 5 sd of the 2 cm range noise


def test_a_roofed_episode_returns_its_ceiling_at_the_drawn_height() -> None:
    wc = WorldConfig(n_static=0, ceiling_probability=1.0)
    b = 3
    world = World(wc, b, seed=1)
    world.generate(np.arange(b))
    roof = world.ceiling
    assert ((roof >= wc.ceiling_height[0]) & (roof <= wc.ceiling_height[1])).all()
    assert len(set(roof.tolist())) == b  # drawn per episode
    uav = np.array([[20.0, 20.0, 1.0]] * b)
    lidar = Lidar(LidarConfig(n_rays=4000, range_noise_std=0.0), b, seed=0)
    points, valid = lidar.scan(world, uav, np.repeat(np.eye(3)[None], b, 0), np.ones(b, bool), 0)
    for e in range(b):
        z = points[e][valid[e]][:, 2].astype(np.float64) + 1.0
        up = z > 0.5  # the rest are floor returns
        assert up.sum() > 1000
        np.testing.assert_allclose(z[up], roof[e], atol=1e-5)
    below = uav.copy()
    below[:, 2] = roof - 0.4
    np.testing.assert_allclose(world.surface_distance(below), 0.4, atol=1e-12)


def test_roof_probability_and_heights_follow_the_config() -> None:
    wc = WorldConfig(n_static=0, ceiling_probability=0.3)
    n = 4000
    world = World(wc, n, seed=2)
    world.generate(np.arange(n))
    roofed = np.isfinite(world.ceiling)
    # Binomial sd sqrt(0.3 * 0.7 / 4000) = 0.0072: the tolerance is 4 sd.
    assert roofed.mean() == pytest.approx(0.3, abs=0.03)
    height = world.ceiling[roofed]
    assert height.min() >= 3.0 and height.max() <= 4.5
    # Uniform on [3.0, 4.5]: sd of the mean 0.43 / sqrt(1200) = 0.0125, the tolerance 4 sd.
    assert height.mean() == pytest.approx(3.75, abs=0.05)


def test_roofs_are_reproducible_and_leave_the_layouts_alone() -> None:
    plain = load_scenario("medium_dynamic").world
    cfg = dataclasses.replace(plain, ceiling_probability=0.5)
    a, b, c = World(cfg, 6, seed=0), World(cfg, 6, seed=0), World(plain, 6, seed=0)
    a.generate(np.arange(6))
    b.generate(np.arange(6)[::-1])
    c.generate(np.arange(6))
    np.testing.assert_array_equal(a.ceiling, b.ceiling)
    assert np.isfinite(a.ceiling).any() and np.isinf(a.ceiling).any()
    for name in ("boxes", "cylinders", "capsules", "start", "goal", "mover_target"):
        np.testing.assert_array_equal(getattr(a, name), getattr(c, name))
    snap = a.snapshot()
    first = a.ceiling.copy()
    a.generate(np.arange(6))  # the next episodes draw their own roofs
    assert not np.array_equal(a.ceiling, first)
    a.restore(snap)
    np.testing.assert_array_equal(a.ceiling, first)


@pytest.mark.parametrize(
    "bad",
    [
        {"ceiling_probability": 1.5},
        {"ceiling_probability": -0.1},
        {"ceiling_height": (4.0, 3.5)},
        {"ceiling_height": (0.0, 4.5)},
        # Within 0.3 m of a start or goal at 2.5 m.
        {"ceiling_probability": 0.3, "ceiling_height": (2.7, 4.5)},
    ],
)
def test_roof_config_is_validated(bad: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="ceiling"):
        WorldConfig(**bad)
    WorldConfig(height_range=(0.5, 3.5))  # no roofs drawn: their heights do not matter


def test_dynamic_obstacles_move_rotate_and_balls_are_thrown_across_the_path() -> None:
    cfg = dataclasses.replace(
        WorldConfig(),
        n_static=0,
        n_linear=4,
        n_rotating=2,
        n_balls=1,
        ball_wait=(0.0, 0.0),
    )
    world = World(cfg, 2, seed=1)
    world.generate(np.arange(2))
    lin = world.boxes[:, world.lin_boxes, :2].copy()
    yaw_cos = world.boxes[:, world.rot_boxes, 6].copy()
    uav = world.start.copy()
    travelled_min = np.inf
    for _ in range(20):  # 1 s
        world.advance(0.05, uav, world.goal)
        d = np.linalg.norm(world.spheres[:, 0, :3] - uav, axis=-1)
        travelled_min = min(travelled_min, float(d.min()))
    moved = np.linalg.norm(world.boxes[:, world.lin_boxes, :2] - lin, axis=-1)
    assert ((moved > 0.3) & (moved < 1.0 + 1e-6)).all()  # 0.5-1.0 m/s for 1 s (or arrived)
    assert not np.allclose(world.boxes[:, world.rot_boxes, 6], yaw_cos)
    rows = world.boxes[:, world.rot_boxes]
    np.testing.assert_allclose(rows[..., 6] ** 2 + rows[..., 7] ** 2, 1.0)
    # The ball is in flight, aimed 1.5-4 m ahead of the UAV, so it passes close to the path.
    assert (world.spheres[:, 0, 2] > 0).all()
    speed = np.linalg.norm(world.ball_velocity[:, 0], axis=-1)
    assert ((speed >= 4.0) & (speed <= 8.0)).all()
    assert travelled_min < 4.5


def test_moving_obstacle_points_move_between_scans() -> None:
    cfg = dataclasses.replace(WorldConfig(), n_static=0, n_linear=2, dynamic_speed=(1.0, 1.0))
    world = World(cfg, 1, seed=2)
    world.generate(np.arange(1))
    # Put the UAV 3 m from the mover (a box) and look at it.
    centre = world.boxes[0, world.lin_boxes][0, :3].copy()
    uav = np.array([[centre[0] - 3.0, centre[1], 1.5]])
    rot = np.eye(3)[None]
    lidar = Lidar(LidarConfig(n_rays=6000, range_noise_std=0.0), 1, seed=0)

    def mover_points() -> np.ndarray:
        points, valid = lidar.scan(world, uav, rot, np.ones(1, bool), frame=0)
        p = points[0][valid[0]].astype(np.float64) + uav[0]
        on = np.abs(p[:, 2] - 1.5) < 1.0
        on &= np.linalg.norm(p[:, :2] - world.boxes[0, world.lin_boxes][0, :2], axis=-1) < 1.2
        return p[on]

    before = mover_points()
    old = world.boxes[0, world.lin_boxes][0, :2].copy()
    for _ in range(10):
        world.advance(0.05, uav, world.goal)
    shift = world.boxes[0, world.lin_boxes][0, :2] - old
    after = mover_points()
    assert len(before) > 20 and len(after) > 20
    assert np.linalg.norm(shift) == pytest.approx(0.5, abs=1e-6)
    # The same rays (same frame) now see the box shifted: the hit points follow the motion.
    moved = np.linalg.norm(after[:, :2].mean(0) - before[:, :2].mean(0))
    assert 0.2 < moved < 0.8


def test_scan_pattern_non_repetitive_in_fov_and_noise_model() -> None:
    cfg = LidarConfig(n_rays=2000)
    a, b = scan_pattern(cfg, 0), scan_pattern(cfg, 1)
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0)
    el = np.degrees(np.arcsin(np.concatenate((a, b))[:, 2]))
    assert el.min() >= -7.0 - 1e-9 and el.max() <= 52.0 + 1e-9
    assert np.abs(a - b).max() > 0.5  # different rays frame to frame
    az = np.degrees(np.arctan2(a[:, 1], a[:, 0]))
    hist, _ = np.histogram(az, bins=12, range=(-180, 180))
    assert hist.min() > 0.8 * hist.mean()  # the whole circle, evenly

    # Range noise std and dropout, measured on ceiling returns in an empty arena with a roof.
    world = World(WorldConfig(n_static=0), 1, seed=0)
    world.ceiling[0] = 4.5
    uav, rot, every = np.array([[20.0, 20.0, 1.0]]), np.eye(3)[None], np.ones(1, bool)
    clean = Lidar(LidarConfig(n_rays=20000, range_noise_std=0.0), 1, 0)
    noisy = Lidar(LidarConfig(n_rays=20000, range_noise_std=0.05, dropout=0.2), 1, 0)
    p0, v0 = (x.copy() for x in clean.scan(world, uav, rot, every, 3))
    p1, v1 = noisy.scan(world, uav, rot, every, 3)
    both = v0[0] & v1[0]
    err = np.linalg.norm(p1[0][both], axis=1) - np.linalg.norm(p0[0][both], axis=1)
    assert abs(err.mean()) < 0.005
    assert err.std() == pytest.approx(0.05, rel=0.1)
    assert v1[0][v0[0]].mean() == pytest.approx(0.8, abs=0.03)
    r = np.linalg.norm(p0[0][v0[0]], axis=1)
    assert r.min() >= 0.1 and r.max() < 10.0


@pytest.mark.usefixtures("per_point_path")  # the torch step and the CPU kernel
def test_vehicle_first_order_lag_attitude_and_odometry_noise() -> None:
    gen = torch.Generator().manual_seed(0)
    cfg = VehicleConfig(odom_white_std=0.3)
    v = Vehicle(cfg, 2000, torch.device("cpu"), gen)
    v.reset(torch.arange(2000), torch.tensor([5.0, 5.0, 1.0]).repeat(2000, 1), torch.zeros(2000))
    command = torch.tensor([1.0, 0.0, 0.0]).repeat(2000, 1)
    steps = round(cfg.tau_min / 0.05)
    for _ in range(steps):
        v.step(command, torch.zeros(2000), 0.05)
    # Discrete lag: 1 - (1 - dt/tau)^n ~ 1 - 1/e after one time constant.
    expected = 1 - (1 - 0.05 / cfg.tau_min) ** steps
    assert v.velocity[0, 0].item() == pytest.approx(expected, rel=1e-5)
    assert (v.odom_position - v.position).std().item() == pytest.approx(0.3, rel=0.05)
    # Accelerating forward (+x while facing +x) pitches the nose down: body z tilts toward +x.
    r = v.rotation[0]
    assert r[0, 2].item() > 0.0 and abs(r[1, 2].item()) < 1e-6
    torch.testing.assert_close(r @ r.T, torch.eye(3), atol=1e-5, rtol=0)
    # The acceleration limit holds for a huge step in the command.
    v.step(torch.tensor([-100.0, 0.0, 0.0]).repeat(2000, 1), torch.zeros(2000), 0.05)
    assert v.acceleration.norm(dim=-1).max().item() <= cfg.max_accel[1] + 1e-4
    thrust = v.acceleration[0] + torch.tensor([0.0, 0.0, 9.81])
    torch.testing.assert_close(v.rotation[0, :, 2], thrust / thrust.norm(), atol=1e-6, rtol=0)
    # Thrust direction is exactly a + g z: check a leftward + upward case.
    acc = torch.tensor([[0.0, 2.0, 1.0]])
    z_body = attitude(acc, torch.tensor([0.3]))[0, :, 2]
    thrust = torch.tensor([0.0, 2.0, 1.0 + 9.81])
    torch.testing.assert_close(z_body, thrust / thrust.norm(), atol=1e-6, rtol=0)


@pytest.mark.usefixtures("per_point_path")
def test_yaw_turns_toward_target_at_bounded_rate() -> None:
    gen = torch.Generator().manual_seed(0)
    v = Vehicle(VehicleConfig(max_yaw_rate=1.0), 1, torch.device("cpu"), gen)
    v.reset(torch.arange(1), torch.zeros(1, 3), torch.zeros(1))
    v.step(torch.zeros(1, 3), torch.tensor([math.pi / 2]), 0.05)
    assert v.yaw.item() == pytest.approx(0.05)
    v.yaw = torch.tensor([3.1])  # the short way round, across +-pi
    v.step(torch.zeros(1, 3), torch.tensor([-3.1]), 0.05)
    assert v.yaw.item() == pytest.approx(3.15 - 2 * math.pi, abs=1e-6)


def test_vehicle_kernel_matches_torch(choose_path) -> None:
    """The CPU kernel of Vehicle.step against the torch reference on random states: speed and
    acceleration limits active, yaws all round the circle, each env its own lag, acceleration
    limit and drag."""
    b = 4000
    states = {}
    for path in ("numba", "torch"):
        choose_path(path)
        cfg = VehicleConfig(tau_min=0.2, tau_max=0.8, max_accel=(4.0, 8.0), drag=(0.0, 0.5))
        v = Vehicle(cfg, b, torch.device("cpu"), torch.Generator().manual_seed(0))
        v.reset(torch.arange(b), torch.zeros(b, 3), torch.zeros(b))
        g = torch.Generator().manual_seed(3)  # the same states on both paths
        v.velocity = torch.randn(b, 3, generator=g) * 2.0
        v.yaw = (torch.rand(b, generator=g) * 2 - 1) * math.pi
        for _ in range(3):
            command = torch.randn(b, 3, generator=g) * 3.0  # often beyond v_max
            v.step(command, (torch.rand(b, generator=g) * 2 - 1) * math.pi, 0.05)
        states[path] = v
    k, t = states["numba"], states["torch"]
    for name in ("position", "velocity", "acceleration", "rotation", "odom_position"):
        torch.testing.assert_close(getattr(k, name), getattr(t, name), atol=2e-5, rtol=1e-5)
    dyaw = torch.remainder(k.yaw - t.yaw + math.pi, 2 * math.pi) - math.pi
    assert dyaw.abs().max().item() < 1e-5
    limited = t.acceleration.norm(dim=-1) > t.max_accel - 1e-3
    assert limited.float().mean() > 0.2  # the limit was active


def test_thin_wire_is_seen_by_the_changing_scan_pattern() -> None:
    """A 2 cm wire 3 m away falls between one scan's rays at places; frame to frame the
    non-repetitive pattern hits it at different points, and it is seen in most frames."""
    cfg = dataclasses.replace(WorldConfig(), n_static=0, n_wires=1)
    world = World(cfg, 1, seed=0)
    world.capsules[0, 0] = (23.0, 18.0, 1.5, 23.0, 22.0, 1.5, 0.02)  # along y, 3 m ahead
    uav, rot, every = np.array([[20.0, 20.0, 1.5]]), np.eye(3)[None], np.ones(1, bool)
    lidar = Lidar(LidarConfig(n_rays=2000, range_noise_std=0.0), 1, seed=0)
    hits = []
    for frame in range(10):
        points, valid = lidar.scan(world, uav, rot, every, frame)
        p = points[0][valid[0]] + uav[0]
        on_wire = (np.abs(p[:, 0] - 23.0) < 0.03) & (np.abs(p[:, 2] - 1.5) < 0.03)
        hits.append(p[on_wire, 1])
    assert sum(len(h) > 0 for h in hits) >= 5
    assert len({round(float(y), 3) for h in hits for y in h}) > len(max(hits, key=len))
