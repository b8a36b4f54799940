"""The prepared-bed cache of jaxsd.velocities: the same numbers as preparing afresh, and
never used under a caller's trace (a concrete bed inside jax.jit / jax.vmap)."""

import jax
import jax.numpy as jnp
import numpy as np

import jaxsd
from jaxsd import _velocities

MODEL = jaxsd.RotnePragerYamakawa()
BED = np.array([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]])


def _scene(mobile):
    return jaxsd.Scene(mobile=mobile, fixed=BED)


def test_cached_bed_gives_the_numbers_of_a_fresh_preparation():
    _velocities._PREPARED.clear()
    first = jaxsd.velocities(_scene([[-3.0, 1.0, 0.0]]), model=MODEL)
    assert len(_velocities._PREPARED) == 1
    again = jaxsd.velocities(_scene([[-4.0, 0.5, 0.0]]), model=MODEL)  # same bed: cached
    assert len(_velocities._PREPARED) == 1
    _velocities._PREPARED.clear()
    fresh = jaxsd.velocities(_scene([[-4.0, 0.5, 0.0]]), model=MODEL)
    np.testing.assert_array_equal(np.asarray(again.velocity), np.asarray(fresh.velocity))
    assert not np.allclose(np.asarray(first.velocity), np.asarray(again.velocity))


def test_concrete_bed_under_jit_and_vmap_does_not_use_the_cache():
    _velocities._PREPARED.clear()
    starts = jnp.array([[[-3.0, 1.0, 0.0]], [[-4.0, 0.5, 0.0]]])
    one = lambda x: jaxsd.velocities(_scene(x), model=MODEL).velocity  # noqa: E731
    batched = jax.jit(jax.vmap(one))(starts)
    assert len(_velocities._PREPARED) == 0  # nothing traced was stored
    for b in range(2):
        eager = jaxsd.velocities(_scene(np.asarray(starts[b])), model=MODEL).velocity
        np.testing.assert_allclose(np.asarray(batched[b]), np.asarray(eager), rtol=1e-13)
