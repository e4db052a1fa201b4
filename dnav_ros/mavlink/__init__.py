"""PX4 offboard velocity link over MAVLink, ROS-free (the rclpy node is nodes/mavlink_bridge.py).

config (BridgeConfig: every limit and timeout), frames (ENU/FLU -> NED/FRD, masks, PX4 modes),
limits (clamps, geofence), watchdog (the safety state machine on an injected clock) and link
(the thread that owns the pymavlink connection). Importing this package does not import
pymavlink; ``link`` does, with MAVLink 2 selected.
"""
