"""sim_bridge + navigator as two processes in lock-step (a closed-loop flight to an episode
outcome, recorded), the recording replayed into a navigator (same cmd_vel), ``dnav bag play
--remap`` of it, and the bridge's parameters."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml
from geometry_msgs.msg import PoseStamped, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from ros_helpers import (  # noqa: F401 (one_torch_thread: autouse)
    DEEP_RELIABLE,
    DEEP_SENSOR,
    REPO,
    RosHarness,
    dnav_process,
    model_under_test,
    one_torch_thread,
    own_domain,
    stop_process,
)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from dnav_ros.config import to_dict
from dnav_ros.nodes.bag import BagPlayer, BagWriter, info, read_messages
from dnav_ros.nodes.msgs import stamp_seconds
from dnav_ros.nodes.navigator import NavigatorNode
from dnav_ros.nodes.sim_bridge import SimBridgeConfig, SimBridgeNode
from dnav_ros.perception import backends as perception_backends
from dnav_ros.perception import velocity_to_action

SCENARIO, SEED = "empty", 0  # no roof: the presets have none, and the model expects none
DOMAIN = own_domain(1)
# Long enough for a trained model to cross the 40 m arena at up to 3 m/s (~260 steps).
HORIZON = 400
# Lock-step ticks the DDS flight must match the in-process one for (36 with the model shipped
# before 2026-12-16: margin for a model whose first cell-edge float rounding comes sooner).
MATCHED_TICKS = 25
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
TIE_ORDER = {"/goal": 0, "/cloud": 1, "/odom": 2, "/cmd_vel": 3}
RECORDED = {"/cloud": PointCloud2, "/odom": Odometry, "/goal": PoseStamped,
            "/cmd_vel": TwistStamped}


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> str:
    """The one place the flown model is chosen (ros_helpers.SHIPPED_MODEL once it exists)."""
    return model_under_test(tmp_path_factory.mktemp("model"))


@pytest.fixture(scope="module")
def flight(model, tmp_path_factory):
    """One lock-step episode, recorded on the simulation's clock into a rosbag2 folder."""
    bag_dir = tmp_path_factory.mktemp("flight") / "flight"
    trajectory = bag_dir.parent / "trajectory.npz"
    writer = BagWriter(bag_dir)
    episodes: list[dict] = []
    procs: list = []
    try:
        with RosHarness(DOMAIN) as ros:
            node = ros.node("flight_recorder")
            subs = {}
            for topic, msg_type in RECORDED.items():
                writer.add_topic(topic, f"{msg_type.__module__.split('.')[0]}/msg/"
                                        f"{msg_type.__name__}")

                def record(msg, topic: str = topic) -> None:
                    # Log time = the sim-time stamp, ties in the simulator's order (cloud, odom,
                    # command): arrival order here says nothing about the navigator's.
                    ns = round(stamp_seconds(msg.header.stamp) * 1e9) + TIE_ORDER[topic]
                    writer.write(topic, msg, ns)

                # Deep queues: the lock-step flight runs faster than real time and this
                # recorder (Python, writing MCAP) must not drop what it lags behind on.
                qos = DEEP_SENSOR if topic in ("/cloud", "/odom") else (
                    LATCHED if topic == "/goal" else DEEP_RELIABLE)
                subs[topic] = node.create_subscription(msg_type, topic, record, qos)
            node.create_subscription(String, "/sim_bridge/episode",
                                     lambda m: episodes.append(json.loads(m.data)), LATCHED)
            # The recorder is up first; the bridge starts flying once the navigator is connected.
            # The pure policy (shield off): the flight is compared tick for tick with the
            # simulator's own closed loop of the same policy.
            nav = dnav_process(["run", "navigator", "--ros-args", "-p", f"model:={model}",
                                "-p", "use_sim_time:=true", "-p", "tick_source:=odom",
                                "-p", "shield:=false"], DOMAIN)
            procs.append(nav)
            # The bridge starts flying once the navigator listens; the recorder must already
            # hear the navigator's commands then (the lock-step flight outruns discovery).
            assert ros.spin_until(lambda: subs["/cmd_vel"].get_publisher_count() > 0, 60.0)
            bridge = dnav_process(["run", "sim_bridge", "--ros-args",
                                   "-p", f"scenario:={SCENARIO}", "-p", f"seed:={SEED}",
                                   "-p", f"horizon:={HORIZON}", "-p", "episodes:=1",
                                   "-p", "min_subscribers:=2",
                                   "-p", f"trajectory_out:={trajectory}"], DOMAIN)
            procs.insert(0, bridge)
            finished = ros.spin_until(
                lambda: bool(episodes) or bridge.poll() is not None or nav.poll() is not None,
                timeout=150.0)
            ros.spin_until(lambda: bool(episodes), timeout=3.0)
    finally:
        summary = writer.close()
        for proc in procs:
            stop_process(proc)
    assert finished and episodes, "the closed loop produced no episode outcome"
    return {"episode": episodes[0], "bag": bag_dir, "summary": summary, "model": model,
            "trajectory": trajectory, "scenario": SCENARIO}


def test_trajectory_file_describes_the_flown_episode(flight):
    """Start, goal and path of the episode that was flown (not of the next, auto-reset one)."""
    data = np.load(flight["trajectory"])
    path = data["trajectory"]
    assert len(path) >= flight["episode"]["steps"] - 1
    assert np.linalg.norm(path[0] - data["start"]) < 0.2
    goals = [deserialize_message(raw, PoseStamped).pose.position
             for _, _, raw, _ in read_messages(flight["bag"], ["/goal"])]
    assert goals, "no goal was recorded"
    np.testing.assert_allclose(data["goal"], [goals[0].x, goals[0].y, goals[0].z], atol=1e-4)


def test_lock_step_closed_loop_reaches_the_goal(flight):
    """The two-process flight of the shipped model reaches the goal of the easy preset."""
    ep = flight["episode"]
    assert ep["scenario"] == SCENARIO and ep["seed"] == SEED
    assert ep["outcome"] == "success", ep
    assert 1 <= ep["steps"] <= HORIZON and ep["min_distance_m"] > 0
    counts = flight["summary"]["topics"]
    # Lock-step: one command per odometry (simulated tick), clouds at the 10 Hz scan rate. The
    # bridge waited for the recorder, whose reverse discovery may still lag a few ticks.
    assert 0.95 * ep["steps"] <= counts["/odom"] <= ep["steps"] + 2
    assert abs(counts["/cmd_vel"] - counts["/odom"]) <= 3
    assert abs(counts["/cloud"] - counts["/odom"] / 2) <= 3


def test_lock_step_flight_is_the_simulators_own_closed_loop(flight):
    """The whole onboard path over DDS -- cloud encoding, frames, pose lookup, motion estimate,
    perception, policy, cmd_vel -- flies the episode the simulator flies with the same policy
    in-process, tick for tick, until float rounding (quaternion vs matrix attitude) first puts
    a point on the other side of a cell edge (empty seed 0, the model shipped before 2026-12-16:
    after 36 ticks)."""
    from dnav_ros.eval.evaluate import model_controller
    from dnav_ros.policy import load_policy
    from dnav_ros.sim.config import load_scenario
    from dnav_ros.sim.env import NavEnv

    flown = np.load(flight["trajectory"])["trajectory"][:, :3]
    policy = load_policy(flight["model"])
    controller = model_controller(policy.module)
    env = NavEnv(load_scenario(flight["scenario"]), policy.perception, batch_size=1, seed=SEED,
                 device="cpu", full_range_scans=True)
    obs = env.reset()
    own = [env.vehicle.position[0].numpy().copy()]
    with torch.inference_mode():
        for _ in range(MATCHED_TICKS - 1):
            obs = env.step(controller(obs)).obs
            own.append(env.vehicle.position[0].numpy().copy())
    assert len(flown) >= MATCHED_TICKS
    np.testing.assert_allclose(np.asarray(own), flown[:MATCHED_TICKS], atol=1e-4)


def test_bag_replay_into_navigator_reproduces_cmd_vel(flight):
    """The recorded inputs, played on their recorded clock into a fresh navigator (same model,
    ticking on odometry), give the recorded commands."""
    recorded = {}
    for _, _, data, _ in read_messages(flight["bag"], ["/cmd_vel"]):
        msg = deserialize_message(data, TwistStamped)
        recorded[round(stamp_seconds(msg.header.stamp), 4)] = _vel(msg)
    assert info(flight["bag"])["message_count"] == flight["summary"]["messages"]
    replayed: dict[float, np.ndarray] = {}
    n_compare = min(120, len(recorded))
    with RosHarness(DOMAIN) as ros:
        nav = ros.add(NavigatorNode(context=ros.context, parameter_overrides=[
            Parameter("model", value=flight["model"]), Parameter("use_sim_time", value=True),
            Parameter("tick_source", value="odom"), Parameter("shield", value=False)]))
        node = ros.node("replayer")
        node.create_subscription(
            TwistStamped, "/cmd_vel",
            lambda m: replayed.setdefault(round(stamp_seconds(m.header.stamp), 4), _vel(m)), 100)
        player = BagPlayer(node, flight["bag"], topics=["/cloud", "/odom", "/goal"])
        assert ros.spin_until(lambda: nav.cmd_pub.get_subscription_count() > 0 and all(
            p.get_subscription_count() for p in player.publishers.values()))
        # Message by message, each handled by the navigator before the next is sent (as in
        # lock-step), rather than on the wall clock: this test is about content, test_bag.py and
        # the replay-mode test below time the player.
        core = nav.core

        def consumed(topic: str, stamp: float) -> bool:
            """The navigator has handled this message (its callbacks ran)."""
            if topic == "/cloud":
                pending = core.pending is not None and abs(core.pending.stamp - stamp) < 1e-6
                return pending or (core.cloud_stamp is not None
                                   and abs(core.cloud_stamp - stamp) < 1e-6)
            if topic == "/odom":
                return abs(float(core.motion.stamp[0]) - stamp) < 1e-6 and nav.ticks > ticks
            return core.targets is not None

        while len(replayed) < n_compare and (due := player.due_at()) is not None:
            topic, _, _, log_ns = player.peek()
            ticks = nav.ticks
            player.publish_due(now=due)
            stamp = round((log_ns - TIE_ORDER[topic]) * 1e-9, 9)
            assert ros.spin_until(lambda t=topic, s=stamp: consumed(t, s), 5.0), (topic, stamp)
        ros.spin_until(lambda: len(replayed) >= n_compare, 5.0)
    common = sorted(set(recorded) & set(replayed))[:n_compare]
    assert len(common) >= 0.9 * n_compare, (len(common), n_compare)
    errors = np.array([np.abs(recorded[t] - replayed[t]).max() for t in common])
    assert np.median(errors) < 1e-4 and np.quantile(errors, 0.95) < 0.05, errors.max()


def _vel(msg: TwistStamped) -> np.ndarray:
    t = msg.twist.linear
    return np.array([t.x, t.y, t.z])


def test_bag_play_remaps_a_recorded_flight_with_its_clock(flight):
    """``dnav bag play --remap``: the recorded /odom arrives on /Odometry only (as a FAST-LIO
    bag's topics are played onto the navigator's), from the start offset on, with the recorded
    /clock running to the bag's end."""
    clocks: list[float] = []
    odoms: dict[str, list[float]] = {"/odom": [], "/Odometry": []}
    with RosHarness(DOMAIN) as ros:
        node = ros.node("replay_listener")
        node.create_subscription(Clock, "/clock",
                                 lambda m: clocks.append(stamp_seconds(m.clock)), 100)
        for topic, stamps in odoms.items():
            node.create_subscription(Odometry, topic,
                                     lambda m, s=stamps: s.append(stamp_seconds(m.header.stamp)),
                                     qos_profile_sensor_data)
        player = dnav_process(["bag", "play", str(flight["bag"]), "--rate", "20",
                               "--start-offset", "1.0", "--topics", "/odom", "/clock",
                               "--remap", "/odom:=/Odometry", "--wait-subscribers", "30"],
                              DOMAIN)
        assert ros.spin_until(lambda: player.poll() is not None, 60.0)
        assert player.returncode == 0
        summary = info(flight["bag"])
        end = (summary["start_ns"] * 1e-9) + summary["duration_s"]  # the last log time
        assert ros.spin_until(lambda: bool(clocks) and clocks[-1] >= end - 0.1, 5.0)
    assert odoms["/Odometry"] and not odoms["/odom"]
    assert min(odoms["/Odometry"]) >= 1.0 - 1e-6  # start offset honoured
    assert clocks == sorted(clocks) and min(clocks) >= 1.0 - 1e-6


def test_velocity_round_trips_through_the_action():
    psi0 = torch.tensor([0.3, -2.0])
    v = torch.tensor([[1.0, -2.0, 0.5], [0.0, 0.3, -0.2]])
    for backend in ("numba", "torch"):
        back = perception_backends.get(backend).action_to_velocity(
            velocity_to_action(v, psi0, 3.0), psi0, 3.0)
        torch.testing.assert_close(back, v)


def test_parameters_yaml_equals_defaults():
    shipped = yaml.safe_load((REPO / "config" / "sim_bridge.yaml").read_text())
    assert shipped["sim_bridge"]["ros__parameters"] == to_dict(SimBridgeConfig())
    with pytest.raises(ValueError, match="layout"):
        SimBridgeConfig(layout="velodyne")


def test_free_running_sim_publishes_fast_lio_conventions():
    """Not lock-step: the bridge flies on its own timer; clouds in the chosen layout in the body
    frame, odometry camera_init -> body with zero twist, a goal, ground truth, /clock."""
    got: dict[str, list] = {"cloud": [], "odom": [], "goal": [], "obstacles": [], "clock": []}
    with RosHarness(DOMAIN) as ros:
        ros.add(SimBridgeNode(context=ros.context, parameter_overrides=[
            Parameter("scenario", value="simple_dynamic"), Parameter("lock_step", value=False),
            Parameter("layout", value="livox"), Parameter("rate", value=4.0)]))
        node = ros.node("sim_listener")
        node.create_subscription(PointCloud2, "cloud", got["cloud"].append, qos_profile_sensor_data)
        node.create_subscription(Odometry, "odom", got["odom"].append, qos_profile_sensor_data)
        node.create_subscription(PoseStamped, "goal", got["goal"].append, LATCHED)
        node.create_subscription(MarkerArray, "sim_bridge/obstacles", got["obstacles"].append,
                                 LATCHED)
        node.create_subscription(Clock, "/clock", got["clock"].append, 10)
        assert ros.spin_until(lambda: all(len(v) >= 3 for k, v in got.items()
                                          if k not in ("goal", "obstacles"))
                              and got["goal"] and got["obstacles"], 30.0), {
            k: len(v) for k, v in got.items()}
    cloud, odom = got["cloud"][-1], got["odom"][-1]
    assert cloud.header.frame_id == "body" and cloud.point_step == 26 and cloud.width > 100
    assert (odom.header.frame_id, odom.child_frame_id) == ("camera_init", "body")
    t = odom.twist.twist
    assert (t.linear.x, t.linear.y, t.linear.z, t.angular.z) == (0.0, 0.0, 0.0, 0.0)
    assert got["goal"][-1].header.frame_id == "camera_init"
    kinds = {m.ns for m in got["obstacles"][-1].markers}
    assert {"boxes", "cylinders", "goal"} <= kinds
    clocks = [stamp_seconds(c.clock) for c in got["clock"]]
    assert clocks == sorted(clocks) and clocks[-1] > clocks[0]
