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

Uncertainty (issue 17 item 6; docs/uncertainty.md)
---------------------------------------------------
Every stateful estimator has `std` (the standard error of `estimate`, same shape, same units;
inf where its data say nothing yet) and `converged` (`valid` and every component of `std` <=
`std_threshold`; defaults `MASS_STD_THRESHOLD` 0.05 kg, `COM_STD_THRESHOLD` 0.05 m,
`SHARE_STD_THRESHOLD` 0.05). `valid` is unchanged (excitation and sample counts only).
- Least-squares forms (`MassRLS`, `ComFullWrench`): sigma^2 (X^T X)^-1 from the normal equations
  and the residual variance at the estimate (details in each class).
- Instantaneous or recursive forms (`MassEq29`, `MassAccel`, `ComEq33`, `ComMoment`,
  `ForceShares`, `MassRef4`, `MassRef4Agent`): they keep no regression of their own (eq. 29 is
  one ratio per step), so the measure is the spread of the estimate itself over a sliding
  exponential window of `std_window` s (default 1 s; `_Spread`): an estimator without memory has
  an error made of this step's noise, and the spread of its recent values is that noise's
  standard deviation (not divided by the square root of the samples: the estimate is not their
  mean). A bias constant over the window (an observer lag during a steady acceleration, a model
  error) is not in it.

Batch axis (every stateful estimator; docs/ issue 16 contract)
--------------------------------------------------------------
`batch=None` (default): the single estimator above. `batch=B`: B independent estimators (rows;
the pipeline's row b = k N + i is agent i of team k) in one object: every input gets a leading
axis B - f_z, vel_z (B, N), forces, moments (B, N, 3), accel_z a number or (B,), MassRef4Agent's
f_z_own (B,) and theta_others (B, N) - and `estimate`, `valid` and the other properties return
(B, ...) arrays. `layout` may be (N, 3) or (B, N, 3), `agent_index` an int or (B,) ints; N,
dt and every option are common to the rows. `reset(rows=None)`: rows a (B,) bool mask, only those
rows restart. Each row computes exactly what the unbatched estimator computes from its inputs
(the unbatched one is the same code on one row); every data-dependent branch (min_force, free
fall, valid counts, the low-pass's first sample, the RLS solve, the central difference filling
up) is taken per row. One difference: a vel_z with no finite entry raises ValueError unbatched;
batched, it spoils only its row (NaN in that row's sums: its mass held and not valid until the
row's reset).
"""

from __future__ import annotations

import math

import numpy as np

from coop_aerial_env.batching import row_mask
from coop_aerial_env.sim.vehicle import GRAVITY

__all__ = [
    "COM_STD_THRESHOLD",
    "MASS_STD_THRESHOLD",
    "SHARE_STD_THRESHOLD",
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


# standard errors below which `converged` holds (module docstring "Uncertainty"): kg - 10 % of the
# scenarios' 0.5 kg payloads; m - a quarter of their 0.2 m COM offsets; force share (no unit) -
# a tenth of a two-agent team's 0.5.
MASS_STD_THRESHOLD = 0.05
COM_STD_THRESHOLD = 0.05
SHARE_STD_THRESHOLD = 0.05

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
    """r^g_j = l_j - l_bar of (..., N, 3) layouts (m, payload frame)."""
    return layout - layout.mean(axis=-2, keepdims=True)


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
# the batch axis of the stateful estimators
# ---------------------------------------------------------------------------------------------
def _check_batch(batch) -> int | None:
    if batch is None:
        return None
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch must be None or an integer >= 1, got {batch!r}")
    return int(batch)


def _check_layouts(layout, batch: int | None) -> np.ndarray:
    """`_check_layout`, or with a batch also (B, N, 3) (one layout per row), read-only."""
    lay = np.array(layout, dtype=float)
    if batch is not None and lay.ndim == 3:
        if lay.shape[0] != batch or lay.shape[2] != 3 or lay.shape[1] < 2 or not np.all(np.isfinite(lay)):
            raise ValueError(f"layout must be a finite (N, 3) or ({batch}, N, 3) array with N >= 2, "
                             f"got shape {lay.shape}")
    else:
        lay = _check_layout(lay)
    lay.setflags(write=False)
    return lay


def _check_index(agent_index, n: int, batch: int | None):
    """agent_index: an int in [0, N), or (batch=B only) a (B,) int array; as int or read-only array."""
    idx = np.asarray(agent_index)
    if idx.ndim == 0 or batch is None:
        if idx.ndim != 0 or not 0 <= agent_index < n:
            raise ValueError(f"agent_index must be in [0, {n}), got {agent_index!r}")
        return int(agent_index)
    if idx.shape != (batch,) or idx.dtype.kind not in "iu" or np.any((idx < 0) | (idx >= n)):
        raise ValueError(f"agent_index must be an int or ({batch},) ints in [0, {n}), got {agent_index!r}")
    idx = idx.astype(np.intp)
    idx.setflags(write=False)
    return idx


def _ratio(num: np.ndarray, den: np.ndarray, ok: np.ndarray, held: np.ndarray | None = None) -> np.ndarray:
    """num / den where ok (broadcast to num's shape), elsewhere `held` (None: 0), without the
    other rows' division warnings."""
    out = np.zeros(num.shape) if held is None else np.array(held, dtype=float)
    return np.divide(num, den, out=out, where=ok)


class _Rows:
    """The batch axis of a stateful estimator (issue 16): `batch` None - the unbatched API, inputs
    and outputs without a leading axis, the state held as one row - or B rows. Every per-row state
    is an ndarray attribute with the leading axis B (of the estimator or of a helper object)."""

    batch: int | None
    _nb: int

    def _set_batch(self, batch) -> None:
        self.batch = _check_batch(batch)
        self._nb = 1 if self.batch is None else self.batch

    def _mask(self, rows) -> np.ndarray:
        """(B,) bool of `reset(..., rows)`: None = every row."""
        if rows is not None and self.batch is None:
            raise ValueError("rows is for a batched estimator (batch=B); reset() restarts this one")
        return row_mask(rows, self._nb)

    def _in(self, x, tail: tuple, name: str) -> np.ndarray:
        """x as a float (B,) + tail array; unbatched x has the shape tail and gets the axis of one row."""
        a = np.asarray(x, dtype=float)
        if self.batch is None:
            if a.shape != tail:
                raise ValueError(f"{name} must be shape {tail}, currently {a.shape}")
            return a[None]
        if a.shape != (self._nb,) + tail:
            raise ValueError(f"{name} must be shape {(self._nb,) + tail}, currently {a.shape}")
        return a

    def _per_row(self, x, name: str) -> np.ndarray:
        """A per-row number (accel_z, f_z_own): a float (unbatched), a float or (B,) (batched) -> (B,)."""
        if self.batch is None:
            return np.array([float(x)])
        a = np.asarray(x, dtype=float)
        if a.shape not in ((), (self._nb,)):
            raise ValueError(f"{name} must be a number or shape ({self._nb},), currently {a.shape}")
        return np.array(np.broadcast_to(a, (self._nb,)))

    def _out(self, a: np.ndarray):
        """A (B, ...) state array as an output: a copy, or unbatched its row (a float / bool / int
        if the row is a number)."""
        if self.batch is None:
            return a[0].item() if a.ndim == 1 else a[0].copy()
        return a.copy()

    # -- uncertainty (module docstring "Uncertainty") --------------------------------------------
    std_threshold: float

    def _set_std_threshold(self, std_threshold, unit: str) -> None:
        if not std_threshold > 0.0:
            raise ValueError(f"std_threshold must be > 0 {unit}, got {std_threshold!r}")
        self.std_threshold = float(std_threshold)

    def _std_rows(self) -> np.ndarray:  # pragma: no cover - abstract
        """(B, ...) standard error of the estimate, the estimate's shape and units."""
        raise NotImplementedError

    @property
    def std(self):
        """Standard error of `estimate` (same shape and units; inf while unknown); batched (B, ...)."""
        return self._out(self._std_rows())

    @property
    def converged(self):
        """`valid` and every component of `std` <= `std_threshold`; bool, batched (B,)."""
        valid = np.reshape(np.asarray(self.valid, dtype=bool), (self._nb,))
        std = self._std_rows().reshape(self._nb, -1)
        return self._out(valid & np.all(std <= self.std_threshold, axis=1))


# ---------------------------------------------------------------------------------------------
# helpers for the stateful estimators (arrays (B, ...), one row per estimator)
# ---------------------------------------------------------------------------------------------
class _Lowpass:
    """First-order low-pass of B statistics vectors (B, k): x_f += dt / (tau + dt) (x - x_f);
    tau = 0: x. A row's first sample after its reset is taken as it is."""

    def __init__(self, tau: float, shape: tuple) -> None:
        self.tau = tau
        self.value = np.zeros(shape)
        self.fresh = np.ones(shape[0], dtype=bool)  # rows without a sample since their reset

    def reset(self, rows: np.ndarray) -> None:
        self.fresh[rows] = True

    def __call__(self, x: np.ndarray, dt: float, take: np.ndarray | None = None) -> np.ndarray:
        """Filter x (B, k) over dt (s); take (B,) bool: the rows that take the sample (None: all)."""
        if self.tau == 0.0:
            new = np.array(x, dtype=float)
        else:
            new = np.where(self.fresh[:, None], x, self.value + (dt / (self.tau + dt)) * (x - self.value))
        if take is None:
            self.value = new
            self.fresh[:] = False
        else:
            self.value = np.where(take[:, None], new, self.value)
            self.fresh &= ~take
        return self.value


def _check_window(window) -> float:
    if not window > 0.0:
        raise ValueError(f"std_window must be > 0 s, got {window!r}")
    return float(window)


class _Spread:
    """The spread of B estimate vectors (B, k) over an exponential window of `window` s: per row,
    with weights w = lam^age (lam = window / (window + dt)), the weighted mean and variance,
    corrected for the window's few samples (reliability weights: var / (1 - sum w^2 / (sum w)^2),
    so that one sample gives inf, not 0). `std` (B, k); `reset(rows)`; `push(x, dt, take)`."""

    def __init__(self, window: float, shape: tuple) -> None:
        self.window = window
        self.s0 = np.zeros(shape[0])    # sum w
        self.t2 = np.zeros(shape[0])    # sum w^2
        self.s1 = np.zeros(shape)       # sum w x
        self.s2 = np.zeros(shape)       # sum w x^2

    def reset(self, rows: np.ndarray) -> None:
        for a in (self.s0, self.t2, self.s1, self.s2):
            a[rows] = 0.0

    def push(self, x: np.ndarray, dt: float, take: np.ndarray | None = None) -> None:
        """Add the estimates x (B, k) of the rows `take` ((B,) bool; None: all), held for dt s."""
        lam = self.window / (self.window + dt)
        s0, t2 = lam * self.s0 + 1.0, (lam * lam) * self.t2 + 1.0
        s1, s2 = lam * self.s1 + x, lam * self.s2 + x * x
        if take is None:
            self.s0, self.t2, self.s1, self.s2 = s0, t2, s1, s2
        else:
            t1 = take[:, None]
            self.s0, self.t2 = np.where(take, s0, self.s0), np.where(take, t2, self.t2)
            self.s1, self.s2 = np.where(t1, s1, self.s1), np.where(t1, s2, self.s2)

    @property
    def std(self) -> np.ndarray:
        have = self.s0 > 0.0
        s0 = np.where(have, self.s0, 1.0)
        corr = 1.0 - self.t2 / (s0 * s0)  # 0 for one sample
        ok = (have & (corr > 1e-12))[:, None]
        mean = self.s1 / s0[:, None]
        var = np.maximum(self.s2 / s0[:, None] - mean * mean, 0.0) / np.where(ok, corr[:, None], 1.0)
        out = np.where(ok, np.sqrt(var), np.inf)
        return np.where(np.isnan(out), np.inf, out)


class _VerticalAccel:
    """Per row, the central difference of the mean vertical grasp-point velocity, one step behind.

    push(F, vbar, dt) -> (F_{k-1}, a_{k-1}, have), (B,) each (N, m/s^2, bool); have: the row has
    had three samples since its reset. a_{k-1} = (vbar_k - vbar_{k-2}) / (dt_k + dt_{k-1})
    (second-order accurate at t_{k-1}), paired with the force of the same instant.
    """

    def __init__(self, nb: int) -> None:
        self._v = np.zeros((nb, 3))   # vbar (m/s) of the last three samples, oldest first
        self._f = np.zeros((nb, 3))   # sum f_z (N) of the same samples
        self._dt = np.zeros((nb, 3))  # their dt (s)
        self._count = np.zeros(nb, dtype=np.int64)  # samples since the row's reset, at most 3

    def reset(self, rows: np.ndarray) -> None:
        self._count[rows] = 0

    def push(self, F: np.ndarray, vbar: np.ndarray, dt: float):
        v, f, h = np.empty_like(self._v), np.empty_like(self._f), np.empty_like(self._dt)
        v[:, :2], f[:, :2], h[:, :2] = self._v[:, 1:], self._f[:, 1:], self._dt[:, 1:]
        v[:, 2], f[:, 2], h[:, 2] = vbar, F, dt
        self._v, self._f, self._dt = v, f, h
        self._count = np.minimum(self._count + 1, 3)
        a = (self._v[:, 2] - self._v[:, 0]) / (self._dt[:, 2] + self._dt[:, 1])
        return self._f[:, 1].copy(), a, self._count == 3


def _mean_vz(est: _Rows, vel_z, need: np.ndarray | None = None) -> np.ndarray:
    """(B,) mean of each row's finite vertical grasp-point velocities (m/s; NaN = missing).
    Unbatched, no finite entry is a ValueError (when `need`, (1,) bool, says the mean is used);
    batched, such a row's mean is NaN (it spoils only that row's estimator, until its reset)."""
    v = est._in(vel_z, (est.n_agents,), "vel_z")
    ok = np.isfinite(v)
    count = ok.sum(axis=1)
    if est.batch is None and count[0] == 0 and (need is None or need[0]):
        raise ValueError(f"vel_z has no finite entry: {v[0]}")
    return np.divide(np.where(ok, v, 0.0).sum(axis=1), count, out=np.full(len(v), np.nan), where=count > 0)


def _force_accel_pair(est: _Rows, F: np.ndarray, vel_z, accel_z, diff: _VerticalAccel, dt: float):
    """(sum f_z, a_z, have), (B,) each, of one sample for the acceleration-aware mass forms; have
    is False while a row's central difference fills up: accel_z if given (no delay), else the
    central difference of the mean vertical grasp-point velocity (`_VerticalAccel`, one step
    behind), else hover (a_z = 0). Shared by `MassAccel` and `MassRLS(regressor="instantaneous")`."""
    if accel_z is not None:
        return F, est._per_row(accel_z, "accel_z"), np.ones(len(F), dtype=bool)
    if vel_z is not None:
        return diff.push(F, _mean_vz(est, vel_z), dt)
    return F, np.zeros(len(F)), np.ones(len(F), dtype=bool)


def _filtered_ratio(lp: _Lowpass, F: np.ndarray, G: np.ndarray, dt: float, gravity: float,
                    take: np.ndarray | None = None):
    """Low-pass (F, G) (B,) together (the rows `take`, None: all) and return (F_f, G_f, F_f / G_f,
    ok), ok False (ratio 0) where G_f <= 0.1 g, near free fall, where the ratio means nothing.
    Shared by `MassEq29` and `MassAccel`."""
    x = np.empty((len(F), 2))
    x[:, 0], x[:, 1] = F, G
    s = lp(x, dt, take)
    F_f, G_f = s[:, 0].copy(), s[:, 1].copy()
    ok = G_f > 0.1 * gravity
    return F_f, G_f, _ratio(F_f, G_f, ok), ok


def _check_gravity(gravity) -> float:
    if not gravity > 0.0:
        raise ValueError(f"gravity must be > 0 m/s^2, got {gravity!r}")
    return float(gravity)


# ---------------------------------------------------------------------------------------------
# mass
# ---------------------------------------------------------------------------------------------
class MassEq29(_Rows):
    """Eq. 29 corrected: m = sum_j f_jz / g in hover, sum_j f_jz / (g + accel_z) outside it.

    Assumes the grasp forces carry the whole payload (no other contact) and, without accel_z, a
    payload at rest or in uniform motion. Paired in the paper with the super-twisting observer's
    forces; the same object fed with the first-order observer's forces is the [14] comparator.

    Args: n_agents (N), gravity (m/s^2), smoothing (s, first-order low-pass on sum f_z and the
    divisor; 0 = the instantaneous value, as the paper), printed (divide by N as printed: for the
    errata check only), min_samples (updates before `valid`), batch (None or B rows).

    `update(f_z, dt, vel_z=None, accel_z=None)`: f_z (N,) N, world-vertical grasp forces on the
    payload (vel_z unused); accel_z m/s^2 or None. Batched: f_z (B, N), accel_z a number or (B,).
    `estimate`: kg (float; batched (B,)). `valid`: at least `min_samples` updates and the
    (smoothed) sum f_z > 0. `reset(rows=None)`: batched, rows a (B,) bool mask.
    `std`: kg, the spread of the estimate over the last ~`std_window` s (module docstring
    "Uncertainty"; inf before two estimates); `converged`: `valid` and std <= std_threshold (kg).
    """

    def __init__(self, n_agents: int, gravity: float = GRAVITY, smoothing: float = 0.0,
                 printed: bool = False, min_samples: int = 1, batch: int | None = None,
                 std_window: float = 1.0, std_threshold: float = MASS_STD_THRESHOLD) -> None:
        self.n_agents = _check_n(n_agents)
        self.gravity, self.smoothing = _check_gravity(gravity), _check_smoothing(smoothing)
        self.printed, self.min_samples = bool(printed), int(min_samples)
        self._set_batch(batch)
        self._set_std_threshold(std_threshold, "kg")
        self.std_window = _check_window(std_window)
        nb = self._nb
        self._spread = _Spread(self.std_window, (nb, 1))
        self._lp = _Lowpass(self.smoothing, (nb, 2))
        self._m = np.zeros(nb)        # kg
        self._sum = np.zeros(nb)      # N, smoothed sum f_z
        self._samples = np.zeros(nb, dtype=np.int64)
        self.reset()

    def reset(self, rows=None) -> None:
        r = self._mask(rows)
        self._lp.reset(r)
        self._spread.reset(r)
        self._m[r] = 0.0
        self._sum[r] = 0.0
        self._samples[r] = 0

    def update(self, f_z, dt, vel_z=None, accel_z=None) -> None:
        f = self._in(f_z, (self.n_agents,), "f_z")
        dt = _check_dt(dt)
        G = np.full(self._nb, self.gravity) if accel_z is None else self.gravity + self._per_row(accel_z, "accel_z")
        # eq. 29: m = sum_j f_jz / (g + a_z)
        self._sum, _, m, ok = _filtered_ratio(self._lp, f.sum(axis=1), G, dt, self.gravity)
        self._m = np.where(ok, m / (self.n_agents if self.printed else 1), self._m)
        self._samples += 1
        self._spread.push(self._m[:, None], dt, ok)

    def _std_rows(self) -> np.ndarray:
        return self._spread.std[:, 0]

    @property
    def samples(self):
        """Updates since reset (int; batched (B,))."""
        return self._out(self._samples)

    @property
    def estimate(self):
        """Payload mass, kg."""
        return self._out(self._m)

    @property
    def valid(self):
        return self._out((self._samples >= self.min_samples) & (self._sum > 0.0))


class MassAccel(_Rows):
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

    Args: n_agents, gravity, smoothing (s), min_samples (paired samples before `valid`), batch.
    `update(f_z, dt, vel_z=None, accel_z=None)`: f_z (N,) N; vel_z (N,) m/s world-vertical
    (NaN = missing); without vel_z and accel_z the sample counts as hover (a_z = 0). Batched:
    f_z, vel_z (B, N), accel_z a number or (B,); a row whose vel_z has no finite entry is held
    and not valid until its reset (unbatched: a ValueError). `estimate`: kg (sum f_z / g until the first paired
    sample). `valid`: >= min_samples paired samples and g + a_z (smoothed) > 0.1 g (no free fall).
    `std`: kg, the spread of the estimate over the last ~`std_window` s (module docstring
    "Uncertainty"; inf before two estimates); `converged`: `valid` and std <= std_threshold (kg).
    """

    def __init__(self, n_agents: int, gravity: float = GRAVITY, smoothing: float = 0.2,
                 min_samples: int = 3, batch: int | None = None, std_window: float = 1.0,
                 std_threshold: float = MASS_STD_THRESHOLD) -> None:
        self.n_agents = _check_n(n_agents)
        self.gravity, self.smoothing = _check_gravity(gravity), _check_smoothing(smoothing)
        self.min_samples = int(min_samples)
        self._set_batch(batch)
        self._set_std_threshold(std_threshold, "kg")
        self.std_window = _check_window(std_window)
        nb = self._nb
        self._spread = _Spread(self.std_window, (nb, 1))
        self._lp = _Lowpass(self.smoothing, (nb, 2))
        self._diff = _VerticalAccel(nb)
        self._m = np.zeros(nb)  # kg
        self._G = np.zeros(nb)  # m/s^2, smoothed g + a_z
        self._samples = np.zeros(nb, dtype=np.int64)
        self.reset()

    def reset(self, rows=None) -> None:
        r = self._mask(rows)
        self._lp.reset(r)
        self._diff.reset(r)
        self._spread.reset(r)
        self._m[r] = 0.0
        self._G[r] = 0.0
        self._samples[r] = 0

    def update(self, f_z, dt, vel_z=None, accel_z=None) -> None:
        f = self._in(f_z, (self.n_agents,), "f_z")
        dt = _check_dt(dt)
        F = f.sum(axis=1)
        F_pair, a, have = _force_accel_pair(self, F, vel_z, accel_z, self._diff, dt)
        m = np.where(~have & (self._samples == 0), F / self.gravity, self._m)
        _, G, ratio, ok = _filtered_ratio(self._lp, F_pair, self.gravity + a, dt, self.gravity, have)
        self._G = np.where(have, G, self._G)
        self._m = np.where(have & ok, ratio, m)
        self._samples += have
        self._spread.push(self._m[:, None], dt, have & ok)

    def _std_rows(self) -> np.ndarray:
        return self._spread.std[:, 0]

    @property
    def samples(self):
        """Paired samples since reset (int; batched (B,))."""
        return self._out(self._samples)

    @property
    def estimate(self):
        """Payload mass, kg."""
        return self._out(self._m)

    @property
    def valid(self):
        return self._out((self._samples >= self.min_samples) & (self._G > 0.1 * self.gravity))


class MassRLS(_Rows):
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
    before `valid`), batch.
    `update(f_z, dt, vel_z=None, accel_z=None)`: as `MassAccel` (f_z N, vel_z m/s, accel_z
    m/s^2; batched (B, N), (B, N), (B,)). `estimate`: kg; `intercept_value`: c (N s or N).
    `valid`: >= min_samples rows and a well-conditioned normal matrix.

    `std` (kg): the least-squares standard error of m from the normal equations and the residuals
    at the estimate, RSS = sum w (y - m phi - c)^2 (sums kept beside the fit, w the forgetting
    weights, W2 = sum w^2):
    - "instantaneous": sigma^2 [(X^T X)^-1]_mm, sigma^2 = RSS / (W1 - p) * W2 / W1 (p = 1 or 2
      parameters, W1 = sum w): the textbook form for uncorrelated residuals.
    - "integrated": the residual of an integrated balance is the integral of the force noise, a
      random walk from the first sample, Cov(e_k, e_l) = sigma_w^2 min(t_k, t_l), for which the
      textbook form would be far too small. So Cov(theta) = sigma_w^2 H^-1 D H^-1 with H = X^T W X,
      D = X^T W min(t_k, t_l) W X (its three entries summed recursively: a new row's pairs with the
      old rows need only sum w phi t and sum w t) and sigma_w^2 = RSS / (sum w t - tr(H^-1 D)),
      N^2 s - the force noise's long-run power, correlation included: E[RSS] = sigma_w^2 tr((I - P)
      min(t_k, t_l)) with P the fit's projection (for w = 1; the same formula with forgetting), and
      the fit absorbs a large part of a random walk (about 4/5 of it for phi ~ g t), so dividing by
      sum w t alone would make the std ~2x too small.
    inf before p + 1 rows. `converged`: `valid` and std <= std_threshold (kg).
    """

    def __init__(self, n_agents: int, gravity: float = GRAVITY, forgetting: float = 1.0,
                 intercept: bool = False, regressor: str = "integrated",
                 min_samples: int = 10, batch: int | None = None,
                 std_threshold: float = MASS_STD_THRESHOLD) -> None:
        self.n_agents = _check_n(n_agents)
        gravity = _check_gravity(gravity)
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        if regressor not in ("integrated", "instantaneous"):
            raise ValueError(f"regressor must be 'integrated' or 'instantaneous', got {regressor!r}")
        self.gravity, self.forgetting = gravity, float(forgetting)
        self.intercept, self.regressor = bool(intercept), regressor
        self.min_samples = int(min_samples)
        self._set_batch(batch)
        nb = self._nb
        # normal equations [[Spp, Sp], [Sp, S1]] [m, c] = [Spy, Sy], per row
        self._Spp, self._Sp, self._S1, self._Spy, self._Sy = (np.zeros(nb) for _ in range(5))
        self._m, self._c = np.zeros(nb), np.zeros(nb)  # kg; N s (integrated) or N
        self._samples = np.zeros(nb, dtype=np.int64)   # regression rows
        self._k = np.zeros(nb, dtype=np.int64)         # updates (integrated form)
        self._t = np.zeros(nb)                         # s since the first sample
        self._y = np.zeros(nb)                         # N s, int sum f_z dt
        self._F_prev = np.zeros(nb)                    # N, the previous sum f_z
        self._v0 = np.zeros(nb)                        # m/s, vbar_z of the first sample ...
        self._has_v0 = np.zeros(nb, dtype=bool)        # ... if it had vel_z
        self._dv = np.zeros(nb)                        # m/s, int a_z dt (accel_z given)
        self._a_prev = np.zeros(nb)                    # m/s^2, the previous accel_z ...
        self._has_a_prev = np.zeros(nb, dtype=bool)    # ... if there was one
        self._diff = _VerticalAccel(nb)
        self._set_std_threshold(std_threshold, "kg")
        # the uncertainty's sums (`std`): sum w y^2, sum w^2; integrated: D's entries, sum w phi t, sum w t
        self._Syy, self._W2 = np.zeros(nb), np.zeros(nb)
        self._Dpp, self._Dp1, self._D11, self._Pt, self._T1 = (np.zeros(nb) for _ in range(5))
        self.reset()

    def reset(self, rows=None) -> None:
        r = self._mask(rows)
        for a in (self._Spp, self._Sp, self._S1, self._Spy, self._Sy, self._m, self._c, self._t, self._y,
                  self._F_prev, self._v0, self._dv, self._a_prev, self._Syy, self._W2, self._Dpp, self._Dp1,
                  self._D11, self._Pt, self._T1):
            a[r] = 0.0
        self._samples[r] = 0
        self._k[r] = 0
        self._has_v0[r] = False
        self._has_a_prev[r] = False
        self._diff.reset(r)

    def _row(self, phi: np.ndarray, y: np.ndarray, take: np.ndarray) -> None:
        """Add the regression row y = m phi (+ c) ((B,) each) to the rows `take`; solve them."""
        lam = self.forgetting

        def acc(S, x):
            return np.where(take, lam * S + x, S)

        self._Spp = acc(self._Spp, phi * phi)
        self._Sp = acc(self._Sp, phi)
        self._S1 = acc(self._S1, 1.0)
        self._Spy = acc(self._Spy, phi * y)
        self._Sy = acc(self._Sy, y)
        self._Syy = acc(self._Syy, y * y)
        self._W2 = np.where(take, (lam * lam) * self._W2 + 1.0, self._W2)
        if self.regressor == "integrated":  # the random walk's min(t_k, t_l) sums, this row at t
            t = self._t
            lam2 = lam * lam
            self._Dpp = np.where(take, lam2 * self._Dpp + 2.0 * lam * phi * self._Pt + phi * phi * t, self._Dpp)
            self._Dp1 = np.where(take, lam2 * self._Dp1 + lam * (phi * self._T1 + self._Pt) + phi * t, self._Dp1)
            self._D11 = np.where(take, lam2 * self._D11 + 2.0 * lam * self._T1 + t, self._D11)
            self._Pt = np.where(take, lam * self._Pt + phi * t, self._Pt)
            self._T1 = np.where(take, lam * self._T1 + t, self._T1)
        self._samples += take
        if self.intercept:
            det = self._Spp * self._S1 - self._Sp * self._Sp
            ok = take & (det > 1e-12 * self._Spp * self._S1)
            self._m = _ratio(self._S1 * self._Spy - self._Sp * self._Sy, det, ok, self._m)
            self._c = _ratio(self._Spp * self._Sy - self._Sp * self._Spy, det, ok, self._c)
        else:
            ok = take & (self._Spp > 0.0)
            self._m = _ratio(self._Spy, self._Spp, ok, self._m)

    def update(self, f_z, dt, vel_z=None, accel_z=None) -> None:
        f = self._in(f_z, (self.n_agents,), "f_z")
        dt = _check_dt(dt)
        F = f.sum(axis=1)
        if self.regressor == "instantaneous":
            F_pair, a, have = _force_accel_pair(self, F, vel_z, accel_z, self._diff, dt)
            self._row(self.gravity + a, F_pair, have)
            return
        # integrated momentum balance: int_0^t sum f_z dt = m (g t + vbar_z(t) - vbar_z(0)) (+ c)
        first = self._k == 0  # a row's first sample anchors the integral
        later = ~first
        vbar = None if vel_z is None else _mean_vz(self, vel_z, need=first | self._has_v0)
        a = None if accel_z is None else self._per_row(accel_z, "accel_z")
        if vbar is not None:
            self._v0 = np.where(first, vbar, self._v0)
        self._has_v0 = np.where(first, vbar is not None, self._has_v0)
        self._t = np.where(later, self._t + dt, self._t)
        self._y = np.where(later, self._y + 0.5 * (F + self._F_prev) * dt, self._y)
        self._F_prev = F
        dv = np.zeros(self._nb)  # hover: vbar_z(t) - vbar_z(0) = 0
        by_velocity = later & self._has_v0 if vbar is not None else np.zeros(self._nb, dtype=bool)
        if vbar is not None:
            dv = np.where(by_velocity, vbar - self._v0, dv)
        if a is not None:  # trapezoid integral of accel_z where there is no velocity anchor
            by_accel = later & ~by_velocity
            prev = np.where(self._has_a_prev, self._a_prev, a)
            self._dv = np.where(by_accel, self._dv + 0.5 * (a + prev) * dt, self._dv)
            self._a_prev = np.where(by_accel | first, a, self._a_prev)
            self._has_a_prev |= by_accel | first
            dv = np.where(by_accel, self._dv, dv)
        else:
            self._has_a_prev &= ~first
        self._k += 1
        self._row(self.gravity * self._t + dv, self._y, later)

    @property
    def samples(self):
        """Regression rows since reset (int; batched (B,))."""
        return self._out(self._samples)

    @property
    def estimate(self):
        """Payload mass, kg (0 before the first regression row)."""
        return self._out(self._m)

    def _std_rows(self) -> np.ndarray:
        m, c = self._m, (self._c if self.intercept else np.zeros(self._nb))
        rss = (self._Syy - 2.0 * (m * self._Spy + c * self._Sy) + m * m * self._Spp + 2.0 * m * c * self._Sp
               + c * c * self._S1)
        rss = np.maximum(rss, 0.0)
        p = 2 if self.intercept else 1
        W1 = self._S1
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            det = self._Spp * self._S1 - self._Sp * self._Sp if self.intercept else self._Spp
            if self.regressor == "instantaneous":
                s2 = rss / (W1 - p) * self._W2 / W1
                var = s2 * (self._S1 / det if self.intercept else 1.0 / self._Spp)
            else:
                if self.intercept:  # tr(H^-1 D), the part of the random walk the fit absorbs
                    absorbed = (self._S1 * self._Dpp - 2.0 * self._Sp * self._Dp1 + self._Spp * self._D11) / det
                else:
                    absorbed = self._Dpp / self._Spp
                left = self._T1 - absorbed
                sig2w = np.where(left > 0.0, rss / left, np.inf)  # N^2 s
                if self.intercept:
                    h0, h1 = self._S1 / det, -self._Sp / det
                    var = sig2w * (h0 * h0 * self._Dpp + 2.0 * h0 * h1 * self._Dp1 + h1 * h1 * self._D11)
                else:
                    var = sig2w * self._Dpp / (self._Spp * self._Spp)
            std = np.sqrt(np.maximum(var, 0.0))
        ok = (self._samples > p) & (det > 0.0) & np.isfinite(std)
        return np.where(ok, std, np.inf)

    @property
    def intercept_value(self):
        """The fitted intercept c (N s for the integrated form, N for the instantaneous one)."""
        return self._out(self._c)

    @property
    def valid(self):
        ok = self._samples >= self.min_samples
        if self.intercept:
            det = self._Spp * self._S1 - self._Sp * self._Sp
            ok &= det > 1e-9 * self._Spp * self._S1
        else:
            ok &= self._Spp > 0.0
        return self._out(ok)


def _ref4_params(gravity, gamma, k_c, theta0, settle) -> tuple[float, float, float, float, float]:
    """Checked (gravity, gamma, k_c, theta0, settle) of the ref. [4] estimators (their defaults)."""
    gravity = float(gravity)
    gamma = 1.0 / gravity ** 2 if gamma is None else float(gamma)
    if not gamma > 0.0:
        raise ValueError(f"gamma must be > 0, got {gamma!r}")
    if not k_c >= 0.0:
        raise ValueError(f"k_c must be >= 0 1/s, got {k_c!r}")
    settle = 3.0 / (gamma * gravity ** 2) if settle is None else float(settle)
    return gravity, gamma, float(k_c), float(theta0), settle


def _ref4_step(theta, f_own, th, ok, Y, dt: float, gamma: float, k_c: float) -> np.ndarray:
    """One Euler step of the ref. [4] law: the new shares theta (..., kg) from theta (...), the own
    vertical grasp forces f_own (..., N), the received shares th (..., N) with ok (..., N) the
    ones that count (neighbours, finite) and the regressor Y = g + a_z (..., m/s^2):

        dtheta/dt = -gamma Y (Y theta - f_own) - k_c sum_{j ok} (theta - theta_j),

    the step clipped to dt (gamma Y^2 + k_c n_ok) <= 1."""
    n_nb = ok.sum(axis=-1)
    rate = -gamma * Y * (Y * theta - f_own)
    rate = rate - k_c * np.where(ok, theta[..., None] - th, 0.0).sum(axis=-1)
    h = dt * (gamma * Y * Y + k_c * n_nb)
    scale = np.ones(np.shape(h))
    np.divide(1.0, h, out=scale, where=h > 1.0)
    return theta + rate * dt * scale


class MassRef4Agent(_Rows):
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

    Args: n_agents, agent_index (an int; batched also a (B,) int array, one agent per row),
    gravity, gamma (kg/(N s) per (m/s^2): default 1/g^2, a 1 s time constant), k_c (1/s,
    consensus gain), theta0 (kg, initial share), settle (s of updates before `valid`; default 3
    time constants 3/(gamma g^2)), batch.
    `update(f_z_own, theta_others, dt, accel_z=None)`: f_z_own N (world-vertical grasp force on
    the payload); theta_others (N,) kg (row i ignored, NaN = not received); accel_z m/s^2.
    Batched: f_z_own (B,), theta_others (B, N), accel_z a number or (B,). Euler step clipped to
    dt (gamma Y^2 + k_c (N-1)) <= 1. `estimate`: N theta_i, kg; `theta`: theta_i, kg; `elapsed`:
    s of updates. `valid`: `settle` seconds of updates.
    `std`: kg, the spread of the estimate N theta_i over the last ~`std_window` s (module
    docstring "Uncertainty": a recursive law converging from theta0 shows its approach as spread
    while the approach is fast against the window); `converged`: `valid` and std <= std_threshold.
    """

    def __init__(self, n_agents: int, agent_index=0, gravity: float = GRAVITY,
                 gamma: float | None = None, k_c: float = 2.0, theta0: float = 0.0,
                 settle: float | None = None, batch: int | None = None, std_window: float = 1.0,
                 std_threshold: float = MASS_STD_THRESHOLD) -> None:
        self.n_agents = _check_n(n_agents)
        self._set_batch(batch)
        self._set_std_threshold(std_threshold, "kg")
        self.std_window = _check_window(std_window)
        self._spread = _Spread(self.std_window, (self._nb, 1))
        self.agent_index = _check_index(agent_index, self.n_agents, self.batch)
        self.gravity, self.gamma, self.k_c, self.theta0, self.settle = _ref4_params(
            gravity, gamma, k_c, theta0, settle)
        others = np.arange(self.n_agents) != np.reshape(self.agent_index, (-1, 1))  # (1 or B, N)
        others.setflags(write=False)
        self._others = others
        self._theta = np.zeros(self._nb)    # kg
        self._elapsed = np.zeros(self._nb)  # s
        self.reset()

    def reset(self, rows=None) -> None:
        r = self._mask(rows)
        self._theta[r] = self.theta0
        self._elapsed[r] = 0.0
        self._spread.reset(r)

    def update(self, f_z_own, theta_others, dt, accel_z=None) -> None:
        dt = _check_dt(dt)
        th = self._in(theta_others, (self.n_agents,), "theta_others")
        f = self._per_row(f_z_own, "f_z_own")
        Y = self.gravity + (np.zeros(self._nb) if accel_z is None else self._per_row(accel_z, "accel_z"))
        self._theta = _ref4_step(self._theta, f, th, self._others & np.isfinite(th), Y, dt, self.gamma, self.k_c)
        self._elapsed += dt
        self._spread.push(self.n_agents * self._theta[:, None], dt)

    def _std_rows(self) -> np.ndarray:
        return self._spread.std[:, 0]

    @property
    def theta(self):
        return self._out(self._theta)

    @property
    def elapsed(self):
        return self._out(self._elapsed)

    @property
    def estimate(self):
        """m_hat = N theta_i, kg."""
        return self._out(self.n_agents * self._theta)

    @property
    def valid(self):
        return self._out(self._elapsed >= self.settle)


class MassRef4(_Rows):
    """The ref. [4] comparator run as a team: N agents (the law of `MassRef4Agent`) exchanging
    theta each step.

    Equivalent to N agents that each know only their own f_iz and receive the others' theta_j
    (all-to-all, one step of latency-free communication). Same `update(f_z, dt, vel_z=None,
    accel_z=None)` as the other mass estimators (vel_z unused: [4] runs on the hover regressor
    unless accel_z is given). `estimate`: agent `agent_index`'s N theta_i, kg; `estimates`: (N,)
    every agent's. `valid`: the agents' `settle` time has elapsed. Batched: B teams, f_z (B, N),
    accel_z a number or (B,), agent_index an int or (B,) (whose estimate each row reports);
    `estimate` (B,), `estimates` (B, N).
    Args: n_agents, agent_index, gravity, gamma, k_c, theta0, settle (as `MassRef4Agent`), batch,
    std_window, std_threshold. `std`, `converged`: as `MassRef4Agent`'s, of `estimate`.
    """

    def __init__(self, n_agents: int, agent_index=0, gravity: float = GRAVITY,
                 gamma: float | None = None, k_c: float = 2.0, theta0: float = 0.0,
                 settle: float | None = None, batch: int | None = None, std_window: float = 1.0,
                 std_threshold: float = MASS_STD_THRESHOLD) -> None:
        self.n_agents = _check_n(n_agents)
        self.gravity, self.gamma, self.k_c, self.theta0, self.settle = _ref4_params(
            gravity, gamma, k_c, theta0, settle)
        self._set_batch(batch)
        self._set_std_threshold(std_threshold, "kg")
        self.std_window = _check_window(std_window)
        self._spread = _Spread(self.std_window, (self._nb, 1))
        self.agent_index = _check_index(agent_index, self.n_agents, self.batch)
        others = ~np.eye(self.n_agents, dtype=bool)  # [i, j]: agent i counts theta_j
        others.setflags(write=False)
        self._others = others
        self._theta = np.zeros((self._nb, self.n_agents))  # kg, every agent's share
        self._elapsed = np.zeros(self._nb)                  # s
        self._rows = np.arange(self._nb)
        self._rows.setflags(write=False)
        self.reset()

    def reset(self, rows=None) -> None:
        r = self._mask(rows)
        self._theta[r] = self.theta0
        self._elapsed[r] = 0.0
        self._spread.reset(r)

    def update(self, f_z, dt, vel_z=None, accel_z=None) -> None:
        f = self._in(f_z, (self.n_agents,), "f_z")
        dt = _check_dt(dt)
        Y = self.gravity + (np.zeros(self._nb) if accel_z is None else self._per_row(accel_z, "accel_z"))
        th = self._theta  # (B, N): agent i receives every theta_j of the previous step
        ok = self._others & np.isfinite(th)[:, None, :]  # (B, N, N)
        self._theta = _ref4_step(th, f, th[:, None, :], ok, Y[:, None], dt, self.gamma, self.k_c)
        self._elapsed += dt
        self._spread.push(self.n_agents * self._theta[self._rows, self.agent_index][:, None], dt)

    def _std_rows(self) -> np.ndarray:
        return self._spread.std[:, 0]

    @property
    def estimate(self):
        return self._out(self.n_agents * self._theta[self._rows, self.agent_index])

    @property
    def estimates(self):
        return self._out(self.n_agents * self._theta)

    @property
    def valid(self):
        return self._out(self._elapsed >= self.settle)


# ---------------------------------------------------------------------------------------------
# force shares
# ---------------------------------------------------------------------------------------------
class ForceShares(_Rows):
    """c_i = f_iz / sum_j f_jz (eq. 5 weights, Section 5.2), optionally low-passed.

    Args: n_agents, smoothing (s, on the f_z before the ratio), min_force (N, sum f_z needed), batch.
    `update(f_z, dt)`: f_z (N,) N world-vertical (batched (B, N)); `estimate` (N,) shares (sum 1;
    the last valid value is held while sum f_z <= min_force; 1/N before any; batched (B, N));
    `valid`: the last smoothed sum f_z > min_force.
    `std` (N,): each share's spread over the last ~`std_window` s (module docstring
    "Uncertainty"); `converged`: `valid` and every std <= std_threshold (default
    `SHARE_STD_THRESHOLD`).
    """

    def __init__(self, n_agents: int, smoothing: float = 0.0, min_force: float = 1e-3,
                 batch: int | None = None, std_window: float = 1.0,
                 std_threshold: float = SHARE_STD_THRESHOLD) -> None:
        self.n_agents = _check_n(n_agents)
        self.smoothing, self.min_force = _check_smoothing(smoothing), float(min_force)
        self._set_batch(batch)
        self._set_std_threshold(std_threshold, "(share)")
        self.std_window = _check_window(std_window)
        self._spread = _Spread(self.std_window, (self._nb, self.n_agents))
        self._lp = _Lowpass(self.smoothing, (self._nb, self.n_agents))
        self._c = np.zeros((self._nb, self.n_agents))
        self._ok = np.zeros(self._nb, dtype=bool)
        self.reset()

    def reset(self, rows=None) -> None:
        r = self._mask(rows)
        self._lp.reset(r)
        self._spread.reset(r)
        self._c[r] = 1.0 / self.n_agents
        self._ok[r] = False

    def update(self, f_z, dt, vel_z=None, accel_z=None) -> None:
        f = self._lp(self._in(f_z, (self.n_agents,), "f_z"), _check_dt(dt))
        tot = f.sum(axis=1)[:, None]
        ok = tot > self.min_force  # eq. 5: c_i = f_iz / sum_j f_jz
        self._ok = ok[:, 0]
        self._c = _ratio(f, tot, ok, self._c)
        self._spread.push(self._c, dt, self._ok)

    def _std_rows(self) -> np.ndarray:
        return self._spread.std

    @property
    def estimate(self):
        return self._out(self._c)

    @property
    def valid(self):
        return self._out(self._ok)


# ---------------------------------------------------------------------------------------------
# centre of mass
# ---------------------------------------------------------------------------------------------
def _layout_arms(layout: np.ndarray) -> np.ndarray:
    """r^g_j = l_j - l_bar (m, payload frame) of (N, 3) or (B, N, 3) layouts, as (1 or B, N, 3)."""
    lay = layout if layout.ndim == 3 else layout[None]
    r = _centred(lay)
    r.setflags(write=False)
    return r


class _ComStatic(_Rows):
    """Shared part of the closed-form COM estimators: low-passed statistics, one ratio."""

    def __init__(self, layout, smoothing: float = 0.0, min_force: float = 1e-3,
                 batch: int | None = None, std_window: float = 1.0,
                 std_threshold: float = COM_STD_THRESHOLD) -> None:
        self._set_batch(batch)
        self._set_std_threshold(std_threshold, "m")
        self.std_window = _check_window(std_window)
        self._spread = _Spread(self.std_window, (self._nb, 2))
        self.layout = _check_layouts(layout, self.batch)
        self.n_agents = self.layout.shape[-2]
        self._r = _layout_arms(self.layout)
        self.smoothing, self.min_force = _check_smoothing(smoothing), float(min_force)
        self._lp = _Lowpass(self.smoothing, (self._nb, 3))
        self._o = np.zeros((self._nb, 2))
        self._ok = np.zeros(self._nb, dtype=bool)
        self.reset()

    def reset(self, rows=None) -> None:
        r = self._mask(rows)
        self._lp.reset(r)
        self._spread.reset(r)
        self._o[r] = 0.0
        self._ok[r] = False

    def _stats(self, forces: np.ndarray, moments: np.ndarray | None) -> np.ndarray:
        """(B, 3): the numerators of o_x, o_y and their denominator sum f_z."""
        raise NotImplementedError  # pragma: no cover

    def update(self, forces, moments, dt) -> None:
        f = self._in(forces, (self.n_agents, 3), "forces")
        m = None if moments is None else self._in(moments, (self.n_agents, 3), "moments")
        s = self._lp(self._stats(f, m), _check_dt(dt))
        ok = s[:, 2:] > self.min_force
        self._ok = ok[:, 0]
        self._o = _ratio(s[:, :2], s[:, 2:], ok, self._o)
        self._spread.push(self._o, _check_dt(dt), self._ok)

    def _std_rows(self) -> np.ndarray:
        """(B, 2) m: the spread of (o_x, o_y) over the last ~`std_window` s (module docstring)."""
        return self._spread.std

    @property
    def estimate(self):
        """(o_x, o_y), m, payload frame, from the geometric centroid (0 before valid)."""
        return self._out(self._o)

    @property
    def valid(self):
        """The last smoothed sum f_z > min_force (N)."""
        return self._out(self._ok)


class ComEq33(_ComStatic):
    """Eq. 33 corrected (f_jz in both sums): o = sum f_jz r^g_j / sum f_jz; moments ignored.

    Correct for vertical forces without grasp moments. With a rigid grasp the moments carry part
    of the balance: for two agents on a bar with the COM off the bar's line, it returns 0 across
    the line. Args: layout (N, 3) m (batched also (B, N, 3)), smoothing (s), min_force (N), batch,
    std_window (s), std_threshold (m, default `COM_STD_THRESHOLD`). `std` (2,) m:
    sqrt(spread^2 + gap^2) per component - the spread of the estimate over the last ~std_window s
    (module docstring "Uncertainty") and, when `update` gets the moments, the gap the moments eq.
    33 drops make, (-sum m_jy, sum m_jx) / sum f_jz (`ComMoment` minus this estimate), averaged
    over the same window: the residual of the complete static balance at eq. 33's estimate, a
    data-driven bound of its bias (measured: 0.08 m median error, noise-free, two_bar with the
    tree grasp, where the spread alone read 0.006 m); `converged`.
    `update(forces, moments, dt)`: forces (N, 3) N in payload axes (only z used; moments may
    be None); batched (B, N, 3). `estimate` (2,) m, payload frame (batched (B, 2)).
    """

    def __init__(self, layout, smoothing: float = 0.0, min_force: float = 1e-3,
                 batch: int | None = None, std_window: float = 1.0,
                 std_threshold: float = COM_STD_THRESHOLD) -> None:
        super().__init__(layout, smoothing, min_force, batch, std_window, std_threshold)
        self._gap = _Spread(self.std_window, (self._nb, 2))  # its windowed mean: the moments' gap, m

    def reset(self, rows=None) -> None:
        super().reset(rows)
        if hasattr(self, "_gap"):
            self._gap.reset(self._mask(rows))

    def update(self, forces, moments, dt) -> None:
        super().update(forces, moments, dt)
        if moments is not None:
            f = self._in(forces, (self.n_agents, 3), "forces")
            m = self._in(moments, (self.n_agents, 3), "moments")
            fz, ms = f[:, :, 2].sum(axis=1), m.sum(axis=1)
            gap = np.stack([_ratio(-ms[:, 1], fz, self._ok), _ratio(ms[:, 0], fz, self._ok)], axis=1)
            self._gap.push(gap, _check_dt(dt), self._ok)

    def _std_rows(self) -> np.ndarray:
        spread = self._spread.std
        s0 = self._gap.s0
        have = s0 > 0.0
        gap = self._gap.s1 / np.where(have, s0, 1.0)[:, None]
        return np.where(have[:, None], np.sqrt(spread * spread + gap * gap), spread)

    def _stats(self, f, m):
        fz, r = f[:, :, 2], self._r
        # eq. 33: o = sum_j f_jz r^g_j / sum_j f_jz
        return np.stack([(fz * r[:, :, 0]).sum(axis=1), (fz * r[:, :, 1]).sum(axis=1), fz.sum(axis=1)], axis=1)


class ComMoment(_ComStatic):
    """Moment-inclusive static COM: o_x = (sum f_jz r_jx - sum m_jy) / sum f_jz,
    o_y = (sum f_jz r_jy + sum m_jx) / sum f_jz.

    From sum_j (r^g_j - o) x f_j + m_j = 0 (x and y rows). Exact for the flat payload
    (r^g_jz = o_z = 0) with any forces, as long as the payload's angular acceleration is
    negligible (the balance omits I dw/dt + w x I w). Args as `ComEq33`.
    `update(forces, moments, dt)`: forces, moments (N, 3) in payload axes (N, N m); batched
    (B, N, 3) each.
    """

    def _stats(self, f, m):
        if m is None:
            raise ValueError("moments (N, 3) are required by ComMoment")
        fz, r = f[:, :, 2], self._r
        ms = m.sum(axis=1)
        return np.stack([(fz * r[:, :, 0]).sum(axis=1) - ms[:, 1], (fz * r[:, :, 1]).sum(axis=1) + ms[:, 0],
                         fz.sum(axis=1)], axis=1)


class ComFullWrench(_Rows):
    """Full-wrench COM (ours): least squares over samples of sum_j ((r^g_j - o) x f_j + m_j) = 0.

    Per sample, with F = sum_j f_j and M = sum_j (r^g_j x f_j + m_j) (payload axes, about the
    centroid), the balance reads S(F) o = -M; accumulate A = sum w dt S(F)^T S(F),
    b = -sum w dt S(F)^T M (w: forgetting) and solve. Uses every component of every grasp
    wrench, including horizontal forces and all moments, so it does not need the flat-payload
    o_z = 0 to hold in its x/y rows; o_z itself is observable only when F changes direction in
    the payload frame (tilting), so by default o_z is fixed at `com_z` and (o_x, o_y) solved.
    Assumes negligible angular acceleration of the payload (quasi-static rotation).

    Args: layout (N, 3) m (batched also (B, N, 3)); forgetting (per-sample, (0, 1]); estimate_z
    (bool); com_z (m, the fixed o_z); min_samples; rel_floor (smallest eigenvalue / trace of the
    solved block for `valid`); batch.
    `update(forces, moments, dt)` (N, 3) each, N and N m, payload axes (batched (B, N, 3)).
    `estimate`: (o_x, o_y) m; `offset`: (3,) o with o_z (payload frame, from the centroid).
    `valid`: >= min_samples and the solved block well conditioned (a row whose sums are not
    finite is not valid).
    `std` (2,) m: the least-squares standard error, sigma^2 [A_s^-1]_aa on the solved block A_s
    (2 x 2, or 3 x 3 with estimate_z) with sigma^2 = RSS / (3 W1 - p) * W2 / W1, RSS = sum w dt
    |S(F) o + M|^2 at the estimate (the three moment rows of each sample; p solved components;
    W1, W2 the sums of the forgetting weights and of their squares); inf while not valid. One
    sigma^2 is pooled over the three moment rows: where their noise differs (two agents on a bar:
    the moment about the bar's axis carries the long arms' force noise, the other row hardly any)
    the std is too large for the component the quiet row fixes (measured 3.9x on
    tests/test_uncertainty.py's bar) and somewhat small for the other (0.86x there).
    `converged`: `valid` and every std <= std_threshold (m, default `COM_STD_THRESHOLD`).
    """

    def __init__(self, layout, forgetting: float = 1.0, estimate_z: bool = False,
                 com_z: float = 0.0, min_samples: int = 1, rel_floor: float = 1e-6,
                 batch: int | None = None, std_threshold: float = COM_STD_THRESHOLD) -> None:
        self._set_batch(batch)
        self._set_std_threshold(std_threshold, "m")
        self.layout = _check_layouts(layout, self.batch)
        self.n_agents = self.layout.shape[-2]
        self._r = _layout_arms(self.layout)
        if not 0.0 < forgetting <= 1.0:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        self.forgetting, self.estimate_z = float(forgetting), bool(estimate_z)
        self.com_z, self.min_samples, self.rel_floor = float(com_z), int(min_samples), float(rel_floor)
        nb = self._nb
        self._A = np.zeros((nb, 3, 3))  # N^2 s
        self._b = np.zeros((nb, 3))     # N^2 m s
        self._o = np.zeros((nb, 3))     # m
        self._ok = np.zeros(nb, dtype=bool)
        self._samples = np.zeros(nb, dtype=np.int64)
        # the uncertainty's sums (`std`): sum w dt |M|^2 (N^2 m^2 s), sum w, sum w^2
        self._QM, self._W1, self._W2 = np.zeros(nb), np.zeros(nb), np.zeros(nb)
        self.reset()

    def reset(self, rows=None) -> None:
        r = self._mask(rows)
        self._A[r] = 0.0
        self._b[r] = 0.0
        self._QM[r], self._W1[r], self._W2[r] = 0.0, 0.0, 0.0
        self._o[r] = (0.0, 0.0, self.com_z)
        self._ok[r] = False
        self._samples[r] = 0

    def update(self, forces, moments, dt) -> None:
        f = self._in(forces, (self.n_agents, 3), "forces")
        m = self._in(moments, (self.n_agents, 3), "moments")
        dt = _check_dt(dt)
        F = f.sum(axis=1)  # (B, 3) resultant grasp force, N
        r = self._r

        def arm(a, b):  # sum_j r_ja f_jb
            return (r[:, :, a] * f[:, :, b]).sum(axis=1)

        # M = sum_j (r^g_j x f_j + m_j), N m about the centroid
        M = m.sum(axis=1) + np.stack([arm(1, 2) - arm(2, 1), arm(2, 0) - arm(0, 2), arm(0, 1) - arm(1, 0)], axis=1)
        if self.forgetting < 1.0:
            self._A = self._A * self.forgetting
            self._b = self._b * self.forgetting
        # S(F)^T S(F) = |F|^2 I - F F^T;  S(F)^T M = -F x M = M x F
        FF = (F * F).sum(axis=1)
        self._A = self._A + dt * (FF[:, None, None] * _I3 - F[:, :, None] * F[:, None, :])
        self._b = self._b - dt * np.stack([M[:, 1] * F[:, 2] - M[:, 2] * F[:, 1], M[:, 2] * F[:, 0] - M[:, 0] * F[:, 2],
                                           M[:, 0] * F[:, 1] - M[:, 1] * F[:, 0]], axis=1)
        f = self.forgetting
        self._QM = f * self._QM + dt * (M[:, 0] * M[:, 0] + M[:, 1] * M[:, 1] + M[:, 2] * M[:, 2])
        self._W1, self._W2 = f * self._W1 + 1.0, (f * f) * self._W2 + 1.0
        self._samples += 1
        self._solve()

    def _std_rows(self) -> np.ndarray:
        A, b, o = self._A, self._b, self._o
        Ao = (A @ o[:, :, None])[:, :, 0]
        rss = np.maximum(self._QM - 2.0 * (o[:, 0] * b[:, 0] + o[:, 1] * b[:, 1] + o[:, 2] * b[:, 2])
                         + (o[:, 0] * Ao[:, 0] + o[:, 1] * Ao[:, 1] + o[:, 2] * Ao[:, 2]), 0.0)
        p = 3 if self.estimate_z else 2
        dof = 3.0 * self._W1 - p
        ok = self._ok & (dof >= 1.0)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            s2 = rss / dof * self._W2 / self._W1
            if self.estimate_z:
                d = np.stack([np.linalg.inv(A[k]).diagonal() if ok[k] else np.full(3, np.inf)
                              for k in range(self._nb)])[:, :2]
            else:
                B = A[:, :2, :2]
                det = B[:, 0, 0] * B[:, 1, 1] - B[:, 0, 1] * B[:, 1, 0]
                d = np.stack([B[:, 1, 1] / det, B[:, 0, 0] / det], axis=1)
            std = np.sqrt(np.maximum(s2[:, None] * d, 0.0))
        return np.where(ok[:, None] & np.isfinite(std), std, np.inf)

    def _solve(self) -> None:
        A, b = self._A, self._b
        enough = self._samples >= self.min_samples
        if self.estimate_z:
            finite = np.isfinite(A).all(axis=(1, 2))
            lam = np.full((self._nb, 3), np.nan)
            if finite.any():
                lam[finite] = np.linalg.eigvalsh(A[finite])
            ok = enough & (lam[:, 0] > self.rel_floor * np.maximum(lam.sum(axis=1), 1e-300))
            if ok.any():
                self._o[ok] = np.linalg.solve(A[ok], b[ok][:, :, None])[:, :, 0]
            self._ok = ok
            return
        B = A[:, :2, :2]
        rhs = b[:, :2] - A[:, :2, 2] * self.com_z
        det = B[:, 0, 0] * B[:, 1, 1] - B[:, 0, 1] * B[:, 1, 0]
        tr = B[:, 0, 0] + B[:, 1, 1]
        ok = enough & (det > (self.rel_floor * tr) * tr)
        o = np.stack([_ratio(B[:, 1, 1] * rhs[:, 0] - B[:, 0, 1] * rhs[:, 1], det, ok),
                      _ratio(B[:, 0, 0] * rhs[:, 1] - B[:, 1, 0] * rhs[:, 0], det, ok),
                      np.full(self._nb, self.com_z)], axis=1)
        self._o = np.where(ok[:, None], o, self._o)
        self._ok = ok

    @property
    def samples(self):
        """Updates since reset (int; batched (B,))."""
        return self._out(self._samples)

    @property
    def estimate(self):
        """(o_x, o_y), m, payload frame, from the geometric centroid."""
        return self._out(self._o[:, :2])

    @property
    def offset(self):
        """(3,) o, m (o_z = com_z unless estimate_z)."""
        return self._out(self._o)

    @property
    def valid(self):
        return self._out(self._ok)
