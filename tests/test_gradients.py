"""Gradients through the scene builders and simulate (docs/gradients.md).

The README's gradient (the end y-coordinate of a 2d-11 run with respect to the offset d,
by jax.grad and by jax.jacfwd) against central differences, on a cheaper configuration:
the F-level model with lubrication (compiles faster than FTS) and a short run that stays
clear of contact. At rtol 1e-10 the adaptive step choices no longer move the differences
(measured in docs/gradients.md), so the comparison is not noise. Compile time dominates:
each derivative test compiles one function, whose primal output also gives the central
difference.
"""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsd
from jaxsd import scenes
from jaxsd._models import StokesianDynamics

#: The gradient test's run: tolerances tight enough that central differences resolve the
#: derivative (rtol 1e-6 scatters them by percents: docs/gradients.md).
RUN = dict(t1=20.0, planar=True, rtol=1e-10, atol=1e-12, model=StokesianDynamics(level="F"),
           dense=False)  # fmt: skip
D, H = 0.3, 1e-4


def end_y(d, adjoint=None):
    scene = scenes.two_d_11(4.5, 0.0, d)
    return jaxsd.simulate(scene, adjoint=adjoint, **RUN).position[-1, 0, 1]


def _central_difference(f):
    """Central difference of the primal value that ``f(d) -> (value, derivative)`` returns:
    the derivative's own compilation gives both (no separate compile of the plain run;
    its primal is the plain run, with the same steps)."""
    return float((f(D + H)[0] - f(D - H)[0]) / (2 * H))


def test_grad_matches_central_differences():
    value_and_grad = jax.jit(jax.value_and_grad(end_y))
    grad = float(value_and_grad(D)[1])
    fd = _central_difference(value_and_grad)
    assert abs(fd) > 0.1  # a derivative worth comparing (measured 0.813)
    # Measured: 4e-7 apart (rtol 1e-10, h 1e-4); at rtol 1e-6 the difference is 8e-6.
    np.testing.assert_allclose(grad, fd, rtol=1e-5)


def test_jacfwd_with_forward_mode_matches_central_differences():
    def both(d):
        y = end_y(d, diffrax.ForwardMode())
        return y, y

    jacfwd = jax.jit(lambda d: jax.jacfwd(both, has_aux=True)(d)[::-1])  # (value, slope)
    slope = float(jacfwd(D)[1])
    np.testing.assert_allclose(slope, _central_difference(jacfwd), rtol=1e-5)


def test_jacfwd_through_the_default_adjoint_names_the_fix():
    with pytest.raises(TypeError, match=r"adjoint=diffrax\.ForwardMode\(\)"):
        jax.jacfwd(end_y)(D)


# -- the scene builders take traced arguments -------------------------------------------

BUILDERS = {
    "single_sphere": (scenes.single_sphere, (0.3,)),
    "two_d_11": (scenes.two_d_11, (4.5, 0.2, 0.3)),
    "three_d_13": (scenes.three_d_13, (10.0, 1.0, 0.5, -0.4)),
    "trap_2d": (scenes.trap_2d, (3.0, math.radians(10.0), 0.4)),
    "trap_2d_flipped": (scenes.trap_2d, (3.0, math.radians(170.0), 0.4)),
    "trap_in_two_d_11": (scenes.trap_in_two_d_11, (8.0, 0.0, 2.5, 0.3, 0.2)),
    "triangle_trap_3d": (scenes.triangle_trap_3d, (3.0, 0.2, 0.1)),
    "waiter_perturber": (scenes.waiter_perturber, (0.1, 0.2)),
}
LEAVES = ("mobile", "fixed", "radius", "flow")


def _summary(scene):
    """A smooth scalar of every centre (for jax.grad of a builder)."""
    return jnp.sum(scene.mobile**2) + jnp.sum(jnp.sin(scene.fixed))


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_builder_under_jit_and_vmap_equals_the_concrete_builder(name):
    builder, args = BUILDERS[name]
    concrete = builder(*args)
    jitted = jax.jit(builder)(*args)
    batched = jax.vmap(builder)(*[jnp.array([x, x]) for x in args])
    for leaf in LEAVES:
        want = np.asarray(getattr(concrete, leaf))
        np.testing.assert_allclose(getattr(jitted, leaf), want, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(getattr(batched, leaf)[1], want, rtol=1e-15, atol=1e-15)
    assert jitted.uniform_radius == concrete.uniform_radius


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_builder_gradient_matches_central_differences(name):
    builder, args = BUILDERS[name]
    argnums = tuple(range(len(args)))
    grads = jax.grad(lambda *a: _summary(builder(*a)), argnums=argnums)(*args)
    h = 1e-6
    for i, grad in enumerate(grads):
        up = [x + h if j == i else x for j, x in enumerate(args)]
        down = [x - h if j == i else x for j, x in enumerate(args)]
        fd = (float(_summary(builder(*up))) - float(_summary(builder(*down)))) / (2 * h)
        np.testing.assert_allclose(float(grad), fd, rtol=1e-6, atol=1e-7, err_msg=f"arg {i}")


def test_channel_areas_take_traced_arguments():
    want = scenes.three_d_13_channel_areas(10.0, 1.0)
    got = jax.jit(scenes.three_d_13_channel_areas)(10.0, 1.0)
    for key in want:
        np.testing.assert_allclose(got[key], want[key], rtol=1e-14)
    slope = jax.grad(lambda b: scenes.three_d_13_channel_areas(10.0, b)["C"])(1.0)
    np.testing.assert_allclose(slope, 2.0 / (math.sqrt(3.0) * 10.0), rtol=1e-12)


def test_concrete_builders_still_check_their_arguments():
    with pytest.raises(ValueError, match="lattice spacing a"):
        scenes.two_d_11(2.0, 0.0)
    with pytest.raises(ValueError, match="trap spacing r"):
        scenes.trap_2d(4.5, 0.0)
    with pytest.raises(ValueError, match="triangle side r"):
        scenes.triangle_trap_3d(4.0)


def test_scene_takes_traced_arguments():
    def build(mobile, radius, flow, force):
        return jaxsd.Scene(mobile, [[0.0, 0.0, 0.0]], radius, flow, external_force=force)

    args = (jnp.array([[-5.0, 0.3, 0.0]]), 1.0, jnp.array([1.0, 0.0, 0.0]), jnp.zeros((1, 3)))
    concrete, jitted = build(*args), jax.jit(build)(*args)
    for leaf in LEAVES + ("external_force",):
        np.testing.assert_array_equal(getattr(jitted, leaf), getattr(concrete, leaf))
    grad = jax.grad(lambda r: jnp.sum(build(args[0], r, *args[2:]).radius))(1.0)
    assert float(grad) == 2.0  # one radius, two spheres


# -- the smoothness diagnostic -----------------------------------------------------------


@pytest.fixture(scope="module")
def two_sphere_runs():
    """Head-on (d = 0: pressed into the clamped contact, where it creeps into overlap;
    measured 50 of its 60 time units below the cutoff) and well off the axis (d = 2: its
    smallest gap 0.55), one compiled vmapped call."""
    scene = scenes.single_sphere(0.0)
    starts = np.array([[[-5.0, 0.0, 0.0]], [[-5.0, 2.0, 0.0]]])
    return jaxsd.simulate_batch(scene, starts, t1=60.0, model=StokesianDynamics(level="F"),
                                stop=jaxsd.CrossPlane(x=5.0), on_overlap="continue")  # fmt: skip


def test_time_below_cutoff_is_zero_far_from_contact(two_sphere_runs):
    assert float(two_sphere_runs.min_gap[1]) > 0.5
    assert float(two_sphere_runs.time_below_cutoff[1]) == 0.0


def test_time_below_cutoff_is_positive_at_the_clamped_contact(two_sphere_runs):
    cutoff = StokesianDynamics().lubrication_cutoff
    assert float(two_sphere_runs.min_gap[0]) < cutoff
    below = float(two_sphere_runs.time_below_cutoff[0])
    assert 0.0 < below <= float(two_sphere_runs.t_end[0])


def test_time_below_interpolates_between_steps():
    from jaxsd._trajectory import _time_below

    ts = jnp.array([0.0, 1.0, 2.0, 3.0, jnp.inf])
    gaps = jnp.array([1.0, 0.0, 0.0, 1.0, jnp.inf])
    # Below 0.5 for half of [0, 1], all of [1, 2], half of [2, 3]: 2.
    np.testing.assert_allclose(_time_below(ts, gaps, 0.5), 2.0)
    np.testing.assert_allclose(_time_below(ts, gaps, 0.0), 0.0)
