"""ROS 2 node ``navigator``: LiDAR cloud + odometry + goal -> D-Nav policy -> ``cmd_vel``.

A thin shell over :class:`dnav_ros.nodes.navigation.NavigatorCore`: it decodes messages, calls
the core, publishes ``cmd_vel`` (geometry_msgs/TwistStamped, ENU, frame_id = the odometry frame)
the moment a tick has computed it, and only then the debug topics. No callback lets an exception
out: bad input is reported (throttled) and the vehicle is told to hold still. See docs/nodes.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image, PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from dnav_ros.nodes.entry import run_node
from dnav_ros.nodes.msgs import seconds_stamp, stamp_seconds
from dnav_ros.nodes.navigation import NavigatorConfig, NavigatorCore, TickResult
from dnav_ros.nodes.params import declare_config
from dnav_ros.nodes.pointcloud import read_xyz
from dnav_ros.perception import quaternion_to_matrix, rotate_z
from dnav_ros.policy import load_policy

CHECKS_PER_PERIOD = 4
CLOUD_GRACE = 1.25  # periods from a cloud tick to the fallback timer tick
CLOUD_SPACING = 0.9  # periods at least between two cloud ticks
ODOM_WATCHDOG = 1.5  # odom mode: periods without odometry before the timer ticks
TIMER_SLACK = 1e-4  # s: a check this close to the due time ticks (timer jitter)
NOT_READY = ("no_goal", "no_odometry", "no_cloud")  # odom mode: no first command yet (_tick)


class NavigatorNode(Node):
    """Subscribes ``cloud``, ``odom``, ``goal``, ``waypoints``; publishes ``cmd_vel`` and
    ``~/status``, ``~/depth``, ``~/salient_bins``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("navigator", **kwargs)
        self.cfg = declare_config(self, NavigatorConfig)
        torch.set_num_threads(self.cfg.threads)
        policy = load_policy(self.cfg.model)
        self.core = NavigatorCore(self.cfg, policy)  # raises ModelMismatchError on a mismatch
        self.cmd_pub = self.create_publisher(TwistStamped, "cmd_vel", 10)
        self.status_pub = self.create_publisher(DiagnosticArray, "~/status", 10)
        self.depth_pub = self.create_publisher(Image, "~/depth", 1)
        self.bins_pub = self.create_publisher(MarkerArray, "~/salient_bins", 1)
        self.create_subscription(PointCloud2, "cloud", self._on_cloud, qos_profile_sensor_data)
        self.create_subscription(Odometry, "odom", self._on_odom, qos_profile_sensor_data)
        self.create_subscription(PoseStamped, "goal", self._on_goal, 10)
        self.create_subscription(Path, "waypoints", self._on_waypoints, 10)
        # A check timer at CHECKS_PER_PERIOD x rate_hz rather than one timer at rate_hz, so that a
        # tick's due time can follow the clouds (see _schedule) without racing them.
        self.timer = self.create_timer(self.cfg.period / CHECKS_PER_PERIOD, self._on_timer)
        self.last_tick: float | None = None  # node-clock seconds
        self.last_tick_from_input = False
        self.next_due: float | None = None
        self.decode_ms = 0.0
        self.cloud_in: float | None = None  # perf_counter at the last cloud callback's entry
        self.cloud_to_cmd_ms: float | None = None  # that callback -> its cmd_vel published
        self.ticks = 0
        self.commanded = False  # a cmd_vel has been published (odom mode: see _tick)
        self.get_logger().info(
            f"navigator: model {policy.path} (perception {policy.perception}), {self.cfg}"
        )
        self.get_logger().info(f"perception and policy ready in {self.core.warm_up():.1f} s")

    # ------------------------------------------------------------------------ helpers
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=self.cfg.warn_period)

    def _maybe_tick_on_input(self) -> None:
        """Timer mode: a new cloud in the history is acted on at once. Not twice within one
        period after another cloud tick (caps the rate for clouds faster than rate_hz), but
        always after a timer tick: that one ran without this cloud, and waiting for the next
        timer tick would lock the ticks into the wrong phase (measured: 40 ms latency)."""
        cfg = self.cfg
        if cfg.tick_source != "timer" or not cfg.tick_on_cloud:
            return
        now = self._now()
        if (
            self.last_tick is not None
            and self.last_tick_from_input
            and now - self.last_tick < CLOUD_SPACING * cfg.period
        ):
            return
        self._tick(now, from_input=True)

    def _schedule(self, now: float, from_input: bool) -> None:
        """When the timer ticks next. After a cloud tick: a little over one period later, so the
        next cloud (due one period later, give or take jitter) wins the race and clouds at
        rate_hz drive every tick; the timer ticks between slower clouds (10 Hz Mid-360) and
        keeps zero commands flowing when inputs stop. Timer ticks follow a fixed schedule (no
        drift). In odom mode the timer is only that watchdog."""
        period = self.cfg.period
        if self.cfg.tick_source == "odom":
            self.next_due = now + ODOM_WATCHDOG * period
        elif from_input:
            self.next_due = now + CLOUD_GRACE * period
        elif self.next_due is None or self.next_due + period <= now:
            self.next_due = now + period
        else:
            self.next_due += period

    # ---------------------------------------------------------------------- callbacks
    def _on_cloud(self, msg: PointCloud2) -> None:
        try:
            t0 = self.cloud_in = time.perf_counter()
            points = read_xyz(msg)
            self.decode_ms = (time.perf_counter() - t0) * 1e3
            stamp = stamp_seconds(msg.header.stamp)
            pushed = self.core.on_cloud(self._now(), stamp, msg.header.frame_id, points)
        except Exception as exc:  # never crash on a bad message
            self._warn(f"cloud dropped: {exc}")
            return
        if pushed:
            self._maybe_tick_on_input()

    def _on_odom(self, msg: Odometry) -> None:
        try:
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            position = np.array([p.x, p.y, p.z])
            quat = np.array([q.x, q.y, q.z, q.w])
            t = msg.twist.twist.linear
            twist = np.array([t.x, t.y, t.z])
            if msg.child_frame_id and msg.child_frame_id != msg.header.frame_id:
                # REP-105: Odometry twist is in the child (body) frame.
                rotation = quaternion_to_matrix(torch.as_tensor(quat, dtype=torch.float64))
                twist = rotation.numpy() @ twist
            stamp = stamp_seconds(msg.header.stamp)
            pushed = self.core.on_odom(
                self._now(), stamp, msg.header.frame_id, position, quat, twist
            )
        except Exception as exc:
            self._warn(f"odometry dropped: {exc}")
            return
        if self.cfg.tick_source == "odom":
            self._tick(self._now(), from_input=True)
        elif pushed:
            self._maybe_tick_on_input()

    def _set_targets(self, poses: Sequence[PoseStamped], frame_id: str, what: str) -> None:
        try:
            targets = np.array(
                [[s.pose.position.x, s.pose.position.y, s.pose.position.z] for s in poses]
            )
            if self.core.set_targets(targets, frame_id):
                self.get_logger().info(f"{what}: {len(targets)} target(s) {targets.tolist()}")
        except Exception as exc:
            self._warn(f"{what} rejected: {exc}")

    def _on_goal(self, msg: PoseStamped) -> None:
        self._set_targets([msg], msg.header.frame_id, "goal")

    def _on_waypoints(self, msg: Path) -> None:
        self._set_targets(msg.poses, msg.header.frame_id, "waypoints")

    def _on_timer(self) -> None:
        now = self._now()
        if self.next_due is None or now >= self.next_due - TIMER_SLACK:
            self._tick(now, from_input=False)

    # --------------------------------------------------------------------------- tick
    def _tick(self, now: float, from_input: bool) -> None:
        self.last_tick, self.last_tick_from_input = now, from_input
        self._schedule(now, from_input)
        try:
            result = self.core.tick(now)
        except Exception as exc:
            self._warn(f"tick failed, holding still: {exc}")
            result = self.core.hold("error", f"tick failed: {exc}", now)
        frame = self.core.odom_frame or ""
        # Never older than the odometry it was computed from: a lock-step simulator waits for
        # the command of its tick even if our /clock subscription lags behind its odometry.
        odom_stamp = float(self.core.motion.stamp[0])  # NaN before the first odometry
        stamp = seconds_stamp(now if math.isnan(odom_stamp) else max(now, odom_stamp))
        cmd = TwistStamped()
        cmd.header.stamp, cmd.header.frame_id = stamp, frame
        cmd.twist.linear.x, cmd.twist.linear.y, cmd.twist.linear.z = (
            float(v) for v in result.velocity
        )
        # A lock-step simulator waits for the first command and offers the tick again: one
        # sent before our goal or first cloud arrived (topics are discovered one by one) would
        # be flown as a zero command, and the run would depend on discovery order. Once
        # commanding, a hold is always sent (a cancelled goal must stop the vehicle).
        starting = self.cfg.tick_source == "odom" and not self.commanded
        if not (starting and result.state in NOT_READY):
            self.cmd_pub.publish(cmd)  # first: everything below is for people, not the vehicle
            self.commanded = True
        if from_input and self.cloud_in is not None and self.cfg.tick_source == "timer":
            self.cloud_to_cmd_ms = (time.perf_counter() - self.cloud_in) * 1e3
        self.ticks += 1
        if result.state != "navigating":
            self._warn(f"holding still ({result.state}): {result.reason}")
        try:
            self._publish_status(result, stamp)
            if result.obs is not None:
                self._publish_debug(result, stamp, frame)
        except Exception as exc:
            self._warn(f"debug output failed: {exc}")

    def _publish_status(self, result: TickResult, stamp: Time) -> None:
        def fmt(v: float | None) -> str:
            return "none" if v is None else f"{v:.4f}"

        values = {
            "state": result.state,
            "reason": result.reason,
            "active_target": str(result.active),
            "targets": str(result.n_targets),
            "cloud_age_s": fmt(result.cloud_age),
            "odom_age_s": fmt(result.odom_age),
            "decode_ms": fmt(self.decode_ms),
            "cloud_to_cmd_ms": fmt(self.cloud_to_cmd_ms),
            **{k: fmt(v) for k, v in result.latency_ms.items()},
            "velocity": ",".join(f"{v:.3f}" for v in result.velocity),
            "ticks": str(self.ticks),
        }
        level = DiagnosticStatus.OK if result.state == "navigating" else DiagnosticStatus.WARN
        if result.state == "error":
            level = DiagnosticStatus.ERROR
        status = DiagnosticStatus(
            level=level,
            name="navigator",
            message=result.state,
            hardware_id=self.get_fully_qualified_name(),
            values=[KeyValue(key=k, value=v) for k, v in values.items()],
        )
        array = DiagnosticArray(status=[status])
        array.header.stamp = stamp
        self.status_pub.publish(array)

    def _publish_debug(self, result: TickResult, stamp: Time, frame: str) -> None:
        """Depth grid and salient bins, only while someone listens (they cost tick time)."""
        obs = result.obs
        if self.depth_pub.get_subscription_count() > 0:
            depth = obs.depth[0, 0].contiguous().numpy().astype(np.float32)
            img = Image(height=depth.shape[0], width=depth.shape[1], encoding="32FC1")
            img.header.stamp, img.header.frame_id = stamp, frame
            img.step = depth.shape[1] * 4
            img.data = depth.tobytes()
            self.depth_pub.publish(img)
        if self.bins_pub.get_subscription_count() > 0 and result.position is not None:
            self.bins_pub.publish(self._bin_markers(obs, result.position, stamp, frame))

    def _bin_markers(
        self, obs: Any, position: np.ndarray, stamp: Time, frame: str
    ) -> MarkerArray:
        """The current frame's sampled points of each Top-K bin, in the odometry frame."""
        k, _, s = obs.point_mask.shape[1:]
        world = rotate_z(obs.points[0, :, 0].reshape(1, k * s, 3), obs.psi0)[0].reshape(k, s, 3)
        world = world.numpy() + position
        mask = obs.point_mask[0, :, 0].numpy()
        markers = MarkerArray()
        markers.markers.append(Marker(action=Marker.DELETEALL))
        for i in range(k):
            m = Marker(ns="salient_bins", id=i, type=Marker.SPHERE_LIST, action=Marker.ADD)
            m.header.stamp, m.header.frame_id = stamp, frame
            m.scale.x = m.scale.y = m.scale.z = 0.1
            m.color.r, m.color.g, m.color.b, m.color.a = 1.0, 0.3 * i, 0.0, 1.0
            m.pose.orientation.w = 1.0
            m.text = f"bin {int(obs.top_bins[0, i])}"
            m.points = [
                Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in world[i][mask[i]]
            ]
            markers.markers.append(m)
        return markers


def main(args: Sequence[str] | None = None) -> None:
    """Console entry point ``navigator`` (also ``ros2 run dnav_ros navigator``)."""
    run_node("navigator", NavigatorNode, args)


if __name__ == "__main__":
    main()
