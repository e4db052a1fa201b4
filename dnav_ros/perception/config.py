"""Perception parameters (Sections III.C-III.E). They travel with a model in its sidecar."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class PerceptionConfig:
    """Everything that fixes the shape and meaning of the perception tensors.

    Defaults are the paper's (Mid-360 vertical FOV, 36 x 6 depth grid, 6 x 3-cell bins, Top-3,
    16 sampled points, 3 frames, r_s = 5 m).
    """

    sensing_radius: float = 5.0  # r_s, metres: truncation radius and empty-cell depth (eq. 5)
    history: int = 3  # T, scans kept and stacked (eq. 3)
    n_azimuth: int = 36  # W, cells over 360 deg (eq. 5)
    n_elevation: int = 6  # H, cells over the vertical FOV (eq. 5)
    elevation_min_deg: float = -7.0  # theta_min (eq. 4 FOV filter)
    elevation_max_deg: float = 52.0  # theta_max
    bin_azimuth_cells: int = 6  # Delta u_bin (eq. 7)
    bin_elevation_cells: int = 3  # Delta v_bin (eq. 7)
    top_k: int = 3  # K salient bins refined by the local branch
    n_sample: int = 16  # N_sample points nearest each bin centroid
    waypoint_threshold: float = 0.5  # m, active-target switch distance (Sec. III.E)
    max_speed: float = 3.0  # v_max, m/s: action scale and the state's v_max entry (eq. 8)
    history_margin: float = 1.0  # m kept beyond r_s when storing scans, for the eq. 3 shift
    # s, low-pass time constants of eq. 8's v and a estimated from odometry positions
    # (perception/motion.py): a policy is trained on this estimate, so it flies with the same
    velocity_tau: float = 0.1
    accel_tau: float = 0.2

    def __post_init__(self) -> None:
        checks = {
            "sensing_radius": self.sensing_radius > 0,
            "history": self.history >= 1,
            "n_azimuth": self.n_azimuth >= 1,
            "n_elevation": self.n_elevation >= 1,
            "elevation_max_deg": self.elevation_max_deg > self.elevation_min_deg,
            "bin_azimuth_cells": self.n_azimuth % self.bin_azimuth_cells == 0,
            "bin_elevation_cells": self.n_elevation % self.bin_elevation_cells == 0,
            "top_k": 1 <= self.top_k <= self.n_bins,
            "n_sample": self.n_sample >= 1,
            "max_speed": self.max_speed > 0,
            "velocity_tau": self.velocity_tau >= 0,
            "accel_tau": self.accel_tau >= 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"PerceptionConfig: invalid {bad} in {self}")

    @property
    def keep_radius(self) -> float:
        """How far from where it was seen a stored point is kept: r_s + history_margin."""
        return self.sensing_radius + self.history_margin

    @property
    def n_bins_azimuth(self) -> int:
        return self.n_azimuth // self.bin_azimuth_cells

    @property
    def n_bins_elevation(self) -> int:
        return self.n_elevation // self.bin_elevation_cells

    @property
    def n_bins(self) -> int:
        return self.n_bins_azimuth * self.n_bins_elevation

    @property
    def azimuth_step(self) -> float:
        """Delta phi, radians."""
        return 2.0 * math.pi / self.n_azimuth

    @property
    def elevation_step(self) -> float:
        """Delta theta, radians."""
        return math.radians(self.elevation_max_deg - self.elevation_min_deg) / self.n_elevation

    @property
    def state_dim(self) -> int:
        """len(s_t) of eq. 8: e_hat(3) + d_xy + d_z + v'(3) + a'(3) + v_max + c."""
        return 13
