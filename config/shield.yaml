# Safety shield settings (docs/shield.md) for the navigator's `shield_config` parameter: copy
# this file, set your vehicle's values, and pass its path. These are the defaults (the
# simulator's vehicle); the test suite keeps them equal to ShieldConfig's. Every other
# ShieldConfig field may be set here too. The speed is not: it is the model's v_max (or the
# node's speed_cap).

# How the vehicle follows a velocity setpoint: a first-order lag and an acceleration limit.
# Measure them from a step in the setpoint (the time to 63 % of the step; the largest
# acceleration); a PX4 multirotor's MPC_ACC_HOR is an upper bound on the second.
tau: 0.45            # s
max_accel: 6.0       # m/s^2
# s a command is held before the shield can change it: one 20 Hz tick plus the latency from
# the scan to the setpoint reaching the vehicle. Raise it by your link's delay.
hold: 0.1
# m kept from every point: the vehicle's radius (centre to its outermost part) plus a margin.
collision_radius: 0.3
margin: 0.1
# s moving points are extrapolated at their estimated velocity and avoided.
mover_horizon: 1.0
# The geofence: a box in the odometry frame (m) the vehicle keeps the clearance inside of,
# braking for its faces as for a wall it sees. FAST-LIO's frame starts where the vehicle
# started, so a ceiling 3 m above the take-off point is geofence_max: [.inf, .inf, 3.0].
geofence_min: [-.inf, -.inf, -.inf]
geofence_max: [.inf, .inf, .inf]
