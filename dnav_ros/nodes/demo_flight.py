"""``dnav demo-flight``: sim_bridge and navigator as two processes over DDS fly one episode.

Lock-step by default, so the flight is the same on a fast or a loaded machine (``real_time``:
the simulator runs on the wall clock and the navigator keeps up or not, as on a vehicle); this
process listens to the navigator's ``~/status`` for timings and the bridge's ``~/episode`` for
the outcome, then draws the top-down trajectory from the bridge's ``trajectory_out`` file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def node_command(node: str, *params: str) -> list[str]:
    args = [sys.executable, "-m", "dnav_ros.cli", "run", node, "--ros-args"]
    for p in params:
        args += ["-p", p]
    return args


def shield_file(scenario: str, max_speed: float, folder: Path) -> Path:
    """The navigator's shield settings for the simulated vehicle, as a builder would write
    them for theirs (:func:`~dnav_ros.eval.evaluate.vehicle_shield`), in ``folder``."""
    import yaml

    from dnav_ros.config import to_dict
    from dnav_ros.eval.evaluate import vehicle_shield
    from dnav_ros.sim.config import load_scenario

    values = to_dict(vehicle_shield(load_scenario(scenario), max_speed))
    del values["max_speed"]  # the navigator's speed limit
    path = folder / "shield.yaml"
    path.write_text(yaml.safe_dump(values))
    return path


RECORDED_TOPICS = ("/cloud", "/odom", "/goal", "/waypoints", "/cmd_vel", "/clock",
                   "/sim_bridge/episode", "/sim_bridge/obstacles")


def demo_flight(scenario: str, seed: int, model: str | None, out: str, horizon: int,
                timeout: float, bag: str | None = None, real_time: bool = False,
                layout: str = "xyz", shield: bool = True) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from dnav_ros.dds import isolate_dds
    from dnav_ros.eval.tick_bench import open_policy

    isolate_dds()
    policy, label = open_policy(model)
    work = Path(tempfile.mkdtemp(prefix="dnav-demo-"))
    traj_file = work / "episode.npz"
    env = dict(os.environ)
    nav_cmd = node_command(
        "navigator", f"model:={policy.path}", "use_sim_time:=true", "tick_source:=odom",
        f"shield:={str(shield).lower()}",
        f"shield_config:={shield_file(scenario, policy.perception.max_speed, work)}")
    nav = subprocess.Popen([*nav_cmd, "--log-level", "warn"], env=env)
    recorder = None
    if bag:
        # The bridge waits for this second listener, so the bag holds the whole flight.
        from dnav_ros.sim.config import load_scenario

        unused = "/goal" if load_scenario(scenario).way_goal else "/waypoints"
        topics = [t for t in RECORDED_TOPICS if t != unused]
        recorder = subprocess.Popen([sys.executable, "-m", "dnav_ros.cli", "bag", "record",
                                     *topics, "-o", bag, "--discovery-timeout", "60"], env=env)
    bridge = subprocess.Popen(node_command(
        "sim_bridge", f"scenario:={scenario}", f"seed:={seed}", f"horizon:={horizon}",
        f"lock_step:={str(not real_time).lower()}", f"layout:={layout}", "episodes:=1",
        f"trajectory_out:={traj_file}",
        f"min_subscribers:={2 if bag else 1}"), env=env)
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    node = rclpy.create_node("demo_flight", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    ticks: dict[str, list[float]] = {"perception_ms": [], "policy_ms": [], "push_ms": []}
    episode: list[dict] = []

    interventions = [0]

    def on_status(msg: DiagnosticArray) -> None:
        values = {kv.key: kv.value for kv in msg.status[0].values}
        if values.get("state") == "navigating":
            for key, store in ticks.items():
                store.append(float(values[key]))
        for status in msg.status[1:]:  # the shield's: its running count
            counted = {kv.key: kv.value for kv in status.values}.get("interventions")
            if counted is not None:
                interventions[0] = int(counted)

    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(DiagnosticArray, "navigator/status", on_status, 100)
    node.create_subscription(String, "sim_bridge/episode",
                             lambda m: episode.append(json.loads(m.data)), latched)
    start = time.monotonic()
    try:
        while bridge.poll() is None and time.monotonic() - start < timeout:
            executor.spin_once(timeout_sec=0.1)
            if nav.poll() is not None:
                raise RuntimeError(f"navigator exited with {nav.returncode}")
        wall = time.monotonic() - start
    finally:
        procs = [p for p in (bridge, nav, recorder) if p is not None]
        if recorder is not None:
            recorder.send_signal(signal.SIGINT)  # Ctrl-C: it closes the bag cleanly
            with contextlib.suppress(subprocess.TimeoutExpired):
                recorder.wait(30)
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if not traj_file.exists():
        return {"outcome": None, "error": "no episode finished", "wall_s": round(wall, 2)}
    data = np.load(traj_file)
    record = episode[-1] if episode else json.loads(str(data["record"]))
    png = plot_trajectory(data, record, out, label)
    timing = {f"{k}_median": round(statistics.median(v), 3) for k, v in ticks.items() if v}
    return {**record, "model": label, "wall_s": round(wall, 2), "png": str(png),
            "shield": shield, "shield_interventions": interventions[0], **timing}


def plot_trajectory(data: np.lib.npyio.NpzFile, record: dict, out: str | Path, label: str
                    ) -> Path:
    """Top-down view: obstacles where they were at the end (the moving ones and thrown balls
    in red), trajectory, start and goal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    fig, ax = plt.subplots(figsize=(8, 8))
    moving = "tab:red"
    moving_boxes = set(data["moving_boxes"].tolist()) if "moving_boxes" in data else set()
    moving_cyl = set(data["moving_cylinders"].tolist()) if "moving_cylinders" in data else set()
    for i, (cx, cy, _, hx, hy, _, c, s) in enumerate(data["boxes"]):
        corners = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        ax.add_patch(Polygon(corners @ np.array([[c, -s], [s, c]]).T + (cx, cy), lw=0,
                             color=moving if i in moving_boxes else "0.4"))
    for i, (cx, cy, _, _, r) in enumerate(data["cylinders"]):
        ax.add_patch(Circle((cx, cy), r, color=moving if i in moving_cyl else "0.4", lw=0))
    flying = [row for row in data["spheres"] if row[2] + row[3] > 0.0]  # parked: below floor
    for cx, cy, _, r in flying:
        ax.add_patch(Circle((cx, cy), r, color=moving, lw=0))
    if moving_boxes or moving_cyl or flying:
        ax.plot([], [], "s", color=moving, label="moving (where at the end)")
    for row in data["capsules"]:
        ax.plot([row[0], row[3]], [row[1], row[4]], color="tab:orange", lw=1)
    traj = data["trajectory"]
    ax.plot(traj[:, 0], traj[:, 1], color="tab:blue", lw=1.5, label="trajectory")
    ax.plot(*data["start"][:2], "o", color="tab:blue", label="start")
    ax.plot(*data["goal"][:2], "*", ms=15, color="gold", mec="k", label="goal")
    size = data["size"]
    ax.set_xlim(0, size[0])
    ax.set_ylim(0, size[1])
    ax.set_aspect("equal")
    dist = record.get("min_distance_m", math.nan)
    ax.set_title(f"{record.get('scenario')} seed {record.get('seed')}: {record.get('outcome')} "
                 f"in {record.get('time_s')} s, min distance {dist} m\nmodel: {label}",
                 fontsize=10)
    # Below the map: inside it the legend would hide whatever lies in its corner (the goal).
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), ncol=5, fontsize=8)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return out
