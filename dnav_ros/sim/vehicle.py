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
from dnav_ros.perception import euler_to_matrix, rotate_z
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


def kinematics(cfg: VehicleConfig, tau: Tensor, max_accel: Tensor, drag: Tensor,
               position: Tensor, velocity: Tensor, yaw: Tensor, command: Tensor,
               yaw_target: Tensor, dt: float) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """One step of dt: v' = clamp((v_cmd - v) / tau, |.| <= a_max), semi-implicit Euler, the
    command's norm clamped to v_max first and the heading turned toward ``yaw_target`` at
    most max_yaw_rate; tau, a_max and the drag coefficient [B] are each env's. The thrust
    tilts along a + drag v + g z_hat (holding against drag as well as accelerating). The new
    (position, velocity, acceleration, yaw, rotation)."""
    speed = command.norm(dim=-1, keepdim=True)
    command = command * (cfg.max_speed / speed.clamp_min(cfg.max_speed))
    accel = (command - velocity) / tau[:, None]
    norm = accel.norm(dim=-1, keepdim=True)
    limit = max_accel[:, None]
    accel = accel * (limit / torch.maximum(norm, limit))
    velocity = velocity + accel * dt
    position = position + velocity * dt
    turn = wrap_angle(yaw_target - yaw).clamp(-cfg.max_yaw_rate * dt, cfg.max_yaw_rate * dt)
    yaw = wrap_angle(yaw + turn)
    return position, velocity, accel, yaw, attitude(accel + drag[:, None] * velocity, yaw)


class Vehicle:
    """True kinematic state of B UAVs (world ENU, z up) and the odometry they report.

    Each episode draws its vehicle (VehicleConfig's ranges: lag, acceleration limit, drag,
    command delay) and its odometry error (:class:`~dnav_ros.sim.config.OdometryErrorConfig`).
    The odometry frame is where the policy lives: ``odom_position`` / ``odom_rotation`` are the
    pose it reads (yawed by the yaw drift about the episode's start, offset by the position
    drift), and the commands it sends are
    in that frame, so :meth:`step` turns them back by the yaw drift before the vehicle flies
    them, as an autopilot fusing the same odometry would.
    """

    def __init__(
        self, cfg: VehicleConfig, batch_size: int, device: torch.device, generator: torch.Generator,
        backend: str | None = None,
    ) -> None:
        self.cfg = cfg
        self.ops = implementations.get(backends.choose(device, backend))  # runs the step
        # Config-wide switches, fixed as built (no cost where unused): a configuration drawn
        # from later (NavEnv.draw_from) may narrow the ranges, and the episodes running then
        # go on with the delay and drift they drew.
        self.delayed = cfg.command_delay[1] > 0
        self.yawing = cfg.odometry.yaw_rms_deg[1] > 0.0
        self.drifting = cfg.odometry.active
        self.gen = generator
        b = batch_size
        self.position = torch.zeros(b, 3, device=device)
        self.velocity = torch.zeros(b, 3, device=device)
        self.acceleration = torch.zeros(b, 3, device=device)
        self.yaw = torch.zeros(b, device=device)
        self.rotation = torch.eye(3, device=device).repeat(b, 1, 1)
        self.tau = torch.full((b,), cfg.tau_min, device=device)
        self.max_accel = torch.full((b,), cfg.max_accel[0], device=device)
        self.drag = torch.full((b,), cfg.drag[0], device=device)
        self.delay = torch.zeros(b, dtype=torch.long, device=device)
        # Commands sent, newest first: the vehicle flies the one ``delay`` ticks old.
        self.sent = torch.zeros(cfg.command_delay[1] + 1, b, 3, device=device)
        # Odometry error: two Gauss-Markov stages per drift axis and for the yaw, the per-axis
        # std (m) and yaw std (rad) of each env's episode.
        self.drift = torch.zeros(2, b, 3, device=device)
        self.yaw_drift = torch.zeros(2, b, device=device)
        self.drift_std = torch.zeros(b, device=device)
        self.yaw_std = torch.zeros(b, device=device)
        self.odom_position = self.position.clone()
        self.odom_rotation = self.rotation.clone()
        self.origin = self.position.clone()  # where each episode started: the yaw drift's pivot

    def _uniform(self, n: int, span: tuple[float, float]) -> Tensor:
        u = torch.rand(n, generator=self.gen, device=self.gen.device).to(self.tau.device)
        return span[0] + (span[1] - span[0]) * u

    def reset(self, ids: Tensor, position: Tensor, yaw: Tensor) -> None:
        """Hover at ``position`` [n,3] facing ``yaw`` [n] for the envs of index ``ids`` [n]
        (indices, not a mask: each masked write would look the envs up again), with a new
        draw of the episode's vehicle and odometry error."""
        cfg, n = self.cfg, len(ids)
        self.position.index_copy_(0, ids, position)
        self.origin.index_copy_(0, ids, position)
        self.velocity.index_fill_(0, ids, 0.0)
        self.acceleration.index_fill_(0, ids, 0.0)
        self.yaw.index_copy_(0, ids, yaw)
        self.rotation.index_copy_(0, ids, attitude(self.acceleration[ids], yaw))
        self.tau.index_copy_(0, ids, self._uniform(n, (cfg.tau_min, cfg.tau_max)))
        self.max_accel.index_copy_(0, ids, self._uniform(n, cfg.max_accel))
        self.drag.index_copy_(0, ids, self._uniform(n, cfg.drag))
        lo, hi = cfg.command_delay
        delay = torch.randint(lo, hi + 1, (n,), generator=self.gen, device=self.gen.device)
        self.delay.index_copy_(0, ids, delay.to(self.delay.device))
        self.sent.index_fill_(1, ids, 0.0)
        odo = cfg.odometry
        severity = self._uniform(n, (0.0, 1.0))
        rms = odo.drift_rms[0] + (odo.drift_rms[1] - odo.drift_rms[0]) * severity
        yaw_rms = odo.yaw_rms_deg[0] + (odo.yaw_rms_deg[1] - odo.yaw_rms_deg[0]) * severity
        self.drift_std.index_copy_(0, ids, rms / math.sqrt(3.0))
        self.yaw_std.index_copy_(0, ids, torch.deg2rad(yaw_rms))
        # Start in the processes' stationary state: the first stage N(0, 2 s^2), the second
        # half of it plus N(0, s^2 / 2) (variance s^2, correlation 1/sqrt 2 with the first).
        for state, std in ((self.drift, self.drift_std[ids, None]),
                           (self.yaw_drift, self.yaw_std[ids])):
            z = self._normal((2, *state.shape[1:]), n)
            first = math.sqrt(2.0) * std * z[0]
            state[0].index_copy_(0, ids, first)
            state[1].index_copy_(0, ids, 0.5 * first + math.sqrt(0.5) * std * z[1])
        self._read_odometry(ids)

    def _normal(self, shape: tuple[int, ...], n: int) -> Tensor:
        """Standard normal draws of ``shape`` with its second entry (the envs) set to n."""
        shape = (shape[0], n, *shape[2:])
        z = torch.randn(shape, generator=self.gen, device=self.gen.device)
        return z.to(self.tau.device)

    def step(self, command: Tensor, yaw_target: Tensor, dt: float) -> None:
        """Send ``command`` (odometry frame) and advance dt (:func:`kinematics`, on the
        backend chosen at construction) flying the command sent ``delay`` ticks ago; then the
        odometry error moves on and a new reading is taken."""
        flown = command
        if self.delayed:
            self.sent = torch.cat((command[None], self.sent[:-1]))
            flown = self.sent.gather(0, self.delay[None, :, None].expand(1, -1, 3))[0]
        if self.yawing:
            yaw_error = self.yaw_drift[1]
            flown, yaw_target = rotate_z(flown, -yaw_error), yaw_target - yaw_error
        (self.position, self.velocity, self.acceleration, self.yaw, self.rotation
         ) = self.ops.vehicle_step(self.cfg, self.tau, self.max_accel, self.drag,
                                   self.position, self.velocity, self.yaw, flown, yaw_target,
                                   dt)
        self._drift(dt)
        self._read_odometry()

    def _drift(self, dt: float) -> None:
        """One dt of each Gauss-Markov pair: the first stage an exact Ornstein-Uhlenbeck step
        of std sqrt(2) s, the second a first-order lag of it (same time constant)."""
        odo = self.cfg.odometry
        if not self.drifting:
            return
        for state, std, tau in ((self.drift, self.drift_std[:, None], odo.drift_tau),
                                (self.yaw_drift, self.yaw_std, odo.yaw_tau)):
            a = math.exp(-dt / tau)
            z = self._normal((1, *state.shape[1:]), state.shape[1])[0]
            state[0] = a * state[0] + math.sqrt(2.0 * (1.0 - a * a)) * std * z
            state[1] = state[1] + (1.0 - a) * (state[0] - state[1])

    def _read_odometry(self, ids: Tensor | None = None) -> None:
        """The pose the policy reads: drift, jitter and (a stress test) white noise added; a
        new reading for the envs of index ``ids`` only (a reset), else for every env."""
        cfg = self.cfg
        rows = slice(None) if ids is None else ids
        position, rotation = self.position[rows], self.rotation[rows]
        if self.yawing:
            # The odometry frame is yawed by the drift about where the episode started: the
            # displacement since then, the attitude and (Vehicle.step) the commands alike.
            yaw_error, origin = self.yaw_drift[1, rows], self.origin[rows]
            position = origin + rotate_z(position - origin, yaw_error)
            rotation = rotate_z(rotation.transpose(1, 2), yaw_error).transpose(1, 2)
        position = position + self.drift[1, rows]
        noise = math.hypot(cfg.odometry.jitter_std, cfg.odom_white_std)
        if noise > 0.0:
            z = torch.randn(position.shape, generator=self.gen, device=self.gen.device)
            position = position + noise * z.to(position.device)
        if ids is None:
            self.odom_position, self.odom_rotation = position, rotation
        else:
            self.odom_position = self.odom_position.index_copy(0, ids, position)
            self.odom_rotation = self.odom_rotation.index_copy(0, ids, rotation)
