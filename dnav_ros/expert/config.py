"""Parameters of the privileged expert (:mod:`dnav_ros.expert.planner`)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ExpertConfig:
    """A sampling planner over velocity commands, scored on the simulator's ground truth.

    Candidates are headings (relative to the direction to the active target) x climb angles x
    speeds, plus hover, straight at the target at each speed, and the previous choice. Each is
    held for ``commit_s`` and then braked, rolled out through the vehicle's own lag model over
    ``horizon_s`` with the obstacles
    predicted (linear movers and balls at constant velocity, bars at constant rate).
    """

    horizon_s: float = 2.0
    # s each candidate command is held before the rollout brakes (a zero command) for the rest
    # of the horizon. Holding it throughout (the default) flew better in every scenario than
    # hold-1 s-then-brake over 2.5 s, which asks each candidate to leave a way to stop
    # (50 held-out episodes each, SR dense / medium / complex 0.98 / 0.98 / 0.82 against
    # 0.94 / 0.94 / 0.72, and faster).
    commit_s: float = 2.0
    check_s: float = 0.1  # rollout points are checked this often (every 2 control ticks)
    headings_deg: tuple[float, ...] = (0, 10, 20, 35, 50, 70, 90, 120, 150, 180)  # and -each
    climbs_deg: tuple[float, ...] = (-30.0, -15.0, 0.0, 15.0, 30.0)
    speeds: tuple[float, ...] = (1.0, 2.0, 3.0)  # m/s
    # What the expert may see: obstacles whose footprint lies within this horizontal radius of
    # the UAV now. The default is the student's sensing radius r_s, so that its choices can be
    # learnt from the observation; math.inf is the omniscient setting.
    visible_radius: float = 5.0
    margin: float = 0.1  # m beyond the collision radius at every rollout point (check spacing)
    # m of clear air kept under the vehicle's path: obstacles must clear the segment from the
    # vehicle down to this depth too, so the expert passes obstacle tops higher or goes around.
    # A Mid-360 sees nothing below -7 deg, and 64 % of a DAgger student's collisions in
    # medium_dynamic were with a surface below that edge. Not toward a ring waypoint (its
    # aperture leaves less room). Off by default: 0.6 m cost the expert timeouts in
    # dense_static and 1.2 M labels of it did not make the student better (docs/expert.md).
    clear_below: float = 0.0
    # m per s of prediction added for moving obstacles: constant-velocity prediction drifts
    # (speeds are redrawn every few seconds, movers turn at their targets).
    margin_growth: float = 0.3
    influence: float = 0.6  # m: the clearance barrier acts this far beyond the required margin
    barrier_weight: float = 1.0
    smooth_weight: float = 0.3  # per (m/s / v_max) of change from the previous choice
    # s per (m^2 s) outside the episode's altitude band (the reward's R_alt band: start and
    # targets' heights +- its margin): the same 8 as the reward, so the teacher does not climb
    # over an obstacle the student's -7 deg edge cannot see the top of. 0: climbs are free.
    altitude_weight: float = 8.0
    # What "the previous choice" (a candidate and the smoothness reference) is: "command", the
    # command the vehicle flew last tick; or "velocity", the vehicle's velocity now. A student
    # sees its velocity (estimated from odometry) but not the command it sent, so with
    # "velocity" a label is a function of what the student observes.
    previous: str = "command"
    # Ring waypoints: extra metres per metre off the ring's axis, so that the approach lines up
    # with the aperture instead of cutting in at an angle.
    axis_weight: float = 1.0
    # The route around static clutter (expert/route.py): grid cell, how far from a static
    # footprint a cell counts as blocked (collision radius + a margin), and its crossing cost.
    route_cell: float = 0.4
    # 0.8 rather than 0.5 since the static obstacles took the public code's heights (55 % as
    # tall as the volume, none to climb over within the altitude band): the route then prefers
    # wider gaps, and the planner stalls less behind clusters (validation seed, 50 episodes:
    # dense_static 0.78 -> 0.94, medium_dynamic 0.88 -> 0.92).
    route_inflation: float = 0.8
    route_blocked_cost: float = 10.0
    # Which static obstacles the route knows: "map", all of them (a prior of the whole static
    # world, computed once per episode); "seen", those the vehicle has had within
    # visible_radius so far this episode; "visible", those within it now. The last two are
    # recomputed when the set changes, at most every route_every_s: a route over what the
    # student can see (or has seen) leads round the clusters in view without labels that
    # depend on a map the student never observes.
    route_map: str = "map"
    route_every_s: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.check_s <= self.commit_s <= self.horizon_s:
            raise ValueError(f"ExpertConfig: need 0 < check_s <= commit_s <= horizon_s in {self}")
        if not self.speeds or min(self.speeds) <= 0.0 or not self.headings_deg:
            raise ValueError(f"ExpertConfig: need positive speeds and some headings in {self}")
        if not self.climbs_deg or self.route_cell <= 0.0 or self.route_blocked_cost < 1.0:
            raise ValueError(f"ExpertConfig: need climbs, route_cell > 0, blocked cost >= 1 in "
                             f"{self}")
        if (self.visible_radius <= 0.0 or self.influence <= 0.0 or self.margin < 0.0
                or self.clear_below < 0.0 or self.altitude_weight < 0.0
                or self.previous not in ("command", "velocity")
                or self.route_map not in ("map", "seen", "visible") or self.route_every_s < 0.0):
            raise ValueError(f"ExpertConfig: invalid {self}")

    @property
    def omniscient(self) -> bool:
        return math.isinf(self.visible_radius)
