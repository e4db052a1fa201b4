"""Conformance of the MAVLink bridge to a MODEL of PX4 (test/fake_px4.py), over loopback UDP.

These tests are not PX4-verified: the fake encodes only the PX4 rules of docs/mavlink_bridge.md
(setpoint target and frame checks, OFFBOARD refused before about 1 s of stream,
COM_OF_LOSS_T = 1 s, arming only on command). Running against PX4 SITL is described there.
Everything binds 127.0.0.1 on ephemeral ports; waits are polling loops with deadlines, and the
ROS test waits for matching, never a fixed sleep.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import os
import select
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from fake_px4 import FakePx4, UdpRelay

from dnav_ros.dds import isolate_dds
from dnav_ros.mavlink import frames
from dnav_ros.mavlink.config import BridgeConfig
from dnav_ros.mavlink.frames import VelocityCommand
from dnav_ros.mavlink.link import MavlinkLink, mavutil
from dnav_ros.mavlink.watchdog import OdomSample

CMD = VelocityCommand(1.0, 2.0, 0.5, 0.3)  # ENU: east 1, north 2, up 0.5, yaw left 0.3
SET_MODE, ARM = frames.MAV_CMD_DO_SET_MODE, frames.MAV_CMD_COMPONENT_ARM_DISARM


def wait_until(pred: Callable[[], Any], timeout: float, what: str, poll: float = 0.01) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := pred():
            return value
        time.sleep(poll)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


class Navigator:
    """Stands in for the navigator: cmd_vel and odometry into the link at 20 Hz."""

    def __init__(self, link: MavlinkLink, cmd: VelocityCommand = CMD) -> None:
        self.link, self.cmd = link, cmd
        self.lock = threading.Lock()
        self.commanding = True
        self.last_cmd_t = -math.inf
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            with self.lock:
                if self.commanding:
                    self.last_cmd_t = time.monotonic()  # taken before: delays measure long
                    self.link.submit_command(self.cmd)
            self.link.submit_odometry(OdomSample(0.0, 0.0, 2.0, 0.0))

    def stall(self) -> float:
        """Stop commanding; returns when the last command went in."""
        with self.lock:
            self.commanding = False
            return self.last_cmd_t

    def resume(self) -> None:
        with self.lock:
            self.commanding = True

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)


@contextlib.contextmanager
def bridge(fake: dict[str, Any] | None = None, relay: bool = False, navigate: bool = True,
           **cfg: Any) -> Iterator[tuple[MavlinkLink, FakePx4, Navigator | None, UdpRelay | None]]:
    """A bridge on udpin:127.0.0.1:<ephemeral>, a fake PX4 (optionally behind a relay)."""
    link = MavlinkLink(BridgeConfig(connection="udpin:127.0.0.1:0", **cfg))
    link.start()
    assert link.local_address is not None
    relay_ = UdpRelay(link.local_address).start() if relay else None
    px4 = FakePx4(relay_.address if relay_ else link.local_address, **(fake or {})).start()
    nav = Navigator(link) if navigate else None
    try:
        yield link, px4, nav, relay_
    finally:
        if nav:
            nav.stop()
        px4.stop()
        if relay_:
            relay_.stop()
        link.stop()
        assert not px4.dropped, f"the fake PX4 dropped setpoints: {px4.dropped[:5]}"


def engaged(link: MavlinkLink) -> bool:
    return link.state()["bridge"] == "engaged"


def test_serial_device_errors_surface_at_start() -> None:
    """A bad device (or pyserial missing) fails loudly at start, not silently in the thread."""
    link = MavlinkLink(BridgeConfig(connection="/dev/ttyDNAV_DOES_NOT_EXIST"))
    with pytest.raises((RuntimeError, OSError)):
        link.start()


def test_link_thread_survives_an_io_error() -> None:
    with bridge() as (link, px4, _, _):
        wait_until(lambda: len(px4.setpoints) >= 5, 3.0, "stream")
        conn = link._conn

        def broken() -> None:
            conn.recv_msg = original  # fail once, as an unplugged device would
            raise OSError(5, "Input/output error")

        original, conn.recv_msg = conn.recv_msg, broken
        wait_until(lambda: link.state()["link_errors"] == 1, 2.0, "the error reported")
        assert "Input/output error" in link.state()["link_error"]
        sent = link.state()["setpoints_sent"]
        wait_until(lambda: link.state()["setpoints_sent"] > sent + 10, 3.0, "streaming again")
        assert link._conn is not conn  # reopened


def test_the_fake_encodes_the_px4_rules() -> None:
    """Check the model itself with a bare pymavlink client before trusting it."""
    client = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=191)
    px4 = FakePx4(client.port.getsockname(), armed=False).start()
    try:
        hb = client.recv_match(type="HEARTBEAT", blocking=True, timeout=3.0)
        assert hb.autopilot == frames.MAV_AUTOPILOT_PX4
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
        assert hb.base_mode & frames.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & frames.MAV_MODE_FLAG_SAFETY_ARMED
        assert frames.Px4Mode.decode(hb.custom_mode) == frames.POSCTL

        def set_mode(mode: frames.Px4Mode) -> int:
            params = (*frames.set_mode_params(mode), 0, 0, 0, 0)
            client.mav.command_long_send(1, 1, SET_MODE, 0, *params)
            return client.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0).result

        def setpoint(frame: int = frames.MAV_FRAME_LOCAL_NED, target: int = 1) -> None:
            client.mav.set_position_target_local_ned_send(
                0, target, 1, frame, 1479, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0)

        assert set_mode(frames.OFFBOARD) == frames.MAV_RESULT_TEMPORARILY_REJECTED  # no stream
        setpoint(frame=4)  # MAV_FRAME_LOCAL_ENU: dropped
        setpoint(target=2)  # another system: dropped
        wait_until(lambda: len(px4.dropped) == 2, 2.0, "two dropped setpoints")
        assert [why for _, why in px4.dropped] == ["frame", "target"]
        px4.dropped.clear()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.6:
            setpoint()
            time.sleep(0.05)
        assert set_mode(frames.OFFBOARD) == frames.MAV_RESULT_TEMPORARILY_REJECTED  # < 1 s
        while time.monotonic() - t0 < 1.2:
            setpoint()
            time.sleep(0.05)
        assert set_mode(frames.OFFBOARD) == frames.MAV_RESULT_ACCEPTED
        t_last = time.monotonic()
        setpoint()
        wait_until(lambda: px4.mode == frames.HOLD, 3.0, "offboard-loss failsafe")
        t_loss, name, cause = px4.mode_log[-1]
        assert (name, cause) == ("AUTO.LOITER", "offboard_loss") and t_loss - t_last >= 1.0
        assert not px4.armed
        client.mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert client.recv_match(type="COMMAND_ACK", blocking=True, timeout=2.0).result == 0
        assert px4.armed
    finally:
        px4.stop()
        client.close()


def test_stream_identity_and_conversion() -> None:
    """>= 15 Hz on average, no gap > 0.5 s, our ids (adopting the vehicle's system id), the
    ENU -> NED conversion and mask on every setpoint, heartbeats at 1 Hz; nothing commanded."""
    with bridge(fake={"system_id": 42}) as (link, px4, nav, _):
        wait_until(lambda: len(px4.setpoints) >= 60, 6.0, "60 setpoints")
        assert not link.submit_command(VelocityCommand(math.nan, 0.0, 0.0, 0.0))
        nav.cmd = VelocityCommand(10.0, 0.0, 0.0, 0.0, body=True)  # clamped, body frame
        wait_until(lambda: sum(s.frame == frames.MAV_FRAME_BODY_NED for s in px4.setpoints) >= 5,
                   2.0, "body-frame setpoints")
        sps = list(px4.setpoints)
        hbs = list(px4.companion_heartbeats)
        state = link.state()
    times = [s.t for s in sps]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert (len(sps) - 1) / (times[-1] - times[0]) >= 15.0 and max(gaps) <= 0.5
    assert statistics.median(gaps) == pytest.approx(0.05, abs=0.01)
    assert all(s.source == (42, 191) and s.mavlink2 and s.type_mask == 1479 for s in sps)
    assert all(all(math.isfinite(v) for v in (s.vx, s.vy, s.vz, s.yaw_rate)) for s in sps)
    world = [s for s in sps if s.frame == frames.MAV_FRAME_LOCAL_NED and s.vx != 0.0]
    assert world, "no world-frame command on the wire"
    assert all((s.vx, s.vy, s.vz) == (2.0, 1.0, -0.5) for s in world)
    assert all(s.yaw_rate == pytest.approx(-0.3) for s in world)
    body = [s for s in sps if s.frame == frames.MAV_FRAME_BODY_NED]
    assert body and all((s.vx, s.vy, s.vz, s.yaw_rate) == (3.0, 0.0, 0.0, 0.0) for s in body)
    assert len(hbs) >= 2 and all(h.source == (42, 191) and h.type == 18 and h.autopilot == 8
                                 and h.mavlink2 for h in hbs)
    hb_gaps = [b.t - a.t for a, b in itertools.pairwise(hbs)]
    assert all(0.9 <= g <= 1.1 for g in hb_gaps)
    assert px4.commands == []  # request_offboard and allow_arm default to false
    assert state["vehicle_system_id"] == 42 and state["rejected_commands"] == 1
    assert state["link"] == "ok" and state["bridge"] == "standby" and state["link_thread_alive"]


def test_only_the_px4_flight_controller_is_adopted() -> None:
    """A gimbal (PX4 autopilot field, component 154) and a ground station speak first."""
    link = MavlinkLink(BridgeConfig(connection="udpin:127.0.0.1:0"))
    link.start()
    px4 = FakePx4(link.local_address)
    try:
        px4.conn.mav.srcComponent = 154
        px4.conn.mav.heartbeat_send(26, frames.MAV_AUTOPILOT_PX4, 0, 0, 4)  # MAV_TYPE_GIMBAL
        px4.conn.mav.srcComponent = 190
        px4.conn.mav.heartbeat_send(6, frames.MAV_AUTOPILOT_INVALID, 0, 0, 4)  # MAV_TYPE_GCS
        wait_until(lambda: link.state()["ignored_heartbeats"] == 2, 2.0, "both ignored")
        assert link.state()["link"] == "waiting"
        px4.conn.mav.srcComponent = 1
        px4.start()
        wait_until(lambda: len(px4.setpoints) >= 5, 3.0, "stream to the autopilot")
        assert not px4.dropped and link.state()["vehicle_system_id"] == 1
    finally:
        px4.stop()
        link.stop()


def test_offboard_only_after_stream_and_arming_by_pilot_no_arm_sent() -> None:
    with bridge(fake={"armed": False}, request_offboard=True) as (link, px4, _, _):
        wait_until(lambda: len(px4.setpoints) >= 40, 5.0, "2 s of stream")
        assert px4.commands == [] and "vehicle disarmed" in " ".join(link.state()["waiting_for"])
        px4.set_armed(True)  # the pilot arms
        wait_until(lambda: engaged(link), 4.0, "engaged")
        (req,) = px4.commands_of(SET_MODE)
        assert req.params[:3] == (1.0, 6.0, 0.0) and req.result == frames.MAV_RESULT_ACCEPTED
        assert req.source == (1, 191) and req.t - px4.setpoints[0].t >= 1.0
        assert px4.commands_of(ARM) == []


def test_temporary_rejection_is_retried() -> None:
    with bridge(fake={"offboard_min_stream_s": 1.6}, request_offboard=True) as (link, px4, _, _):
        wait_until(lambda: engaged(link), 6.0, "engaged")
        results = [c.result for c in px4.commands_of(SET_MODE)]
    assert results[0] == frames.MAV_RESULT_TEMPORARILY_REJECTED and results[-1] == 0
    assert 2 <= len(results) <= 4


def test_denied_offboard_is_reported_and_not_retried() -> None:
    with bridge(fake={"deny_offboard": True}, request_offboard=True) as (link, px4, _, _):
        wait_until(lambda: link.state()["bridge"] == "disengaged_latched", 4.0, "latch")
        state = link.state()
        assert "DENIED" in state["latch_reason"] and state["mode_rejections"] == 1
        wait_until(lambda: len(px4.setpoints) >= 60, 3.0, "1 s more of stream")
        assert len(px4.commands_of(SET_MODE)) == 1 and px4.commands_of(ARM) == []
        assert link.state()["output"] == "zero"


def test_allow_arm_arms_after_offboard_without_force() -> None:
    with bridge(fake={"armed": False}, request_offboard=True, allow_arm=True) as (_link, px4, _, _):
        wait_until(lambda: px4.armed, 5.0, "armed by the bridge")
        (arm,) = px4.commands_of(ARM)
        assert arm.params[0] == 1.0 and arm.params[1] != 21196.0
        assert px4.mode == frames.OFFBOARD and arm.t > px4.commands_of(SET_MODE)[0].t


def engaged_once_before(px4: FakePx4, t: float) -> None:
    """OFFBOARD was requested only before ``t``, and engaging took one accepted request (after
    temporary rejections only: PX4 refuses a stream that is still too young, which a loaded
    machine can make the first one)."""
    offboard = px4.commands_of(SET_MODE, frames.PX4_MAIN_OFFBOARD)
    assert offboard and all(c.t < t for c in offboard), "OFFBOARD requested again"
    results = [c.result for c in offboard]
    assert results[-1] == frames.MAV_RESULT_ACCEPTED
    assert set(results[:-1]) <= {frames.MAV_RESULT_TEMPORARILY_REJECTED}


def test_stalled_navigator_zero_velocity_then_hold() -> None:
    with bridge(request_offboard=True) as (link, px4, nav, _):
        wait_until(lambda: engaged(link), 4.0, "engaged")
        t_stall = nav.stall()
        wait_until(lambda: px4.mode == frames.HOLD, 2.0, "Hold")
        (hold,) = px4.commands_of(SET_MODE, frames.PX4_MAIN_AUTO)
        after = [s for s in px4.setpoints if s.t > t_stall]
        t_zero = next(s.t for s in after if (s.vx, s.vy, s.vz, s.yaw_rate) == (0, 0, 0, 0))
        assert t_zero - t_stall <= 0.3, "zero velocity too late"
        assert 1.0 <= hold.t - t_stall <= 1.2, "Hold request outside [1.0, 1.2] s"
        assert hold.params[:3] == (1.0, 4.0, 3.0) and hold.result == 0
        assert link.state()["bridge"] == "hold_requested"
        n = len(px4.setpoints)
        nav.resume()  # the navigator comes back: latched, so no OFFBOARD, zero on the wire
        wait_until(lambda: len(px4.setpoints) >= n + 40, 3.0, "2 s more stream")
        engaged_once_before(px4, t_stall)
        assert px4.setpoints[-1].vx == 0.0
        ok, message = link.engage()
        assert ok, message
        wait_until(lambda: engaged(link), 4.0, "engaged again after ~/engage")
        assert px4.commands_of(ARM) == []


def test_link_cut_is_reported_and_recovered_without_reengaging() -> None:
    with bridge(relay=True, request_offboard=True) as (link, px4, _, relay):
        wait_until(lambda: engaged(link), 4.0, "engaged")
        relay.cut = True
        t_cut = time.monotonic()
        wait_until(lambda: link.state()["link"] == "lost", 5.0, "link lost")
        assert time.monotonic() - t_cut >= 3.0 - 1.0  # the last heartbeat may predate the cut
        assert px4.mode == frames.HOLD and px4.mode_log[-1][2] == "offboard_loss"
        n = len(px4.setpoints)
        relay.cut = False
        wait_until(lambda: link.state()["link"] == "ok", 3.0, "link recovered")
        wait_until(lambda: len(px4.setpoints) >= n + 20, 3.0, "stream resumed")
        state = link.state()
        assert state["bridge"] == "disengaged_latched" and "AUTO.LOITER" in state["latch_reason"]
        engaged_once_before(px4, t_cut)
        assert px4.mode == frames.HOLD


def test_pilot_takeover_is_never_overridden() -> None:
    with bridge(request_offboard=True) as (link, px4, _, _):
        wait_until(lambda: engaged(link), 4.0, "engaged")
        px4.pilot_set_mode(frames.POSCTL)
        t_takeover = time.monotonic()
        wait_until(lambda: link.state()["bridge"] == "disengaged_latched", 2.0, "latched")
        assert "POSCTL" in link.state()["latch_reason"]
        wait_until(lambda: time.monotonic() - t_takeover > 2.0, 3.0, "2 s of navigating")
        assert [c for c in px4.commands if c.t > t_takeover] == []  # no OFFBOARD, no Hold
        assert px4.mode == frames.POSCTL and px4.setpoints[-1].vx == 0.0
        assert link.engage()[0]  # only an explicit engage asks again
        wait_until(lambda: engaged(link), 4.0, "re-engaged")
        assert len(px4.commands_of(SET_MODE, frames.PX4_MAIN_OFFBOARD)) == 2


def test_ros_node_end_to_end() -> None:
    """The rclpy node: parameters, cmd_vel/odom in, ~/state out, ~/engage, against the fake."""
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import qos_profile_sensor_data
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from dnav_ros.nodes.mavlink_bridge import MavlinkBridgeNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    overrides = [Parameter("connection", value="udpin:127.0.0.1:0"),
                 Parameter("request_offboard", value=True)]
    node = MavlinkBridgeNode(context=ctx, parameter_overrides=overrides)
    peer = rclpy.create_node("navigator_stub", context=ctx)
    px4 = FakePx4(node.link.local_address).start()
    states: list[dict[str, Any]] = []
    frame_id = ["odom"]

    def publish() -> None:
        msg = TwistStamped()
        msg.header.frame_id = frame_id[0]
        msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = CMD.vx, CMD.vy, CMD.vz
        msg.twist.angular.z = CMD.yaw_rate
        cmd_pub.publish(msg)
        odom = Odometry()
        odom.pose.pose.orientation.w = 1.0
        odom_pub.publish(odom)

    cmd_pub = peer.create_publisher(TwistStamped, "cmd_vel", 10)
    odom_pub = peer.create_publisher(Odometry, "odom", qos_profile_sensor_data)
    peer.create_subscription(String, "/mavlink_bridge/state",
                             lambda m: states.append(json.loads(m.data)), 10)
    engage = peer.create_client(Trigger, "/mavlink_bridge/engage")
    executor.add_node(node)
    executor.add_node(peer)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        descriptor = node.describe_parameter("max_horizontal_speed")
        assert descriptor.read_only and "norm" in descriptor.description
        assert node.cfg == BridgeConfig(connection="udpin:127.0.0.1:0", request_offboard=True)
        wait_until(lambda: cmd_pub.get_subscription_count() >= 1
                   and odom_pub.get_subscription_count() >= 1, 10.0, "cmd_vel/odom matched")
        assert engage.wait_for_service(timeout_sec=10.0)
        peer.create_timer(0.05, publish)
        wait_until(lambda: states and states[-1]["bridge"] == "engaged", 6.0, "engaged via ROS")
        last = px4.setpoints[-1]
        assert (last.frame, last.vx, last.vy, last.vz) == (frames.MAV_FRAME_LOCAL_NED, 2, 1, -0.5)
        frame_id[0] = "base_link"
        wait_until(lambda: px4.setpoints[-1].frame == frames.MAV_FRAME_BODY_NED, 2.0, "body")
        assert (px4.setpoints[-1].vx, px4.setpoints[-1].vy) == (1.0, -2.0)
        px4.pilot_set_mode(frames.POSCTL)
        wait_until(lambda: states[-1]["bridge"] == "disengaged_latched", 3.0, "latched via ROS")
        future = engage.call_async(Trigger.Request())
        wait_until(future.done, 5.0, "~/engage response")
        assert future.result().success, future.result().message
        wait_until(lambda: states[-1]["bridge"] == "engaged", 6.0, "re-engaged via ~/engage")
        assert px4.commands_of(ARM) == [] and not px4.dropped
    finally:
        executor.shutdown()
        spinner.join(timeout=2.0)
        px4.stop()
        node.destroy_node()
        peer.destroy_node()
        rclpy.shutdown(context=ctx)


def test_main_entry_point_with_params_file() -> None:
    """``main()`` as ``ros2 run`` starts it: the YAML loads as typed parameters; SIGINT exits 0."""
    cmd = [sys.executable, "-m", "dnav_ros.nodes.mavlink_bridge", "--ros-args",
           "--params-file", "config/mavlink_bridge.yaml", "-p", "connection:=udpin:127.0.0.1:0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=isolate_dds(dict(os.environ)))
    try:
        seen = []
        deadline = time.monotonic() + 15.0
        while not any("mavlink_bridge on udpin:127.0.0.1:0" in line for line in seen):
            assert time.monotonic() < deadline and proc.poll() is None, "".join(seen)
            if select.select([proc.stdout], [], [], 0.1)[0]:
                seen.append(proc.stdout.readline())
        assert "max_horizontal_speed=3.0" in seen[-1]
        proc.send_signal(signal.SIGINT)
        status = proc.wait(timeout=10.0)
        assert status == 0, proc.stdout.read()  # what the node printed while stopping
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
