"""dnav_ros: the D-Nav LiDAR navigation policy for UAVs, packaged for ROS 2 Jazzy.

Sub-packages, one job each (ROS imports only in ``nodes``):
perception (eqs. 2-8), policy (Fig. 2 network, export), sim (vectorised UAV + LiDAR world),
train (PPO, two stages), eval (benchmarks, baselines), mavlink (PX4 offboard link), nodes (rclpy).
"""

import os

__version__ = "0.1.0"

# Idle OpenMP threads must sleep, not spin: on a busy 2-core machine spinning torch workers cost
# ~4x (measured by `dnav bench sim`). OpenMP reads this once, when torch loads, so it is set on
# the first import of dnav_ros (a value the user exported wins).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
