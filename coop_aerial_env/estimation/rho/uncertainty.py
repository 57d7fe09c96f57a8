"""Standard errors of the rho methods from their own data (issue 17 item 6).

Every rho method fits (or, for the gradient laws, iterates towards) the least-squares solution of
the velocity constraint c_jk = S(omega_k) rho_j + r_jk (module docstring of
`coop_aerial_env.estimation.rho`: c_j = R_ij v_j - v_i, m/s, and omega, rad/s, in Sigma_{e,i}).
The kernels here turn the running sums of that regression into a per-component standard error
of rho^i_j (m, Sigma_{e,i}):

    Cov(rho_j) = s2_j * G M G^T,     s2_j = RSS_j / (3 W1 - k) * (W2 / W1) * g,

- G (3, 3): the map from the right-hand side b_j to the estimate the solve actually applies -
  A^-1 when every direction is solved, Vk (Vk^T A Vk)^-1 Vk^T on the kept eigen-directions Vk of
  the symmetric part of A otherwise (A the matrix the method solves with: compensated, weighted,
  instrumented as the method is).
- M (3, 3): the "meat", sum_k w_k dt_k X_k^T X_k with X the regressor the right-hand side is built
  from (S(omega) plain; S(u) with an instrument u). With A = M this is the textbook
  sigma^2 (A^T A)^-1; with the errors-in-variables compensation (A = M - sum dt B_k, A < M) the
  sandwich G M G^T is the larger, correct, covariance of the compensated solve.
- RSS_j = sum_k w_k dt_k |c_jk - S_k rho_j|^2 = Q_j - 2 rho_j . b_raw_j + rho_j^T M_raw rho_j with
  the raw (uncompensated) sums, at the method's current rho_j: the residual carries both the
  linear-velocity noise and the angular-rate noise's S(n) rho_j term, i.e. what the estimate's
  error is made of. 3 W1 - k degrees of freedom (3 residual components a sample, W1 = sum w_k
  samples, k solved directions); W2 / W1 (W2 = sum w_k^2) corrects the dt-weighted sums for a
  forgetting factor (1 without); g corrects for a prefilter: a one-pole low-pass of white noise
  (pole r = 1 - a) is correlated over samples and the sum of N filtered samples has (1 + r) / (1 - r)
  times the variance of N independent ones.
- Directions the solve leaves at the prior (eigenvalue below the method's floor) carry the
  variance `prior_var` (inf by default: nothing is known there), so any component with weight
  > 1e-12 on such a direction reads inf.

Assumptions: residuals zero-mean and uncorrelated between samples after the prefilter (white
measurement noise); a slowly varying regressor (for W2 / W1 and g). Biases that the data cannot
show - a wrong heading psi that turns c consistently, a model error correlated over the whole
flight - are not in the standard error: tests/test_uncertainty.py checks the coverage on flown
missions.

All kernels work on stacks with a leading batch axis B and use only elementwise arithmetic and
`np.linalg.eigh` per (3, 3) matrix, so that a row gives the same bits alone or inside a batch.
"""

from __future__ import annotations

import numpy as np

from coop_aerial_env.estimation.rho.linalg3 import _I3, _dot3, _inv3, _swap

__all__ = ["RHO_STD_THRESHOLD", "kept_gain", "residual_sum", "sandwich_std"]

# m: `converged` needs every solved component of every rho^i_j (j != i) to have a standard error
# at most this. 0.1 m is the mission's success tolerance (payload within 0.1 m of the goal) and an
# eighth of the scenarios' 0.8 m grasp distances.
RHO_STD_THRESHOLD = 0.1


def kept_gain(A: np.ndarray, floor) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(G, drop_w, n_kept) of (B, 3, 3) matrices A: the solve's gain on the eigen-directions of
    A's symmetric part with eigenvalue >= floor (scalar or (B,)), drop_w (B, 3) the weight
    sum_{dropped d} V_ad^2 of each component on the dropped directions, n_kept (B,) ints."""
    As = 0.5 * (A + _swap(A))
    lam, V = np.linalg.eigh(As)
    keep = lam >= np.reshape(floor, (-1, 1))
    Vk = V * keep[:, None, :]
    Ak = np.where(keep[:, :, None] & keep[:, None, :], _swap(V) @ A @ V, _I3)
    G = (Vk @ _inv3(Ak)) @ _swap(Vk)
    drop_w = (V * V) @ (~keep).astype(float)[:, :, None]
    return G, drop_w[:, :, 0], keep.sum(axis=1)


def residual_sum(Q: np.ndarray, b_raw: np.ndarray, M_raw: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """(B, N) RSS_j = Q_j - 2 rho_j . b_raw_j + rho_j^T M_raw rho_j (>= 0), m^2/s; Q (B, N),
    b_raw (B, N, 3), M_raw (B, 3, 3) symmetric, rho (B, N, 3)."""
    quad = _dot3(rho @ M_raw, rho)
    return np.maximum(Q - 2.0 * _dot3(rho, b_raw) + quad, 0.0)


def sandwich_std(G: np.ndarray, meat: np.ndarray, rss: np.ndarray, W1: np.ndarray, W2: np.ndarray,
                 n_kept: np.ndarray, drop_w: np.ndarray, others: np.ndarray, gain=1.0,
                 prior_var: float = np.inf) -> np.ndarray:
    """(B, N, 3) per-component standard error of rho^i_j, m (module docstring); 0 on the own row
    (others (B, N) bool False), inf where fewer than one degree of freedom is left.

    G, meat (B, 3, 3); rss (B, N); W1, W2 (B,) sums of the sample weights and of their squares;
    n_kept (B,); drop_w (B, 3); gain: g, a number or (B,)."""
    C = (G @ meat) @ _swap(G)
    diag = np.stack((C[:, 0, 0], C[:, 1, 1], C[:, 2, 2]), axis=-1)  # (B, 3)
    dof = 3.0 * W1 - n_kept
    ok = dof >= 1.0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        scale = np.where(ok, (W2 / np.where(ok, W1, 1.0)) * np.asarray(gain, dtype=float) / np.where(ok, dof, 1.0),
                         np.inf)
        s2 = rss * scale[:, None]  # (B, N)
        var = s2[:, :, None] * np.maximum(diag, 0.0)[:, None, :]
    var = np.where(np.isnan(var), np.inf, var)
    dropped = drop_w > 1e-12
    if prior_var == np.inf:
        var = np.where(dropped[:, None, :], np.inf, var)
    else:
        var = var + (float(prior_var) * np.where(dropped, drop_w, 0.0))[:, None, :]
    return np.where(others[:, :, None], np.sqrt(var), 0.0)
