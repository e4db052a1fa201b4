# An empty arena (floor and ceiling only): scripted-flight tests and sensor checks.
name: empty
world:
  n_static: 0
