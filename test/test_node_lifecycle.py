"""A node always stops when asked: navigators on sim time, a bag replayed onto them to its end
(so its /clock stops), then SIGTERM -- the way a user replaying a FAST-LIO flight stops it (the
recorded topics remapped onto the driver's names, as such a bag carries them), and the way
``ros2 launch`` does before it escalates to SIGKILL.

The hang this guards against was a race that showed in about one stop in seven, so the test
stops many navigators: a few at a time, sharing one replay, to keep the suite's time down."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

from geometry_msgs.msg import TwistStamped
from ros_helpers import REPO, RosHarness, dnav_process, own_domain, stop_process

DOMAIN = own_domain(3)
BAG = REPO / "bags" / "medium_dynamic_flight"
ROUNDS = 3
AT_ONCE = 4  # navigators per replay: 12 stops in all
EXIT_S = 2.0  # what a supervisor may expect of a node asked to stop
# The bag's topics played under a FAST-LIO + Livox driver's names; the navigators remapped to
# them, as a user's command line would.
PLAY_REMAP = ["/cloud:=/livox/lidar", "/odom:=/Odometry"]
NODE_REMAP = ["-r", "cloud:=/livox/lidar", "-r", "odom:=/Odometry"]


def start_navigator(index: int, log: Path) -> subprocess.Popen:
    # stderr to a file, not a pipe: a pipe nobody reads during the replay fills up and blocks
    # the node in its next log line, and the stacks a hung node prints (SIGUSR1) would be lost.
    with log.open("wb") as stderr:
        return dnav_process(
            ["run", "navigator", "--ros-args", "-p", "use_sim_time:=true", *NODE_REMAP,
             "-r", f"__node:=navigator_{index}", "-r", f"cmd_vel:=/cmd_vel_{index}"],
            DOMAIN, stdout=subprocess.DEVNULL, stderr=stderr)


def test_replayed_navigators_stop_within_two_seconds_every_time(tmp_path: Path) -> None:
    exits: list[float] = []
    with RosHarness(domain_id=DOMAIN) as ros:
        node = ros.node("lifecycle_probe")
        commands: dict[int, list[TwistStamped]] = {i: [] for i in range(AT_ONCE)}
        subs = [node.create_subscription(TwistStamped, f"/cmd_vel_{i}", commands[i].append, 10)
                for i in range(AT_ONCE)]
        for round_ in range(ROUNDS):
            logs = [tmp_path / f"navigator_{round_}_{i}.log" for i in range(AT_ONCE)]
            navs: list[subprocess.Popen] = []
            try:
                navs.extend(start_navigator(i, log) for i, log in enumerate(logs))
                assert ros.spin_until(lambda: all(s.get_publisher_count() > 0 for s in subs),
                                      90.0), "a navigator did not come up"
                for received in commands.values():
                    received.clear()
                # The player waits for every navigator: the bag's one goal message comes first.
                player = dnav_process(["bag", "play", str(BAG), "--rate", "12", "--topics",
                                       "/cloud", "/odom", "/goal", "/clock", "--remap",
                                       *PLAY_REMAP, "--wait-subscribers", "30",
                                       "--subscribers", str(AT_ONCE)], DOMAIN)
                assert ros.spin_until(lambda p=player: p.poll() is not None, 60.0)
                assert player.returncode == 0
                ros.spin_until(lambda: False, 0.3)  # the clock has stopped; the nodes idle
                silent = [i for i, received in commands.items() if not received]
                assert not silent, f"navigators {silent} commanded nothing during the replay"
                started = time.monotonic()
                for nav in navs:
                    nav.terminate()
                for nav, log in zip(navs, logs, strict=True):
                    try:
                        nav.wait(max(0.0, started + EXIT_S - time.monotonic()))
                    except subprocess.TimeoutExpired:
                        raise AssertionError(f"{log.stem} still ran {EXIT_S} s after SIGTERM"
                                             ) from None
                    exits.append(time.monotonic() - started)
                    assert nav.returncode == 0, log.read_text()
            finally:
                for nav, log in zip(navs, logs, strict=False):
                    if nav.poll() is None:
                        try:
                            stop_process(nav)
                        finally:  # its log, with the stacks it printed if it hung
                            print(f"--- {log.name}\n{log.read_text()[-6000:]}")
    assert len(exits) == ROUNDS * AT_ONCE and max(exits) < EXIT_S
