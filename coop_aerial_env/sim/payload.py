"""The payload body: mass distribution, inertia and its PyBullet multibody.

A payload with an off-centre COM cannot be a uniform plate, so it is modelled as a uniform prism
over its footprint (mass (1 - beta) m) plus a compact block (mass beta m, a 4 cm cube of the
payload's thickness) placed so that the combined COM is the scenario's `com`. beta is the smallest
value in [0.3, 1] that keeps the block inside the footprint. The inertia about the COM follows from
the two parts by the parallel-axis theorem, so it is positive definite and physically realisable
by construction.

Frames: the payload frame (origin at the geometric centroid, z up) and its principal inertial frame
(origin at the COM, axes the inertia's eigenvectors). PyBullet reports the pose of the inertial
frame (SPEC, "PyBullet facts"); `PayloadBody.payload_pose_from_inertial` converts back.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from coop_aerial_env.sim.rotations import matrix_to_quat, quat_to_matrix_batch
from coop_aerial_env.sim.scenario import PayloadSpec, inside_polygon

BLOCK_SIZE = 0.04  # m, side of the concentrated block in the horizontal plane


def polygon_moments(poly: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Area A (m^2), centroid (2,) and second moments [int x^2, int y^2, int xy] dA about the origin.

    `poly` is (K, 2), counter-clockwise (shoelace formulas).
    """
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    a = x * yn - xn * y
    area = 0.5 * a.sum()
    cx = ((x + xn) * a).sum() / (6 * area)
    cy = ((y + yn) * a).sum() / (6 * area)
    ixx = ((x * x + x * xn + xn * xn) * a).sum() / 12
    iyy = ((y * y + y * yn + yn * yn) * a).sum() / 12
    ixy = ((x * yn + 2 * x * y + 2 * xn * yn + xn * y) * a).sum() / 24
    return float(area), np.array([cx, cy]), np.array([ixx, iyy, ixy])


def _point_inertia(mass: float, r: np.ndarray) -> np.ndarray:
    return mass * (np.dot(r, r) * np.eye(3) - np.outer(r, r))


@dataclasses.dataclass(frozen=True)
class PayloadBody:
    """Mass properties of a payload, payload frame, SI units.

    mass: kg. com: (3,) m. inertia: (3, 3) kg m^2 about the COM, payload axes. principal_moments:
    (3,) eigenvalues; principal_axes: (3, 3) payload <- inertial-frame rotation (columns are the
    eigenvectors). block_fraction: beta; block_position: (3,) m.
    """

    spec: PayloadSpec
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    principal_moments: np.ndarray
    principal_axes: np.ndarray
    block_fraction: float
    block_position: np.ndarray

    @classmethod
    def from_spec(cls, spec: PayloadSpec) -> "PayloadBody":
        poly = spec.footprint()
        area, c_area, (sxx, syy, sxy) = polygon_moments(poly)
        t, m = spec.thickness, spec.mass
        com = np.asarray(spec.com, dtype=float)
        plate_c = np.array([c_area[0], c_area[1], 0.0])
        beta = None
        for b in np.linspace(0.3, 1.0, 71):
            xb = (com - (1 - b) * plate_c) / b
            if inside_polygon(xb[:2], poly, tol=0.0):
                beta, block = float(b), xb
                break
        if beta is None:  # COM inside the footprint guarantees b = 1 works; keep a clear error anyway
            raise ValueError(f"payload.com {com.tolist()} cannot be realised inside the footprint")
        mu = (1 - beta) * m
        sigma = mu / area
        # uniform prism about the payload-frame origin
        plate = sigma * np.array([[syy, -sxy, 0.0], [-sxy, sxx, 0.0], [0.0, 0.0, sxx + syy]])
        plate += np.diag([mu * t * t / 12, mu * t * t / 12, 0.0])
        mb = beta * m
        s = BLOCK_SIZE
        block_own = mb / 12 * np.diag([s * s + t * t, s * s + t * t, 2 * s * s])
        about_origin = plate + block_own + _point_inertia(mb, block)
        inertia = about_origin - _point_inertia(m, com)
        inertia = 0.5 * (inertia + inertia.T)
        moments, axes = np.linalg.eigh(inertia)
        if np.linalg.det(axes) < 0:
            axes[:, 2] *= -1
        return cls(spec, m, com, inertia, moments, axes, beta, block)

    def inertial_pose_from_payload(self, position: np.ndarray, rotation: np.ndarray):
        """World pose of the inertial (COM, principal) frame from the payload frame's world pose."""
        return position + rotation @ self.com, rotation @ self.principal_axes

    def payload_pose_from_inertial(self, com_position: np.ndarray, quat_xyzw: np.ndarray):
        """World (position (3,), rotation (3,3)) of the payload frame from PyBullet's base pose."""
        r_inertial = quat_to_matrix_batch(np.asarray(quat_xyzw, dtype=float)[None])[0]  # = quat_to_matrix
        rotation = r_inertial @ self.principal_axes.T
        return com_position - rotation @ self.com, rotation

    def inertial_frame_quat(self) -> np.ndarray:
        """(x, y, z, w) of the principal axes in the payload frame."""
        return matrix_to_quat(self.principal_axes)


def create_payload_multibody(client, body: PayloadBody, position: np.ndarray, rotation: np.ndarray,
                             rgba=(0.55, 0.35, 0.2, 1.0), visual: bool = True) -> int:
    """Create the payload in a PyBullet client at a payload-frame pose; returns its body id.

    Collision and visual shapes are the footprint prism (a box for a two-point bar); the inertial
    frame sits at the COM along the principal axes, with the principal moments set explicitly
    (PyBullet would otherwise derive an inertia from the collision shape). visual: False, no visual
    shape (a client nothing renders).
    """
    import pybullet as p

    spec = body.spec
    half_t = spec.thickness / 2
    poly = spec.footprint()
    if spec.n_points == 2:
        a, b = spec.grasp_points[:, :2]
        length = float(np.linalg.norm(b - a))
        yaw = float(np.arctan2(b[1] - a[1], b[0] - a[0]))
        shape_quat = p.getQuaternionFromEuler([0, 0, yaw])
        half = [length / 2, spec.width / 2, half_t]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, collisionFrameOrientation=shape_quat,
                                     physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, visualFrameOrientation=shape_quat,
                                  rgbaColor=rgba, physicsClientId=client) if visual else -1
    else:
        k = len(poly)
        verts = [[x, y, z] for z in (-half_t, half_t) for x, y in poly]
        idx = []
        for i in range(1, k - 1):  # fan triangulation of bottom (reversed) and top faces
            idx += [0, i + 1, i, k, k + i, k + i + 1]
        for i in range(k):  # sides
            j = (i + 1) % k
            idx += [i, j, k + j, i, k + j, k + i]
        col = p.createCollisionShape(p.GEOM_MESH, vertices=verts, physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_MESH, vertices=verts, indices=idx, rgbaColor=rgba,
                                  physicsClientId=client) if visual else -1
    com_pos, r_inertial = body.inertial_pose_from_payload(position, rotation)
    # PyBullet's basePosition is the link frame's; it places the inertial frame at
    # basePosition + R_base @ baseInertialFramePosition.
    uid = p.createMultiBody(
        baseMass=body.mass,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=list(position),
        baseOrientation=list(matrix_to_quat(rotation)),
        baseInertialFramePosition=list(body.com),
        baseInertialFrameOrientation=list(body.inertial_frame_quat()),
        physicsClientId=client,
    )
    p.changeDynamics(uid, -1, localInertiaDiagonal=list(body.principal_moments), linearDamping=0.0,
                     angularDamping=0.0, physicsClientId=client)
    return uid
