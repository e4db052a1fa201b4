"""On the vehicle (full ROS 2 Jazzy install): navigator + mavlink_bridge with config/*.yaml.

FAST-LIO and the Livox driver run in their own launch files; remap their topics here:
``ros2 launch dnav_ros navigator.launch.py cloud:=/cloud_registered_body odom:=/Odometry``.
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription


def generate_launch_description() -> LaunchDescription:
    config = Path(get_package_share_directory("dnav_ros")) / "config"
    cloud, odom = LaunchConfiguration("cloud"), LaunchConfiguration("odom")
    return LaunchDescription([
        DeclareLaunchArgument("cloud", default_value="/cloud_registered_body"),
        DeclareLaunchArgument("odom", default_value="/Odometry"),
        DeclareLaunchArgument("goal", default_value="/goal_pose"),
        Node(package="dnav_ros", executable="navigator", name="navigator",
             parameters=[str(config / "navigator.yaml")],
             remappings=[("cloud", cloud), ("odom", odom),
                         ("goal", LaunchConfiguration("goal"))]),
        Node(package="dnav_ros", executable="mavlink_bridge", name="mavlink_bridge",
             parameters=[str(config / "mavlink_bridge.yaml")],
             remappings=[("odom", odom)]),
    ])
