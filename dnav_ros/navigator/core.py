"""The navigator's logic without ROS: inputs in, one velocity command per tick out.

``NavigatorCore`` owns the scan history, the motion estimator, the target list and the policy,
and decides each tick whether to fly or to hold still (and says why). Every method takes the
current time as an argument, so tests drive it with a fake clock; the ROS node
(:mod:`dnav_ros.nodes.navigator`) only converts messages and publishes, when
:mod:`dnav_ros.navigator.schedule` says.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import NamedTuple

import numpy as np
import torch

from dnav_ros import backend as backends
from dnav_ros.navigator.config import NavigatorConfig
from dnav_ros.navigator.shield import (
    ScanMemory,
    ShieldInfo,
    load_config,
    shield_history,
)
from dnav_ros.perception import (
    MotionEstimator,
    Observation,
    ScanHistory,
    euler_to_matrix,
    observe,
)
from dnav_ros.policy import LoadedPolicy, ModelMismatchError


def speed_limit(cfg: NavigatorConfig, policy: LoadedPolicy) -> float:
    """The speed the node commands at most: the model's v_max, or ``speed_cap`` below it.

    A cap above v_max is refused, not honoured: the network outputs actions in units of its own
    v_max and sees v_max in its state vector (eq. 8), so a faster flight would be a different,
    untested policy. A lower cap only clips commands the policy chose.
    """
    trained = policy.perception.max_speed
    if cfg.speed_cap > trained:
        raise ModelMismatchError(
            f"parameter speed_cap={cfg.speed_cap} exceeds the model's max_speed={trained} "
            f"({policy.path}); a model flies at most at the speed it was trained for"
        )
    return cfg.speed_cap or trained


class CloudFrame:
    """Which frame a cloud is in, and the transform that makes it pushable to ScanHistory."""

    def __init__(self, cfg: NavigatorConfig) -> None:
        x, y, z, roll, pitch, yaw = cfg.lidar_extrinsic
        angles = torch.tensor([roll, pitch, yaw], dtype=torch.float32)
        self.rotation = euler_to_matrix(angles[0], angles[1], angles[2])  # lidar -> body
        self.translation = torch.tensor([x, y, z], dtype=torch.float32)
        self.identity = bool(np.allclose(cfg.lidar_extrinsic, 0.0))
        self.lidar_frame, self.body_frame = cfg.lidar_frame, cfg.body_frame

    def kind(self, frame_id: str, odom_frame: str | None) -> str | None:
        """'world', 'lidar' or 'body'; None for a frame the node does not know."""
        if odom_frame is not None and frame_id == odom_frame:
            return "world"
        if frame_id == self.lidar_frame:
            return "lidar"
        if frame_id in (self.body_frame, ""):
            return "body"
        return None

    def to_body(self, points: torch.Tensor, kind: str) -> torch.Tensor:
        if kind == "lidar" and not self.identity:
            return points @ self.rotation.T + self.translation
        return points


class Pose(NamedTuple):
    stamp: float
    position: np.ndarray  # [3] world ENU
    rotation: torch.Tensor  # [3,3] body -> world


class PendingCloud(NamedTuple):
    received: float
    stamp: float
    kind: str
    points: torch.Tensor  # [N,3] body frame, or world frame for kind 'world'


class TickResult(NamedTuple):
    """One tick's command and everything ``~/status`` reports."""

    velocity: np.ndarray  # [3] world ENU, m/s
    state: str  # navigating | no_goal | goal_reached | no_odometry | ... (see NavigatorCore.tick)
    reason: str  # human-readable detail
    latency_ms: dict[str, float]
    cloud_age: float | None
    odom_age: float | None
    active: int  # index of the active target, -1 without targets
    n_targets: int
    position: np.ndarray | None
    obs: Observation | None  # only when the policy ran
    policy_velocity: np.ndarray | None = None  # [3] the policy's command, before the shield
    shield: ShieldInfo | None = None  # what the shield saw and did (when it ran)


class NavigatorCore:
    """Inputs (cloud, odometry, targets) -> one velocity command per :meth:`tick`."""

    def __init__(self, cfg: NavigatorConfig, policy: LoadedPolicy) -> None:
        self.speed_limit = speed_limit(cfg, policy)  # raises ModelMismatchError above v_max
        self.cfg = cfg
        self.policy = policy
        self.pcfg = policy.perception
        self.frames = CloudFrame(cfg)
        self.backend = backends.choose("cpu")  # onboard perception runs on the CPU
        self.history = ScanHistory(self.pcfg, backend=self.backend)
        self.scan_stamps: deque[float] = deque(maxlen=self.pcfg.history)  # the history's scans
        self.shield = (load_config(cfg.shield_config, self.speed_limit) if cfg.shield
                       else None)
        self.interventions = 0  # ticks whose command the shield changed
        self.memory = None if self.shield is None else ScanMemory(self.shield)
        # The model's own time constants: it was trained on this estimate (perception/motion.py).
        self.motion = MotionEstimator(
            self.pcfg.velocity_tau, self.pcfg.accel_tau, max_gap=cfg.stale_timeout
        )
        self.poses: deque[Pose] = deque(maxlen=256)
        self.odom_frame: str | None = None
        self.odom_received: float | None = None
        self.cloud_received: float | None = None
        self.cloud_stamp: float | None = None  # header stamp of the newest cloud in the history
        self.pending: PendingCloud | None = None
        self.targets: np.ndarray | None = None  # [M,3]: waypoints then the final goal
        self.active = 0
        self.reached = False
        self.push_ms = 0.0

    def warm_up(self, ticks: int = 3) -> float:
        """Fly a throwaway core (this one's configuration, policy and shield) through a few
        ticks of a synthetic scene by the calls the node makes -- odometry, a cloud, a waypoint
        and a goal, :meth:`tick` -- so that the first real ticks do not pay for compiling the
        numba kernels on their path (seconds each on first use, cached on disk after that) or
        for TorchScript's first optimisation passes. Through the same calls, not a list of
        kernels: a kernel missing from such a list compiles in flight, stalling that tick and
        a stop request with it. Returns the seconds it took."""
        start = time.perf_counter()
        scratch = NavigatorCore(self.cfg, self.policy)
        ring = np.linspace(0.0, 2.0 * math.pi, 512)
        scan = np.stack((3 * np.cos(ring), 3 * np.sin(ring), 0.5 * np.sin(5 * ring)),
                        1).astype(np.float32)
        # A waypoint where the UAV is: the first tick switches to the goal (way-goal advance).
        scratch.set_targets(np.array([[0.0, 0.0, 1.0], [10.0, 0.0, 1.0]]), "")
        for i in range(ticks):
            stamp = 0.1 * i
            scratch.on_odom(stamp, stamp, "odom", np.array([0.0, 0.0, 1.0]),
                            np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3))
            scratch.on_cloud(stamp, stamp, self.cfg.lidar_frame, scan)
            scratch.tick(stamp)
        return time.perf_counter() - start

    # ------------------------------------------------------------------------------ inputs
    def reset_inputs(self) -> None:
        """Forget all sensor state (a clock jump back: bag loop, simulator restart)."""
        self._restart_history()
        self.motion.reset()
        self.poses.clear()
        self.odom_received = self.cloud_received = None
        self.cloud_stamp = None
        self.pending = None

    def _restart_history(self) -> None:
        self.history = ScanHistory(self.pcfg, backend=self.backend)
        self.scan_stamps.clear()
        if self.memory is not None:
            self.memory.clear()

    def on_odom(
        self,
        now: float,
        stamp: float,
        frame_id: str,
        position: np.ndarray,
        quaternion_xyzw: np.ndarray,
        twist: np.ndarray | None = None,
        twist_in_body: bool = False,
    ) -> bool:
        """One odometry message. Returns True when it completed a pending cloud (now pushed).
        ``twist``: its linear velocity, in the world frame or, with ``twist_in_body``, in the
        body frame (REP-105: an Odometry twist is in the child frame)."""
        values = np.concatenate((position, quaternion_xyzw))
        if not np.isfinite(values).all() or np.linalg.norm(quaternion_xyzw) < 1e-6:
            raise ValueError(f"odometry with a non-finite pose or zero quaternion: {values}")
        if self.odom_received is not None and now < self.odom_received:
            self.reset_inputs()
        elif stamp - float(self.motion.stamp[0]) > self.cfg.stale_timeout:
            # Scans on either side of an odometry gap are not differenced (eq. 6) any more than
            # positions are: the history starts again from the next scan, as a new episode's
            # does in the simulator (a sim_bridge puts such a gap between episodes).
            self._restart_history()
        rotation = self.history.ops.quaternion_to_matrix(
            torch.as_tensor(quaternion_xyzw, dtype=torch.float32))
        self.poses.append(Pose(stamp, np.asarray(position, np.float64), rotation))
        if twist is not None and twist_in_body:
            twist = rotation.double().numpy() @ twist
        self.motion.update(stamp, position, twist)
        self.odom_frame, self.odom_received = frame_id, now
        if self.pending is not None and stamp >= self.pending.stamp - 1e-4:
            self._push(self.pending)
            return True
        return False

    def on_cloud(self, now: float, stamp: float, frame_id: str, points: np.ndarray) -> bool:
        """One decoded cloud [N,3] float32 (NaN already dropped). Returns True when pushed; a
        cloud newer than the newest odometry waits (up to ``pose_wait``) for its pose. The same
        stamp again (a simulator offering its tick once more) is no new scan: ignored."""
        if stamp == self.cloud_stamp:
            return False
        kind = self.frames.kind(frame_id, self.odom_frame)
        if kind is None:
            raise ValueError(
                f"cloud frame_id {frame_id!r} is neither the odometry frame {self.odom_frame!r}, "
                f"lidar_frame {self.cfg.lidar_frame!r} nor body_frame {self.cfg.body_frame!r}"
            )
        t0 = time.perf_counter()
        tensor = torch.from_numpy(np.ascontiguousarray(points, np.float32))
        cloud = PendingCloud(now, stamp, kind, self.frames.to_body(tensor, kind))
        self.push_ms = (time.perf_counter() - t0) * 1e3
        if self.poses and self.poses[-1].stamp >= stamp - 1e-4:
            self._push(cloud)
            return True
        self.pending = cloud  # a newer cloud replaces an older one still waiting
        return False

    def _pose_at(self, stamp: float) -> Pose:
        """The stored pose nearest in time to ``stamp``. Poses arrive in time order and a cloud
        is matched within a pose or two of the newest: search back from it and stop once the
        poses only get further away (all 256 would be a tenth of a millisecond every tick)."""
        best = self.poses[-1]
        for pose in reversed(self.poses):
            if abs(pose.stamp - stamp) < abs(best.stamp - stamp):
                best = pose
            elif pose.stamp < stamp:
                break
        return best

    def _push(self, cloud: PendingCloud) -> None:
        t0 = time.perf_counter()
        pose = self._pose_at(cloud.stamp)
        position = torch.as_tensor(pose.position, dtype=torch.float32)
        if cloud.kind == "world":  # already levelled: only the origin moves to the UAV
            points, rotation = cloud.points - position, torch.eye(3)
        else:
            points, rotation = cloud.points, pose.rotation
        with torch.inference_mode():
            self.history.push(points[None], None, rotation[None], position[None])
        self.cloud_received, self.cloud_stamp = cloud.received, cloud.stamp
        self.scan_stamps.append(cloud.stamp)
        if self.memory is not None:  # the levelled scan just stored, and where it was taken
            self.memory.remember_newest(self.history, 0, cloud.stamp)
        self.pending = None
        self.push_ms += (time.perf_counter() - t0) * 1e3

    def set_targets(self, targets: np.ndarray, frame_id: str) -> bool:
        """Waypoints then the final goal [M,3] (M = 0 cancels). The same list again keeps the
        progress along it (a bridge may re-publish it); returns True when it changed."""
        targets = np.asarray(targets, np.float64).reshape(-1, 3)
        if frame_id and self.odom_frame is not None and frame_id != self.odom_frame:
            raise ValueError(
                f"targets in frame {frame_id!r}, but odometry is in {self.odom_frame!r} "
                "(no tf here: send them in the odometry frame)"
            )
        if not np.isfinite(targets).all():
            raise ValueError("targets with non-finite coordinates")
        if len(targets) == 0:
            changed = self.targets is not None
            self.targets = None
        else:
            changed = self.targets is None or not np.array_equal(self.targets, targets)
            if changed:
                self.targets = targets
        if changed:
            self.active, self.reached = 0, False
        return changed

    # ------------------------------------------------------------------------------- tick
    def hold(self, state: str, reason: str, now: float, **extra: object) -> TickResult:
        return self._result(np.zeros(3), state, reason, now, **extra)

    def _result(
        self,
        velocity: np.ndarray,
        state: str,
        reason: str,
        now: float,
        latency_ms: dict[str, float] | None = None,
        obs: Observation | None = None,
        policy_velocity: np.ndarray | None = None,
        shield_info: ShieldInfo | None = None,
    ) -> TickResult:
        def age(received: float | None) -> float | None:
            return None if received is None else now - received

        return TickResult(
            velocity,
            state,
            reason,
            latency_ms or {},
            age(self.cloud_received),
            age(self.odom_received),
            self.active if self.targets is not None else -1,
            0 if self.targets is None else len(self.targets),
            self.motion.position[0].copy() if self.odom_received is not None else None,
            obs,
            policy_velocity,
            shield_info,
        )

    def tick(self, now: float) -> TickResult:
        """Fly (state 'navigating') or hold still, saying why, checked in this order: no_goal,
        no_odometry, stale_odometry, goal_reached, no_cloud, stale_cloud (the target switch needs
        odometry only)."""
        cfg = self.cfg
        if self.pending is not None and now - self.pending.received >= cfg.pose_wait and self.poses:
            self._push(self.pending)  # its odometry never came: the latest pose will do
        if self.odom_received is not None and now < self.odom_received:
            self.reset_inputs()  # the clock went back
        if self.targets is None:
            return self.hold("no_goal", "no goal or waypoints received", now)
        if self.odom_received is None:
            return self.hold("no_odometry", "no odometry received yet", now)
        if now - self.odom_received > cfg.stale_timeout:
            return self.hold(
                "stale_odometry",
                f"odometry is {now - self.odom_received:.2f} s old (> {cfg.stale_timeout} s)",
                now,
            )
        position = torch.as_tensor(self.motion.position, dtype=torch.float32)
        self._advance(position)
        if self.reached:
            return self.hold("goal_reached", f"within {cfg.goal_tolerance} m of the goal", now)
        if self.cloud_received is None:
            return self.hold("no_cloud", "no point cloud received yet", now)
        if now - self.cloud_received > cfg.stale_timeout:
            return self.hold(
                "stale_cloud",
                f"point cloud is {now - self.cloud_received:.2f} s old (> {cfg.stale_timeout} s)",
                now,
            )

        t0 = time.perf_counter()
        with torch.inference_mode():
            obs = observe(
                self.pcfg,
                self.history,
                position,
                torch.as_tensor(self.motion.velocity, dtype=torch.float32),
                torch.as_tensor(self.motion.acceleration, dtype=torch.float32),
                torch.as_tensor(self.targets[self.active], dtype=torch.float32)[None],
                torch.tensor([self.active == len(self.targets) - 1]),
            )
            t1 = time.perf_counter()
            action = self.policy.act(obs)
            t2 = time.perf_counter()
            velocity = self.history.ops.action_to_velocity(action, obs.psi0, self.pcfg.max_speed)[0]
        velocity = velocity.double().numpy()
        speed = float(np.linalg.norm(velocity))
        if speed > self.speed_limit:
            velocity *= self.speed_limit / speed
        latency = {
            "push_ms": self.push_ms,
            "perception_ms": (t1 - t0) * 1e3,
            "policy_ms": (t2 - t1) * 1e3,
        }
        if not np.isfinite(velocity).all():
            reason = "policy returned a non-finite action"
            return self.hold("error", reason, now, latency_ms=latency)
        reason = f"target {self.active + 1}/{len(self.targets)}"
        if self.shield is None:
            return self._result(velocity, "navigating", reason, now, latency, obs)
        t3 = time.perf_counter()
        # The history's frames are the pushed scans, newest last in scan_stamps (a new history
        # holds copies of its first scan: no interval, a static world).
        stamps = self.scan_stamps
        back = max(0, min(self.shield.previous_frame, len(stamps) - 1))
        checked = shield_history(velocity, self.motion.velocity[0], self.history, 0,
                                 self.motion.position[0], back, self.memory, self.shield,
                                 dt=stamps[-1] - stamps[-1 - back] if stamps else 0.0,
                                 age=max(now - self.cloud_received, 0.0))
        latency["shield_ms"] = (time.perf_counter() - t3) * 1e3
        if checked.intervened:
            self.interventions += 1
            reason += f", shield: {checked.info.reason}"
        return self._result(checked.command, "navigating", reason, now, latency, obs,
                            velocity, checked.info)

    def _advance(self, position: torch.Tensor) -> None:
        """The way-goal switch of training (advance_target), then the goal-reached latch."""
        targets = self.targets
        self.active = int(
            self.history.ops.advance_target(
                position,
                torch.as_tensor(targets, dtype=torch.float32)[None],
                torch.tensor([len(targets)]),
                torch.tensor([self.active]),
                self.pcfg.waypoint_threshold,
            )[0]
        )
        final = self.active == len(targets) - 1
        if final and np.linalg.norm(targets[-1] - position[0].numpy()) < self.cfg.goal_tolerance:
            self.reached = True
