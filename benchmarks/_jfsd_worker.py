"""JFSD side of ``bench_jfsd.py``: runs under the JFSD virtual environment
(``/work/venv_jfsd``: jfsd 0.2.2, its own jax), never under the project's.

One invocation = one scene. It reads the positions (.npy, radius 1), applies the force
``--force`` to every sphere (no torque), and measures JFSD's open-boundary, float64,
zero-temperature, no-shear paths; the results go to ``--out`` as JSON (JFSD's own
prints go to stderr). JFSD's units: 6 pi mu a = 1 (an isolated sphere under a unit force
moves at speed 1).

Measured:

* ``step``: JFSD's public driver ``jfsd.main.main`` with ``hydrodynamic_interaction_flag
  = 2`` (Stokesian dynamics: far-field FTS mobility + lubrication R_FU in one saddle-point
  system, GMRES), ``boundary_flag = 1`` (open). Three calls: 1 step cold (compilation +
  setup + step), 1 step warm, 1 + k steps warm; per step = (warm(1 + k) - warm(1)) / k,
  compile = cold(1) - warm(1). A step includes JFSD's host-side work per step (sparse
  preconditioner built with scipy, neighbour-list update, overlap check) besides the
  jitted solve. The velocities stored at step 0 (initial positions) are returned.
* ``solve``: the jitted saddle-point solve alone (``solver.solve_linear_system_open``),
  its inputs prepared by JFSD's own functions in the order ``main.wrap_sd`` calls them;
  best of ``--repeat`` after a first (compiling) call. Its velocities are compared with
  the driver's (same code, same inputs: should agree to rounding).
* ``solve_nolub``: the same solve with the lubrication neighbour list emptied (every entry
  set to JFSD's padding index N): JFSD's far-field FTS mobility alone. A diagnostic.
* ``rpy``: JFSD's open-boundary RPY kernel (``utils.precompute_rpy_open`` +
  ``mobility.mobility_open``): FT Rotne-Prager-Yamakawa, no solve. ``main.main`` with
  flag 1 and open boundaries crashes in jfsd 0.2.2 (``wrap_rpy`` passes mobility_open
  seven arguments, it takes six), so the kernel is called directly, with the arguments
  wrap_rpy means to pass.
* ``dense`` / ``dense_nolub``: JFSD's saddle-point operator written out as a dense matrix
  (columns from JFSD's own ``generalized_mobility_open`` and ``compute_lubrication_fu``)
  and solved with ``numpy.linalg.solve``: ``as_is`` (checks GMRES's accuracy) and
  ``sign_fixed``, with the Omega_i <- S_j and E_j <- T_i blocks of every pair i < j
  negated (in jfsd 0.2.2 their sign depends on which sphere carries the lower index; see
  ``bench_jfsd.py``). Diagnostics, not timed.
* ``--table-distances``: for two spheres at each centre distance, JFSD's lubrication FU
  matrix (12 x 12, from ``resistance.compute_lubrication_fu`` applied to unit vectors,
  table values from ``utils.precompute_open``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time

import numpy as np

MAX_NONZERO_PER_ROW = 100  # main.wrap_sd's default
LUB_CUTOFF = 3.99  # main.wrap_sd: cpu_nlist(..., ewald_cut, 3.99, 2.1, xy)
PREC_CUTOFF = 2.1
RES_TABLE_MIN = 0.0001000000000000  # main.wrap_sd
RES_TABLE_DR = 0.0043050000000000
OPEN_BOX = 999999.0  # main.main sets lx = ly = lz = 999999 for open boundaries


def _call_main(jmain, positions, forces, steps, dt, flag):
    n = positions.shape[0]
    t = time.perf_counter()
    _, _, velocities, _ = jmain.main(
        num_steps=steps,
        writing_period=1,
        time_step=dt,
        lx=50.0,
        ly=50.0,
        lz=50.0,
        num_particles=n,
        max_strain=0.5,
        temperature=0.0,
        particle_radius=1.0,
        ewald_xi=0.5,
        error_tolerance=1e-3,
        interaction_strength=0.0,
        buoyancy_flag=0,
        interaction_cutoff=0.0,
        positions=positions.copy(),
        seed_rfd=1,
        seed_ffwave=2,
        seed_ffreal=3,
        seed_nf=4,
        shear_rate_0=0.0,
        shear_frequency=0.0,
        output=None,
        store_stresslet=False,
        store_velocity=True,
        store_orientation=False,
        constant_applied_forces=forces,
        constant_applied_torques=np.zeros_like(forces),
        hydrodynamic_interaction_flag=flag,
        boundary_flag=1,
        thermal_test_flag=0,
        friction_coefficient=0.0,
        friction_range=0.0,
    )
    return time.perf_counter() - t, np.asarray(velocities[0])


def _tables(jnp):
    return jnp.load("files/ResTableDist.npy"), jnp.load("files/ResTableVals.npy")


def _sd_inputs(positions, forces, lubrication=True):
    """JFSD's inputs to solve_linear_system_open, built as main.wrap_sd builds them (T = 0,
    no shear, open boundaries)."""
    import jax.numpy as jnp
    import scipy.sparse as sp
    from jfsd import applied_forces, resistance, utils

    n = positions.shape[0]
    dist_table, vals_table = _tables(jnp)
    box = jnp.array([[OPEN_BOX, 0.0, 0.0], [0.0, OPEN_BOX, 0.0], [0.0, 0.0, OPEN_BOX]])
    ewald_cut = math.sqrt(-math.log(1e-3)) / 0.5
    _, _, nl_lub, nl_prec, _ = utils.cpu_nlist(
        positions, np.array([OPEN_BOX] * 3), ewald_cut, LUB_CUTOFF, PREC_CUTOFF, 0.0
    )
    if not lubrication:
        nl_lub = jnp.full_like(nl_lub, n)
    nl_open = utils.compute_distinct_pairs(n)
    pre = utils.precompute_open(
        positions, nl_open, nl_lub, RES_TABLE_MIN, RES_TABLE_DR, dist_table, vals_table, 0.0, 0.0
    )
    row, col, data = resistance.rfu_sparse_precondition(
        positions, n, len(nl_prec[1, :]), nl_prec, box
    )
    keep = np.where(row < 6 * n)
    spp = sp.csr_matrix(
        (data[keep], (row[keep], col[keep])), shape=(6 * n, 6 * n), dtype=np.float64
    )
    spp = spp + spp.T - sp.diags(spp.diagonal())
    diag = np.where((np.arange(6 * n) - 6 * np.repeat(np.arange(n), 6)) < 3, 1, 4 / 3)
    spp = spp + sp.diags(diag, format="csr")
    r_prec = utils.preprocess_sparse_triangular(spp, 6 * n, MAX_NONZERO_PER_ROW)
    rhs = applied_forces.sum_applied_forces(
        n,
        jnp.ravel(jnp.asarray(forces)),
        jnp.zeros(3 * n),
        jnp.zeros(17 * n),
        0.0,
        pre[4],
        pre[5],
        positions,
        0.0,
        2,
        1e-4,
        box,
    )
    separations = positions[nl_open[1, :]] - positions[nl_open[0, :]]
    # A list, as main.wrap_sd passes it (a tuple would be another pytree: a recompile).
    return rhs, list(pre), separations, r_prec


def _best(fn, repeat, budget):
    import jax

    t = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t
    times, spent = [], 0.0
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
        spent += times[-1]
        if spent > budget:
            break
    return first, min(times), out


def _solve(positions, forces, lubrication, repeat, budget):
    from jfsd import solver

    n = positions.shape[0]
    rhs, pre, separations, r_prec = _sd_inputs(positions, forces, lubrication)

    def run():
        return solver.solve_linear_system_open(
            n, rhs, pre, separations, MAX_NONZERO_PER_ROW, r_prec
        )[0]

    first, best, x = _best(run, repeat, budget)
    x = np.asarray(x)
    return dict(
        first_s=first,
        eval_s=best,
        velocities=x[11 * n :].reshape(n, 6).tolist(),
        finite=bool(np.all(np.isfinite(x))),
    )


def _rpy(positions, forces, repeat, budget):
    import jax.numpy as jnp
    from jfsd import applied_forces, mobility, utils

    n = positions.shape[0]
    nl_open = utils.compute_distinct_pairs(n)
    box = jnp.array([[OPEN_BOX, 0.0, 0.0], [0.0, OPEN_BOX, 0.0], [0.0, 0.0, OPEN_BOX]])
    pos = jnp.asarray(positions)

    def run():
        # main.wrap_rpy's open-boundary step, T = 0, no shear (the velocity part).
        r, indices_i, indices_j, scalars = utils.precompute_rpy_open(pos, nl_open)
        rhs = applied_forces.sum_applied_forces(
            n,
            jnp.ravel(jnp.asarray(forces)),
            jnp.zeros(3 * n),
            jnp.zeros(17 * n),
            0.0,
            indices_i,
            indices_j,
            pos,
            0.0,
            1,
            1e-4,
            box,
        )
        return rhs[: 6 * n] + mobility.mobility_open(
            n, r, indices_i, indices_j, -rhs[11 * n :], scalars
        )

    first, best, v = _best(run, repeat, budget)
    return dict(first_s=first, eval_s=best, velocities=np.asarray(v).reshape(n, 6).tolist())


def _flip_rotation_stresslet(mobility_matrix, n):
    """Negate JFSD's Omega_i <- S_j and E_j <- T_i blocks for every pair i < j (the
    reciprocal pair of couplings whose sign in ``generalized_mobility_open`` depends on the
    sphere labels; see bench_jfsd.py)."""
    m = mobility_matrix.copy()
    for i in range(n):
        spin_i = 6 * i + 3 + np.arange(3)
        for j in range(i + 1, n):
            strain_j = 6 * n + 5 * j + np.arange(5)
            m[np.ix_(spin_i, strain_j)] *= -1.0
            m[np.ix_(strain_j, spin_i)] *= -1.0
    return m


def _dense(positions, forces, lubrication):
    """JFSD's saddle-point system written out as a dense matrix (columns from JFSD's own
    matrix-free operators) and solved directly, as is and with the rotation-stresslet
    sign made label-independent: (N, 6) velocities each."""
    import jax
    import jax.numpy as jnp
    from jfsd import mobility, resistance

    n = positions.shape[0]
    rhs, pre, _, _ = _sd_inputs(positions, forces, lubrication)
    r, indices_i, indices_j, r_lub, i_lub, j_lub, res_func, scalars = pre

    def far(e):
        return mobility.generalized_mobility_open(n, r, indices_i, indices_j, e, scalars)

    def near(e):
        return resistance.compute_lubrication_fu(e, i_lub, j_lub, res_func, r_lub, n)

    far_matrix = np.asarray(jax.jit(lambda eye: jax.lax.map(far, eye))(jnp.eye(11 * n))).T
    near_matrix = np.asarray(jax.jit(lambda eye: jax.lax.map(near, eye))(jnp.eye(6 * n))).T
    out = {}
    for name, m in (("as_is", far_matrix), ("sign_fixed", _flip_rotation_stresslet(far_matrix, n))):
        # main.wrap_sd's operator: [M B; B^T -R_nf] with B = [I_6N; 0].
        a = np.zeros((17 * n, 17 * n))
        a[: 11 * n, : 11 * n] = m
        a[: 6 * n, 11 * n :] = np.eye(6 * n)
        a[11 * n :, : 6 * n] = np.eye(6 * n)
        a[11 * n :, 11 * n :] = -near_matrix
        x = np.linalg.solve(a, np.asarray(rhs))
        out[name] = x[11 * n :].reshape(n, 6).tolist()
    return out


def _lubrication_matrices(distances):
    """JFSD's two-sphere lubrication FU matrix (JFSD units) at each centre distance."""
    import jax.numpy as jnp
    from jfsd import resistance, utils

    dist_table, vals_table = _tables(jnp)
    out = []
    for r in distances:
        pos = jnp.array([[0.0, 0.0, 0.0], [r, 0.0, 0.0]])
        nl = jnp.array([[0], [1]])
        pre = utils.precompute_open(
            pos, nl, nl, RES_TABLE_MIN, RES_TABLE_DR, dist_table, vals_table, 0.0, 0.0
        )
        r_lub_unit, ii, jj, res_func = pre[3], pre[4], pre[5], pre[6]
        columns = [
            np.asarray(
                resistance.compute_lubrication_fu(jnp.asarray(e), ii, jj, res_func, r_lub_unit, 2)
            )
            for e in np.eye(12)
        ]
        out.append(np.stack(columns, axis=1).tolist())
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--positions", required=True, help=".npy file, (N, 3), radius 1")
    parser.add_argument("--out", required=True, help="JSON file to write")
    parser.add_argument("--files", required=True, help="folder holding files/ResTable*.npy")
    parser.add_argument("--force", type=float, nargs=3, default=(1.0, 0.0, 0.0))
    parser.add_argument("--steps", type=int, default=10, help="k of the warm 1 + k run")
    parser.add_argument("--dt", type=float, default=1e-4)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--budget", type=float, default=30.0)
    parser.add_argument("--table-distances", type=float, nargs="*", default=())
    parser.add_argument(
        "--timing-only", action="store_true", help="only the step and solve timings"
    )
    args = parser.parse_args(argv)

    positions_path, out_path = os.path.abspath(args.positions), os.path.abspath(args.out)
    os.chdir(args.files)  # jfsd.main loads "files/ResTable*.npy" relative to the cwd
    result = {}
    with contextlib.redirect_stdout(sys.stderr):
        import jax
        import jaxlib
        from jfsd import main as jmain  # sets jax_enable_x64 False on import

        jax.config.update("jax_enable_x64", True)  # main() also does this for open boundaries
        from importlib.metadata import version

        result["versions"] = dict(
            jfsd=version("jfsd"), jax=jax.__version__, jaxlib=jaxlib.__version__
        )
        positions = np.asarray(np.load(positions_path), dtype=np.float64)
        n = positions.shape[0]
        forces = np.tile(np.asarray(args.force, dtype=np.float64), (n, 1))
        result["N"] = n

        cold, velocities = _call_main(jmain, positions, forces, 1, args.dt, 2)
        warm1, velocities_warm = _call_main(jmain, positions, forces, 1, args.dt, 2)
        warmk, _ = _call_main(jmain, positions, forces, 1 + args.steps, args.dt, 2)
        result["step"] = dict(
            cold_one_step_s=cold,
            warm_one_step_s=warm1,
            warm_steps=1 + args.steps,
            warm_many_steps_s=warmk,
            compile_s=cold - warm1,
            step_s=(warmk - warm1) / args.steps,
            velocities=velocities.tolist(),
            repeat_identical=bool(np.array_equal(velocities, velocities_warm)),
        )
        result["solve"] = _solve(positions, forces, True, args.repeat, args.budget)
        if not args.timing_only:
            result["solve_nolub"] = _solve(positions, forces, False, 1, args.budget)
            result["rpy"] = _rpy(positions, forces, args.repeat, args.budget)
            t = time.perf_counter()
            result["dense"] = _dense(positions, forces, True)
            result["dense_nolub"] = _dense(positions, forces, False)
            result["dense_wall_s"] = time.perf_counter() - t
        if args.table_distances:
            result["table_distances"] = list(args.table_distances)
            result["lubrication_fu"] = _lubrication_matrices(args.table_distances)
    with open(out_path, "w") as handle:
        json.dump(result, handle)
    return 0


if __name__ == "__main__":
    sys.exit(main())
