"""Privileged expert: a sampling planner on the simulator's ground truth (a teacher, not a
deployable method)."""

from dnav_ros.expert.config import ExpertConfig
from dnav_ros.expert.planner import Expert

__all__ = ["Expert", "ExpertConfig"]
