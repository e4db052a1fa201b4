# Table III noise ablation: Medium Dynamic with 0.3 m noise on the LiDAR ranges and on the
# UAV position (odometry).
name: medium_dynamic_noisy
world:
  n_static: 200
  n_linear: 80
  n_rotating: 20
  n_wires: 10
lidar:
  range_noise_std: 0.3
vehicle:
  odom_noise_std: 0.3
