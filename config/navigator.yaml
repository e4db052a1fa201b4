# ROS parameters of the navigator node (docs/nodes.md). The defaults live in
# dnav_ros/nodes/navigation.py (NavigatorConfig); test_navigator_params.py keeps this file equal to
# them. Floats are written with a decimal point: ROS parameters are typed.
navigator:
  ros__parameters:
    model: "builtin:dnav_base"      # .pt path (sidecar .json next to it) or builtin:NAME
    rate_hz: 20.0                   # Hz, control rate
    max_speed: 3.0                  # m/s, must equal the model's perception max_speed
    stale_timeout: 0.3              # s, older cloud/odometry -> zero velocity
    goal_tolerance: 0.5             # m, final goal reached -> zero velocity
    lidar_extrinsic: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # LiDAR in body: x y z (m) roll pitch yaw (rad)
    lidar_frame: "livox_frame"      # cloud frame_id that gets lidar_extrinsic applied
    body_frame: "body"              # cloud frame_id meaning the body frame
    tick_source: "timer"            # timer | odom (lock-step simulation)
    tick_on_cloud: true             # timer mode: tick as soon as a cloud is in the history
    pose_wait: 0.1                  # s a cloud waits for odometry with its stamp
    threads: 1                      # torch intra-op threads
    warn_period: 2.0                # s between repeated warnings
