"""A node always stops when asked: the navigator on sim time, a bag replayed onto it to its
end (so its /clock stops), then SIGTERM -- the way a user replaying a flight stops it, and the
way ``ros2 launch`` does before it escalates to SIGKILL."""

from __future__ import annotations

import subprocess
import time

from geometry_msgs.msg import TwistStamped
from ros_helpers import REPO, RosHarness, dnav_process, own_domain, stop_process

DOMAIN = own_domain(3)
BAG = REPO / "bags" / "medium_dynamic_flight"
STOPS = 4
EXIT_S = 2.0  # what a supervisor may expect of a node asked to stop


def test_a_replayed_navigator_stops_within_two_seconds_every_time() -> None:
    exits = []
    with RosHarness(domain_id=DOMAIN) as ros:
        node = ros.node("lifecycle_probe")
        commands: list[TwistStamped] = []
        sub = node.create_subscription(TwistStamped, "/cmd_vel", commands.append, 10)
        for _ in range(STOPS):
            nav = dnav_process(["run", "navigator", "--ros-args", "-p", "use_sim_time:=true"],
                               DOMAIN, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            try:
                assert ros.spin_until(lambda: sub.get_publisher_count() > 0, 60.0)
                commands.clear()
                player = dnav_process(["bag", "play", str(BAG), "--rate", "12", "--topics",
                                       "/cloud", "/odom", "/goal", "/clock",
                                       "--wait-subscribers", "30"], DOMAIN)
                assert ros.spin_until(lambda p=player: p.poll() is not None, 60.0)
                assert player.returncode == 0
                ros.spin_until(lambda: False, 0.3)  # the clock has stopped; the node idles
                assert commands, "the navigator commanded nothing during the replay"
                started = time.monotonic()
                nav.terminate()
                try:
                    nav.wait(EXIT_S)
                except subprocess.TimeoutExpired:
                    raise AssertionError(f"navigator still running {EXIT_S} s after SIGTERM"
                                         ) from None
                exits.append(time.monotonic() - started)
                assert nav.returncode == 0, nav.stderr.read().decode()
            finally:
                if nav.poll() is None:
                    stop_process(nav)
    assert len(exits) == STOPS and max(exits) < EXIT_S
