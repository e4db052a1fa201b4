"""rclpy smoke test: a PointCloud2 built from numpy crosses process boundaries over DDS.

DDS stays on this machine: conftest sets shared-memory transport and localhost discovery, the
child inherits them, and `make test` runs the suite inside `unshare -n` where it can.
"""

import os
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from dnav_ros.dds import DDS_ISOLATION
from dnav_ros.nodes.pointcloud import read_xyz

TOPIC = "dnav_smoke_cloud"
PUBLISHER = f"""
import numpy as np, rclpy, time
from std_msgs.msg import Header
from sensor_msgs.msg import PointCloud2
from dnav_ros.nodes.pointcloud import make_cloud
rclpy.init()
node = rclpy.create_node("smoke_publisher")
pub = node.create_publisher(PointCloud2, "{TOPIC}", 10)
deadline = time.monotonic() + 30
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)   # discovery, not a fixed sleep
points = np.random.default_rng(42).normal(size=(10000, 3)).astype(np.float32)
msg = make_cloud(points, Header(frame_id="livox_frame"), "livox")
while time.monotonic() < deadline:            # until the test has what it needs and kills us
    pub.publish(msg)
    rclpy.spin_once(node, timeout_sec=0.1)
"""


def test_pointcloud2_between_two_processes():
    for key, value in DDS_ISOLATION.items():
        assert os.environ[key] == value  # never multicast off this machine
    child = subprocess.Popen([sys.executable, "-c", PUBLISHER], env=dict(os.environ))
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = Node("smoke_subscriber", context=context)
        received: list[PointCloud2] = []
        node.create_subscription(PointCloud2, TOPIC, received.append, 10)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 40
        while not received and time.monotonic() < deadline and child.poll() is None:
            executor.spin_once(timeout_sec=0.1)
        assert received, "no PointCloud2 arrived from the publisher process"
        msg = received[0]
        assert msg.header.frame_id == "livox_frame" and msg.point_step == 26
        expected = np.random.default_rng(42).normal(size=(10000, 3)).astype(np.float32)
        np.testing.assert_array_equal(read_xyz(msg), expected)
        node.destroy_node()
    finally:
        child.kill()
        child.wait()
        rclpy.shutdown(context=context)


def test_bench_node_times_the_navigator_against_its_echo_floor():
    """``dnav bench node`` in the same run: an echo node's round trip for the same cloud, then
    the navigator's; what the navigator adds is their difference.

    Only what holds under the other pytest worker's load is asserted. A cloud counts as missed
    when its answer comes after the next cloud: at 20 Hz a loaded machine pushed answers past
    the 50 ms period (p99 up to 56 ms, 3-4 missed), so the clouds come at 10 Hz, 100 ms apart
    (p99 up to 87 ms under the same load, none missed). The echo's floor and the navigator's
    latency are timed seconds apart, so a burst of load in the first phase can put the floor
    above the latency (seen: 8.2 against 6.0 ms); instead the latency must contain the
    navigator's own cloud-callback-to-cmd_vel time, which it reports for the same clouds."""
    from dnav_ros.nodes.bench import bench_node

    report = bench_node(points=2000, seconds=3.5, warmup=1.0, rate=10.0, model=None,
                        layout="livox")
    assert report["clouds"] >= 30 and report["missed"] <= 2
    # Timed from outside around the navigator's work: publish -> receipt spans callback -> cmd.
    assert report["latency_ms_median"] > report["node_cloud_to_cmd_ms_median"] > 0.0
    assert report["floor_ms_median"] > 0.0
    # The navigator's shield is on by default, and its time is one of the stages reported.
    assert report["node_cloud_to_cmd_ms_median"] > report["node_shield_ms_median"] > 0.0
    assert report["latency_over_floor_ms"] == pytest.approx(
        report["latency_ms_median"] - report["floor_ms_median"], abs=2e-3)
