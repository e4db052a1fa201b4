# Sec. IV.A (ii) Simple Dynamic: 200 static + 80 linear movers.
name: simple_dynamic
world:
  n_static: 200
  n_linear: 80
