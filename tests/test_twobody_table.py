"""The two-sphere table and its JAX interpolation (`jaxsd.resistance_scalars`).

Two kinds of truth: (1) a synthetic stand-in with exact closed forms, exact far-field series
in the canonical form of `_series.series_coefficients`, and the same 1/xi and ln(1/xi)
singularities as the real scalars -- it tests the interpolation machinery on its own;
(2) the shipped table against its generator `_series.evaluate` (SPEC: "a test checks a
sample of it against the generator"), and the two-sphere FT resistance matrix built from it
against its physics (symmetry, positive definiteness, far-field limit = inverse of the
Rotne-Prager-Yamakawa mobility).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.polynomial import polynomial as npoly

from jaxsd._constants import SCALAR_NAMES, TWOBODY_LAM_MAX, TWOBODY_LAM_MIN
from jaxsd._twobody import _table, resistance_scalars
from jaxsd._twobody._interp import TwoBodyTable, interpolate, load_table

# ----------------------------------------------------------------------------- stand-in

# Each stand-in scalar is sum of coef * lam^a / (1 + lam)^b * kind(s_JO), with kinds whose
# series in 1/s_JO are known exactly: "pole" 1/(s-2) = 1/xi, "log" ln(s/(s-2)) = ln(1/xi) +
# ln(s), "ratio" s/(s - 2p) - 1 (p = lam/(1+lam), lam-dependent coefficients), "lorentz"
# s^2/(s^2 + 4) (complex singularities at s = +-2i, i.e. |Im u| = 3 pi / 4), "const" 1.
STANDIN = {
    "X11A": [("const", 1.0, 0, 0), ("pole", 2.0, 2, 3), ("log", 0.2, 1, 1),
             ("lorentz", 0.1, 0, 0), ("ratio", 0.3, 0, 0)],
    "X12A": [("const", -0.2, 0, 0), ("pole", -0.5, 1, 1), ("log", -0.3, 2, 2)],
    "Y11A": [("const", 1.0, 0, 0), ("log", 0.3, 1, 1), ("ratio", 0.2, 1, 2)],
    "Y12B": [("log", 0.7, 3, 3), ("ratio", 1.0, 0, 0)],
}  # fmt: skip
STANDIN_ORDER = 120


def _standin_kind(kind, s, lam):
    p = lam / (1.0 + lam)
    return {
        "const": np.ones_like(s),
        "pole": 1.0 / (s - 2.0),
        "log": np.log(s / (s - 2.0)),
        "ratio": s / (s - 2.0 * p) - 1.0,
        "lorentz": s**2 / (s**2 + 4.0),
    }[kind]


def standin_evaluate(s, lam=1.0):
    s_jo = 2.0 * np.asarray(s, dtype=np.float64) / (1.0 + lam)
    return {
        name: sum(c * lam**a / (1 + lam) ** b * _standin_kind(k, s_jo, lam) for k, c, a, b in terms)
        for name, terms in STANDIN.items()
    }


def _standin_term(kind, k):
    """(c_k, extra lam power, extra (1+lam) power) of s_JO^-k in the series of `kind`."""
    if kind == "const":
        return float(k == 0), 0, 0
    if kind == "pole":
        return (2.0 ** (k - 1) if k else 0.0), 0, 0
    if kind == "log":
        return (2.0**k / k if k else 0.0), 0, 0
    if kind == "ratio":
        return (2.0**k if k else 0.0), k, k
    return ((-4.0) ** (k // 2) if k % 2 == 0 else 0.0), 0, 0  # lorentz


def standin_series(name):
    terms = STANDIN[name]
    e = max(b for *_, b in terms)
    c = np.zeros((STANDIN_ORDER + 1, STANDIN_ORDER + 8))  # degree <= k + e + a
    for kind, coef, a, b in terms:
        for k in range(STANDIN_ORDER + 1):
            ck, da, db = _standin_term(kind, k)
            if ck:
                poly = npoly.polypow([1.0, 1.0], k + e - b - db)  # (1 + lam)^(k + e - b - db)
                c[k, a + da : a + da + len(poly)] += coef * ck * poly
    return c, e


def test_standin_series_is_exact():
    # The stand-in's canonical series (what _interp sums beyond the table) equals its closed
    # form: otherwise the tests below would test nothing.
    s_jo, k = 6.0, np.arange(STANDIN_ORDER + 1)[:, None]
    for lam in (0.1, 1.0, 7.0):
        exact = standin_evaluate(s_jo * (1 + lam) / 2, lam)
        for name in STANDIN:
            c, e = standin_series(name)
            q = np.arange(c.shape[1])[None, :]
            value = np.sum(c * lam**q * (1 + lam) ** (-(k + e)) * s_jo ** (-k))
            assert value == pytest.approx(exact[name], rel=1e-13)


@pytest.fixture(scope="module")
def standin_table():
    arrays = _table.build_table(standin_evaluate, standin_series, names=tuple(STANDIN))
    return TwoBodyTable(arrays)


@pytest.fixture(scope="module")
def coarse_standin_table():
    # Coarse on purpose: table and series then differ by ~1e-4 near the switch, so that a
    # missing blend would show as a jump.
    arrays = _table.build_table(
        standin_evaluate, standin_series, names=tuple(STANDIN), step=1.0, n_lam=9, gap_far=6.0
    )
    return TwoBodyTable(arrays)


def test_standin_interpolation_accuracy(standin_table):
    # Quintic Hermite in u with h = 0.2: error <= h^6 max|f^(6)| / 46080; the stand-in's
    # sixth u-derivatives are O(|f|), so ~1e-9. Chebyshev in ln(lam): spectral, below that.
    u_mid, lam_mid = _table.off_grid_points(standin_table)
    err_lam1 = _table.interpolation_errors(standin_table, standin_evaluate, [1.0], u_mid)
    assert err_lam1.max() < 2e-9
    u_sample = u_mid[::3]
    err_lam = _table.interpolation_errors(standin_table, standin_evaluate, lam_mid[::4], u_sample)
    assert err_lam.max() < 3e-9
    far = np.linspace(standin_table.u_blend, standin_table.u_far + 5.0, 40)
    err_far = _table.interpolation_errors(standin_table, standin_evaluate, [0.1, 1.0, 10.0], far)
    assert err_far.max() < 2e-9


# ------------------------------------------------------------------ continuity (stand-in)


@pytest.fixture(scope="module")
def coarse_value_and_slope(coarse_standin_table):
    table = coarse_standin_table

    def values(u, lam):
        out = interpolate(table, (2.0 + jnp.exp(u)) * (1.0 + lam) / 2.0, lam)
        return jnp.stack([out[name] for name in STANDIN])

    both = jax.vmap(lambda u, lam: (values(u, lam), jax.jacfwd(values)(u, lam)), (0, None))
    return jax.jit(both)


@pytest.mark.parametrize("lam", [1.0, 0.3])
def test_switches_are_c1(coarse_standin_table, coarse_value_and_slope, lam):
    # At every switch u*: far-field blend ends (u_blend, u_far) and the clamp's ends
    # (u0 -+ w), value and du-slope from both sides agree to O(eps) (C1; C2 at the blend).
    table = coarse_standin_table
    w = table.clamp_half_width
    switches = np.array([table.u_blend, table.u_far, table.u0 - w, table.u0 + w])
    eps = 1e-6
    left, d_left = (np.asarray(a) for a in coarse_value_and_slope(switches - eps, lam))
    right, d_right = (np.asarray(a) for a in coarse_value_and_slope(switches + eps, lam))
    scale = np.abs(left) + np.abs(d_left)
    # |f(u+e) - f(u-e)| <= 2 e |f'| (+ O(e^2)); |f'(u+e) - f'(u-e)| <= 2 e |f''|, and
    # |f''| <= 1/(2w) |f'| + O(|f|) at the clamp: 1e-4 (|f| + |f'|) bounds both with margin.
    assert np.all(np.abs(right - left) <= 1e-4 * scale)
    assert np.all(np.abs(d_right - d_left) <= 1e-4 * scale)
    # The coarse table really does differ from the series near u_far (so the test can fail).
    u = np.array([table.u_blend + 0.25])
    tab_only = TwoBodyTable({**_table_arrays(table), "u_blend": table.u_far + 1.0})
    s = (2.0 + np.exp(u)) * (1.0 + lam) / 2.0
    assert (
        abs(interpolate(tab_only, s, lam)["X11A"][0] - standin_evaluate(s, lam)["X11A"][0]) > 1e-7
    )


def _table_arrays(table):
    return {
        "names": np.array(table.names),
        **{k: getattr(table, k) for k in TwoBodyTable._ARRAYS + TwoBodyTable._FLOATS},
    }


def test_gaps_below_the_table_are_clamped(standin_table):
    table = standin_table
    xi0 = math.exp(table.u0)
    below = np.array([xi0 * math.exp(-table.clamp_half_width) * 0.999, 1e-9, 1e-13, 0.0, -0.5])
    values = interpolate(table, 2.0 + below, 1.0)
    at_node = standin_evaluate(2.0 + xi0, 1.0)  # the first node's exact value
    for name in STANDIN:
        np.testing.assert_allclose(values[name], at_node[name], rtol=1e-13)


# ------------------------------------------------------------------------ shipped table


@pytest.fixture(scope="module")
def shipped():
    return load_table()


@pytest.fixture(scope="module")
def scalars_jit():
    return jax.jit(resistance_scalars)


def _evaluate():
    from jaxsd._twobody._series import evaluate

    return evaluate


def test_shipped_table_matches_generator_at_lam_1(shipped):
    # SPEC: a test checks a sample of the table against the generator. Target: 1e-8 relative
    # (to |f|, or to the largest |f| within +-1 in ln xi where f changes sign) at every
    # off-grid point with xi >= 1.3e-6 -- the u midpoints, where the error peaks.
    u_mid, _ = _table.off_grid_points(shipped)
    err = _table.interpolation_errors(shipped, _evaluate(), [1.0], u_mid)
    worst = {n: float(err[i].max()) for i, n in enumerate(shipped.names) if err[i].max() >= 1e-8}
    assert not worst, worst


def test_shipped_table_matches_generator_off_node_lam(shipped):
    # Between Chebyshev nodes in ln(lam) (the worst places), a sample of gaps: measured
    # <= 2.6e-9 (jaxsd/data/README.md); the bound is the lam = 1 target, 1e-8.
    u_mid, lam_mid = _table.off_grid_points(shipped)
    # the two ends, the middle, one in between (each costs a near-contact fit, 10-40 s)
    lam = lam_mid[[0, 16, 24, -1]]
    err = _table.interpolation_errors(shipped, _evaluate(), lam, u_mid[::5])
    worst = {n: float(err[i].max()) for i, n in enumerate(shipped.names) if err[i].max() >= 1e-8}
    assert not worst, worst


def test_far_field_beyond_the_table_matches_generator(shipped):
    # Beyond u_far the series alone is used (the blend interval is covered by the tests above).
    u = np.linspace(shipped.u_far, shipped.u_far + 6.0, 25)
    err = _table.interpolation_errors(shipped, _evaluate(), [0.1, 1.0, 3.3, 10.0], u)
    assert err.max() < 1e-12


def test_shipped_table_has_documented_grid(shipped):
    assert shipped.names == SCALAR_NAMES
    assert (shipped.lam_min, shipped.lam_max) == (TWOBODY_LAM_MIN, TWOBODY_LAM_MAX)
    assert shipped.u0 == pytest.approx(math.log(1e-6), abs=1e-12)
    # lam = 1 is the middle Chebyshev node exactly.
    assert _table.lam_nodes(shipped.coef.shape[1])[shipped.coef.shape[1] // 2] == 1.0


# ---------------------------------------------------------------- autodiff and transforms


_reverse_grads = jax.jit(jax.vmap(jax.jacrev(resistance_scalars), (0, None)))


@pytest.mark.parametrize("lam", [1.0, 0.25])
def test_grad_matches_finite_differences(scalars_jit, lam):
    # Central differences of the interpolant itself, step d = 1e-4 xi: truncation
    # (d/xi)^2 ~ 1e-8 relative (1/xi-type functions have f'''/f' ~ 6/xi^2), rounding
    # 1e-16 xi / d = 1e-12. Tolerance 1e-6 of |f'| plus 1e-9 of the natural scale |f| / xi.
    gaps = np.array([1e-4, 1e-2, 0.3, 3.0, 30.0])
    s = (2.0 + gaps) * (1.0 + lam) / 2.0  # s such that xi = gap
    step = 1e-4 * gaps * (1.0 + lam) / 2.0
    # Reverse mode (jacrev: one jax.grad per scalar), the lam value traced (one compile).
    grads = _reverse_grads(jnp.asarray(s), lam)
    plus, minus = scalars_jit(s + step, lam), scalars_jit(s - step, lam)
    values = scalars_jit(s, lam)
    for name in SCALAR_NAMES:
        g = np.asarray(grads[name])
        assert np.all(np.isfinite(g)), name
        fd = (np.asarray(plus[name]) - np.asarray(minus[name])) / (2.0 * step)
        ds_dxi = (1.0 + lam) / 2.0
        tol = 1e-6 * np.abs(fd) + 1e-9 * np.abs(np.asarray(values[name])) / (gaps * ds_dxi)
        np.testing.assert_array_less(np.abs(g - fd), tol, err_msg=name)


def test_grad_matches_generator_derivative():
    # d f / d s of the interpolant against the generator's derivative: Richardson-extrapolated
    # central differences, steps 1e-4 and 2e-4 of the gap (truncation O(1e-16); the
    # generator's rounding noise, ~1e-13 relative near contact, gives ~1e-9). Measured
    # misfit <= 7e-7 of |f'| + 0.01 |f| / xi (the quintic's derivative error is ~6/h times
    # its value error); tolerance 2e-6.
    evaluate = _evaluate()
    gaps = np.array([1e-4, 1e-2, 0.5, 5.0, 12.0])
    s = 2.0 + gaps
    h = 1e-4 * gaps
    grads = jax.vmap(jax.jacfwd(resistance_scalars))(jnp.asarray(s))
    p1, m1, p2, m2, f = (evaluate(x) for x in (s + h, s - h, s + 2 * h, s - 2 * h, s))
    for name in SCALAR_NAMES:
        d1 = (p1[name] - m1[name]) / (2 * h)
        d2 = (p2[name] - m2[name]) / (4 * h)
        fd = (4 * d1 - d2) / 3
        scale = np.abs(fd) + 1e-2 * np.abs(f[name]) / gaps
        assert np.all(np.abs(np.asarray(grads[name]) - fd) <= 2e-6 * scale), name


def test_derivative_with_respect_to_lam_is_finite_and_right():
    # Forward mode in lam at fixed s_JO = 2.01, at the ends of the range, at a node (1) and
    # off the nodes; inside the range also against central differences of the interpolant
    # (step 1e-6 lam: truncation ~1e-12; rounding of s = 2.01 (1 + lam) / 2 moves xi by
    # ~(s / xi) eps, so the difference quotient carries ~400 eps |f| / 2e-6 ~ 4e-8 |f|).
    def at_fixed_gap(lam):
        return resistance_scalars(2.01 * (1.0 + lam) / 2.0, lam)

    lam = jnp.array([0.1, 0.7, 1.0, 3.0, 10.0])
    d_lam = jax.vmap(jax.jacfwd(at_fixed_gap))(lam)
    inner = lam[1:-1]
    step = 1e-6 * inner
    plus, minus, value = at_fixed_gap(inner + step), at_fixed_gap(inner - step), at_fixed_gap(inner)
    for name in SCALAR_NAMES:
        d = np.asarray(d_lam[name])
        assert np.all(np.isfinite(d)), name
        fd = (np.asarray(plus[name]) - np.asarray(minus[name])) / (2 * step)
        tol = 1e-5 * np.abs(fd) + 1e-7 * np.abs(np.asarray(value[name]))
        assert np.all(np.abs(d[1:-1] - fd) <= tol), name


def test_vmap_jit_and_broadcasting_agree():
    s = np.array([2.0005, 2.3, 4.0, 50.0])
    batch = resistance_scalars(s, 1.0)
    single = jax.vmap(lambda x: resistance_scalars(x, 1.0))(jnp.asarray(s))
    lam = np.array([0.1, 0.5, 2.0, 10.0])
    per_lam = jax.vmap(resistance_scalars)(jnp.asarray(s * (1 + lam) / 2), jnp.asarray(lam))
    broadcast = resistance_scalars(s * (1 + lam) / 2, lam)
    loop = [
        resistance_scalars(float(a) * (1 + b) / 2, float(b)) for a, b in zip(s, lam, strict=True)
    ]
    grid = resistance_scalars(s[:, None], lam[None, :])
    for name in SCALAR_NAMES:
        np.testing.assert_allclose(single[name], batch[name], rtol=1e-14)
        np.testing.assert_allclose(per_lam[name], broadcast[name], rtol=1e-13)
        np.testing.assert_allclose(broadcast[name], [v[name] for v in loop], rtol=1e-13)
        assert grid[name].shape == (4, 4)
        np.testing.assert_allclose(
            np.diag(grid[name]), resistance_scalars(s, lam)[name], rtol=1e-13
        )


def test_float32_gives_finite_sensible_values(scalars_jit):
    # float32 in, float32 out; finite everywhere including contact, overlap and far away.
    # Accuracy is limited by s itself: float32 s = 2 + xi resolves xi only to ~1e-7 / xi
    # relative, hence the comparison with float64 at gaps >= 1e-2 only.
    s = np.array([2.0 - 1e-3, 2.0 + 1e-7, 2.0 + 1e-4, 2.01, 2.5, 4.0, 100.0, 1e6], np.float32)
    v32 = scalars_jit(jnp.asarray(s), jnp.float32(1.0))
    v64 = scalars_jit(s.astype(np.float64), 1.0)
    g32 = jax.vmap(jax.jacfwd(lambda x: resistance_scalars(x, jnp.float32(0.5))["Y11A"]))(
        jnp.asarray(s)
    )
    assert g32.dtype == jnp.float32 and np.all(np.isfinite(g32))
    for name in SCALAR_NAMES:
        assert v32[name].dtype == jnp.float32
        assert np.all(np.isfinite(v32[name])), name
        ref = np.asarray(v64[name])[3:]
        err = np.abs(np.asarray(v32[name])[3:] - ref)
        assert np.all(err <= 1e-4 * np.abs(ref) + 1e-6), name


# -------------------------------------------------------------------------- bad input


def test_bad_input_is_rejected_before_tracing():
    with pytest.raises(ValueError, match="positive"):
        resistance_scalars(np.array([2.5, 0.0]))
    with pytest.raises(ValueError, match="positive"):
        resistance_scalars(np.array([np.nan]))
    with pytest.raises(ValueError, match="lam"):
        resistance_scalars(3.0, 0.05)
    with pytest.raises(ValueError, match="lam"):
        resistance_scalars(3.0, np.array([1.0, 11.0]))
    with pytest.raises(TypeError):
        resistance_scalars(np.array(["a"]))


def test_empty_input_gives_empty_output():
    for lam in (1.0, np.ones((0, 1))):
        out = resistance_scalars(np.full((0, 3), 3.0), lam)
        assert set(out) == set(SCALAR_NAMES) and out["X11A"].shape == (0, 3)


def test_inside_jit_lam_is_clipped_and_contact_is_clamped(scalars_jit):
    clipped = scalars_jit(30.0, 20.0)
    at_edge = scalars_jit(30.0, 10.0)  # the scalars of the clipped lam, at the same s
    overlap, touching = scalars_jit(1.5, 1.0), scalars_jit(2.0, 1.0)
    for name in SCALAR_NAMES:
        np.testing.assert_allclose(clipped[name], at_edge[name], rtol=1e-12)
        assert np.isfinite(overlap[name]) and overlap[name] == touching[name]


# ------------------------------------------------------------- FT resistance matrix


def _levi_civita_dot(d):
    """(eps . d)_ij = eps_ijk d_k."""
    return np.array([[0.0, d[2], -d[1]], [-d[2], 0.0, d[0]], [d[1], -d[0], 0.0]])


def ft_resistance_matrix(s, lam, scalars):
    """12 x 12 two-sphere resistance in JO84 form, mu = 1, a1 = 1, a2 = lam, d = e_x:
    (F1, F2, T1, T2) = R (U1, U2, Omega1, Omega2), with (JO84 1.6; docs/ARCHITECTURE.md)
    A^(ab) = 3 pi (a_a + a_b) [X^A dd + Y^A (I - dd)], B^(ab) = pi (a_a + a_b)^2 Y^B eps.d,
    C^(ab) = pi (a_a + a_b)^3 [X^C dd + Y^C (I - dd)], B~^(ab) = B^(ba)^T; the 21 and 22
    scalars from X_{3-a,3-b}(lam) = X_ab(1/lam) and Y^B_{3-a,3-b}(lam) = -Y^B_ab(1/lam)
    (JO84 section 1), evaluated at the same s_JO, i.e. s / lam."""
    d = np.array([1.0, 0.0, 0.0])
    dd, eye = np.outer(d, d), np.eye(3)
    radius = (1.0, lam)
    own, other = scalars(s, lam), scalars(s / lam, 1.0 / lam)

    def get(kind, a, b):
        # kind e.g. "XA"; a, b in {0, 1}
        if a == 0:
            return float(own[f"{kind[0]}1{b + 1}{kind[1]}"])
        return float(other[f"{kind[0]}1{2 - b}{kind[1]}"]) * (-1.0 if kind == "YB" else 1.0)

    r = np.zeros((12, 12))
    for a in range(2):
        for b in range(2):
            sa = radius[a] + radius[b]
            blk_a = 3 * np.pi * sa * (get("XA", a, b) * dd + get("YA", a, b) * (eye - dd))
            blk_b = np.pi * sa**2 * get("YB", a, b) * _levi_civita_dot(d)
            blk_c = np.pi * sa**3 * (get("XC", a, b) * dd + get("YC", a, b) * (eye - dd))
            r[3 * a : 3 * a + 3, 3 * b : 3 * b + 3] = blk_a
            r[6 + 3 * a : 9 + 3 * a, 3 * b : 3 * b + 3] = blk_b
            r[3 * b : 3 * b + 3, 6 + 3 * a : 9 + 3 * a] = blk_b.T
            r[6 + 3 * a : 9 + 3 * a, 6 + 3 * b : 9 + 3 * b] = blk_c
    return r


def _cross_matrix(v):
    """[v]_x with [v]_x w = v x w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rpy_ft_mobility(r, lam):
    """Rotne-Prager-Yamakawa FT mobility of two spheres (a1 = 1, a2 = lam, centres 0 and
    r e_x), same ordering as `ft_resistance_matrix` (Kim & Karrila 1991 ch. 8; rotlet
    couplings: Omega_i = F_j x r_ij / (8 pi r^3), r_ij = x_i - x_j)."""
    a = (1.0, lam)
    x = (np.zeros(3), np.array([r, 0.0, 0.0]))
    m = np.zeros((12, 12))
    eye = np.eye(3)
    for i in range(2):
        ti, ri = slice(3 * i, 3 * i + 3), slice(6 + 3 * i, 9 + 3 * i)
        m[ti, ti] = eye / (6 * np.pi * a[i])
        m[ri, ri] = eye / (8 * np.pi * a[i] ** 3)
        j = 1 - i
        tj, rj = slice(3 * j, 3 * j + 3), slice(6 + 3 * j, 9 + 3 * j)
        e = (x[i] - x[j]) / r
        ee = np.outer(e, e)
        a2 = a[0] ** 2 + a[1] ** 2
        m[ti, tj] = ((1 + a2 / (3 * r * r)) * eye + (1 - a2 / (r * r)) * ee) / (8 * np.pi * r)
        m[ri, rj] = -(eye - 3 * ee) / (16 * np.pi * r**3)
        m[ri, tj] = -_cross_matrix(e) / (8 * np.pi * r * r)  # Omega_i from F_j: F x e
        m[ti, rj] = -_cross_matrix(e) / (8 * np.pi * r * r)  # U_i from T_j: T x e
    return m


@pytest.mark.parametrize("lam", [1.0, 0.5, 0.2, 4.0])
def test_ft_matrix_is_symmetric_positive_definite(scalars_jit, lam):
    # Gaps xi from 1e-6 to 100. Symmetry of A and C is not built in: A^(21) comes from
    # X12A(1/lam) and A^(12) from X12A(lam), so it checks reciprocity on the table.
    for gap in np.logspace(-6, 2, 17):
        s = (2.0 + gap) * (1.0 + lam) / 2.0
        r = ft_resistance_matrix(s, lam, scalars_jit)
        assert np.abs(r - r.T).max() <= 1e-8 * np.abs(r).max(), gap
        eig = np.linalg.eigvalsh(0.5 * (r + r.T))
        assert eig.min() > 0.0, (gap, eig.min())


@pytest.mark.parametrize("lam", [1.0, 0.5, 3.0])
def test_ft_matrix_far_field_is_inverse_rpy_mobility(scalars_jit, lam):
    # Far apart, exact two-sphere resistance = inverse RPY mobility + O(r^-4) (RPY is exact
    # to r^-3 in the mobility; Kim & Karrila ch. 8). Each block's misfit, relative to the
    # isolated-sphere diagonal, must fall like r^-4 (a wrong normalisation or sign of a
    # block gives an O(r^-2) or O(1) misfit instead).
    misfit = []
    radii = np.array([10.0, 20.0, 40.0]) * (1 + lam) / 2
    for r in radii:
        exact = ft_resistance_matrix(r, lam, scalars_jit)  # s = r / a1 = r
        rpy = np.linalg.inv(rpy_ft_mobility(r, lam))
        scale = np.sqrt(np.outer(np.diag(exact), np.diag(exact)))
        misfit.append(np.max(np.abs(exact - rpy) / scale))
    misfit = np.array(misfit)
    assert misfit[0] < 20.0 / (radii[0] / ((1 + lam) / 2)) ** 4
    assert np.all(misfit[1:] / misfit[:-1] < 2.0**-3.5), misfit
