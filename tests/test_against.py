"""Smoke tests of the building blocks of experiments/against (the studies of the
differences to Lee & Koplik); the studies themselves run as scripts."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxsd
from experiments.against import waiting_alpha


def test_time_in_window_partial_and_stalled_steps():
    lo, hi = waiting_alpha.WINDOW
    # A step from below the window to its middle spends half the step's length past lo.
    x_a, x_b = lo - 0.1, 0.5 * (lo + hi)
    assert float(waiting_alpha.time_in_window(x_a, x_b, 2.0)) == pytest.approx(1.0, rel=1e-12)
    # A step that spans the whole window.
    assert float(waiting_alpha.time_in_window(lo - 0.2, hi + 0.2, 1.0)) == pytest.approx(
        (hi - lo) / (hi - lo + 0.4), rel=1e-12
    )
    # A stalled sphere inside counts the whole step; outside, nothing.
    assert float(waiting_alpha.time_in_window(lo + 0.01, lo + 0.01, 0.3)) == 0.3
    assert float(waiting_alpha.time_in_window(hi + 1.0, hi + 1.0, 0.3)) == 0.0


def test_fits_recover_a_synthetic_log_law_on_each_range():
    d = np.logspace(-6.0, 0.0, 25)
    t_w = np.log1p(0.329 / d) / 0.166
    rows = waiting_alpha.fits(d, t_w)
    assert [r["range"] for r in rows] == [list(r) for r in waiting_alpha.FIT_RANGES]
    for r in rows:
        assert r["alpha"] == pytest.approx(0.166, rel=1e-5)
        assert r["dy"] == pytest.approx(0.329, rel=1e-4)


def test_continued_scalars_match_the_table_below_the_continuation_gap():
    # Continued from 1e-5 down to 2e-6, where the table is still exact.
    scalars = waiting_alpha.continued_scalars(1e-5)
    table = jaxsd.resistance_scalars(2.0 + 2e-6)
    continued = scalars(jnp.asarray(2.0 + 2e-6))
    for name in ("X11A", "X12A", "Y11A", "Y12A", "Y11B", "Y12B", "Y11C", "Y12C"):
        assert float(continued[name]) == pytest.approx(float(table[name]), rel=2e-5), name
    # Above the continuation gap it is the table itself.
    above = scalars(jnp.asarray(2.1))
    assert float(above["Y11A"]) == float(jaxsd.resistance_scalars(2.1)["Y11A"])


def test_two_sphere_velocity_matches_jaxsd_velocities():
    model = jaxsd.StokesianDynamics(level="FT")
    x = np.array([-1.3, 1.6, 0.0])
    scene = jaxsd.Scene(mobile=[x], fixed=[[0.0, 0.0, 0.0]])
    expected = np.asarray(jaxsd.velocities(scene, model=model).velocity[0])
    got = np.asarray(waiting_alpha.velocity(jnp.asarray(x), model, True))
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)
    # Without rotation the sphere slides more slowly past the fixed one.
    still = np.asarray(waiting_alpha.velocity(jnp.asarray([0.0, 2.0001, 0.0]), model, False))
    free = np.asarray(waiting_alpha.velocity(jnp.asarray([0.0, 2.0001, 0.0]), model, True))
    assert still[0] < free[0]


def test_model_with_cutoff_overrides_the_checked_field():
    model = waiting_alpha.model_with_cutoff(3e-7)
    assert model.lubrication_cutoff == 3e-7 and model.level == jaxsd.Level.FT
    assert math.isclose(jaxsd.StokesianDynamics().lubrication_cutoff, 1e-5)


def test_perturbed_waiter_helpers():
    from experiments.against.perturbed_waiter import local_kind, sign_changes

    assert local_kind([1.0, 3.0, 2.0]) == "max"
    assert local_kind([3.0, 1.0, 2.0]) == "min"
    assert local_kind([1.0, 2.0, 3.0]) == "none"
    assert sign_changes([0.1, 0.2, 0.0, -0.1, 0.3], 0.0) == 2


def test_band_interior_extrema_and_grid():
    from experiments.against.perturbed_waiter import BAND, interior_extrema

    np.testing.assert_allclose(BAND, np.arange(0.3, 0.5001, 0.025))
    x = [0.3, 0.325, 0.35, 0.375, 0.4]
    assert interior_extrema(x, [1.0, 3.0, 2.0, 2.5, 4.0]) == [[0.325, "max"], [0.35, "min"]]
    assert interior_extrema(x, [1.0, 2.0, 3.0, 4.0, 5.0]) == []  # monotonic: none


def test_trap_protocol_grid_holds_the_coarse_and_fine_offsets():
    from experiments.against.trap_protocol import grid

    quick = grid(True)
    assert np.all(np.diff(quick) > 0)
    assert quick[0] == -4.0 and quick[-1] == 4.0
    np.testing.assert_allclose(np.diff(quick[(quick >= -0.4) & (quick <= 1.9)]), 0.1, atol=1e-9)


def test_tilted_triangle_untilted_is_e5s_and_start_touches_all_three():
    from experiments import e5
    from experiments.against.triangle_scan import _geometry, tilted_triangle

    flat = np.asarray(tilted_triangle(2.5, 0.0))
    e5_trap = np.asarray(e5._Geometry("triangle", None, 1e-6).trap(2.5, 0.0))
    np.testing.assert_allclose(flat, e5_trap, atol=1e-14)
    tilted = tilted_triangle(2.5, np.deg2rad(30.0))
    # Rotation keeps the side lengths; the +z vertex moves downstream.
    sides = np.linalg.norm(np.asarray(tilted) - np.roll(np.asarray(tilted), 1, axis=0), axis=1)
    np.testing.assert_allclose(sides, 2.5, rtol=1e-12)
    assert float(tilted[0, 0]) > 0.0
    start = np.asarray(_geometry(None).start(tilted))
    gaps = np.linalg.norm(np.asarray(tilted) - start, axis=1) - 2.0
    np.testing.assert_allclose(gaps, jaxsd.scenes.TRAP_START_GAP, rtol=1e-9)
    assert start[0] < float(np.min(np.asarray(tilted)[:, 0]))


def test_triangle_passer_grid_spans_the_box_with_its_ends():
    from experiments.against.triangle_scan import passer_grid

    grid = passer_grid(0.0, 1.5, 0.0, 2.5, 0.25)
    assert grid.shape == (7 * 11, 2)
    np.testing.assert_allclose(np.unique(grid[:, 0]), np.arange(7) * 0.25, atol=1e-12)
    np.testing.assert_allclose(np.unique(grid[:, 1]), np.arange(11) * 0.25, atol=1e-12)
    assert grid[0].tolist() == [0.0, 0.0] and grid[1].tolist() == [0.0, 0.25]  # y outer
    coarse = [[0, 0], [0, 0.5], [0.5, 0], [0.5, 0.5], [1, 0], [1, 0.5]]  # z = 0.9 not reached
    assert passer_grid(0.0, 1.0, 0.0, 0.9, 0.5).tolist() == coarse
    with pytest.raises(ValueError):
        passer_grid(0.0, 1.0, 0.0, 1.0, 0.0)


def test_triangle_scan_geometry_takes_the_tolerance():
    from experiments.against.triangle_scan import _geometry

    assert _geometry(None).rtol == 1e-6  # E5's
    assert _geometry(None, 1e-8).rtol == 1e-8
