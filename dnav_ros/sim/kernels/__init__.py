"""The simulator's numba kernels, one module per job: ``geometry`` (the analytic primitives:
ray hits, signed distances, the UAV's clearance), ``raycast`` (the LiDAR scan), ``motion`` (the
moving obstacles), ``vehicle`` and ``rewards`` (behind :mod:`dnav_ros.sim.backends.numba`; the
torch code of :mod:`dnav_ros.sim.vehicle` and :mod:`dnav_ros.sim.rewards` is the reference and
the CUDA path)."""
