"""Matrix-free far field (issue 17): the spectral Ewald and direct-sum products against
the dense matrices, their symmetry and positivity, translation invariance, gradients, and
the neighbour list against brute force."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsd._ewald import periodic_grand_mobility
from jaxsd._farfield import DirectSumOperator, farfield_operator, pair_product
from jaxsd._mobility import grand_mobility, level_size, pair_mobility_block
from jaxsd._neighbours import neighbour_list
from jaxsd._spectral_ewald import SpectralEwaldOperator, spectral_ewald_parameters

BOX = (8.0, 9.0, 10.0)
LEVELS = ("F", "FT", "FTS")


def _random_spheres(n, box, radius_range, seed, gap=0.2):
    """Random non-overlapping (minimum image) polydisperse spheres, NumPy."""
    rng = np.random.default_rng(seed)
    side = np.asarray(box)
    position, radius = [], []
    while len(position) < n:
        p = rng.uniform(0.0, 1.0, 3) * side
        a = rng.uniform(*radius_range)
        ok = True
        for q, b in zip(position, radius, strict=True):
            d = p - q
            d -= side * np.round(d / side)
            ok &= np.linalg.norm(d) > a + b + gap
        if ok:
            position.append(p)
            radius.append(a)
    return np.array(position), np.array(radius)


@pytest.fixture(scope="module")
def periodic_scene():
    return _random_spheres(12, BOX, (0.6, 1.0), seed=1)


class _Lazy(dict):
    """Built on first use and shared by the module's tests (each level compiles once)."""

    def __init__(self, build):
        super().__init__()
        self._build = build

    def __missing__(self, key):
        self[key] = value = self._build(key)
        return value


@pytest.fixture(scope="module")
def dense_periodic(periodic_scene):
    position, radius = periodic_scene
    return _Lazy(lambda lv: np.asarray(periodic_grand_mobility(position, radius, BOX, lv)))


@pytest.fixture(scope="module")
def spectral(periodic_scene):
    position, radius = periodic_scene
    return _Lazy(lambda key: farfield_operator(position, radius, BOX, key[0], tolerance=key[1]))


def _relative_error(op, matrix, seed):
    x = np.random.default_rng(seed).normal(size=matrix.shape[0])
    reference = matrix @ x
    return np.linalg.norm(np.asarray(op(x)) - reference) / np.linalg.norm(reference)


# --------------------------------------------------------------------------------------
# Neighbour list
# --------------------------------------------------------------------------------------


def _brute_pairs(position, cutoff, box):
    """Every (i, j, image) closer than the cutoff, over all images within reach."""
    n = len(position)
    if box is None:
        images = np.zeros((1, 3), int)
    else:
        images = np.array(list(itertools.product(range(-6, 7), repeat=3)))
    shift = images * (np.asarray(box) if box is not None else 0.0)
    rho = position[:, None, None, :] - position[None, :, None, :] - shift[None, None]
    close = np.linalg.norm(rho, axis=-1) < cutoff
    own = (np.arange(n)[:, None] == np.arange(n)[None, :])[..., None] & ~images.any(axis=1)
    i, j, m = np.nonzero(close & ~own)
    return {(a, b, tuple(int(v) for v in images[c])) for a, b, c in zip(i, j, m, strict=True)}


def _listed_pairs(nl):
    index, image = np.asarray(nl.index), np.asarray(nl.image)
    n = index.shape[0]
    return {
        (i, int(index[i, c]), tuple(int(v) for v in image[i, c]))
        for i in range(n)
        for c in range(index.shape[1])
        if index[i, c] < n
    }


@pytest.mark.parametrize(
    ("box", "cutoff"),
    [((5.0, 6.0, 7.0), 2.0), ((3.0, 3.0, 3.0), 4.0), (None, 2.5), ((10.0, 10.0, 10.0), 3.0)],
    ids=["periodic", "box-shorter-than-cutoff", "unbounded", "sparse"],
)
def test_neighbour_list_matches_brute_force(box, cutoff):
    # Positions outside the box too (the list wraps them itself).
    position = np.random.default_rng(0).uniform(-3.0, 8.0, (30, 3))
    nl = neighbour_list(position, cutoff, box)
    assert not bool(nl.overflow)
    assert _listed_pairs(nl) == _brute_pairs(position, cutoff, box)
    # Displacements are those of the listed images.
    rho = np.asarray(nl.displacement(jnp.asarray(position)))
    r = np.linalg.norm(rho, axis=-1)[np.asarray(nl.valid)]
    assert np.all(r < cutoff)


def test_neighbour_list_overflow_flag():
    position = np.random.default_rng(0).uniform(0.0, 6.0, (40, 3))
    box = (6.0, 6.0, 6.0)
    full = neighbour_list(position, 2.0, box)
    assert not bool(full.overflow)
    most = int(np.max(np.asarray(full.count)))
    few_rows = neighbour_list(position, 2.0, box, max_neighbours=most - 1, cell_capacity=40)
    assert bool(few_rows.overflow)
    small_cells = neighbour_list(position, 2.0, box, max_neighbours=most, cell_capacity=1)
    assert bool(small_cells.overflow)
    exact = neighbour_list(position, 2.0, box, max_neighbours=most, cell_capacity=40)
    assert not bool(exact.overflow)
    assert _listed_pairs(exact) == _listed_pairs(full)


@pytest.mark.tier2  # compiles one more operator (~15 s)
def test_overflowed_operator_refuses(periodic_scene):
    position, radius = periodic_scene
    op = farfield_operator(position, radius, BOX, "F", tolerance=1e-4, max_neighbours=1)
    assert bool(op.neighbours.overflow)
    with pytest.raises(Exception, match="overflowed"):
        jax.block_until_ready(op(np.ones(op.size)))


# --------------------------------------------------------------------------------------
# Periodic: spectral Ewald against the dense Ewald sum
# --------------------------------------------------------------------------------------


# FT and FTS compile for ~10-20 s each: second tier.
LEVEL_TIERS = [
    "F",
    pytest.param("FT", marks=pytest.mark.tier2),
    pytest.param("FTS", marks=pytest.mark.tier2),
]


@pytest.mark.parametrize("level", LEVEL_TIERS)
def test_spectral_ewald_matches_dense(spectral, dense_periodic, level):
    errors = {}
    for tol in (1e-4, 1e-8):
        op = spectral[(level, tol)]
        assert isinstance(op, SpectralEwaldOperator)
        errors[tol] = max(_relative_error(op, dense_periodic[level], s) for s in range(3))
        assert errors[tol] < tol, (level, tol, errors[tol])
    # The error falls with the tolerance (by more than two of the four decades).
    assert errors[1e-8] < 1e-2 * errors[1e-4]


@pytest.mark.parametrize("level", LEVEL_TIERS)
def test_spectral_ewald_symmetric_positive(spectral, level):
    op = spectral[(level, 1e-8)]
    rng = np.random.default_rng(5)
    for _ in range(3):
        x, y = rng.normal(size=(2, op.size))
        xmy, ymx = float(x @ op(y)), float(y @ op(x))
        scale = np.sqrt(float(x @ op(x)) * float(y @ op(y)))
        # The wave part is S^T G S (exactly symmetric); the real part sums each pair from
        # both sides: symmetric to rounding.
        assert abs(xmy - ymx) < 1e-12 * scale
        assert float(x @ op(x)) > 0.0


def test_spectral_ewald_translation_invariant(periodic_scene, spectral):
    position, radius = periodic_scene
    op = spectral[("F", 1e-8)]
    x = np.random.default_rng(3).normal(size=op.size)
    shift = np.array([3.3, -7.1, 12.6])  # moves spheres across the boundary and the grid
    moved = farfield_operator(position + shift, radius, BOX, "F", tolerance=1e-8)
    reference = np.asarray(op(x))
    assert np.linalg.norm(np.asarray(moved(x)) - reference) < 1e-8 * np.linalg.norm(reference)


@pytest.mark.tier2  # compiles the dense and matrix-free gradients (~50 s)
def test_spectral_ewald_gradient_matches_dense(periodic_scene):
    position, radius = periodic_scene
    rng = np.random.default_rng(4)
    x, y = rng.normal(size=(2, position.shape[0] * 3))

    def dense(p):
        return y @ periodic_grand_mobility(p, radius, BOX, "F", radius_max=1.0) @ x

    def matrix_free(p):
        op = farfield_operator(p, radius, BOX, "F", tolerance=1e-8, radius_max=1.0)
        return y @ op(x)

    expected = np.asarray(jax.grad(dense)(jnp.asarray(position)))
    got = np.asarray(jax.jit(jax.grad(matrix_free))(jnp.asarray(position)))
    assert np.linalg.norm(got - expected) < 1e-6 * np.linalg.norm(expected)


def test_spectral_ewald_parameters_follow_tolerance():
    loose = spectral_ewald_parameters(BOX, "FTS", radius=1.0, count=12, tolerance=1e-4)
    tight = spectral_ewald_parameters(BOX, "FTS", radius=1.0, count=12, tolerance=1e-8)
    assert tight.alpha > loose.alpha  # same real-space cutoff, faster decay needed
    assert tight.support > loose.support and min(tight.grid) > min(loose.grid)
    assert all(e <= 1e-8 / 4 for e in tight.estimates)
    with pytest.raises(ValueError, match="tolerance"):
        spectral_ewald_parameters(BOX, "F", tolerance=0.5)


# --------------------------------------------------------------------------------------
# Unbounded: the chunked direct sum against the dense RPY matrix
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def unbounded_scene():
    rng = np.random.default_rng(2)
    position = rng.uniform(0.0, 12.0, (15, 3))
    radius = rng.uniform(0.5, 1.2, 15)
    position[1] = position[0] + [1.0, 0.3, 0.0]  # one overlapping pair (Zuk et al. forms)
    return position, radius


@pytest.mark.parametrize("level", ["F", "FT", "FTS"])
def test_pair_product_applies_the_pair_block(level):
    # The direct sum's pair kernel (vectors rotated into the pair frame, the block's
    # non-zero entries, rotated back) against the lab-frame block times the vector: random
    # directions (both signs of d_z, the two branches of the frame map), unequal radii,
    # separated and overlapping pairs (Zuk et al.'s forms).
    rng = np.random.default_rng(7)
    p, k = 40, level_size(level)
    x_i = rng.normal(size=(p, 3))
    d = rng.normal(size=(p, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a_i, a_j = rng.uniform(0.5, 1.5, p), rng.uniform(0.5, 1.5, p)
    r = (a_i + a_j) * rng.uniform(0.3, 3.0, p)  # a third of them overlapping
    x_j = x_i + r[:, None] * d
    v = rng.normal(size=(p, k))
    block = np.asarray(pair_mobility_block(x_i, x_j, a_i, a_j, level))
    expected = np.einsum("pab,pb->pa", block, v)
    got = np.asarray(pair_product(d, r, a_i, a_j, v, level))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-14 * np.abs(expected).max())


@pytest.mark.parametrize("level", LEVEL_TIERS)
def test_direct_sum_matches_dense(unbounded_scene, level):
    position, radius = unbounded_scene
    matrix = np.asarray(grand_mobility(position, radius, level))
    op = farfield_operator(position, radius, None, level, chunk=4)  # 15 rows: 4 chunks
    assert isinstance(op, DirectSumOperator)
    assert _relative_error(op, matrix, 0) < 1e-13
    # Translation invariance (exact up to rounding) and the (N, k) shape.
    x = np.random.default_rng(1).normal(size=(15, level_size(level)))
    moved = farfield_operator(position + 100.0, radius, None, level, chunk=4)
    np.testing.assert_allclose(np.asarray(moved(x)), np.asarray(op(x)), rtol=0, atol=1e-12)


def test_tiles_enumerate_the_upper_triangle():
    from jaxsd._farfield import _upper_pair

    for blocks in (1, 2, 3, 7, 32, 3125):  # 3125: the tiles of 10^5 spheres
        i, j = _upper_pair(jnp.arange(blocks * (blocks + 1) // 2), blocks)
        expected = np.array([(a, b) for a in range(blocks) for b in range(a, blocks)])
        np.testing.assert_array_equal(np.stack([i, j], -1), expected)


@pytest.mark.parametrize("level", LEVEL_TIERS)
def test_direct_sum_in_tiles_matches_dense(unbounded_scene, level, monkeypatch):
    """Each pair once for both directions (M_ji = M_ij^T), in tiles: 15 spheres in tiles
    of 4 (diagonal tiles, off-diagonal ones, one padding sphere), against the dense
    grand mobility; and the derivative of y . M x with respect to the centres."""
    from jaxsd import _farfield

    monkeypatch.setattr(_farfield, "TILED_FROM", 2)
    monkeypatch.setattr(_farfield, "TILE", 4)
    position, radius = unbounded_scene
    matrix = np.asarray(grand_mobility(position, radius, level))
    op = farfield_operator(position, radius, None, level, chunk=3)  # chunk: a fresh trace
    assert _relative_error(op, matrix, 0) < 1e-13
    if level != "FTS":
        return
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(2, matrix.shape[0]))
    tiled = jax.grad(lambda p: y @ farfield_operator(p, radius, None, level, chunk=3)(x))
    dense = jax.grad(lambda p: y @ grand_mobility(p, radius, level) @ x)
    expected = np.asarray(dense(jnp.asarray(position)))
    got = np.asarray(tiled(jnp.asarray(position)))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * np.abs(expected).max())


@pytest.mark.tier2  # compiles a traced build of the operator (~30 s)
def test_operator_inside_jit(periodic_scene):
    position, radius = periodic_scene
    x = np.random.default_rng(6).normal(size=position.shape[0] * 3)

    @jax.jit
    def apply(p, x):
        return farfield_operator(p, radius, BOX, "F", tolerance=1e-4, radius_max=1.0)(x)

    op = farfield_operator(position, radius, BOX, "F", tolerance=1e-4, radius_max=1.0)
    np.testing.assert_allclose(np.asarray(apply(position, x)), np.asarray(op(x)), atol=1e-13)


def test_bad_input():
    with pytest.raises(ValueError, match="shape"):
        farfield_operator(np.zeros((3, 2)), 1.0)
    op = farfield_operator(np.zeros((2, 3)) + [[0, 0, 0], [3, 0, 0]], 1.0, None, "F")
    with pytest.raises(ValueError, match="x must have shape"):
        op(np.zeros(5))
