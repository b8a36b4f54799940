"""The prepared-bed cache of jaxsd.velocities: the same numbers as preparing afresh, and
never used under a caller's trace (a concrete bed inside jax.jit / jax.vmap)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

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


def test_beds_of_one_shape_share_one_compiled_solve():
    _velocities._PREPARED.clear()
    _velocities._KERNELS.clear()
    first = jaxsd.velocities(_scene([[-3.0, 1.0, 0.0]]), model=MODEL)
    other_bed = jaxsd.Scene(mobile=[[-3.0, 1.0, 0.0]], fixed=BED + [[0.0, 0.0, 0.5]])
    second = jaxsd.velocities(other_bed, model=MODEL)
    assert len(_velocities._PREPARED) == 2  # two beds prepared ...
    assert len(_velocities._KERNELS) == 1  # ... one solve compiled for both
    (kernel,) = _velocities._KERNELS.values()
    assert kernel.compilations == 1
    assert not np.allclose(np.asarray(first.velocity), np.asarray(second.velocity))


def test_a_rejected_bed_is_rejected_on_every_call():
    # The bed's checks run when a bed is first prepared; a bed that fails them is never
    # stored, so a repeated call is checked (and refused) again.
    _velocities._PREPARED.clear()
    scene = jaxsd.Scene(mobile=[[-30.0, 1.0, 0.0]], fixed=BED * 20.0, radius=[1.0, 1.0, 12.0])
    for _ in range(2):
        with pytest.raises(ValueError, match="size ratio"):
            jaxsd.velocities(scene)
    assert len(_velocities._PREPARED) == 0


def test_the_same_bed_objects_skip_the_bed_key():
    # A loop that moves the mobile sphere with eqx.tree_at keeps the bed's arrays: the call
    # finds its prepared bed by their identity (no value key, no checks: _PREPARED is not
    # consulted), with the numbers of a fresh preparation.
    import equinox as eqx

    _velocities._PREPARED.clear()
    _velocities._RECENT.clear()
    scene = _scene([[-3.0, 1.0, 0.0]])
    jaxsd.velocities(scene, model=MODEL)
    _velocities._PREPARED.clear()
    moved = eqx.tree_at(lambda s: s.mobile, scene, jnp.asarray([[-4.0, 0.5, 0.0]]))
    again = jaxsd.velocities(moved, model=MODEL)
    assert len(_velocities._PREPARED) == 0  # found by identity
    fresh = jaxsd.velocities(_scene([[-4.0, 0.5, 0.0]]), model=MODEL)  # new arrays: by value
    assert len(_velocities._PREPARED) == 1
    np.testing.assert_array_equal(np.asarray(again.velocity), np.asarray(fresh.velocity))
    other = jaxsd.velocities(moved, model=jaxsd.RotnePragerYamakawa())  # another model object
    assert len(_velocities._PREPARED) == 1  # equal by value: the same prepared bed
    np.testing.assert_array_equal(np.asarray(other.velocity), np.asarray(fresh.velocity))
