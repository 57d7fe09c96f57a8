"""Rigid-body models (Pinocchio) of the aerial manipulators."""

from coop_aerial_env.dynamics.batch_model import BatchRobotModel, GripperKinematics
from coop_aerial_env.dynamics.robot_model import RobotModel

__all__ = ["BatchRobotModel", "GripperKinematics", "RobotModel"]
