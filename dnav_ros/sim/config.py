"""Simulator parameters (Sec. IV.A of the paper). Dataclass defaults are the single
source of truth; ``config/scenarios/<name>.yaml`` holds only what a preset changes."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, replace
from itertools import pairwise
from pathlib import Path
from typing import Any, TypeVar

from dnav_ros.config import interpolated, load_yaml
from dnav_ros.perception.config import PerceptionConfig

T = TypeVar("T")


def span(obj: object, name: str, low: float = 0.0) -> tuple[float, float]:
    """Field ``name`` of a frozen config as the (lo, hi) range drawn per episode: a single
    number is the fixed range (x, x), stored back as one; refuses lo > hi or lo < ``low``."""
    value = getattr(obj, name)
    lo, hi = (value, value) if isinstance(value, (int, float)) else tuple(value)
    if not low <= lo <= hi:
        raise ValueError(f"{type(obj).__name__}.{name}: need {low} <= lo <= hi, not {value!r}")
    object.__setattr__(obj, name, (lo, hi))
    return lo, hi


@dataclass(frozen=True)
class LidarConfig:
    """A Livox Mid-360-like sensor: 360 deg x [-7, 52] deg, non-repetitive pattern."""

    n_rays: int = 2000  # rays per scan (the ROS tests use up to 20,000)
    elevation_min_deg: float = -7.0
    elevation_max_deg: float = 52.0
    min_range: float = 0.1  # m: closer returns are dropped, as the Mid-360 does
    max_range: float = 10.0  # m: no return beyond (only r_s + margin is ever used downstream)
    # Fields given as (lo, hi) are drawn per episode (a number is a fixed value): training
    # randomises them, the evaluation presets fix them.
    range_noise_std: tuple[float, float] = (0.02, 0.02)  # m, along the ray (0.3: noise ablation)
    # Probability that a return is lost: a real scan's point count varies with the sensor's
    # rate setting, the driver and what the surfaces reflect.
    dropout: tuple[float, float] = (0.0, 0.0)
    scan_rate_hz: float = 10.0  # 10 (Mid-360 default) or 20; must divide the control rate
    n_sectors: int = 64  # azimuth buckets for obstacle culling (1 = no angular culling)

    def __post_init__(self) -> None:
        span(self, "range_noise_std")
        if self.n_rays < 1 or self.n_sectors < 1 or not span(self, "dropout")[1] < 1.0:
            raise ValueError(f"LidarConfig: invalid {self}")
        if not 0.0 < self.min_range < self.max_range:
            raise ValueError(f"LidarConfig: need 0 < min_range < max_range in {self}")


@dataclass(frozen=True)
class OdometryErrorConfig:
    """The error of a LiDAR-inertial odometry (FAST-LIO style) in the pose the policy reads.

    A LIO's position does not jump from scan to scan: it wanders slowly (decimetres over
    seconds) with millimetre jitter on top, and its yaw drifts. Each of the drift's axes is a
    second-order Gauss-Markov process (white noise through two first-order lags of time
    constant ``drift_tau``: autocorrelation (1 + |t|/T) e^{-|t|/T}), smooth enough that the
    velocity differentiated from it errs by about drift_rms / (sqrt(3) drift_tau) per axis, not
    by metres per second as white position noise at 20 Hz would. The yaw drift is the same
    process with ``yaw_tau``. An episode draws one severity u in [0, 1] and uses
    lo + u (hi - lo) of both ranges, so a worse odometry drifts in position and yaw at once.
    """

    drift_rms: tuple[float, float] = (0.0, 0.0)  # m: RMS of the 3-D offset (per axis / sqrt 3)
    drift_tau: float = 2.0  # s
    yaw_rms_deg: tuple[float, float] = (0.0, 0.0)
    yaw_tau: float = 10.0  # s
    jitter_std: float = 0.0  # m per axis, white, on every reading

    def __post_init__(self) -> None:
        span(self, "drift_rms")
        span(self, "yaw_rms_deg")
        if self.drift_tau <= 0.0 or self.yaw_tau <= 0.0 or self.jitter_std < 0.0:
            raise ValueError(f"OdometryErrorConfig: invalid {self}")

    @property
    def active(self) -> bool:
        return max(self.drift_rms[1], self.yaw_rms_deg[1], self.jitter_std) > 0.0

    @classmethod
    def lio(cls, rms: float) -> OdometryErrorConfig:
        """The LIO-like error of ``dnav eval --odom-noise RMS``: drift of that RMS (2 s time
        constant), a yaw drift of 0.3 deg RMS per 0.3 m (10 s) and 5 mm of jitter per reading.
        The yaw drift turns the whole displacement since the start, so 0.3 deg is already
        0.15 m at 30 m: more, and the yaw, not the drift asked for, would set the error."""
        yaw = 0.3 * rms / 0.3
        return cls(drift_rms=(rms, rms), yaw_rms_deg=(yaw, yaw), jitter_std=0.005 if rms else 0.0)


@dataclass(frozen=True)
class VehicleConfig:
    """Point-mass quadrotor tracking a velocity command through a first-order lag.

    Fields given as (lo, hi) are drawn per episode (a number is a fixed value): what a real
    multirotor and its autopilot vary and one scenario holds fixed."""

    max_speed: float = 3.0  # v_max, m/s: commands are clamped to this norm
    tau_min: float = 0.45  # s, lag time constant drawn per episode from [tau_min, tau_max]
    tau_max: float = 0.45
    max_accel: tuple[float, float] = (6.0, 6.0)  # m/s^2, norm limit on the tracking acceleration
    # Control ticks from the scan the policy acted on to its command reaching the vehicle (the
    # pipeline's and the link's latency): an episode draws an integer in [lo, hi].
    command_delay: tuple[int, int] = (0, 0)
    # 1/s: the vehicle tilts to hold against drag -drag * v as well as to accelerate, so it
    # cruises pitched forward (about 5 deg at 3 m/s for drag 0.3) as a real multirotor does.
    drag: tuple[float, float] = (0.0, 0.0)
    max_yaw_rate: float = 2.0  # rad/s: the heading turns toward the active target at most this fast
    odometry: OdometryErrorConfig = field(default_factory=OdometryErrorConfig)
    # m, white noise on every reported position: a stress test only (no LIO errs like this; the
    # velocity differentiated from it errs by several m/s), ``dnav eval --odom-white-noise``.
    odom_white_std: float = 0.0

    def __post_init__(self) -> None:
        delay = span(self, "command_delay")
        object.__setattr__(self, "command_delay", tuple(int(d) for d in delay))
        span(self, "drag")
        if (not 0.0 < self.tau_min <= self.tau_max or self.max_speed <= 0
                or span(self, "max_accel")[0] <= 0 or delay != self.command_delay
                or self.odom_white_std < 0.0 or not math.isfinite(self.max_accel[1])):
            raise ValueError(f"VehicleConfig: invalid {self}")


@dataclass(frozen=True)
class WorldConfig:
    """Arena and obstacle population. Sizes in metres, speeds in m/s, rates in rad/s."""

    # x, y, z: the flight volume (leaving it is out of bounds). Only the floor is a surface;
    # above z there is no roof unless an episode draws one (ceiling_probability).
    size: tuple[float, float, float] = (40.0, 40.0, 4.5)
    edge_inset: float = 1.0  # start and goal lie this far inside their arena edge
    height_range: tuple[float, float] = (0.5, 2.5)  # start and goal heights
    clearance: float = 1.5  # no static obstacle within this xy radius of start, goal, rings
    n_static: int = 300  # half boxes, half vertical cylinders
    static_width: tuple[float, float] = (0.4, 1.1)
    # Heights of the static obstacles as the public D-Nav (and NavRL) training code draws them:
    # a band of ``static_height_bands`` (edges, m) with probability ``static_height_weights``,
    # uniform inside it; clipped at size[2], so the 4-6 m band stands as tall as the volume.
    static_height_bands: tuple[float, ...] = (1.0, 1.5, 2.0, 4.0, 6.0)
    static_height_weights: tuple[float, ...] = (0.10, 0.15, 0.20, 0.55)
    # Thin static poles (trunks, posts, pipes: vertical cylinders thinner than static_width),
    # appended to the static cylinders.
    n_poles: int = 0
    pole_radius: tuple[float, float] = (0.1, 0.2)
    pole_height: tuple[float, float] = (4.0, 6.0)
    n_linear: int = 0  # dynamic cuboids and cylinders moving toward random targets
    n_rotating: int = 0  # bars / baffles rotating in place about the vertical axis
    dynamic_width: tuple[float, float] = (0.4, 1.1)
    dynamic_height: tuple[float, float] = (4.0, 6.0)  # tall: clipped at size[2]
    dynamic_speed: tuple[float, float] = (0.5, 1.0)
    dynamic_box: float = 5.0  # movers' targets lie within +-this of their anchor
    speed_resample_s: float = 2.0
    bar_length: tuple[float, float] = (1.5, 3.0)
    bar_thickness: tuple[float, float] = (0.1, 0.3)
    rotation_rate: tuple[float, float] = (0.5, 1.0)
    n_wires: int = 0  # thin capsules, horizontal or slanted
    wire_radius: tuple[float, float] = (0.01, 0.02)
    wire_length: tuple[float, float] = (2.0, 6.0)
    wire_height: tuple[float, float] = (0.5, 3.5)
    wire_max_slant_deg: float = 30.0
    n_balls: int = 0  # small fast objects thrown across the UAV's path
    ball_radius: tuple[float, float] = (0.1, 0.15)
    ball_speed: tuple[float, float] = (4.0, 8.0)
    ball_throw_distance: float = 6.0  # m from the aim point, sideways to the path
    ball_lead: tuple[float, float] = (1.5, 4.0)  # aim this far ahead of the UAV along its goal line
    ball_wait: tuple[float, float] = (2.0, 6.0)  # s parked between throws (first: up to the max)
    n_rings: int = 0  # box-ring gates on the start-goal line, a waypoint at each centre
    ring_inner_half: float = 0.6  # half the square aperture
    ring_bar: float = 0.12  # bar cross-section (thickness in the ring plane and depth)
    ring_height: tuple[float, float] = (1.2, 2.5)
    checkpoint_offset: float = 0.3  # checkpoints this far before / after the ring plane
    # Outdoor and tall-hall flights have no roof within range, so the presets have none; an
    # episode has a roof (a surface at z = its height) with this probability...
    ceiling_probability: float = 0.0
    ceiling_height: tuple[float, float] = (3.0, 4.5)  # ...at a height drawn uniformly from here

    def __post_init__(self) -> None:
        if min(self.size) <= 0 or self.n_static < 0 or self.wire_radius[1] > 0.02:
            raise ValueError(f"WorldConfig: invalid {self}")
        edges, weights = self.static_height_bands, self.static_height_weights
        if (len(edges) != len(weights) + 1 or any(b <= a for a, b in pairwise(edges))
                or min(weights) < 0.0 or abs(sum(weights) - 1.0) > 1e-9 or edges[0] <= 0.0
                or self.n_poles < 0 or not 0.0 < self.pole_radius[0] <= self.pole_radius[1]):
            raise ValueError(f"WorldConfig: invalid static heights or poles in {self}")
        low, high = self.ceiling_height
        # Where roofs are drawn, a start or goal at the top of height_range must clear the
        # lowest by more than the 0.3 m collision radius (SimConfig.collision_radius).
        roof_clear = self.ceiling_probability == 0.0 or low > self.height_range[1] + 0.3
        if not (0.0 <= self.ceiling_probability <= 1.0 and 0.0 < low <= high and roof_clear):
            raise ValueError(f"WorldConfig: invalid ceiling_probability / ceiling_height in {self}")


@dataclass(frozen=True)
class RewardConfig:
    """Eqs. 9-14. ``crossing`` switches on the mission stage (R_cross, R_g gated on crossing)."""

    near_goal_radius: float = 3.0  # eq. 9: R_v scaled by ``near_goal_scale`` inside this radius
    near_goal_scale: float = 0.01
    safety_buffer: float = 0.5  # eq. 11
    collision_scale: float = 3.0  # eq. 11: R_c = -3 at min(D_t) = 0.3 m
    lambda_v: float = 0.1  # eq. 12
    lambda_a: float = 0.02  # eq. 12
    out_of_bounds: float = -5.0  # R_o
    goal: float = 3.0  # R_g
    cross: tuple[float, float] = (3.0, 10.0)  # R_cross at the first and second checkpoint
    crossing: bool = False  # eq. 14 mission stage
    # R_alt, the public D-Nav training code's altitude term, added to eq. 13: -altitude_weight x
    # the squared metres above the highest of start and targets + altitude_margin, or below the
    # lowest - altitude_margin, per step. A Mid-360 sees nothing below -7 deg: a policy that
    # climbs to hop over an obstacle loses the tops of the next ones. 0: eq. 13 alone.
    altitude_weight: float = 8.0
    altitude_margin: float = 0.2


# The fields each new episode draws from (Vehicle.reset, Lidar.reset), by their part of
# SimConfig: what a built simulator may change (NavEnv.draw_from). Read once per episode, they
# leave the running episodes as they are; the odometry's jitter and time constants, read every
# tick, are not among them.
EPISODE_DRAWS = {
    "vehicle": ("tau_min", "tau_max", "max_accel", "command_delay", "drag"),
    "vehicle.odometry": ("drift_rms", "yaw_rms_deg"),
    "lidar": ("range_noise_std", "dropout"),
}


def episode_draws(cfg: SimConfig) -> dict[str, dict[str, Any]]:
    """The values of ``cfg``'s EPISODE_DRAWS fields, by part."""
    return {path: {name: getattr(_part(cfg, path), name) for name in names}
            for path, names in EPISODE_DRAWS.items()}


def _part(cfg: SimConfig, path: str) -> Any:
    obj: Any = cfg
    for name in path.split("."):
        obj = getattr(obj, name)
    return obj


def with_draws(cfg: T, draws: dict[str, dict[str, Any]]) -> T:
    """``cfg`` with the fields of ``draws`` (as :func:`episode_draws` gives them) replaced."""
    for path, values in draws.items():
        cfg = _replaced(cfg, path.split("."), values)
    return cfg


def _replaced(obj: T, path: list[str], values: dict[str, Any]) -> T:
    if not path:
        return replace(obj, **values)
    return replace(obj, **{path[0]: _replaced(getattr(obj, path[0]), path[1:], values)})


@dataclass(frozen=True)
class SimConfig:
    """One scenario: world, sensor, vehicle, reward and episode rules."""

    name: str = "dense_static"
    dt: float = 0.05  # s, 20 Hz control
    horizon: int = 1500  # steps per episode
    collision_radius: float = 0.3  # m from the UAV centre to any true surface
    success_radius: float = 0.5  # m from the final goal
    way_goal: bool = False  # targets: ring waypoints then the goal (Sec. III.E); else goal only
    world: WorldConfig = field(default_factory=WorldConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)

    @property
    def scan_every(self) -> int:
        """Control ticks per LiDAR scan."""
        ratio = 1.0 / (self.dt * self.lidar.scan_rate_hz)
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(f"scan_rate_hz {self.lidar.scan_rate_hz} must divide 1/dt")
        return round(ratio)

    def perception(self, **overrides: object) -> PerceptionConfig:
        """The perception configuration for this simulator: the action scale from the vehicle's
        v_max and the field of view from the LiDAR, so they are set once, here."""
        return PerceptionConfig(**{
            "max_speed": self.vehicle.max_speed,
            "elevation_min_deg": self.lidar.elevation_min_deg,
            "elevation_max_deg": self.lidar.elevation_max_deg,
            **overrides,
        })

    def partway(self, nominal: SimConfig, s: float) -> SimConfig:
        """This configuration with its per-episode draws (EPISODE_DRAWS) ``s`` of the way
        from ``nominal``'s to its own (:func:`~dnav_ros.config.interpolated`): s = 0 draws
        every episode as ``nominal`` does, s = 1 as this one; the rest stays this one's."""
        draws = {}
        for path, values in episode_draws(nominal).items():
            # The part as drawn at both ends, so interpolated reads each field's declared type.
            end = _part(self, path)
            mixed = interpolated(replace(end, **values), end, s)
            draws[path] = {name: getattr(mixed, name) for name in values}
        return with_draws(self, draws)

    def check_perception(self, pcfg: PerceptionConfig) -> None:
        """Refuse a perception configuration (a model's sidecar) that disagrees with this
        simulator's vehicle or LiDAR, naming each value: a policy acts in units of its v_max, and
        its depth grid spans the field of view it was trained on."""
        wanted = self.perception()
        bad = [f"{name} {getattr(pcfg, name)} (simulator: {getattr(wanted, name)})"
               for name in ("max_speed", "elevation_min_deg", "elevation_max_deg")
               if getattr(pcfg, name) != getattr(wanted, name)]
        if bad:
            raise ValueError(f"perception disagrees with scenario {self.name!r}: "
                             + ", ".join(bad))


PRESETS = (
    "empty",
    "dense_static",
    "simple_dynamic",
    "medium_dynamic",
    "complex_dynamic",
    "projectile",
    "ring_crossing",
    "medium_dynamic_noisy",
    "forest",
)


def scenario_dirs() -> list[Path]:
    """Where preset YAML files live: the source tree, then an installed share/ folder."""
    return [
        Path(__file__).resolve().parents[2] / "config" / "scenarios",
        Path(sys.prefix) / "share" / "dnav_ros" / "config" / "scenarios",
    ]


def load_scenario(name_or_path: str | Path) -> SimConfig:
    """A preset by name (``config/scenarios/<name>.yaml``) or any YAML file by path."""
    path = Path(name_or_path)
    if path.suffix not in (".yaml", ".yml"):
        found = [
            d / f"{name_or_path}.yaml"
            for d in scenario_dirs()
            if (d / f"{name_or_path}.yaml").exists()
        ]
        if not found:
            raise FileNotFoundError(f"no scenario {name_or_path!r}; presets: {', '.join(PRESETS)}")
        path = found[0]
    return load_yaml(SimConfig, path)
