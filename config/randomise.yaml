# What a real flight varies and the evaluation presets hold fixed, laid over every training
# scenario (TrainConfig.randomise) and drawn per episode: a (lo, hi) range is drawn uniformly,
# a number is fixed. Recorded in each checkpoint it trains.
vehicle:
  # Velocity response of the autopilot's loop: a first-order lag of 0.2-0.8 s (a tuned PX4
  # velocity controller to a sluggish heavy frame) and an acceleration limit of 2.5-8 m/s^2
  # (PX4's default horizontal 3 m/s^2 to an agile frame).
  tau_min: 0.2
  tau_max: 0.8
  max_accel: [2.5, 8.0]
  # Scan to command: 0-100 ms (the pipeline and the link; a Jetson NX tick takes ~40 ms).
  command_delay: [0, 2]
  # Cruise tilt against drag: up to 0.6/s, about 10 deg at 3 m/s.
  drag: [0.0, 0.6]
  # LIO-like odometry error: a drift of up to 0.3 m RMS with up to 0.5 deg of yaw drift (it
  # turns the displacement since the start: 0.5 deg is 0.3 m at 35 m).
  odometry:
    drift_rms: [0.0, 0.3]
    yaw_rms_deg: [0.0, 0.5]
    jitter_std: 0.005
lidar:
  range_noise_std: [0.02, 0.3]
  # Up to 40 % of the returns lost: fewer points per scan (sensor rate, driver, dark surfaces).
  dropout: [0.0, 0.4]
world:
  # Thin poles (0.1-0.2 m radius trunks and posts) among the scenario's own obstacles.
  n_poles: 20
