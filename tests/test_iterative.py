"""Matrix-free solves: the sparse lubrication operator and the GMRES constraint solve.

Truths: the dense lubrication of the resistance matrix (``R - (M^inf)^-1``, every pair
listed) for the sparse product; the direct elimination of ``_constraint`` (and the dense
textbook path) for the solve; central differences for its gradient."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsd
from jaxsd import scenes
from jaxsd._constraint import DirectElimination, dense_resistance, self_set_mobility, solve
from jaxsd._iterative import (
    BlockDiagonal,
    IterativeSolve,
    MobileCholesky,
    PairBlocks,
    iterative_solve,
)
from jaxsd._mobility import grand_mobility
from jaxsd._resistance import grand_resistance_matrix
from jaxsd._sparse_lubrication import (
    host_pairs,
    listed_pairs,
    neighbour_candidates,
    sparse_lubrication,
)

LEVELS = ("F", "FT", "FTS")

# Seven unbounded spheres with gaps from 1e-3 to beyond the range (s < 4), so that the
# product mixes near-contact, mid-range, switched-off and absent pairs.
CLUSTER = np.array([
    [0.0, 0.0, 0.0], [2.001, 0.0, 0.0], [1.0, 2.3, 0.4], [-1.2, -1.9, 1.1],
    [4.6, 0.5, -0.3], [3.0, 3.1, 2.0], [12.0, 0.0, 0.0],
])  # fmt: skip


def _random_bed_with_mobile(n_fixed, n_mobile, seed):
    """A random periodic packing (phi = 0.3) and mobile spheres put at random where they
    overlap nothing (gap > 0.05 under the minimum image)."""
    bed = scenes.random_packing(n_fixed, 0.3, seed=seed)
    box = np.asarray(bed.box)
    rng = np.random.default_rng(seed)
    centres = list(np.asarray(bed.fixed))
    mobile = []
    while len(mobile) < n_mobile:
        x = rng.uniform(0, 1, 3) * box
        delta = np.asarray(centres) - x
        delta -= box * np.round(delta / box)
        if np.min(np.linalg.norm(delta, axis=1)) > 2.05:
            mobile.append(x)
            centres.append(x)
    return jaxsd.Scene(np.array(mobile), bed.fixed, box=bed.box)


_apply = eqx.filter_jit(lambda lubrication, v: lubrication(v))


@pytest.fixture(scope="module")
def periodic_scene():
    # 40 bed spheres: box 8.3, the smallest that the default range s < 4 admits is 8.
    return _random_bed_with_mobile(40, 3, seed=3)


# -- sparse lubrication ----------------------------------------------------------------


@pytest.mark.parametrize("level", LEVELS)
def test_sparse_product_equals_dense_unbounded(level):
    model = jaxsd.StokesianDynamics(level=level)
    far = jax.jit(lambda x: jnp.linalg.inv(grand_mobility(x, jnp.ones(len(x)), level)))
    dense = grand_resistance_matrix(CLUSTER, 1.0, model=model) - far(CLUSTER)
    lub = sparse_lubrication(CLUSTER, 1.0, model)
    v = np.random.default_rng(0).normal(size=dense.shape[0])
    expected = np.asarray(dense) @ v
    # Relative to the largest entry: the difference of R and (M^inf)^-1 carries rounding
    # of (M^inf)^-1 itself (entries ~ 6 pi), and the near-contact pair ~ 1/gap.
    np.testing.assert_allclose(_apply(lub, v), expected, rtol=0,
                               atol=1e-10 * np.max(np.abs(expected)))  # fmt: skip
    # Listed pairs: exactly those within range (the far sphere and the s > 4 pairs absent).
    s = np.linalg.norm(CLUSTER[:, None] - CLUSTER[None], axis=-1)
    i, j = np.triu_indices(len(CLUSTER), 1)
    within = np.stack([i, j], 1)[s[i, j] < model.lubrication_range]
    np.testing.assert_array_equal(host_pairs(CLUSTER, 1.0, model.lubrication_range), within)


@pytest.mark.parametrize("level", LEVELS)
def test_sparse_product_equals_dense_periodic(periodic_scene, level):
    scene = periodic_scene
    model = jaxsd.StokesianDynamics(level=level)
    k, q = (3, 3) if level == "F" else ((6, 6) if level == "FT" else (11, 6))
    position = jnp.concatenate([scene.mobile, scene.fixed])
    count = position.shape[0]
    rows = (np.arange(count)[:, None] * k + np.arange(q)[None, :]).reshape(-1)

    @eqx.filter_jit
    def dense_lubrication(scene, position):
        far = jnp.linalg.inv(self_set_mobility(position, scene.radius, model, scene.boundary))
        return dense_resistance(scene, scene.mobile, 0.0, model) - far[np.ix_(rows, rows)]

    dense = dense_lubrication(scene, position)
    lub = sparse_lubrication(position, 1.0, model, box=scene.box, velocity_only=True)
    assert lub.pair_i.shape[0] > count  # a real packing: many pairs, some across the box
    v = np.random.default_rng(1).normal(size=dense.shape[0])
    expected = np.asarray(dense) @ v
    np.testing.assert_allclose(_apply(lub, v), expected, rtol=0,
                               atol=1e-10 * np.max(np.abs(expected)))  # fmt: skip


def test_neighbour_list_finds_every_pair_and_flags_an_overflow(periodic_scene):
    # The jit-friendly list of the moving spheres' partners against cKDTree's pairs.
    scene = periodic_scene
    position = jnp.concatenate([scene.mobile, scene.fixed])
    count, n = position.shape[0], scene.n_mobile
    rank = np.full(count, count)
    rank[:n] = np.arange(n)
    find = jax.jit(lambda x, capacity: neighbour_candidates(
        x, scene.radius, np.arange(n), rank, 4.0, separation=scene.separation,
        capacity=capacity), static_argnums=1)  # fmt: skip
    pi, pj, valid, overflow = (np.asarray(a) for a in find(position, 64))
    found = {(int(i), int(j)) for i, j in zip(pi[valid], pj[valid], strict=True)}
    expected = {tuple(p) for p in host_pairs(position, 1.0, 4.0, scene.box) if p[0] < n}
    assert len(expected) > 3 * n  # several partners per mobile sphere
    assert found == expected
    assert not bool(overflow)
    assert bool(find(position, 2)[3])  # more partners within range than a capacity of 2
    # The compacted list (a total room): the same pairs; an overflow when they do not fit.
    compact = jax.jit(lambda x, total: neighbour_candidates(
        x, scene.radius, np.arange(n), rank, 4.0, separation=scene.separation,
        total=total), static_argnums=1)  # fmt: skip
    pi, pj, valid, overflow = (np.asarray(a) for a in compact(position, len(expected) + 5))
    assert {(int(i), int(j)) for i, j in zip(pi[valid], pj[valid], strict=True)} == expected
    assert valid.sum() == len(expected) and not bool(overflow)
    assert np.all(pi != pj)  # empty slots hold a distinct stand-in partner
    assert bool(compact(position, len(expected) - 1)[3])
    # The measured room of IterativeSolve.for_scene counts the same pairs.
    assert listed_pairs(position, 1.0, np.arange(n), 4.0, scene.box) == len(expected)
    measured = IterativeSolve().for_scene(scene, jaxsd.StokesianDynamics(level="FT"))
    assert measured.capacity * n >= 2 * len(expected)


@pytest.mark.tier2  # the lubrication kernel compiled twice, about 20 s
def test_bed_preparation_is_the_same_traced_and_concrete(periodic_scene):
    # The still bed's own lubrication (for the gluing forces): cKDTree pairs directly, and
    # through the callback when prepared under jit (as jaxsd.velocities does).
    model = jaxsd.StokesianDynamics(level="FT")
    solver = IterativeSolve()
    concrete = solver.prepare(periodic_scene, model)["forces_static"]
    traced = eqx.filter_jit(solver.prepare)(periodic_scene, model)["forces_static"]
    assert float(jnp.max(jnp.abs(concrete))) > 1.0  # a real packing: lubricated pairs
    np.testing.assert_allclose(traced, concrete, rtol=0, atol=1e-12 * np.max(np.abs(concrete)))


# -- the iterative solve against the direct elimination --------------------------------


def _direct(scene, model):
    de = DirectElimination()
    return solve(de, de.prepare(scene, model), scene, scene.mobile, 0.0, model)


@eqx.filter_jit
def _dense_system(solver, cache, scene, model):
    # Jitted: built eagerly, the system's Ewald sums and as_matrix's vmaps ran op by op
    # (~20 s a call on the periodic packing).
    system = solver.system(cache, scene, scene.mobile, 0.0, model)
    b = jnp.concatenate([part.reshape(-1) for part in system.rhs])
    return system.operator.as_matrix(), system.preconditioner.as_matrix(), b, system


def _assert_agrees(solver, scene, model, it, ref):
    """The GMRES answer ``it`` against the direct elimination ``ref``, in two steps that
    need no measured factor. (1) The exact solution x* of the scaled saddle-point system
    (dense NumPy solve) gives the direct elimination's velocities and gluing forces to
    rounding: the formulation is right. (2) GMRES's x is within what its residual allows:
    x - x* = A^-1 r for the preconditioned operator A = K~^-1 K^ and the preconditioned
    residual r, so |x - x*|_2 <= |r|_2 / sigma_min(A) <= sqrt(dim) residual / sigma_min(A)
    (the reported residual is r's largest component). The velocity error itself can then
    exceed the tolerance by the conditioning of A: measured up to ~30x where two mobile
    spheres nearly touch (the test below)."""
    assert bool(it.converged)
    assert float(it.residual) <= solver.tolerance
    k_hat, pre, b, system = _dense_system(solver, solver.prepare(scene, model), scene, model)
    k_hat, b = np.asarray(k_hat), np.asarray(b)
    a = np.asarray(pre) @ k_hat
    exact = np.linalg.solve(k_hat, b)
    size = float(system.size)
    x = np.concatenate([np.asarray(part).reshape(-1) for part in it.state]) / size
    sigma_min = np.linalg.svd(a, compute_uv=False).min()
    allowed = np.sqrt(a.shape[0]) * float(it.residual) / sigma_min
    assert np.linalg.norm(x - exact) <= allowed * (1.0 + 1e-8) + 1e-14 * np.linalg.norm(exact)

    n, q = it.motion.shape
    scale = np.asarray(system.scale)
    lam_count = scale.shape[0] * scale.shape[1]
    lam = exact[:lam_count].reshape(scale.shape) * size / scale
    u = scale[:n, :q] * exact[lam_count:].reshape(n, q) * size
    v_all = np.asarray(system.v_known).copy()
    v_all[:n] = u
    gluing = lam[n:, :q] + np.asarray(system.lubrication(jnp.asarray(v_all)))[n:]
    gluing = gluing + np.asarray(system.forces_static)
    speed = np.max(np.abs(ref.motion))
    force = np.max(np.abs(ref.gluing))
    np.testing.assert_allclose(u, ref.motion, rtol=0, atol=1e-11 * speed)
    np.testing.assert_allclose(gluing, ref.gluing, rtol=0, atol=1e-11 * force)


TOLERANCE = 1e-9
#: One solver for the agreement and warm-start tests (its options are static: one
#: compilation per scene shape and model).
SOLVER = IterativeSolve(tolerance=TOLERANCE)


# FTS: a second compilation of both methods, about 20 s (tier 2).
@pytest.mark.parametrize("level", ("FT", pytest.param("FTS", marks=pytest.mark.tier2)))
def test_agrees_with_direct_elimination_on_2d_11(level):
    scene = scenes.two_d_11(4.5, 0.0, 0.3)
    model = jaxsd.StokesianDynamics(level=level)
    it = iterative_solve(scene, model=model, solver=SOLVER)
    _assert_agrees(SOLVER, scene, model, it, _direct(scene, model))


@pytest.mark.tier2  # two Ewald-summed dense paths and the solve, about 30 s to compile
@pytest.mark.parametrize("level", ("FT", "FTS"))
def test_agrees_with_direct_elimination_in_a_periodic_packing(periodic_scene, level):
    model = jaxsd.StokesianDynamics(level=level)
    it = iterative_solve(periodic_scene, model=model, solver=SOLVER)
    _assert_agrees(SOLVER, periodic_scene, model, it, _direct(periodic_scene, model))


def _synthetic_lubrication(pairs, count, q, seed):
    """A SparseLubrication of random symmetric positive semi-definite 2q x 2q pair blocks."""
    from jaxsd._sparse_lubrication import SparseLubrication

    rng = np.random.default_rng(seed)
    a = rng.normal(size=(len(pairs), 2 * q, 2 * q))
    blocks = np.einsum("pab,pcb->pac", a, a) * rng.uniform(0.1, 50.0, (len(pairs), 1, 1))
    i, j = (jnp.asarray(v) for v in np.array(pairs).T)
    return SparseLubrication(i, j, jnp.asarray(blocks), count)


@pytest.mark.parametrize("q", (3, 6))
def test_pair_blocks_preconditioner(q):
    """PairBlocks: with one mobile-mobile pair (and pairs with fixed spheres) it is the
    exact inverse of S = I + L_mm (MobileCholesky's dense factor); with pairs sharing
    spheres, a symmetric operator that differs from block Jacobi only through the
    mobile-mobile pairs."""
    n = 3  # spheres 0-2 mobile, 3-4 fixed
    lone = _synthetic_lubrication([(0, 1), (0, 3), (1, 4), (2, 3)], 5, q, seed=1)
    r = jnp.asarray(np.random.default_rng(2).normal(size=(n, q)))
    expected = MobileCholesky().factor(lone, n, q)(r)
    np.testing.assert_allclose(PairBlocks().factor(lone, n, q)(r), expected,
                               rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(expected))))  # fmt: skip
    shared = _synthetic_lubrication([(0, 1), (1, 2), (0, 2), (0, 3), (2, 4)], 5, q, seed=3)
    apply = PairBlocks().factor(shared, n, q)
    basis = jnp.eye(n * q).reshape(n * q, n, q)
    matrix = np.asarray(jax.vmap(apply)(basis).reshape(n * q, n * q))
    np.testing.assert_allclose(matrix, matrix.T, rtol=0, atol=1e-12 * np.abs(matrix).max())
    only_fixed = _synthetic_lubrication([(0, 3), (1, 4), (2, 3)], 5, q, seed=4)
    np.testing.assert_allclose(PairBlocks().factor(only_fixed, n, q)(r),
                               BlockDiagonal().factor(only_fixed, n, q)(r), rtol=0,
                               atol=1e-14)  # fmt: skip


@pytest.mark.tier2  # two compilations of the solve and the direct path, about 25 s
@pytest.mark.parametrize("preconditioner", (BlockDiagonal(), MobileCholesky(), PairBlocks()))
def test_several_mobile_spheres_close_together(preconditioner):
    # Four mobile spheres, two of them 1e-3 apart (a mobile-mobile lubrication pair the
    # block-diagonal preconditioner leaves out), near a small unbounded bed.
    mobile = [[-3.0, 0.2, 0.0], [-0.999, 0.2, 0.0], [0.0, 3.0, 0.5], [2.5, -2.2, -0.3]]
    fixed = [[1.0, 0.0, 0.0], [1.5, 2.8, -1.0], [4.4, 0.0, 0.0]]
    scene = jaxsd.Scene(mobile, fixed, flow=(1.0, 0.3, 0.0))
    model = jaxsd.StokesianDynamics(level="FT")
    solver = IterativeSolve(tolerance=TOLERANCE, preconditioner=preconditioner)
    it = iterative_solve(scene, model=model, solver=solver)
    _assert_agrees(solver, scene, model, it, _direct(scene, model))


@pytest.mark.tier2  # the public velocities path compiles both methods anew, about 20 s
def test_prescribed_bed_motion_and_velocities_api():
    # An oscillating bed sphere (a moving fixed sphere: its pairs are found every call),
    # through the public jaxsd.velocities, against the direct elimination at t > 0.
    scene = scenes.two_d_11(4.5, 0.0, 0.3)
    motion = jaxsd.Oscillation(index=0, axis=(0.0, 1.0, 0.0), amplitude=1.0, frequency=0.1)
    scene = jaxsd.Scene(scene.mobile, scene.fixed, motions=(motion,))
    model = jaxsd.StokesianDynamics(level="FT")
    t = 1.3
    ref = jaxsd.velocities(scene, model=model, constraint=DirectElimination(), t=t)
    it = jaxsd.velocities(scene, model=model, constraint=IterativeSolve(tolerance=1e-10), t=t)
    speed = float(jnp.max(jnp.abs(ref.velocity)))
    force = float(jnp.max(jnp.abs(ref.gluing_force)))
    np.testing.assert_allclose(it.velocity, ref.velocity, rtol=0, atol=1e-9 * speed)
    np.testing.assert_allclose(it.gluing_force, ref.gluing_force, rtol=0, atol=1e-9 * force)
    np.testing.assert_allclose(it.gluing_torque, ref.gluing_torque, rtol=0, atol=1e-9 * force)
    assert int(it.iterations) >= 1


# -- convergence report, warm starts, gradients ----------------------------------------


def test_an_unconverged_solve_says_so():
    scene = scenes.two_d_11(4.5, 0.0, 0.3)
    model = jaxsd.StokesianDynamics(level="FT")
    tiny = IterativeSolve(tolerance=1e-12, max_steps=1, restart=2, throw=False)
    it = iterative_solve(scene, model=model, solver=tiny)
    assert not bool(it.converged)
    assert float(it.residual) > 1e-12
    assert int(it.iterations) == 1


@pytest.mark.tier2  # one more compilation of the solve, about 10 s
def test_an_unconverged_solve_raises_by_default():
    scene = scenes.two_d_11(4.5, 0.0, 0.3)
    model = jaxsd.StokesianDynamics(level="FT")
    raising = IterativeSolve(tolerance=1e-12, max_steps=1, restart=2)
    with pytest.raises(Exception, match="did not reach its tolerance"):
        jax.block_until_ready(iterative_solve(scene, model=model, solver=raising).motion)


def test_warm_start_from_the_previous_solution():
    scene = scenes.two_d_11(4.5, 0.0, 0.3)
    model = jaxsd.StokesianDynamics(level="FT")
    cold = iterative_solve(scene, model=model, solver=SOLVER)
    again = iterative_solve(scene, model=model, solver=SOLVER, initial=cold.state)
    assert bool(again.converged)
    assert int(again.iterations) < int(cold.iterations)
    assert int(again.products) < int(cold.products)
    np.testing.assert_allclose(again.motion, cold.motion, rtol=0, atol=1e-12)
    # A step later: the mobile sphere moved a little, started from the last state; the
    # same answer as a cold start, in no more cycles.
    moved = jaxsd.Scene(scene.mobile + jnp.array([0.05, 0.01, 0.0]), scene.fixed)
    fresh = iterative_solve(moved, model=model, solver=SOLVER)
    warm = iterative_solve(moved, model=model, solver=SOLVER, initial=cold.state)
    assert bool(warm.converged) and bool(fresh.converged)
    assert int(warm.iterations) <= int(fresh.iterations)
    speed = float(np.max(np.abs(fresh.motion)))
    np.testing.assert_allclose(warm.motion, fresh.motion, rtol=0, atol=10 * TOLERANCE * speed)


@pytest.mark.tier2  # the gradient's compilation (a second, transposed solve), about 25 s
def test_gradient_through_the_solve_matches_central_differences():
    # d U_x / d y of the mobile sphere in 2d-11 (implicit differentiation by lineax).
    base = scenes.two_d_11(4.5, 0.0, 0.3)
    model = jaxsd.StokesianDynamics(level="FT")
    solver = IterativeSolve(tolerance=1e-12)
    cache = solver.prepare(base, model)

    def speed(y):
        mobile = base.mobile.at[0, 1].add(y)
        return solver.solve(cache, base, mobile, 0.0, model).motion[0, 0]

    grad = jax.jit(jax.grad(speed))(0.0)
    h = 1e-4
    value = jax.jit(speed)
    central = (value(h) - value(-h)) / (2 * h)
    assert abs(float(grad)) > 1e-3  # a real dependence, not a zero on both sides
    np.testing.assert_allclose(grad, central, rtol=1e-6)


@pytest.mark.tier2  # a trajectory solve compiled twice (both methods), about 60 s
def test_simulate_runs_unchanged_with_the_iterative_solve():
    # A short 2d-11 trajectory (FT + lubrication): the same path as the direct
    # elimination, to the ODE and solver tolerances.
    scene = scenes.two_d_11(4.5, 0.0, 0.3)
    model = jaxsd.StokesianDynamics(level="FT")
    options = dict(t1=3.0, model=model, rtol=1e-8, atol=1e-10)
    direct = jaxsd.simulate(scene, constraint=DirectElimination(), **options)
    iterative = jaxsd.simulate(scene, constraint=IterativeSolve(tolerance=1e-11), **options)
    end = np.asarray(direct.position[-1])
    assert np.linalg.norm(end - np.asarray(scene.mobile)) > 0.5  # it moved (0.65)
    np.testing.assert_allclose(iterative.position[-1], end, rtol=0, atol=1e-7)


@pytest.mark.tier2  # the solve with the direct-sum far field compiles, about 20 s
def test_matrix_free_far_field_plugs_in_on_2d_11():
    """``IterativeSolve(far_field=jaxsd.matrix_free_far_field)``: the far field as the
    chunked direct sum (no matrix), through the public velocities call, agrees with
    DirectElimination."""
    scene = scenes.two_d_11(4.5, 0.0, 0.3)
    model = jaxsd.StokesianDynamics(level="FT")
    solver = jaxsd.IterativeSolve(tolerance=TOLERANCE, far_field=jaxsd.matrix_free_far_field)
    it = jaxsd.velocities(scene, model=model, constraint=solver)
    ref = jaxsd.velocities(scene, model=model)
    scale = float(np.max(np.abs(np.asarray(ref.gluing_force))))
    np.testing.assert_allclose(it.velocity, ref.velocity, atol=10 * TOLERANCE)
    np.testing.assert_allclose(it.gluing_force, ref.gluing_force, atol=10 * TOLERANCE * scale)


class _Reached(Exception):
    """Raised in place of the trajectory solve: simulate got past its checks."""


def test_a_trajectory_keeps_no_gluing_integral_of_the_bed(monkeypatch):
    # simulate integrated every bed sphere's gluing force in the ODE state to warm-start
    # IterativeSolve, and diffrax keeps that state's step history and dense output for
    # every one of max_steps steps: 16 x 6 N_fixed x 4097 doubles, 29 GiB at N = 10^4.
    # With no gluing warm start the run needs O(n_mobile x max_steps) memory: a 343-sphere
    # bed passes the run-memory check at 64 MiB (it needed 1.0 GiB before).
    from jaxsd import _dynamics

    assert not IterativeSolve().warm_start
    bed = scenes.cubic_array("sc", 0.3, cells=7)
    side = bed.box[0] / 7
    scene = jaxsd.Scene([[0.75 * side] * 3], bed.fixed, box=bed.box)

    def reached(*args, **kwargs):
        raise _Reached

    monkeypatch.setattr(_dynamics, "available_memory", lambda: 64 * 2**20)
    monkeypatch.setattr(_dynamics, "_bed_cache", lambda *args: None)  # not what is tested
    monkeypatch.setattr(_dynamics, "_run", reached)
    solver = IterativeSolve(far_field=jaxsd.matrix_free_far_field)
    with pytest.raises(_Reached):
        jaxsd.simulate(scene, t1=1.0, model=jaxsd.StokesianDynamics(level="FT"),
                       constraint=solver)  # fmt: skip


# -- the convergence report in Velocities and Trajectory.result -------------------------

#: A solve that cannot converge: one GMRES cycle of two Krylov vectors, tolerance 1e-12.
UNCONVERGED = IterativeSolve(tolerance=1e-12, max_steps=1, restart=2, throw=False)
RPY_F = jaxsd.RotnePragerYamakawa()


def _small_bed():
    # One mobile sphere beside three bed spheres, unbounded; RPY at level F (no pair
    # kernels to compile).
    fixed = [[0.0, 0.0, 0.0], [2.2, 0.3, 0.0], [-0.4, 2.3, 0.5]]
    return jaxsd.Scene([[-3.0, 0.6, 0.0]], fixed)


def test_velocities_say_whether_the_solve_converged():
    scene = _small_bed()
    flagged = jaxsd.velocities(scene, model=RPY_F, constraint=UNCONVERGED)
    assert flagged.converged.dtype == jnp.bool_
    assert not bool(flagged.converged)
    assert float(flagged.residual) > 1e-12
    direct = jaxsd.velocities(scene, model=RPY_F)
    assert bool(direct.converged) and int(direct.iterations) == 0


@pytest.mark.tier2  # a trajectory solve with the iterative solve compiles: 18 s cold (load 5)
def test_a_trajectory_with_an_unconverged_step_solve_ends_so():
    # throw=False: no exception, but the run ends at its first step with the code that
    # says why (never a silently unconverged trajectory).
    scene = _small_bed()
    traj = jaxsd.simulate(scene, t1=5.0, model=RPY_F, constraint=UNCONVERGED)
    assert int(traj.result) == jaxsd.Result.unconverged
    assert str(traj.result) == "unconverged"
    assert float(traj.t_end) < 5.0


# -- the memory check before a dense solve -------------------------------------------


class _Counts:
    """The sphere counts a memory estimate reads, without building a scene."""

    def __init__(self, n_mobile, n_fixed):
        self.n_mobile, self.n_fixed = n_mobile, n_fixed
        self.static_fixed, self.moving_fixed = tuple(range(n_fixed)), ()


def test_a_dense_solve_too_large_for_the_memory_is_refused_before_it_starts(monkeypatch):
    # The available memory patched down to 550 kB. 2d-11 at FT (1 mobile, 11 fixed
    # spheres): the direct elimination's estimate, 8 x 14 x 66^2 = 488 kB, fits; the dense
    # textbook path's, 8 x 14.5 x 72^2 = 601 kB, and a batch of 64 direct solves do not,
    # and are refused before compiling, naming the estimate, the memory and the
    # matrix-free solve, which passes the check.
    import jaxsd._constraint
    from jaxsd._constraint import DenseElimination, check_memory

    monkeypatch.setattr(jaxsd._constraint, "available_memory", lambda: 550_000)
    scene = scenes.two_d_11(4.5, 0.0, 0.3)
    model = jaxsd.StokesianDynamics(level="FT")
    assert DirectElimination().memory_estimate(scene, model) == 8 * int(14.0 * 66**2)
    check_memory("test", scene, model, DirectElimination())
    pattern = (r"velocities: DenseElimination at level FT would need about 0.00056 GiB of "
               r"dense matrices for 12 spheres .* more than the 0.000512 GiB .*"
               r"IterativeSolve\(far_field=jaxsd.matrix_free_far_field\)")  # fmt: skip
    with pytest.raises(ValueError, match=pattern):
        jaxsd.velocities(scene, model=model, constraint=DenseElimination())
    with pytest.raises(ValueError, match="simulate: DenseElimination"):
        jaxsd.simulate(scene, t1=1.0, model=model, constraint=DenseElimination())
    starts = np.repeat(np.asarray(scene.mobile)[None], 64, 0)
    with pytest.raises(ValueError, match="simulate_batch: DirectElimination.*64 evaluations"):
        jaxsd.simulate_batch(scene, starts, t1=1.0, model=model)
    matrix_free = IterativeSolve(far_field=jaxsd.matrix_free_far_field)
    assert matrix_free.memory_estimate(scene, model) is None
    check_memory("test", scene, model, matrix_free)
    # 10^4 bed spheres at FTS: the direct elimination's estimate, 1.4 TB.
    big = DirectElimination().memory_estimate(_Counts(1, 10**4), jaxsd.StokesianDynamics())
    assert big == 8 * int(14.0 * (11 * 10**4) ** 2)


def _suspension_of_48():
    rng = np.random.default_rng(5)
    grid = np.stack(np.meshgrid(range(4), range(4), range(3), indexing="ij"), -1)
    x = 3.0 * grid.reshape(-1, 3) + rng.uniform(-0.3, 0.3, (48, 3))
    push = np.tile([1.0, 0.0, 0.0], (48, 1))  # (a uniform flow alone moves them rigidly)
    return x, jaxsd.Scene(mobile=x, flow=(0.0, 0.0, 0.0), external_force=push)


def test_many_mobile_spheres_in_unbounded_fluid_default_to_the_matrix_free_solve():
    # constraint=None: the direct elimination below MATRIX_FREE_FROM mobile spheres and in
    # periodic cells; from there in unbounded fluid the matrix-free GMRES solve (faster
    # there, benchmarks/README.md).
    from jaxsd._iterative import MATRIX_FREE_FROM, default_constraint

    x, scene = _suspension_of_48()
    assert len(x) == MATRIX_FREE_FROM
    model = jaxsd.StokesianDynamics(level="F")
    assert isinstance(default_constraint(scene, model), IterativeSolve)
    assert isinstance(default_constraint(jaxsd.Scene(mobile=x[:-1]), model), DirectElimination)
    periodic = jaxsd.Scene(mobile=x, box=(13.0, 13.0, 10.0))
    assert isinstance(default_constraint(periodic, model), DirectElimination)
    assert isinstance(default_constraint(scene, jaxsd.StokesDrag()), DirectElimination)


@pytest.mark.tier2  # both methods compiled for 48 spheres, about 9 s
def test_the_many_mobile_default_gives_the_direct_velocities():
    # The default's velocities are the direct elimination's to the GMRES tolerance (1e-8)
    # times the conditioning of the preconditioned system (measured up to ~30 near
    # contact: 100 x the tolerance is the bound checked; gaps here >= 0.4).
    _, scene = _suspension_of_48()
    model = jaxsd.StokesianDynamics(level="F")
    auto = jaxsd.velocities(scene, model=model)
    direct = jaxsd.velocities(scene, model=model, constraint=DirectElimination())
    assert int(auto.iterations) >= 1 and bool(auto.converged)
    speed = float(np.max(np.abs(direct.velocity)))
    np.testing.assert_allclose(auto.velocity, direct.velocity, rtol=0, atol=1e-6 * speed)
