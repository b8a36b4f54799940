"""Far-field grand mobility M^inf (jaxsd._mobility): independent checks.

* The pair blocks against Faxen's laws evaluated by quadrature: the classical exact flows
  of one sphere (translating, rotating, held in a strain) sampled on the surface of the
  other sphere and averaged (surface mean = (1 + a^2/6 lap) u; Omega, E from the surface
  moments of n x u and sym(u n)). Nothing of the closed forms is used.
* Symmetry, positive definiteness (also for overlapping spheres), continuity of the
  overlapping forms at contact, the 1/r far field, the single-sphere blocks.
"""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_spheres
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxsd import _mobility
from jaxsd._constants import OVERLAP_TOLERANCE

LEVELS = ("F", "FT", "FTS")
K = {"F": 3, "FT": 6, "FTS": 11}


@pytest.fixture(scope="module")
def grand():
    """jit-compiled grand_mobility per level (shared by the tests of this module)."""
    return {
        level: jax.jit(lambda x, a, level=level: _mobility.grand_mobility(x, a, level))
        for level in LEVELS
    }


# ------------------------------------------------------------------ quadrature truth


def _sphere_quadrature(n_theta=40, n_phi=80):
    """Nodes (unit normals) and weights (sum 4 pi) on the unit sphere: Gauss-Legendre in
    cos(theta) x trapezoid in phi; exact for spherical harmonics of degree < 2 n_theta."""
    mu, w_mu = np.polynomial.legendre.leggauss(n_theta)
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    st_ = np.sqrt(1 - mu**2)
    n = np.stack(
        [
            (st_[:, None] * np.cos(phi)[None, :]).ravel(),
            (st_[:, None] * np.sin(phi)[None, :]).ravel(),
            np.repeat(mu, n_phi),
        ],
        axis=1,
    )
    w = np.repeat(w_mu, n_phi) * (2 * np.pi / n_phi)
    return n, w


def _flow(x, x_j, a_j, force, torque, stresslet):
    """Exact velocity of one sphere (radius a_j at x_j) exerting force, torque and
    stresslet on the fluid (mu = 1): Stokes' translating sphere, the rotlet, and the
    sphere held in a strain (Kim & Karrila 1991, ch. 2-3, ambient flow removed)."""
    rho = x - x_j
    r = np.linalg.norm(rho, axis=-1, keepdims=True)
    fr = rho @ force
    u = force / r + fr[:, None] * rho / r**3
    u += (a_j**2 / 3) * (force / r**3 - 3 * fr[:, None] * rho / r**5)
    u += np.cross(torque, rho) / r**3
    srr = np.einsum("pi,ij,pj->p", rho, stresslet, rho)[:, None]
    u += 3 * rho * srr / r**5
    u += (a_j**2 / 5) * (-15 * rho * srr / r**7 + 6 * rho @ stresslet.T / r**5)
    return u / (8 * np.pi)


def _faxen_block(x_i, x_j, a_i, a_j):
    """11 x 11 block (i <- j) from Faxen's laws by surface quadrature on sphere i."""
    n, w = _sphere_quadrature()
    x = x_i + a_i * n
    basis = _mobility.STRESSLET_BASIS
    out = np.zeros((11, 11))
    sources = [(np.eye(3)[b], np.zeros(3), np.zeros((3, 3))) for b in range(3)]
    sources += [(np.zeros(3), np.eye(3)[b], np.zeros((3, 3))) for b in range(3)]
    sources += [(np.zeros(3), np.zeros(3), basis[m]) for m in range(5)]
    for col, (f, t, s) in enumerate(sources):
        u = _flow(x, x_j, a_j, f, t, s)
        out[0:3, col] = w @ u / (4 * np.pi)
        out[3:6, col] = 3 / (8 * np.pi * a_i) * (w @ np.cross(n, u))
        strain = 3 / (4 * np.pi * a_i) * np.einsum("p,pi,pj->ij", w, u, n)
        strain = 0.5 * (strain + strain.T)
        out[6:11, col] = np.einsum("mij,ij->m", basis, strain)
    return out


@pytest.mark.parametrize(
    "a_i, a_j, r",
    [(1.0, 1.0, 2.5), (1.0, 1.0, 6.0), (1.5, 0.5, 3.0), (0.5, 2.0, 3.0), (0.7, 1.3, 2.1)],
)
def test_pair_block_matches_faxen_quadrature(a_i, a_j, r):
    direction = np.array([0.3, -0.8, 0.52])
    direction /= np.linalg.norm(direction)
    x_i = np.array([0.2, 0.1, -0.4])
    x_j = x_i + r * direction
    truth = _faxen_block(x_i, x_j, a_i, a_j)
    for level in LEVELS:
        k = K[level]
        block = np.asarray(_mobility.pair_mobility_block(x_i, x_j, a_i, a_j, level))
        err = np.abs(block - truth[:k, :k]).max() / np.abs(truth[:k, :k]).max()
        assert err < 1e-12, (level, err)


# ------------------------------------------------------------------ single sphere, basis


@pytest.mark.parametrize("a", [0.3, 1.0, 2.7])
def test_self_block(a):
    block = np.asarray(_mobility.self_mobility_block(a, "FTS"))
    expected = np.diag([1 / (6 * np.pi * a)] * 3 + [1 / (8 * np.pi * a**3)] * 3 + [0.0] * 5)
    expected[6:, 6:] = 3 / (20 * np.pi * a**3) * np.eye(5)
    np.testing.assert_allclose(block, expected, rtol=1e-15, atol=0)
    for level in ("F", "FT"):
        np.testing.assert_array_equal(
            _mobility.self_mobility_block(a, level), block[: K[level], : K[level]]
        )


def test_stresslet_basis_orthonormal_symmetric_traceless():
    b = _mobility.STRESSLET_BASIS
    np.testing.assert_allclose(np.einsum("mij,nij->mn", b, b), np.eye(5), atol=1e-15)
    np.testing.assert_array_equal(b, np.swapaxes(b, 1, 2))
    np.testing.assert_allclose(np.einsum("mii->m", b), 0.0, atol=1e-15)


def test_bad_level():
    with pytest.raises(ValueError, match="level"):
        _mobility.self_mobility_block(1.0, "FTX")
    with pytest.raises(ValueError, match="shape"):
        _mobility.grand_mobility(np.zeros((3, 2)), 1.0, "F")


# ------------------------------------------------------------------ matrix properties


def _random_scene(seed, n, polydisperse):
    """Random non-overlapping spheres (radii in [0.5, 1.5] if polydisperse)."""
    return random_spheres(seed, n, polydisperse, min_gap=0.01, radii=(0.5, 1.5), box=2.2)


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), polydisperse=st.booleans())
def test_grand_mobility_symmetric_positive_definite(grand, seed, polydisperse):
    position, radius = _random_scene(seed, 7, polydisperse)
    for level in LEVELS:
        m = np.asarray(grand[level](position, radius))
        assert np.abs(m - m.T).max() <= 1e-15 * np.abs(m).max()
        assert np.linalg.eigvalsh(m).min() > 0


@pytest.mark.parametrize("lam", [1.0, 2.0, 10.0])
@pytest.mark.parametrize("overlap", [1e-6, 1e-3, 0.1, 0.5, 1.0, 1.9])
def test_overlapping_pair_positive_definite(grand, lam, overlap):
    """Levels F and FT (Zuk et al. 2014 overlapping forms) stay positive definite for any
    overlap, including one sphere inside the other; FTS (stresslet couplings continued
    below contact) for overlaps up to 0.1 mean radii, far beyond OVERLAP_TOLERANCE."""
    a = np.array([1.0, lam])
    r = a.sum() * (1 - overlap / 2)  # overlap in mean radii: xi = -overlap
    position = np.array([[0.0, 0.0, 0.0], [r * 0.6, r * 0.8, 0.0]])
    for level in LEVELS:
        if level == "FTS" and overlap > 0.1:
            continue
        m = np.asarray(grand[level](position, a))
        eig = np.linalg.eigvalsh(m)
        assert eig.min() > 1e-6 * eig.max(), (level, eig.min())


def test_overlapping_scene_positive_definite(grand):
    """A cluster with overlaps at the tolerance (FTS) and deep overlaps (F, FT)."""
    rng = np.random.default_rng(3)
    position, radius = _random_scene(11, 8, True)
    # Pull sphere pairs into overlap by moving sphere 1 onto sphere 0 etc.
    for deep, levels in ((OVERLAP_TOLERANCE, LEVELS), (0.8, ("F", "FT"))):
        x = position.copy()
        for p, q in ((1, 0), (3, 2), (5, 4)):
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            x[p] = x[q] + direction * (radius[p] + radius[q]) * (1 - deep / 2)
        for level in levels:
            m = np.asarray(grand[level](x, radius))
            assert np.linalg.eigvalsh(m).min() > 0, (deep, level)


@pytest.mark.parametrize("a_i, a_j", [(1.0, 1.0), (1.0, 2.5), (2.5, 1.0)])
def test_overlapping_forms_continuous_at_contact(a_i, a_j):
    """Zuk et al. forms meet the far forms at r = a_i + a_j (value and slope) and the
    one-inside-the-other forms at r = |a_i - a_j| (value)."""
    direction = np.array([0.6, 0.0, 0.8])

    def block(r):
        return np.asarray(_mobility.pair_mobility_block(np.zeros(3), r * direction, a_i, a_j, "FT"))

    for r0, check_slope in ((a_i + a_j, True), (abs(a_i - a_j), False)):
        if r0 == 0:
            continue
        h = 1e-7 * r0
        lo, hi = block(r0 - h), block(r0 + h)
        assert np.abs(hi - lo).max() < 1e-5 * np.abs(block(r0)).max()
        if check_slope:
            slope_lo = (block(r0 - h) - block(r0 - 3 * h)) / (2 * h)
            slope_hi = (block(r0 + 3 * h) - block(r0 + h)) / (2 * h)
            assert np.abs(slope_hi - slope_lo).max() < 1e-5 * np.abs(slope_hi).max()


def test_one_sphere_inside_another():
    """Small sphere inside a big one: same translational and rotational mobility as the
    big sphere (a rigid interior), and U_small from T_big = rigid rotation about x_big."""
    big, small = 2.0, 0.5
    x_big, x_small = np.zeros(3), np.array([0.3, 0.2, -0.4])
    m = np.asarray(_mobility.pair_mobility_block(x_small, x_big, small, big, "FT"))
    # Off-diagonal zeros hold to rounding of the pair-frame rotation (1e-15 of the diagonal).
    trans, rot = 1.0 / (6 * np.pi * big), 1.0 / (8 * np.pi * big**3)
    np.testing.assert_allclose(m[:3, :3], np.eye(3) * trans, rtol=1e-14, atol=1e-15 * trans)
    np.testing.assert_allclose(m[3:, 3:], np.eye(3) * rot, rtol=1e-14, atol=1e-15 * rot)
    torque = np.array([0.2, -1.0, 0.7])
    rigid = np.cross(torque / (8 * np.pi * big**3), x_small - x_big)
    np.testing.assert_allclose(m[:3, 3:] @ torque, rigid, rtol=1e-14)
    np.testing.assert_allclose(m[3:, :3], 0.0, atol=1e-18)


def test_far_field_is_oseen():
    """r M_ij(tt) -> (I + d d) / (8 pi) with the RPY correction O(1/r^2)."""
    d = np.array([1.0, 2.0, -2.0]) / 3.0
    for r in (1e2, 1e3, 1e4):
        m = np.asarray(_mobility.pair_mobility_block(np.zeros(3), r * d, 1.0, 1.3, "FTS"))
        oseen = (np.eye(3) + np.outer(d, d)) / (8 * np.pi)
        assert np.abs(r * m[:3, :3] - oseen).max() < 1.0 / r**2
        # Omega_i from F_j is the rotlet term (F x (x_i - x_j)) / (8 pi r^3), exactly.
        force = np.array([0.3, -1.1, 0.4])
        rotation = np.cross(force, -d) / (8 * np.pi * r**2)
        np.testing.assert_allclose(m[3:6, :3] @ force, rotation, rtol=1e-13)
        # stresslet-stresslet decays as r^-3
        assert np.abs(m[6:, 6:]).max() * r**3 < 1.0


def test_grand_mobility_blocks_and_transpose(grand):
    position, radius = _random_scene(5, 4, True)
    m = np.asarray(grand["FTS"](position, radius))
    pair = jax.jit(lambda *args: _mobility.pair_mobility_block(*args, "FTS"))
    for i, j in itertools.product(range(4), repeat=2):
        block = m[11 * i : 11 * i + 11, 11 * j : 11 * j + 11]
        if i == j:
            expected = _mobility.self_mobility_block(radius[i], "FTS")
        else:
            expected = pair(position[i], position[j], radius[i], radius[j])
        np.testing.assert_allclose(block, np.asarray(expected), rtol=1e-14, atol=1e-18)


def test_grad_is_finite_and_matches_finite_differences():
    position, radius = _random_scene(9, 3, True)

    @jax.jit
    def entry(x):
        return _mobility.grand_mobility(x, radius, "FTS")[2, 11 + 7]

    g = np.asarray(jax.jit(jax.grad(entry))(jnp.asarray(position)))
    assert np.all(np.isfinite(g))
    h = 1e-6
    for p, c in ((0, 0), (1, 2), (2, 1)):
        e = np.zeros_like(position)
        e[p, c] = h
        fd = (float(entry(position + e)) - float(entry(position - e))) / (2 * h)
        assert g[p, c] == pytest.approx(fd, rel=1e-6, abs=1e-12 * math.fabs(fd) + 1e-14)


@pytest.mark.parametrize("level", ["F", "FT", "FTS"])
def test_rotated_pair_frame_block_equals_the_tensor_forms(level):
    """pair_mobility_block (built at d = e_z and rotated by rotate_block) against the
    tensor forms written out in the lab frame (pair_tensors + assemble_pair_block, NumPy),
    for random directions, unequal radii and both orders of the pair."""
    rng = np.random.default_rng(3)
    for _ in range(4):
        x_i, x_j = rng.normal(size=3), rng.normal(size=3) * 3.0
        a_i, a_j = 0.7, 1.3
        r = float(np.linalg.norm(x_j - x_i))
        d = (x_j - x_i) / r
        f = {n: float(v) for n, v in _mobility.mobility_functions(r, a_i, a_j, level).items()}
        g = {n: float(v) for n, v in _mobility.mobility_functions(r, a_j, a_i, level).items()}
        row = _mobility.pair_tensors(d, f, level, xp=np)
        reverse = _mobility.pair_tensors(-d, g, level, xp=np)
        want = _mobility.assemble_pair_block(row, reverse, level, xp=np)
        got = np.asarray(_mobility.pair_mobility_block(x_i, x_j, a_i, a_j, level))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-14 * np.abs(want).max())
