"""The mission: the payload's desired trajectory (paper Section 5.1, eqs. 38-39), world frame.

Phase 1, persistent excitation (0 <= t < pe_duration): the payload swings about the leader's grasp
point. Its yaw follows eq. 38's follower yaw, delta_psi(t) = A sin(2 pi f t) (A = 30 deg, f = 0.2 Hz
by default), so the follower orbits the leader's grasp point and the leader yields in yaw while
holding its gripper in place - the rigid-grasp-consistent reading of eq. 38 (SPEC, "Mind the closed
chain"). With `pe_tilt_amplitude` B > 0 the payload also tilts, by B sin(4 pi f t), about the
horizontal axis through the leader's grasp point perpendicular to the leader-to-centroid direction:
a second rotation axis, so that S(omega)^T S(omega) summed over the window has full rank and
rho_z becomes observable (the seed's yaw-only manoeuvre cannot excite it; eq. 18 errata).
Both swings return to zero at t = pe_duration when f * pe_duration is an integer (1 by default).
The swings start at their peak rate (yaw rate A 2 pi f at t = 0, from rest) and stop with a jump
of the rate back to 0; a `SmoothSwingSpec` mission (`pe_ramp` T_r > 0 s, `with_excitation(...,
"smooth")`) multiplies both by the envelope e(t) = s(t / T_r) rising and s((pe_duration - t) / T_r)
falling, s(x) = 10 x^3 - 15 x^4 + 6 x^5 (zero rate and acceleration at both ends): the rates and
accelerations start and end at 0. The default (no ramp) is unchanged bit for bit; the published
tables were flown without the ramp.

Phase 2, transport (t >= pe_duration): eq. 39 - the payload frame's origin moves from `start` at
`speed` m/s along each axis, each axis stopping at the goal; attitude level with yaw 0.

`PayloadReference.at(t)` returns the desired payload pose and twist at time t.

Eq. 38 as printed (`with_eq38_reading`, used by `coop-aerial table2 --setting paper`): the paper
gives the follower's desired state q_2^d = [0.05 t, 0.05 t, 0.6, 0, 0, -30 sin(2 pi t / 5), -90, 0]
(deg) with the leader fixed. The default reading above keeps the leader fixed and drops the drift
(a rigid grasp cannot let the follower drift relative to a fixed leader) and swings by +A sin.
A `PrintedEq38Spec` mission (a `MissionSpec` with two more fields) flies the printed yaw sign
(`pe_yaw_sign` = -1: delta_psi = -A sin(2 pi f t)) and, optionally, the printed drift
(`pe_drift`, m/s, world axes, (0.05, 0.05, 0) as printed) as a translation of the whole payload
reference during the PE phase - the follower drifts as printed and, the grasp being rigid, the
leader with it (so the leader is NOT fixed: the two printed statements cannot both hold). Eq. 39's
transport then starts where the PE phase ended. Readings (`EQ38_READINGS`):

| reading | yaw | drift | leader fixed |
|---|---|---|---|
| `rigid` (the default, unchanged) | +A sin | dropped | yes |
| `printed_pivot` | -A sin (as printed) | dropped (conflicts with the fixed leader) | yes (as printed) |
| `printed_drift` | -A sin (as printed) | (0.05, 0.05, 0) m/s (as printed) | no (moves with the drift) |
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from coop_aerial_env.sim.rotations import cross3, skew
from coop_aerial_env.sim.scenario import MissionSpec, Scenario, load_scenario

PHASE_PE, PHASE_TRANSPORT = 0, 1
EQ38_READINGS = ("rigid", "printed_pivot", "printed_drift")
EQ38_PRINTED_DRIFT = (0.05, 0.05, 0.0)  # m/s, world axes: eq. 38's follower x, y = 0.05 t


@dataclasses.dataclass(frozen=True)
class PrintedEq38Spec(MissionSpec):
    """A `MissionSpec` flying eq. 38 as printed (module docstring): pe_yaw_sign (+1 or -1, the
    sign of the yaw swing; -1 as printed), pe_drift (3,) m/s world axes, the payload reference's
    translation rate during the PE phase (0 for the pivot reading)."""

    pe_yaw_sign: float = -1.0
    pe_drift: tuple = (0.0, 0.0, 0.0)


def with_eq38_reading(scenario, reading: str) -> Scenario:
    """`scenario` (a name, a TOML path or a Scenario) with eq. 38 flown in `reading` (one of
    `EQ38_READINGS`); "rigid" returns the loaded scenario unchanged."""
    if reading not in EQ38_READINGS:
        raise ValueError(f"eq. 38 reading must be one of {EQ38_READINGS}, got {reading!r}")
    scen = load_scenario(scenario)
    if reading == "rigid":
        return scen
    fields = {f.name: getattr(scen.mission, f.name) for f in dataclasses.fields(MissionSpec)}
    drift = EQ38_PRINTED_DRIFT if reading == "printed_drift" else (0.0, 0.0, 0.0)
    return dataclasses.replace(scen, mission=PrintedEq38Spec(**fields, pe_yaw_sign=-1.0, pe_drift=tuple(drift)))


@dataclasses.dataclass(frozen=True)
class SmoothSwingSpec(MissionSpec):
    """A `MissionSpec` whose PE swings are ramped in and out (module docstring): pe_ramp, s, the
    envelope's ramp time T_r (0 < T_r <= pe_duration / 2)."""

    pe_ramp: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.pe_ramp) and 0.0 < self.pe_ramp <= self.pe_duration / 2):
            raise ValueError(f"pe_ramp must be in (0, pe_duration / 2 = {self.pe_duration / 2:g}] s, "
                             f"currently {self.pe_ramp!r}")


# Named excitation manoeuvres (`with_excitation`; docs/generalisation.md measures them): the
# mission fields each one changes. "default" is the scenario's own mission, unchanged.
# "tilt" adds the horizontal-axis swing (15 deg at 2 f) to the yaw swing: the thrust flies it (the
# yaw swing rides on the rotors' drag torques alone), and it adds angular-rate excitation the yaw
# swing cannot give (baselines/generalisation.py's Cramer-Rao floors); "tilt_smooth" flies it with
# the smooth ramps (no rate step into the transport phase).
EXCITATIONS = {
    "default": {},
    "smooth": {"pe_ramp": 1.0},
    "tilt": {"pe_tilt_amplitude": math.radians(15.0)},
    "tilt_smooth": {"pe_tilt_amplitude": math.radians(15.0), "pe_ramp": 1.0},
}


def with_excitation(scenario, name: str) -> Scenario:
    """`scenario` (a name, a TOML path or a Scenario) with the excitation manoeuvre `name` (one of
    `EXCITATIONS`); "default" returns the loaded scenario unchanged. A manoeuvre with `pe_ramp`
    flies as a `SmoothSwingSpec`."""
    if name not in EXCITATIONS:
        raise ValueError(f"excitation must be one of {tuple(EXCITATIONS)}, got {name!r}")
    scen = load_scenario(scenario)
    changes = dict(EXCITATIONS[name])
    if not changes:
        return scen
    ramp = changes.pop("pe_ramp", None)
    mission = dataclasses.replace(scen.mission, **changes)
    if ramp is not None:
        fields = {f.name: getattr(mission, f.name) for f in dataclasses.fields(MissionSpec)}
        mission = SmoothSwingSpec(**fields, pe_ramp=float(ramp))
    return load_scenario(dataclasses.replace(scen, mission=mission))


def swing_envelope(t, duration: float, ramp: float):
    """(e, de/dt, d2e/dt2) of the PE swings' envelope at times t (s, array or float) for a phase of
    `duration` s and ramp time `ramp` s (module docstring); 1, 0, 0 between the ramps."""
    t = np.asarray(t, dtype=float)
    up, down = t < ramp, t > duration - ramp
    x = np.where(up, t / ramp, np.where(down, (duration - t) / ramp, 1.0))
    x = np.clip(x, 0.0, 1.0)
    sign = np.where(down & ~up, -1.0, 1.0)   # d/dt of s((T - t)/T_r) = -s'/T_r
    ramping = up | down
    e = np.where(ramping, x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x), 1.0)
    de = np.where(ramping, sign * 30.0 * x * x * (1.0 - x) ** 2 / ramp, 0.0)
    dde = np.where(ramping, 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / (ramp * ramp), 0.0)
    return e, de, dde


def _modulate(y, yd, ydd, e, de, dde):
    """The swing y(t) (with its rates) times the envelope e(t): (e y, e' y + e y', ...)."""
    return e * y, de * y + e * yd, dde * y + 2.0 * de * yd + e * ydd


@dataclasses.dataclass
class PayloadReference:
    """Desired payload state at one time, world frame.

    position (3,): payload-frame origin (geometric centroid), m. rotation (3, 3): world <- payload.
    linear_velocity (3,) m/s and angular_velocity (3,) rad/s, world axes; linear_acceleration (3,)
    m/s^2. phase: PHASE_PE or PHASE_TRANSPORT.
    """

    position: np.ndarray
    rotation: np.ndarray
    linear_velocity: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    phase: int


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = skew(axis)
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


class Mission:
    """The desired payload trajectory of a scenario (see the module docstring)."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        m = scenario.mission
        self.start = np.asarray(m.start, dtype=float)
        self.goal = np.asarray(m.goal, dtype=float)
        self.pivot = self.start + scenario.payload.grasp_points[0]  # leader's grasp point, world
        inward = -scenario.payload.grasp_points[0]
        inward = inward / np.linalg.norm(inward)
        self.tilt_axis = cross3([0.0, 0.0, 1.0], inward)  # horizontal, perpendicular to leader->centroid
        self.tilt_axis /= np.linalg.norm(self.tilt_axis)
        # eq. 38 as printed (PrintedEq38Spec): yaw sign and the PE-phase drift; defaults: +1, none
        self._yaw_sign = float(getattr(m, "pe_yaw_sign", 1.0))
        self._drift = np.asarray(getattr(m, "pe_drift", (0.0, 0.0, 0.0)), dtype=float)
        self._drifts = bool(np.any(self._drift != 0.0))
        self.transport_start = self.start + self._drift * m.pe_duration  # where eq. 39 starts
        delta = self.goal - self.transport_start
        self._direction = np.sign(delta)
        self._axis_time = np.abs(delta) / m.speed  # s after the PE phase at which each axis arrives
        self.pe_ramp = float(getattr(m, "pe_ramp", 0.0))  # SmoothSwingSpec: the swings' ramp time, s

    def at(self, t: float) -> PayloadReference:
        m = self.scenario.mission
        if t < m.pe_duration:
            w = 2 * np.pi * m.pe_frequency
            amp = m.pe_yaw_amplitude if self._yaw_sign == 1.0 else self._yaw_sign * m.pe_yaw_amplitude
            yaw, yaw_d, yaw_dd = (amp * np.sin(w * t), amp * w * np.cos(w * t), -amp * w * w * np.sin(w * t))
            tilt, tilt_d, tilt_dd = (m.pe_tilt_amplitude * np.sin(2 * w * t),
                                     2 * w * m.pe_tilt_amplitude * np.cos(2 * w * t),
                                     -4 * w * w * m.pe_tilt_amplitude * np.sin(2 * w * t))
            if self.pe_ramp > 0.0:  # SmoothSwingSpec: both swings ramped in and out
                env = swing_envelope(t, m.pe_duration, self.pe_ramp)
                yaw, yaw_d, yaw_dd = (float(v) for v in _modulate(yaw, yaw_d, yaw_dd, *env))
                tilt, tilt_d, tilt_dd = (float(v) for v in _modulate(tilt, tilt_d, tilt_dd, *env))
            ez = np.array([0.0, 0.0, 1.0])
            r_yaw = _axis_rotation(ez, yaw)
            rot = r_yaw @ _axis_rotation(self.tilt_axis, tilt)
            omega = yaw_d * ez + tilt_d * (r_yaw @ self.tilt_axis)
            # d(omega)/dt: yaw_dd ez + tilt_dd r_yaw a + tilt_d (yaw_d ez x r_yaw a)
            ra = r_yaw @ self.tilt_axis
            alpha = yaw_dd * ez + tilt_dd * ra + tilt_d * yaw_d * cross3(ez, ra)
            r = rot @ (self.start - self.pivot)
            pos = self.pivot + r
            vel = cross3(omega, r)
            acc = cross3(alpha, r) + cross3(omega, vel)
            if self._drifts:  # eq. 38's printed drift: the whole reference translates
                pos, vel = pos + self._drift * t, vel + self._drift
            return PayloadReference(pos, rot, vel, omega, acc, PHASE_PE)
        tau = t - m.pe_duration
        moving = tau < self._axis_time
        pos = np.where(moving, self.transport_start + self._direction * m.speed * tau, self.goal)
        vel = np.where(moving, self._direction * m.speed, 0.0)
        return PayloadReference(pos, np.eye(3), vel, np.zeros(3), np.zeros(3), PHASE_TRANSPORT)
