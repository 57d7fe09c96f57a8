"""Rotation helpers, numpy only.

Conventions (used throughout the package): rotation matrices map a vector's components in the
rotated (child) frame to the reference (parent) frame, `v_parent = R @ v_child`; Euler angles are
the paper's ZYX set (phi, theta, psi) = (roll, pitch, yaw) in rad with R = Rz(psi) Ry(theta)
Rx(phi); quaternions are PyBullet's and Pinocchio's (x, y, z, w) order.
"""

from __future__ import annotations

import numpy as np


def skew(a: np.ndarray) -> np.ndarray:
    """(3, 3) matrix S(a) with S(a) @ b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def rot_z(psi: float) -> np.ndarray:
    """(3, 3) rotation by `psi` rad about z."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(theta: float) -> np.ndarray:
    """(3, 3) rotation by `theta` rad about y."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def euler_to_matrix(rpy: np.ndarray) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi) from (phi, theta, psi), rad."""
    phi, theta, psi = rpy
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """(phi, theta, psi), rad, of R = Rz(psi) Ry(theta) Rx(phi); theta in [-pi/2, pi/2]."""
    theta = -np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    phi = np.arctan2(R[2, 1], R[2, 2])
    psi = np.arctan2(R[1, 0], R[0, 0])
    return np.array([phi, theta, psi])


def euler_rate_matrix(rpy: np.ndarray) -> np.ndarray:
    """(3, 3) W(phi, theta) with body angular velocity omega_body = W @ d(phi, theta, psi)/dt."""
    phi, theta, _ = rpy
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix."""
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.empty(4)
        q[i] = 0.25 * s
        q[j] = (R[j, i] + R[i, j]) / s
        q[k] = (R[k, i] + R[i, k]) / s
        q[3] = (R[k, j] - R[j, k]) / s
    return q if q[3] >= 0 else -q


def wrap_angle(a):
    """Angle(s) wrapped to (-pi, pi]."""
    return -((-np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi)


def yaw_of(R: np.ndarray) -> float:
    """Heading (rad) of a frame: the angle of its x axis projected on the horizontal plane."""
    return float(np.arctan2(R[1, 0], R[0, 0]))
