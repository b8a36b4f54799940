"""The SD resistance matrix (jaxsd._resistance) against independent truths.

* N = 1: Stokes drag. N = 2: exactly the two-sphere resistance (built here by the NumPy
  reference's index-by-index tensors from ``resistance_scalars``), gaps 1e-5 .. 10.
* The prefactors of the Jeffrey-Onishi normalisation: far apart, R2B_exact -> R2B_inf.
* Random scenes: symmetric positive definite, invariant under translation, rotation and
  permutation. Large separations: block-diagonal drag with a 1/r coupling.
* jax.grad against finite differences; the C1 switch-off; gap cutoff and overlaps;
  diagnostics; input errors.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_spheres
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxsd import _resistance, reference
from jaxsd._constants import LUBRICATION_GAP_CUTOFF, LUBRICATION_TAPER_FRACTION
from jaxsd._models import RotnePragerYamakawa, StokesDrag, StokesianDynamics
from jaxsd._twobody import resistance_scalars

LEVELS = ("F", "FT", "FTS")
K = {"F": 3, "FT": 6, "FTS": 11}
WIDE = 16.0  # a lubrication range beyond every separation of the N = 2 test


def numpy_scalars(s, lam):
    """resistance_scalars as NumPy floats/arrays (for the reference assembly)."""
    return {k: np.asarray(v, dtype=np.float64) for k, v in resistance_scalars(s, lam).items()}


# Models shared by every test here and in test_reference.py: resistance_matrix compiles
# once per (model, N) and the compiled code is reused across the session.
WIDE_MODELS = {level: StokesianDynamics(level=level, lubrication_range=WIDE) for level in LEVELS}
MODELS = {level: StokesianDynamics(level=level) for level in LEVELS}


def pair_fn(level, position, radius, **kwargs):
    """N = 2 resistance with the range WIDE (radius always an (N,) array)."""
    return _resistance.resistance_matrix(
        position, np.asarray(radius, dtype=np.float64), model=WIDE_MODELS[level], **kwargs
    )


def scene_fn(level, position, radius, **kwargs):
    """Resistance with the default range (radius always an (N,) array)."""
    return _resistance.resistance_matrix(
        position, np.asarray(radius, dtype=np.float64), model=MODELS[level], **kwargs
    )


def _fu_of_grand(grand, k):
    """FU rows/columns (sphere-major 6 per sphere) of a (N k, N k) grand matrix."""
    n = grand.shape[0] // k
    keep = (np.arange(n)[:, None] * k + np.arange(min(k, 6))[None, :]).reshape(-1)
    return grand[np.ix_(keep, keep)]


def _exact_pair_fu(x1, x2, a1, a2, level):
    """Exact two-sphere R_FU (6N layout) at gap max(xi, cutoff), by the reference."""
    delta = x2 - x1
    r = np.linalg.norm(delta)
    mean = 0.5 * (a1 + a2)
    r_eff = mean * (2.0 + max(r / mean - 2.0, LUBRICATION_GAP_CUTOFF))
    exact = reference.two_sphere_resistance(r_eff, delta / r, a1, a2, level, numpy_scalars)
    k = K[level]
    out = np.zeros((12, 12))
    fu = _fu_of_grand(exact, k)
    if k == 3:
        for p in range(2):
            for q in range(2):
                out[6 * p : 6 * p + 3, 6 * q : 6 * q + 3] = fu[3 * p : 3 * p + 3, 3 * q : 3 * q + 3]
        out[3:6, 3:6] = 8 * np.pi * a1**3 * np.eye(3)
        out[9:12, 9:12] = 8 * np.pi * a2**3 * np.eye(3)
    else:
        out[:] = fu
    return out


# ------------------------------------------------------------------ N = 1 and N = 2


@pytest.mark.parametrize("a", [0.25, 1.0, 3.5])
@pytest.mark.parametrize(
    "model",
    [StokesianDynamics(), StokesianDynamics(level="F"), RotnePragerYamakawa(), StokesDrag()],
)
def test_single_sphere_is_stokes_drag(a, model):
    r = np.asarray(_resistance.resistance_matrix(np.array([[0.3, -2.0, 1.0]]), a, model=model))
    expected = np.diag([6 * np.pi * a] * 3 + [8 * np.pi * a**3] * 3)
    np.testing.assert_allclose(r, expected, rtol=1e-13, atol=1e-13 * expected.max())


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("radii", [(1.0, 1.0), (1.0, 3.7), (2.2, 0.6)])
def test_two_spheres_exact(level, radii):
    """N = 2: (M^inf)^-1 + (R2B_exact - R2B_inf) is R2B_exact, for gaps 1e-5 .. 10.

    Tolerance 1e-10 of each 3x3 block's size (the blocks span 1e5 .. 1e-2 at xi = 1e-5)."""
    a1, a2 = radii
    direction = np.array([0.48, -0.6, 0.64])
    x1 = np.array([0.5, 1.0, -0.3])
    mean = 0.5 * (a1 + a2)
    for gap in (1e-5, 1e-3, 0.1, 1.0, 10.0):
        x2 = x1 + direction * mean * (2.0 + gap)
        got = np.asarray(pair_fn(level, np.stack([x1, x2]), radii))
        want = _exact_pair_fu(x1, x2, a1, a2, level)
        scale = np.zeros_like(want)
        for p in range(4):
            for q in range(4):
                blk = np.abs(want[3 * p : 3 * p + 3, 3 * q : 3 * q + 3]).max()
                scale[3 * p : 3 * p + 3, 3 * q : 3 * q + 3] = max(blk, 1e-12 * np.abs(want).max())
        err = (np.abs(got - want) / scale).max()
        assert err < 1e-10, (gap, err)


@pytest.mark.parametrize("level", ["FT", "FTS"])
def test_gap_below_cutoff_and_overlap_use_cutoff_value(level):
    """Gaps below LUBRICATION_GAP_CUTOFF (and small overlaps) give the exact two-sphere
    resistance at the cutoff; diagnostics count them."""
    x1 = np.zeros(3)
    direction = np.array([0.0, 0.6, 0.8])
    at_cutoff = _exact_pair_fu(x1, direction * (2.0 + LUBRICATION_GAP_CUTOFF), 1.0, 1.0, level)
    for gap in (1e-7, 0.0, -5e-4):
        x = np.stack([x1, direction * (2.0 + gap)])
        got, diag = pair_fn(level, x, np.ones(2), return_diagnostics=True)
        assert np.abs(np.asarray(got) - at_cutoff).max() < 1e-10 * np.abs(at_cutoff).max()
    assert int(diag.n_contact) == 1
    assert float(diag.max_overlap) == pytest.approx(5e-4, rel=1e-9)
    assert int(diag.n_overlap_beyond_tolerance) == 0
    assert int(diag.n_lubricated) == 1
    deep = np.stack([x1, direction * (2.0 - 3e-3)])
    _, diag = pair_fn(level, deep, np.ones(2), return_diagnostics=True)
    assert int(diag.n_overlap_beyond_tolerance) == 1
    far = np.stack([x1, direction * 40.0])
    _, diag = pair_fn(level, far, np.ones(2), return_diagnostics=True)
    assert (int(diag.n_contact), int(diag.n_lubricated)) == (0, 0)
    assert float(diag.min_gap) == pytest.approx(38.0, rel=1e-12)


# ------------------------------------------------------------------ normalisation


@jax.jit
def _two_sphere_fts(r, d, a1, a2):
    return (
        _resistance.two_sphere_resistance(r, d, a1, a2, "FTS"),
        _resistance.two_sphere_mobility(r, d, a1, a2, "FTS"),
    )


@pytest.mark.parametrize("lam", [1.0, 2.5, 0.4])
def test_normalisation_far_field_matches_inverse_mobility(lam):
    """R2B_exact (table scalars, the prefactors of the module docstring) against
    R2B_inf = (M2B^inf)^-1 at s = 2 r / (a1 + a2) = 16 and 32: every block agrees to
    better than 2e-3 of its size at 16 (measured 1e-7 .. 5e-4) and the mismatch falls by
    more than 8x (O(s^-3) or faster) from 16 to 32. A wrong factor 2 or sign in any
    prefactor would leave an O(1) mismatch in the 12 blocks."""
    a1, a2 = 1.0, lam
    d = np.array([0.36, 0.48, 0.8])
    blocks = {"A": (0, 3, 0, 3), "B": (3, 6, 0, 3), "C": (3, 6, 3, 6), "G": (6, 11, 0, 3)}
    blocks.update({"H": (6, 11, 3, 6), "M": (6, 11, 6, 11)})
    mismatch = {}
    for s_pair in (16.0, 32.0):
        r = s_pair * 0.5 * (a1 + a2)
        exact, mobility = _two_sphere_fts(r, jnp.asarray(d), a1, a2)
        exact, far = np.asarray(exact), np.linalg.inv(np.asarray(mobility))
        for p, q in ((0, 0), (0, 1), (1, 1)):
            for name, (r0, r1, c0, c1) in blocks.items():
                e = exact[11 * p + r0 : 11 * p + r1, 11 * q + c0 : 11 * q + c1]
                f = far[11 * p + r0 : 11 * p + r1, 11 * q + c0 : 11 * q + c1]
                # H11 is itself a reflection O(s^-6): measure it on the H12 scale.
                size = np.abs(f).max() if (name, p, q) != ("H", 0, 0) and (name, p, q) != (
                    "H", 1, 1) else np.abs(far[r0:r1, 11 + c0 : 11 + c1]).max()  # fmt: skip
                mismatch[(s_pair, name, p, q)] = np.abs(e - f).max() / size
    for key, value in mismatch.items():
        s_pair, name, p, q = key
        if s_pair == 16.0:
            assert value < 2e-3, key
            assert mismatch[(32.0, name, p, q)] < value / 8 + 1e-12, key


def test_assembly_round_trip_with_far_field_scalars():
    """Feeding the scalars of R2B_inf itself (projected out of (M2B^inf)^-1 with sphere 1's
    rows only) reproduces the whole 22 x 22 (M2B^inf)^-1, sphere 2's rows included: the
    relabelling relations (s -> s/lam, lam -> 1/lam, d -> -d) and the tensor forms."""
    s2, s6 = math.sqrt(2.0), math.sqrt(6.0)

    def extract(mat, a1, a2):
        out = {}
        for n, a, c in (("11", 2 * a1, 0), ("12", a1 + a2, 11)):
            blk = mat[0:11, c : c + 11]
            pi = math.pi
            out[f"X{n}A"], out[f"Y{n}A"] = blk[2, 2] / (3 * pi * a), blk[0, 0] / (3 * pi * a)
            out[f"Y{n}B"] = blk[3, 1] / (pi * a**2)
            out[f"X{n}C"], out[f"Y{n}C"] = blk[5, 5] / (pi * a**3), blk[3, 3] / (pi * a**3)
            out[f"X{n}G"] = -s6 / 2 * blk[7, 2] / (pi * a**2)
            out[f"Y{n}G"] = blk[9, 0] / s2 / (pi * a**2)
            out[f"Y{n}H"] = blk[9, 4] / s2 / (pi * a**3)
            m = 5 / 6 * pi * a**3
            out[f"X{n}M"], out[f"Y{n}M"], out[f"Z{n}M"] = (
                blk[7, 7] / m,
                blk[9, 9] / m,
                blk[6, 6] / m,
            )
        return out

    def far_scalars(s, lam):
        rows = []
        for s_i, lam_i in zip(s, jnp.broadcast_to(lam, s.shape), strict=True):
            m = _resistance.two_sphere_mobility(s_i, jnp.array([0.0, 0.0, 1.0]), 1.0, lam_i, "FTS")
            rows.append(extract(jnp.linalg.inv(m), 1.0, lam_i))
        return {k: jnp.stack([row[k] for row in rows]) for k in rows[0]}

    d = jnp.array([0.6, 0.0, -0.8])
    for a1, a2, r in ((1.0, 1.0, 2.5), (1.0, 3.0, 4.2), (2.0, 0.7, 2.8)):
        got = _resistance.two_sphere_resistance(r, d, a1, a2, "FTS", scalars=far_scalars)
        want = jnp.linalg.inv(_resistance.two_sphere_mobility(r, d, a1, a2, "FTS"))
        assert float(jnp.abs(got - want).max()) < 1e-14 * float(jnp.abs(want).max())


# ------------------------------------------------------------------ random scenes


def _scene(seed, n, polydisperse):
    return random_spheres(seed, n, polydisperse)


def _rotation(seed):
    q, rr = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(rr))
    return q if np.linalg.det(q) > 0 else -q


@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), polydisperse=st.booleans())
def test_random_scenes_spd_and_invariant(seed, polydisperse):
    """N = 12 scenes with close pairs: R symmetric positive definite and invariant under
    translation, rotation (R' = Q R Q^T per 3x3 block; T and Omega are pseudo-vectors, so
    for proper rotations they turn like vectors) and permutation of the spheres."""
    n = 12
    position, radius = _scene(seed, n, polydisperse)
    rng = np.random.default_rng(seed + 1)
    q = _rotation(seed)
    perm = rng.permutation(n)
    big_q = np.kron(np.eye(2 * n), q)
    idx = (perm[:, None] * 6 + np.arange(6)[None, :]).reshape(-1)
    for level in LEVELS:

        def fn(x, a, level=level):
            return scene_fn(level, x, a)

        r = np.asarray(fn(position, radius))
        scale = np.abs(r).max()
        assert np.abs(r - r.T).max() < 1e-13 * scale
        assert np.linalg.eigvalsh(0.5 * (r + r.T)).min() > 0
        shifted = np.asarray(fn(position + np.array([3.1, -7.0, 0.4]), radius))
        assert np.abs(shifted - r).max() < 1e-11 * scale
        rotated = np.asarray(fn(position @ q.T, radius))
        assert np.abs(rotated - big_q @ r @ big_q.T).max() < 1e-11 * scale
        permuted = np.asarray(fn(position[perm], radius[perm]))
        assert np.abs(permuted - r[np.ix_(idx, idx)]).max() < 1e-11 * scale


@pytest.mark.slow
def test_random_scene_twenty_spheres():
    """N = 20 (compiles its own size)."""
    position, radius = _scene(7, 20, True)
    for level in LEVELS:
        r = np.asarray(
            _resistance.resistance_matrix(position, radius, model=StokesianDynamics(level=level))
        )
        assert np.abs(r - r.T).max() < 1e-13 * np.abs(r).max()
        assert np.linalg.eigvalsh(0.5 * (r + r.T)).min() > 0


def test_large_separation_is_stokes_drag_with_oseen_coupling():
    """Two spheres far apart: diagonal -> 6 pi a, 8 pi a^3; the off-diagonal translation
    block is -(6 pi a1)(6 pi a2) (I + d d) / (8 pi r), relative error O(1/r^2)."""
    a = np.array([1.0, 1.7])
    d = np.array([2.0, -1.0, 2.0]) / 3.0
    for r in (1e2, 1e3, 1e4):
        x = np.stack([np.zeros(3), r * d])
        got = np.asarray(pair_fn("FTS", x, a))
        drag = np.diag([6 * np.pi * a[0]] * 3 + [8 * np.pi * a[0] ** 3] * 3)
        assert np.abs(got[:6, :6] - drag).max() < 50.0 / r**2
        oseen = -(36 * np.pi**2 * a[0] * a[1]) * (np.eye(3) + np.outer(d, d)) / (8 * np.pi * r)
        assert np.abs(got[:3, 6:9] - oseen).max() / np.abs(oseen).max() < 5.0 / r**2


# ------------------------------------------------------------------ gradient, switch-off


# This test hung twice inside XLA in earlier sessions: the jaxlib 0.10.x deadlock in
# batched LAPACK calls (see pyproject.toml and benchmarks/repro_lapack_deadlock.py),
# now excluded by the dependency pin; it is back in the default suite.
def test_grad_matches_finite_differences():
    """d R[entries] / d position (FTS with lubrication; the N = 12 scene has pairs in
    the switch-off band and close pairs) against central differences."""
    position, radius = _scene(12, 12, True)

    def entry(x):
        r = scene_fn("FTS", x, radius)
        return r[0, 6] + 0.3 * r[4, 13] + 0.1 * r[12, 20] + 0.05 * r[30, 66]

    g = np.asarray(jax.jit(jax.grad(entry))(jnp.asarray(position)))
    h = 1e-6
    for p, c in ((0, 0), (0, 2), (1, 1), (2, 0), (5, 2), (11, 1)):
        e = np.zeros_like(position)
        e[p, c] = h
        fd = (float(entry(position + e)) - float(entry(position - e))) / (2 * h)
        assert g[p, c] == pytest.approx(fd, rel=2e-6, abs=1e-6), (p, c)


def test_switch_off_is_c1():
    """lubrication_pair is continuous with a continuous first derivative at the start
    ((1 - f) range) and the end (range) of the switch-off, and zero beyond: one-sided
    difference quotients on either side agree (a kink would leave an O(1) jump)."""
    model = StokesianDynamics(level="F")
    d = jnp.array([0.0, 0.8, 0.6])
    pair = jax.jit(lambda s: _resistance.lubrication_pair(jnp.zeros(3), s * d, 1.0, 1.0, model))
    rng = model.lubrication_range
    assert float(jnp.abs(pair(rng + 1e-9)).max()) == 0.0
    assert float(jnp.abs(pair(30.0)).max()) == 0.0
    h = 1e-6
    for s0 in ((1 - LUBRICATION_TAPER_FRACTION) * rng, rng):
        left = (pair(s0) - pair(s0 - h)) / h
        right = (pair(s0 + h) - pair(s0)) / h
        typical = float(jnp.abs(pair(s0 - 0.3) - pair(s0 - 0.3 - h)).max()) / h
        assert float(jnp.abs(pair(s0 + h) - pair(s0 - h)).max()) < 1e-5 * typical
        assert float(jnp.abs(right - left).max()) < 1e-3 * typical
    w = _resistance.switch_weight(jnp.array([0.0, 3.4, 3.7, 4.0, 9.0]), 4.0)
    np.testing.assert_allclose(w, [1.0, 1.0, 0.5, 0.0, 0.0], atol=1e-15)


def test_neglected_correction_beyond_range():
    """What the range cuts off (stated in jaxsd/_resistance.py): for two equal spheres at
    FTS, |Delta X11A| / X11A = 2.0e-3 at s = 4 and decays like s^-6.3 (6 < s < 10); at
    F and FT it is 1.8e-2 at s = 4, decaying like s^-4.2. Exact scalars: the series
    evaluator of jaxsd._twobody."""
    d = np.array([0.0, 0.0, 1.0])

    def neglected(level, s):
        exact = reference.two_sphere_resistance(s, d, 1.0, 1.0, level)
        far = np.linalg.inv(reference.two_sphere_mobility(np.zeros(3), s * d, 1.0, 1.0, level))
        return abs(exact[2, 2] - far[2, 2]) / exact[2, 2]

    assert neglected("FTS", 4.0) == pytest.approx(2.0e-3, rel=0.05)
    slope = math.log(neglected("FTS", 6.0) / neglected("FTS", 10.0)) / math.log(10 / 6)
    assert 5.8 < slope < 6.8
    for level in ("F", "FT"):
        assert neglected(level, 4.0) == pytest.approx(1.8e-2, rel=0.05)


# ------------------------------------------------------------------ API


def test_pairs_argument_and_diagnostics():
    """The candidate-pair list: order and orientation do not matter; an empty list means
    no lubrication (the far-field model); diagnostics count what is listed."""
    position, radius = _scene(4, 12, True)
    full, diag = scene_fn("FTS", position, radius, return_diagnostics=True)
    i, j = np.triu_indices(12, 1)
    s = np.linalg.norm(position[i] - position[j], axis=1) * 2 / (radius[i] + radius[j])
    shuffled = np.random.default_rng(0).permutation(len(i))
    listed = scene_fn("FTS", position, radius, pairs=np.stack([j, i], axis=1)[shuffled])
    np.testing.assert_allclose(listed, full, rtol=0, atol=1e-12 * float(jnp.abs(full).max()))
    assert int(diag.n_lubricated) == np.sum(s < 4.0) > 0
    assert float(diag.min_gap) == pytest.approx(float(np.min(s) - 2.0), rel=1e-12)
    x = position[:2]
    none = pair_fn("FT", x, radius[:2], pairs=np.zeros((0, 2), dtype=int))
    far = _resistance.resistance_matrix(
        x, radius[:2], model=StokesianDynamics(level="FT", lubrication=False)
    )
    np.testing.assert_allclose(none, far, rtol=1e-14, atol=0)


def test_vmap_equals_loop():
    x = np.array([[0.0, 0.0, 0.0], [2.1, 0.3, -0.2]])
    batch = np.stack([x, x * 1.05, x + 0.1, x * 1.4])
    radius = np.array([1.0, 1.2])
    fn = jax.jit(jax.vmap(lambda p: pair_fn("F", p, radius)))
    got = np.asarray(fn(batch))
    for b in range(len(batch)):
        np.testing.assert_allclose(
            got[b], np.asarray(pair_fn("F", batch[b], radius)), rtol=1e-12, atol=1e-12
        )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(position=np.zeros((2, 2))), "shape"),
        (dict(position=np.zeros((0, 3))), "at least one"),
        (dict(position=np.array([[0.0, 0, 0], [np.nan, 0, 0]])), "NaN"),
        (dict(radius=np.array([1.0, -1.0])), "positive"),
        (dict(radius=np.array([1.0, 1.0, 1.0])), "radius"),
        (dict(radius=np.array([1.0, 20.0])), "ratio"),
        (dict(pairs=np.array([[0, 0]])), "distinct"),
        (dict(pairs=np.array([[0, 1], [1, 0]])), "twice"),
        (dict(pairs=np.array([0, 1])), r"\(P, 2\)"),
    ],
)
def test_input_errors(kwargs, match):
    args = dict(position=np.array([[0.0, 0, 0], [3.0, 0, 0]]), radius=1.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        _resistance.resistance_matrix(args.pop("position"), **args)


def test_model_validation():
    with pytest.raises(ValueError, match="level"):
        StokesianDynamics(level="FTT")
    with pytest.raises(ValueError, match="lubrication_range"):
        StokesianDynamics(lubrication_range=2.2)
    with pytest.raises(ValueError, match="lubrication must"):
        StokesianDynamics(lubrication=1)
    with pytest.raises(TypeError, match="model"):
        _resistance.resistance_matrix(np.zeros((1, 3)), model="FTS")
    for model, level, lub in (
        (StokesianDynamics(), "FTS", True),
        (RotnePragerYamakawa(), "F", False),
        (StokesDrag(), "FT", False),
    ):
        assert (model.level, model.lubrication) == (level, lub)
        assert isinstance(model.lubrication_range, float)


@pytest.mark.parametrize("level", ["F", "FT", "FTS"])
def test_pair_frame_inverse_is_the_inverse(level):
    """The block-wise inverse of the pair-frame far-field mobility (its symmetry groups,
    Gauss-Jordan per block) against NumPy's dense inverse, equal and unequal spheres."""
    from jaxsd._resistance import _pair_frame_inverse, _two_sphere_mobility_local

    for lam in (1.0, 0.2, 5.0):
        r = jnp.array([2.0001, 2.1, 3.0, 5.0]) * (1.0 + lam) / 2.0
        m = _two_sphere_mobility_local(r, jnp.asarray(1.0), jnp.asarray(lam), level)
        want = np.linalg.inv(np.asarray(m))
        got = np.asarray(_pair_frame_inverse(m, level))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13 * np.abs(want).max())
