"""What a pilot expects of the shipped base model, through the navigator's core on LiDAR clouds
of the simulated Mid-360: hovering in open space with the goal 15 m ahead at the same height it
flies at the goal and level; with a wall 1.2 m ahead it brakes or turns away."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from ros_helpers import SHIPPED_MODEL, one_torch_thread  # noqa: F401 (autouse)

from dnav_ros.navigator import NavigatorConfig, NavigatorCore
from dnav_ros.policy import load_policy
from dnav_ros.sim.config import SimConfig, WorldConfig
from dnav_ros.sim.env import NavEnv

HEIGHT = 1.5
START = np.array([10.0, 20.0, HEIGHT])
GOAL = START + np.array([15.0, 0.0, 0.0])


def mean_command(wall: bool, seconds: float = 2.0, model: str = SHIPPED_MODEL) -> np.ndarray:
    """Mean commanded velocity of a vehicle held still at START (the command is not flown):
    clouds at 10 Hz, odometry at 20 Hz, FAST-LIO style (pose only)."""
    env = NavEnv(SimConfig(name="pilot", world=WorldConfig(n_static=2)), batch_size=1, seed=0,
                 device="cpu", full_range_scans=True)
    env.reset()
    w = env.world
    w.boxes[..., :2] = w.cylinders[..., :2] = -50.0  # no clutter: open space, no roof
    if wall:  # 12 m wide, 4 m tall, its face 1.2 m ahead
        w.boxes[0, 0] = (START[0] + 1.2 + 0.2, START[1], 2.0, 0.2, 6.0, 2.0, 1.0, 0.0)
    policy = load_policy(model)
    core = NavigatorCore(NavigatorConfig(), policy)
    core.set_targets(GOAL[None], "")
    identity_q = np.array([0.0, 0.0, 0.0, 1.0])
    commands = []
    for tick in range(round(seconds / 0.05)):
        t = tick * 0.05
        core.on_odom(t, t, "camera_init", START, identity_q)
        if tick % 2 == 0:
            points, valid = env.lidar.scan(w, START[None], np.eye(3)[None], np.ones(1, bool),
                                           tick)
            core.on_cloud(t, t, "body", points[0][valid[0]])
        result = core.tick(t)
        if result.state == "navigating" and tick >= 10:  # the history and estimates settled
            commands.append(result.velocity)
    assert commands
    return np.mean(commands, axis=0)


@pytest.mark.parametrize("wall", [False, True], ids=["open_space", "wall_ahead"])
def test_shipped_model_flies_at_the_goal_level_and_brakes_at_a_wall(wall):
    with torch.inference_mode():
        v = mean_command(wall)
    heading = np.degrees(np.arctan2(v[1], v[0]))  # the goal is along +x
    if not wall:
        assert v[0] > 1.5, v  # goes
        assert abs(heading) < 15.0, v  # at the goal
        climb = np.degrees(np.arctan2(v[2], np.hypot(v[0], v[1])))
        assert abs(climb) < 10.0, v  # level (the first model climbed at 1 m/s: 20 deg)
    else:
        assert v[0] < 1.0, v  # brakes or turns away instead of flying on
