"""The vehicle step on the numba backend: :func:`~dnav_ros.sim.vehicle.kinematics` in one
float32 loop."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from dnav_ros.jit import INLINE, JIT

_PI32, _TWO_PI32 = np.float32(math.pi), np.float32(2.0 * math.pi)


@nb.njit(**INLINE)
def _wrap(a):
    """wrap_angle: (a + pi) mod 2 pi - pi, the divisor's sign (torch.remainder's)."""
    return (a + _PI32) % _TWO_PI32 - _PI32


@nb.njit(**JIT)
def step(command, yaw_target, dt, max_speed, max_yaw_rate, gravity, tau, max_accel, drag,
         position, velocity, acceleration, yaw, rotation):
    """:meth:`~dnav_ros.sim.vehicle.Vehicle.step` on the CPU, float32 in place: one loop
    instead of ~55 tensor ops (the torch code is the reference and the CUDA path; the vehicle
    tests run on both, and agree to float32 rounding)."""
    dt, vmax = np.float32(dt), np.float32(max_speed)
    turn_max, g = np.float32(max_yaw_rate * dt), np.float32(gravity)
    for b in range(command.shape[0]):
        cx, cy, cz = command[b, 0], command[b, 1], command[b, 2]
        k = vmax / max(math.sqrt(cx * cx + cy * cy + cz * cz), vmax)
        ax = (cx * k - velocity[b, 0]) / tau[b]
        ay = (cy * k - velocity[b, 1]) / tau[b]
        az = (cz * k - velocity[b, 2]) / tau[b]
        amax = max_accel[b]
        k = amax / max(math.sqrt(ax * ax + ay * ay + az * az), amax)
        ax, ay, az = ax * k, ay * k, az * k
        acceleration[b, 0], acceleration[b, 1], acceleration[b, 2] = ax, ay, az
        for j, a in enumerate((ax, ay, az)):
            velocity[b, j] += a * dt
            position[b, j] += velocity[b, j] * dt
        turn = min(max(_wrap(yaw_target[b] - yaw[b]), -turn_max), turn_max)
        psi = _wrap(yaw[b] + turn)
        yaw[b] = psi
        # attitude(): thrust along a + drag v + g z_hat, R = R_z(yaw) R_y(pitch) R_x(roll).
        c, s = math.cos(psi), math.sin(psi)
        tx = ax + drag[b] * velocity[b, 0]
        ty = ay + drag[b] * velocity[b, 1]
        a_fwd, a_left, up = c * tx + s * ty, c * ty - s * tx, g + az + drag[b] * velocity[b, 2]
        pitch = math.atan2(a_fwd, up)
        roll = math.atan2(-a_left, math.sqrt(a_fwd * a_fwd + up * up))
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        r = rotation[b]
        r[0, 0], r[0, 1], r[0, 2] = c * cp, c * sp * sr - s * cr, c * sp * cr + s * sr
        r[1, 0], r[1, 1], r[1, 2] = s * cp, s * sp * sr + c * cr, s * sp * cr - c * sr
        r[2, 0], r[2, 1], r[2, 2] = -sp, cp * sr, cp * cr
