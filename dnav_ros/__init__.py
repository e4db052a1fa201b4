"""dnav_ros: the D-Nav LiDAR navigation policy for UAVs, packaged for ROS 2 Jazzy.

Sub-packages, one job each (ROS imports only in ``nodes``): perception (eqs. 2-8), policy
(Fig. 2 network, export), sim (vectorised UAV + LiDAR world), expert (the privileged planner
that labels DAgger), train (DAgger, then PPO in two stages), eval (benchmarks, baselines),
navigator (the onboard loop without ROS), mavlink (PX4 offboard link), nodes (rclpy). Modules:
``backend`` (numba or torch, chosen once), ``jit`` (numba's options), ``config``, ``dds``.
"""

import os

__version__ = "0.1.0"

# Idle OpenMP threads must sleep, not spin: on a busy 2-core machine spinning torch workers slow
# the simulator several-fold (docs/simulator.md). OpenMP reads this once, when torch loads, so
# it is set on the first import of dnav_ros (a value the user exported wins).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
