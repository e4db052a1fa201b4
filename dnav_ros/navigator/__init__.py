"""The navigator without ROS: its parameters, the core that turns inputs into one velocity
command per tick, and the schedule of those ticks (the ROS node is dnav_ros.nodes.navigator)."""

from dnav_ros.navigator.config import NavigatorConfig
from dnav_ros.navigator.core import NavigatorCore, TickResult
from dnav_ros.navigator.schedule import TickSchedule

__all__ = ["NavigatorConfig", "NavigatorCore", "TickResult", "TickSchedule"]
