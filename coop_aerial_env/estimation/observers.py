"""External generalized-force observers for one aerial manipulator (paper Section 4, eqs. 21-27).

Both observers estimate tau_ext (8,), the generalized force that the environment (here: the grasped
payload) applies to the robot, from the robot-only model (SPEC "Seed errata": p = M v with
Pinocchio's M, C, g of one vehicle WITHOUT payload - the decentralized D_i of eq. 8 already contains
the payload and would leave nothing to estimate). They use the momentum balance

    dp/dt = tau + tau_ext + C(q, v)^T v - g(q),       p = M(q) v,

which holds in Pinocchio's free-flyer coordinates because dM/dt = C + C^T. All vectors are in those
coordinates (see `coop_aerial_env.dynamics.robot_model`): q (9,), v (8,) with the base twist in base
axes; tau, tau_ext (8,) = [base force (N), base torque (N m), both in base axes at the base origin,
joint torques (N m)]. `grasp_wrench` (in `grasp_wrench.py`) turns tau_ext_hat into the grasp wrench.

Discretisation (both observers run at the control rate, the env's `control_hz`: 120 Hz by default):

- `tau_applied` passed to `update` is the generalized force that acted over the interval since the
  previous update (a zero-order hold: the command computed at the previous tick; in `thrust` mode
  use tau = B u with the rotor thrusts actually applied). Its integral is then exact: tau * dt.
- The model term beta = C^T v - g is integrated with the trapezoidal rule from its values at the two
  ends of the interval.
- The first-order observer's own feedback term is integrated with the trapezoidal rule too, which
  makes the update the bilinear (Tustin) map of dr/dt = K (tau_ext - r): stable for any K dt, and
  exact in steady state.
- The super-twisting observer takes an implicit (backward) Euler step of its correction terms, in
  closed form per component (the implicit discretisation of sliding-mode systems: V. Acary and
  B. Brogliato, "Implicit Euler numerical scheme and chattering-free implementation of sliding mode
  systems", Systems & Control Letters 59 (2010) 284-293): stable for any step, no numerical
  chattering with the exact sign function, and, noise-free, it reaches the discrete sliding set p~ = 0, where sigma is the mean tau_ext over the
  last interval implied by the momentum balance. `substeps` > 1 splits each interval into equal
  implicit sub-steps against linearly interpolated p and beta: not needed for stability (default 1;
  in our test flights it was no more accurate, the interpolation of p being only first order).

Batch axis (issue 16): `batch=None` (default) observes one vehicle as above; `batch=B` observes B
vehicles (rows) at once - q (B, 9), v (B, 8), tau_applied (B, 8), tau_ext_hat (B, 8) - with a
model that forms the terms of every row, `observer_terms(q, v) -> (p (B, 8), beta (B, 8))`
(`BatchRobotModel`), or with the terms passed in: `update(..., terms=(p, beta))` and
`reset(q, v, rows=None, terms=None)` (the pipeline forms them once for both observers).
`reset(..., rows=mask)` restarts only the rows of a (B,) bool mask. Every operation is per row and
per component, so each row gives exactly what an unbatched observer gives on its inputs (the
unbatched observer is the same code on one row).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.batching import row_mask
from coop_aerial_env.dynamics.robot_model import RobotModel

__all__ = [
    "DEFAULT_DERIVATIVE_BOUND",
    "DEFAULT_FIRST_ORDER_GAIN",
    "MomentumObserver",
    "SuperTwistingGains",
    "SuperTwistingObserver",
]

NV = RobotModel.nv

# 1/s, every component. ALGORITHM-NOTES sections 5 and 6: the first-order observer's error grows in
# proportion to K (measurement noise of p goes straight through r = K (p - ...)); at the paper's
# noise levels K = 1 gave the smallest mass error of the gains tried (K = 1 / 3 / 10: 0.042 / 0.125 /
# 0.431 kg mean error). The price is a 1 s time constant (lag error ~ |d tau_ext/dt| / K).
DEFAULT_FIRST_ORDER_GAIN = 1.0

# Bound L on |d tau_ext / dt| per component, used for the super-twisting defaults (ALGORITHM-NOTES
# section 5: S1 = 1.1 L, T1 = 1.5 sqrt(L); "L ~ 2-5 for the force coordinates"). Forces: 2 N/s, a
# slowly varying payload share (the small end of the range did best at the larger noise level
# there). Torque and joint rows: tau = r x f changes by r x df/dt (0.2 m x 2 N/s, the base-to-gripper
# and shoulder-to-gripper lever) plus dr/dt x f (an arm moving at ~1 rad/s, |dr/dt| ~ 0.2 m/s, under a
# ~2.5 N load): ~1 N m/s; the elbow has half the lever. Measured in tests/test_observers.py's
# flight (2.6 N at the gripper, arm swinging): L = 0.4 N m/s for those rows left 0.06 N m of
# tracking error, 1 N m/s 0.008 N m, with the same noise-driven error at the paper's noise.
DEFAULT_DERIVATIVE_BOUND = (2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0, 0.5)

# Linear part of the super-twisting observer, every component (ALGORITHM-NOTES section 5): S2 = 10
# 1/s^2 and T2 = 2 sqrt(S2) 1/s, a critically damped error dynamics with natural frequency 3.2 rad/s.
DEFAULT_S2 = 10.0


def _per_component(x, name: str, *, positive: bool = False) -> np.ndarray:
    """A scalar or (8,) array of finite non-negative (or positive) values as a read-only (8,) array."""
    a = np.asarray(x, dtype=float)
    a = np.full(NV, float(a)) if a.ndim == 0 else a.copy()
    if a.shape != (NV,):
        raise ValueError(f"{name} must be a scalar or shape ({NV},), currently {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a < 0.0) or (positive and np.any(a == 0.0)):
        kind = "positive" if positive else "non-negative"
        raise ValueError(f"{name} must be finite and {kind}, currently {a}")
    a.setflags(write=False)
    return a


def _dt(dt) -> float:
    dt = float(dt)
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt must be a positive number of seconds, currently {dt}")
    return dt


def _check_batch(batch) -> int | None:
    if batch is None:
        return None
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ValueError(f"batch must be None or an integer >= 1, got {batch!r}")
    return int(batch)


class _MomentumBalance:
    """Shared part of both observers: the model terms p = M v and beta = C^T v - g at each update;
    over one interval the model predicts the momentum increment tau * dt + dt/2 (beta_prev + beta).

    The state is held per row, arrays (B, 8) (unbatched: one row); the rows never mix."""

    def __init__(self, model, batch: int | None):
        self.batch = _check_batch(batch)
        self._nb = 1 if self.batch is None else self.batch
        if self.batch is None:
            if not isinstance(model, RobotModel):
                raise TypeError(f"model must be a RobotModel, currently {type(model).__name__}")
        elif model is not None and not callable(getattr(model, "observer_terms", None)):
            raise TypeError(f"model must have observer_terms(q, v) (a BatchRobotModel) or be None with "
                            f"batch={self.batch}, currently {type(model).__name__}")
        self.model = model
        nb = self._nb
        self._started = np.zeros(nb, dtype=bool)  # rows reset at least once
        self._beta_prev = np.zeros((nb, NV))      # beta at the previous update (N, N m)
        self._estimate = np.zeros((nb, NV))       # tau_ext_hat (N, N m)

    def model_terms(self, q, v) -> tuple[np.ndarray, np.ndarray]:
        """(p, beta) of the state (q, v): p = M(q) v (N s, N m s) and beta = C(q, v)^T v - g(q)
        (N, N m), Pinocchio coordinates. Unbatched q (9,), v (8,) -> (8,) each from the
        `RobotModel`; batched q (B, 9), v (B, 8) -> (B, 8) each from `model.observer_terms`."""
        if self.batch is None:
            v = np.asarray(v, dtype=float)
            p = self.model.momentum(q, v)
            beta = self.model.coriolis(q, v).T @ v - self.model.gravity(q)
            return p, beta
        if self.model is None:
            raise ValueError(f"{type(self).__name__} has no model (model=None): pass terms=(p, beta)")
        return self.model.observer_terms(q, v)

    _terms = model_terms  # the name HEAD's pipeline.py calls

    def _mask(self, rows) -> np.ndarray:
        """(B,) bool of `reset(..., rows)`: None = every row."""
        if rows is not None and self.batch is None:
            raise ValueError("rows is for a batched observer (batch=B); reset(q, v) restarts this one")
        return row_mask(rows, self._nb)

    def _rows_of(self, x, n: int, name: str) -> np.ndarray:
        """x as (B, n) floats: unbatched (n,) gets the axis of one row."""
        a = np.asarray(x, dtype=float)
        shape = (n,) if self.batch is None else (self._nb, n)
        if a.shape != shape:
            raise ValueError(f"{name} must be shape {shape}, currently {a.shape}")
        return a[None] if self.batch is None else a

    def _terms_rows(self, q, v, terms, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(p, beta) as (B, 8) arrays of our own: `terms` if given, else `model_terms(q, v)` (of the
        rows `rows` only, when some rows are left out; the others' entries are then 0)."""
        if terms is None and rows is not None and not rows.all():
            q, v = self._rows_of(q, RobotModel.nq, "q"), self._rows_of(v, NV, "v")
            p, beta = np.zeros((self._nb, NV)), np.zeros((self._nb, NV))
            if rows.any():
                p[rows], beta[rows] = self.model_terms(q[rows], v[rows])
            return p, beta
        p, beta = self.model_terms(q, v) if terms is None else terms
        return self._rows_of(p, NV, "p").copy(), self._rows_of(beta, NV, "beta").copy()

    def reset(self, q, v, rows=None, terms=None) -> None:
        """Start from the state (q (9,), v (8,)); batched q (B, 9), v (B, 8) and only the rows of
        the (B,) bool mask `rows` (None: all). terms: `model_terms(q, v)` if already formed."""
        mask = self._mask(rows)
        p, beta = self._terms_rows(q, v, terms, mask)
        self._restart(mask, p, beta)
        self._beta_prev[mask] = beta[mask]
        self._estimate[mask] = 0.0
        self._started |= mask

    def _restart(self, mask: np.ndarray, p: np.ndarray, beta: np.ndarray) -> None:
        raise NotImplementedError  # pragma: no cover

    def update(self, q, v, tau_applied, dt, terms=None) -> np.ndarray:
        """Advance by dt (s) to the measured state (q (9,), v (8,)); `tau_applied` (8,) is the
        generalized force held over that interval (N, N m; Pinocchio coordinates). Batched: q
        (B, 9), v, tau_applied (B, 8). terms: `model_terms(q, v)` if already formed (the pipeline
        forms them once for both observers), else None. Returns tau_ext_hat (8,) or (B, 8)."""
        if not self._started.all():
            rows = "" if self.batch is None else f" (rows {np.flatnonzero(~self._started).tolist()})"
            raise RuntimeError(f"{type(self).__name__}.update called before reset(q, v){rows}")
        dt = _dt(dt)
        tau = np.asarray(tau_applied, dtype=float)
        if tau.shape != ((NV,) if self.batch is None else (self._nb, NV)):
            shape = f"({NV},)" if self.batch is None else f"({self._nb}, {NV})"
            raise ValueError(f"tau_applied must be shape {shape}, currently {tau.shape}")
        p, beta = self._terms_rows(q, v, terms)
        beta_prev, self._beta_prev = self._beta_prev, beta
        self._advance(p, tau[None] if self.batch is None else tau, beta_prev, beta, dt)
        return self.tau_ext_hat

    def _update(self, q, v, tau_applied, dt, terms) -> np.ndarray:
        """`update(q, v, tau_applied, dt, terms=terms)` (the call of HEAD's pipeline.py)."""
        return self.update(q, v, tau_applied, dt, terms=terms)

    def _advance(self, p, tau, beta_prev, beta, dt: float) -> None:
        raise NotImplementedError  # pragma: no cover

    @property
    def tau_ext_hat(self) -> np.ndarray:
        """(8,) latest estimate of tau_ext (N, N m), Pinocchio coordinates; zeros after reset.
        Batched (B, 8)."""
        return self._estimate[0].copy() if self.batch is None else self._estimate.copy()


class MomentumObserver(_MomentumBalance):
    """First-order generalized-momentum observer (paper eqs. 21-24, robot-only model; De Luca type).

    Residual r = K_o (p(t) - p(0) - int_0^t (tau + C^T v - g + r) ds), so that dr/dt = K_o (tau_ext - r):
    each component of r is tau_ext low-passed with time constant 1/K_o.

    Args:
        model: the vehicle's `RobotModel` (no payload); batched: an object with
            `observer_terms(q, v) -> (p, beta)` over rows (`BatchRobotModel`), or None if every
            `reset` and `update` is given `terms`.
        gain: K_o, 1/s, a scalar or one value per component (8,); default `DEFAULT_FIRST_ORDER_GAIN`
            = 1 s^-1 (see its comment: smallest noise-driven error at the paper's noise levels).
        batch: None (one vehicle) or B (B vehicles, rows; every array gets a leading axis B).

    Usage: `reset(q, v)` once, then `update(q, v, tau_applied, dt)` every control tick.
    """

    def __init__(self, model, gain=DEFAULT_FIRST_ORDER_GAIN, batch: int | None = None):
        super().__init__(model, batch)
        self.gain = _per_component(gain, "gain", positive=True)
        self._z = np.zeros((self._nb, NV))  # model-predicted momentum p(0) + int (tau + beta + r)

    def _restart(self, mask, p, beta) -> None:
        self._z[mask] = p[mask]  # r = 0

    def _advance(self, p, tau, beta_prev, beta, dt) -> None:
        # eqs. 21-24 discretised: z_k = z_prev + tau dt + dt/2 (beta_prev + beta) + dt/2 (r_prev + r_k),
        # r_k = K (p_k - z_k) (trapezoid; the bilinear map of dr/dt = K (tau_ext - r)):
        z_star = self._z + tau * dt + 0.5 * dt * (beta_prev + beta + self._estimate)
        c = 0.5 * dt * self.gain
        self._z = (z_star + c * p) / (1.0 + c)
        self._estimate = self.gain * (p - self._z)


@dataclasses.dataclass(frozen=True)
class SuperTwistingGains:
    """Gains of the super-twisting observer, one value per component of tau_ext (8,).

    Units per component (force rows N, torque/joint rows N m; p in N s or N m s):
        t1: gain of |p~|^(1/2) sgn(p~), (unit of p)^(1/2) / s.
        t2: linear gain of p~, 1/s.
        s1: gain of sgn(p~) in d(sigma)/dt, unit of tau / s; must exceed the bound L on |d tau_ext/dt|.
        s2: linear gain of p~ in d(sigma)/dt, 1/s^2.
    """

    t1: np.ndarray
    t2: np.ndarray
    s1: np.ndarray
    s2: np.ndarray

    def __post_init__(self):
        for name in ("t1", "t2", "s2"):
            object.__setattr__(self, name, _per_component(getattr(self, name), name))
        object.__setattr__(self, "s1", _per_component(self.s1, "s1", positive=True))

    @classmethod
    def from_derivative_bound(
        cls, derivative_bound=DEFAULT_DERIVATIVE_BOUND, s2=DEFAULT_S2
    ) -> "SuperTwistingGains":
        """Levant-type rule S1 = 1.1 L, T1 = 1.5 sqrt(L) for |d tau_ext/dt| <= L (per component, scalar
        or (8,)), with the linear part S2 = s2, T2 = 2 sqrt(S2) (critically damped)."""
        L = _per_component(derivative_bound, "derivative_bound", positive=True)
        s2 = _per_component(s2, "s2")
        return cls(t1=1.5 * np.sqrt(L), t2=2.0 * np.sqrt(s2), s1=1.1 * L, s2=s2)


class SuperTwistingObserver(_MomentumBalance):
    """Second-order sliding-mode (generalized super-twisting) momentum observer, paper eqs. 25-27 as
    corrected (SPEC "Seed errata"; Garofalo et al., ICRA 2019), elementwise:

        dp^/dt     = tau + C^T v - g - T1 |p~|^(1/2) sgn(p~) - T2 p~ + sigma
        dsigma/dt  = - S1 sgn(p~) - S2 p~,        p~ = p^ - p,     tau_ext_hat = sigma.

    With s = sigma - tau_ext the error obeys the perturbed super-twisting algorithm driven by
    -d(tau_ext)/dt: convergence needs S1 > |d tau_ext/dt| per component (a bound on the derivative,
    not on tau_ext).

    Args:
        model: the vehicle's `RobotModel` (no payload); batched: as `MomentumObserver`.
        gains: `SuperTwistingGains`; default `SuperTwistingGains.from_derivative_bound()` with
            `DEFAULT_DERIVATIVE_BOUND` = (2, 2, 2, 1, 1, 1, 1, 0.5) (N/s, N m/s) and S2 = 10 1/s^2
            (see their comments; ALGORITHM-NOTES section 5).
        boundary_width: epsilon (unit of p, scalar or (8,)), default 0 = the exact (set-valued) sign.
            If > 0, sgn(p~) is replaced by the boundary-layer saturation sat(p~ / epsilon), which has
            the slope 1/epsilon and the limits +-1 of the tanh(p~ / epsilon) of ALGORITHM-NOTES but
            keeps the implicit step in closed form. It makes the observer Lipschitz (linear inside the
            layer) at the cost of exact finite-time convergence: for a changing tau_ext the estimate
            lags by about T1 sqrt(epsilon |d tau_ext/dt| / S1) (in tests/test_observers.py's flight:
            0.03 N without a layer, 0.07 / 0.17 / 0.26 N with force-row widths 0.001 / 0.01 / 0.1
            N s). The implicit step needs no smoothing to avoid chattering, and at the paper's noise
            a width did not lower the noise-driven error there, hence the default 0.
        substeps: implicit Euler steps per update (>= 1, default 1; see the module docstring).
        batch: None (one vehicle) or B (rows).
    """

    def __init__(
        self,
        model,
        gains: SuperTwistingGains | None = None,
        boundary_width=0.0,
        substeps: int = 1,
        batch: int | None = None,
    ):
        super().__init__(model, batch)
        self.gains = SuperTwistingGains.from_derivative_bound() if gains is None else gains
        if not isinstance(self.gains, SuperTwistingGains):
            raise TypeError(f"gains must be a SuperTwistingGains, currently {type(self.gains).__name__}")
        self.boundary_width = _per_component(boundary_width, "boundary_width")
        if not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, currently {substeps!r}")
        self.substeps = int(substeps)
        nb = self._nb
        self._p_hat = np.zeros((nb, NV))   # p^ (N s, N m s)
        self._p_prev = np.zeros((nb, NV))  # p at the previous update
        self._sigma = np.zeros((nb, NV))   # sigma = tau_ext_hat (N, N m)
        self._smooth = self.boundary_width > 0.0
        self._any_smooth = bool(np.any(self._smooth))
        self._constants_h: float | None = None
        self._constants: tuple[np.ndarray, ...] = ()

    def _restart(self, mask, p, beta) -> None:
        self._p_hat[mask] = p[mask]  # p^ = p, sigma = 0
        self._p_prev[mask] = p[mask]
        self._sigma[mask] = 0.0

    def _advance(self, p, tau, beta_prev, beta, dt) -> None:
        n = self.substeps
        if n == 1:
            self._implicit_step(p, tau * dt + 0.5 * dt * (beta_prev + beta), dt)
        else:  # p and beta interpolated linearly across the interval, tau held
            h = dt / n
            p_prev = self._p_prev
            for j in range(1, n + 1):
                beta_mid = beta_prev + ((j - 0.5) / n) * (beta - beta_prev)
                self._implicit_step(p_prev + (j / n) * (p - p_prev), (tau + beta_mid) * h, h)
        self._p_prev = p
        self._estimate = self._sigma.copy()

    def _step_constants(self, h: float) -> tuple[np.ndarray, ...]:
        """Per-component constants (8,) of `_implicit_step` for step h (s), cached for the last h."""
        if self._constants_h != h:
            g, smooth = self.gains, self._smooth
            eps = np.where(smooth, self.boundary_width, 1.0)  # 1.0: unused placeholder
            a = 1.0 + h * g.t2 + h * h * g.s2
            b = h * g.t1
            c = h * h * g.s1
            edge = np.where(smooth, a * eps + b * np.sqrt(eps) + c, c)  # |w| at which |e| reaches eps
            a_inside = np.where(smooth, a + c / eps, a)
            # 1e-300 in b's copy keeps x = 2 W / (b + sqrt(...)) = 0 when b = W = 0 (t1 = 0).
            self._constants = (4.0 * a, b + 1e-300, b * b, c, 1.0 / c, h * g.s1, h * g.s2,
                               edge, 4.0 * a_inside, smooth.astype(float), 1.0 / eps)
            self._constants_h = h
        return self._constants

    def _implicit_step(self, p: np.ndarray, increment: np.ndarray, h: float) -> None:
        """One backward-Euler step of length h (s) of the correction terms towards the momentum p
        (B, 8) at its end, given the model's momentum increment (B, 8) over the step; closed form
        per component (eqs. 25-27 discretised).

        With e = p~ at the end of the step, substituting sigma_new = sigma - h (S1 s(e) + S2 e) into
        p^_new = p^ + increment + h (-T1 |e|^(1/2) sgn(e) - T2 e + sigma_new) gives
            a e + b |e|^(1/2) sgn(e) + c s(e) = w,   a = 1 + h T2 + h^2 S2, b = h T1, c = h^2 S1,
        with w = p^ + increment + h sigma - p and s = sgn (set-valued at 0) or sat(e / eps). The left
        side is strictly increasing in e, so the root is unique: with x = |e|^(1/2) >= 0 it solves
        A x^2 + b x = W. Exact sign: A = a, W = max(|w| - c, 0); W = 0 is the discrete sliding set
        e = 0, where s takes the value w / c in [-1, 1]. Boundary layer, inside (|w| <= edge, i.e.
        |e| <= eps): A = a + c / eps, W = |w|, s = e / eps; outside as for the exact sign.
        """
        a4, b, b2, c, inv_c, hs1, hs2, edge, a4_inside, smooth, inv_eps = self._step_constants(h)
        w = self._p_hat + increment
        w += h * self._sigma
        w -= p
        abs_w = np.abs(w)
        sign_w = np.sign(w)
        W = np.maximum(abs_w - c, 0.0)
        if self._any_smooth:
            inside = abs_w <= edge
            W = np.where(inside, smooth * abs_w, W)
            x = 2.0 * W / (b + np.sqrt(b2 + np.where(inside, a4_inside, a4) * W))
            e = sign_w * x * x
            s = np.where(inside, smooth * e * inv_eps + (1.0 - smooth) * w * inv_c, sign_w)
        else:
            x = 2.0 * W / (b + np.sqrt(b2 + a4 * W))
            e = sign_w * x * x
            s = np.where(W > 0.0, sign_w, w * inv_c)
        self._sigma = self._sigma - (hs1 * s + hs2 * e)
        self._p_hat = p + e
