"""ROS 2 node ``navigator``: LiDAR cloud + odometry + goal -> D-Nav policy -> ``cmd_vel``.

A thin shell over :mod:`dnav_ros.navigator`: it decodes messages, calls the core when the tick
schedule says, publishes ``cmd_vel`` (geometry_msgs/TwistStamped, ENU, frame_id = the odometry
frame) the moment a tick has computed it, and only then the debug topics. No callback lets an
exception out: bad input is reported (throttled) and the vehicle is told to hold still. See
docs/nodes.md.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Sequence
from typing import Any, NoReturn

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

from dnav_ros.navigator import NavigatorConfig, NavigatorCore, TickResult, TickSchedule
from dnav_ros.nodes.entry import node_main
from dnav_ros.nodes.msgs import seconds_stamp, stamp_seconds
from dnav_ros.nodes.params import declare_config
from dnav_ros.nodes.pointcloud import read_xyz
from dnav_ros.perception import rotate_z
from dnav_ros.policy import load_policy


class NavigatorNode(Node):
    """Subscribes ``cloud``, ``odom``, ``goal``, ``waypoints``; publishes ``cmd_vel`` and
    ``~/status``, ``~/depth``, ``~/salient_bins``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("navigator", **kwargs)
        self.cfg = declare_config(self, NavigatorConfig)
        torch.set_num_threads(self.cfg.threads)
        policy = load_policy(self.cfg.model)
        self.core = NavigatorCore(self.cfg, policy)  # raises ModelMismatchError on a mismatch
        self.schedule = TickSchedule(self.cfg)
        self.get_logger().info(
            f"navigator: model {policy.path} (perception {policy.perception}), {self.cfg}"
        )
        if self.core.speed_limit < policy.perception.max_speed:
            self.get_logger().info(
                f"speed capped at {self.core.speed_limit} m/s (speed_cap), below the model's "
                f"v_max of {policy.perception.max_speed} m/s")
        if self.core.shield is None:
            self.get_logger().info("shield off: the policy's commands are published unfiltered")
        else:
            self.get_logger().info(f"shield on: {self.core.shield}")
        # The goal and the waypoints are often sent once: their subscriptions come first, so
        # that one sent during the warm-up waits in its queue. The sensor topics and cmd_vel
        # come after it, so that a node others can see flying (a player waiting for the cloud's
        # subscribers, a bridge for cmd_vel) is one that can fly: the warm-up can take half a
        # minute when numba's cache is cold.
        self.create_subscription(PoseStamped, "goal", self._on_goal, 10)
        self.create_subscription(Path, "waypoints", self._on_waypoints, 10)
        self.get_logger().info(f"perception and policy ready in {self.core.warm_up():.1f} s")
        self.cmd_pub = self.create_publisher(TwistStamped, "cmd_vel", 10)
        self.status_pub = self.create_publisher(DiagnosticArray, "~/status", 10)
        self.depth_pub = self.create_publisher(Image, "~/depth", 1)
        self.bins_pub = self.create_publisher(MarkerArray, "~/salient_bins", 1)
        # The cloud before the odometry: the executor serves ready subscriptions in the order
        # they were created, and in lock-step (tick_source odom) the odometry's tick must see
        # the cloud of its own step. (Odometry first saved a timer-mode cloud that came before
        # its odometry one executor round, 0.6-1.3 ms in 3-19 % of bench node's samples, and
        # made every lock-step tick fly on the previous scan.)
        self.create_subscription(PointCloud2, "cloud", self._on_cloud, qos_profile_sensor_data)
        self.create_subscription(Odometry, "odom", self._on_odom, qos_profile_sensor_data)
        self.timer = self.create_timer(self.schedule.check_period, self._on_timer)
        self.decode_ms = 0.0
        self.cloud_in: float | None = None  # perf_counter at the last cloud callback's entry
        self.cloud_to_cmd_ms: float | None = None  # that callback -> its cmd_vel published
        self.ticks = 0
        self.shield_log = (self._now(), 0, 0)  # when the shield's counter was last logged
        # What start-up allocated (torch, numba, rclpy, the model: ~265k objects) stays for the
        # node's life: out of the collector's reach, a full collection during a tick takes
        # ~0.01 ms instead of 120-180 ms (measured on this 2-core machine).
        gc.collect()
        gc.freeze()

    # ------------------------------------------------------------------------ helpers
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=self.cfg.warn_period)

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
        now = self._now()
        if self.schedule.on_input(now, odometry=False, pushed=pushed):
            self._tick(now, from_input=True)

    def _on_odom(self, msg: Odometry) -> None:
        try:
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            position = np.array([p.x, p.y, p.z])
            quat = np.array([q.x, q.y, q.z, q.w])
            t = msg.twist.twist.linear
            # REP-105: an Odometry twist is in the child (body) frame.
            in_body = bool(msg.child_frame_id) and msg.child_frame_id != msg.header.frame_id
            stamp = stamp_seconds(msg.header.stamp)
            pushed = self.core.on_odom(self._now(), stamp, msg.header.frame_id, position, quat,
                                       np.array([t.x, t.y, t.z]), twist_in_body=in_body)
        except Exception as exc:
            self._warn(f"odometry dropped: {exc}")
            return
        now = self._now()
        if self.schedule.on_input(now, odometry=True, pushed=pushed):
            self._tick(now, from_input=True)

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
        if self.schedule.on_timer(now):
            self._tick(now, from_input=False)

    # --------------------------------------------------------------------------- tick
    def _tick(self, now: float, from_input: bool) -> None:
        """One tick the schedule granted: the core's command out first, then the status."""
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
        if self.schedule.publishes(result.state):
            self.cmd_pub.publish(cmd)  # first: everything below is for people, not the vehicle
        if from_input and self.cloud_in is not None and self.cfg.tick_source == "timer":
            self.cloud_to_cmd_ms = (time.perf_counter() - self.cloud_in) * 1e3
        self.ticks += 1
        self._log_shield(now)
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
        array = DiagnosticArray(status=[status, self._shield_status(result)])
        array.header.stamp = stamp
        self.status_pub.publish(array)

    def _shield_status(self, result: TickResult) -> DiagnosticStatus:
        """The shield's part of ``~/status``: whether it changed this tick's command, why, the
        policy's command beside the one sent, and the running count."""
        name, hw = "navigator: shield", self.get_fully_qualified_name()
        if self.core.shield is None:
            return DiagnosticStatus(level=DiagnosticStatus.OK, name=name, message="off",
                                    hardware_id=hw)
        info, policy = result.shield, result.policy_velocity
        changed = info is not None and info.reason != "clear"
        values = {"interventions": str(self.core.interventions), "ticks": str(self.ticks)}
        if info is not None and policy is not None:
            values.update({
                "intervened": str(changed).lower(),
                "policy_velocity": ",".join(f"{v:.3f}" for v in policy),
                "points": str(info.points), "moving_points": str(info.moving),
                "nearest_m": f"{info.nearest_m:.3f}",
                "violation_s": f"{info.violation_s:.2f}",
            })
        level = DiagnosticStatus.WARN if changed else DiagnosticStatus.OK
        message = info.reason if info is not None else "idle"
        return DiagnosticStatus(level=level, name=name, message=message, hardware_id=hw,
                                values=[KeyValue(key=k, value=v) for k, v in values.items()])

    def _log_shield(self, now: float) -> None:
        """Every 10 s in which the shield changed a command: how often, so that a pilot sees
        it working."""
        since, ticks, count = self.shield_log
        if 0.0 <= now - since < 10.0:
            return
        if now > since and self.core.interventions > count:  # not after a clock jump back
            self.get_logger().info(
                f"shield: changed {self.core.interventions - count} of {self.ticks - ticks} "
                f"commands in the last {now - since:.0f} s ({self.core.interventions} in all)")
        self.shield_log = (now, self.ticks, self.core.interventions)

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


def main(args: Sequence[str] | None = None) -> NoReturn:
    """Console entry point ``navigator`` (also ``ros2 run dnav_ros navigator``)."""
    node_main("navigator", NavigatorNode, args)


if __name__ == "__main__":
    main()
