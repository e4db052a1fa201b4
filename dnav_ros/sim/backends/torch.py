"""The simulator's torch backend: the reference the numba kernels are tested against and the
CUDA path; the equations are those of :mod:`dnav_ros.sim.vehicle` and
:mod:`dnav_ros.sim.rewards`."""

from dnav_ros.sim.rewards import depth_terms, progress, smoothness
from dnav_ros.sim.vehicle import kinematics as vehicle_step

__all__ = ["depth_terms", "progress", "smoothness", "vehicle_step"]
