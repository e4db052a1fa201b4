# Sec. IV.C.1 ring crossing (mission stage): a box-ring gate on the start-goal line with a
# waypoint at its centre (way-goal condition on), R_cross at the checkpoints 0.3 m before and
# after the ring plane, R_g only after the crossing; static and dynamic clutter around it.
name: ring_crossing
way_goal: true
world:
  n_static: 150
  n_linear: 30
  n_rings: 1
reward:
  crossing: true
