# Not in the paper: a forest or warehouse aisle for regression, of what the Table I scenarios
# have little of, flown by a vehicle like a real one rather than the Table I presets' ideal
# one. Thin tall trunks and posts (0.1-0.25 m radius, taller than the volume), a few wider
# boxes and cylinders, people or carts crossing (linear movers), swinging doors and baffles
# (rotating bars), sagging cables (wires) and one thrown ball. The vehicle follows its
# setpoint with a 0.5 s lag and at most 4 m/s^2, cruises tilted against drag, acts 100 ms
# after its scan, and reads a LIO-like pose (0.1 m drift, 0.1 deg yaw drift, 5 mm jitter).
# Each vehicle and odometry value lies inside training's ranges (config/randomise.yaml); the
# layout, and trunks up to 0.25 m (training's poles: 0.1-0.2 m), are no training scenario's.
name: forest
world:
  n_static: 60
  n_poles: 260
  pole_radius: [0.1, 0.25]
  n_linear: 30
  dynamic_speed: [0.5, 1.5]
  n_rotating: 15
  n_wires: 12
  n_balls: 1
vehicle:
  tau_min: 0.5
  tau_max: 0.5
  max_accel: 4.0
  drag: 0.3
  command_delay: 2
  odometry:
    drift_rms: 0.1
    yaw_rms_deg: 0.1
    jitter_std: 0.005
