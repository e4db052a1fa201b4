# ROS parameters of the mavlink_bridge node (docs/mavlink_bridge.md). The defaults live in
# dnav_ros/mavlink/config.py (BridgeConfig); test_mavlink_frames.py keeps this file equal to them.
# Floats are written with a decimal point: ROS parameters are typed and 3 is not a double.
mavlink_bridge:
  ros__parameters:
    connection: "udpin:0.0.0.0:14540"   # PX4 SITL; on a Jetson UART: "/dev/ttyTHS1"
    baud: 921600                        # serial only
    vehicle_system_id: 0                # 0: adopt the first PX4 heartbeat's system id
    component_id: 191                   # MAV_COMP_ID_ONBOARD_COMPUTER
    body_frame_id: "base_link"          # cmd_vel in this frame -> MAV_FRAME_BODY_NED
    max_horizontal_speed: 3.0           # m/s, vector norm (direction kept)
    max_climb_speed: 1.0                # m/s
    max_descent_speed: 0.5              # m/s
    max_yaw_rate: 1.0                   # rad/s
    cmd_timeout: 0.25                   # s, then zero velocity
    hold_timeout: 1.0                   # s, then Hold (AUTO.LOITER), latched
    odom_timeout: 0.5                   # s
    link_timeout: 3.0                   # s without a vehicle heartbeat
    request_offboard: false             # the bridge may request OFFBOARD itself
    allow_arm: false                    # the bridge may arm (never with the force code)
    offboard_min_stream_s: 1.0          # s of stream before an OFFBOARD request (>= 1)
    mode_confirm_timeout: 2.5           # s for the heartbeat to show an accepted OFFBOARD
    command_ack_timeout: 0.5            # s per COMMAND_ACK wait / retry delay
    command_retries: 3                  # resends after the first attempt
    geofence_enabled: false
    geofence_min: [-50.0, -50.0, -1.0]  # m, odom frame (ENU)
    geofence_max: [50.0, 50.0, 20.0]    # m, odom frame (ENU)
