# Not in the paper: a forest or warehouse aisle for regression, of what the Table I scenarios
# have little of. Thin tall trunks and posts (0.1-0.25 m radius, taller than the volume), a
# few wider boxes and cylinders, people or carts crossing (linear movers), swinging doors and
# baffles (rotating bars), sagging cables (wires) and one thrown ball.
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
