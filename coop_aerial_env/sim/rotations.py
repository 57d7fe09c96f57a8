"""Rotation helpers, numpy only.

Conventions (used throughout the package): rotation matrices map a vector's components in the
rotated (child) frame to the reference (parent) frame, `v_parent = R @ v_child`; Euler angles are
the paper's ZYX set (phi, theta, psi) = (roll, pitch, yaw) in rad with R = Rz(psi) Ry(theta)
Rx(phi); quaternions are PyBullet's and Pinocchio's (x, y, z, w) order.
"""

from __future__ import annotations

import math

import numpy as np


def cross3(a, b) -> np.ndarray:
    """a x b over the last axis (length 3), broadcasting like np.cross, with np.cross's arithmetic
    (a1 b2 - a2 b1, ...: the same bits) without its per-call overhead (~35x slower on (3,) vectors
    with numpy 2.4)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.ndim == 1 and b.ndim == 1:
        a0, a1, a2 = a.tolist()
        b0, b1, b2 = b.tolist()
        return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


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


# ------------------------------------------------------------------ batched (K rows at once)
# The batched helpers below are the single-row functions above applied row by row, with the same
# arithmetic (bit-identical), for the few rows of a team (K = N agents): they run every control
# step, so each is a handful of numpy passes (or, where that is cheaper for small K, plain floats).

# quat_to_matrix_batch, numpy form: entry k of R (row-major) is K[k] * (q_a q_b + S[k] q_c q_d),
# plus 1 on the diagonal, with (a, b) = _QA[k], (c, d) = _QB[k] as flat indices 4 a + b of q q^T.
_QA = np.array([5, 1, 2, 1, 0, 6, 2, 6, 0])      # yy, xy, xz, xy, xx, yz, xz, yz, xx
_QB = np.array([10, 11, 7, 11, 10, 3, 7, 3, 5])  # zz, zw, yw, zw, zz, xw, yw, xw, yy
_QS = np.array([1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, 1.0])
_QK = np.array([-2.0, 2.0, 2.0, 2.0, -2.0, 2.0, 2.0, 2.0, -2.0])
_FLOAT_ROWS_MAX = 6  # up to this many rows plain floats are cheaper than the numpy passes (measured)


def quat_to_matrix_batch(q: np.ndarray) -> np.ndarray:
    """(K, 3, 3) rotations of (K, 4) unit quaternions (x, y, z, w): `quat_to_matrix` row by row
    (bit-identical: the same float operations), C-contiguous. Few rows: plain floats, one array
    built; more: a few numpy passes over the (K, 16) outer products (cost nearly flat in K)."""
    q = np.asarray(q, dtype=float)
    n = len(q)
    if n <= _FLOAT_ROWS_MAX:
        rows = [(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y))
                for x, y, z, w in q.tolist()]
        return np.array(rows, dtype=float).reshape(n, 3, 3)
    outer = (q[:, :, None] * q[:, None, :]).reshape(n, 16)
    r = _QK * (outer.take(_QA, axis=1) + _QS * outer.take(_QB, axis=1))
    r[:, ::4] += 1.0  # the diagonal
    return np.ascontiguousarray(r).reshape(n, 3, 3)  # take may leave r in Fortran order


def matrix_to_euler_batch(R: np.ndarray) -> np.ndarray:
    """(K, 3) ZYX angles (phi, theta, psi), rad, of (K, 3, 3) rotations: `matrix_to_euler` row by
    row (bit-identical)."""
    out = np.empty((len(R), 3))
    out[:, 0] = np.arctan2(R[:, 2, 1], R[:, 2, 2])  # phi = atan2(R21, R22)
    out[:, 1] = -np.arcsin(np.minimum(np.maximum(R[:, 2, 0], -1.0), 1.0))  # theta = -asin(R20), = np.clip
    out[:, 2] = np.arctan2(R[:, 1, 0], R[:, 0, 0])  # psi = atan2(R10, R00)
    return out


def roll_pitch_batch(R: np.ndarray) -> np.ndarray:
    """(K, 2) ZYX roll and pitch (phi, theta), rad, of (K, 3, 3) rotations: the first two columns
    of `matrix_to_euler_batch` (bit-identical), without the yaw."""
    out = np.empty((len(R), 2))
    out[:, 0] = np.arctan2(R[:, 2, 1], R[:, 2, 2])
    out[:, 1] = -np.arcsin(np.minimum(np.maximum(R[:, 2, 0], -1.0), 1.0))  # = np.clip, NaN kept
    return out


def euler_to_matrix_quat_rate_floats(rpy_rows) -> tuple[list, list, list]:
    """`euler_to_matrix_quat_rate_batch` as flat Python lists, from K rows (phi, theta, psi) of
    Python floats: (R entries, 9 K, row-major; quaternion entries (x, y, z, w), 4 K; W entries,
    9 K, row-major). The same float operations (math.cos/math.sin are the libm functions that
    np.cos/np.sin use for float64)."""
    rots, quats, rates = [], [], []
    sqrt, cos, sin = math.sqrt, math.cos, math.sin
    for phi, theta, psi in rpy_rows:
        cf, ct, cp, sf, st, sp = cos(phi), cos(theta), cos(psi), sin(phi), sin(theta), sin(psi)
        m00, m01, m02 = cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf
        m10, m11, m12 = sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf
        m20, m21, m22 = -st, ct * sf, ct * cf
        tr = m00 + m11 + m22
        if tr > 0:
            s = 2.0 * sqrt(tr + 1.0)
            qx, qy, qz, qw = (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
        else:
            m = ((m00, m01, m02), (m10, m11, m12), (m20, m21, m22))
            i = 0 if (m00 >= m11 and m00 >= m22) else (1 if m11 >= m22 else 2)  # first largest, as np.argmax
            j, k = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * sqrt(1.0 + m[i][i] - m[j][j] - m[k][k])
            q = [0.0, 0.0, 0.0, (m[k][j] - m[j][k]) / s]
            q[i], q[j], q[k] = 0.25 * s, (m[j][i] + m[i][j]) / s, (m[k][i] + m[i][k]) / s
            qx, qy, qz, qw = q
        if not qw >= 0:
            qx, qy, qz, qw = -qx, -qy, -qz, -qw
        rots += (m00, m01, m02, m10, m11, m12, m20, m21, m22)
        quats += (qx, qy, qz, qw)
        rates += (1.0, 0.0, -st, 0.0, cf, sf * ct, 0.0, -sf, cf * ct)
    return rots, quats, rates


def euler_to_matrix_quat_rate_batch(rpy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For (K, 3) ZYX angles: (R (K, 3, 3) = `euler_to_matrix`, quaternion (K, 4) =
    `matrix_to_quat(R)`, W (K, 3, 3) = `euler_rate_matrix`), row by row (bit-identical): plain
    floats (the quaternion's branch differs per row, `euler_to_matrix_quat_rate_floats`), one array
    each built at the end. For K <= 8 this is about 2x cheaper than a masked numpy version."""
    rpy = np.asarray(rpy, dtype=float)
    k = len(rpy)
    rots, quats, rates = euler_to_matrix_quat_rate_floats(rpy.tolist())
    return (np.array(rots, dtype=float).reshape(k, 3, 3), np.array(quats, dtype=float).reshape(k, 4),
            np.array(rates, dtype=float).reshape(k, 3, 3))
