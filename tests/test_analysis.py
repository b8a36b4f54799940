"""waiting_time: time spent in a window, exact to the solver's dense output (SPEC E3)."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsd._analysis import waiting_time
from jaxsd._dynamics import CrossPlane, LeaveBox, Trapped, simulate, simulate_batch
from jaxsd._models import StokesDrag
from jaxsd._scene import Scene

#: Same sweep as tests/test_dynamics.py (one compilation serves both files in one run).
OFFSETS = np.concatenate([[1e-4, 1e-3, 1e-2], np.linspace(0.1, 3.0, 13)])
SWEEP = dict(t1=200.0, stop=CrossPlane(x=5.0), on_overlap="continue")
TWO_SPHERES = Scene(mobile=[[-5.0, 0.5, 0.0]], fixed=[[0.0, 0.0, 0.0]])
FREE = Scene(mobile=[[-5.0, 0.5, 0.0]])
WINDOW = (-2.1, -1.9)


@pytest.fixture(scope="module")
def free_run():
    # No bed, free draining: x(t) = -5 + t exactly. (Same configuration as the stop tests of
    # tests/test_dynamics.py, with stops that never fire: one compilation for both.)
    stops = (CrossPlane(x=100.0), LeaveBox([-99, -99, -99], [99, 99, 99]),
             Trapped(speed=0.5, duration=3.0))  # fmt: skip
    return simulate(FREE, t1=20.0, model=StokesDrag(), stop=stops)


@pytest.mark.parametrize(
    "window, expected",
    [((-2.1, -1.9), 0.2), ((-4.0, 3.3), 7.3), ((-10.0, 20.0), 20.0), ((-5.0, -4.5), 0.5)],
)
def test_known_answer(free_run, window, expected):
    np.testing.assert_allclose(waiting_time(free_run, *window), expected, rtol=1e-12)


def test_window_not_reached_and_run_ending_inside(free_run):
    assert float(waiting_time(free_run, 30.0, 40.0)) == 0.0
    # The run ends at t = 20 (x = 15) inside (14, 16): counted up to the end by default.
    np.testing.assert_allclose(waiting_time(free_run, 14.0, 16.0), 1.0, rtol=1e-12)
    assert np.isinf(waiting_time(free_run, 14.0, 16.0, ended_inside="inf"))
    assert np.isnan(waiting_time(free_run, 14.0, 16.0, ended_inside="nan"))
    np.testing.assert_allclose(waiting_time(free_run, 10.0, 12.0, ended_inside="nan"), 2.0)


def test_needs_dense_output(free_run):
    without = eqx.tree_at(lambda tr: tr.solution.interpolation, free_run, None)
    with pytest.raises(ValueError, match="dense output"):
        waiting_time(without, 0.0, 1.0)
    with pytest.raises(ValueError, match="ended_inside"):
        waiting_time(free_run, 0.0, 1.0, ended_inside="maybe")
    with pytest.raises(ValueError, match="sphere must be an index of the 1 mobile"):
        waiting_time(free_run, 0.0, 1.0, sphere=1)
    with pytest.raises(ValueError, match="x_lo < x_hi"):
        waiting_time(free_run, 1.0, 0.0)


def test_too_many_crossings_is_an_error_not_a_silent_nan(free_run):
    # The free run crosses each edge of (-4, 3.3) once: two crossings, one allowed.
    with pytest.raises(ValueError, match="max_crossings=1"):
        waiting_time(free_run, -4.0, 3.3, max_crossings=1)
    np.testing.assert_allclose(waiting_time(free_run, -4.0, 3.3, max_crossings=2), 7.3)


@pytest.mark.parametrize("d", [1.0, 0.05])
def test_converges_with_rtol(d):
    # The run saves only its start and end, so the waiting time comes from the dense
    # output alone; it converges as the solver tolerance is tightened. d = 1: passes clear
    # of the fixed sphere (observed order ~1); d = 0.05: crawls through the window in
    # near-contact, below the lubrication cutoff, where the convergence is less regular.
    scene = eqx.tree_at(lambda s: s.mobile, TWO_SPHERES, jnp.array([[-5.0, d, 0.0]]))

    def t_w(rtol):
        run = simulate(scene, **SWEEP, rtol=rtol, atol=rtol * 1e-2)
        assert run.ts.shape == (2,)
        return float(waiting_time(run, *WINDOW))

    reference = t_w(1e-13)
    rtols = np.array([1e-6, 1e-8, 1e-10])
    errors = np.array([abs(t_w(r) - reference) for r in rtols])
    assert errors[0] > errors[1] > errors[2], errors
    assert errors[-1] < 1e-7 * reference, errors
    order = np.polyfit(np.log10(rtols), np.log10(errors), 1)[0]
    assert 0.7 < order < 1.5, (order, errors)


def test_two_sphere_waiting_time_sweep():
    # SPEC E3(iii): fixed sphere at the origin, mobile from (-5, d, 0), window -2.1 < x < -1.9,
    # d from 1e-4 to 3 in one vmapped call.
    batch = simulate_batch(TWO_SPHERES, np.stack([[[-5.0, d, 0.0]] for d in OFFSETS]), **SWEEP)
    t_w = np.asarray(waiting_time(batch, *WINDOW))
    assert t_w.shape == OFFSETS.shape
    assert np.all(np.isfinite(t_w)) and np.all(t_w > 0.0)
    # Decreasing in d (the sphere lingers longer the closer it starts to the stagnation
    # line) ...
    assert np.all(np.diff(t_w) < 0.0), t_w
    # ... and logarithmic at small d: near the stagnation point the offset grows
    # exponentially, T_w ~ (1/alpha) ln(1 + dy/d), so each decade of d adds the same time
    # (measured 12.4 per decade, alpha = ln 10 / 12.4 = 0.19).
    per_decade = -np.diff(t_w[:4])
    np.testing.assert_allclose(per_decade / per_decade.mean(), 1.0, atol=0.02)
    # Far off the axis the sphere crosses the window at nearly the ambient speed: 0.2 / U.
    assert 0.2 < t_w[-1] < 0.3
