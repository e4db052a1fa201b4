"""sim_bridge + navigator in lock-step on simulated time (full ROS 2 install; `dnav demo-flight`
does the same without ros2 launch)."""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    config = Path(get_package_share_directory("dnav_ros")) / "config"
    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value="medium_dynamic"),
        DeclareLaunchArgument("seed", default_value="0"),
        Node(package="dnav_ros", executable="sim_bridge", name="sim_bridge",
             parameters=[str(config / "sim_bridge.yaml"),
                         {"scenario": LaunchConfiguration("scenario"),
                          "seed": LaunchConfiguration("seed"), "lock_step": True}]),
        Node(package="dnav_ros", executable="navigator", name="navigator",
             parameters=[str(config / "navigator.yaml"),
                         {"use_sim_time": True, "tick_source": "odom"}]),
    ])
