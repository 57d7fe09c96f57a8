"""Rigid-body models (Pinocchio) of the aerial manipulators."""

from coop_aerial_env.dynamics.batch_model import BatchRobotModel, BatchTerms, GripperKinematics
from coop_aerial_env.dynamics.robot_model import RobotModel

__all__ = ["BatchRobotModel", "BatchTerms", "GripperKinematics", "RobotModel"]
