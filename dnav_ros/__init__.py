"""dnav_ros: the D-Nav LiDAR navigation policy for UAVs, packaged for ROS 2 Jazzy.

Sub-packages, one job each (ROS imports only in ``nodes``):
perception (eqs. 2-8), policy (Fig. 2 network, export), sim (vectorised UAV + LiDAR world),
train (PPO, two stages), eval (benchmarks, baselines), mavlink (PX4 offboard link), nodes (rclpy).
"""

__version__ = "0.1.0"
