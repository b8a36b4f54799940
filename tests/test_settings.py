"""jaxsd.settings_for: the cheapest measured setting for a requested accuracy (SPEC 4, 7).

The table is the shipped measurement (jaxsd/data/accuracy_table.json, written by
benchmarks/accuracy_study.py); these tests check the lookup against a brute-force scan of
that table, its monotonicity, its errors, and properties the measurement itself must have.
"""

import math

import pytest

import jaxsd
from jaxsd._settings import QUANTITIES, accuracy_table

TABLE = accuracy_table()
TARGETS = (1e-1, 3e-2, 1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5, 1e-6, 1e-7)


def _error(row, quantity):
    # None: not measured (the reference row), never eligible
    return max(
        math.inf if row["rel_error"][c] is None else row["rel_error"][c]
        for c in QUANTITIES[quantity]
    )


def _cost(row, quantity):
    return sum(row["cost_s"][c] for c in QUANTITIES[quantity])


def _reachable(quantity, target, precision="float64"):
    return [
        r for r in TABLE["rows"] if r["precision"] == precision and _error(r, quantity) <= target
    ]


@pytest.mark.parametrize("quantity", sorted(QUANTITIES))
def test_lookup_is_the_cheapest_row_that_reaches_the_target(quantity):
    for target in TARGETS:
        rows = _reachable(quantity, target)
        if not rows:
            with pytest.raises(ValueError, match="no measured setting"):
                jaxsd.settings_for(quantity, target)
            continue
        got = jaxsd.settings_for(quantity, target, details=True)
        assert got["error"] <= target
        assert got["precision"] == "float64"
        assert math.isclose(got["cost_s"], min(_cost(r, quantity) for r in rows))
        model = got["model"]
        assert isinstance(model, jaxsd.StokesianDynamics)
        assert any(
            r["model"]["level"] == model.level
            and r["model"]["lubrication"] == model.lubrication
            and r["rtol"] == got["rtol"]
            and r["atol"] == got["atol"]
            for r in rows
        )


def test_plain_result_is_simulate_keywords():
    settings = jaxsd.settings_for("T_w", 1e-2)
    assert set(settings) == {"model", "rtol", "atol"}
    assert 0 < settings["atol"] <= settings["rtol"] < 1


@pytest.mark.parametrize("quantity", sorted(QUANTITIES))
def test_monotone_tighter_target_never_cheaper(quantity):
    costs, errors = [], []
    for target in TARGETS:  # loosest first
        try:
            got = jaxsd.settings_for(quantity, target, details=True)
        except ValueError:
            # once unreachable, every tighter target is unreachable too
            for tighter in TARGETS[TARGETS.index(target) :]:
                with pytest.raises(ValueError):
                    jaxsd.settings_for(quantity, tighter)
            break
        costs.append(got["cost_s"])
        errors.append(got["error"])
    assert costs == sorted(costs)
    assert all(e <= t for e, t in zip(errors, TARGETS, strict=False))


def test_unreachable_accuracy_raises_and_names_the_best():
    with pytest.raises(ValueError, match=r"no measured setting .* most accurate reaches"):
        jaxsd.settings_for("T_w", 1e-15)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(quantity="speed", rel_error=1e-3),
        dict(quantity="T_w", rel_error=0.0),
        dict(quantity="T_w", rel_error=-1e-3),
        dict(quantity="T_w", rel_error="1e-3"),
        dict(quantity="T_w", rel_error=1e-3, precision="float16"),
    ],
)
def test_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        jaxsd.settings_for(**kwargs)


def test_table_reference_row_and_convergence_in_rtol():
    """The measurement itself: the reference setting is in the table with its error not
    measured (None: never offered), and the default model's error of every quantity falls
    by orders of magnitude from rtol 1e-3 to rtol 1e-8 (solver error dominates there, so
    tightening the tolerance must help)."""
    ref = TABLE["reference"]
    rows = [r for r in TABLE["rows"] if r["model"] == ref["model"] and r["precision"] == "float64"]
    by_rtol = {r["rtol"]: r for r in rows}
    assert by_rtol[ref["rtol"]]["reference"]
    assert all(v is None for v in by_rtol[ref["rtol"]]["rel_error"].values())
    for quantity in ("T_w_two_sphere", "T_w_2d11", "d_star"):
        loose, tight = by_rtol[1e-3]["rel_error"][quantity], by_rtol[1e-8]["rel_error"][quantity]
        assert tight < 1e-2 * loose, quantity


def test_fpf_error_is_the_d_star_error_scaled():
    """FPF = (a/2 - d*)/a, so |dFPF| / FPF = |d d*| / (a FPF): the two columns must agree."""
    ref = TABLE["reference"]["values"]
    a = 4.5
    for r in TABLE["rows"]:
        e_d, e_f = r["rel_error"]["d_star"], r["rel_error"]["FPF"]
        if e_d is None or not math.isfinite(e_d):
            continue
        expected = e_d * abs(ref["d_star"]) / (a * ref["FPF"])
        # abs_tol: values stored to 10 significant digits (a part in 1e10 of FPF ~ 0.6)
        assert math.isclose(e_f, expected, rel_tol=1e-6, abs_tol=3e-10)


# -- the lubrication cutoff as a model field (a knob of the accuracy table) -----------------


def _pair_block(gap, cutoff):
    import numpy as np

    from jaxsd._resistance import lubrication_pairs

    model = jaxsd.StokesianDynamics(level="F", lubrication_cutoff=cutoff)
    x_i = np.zeros((1, 3))
    x_j = np.array([[2.0 + gap, 0.0, 0.0]])
    return np.asarray(lubrication_pairs(x_i, x_j, 1.0, 1.0, model))[0]


def test_lubrication_cutoff_freezes_the_resistance_below_it():
    import numpy as np

    # Below the cutoff the exact two-sphere part is frozen at the cutoff gap; only R2B_inf
    # (far field, smooth at contact) still sees the true gap, a change of O(gap) relative.
    frozen_a, frozen_b = _pair_block(1e-6, 1e-4), _pair_block(1e-5, 1e-4)
    np.testing.assert_allclose(frozen_a, frozen_b, rtol=0, atol=1e-4 * np.abs(frozen_b).max())
    # Above every cutoff the field changes nothing.
    np.testing.assert_array_equal(_pair_block(1e-3, 1e-4), _pair_block(1e-3, 1e-5))
    # The squeeze term X^A ~ 1/(4 gap): a cutoff ten times smaller, ten times the force.
    squeeze_small = _pair_block(1e-7, 1e-5)[0, 0]
    squeeze_large = _pair_block(1e-7, 1e-4)[0, 0]
    assert 8.0 < squeeze_small / squeeze_large < 10.5


@pytest.mark.parametrize("cutoff", [0.0, 1e-6, 0.5, float("nan"), True, "1e-5"])
def test_lubrication_cutoff_validated(cutoff):
    with pytest.raises(ValueError, match="lubrication_cutoff"):
        jaxsd.StokesianDynamics(lubrication_cutoff=cutoff)


def test_lubrication_cutoff_default_is_spec():
    assert jaxsd.StokesianDynamics().lubrication_cutoff == 1e-5
    assert jaxsd.RotnePragerYamakawa().lubrication_cutoff == 1e-5
