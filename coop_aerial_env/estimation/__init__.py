"""Estimators fed with one agent's measurements (SPEC "Estimators")."""

from coop_aerial_env.estimation.grasp_wrench import grasp_wrench
from coop_aerial_env.estimation.observers import MomentumObserver, SuperTwistingGains, SuperTwistingObserver

__all__ = ["MomentumObserver", "SuperTwistingGains", "SuperTwistingObserver", "grasp_wrench"]
