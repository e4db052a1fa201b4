"""``dnav run NODE``, ``dnav bag record|play|info``, ``dnav bench node``, ``dnav demo-flight``.

``dnav run`` is ``ros2 run dnav_ros NODE`` for installs without ros2cli (the PyPI wheels):
everything after the node name, ``--ros-args ...`` included, goes to the node unchanged.
"""

from __future__ import annotations

import argparse
import importlib
import json
from typing import NoReturn

from dnav_ros.cli import print_report

NODES = {
    "navigator": "dnav_ros.nodes.navigator",
    "sim_bridge": "dnav_ros.nodes.sim_bridge",
    "mavlink_bridge": "dnav_ros.nodes.mavlink_bridge",
}


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    r = sub.add_parser("run", help="run a ROS 2 node of this package (like `ros2 run dnav_ros`)")
    r.add_argument("node", choices=sorted(NODES))
    r.add_argument("ros_args", nargs=argparse.REMAINDER, help="e.g. --ros-args -p rate_hz:=20.0")
    r.set_defaults(func=_run)

    bag = sub.add_parser("bag", help="rosbag2 MCAP folders: record, play, info")
    bag_sub = bag.add_subparsers(dest="bag", required=True, metavar="ACTION")
    rec = bag_sub.add_parser("record", help="record topics into a new rosbag2 MCAP folder")
    rec.add_argument("topics", nargs="+", help="topic names (types are discovered)")
    rec.add_argument("-o", "--output", required=True, help="bag folder to create")
    rec.add_argument("--duration", type=float, default=0.0, help="s, 0: until Ctrl-C")
    rec.add_argument("--max-messages", type=int, default=0, help="stop after this many, 0: no")
    rec.add_argument("--discovery-timeout", type=float, default=10.0, help="s to find the topics")
    rec.set_defaults(func=_bag_record)
    play = bag_sub.add_parser("play", help="publish a bag's topics at their recorded timing")
    play.add_argument("bag", help="bag folder (or .mcap file)")
    play.add_argument("--rate", type=float, default=1.0, help="speed factor")
    play.add_argument("--loop", action="store_true", help="start again at the end")
    play.add_argument("--start-offset", type=float, default=0.0, help="s into the bag")
    play.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    play.add_argument("--topics", nargs="*", default=None, help="only these topics")
    play.add_argument("--wait-subscribers", type=float, default=0.0,
                      help="s to wait for subscribers on every topic before starting")
    play.add_argument("--subscribers", type=int, default=1, metavar="N",
                      help="how many subscribers per topic --wait-subscribers waits for")
    play.add_argument("--remap", "-m", nargs="+", default=[], metavar="FROM:=TO",
                      help="publish recorded topic FROM as TO (like ros2 bag play), e.g. "
                      "/Odometry:=/odom /livox/lidar:=/cloud")
    play.set_defaults(func=_bag_play)
    info = bag_sub.add_parser("info", help="topics, types, counts and duration of a bag")
    info.add_argument("bag")
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=_bag_info)

    b = bench_sub.add_parser(
        "node", help="navigator over DDS: cloud publish -> cmd_vel receipt latency and rate"
    )
    b.add_argument("--points", type=int, default=20000, help="points per cloud")
    b.add_argument("--seconds", type=float, default=15.0, help="measured duration")
    b.add_argument("--warmup", type=float, default=3.0, help="s of unmeasured clouds first")
    b.add_argument("--rate", type=float, default=20.0, help="Hz, cloud + odometry rate")
    b.add_argument("--model", default=None, help="model path or builtin:NAME")
    b.add_argument("--layout", default="livox", help="cloud layout: xyz, livox, fastlio")
    b.add_argument("--json", action="store_true", help="print one JSON line")
    b.set_defaults(func=_bench_node)

    d = sub.add_parser(
        "demo-flight",
        help="sim_bridge + navigator as two processes over DDS fly one episode; trajectory PNG",
    )
    d.add_argument("--scenario", default="medium_dynamic")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--model", default=None, help="model path or builtin:NAME")
    d.add_argument("--out", default="demo_flight.png", help="trajectory PNG to write")
    d.add_argument("--horizon", type=int, default=0, help="steps, 0: the scenario's")
    d.add_argument("--timeout", type=float, default=600.0, help="s of wall time at most")
    d.add_argument("--bag", default=None, help="also record the flight to this rosbag2 folder")
    d.add_argument("--real-time", action="store_true",
                   help="the simulator on the wall clock instead of lock-step with the navigator")
    d.add_argument("--layout", default="xyz", help="cloud layout: xyz, livox, fastlio")
    d.add_argument("--shield", action=argparse.BooleanOptionalAction, default=True,
                   help="the navigator's safety shield, set for the scenario's vehicle "
                   "(--no-shield: the pure policy)")
    d.set_defaults(func=_demo_flight)


def _run(args: argparse.Namespace) -> NoReturn:
    module = importlib.import_module(NODES[args.node])
    module.main(args.ros_args)  # ends the process (nodes/entry.py node_main)


def _bag_record(args: argparse.Namespace) -> int:
    from dnav_ros.nodes.bag import record

    summary = record(args.output, args.topics, args.duration, args.max_messages,
                     args.discovery_timeout)
    print(json.dumps(summary))
    return 0


def _bag_play(args: argparse.Namespace) -> int:
    from dnav_ros.nodes.bag import parse_remaps, play

    try:
        remap = parse_remaps(args.remap)
    except ValueError as exc:
        raise SystemExit(f"dnav bag play: {exc}") from None
    if args.subscribers < 1:
        raise SystemExit(f"dnav bag play: --subscribers {args.subscribers}: expected 1 or more")
    summary = play(args.bag, rate=args.rate, loop=args.loop, start_offset=args.start_offset,
                   clock=not args.no_clock, topics=args.topics,
                   wait_subscribers=args.wait_subscribers, remap=remap,
                   subscribers=args.subscribers)
    print(json.dumps(summary))
    return 0


def _bag_info(args: argparse.Namespace) -> int:
    from dnav_ros.nodes.bag import info

    summary = info(args.bag)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"bag:      {summary['path']}")
        print(f"duration: {summary['duration_s']:.3f} s, {summary['message_count']} messages")
        for t in summary["topics"]:
            print(f"  {t['name']:<32} {t['type']:<36} {t['count']:>7}")
    return 0


def _bench_node(args: argparse.Namespace) -> int:
    from dnav_ros.nodes.bench import bench_node

    result = bench_node(args.points, args.seconds, args.warmup, args.rate, args.model,
                        args.layout)
    print_report(result, args.json)
    return 0


def _demo_flight(args: argparse.Namespace) -> int:
    from dnav_ros.nodes.demo_flight import demo_flight

    result = demo_flight(args.scenario, args.seed, args.model, args.out, args.horizon,
                         args.timeout, args.bag, args.real_time, args.layout, args.shield)
    print(json.dumps(result))
    return 0 if result.get("outcome") else 1
