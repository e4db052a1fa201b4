"""``dnav bench node``: the navigator as a separate process, timed from outside over DDS.

This process plays the vehicle: odometry and a LiDAR cloud (same stamp) at ``rate`` Hz, and
receives ``cmd_vel``. Latency is cloud publish -> cmd_vel receipt, both on this process's
monotonic clock (so it includes serialisation, shared-memory transport both ways, decoding,
the history push, perception and the policy). The navigator ticks on each cloud
(``tick_on_cloud``), so the command that follows a cloud is the one computed from it.

The same run first times an echo node in the navigator's place (:func:`echo`: it takes the same
cloud as a PointCloud2 and answers each with a TwistStamped), the floor that rclpy and the
transport set for a cloud of this size; ``latency_over_floor_ms`` is what the navigator adds.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from typing import NoReturn

import numpy as np
import rclpy
import rclpy.node
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header

from dnav_ros.dds import isolate_dds
from dnav_ros.eval.scan_sequence import scan_sequence
from dnav_ros.eval.tick_bench import open_policy, percentile
from dnav_ros.nodes.msgs import odometry, seconds_stamp
from dnav_ros.nodes.pointcloud import make_cloud

STAGES = ("decode_ms", "push_ms", "perception_ms", "policy_ms", "shield_ms", "cloud_to_cmd_ms",
          "cloud_age_s", "odom_age_s")  # shield_ms: only while the navigator's shield is on
DISTINCT_SCANS = 40  # generated up front and cycled (generation costs more than a tick)


def bench_node(
    points: int, seconds: float, warmup: float, rate: float, model: str | None, layout: str
) -> dict:
    isolate_dds()
    policy, label = open_policy(model)
    scans = [s for s, _ in zip(scan_sequence(points=points, rate_hz=rate), range(DISTINCT_SCANS),
                               strict=False)]
    navigator = [sys.executable, "-m", "dnav_ros.cli", "run", "navigator", "--ros-args",
                 "-p", f"model:={policy.path}", "-p", f"rate_hz:={float(rate)}",
                 "--log-level", "error"]
    floor = _run(ECHO, scans, seconds, warmup, rate, layout)
    result = _run(navigator, scans, seconds, warmup, rate, layout)
    return result | {
        "floor_ms_median": floor["latency_ms_median"],
        "floor_ms_p99": floor["latency_ms_p99"],
        "latency_over_floor_ms": round(result["latency_ms_median"]
                                       - floor["latency_ms_median"], 3),
        "benchmark": "node", "points": points, "layout": layout, "model": label,
    }


# The echo node in a process of its own, as the navigator runs.
ECHO = [sys.executable, "-m", "dnav_ros.nodes.bench"]


def _run(command: list[str], scans, seconds, warmup, rate, layout) -> dict:
    """Start ``command`` (a node on ``cloud``/``odom``/``goal`` -> ``cmd_vel``) and time it."""
    child = subprocess.Popen(command, env=dict(os.environ))
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    try:
        return _measure(context, child, scans, seconds, warmup, rate, layout)
    finally:
        child.terminate()
        try:
            child.wait(10)
        except subprocess.TimeoutExpired:
            child.kill()
        rclpy.shutdown(context=context)


def _measure(context, child, scans, seconds, warmup, rate, layout) -> dict:
    node = rclpy.create_node("bench_vehicle", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    cloud_pub = node.create_publisher(PointCloud2, "cloud", qos_profile_sensor_data)
    odom_pub = node.create_publisher(Odometry, "odom", qos_profile_sensor_data)
    goal_pub = node.create_publisher(PoseStamped, "goal", 10)
    receipts: list[float] = []
    node.create_subscription(
        TwistStamped, "cmd_vel", lambda _m: receipts.append(time.monotonic()), 10
    )
    stages: dict[str, list[float]] = {k: [] for k in STAGES}
    node.create_subscription(DiagnosticArray, "navigator/status",
                             lambda m: _collect(m, stages), 50)
    deadline = time.monotonic() + 60.0
    pubs = (cloud_pub, odom_pub, goal_pub)
    while any(p.get_subscription_count() == 0 for p in pubs) or not receipts:
        if time.monotonic() > deadline or child.poll() is not None:
            raise RuntimeError("the navigator process did not come up (see its output)")
        executor.spin_once(timeout_sec=0.05)
    goal = PoseStamped(header=Header(frame_id="camera_init"))
    goal.pose.position.x, goal.pose.position.z = 1000.0, 1.5  # never reached
    goal_pub.publish(goal)
    clouds = [make_cloud(s.points_body.numpy(), Header(frame_id="body"), layout) for s in scans]

    period = 1.0 / rate
    published: list[float] = []
    start = time.monotonic()
    end = start + warmup + seconds
    next_at = start
    i = 0
    while next_at < end:
        while (wait := next_at - time.monotonic()) > 0:
            executor.spin_once(timeout_sec=wait)
        scan, cloud = scans[i % len(scans)], clouds[i % len(scans)]
        stamp = seconds_stamp(node.get_clock().now().nanoseconds * 1e-9)
        odom_pub.publish(odometry(stamp, "camera_init", "body", scan.position.numpy(),
                                  scan.rotation.numpy()))
        cloud.header.stamp = stamp
        published.append(time.monotonic())
        cloud_pub.publish(cloud)
        i += 1
        next_at = start + i * period
    drain = time.monotonic() + 0.5
    while time.monotonic() < drain:
        executor.spin_once(timeout_sec=0.01)
    node.destroy_node()

    # Navigator-side stage times, measured in the warm part only.
    n_warm = len(stages["perception_ms"]) * seconds // (seconds + warmup)
    inside = {f"node_{k}_median": round(statistics.median(v[-int(n_warm):]), 3)
              for k, v in stages.items() if len(v) > 1 and n_warm >= 1}
    first = next(k for k, t in enumerate(published) if t >= start + warmup)
    latencies, missed = [], 0
    r = np.asarray(receipts)
    for k in range(first, len(published) - 1):
        after = r[(r > published[k]) & (r < published[k + 1])]
        if len(after):
            latencies.append((after[0] - published[k]) * 1e3)
        else:
            missed += 1
    window = r[(r >= published[first]) & (r < published[-1])]
    rate_hz = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 1 else 0.0
    return {
        "clouds": len(latencies) + missed,
        "missed": missed,
        "latency_ms_median": round(statistics.median(latencies), 3),
        "latency_ms_p99": round(percentile(latencies, 99), 3),
        "latency_ms_max": round(max(latencies), 3),
        "rate_hz": round(rate_hz, 3),
        "target_rate_hz": rate,
        **inside,
    }


def _collect(msg: DiagnosticArray, stages: dict[str, list[float]]) -> None:
    values = {kv.key: kv.value for kv in msg.status[0].values}
    if values.get("state") == "navigating":
        for key in STAGES:
            if values.get(key, "none") != "none":
                stages[key].append(float(values[key]))


def echo() -> NoReturn:
    """The floor: subscribes to what the navigator does, and answers every cloud with a zero
    TwistStamped at once (and once a second before the first, so the bench sees it is up)."""
    from dnav_ros.nodes.entry import node_main

    class Echo(rclpy.node.Node):
        def __init__(self) -> None:
            super().__init__("bench_echo")
            self.pub = self.create_publisher(TwistStamped, "cmd_vel", 10)
            self.create_subscription(PointCloud2, "cloud", self._answer, qos_profile_sensor_data)
            self.create_subscription(Odometry, "odom", lambda _m: None, qos_profile_sensor_data)
            self.create_subscription(PoseStamped, "goal", lambda _m: None, 10)
            self.clouds = 0
            self.create_timer(1.0, lambda: self.clouds or self.pub.publish(TwistStamped()))

        def _answer(self, msg: PointCloud2) -> None:
            self.clouds += 1
            self.pub.publish(TwistStamped(header=msg.header))

    node_main("bench_echo", Echo)


if __name__ == "__main__":
    echo()
