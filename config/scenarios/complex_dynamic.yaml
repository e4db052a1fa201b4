# Sec. IV.A (iv) Complex Dynamic: "further intensifies the medium scenario with expanded
# obstacle size and increased motion velocities": Medium with dynamic obstacles 1.5x larger and
# faster (1.0-2.0 m/s). No thrown balls (they are the projectile scenario).
name: complex_dynamic
world:
  n_static: 200
  n_linear: 80
  n_rotating: 20
  n_wires: 10
  dynamic_width: [0.6, 1.65]
  bar_length: [2.25, 4.5]
  bar_thickness: [0.15, 0.45]
  dynamic_speed: [1.0, 2.0]
