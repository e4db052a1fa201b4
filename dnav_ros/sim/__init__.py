"""Fast vectorised UAV + LiDAR simulator (issue 3): worlds, compiled ray casting, vehicle,
rewards (eqs. 9-14) and the batched navigation environment. No ROS imports."""
