"""Numerical stability at the extremes, no silent NaN, and the repulsion contact model
(SPEC sections 1, 8).

Independent truths used: for two equal spheres on the line of centres the mobile sphere's
velocity is U_x = 1 + X12A / X11A (Stokesian Dynamics is exact for N = 2); far apart the
two-sphere resistance is the inverse of the point-force (Rotne-Prager) mobility up to
O(s^-4); a force F on a sphere without hydrodynamic interactions gives U = F / (6 pi a).
Compiled functions are shared through module-scoped fixtures.
"""

import json
import os
import subprocess
import sys
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsd
from jaxsd import (
    CrossPlane,
    Repulsion,
    Result,
    RotnePragerYamakawa,
    Scene,
    StokesDrag,
    StokesianDynamics,
    resistance_matrix,
    resistance_scalars,
    simulate,
    simulate_batch,
    velocities,
    waiting_time,
)
from jaxsd._constants import LUBRICATION_GAP_CUTOFF, OVERLAP_TOLERANCE, SCALAR_NAMES

#: Surface gaps (in radii) from 1e-13 to 1e4, and touching (0).
GAPS = np.array([0.0, 1e-13, 1e-11, 1e-9, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 0.1, 1.0,
                 10.0, 100.0, 1e3, 1e4])  # fmt: skip
BELOW_CUTOFF = GAPS < LUBRICATION_GAP_CUTOFF
#: Far apart: the point-force reflections, m = 3 / (2 s) - 1 / s^3 along the line of centres
#: and 3 / (4 s) + 1 / (2 s^3) across it (Rotne-Prager), then R = 6 pi [[1, -m], [-m, 1]] / (1 -
#: m^2). Left out: O(s^-4) relative to the leading terms.
FAR = np.array([1e3, 1e4]) + 2.0


def point_force_resistance(s):
    along = 1.5 / s - 1.0 / s**3
    across = 0.75 / s + 0.5 / s**3
    return {
        "X11A": 1 / (1 - along**2), "X12A": -along / (1 - along**2),
        "Y11A": 1 / (1 - across**2), "Y12A": -across / (1 - across**2),
    }  # fmt: skip


def test_scalars_are_finite_clamped_and_far_field_exact():
    scalars = {k: np.asarray(v) for k, v in resistance_scalars(2.0 + GAPS[1:]).items()}
    assert set(scalars) == set(SCALAR_NAMES)
    for name, value in scalars.items():
        assert np.all(np.isfinite(value)), name
    # Below the table's first node (1e-6, C1 blend over a quarter of ln xi) the scalars are
    # held at that node's values: gaps 1e-13 ... 1e-7 give the same numbers.
    held = GAPS[1:] <= 1e-7
    for name, value in scalars.items():
        np.testing.assert_allclose(value[held], value[held][0], rtol=1e-13, err_msg=name)
    # The singular ones are largest at contact and fall monotonically with the gap.
    assert np.all(np.diff(scalars["X11A"]) <= 0) and np.all(np.diff(scalars["X12A"]) >= 0)
    far = {k: np.asarray(v) for k, v in resistance_scalars(FAR).items()}
    for name, expected in point_force_resistance(FAR).items():
        np.testing.assert_allclose(far[name], expected, rtol=1e-9, err_msg=name)


@pytest.fixture(scope="module")
def two_sphere_matrices():
    out = []
    for gap in GAPS:
        r, diagnostics = resistance_matrix(np.array([[0.0, 0, 0], [2.0 + gap, 0, 0]]),
                                           return_diagnostics=True)  # fmt: skip
        out.append((np.asarray(r), diagnostics))
    return out


def test_resistance_matrix_from_contact_to_far_apart(two_sphere_matrices):
    at_cutoff = two_sphere_matrices[list(GAPS).index(LUBRICATION_GAP_CUTOFF)][0]
    for gap, (r, diagnostics) in zip(GAPS, two_sphere_matrices, strict=True):
        assert np.all(np.isfinite(r)), gap
        np.testing.assert_allclose(r, r.T, rtol=0, atol=1e-12 * np.abs(r).max())
        assert np.linalg.eigvalsh(r).min() > 0, gap
        assert int(diagnostics.n_contact) == int(gap < LUBRICATION_GAP_CUTOFF)
        assert int(diagnostics.n_overlap_beyond_tolerance) == 0
        if gap < LUBRICATION_GAP_CUTOFF:
            # The cutoff holds: touching, or any gap below 1e-5, is the resistance at 1e-5.
            np.testing.assert_allclose(r, at_cutoff, rtol=0, atol=1e-9 * np.abs(r).max())
    # 1e4 apart: 6 pi / (1 - m^2) on the diagonal, -6 pi m / (1 - m^2) between, rotation 8 pi.
    r = two_sphere_matrices[-1][0]
    expected = point_force_resistance(FAR[-1])
    np.testing.assert_allclose(r[0, 0], 6 * np.pi * expected["X11A"], rtol=1e-9)
    np.testing.assert_allclose(r[0, 6], 6 * np.pi * expected["X12A"], rtol=1e-9)
    np.testing.assert_allclose(r[1, 7], 6 * np.pi * expected["Y12A"], rtol=1e-9)
    np.testing.assert_allclose(np.diag(r)[3:6], 8 * np.pi, rtol=1e-9)


def test_overlaps_below_and_beyond_the_tolerance_are_counted(two_sphere_matrices):
    at_cutoff = two_sphere_matrices[list(GAPS).index(LUBRICATION_GAP_CUTOFF)][0]
    for overlap, beyond in ((0.5 * OVERLAP_TOLERANCE, 0), (2 * OVERLAP_TOLERANCE, 1)):
        r, diagnostics = resistance_matrix(np.array([[0.0, 0, 0], [2.0 - overlap, 0, 0]]),
                                           return_diagnostics=True)  # fmt: skip
        assert int(diagnostics.n_contact) == 1
        assert int(diagnostics.n_overlap_beyond_tolerance) == beyond
        np.testing.assert_allclose(diagnostics.max_overlap, overlap, rtol=1e-9)
        # Clamped lubrication and the overlapping far-field forms: still the cutoff's R.
        np.testing.assert_allclose(r, at_cutoff, rtol=0, atol=1e-9 * np.abs(r).max())
    # Overlaps far beyond the tolerance can make M^inf indefinite: an error, not a NaN.
    deep = np.array([[0.0, 0, 0], [1.5, 0, 0]])
    with pytest.raises(ValueError, match=r"resistance_matrix: the result is not finite .* 0.5"):
        resistance_matrix(deep)
    # Under jit nothing can be raised eagerly: the diagnostics say it.
    r, diagnostics = jax.jit(lambda x: resistance_matrix(x, return_diagnostics=True))(deep)
    assert not np.all(np.isfinite(np.asarray(r)))
    assert int(diagnostics.n_overlap_beyond_tolerance) == 1


@pytest.fixture(scope="module")
def head_on_and_tangential():
    """FTS velocities of a mobile sphere beside a fixed one at every gap (one compilation)."""
    out = {"head_on": [], "tangential": []}
    for gap in GAPS:
        for name, mobile in (("head_on", [-(2.0 + gap), 0, 0]), ("tangential", [0, 2.0 + gap, 0])):
            v = velocities(Scene(mobile=[mobile], fixed=[[0.0, 0.0, 0.0]]))
            out[name].append(
                np.concatenate([v.velocity[0], v.angular_velocity[0], v.gluing_force[0]])
            )
    return {k: np.array(v) for k, v in out.items()}


def test_velocities_from_contact_to_far_apart(head_on_and_tangential):
    head_on, tangential = head_on_and_tangential["head_on"], head_on_and_tangential["tangential"]
    assert np.all(np.isfinite(head_on)) and np.all(np.isfinite(tangential))
    # Exact for two spheres: U_x = 1 + X12A / X11A at max(gap, cutoff).
    sc = resistance_scalars(2.0 + np.maximum(GAPS, LUBRICATION_GAP_CUTOFF))
    expected = 1.0 + np.asarray(sc["X12A"]) / np.asarray(sc["X11A"])
    np.testing.assert_allclose(head_on[:, 0], expected, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(head_on[:, 1:6], 0.0, atol=1e-12)
    assert np.all(np.diff(head_on[~BELOW_CUTOFF, 0]) > 0)  # slower the closer
    # Below the cutoff nothing changes, touching included.
    for values in (head_on, tangential):
        below = values[BELOW_CUTOFF]
        np.testing.assert_allclose(below, np.broadcast_to(below[0], below.shape), rtol=1e-9,
                                   atol=1e-12)  # fmt: skip
    # Sliding past: rolls (Omega_z < 0 for flow in +x above the sphere), U_x in (0, 1).
    assert np.all((tangential[:, 0] > 0) & (tangential[:, 0] < 1))
    assert np.all(tangential[GAPS <= 10, 5] < 0)
    # Far apart (1e4): U_x = 1 - m; the fixed sphere holds -6 pi U^inf.
    along = 1.5 / FAR[-1] - 1 / FAR[-1] ** 3
    np.testing.assert_allclose(head_on[-1, 0], 1 - along, rtol=1e-12)
    np.testing.assert_allclose(head_on[-1, 6], -6 * np.pi, rtol=1e-12)


def test_non_finite_velocities_are_errors_not_nans():
    scene = Scene(mobile=[[-5.0, 0.5, 0.0]], fixed=[[0.0, 0.0, 0.0]])
    bad = eqx.tree_at(lambda s: s.flow, scene, jnp.array([jnp.nan, 0.0, 0.0]))  # past checks
    with pytest.raises(ValueError, match="velocities: the velocity is not finite"):
        velocities(bad, model=StokesDrag())

    # Inside a jit (validation skipped for a scene built from traced centres): eqx.error_if.
    @jax.jit
    def speed(x):
        scene = Scene(mobile=x, fixed=[[0.0, 0.0, 0.0]])
        return velocities(scene, model=RotnePragerYamakawa()).velocity

    far = speed(jnp.array([[-1e4, 0.0, 0.0]]))
    np.testing.assert_allclose(far, [[1 - 1.5e-4 + 1e-12, 0.0, 0.0]], rtol=1e-12)
    with pytest.raises(Exception, match="velocity is not finite"):
        jax.block_until_ready(speed(jnp.array([[jnp.nan, 0.5, 0.0]])))
    # A batch of starts for simulate_batch is checked like a Scene.
    starts = np.array([[[-5.0, 0.5, 0.0]], [[-5.0, np.inf, 0.0]]])
    with pytest.raises(ValueError, match=r"mobile_positions\[1\] has a non-finite value"):
        simulate_batch(scene, starts, t1=1.0)
    starts[1] = [[-1.5, 0.0, 0.0]]
    with pytest.raises(ValueError, match=r"mobile_positions\[1\]: mobile sphere 0 and fixed "
                       r"sphere 0 overlap by 0.5 radii"):  # fmt: skip
        simulate_batch(scene, starts, t1=1.0)


def test_simulate_with_overlap_stop_and_continue():
    # Free draining (x = x0 + t: cheap to compile), head-on from an overlap within the
    # tolerance (accepted by Scene): "stop" ends the run where the overlap reaches the
    # tolerance, at t = tolerance / 2; "continue" carries on, counts, stays finite.
    start = Scene(mobile=[[-(2.0 - 0.5 * OVERLAP_TOLERANCE), 0.0, 0.0]], fixed=[[0.0, 0, 0]])
    stopped = simulate(start, t1=1.0, model=StokesDrag())
    assert Result.name(stopped.result) == "overlap"
    np.testing.assert_allclose(stopped.min_gap, -OVERLAP_TOLERANCE, rtol=1e-6)
    np.testing.assert_allclose(stopped.t_end, 0.5 * OVERLAP_TOLERANCE, rtol=1e-6)
    assert int(stopped.overlap_steps) >= 1
    carried = simulate(start, t1=1.0, model=StokesDrag(), on_overlap="continue")
    assert Result.name(carried.result) == "successful"
    assert int(carried.overlap_steps_beyond_tolerance) >= 1
    np.testing.assert_allclose(carried.max_overlap, 1.0 + 0.5 * OVERLAP_TOLERANCE, rtol=1e-9)
    assert np.all(np.isfinite(np.asarray(carried.position)))


# -- two spheres near contact: the log law, the repulsion contact model ---------------------

OFFSETS = np.array([1e-4, 1e-3, 1e-2, 1e-1, 1.0])
TWO_SPHERES = Scene(mobile=[[-5.0, 0.5, 0.0]], fixed=[[0.0, 0.0, 0.0]])
RUN = dict(t1=400.0, stop=CrossPlane(x=5.0), on_overlap="continue")
#: Ten times the drag of an isolated sphere (6 pi) at contact.
STRENGTH = 60 * np.pi
#: strength 0 is today's behaviour (see test_zero_strength_is_no_contact); the strength
#: and the range are traced, so the three share one compilation.
CONTACTS = {
    "none": Repulsion(0.0, 1e-5),
    "short": Repulsion(STRENGTH, 1e-5),
    "long": Repulsion(STRENGTH, 1e-4),
}


@pytest.fixture(scope="module")
def two_sphere_runs():
    starts = np.stack([[[-5.0, d, 0.0]] for d in OFFSETS])
    out = {}
    for name, contact in CONTACTS.items():
        run = simulate_batch(TWO_SPHERES, starts, **RUN, contact=contact)
        out[name] = dict(run=run, t_w=np.asarray(waiting_time(run, -2.1, -1.9)))
    return out


def test_smallest_offset_waits_longest_and_follows_the_log_law(two_sphere_runs):
    run, t_w = two_sphere_runs["none"]["run"], two_sphere_runs["none"]["t_w"]
    assert np.all(np.asarray(run.result) == Result.event)
    assert np.all(np.isfinite(t_w)) and np.all(t_w > 0) and np.all(np.diff(t_w) < 0)
    # T_w = (1 / alpha) ln(1 + dy / d) through d = 1e-3 and 1e-2 predicts d = 1e-4 (SPEC E3):
    # measured 44.33 against 31.90 and 19.48, predicted 44.45 (0.28 %), alpha = 0.185.
    (d1, d2), (t1, t2) = OFFSETS[1:3], t_w[1:3]

    def mismatch(dy):
        return t1 * np.log1p(dy / d2) - t2 * np.log1p(dy / d1)

    lo, hi = 1e-3, 1e3  # bisection for dy (alpha then follows)
    for _ in range(200):
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if mismatch(lo) * mismatch(mid) > 0 else (lo, mid)
    dy = np.sqrt(lo * hi)
    alpha = np.log1p(dy / d1) / t1
    np.testing.assert_allclose(t_w[0], np.log1p(dy / OFFSETS[0]) / alpha, rtol=5e-3)
    assert 0.15 < alpha < 0.22, alpha
    # Without a contact model it slides round the fixed sphere in the overlap (measured
    # 1.19e-3 at d = 1e-4, beyond the tolerance: hence on_overlap="continue").
    assert float(run.min_gap[0]) < -OVERLAP_TOLERANCE


def test_repulsion_keeps_the_sliding_sphere_clear(two_sphere_runs):
    none = two_sphere_runs["none"]["run"]
    for name in ("short", "long"):
        run = two_sphere_runs[name]["run"]
        assert np.all(np.asarray(run.result) == Result.event), name
        small = OFFSETS < 0.5
        # Held off: no overlap at all, and (range 1e-5) above the lubrication cutoff, where
        # the resistance is still resolved (measured min gaps 2.27e-5 and 2.67e-4).
        gaps = np.asarray(run.min_gap)[small]
        floor = LUBRICATION_GAP_CUTOFF if name == "short" else 10 * LUBRICATION_GAP_CUTOFF
        assert np.all(gaps > floor), (name, gaps)
        assert np.all(np.asarray(run.overlap_steps) == 0), name
        # The far trajectory (d = 1, closest gap 0.0104 > cutoff * range) is untouched.
        far = ~small
        assert float(np.min(np.asarray(run.min_gap)[far])) > 0.01
        np.testing.assert_allclose(run.position[far], none.position[far], rtol=0, atol=1e-8)
        np.testing.assert_allclose(run.t_end[far], none.t_end[far], rtol=1e-12)


def test_repulsion_changes_the_waiting_time_a_little(two_sphere_runs):
    # Held off the frozen-resistance region, the sphere slides off the stagnation point
    # sooner: T_w shrinks, more for a longer range. Measured at d = 1e-3, 1e-2:
    # range 1e-5: -2.71 %, -2.50 %; range 1e-4: -9.41 %, -8.75 % (strength 60 pi).
    base = two_sphere_runs["none"]["t_w"]
    change = {name: two_sphere_runs[name]["t_w"] / base - 1 for name in ("short", "long")}
    for name, (lo, hi) in (("short", (-0.04, -0.015)), ("long", (-0.12, -0.07))):
        assert np.all((change[name][1:3] > lo) & (change[name][1:3] < hi)), (name, change[name])
        assert abs(change[name][-1]) < 1e-9  # d = 1 never comes close
    assert np.all(change["long"][:3] < change["short"][:3])


def test_zero_strength_is_no_contact():
    # Repulsion(0, range) adds an exact zero: the baseline above is today's behaviour.
    scene = Scene(mobile=[[-2.0 - 3e-6, 0.01, 0.0]], fixed=[[0.0, 0.0, 0.0]])
    plain = velocities(scene)
    zero = velocities(scene, contact=CONTACTS["none"])
    np.testing.assert_allclose(zero.velocity, plain.velocity, rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(zero.gluing_force, plain.gluing_force, rtol=1e-12)


def law(h, strength, delta, c=20.0):
    """The documented repulsion law in NumPy (jaxsd/_contact.py, Repulsion)."""
    x, tail = np.asarray(h) / delta, np.exp(-c)
    inside = np.clip(x, 0.0, c)
    value = np.where(x < 0, 1 - tail * (1 + c) - (1 - tail) * x,
                     np.exp(-inside) - tail * (1 + c - inside))  # fmt: skip
    return strength * np.where(x < c, value, 0.0)


def test_repulsion_force_law_and_its_exact_velocities():
    contact = Repulsion(STRENGTH, 1e-3)
    # The law: F0 exp(-h / delta) shifted to zero (value and slope) at h = 20 delta; linear
    # (C1) continuation into overlaps.
    gaps = np.array([-1e-3, 0.0, 1e-4, 1e-3, 5e-3, 0.019, 0.02, 0.1])
    f = np.asarray(contact.magnitude(gaps))
    x = gaps / 1e-3
    np.testing.assert_allclose(f, law(gaps, STRENGTH, 1e-3), rtol=1e-14, atol=1e-12 * STRENGTH)
    np.testing.assert_allclose(f[1:4], STRENGTH * np.exp(-x[1:4]), rtol=1e-6)
    assert f[-3] > 0 and abs(f[-2]) < 1e-8 * STRENGTH and f[-1] == 0.0 and f[0] > f[1]
    slope = jax.vmap(jax.grad(contact.magnitude))(jnp.array([0.02 - 1e-12, 0.0, -1e-12, 1e-12]))
    np.testing.assert_allclose(slope[0], 0.0, atol=1e-6 * STRENGTH / 1e-3)  # C1 at the cutoff
    np.testing.assert_allclose(slope[2], slope[3], rtol=1e-6)  # C1 at contact
    # No hydrodynamic interactions, no flow: U = F / (6 pi a), along the line of centres.
    gap = 2e-4
    still = Scene(mobile=[[-(2.0 + gap), 0.0, 0.0]], fixed=[[0.0, 0, 0]], flow=(0.0, 0, 0))
    v = velocities(still, model=StokesDrag(), contact=contact)
    push = float(contact.magnitude(gap))
    np.testing.assert_allclose(v.velocity[0], [-push / (6 * np.pi), 0, 0], rtol=1e-12)
    np.testing.assert_allclose(v.gluing_force[0], [0.0, 0, 0], atol=1e-12)  # drag model
    # simulate with a contact, through the gluing-forces path (warm start, impulse state):
    # dh/dt = f(h) / (6 pi), against RK4 in NumPy.
    out = simulate(still, t1=0.2, model=StokesDrag(), constraint=jaxsd.GluingForces(),
                   contact=contact, rtol=1e-10, atol=1e-12)  # fmt: skip
    assert Result.name(out.result) == "successful"
    h, dt = gap, 0.2 / 4000
    rate = lambda h: law(h, STRENGTH, 1e-3) / (6 * np.pi)  # noqa: E731
    for _ in range(4000):
        k1 = rate(h)
        k2 = rate(h + 0.5 * dt * k1)
        k3 = rate(h + 0.5 * dt * k2)
        h += dt / 6 * (k1 + 2 * k2 + 2 * k3 + rate(h + dt * k3))
    np.testing.assert_allclose(-float(out.position[-1, 0, 0]) - 2.0, h, rtol=1e-7)
    # Full Stokesian Dynamics, two spheres (exact): F = A11 U, so U_x = -f / (6 pi X11A).
    v = velocities(still, contact=contact)
    x11a = float(resistance_scalars(2.0 + gap)["X11A"])
    np.testing.assert_allclose(v.velocity[0, 0], -push / (6 * np.pi * x11a), rtol=1e-7)


def test_repulsion_is_pairwise_differentiable_and_vmappable():
    contact = Repulsion(STRENGTH, 1e-2)
    scene = Scene(mobile=[[0.0, 0.0, 0.0], [2.01, 0.003, 0.0]], fixed=[[2.01, 2.015, 0.0]],
                  flow=(0.0, 0.0, 0.0))  # fmt: skip
    force = np.asarray(contact.force(scene, scene.mobile))
    # Between the two mobile spheres: equal and opposite; plus each one's push off the fixed.
    pair = Repulsion(STRENGTH, 1e-2).force(Scene(mobile=scene.mobile), scene.mobile)
    np.testing.assert_allclose(pair[0], -pair[1], rtol=1e-14)
    assert np.linalg.norm(force - np.asarray(pair)) > 0

    # Gradient with respect to the centres against central differences, and to the strength.
    @jax.jit
    def energy_like(x):
        return jnp.sum(contact.force(scene, x) * jnp.array([1.0, 2.0, 3.0]))

    x0 = scene.mobile
    grad = np.asarray(jax.grad(energy_like)(x0))
    h = 1e-7
    for i, k in ((0, 0), (1, 0), (1, 1)):
        e = np.zeros((2, 3))
        e[i, k] = h
        fd = (energy_like(x0 + e) - energy_like(x0 - e)) / (2 * h)
        np.testing.assert_allclose(grad[i, k], fd, rtol=1e-5)
    d_strength = jax.grad(lambda s: jnp.sum(Repulsion(s, 1e-2).force(scene, x0)[1]))(1.0)
    np.testing.assert_allclose(d_strength, np.sum(force[1]) / STRENGTH, rtol=1e-12)
    # vmap over the contact's parameters through velocities equals a loop.
    strengths = jnp.array([0.0, 1.0, 10.0])
    batched = jax.vmap(
        lambda s: velocities(scene, model=StokesDrag(), contact=Repulsion(s, 1e-2)).velocity
    )(strengths)
    for s, b in zip(strengths, batched, strict=True):
        one = velocities(scene, model=StokesDrag(), contact=Repulsion(s, 1e-2)).velocity
        np.testing.assert_allclose(b, one, rtol=1e-14)


def test_a_very_long_wait_hits_max_steps_with_a_code_and_no_nan():
    # d = 1e-4 waits ~44 time units at the stagnation point; 40 steps are not enough.
    model = StokesianDynamics(level="F")
    scene = eqx.tree_at(lambda s: s.mobile, TWO_SPHERES, jnp.array([[-5.0, 1e-4, 0.0]]))
    out = simulate(scene, t1=400.0, model=model, max_steps=40, stop=CrossPlane(x=5.0),
                   on_overlap="continue")  # fmt: skip
    assert Result.name(out.result) == "max_steps_reached"
    assert float(out.t_end) < 400.0 and int(out.num_steps) == 40
    saved = np.isfinite(np.asarray(out.ts))
    assert np.all(np.isfinite(np.asarray(out.position)[saved]))
    assert np.isfinite(float(out.min_gap))
    t_w = float(waiting_time(out, -2.1, -1.9))  # a lower bound: the run ended early
    assert np.isfinite(t_w) and 0 <= t_w <= float(out.t_end)


# -- float32 ---------------------------------------------------------------------------

FLOAT32_SCRIPT = textwrap.dedent(
    """
    import json, sys, warnings
    import numpy as np
    import jax
    import jaxsd
    assert not jax.config.jax_enable_x64
    warnings.simplefilter("ignore")
    gaps = json.loads(sys.argv[1])
    out = {"head_on": [], "resolved_gap": []}
    for gap in gaps:
        scene = jaxsd.Scene(mobile=[[-(2.0 + gap), 0.0, 0.0]], fixed=[[0.0, 0.0, 0.0]])
        out["head_on"].append(float(jaxsd.velocities(scene).velocity[0, 0]))
        # Gap resolution at |x| ~ 5: the same pair moved by 5 along the flow.
        moved = jaxsd.Scene(mobile=[[5.0 - (2.0 + gap), 0.0, 0.0]], fixed=[[5.0, 0.0, 0.0]])
        out["resolved_gap"].append(float(jaxsd.velocities(moved).min_gap))
    bed = jaxsd.scenes.two_d_11(4.5, 0.45, d=0.3)
    out["bed"] = [float(v) for v in jaxsd.velocities(bed).velocity[0]]
    run = jaxsd.simulate(jaxsd.scenes.single_sphere(1e-2), t1=400.0, max_steps=1024,
                         stop=jaxsd.CrossPlane(x=5.0), on_overlap="continue")
    out["run"] = {"result": jaxsd.Result.name(run.result),
                  "finite": bool(np.all(np.isfinite(np.asarray(run.position)[
                      np.isfinite(np.asarray(run.ts))]))),
                  "t_w": float(jaxsd.waiting_time(run, -2.1, -1.9)),
                  "steps": int(run.num_steps)}
    print(json.dumps(out))
    """
)
FLOAT32_GAPS = [1e-7, 1e-6, 1e-5, 1e-4, 1e-2, 1.0]


def test_float32_where_it_holds_and_where_it_fails(head_on_and_tangential, two_sphere_runs):
    env = dict(os.environ, JAX_ENABLE_X64="0")
    done = subprocess.run([sys.executable, "-c", FLOAT32_SCRIPT, json.dumps(FLOAT32_GAPS)],
                          env=env, capture_output=True, text=True, timeout=900)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    reference = head_on_and_tangential["head_on"][:, 0]
    index = [list(GAPS).index(g) for g in FLOAT32_GAPS]
    error = np.abs(np.array(out["head_on"]) / reference[index] - 1)
    # Measured: 4.9e-3 at and below the cutoff, 1.4e-3 at 1e-4, 1e-7 from 1e-2 on: the
    # relative error of float32 grows like ~5e-8 / gap down to the cutoff.
    assert np.all(error[:3] < 1e-2) and error[3] < 3e-3 and np.all(error[4:] < 1e-5), error
    # Gaps are differences of centres: at |x| ~ 5 (ulp 2.4e-7 at 3) a gap of 1e-7 is lost.
    resolved = np.array(out["resolved_gap"])
    assert np.all(np.abs(resolved - FLOAT32_GAPS) < 5e-7), resolved
    # The 2d-11 bed (11 fixed spheres, factored once): float32 is fine far from contact.
    bed64 = np.asarray(velocities(jaxsd.scenes.two_d_11(4.5, 0.45, d=0.3)).velocity[0])
    np.testing.assert_allclose(out["bed"], bed64, rtol=0, atol=1e-5)
    # A trajectory that slides at contact, at the default rtol 1e-6 / atol 1e-8: float32's
    # resolution is coarser than the tolerance, so the controller cannot finish (measured:
    # max_steps_reached after 4096 steps, and here after 1024; float64 needs 198). Whatever
    # the outcome, it is explicit: a failure code, or a run that agrees with float64.
    # Never a NaN.
    run = out["run"]
    assert run["finite"] and np.isfinite(run["t_w"])
    t_w64 = two_sphere_runs["none"]["t_w"][2]
    if run["result"] == "event":
        np.testing.assert_allclose(run["t_w"], t_w64, rtol=1e-2)
    else:
        assert run["result"] in ("max_steps_reached", "failed"), run
