"""Point-mass quadrotor: velocity command -> first-order lag with an acceleration limit.

Attitude follows from the acceleration as on a real multirotor (thrust tilts to accelerate), so
the LiDAR is carried tilted and perception's attitude compensation (eq. 2) is exercised. Heading:
the UAV turns toward the active target at a bounded yaw rate (the paper aligns yaw with the goal
direction, Sec. III.A); the residual between heading and psi_0 is what eq. 3's R_delta-psi handles.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dnav_ros import backend as backends
from dnav_ros.perception import euler_to_matrix
from dnav_ros.sim import backends as implementations
from dnav_ros.sim.config import VehicleConfig

GRAVITY = 9.81


def wrap_angle(a: Tensor) -> Tensor:
    return torch.remainder(a + math.pi, 2.0 * math.pi) - math.pi


def attitude(acceleration: Tensor, yaw: Tensor) -> Tensor:
    """Body->world rotation [B,3,3] whose z axis is the thrust direction a + g z_hat.

    With R = R_z(yaw) R_y(pitch) R_x(roll), body z in the heading frame is
    (cos r sin p, -sin r, cos r cos p), so pitch = atan2(a_fwd, g + a_z) and
    roll = atan2(-a_left, sqrt(a_fwd^2 + (g + a_z)^2)): forward acceleration pitches the nose
    down (positive pitch in FLU), leftward acceleration rolls left (negative roll).
    """
    c, s = torch.cos(yaw), torch.sin(yaw)
    a_fwd = c * acceleration[:, 0] + s * acceleration[:, 1]
    a_left = -s * acceleration[:, 0] + c * acceleration[:, 1]
    up = GRAVITY + acceleration[:, 2]
    pitch = torch.atan2(a_fwd, up)
    roll = torch.atan2(-a_left, torch.sqrt(a_fwd * a_fwd + up * up))
    return euler_to_matrix(roll, pitch, yaw)


def kinematics(cfg: VehicleConfig, tau: Tensor, position: Tensor, velocity: Tensor,
               yaw: Tensor, command: Tensor, yaw_target: Tensor, dt: float
               ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """One step of dt: v' = clamp((v_cmd - v) / tau, |.| <= a_max), semi-implicit Euler, the
    command's norm clamped to v_max first and the heading turned toward ``yaw_target`` at
    most max_yaw_rate. The new (position, velocity, acceleration, yaw, rotation)."""
    speed = command.norm(dim=-1, keepdim=True)
    command = command * (cfg.max_speed / speed.clamp_min(cfg.max_speed))
    accel = (command - velocity) / tau[:, None]
    norm = accel.norm(dim=-1, keepdim=True)
    accel = accel * (cfg.max_accel / norm.clamp_min(cfg.max_accel))
    velocity = velocity + accel * dt
    position = position + velocity * dt
    turn = wrap_angle(yaw_target - yaw).clamp(-cfg.max_yaw_rate * dt, cfg.max_yaw_rate * dt)
    yaw = wrap_angle(yaw + turn)
    return position, velocity, accel, yaw, attitude(accel, yaw)


class Vehicle:
    """True kinematic state of B UAVs (world ENU, z up) and their odometry."""

    def __init__(
        self, cfg: VehicleConfig, batch_size: int, device: torch.device, generator: torch.Generator,
        backend: str | None = None,
    ) -> None:
        self.cfg = cfg
        self.ops = implementations.get(backends.choose(device, backend))  # runs the step
        self.gen = generator
        b = batch_size
        self.position = torch.zeros(b, 3, device=device)
        self.velocity = torch.zeros(b, 3, device=device)
        self.acceleration = torch.zeros(b, 3, device=device)
        self.yaw = torch.zeros(b, device=device)
        self.rotation = torch.eye(3, device=device).repeat(b, 1, 1)
        self.tau = torch.full((b,), cfg.tau_min, device=device)
        self.odom_position = self.position.clone()

    def reset(self, ids: Tensor, position: Tensor, yaw: Tensor) -> None:
        """Hover at ``position`` [n,3] facing ``yaw`` [n] for the envs of index ``ids`` [n]
        (indices, not a mask: each masked write would look the envs up again)."""
        self.position.index_copy_(0, ids, position)
        self.velocity.index_fill_(0, ids, 0.0)
        self.acceleration.index_fill_(0, ids, 0.0)
        self.yaw.index_copy_(0, ids, yaw)
        self.rotation.index_copy_(0, ids, attitude(self.acceleration[ids], yaw))
        u = torch.rand(len(ids), generator=self.gen, device=self.gen.device).to(self.tau.device)
        self.tau.index_copy_(0, ids, self.cfg.tau_min + (self.cfg.tau_max - self.cfg.tau_min) * u)
        self.odom_position.index_copy_(0, ids, self._noisy(position))

    def step(self, command: Tensor, yaw_target: Tensor, dt: float) -> None:
        """Advance dt (:func:`kinematics`, on the backend chosen at construction) and take a new
        odometry reading."""
        (self.position, self.velocity, self.acceleration, self.yaw, self.rotation
         ) = self.ops.vehicle_step(self.cfg, self.tau, self.position, self.velocity, self.yaw,
                                   command, yaw_target, dt)
        self.odom_position = self._noisy(self.position)

    def _noisy(self, position: Tensor) -> Tensor:
        if self.cfg.odom_noise_std <= 0.0:
            return position.clone()
        noise = torch.randn(position.shape, generator=self.gen, device=self.gen.device)
        return position + self.cfg.odom_noise_std * noise.to(position.device)
