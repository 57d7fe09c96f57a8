"""Payload mass, centre of mass and force shares from the grasp wrenches (seed eqs. 19, 29-33).

Conventions
-----------
- Grasp wrench of agent j: (f_j, m_j), the force (N) and moment (N m, about the grasp point) that
  agent j's gripper applies ON the payload (the seed's lambda_j = -(J^T)^+ tau_b, eq. 28 with its
  sign corrected), estimated by agent j's momentum observer (`observers.py`).
- Axes. Agent j estimates its wrench in its own odometry axes: z vertical (gravity-referenced, the
  same for every agent), x/y yawed by an unknown per-agent angle. So
  * the mass needs only the vertical components f_jz, which are common to all agents as they are;
  * the centre of mass needs the horizontal moment (and force) components in one set of axes: we
    use the *payload axes* (the payload frame of the known layout). Agent j gets them itself from
    its end-effector attitude and its rho estimates: the payload frame's yaw in Sigma_{e,j},
    gamma_j, with R_{P<-e,j} = Rz(gamma_j), is the 2-D Wahba angle that rotates the estimated
    rho^j_k onto the known layout differences l_k - l_j (`grasp_yaw`, exact for a rigid flat
    payload whose end-effector z axes are parallel to the payload's); then
    w_P = Rz(gamma_j) R_{e,j}^T w_odom (`to_payload_axes`). Each agent shares its wrench in payload
    axes. (If the grasp orientation is known by construction, pass that gamma instead.)
- Layout: `layout` (N, 3), the grasp points l_j in the payload frame (m), row j = agent j. The
  COM offset o = (o_x, o_y) is from the geometric centroid l_bar = mean_j l_j (eq. 19) in the
  payload frame, and r^g_j = l_j - l_bar. The flat-surface assumption of the paper (Section 4.2):
  the grasp points and the COM lie in one horizontal plane (r^g_jz = o_z = 0).
- g = 9.81 m/s^2 (`coop_aerial_env.sim.vehicle.GRAVITY`). SI units.

Who needs what (all are team quantities; each agent running one needs the others' data):
- eq. 29 mass, accel-aware mass, least-squares mass, force shares: every agent's f_jz (+ the
  vertical grasp-point velocities for the acceleration-aware forms). The paper shares f_jz.
- eq. 33 COM: f_jz. Moment-inclusive COM: f_jz and (m_jx, m_jy) in payload axes. Full-wrench COM:
  the full (f_j, m_j) in payload axes.
- ref. [4] mass: only the own f_iz plus the neighbours' share estimates theta_j (its consensus).

Estimators (stateful, `reset()`, `update(...) -> None`, `estimate`, `valid`)
----------------------------------------------------------------------------
Mass, all with `update(f_z, dt, vel_z=None, accel_z=None)`; f_z (N,) N; vel_z (N,) m/s vertical
velocities of the grasp points (world z: (R_{e,j} v_j)_z, see `vertical_velocity`); accel_z
(m/s^2) the payload's vertical acceleration if known; `estimate` is the mass in kg:
- `MassEq29`: eq. 29 corrected, m = sum_j f_jz / g (no division by N; `printed=True` divides by N
  as printed), or sum_j f_jz / (g + accel_z) when accel_z is given (outside hover).
- `MassRef4`: the ref. [4] uniform-share consensus estimator (reconstruction), a team of
  `MassRef4Agent`s exchanging their shares.
- `MassAccel` (ours): sum f_z = m (g + a_z), a_z from the central difference of the mean vertical
  grasp-point velocity, paired with the force one step back (no lag mismatch).
- `MassRLS` (ours): recursive least squares over the episode on the integrated momentum balance
  int sum f_z dt = m (g t + v_z(t) - v_z(0)) (or the instantaneous one), optional intercept and
  forgetting factor.
COM, all with `update(forces, moments, dt)`; forces, moments (N, 3) in payload axes; `estimate`
is (o_x, o_y) in m, payload frame, from the geometric centroid:
- `ComEq33`: eq. 33 corrected (f_jz in both sums): o = sum f_jz r^g_j / sum f_jz (ignores moments).
- `ComMoment`: the moment-inclusive static balance: o_x = (sum f_jz r_jx - sum m_jy) / sum f_jz,
  o_y = (sum f_jz r_jy + sum m_jx) / sum f_jz.
- `ComFullWrench` (ours): least squares over samples of sum_j ((r^g_j - o) x f_j + m_j) = 0.
Shares: `ForceShares.update(f_z, dt)`, `estimate` (N,) c_i = f_iz / sum f_z (eq. 5: sum c_i = 1).
Geometry: `geometric_centroid` (eq. 19), `grasp_vectors` (r_i), `grasp_yaw`, `to_payload_axes`.
"""

from __future__ import annotations

import math

import numpy as np

from coop_aerial_env.sim.vehicle import GRAVITY

__all__ = [
    "ComEq33",
    "ComFullWrench",
    "ComMoment",
    "ForceShares",
    "MassAccel",
    "MassEq29",
    "MassRLS",
    "MassRef4",
    "MassRef4Agent",
    "com_eq33",
    "com_moment",
    "force_shares",
    "geometric_centroid",
    "grasp_vectors",
    "grasp_yaw",
    "mass_eq29",
    "to_payload_axes",
    "vertical_velocity",
]


# ---------------------------------------------------------------------------------------------
# pure kernels
# ---------------------------------------------------------------------------------------------
_I3 = np.eye(3)
_I3.setflags(write=False)


def _check_n(n_agents) -> int:
    if int(n_agents) != n_agents or n_agents < 2:
        raise ValueError(f"n_agents must be an integer >= 2, got {n_agents!r}")
    return int(n_agents)


def _check_layout(layout) -> np.ndarray:
    lay = np.array(layout, dtype=float)
    if lay.ndim != 2 or lay.shape[1] != 3 or lay.shape[0] < 2 or not np.all(np.isfinite(lay)):
        raise ValueError(f"layout must be a finite (N, 3) array with N >= 2, got shape {lay.shape}")
    return lay


def _vec(x, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"{name} must be shape ({n},), currently {a.shape}")
    return a


def _mat(x, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n, 3):
        raise ValueError(f"{name} must be shape ({n}, 3), currently {a.shape}")
    return a


def _check_dt(dt) -> float:
    if not dt > 0.0:
        raise ValueError(f"dt must be > 0 s, got {dt!r}")
    return float(dt)


def _check_smoothing(tau) -> float:
    if not tau >= 0.0:
        raise ValueError(f"smoothing must be >= 0 s, got {tau!r}")
    return float(tau)


def mass_eq29(f_z, gravity: float = GRAVITY, accel_z: float = 0.0, printed: bool = False) -> float:
    """Eq. 29 corrected: m = sum_j f_jz / (g + accel_z), kg. f_z (N,) N; accel_z m/s^2.

    `printed=True` divides by N as the seed prints it (that is the mean share, m/N).
    """
    f = np.asarray(f_z, dtype=float)
    m = float(np.sum(f)) / (gravity + accel_z)
    return m / f.size if printed else m


def force_shares(f_z) -> np.ndarray:
    """(N,) c_i = f_iz / sum_j f_jz (eq. 5, sum c_i = 1). Raises if sum f_z is not > 0."""
    f = np.asarray(f_z, dtype=float)
    tot = float(np.sum(f))
    if not tot > 0.0:
        raise ValueError(f"sum of f_z must be > 0 N for force shares, got {tot!r}")
    return f / tot


def _centred(layout: np.ndarray) -> np.ndarray:
    return layout - layout.mean(axis=0)


def com_eq33(f_z, layout) -> np.ndarray:
    """Eq. 33 corrected: (o_x, o_y) = sum_j f_jz r^g_j,xy / sum_j f_jz, m, payload frame."""
    r = _centred(_check_layout(layout))
    f = _vec(f_z, r.shape[0], "f_z")
    return f @ r[:, :2] / np.sum(f)


def com_moment(f_z, moments, layout) -> np.ndarray:
    """Moment-inclusive COM (m, payload frame): moments (N, 3) N m in payload axes.

    o_x = (sum f_jz r_jx - sum m_jy) / sum f_jz,  o_y = (sum f_jz r_jy + sum m_jx) / sum f_jz.
    """
    r = _centred(_check_layout(layout))
    n = r.shape[0]
    f = _vec(f_z, n, "f_z")
    m = _mat(moments, n, "moments").sum(axis=0)
    tot = np.sum(f)
    return np.array([(f @ r[:, 0] - m[1]) / tot, (f @ r[:, 1] + m[0]) / tot])


def geometric_centroid(rho0) -> np.ndarray:
    """Eq. 19: r_g = sum_j rho^0_j / N (rho^0_0 = 0 included), (3,) m in Sigma_{e,0}.

    rho0: (N, 3), row j = rho^0_j (the leader's estimates; row 0 is zero).
    """
    r = np.asarray(rho0, dtype=float)
    if r.ndim != 2 or r.shape[1] != 3:
        raise ValueError(f"rho0 must be shape (N, 3), currently {r.shape}")
    return r.mean(axis=0)


def grasp_yaw(rho_i, layout, agent_index: int) -> float:
    """gamma_i (rad): the yaw with R_{P<-e,i} = Rz(gamma_i), from rho^i_j and the known layout.

    2-D Wahba fit of Rz(gamma) rho^i_j,xy onto (l_j - l_i)_xy over j != i:
    gamma = atan2(sum rho x d, sum rho . d). Exact when the end-effector z axis is parallel to the
    payload's (rigid flat payload). rho_i (N, 3) m in Sigma_{e,i}; layout (N, 3) m.
    """
    lay = _check_layout(layout)
    n = lay.shape[0]
    r = _mat(rho_i, n, "rho_i")
    if not 0 <= agent_index < n:
        raise ValueError(f"agent_index must be in [0, {n}), got {agent_index!r}")
    return _grasp_yaw(r, lay - lay[agent_index])


def _grasp_yaw(r: np.ndarray, d: np.ndarray) -> float:
    """`grasp_yaw` on checked inputs: r (N, 3) rho^i_j, d (N, 3) l_j - l_i, m."""
    cross = (r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0]).sum()
    dot = (r[:, 0] * d[:, 0] + r[:, 1] * d[:, 1]).sum()
    return float(math.atan2(cross, dot))


def to_payload_axes(vec_odom, R_e, gamma: float) -> np.ndarray:
    """Express an agent's odometry-axes vector(s) (3,) or (K, 3) in payload axes.

    w_P = Rz(gamma) R_e^T w_odom with R_e (3, 3) the agent's end-effector attitude in its odometry
    frame and gamma its `grasp_yaw` (R_{P<-e} = Rz(gamma)).
    """
    R_e = np.asarray(R_e, dtype=float)
    if R_e.shape != (3, 3):
        raise ValueError(f"R_e must be shape (3, 3), currently {R_e.shape}")
    M = _payload_axes_matrix(R_e, gamma)
    w = np.asarray(vec_odom, dtype=float)
    if w.shape[-1] != 3:
        raise ValueError(f"vec_odom must end in 3 components, currently {w.shape}")
    return w @ M.T


def _payload_axes_matrix(R_e: np.ndarray, gamma: float) -> np.ndarray:
    """(3, 3) Rz(gamma) R_e^T, payload axes <- odometry axes (`to_payload_axes` = w @ it.T)."""
    c, s = math.cos(gamma), math.sin(gamma)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ R_e.T


def vertical_velocity(R_e, v_e) -> float:
    """World-vertical velocity (m/s) of a grasp point from its end-effector twist: (R_e v_e)_z.

    R_e (3, 3) the end-effector attitude in the agent's odometry frame (z vertical, so the result
    is frame-independent), v_e (3,) m/s in Sigma_e.
    """
    return float(np.dot(np.asarray(R_e, dtype=float)[2], np.asarray(v_e, dtype=float)))


def grasp_vectors(rho0, com, gamma0: float) -> np.ndarray:
    """r_i = rho^0_i - r_g - o (eq. 30): grasp point i relative to the COM, (N, 3) m in Sigma_{e,0}.

    rho0 (N, 3) the leader's rho^0_j; com (2,) or (3,) the offset o in the payload frame (o_z = 0
    if 2 components); gamma0 the leader's `grasp_yaw` (o is rotated by Rz(gamma0)^T into
    Sigma_{e,0}: eq. 30 needs all three vectors in one frame).
    """
    r = np.asarray(rho0, dtype=float)
    o = np.zeros(3)
    com = np.asarray(com, dtype=float)
    if com.shape not in ((2,), (3,)):
        raise ValueError(f"com must be shape (2,) or (3,), currently {com.shape}")
    o[: com.size] = com
    c, s = math.cos(gamma0), math.sin(gamma0)
    o_e0 = np.array([c * o[0] + s * o[1], -s * o[0] + c * o[1], o[2]])
    return r - geometric_centroid(r) - o_e0


# ---------------------------------------------------------------------------------------------
# helpers for the stateful estimators
# ---------------------------------------------------------------------------------------------
class _Lowpass:
    """First-order low-pass of a statistics vector, x_f += dt / (tau + dt) (x - x_f); tau = 0: x."""

    __slots__ = ("tau", "value")

    def __init__(self, tau: float) -> None:
        self.tau = tau
        self.value = None

    def __call__(self, x: np.ndarray, dt: float) -> np.ndarray:
        if self.value is None or self.tau == 0.0:
            self.value = np.array(x, dtype=float)
        else:
            self.value += (dt / (self.tau + dt)) * (x - self.value)
        return self.value


class _VerticalAccel:
    """Central difference of the mean vertical grasp-point velocity, one step behind.

    push(F, vbar, dt) returns (F_{k-1}, a_{k-1}) once three samples are in, else None:
    a_{k-1} = (vbar_k - vbar_{k-2}) / (dt_k + dt_{k-1}) (second-order accurate at t_{k-1}),
    paired with the force of the same instant.
    """

    __slots__ = ("_v", "_f", "_dt")

    def __init__(self) -> None:
        self._v: list = []
        self._f: list = []
        self._dt: list = []

    def push(self, F: float, vbar: float, dt: float):
        self._v.append(vbar)
        self._f.append(F)
        self._dt.append(dt)
        if len(self._v) > 3:
            del self._v[0], self._f[0], self._dt[0]
        if len(self._v) < 3:
            return None
        a = (self._v[2] - self._v[0]) / (self._dt[2] + self._dt[1])
        return self._f[1], a


def _force_accel_pair(F: float, vel_z, accel_z, diff: "_VerticalAccel", n: int, dt: float):
    """(sum f_z, a_z) of one sample for the acceleration-aware mass forms, or None while the
    central difference fills up: accel_z if given (no delay), else the central difference of the
    mean vertical grasp-point velocity (`_VerticalAccel`, one step behind), else hover (a_z = 0).
    Shared by `MassAccel` and `MassRLS(regressor="instantaneous")`."""
    if accel_z is not None:
        return F, float(accel_z)
    if vel_z is not None:
        return diff.push(F, _mean_vz(vel_z, n), dt)
    return F, 0.0


def _filtered_ratio(lp: "_Lowpass", F: float, G: float, dt: float, gravity: float):
    """Low-pass (F, G) together and return (F_f, G_f, F_f / G_f or None when G_f <= 0.1 g, i.e.
    near free fall, where the ratio means nothing). Shared by `MassEq29` and `MassAccel`."""
    s = lp(np.array([F, G]), dt)
    return s[0], s[1], (s[0] / s[1] if s[1] > 0.1 * gravity else None)


def _mean_vz(vel_z, n: int) -> float:
    v = _vec(vel_z, n, "vel_z")
    ok = np.isfinite(v)
    if not ok.any():
        raise ValueError(f"vel_z has no finite entry: {v}")
    return float(np.mean(v[ok]))


# ---------------------------------------------------------------------------------------------
# mass
# ---------------------------------------------------------------------------------------------
class MassEq29:
    """Eq. 29 corrected: m = sum_j f_jz / g in hover, sum_j f_jz / (g + accel_z) outside it.

    Assumes the grasp forces carry the whole payload (no other contact) and, without accel_z, a
    payload at rest or in uniform motion. Paired in the paper with the super-twisting observer's
    forces; the same object fed with the first-order observer's forces is the [14] comparator.

    Args: n_agents (N), gravity (m/s^2), smoothing (s, first-order low-pass on sum f_z and the
    divisor; 0 = the instantaneous value, as the paper), printed (divide by N as printed: for the
    errata check only), min_samples (updates before `valid`).

    `update(f_z, dt, vel_z=None, accel_z=None)`: f_z (N,) N (vel_z unused). `estimate`: kg.
    `valid`: at least `min_samples` updates and the (smoothed) sum f_z > 0.
    """

    def __init__(self, n_agents: int, gravity: float = GRAVITY, smoothing: float = 0.0,
                 printed: bool = False, min_samples: int = 1) -> None:
        self.n_agents = _check_n(n_agents)
        if not gravity > 0.0:
            raise ValueError(f"gravity must be > 0 m/s^2, got {gravity!r}")
        self.gravity, self.smoothing = float(gravity), _check_smoothing(smoothing)
        self.printed, self.min_samples = bool(printed), int(min_samples)
        self.reset()

    def reset(self) -> None:
        self._lp = _Lowpass(self.smoothing)
        self._m = 0.0
        self._sum = 0.0
        self.samples = 0

    def update(self, f_z, dt, vel_z=None, accel_z=None) -> None:
        f = _vec(f_z, self.n_agents, "f_z")
        dt = _check_dt(dt)
        G = self.gravity + (0.0 if accel_z is None else float(accel_z))
        self._sum, _, m = _filtered_ratio(self._lp, float(np.sum(f)), G, dt, self.gravity)
        if m is not None:
            self._m = m / (self.n_agents if self.printed else 1)
        self.samples += 1

    @property
    def estimate(self) -> float:
        """Payload mass, kg."""
        return float(self._m)

    @property
    def valid(self) -> bool:
        return bool(self.samples >= self.min_samples and self._sum > 0.0)


class MassAccel:
    """Acceleration-aware mass (ours): sum_j f_jz = m (g + a_z), a_z from measured velocities.

    a_z is the vertical acceleration of the grasp-point centroid, the central difference of the
    mean of the agents' vertical grasp-point velocities; the force sum of the same (middle)
    instant is used, so the estimate lags by one step but force and acceleration are aligned.
    Both sum f_z and g + a_z pass through the same low-pass (`smoothing`), so m = F_f / G_f stays
    consistent (F = m G is linear). Assumes: the grasp forces carry the whole payload; the COM's
    vertical acceleration equals the grasp-point centroid's (exact when the payload does not
    rotate about a horizontal axis: yaw does not move the grasp points vertically); velocity noise
    independent between samples (differentiation amplifies it: keep `smoothing` ~0.1-0.5 s).
    If accel_z is given to `update` it is used directly (no delay).

    Args: n_agents, gravity, smoothing (s), min_samples (paired samples before `valid`).
    `update(f_z, dt, vel_z=None, accel_z=None)`: vel_z (N,) m/s vertical (NaN = missing); without
    vel_z and accel_z the sample counts as hover (a_z = 0). `estimate`: kg (sum f_z / g until
    the first paired sample). `valid`: >= min_samples paired samples and g + a_z (smoothed)
    > 0.1 g (no free fall).
    """

    def __init__(self, n_agents: int, gravity: float = GRAVITY, smoothing: float = 0.2,
                 min_samples: int = 3) -> None:
        self.n_agents = _check_n(n_agents)
        if not gravity > 0.0:
            raise ValueError(f"gravity must be > 0 m/s^2, got {gravity!r}")
        self.gravity, self.smoothing = float(gravity), _check_smoothing(smoothing)
        self.min_samples = int(min_samples)
        self.reset()

    def reset(self) -> None:
        self._lp = _Lowpass(self.smoothing)
        self._diff = _VerticalAccel()
        self._m = 0.0
        self._G = 0.0
        self.samples = 0

    def update(self, f_z, dt, vel_z=None, accel_z=None) -> None:
        f = _vec(f_z, self.n_agents, "f_z")
        dt = _check_dt(dt)
        F = float(np.sum(f))
        pair = _force_accel_pair(F, vel_z, accel_z, self._diff, self.n_agents, dt)
        if pair is None:
            if self.samples == 0:
                self._m = F / self.gravity
            return
        _, self._G, m = _filtered_ratio(self._lp, pair[0], self.gravity + pair[1], dt, self.gravity)
        if m is not None:
            self._m = m
        self.samples += 1

    @property
    def estimate(self) -> float:
        """Payload mass, kg."""
        return float(self._m)

    @property
    def valid(self) -> bool:
        return bool(self.samples >= self.min_samples and self._G > 0.1 * self.gravity)


class MassRLS:
    """Recursive least squares for the mass over the whole episode (ours).

    regressor="integrated" (default; ALGORITHM-NOTES.md 6): the momentum balance of the payload,
    integrated from the first sample, y_k = int_0^t sum f_z dt (trapezoid) against
    phi_k = g t + vbar_z(t) - vbar_z(0): y = m phi (+ c). No velocity differentiation; the
    intercept c absorbs the error of the single initial velocity sample (m times its noise) and
    any constant offset. regressor="instantaneous": y_k = sum f_z, phi_k = g + a_z (central
    difference as `MassAccel`): y = m phi (+ c), c then absorbs a constant force bias.
    Without vel_z (and accel_z) the regressor is hover (v_z = 0, a_z = 0); accel_z, if given, is
    used (integrated by the trapezoid rule for the integrated form).

    Assumes the grasp forces carry the whole payload; zero-mean noise in f_z; vertical
    acceleration of the COM = that of the grasp-point centroid (see `MassAccel`).

    Args: n_agents, gravity, forgetting (per-sample factor in (0, 1]; 1 = growing window),
    intercept (bool), regressor ("integrated" | "instantaneous"), min_samples (regression rows
    before `valid`).
    `update(f_z, dt, vel_z=None, accel_z=None)`. `estimate`: kg; `intercept_value`: c (N s or N).
    `valid`: >= min_samples rows and a well-conditioned normal matrix.
    """

    def __init__(self, n_agents: int, gravity: float = GRAVITY, forgetting: float = 1.0,
                 intercept: bool = False, regressor: str = "integrated",
                 min_samples: int = 10) -> None:
        self.n_agents = _check_n(n_agents)
        if not gravity > 0.0:
            raise ValueError(f"gravity must be > 0 m/s^2, got {gravity!r}")
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        if regressor not in ("integrated", "instantaneous"):
            raise ValueError(f"regressor must be 'integrated' or 'instantaneous', got {regressor!r}")
        self.gravity, self.forgetting = float(gravity), float(forgetting)
        self.intercept, self.regressor = bool(intercept), regressor
        self.min_samples = int(min_samples)
        self.reset()

    def reset(self) -> None:
        # normal equations [[Spp, Sp], [Sp, S1]] [m, c] = [Spy, Sy]
        self._Spp = self._Sp = self._S1 = self._Spy = self._Sy = 0.0
        self._m, self._c = 0.0, 0.0
        self.samples = 0
        self._k = 0
        self._t = 0.0
        self._y = 0.0
        self._F_prev = 0.0
        self._v0 = None
        self._dv = 0.0
        self._a_prev = None
        self._diff = _VerticalAccel()

    def _row(self, phi: float, y: float) -> None:
        lam = self.forgetting
        self._Spp = lam * self._Spp + phi * phi
        self._Sp = lam * self._Sp + phi
        self._S1 = lam * self._S1 + 1.0
        self._Spy = lam * self._Spy + phi * y
        self._Sy = lam * self._Sy + y
        self.samples += 1
        if self.intercept:
            det = self._Spp * self._S1 - self._Sp * self._Sp
            if det > 1e-12 * self._Spp * self._S1:
                self._m = (self._S1 * self._Spy - self._Sp * self._Sy) / det
                self._c = (self._Spp * self._Sy - self._Sp * self._Spy) / det
        elif self._Spp > 0.0:
            self._m = self._Spy / self._Spp

    def update(self, f_z, dt, vel_z=None, accel_z=None) -> None:
        f = _vec(f_z, self.n_agents, "f_z")
        dt = _check_dt(dt)
        F = float(np.sum(f))
        if self.regressor == "instantaneous":
            pair = _force_accel_pair(F, vel_z, accel_z, self._diff, self.n_agents, dt)
            if pair is not None:
                self._row(self.gravity + pair[1], pair[0])
            return
        # integrated momentum balance
        if self._k == 0:
            self._v0 = None if vel_z is None else _mean_vz(vel_z, self.n_agents)
            self._F_prev = F
            self._a_prev = None if accel_z is None else float(accel_z)
            self._k = 1
            return
        self._t += dt
        self._y += 0.5 * (F + self._F_prev) * dt
        self._F_prev = F
        if vel_z is not None and self._v0 is not None:
            dv = _mean_vz(vel_z, self.n_agents) - self._v0
        elif accel_z is not None:
            a = float(accel_z)
            self._dv += 0.5 * (a + (a if self._a_prev is None else self._a_prev)) * dt
            self._a_prev = a
            dv = self._dv
        else:
            dv = 0.0
        self._k += 1
        self._row(self.gravity * self._t + dv, self._y)

    @property
    def estimate(self) -> float:
        """Payload mass, kg (0 before the first regression row)."""
        return float(self._m)

    @property
    def intercept_value(self) -> float:
        """The fitted intercept c (N s for the integrated form, N for the instantaneous one)."""
        return float(self._c)

    @property
    def valid(self) -> bool:
        if self.samples < self.min_samples:
            return False
        if self.intercept:
            det = self._Spp * self._S1 - self._Sp * self._Sp
            return bool(det > 1e-9 * self._Spp * self._S1)
        return bool(self._Spp > 0.0)


class MassRef4Agent:
    """One agent's ref. [4]-type uniform-share mass estimator (reconstruction).

    ALGORITHM-NOTES.md 2.4 reconstructs [4] as a Slotine-Li adaptive law on the agent's payload
    share theta_i ~ c_i m_o with a consensus term and m_hat = N theta_i (uniform share). The
    controller regressor Y_i of [4] is not available outside its controller, so the regressor here
    is the agent's own vertical force balance: f_iz = theta_i Y, Y = g + a_z (g in hover):

        dtheta_i/dt = -gamma Y (Y theta_i - f_iz) - k_c sum_{j != i} (theta_i - theta_j).

    At equilibrium sum_i theta_i = sum_i f_iz / Y exactly, so with strong consensus every
    N theta_i tends to the true mass; each agent's own value is off by ~ gamma Y^2 (f_iz/Y -
    mean_j f_jz/Y) N / (gamma Y^2 + k_c N) when the shares are not uniform (an off-centre COM):
    the paper's point that [4] assumes a uniform mass distribution.

    Args: n_agents, agent_index, gravity, gamma (kg/(N s) per (m/s^2): default 1/g^2, a 1 s
    time constant), k_c (1/s, consensus gain), theta0 (kg, initial share), settle (s of updates
    before `valid`; default 3 time constants 3/(gamma g^2)).
    `update(f_z_own, theta_others, dt, accel_z=None)`: f_z_own N; theta_others (N,) kg (row i
    ignored, NaN = not received). Euler step clipped to dt (gamma Y^2 + k_c (N-1)) <= 1.
    `estimate`: N theta_i, kg; `theta`: theta_i, kg. `valid`: `settle` seconds of updates.
    """

    def __init__(self, n_agents: int, agent_index: int = 0, gravity: float = GRAVITY,
                 gamma: float | None = None, k_c: float = 2.0, theta0: float = 0.0,
                 settle: float | None = None) -> None:
        self.n_agents = _check_n(n_agents)
        if not 0 <= agent_index < self.n_agents:
            raise ValueError(f"agent_index must be in [0, {self.n_agents}), got {agent_index!r}")
        self.agent_index = int(agent_index)
        self.gravity = float(gravity)
        self.gamma = 1.0 / self.gravity ** 2 if gamma is None else float(gamma)
        if not self.gamma > 0.0:
            raise ValueError(f"gamma must be > 0, got {gamma!r}")
        if not k_c >= 0.0:
            raise ValueError(f"k_c must be >= 0 1/s, got {k_c!r}")
        self.k_c, self.theta0 = float(k_c), float(theta0)
        self.settle = 3.0 / (self.gamma * self.gravity ** 2) if settle is None else float(settle)
        self._others = np.arange(self.n_agents) != self.agent_index
        self.reset()

    def reset(self) -> None:
        self._theta = self.theta0
        self.elapsed = 0.0

    def update(self, f_z_own, theta_others, dt, accel_z=None) -> None:
        dt = _check_dt(dt)
        th = _vec(theta_others, self.n_agents, "theta_others")
        self._step(f_z_own, th, np.isfinite(th), dt, accel_z)

    def _step(self, f_z_own, th: np.ndarray, finite: np.ndarray, dt: float, accel_z) -> None:
        """`update` on checked inputs; finite = np.isfinite(th) (shared by a `MassRef4` team)."""
        ok = self._others & finite
        Y = self.gravity + (0.0 if accel_z is None else float(accel_z))
        n_nb = int(np.count_nonzero(ok))
        rate = -self.gamma * Y * (Y * self._theta - float(f_z_own))
        rate -= self.k_c * float((self._theta - th[ok]).sum())
        h = dt * (self.gamma * Y * Y + self.k_c * n_nb)
        self._theta += rate * dt * (1.0 if h <= 1.0 else 1.0 / h)
        self.elapsed += dt

    @property
    def theta(self) -> float:
        return float(self._theta)

    @property
    def estimate(self) -> float:
        """m_hat = N theta_i, kg."""
        return float(self.n_agents * self._theta)

    @property
    def valid(self) -> bool:
        return self.elapsed >= self.settle


class MassRef4:
    """The ref. [4] comparator run as a team: N `MassRef4Agent`s exchanging theta each step.

    Equivalent to N agents that each know only their own f_iz and receive the others' theta_j
    (all-to-all, one step of latency-free communication). Same `update(f_z, dt, vel_z=None,
    accel_z=None)` as the other mass estimators (vel_z unused: [4] runs on the hover regressor
    unless accel_z is given). `estimate`: agent `agent_index`'s N theta_i, kg; `estimates`: (N,)
    every agent's. `valid`: the agents' `settle` time has elapsed.
    Args: n_agents, agent_index (whose estimate is reported), gravity, gamma, k_c, theta0, settle.
    """

    def __init__(self, n_agents: int, agent_index: int = 0, gravity: float = GRAVITY,
                 gamma: float | None = None, k_c: float = 2.0, theta0: float = 0.0,
                 settle: float | None = None) -> None:
        self.n_agents = _check_n(n_agents)
        self.agents = [MassRef4Agent(n_agents, i, gravity, gamma, k_c, theta0, settle)
                       for i in range(self.n_agents)]
        if not 0 <= agent_index < self.n_agents:
            raise ValueError(f"agent_index must be in [0, {self.n_agents}), got {agent_index!r}")
        self.agent_index = int(agent_index)

    def reset(self) -> None:
        for a in self.agents:
            a.reset()

    def update(self, f_z, dt, vel_z=None, accel_z=None) -> None:
        f = _vec(f_z, self.n_agents, "f_z")
        dt = _check_dt(dt)
        th = np.array([a.theta for a in self.agents])
        finite = np.isfinite(th)
        for i, a in enumerate(self.agents):
            a._step(f[i], th, finite, dt, accel_z)

    @property
    def estimate(self) -> float:
        return self.agents[self.agent_index].estimate

    @property
    def estimates(self) -> np.ndarray:
        return np.array([a.estimate for a in self.agents])

    @property
    def valid(self) -> bool:
        return self.agents[self.agent_index].valid


# ---------------------------------------------------------------------------------------------
# force shares
# ---------------------------------------------------------------------------------------------
class ForceShares:
    """c_i = f_iz / sum_j f_jz (eq. 5 weights, Section 5.2), optionally low-passed.

    Args: n_agents, smoothing (s, on the f_z before the ratio), min_force (N, sum f_z needed).
    `update(f_z, dt)`; `estimate` (N,) shares (sum 1; the last valid value is held while sum f_z
    <= min_force; 1/N before any); `valid`: the last smoothed sum f_z > min_force.
    """

    def __init__(self, n_agents: int, smoothing: float = 0.0, min_force: float = 1e-3) -> None:
        self.n_agents = _check_n(n_agents)
        self.smoothing, self.min_force = _check_smoothing(smoothing), float(min_force)
        self.reset()

    def reset(self) -> None:
        self._lp = _Lowpass(self.smoothing)
        self._c = np.full(self.n_agents, 1.0 / self.n_agents)
        self._ok = False

    def update(self, f_z, dt, vel_z=None, accel_z=None) -> None:
        f = self._lp(_vec(f_z, self.n_agents, "f_z"), _check_dt(dt))
        tot = float(np.sum(f))
        self._ok = bool(tot > self.min_force)
        if self._ok:
            self._c = f / tot

    @property
    def estimate(self) -> np.ndarray:
        return self._c.copy()

    @property
    def valid(self) -> bool:
        return self._ok


# ---------------------------------------------------------------------------------------------
# centre of mass
# ---------------------------------------------------------------------------------------------
class _ComStatic:
    """Shared part of the closed-form COM estimators: low-passed statistics, one ratio."""

    def __init__(self, layout, smoothing: float = 0.0, min_force: float = 1e-3) -> None:
        self.layout = _check_layout(layout)
        self.n_agents = self.layout.shape[0]
        self._r = _centred(self.layout)
        self.smoothing, self.min_force = _check_smoothing(smoothing), float(min_force)
        self.reset()

    def reset(self) -> None:
        self._lp = _Lowpass(self.smoothing)
        self._o = np.zeros(2)
        self._ok = False

    def _stats(self, forces: np.ndarray, moments: np.ndarray | None) -> np.ndarray:
        raise NotImplementedError  # pragma: no cover

    def update(self, forces, moments, dt) -> None:
        f = _mat(forces, self.n_agents, "forces")
        m = None if moments is None else _mat(moments, self.n_agents, "moments")
        s = self._lp(self._stats(f, m), _check_dt(dt))
        self._ok = bool(s[2] > self.min_force)
        if self._ok:
            self._o = s[:2] / s[2]

    @property
    def estimate(self) -> np.ndarray:
        """(o_x, o_y), m, payload frame, from the geometric centroid (0 before valid)."""
        return self._o.copy()

    @property
    def valid(self) -> bool:
        """The last smoothed sum f_z > min_force (N)."""
        return self._ok


class ComEq33(_ComStatic):
    """Eq. 33 corrected (f_jz in both sums): o = sum f_jz r^g_j / sum f_jz; moments ignored.

    Correct for vertical forces without grasp moments. With a rigid grasp the moments carry part
    of the balance: for two agents on a bar with the COM off the bar's line, it returns 0 across
    the line. Args: layout (N, 3) m, smoothing (s), min_force (N).
    `update(forces, moments, dt)`: forces (N, 3) N in payload axes (only z used; moments may
    be None).
    """

    def _stats(self, f, m):
        fz = f[:, 2]
        return np.array([fz @ self._r[:, 0], fz @ self._r[:, 1], np.sum(fz)])


class ComMoment(_ComStatic):
    """Moment-inclusive static COM: o_x = (sum f_jz r_jx - sum m_jy) / sum f_jz,
    o_y = (sum f_jz r_jy + sum m_jx) / sum f_jz.

    From sum_j (r^g_j - o) x f_j + m_j = 0 (x and y rows). Exact for the flat payload
    (r^g_jz = o_z = 0) with any forces, as long as the payload's angular acceleration is
    negligible (the balance omits I dw/dt + w x I w). Args as `ComEq33`.
    `update(forces, moments, dt)`: forces, moments (N, 3) in payload axes (N, N m).
    """

    def _stats(self, f, m):
        if m is None:
            raise ValueError("moments (N, 3) are required by ComMoment")
        fz = f[:, 2]
        ms = m.sum(axis=0)
        return np.array([fz @ self._r[:, 0] - ms[1], fz @ self._r[:, 1] + ms[0], np.sum(fz)])


class ComFullWrench:
    """Full-wrench COM (ours): least squares over samples of sum_j ((r^g_j - o) x f_j + m_j) = 0.

    Per sample, with F = sum_j f_j and M = sum_j (r^g_j x f_j + m_j) (payload axes, about the
    centroid), the balance reads S(F) o = -M; accumulate A = sum w dt S(F)^T S(F),
    b = -sum w dt S(F)^T M (w: forgetting) and solve. Uses every component of every grasp
    wrench, including horizontal forces and all moments, so it does not need the flat-payload
    o_z = 0 to hold in its x/y rows; o_z itself is observable only when F changes direction in
    the payload frame (tilting), so by default o_z is fixed at `com_z` and (o_x, o_y) solved.
    Assumes negligible angular acceleration of the payload (quasi-static rotation).

    Args: layout (N, 3) m; forgetting (per-sample, (0, 1]); estimate_z (bool); com_z (m, the
    fixed o_z); min_samples; rel_floor (smallest eigenvalue / trace of the solved block for
    `valid`).
    `update(forces, moments, dt)` (N, 3) each, payload axes. `estimate`: (o_x, o_y) m;
    `offset`: (3,) o with o_z. `valid`: >= min_samples and the solved block well conditioned.
    """

    def __init__(self, layout, forgetting: float = 1.0, estimate_z: bool = False,
                 com_z: float = 0.0, min_samples: int = 1, rel_floor: float = 1e-6) -> None:
        self.layout = _check_layout(layout)
        self.n_agents = self.layout.shape[0]
        self._r = _centred(self.layout)
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        self.forgetting, self.estimate_z = float(forgetting), bool(estimate_z)
        self.com_z, self.min_samples, self.rel_floor = float(com_z), int(min_samples), float(rel_floor)
        self.reset()

    def reset(self) -> None:
        self._A = np.zeros((3, 3))
        self._b = np.zeros(3)
        self._o = np.array([0.0, 0.0, self.com_z])
        self._ok = False
        self.samples = 0

    def update(self, forces, moments, dt) -> None:
        f = _mat(forces, self.n_agents, "forces")
        m = _mat(moments, self.n_agents, "moments")
        dt = _check_dt(dt)
        F = f.sum(axis=0)
        r = self._r
        M = m.sum(axis=0) + np.array([
            r[:, 1] @ f[:, 2] - r[:, 2] @ f[:, 1],
            r[:, 2] @ f[:, 0] - r[:, 0] @ f[:, 2],
            r[:, 0] @ f[:, 1] - r[:, 1] @ f[:, 0]])
        if self.forgetting < 1.0:
            self._A *= self.forgetting
            self._b *= self.forgetting
        # S(F)^T S(F) = |F|^2 I - F F^T;  S(F)^T M = -F x M = M x F
        self._A += dt * (np.dot(F, F) * _I3 - F[:, None] * F)  # F[:, None] * F: np.outer's product
        self._b -= dt * np.array([M[1] * F[2] - M[2] * F[1], M[2] * F[0] - M[0] * F[2],
                                  M[0] * F[1] - M[1] * F[0]])
        self.samples += 1
        self._solve()

    def _solve(self) -> None:
        A, b = self._A, self._b
        if self.estimate_z:
            lam = np.linalg.eigvalsh(A)
            self._ok = bool(self.samples >= self.min_samples
                            and lam[0] > self.rel_floor * max(lam.sum(), 1e-300))
            if self._ok:
                self._o = np.linalg.solve(A, b)
            return
        B = A[:2, :2]
        rhs = b[:2] - A[:2, 2] * self.com_z
        det = B[0, 0] * B[1, 1] - B[0, 1] * B[1, 0]
        tr = B[0, 0] + B[1, 1]
        self._ok = bool(self.samples >= self.min_samples and det > (self.rel_floor * tr) * tr)
        if self._ok:
            self._o = np.array([(B[1, 1] * rhs[0] - B[0, 1] * rhs[1]) / det,
                                (B[0, 0] * rhs[1] - B[1, 0] * rhs[0]) / det, self.com_z])

    @property
    def estimate(self) -> np.ndarray:
        """(o_x, o_y), m, payload frame, from the geometric centroid."""
        return self._o[:2].copy()

    @property
    def offset(self) -> np.ndarray:
        """(3,) o, m (o_z = com_z unless estimate_z)."""
        return self._o.copy()

    @property
    def valid(self) -> bool:
        return self._ok
