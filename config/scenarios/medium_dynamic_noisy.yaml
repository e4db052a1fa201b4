# Table III noise ablation ("With noise", mu_sense = 0.3 m): Medium Dynamic with 0.3 m noise on
# the LiDAR ranges and 0.3 m of LIO-like position error (RMS of a slowly wandering 3-D offset,
# 2 s time constant; a 0.3 deg RMS yaw drift; 5 mm jitter per reading: OdometryErrorConfig.lio).
name: medium_dynamic_noisy
world:
  n_static: 200
  n_linear: 80
  n_rotating: 20
  n_wires: 10
lidar:
  range_noise_std: 0.3
vehicle:
  odometry:
    drift_rms: 0.3
    yaw_rms_deg: 0.3
    jitter_std: 0.005
