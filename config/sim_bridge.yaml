# ROS parameters of the sim_bridge node (docs/nodes.md). The defaults live in
# dnav_ros/nodes/sim_bridge.py (SimBridgeConfig); test_sim_bridge.py keeps this file equal to them.
sim_bridge:
  ros__parameters:
    scenario: "empty"           # preset name (config/scenarios) or a scenario YAML path
    seed: 0
    layout: "xyz"               # cloud layout: xyz | livox | fastlio
    lock_step: true             # advance only when the tick's cmd_vel has arrived
    lock_step_timeout: 5.0      # s (wall): then fly zero velocity for that tick
    cmd_timeout: 0.5            # s (sim), free-running: older commands -> zero velocity
    min_subscribers: 1          # start: listeners on odom and cloud (lock-step: + cmd_vel)
    horizon: 0                  # steps per episode, 0: the scenario's
    episodes: 1                 # 0: forever
    exit_on_done: true
    odom_frame: "camera_init"   # FAST-LIO world frame
    body_frame: "body"          # FAST-LIO body frame (odom child, cloud frame)
    marker_period: 1.0          # s (sim) between ~/obstacles updates
    trajectory_out: ""          # .npz with trajectory + world of each finished episode
    rate: 1.0                   # free-running sim speed factor
