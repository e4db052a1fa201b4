"""rosbag2 folders with MCAP storage: record, play, info -- without rosbag2_py (not on PyPI).

A bag is a folder holding ``<name>_0.mcap`` and ``metadata.yaml``, as ``ros2 bag record -s mcap``
writes it, so ``ros2 bag info``/``play`` on a full ROS install and Foxglove Studio open it:
profile ``ros2``, schema encoding ``ros2msg`` (the .msg text with its dependencies, as rosbag2
writes it), message encoding ``cdr``. Messages are stored exactly as they came off the wire
(raw subscriptions) or as ``rclpy.serialization`` serialises them; playing publishes the bytes
unchanged, so nothing is decoded on the way through.
"""

from __future__ import annotations

import importlib
import json
import re
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import serialize_message

METADATA_VERSION = 8  # rosbag2 metadata format of Jazzy's default writer era; older ones load too
RECORD_DEPTH = 1000  # messages queued per recorded topic before the oldest is dropped
BUILTIN_TYPES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
}
SEPARATOR = "=" * 80


# ------------------------------------------------------------------------- message types
def share_dirs() -> list[Path]:
    import os

    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [Path(p) / "share" for p in [*prefixes, sys.prefix]]


def _interface_file(type_name: str, suffix: str) -> Path:
    pkg, _, name = type_name.split("/")
    for share in share_dirs():
        path = share / pkg / "msg" / f"{name}{suffix}"
        if path.exists():
            return path
    raise FileNotFoundError(f"no {name}{suffix} for {type_name} under {share_dirs()}")


def _full_name(field_type: str, package: str) -> str | None:
    base = re.sub(r"<=\d+$", "", re.sub(r"\[.*\]$", "", field_type))
    if base in BUILTIN_TYPES:
        return None
    if base == "Header":
        return "std_msgs/msg/Header"
    pkg, _, name = base.rpartition("/")
    return f"{pkg or package}/msg/{name}"


def message_definition(type_name: str) -> str:
    """The ros2msg schema text of ``pkg/msg/Type``: its .msg, then every type it uses, each
    after a separator line and ``MSG: pkg/Type`` (rosbag2's MCAP convention)."""
    order: list[str] = []
    texts: dict[str, str] = {}
    pending = [type_name]
    while pending:
        name = pending.pop(0)
        if name in texts:
            continue
        text = _interface_file(name, ".msg").read_text()
        texts[name] = text
        order.append(name)
        package = name.split("/")[0]
        for line in text.splitlines():
            line = line.split("#")[0].strip()
            if not line or "=" in line.split()[0]:
                continue
            parts = line.split()
            if len(parts) >= 2 and "=" not in parts[1]:
                dep = _full_name(parts[0], package)
                if dep is not None and dep not in texts:
                    pending.append(dep)
    out = texts[type_name].rstrip("\n")
    for name in order[1:]:
        pkg, _, short = name.split("/")
        out += f"\n{SEPARATOR}\nMSG: {pkg}/{short}\n{texts[name].rstrip(chr(10))}"
    return out + "\n"


def type_hash(type_name: str) -> str:
    """RIHS01 type description hash from the package's generated .json (empty if absent)."""
    try:
        data = json.loads(_interface_file(type_name, ".json").read_text())
    except FileNotFoundError:
        return ""
    return next((h["hash_string"] for h in data.get("type_hashes", [])
                 if h["type_name"] == type_name), "")


def message_class(type_name: str) -> type:
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


# --------------------------------------------------------------------------------- QoS
def qos_to_dict(qos: QoSProfile) -> dict[str, Any]:
    """The offered_qos_profiles entry rosbag2 writes (durations unset)."""
    unset = {"sec": 9223372036, "nsec": 854775807}
    return {
        "history": int(qos.history), "depth": qos.depth, "reliability": int(qos.reliability),
        "durability": int(qos.durability), "deadline": unset, "lifespan": unset,
        "liveliness": int(qos.liveliness), "liveliness_lease_duration": unset,
        "avoid_ros_namespace_conventions": False,
    }


def qos_from_dicts(profiles: list[dict[str, Any]], depth: int = 10) -> QoSProfile:
    """What to play (or record) a topic with: best effort only if a recorded publisher offered
    only that (reliable is what every subscriber accepts), transient-local only if all of them
    offered it (as ros2 bag play adapts)."""
    reliable = all(p.get("reliability") == 1 for p in profiles)
    latched = bool(profiles) and all(p.get("durability") == 1 for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


# ------------------------------------------------------------------------------ writing
@dataclass
class _Topic:
    name: str
    type: str
    channel: int
    qos: list[dict[str, Any]]
    count: int = 0


class BagWriter:
    """Writes one rosbag2 MCAP folder; ``close`` writes metadata.yaml."""

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        if self.folder.exists() and any(self.folder.iterdir()):
            raise FileExistsError(f"bag folder {self.folder} exists and is not empty")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.file = self.folder / f"{self.folder.name}_0.mcap"
        self._stream = open(self.file, "wb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._stream, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="dnav_ros bag")
        self._schemas: dict[str, int] = {}
        self.topics: dict[str, _Topic] = {}
        self.first_ns: int | None = None
        self.last_ns = 0

    def add_topic(self, name: str, type_name: str, qos: Sequence[QoSProfile | dict] = ()) -> None:
        if name in self.topics:
            return
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                type_name, "ros2msg", message_definition(type_name).encode()
            )
        profiles = [q if isinstance(q, dict) else qos_to_dict(q) for q in qos]
        channel = self._writer.register_channel(
            name, "cdr", self._schemas[type_name],
            {"offered_qos_profiles": yaml.safe_dump(profiles, sort_keys=False)},
        )
        self.topics[name] = _Topic(name, type_name, channel, profiles)

    def write_raw(self, topic: str, data: bytes, log_time_ns: int) -> None:
        t = self.topics[topic]
        self._writer.add_message(t.channel, log_time_ns, data, log_time_ns, t.count)
        t.count += 1
        self.first_ns = log_time_ns if self.first_ns is None else min(self.first_ns, log_time_ns)
        self.last_ns = max(self.last_ns, log_time_ns)

    def write(self, topic: str, msg: Any, log_time_ns: int) -> None:
        """A message object (type registered from the object when the topic is new)."""
        if topic not in self.topics:
            module = type(msg).__module__.split(".")
            self.add_topic(topic, f"{module[0]}/{module[1]}/{type(msg).__name__}")
        self.write_raw(topic, serialize_message(msg), log_time_ns)

    def close(self) -> dict[str, Any]:
        self._writer.finish()
        self._stream.close()
        start = self.first_ns or 0
        duration = self.last_ns - start if self.first_ns is not None else 0
        count = sum(t.count for t in self.topics.values())
        topics = [
            {
                "topic_metadata": {
                    "name": t.name, "type": t.type, "serialization_format": "cdr",
                    "offered_qos_profiles": yaml.safe_dump(t.qos, sort_keys=False),
                    "type_description_hash": type_hash(t.type),
                },
                "message_count": t.count,
            }
            for t in self.topics.values()
        ]
        info = {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": topics,
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file.name],
            "files": [{
                "path": self.file.name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": count,
            }],
            "custom_data": {},
            "ros_distro": "jazzy",
        }
        (self.folder / "metadata.yaml").write_text(
            yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)
        )
        return {"path": str(self.folder), "messages": count,
                "topics": {t.name: t.count for t in self.topics.values()},
                "duration_s": duration * 1e-9}


def record(
    output: str | Path,
    topics: Sequence[str],
    duration: float = 0.0,
    max_messages: int = 0,
    discovery_timeout: float = 10.0,
) -> dict[str, Any]:
    """Subscribe to ``topics`` (types and QoS discovered from their publishers) and write every
    message as received until ``duration`` s, ``max_messages`` or Ctrl-C."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from dnav_ros.dds import isolate_dds

    isolate_dds()
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    node = rclpy.create_node("dnav_bag_record", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    writer = BagWriter(output)
    try:
        names = [t if t.startswith("/") else f"/{t}" for t in topics]
        deadline = time.monotonic() + discovery_timeout
        found: dict[str, str] = {}
        while len(found) < len(names):
            found = {n: ts[0] for n, ts in node.get_topic_names_and_types() if n in names}
            if time.monotonic() > deadline:
                raise TimeoutError(f"topics not found: {sorted(set(names) - set(found))}")
            executor.spin_once(timeout_sec=0.05)
        total = [0]
        for name in names:
            offered = [i.qos_profile for i in node.get_publishers_info_by_topic(name)]
            writer.add_topic(name, found[name], offered)

            def on_message(data: bytes, name: str = name) -> None:
                writer.write_raw(name, data, time.time_ns())
                total[0] += 1

            # A deep queue: a recorder that falls behind for a moment (a lock-step simulator
            # runs faster than real time) must catch up, not drop messages.
            qos = qos_from_dicts(writer.topics[name].qos, depth=RECORD_DEPTH)
            node.create_subscription(message_class(found[name]), name, on_message, qos, raw=True)
        end = time.monotonic() + duration if duration > 0 else float("inf")
        try:
            while time.monotonic() < end and not (max_messages and total[0] >= max_messages):
                executor.spin_once(timeout_sec=0.05)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass  # Ctrl-C (rclpy turns SIGINT into a context shutdown): close the bag normally
    finally:
        summary = writer.close()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return summary


# ------------------------------------------------------------------------------ reading
def mcap_file(bag: str | Path) -> Path:
    path = Path(bag)
    if path.is_dir():
        meta = path / "metadata.yaml"
        if meta.exists():
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            return path / info["relative_file_paths"][0]
        files = sorted(path.glob("*.mcap"))
        if not files:
            raise FileNotFoundError(f"no .mcap file in {path}")
        return files[0]
    return path


def info(bag: str | Path) -> dict[str, Any]:
    path = mcap_file(bag)
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    if summary is None or summary.statistics is None:
        raise ValueError(f"{path}: MCAP file without a summary (not closed properly?)")
    stats = summary.statistics
    topics = [
        {"name": ch.topic, "type": summary.schemas[ch.schema_id].name,
         "count": stats.channel_message_counts.get(cid, 0)}
        for cid, ch in sorted(summary.channels.items())
    ]
    return {
        "path": str(bag), "file": path.name,
        "start_ns": stats.message_start_time,
        "duration_s": (stats.message_end_time - stats.message_start_time) * 1e-9,
        "message_count": stats.message_count, "topics": topics,
    }


def read_messages(bag: str | Path, topics: Sequence[str] | None = None
                  ) -> Iterator[tuple[str, str, bytes, int]]:
    """(topic, type, cdr bytes, log time ns) in log-time order."""
    with open(mcap_file(bag), "rb") as stream:
        for schema, channel, message in make_reader(stream).iter_messages(topics=topics):
            yield channel.topic, schema.name, message.data, message.log_time


def parse_remaps(pairs: Sequence[str]) -> dict[str, str]:
    """``FROM:=TO`` topic remappings (as ``ros2 bag play --remap`` takes them) -> a dict."""
    remap = {}
    for pair in pairs:
        source, sep, target = pair.partition(":=")
        if not sep or not source or not target:
            raise ValueError(f"remap {pair!r}: expected FROM:=TO, e.g. /Odometry:=/odom")
        remap[source] = target
    return remap


class BagPlayer:
    """Publishes a bag's messages at their recorded timing through ``node``; the caller calls
    :meth:`publish_due` often (a loop or a timer) with a monotonic clock. ``topics`` selects
    recorded topics; ``remap`` publishes a recorded topic under another name (a FAST-LIO bag's
    ``/Odometry`` and ``/livox/lidar`` onto the navigator's ``odom`` and ``cloud``)."""

    def __init__(self, node: Any, bag: str | Path, rate: float = 1.0, loop: bool = False,
                 start_offset: float = 0.0, clock: bool = True,
                 topics: Sequence[str] | None = None,
                 remap: Mapping[str, str] | None = None) -> None:
        from rosgraph_msgs.msg import Clock

        if rate <= 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        self.node, self.bag, self.rate, self.loop = node, bag, rate, loop
        self.topics = topics
        with open(mcap_file(bag), "rb") as stream:
            summary = make_reader(stream).get_summary()
        self.start_ns = summary.statistics.message_start_time + int(start_offset * 1e9)
        self.publishers = {}
        for ch in summary.channels.values():
            if topics is not None and ch.topic not in topics:
                continue
            profiles = yaml.safe_load(ch.metadata.get("offered_qos_profiles", "[]")) or []
            msg_type = message_class(summary.schemas[ch.schema_id].name)
            self.publishers[ch.topic] = node.create_publisher(
                msg_type, (remap or {}).get(ch.topic, ch.topic), qos_from_dicts(profiles)
            )
        # A bag that recorded /clock (a simulated flight) plays that clock; otherwise /clock is
        # generated from the log times.
        generate = clock and "/clock" not in self.publishers
        self.clock_pub = node.create_publisher(Clock, "/clock", 10) if generate else None
        self._clock_msg = Clock
        self.published = 0
        self.loops = 0
        self.restart()

    def restart(self) -> None:
        """From the start offset again, with the recorded timing counted from now."""
        self._messages = read_messages(self.bag, list(self.publishers))
        self._next: tuple[str, str, bytes, int] | None = None
        self._wall0 = time.monotonic()
        self._advance()

    def _advance(self) -> None:
        for item in self._messages:
            if item[3] >= self.start_ns:
                self._next = item
                return
        self._next = None

    def peek(self) -> tuple[str, str, bytes, int] | None:
        """The next message (topic, type, data, log time ns) without publishing it."""
        return self._next

    def due_at(self) -> float | None:
        """Monotonic time the next message is due, None when done."""
        if self._next is None:
            return None
        return self._wall0 + (self._next[3] - self.start_ns) * 1e-9 / self.rate

    def publish_due(self, now: float | None = None) -> bool:
        """Publish every message due by ``now``; False once the bag is done (and not looping)."""
        now = time.monotonic() if now is None else now
        while (due := self.due_at()) is not None and due <= now:
            topic, _, data, stamp = self._next
            if self.clock_pub is not None:
                msg = self._clock_msg()
                msg.clock.sec, msg.clock.nanosec = divmod(stamp, 1_000_000_000)
                self.clock_pub.publish(msg)
            self.publishers[topic].publish(data)
            self.published += 1
            self._advance()
        if self._next is None and self.loop:
            self.loops += 1
            self.restart()
        return self._next is not None


def play(bag: str | Path, rate: float = 1.0, loop: bool = False, start_offset: float = 0.0,
         clock: bool = True, topics: Sequence[str] | None = None,
         wait_subscribers: float = 0.0, remap: Mapping[str, str] | None = None,
         subscribers: int = 1) -> dict[str, Any]:
    """Publish ``bag`` (see :class:`BagPlayer`) to its end, or forever with ``loop``; returns
    how many messages went out. With ``wait_subscribers`` s > 0 it first waits (at most that
    long) until every played topic has ``subscribers`` subscribers, so a message the bag sends
    once (a goal) reaches every consumer that is starting up."""
    import rclpy
    from rclpy.duration import Duration

    from dnav_ros.dds import isolate_dds

    isolate_dds()
    context = rclpy.Context()
    rclpy.init(args=[], context=context)  # argv is argparse's: a FROM:=TO is no ROS remap
    node = rclpy.create_node("dnav_bag_play", context=context)
    try:
        player = BagPlayer(node, bag, rate, loop, start_offset, clock, topics, remap)
        deadline = time.monotonic() + wait_subscribers
        while time.monotonic() < deadline and any(
            p.get_subscription_count() < subscribers for p in player.publishers.values()
        ):
            time.sleep(0.01)  # discovery happens in the DDS threads; nothing to spin here
        player.restart()
        try:
            while player.publish_due():
                due = player.due_at()
                if due is not None:
                    time.sleep(max(0.0, due - time.monotonic()))
        except KeyboardInterrupt:
            pass
        # A reliable topic's last messages may still be unacknowledged when the loop ends;
        # destroying the node now would drop them (seen: the last of 30, once in ~10 runs).
        for publisher in player.publishers.values():
            publisher.wait_for_all_acked(Duration(seconds=1.0))
        return {"published": player.published, "loops": player.loops}
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
