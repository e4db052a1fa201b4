"""Ray-primitive intersections and surface distances against closed forms; culling is exact."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from dnav_ros.sim.config import LidarConfig, WorldConfig, load_scenario
from dnav_ros.sim.kernels import geometry, raycast
from dnav_ros.sim.lidar import Lidar, ray_order, scan_pattern
from dnav_ros.sim.vehicle import attitude
from dnav_ros.sim.world import World


def box(
    cx: float, cy: float, cz: float, hx: float, hy: float, hz: float, yaw: float = 0.0
) -> np.ndarray:
    return np.array([[cx, cy, cz, hx, hy, hz, math.cos(yaw), math.sin(yaw)]])


def unit(*v: float) -> tuple[float, float, float]:
    n = math.sqrt(sum(x * x for x in v))
    return tuple(x / n for x in v)


def test_ray_box_axis_aligned_and_yawed() -> None:
    assert geometry.ray_box(0, 0, 1, 1, 0, 0, box(5, 0, 1, 0.5, 0.5, 0.5), 0) == pytest.approx(4.5)
    # Yawed 45 deg: the near corner sits half a diagonal in front of the centre.
    yawed = box(5, 0, 1, 0.5, 0.5, 0.5, math.pi / 4)
    assert geometry.ray_box(0, 0, 1, 1, 0, 0, yawed, 0) == pytest.approx(5 - 0.5 * math.sqrt(2))
    assert geometry.ray_box(0, 2, 1, 1, 0, 0, box(5, 0, 1, 0.5, 0.5, 0.5), 0) == math.inf
    assert geometry.ray_box(0, 0, 1, -1, 0, 0, box(5, 0, 1, 0.5, 0.5, 0.5), 0) == math.inf
    # From inside: the exit point.
    assert geometry.ray_box(5, 0, 1, 1, 0, 0, box(5, 0, 1, 0.5, 0.5, 0.5), 0) == pytest.approx(0.5)
    # Oblique: 3-4-5 triangle onto the face x = 3.
    dx, dy, dz = unit(3, 4, 0)
    assert geometry.ray_box(0, 0, 1, dx, dy, dz, box(3.5, 4, 1, 0.5, 2, 1), 0) == pytest.approx(5.0)


def test_ray_cylinder_side_and_cap() -> None:
    cyl = np.array([[3.0, 0.0, 0.0, 2.0, 0.5]])
    assert geometry.ray_cylinder(0, 0, 1, 1, 0, 0, cyl, 0) == pytest.approx(2.5)
    assert geometry.ray_cylinder(3, 0, 4, 0, 0, -1, cyl, 0) == pytest.approx(2.0)  # top cap
    assert geometry.ray_cylinder(0, 0, 3, 1, 0, 0, cyl, 0) == math.inf  # passes above
    assert geometry.ray_cylinder(0, 0.6, 1, 1, 0, 0, cyl, 0) == math.inf  # passes beside
    # Tangent-offset chord: y = 0.3 -> enters at x = 3 - sqrt(0.25 - 0.09).
    assert geometry.ray_cylinder(0, 0.3, 1, 1, 0, 0, cyl, 0) == pytest.approx(3 - 0.4)


def test_ray_sphere() -> None:
    ball = np.array([[4.0, 0.0, 0.0, 1.0]])
    assert geometry.ray_sphere(0, 0, 0, 1, 0, 0, ball, 0) == pytest.approx(3.0)
    assert geometry.ray_sphere(0, 1.01, 0, 1, 0, 0, ball, 0) == math.inf
    assert geometry.ray_sphere(4, 0, 0, 0, 1, 0, ball, 0) == pytest.approx(1.0)


def test_thin_wire_capsule_hit_by_aimed_ray() -> None:
    wire = np.array([[2.0, -3.0, 1.0, 2.0, 3.0, 1.0, 0.02]])
    assert geometry.ray_capsule(0, 0, 1, 1, 0, 0, wire, 0) == pytest.approx(1.98)
    assert geometry.ray_capsule(0, 0, 1.05, 1, 0, 0, wire, 0) == math.inf  # 5 cm above a 2 cm wire
    # Along the axis: the hemispherical end cap.
    assert geometry.ray_capsule(2, -5, 1, 0, 1, 0, wire, 0) == pytest.approx(1.98)
    # Slanted wire, aimed at its midpoint from 4 m away along the horizontal normal.
    slanted = np.array([[5.0, -2.0, 0.0, 5.0, 2.0, 2.0, 0.015]])
    t = geometry.ray_capsule(1, 0, 1, 1, 0, 0, slanted, 0)
    # Distance to the axis along x is 4; the ray meets the tube where its distance is r:
    # the axis direction is (0, 2, 1)/sqrt 5, the x axis is perpendicular, so t = 4 - r.
    assert t == pytest.approx(4 - 0.015, abs=1e-9)


def test_surface_distances_closed_form() -> None:
    assert geometry.sdf(0, 0, 0, 1, box(2, 0, 1, 0.5, 0.5, 0.5), 0) == pytest.approx(1.5)
    assert geometry.sdf(0, 2, 0, 1, box(2, 0, 1, 0.5, 0.5, 0.5), 0) == pytest.approx(-0.5)
    assert geometry.sdf(0, 3, 1, 2, box(2, 0, 1, 0.5, 0.5, 0.5), 0) == pytest.approx(
        math.sqrt(0.75))
    cyl = np.array([[0.0, 0.0, 0.0, 2.0, 0.5]])
    assert geometry.sdf(1, 2, 0, 1, cyl, 0) == pytest.approx(1.5)
    assert geometry.sdf(1, 0, 0, 3, cyl, 0) == pytest.approx(1.0)
    assert geometry.sdf(2, 0, 0, 0, np.array([[3.0, 4.0, 0.0, 1.0]]), 0) == pytest.approx(4.0)
    wire = np.array([[0.0, 0.0, 1.0, 4.0, 0.0, 1.0, 0.02]])
    assert geometry.sdf(3, 2, 1, 1, wire, 0) == pytest.approx(1.0 - 0.02)
    assert geometry.sdf(3, 6, 0, 1, wire, 0) == pytest.approx(2.0 - 0.02)

    positions = np.array([[2.0, 0.0, 1.0], [10.0, 10.0, 0.2], [10.0, 10.0, 4.4]])
    boxes = np.repeat(box(2.0, 1.0, 1.0, 0.5, 0.6, 0.5)[None], 3, 0)
    empty = {c: np.zeros((3, 0, c)) for c in (5, 4, 7)}
    out = np.zeros(3)
    roof = np.array([np.inf, np.inf, 4.5])  # per env: only the third has a ceiling
    geometry.surface_distance(positions, boxes, empty[5], empty[4], empty[7], roof, out)
    np.testing.assert_allclose(out, [0.4, 0.2, 0.1], atol=1e-12)  # box face, floor, ceiling
    # No roof (inf, through the fastmath flags): 4.4 m up, the nearest surface is the floor.
    geometry.surface_distance(positions, boxes, empty[5], empty[4], empty[7], np.full(3, np.inf),
                             out)
    np.testing.assert_allclose(out, [0.4, 0.2, 4.4], atol=1e-12)


def _cast(
    world: World, origins: np.ndarray, dirs: np.ndarray, **kw: float
) -> tuple[np.ndarray, np.ndarray]:
    cfg = dataclasses.replace(LidarConfig(n_rays=len(dirs), range_noise_std=0.0), **kw)
    b = len(origins)
    points = np.zeros((b, len(dirs), 3), np.float32)
    valid = np.zeros((b, len(dirs)), bool)
    rot = np.repeat(np.eye(3)[None], b, 0)
    raycast.cast_scans(
        origins,
        rot,
        np.ascontiguousarray(dirs.T),
        np.arange(len(dirs)),
        np.ones(b, bool),
        *world.arrays(),
        world.ceiling,
        cfg.min_range,
        cfg.max_range,
        np.full(b, cfg.range_noise_std[0]),
        np.full(b, cfg.dropout[0]),
        np.uint64(1),
        cfg.n_sectors,
        points,
        valid,
    )
    return points, valid


def test_floor_and_ceiling_are_hit() -> None:
    world = World(WorldConfig(n_static=0), 2, seed=0)
    world.ceiling[0] = 4.5  # env 0 has a roof, env 1 none (inf)
    down, up = math.radians(-7), math.radians(52)
    dirs = np.array(
        [[math.cos(down), 0, math.sin(down)], [math.cos(up), 0, math.sin(up)], [1, 0, 0]]
    )
    points, valid = _cast(world, np.array([[20.0, 20.0, 1.0]] * 2), dirs, max_range=20.0)
    ranges = np.linalg.norm(points, axis=-1)
    assert valid[0].tolist() == [True, True, False]  # the horizontal ray has nothing to hit
    assert ranges[0, 0] == pytest.approx(1.0 / math.sin(-down), rel=1e-6)
    assert ranges[0, 1] == pytest.approx(3.5 / math.sin(up), rel=1e-6)
    assert valid[1].tolist() == [True, False, False]  # no roof: the upward ray is lost too
    assert ranges[1, 0] == pytest.approx(1.0 / math.sin(-down), rel=1e-6)


def test_ray_through_ring_hole_hits_nothing_and_bar_is_hit() -> None:
    cfg = WorldConfig(n_static=0, n_rings=1)
    world = World(cfg, 1, seed=3)
    world.generate(np.array([0]))
    centre, normal = world.ring_centre[0, 0], world.ring_normal[0, 0]
    origin = centre - 2.0 * normal
    a, w = cfg.ring_inner_half, cfg.ring_bar
    to_bar = centre + np.array([0, 0, a + 0.5 * w]) - origin  # the top bar's centre line
    dirs = np.stack((normal, to_bar / np.linalg.norm(to_bar)))
    points, valid = _cast(world, origin[None], dirs)
    assert not valid[0, 0]  # straight through the hole: no return within 10 m
    assert valid[0, 1]
    # It hits the bar's near face, half a bar depth before the ring plane.
    hit = origin + points[0, 1]
    assert np.dot(hit - centre, normal) == pytest.approx(-0.5 * w, abs=1e-5)


@pytest.mark.parametrize("scenario", ["medium_dynamic", "complex_dynamic", "ring_crossing"])
def test_culling_matches_brute_force(scenario: str) -> None:
    """Range + azimuth culling, front-to-back early exit: same answer as testing everything."""
    cfg = load_scenario(scenario)
    b = 6
    world = World(cfg.world, b, seed=5)
    world.generate(np.arange(b))
    world.advance(0.05, world.start, world.goal)  # balls in flight too
    world.ceiling[::2] = 4.0  # roofs over half the envs: both kinds of upward ray
    rng = np.random.default_rng(0)
    origins = world.start + rng.uniform(0.2, 0.6, (b, 1)) * (world.goal - world.start)
    # Tilted sensors (roll, pitch up to 25 deg) so world azimuth != body azimuth + yaw.
    acc = torch.as_tensor(rng.uniform(-4.0, 4.0, (b, 3)), dtype=torch.float64)
    rot = attitude(acc, torch.as_tensor(rng.uniform(-3, 3, b))).numpy()
    dirs = scan_pattern(LidarConfig(n_rays=3000), 4)
    out = {}
    for sectors in (1, 64):
        lidar = Lidar(
            dataclasses.replace(cfg.lidar, n_rays=3000, range_noise_std=0.0, n_sectors=sectors),
            b,
            0,
        )
        raycast.cast_scans(
            origins,
            rot,
            np.ascontiguousarray(dirs.T),
            ray_order(dirs, sectors) if sectors > 1 else np.arange(len(dirs)),
            np.ones(b, bool),
            *world.arrays(),
            world.ceiling,
            0.1,
            10.0,
            np.zeros(b),
            np.zeros(b),
            np.uint64(1),
            sectors,
            lidar.points,
            lidar.valid,
        )
        out[sectors] = (lidar.points.copy(), lidar.valid.copy())
    np.testing.assert_array_equal(out[1][1], out[64][1])
    np.testing.assert_allclose(out[1][0], out[64][0], atol=1e-6)
    assert out[64][1].mean() > 0.5


def test_cast_order_does_not_change_the_scan() -> None:
    """Rays are independent (noise and dropout hash the ray index): the sorted cast order gives
    exactly the scan of the pattern's own order and of a random one."""
    cfg = load_scenario("medium_dynamic")
    world = World(cfg.world, 3, seed=2)
    world.generate(np.arange(3))
    origins = world.start + 0.4 * (world.goal - world.start)
    rot = np.repeat(np.eye(3)[None], 3, 0)
    dirs = scan_pattern(cfg.lidar, 7)
    scans = []
    for order in (np.arange(len(dirs)), ray_order(dirs, 64),
                  np.random.default_rng(0).permutation(len(dirs))):
        points = np.zeros((3, len(dirs), 3), np.float32)
        valid = np.zeros((3, len(dirs)), bool)
        raycast.cast_scans(origins, rot, np.ascontiguousarray(dirs.T), order, np.ones(3, bool),
                           *world.arrays(), world.ceiling, 0.1, 10.0, np.full(3, 0.05),
                           np.full(3, 0.1), np.uint64(9), 64, points, valid)
        scans.append((points, valid))
    assert 0.3 < scans[0][1].mean() < 0.95  # obstacles, floor and dropout all at work
    for points, valid in scans[1:]:
        np.testing.assert_array_equal(points, scans[0][0])
        np.testing.assert_array_equal(valid, scans[0][1])
