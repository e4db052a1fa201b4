"""The perception's numba kernels (behind :mod:`dnav_ros.perception.backends.numba`), one module
per torch module it mirrors: the per-point work -- levelling and storing a scan (eq. 2,
``history``), gridding the aligned history (eqs. 3-5, 7, ``projection``), centroid-nearest
sampling (Sec. III.D, ``saliency``) -- and the small per-tick steps around it -- psi_0, the
way-goal state and the active-target switch (eq. 8, Sec. III.E, ``waygoal``), the odometry's
attitude (``frames``), saliency and Top-K (eqs. 6-7, ``saliency``), the goal-frame reordering of
the samples, the terminal D_t and the action scaling (``observation``).

Same semantics as the torch implementation (:mod:`~dnav_ros.perception.history`,
``projection``, ``saliency``, ``waygoal``, ``observation``), which stays the reference and the
CUDA path; the perception tests run on both, and ``test_perception_kernels`` compares them
piece by piece. On a CPU the torch version is bound by per-op dispatch (~200 ops of 3-10 us per
onboard tick) and by a dozen passes over the points; here each point is touched two or three
times and a tick is a handful of calls.
"""

from dnav_ros.perception.kernels.frames import quaternion_to_matrix
from dnav_ros.perception.kernels.history import level_one, store
from dnav_ros.perception.kernels.observation import action_velocity, goal_frame, scan_depth
from dnav_ros.perception.kernels.projection import grid
from dnav_ros.perception.kernels.saliency import saliency, sample
from dnav_ros.perception.kernels.waygoal import advance_target, goal_state

__all__ = ["action_velocity", "advance_target", "goal_frame", "goal_state", "grid", "level_one",
           "quaternion_to_matrix", "saliency", "sample", "scan_depth", "store"]
