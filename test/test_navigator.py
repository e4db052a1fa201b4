"""The navigator node over DDS (in-process, SHM): every PointCloud2 layout, staleness, waypoints,
parameters from YAML, bad input, debug topics. Waits are conditions with deadlines."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.qos import qos_profile_sensor_data
from ros_helpers import REPO, RosHarness, one_torch_thread, untrained_model  # noqa: F401
from sensor_msgs.msg import Image, PointCloud2, PointField
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from dnav_ros.config import to_dict
from dnav_ros.navigator import NavigatorConfig
from dnav_ros.nodes.navigator import NavigatorNode
from dnav_ros.nodes.pointcloud import make_cloud
from dnav_ros.perception import ScanHistory, observe
from dnav_ros.policy import ModelMismatchError

GOAL = (20.0, 0.0, 1.5)
POSITION = (0.0, 0.0, 1.5)


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> str:
    return untrained_model(tmp_path_factory.mktemp("model"))


class Rig:
    """A navigator node plus a test node feeding it and collecting what it publishes."""

    def __init__(self, ros: RosHarness, model: str, **params) -> None:
        from rclpy.parameter import Parameter

        overrides = [Parameter("model", value=model)] + [
            Parameter(k, value=v) for k, v in params.items()
        ]
        self.ros = ros
        self.nav = ros.add(NavigatorNode(context=ros.context, parameter_overrides=overrides))
        self.node = ros.node("navigator_test")
        n = self.node
        self.cloud_pub = n.create_publisher(PointCloud2, "cloud", qos_profile_sensor_data)
        self.odom_pub = n.create_publisher(Odometry, "odom", qos_profile_sensor_data)
        self.goal_pub = n.create_publisher(PoseStamped, "goal", 10)
        self.path_pub = n.create_publisher(Path, "waypoints", 10)
        self.cmds: list[TwistStamped] = []
        self.status: list[dict[str, str]] = []
        self.depth: list[Image] = []
        self.bins: list[MarkerArray] = []
        n.create_subscription(TwistStamped, "cmd_vel", self.cmds.append, 10)
        n.create_subscription(DiagnosticArray, "navigator/status", self._on_status, 10)
        n.create_subscription(Image, "navigator/depth", self.depth.append, 10)
        n.create_subscription(MarkerArray, "navigator/salient_bins", self.bins.append, 10)
        self.position = POSITION
        self.feeding = True
        n.create_timer(0.05, self._feed_odom)
        pubs = (self.cloud_pub, self.odom_pub, self.goal_pub, self.path_pub)
        assert ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs))
        assert ros.spin_until(lambda: len(self.status) > 0), "navigator publishes nothing"

    def _on_status(self, msg: DiagnosticArray) -> None:
        stamp = f"{msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d}"
        self.status.append({"stamp": stamp, **{kv.key: kv.value for kv in msg.status[0].values}})

    def state_at(self, stamp) -> str | None:
        """The state reported by the tick stamped ``stamp`` (a builtin_interfaces/Time)."""
        key = f"{stamp.sec}.{stamp.nanosec:09d}"
        return next((s["state"] for s in reversed(self.status) if s["stamp"] == key), None)

    def header(self, frame: str = "camera_init") -> Header:
        return Header(stamp=self.node.get_clock().now().to_msg(), frame_id=frame)

    def _feed_odom(self) -> None:
        if not self.feeding:
            return
        msg = Odometry(header=self.header(), child_frame_id="body")
        msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = (
            self.position
        )
        msg.pose.pose.orientation.w = 1.0
        self.odom_pub.publish(msg)

    def send_goal(self, goal=GOAL) -> None:
        msg = PoseStamped(header=self.header())
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = goal
        self.goal_pub.publish(msg)

    def state(self) -> str | None:
        return self.status[-1]["state"] if self.status else None

    def wait_state(self, state: str, timeout: float = 10.0) -> bool:
        return self.ros.spin_until(lambda: self.state() == state, timeout)


@pytest.fixture
def ros():
    with RosHarness() as harness:
        yield harness


def reference_depth(points: np.ndarray, policy_perception) -> np.ndarray:
    history = ScanHistory(policy_perception)
    position = torch.tensor([POSITION])
    history.push(torch.from_numpy(points)[None], None, torch.eye(3)[None], position)
    obs = observe(policy_perception, history, position, torch.zeros(1, 3), torch.zeros(1, 3),
                  torch.tensor([GOAL]), torch.tensor([True]))
    return obs.depth[0, 0].numpy()


def padded_rows(msg: PointCloud2, rows: int, pad: int) -> PointCloud2:
    """The same points as ``rows`` rows with ``pad`` junk bytes after each row."""
    width = msg.width // rows
    data = bytes(msg.data)
    step = msg.point_step
    out = b"".join(data[r * width * step:(r + 1) * width * step] + b"\xff" * pad
                   for r in range(rows))
    msg.height, msg.width, msg.row_step, msg.data = rows, width, width * step + pad, out
    return msg


def test_every_cloud_layout_reaches_the_policy(ros, model):
    rig = Rig(ros, model)
    rig.send_goal()
    rng = np.random.default_rng(3)
    cases = [
        ("xyz", False, 0), ("livox", False, 0), ("fastlio", False, 0),
        ("livox", True, 0), ("fastlio", True, 0), ("xyz", False, 7),
    ]
    perception = rig.nav.core.pcfg
    for i, (layout, bigendian, pad) in enumerate(cases):
        points = (rng.uniform(-4, 4, (1000, 3)) * [1, 1, 0.4]).astype(np.float32)
        with_nan = points.copy()
        with_nan[::50] = np.nan  # NaN and inf points are dropped on the way in
        with_nan[1::97, 1] = np.inf
        finite = np.isfinite(with_nan).all(1)
        expected = reference_depth(with_nan[finite], perception)
        extra = {"intensity": np.full(1000, 7.0)} if layout != "xyz" else None
        msg = make_cloud(with_nan, rig.header("body"), layout, extra, bigendian)
        if pad:
            msg = padded_rows(msg, rows=10, pad=pad)
        rig.depth.clear()

        def arrived(expected: np.ndarray = expected) -> bool:
            return bool(rig.depth) and np.allclose(
                np.frombuffer(bytes(rig.depth[-1].data), np.float32).reshape(expected.shape),
                expected, atol=1e-5)

        rig.cloud_pub.publish(msg)
        assert ros.spin_until(arrived, 10.0), f"case {i} {layout} bigendian={bigendian}"
        # The tick that gridded this cloud navigated on it (judged by that tick's own status:
        # on a loaded machine a later tick may already see stale odometry).
        stamp = rig.depth[-1].header.stamp
        assert ros.spin_until(lambda stamp=stamp: rig.state_at(stamp) is not None)
        assert rig.state_at(stamp) == "navigating"
        assert rig.cmds[-1].header.frame_id == "camera_init"
    assert rig.bins and rig.bins[-1].markers[1].points, "salient bins carry their sampled points"


def test_stale_cloud_and_odometry_stop_the_vehicle(ros, model):
    rig = Rig(ros, model)
    rig.send_goal()
    points = np.random.default_rng(0).uniform(-4, 4, (500, 3)).astype(np.float32)

    def send_cloud() -> None:
        rig.cloud_pub.publish(make_cloud(points, rig.header("body")))

    timer = rig.node.create_timer(0.05, send_cloud)
    assert rig.wait_state("navigating")
    assert any(abs(c.twist.linear.x) + abs(c.twist.linear.y) > 0 for c in rig.cmds[-3:])
    timer.cancel()
    assert rig.wait_state("stale_cloud", 5.0)
    status = rig.status[-1]
    period, stale = 1.0 / 20.0, 0.3
    # The first tick past stale_timeout already held still (ticks are one period apart; the
    # exact one-tick bound is checked with a fake clock in test_navigator_core.py, here a
    # loaded machine may delay a tick).
    assert float(status["cloud_age_s"]) <= stale + 2 * period
    first_stale = len(rig.status) - 1
    ros.spin_until(lambda: len(rig.status) > first_stale + 2)
    last = rig.cmds[-1].twist.linear
    assert (last.x, last.y, last.z) == (0.0, 0.0, 0.0)
    rig.feeding = False
    assert rig.wait_state("stale_odometry", 5.0)
    assert rig.cmds[-1].twist.linear.x == 0.0


def test_waypoints_path_and_zero_without_goal(ros, model):
    rig = Rig(ros, model)
    assert rig.state() in ("no_goal", "no_odometry")
    assert all(c.twist.linear.x == 0.0 for c in rig.cmds)
    path = Path(header=rig.header())
    for x in (2.0, 4.0, 6.0):
        pose = PoseStamped(header=path.header)
        pose.pose.position.x, pose.pose.position.z = x, 1.5
        path.poses.append(pose)
    rig.path_pub.publish(path)
    assert ros.spin_until(lambda: rig.status[-1]["targets"] == "3")
    rig.position = (1.8, 0.0, 1.5)  # inside the 0.5 m switch radius of the first waypoint
    assert ros.spin_until(lambda: rig.status[-1]["active_target"] == "1")
    rig.position = (3.7, 0.0, 1.5)
    assert ros.spin_until(lambda: rig.status[-1]["active_target"] == "2")


def test_lock_step_navigator_commands_only_once_it_can_navigate(ros, model):
    """tick_source odom (a lock-step simulator): before its first command, a tick without goal
    or cloud sends none (the simulator waits and offers the tick again) instead of a zero one
    that it would fly; the same cloud stamp offered again is not a second scan; afterwards a
    hold is a zero command as usual."""
    rig = Rig(ros, model, tick_source="odom")
    assert ros.spin_until(lambda: sum(s["state"] == "no_goal" for s in rig.status) >= 3)
    rig.send_goal()
    assert ros.spin_until(lambda: sum(s["state"] == "no_cloud" for s in rig.status) >= 3)
    assert not rig.cmds
    points = np.random.default_rng(1).uniform(-4, 4, (500, 3)).astype(np.float32)
    cloud = make_cloud(points, rig.header("body"))
    rig.cloud_pub.publish(cloud)
    assert ros.spin_until(lambda: bool(rig.cmds))
    stamp = rig.cmds[0].header.stamp
    assert ros.spin_until(lambda: rig.state_at(stamp) is not None)
    assert rig.state_at(stamp) == "navigating"
    head = int(rig.nav.core.history.head[0])
    rig.cloud_pub.publish(cloud)  # offered again
    n = len(rig.status)
    assert ros.spin_until(lambda: len(rig.status) > n + 2)
    assert int(rig.nav.core.history.head[0]) == head
    # Once commanding, a hold is a zero command again: a cancelled goal stops the vehicle.
    rig.path_pub.publish(Path(header=rig.header()))
    assert ros.spin_until(lambda: rig.cmds[-1].twist.linear.x == 0.0 and any(
        rig.state_at(c.header.stamp) == "no_goal" for c in rig.cmds[-3:]))


def test_lock_step_command_is_never_older_than_its_odometry(ros, model):
    """A lock-step simulator waits for the command of its tick: stamped with the odometry's
    time when that is ahead of the node's clock (its /clock can lag)."""
    rig = Rig(ros, model, tick_source="odom")
    rig.send_goal()
    points = np.random.default_rng(2).uniform(-4, 4, (500, 3)).astype(np.float32)
    rig.cloud_pub.publish(make_cloud(points, rig.header("body")))
    assert ros.spin_until(lambda: bool(rig.cmds))
    rig.feeding = False
    ahead = rig.header()
    ahead.stamp.sec += 50
    msg = Odometry(header=ahead, child_frame_id="body")
    msg.pose.pose.position.x, msg.pose.pose.position.y, msg.pose.pose.position.z = POSITION
    msg.pose.pose.orientation.w = 1.0
    rig.odom_pub.publish(msg)
    due = ahead.stamp.sec + ahead.stamp.nanosec * 1e-9  # the node keeps stamps as float s
    assert ros.spin_until(lambda: any(
        abs(c.header.stamp.sec + c.header.stamp.nanosec * 1e-9 - due) < 1e-6 for c in rig.cmds))


def test_bad_input_never_stops_the_node(ros, model):
    # A generous stale_timeout: what is judged here is the bad input, not a loaded machine's
    # odometry timer (staleness has its own test above).
    rig = Rig(ros, model, stale_timeout=2.0)
    rig.send_goal()
    no_z = PointCloud2(header=rig.header("body"), height=1, width=1, point_step=8, row_step=8,
                       fields=[PointField(name="x", offset=0, datatype=7, count=1),
                               PointField(name="y", offset=4, datatype=7, count=1)],
                       data=bytes(8))
    short = make_cloud(np.zeros((10, 3), np.float32), rig.header("body"))
    short.data = bytes(short.data)[:40]
    empty = make_cloud(np.zeros((0, 3), np.float32), rig.header("body"))
    unknown = make_cloud(np.ones((5, 3), np.float32), rig.header("map"))
    for msg in (no_z, short, empty, unknown):
        rig.cloud_pub.publish(msg)
    bad = Odometry(header=rig.header())
    bad.pose.pose.position.x = math.nan
    rig.odom_pub.publish(bad)
    wrong = PoseStamped(header=rig.header("map"))
    rig.goal_pub.publish(wrong)
    before = len(rig.cmds)
    assert ros.spin_until(lambda: len(rig.cmds) > before + 5)
    assert rig.state() in ("no_cloud", "navigating")  # the empty cloud is a valid (empty) scan


def test_parameters_from_yaml(ros, model, tmp_path):
    shipped = yaml.safe_load((REPO / "config" / "navigator.yaml").read_text())
    assert shipped["navigator"]["ros__parameters"] == to_dict(NavigatorConfig())
    params = dict(shipped["navigator"]["ros__parameters"])
    params.update(model=model, rate_hz=10.0, stale_timeout=0.5, goal_tolerance=1.0,
                  lidar_extrinsic=[0.1, 0.0, -0.05, 0.0, 0.0, 3.14159])
    path = tmp_path / "nav.yaml"
    path.write_text(yaml.safe_dump({"navigator": {"ros__parameters": params}}))
    args = ["--ros-args", "--params-file", str(path)]
    node = ros.add(NavigatorNode(context=ros.context, cli_args=args))
    assert node.cfg.rate_hz == 10.0 and node.cfg.stale_timeout == 0.5
    assert node.cfg.lidar_extrinsic == (0.1, 0.0, -0.05, 0.0, 0.0, 3.14159)
    assert node.cfg.period == 0.1
    described = node.describe_parameters(["model", "speed_cap", "lidar_extrinsic"])
    assert all(d.description and d.read_only for d in described)


def test_a_speed_cap_above_the_models_v_max_is_a_clear_start_up_error(ros, model):
    from rclpy.parameter import Parameter

    with pytest.raises(ModelMismatchError, match=r"speed_cap=4\.5 exceeds the model's max_speed"):
        NavigatorNode(context=ros.context, parameter_overrides=[
            Parameter("model", value=model), Parameter("speed_cap", value=4.5)])


@pytest.mark.parametrize("shield", [True, False])
def test_the_shield_parameter_and_its_status(ros, model, shield):
    """A policy asking for full speed at a wall 0.45 m ahead: with ``shield`` on (the default)
    cmd_vel is slower than the policy's command and ``~/status`` says the shield acted, with
    the policy's command beside it; off, cmd_vel is exactly the policy's command."""
    rig = Rig(ros, model, shield=shield)
    core = rig.nav.core
    trained = core.policy
    core.policy = type("Fixed", (), {"perception": trained.perception, "path": trained.path,
                                     "act": lambda self, obs: torch.tensor([[1.0, 0.0, 0.0]])})()
    shield_status: list[DiagnosticStatus] = []
    rig.node.create_subscription(
        DiagnosticArray, "navigator/status",
        lambda msg: shield_status.extend(s for s in msg.status if s.name.endswith("shield")), 10)
    rig.send_goal()
    g = np.arange(-1.5, 1.5, 0.05)
    y, z = np.meshgrid(g, g)
    wall = np.stack((np.full(y.size, 0.45), y.ravel(), z.ravel()), 1).astype(np.float32)
    rig.cmds.clear()

    def commanded() -> bool:
        rig.cloud_pub.publish(make_cloud(wall, rig.header("body")))
        return any(rig.state_at(c.header.stamp) == "navigating" for c in rig.cmds)

    assert ros.spin_until(commanded, 10.0)
    cmd = next(c for c in rig.cmds if rig.state_at(c.header.stamp) == "navigating").twist.linear
    assert ros.spin_until(lambda: bool(shield_status))

    def acted() -> dict[str, str] | None:  # the first status of a tick the shield changed
        return next(({kv.key: kv.value for kv in s.values} for s in shield_status
                     if any(kv.key == "intervened" and kv.value == "true" for kv in s.values)),
                    None)

    if shield:
        assert cmd.x < 3.0 - 0.5
        assert ros.spin_until(lambda: acted() is not None)
        values = acted()
        assert values["policy_velocity"].startswith("3.000") and int(values["interventions"]) > 0
    else:
        assert (cmd.x, cmd.y, cmd.z) == (3.0, 0.0, 0.0)
        assert shield_status[-1].message == "off" and acted() is None
