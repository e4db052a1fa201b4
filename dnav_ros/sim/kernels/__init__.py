"""The simulator's numba backend (:mod:`dnav_ros.perception.backend`), one module per job:
``geometry`` (the analytic primitives: ray hits, signed distances, the UAV's clearance),
``raycast`` (the LiDAR scan), ``motion`` (the moving obstacles), ``vehicle`` and ``rewards``
(the CPU paths of :mod:`dnav_ros.sim.vehicle` and :mod:`dnav_ros.sim.rewards`, whose torch code
is the reference and the CUDA path)."""
