"""The safety shield on hand-built clouds: closed loops of the simulator's vehicle model with the
shield applied every tick (walls, a ring, movers), its decisions against a brute-force rollout,
the motion estimate, and bad input. No ROS."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from dnav_ros.navigator.shield import (
    DEFAULT,
    ScanMemory,
    ShieldConfig,
    brake_command,
    estimate_motion,
    shield,
)

TICK = 0.05  # s, the navigator's tick and the simulator's step
SCAN = 0.1  # s, a 10 Hz LiDAR


def fly(v: np.ndarray, command: np.ndarray, p: np.ndarray, cfg: ShieldConfig = DEFAULT,
        dt: float = TICK) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's vehicle (sim.vehicle.kinematics without attitude): v_max clamp, first-order
    lag with an acceleration limit, semi-implicit Euler."""
    speed = np.linalg.norm(command)
    if speed > cfg.max_speed:
        command = command * (cfg.max_speed / speed)
    a = (command - v) / cfg.tau
    norm = np.linalg.norm(a)
    if norm > cfg.max_accel:
        a = a * (cfg.max_accel / norm)
    v = v + a * dt
    return v, p + v * dt


def box_surface(lo, hi, n: int, rng: np.random.Generator, eye: np.ndarray) -> np.ndarray:
    """About n points uniform on the faces of box [lo, hi] that face ``eye`` (what a LiDAR there
    sees of it), in world coordinates."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    faces = []
    for axis in range(3):
        others = [a for a in range(3) if a != axis]
        area = (hi - lo)[others[0]] * (hi - lo)[others[1]]
        for value, sign in ((lo[axis], -1.0), (hi[axis], 1.0)):
            if sign * (eye[axis] - value) > 0:
                faces.append((axis, value, area))
    if not faces:
        return np.empty((0, 3))
    total = sum(f[2] for f in faces)
    parts = []
    for axis, value, area in faces:
        q = lo + rng.uniform(0.0, 1.0, (max(int(n * area / total), 1), 3)) * (hi - lo)
        q[:, axis] = value
        parts.append(q)
    return np.concatenate(parts)


def box_distance(p: np.ndarray, lo, hi) -> float:
    return float(np.linalg.norm(np.maximum(np.maximum(np.asarray(lo) - p, p - np.asarray(hi)), 0)))


class World:
    """Boxes, each moving at a constant velocity: what the LiDAR sees and the true distance."""

    def __init__(self, boxes, density: int = 1500) -> None:
        self.boxes = [(np.asarray(lo, float), np.asarray(hi, float), np.asarray(v, float))
                      for lo, hi, v in boxes]
        self.density = density

    def at(self, t: float):
        return [(lo + v * t, hi + v * t) for lo, hi, v in self.boxes]

    def scan(self, t: float, eye: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        parts = [box_surface(lo, hi, self.density, rng, eye) for lo, hi in self.at(t)]
        return np.concatenate(parts) - eye  # levelled, relative to the UAV

    def distance(self, p: np.ndarray, t: float) -> float:
        return min(box_distance(p, lo, hi) for lo, hi in self.at(t))


def ring(x: float, inner: float = 0.6, bar: float = 0.12) -> list:
    """The simulator's box ring: a square aperture of 2 * inner, bars ``bar`` thick and deep."""
    o, d = inner + bar, bar / 2
    still = (0.0, 0.0, 0.0)
    return [([x - d, -o, inner], [x + d, o, o], still),
            ([x - d, -o, -o], [x + d, o, -inner], still),
            ([x - d, -o, -inner], [x + d, -inner, inner], still),
            ([x - d, inner, -inner], [x + d, o, inner], still)]


def wall(x: float) -> list:
    return [([x, -3.0, -1.5], [x + 0.2, 3.0, 1.5], (0.0, 0.0, 0.0))]


def closed_loop(world: World, command, p0, v0, duration: float, shielded: bool = True,
                back: int = 1, seed: int = 0, cfg: ShieldConfig = DEFAULT,
                fov_min_deg: float | None = None, memory: bool = False) -> dict:
    """Fly ``command(p)`` through the shield every tick, on a 10 Hz scan of ``world`` re-expressed
    relative to the vehicle, with the scan ``back`` scans earlier as the previous frame.
    ``fov_min_deg``: the scan sees nothing below this elevation (a Mid-360's -7 deg);
    ``memory``: the shield also gets what its ScanMemory holds out of sight."""
    rng = np.random.default_rng(seed)
    p, v = np.array(p0, float), np.array(v0, float)
    scans: list[tuple[float, np.ndarray, np.ndarray]] = []
    remembered = ScanMemory(cfg)
    nearest, changed, deviation, t = math.inf, 0, 0.0, 0.0
    for _ in range(round(duration / TICK)):
        if not scans or t - scans[-1][0] >= SCAN - 1e-9:
            scan = world.scan(t, p, rng)
            if fov_min_deg is not None:
                horizontal = np.hypot(scan[:, 0], scan[:, 1])
                scan = scan[scan[:, 2] >= horizontal * math.tan(math.radians(fov_min_deg))]
            scans.append((t, p.copy(), scan))
            remembered.remember(scan.astype(np.float32), p, t)
        taken, where, points = scans[-1]
        wanted = np.asarray(command(p), float)
        if shielded:
            before, there, previous = scans[max(len(scans) - 1 - back, 0)]
            extra = dict(unseen=remembered.unseen(p)) if memory else {}
            if len(scans) > back:
                extra.update(previous=previous, offset=there - p, dt=taken - before)
            out, intervened, _ = shield(wanted, v, points + (where - p), cfg=cfg, age=t - taken,
                                        **extra)
            changed += intervened
            deviation = max(deviation, float(np.linalg.norm(out - wanted)))
        else:
            out = wanted
        assert np.isfinite(out).all()
        v, p = fly(v, out, p, cfg)
        t += TICK
        nearest = min(nearest, world.distance(p, t))
    return {"p": p, "v": v, "nearest": nearest, "changed": changed, "deviation": deviation}


def ahead(speed: float = 3.0):
    return lambda p: np.array([speed, 0.0, 0.0])


def safe_by_brute_force(command, velocity, points, cfg: ShieldConfig = DEFAULT) -> bool:
    """The static rule in plain numpy: hold the command for ``hold``, brake at a_max along the
    velocity, never closer than the clearance to any point."""
    v, p = np.asarray(velocity, float), np.zeros(3)
    for s in range(1, round(cfg.horizon / cfg.step) + 1):
        c = np.asarray(command, float) if s * cfg.step <= cfg.hold + 1e-9 else brake_command(v, cfg)
        v, p = fly(v, c, p, cfg, cfg.step)
        if np.min(np.linalg.norm(points - p, axis=1)) < cfg.clearance:
            return False
        if s * cfg.step > cfg.hold + 1e-9 and np.linalg.norm(v) < 1e-3:
            return True
    return True


# --------------------------------------------------------------------------------- behaviour
def test_free_space_passes_the_command_unchanged():
    rng = np.random.default_rng(0)
    # Clutter beside and far from the path only: a pole 1.5 m to the side, a wall beyond reach.
    side = box_surface([1.0, 1.5, -1.0], [1.3, 1.8, 2.0], 800, rng, np.zeros(3))
    far = box_surface([6.0, -3.0, -1.0], [6.2, 3.0, 2.0], 2000, rng, np.zeros(3))
    points = np.concatenate([side, far]).astype(np.float32)
    for command in ([3.0, 0.0, 0.0], [0.3, -2.0, 0.4], torch.tensor([2.0, 0.0, -1.0])):
        out, intervened, info = shield(command, [3.0, 0.0, 0.0], points,
                                       previous=points, dt=0.1)
        assert not intervened and info.reason == "clear" and info.evaluated == 1
        assert out.dtype == np.float64 and np.array_equal(out, np.asarray(command, np.float64))
    # A command slower than any danger: toward a wall 1.5 m ahead at 0.5 m/s.
    ahead_wall = box_surface([1.5, -3, -1.5], [1.7, 3, 1.5], 3000, rng, np.zeros(3))
    out, intervened, _ = shield([0.5, 0.0, 0.0], [0.5, 0.0, 0.0], ahead_wall)
    assert not intervened and np.array_equal(out, [0.5, 0.0, 0.0])


@pytest.mark.parametrize(("x", "v0"), [(1.2, 0.0), (2.0, 3.0)])
def test_wall_ahead_stops_short_of_the_clearance(x, v0):
    world = World(wall(x), density=3000)
    free = closed_loop(world, ahead(), [0, 0, 0], [v0, 0, 0], 3.0, shielded=False)
    assert free["nearest"] == 0.0  # without the shield it flies into the wall
    run = closed_loop(world, ahead(), [0, 0, 0], [v0, 0, 0], 3.0)
    assert run["nearest"] > DEFAULT.collision_radius + 0.05
    assert np.linalg.norm(run["v"]) < 0.2  # stopped in front of it...
    assert x - run["p"][0] < DEFAULT.clearance + 0.2  # ...close, as braking allows, not far away
    assert run["changed"] > 0


def test_ring_ahead_is_flown_through_unchanged():
    world = World(ring(2.5))
    for p0, v0 in (([0, 0, 0], [0, 0, 0]), ([0, 0, 0], [3, 0, 0]), ([0, 0.15, -0.1], [3, 0, 0])):
        run = closed_loop(world, ahead(), p0, v0, 2.0)
        assert run["p"][0] > 3.5  # through and beyond the ring plane
        assert run["nearest"] > DEFAULT.collision_radius
        assert run["changed"] == 0


def test_ring_aimed_at_from_off_centre_is_passed():
    # The policy aims at the goal beyond the ring's centre from 0.5 m to the side: the shield may
    # bend the approach, but the vehicle gets through, the command nearly unchanged.
    world = World(ring(3.0))
    goal = np.array([8.0, 0.0, 0.0])
    run = closed_loop(world, lambda p: 3.0 * (goal - p) / np.linalg.norm(goal - p),
                      [0, 0.5, 0.3], [0, 0, 0], 3.0)
    assert run["p"][0] > 4.0 and run["nearest"] > DEFAULT.collision_radius


@pytest.mark.parametrize(("speed", "back"), [(2.0, 1), (3.0, 1), (1.0, 2)])
def test_head_on_mover_is_avoided(speed, back):
    # A 0.6 m box coming straight at the vehicle, which the policy keeps commanding into;
    # 1 m/s is below what one scan interval resolves (0.1 m < match_radius), two resolve it.
    world = World([([3.7, -0.3, -0.3], [4.3, 0.3, 0.3], (-speed, 0.0, 0.0))], density=800)
    free = closed_loop(world, ahead(), [0, 0, 0], [3, 0, 0], 2.0, shielded=False)
    assert free["nearest"] == 0.0
    run = closed_loop(world, ahead(), [0, 0, 0], [3, 0, 0], 2.0, back=back)
    assert run["nearest"] > DEFAULT.collision_radius
    assert run["p"][0] > 4.0  # it went past, not just stopped and waited to be hit


def test_crossing_mover_is_avoided():
    world = World([([2.2, -2.3, -0.3], [2.8, -1.7, 0.3], (0.0, 2.0, 0.0))], density=800)
    free = closed_loop(world, ahead(), [0, 0, 0], [3, 0, 0], 2.0, shielded=False)
    assert free["nearest"] == 0.0
    run = closed_loop(world, ahead(), [0, 0, 0], [3, 0, 0], 2.0, back=2)
    assert run["nearest"] > DEFAULT.collision_radius


def test_adjusted_command_is_the_nearest_safe_one():
    rng = np.random.default_rng(1)
    points = box_surface([1.2, -3, -1.5], [1.4, 3, 1.5], 3000, rng, np.zeros(3))
    velocity = np.array([2.8, 0.5, 0.2])
    command = np.array([3.0, 0.0, 0.0])
    assert not safe_by_brute_force(command, velocity, points)
    out, intervened, info = shield(command, velocity, points)
    assert intervened and info.reason == "adjusted" and 0 < info.violation_s < 1.0
    assert safe_by_brute_force(out, velocity, points)
    # Nearest along the way back to the command: a little further toward it is not safe.
    assert not safe_by_brute_force(out + 0.05 * (command - out), velocity, points)
    assert np.linalg.norm(out) <= DEFAULT.max_speed + 1e-9


def test_decisions_agree_with_a_brute_force_rollout():
    rng = np.random.default_rng(6)
    eye = np.zeros(3)  # in a corner: walls ahead and to the left, a pole behind, the floor
    points = np.concatenate([box_surface([1.0, -3, -1.5], [1.2, 3, 1.5], 2000, rng, eye),
                             box_surface([-3, 0.8, -1.5], [1.0, 1.0, 1.5], 2000, rng, eye),
                             box_surface([-1.2, -0.4, -1.5], [-1.0, -0.2, 1.5], 300, rng, eye),
                             box_surface([-3, -3, -0.8], [3, 3, -0.7], 3000, rng, eye)])
    agree = passed = 0
    for _ in range(60):
        command = rng.uniform(-3, 3, 3)
        velocity = rng.uniform(-3, 3, 3)
        passes = not shield(command, velocity, points).intervened
        agree += passes == safe_by_brute_force(command, velocity, points)
        passed += passes
    assert agree == 60 and 10 < passed < 50  # both answers occur, and always the right one


def test_no_safe_command_brakes():
    rng = np.random.default_rng(2)
    points = box_surface([0.7, -3, -1.5], [0.9, 3, 1.5], 3000, rng, np.zeros(3))
    velocity = np.array([3.0, 0.0, 0.0])  # 0.7 m from a wall at 3 m/s: it cannot stop in time
    out, intervened, info = shield([3.0, 0.0, 0.0], velocity, points)
    assert intervened and info.reason == "no_safe_command"
    np.testing.assert_allclose(out, brake_command(velocity))
    assert out[0] < velocity[0] - DEFAULT.max_accel * DEFAULT.tau + 1e-9


def test_a_mover_too_fast_for_the_growing_clearance_is_still_dodged():
    # A 1 m box at 4 m/s, 2.2 m ahead of a hovering vehicle: no command keeps the clearance and
    # its growth from it over the mover horizon, and hovering (or braking) there is being hit.
    # The shield then keeps the clearance without the growth: it dodges, and is not hit.
    speed = np.array([-4.0, 0.0, 0.0])
    world = World([([2.2, -0.5, -0.5], [2.8, 0.5, 0.5], speed)], density=800)
    rng = np.random.default_rng(4)

    def hover_through(shielded: bool) -> tuple[float, set[str]]:
        p, v, t, nearest, reasons = np.zeros(3), np.zeros(3), 0.0, math.inf, set()
        for _ in range(round(1.5 / TICK)):
            out = np.zeros(3)
            if shielded:
                points = world.scan(t, p, rng)
                result = shield(out, v, points, point_velocity=np.tile(speed, (len(points), 1)))
                out = result.command
                reasons.add(result.info.reason)
            v, p = fly(v, out, p)
            t += TICK
            nearest = min(nearest, world.distance(p, t))
        return nearest, reasons

    assert hover_through(False)[0] == 0.0
    nearest, reasons = hover_through(True)
    assert "tight" in reasons and nearest > DEFAULT.collision_radius


def test_given_point_velocities_are_avoided_like_estimated_ones():
    rng = np.random.default_rng(3)
    points = box_surface([2.7, -0.3, -0.3], [3.3, 0.3, 0.3], 800, rng, np.zeros(3))
    still = shield([3.0, 0.0, 0.0], [0.0, 0.0, 0.0], points)
    assert not still.intervened  # standing 2.7 m away it is no danger from a hover...
    coming = np.tile([-3.0, 0.0, 0.0], (len(points), 1))
    moving = shield([3.0, 0.0, 0.0], [0.0, 0.0, 0.0], points, point_velocity=coming)
    assert moving.intervened and moving.info.moving == len(points)  # ...coming at 3 m/s it is
    assert abs(moving.command[1]) + abs(moving.command[2]) > 1.0  # out of its way


# ----------------------------------------------------------------------------- motion estimate
def test_motion_estimate_sees_movers_and_not_resampled_or_revealed_surfaces():
    rng = np.random.default_rng(4)
    eye_then = np.array([-0.3, 0.0, 0.0])  # the UAV moved 0.3 m between the scans
    background = ([5.0, -3, -1.5], [5.2, 3, 1.5])

    def scan(lo, hi, eye):
        return np.concatenate([box_surface(lo, hi, 800, rng, eye),
                               box_surface(*background, 3000, rng, eye)]) - eye

    # Head-on at 2 m/s: its points move at -2 m/s, the resampled wall behind does not.
    now = scan([2.7, -0.3, -0.3], [3.3, 0.3, 0.3], np.zeros(3))
    then = scan([2.9, -0.3, -0.3], [3.5, 0.3, 0.3], eye_then)
    u = estimate_motion(now, then, eye_then, SCAN)
    box = np.abs(now[:, 0] - 2.7) < 1e-6
    assert box.mean() > 0.1 and (np.linalg.norm(u[box], axis=1) > 0).mean() > 0.9
    np.testing.assert_allclose(np.median(u[box], axis=0), [-2.0, 0.0, 0.0], atol=0.25)
    assert not np.any(u[~box])
    # A box gone sideways out of the way reveals wall that was behind it: not a mover.
    then = scan([2.7, -0.3, -0.3], [3.3, 0.3, 0.3], eye_then)
    now = scan([2.7, 1.2, -0.3], [3.3, 1.8, 0.3], np.zeros(3))
    revealed = (now[:, 0] > 4.9) & (np.abs(now[:, 1]) < 1.0)
    assert revealed.sum() > 20 and not np.any(estimate_motion(now, then, eye_then, SCAN)[revealed])
    # Nothing moves: a static scene sampled twice.
    now = scan([2.7, -0.3, -0.3], [3.3, 0.3, 0.3], np.zeros(3))
    then = scan([2.7, -0.3, -0.3], [3.3, 0.3, 0.3], eye_then)
    assert not np.any(estimate_motion(now, then, eye_then, SCAN))


# ---------------------------------------------------------------------------------- bad input
def test_bad_input_gives_a_finite_command():
    rng = np.random.default_rng(5)
    v = np.array([2.0, 0.0, 0.0])
    cmd = np.array([3.0, 0.0, 0.0])
    points = box_surface([1.6, -3, -1.5], [1.8, 3, 1.5], 3000, rng, np.zeros(3)).astype(np.float32)
    clean = shield(cmd, v, points)

    empty = shield(cmd, v, np.empty((0, 3)))
    assert not empty.intervened and np.array_equal(empty.command, cmd)  # nothing sensed
    assert shield(cmd, v, None).info.reason == "clear"

    # NaN and inf rows are dropped: the same answer as without them.
    dirty = points.copy()
    dirty[::7] = np.nan
    dirty[1::7] = np.inf
    kept = points[np.isfinite(dirty).all(1)]
    np.testing.assert_allclose(shield(cmd, v, dirty).command, shield(cmd, v, kept).command)
    # A cloud that is mostly garbage is not trusted: brake.
    garbage = np.full((5000, 3), np.nan, np.float32)
    garbage[:100] = points[:100]
    result = shield(cmd, v, garbage)
    assert result.info.reason == "untrusted_cloud"
    np.testing.assert_allclose(result.command, brake_command(v))

    huge = np.concatenate([rng.uniform(-50, 50, (200_000, 3)), points]).astype(np.float32)
    assert np.isfinite(shield(cmd, v, huge, previous=huge, dt=0.1).command).all()
    far = np.full((1000, 3), 1e30, np.float32)
    assert np.array_equal(shield(cmd, v, far).command, cmd)

    for bad_points in (np.zeros(5), np.zeros((4, 2)), "cloud", [[1.0, "a", 2.0]]):
        result = shield(cmd, v, bad_points)
        assert result.info.reason == "malformed_points" and np.isfinite(result.command).all()
    result = shield([np.nan, 0.0, 0.0], v, points)
    assert result.info.reason == "invalid_command"
    np.testing.assert_allclose(result.command, brake_command(v))
    result = shield(cmd, [np.inf, 0.0, 0.0], points)
    assert result.info.reason == "invalid_velocity" and np.array_equal(result.command, np.zeros(3))
    # An unusable previous frame costs the motion estimate, not the answer.
    for extra in (dict(previous=points, dt=math.nan), dict(previous=points, offset=[np.nan] * 3),
                  dict(previous=np.zeros((3, 2))), dict(previous=points, dt=-1.0, age=math.inf)):
        np.testing.assert_allclose(shield(cmd, v, points, **extra).command, clean.command)
    tensors = shield(torch.tensor(cmd), torch.tensor(v), torch.from_numpy(points))
    np.testing.assert_allclose(tensors.command, clean.command)


def test_rollouts_fly_the_simulators_vehicle():
    from dnav_ros.navigator import kernels
    from dnav_ros.sim.config import VehicleConfig
    from dnav_ros.sim.vehicle import kinematics

    rng = np.random.default_rng(7)
    vehicle = VehicleConfig()
    for _ in range(20):
        v, c = rng.uniform(-3, 3, 3), rng.uniform(-4, 4, 3)
        ours = kernels._fly(*v, *c, DEFAULT.tau, DEFAULT.max_accel, DEFAULT.max_speed, TICK)
        one, zero = torch.ones(1), torch.zeros(1)
        state = torch.tensor(np.array([v]), dtype=torch.float32)
        wanted = torch.tensor(np.array([c]), dtype=torch.float32)
        _, theirs, *_ = kinematics(vehicle, one * vehicle.tau_min, one * vehicle.max_accel[0],
                                   zero, torch.zeros(1, 3), state, zero, wanted, zero, TICK)
        np.testing.assert_allclose(ours, theirs[0].numpy(), atol=1e-5)
        np.testing.assert_allclose(ours, fly(v, c, np.zeros(3))[0], atol=1e-12)
    assert (DEFAULT.tau, DEFAULT.max_accel, DEFAULT.max_speed) == (
        vehicle.tau_min, vehicle.max_accel[0], vehicle.max_speed)


def test_config_is_checked():
    with pytest.raises(ValueError, match="margin"):
        ShieldConfig(margin=-0.1)
    with pytest.raises(ValueError, match="cell"):
        ShieldConfig(cell=0.3)  # smaller than the clearance
    assert dataclasses.replace(DEFAULT, max_speed=2.0).candidates().max() == pytest.approx(2.0)


def test_the_navigators_path_reads_the_history_as_the_shield_reads_hand_built_clouds():
    """shield_history (the navigator's path: the kernel reads the history's own storage) gives
    what shield gives on the clouds built by hand: the current scan shifted to the UAV now
    (eq. 3's shift), the scan ``frame`` back at its offset (at most the oldest), the memory's
    unseen points joined to both. A box crossing at 2 m/s toward the path, others ahead, one
    whose top the Mid-360's lowest beam loses: the command is changed, by the motion estimate
    too."""
    from dnav_ros.navigator.shield import shield_history
    from dnav_ros.perception import PerceptionConfig, ScanHistory

    world = World([((2.0, -3.0, 0.5), (2.6, -2.4, 1.5), (0.0, 2.0, 0.0)),
                   ((3.0, 0.6, 0.0), (3.4, 1.0, 1.1), (0.0, 0.0, 0.0)),
                   ((1.0, -0.4, 0.0), (1.6, 0.4, 0.85), (0.0, 0.0, 0.0))])  # its top leaves
    # the scan as the UAV comes near
    rng = np.random.default_rng(3)
    history = ScanHistory(PerceptionConfig(history=3))
    memory = ScanMemory(DEFAULT)
    taken = []
    for k, x in enumerate((-0.3, -0.15, 0.0)):
        eye = np.array([x, 0.0, 1.0])
        scan = world.scan(0.1 * k, eye, rng).astype(np.float32)
        scan = scan[scan[:, 2] >= np.hypot(scan[:, 0], scan[:, 1]) * math.tan(math.radians(-7))]
        history.push(torch.from_numpy(scan)[None], None, torch.eye(3)[None],
                     torch.from_numpy(eye[None]).float())
        memory.remember_newest(history, 0, 0.1 * k)
        taken.append((eye, scan))
    now = np.array([0.1, 0.0, 1.0])
    command, velocity = np.array([3.0, 0.0, 0.0]), np.array([1.5, 0.0, 0.0])
    unseen = memory.unseen(now)
    assert len(unseen) > 0  # earlier scans' points below the beam band: joined to both
    # A ceiling 0.35 m above the UAV too (nearer than the clearance: the shield must take it
    # down), which the navigator's path places by the UAV's position.
    fenced = dataclasses.replace(DEFAULT, geofence_max=(math.inf, math.inf, 1.35))
    commands = []
    for (frame, back), cfg in zip(((2, 0), (9, 0), (1, 1), (2, 0)), (DEFAULT,) * 3 + (fenced,),
                                  strict=True):
        fast = shield_history(command, velocity, history, 0, now, frame, memory, cfg, dt=0.1,
                              age=0.05)
        (eye, scan), (there, previous) = taken[2], taken[back]
        slow = shield(command, velocity, scan + (eye - now), previous, cfg, offset=there - now,
                      dt=0.1, age=0.05, unseen=unseen, position=now)
        assert fast.intervened and fast.info.moving > 0, fast
        np.testing.assert_allclose(fast.command, slow.command, atol=1e-5)
        assert fast.info == slow.info
        commands.append(fast.command)
    assert not np.allclose(commands[3], commands[0])  # the fence changed the answer


def test_the_geofence_is_braked_for_like_a_wall_and_led_back_into_from_outside():
    cfg = dataclasses.replace(DEFAULT, geofence_min=(-math.inf, -math.inf, 0.0),
                              geofence_max=(5.0, math.inf, 3.0))

    def fenced(command, p0, v0, duration):
        p, v, highest, farthest, changed = np.array(p0, float), np.array(v0, float), 0.0, 0.0, 0
        for _ in range(round(duration / TICK)):
            out, intervened, info = shield(command, v, None, cfg=cfg, position=p)
            assert info.reason in ("clear", "adjusted"), info
            changed += intervened
            v, p = fly(v, out, p, cfg)
            highest, farthest = max(highest, p[2]), max(farthest, p[0])
        return p, v, highest, farthest, changed

    # Climbing at the ceiling and flying at the far face, nothing sensed: it levels off under the
    # one and stops before the other, each the clearance away, as braking allows.
    p, v, highest, farthest, changed = fenced([2.5, 0.0, 1.5], [0, 0, 1.0], [2.5, 0, 0], 4.0)
    assert changed > 0 and highest <= 3.0 - cfg.clearance + 1e-6
    assert 5.0 - cfg.clearance - 0.2 < farthest <= 5.0 - cfg.clearance + 1e-6
    assert np.linalg.norm(v) < 0.2
    # Outside (above the ceiling), a level command is taken back in, and on to the clearance:
    # as from a point inside it, every step at least ESCAPE (1 cm) farther in.
    p, *_ = fenced([1.0, 0.0, 0.0], [0, 0, 3.3], [0, 0, 0], 2.0)
    assert p[2] < 3.0
    p, *_ = fenced([1.0, 0.0, 0.0], [0, 0, 3.3], [0, 0, 0], 5.0)
    assert p[2] <= 3.0 - cfg.clearance + 0.02
    # Open in the command's direction: unchanged, like free space.
    out, intervened, _ = shield([-2.0, 1.0, 0.0], [0, 0, 0], None, cfg=cfg, position=[0, 0, 1])
    assert not intervened and np.array_equal(out, [-2.0, 1.0, 0.0])
    # A fence cannot be placed without a position: brake.
    for position in (None, [np.nan, 0.0, 1.0]):
        result = shield([1.0, 0.0, 0.0], [2.0, 0, 0], None, cfg=cfg, position=position)
        assert result.info.reason == "invalid_position"
        np.testing.assert_allclose(result.command, brake_command([2.0, 0, 0], cfg))
    for lo, hi in (((0, 0, 0), (5, 5, 0.7)), ((0, 0, math.nan), (5, 5, 3))):
        with pytest.raises(ValueError, match="geofence"):
            ShieldConfig(geofence_min=lo, geofence_max=hi)


def test_the_shield_settings_file_is_the_defaults_and_the_speed_is_the_models(tmp_path):
    from dnav_ros.config import ConfigError
    from dnav_ros.navigator.shield import load_config

    shipped = Path(__file__).resolve().parents[1] / "config" / "shield.yaml"
    assert load_config(shipped, 3.0) == DEFAULT
    assert load_config("", 2.0) == dataclasses.replace(DEFAULT, max_speed=2.0)
    mine = tmp_path / "mine.yaml"
    mine.write_text("tau: 0.8\nmax_accel: 3.0\nhold: 0.2\n")
    cfg = load_config(mine, 2.5)
    assert (cfg.tau, cfg.max_accel, cfg.hold, cfg.max_speed) == (0.8, 3.0, 0.2, 2.5)
    mine.write_text("max_speed: 5.0\n")
    with pytest.raises(ConfigError, match="max_speed"):
        load_config(mine, 3.0)
    mine.write_text("tua: 0.8\n")
    with pytest.raises(ConfigError, match="tua"):
        load_config(mine, 3.0)


@pytest.mark.parametrize("memory", [True, False])
def test_an_obstacle_top_that_drops_out_of_sight_is_remembered(memory):
    """Level flight at 2.5 m/s toward a box whose top is 0.15 m below the vehicle, seen only
    above -7 deg: from 1.2 m on its top is out of sight. With the memory of the last second's
    scans the shield stops short of it; without, the vehicle skims into it."""
    box = World([((2.5, -1.0, 0.0), (3.5, 1.0, 1.35), (0.0, 0.0, 0.0))], density=3000)
    out = closed_loop(box, ahead(2.5), (0.0, 0.0, 1.5), (2.5, 0.0, 0.0), 3.0,
                      fov_min_deg=-7.0, memory=memory)
    if memory:
        assert out["nearest"] > DEFAULT.collision_radius, out
    else:
        assert out["nearest"] < DEFAULT.collision_radius, out


def test_the_memory_holds_only_what_is_out_of_sight_and_recent():
    memory = ScanMemory(dataclasses.replace(DEFAULT, memory_s=0.5))
    below = np.array([[1.0, 0.0, -0.5]], np.float32)  # -27 deg from where it was seen
    level = np.array([[1.0, 0.0, 0.2]], np.float32)  # in sight: the current scan has it
    memory.remember(np.concatenate((below, level)), (0.0, 0.0, 1.0), 0.0)
    assert len(memory.unseen((0.0, 0.0, 1.0))) == 0  # the newest scan is the current one
    memory.remember(np.empty((0, 3), np.float32), (0.0, 0.0, 1.0), 0.1)
    np.testing.assert_allclose(memory.unseen((0.5, 0.0, 1.0)), [[0.5, 0.0, -0.5]], atol=1e-6)
    memory.remember(np.empty((0, 3), np.float32), (0.0, 0.0, 1.0), 0.7)  # 0.7 s later
    assert len(memory.unseen((0.5, 0.0, 1.0))) == 0


def test_the_memory_holds_from_afar_what_the_shield_reads_within_its_static_reach():
    """A box top 0.3 m below the vehicle is seen 3.5 m off (-5 deg) and lost at 2.4 m: the
    memory holds it from there (memory_radius 4 m) but hands the shield only what is within
    the static reach (1.6 m at v_max 3 m/s: nothing farther can matter to the static rule),
    more of it at a higher speed."""
    cfg = DEFAULT
    memory = ScanMemory(cfg)
    top = np.array([[3.5, 0.0, -0.3]], np.float32)
    memory.remember(top, (0.0, 0.0, 1.0), 0.0)
    memory.remember(np.empty((0, 3), np.float32), (0.0, 0.0, 1.0), 0.1)
    assert len(memory.keys) == 1
    assert len(memory.unseen((0.0, 0.0, 1.0))) == 0  # 3.5 m away
    assert len(memory.unseen((1.5, 0.0, 1.0))) == 0  # 2.0 m: beyond the reach at v_max
    assert len(memory.unseen((1.5, 0.0, 1.0), speed=4.0)) == 1  # the reach at 4 m/s: 2.4 m
    np.testing.assert_allclose(memory.unseen((2.2, 0.0, 1.0)), [[1.3, 0.0, -0.3]], atol=0.1)


def test_the_memory_sorts_its_voxel_keys_as_a_stable_sort_does():
    from dnav_ros.navigator import kernels

    rng = np.random.default_rng(5)
    for n in (0, 1, 7, 5000):
        keys = rng.integers(0, 1 << (3 * kernels.KEY_BITS), n)
        keys[n // 2:] = keys[: n - n // 2]  # duplicates: their input order is kept
        np.testing.assert_array_equal(kernels._radix_order(keys),
                                      np.argsort(keys, kind="stable"))
    with pytest.raises(ValueError, match="memory_voxel"):
        ShieldConfig(memory_radius=60.0)  # keys would repeat within the memory's span


def test_the_memory_holds_a_surface_once_however_often_it_was_seen():
    """Thinned across scans: twenty scans of one box top (resampled by other rays each time) are
    held as one point per voxel, the newest scan's where it saw the voxel again, and every
    remembered point stays within a voxel's diagonal of the surface's points (no gap the
    clearance could pass through)."""
    cfg = DEFAULT
    memory = ScanMemory(cfg)
    rng = np.random.default_rng(0)
    tops, up = [], np.array([0.0, 0.0, 1.0], np.float32)
    for k in range(20):
        top = np.column_stack((rng.uniform(0.3, 1.1, 400), rng.uniform(-0.4, 0.4, 400),
                               np.full(400, -0.6))).astype(np.float32)
        tops.append(top)
        memory.remember(top, (0.0, 0.0, 1.0), 0.05 * k)
    voxels = {tuple(c) for c in np.floor(
        (np.concatenate(tops) + up) / cfg.memory_voxel).astype(int)}
    assert len(memory.keys) == len(voxels)  # 20 x 400 points, one per voxel
    newest = memory.stamps == 0.05 * 19  # the voxels the last scan saw: its points
    last = {tuple(c) for c in np.floor((tops[-1] + up) / cfg.memory_voxel).astype(int)}
    assert newest.sum() == len(last)
    assert np.isin(memory.points[newest] - up, tops[-1]).all(axis=1).all()
    memory.remember(np.empty((0, 3), np.float32), (0.0, 0.0, 1.0), 1.0)
    unseen = memory.unseen((0.0, 0.0, 1.0))
    assert len(unseen) == len(voxels)
    every = np.concatenate(tops)
    gap = np.linalg.norm(every[:, None, :2] - unseen[None, :, :2], axis=2).min(axis=1)
    assert gap.max() <= math.sqrt(2) * cfg.memory_voxel
    # A voxel seen again stays; those not seen for memory_s go, the rest in time order.
    memory.remember(tops[0][:1], (0.0, 0.0, 1.0), 1.9)
    assert len(memory.keys) == 1 + int(np.sum(memory.stamps[1:] >= 0.9))
    memory.remember(np.empty((0, 3), np.float32), (0.0, 0.0, 1.0), 2.95)
    assert len(memory.keys) == 0


def test_a_simulated_flight_gives_the_navigator_the_simulated_vehicles_shield(tmp_path):
    """dnav demo-flight writes the shield settings of the scenario's vehicle for the navigator
    (the forest's: 0.5 s lag, 4 m/s^2, 100 ms of command delay on the hold), which load back
    as the evaluation's shield for that vehicle."""
    from dnav_ros.eval.evaluate import scenario_for_eval, vehicle_shield
    from dnav_ros.navigator.shield import load_config
    from dnav_ros.nodes.demo_flight import shield_file

    cfg = load_config(shield_file("forest", 3.0, tmp_path), 3.0)
    assert cfg == vehicle_shield(scenario_for_eval("forest"), 3.0)
    assert (cfg.tau, cfg.max_accel, cfg.hold) == (0.5, 4.0, 0.2)
