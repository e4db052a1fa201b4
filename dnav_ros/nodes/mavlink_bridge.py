"""ROS 2 node ``mavlink_bridge``: the navigator's ``cmd_vel`` to PX4 over MAVLink, safely.

A thin shell over the ROS-free core in ``dnav_ros.mavlink``: it turns ROS messages into
``VelocityCommand`` / ``OdomSample`` for ``MavlinkLink`` (which owns the link thread and the
safety state machine), declares every ``BridgeConfig`` field as a read-only parameter, publishes
``~/state`` and serves ``~/engage``. See docs/mavlink_bridge.md.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any, NoReturn

from geometry_msgs.msg import TwistStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import String
from std_srvs.srv import Trigger

from dnav_ros.mavlink.config import BridgeConfig
from dnav_ros.mavlink.frames import VelocityCommand, yaw_from_quaternion
from dnav_ros.mavlink.link import MavlinkLink
from dnav_ros.mavlink.watchdog import OdomSample
from dnav_ros.nodes.entry import node_main
from dnav_ros.nodes.params import declare_config

STATE_PERIOD_S = 0.2


class MavlinkBridgeNode(Node):
    """Subscribes ``cmd_vel`` (TwistStamped) and ``odom``; publishes ``~/state``; ``~/engage``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("mavlink_bridge", **kwargs)
        self.cfg = declare_config(self, BridgeConfig)
        self.link = MavlinkLink(self.cfg, on_event=lambda text: self.get_logger().info(text))
        self.create_subscription(TwistStamped, "cmd_vel", self._on_cmd_vel, 10)
        self.create_subscription(Odometry, "odom", self._on_odom, qos_profile_sensor_data)
        # std_msgs/String carrying JSON rather than diagnostic_msgs/DiagnosticArray: the state is
        # typed data (numbers, booleans, lists) that tools and tests parse directly, and
        # DiagnosticArray would flatten every value to a string key/value pair.
        self._state_pub = self.create_publisher(String, "~/state", 10)
        self.create_service(Trigger, "~/engage", self._on_engage)
        self.create_timer(STATE_PERIOD_S, self._publish_state)
        # Last: a stop (or an error) earlier in start-up leaves no link running without the
        # node whose destroy_node stops it.
        self.link.start()
        self.get_logger().info(f"mavlink_bridge on {self.cfg.connection}: {self.cfg}")

    def _on_cmd_vel(self, msg: TwistStamped) -> None:
        t = msg.twist
        body = msg.header.frame_id == self.cfg.body_frame_id
        self.link.submit_command(VelocityCommand(t.linear.x, t.linear.y, t.linear.z,
                                                 t.angular.z, body=body))

    def _on_odom(self, msg: Odometry) -> None:
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
        self.link.submit_odometry(OdomSample(p.x, p.y, p.z, yaw))

    def _on_engage(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.link.engage()
        return response

    def _publish_state(self) -> None:
        self._state_pub.publish(String(data=json.dumps(self.link.state())))

    def destroy_node(self) -> None:
        self.link.stop()
        super().destroy_node()


def main(args: Sequence[str] | None = None) -> NoReturn:
    """Console entry point ``mavlink_bridge`` (also ``ros2 run dnav_ros mavlink_bridge``)."""
    node_main("mavlink_bridge", MavlinkBridgeNode, args)


if __name__ == "__main__":
    main()
