"""A generated LiDAR sequence for benchmarks and the offline demo (no simulator needed).

Points are sampled on the surfaces of a cluttered scene -- vertical posts, a floor, a wall and
one post moving across the path -- with a Mid-360-like angular spread ([-7, 52] deg) and no
occlusion. It is a load generator with realistic point counts and range distribution, not a
sensor model (the simulator provides that).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor

from dnav_ros.perception.frames import euler_to_matrix


@dataclass
class Scan:
    """One frame as a vehicle would deliver it: body-frame points and the odometry pose."""

    points_body: Tensor  # [N,3]
    position: Tensor  # [3] world ENU
    rotation: Tensor  # [3,3] body -> world
    velocity: Tensor  # [3]
    stamp: float


def scan_sequence(
    points: int = 20000,
    rate_hz: float = 20.0,
    speed: float = 2.0,
    seed: int = 0,
    goal: tuple[float, float, float] = (30.0, 0.0, 1.5),
) -> Iterator[Scan]:
    """Endless scans of a UAV flying along +x at ``speed`` with a slight pitch and yaw wobble."""
    gen = torch.Generator().manual_seed(seed)
    posts = torch.rand(40, 2, generator=gen) * torch.tensor([40.0, 12.0]) - torch.tensor([5.0, 6.0])
    radius = 0.2 + 0.35 * torch.rand(40, generator=gen)
    dt = 1.0 / rate_hz
    step = 0
    while True:
        t = step * dt
        position = torch.tensor([speed * t, 0.3 * math.sin(0.5 * t), 1.5])
        yaw = torch.tensor(0.2 * math.sin(0.7 * t))
        pitch = torch.tensor(0.08)
        roll = torch.tensor(0.03 * math.sin(1.3 * t))
        rotation = euler_to_matrix(roll, pitch, yaw)
        mover = torch.tensor([position[0] + 4.0, 3.0 - 1.5 * t % 6.0])
        world = _scene_points(points, gen, posts, radius, mover, position)
        body = (world - position) @ rotation  # world -> body: R^T (p - p_uav)
        yield Scan(body, position, rotation, torch.tensor([speed, 0.0, 0.0]), t)
        step += 1


def _scene_points(
    n: int, gen: Tensor, posts: Tensor, radius: Tensor, mover: Tensor, position: Tensor
) -> Tensor:
    """n world points: 60 % on posts (nearest first), 25 % floor, 15 % a wall at y = 8 m."""
    n_post, n_floor = int(0.6 * n), int(0.25 * n)
    n_wall = n - n_post - n_floor
    centres = torch.cat((posts, mover[None]), 0)
    radii = torch.cat((radius, torch.tensor([0.3])))
    near = (centres - position[:2]).norm(dim=1).argsort()[:12]
    which = near[torch.randint(0, len(near), (n_post,), generator=gen)]
    angle = torch.rand(n_post, generator=gen) * 2 * math.pi
    z = torch.rand(n_post, generator=gen) * 4.0
    post_pts = torch.stack(
        (
            centres[which, 0] + radii[which] * torch.cos(angle),
            centres[which, 1] + radii[which] * torch.sin(angle),
            z,
        ),
        1,
    )
    # Floor returns from the downward-looking rays: range 1.5 m / sin(7..52 deg).
    r = 1.5 / torch.sin(torch.deg2rad(7 + 45 * torch.rand(n_floor, generator=gen)))
    phi = torch.rand(n_floor, generator=gen) * 2 * math.pi
    floor_pts = torch.stack(
        (position[0] + r * torch.cos(phi), position[1] + r * torch.sin(phi), torch.zeros(n_floor)),
        1,
    )
    wall_pts = torch.stack(
        (
            position[0] + (torch.rand(n_wall, generator=gen) - 0.5) * 20,
            torch.full((n_wall,), 8.0),
            torch.rand(n_wall, generator=gen) * 4.0,
        ),
        1,
    )
    return torch.cat((post_pts, floor_pts, wall_pts), 0)
