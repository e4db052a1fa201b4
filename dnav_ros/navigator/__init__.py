"""The navigator without ROS: its parameters, the core that turns inputs into one velocity
command per tick, and the schedule of those ticks (the ROS node is dnav_ros.nodes.navigator)."""

from dnav_ros.navigator.config import TICK_SOURCES, NavigatorConfig
from dnav_ros.navigator.core import NavigatorCore, TickResult, speed_limit
from dnav_ros.navigator.schedule import TickSchedule

__all__ = ["TICK_SOURCES", "NavigatorConfig", "NavigatorCore", "TickResult", "TickSchedule",
           "speed_limit"]
