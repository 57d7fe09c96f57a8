"""The aerial manipulator's parameters and its rotor model.

The URDF (`assets/aerial_manipulator.urdf`) holds the rigid-body data (masses, inertias, arm
geometry); `assets/aerial_manipulator.toml`, beside it, holds what a URDF cannot: rotor layout,
thrust and torque limits, the rotor drag coefficient, the arm's nominal configuration and the
scaling of the `wrench` action. Both are found from the vehicle's name.

Rotor model (per rotor k, base frame, SI units): a thrust T_k in [0, max_thrust] N along base +z at
`positions[k]`, and a drag torque -spin_k * drag_coefficient * T_k N m about base z. The rotors'
net effect on the rigid base is the body wrench

    [F_z, M_x, M_y, M_z] = A @ T,      A (4, 4) = allocation matrix below,

applied at the base COM (the base frame's origin). Applying the net wrench is exactly equivalent,
for a rigid base, to applying each rotor force at its own point, and costs one PyBullet call instead
of four.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import xml.etree.ElementTree as ET
from importlib import resources
from pathlib import Path

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

GRAVITY = 9.81  # m/s^2, magnitude; the world's gravity vector is (0, 0, -GRAVITY)


@dataclasses.dataclass(frozen=True)
class VehicleParams:
    """Parameters of one aerial manipulator (SI units, frames as in the URDF's header).

    Attributes:
        name: vehicle name; its files are `assets/<name>.urdf` and `assets/<name>.toml`.
        urdf_path: absolute path of the URDF that PyBullet and Pinocchio both load.
        base_link, gripper_link: link names; `arm_joints`: the two revolute joints, shoulder first.
        mass: total mass of the vehicle, kg (sum of the URDF's link masses).
        rotor_positions: (4, 3) rotor positions in the base frame, m.
        rotor_spin: (4,) +1 counter-clockwise seen from above, -1 clockwise.
        max_thrust: per-rotor thrust limit, N (minimum 0).
        drag_coefficient: rotor drag torque per unit thrust, m.
        max_joint_torque: per-joint torque limit, N m.
        arm_nominal: (2,) nominal joint angles, rad.
        wrench_max_force: `wrench` action scale for forces, N; `wrench_max_torque` for torques, N m.
    """

    name: str
    urdf_path: str
    base_link: str
    gripper_link: str
    arm_joints: tuple[str, str]
    mass: float
    rotor_positions: np.ndarray
    rotor_spin: np.ndarray
    max_thrust: float
    drag_coefficient: float
    max_joint_torque: float
    arm_nominal: np.ndarray
    wrench_max_force: float
    wrench_max_torque: float

    @functools.cached_property
    def allocation(self) -> np.ndarray:
        """(4, 4) matrix A with [F_z (N), M_x, M_y, M_z (N m)] = A @ rotor thrusts (N), base frame."""
        x, y = self.rotor_positions[:, 0], self.rotor_positions[:, 1]
        return np.vstack([np.ones(4), y, -x, -self.rotor_spin * self.drag_coefficient])

    @functools.cached_property
    def allocation_inverse(self) -> np.ndarray:
        """(4, 4) inverse of `allocation`: rotor thrusts from [F_z, M_x, M_y, M_z]."""
        return np.linalg.inv(self.allocation)

    @property
    def max_total_thrust(self) -> float:
        """Thrust of all four rotors at their limit, N."""
        return 4.0 * self.max_thrust


def _asset(name: str) -> Path:
    return Path(str(resources.files("coop_aerial_env.sim") / "assets" / name))


def urdf_total_mass(urdf_path: str | Path) -> float:
    """Sum of every link's `<inertial><mass value=...>` in a URDF, kg."""
    root = ET.parse(urdf_path).getroot()
    return float(sum(float(m.get("value")) for m in root.iter("mass")))


@functools.lru_cache(maxsize=None)
def load_vehicle(name: str = "aerial_manipulator") -> VehicleParams:
    """Read `assets/<name>.toml` and the URDF it names; raise ValueError naming a bad key."""
    toml_path = _asset(f"{name}.toml")
    if not toml_path.is_file():
        raise ValueError(f"unknown vehicle {name!r}: no parameter file {toml_path}")
    with open(toml_path, "rb") as f:
        raw = tomllib.load(f)
    urdf_path = _asset(raw["urdf"])
    rotors, arm, wrench = raw["rotors"], raw["arm"], raw["wrench_mode"]
    positions = np.asarray(rotors["positions"], dtype=float)
    if positions.shape != (4, 3):
        raise ValueError(f"rotors.positions must be shape (4, 3), currently {positions.shape}")
    spin = np.asarray(rotors["spin"], dtype=float)
    if spin.shape != (4,) or not np.all(np.abs(spin) == 1):
        raise ValueError(f"rotors.spin must be four values of +1 or -1, currently {rotors['spin']}")
    return VehicleParams(
        name=name,
        urdf_path=str(urdf_path),
        base_link=raw["base_link"],
        gripper_link=raw["gripper_link"],
        arm_joints=tuple(raw["arm_joints"]),
        mass=urdf_total_mass(urdf_path),
        rotor_positions=positions,
        rotor_spin=spin,
        max_thrust=float(rotors["max_thrust"]),
        drag_coefficient=float(rotors["drag_coefficient"]),
        max_joint_torque=float(arm["max_torque"]),
        arm_nominal=np.asarray(arm["nominal"], dtype=float),
        wrench_max_force=float(wrench["max_force"]),
        wrench_max_torque=float(wrench["max_torque"]),
    )
