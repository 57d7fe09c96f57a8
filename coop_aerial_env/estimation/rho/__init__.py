"""Relative grasp-point vectors rho^i_j from end-effector twists (seed eqs. 14-18, corrected).

Conventions
-----------
- rho^i_j (m): vector from agent i's end-effector (grasp point) to agent j's, in Sigma_{e,i}
  (agent i's end-effector frame). Agent 0 is the leader. One estimator object runs on agent i and
  estimates rho^i_j for every j; its `estimate` is an (N, 3) array whose row j is rho^i_j (row i
  is 0).
- Twists: v_k (m/s) and omega_k (rad/s) are agent k's end-effector linear and angular velocity in
  Sigma_{e,k}. R_ij = Rz(psi^i_j) maps Sigma_{e,j} components to Sigma_{e,i}
  (R_{e,i}^T R_{e,j} = Rz(psi^i_j), see `heading.py`).
- Rigid payload, all vectors in one frame: v_j = v_i + omega x rho. In Sigma_{e,i}:

      R_ij v_j = v_i + omega_i x rho^i_j,     omega_i = R_ij omega_j.

  Sign used everywhere here: the residual is

      e = c - S(omega_i) rho_hat,    c := R_ij v_j - v_i,    S(a) b = a x b,

  so e = 0 at the truth. (The seed's eqs. 14-15 carry the opposite sign of the omega x rho term,
  which holds only for rho pointing from j to i: ALGORITHM-NOTES.md section 3.)
- The regressor is this agent's own measured omega_i (not R_ij omega_j), so that the noise of the
  regressor is this agent's angular-rate noise, whose covariance the caller knows.

Estimators (all share `PEMonitor`, eq. 18; one module each, table below)
-----------------------------------------------------------------------
- `RhoGradient` - the paper's gradient law (eqs. 15-17 corrected). The cost
  J = a_e/2 |e|^2 + a_r/2 (|rho^i_j| - |rho^j_i|)^2 has the gradient
  dJ/drho = -a_e S(omega_i)^T e + a_r (|rho^i_j| - |rho^j_i|) rho^i_j / |rho^i_j|, so

      rho <- rho + alpha [a_e S(omega_i)^T e - a_r (|rho^i_j| - |rho^j_i|) rho^i_j / |rho^i_j|],

  with rho^j_i the estimate robot j sends (the seed's eq. 17 compares rho^i_j with itself and drops
  the S(omega)^T factor: `printed=True` runs it as printed, which diverges). alpha = gain * dt and
  the step is clipped so that alpha * a_e * |omega|^2 <= step_limit < 2 (and alpha * a_r <=
  step_limit): the noise-free error obeys Delta <- (I - alpha a_e S^T S) Delta, stable iff
  alpha a_e |omega|^2 < 2. a_r = 0 for the leader (agent 0), as in the paper's Section 5.2.
- `RhoRef10` - the ref. [10] comparator as ALGORITHM-NOTES.md 2.4 reconstructs it: an adaptive
  estimate of the full relative rotation R_ij in SO(3) and of rho, driven by the twist residuals
  e_w = R_hat omega_j - omega_i and e_v = R_hat v_j - v_i - omega_i x rho_hat (6 DOF; it ignores the
  tilt-based heading).
- `RhoLSQ` - ours: least squares on the normal equations sum S^T S rho = sum S^T c, windowed or
  recursive (forgetting factor), solved only along directions the excitation reached (others keep
  the prior), with the errors-in-variables bias removed: with omega_meas = omega + n,
  E[S(omega_meas)^T S(omega_meas)] = S^T S + (tr(Sigma) I - Sigma), Sigma = cov(n), which the
  plain fit reads as extra excitation and so shrinks |rho|. The compensated normal matrix
  subtracts that term each sample (and, if the caller gives the cross-covariance of the own
  linear- and angular-rate noise, the matching term of the right-hand side).

- `RhoFilteredLSQ` - ours, measurement only: `RhoLSQ` on the prefiltered constraint (the same
  low-pass on omega and c keeps it exact), compensated with the filtered noise covariance, solved
  only along directions whose eigenvalue clears the compensation's own fluctuation (the cause of
  `RhoLSQ`'s divergence under the paper's noise: see its docstring).
- `RhoLayout` - ours, KNOWN CONFIGURATION (assumption 3): the known layout differences turned by
  one fitted angle per agent (the payload frame's yaw in Sigma_{e,i}), fused over the team through
  the headings. It uses more prior knowledge than the others; report it separately.

PE (eq. 18): S(omega)^T S(omega) = |omega|^2 I - omega omega^T has omega in its null space, so a
yaw-only swing (omega along z) never excites rho_z; `PEMonitor` reports the eigenvalues of the
windowed sum so the unexcited directions are visible, and the estimators leave them at the prior.

Interface (all): `reset()`; `update(v, omega, v_others, omega_others, psi, dt,
rho_others=None, omega_cov=None) -> None`; `estimate` -> (N, 3) rho^i_j, m; `valid` -> bool (see
each class); `pe` -> the `PEMonitor`.

Batch (`batch=B`; convention in `batching.py`): every class runs B agents at once, row b one agent
(`agent_index` an int or (B,) ints; rho0 / layout (N, 3) or (B, N, 3)): `update(v (B, 3),
omega (B, 3), v_others (B, N, 3), omega_others (B, N, 3) or None, psi (B, N), dt,
rho_others=(B, N, 3) or None, omega_cov=(B, 3, 3) or None[, omega_vel_cov=(B, 3, 3)])`,
`estimate` (B, N, 3), `valid` (B,), `pe` a batched `PEMonitor` ((B,) lambda_min, reached, ...),
`reset(rows=None)` with a (B,) bool mask. `batch=None` (the API above) is batch 1 without the
leading axis. A pipeline forms one `RhoStep(v, omega, v_others, omega_others, psi, dt,
omega_cov=None, omega_vel_cov=None)` (arrays (B, ...), unchecked) per step and passes it to every
method's `_step(x, rho_others)`: S(omega), S^T S, c = R_ij v_j - v_i, the rate-noise bias and the
PE sample are then formed once for all methods and rows.

Modules
-------
| module | holds |
|---|---|
| `gradient.py` | `RhoGradient`, the paper's law |
| `ref10.py` | `RhoRef10`, the ref. [10] comparator |
| `lsq.py` | `RhoLSQ`, bias-compensated least squares |
| `filtered_lsq.py` | `RhoFilteredLSQ`, prefiltered least squares with a noise-referenced floor |
| `known_layout.py` | `RhoLayout`, the known-configuration estimator |
| `pe_monitor.py` | `PEMonitor` (eq. 18) and the sliding-window sums |
| `base.py` | `_RhoBase` (input checks, PE gate) and `RhoStep` (one step's terms of B rows, shared by the methods) |
| `batching.py` | the leading batch axis: `batch`, `agent_index` rows, `reset(rows)`, the unbatched view |
| `rate_noise.py` | `rate_noise_bias` and the covariance arguments (errors-in-variables terms) |
| `linalg3.py` | closed-form kernels on (..., 3, 3) stacks: `eigvalsh3`, S(w), S(w)^T S(w), inverse |
"""

from coop_aerial_env.estimation.rho.base import RhoStep
from coop_aerial_env.estimation.rho.filtered_lsq import RhoFilteredLSQ
from coop_aerial_env.estimation.rho.gradient import RhoGradient
from coop_aerial_env.estimation.rho.known_layout import RhoLayout
from coop_aerial_env.estimation.rho.linalg3 import eigvalsh3
from coop_aerial_env.estimation.rho.lsq import RhoLSQ
from coop_aerial_env.estimation.rho.pe_monitor import PEMonitor
from coop_aerial_env.estimation.rho.rate_noise import rate_noise_bias
from coop_aerial_env.estimation.rho.ref10 import RhoRef10

__all__ = ["PEMonitor", "RhoFilteredLSQ", "RhoGradient", "RhoLSQ", "RhoLayout", "RhoRef10", "RhoStep",
           "eigvalsh3", "rate_noise_bias"]
