"""Fast vectorised UAV + LiDAR simulator: worlds, compiled ray casting, vehicle,
rewards (eqs. 9-14) and the batched navigation environment. No ROS imports."""
