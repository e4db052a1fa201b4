"""A safety shield on the raw cloud: the last line of defence behind the policy.

The policy's velocity command passes unchanged when the vehicle, flying it, can still stop short
of every sensed surface and does not run into what moves; otherwise the shield returns the
velocity nearest to it that is safe; if none is safe from a fast mover, the nearest that keeps
the clearance without its growth; if none is at all, the brake or the least bad escape. It
reads only what the navigator already holds -- the levelled current scan and an earlier one
(:class:`~dnav_ros.perception.history.ScanHistory`) and the odometry's velocity -- and nothing
the network learned: no map, no tracker, no other sensor.

Safe means, for a candidate command rolled out through the vehicle's model (the simulator's
first-order lag with its acceleration limit, semi-implicit Euler, as
:func:`dnav_ros.sim.vehicle.kinematics` flies it):

- *every point where it is now*: held for ``hold`` (the tick until the shield can act again,
  plus latency), then braked at the acceleration limit until stopped, the vehicle keeps
  ``clearance`` = collision radius + margin from every point -- the braking-distance rule of
  PX4's collision prevention, through the lag, in 3-D. Braking is always a candidate, so a
  vehicle that was safe stays able to stop; moving points are held here too, so this rule does
  not depend on the motion estimate being right.
- *moving points, extrapolated* at their estimated velocity: held for ``mover_horizon``, the
  vehicle keeps the clearance (growing by ``mover_growth`` per second, the estimate's error) --
  the velocity obstacles of NavRL's safety shield, on points instead of tracked objects. A
  braking vehicle does not escape something that comes at it, so here the command is held.

The motion is estimated from the displacement between the two scans, per coarse cell (see
:mod:`dnav_ros.navigator.kernels` and ``docs/shield.md``): a point with a previous point nearby
is the same surface resampled; one where the previous scan saw something at or in front of it
was revealed, not arrived; the others are displaced from their nearest previous point, and a
cell whose displacements agree moves. Everything else is static.

Frames: every vector shares the levelled frame of :func:`~dnav_ros.perception.history.level` --
world (ENU) axes, origin at the UAV -- so the command and the velocity are world-frame ENU
velocities, as ``NavigatorCore.tick`` outputs and the odometry estimates them. Any frame that
differs from it by a yaw only (the goal-aligned frame) works the same, if all inputs share it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from dnav_ros.config import ConfigError, from_dict
from dnav_ros.navigator import kernels as K

if TYPE_CHECKING:
    from dnav_ros.perception.history import ScanHistory

# What ShieldInfo.reason says, by the kernel's return code.
REASONS = {K.CLEAR: "clear", K.ADJUSTED: "adjusted", K.NO_SAFE: "no_safe_command",
           K.UNTRUSTED_CLOUD: "untrusted_cloud", K.TIGHT: "tight"}


@dataclass(frozen=True)
class ShieldConfig:
    """The shield's vehicle model, clearance, reach, motion estimate, candidate set and geofence.

    Defaults: the simulator's vehicle (VehicleConfig: v_max 3 m/s, tau 0.45 s, 6 m/s^2) at the
    navigator's 20 Hz, and its 0.3 m collision radius (SimConfig.collision_radius). The
    navigator and the evaluation set ``max_speed`` to the model's v_max (:func:`load_config`)."""

    # --- The vehicle, as the simulator flies it: a candidate is judged by what the vehicle
    # would do with it, not by the straight line it points along.
    tau: float = 0.45  # s, first-order lag of the velocity behind its command
    max_accel: float = 6.0  # m/s^2, norm limit on the tracking acceleration (the brake's too)
    max_speed: float = 3.0  # m/s, v_max: commands are clamped to it as the vehicle clamps them
    period: float = 0.05  # s, the shield runs every navigator tick (20 Hz)
    # s, a candidate is held this long before the rollout brakes: the tick until the shield can
    # change it, plus one tick of command latency (the pipeline's and the link's).
    hold: float = 0.1
    # s, rollout step (the simulator's dt) and so the check spacing: 0.15 m at v_max, and the
    # margin covers the chord between checks (a point margin-clear of both ends of a 0.15 m step
    # is at least sqrt(0.4^2 - 0.075^2) = 0.39 m from the whole step).
    step: float = 0.05
    # s, the longest static rollout: hold + brake from v_max takes 0.1 + 0.5 s, so this only
    # cuts short a rollout from well above v_max (an odometry glitch).
    horizon: float = 1.0

    # --- Clearance and reach.
    collision_radius: float = 0.3  # m, from the UAV centre to any surface (SimConfig's)
    # m on top: the check spacing's chord and the scan's range noise (2 cm), and little more,
    # so that a 1.2 m aperture leaves the vehicle 0.2 m either side of its centre line.
    margin: float = 0.1
    # m, points farther away are not considered. The static rollouts read at most 1.6 m at
    # v_max (hold + one step + braking distance + clearance: kernels.static_reach); the rest is
    # for the moving points, which come toward the vehicle while it flies toward them.
    radius: float = 4.0
    # m, bucket edge: >= the clearance, so a clearance query reads at most 3 x 3 x 3 buckets and
    # a bucket is coarse enough to carry one velocity (a moving object spans one or a few).
    cell: float = 0.5

    # --- Moving points: the previous scan against the current one, per bucket.
    # m, a current point with a previous point this close is a resampled surface, not a moving
    # one: it bounds the motion the estimate can see from below (1.2 m/s between consecutive
    # 10 Hz scans, 0.6 m/s against the scan two back), and must exceed the scans' point spacing
    # on a surface, or static surfaces would "move".
    match_radius: float = 0.12
    # m, a current point counts as arrived only if the previous scan saw through it, i.e. its
    # nearest return in that direction lay this much beyond it: what was behind a mover and is
    # now revealed is not moving, and range noise (2 cm) does not make things move.
    see_through: float = 0.1
    # m/s, the fastest surface tracked: the nearest previous point is searched within this
    # speed times the scans' interval, at most 2 cells (a faster object is held where it is).
    max_object_speed: float = 5.0
    # m/s, slower cells are static. Under match_radius / dt (0.6 m/s against the scan two back)
    # a mover still shows where its surface is sampled sparser than match_radius (farther
    # away, at grazing angles): each such point is displaced by at least match_radius, so an
    # agreeing cell's mean is at least coherence x match_radius / dt = 0.48 m/s, which 0.8
    # threw away. 0.45 keeps simple and medium_dynamic's 0.5-1 m/s movers, which otherwise
    # push into a stopped vehicle (chosen on validation seeds; resampled static surfaces
    # point every way and still fail the agreement test).
    min_mover_speed: float = 0.45
    # |mean displacement| / mean |displacement| of a cell's arrived points: resampling noise
    # points every way along the surface and averages out; a moving surface agrees.
    coherence: float = 0.8
    min_mover_points: int = 5  # arrived points a bucket needs before it can move (of samples)
    samples: int = 16  # points tested per bucket: the estimate's cost does not grow with density
    # Scans back the motion estimate compares the current scan with (the perception history's
    # frames; fewer frames, the oldest). Two at 10 Hz (0.2 s) resolve motion from 0.6 m/s, one
    # only from 1.2 m/s (match_radius / interval), above medium_dynamic's 0.5-1 m/s movers.
    previous_frame: int = 2
    mover_horizon: float = 1.0  # s, moving points are extrapolated and avoided this long
    # m/s, the clearance to a moving point grows this much per second of extrapolation: the
    # velocity estimate's error (a bucket's mean displacement over one scan interval).
    mover_growth: float = 0.2
    mover_voxel: float = 0.1  # m, moving points are thinned to one per cell of this edge...
    max_movers: int = 512  # ...and at most this many (more: the rest are only held in place)
    # Directions of the previous scan's free-space record (a cube map, 6 x side^2 cells): coarse
    # enough that a sparse scan leaves few cells without a return, fine enough that an oblique
    # surface's nearest return in a cell is not far in front of its other points.
    cube_side: int = 24
    # Whether a point in a direction where the previous scan had no return (within the radius)
    # may have arrived: a mover against the sky, or a gap in a sparse scan (coherence and
    # min_mover_points then keep a resampled surface still). Off, a mover needs a background.
    unknown_arrives: bool = True
    # Points per scan the motion estimate and the moving points use: beyond the static reach
    # (where the static rollouts never look) a scan of N points keeps every (N // this)-th, so
    # the cost stops growing with the scan. Within the static reach every point is kept.
    max_points: int = 8192

    # --- What the sensor saw and no longer sees. A Mid-360 sees nothing below -7 deg, so the
    # top of an obstacle a little below the vehicle leaves the scan as it comes near (a top
    # 0.25 m below at 2 m, one 0.1 m below at 0.8 m) and the vehicle skims into it. Points of
    # the last ``memory_s`` of scans within ``memory_radius`` that now lie below
    # ``fov_min_deg`` + ``memory_band_deg`` (levelled elevation from the UAV) are kept as
    # static points; in sight, the current scan speaks for itself.
    memory_s: float = 1.0
    # m, the shield's whole radius: a top 0.25 m below leaves the lowest beam at 2 m, so it
    # must be remembered from where it was still seen (at 2.5 m the window was a scan or two).
    memory_radius: float = 4.0
    fov_min_deg: float = -7.0  # the LiDAR's lowest beam (levelled: the vehicle flies level)
    memory_band_deg: float = 10.0  # above it too: the vehicle tilts as it accelerates
    # m, the memory holds one point per cube of this edge (the newest): well under the
    # clearance, so a thinned surface has no gap the vehicle could be let through.
    memory_voxel: float = 0.1

    # --- Candidates, tried nearest to the command first: a fixed set of directions at three
    # speeds (every way out, including back and up/down), the command slowed down along its own
    # direction (PX4's behaviour), hover and the brake; the first safe one is then moved toward
    # the command by bisection, so the answer is nearer than the set's spacing.
    azimuths: int = 24  # directions per elevation ring (15 deg apart)
    elevations_deg: tuple[float, ...] = (-45.0, -20.0, 0.0, 20.0, 45.0)  # rings, plus up and down
    speeds: tuple[float, ...] = (1.0, 2.0 / 3.0, 1.0 / 3.0)  # fractions of v_max
    scales: tuple[float, ...] = (0.75, 0.5, 0.25)  # fractions of the command
    refine: int = 6  # bisection steps: 1/64 of the way between the candidate and the command
    starts: int = 3  # bisections from this many of the nearest safe candidates; the nearest wins
    # A cloud with more than this fraction of non-finite points is not trusted: brake.
    untrusted_fraction: float = 0.5

    # --- The geofence: a box in the odometry frame (m; FAST-LIO's starts where the vehicle
    # started) the vehicle keeps ``clearance`` inside of, as it does from a point: a ceiling
    # above the take-off point, the net of an indoor site. Open (inf) by default. Its faces
    # are braked for, not sensed, so a fence also holds where the LiDAR sees nothing.
    geofence_min: tuple[float, float, float] = (-math.inf, -math.inf, -math.inf)
    geofence_max: tuple[float, float, float] = (math.inf, math.inf, math.inf)

    def __post_init__(self) -> None:
        positive = ("tau", "max_accel", "max_speed", "period", "hold", "step", "horizon",
                    "collision_radius", "radius", "cell", "match_radius", "max_object_speed",
                    "mover_horizon", "mover_voxel", "memory_voxel")
        bad = [name for name in positive if not getattr(self, name) > 0]
        checks = {
            "margin": self.margin >= 0, "see_through": self.see_through >= 0,
            "min_mover_speed": self.min_mover_speed > 0, "coherence": 0 <= self.coherence <= 1,
            "min_mover_points": self.min_mover_points >= 1, "samples": self.samples >= 1,
            "mover_growth": self.mover_growth >= 0, "max_movers": self.max_movers >= 1,
            "azimuths": self.azimuths >= 1, "speeds": all(0 < s <= 1 for s in self.speeds),
            "scales": all(0 < s < 1 for s in self.scales), "refine": self.refine >= 0,
            "starts": self.starts >= 1, "cube_side": self.cube_side >= 1,
            "max_points": self.max_points >= 1, "previous_frame": self.previous_frame >= 1,
            "untrusted_fraction": 0 <= self.untrusted_fraction <= 1,
            "cell": self.cell >= self.clearance,
            # The memory's voxels (its radius either side of memory_s of travel) within the
            # span over which their keys are unique (kernels.KEY_BITS).
            "memory_voxel": 2 * (self.memory_radius + self.max_speed * self.memory_s)
            < (1 << K.KEY_BITS) * self.memory_voxel,
        }
        lo, hi = self.geofence_min, self.geofence_max
        # Each side at least twice the clearance across, so there is room to fly inside.
        checks["geofence"] = len(lo) == len(hi) == 3 and all(
            h - low > 2 * self.clearance for low, h in zip(lo, hi, strict=True))
        bad += [name for name, ok in checks.items() if not ok]
        bad += [name for name in ("memory_s", "memory_radius", "memory_band_deg")
                if not getattr(self, name) >= 0]
        finite = all(math.isfinite(v) for v in (*self.elevations_deg, self.horizon, self.radius,
                                                 self.fov_min_deg))
        if bad or not finite:
            raise ValueError(f"ShieldConfig: invalid {sorted(set(bad))} in {self}")

    @property
    def clearance(self) -> float:
        """m, the distance kept from every point: collision radius + margin."""
        return self.collision_radius + self.margin

    @property
    def fenced(self) -> bool:
        """Whether the geofence closes the volume on any side."""
        return any(math.isfinite(x) for x in (*self.geofence_min, *self.geofence_max))

    def fence(self, position: np.ndarray) -> np.ndarray:
        """The geofence's corners relative to the UAV at ``position`` [3] (odometry frame),
        low then high [6], as the kernel reads them."""
        return np.concatenate([np.asarray(self.geofence_min) - position,
                               np.asarray(self.geofence_max) - position])

    def kernel_params(self) -> np.ndarray:
        """The parameter vector of :mod:`dnav_ros.navigator.kernels` (cached per config)."""
        return _params(self)

    def candidates(self) -> np.ndarray:
        """The fixed candidate velocities [K,3] (m/s): each direction at each speed."""
        return _candidates(self)


@functools.cache
def _params(cfg: ShieldConfig) -> np.ndarray:
    p = np.zeros(K.N_PARAMS)
    p[K.TAU], p[K.ACCEL], p[K.VMAX], p[K.PERIOD] = cfg.tau, cfg.max_accel, cfg.max_speed, cfg.period
    p[K.HOLD], p[K.STEP], p[K.HORIZON] = cfg.hold, cfg.step, cfg.horizon
    p[K.CLEARANCE], p[K.RADIUS], p[K.CELL] = cfg.clearance, cfg.radius, cfg.cell
    p[K.MATCH], p[K.SEE_THROUGH], p[K.OBJECT_SPEED] = (cfg.match_radius, cfg.see_through,
                                                        cfg.max_object_speed)
    p[K.MIN_SPEED], p[K.COHERENCE] = cfg.min_mover_speed, cfg.coherence
    p[K.MIN_POINTS], p[K.SAMPLES] = cfg.min_mover_points, cfg.samples
    p[K.MOVER_HORIZON], p[K.GROWTH] = cfg.mover_horizon, cfg.mover_growth
    p[K.MAX_MOVERS], p[K.MOVER_VOXEL] = cfg.max_movers, cfg.mover_voxel
    p[K.REFINE], p[K.STARTS], p[K.UNTRUSTED] = cfg.refine, cfg.starts, cfg.untrusted_fraction
    p[K.MAX_POINTS], p[K.CUBE_SIDE] = cfg.max_points, cfg.cube_side
    p[K.UNKNOWN_ARRIVES] = float(cfg.unknown_arrives)
    p.flags.writeable = False
    return p


@functools.cache
def _scales(cfg: ShieldConfig) -> np.ndarray:
    scales = np.asarray(cfg.scales, np.float64)
    scales.flags.writeable = False
    return scales


@functools.cache
def _candidates(cfg: ShieldConfig) -> np.ndarray:
    directions = [(0.0, 0.0, 1.0), (0.0, 0.0, -1.0)]
    for elevation in np.radians(cfg.elevations_deg):
        for azimuth in np.arange(cfg.azimuths) * (2.0 * math.pi / cfg.azimuths):
            directions.append((math.cos(elevation) * math.cos(azimuth),
                               math.cos(elevation) * math.sin(azimuth), math.sin(elevation)))
    unit = np.asarray(directions)
    speeds = np.asarray(cfg.speeds) * cfg.max_speed
    fixed = (speeds[:, None, None] * unit[None]).reshape(-1, 3)
    fixed.flags.writeable = False
    return fixed


DEFAULT = ShieldConfig()
NO_POINTS = np.empty((3, 0), np.float32)  # a cloud of none, as the kernels read clouds
OPEN = np.array([-math.inf] * 3 + [math.inf] * 3)  # a geofence open on every side


class ShieldInfo(NamedTuple):
    """What the shield saw and did in one call."""

    reason: str  # clear | adjusted | tight | no_safe_command | untrusted_cloud |
    # invalid_command | invalid_velocity | invalid_position | malformed_points
    points: int  # points used: finite, within ``radius``, thinned beyond the static reach
    invalid: int  # non-finite input points (dropped)
    moving: int  # of ``points``, taken as moving
    moving_cells: int  # buckets the motion estimate found moving (0 with point_velocity)
    movers: int  # moving points after thinning (what the mover rollouts check)
    evaluated: int  # rollouts run (the command, candidates, bisection steps)
    violation_s: float  # s into the command's rollout at which it broke the clearance; inf: never
    nearest_m: float  # distance to the nearest point if within the clearance, else inf


class ShieldResult(NamedTuple):
    """``safe_command, intervened, info = shield(...)``."""

    command: np.ndarray  # [3] float64, m/s, same frame as the input command
    intervened: bool  # False: ``command`` is the input command, unchanged
    info: ShieldInfo


def load_config(path: str | Path | None, max_speed: float) -> ShieldConfig:
    """ShieldConfig from a YAML file of its fields (None or "": the defaults), flying at
    ``max_speed`` -- the model's v_max or the navigator's lower cap, never a value of its own:
    the file may not set it."""
    values: dict[str, Any] = {}
    if path:
        import yaml

        values = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(values, dict):
            raise ConfigError(f"{path}: expected a mapping of ShieldConfig fields")
        if "max_speed" in values:
            raise ConfigError(f"{path}: max_speed is the model's v_max (or the node's "
                              "speed_cap), not a shield setting")
    return dataclasses.replace(from_dict(ShieldConfig, values, where=str(path or "")),
                               max_speed=max_speed)


class ScanMemory:
    """The recent scans of one vehicle in world coordinates, for what is now out of sight
    (``ShieldConfig.memory_s``): :meth:`remember` each new scan, :meth:`unseen` each tick.

    Thinned across scans to one point per ``memory_voxel`` cube, the newest scan's where it has
    one: a surface seen in every scan of the last second is held once, not twenty times, so
    neither the memory nor the shield's cloud grows with the scan rate."""

    def __init__(self, cfg: ShieldConfig) -> None:
        self.cfg = cfg
        self.clear()

    def clear(self) -> None:
        self.keys = np.empty(0, np.int64)  # the voxels' (kernels.memory_remember)
        self.points = np.empty((0, 3), np.float32)  # world, m: the newest point in each voxel
        self.stamps = np.empty(0)  # s, when each voxel was last seen
        self.newest = -math.inf  # s, the latest scan's stamp: its points are in sight

    def remember(self, points: Any, position: Any, stamp: float) -> None:
        """A new scan [N,3], levelled and relative to the UAV at ``position`` [3] (world) when
        it was taken at ``stamp`` (s); voxels not seen for more than ``memory_s`` are forgotten.
        A malformed cloud is not remembered (the shield refuses it the same)."""
        columns = _cloud(points)
        if columns is not None:
            self._remember(columns, columns.shape[1], position, stamp)

    def remember_newest(self, history: ScanHistory, env: int, stamp: float) -> None:
        """:meth:`remember` the scan env ``env`` of ``history`` stored last (its points, not the
        padding), where it was taken: what the navigator does with each new cloud."""
        newest = int(history.head[env])
        self._remember(_numpy(history.points[env, newest]), int(history.counts[env, newest]),
                       _numpy(history.positions[env, newest]), stamp)

    def _remember(self, scan: np.ndarray, count: int, position: Any, stamp: float) -> None:
        cfg = self.cfg
        self.keys, self.points, self.stamps = K.memory_remember(
            scan, count, _position(position), cfg.memory_radius, cfg.memory_voxel, self.keys,
            self.points, self.stamps, float(stamp), cfg.memory_s)
        self.newest = float(stamp)

    def unseen(self, position: Any, speed: float = 0.0) -> np.ndarray:
        """The remembered points [M,3] relative to the UAV at ``position`` that lie below the
        sensor's lowest beam plus the band, of voxels the newest scan (the current one) did not
        see: :func:`shield`'s ``unseen``. Only those within the static reach at ``speed`` (m/s,
        at least v_max's): the memory's points are static, and farther away the shield's
        static rule never looks (the memory holds points from farther, ``memory_radius``, so
        as to have them when they come within reach)."""
        return self._unseen(position, speed).T

    def _unseen(self, position: Any, speed: float) -> np.ndarray:
        """:meth:`unseen` coordinate-major [3,M], as the kernel reads it."""
        cfg = self.cfg
        slope = math.tan(math.radians(cfg.fov_min_deg + cfg.memory_band_deg))
        reach = min(cfg.memory_radius, K.static_reach(speed, cfg.kernel_params()))
        return K.memory_unseen(self.points, self.stamps, self.newest, _position(position),
                               reach, slope)


def shield_history(command: Any, velocity: Any, history: ScanHistory, env: int, position: Any,
                   frame: int, memory: ScanMemory | None, cfg: ShieldConfig = DEFAULT, *,
                   dt: float, age: float = 0.0) -> ShieldResult:
    """:func:`shield` as the navigator runs it on env ``env`` of a perception history, for the
    UAV at ``position`` [3] (world, m) now: the current scan, shifted by where it was taken
    relative to now (eq. 3), and the one ``frame`` scans back (at most the oldest; ``dt`` s
    earlier) with its offset, with what ``memory`` holds out of sight joined to both. The kernel
    reads the history's own storage: nothing is copied per tick. A history just (re)started
    holds copies of its first scan, which the motion estimate reads as a static world."""
    checked = _checked(command, velocity, cfg)
    if isinstance(checked, ShieldResult):
        return checked
    c, v = checked
    fence = _fence(position, cfg)
    if fence is None:
        return _fallback("invalid_position", brake_command(v, cfg))
    stored, counts = _numpy(history.points[env]), _numpy(history.counts[env])
    positions = _numpy(history.positions[env])
    head, frames = int(history.head[env]), history.cfg.history
    current, earlier = head, (head - min(frame, frames - 1)) % frames
    now = _position(position).astype(np.float64)
    unseen = NO_POINTS if memory is None else memory._unseen(position, float(np.linalg.norm(v)))
    return _run(c, v, stored[current], int(counts[current]), positions[current] - now, unseen,
                stored[earlier], int(counts[earlier]), positions[earlier] - now,
                _scalar(dt), _scalar(age), NO_POINTS, fence, cfg)


def brake_command(velocity: Any, cfg: ShieldConfig = DEFAULT) -> np.ndarray:
    """The command that decelerates the vehicle at its acceleration limit along its velocity
    (never by more than stops within one period): what the shield sends when no candidate is
    safe and nothing better is known. Zero (hover) for a non-finite velocity."""
    v = np.asarray(velocity, np.float64).reshape(-1)
    if v.shape != (3,) or not np.isfinite(v).all():
        return np.zeros(3)
    speed = float(np.linalg.norm(v))
    if speed < 1e-9:
        return np.zeros(3)
    keep = 1.0 - min(cfg.max_accel * cfg.tau, speed * cfg.tau / cfg.period) / speed
    return v * keep


def _vector(value: Any) -> np.ndarray | None:
    """A finite float64 3-vector, or None."""
    try:
        v = np.asarray(_numpy(value), np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None
    return v if v.shape == (3,) and np.isfinite(v).all() else None


def _numpy(value: Any) -> Any:
    """Torch tensors (any device, with or without grad) as numpy; anything else as it is."""
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        return value.detach().cpu().numpy()
    return value


def _position(value: Any) -> np.ndarray:
    """A position [3] (numpy, torch or a sequence) as float32 numpy."""
    return np.asarray(_numpy(value), np.float32).reshape(3)


def _cloud(value: Any) -> np.ndarray | None:
    """A cloud [N,3] (an [N, >3] cloud keeps its first three columns) as the kernels read it:
    coordinate-major [3,N] float32, C-contiguous; None for one that is not [N, >=3]."""
    if value is None:
        return NO_POINTS
    try:
        cloud = np.asarray(_numpy(value))
        if cloud.size == 0:
            return NO_POINTS
        if cloud.ndim != 2 or cloud.shape[1] < 3 or cloud.dtype.kind not in "fiu":
            return None
        return np.ascontiguousarray(cloud[:, :3].T, np.float32)
    except (TypeError, ValueError):
        return None


def _scalar(value: Any) -> float:
    """A finite float (numpy and torch scalars too), or 0.0."""
    try:
        x = float(_numpy(value))
    except (TypeError, ValueError):
        return 0.0
    return x if math.isfinite(x) else 0.0


def _fallback(reason: str, command: np.ndarray) -> ShieldResult:
    return ShieldResult(command, True, ShieldInfo(reason, 0, 0, 0, 0, 0, 0, math.inf, math.inf))


def shield(
    command: Any,
    velocity: Any,
    points: Any,
    previous: Any = None,
    cfg: ShieldConfig = DEFAULT,
    *,
    offset: Any = (0.0, 0.0, 0.0),
    dt: float = 0.1,
    age: float = 0.0,
    point_velocity: Any = None,
    unseen: Any = None,
    position: Any = None,
) -> ShieldResult:
    """The policy's command, or the velocity nearest to it that keeps the clearance.

    command: [3] m/s, the policy's velocity command in the levelled frame (world ENU axes; as
    ``NavigatorCore.tick`` outputs it). velocity: [3] m/s, the vehicle's current velocity, same
    axes (the odometry estimate). points: [N,3] m, the current scan levelled and relative to the
    UAV (what ``ScanHistory`` stores for the newest frame, transposed); non-finite rows dropped.
    previous: [M,3] an earlier scan, levelled and relative to the UAV *where it was taken* (the
    history's frame t-1, or t-2 to see slower motion), with ``offset`` = p_{t-k} - p_t (m, where
    that was relative to now: eq. 3's shift) and ``dt`` = t - t_{t-k} (s, between the scans):
    the motion estimate's input. Or, instead,
    point_velocity: [N,3] m/s per point of ``points`` (a tracker's, or ground truth). Neither:
    the world is static. age: s since the current scan was taken (the navigator ticks at 20 Hz
    on a 10 Hz scan): moving points are extrapolated from then. unseen: [K,3] static points
    relative to the UAV now that are in neither scan (:meth:`ScanMemory.unseen`), avoided as if
    in both. position: [3] m, the UAV in the odometry frame, which only a config with a geofence
    needs. numpy arrays or CPU/GPU torch tensors, any float dtype.

    Returns ``(command, intervened, info)``: the input command unchanged (as float64) when it is
    safe, else the nearest safe velocity found (norm <= v_max; reason "adjusted"), else the
    nearest that keeps the moving points' clearance without its growth ("tight"), else --
    nothing safe -- the brake (:func:`brake_command`) or the candidate that meets a static
    point latest and comes least deep into what moves ("no_safe_command"). Inside
    the clearance already, safe means leaving it. Never raises for bad data: a
    non-finite command gives the brake, a non-finite velocity hover (zero), a cloud that is mostly
    non-finite or not [N,3] the brake, and so does a geofence without a finite position. An empty
    cloud has nothing to avoid: the command passes
    (a missing or stale cloud is the navigator's to hold on, as it does).
    """
    checked = _checked(command, velocity, cfg)
    if isinstance(checked, ShieldResult):
        return checked
    c, v = checked
    fence = _fence(position, cfg)
    if fence is None:
        return _fallback("invalid_position", brake_command(v, cfg))
    cloud, hidden = _cloud(points), _cloud(unseen)
    if cloud is None or hidden is None:
        return _fallback("malformed_points", brake_command(v, cfg))
    prev, shift, interval, flows = NO_POINTS, np.zeros(3), 0.0, NO_POINTS
    if point_velocity is not None:
        flows = _cloud(point_velocity)
        if flows is None or flows.shape[1] != cloud.shape[1]:
            return _fallback("malformed_points", brake_command(v, cfg))
    elif previous is not None:
        # An unusable previous scan or interval costs the motion estimate, not the shield.
        prev = _cloud(previous)
        shift = _vector(offset)
        interval = _scalar(dt)
        if prev is None or shift is None or interval <= 0:
            prev, shift, interval = NO_POINTS, np.zeros(3), 0.0
    return _run(c, v, cloud, cloud.shape[1], np.zeros(3), hidden, prev, prev.shape[1], shift,
                interval, _scalar(age), flows, fence, cfg)


def _checked(command: Any, velocity: Any,
             cfg: ShieldConfig) -> tuple[np.ndarray, np.ndarray] | ShieldResult:
    """The command and velocity as finite float64 3-vectors, or the fallback for bad ones: a
    non-finite velocity hovers (zero), a non-finite command brakes."""
    v = _vector(velocity)
    if v is None:
        return _fallback("invalid_velocity", np.zeros(3))
    c = _vector(command)
    if c is None:
        return _fallback("invalid_command", brake_command(v, cfg))
    return c, v


def _fence(position: Any, cfg: ShieldConfig) -> np.ndarray | None:
    """The geofence relative to the UAV as the kernel reads it (open: inf everywhere, whatever
    the position); None for a fence without a finite position to place it by."""
    if not cfg.fenced:
        return OPEN
    p = _vector(position)
    return None if p is None else cfg.fence(p)


def _run(c: np.ndarray, v: np.ndarray, scan: np.ndarray, count: int, shift: np.ndarray,
         unseen: np.ndarray, prev: np.ndarray, prev_count: int, offset: np.ndarray, dt: float,
         age: float, flows: np.ndarray, fence: np.ndarray, cfg: ShieldConfig) -> ShieldResult:
    """The kernel on clouds as it reads them (``kernels._classify``) and its result."""
    out = np.empty(3)
    stats = np.empty(K.N_STATS)
    code = K.shield_kernel(c, v, scan, count, shift.astype(np.float64), unseen, prev,
                           prev_count, offset.astype(np.float64), dt, max(age, 0.0), flows,
                           fence, cfg.candidates(), _scales(cfg), cfg.kernel_params(), out,
                           stats)
    violation = stats[K.S_VIOLATION] if stats[K.S_VIOLATION] > 0 else math.inf
    nearest = stats[K.S_NEAREST] if stats[K.S_NEAREST] < cfg.clearance else math.inf
    info = ShieldInfo(REASONS[code], int(stats[K.S_POINTS]), int(stats[K.S_INVALID]),
                      int(stats[K.S_MOVING]), int(stats[K.S_MOVING_CELLS]),
                      int(stats[K.S_MOVERS]), int(stats[K.S_EVALUATED]), float(violation),
                      float(nearest))
    if code == K.CLEAR:
        return ShieldResult(c, False, info)
    if not np.isfinite(out).all():  # cannot happen for finite inputs; never hand on a NaN
        out = brake_command(v, cfg)
    return ShieldResult(out, True, info)


def estimate_motion(
    points: Any, previous: Any, offset: Any = (0.0, 0.0, 0.0), dt: float = 0.1,
    cfg: ShieldConfig = DEFAULT,
) -> np.ndarray:
    """The shield's motion estimate on its own: the velocity [N,3] (m/s, levelled axes) it gives
    each point of ``points``, zero for the static ones and for those beyond ``radius``. Arguments
    as for :func:`shield`."""
    cloud, prev, shift, interval = _cloud(points), _cloud(previous), _vector(offset), _scalar(dt)
    if cloud is None:
        raise ValueError("points must be [N,3]")
    out = np.zeros((cloud.shape[1], 3), np.float32)
    if prev is None or shift is None or interval <= 0 or cloud.shape[1] == 0:
        return out
    K.motion_kernel(cloud, cloud.shape[1], prev, prev.shape[1], shift, interval,
                    cfg.kernel_params(), out)
    return out
