# An empty arena (the floor only, no roof): scripted-flight tests and sensor checks.
name: empty
world:
  n_static: 0
