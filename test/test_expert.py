"""The privileged expert: rollouts and scoring on hand-built cases, its choice rule, bad input."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from dnav_ros.eval.evaluate import evaluate
from dnav_ros.expert import Expert, ExpertConfig
from dnav_ros.expert.route import cost_to_go, field_at
from dnav_ros.sim.config import SimConfig, WorldConfig, load_scenario
from dnav_ros.sim.env import NavEnv

FAR = -50.0  # rows parked here are out of every test's reach


def hand_built(n_static: int = 2, n_linear: int = 0, **world: object) -> NavEnv:
    """One env whose obstacles the test writes itself (every row parked far away first)."""
    cfg = SimConfig(name="hand", world=WorldConfig(n_static=n_static, n_linear=n_linear,
                                                   **world))
    env = NavEnv(cfg, batch_size=1, seed=0, device="cpu")
    env.reset()
    w = env.world
    for rows in (w.boxes, w.cylinders):
        rows[..., 0:2] = FAR
    w.mover_target[...] = FAR
    w.mover_speed[...] = 0.0
    w.mover_timer[...] = 1e9  # no speed redraws
    return env


def place(env: NavEnv, position: tuple[float, float, float],
          goal: tuple[float, float, float]) -> None:
    """Hover at ``position`` with ``goal`` the final (and active) target."""
    v = env.vehicle
    v.position[0] = torch.tensor(position)
    v.odom_position[0] = v.position[0]
    v.velocity.zero_()
    env.world.goal[0] = goal
    env.targets[0, -1] = torch.tensor(goal)
    env.active.zero_()


def fly(env: NavEnv, expert: Expert, seconds: float) -> dict[str, bool]:
    """Closed loop with the expert; the first episode's end (or none)."""
    for _ in range(round(seconds / env.cfg.dt)):
        result = env.step(expert.act(env))
        if result.episodes:
            return {k: bool(result.episodes[k][0]) for k in ("success", "collision", "crossed")}
    return {}


def wall_env() -> NavEnv:
    """A 12 m wide, 6 m tall wall across the goal line, its face 1.2 m ahead of the UAV."""
    env = hand_built()
    env.world.boxes[0, 0] = (8.0, 20.0, 3.0, 0.3, 6.0, 3.0, 1.0, 0.0)
    place(env, (6.5, 20.0, 1.5), (35.0, 20.0, 1.5))
    return env


def test_wall_ahead_brakes_or_turns_and_straight_on_is_scored_colliding() -> None:
    env = wall_env()
    expert = Expert()
    command = expert.plan(env)[0]
    assert expert.free[0]
    assert command[0] < 1.0  # not flying on toward the wall (3 m/s would hit it in < 1 s)
    straight = np.array([[3.0, 0.0, 0.0]])
    _, worst = expert.score(env, straight)
    assert worst[0] > 0.0  # the rollout reaches the wall: colliding
    _, worst = expert.score(env, command[None])
    assert worst[0] <= 0.0
    assert fly(env, expert, 4.0).get("collision") is not True


def test_crossing_mover_is_predicted_and_avoided() -> None:
    env = hand_built(n_static=0, n_linear=2)
    w = env.world
    cyl = w.lin_cyl.start
    w.cylinders[0, cyl] = (9.5, 22.5, 0.0, 4.5, 0.5)
    mover = w.mover_speed.shape[1] - 1  # the cylinder mover (boxes first)
    w.mover_target[0, mover] = (9.5, -20.0)
    place(env, (5.0, 20.0, 1.5), (35.0, 20.0, 1.5))
    expert = Expert()
    expert.plan(env)
    # Straight on at 3 m/s passes 2 m beside the cylinder standing still; crossing the line
    # at 1.5 m/s it arrives there with the UAV (~1.7 s): only the prediction tells.
    straight = np.array([[3.0, 0.0, 0.0]])
    assert expert.score(env, straight)[1][0] <= 0.0
    w.mover_speed[0, mover] = 1.5
    assert expert.score(env, straight)[1][0] > 0.0
    outcome = fly(env, expert, 5.0)
    assert outcome.get("collision") is not True
    assert env.vehicle.position[0, 0] > 12.0  # got past it


def test_head_on_mover_is_avoided() -> None:
    env = hand_built(n_static=0, n_linear=2)
    w = env.world
    w.cylinders[0, w.lin_cyl.start] = (10.0, 20.0, 0.0, 4.5, 0.6)
    mover = w.mover_speed.shape[1] - 1
    w.mover_target[0, mover] = (-20.0, 20.0)
    w.mover_speed[0, mover] = 2.0
    place(env, (5.0, 20.0, 1.5), (35.0, 20.0, 1.5))
    expert = Expert()
    command = expert.plan(env)[0]
    assert expert.free[0]
    # Closing at 5 m/s, 3.9 m apart: it must leave the line (or back off), not fly on.
    assert abs(command[1]) > 0.5 or command[0] < 0.0
    outcome = fly(env, expert, 6.0)
    assert outcome.get("collision") is not True
    assert env.vehicle.position[0, 0] > 12.0 or outcome.get("success")


def test_ring_is_crossed_from_an_offset_approach() -> None:
    ring = load_scenario("ring_crossing")
    cfg = dataclasses.replace(ring, world=dataclasses.replace(ring.world, n_static=0,
                                                              n_linear=0))
    env = NavEnv(cfg, batch_size=1, seed=4, device="cpu")
    env.reset()
    centre, normal = env.world.ring_centre[0, 0], env.world.ring_normal[0, 0]
    lateral = np.array([-normal[1], normal[0], 0.0])
    start = centre - 4.0 * normal + 1.0 * lateral
    v = env.vehicle
    v.position[0] = torch.tensor(start, dtype=torch.float32)
    v.odom_position[0] = v.position[0]
    outcome = fly(env, Expert(), 20.0)
    assert env.world.ring_stage[0, 0] == 2 or outcome.get("crossed")
    assert outcome.get("collision") is not True


def candidate_commands(expert: Expert, env: NavEnv, picks: np.ndarray) -> np.ndarray:
    """World commands [B,3] of the grid candidates ``picks`` [B] (headings relative to the
    direction to each env's target, as the planner builds them)."""
    rel = (env.target - env.vehicle.position).numpy().astype(np.float64)
    yaw = np.arctan2(rel[:, 1], rel[:, 0]) + expert.grid_heading[picks]
    climb, speed = expert.grid_climb[picks], expert.grid_speed[picks]
    return np.stack((speed * np.cos(climb) * np.cos(yaw), speed * np.cos(climb) * np.sin(yaw),
                     speed * np.sin(climb)), 1)


def test_never_picks_a_colliding_candidate_when_a_free_one_exists() -> None:
    env = NavEnv(load_scenario("complex_dynamic"), batch_size=16, seed=11, device="cpu")
    env.reset()
    expert = Expert()
    rng = np.random.default_rng(0)
    n_grid = len(expert.grid_heading)
    checked_free = 0
    for _ in range(20):
        command = expert.plan(env)
        free = expert.free.copy()
        _, worst = expert.score(env, command)
        assert (worst[free] <= 0.0).all()  # what it calls free, it scored free
        # Where it found no free candidate, none of these candidates may be free either:
        # hover and 8 random grid candidates per env.
        others = [np.zeros((16, 3))] + [candidate_commands(expert, env, rng.integers(0, n_grid, 16))
                                        for _ in range(8)]
        for other in others:
            _, other_worst = expert.score(env, other)
            assert free[other_worst <= 0.0].all()
            checked_free += int((other_worst <= 0.0).sum())
        env.step(torch.as_tensor(expert.act(env)))
    assert checked_free > 0  # the check saw free candidates at all


def test_bad_input_gives_a_valid_command() -> None:
    env = NavEnv(load_scenario("empty"), batch_size=3, seed=2, device="cpu")
    env.reset()
    env.targets[1, -1] = env.vehicle.position[1]  # target at the UAV's position
    env.vehicle.position[2, 0] = float("nan")
    expert = Expert()
    command = expert.plan(env)
    assert np.isfinite(command).all()
    assert expert.free[:2].all()  # no obstacles: a free candidate always exists
    np.testing.assert_array_equal(command[2], 0.0)  # NaN state: hover
    assert np.linalg.norm(command[0]) > 2.0  # open space: full speed toward the goal
    action = expert.act(env)
    assert torch.isfinite(action).all() and action.abs().max() <= 1.0 + 1e-6


def test_route_goes_around_a_wall() -> None:
    boxes = np.array([[10.0, 10.0, 1.0, 0.2, 4.0, 1.0, 1.0, 0.0]])  # wall x=10, y 6..14
    cylinders = np.zeros((0, 5))
    field = np.empty((50, 50))
    cost_to_go(boxes, 1, cylinders, 0, 15.0, 10.0, 0.4, 50, 50, 0.5, 10.0, field)
    # In open space the field is the distance (8-connected grid: within 8 %).
    assert field_at(field, 0.4, 15.0, 14.0) == pytest.approx(4.0, rel=0.08)
    # Behind the wall it is the way around: up to a wall end (+0.5 m inflation) and back.
    around = 2 * math.hypot(5.0, 4.5)
    assert field_at(field, 0.4, 5.0, 10.0) == pytest.approx(around, rel=0.08)


def test_the_route_knows_the_whole_map_or_what_the_vehicle_has_had_in_sight() -> None:
    """route_map "map": the route goes round a wall 13 m ahead from the start; "seen": only
    once the wall has come within visible_radius, and then for the rest of the episode, even
    if it was in sight for one tick between two routes; "visible": only while it is."""
    env = hand_built()
    wall = (20.0, 20.0, 3.0, 0.3, 6.0, 3.0, 1.0, 0.0)  # x = 20, y 14..26

    def route_at_start(kind: str, every: float, path: list[float]) -> list[float]:
        """The route's cost-to-go at the start after each plan, the vehicle at x = path[k]."""
        expert, at = Expert(ExpertConfig(route_map=kind, route_every_s=every)), []
        env.steps[:] = 0
        for x in path:
            place(env, (x, 20.0, 1.5), (35.0, 20.0, 1.5))
            expert.plan(env)
            env.steps[:] = 1  # the episode goes on: no new episode's route
            at.append(field_at(expert.fields[0, 0], expert.cfg.route_cell, 6.5, 20.0))
        return at

    straight = route_at_start("map", 0.0, [6.5])[0]  # no obstacle yet
    assert straight == pytest.approx(35.0 - 6.5, rel=0.08)
    env.world.boxes[0, 0] = wall
    # Far (13 m), near (the wall's 6 m circle within 5 m of the UAV: in sight), far again.
    path = [6.5, 14.5, 6.5]
    detour = route_at_start("map", 0.0, path)
    assert detour[0] > straight + 2.0 and detour == [detour[0]] * 3
    assert route_at_start("seen", 0.0, path) == pytest.approx([straight, *detour[1:]], rel=1e-6)
    assert route_at_start("visible", 0.0, path) == pytest.approx(
        [straight, detour[0], straight], rel=1e-6)
    # Routes at most every 0.5 s (10 plans): the wall in sight for one plan in between still
    # counts for "seen" at the next route; for "visible" it is gone by then.
    brief = [6.5, 14.5, *[6.5] * 10]
    assert route_at_start("seen", 0.5, brief)[-2:] == pytest.approx([straight, detour[0]],
                                                                      rel=1e-6)
    assert route_at_start("visible", 0.5, brief)[-1] == pytest.approx(straight, rel=1e-6)
    with pytest.raises(ValueError):
        ExpertConfig(route_map="memory")


def test_expert_is_a_privileged_evaluation_baseline() -> None:
    sim = load_scenario("dense_static")
    result = evaluate(Expert(), sim, episodes=4, seed=0)
    assert result["success"] >= 0.75 and result["mean_speed"] > 1.5


def test_visible_radius_limits_what_the_expert_sees() -> None:
    env = hand_built()
    env.world.cylinders[0, 0] = (10.0, 20.0, 0.0, 4.5, 0.5)  # footprint 3 m away
    place(env, (6.5, 20.0, 1.5), (35.0, 20.0, 1.5))
    straight = np.array([[3.0, 0.0, 0.0]])
    for radius, collides in ((5.0, True), (2.0, False)):
        expert = Expert(ExpertConfig(visible_radius=radius))
        expert.plan(env)
        assert (expert.score(env, straight)[1][0] > 0.0) == collides
    with pytest.raises(ValueError):
        ExpertConfig(commit_s=3.0, horizon_s=2.0)


def test_the_label_depends_on_what_was_flown_not_on_an_unexecuted_plan() -> None:
    """DAgger labels states another pilot flew: the smoothness reference and the previous
    candidate are the vehicle's last command. An expert that planned every tick while a fixed
    command flew, and one that never planned before, choose the same command."""
    env = NavEnv(load_scenario("medium_dynamic"), batch_size=4, seed=5, device="cpu")
    env.reset()
    planning = Expert()
    sideways = torch.tensor([[0.0, 0.6, 0.0]]).expand(4, 3)
    for _ in range(10):
        planning.plan(env)
        env.step(sideways)
    label = planning.plan(env)
    np.testing.assert_array_equal(planning.previous, env.commands[0].double().numpy())
    np.testing.assert_array_equal(label, Expert().plan(env))


def test_the_previous_choice_may_be_the_vehicles_velocity() -> None:
    """ExpertConfig.previous = "velocity": the reference is the velocity the student observes,
    so the label is the one a command-referenced expert gives when that velocity was the
    command flown."""
    env = NavEnv(load_scenario("medium_dynamic"), batch_size=4, seed=5, device="cpu")
    env.reset()
    for _ in range(10):
        env.step(torch.tensor([[0.0, 0.6, 0.0]]).expand(4, 3))
    by_velocity = Expert(ExpertConfig(previous="velocity"))
    label = by_velocity.plan(env)
    np.testing.assert_array_equal(by_velocity.previous, env.vehicle.velocity.double().numpy())
    env.commands[0] = env.vehicle.velocity
    np.testing.assert_array_equal(label, Expert().plan(env))
    with pytest.raises(ValueError):
        ExpertConfig(previous="plan")


def test_clear_below_keeps_air_under_the_path() -> None:
    """A box top 0.7 m under the straight line to the goal: free for the vehicle's point alone,
    colliding once the expert keeps 1 m of clear air under its path (the LiDAR's blind cone)."""
    env = hand_built()
    env.world.boxes[0, 0] = (12.0, 20.0, 0.5, 1.0, 1.0, 0.5, 1.0, 0.0)  # top at z = 1.0
    place(env, (8.0, 20.0, 1.7), (30.0, 20.0, 1.7))
    straight = np.array([[3.0, 0.0, 0.0]])
    for below, collides in ((0.0, False), (1.0, True)):
        expert = Expert(ExpertConfig(clear_below=below))
        expert.plan(env)
        assert (expert.score(env, straight)[1][0] > 0.0) == collides
    with pytest.raises(ValueError):
        ExpertConfig(clear_below=-0.5)


def test_the_rollouts_fly_the_commands_still_in_the_delay_line_first() -> None:
    """A vehicle with a 3-tick command delay that has just sent 3 m/s toward a wall 1.2 m ahead
    flies those commands for 0.15 s whatever it sends now: braking from hover is free for a
    vehicle without the delay, colliding for one with it (the rollout starts where the delay
    line leaves it)."""
    hover = np.zeros((1, 3))
    worst = {}
    for delay in (0, 3):
        cfg = SimConfig(name="hand", world=WorldConfig(n_static=2),
                        vehicle=dataclasses.replace(SimConfig().vehicle,
                                                    command_delay=(delay, delay), tau_min=0.2,
                                                    tau_max=0.2))
        env = NavEnv(cfg, batch_size=1, seed=0, device="cpu")
        env.reset()
        env.world.boxes[..., 0:2] = FAR
        env.world.cylinders[..., 0:2] = FAR
        env.world.boxes[0, 0] = (8.0, 20.0, 3.0, 0.3, 6.0, 3.0, 1.0, 0.0)
        place(env, (6.5, 20.0, 1.5), (35.0, 20.0, 1.5))
        env.vehicle.velocity[0] = torch.tensor([2.5, 0.0, 0.0])
        env.vehicle.sent[:] = torch.tensor([3.0, 0.0, 0.0])  # what it sent the last ticks
        expert = Expert()
        expert.plan(env)
        worst[delay] = expert.score(env, hover)[1][0]
    assert worst[0] <= 0.0 < worst[3]


def test_in_flight_lists_the_delay_line_in_the_order_the_vehicle_flies_it() -> None:
    """Distinct commands sent over 3 ticks to a vehicle with a 2-tick delay: in_flight gives
    what the vehicle will fly on the next two ticks, which stepping it then confirms."""
    from dnav_ros.expert.planner import in_flight
    from dnav_ros.sim.config import VehicleConfig
    from dnav_ros.sim.vehicle import Vehicle

    v = Vehicle(VehicleConfig(command_delay=(2, 2), tau_min=0.05, tau_max=0.05,
                              max_accel=(1e3, 1e3)), 1, torch.device("cpu"),
                torch.Generator().manual_seed(0))
    v.reset(torch.arange(1), torch.zeros(1, 3), torch.zeros(1))
    for speed in (0.5, 1.0, 1.5):
        v.step(torch.tensor([[speed, 0.0, 0.0]]), torch.zeros(1), 0.05)
    pending, count = in_flight(v)
    assert count.tolist() == [2]
    np.testing.assert_allclose(pending[0, :2, 0], [1.0, 1.5])
    flown = []
    for _ in range(2):  # tau = dt: the vehicle reaches each command within its tick
        v.step(torch.tensor([[9.0, 0.0, 0.0]]), torch.zeros(1), 0.05)
        flown.append(v.velocity[0, 0].item())
    np.testing.assert_allclose(flown, [1.0, 1.5], atol=1e-5)
