# Medium Dynamic plus two balls thrown across the UAV's path (0.1-0.15 m, 4-8 m/s, aimed
# 1.5-4 m ahead of it on its goal line): the paper's real-world edge case of a tossed ball
# (Fig. 7 D) as a scenario of its own, an extra Table I row the paper does not have.
name: projectile
world:
  n_static: 200
  n_linear: 80
  n_rotating: 20
  n_wires: 10
  n_balls: 2
