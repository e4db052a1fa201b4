# Sec. IV.A (iii) Medium Dynamic (the training scenario): 200 static + 100 dynamic, 20 % of the
# dynamic ones rotating in place, plus some thin wires.
name: medium_dynamic
world:
  n_static: 200
  n_linear: 80
  n_rotating: 20
  n_wires: 10
