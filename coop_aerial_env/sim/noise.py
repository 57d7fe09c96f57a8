"""Measurement noise and per-agent odometry frames (SPEC, "Measurement noise" and "Conventions").

Noise (paper Section 5.1): zero-mean Gaussian, independent per sample and component, on the paper-
form state q = [x, y, z, phi, theta, psi, eta1, eta2] and its rate qdot. Standard deviations of the
`paper` preset: position 0.2 m in x, y and 0.1 m in z; attitude 0.01 rad; joint angles 0.1 rad;
every rate twice the corresponding position noise (0.4, 0.4, 0.2 m/s; 0.02 rad/s; 0.2 rad/s).

Odometry frames: agent i measures position and yaw in its own frame O_i, which differs from the
world frame by a translation d_i (m) and a yaw gamma_i (rad): p_Oi = Rz(gamma_i)^T (p_W - d_i),
psi_Oi = psi_W - gamma_i; roll and pitch are gravity-referenced and common to all. The leader's
(agent 0's) frame is the world frame. Offsets are drawn per episode, uniformly within the ranges of
`FrameRanges`, from the episode's generator.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers

import numpy as np

PAPER_Q_STD = np.array([0.2, 0.2, 0.1, 0.01, 0.01, 0.01, 0.1, 0.1])
PAPER_QDOT_STD = 2.0 * PAPER_Q_STD


@dataclasses.dataclass(frozen=True)
class NoiseModel:
    """Standard deviations of the measurement noise: q_std (8,) and qdot_std (8,), paper-form units."""

    q_std: np.ndarray
    qdot_std: np.ndarray

    @classmethod
    def from_option(cls, noise) -> "NoiseModel":
        """`"none"`, `"paper"`, a non-negative scale of the paper preset, or a NoiseModel."""
        if isinstance(noise, NoiseModel):
            return noise
        if isinstance(noise, str):
            if noise == "none":
                return cls(np.zeros(8), np.zeros(8))
            if noise == "paper":
                return cls(PAPER_Q_STD.copy(), PAPER_QDOT_STD.copy())
            raise ValueError(f"noise must be 'none', 'paper' or a scale >= 0, currently {noise!r}")
        if isinstance(noise, numbers.Real) and not isinstance(noise, (bool, np.bool_)) and np.isfinite(noise) \
                and noise >= 0:
            return cls(PAPER_Q_STD * float(noise), PAPER_QDOT_STD * float(noise))
        raise ValueError(f"noise must be 'none', 'paper' or a scale >= 0, currently {noise!r}")

    @property
    def is_zero(self) -> bool:
        return not (np.any(self.q_std) or np.any(self.qdot_std))

    def sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(n, 8) noise on q and (n, 8) on qdot (the q draws first: one draw of (2, n, 8) standard
        normals is the same stream as two of (n, 8))."""
        z = rng.standard_normal((2, n, 8)) * self._stds
        return z[0], z[1]

    @functools.cached_property
    def _stds(self) -> np.ndarray:
        """(2, 1, 8): q_std and qdot_std stacked, broadcast over agents."""
        return np.stack([np.asarray(self.q_std, dtype=float), np.asarray(self.qdot_std, dtype=float)])[:, None, :]


@dataclasses.dataclass(frozen=True)
class FrameRanges:
    """Ranges of the odometry-frame offsets of the followers: translation uniform in
    [-translation, translation] per axis (m), yaw uniform in [-yaw, yaw] (rad)."""

    translation: tuple[float, float, float] = (1.0, 1.0, 0.2)
    yaw: float = np.pi

    def __post_init__(self) -> None:
        try:
            t = np.asarray(self.translation, dtype=float)
            y = float(self.yaw)
        except (TypeError, ValueError):
            raise ValueError(f"FrameRanges: translation must be 3 numbers (m) and yaw a number (rad), currently "
                             f"translation={self.translation!r}, yaw={self.yaw!r}") from None
        if t.shape != (3,) or not np.all(np.isfinite(t)) or np.any(t < 0):
            raise ValueError(f"FrameRanges.translation must be 3 finite numbers >= 0 (m), currently {self.translation!r}")
        if not (np.isfinite(y) and 0.0 <= y <= np.pi):
            raise ValueError(f"FrameRanges.yaw must be in [0, pi] rad, currently {self.yaw!r}")
        object.__setattr__(self, "translation", tuple(float(v) for v in t))
        object.__setattr__(self, "yaw", y)


@dataclasses.dataclass
class OdometryFrames:
    """Per-agent frame offsets: translation (N, 3) m and yaw (N,) rad; agent 0's are zero."""

    translation: np.ndarray
    yaw: np.ndarray

    def rotations(self) -> np.ndarray:
        """(N, 3, 3) Rz(yaw_i): world <- odometry-frame axes of each agent (read-only; computed once
        per set of yaws and kept while `yaw` holds the same values)."""
        key = np.asarray(self.yaw, dtype=float).tobytes()
        cached = self.__dict__.get("_rotations")
        if cached is None or cached[0] != key:
            c, s = np.cos(self.yaw), np.sin(self.yaw)
            r = np.zeros((len(c), 3, 3))  # rotations.rot_z, batched
            r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
            r.setflags(write=False)
            cached = (key, r)
            self.__dict__["_rotations"] = cached
        return cached[1]

    @classmethod
    def shared(cls, n: int) -> "OdometryFrames":
        return cls(np.zeros((n, 3)), np.zeros(n))

    @classmethod
    def sample(cls, rng: np.random.Generator, n: int, ranges: FrameRanges) -> "OdometryFrames":
        t = rng.uniform(-1.0, 1.0, (n, 3)) * np.asarray(ranges.translation)
        y = rng.uniform(-ranges.yaw, ranges.yaw, n)
        t[0], y[0] = 0.0, 0.0
        return cls(t, y)
