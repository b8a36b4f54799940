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
    # compiled once, ahead, while the first bed's factorisation compiled (compile_beside):
    # the calls found it, the second bed's preparation did not compile it again
    assert kernel.compilations == 1 and len(kernel.warmed) == 1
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


class _Reached(Exception):
    pass


def test_simulate_prepares_a_bed_once(monkeypatch):
    """simulate prepares a concrete bed once (``_velocities._CACHES``, by the bed's values,
    without the contact model): a second run from another start, and a run with a contact
    model, get the same preparation; another bed gets its own. (The trajectory program is
    replaced by a recorder: nothing but the preparation compiles.)"""
    from jaxsd import _dynamics

    preparations, prepare = [], _velocities._prepare
    monkeypatch.setattr(_velocities, "_prepare",
                        lambda *args: preparations.append(1) or prepare(*args))  # fmt: skip
    given = []

    def recorder(scene, cache, *args):
        given.append(cache)
        raise _Reached

    monkeypatch.setattr(_dynamics, "_run", recorder)
    _velocities._CACHES.clear()
    for start, contact in (([[-3.0, 1.0, 0.0]], None), ([[-4.0, 0.5, 0.0]], None),
                           ([[-4.0, 0.5, 0.0]], jaxsd.Repulsion(1.0, 1e-3))):  # fmt: skip
        with pytest.raises(_Reached):
            jaxsd.simulate(_scene(start), t1=0.5, model=MODEL, contact=contact)
    assert len(preparations) == 1 and len(_velocities._CACHES) == 1
    assert given[1] is given[0] and given[2] is given[0]
    other = jaxsd.Scene(mobile=[[-3.0, 1.0, 0.0]], fixed=BED + [[0.0, 0.0, 0.5]])
    with pytest.raises(_Reached):
        jaxsd.simulate(other, t1=0.5, model=MODEL)
    assert len(preparations) == 2 and len(_velocities._CACHES) == 2

    # inside jax.jit the bed is traced: prepared in the caller's program, nothing kept
    def traced(bed):
        return jaxsd.simulate(jaxsd.Scene(mobile=[[-3.0, 1.0, 0.0]], fixed=bed), t1=0.5,
                              model=MODEL)  # fmt: skip

    with pytest.raises(_Reached):
        jax.jit(traced)(jnp.asarray(BED))
    assert len(_velocities._CACHES) == 2
    assert isinstance(jax.tree_util.tree_leaves(given[-1])[0], jax.core.Tracer)


@pytest.mark.tier2  # a trajectory compilation (~25 s cold at the suite's -O0)
def test_trajectories_on_one_bed_share_its_preparation(monkeypatch):
    """The remembered preparation gives the numbers of a fresh one, bit for bit (that
    jax.jit keeps nothing: the first tier's recorder test)."""
    from jaxsd import _dynamics

    _velocities._CACHES.clear()
    traces, inside, solve_one, beside = (
        [],
        [False],
        _dynamics._solve_one,
        _velocities.compile_beside,
    )

    def counted(*args):
        traces.append(inside[0])
        return solve_one(*args)

    def flagged(*args):
        inside[0] = True
        try:
            return beside(*args)
        finally:
            inside[0] = False

    monkeypatch.setattr(_dynamics, "_solve_one", counted)
    monkeypatch.setattr(_velocities, "compile_beside", flagged)
    run = lambda start: jaxsd.simulate(_scene(start), t1=0.5, model=MODEL)  # noqa: E731
    run([[-3.0, 1.0, 0.0]])
    # traced once, while the factorisation compiled (compile_beside); the run found it
    assert traces == [True]
    again = run([[-4.0, 0.5, 0.0]])
    assert len(_velocities._CACHES) == 1
    _velocities._CACHES.clear()
    fresh = run([[-4.0, 0.5, 0.0]])
    np.testing.assert_array_equal(np.asarray(again.position), np.asarray(fresh.position))


def test_a_bed_prepared_for_another_strategy_is_not_used():
    """A PreparedBed is used only by a run of the model and strategy it was made for: one
    made for another would give that strategy's velocities."""
    from types import SimpleNamespace

    from jaxsd import _dynamics

    scene = _scene([[-3.0, 1.0, 0.0]])
    bed = _dynamics.PreparedBed(MODEL, jaxsd.DirectElimination(), cache="for RPY, direct")
    same = SimpleNamespace(model=MODEL, constraint=jaxsd.DirectElimination())
    assert _dynamics._bed_cache(scene, same, bed) == "for RPY, direct"
    contact = _dynamics._strategy(scene, MODEL, None, jaxsd.Repulsion(1.0, 1e-3))[1]
    other = SimpleNamespace(model=MODEL, constraint=contact)
    assert _dynamics._bed_cache(scene, other, bed) != "for RPY, direct"
    assert not _dynamics._same(jaxsd.StokesianDynamics(level="F"), jaxsd.StokesianDynamics())
    assert _dynamics._same(jaxsd.StokesianDynamics(level="F"), jaxsd.StokesianDynamics("F"))


@pytest.mark.tier2  # a gradient and a vmapped run compiled: ~25 s on 2 cores
def test_a_gradient_with_respect_to_the_start_prepares_the_bed_eagerly():
    """Under jax.grad (or vmap) of a run whose start, not its bed, is the input, the
    concrete bed is prepared outside the differentiated program and kept, and the gradient
    is right: it matches central differences of the vmapped runs (rtol 1e-10, where the
    differences are not noise), through a stop condition's event. (That a bed traced
    inside jax.jit is prepared in the program is the first tier's recorder test; a jitted
    gradient through a prepared-inside bed is tests/test_gradients.py's.)"""
    _velocities._CACHES.clear()

    def end_y(d, bed=BED):
        scene = jaxsd.Scene(mobile=jnp.array([[-3.0, 0.5, 0.0]]) + d * jnp.array([0, 1, 0]),
                            fixed=jnp.asarray(bed))  # fmt: skip
        # a stop plane the run does not reach: its event is differentiated through too
        run = jaxsd.simulate(scene, t1=0.5, model=MODEL, planar=True, rtol=1e-10, atol=1e-12,
                             stop=jaxsd.CrossPlane(100.0))  # fmt: skip
        return run.position[-1, 0, 1]

    d, h = 0.25, 1e-5
    eager = jax.grad(end_y)(d)
    assert len(_velocities._CACHES) == 1
    (cache,) = _velocities._CACHES.values()
    assert _velocities._is_concrete(cache)
    ends = jax.vmap(end_y)(jnp.array([d - h, d + h, d]))  # the same bed under vmap: kept
    assert len(_velocities._CACHES) == 1
    fd = (float(ends[1]) - float(ends[0])) / (2 * h)
    assert abs(fd) > 0.01  # a slope worth comparing
    np.testing.assert_allclose(float(eager), fd, rtol=1e-5)
    np.testing.assert_allclose(float(ends[2]), float(end_y(d)), rtol=1e-12)


def test_a_contact_model_is_keyed_by_its_values():
    """velocities with a contact model (array-valued) prepares the bed once and compiles
    one solve per contact value; another value is another solve, with its own numbers."""
    _velocities._PREPARED.clear()
    _velocities._KERNELS.clear()
    scene = _scene([[-2.05, 0.0, 0.0]])  # gap 0.05 from the bed sphere at the origin
    soft = jaxsd.velocities(scene, model=MODEL, contact=jaxsd.Repulsion(1.0, 0.1))
    again = jaxsd.velocities(_scene([[-2.05, 0.0, 0.0]]), model=MODEL,
                             contact=jaxsd.Repulsion(1.0, 0.1))  # fmt: skip
    assert len(_velocities._PREPARED) == 1 and len(_velocities._KERNELS) == 1
    stiff = jaxsd.velocities(scene, model=MODEL, contact=jaxsd.Repulsion(50.0, 0.1))
    assert len(_velocities._PREPARED) == 2 and len(_velocities._KERNELS) == 2
    np.testing.assert_array_equal(np.asarray(soft.velocity), np.asarray(again.velocity))
    assert not np.allclose(np.asarray(soft.velocity), np.asarray(stiff.velocity))
