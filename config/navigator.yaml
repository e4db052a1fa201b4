# ROS parameters of the navigator node (docs/nodes.md). The defaults live in
# dnav_ros/navigator/config.py (NavigatorConfig); the test suite keeps this file equal to them.
# Perception parameters, v_max included, come from the model's sidecar, not from here.
# Floats are written with a decimal point: ROS parameters are typed.
navigator:
  ros__parameters:
    model: "builtin:dnav_base"      # .pt path (sidecar .json next to it) or builtin:NAME
    rate_hz: 20.0                   # Hz, control rate
    speed_cap: 0.0                  # m/s, 0: the model's v_max; lower caps the commanded speed
    stale_timeout: 0.3              # s, older cloud/odometry -> zero velocity
    goal_tolerance: 0.5             # m, final goal reached -> zero velocity
    lidar_extrinsic: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # LiDAR in body: x y z (m) roll pitch yaw (rad)
    lidar_frame: "livox_frame"      # cloud frame_id that gets lidar_extrinsic applied
    body_frame: "body"              # cloud frame_id meaning the body frame
    tick_source: "timer"            # timer | odom (lock-step simulation)
    tick_on_cloud: true             # timer mode: tick as soon as a cloud is in the history
    pose_wait: 0.1                  # s a cloud waits for odometry with its stamp
    shield: true                    # safety shield on the raw cloud (false: the pure policy)
    shield_config: ""               # YAML of shield settings for your vehicle (config/shield.yaml)
    threads: 1                      # torch intra-op threads
    warn_period: 2.0                # s between repeated warnings
