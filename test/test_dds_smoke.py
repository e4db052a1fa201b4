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
    the navigator's; what the navigator adds is their difference."""
    from dnav_ros.nodes.bench import bench_node

    report = bench_node(points=2000, seconds=2.0, warmup=1.0, rate=20.0, model=None,
                        layout="livox")
    assert report["clouds"] >= 30 and report["missed"] <= 2
    assert 0.0 < report["floor_ms_median"] < report["latency_ms_median"]
    assert report["latency_over_floor_ms"] == pytest.approx(
        report["latency_ms_median"] - report["floor_ms_median"], abs=2e-3)
