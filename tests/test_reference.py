"""JAX (jaxsd._mobility, jaxsd._resistance) against the NumPy reference (jaxsd.reference).

The reference builds every far-field coupling from derivative tensors of r and 1/r and the
two-sphere tensors index by index, and inverts the whole grand mobility densely; the JAX
code uses closed-form scalar functions, closed-form basis contractions and a Schur
complement. Both get the same two-sphere scalars (``resistance_scalars``), so they must
agree to rounding: 1e-12 relative to the largest entry.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import random_spheres

from jaxsd import _mobility, _resistance, reference
from jaxsd._models import RotnePragerYamakawa, StokesDrag, StokesianDynamics
from jaxsd._twobody import resistance_scalars

LEVELS = ("F", "FT", "FTS")


def numpy_scalars(s, lam):
    return {k: np.asarray(v, dtype=np.float64) for k, v in resistance_scalars(s, lam).items()}


def _scene(seed, n, polydisperse):
    return random_spheres(seed, n, polydisperse)


@pytest.fixture(scope="module", params=[False, True], ids=["equal", "unequal"])
def scene(request):
    position, radius = _scene(21, 12, request.param)
    # One pair almost touching, one inside the switch-off band (s = 3.6 .. 4).
    direction = np.array([0.0, 0.6, 0.8])
    position[1] = position[0] + direction * (radius[0] + radius[1]) * (1 + 2e-4)
    i, j = np.triu_indices(12, 1)
    s = np.linalg.norm(position[i] - position[j], axis=1) * 2 / (radius[i] + radius[j])
    assert np.min(s) > 2.0
    return position, radius


def _rel(a, b):
    return np.abs(np.asarray(a) - b).max() / np.abs(b).max()


@pytest.mark.parametrize("level", LEVELS)
@pytest.mark.parametrize("lubrication", [True, False])
def test_resistance_matrix_equals_reference(scene, level, lubrication):
    position, radius = scene
    model = StokesianDynamics(level=level, lubrication=lubrication)
    got = _resistance.resistance_matrix(position, radius, model=model)
    want = reference.resistance_matrix(position, radius, model=model, scalars=numpy_scalars)
    assert _rel(got, want) < 1e-12


@pytest.mark.parametrize("model", [RotnePragerYamakawa(), StokesDrag()])
def test_other_models_equal_reference(scene, model):
    position, radius = scene
    got = _resistance.resistance_matrix(position, radius, model=model)
    want = reference.resistance_matrix(position, radius, model=model)
    assert _rel(got, want) < 1e-12


def test_grand_resistance_equals_reference(scene):
    """The whole 11N grand resistance (stresslet rows: G, H, M assembly)."""
    position, radius = scene
    model = StokesianDynamics()
    got = _resistance.grand_resistance_matrix(position, radius, model=model)
    want = reference.grand_resistance_matrix(position, radius, model=model, scalars=numpy_scalars)
    assert _rel(got, want) < 1e-12


@pytest.mark.parametrize("level", LEVELS)
def test_grand_mobility_equals_reference_with_overlaps(level):
    """Including overlapping pairs (Zuk et al. forms) and one sphere inside another."""
    position, radius = _scene(5, 6, True)
    position[1] = position[0] + np.array([1.0, 0.0, 0.0]) * (radius[0] + radius[1]) * 0.7
    position[3] = position[2] + np.array([0.0, 0.1, 0.0])
    radius[3] = 0.3
    radius[2] = 1.4
    got = _mobility.grand_mobility(position, radius, level)
    want = reference.grand_mobility(position, radius, level)
    assert _rel(got, want) < 1e-13


@pytest.mark.parametrize("level", LEVELS)
def test_lubrication_pair_equals_reference(level):
    model = StokesianDynamics(level=level)
    kernel = jax.jit(
        lambda x_i, x_j, a_i, a_j: _resistance.lubrication_pair(x_i, x_j, a_i, a_j, model)
    )
    for a_i, a_j, gap in ((1.0, 1.0, 1e-6), (1.0, 2.5, 0.3), (1.3, 0.7, 1.55)):
        x_i = np.array([0.1, 0.2, 0.3])
        x_j = x_i + np.array([0.36, -0.48, 0.8]) * 0.5 * (a_i + a_j) * (2 + gap)
        got = kernel(x_i, x_j, a_i, a_j)
        want = reference.lubrication_pair(x_i, x_j, a_i, a_j, model, scalars=numpy_scalars)
        assert _rel(got, want) < 1e-12, gap


def test_reference_with_series_scalars():
    """The reference with its own scalars (the series evaluator of jaxsd._twobody) against
    JAX with the shipped table: they differ only by the table's interpolation error
    (measured 2e-13 .. 1.9e-11 of the largest entry here; jaxsd/data/README.md)."""
    model = StokesianDynamics()
    # The unequal pair at 4.4 sits where the evaluator sums its series (xi = 0.52); nearer,
    # each new size ratio costs a near-contact fit (~15-30 s), as the 1.2 pair does here.
    for gap_x, radius in ((2.213, (1.0, 1.2)), (2.00002, (1.0, 1.0)), (4.4, (1.0, 2.5))):
        x = np.array([[0.0, 0.0, 0.0], [gap_x, 0.0, 0.4 * (gap_x > 3)]])
        got = _resistance.resistance_matrix(x, np.array(radius), model=model)
        want = reference.resistance_matrix(x, np.array(radius), model=model)
        assert _rel(got, want) < 2e-9, gap_x


def test_reference_derivative_tensors():
    """The reference's derivative tensors of r and 1/r against central differences."""
    rvec = np.array([0.7, -1.1, 1.9])
    d = reference.derivative_tensors(rvec)
    h = 1e-6
    for key, lower in (("r3", "r2"), ("r4", "r3"), ("i2", "i1"), ("i3", "i2"), ("i4", "i3")):
        num = np.stack(
            [
                (
                    reference.derivative_tensors(rvec + h * e)[lower]
                    - reference.derivative_tensors(rvec - h * e)[lower]
                )
                / (2 * h)
                for e in np.eye(3)
            ],
            axis=-1,
        )
        assert np.abs(num - d[key]).max() < 1e-8 * np.abs(d[key]).max(), key


def test_reference_mobility_is_reciprocal():
    """The reference computes every block from the field operators (no transposes), so its
    reciprocity M_ij = M_ji^T is an independent check of the Faxen bookkeeping."""
    x_i, x_j = np.array([0.0, 0.3, -0.2]), np.array([1.9, -1.2, 2.0])
    for a_i, a_j in ((1.0, 1.0), (0.6, 1.7)):
        m_ij = reference.pair_mobility_block(x_i, x_j, a_i, a_j, "FTS")
        m_ji = reference.pair_mobility_block(x_j, x_i, a_j, a_i, "FTS")
        assert np.abs(m_ij - m_ji.T).max() < 1e-15 * np.abs(m_ij).max() * 10


def test_same_stresslet_basis():
    np.testing.assert_array_equal(reference.STRESSLET_BASIS, _mobility.STRESSLET_BASIS)
    assert jnp.asarray(_mobility.STRESSLET_BASIS).shape == (5, 3, 3)
