"""Livox Mid-360-like LiDAR: a non-repetitive scan pattern cast by the compiled kernel."""

from __future__ import annotations

import math

import numpy as np
import torch

from dnav_ros.sim.config import LidarConfig
from dnav_ros.sim.kernels import raycast
from dnav_ros.sim.world import World

# The R2 low-discrepancy sequence (Roberts): 1/phi2 and 1/phi2^2, phi2 the plastic number.
_R2 = (0.7548776662466927, 0.5698402909980532)
_MASK64 = (1 << 64) - 1


def scan_pattern(cfg: LidarConfig, frame: int) -> np.ndarray:
    """Unit ray directions [N,3] (body frame, FLU) of scan number ``frame``.

    Ray j = frame * N + i of one endless R2 sequence: each scan covers 360 deg x
    [elevation_min, elevation_max] evenly (uniform in azimuth and in sin(elevation), i.e. per
    solid angle) and successive scans fill the gaps of the previous ones, like the Mid-360's
    non-repetitive rosette: the pattern never repeats, so over a few frames thin structures that
    fall between one scan's rays are hit. A view of the [3,N] rows the ray caster takes.
    """
    n = cfg.n_rays
    i = np.arange(n, dtype=np.float64)
    # frac(frame * n * g) without forming the huge product frame * n * g; x - floor(x) is
    # x % 1 for x >= 0, exactly, at a tenth of np.mod's cost.
    base = [((frame % (1 << 24)) * ((n * g) % 1.0)) % 1.0 for g in _R2]
    u = 0.5 + base[0] + i * _R2[0]
    u -= np.floor(u)
    v = 0.5 + base[1] + i * _R2[1]
    v -= np.floor(v)
    lo, hi = (
        math.sin(math.radians(cfg.elevation_min_deg)),
        math.sin(math.radians(cfg.elevation_max_deg)),
    )
    rows = np.empty((3, n))
    sin_el = np.multiply(v, hi - lo, out=rows[2])
    sin_el += lo
    cos_el = np.sqrt(1.0 - sin_el * sin_el)
    az = 2.0 * np.pi * u - np.pi
    np.multiply(cos_el, np.cos(az), out=rows[0])
    np.multiply(cos_el, np.sin(az), out=rows[1])
    return rows.T


def ray_order(dirs: np.ndarray, n_sectors: int) -> np.ndarray:
    """Ray indices by body azimuth sector, then elevation: the kernel casts them in this
    order, so that (the attitude being near level) consecutive rays walk the same candidate
    list with similar outcomes, which the pattern's own scattered order does not
    (docs/simulator.md has the comparison)."""
    sector = np.floor((np.arctan2(dirs[:, 1], dirs[:, 0]) + np.pi) * (n_sectors / (2 * np.pi)))
    # One stable sort on sector * 4 + z (|z| <= 1): lexsort's order, in 2/3 of its time.
    return np.argsort(sector * 4.0 + dirs[:, 2], kind="stable")


class Lidar:
    """Scans B environments at once; output buffers are reused from call to call."""

    def __init__(
        self, cfg: LidarConfig, batch_size: int, seed: int, cull_range: float | None = None
    ) -> None:
        """``cull_range``: cast rays only this far (if shorter than the sensor's max_range):
        no return beyond it is found, as though out of range."""
        self.cfg = cfg
        self.seed = seed
        self.max_range = cfg.max_range if cull_range is None else min(cfg.max_range, cull_range)
        self.points = np.zeros((batch_size, cfg.n_rays, 3), np.float32)
        self.valid = np.zeros((batch_size, cfg.n_rays), bool)
        # Each episode's range noise and dropout, drawn by reset() from the config's ranges.
        self.noise_std = np.full(batch_size, cfg.range_noise_std[0])
        self.dropout = np.full(batch_size, cfg.dropout[0])
        self._pattern: tuple[int, np.ndarray, np.ndarray] | None = None  # frame, dirs, order

    def reset(self, ids: np.ndarray, generator: torch.Generator) -> None:
        """Draw the range noise and dropout of new episodes in the envs of index ``ids``."""
        u = torch.rand(2, len(ids), generator=generator, dtype=torch.float64).numpy()
        for values, (lo, hi), draw in ((self.noise_std, self.cfg.range_noise_std, u[0]),
                                       (self.dropout, self.cfg.dropout, u[1])):
            values[ids] = lo + (hi - lo) * draw

    def pattern(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Ray directions of scan ``frame`` as the kernel takes them ([3,N], one row per
        axis) and their cast order; kept for the frame (the first scans of new episodes are
        cast in the same tick)."""
        if self._pattern is None or self._pattern[0] != frame:
            dirs = scan_pattern(self.cfg, frame)
            self._pattern = (frame, dirs.T, ray_order(dirs, self.cfg.n_sectors))
        return self._pattern[1], self._pattern[2]

    def scan(
        self,
        world: World,
        positions: np.ndarray,
        rotations: np.ndarray,
        envs: np.ndarray,
        frame: int,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Scan the envs in bool mask ``envs`` from poses (positions [B,3], body->world
        rotations [B,3,3]); returns body-frame points [B,N,3] float32 and valid [B,N] (rows of
        the other envs are left as they were)."""
        cfg = self.cfg
        key = np.uint64((self.seed * 0x9E3779B97F4A7C15 + frame * 0xD1B54A32D192ED03) & _MASK64)
        dirs, order = self.pattern(frame)
        raycast.cast_scans(
            np.ascontiguousarray(positions, dtype=np.float64),
            np.ascontiguousarray(rotations, dtype=np.float64),
            dirs,
            order,
            np.ascontiguousarray(envs, dtype=bool),
            *world.arrays(),
            world.ceiling,
            cfg.min_range,
            self.max_range,
            self.noise_std,
            self.dropout,
            key,
            cfg.n_sectors,
            self.points,
            self.valid,
        )
        return self.points, self.valid
