"""Estimators fed with one agent's measurements (SPEC "Estimators")."""

from coop_aerial_env.estimation.grasp_wrench import grasp_wrench
from coop_aerial_env.estimation.observers import MomentumObserver, SuperTwistingGains, SuperTwistingObserver

__all__ = ["MomentumObserver", "SuperTwistingGains", "SuperTwistingObserver", "grasp_wrench"]

# kinematic and dynamic parameter estimators (heading.py, rho/, payload_params.py, registry.py)
from coop_aerial_env.estimation import registry
from coop_aerial_env.estimation.heading import HeadingLSQ, HeadingPaper
from coop_aerial_env.estimation.payload_params import (
    ComEq33,
    ComFullWrench,
    ComMoment,
    ForceShares,
    MassAccel,
    MassEq29,
    MassRef4,
    MassRef4Agent,
    MassRLS,
)
from coop_aerial_env.estimation.rho import PEMonitor, RhoGradient, RhoLSQ, RhoRef10

__all__ += [
    "ComEq33",
    "ComFullWrench",
    "ComMoment",
    "ForceShares",
    "HeadingLSQ",
    "HeadingPaper",
    "MassAccel",
    "MassEq29",
    "MassRLS",
    "MassRef4",
    "MassRef4Agent",
    "PEMonitor",
    "RhoGradient",
    "RhoLSQ",
    "RhoRef10",
    "registry",
]
