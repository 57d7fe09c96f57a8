"""The payload body (`sim/payload.py`): its mass distribution puts the COM where the scenario says
and its inertia is that distribution's (checked by brute-force integration on a grid)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coop_aerial_env.sim.payload import BLOCK_SIZE, PayloadBody, polygon_moments
from coop_aerial_env.sim.scenario import BUILTIN, inside_polygon, load_scenario

DATA = Path(__file__).parent / "data"
SPECS = {
    "two_bar": BUILTIN["two_bar"].payload,
    "three_triangle": BUILTIN["three_triangle"].payload,
    "six_hexagon": load_scenario(DATA / "six_hexagon.toml").payload,
}


def _in_convex(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Mask of (M, 2) points inside a counter-clockwise convex polygon (written independently)."""
    inside = np.ones(len(points), bool)
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        inside &= (b[0] - a[0]) * (points[:, 1] - a[1]) - (b[1] - a[1]) * (points[:, 0] - a[0]) >= 0
    return inside


def _grid_mass_model(body: PayloadBody, h: float = 0.004, nz: int = 6):
    """Point masses of the model (uniform prism over the footprint with (1 - beta) m, a uniform
    BLOCK_SIZE x BLOCK_SIZE x thickness block of beta m): (K, 3) positions and (K,) masses."""
    spec = body.spec
    poly = spec.footprint()
    t = spec.thickness
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    xs = np.arange(lo[0] + h / 2, hi[0], h)
    ys = np.arange(lo[1] + h / 2, hi[1], h)
    zs = (np.arange(nz) + 0.5) / nz * t - t / 2
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts2 = np.column_stack([X.ravel(), Y.ravel()])
    pts2 = pts2[_in_convex(pts2, poly)]
    plate = np.column_stack([np.repeat(pts2, nz, axis=0), np.tile(zs, len(pts2))])
    mb = body.block_fraction * body.mass
    s = BLOCK_SIZE
    k = 10
    g = (np.arange(k) + 0.5) / k - 0.5
    B = np.stack(np.meshgrid(g * s, g * s, (np.arange(nz) + 0.5) / nz * t - t / 2, indexing="ij"), -1).reshape(-1, 3)
    B[:, :2] += body.block_position[:2]
    B[:, 2] += body.block_position[2]
    pos = np.vstack([plate, B])
    mass = np.concatenate([np.full(len(plate), (1 - body.block_fraction) * body.mass / len(plate)),
                           np.full(len(B), mb / len(B))])
    return pos, mass


@pytest.mark.parametrize("name", sorted(SPECS))
def test_mass_distribution_has_the_scenario_com_and_inertia(name):
    body = PayloadBody.from_spec(SPECS[name])
    assert body.mass == SPECS[name].mass
    assert 0.3 <= body.block_fraction <= 1.0
    assert inside_polygon(body.block_position[:2], SPECS[name].footprint())
    pos, mass = _grid_mass_model(body)
    assert mass.sum() == pytest.approx(body.mass)
    com = (mass[:, None] * pos).sum(axis=0) / mass.sum()
    np.testing.assert_allclose(com, SPECS[name].com, atol=2e-3)
    np.testing.assert_allclose(body.com, SPECS[name].com, atol=1e-12)
    r = pos - np.asarray(SPECS[name].com)
    inertia = np.einsum("k,kij->ij", mass, np.einsum("ka,ka->k", r, r)[:, None, None] * np.eye(3)
                        - np.einsum("ki,kj->kij", r, r))
    scale = np.abs(inertia).max()
    np.testing.assert_allclose(body.inertia, inertia, atol=0.005 * scale, err_msg="inertia about the COM")


@pytest.mark.parametrize("name", sorted(SPECS))
def test_inertia_is_physical_and_principal_frame_consistent(name):
    body = PayloadBody.from_spec(SPECS[name])
    np.testing.assert_allclose(body.inertia, body.inertia.T, atol=0)
    m = body.principal_moments
    assert np.all(m > 0)
    assert m[0] + m[1] >= m[2] - 1e-12 and m[1] + m[2] >= m[0] and m[0] + m[2] >= m[1], "triangle inequality"
    R = body.principal_axes
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R @ np.diag(m) @ R.T, body.inertia, atol=1e-12)


def test_pose_conversions_round_trip():
    body = PayloadBody.from_spec(SPECS["three_triangle"])
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        x, y, z, w = q
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        pos = rng.normal(size=3)
        com, r_in = body.inertial_pose_from_payload(pos, rot)
        np.testing.assert_allclose(com, pos + rot @ SPECS["three_triangle"].com, atol=1e-12)
        from coop_aerial_env.sim.rotations import matrix_to_quat

        back_pos, back_rot = body.payload_pose_from_inertial(com, matrix_to_quat(r_in))
        np.testing.assert_allclose(back_pos, pos, atol=1e-9)
        np.testing.assert_allclose(back_rot, rot, atol=1e-9)


def test_polygon_moments_of_a_rectangle():
    """A 2 x 1 rectangle with its corner at (1, 1): area 2, centroid (2, 1.5), int x^2 dA =
    int_1^3 x^2 dx * 1 = 26/3, int y^2 dA = 2 * int_1^2 y^2 dy = 14/3, int xy dA = 4 * 1.5 = 6."""
    poly = np.array([[1.0, 1.0], [3.0, 1.0], [3.0, 2.0], [1.0, 2.0]])
    area, centroid, (sxx, syy, sxy) = polygon_moments(poly)
    assert area == pytest.approx(2.0)
    np.testing.assert_allclose(centroid, [2.0, 1.5])
    assert (sxx, syy, sxy) == pytest.approx((26 / 3, 14 / 3, 6.0))
