"""Contact along a step (docs/physics.md, "Contact"): the swept check of every step's dense
output, and the property the issue asks for, on seeded random scenes: no trajectory whose
saved or dense positions overlap a fixed sphere beyond the tolerance ends ``successful`` or
``event``, and ``min_gap`` is the minimum along the dense output.

Models without lubrication only (free draining and far-field RPY): they are what lets a sphere
reach, or pass through, a fixed one, and they compile in seconds.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsd
from jaxsd import Result, RotnePragerYamakawa, Scene, StokesDrag
from jaxsd._constants import OVERLAP_TOLERANCE
from jaxsd._dynamics import swept_min_gap


def test_straight_path_through_a_sphere_is_exact():
    # Both ends 5 radii away, the straight path 0.5 from the centre: the gap at the ends is
    # 3.02, along the path it reaches 0.5 - 2 = -1.5 (exactly: the path is straight).
    scene = Scene(mobile=[[-5.0, 0.5, 0.0]], fixed=[[0.0, 0.0, 0.0]])
    start, end = jnp.array([[-5.0, 0.5, 0.0]]), jnp.array([[5.0, 0.5, 0.0]])
    at = lambda t: start + (end - start) * t / 10.0  # noqa: E731
    got = swept_min_gap(scene, at, 0.0, 10.0, start, end)
    np.testing.assert_allclose(got, -1.5, atol=1e-12)
    # A path that misses (offset 2.5) has its true closest approach 0.5, between samples.
    start, end = jnp.array([[-5.0, 2.5, 0.0]]), jnp.array([[5.5, 2.5, 0.0]])
    at = lambda t: start + (end - start) * t / 10.0  # noqa: E731
    np.testing.assert_allclose(swept_min_gap(scene, at, 0.0, 10.0, start, end), 0.5, atol=1e-12)


def test_moving_bed_sphere_and_curved_path_match_fine_sampling():
    # A curved relative path (an oscillating fixed sphere, a mobile sphere on a parabola):
    # the swept value is a gap of the path itself, so never below the finely sampled
    # minimum, and within the stated bound (h^2 / 4) max|r''| of it.
    motion = jaxsd.Oscillation(0, amplitude=0.8, frequency=0.05)
    scene = Scene(mobile=[[-4.0, 1.0, 0.0], [4.0, -3.0, 0.0]], fixed=[[0.0, 0.0, 0.0]],
                  radius=[1.0, 0.7, 1.3], motions=motion)  # fmt: skip

    def at(t):
        return jnp.array([[-4.0 + 0.8 * t, 1.0 + 0.02 * t**2, 0.0],
                          [4.0 - 0.8 * t, -3.0 + 0.3 * t, 0.1 * t]])  # fmt: skip

    t0, t1 = 0.0, 10.0
    got = float(swept_min_gap(scene, at, t0, t1, at(t0), at(t1)))
    times = jnp.linspace(t0, t1, 20001)
    from jaxsd._velocities import mobile_min_gap

    fine = float(jnp.min(jax.vmap(lambda t: mobile_min_gap(scene, at(t), t))(times)))
    assert got >= fine - 1e-9
    # |r''|: 0.04 from the parabola, 0.8 (2 pi 0.05)^2 from the oscillation; h = 2.5;
    # in gap units (2 / (a_i + a_j)) with the smallest pair sum 1.7.
    bound = 2.5**2 / 4 * (0.04 + 0.8 * (2 * np.pi * 0.05) ** 2) * 2 / 1.7
    assert got - fine <= bound, (got, fine, bound)


# -- The property, on seeded random scenes -------------------------------------------------
N_FIXED, N_STARTS = 4, 12


def _random_bed(rng):
    """Four fixed spheres of radii 0.5 to 1.5 in a loose cluster about the origin (no two
    overlapping), a flow of unit speed in a random direction within 30 degrees of +x."""
    while True:
        fixed = rng.uniform(-2.5, 2.5, size=(N_FIXED, 3)) * [1.0, 1.0, 0.6]
        radius = rng.uniform(0.5, 1.5, size=N_FIXED + 1)
        d = np.linalg.norm(fixed[:, None] - fixed[None], axis=-1) + np.eye(N_FIXED) * 99
        if np.all(d > radius[1:, None] + radius[None, 1:] + 0.05):
            break
    angle, tilt = rng.uniform(-0.5, 0.5, size=2)
    flow = np.array([np.cos(angle) * np.cos(tilt), np.sin(angle), np.cos(angle) * np.sin(tilt)])
    return fixed, radius, flow


def _random_starts(rng, fixed, radius, flow):
    """Starts 8 to 10 radii upstream, offset across the flow by up to 3: many head for a
    fixed sphere, some pass it closely, some miss."""
    side = np.cross(flow, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    up = np.cross(side, flow)
    starts = []
    for _ in range(N_STARTS):
        target = fixed[rng.integers(N_FIXED)]
        a, b = rng.uniform(-3.0, 3.0, size=2) * rng.choice([0.2, 1.0])
        starts.append(target - rng.uniform(8.0, 10.0) * flow + a * side + b * up)
    return np.array(starts)[:, None, :]


def _dense_overlap(trajectory, scene, k, fixed_radius, mobile_radius, samples=3000):
    """Largest overlap with a fixed sphere of run k at its saved points and along its dense
    output (finely sampled on [t0, t_end])."""
    t_end = float(trajectory.t_end[k])
    one = jax.tree_util.tree_map(lambda leaf: leaf[k], trajectory.solution)
    times = jnp.linspace(0.0, t_end, samples)
    dense = jax.vmap(lambda t: one.evaluate(t)["position"])(times)[:, 0]
    saved = np.asarray(trajectory.position[k, :, 0])
    saved = saved[np.all(np.isfinite(saved), axis=-1)]
    points = np.concatenate([np.asarray(dense), saved])
    distance = np.linalg.norm(points[:, None, :] - np.asarray(scene.fixed)[None], axis=-1)
    gap = 2.0 * distance / (mobile_radius + fixed_radius[None, :]) - 2.0
    return float(-np.min(gap)), float(np.min(np.asarray(gap)[:samples]))


@pytest.mark.parametrize(
    "model, on_overlap",
    [(StokesDrag(), "stop"), (RotnePragerYamakawa(), "stop"), (StokesDrag(), "continue")],
    ids=["stokes_drag", "rpy", "stokes_drag-continue"],
)
def test_no_hidden_overlap_on_random_scenes(model, on_overlap):
    rng = np.random.default_rng(20240611)
    tally = {"runs": 0, "overlapping": 0}
    for _ in range(3):  # three beds (one compilation: the bed's arrays are traced)
        fixed, radius, flow = _random_bed(rng)
        starts = _random_starts(rng, fixed, radius, flow)
        scene = Scene(mobile=starts[0], fixed=fixed, radius=radius, flow=flow)
        out = jaxsd.simulate_batch(scene, starts, t1=30.0, model=model, on_overlap=on_overlap,
                                   ts=np.linspace(0.0, 30.0, 61))  # fmt: skip
        for k in range(N_STARTS):
            code = int(out.result[k])
            overlap, dense_min = _dense_overlap(out, scene, k, radius[1:], radius[0])
            tally["runs"] += 1
            tally["overlapping"] += overlap > OVERLAP_TOLERANCE
            if on_overlap == "stop":
                # Root-found stops end on -tolerance (to the bisection's precision).
                if overlap > OVERLAP_TOLERANCE * (1 + 1e-6):
                    assert code not in (Result.successful, Result.event), (k, overlap)
                assert code in (Result.successful, Result.event, Result.overlap), code
            else:
                assert code == Result.successful
                if overlap > OVERLAP_TOLERANCE * (1 + 1e-6):
                    assert int(out.overlap_steps_beyond_tolerance[k]) > 0
            # min_gap is a gap of the dense output, and as deep as fine sampling finds.
            min_gap = float(out.min_gap[k])
            assert min_gap <= dense_min + 1e-6, (k, min_gap, dense_min)
            np.testing.assert_allclose(out.max_overlap[k], max(0.0, -min_gap))
    # The scenes do exercise the check: a good share of the runs reach a fixed sphere.
    assert tally["overlapping"] >= tally["runs"] // 4, tally
