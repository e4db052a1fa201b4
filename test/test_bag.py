"""rosbag2 MCAP folders: ``dnav bag record`` -> info/metadata -> ``dnav bag play`` round trip,
decodable by mcap-ros2 (what Foxglove uses), schema text and type hashes."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from nav_msgs.msg import Odometry
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from ros_helpers import DEEP_RELIABLE, DEEP_SENSOR, RosHarness, dnav_process, own_domain
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header, String

from dnav_ros.nodes.bag import BagWriter, info, mcap_file, message_definition, read_messages
from dnav_ros.nodes.msgs import odometry, seconds_stamp
from dnav_ros.nodes.pointcloud import make_cloud

N = 30
DOMAIN = own_domain(2)


def sample_messages() -> list[tuple[str, object]]:
    rng = np.random.default_rng(5)
    out: list[tuple[str, object]] = []
    for i in range(N):
        stamp = seconds_stamp(100.0 + 0.05 * i)
        cloud = make_cloud(rng.normal(size=(200, 3)).astype(np.float32),
                           Header(stamp=stamp, frame_id="livox_frame"), "livox")
        odom = odometry(stamp, "camera_init", "body", np.array([i * 0.1, 0.0, 1.0]), np.eye(3))
        out += [("/cloud", cloud), ("/odom", odom), ("/note", String(data=f"tick {i}"))]
    return out


def test_record_info_play_round_trip(tmp_path):
    messages = sample_messages()
    bag = tmp_path / "roundtrip"
    with RosHarness(DOMAIN) as ros:
        node = ros.node("bag_source")
        pubs = {"/cloud": node.create_publisher(PointCloud2, "/cloud", qos_profile_sensor_data),
                "/odom": node.create_publisher(Odometry, "/odom", 10),
                "/note": node.create_publisher(String, "/note", 10)}
        recorder = dnav_process(["bag", "record", "/cloud", "/odom", "/note", "-o", str(bag),
                                 "--max-messages", str(len(messages))], DOMAIN,
                                stdout=subprocess.PIPE, text=True)
        assert ros.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()),
                              30.0), "recorder never subscribed"
        sent = 0

        def publish_next() -> None:
            nonlocal sent
            if sent < len(messages):
                topic, msg = messages[sent]
                pubs[topic].publish(msg)
                sent += 1

        node.create_timer(0.005, publish_next)
        assert ros.spin_until(lambda: recorder.poll() is not None, 30.0), "recorder did not stop"
    summary = json.loads(recorder.stdout.read().strip().splitlines()[-1])
    assert summary["messages"] == len(messages)

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["message_count"] == len(messages)
    types = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in
             meta["topics_with_message_count"]}
    assert types["/cloud"]["type"] == "sensor_msgs/msg/PointCloud2"
    assert types["/cloud"]["type_description_hash"].startswith("RIHS01_")
    assert yaml.safe_load(types["/cloud"]["offered_qos_profiles"])[0]["reliability"] == 2
    summary = info(bag)
    assert {t["name"]: t["count"] for t in summary["topics"]} == {
        "/cloud": N, "/odom": N, "/note": N}

    # Stored bytes are the CDR of what was sent (compared decoded: CDR padding bytes are not
    # defined), and mcap-ros2 (Foxglove's decoder) reads them.
    classes = {"/cloud": PointCloud2, "/odom": Odometry, "/note": String}
    for topic, cls in classes.items():
        stored = [deserialize_message(d, cls) for _, _, d, _ in read_messages(bag, [topic])]
        assert stored == [m for t, m in messages if t == topic]
    with open(mcap_file(bag), "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = [(c.topic, m) for _, c, _, m in reader.iter_decoded_messages()]
    clouds = [m for t, m in decoded if t == "/cloud"]
    assert len(clouds) == N and clouds[0].point_step == 26

    # Play it back (fast) and receive every message byte for byte.
    received: dict[str, list] = {t: [] for t in pubs}
    with RosHarness(DOMAIN) as ros:
        node = ros.node("bag_sink")
        for topic, msg_type in (("/cloud", PointCloud2), ("/odom", Odometry), ("/note", String)):
            # The recorded reliability, but deep: a sink that lags for a moment must not lose
            # what the player sent at twice the recorded rate (a loaded CI machine once lost
            # eleven odometry messages in a row from a depth-10 queue).
            qos = DEEP_SENSOR if topic == "/cloud" else DEEP_RELIABLE
            node.create_subscription(msg_type, topic,
                                     lambda m, t=topic: received[t].append(m), qos)
        player = dnav_process(["bag", "play", str(bag), "--rate", "2.0",
                               "--wait-subscribers", "30"], DOMAIN)
        assert ros.spin_until(lambda: player.poll() is not None, 60.0)
        ros.spin_until(lambda: sum(map(len, received.values())) == len(messages), 5.0)
    for topic in pubs:
        assert received[topic] == [m for t, m in messages if t == topic]


def test_writer_metadata_and_schema(tmp_path):
    writer = BagWriter(tmp_path / "b")
    for i, (topic, msg) in enumerate(sample_messages()[:6]):
        writer.write(topic, msg, 1_000_000_000 + i)
    summary = writer.close()
    assert summary["messages"] == 6 and info(tmp_path / "b")["duration_s"] == 5e-9
    text = message_definition("nav_msgs/msg/Odometry")
    assert "MSG: std_msgs/Header" in text and "MSG: geometry_msgs/PoseWithCovariance" in text
    assert "MSG: builtin_interfaces/Time" in text


def test_remaps_read_like_ros2_bag_play() -> None:
    from dnav_ros.nodes.bag import parse_remaps

    assert parse_remaps(["/Odometry:=/odom", "/livox/lidar:=/cloud"]) == {
        "/Odometry": "/odom", "/livox/lidar": "/cloud"}
    for bad in ("/Odometry=/odom", ":=/odom", "/Odometry:="):
        with pytest.raises(ValueError, match="FROM:=TO"):
            parse_remaps([bad])
