"""ROS 2 node ``sim_bridge``: the simulator as a vehicle.

It runs :class:`dnav_ros.sim.env.NavEnv` for one environment and publishes what a real
vehicle with a Livox Mid-360 and FAST-LIO would: ``cloud`` (body frame, layout parameter),
``odom`` (frames camera_init/body, pose only, zero twist), ``goal`` or ``waypoints``, ``/clock``,
``~/obstacles`` (ground-truth MarkerArray) and ``~/episode`` (JSON at each episode end). It
flies the ``cmd_vel`` it receives (ENU, m/s). With ``lock_step`` the simulation advances only
when the command for the current tick (header stamp >= the tick's time) has arrived, so a
closed loop is deterministic and runs as fast as the two processes allow.

Recorded flights are replayed by ``dnav bag play`` (with ``/clock`` and ``--remap``), not here.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np
import torch
from geometry_msgs.msg import Point, PoseStamped, TwistStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Header, String
from visualization_msgs.msg import Marker, MarkerArray

from dnav_ros.config import documented
from dnav_ros.nodes.entry import node_main, spin
from dnav_ros.nodes.msgs import odometry, seconds_stamp, stamp_seconds
from dnav_ros.nodes.params import declare_config
from dnav_ros.nodes.pointcloud import LAYOUTS, make_cloud
from dnav_ros.perception import velocity_to_action
from dnav_ros.policy.export import written_atomically

RESEND_AFTER = 1.0  # s (wall) of lock-step silence before the tick's odometry is sent again
# s of simulated time inserted between episodes: longer than any navigator's stale_timeout, so
# its velocity estimate and scan history restart instead of differencing across the teleport.
EPISODE_GAP = 1.0
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass(frozen=True)
class SimBridgeConfig:
    """Parameters of the sim_bridge node (``config/sim_bridge.yaml`` repeats these defaults)."""

    scenario: str = documented(
        "empty", "preset name (config/scenarios) or a scenario YAML path"
    )
    seed: int = documented(0, "world and sensor seed (same seed + lock_step: same flight)")
    layout: str = documented("xyz", "cloud layout: xyz, livox (packed 26 B) or fastlio (48 B)")
    lock_step: bool = documented(
        True, "advance only when the command for the current tick has arrived")
    lock_step_timeout: float = documented(
        5.0, "s (wall), lock-step: fly zero velocity for a tick whose command never came")
    cmd_timeout: float = documented(
        0.5, "s (sim), free-running: an older command is replaced by zero velocity")
    min_subscribers: int = documented(
        1, "start once this many subscribers listen to odom and cloud (e.g. 2: the navigator "
        "and a recorder); lock-step also waits for a cmd_vel publisher")
    horizon: int = documented(0, "steps per episode, 0: the scenario's")
    episodes: int = documented(1, "episodes to fly before stopping, 0: forever")
    exit_on_done: bool = documented(True, "shut the node down after the last episode")
    odom_frame: str = documented("camera_init", "frame of odom, goal, markers (FAST-LIO's world)")
    body_frame: str = documented("body", "odom child frame and cloud frame (FAST-LIO's body)")
    marker_period: float = documented(1.0, "s (sim), period of the ~/obstacles markers")
    trajectory_out: str = documented(
        "", "write the trajectory and world of each finished episode to this .npz")
    rate: float = documented(1.0, "speed factor of the free-running (not lock-step) simulation")

    def __post_init__(self) -> None:
        checks = {
            "layout": self.layout in LAYOUTS,
            "rate": self.rate > 0,
            "horizon": self.horizon >= 0,
            "episodes": self.episodes >= 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"SimBridgeConfig: invalid {bad} in {self}")


class SimBridgeNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__("sim_bridge", **kwargs)
        self.cfg = declare_config(self, SimBridgeConfig)
        self.done = False
        self._start_sim()

    def _start_sim(self) -> None:
        from dnav_ros.sim.config import load_scenario
        from dnav_ros.sim.env import NavEnv

        # One environment: torch's thread pool only adds hand-over cost (and contends with the
        # navigator process for the same cores).
        torch.set_num_threads(1)
        cfg = self.cfg
        scenario = load_scenario(cfg.scenario)
        if cfg.horizon:
            scenario = dataclasses.replace(scenario, horizon=cfg.horizon)
        self.env = NavEnv(scenario, batch_size=1, seed=cfg.seed, device="cpu",
                          full_range_scans=True)
        self.env.reset()
        self.dt = scenario.dt
        self.episode_gaps = 0.0  # s of EPISODE_GAP inserted so far
        self.clock_pub = self.create_publisher(Clock, "/clock", 10)
        self.cloud_pub = self.create_publisher(PointCloud2, "cloud", qos_profile_sensor_data)
        self.odom_pub = self.create_publisher(Odometry, "odom", qos_profile_sensor_data)
        self.goal_pub = self.create_publisher(PoseStamped, "goal", LATCHED)
        self.path_pub = self.create_publisher(Path, "waypoints", LATCHED)
        self.marker_pub = self.create_publisher(MarkerArray, "~/obstacles", LATCHED)
        self.episode_pub = self.create_publisher(String, "~/episode", LATCHED)
        self.cmd_sub = self.create_subscription(TwistStamped, "cmd_vel", self._on_cmd_vel, 10)
        self.command = np.zeros(3)
        self.command_stamp = -math.inf
        self.episode = 0
        self.waiting_since: float | None = None
        self.resent = False
        if cfg.lock_step:
            # Lock-step waits for commands; this timer starts the loop once a navigator is
            # connected both ways and catches one that went quiet.
            self.started = False
            self.create_timer(0.05, self._lock_step_watchdog)
        else:
            # Free-running flies on the wall clock once someone listens, so that a navigator's
            # start-up (imports, model load, discovery) is not flown as hover among movers.
            self.started = False
            self.start_timer = self.create_timer(0.05, self._free_running_start)
        self.get_logger().info(
            f"sim_bridge: {scenario.name} seed {cfg.seed}, lock_step={cfg.lock_step}, "
            f"goal {self.env.goal[0].tolist()}"
        )

    @property
    def sim_time(self) -> float:
        return self.env.tick * self.dt + self.episode_gaps

    def _new_episode(self) -> None:
        if self.episode:  # a clock gap: the navigator restarts its estimates (no teleport jump)
            self.episode_gaps += EPISODE_GAP
        self.trajectory = [self.env.vehicle.position[0].numpy().copy()]
        self.min_distance = math.inf
        self.episode_ticks = 0
        self.next_marker = self.sim_time
        self.next_goal = self.sim_time
        self._publish_tick()

    def _header(self, frame: str) -> Header:
        return Header(stamp=seconds_stamp(self.sim_time), frame_id=frame)

    def _publish_tick(self, again: bool = False) -> None:
        """Everything the vehicle reports for the current tick; clock first, cloud before
        odometry (a navigator ticking on odometry then has the tick's scan). ``again``: the
        same tick offered once more (targets included), the lock-step wait not restarted."""
        env, cfg, t = self.env, self.cfg, self.sim_time
        clock = Clock()
        clock.clock = seconds_stamp(t)
        self.clock_pub.publish(clock)
        if again or t >= self.next_goal:
            self._publish_targets()
            self.next_goal = max(self.next_goal, t + 1.0)
        if (int(env.steps[0]) + int(env.phase[0])) % env.scan_every == 0:  # scanned this tick
            points = env.lidar.points[0][env.lidar.valid[0]]
            self.cloud_pub.publish(make_cloud(points, self._header(cfg.body_frame), cfg.layout))
        self._publish_odom()
        if again:
            return
        if t >= self.next_marker:
            self.marker_pub.publish(self._markers())
            self.next_marker = t + cfg.marker_period
        self.waiting_since, self.resent = time.monotonic(), False

    def _publish_odom(self) -> None:
        v, cfg = self.env.vehicle, self.cfg
        self.odom_pub.publish(odometry(seconds_stamp(self.sim_time), cfg.odom_frame,
                                       cfg.body_frame, v.odom_position[0].numpy(),
                                       v.odom_rotation[0].numpy()))

    def _publish_targets(self) -> None:
        """The final goal, or (way-goal scenarios) the waypoints then the goal; re-sent every
        second of sim time for navigators that join late (they ignore an unchanged list)."""
        env, frame = self.env, self.cfg.odom_frame

        def pose(p: np.ndarray) -> PoseStamped:
            msg = PoseStamped(header=self._header(frame))
            msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
            msg.pose.orientation.w = 1.0
            return msg

        if env.cfg.way_goal:
            targets = env.targets[0, : int(env.n_targets[0])].numpy()
            self.path_pub.publish(Path(header=self._header(frame),
                                       poses=[pose(p) for p in targets]))
        else:
            self.goal_pub.publish(pose(env.goal[0].numpy()))

    def _markers(self) -> MarkerArray:
        """Ground-truth obstacles (boxes, cylinders, balls, wires) and the goal."""
        header = self._header(self.cfg.odom_frame)
        boxes, cylinders, spheres, capsules = (a[0] for a in self.env.world.arrays())
        out = MarkerArray(markers=[Marker(header=header, action=Marker.DELETEALL)])

        def add(kind: int, ns: str, i: int, xyz, scale, rgb, yaw: float = 0.0) -> Marker:
            m = Marker(header=header, ns=ns, id=i, type=kind, action=Marker.ADD)
            m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in xyz)
            m.pose.orientation.z, m.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            m.scale.x, m.scale.y, m.scale.z = (float(v) for v in scale)
            m.color.r, m.color.g, m.color.b, m.color.a = (*rgb, 0.8)
            out.markers.append(m)
            return m

        for i, (cx, cy, cz, hx, hy, hz, c, s) in enumerate(boxes):
            add(Marker.CUBE, "boxes", i, (cx, cy, cz), (2 * hx, 2 * hy, 2 * hz), (0.5, 0.5, 0.5),
                math.atan2(s, c))
        for i, (cx, cy, z0, z1, r) in enumerate(cylinders):
            add(Marker.CYLINDER, "cylinders", i, (cx, cy, (z0 + z1) / 2), (2 * r, 2 * r, z1 - z0),
                (0.4, 0.6, 0.4))
        for i, (cx, cy, cz, r) in enumerate(spheres):
            add(Marker.SPHERE, "balls", i, (cx, cy, cz), (2 * r,) * 3, (0.9, 0.2, 0.2))
        for i, row in enumerate(capsules):
            m = add(Marker.LINE_LIST, "wires", i, (0, 0, 0), (max(2 * row[6], 0.02), 0, 0),
                    (1.0, 0.6, 0.0))
            m.points = [Point(x=row[0], y=row[1], z=row[2]), Point(x=row[3], y=row[4], z=row[5])]
        add(Marker.SPHERE, "goal", 0, self.env.goal[0].tolist(), (0.4, 0.4, 0.4), (1.0, 0.85, 0.0))
        return out

    def _on_cmd_vel(self, msg: TwistStamped) -> None:
        lin = msg.twist.linear
        command = np.array([lin.x, lin.y, lin.z])
        if not np.isfinite(command).all():
            self.get_logger().warning("non-finite cmd_vel ignored", throttle_duration_sec=2.0)
            return
        self.command, self.command_stamp = command, stamp_seconds(msg.header.stamp)
        if (self.cfg.lock_step and self.started and not self.done
                and self.command_stamp >= self.sim_time - 1e-6):
            self._step()

    def _free_running_start(self) -> None:
        if self.started or not all(p.get_subscription_count() >= self.cfg.min_subscribers
                                   for p in (self.odom_pub, self.cloud_pub)):
            return
        self.started = True
        self.start_timer.cancel()
        self._new_episode()
        self.create_timer(self.dt / self.cfg.rate, self._step)

    def _lock_step_watchdog(self) -> None:
        if self.done:
            return
        if not self.started:
            listening = (self.odom_pub, self.cloud_pub,
                         self.path_pub if self.env.cfg.way_goal else self.goal_pub)
            if self.cmd_sub.get_publisher_count() and all(
                p.get_subscription_count() >= self.cfg.min_subscribers for p in listening[:2]
            ) and listening[2].get_subscription_count():
                self.started = True
                self._new_episode()
            return
        waited = time.monotonic() - self.waiting_since
        if waited > RESEND_AFTER and not self.resent:
            # The first messages can beat discovery on the navigator's side (each topic is
            # matched on its own), and a navigator ticking on odometry sends no command while
            # it lacks the goal or a cloud: offer the whole tick once more (duplicate stamps
            # change nothing there).
            self.resent = True
            self._publish_tick(again=True)
        elif waited > self.cfg.lock_step_timeout:
            self.get_logger().warning(
                f"no cmd_vel for t={self.sim_time:.2f} s within {self.cfg.lock_step_timeout} s: "
                "flying zero velocity", throttle_duration_sec=5.0)
            self.command = np.zeros(3)
            self._step()

    def _step(self) -> None:
        if self.done:
            return
        env = self.env
        fresh = self.cfg.lock_step or self.sim_time - self.command_stamp <= self.cfg.cmd_timeout
        velocity = torch.as_tensor(self.command if fresh else np.zeros(3), dtype=torch.float32)
        action = velocity_to_action(velocity[None], env.psi0, env.pcfg.max_speed)
        # The world as flown, start and goal included: the step resets a finished episode's.
        world = (
            [a[0].copy() for a in env.world.arrays()]
            + [env.world.start[0].copy(), env.world.goal[0].copy()]
            if self.cfg.trajectory_out
            else []
        )
        result = env.step(action)
        self.episode_ticks += 1
        if bool(result.done[0]):
            self._finish_episode(result.episodes, world)
            if self.done:
                return
            self._new_episode()
            return
        position = env.vehicle.position[0].numpy().copy()
        self.trajectory.append(position)
        self.min_distance = min(self.min_distance,
                                float(env.world.surface_distance(position[None].astype(float))[0]))
        self._publish_tick()

    def _finish_episode(self, episodes: dict[str, torch.Tensor], world: list[np.ndarray]) -> None:
        env = self.env
        flags = {k: bool(episodes[k][0]) for k in ("success", "collision", "out_of_bounds",
                                                    "timeout", "reached_goal", "crossed")}
        outcome = next((k for k in ("success", "collision", "out_of_bounds", "timeout")
                        if flags[k]), "reached_goal" if flags["reached_goal"] else "unknown")
        record = {
            "episode": self.episode, "scenario": env.cfg.name, "seed": self.cfg.seed,
            "outcome": outcome, **flags,
            "time_s": round(int(episodes["length"][0]) * self.dt, 4),
            "steps": int(episodes["length"][0]),
            "min_distance_m": round(self.min_distance, 4),
            "mean_speed_mps": round(float(episodes["mean_speed"][0]), 4),
            "sim_time_s": round(self.sim_time, 4),
        }
        self.episode_pub.publish(String(data=json.dumps(record)))
        self.get_logger().info(f"episode: {json.dumps(record)}")
        if self.cfg.trajectory_out:
            # A stop signal raises here: the previous episode's file stays whole, never torn.
            with written_atomically(pathlib.Path(self.cfg.trajectory_out)) as tmp, \
                    tmp.open("wb") as file:
                np.savez(file, trajectory=np.asarray(self.trajectory),
                         start=world[4], goal=world[5],
                         boxes=world[0], cylinders=world[1], spheres=world[2],
                         capsules=world[3], size=np.asarray(env.cfg.world.size),
                         record=json.dumps(record),
                         # Rows of the moving obstacles (linear movers, rotating bars).
                         moving_boxes=np.arange(env.world.lin_boxes.start,
                                                env.world.rot_boxes.stop),
                         moving_cylinders=np.arange(env.world.lin_cyl.start,
                                                    env.world.cylinders.shape[1]))
        self.episode += 1
        if self.cfg.episodes and self.episode >= self.cfg.episodes:
            self.done = True


def _spin_until_done(node: SimBridgeNode) -> None:
    spin(node, until=lambda: node.done and node.cfg.exit_on_done)
    if node.done and node.context.ok():
        # Let late subscribers fetch the latched ~/episode before the process goes away.
        deadline = time.monotonic() + 1.0
        spin(node, until=lambda: time.monotonic() >= deadline)


def main(args: Sequence[str] | None = None) -> NoReturn:
    """Console entry point ``sim_bridge`` (also ``ros2 run dnav_ros sim_bridge``)."""
    node_main("sim_bridge", SimBridgeNode, args, _spin_until_done)


if __name__ == "__main__":
    main()
