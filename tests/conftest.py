"""Test configuration: jaxsd works in float64 in its tests (the library itself never
changes global JAX configuration at import).

XLA's CPU runtime is kept to one intra-op thread per test process: the suite runs on two
xdist workers on two cores, so more threads per worker would only oversubscribe them. (A
deadlock seen in earlier multi-threaded runs was jaxlib 0.10.x's batched-LAPACK bug, excluded
by the pin in pyproject.toml; see benchmarks/repro_lapack_deadlock.py.)

The suite is dominated by XLA compilation, not by running what it compiles, so the tests
compile with LLVM's optimisation off (``--xla_backend_optimization_level=0``: about 3x
faster to compile, 2-3x slower to run; numerics unchanged, XLA's CPU code is not fast-math)
and with jaxsd's own choice of emitters (``--xla_cpu_use_fusion_emitters=false``, see
``jaxsd/_compile.py``). Compiled functions are shared between the two workers, and between
runs, through a persistent compilation cache in ``$JAXSD_TEST_CACHE_DIR`` (default: a
folder under the system's temporary directory); ``JAXSD_TEST_CACHE_DIR=`` (empty) turns it
off.
"""

import os
import tempfile

os.environ.setdefault(
    "XLA_FLAGS",
    "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1 "
    "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false",
)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

_cache = os.environ.get(
    "JAXSD_TEST_CACHE_DIR", os.path.join(tempfile.gettempdir(), "jaxsd-test-xla-cache")
)
if _cache:
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    # The command line (jaxsd run / simulate, in-process or as a subprocess) uses the same
    # cache, so that a CLI test loads what the Python tests compiled (and never writes into
    # the user's own ~/.cache/jaxsd).
    os.environ.setdefault("JAXSD_CACHE_DIR", _cache)
    # Subprocesses that run user code as written (the notebooks, the README's snippets)
    # read JAX's own configuration variables, so they share the cache too.
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", _cache)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")


# The second tier (``pytest -m tier2``, run by .ci/run after the first): checks that each
# took 20 s or more of one core in a measured run of the whole suite (pytest --durations),
# mostly NumPy series and multipole evaluations, notebooks and experiment smoke runs. Named
# here, in one place, by test function (every parameter of it). TIER2_MORE: the same rule
# applied to a second measured run (2026-12-17, after the compile-time work), which found
# the first tier at 12 min on a loaded machine.
TIER2 = {
    "test_twobody_table.py": {"test_shipped_table_matches_generator_off_node_lam"},
    "test_notebooks.py": {"test_notebook_runs"},
    "test_extremes.py": {
        "test_float32_where_it_holds_and_where_it_fails",
        "test_repulsion_force_law_and_its_exact_velocities",
        "test_smallest_offset_waits_longest_and_follows_the_log_law",
    },
    "test_reference.py": {"test_reference_with_series_scalars"},
    "test_readme.py": {"test_readme_python_example_runs"},
    "test_twobody_series.py": {
        "test_reciprocity_lambda_inverse",
        "test_x_c_against_jeffery",
        "test_x_c_contact_values",
        "test_near_contact_forms_differ_by_order_xi",
    },
    "test_e0.py": {"test_e0_quick"},
    "test_constraint.py": {"test_direct_equals_dense_with_motion_forces_and_polydispersity"},
    "test_streamline.py": {
        "test_stagnation_angle_symmetric_and_root",
        "test_end_angle_slope_matches_finite_differences",
    },
    "test_twobody_multipole.py": {
        "test_blends_unequal_spheres",
        "test_evaluate_near_contact_and_blend",
    },
    "test_analysis.py": {"test_two_sphere_waiting_time_sweep", "test_converges_with_rtol"},
    "test_e5.py": {
        "test_relaunch_criterion_no_passer_and_pulled_out",
        "test_push_lead_rule_on_free_translation",
    },
    "test_event_root.py": {"test_grazing_e3_run_that_newton_failed_now_ends_on_its_plane"},
    "test_cli.py": {"test_python_m_jaxsd_simulate"},
    "test_resistance.py": {"test_grad_matches_finite_differences"},
}


TIER2_MORE = {
    "test_twobody_multipole.py": [
        "test_full_path_against_exact_rotation",
        "test_near_model_fit_residuals",
        "test_near_model_against_solve_outside_fit_window",
    ],
    "test_gradients.py": [
        "test_grad_matches_central_differences",
        "test_jacfwd_with_forward_mode_matches_central_differences",
    ],
    "test_streamline.py": ["test_fpf_is_one_half_at_b_zero"],
    "test_bad_input.py": [
        "test_flagged_bad_starts_in_sweeps",
        "test_x64_off_is_not_silent",
        "test_zero_drive_warns_and_gives_zero_velocities",
        "test_flagged_path_through_a_fixed_sphere_continue",
        "test_flagged_path_through_a_fixed_sphere",
        "test_simulate_times_and_tolerances",
    ],
    "test_dynamics.py": [
        "test_stop_conditions_and_result_codes",
        "test_planar_reduction_is_exact_for_in_plane_scenes",
    ],
    "test_constraint.py": [
        "test_head_on_with_the_default_range",
        "test_head_on_is_the_exact_two_sphere_value",
    ],
    "test_twobody_table.py": ["test_shipped_table_matches_generator_at_lam_1"],
    "test_swept_contact.py": ["test_no_hidden_overlap_on_random_scenes"],
    "test_extremes.py": [
        "test_simulate_with_overlap_stop_and_continue",
        "test_a_very_long_wait_hits_max_steps_with_a_code_and_no_nan",
    ],
    "test_e1_e2.py": ["test_e1_smoke_summary", "test_3d13_threefold_symmetry"],
    "test_cli.py": ["test_unwritable_outputs_are_one_line_exit_2_nothing_written"],
}
# TIER2_THIRD: two more measured runs (2026-12-17, fresh cache; loads ~5 and ~4: the first
# tier took 20.7 and 10.2 min of wall time), checks of 17 s or more whose feature keeps a
# cheaper check in the first tier (the generator-derivative check beside the
# finite-difference one, the per-sphere radius path beside the polydisperse tests, the
# tangential exact two-sphere check beside the head-on one, zero-strength repulsion beside
# the repulsion runs, ...).
TIER2_THIRD = {
    "test_twobody_table.py": [
        "test_grad_matches_generator_derivative",
        "test_float32_gives_finite_sensible_values",
        "test_derivative_with_respect_to_lam_is_finite_and_right",
    ],
    "test_constraint.py": [
        "test_uniform_radius_fast_path",
        "test_a_bed_sphere_moved_far_away_leaves_the_smaller_bed",
        "test_head_on_against_the_bispherical_series",
    ],
    "test_resistance.py": ["test_random_scenes_spd_and_invariant"],
    "test_twobody_multipole.py": ["test_published_g3_against_fit"],
    "test_e5.py": ["test_settling_holds_on_the_symmetry_line"],
    "test_dynamics.py": [
        "test_vmap_equals_a_python_loop",
        "test_prescribed_motion_of_a_bed_sphere",
        "test_gluing_forces_trajectory_agrees_and_warm_starts",
        "test_end_points_converge_with_rtol",
    ],
    "test_extremes.py": [
        "test_repulsion_keeps_the_sliding_sphere_clear",
        "test_repulsion_changes_the_waiting_time_a_little",
        "test_repulsion_is_pairwise_differentiable_and_vmappable",
    ],
    "test_analysis.py": ["test_too_many_crossings_is_an_error_not_a_silent_nan"],
    "test_ewald.py": ["test_large_box_tends_to_the_unbounded_mobility"],
    "test_mobility.py": ["test_grad_is_finite_and_matches_finite_differences"],
    "test_sharding.py": ["test_two_host_devices_identical_to_unsharded"],
    "test_swept_contact.py": ["test_moving_bed_sphere_and_curved_path_match_fine_sampling"],
}
# TIER2_FOURTH: the large-bed checks of 2026-12-17 (fresh cache, load ~5: 12-36 s each),
# entries by function or by parameter id; each keeps a cheaper sibling in the first tier
# (the F products, the dense F spectral Ewald check, the unconverged-solve flag). Then, after
# a fresh-clone .ci/run whose first tier took 5 min 33 s (632 tests, load ~3): four more
# checks of 14-19 s each whose feature keeps a first-tier check (the F bed drag; traced
# positions through the scene tests; user models and contacts in velocities).
TIER2_FOURTH = {
    "test_iterative.py": [
        "test_agrees_with_direct_elimination_on_2d_11[FT]",
        "test_sparse_product_equals_dense_periodic[FT]",
        "test_sparse_product_equals_dense_periodic[FTS]",
        "test_sparse_product_equals_dense_unbounded[FT]",
    ],
    "test_farfield.py": ["test_neighbour_list_overflow_flag"],
    "test_periodic.py": ["test_fixed_bed_gluing_forces_are_minus_the_bed_drag[FTS]"],
    "test_ewald.py": ["test_traced_positions_under_jit_and_vmap"],
    "test_types.py": ["test_user_stop_condition_in_simulate"],
    "test_resistance.py": ["test_pairs_argument_and_diagnostics"],
}
# TIER2_FIFTH: a quiet fresh-cache run of 2026-12-18 (687 passed in 5 min 7 s, load ~2.8):
# four standalone checks of 10-15 s each, whose feature keeps a first-tier check (the sweep
# fixture's runs; the box-modulo positions; the table's C1 switches; the unconverged flag).
TIER2_FIFTH = {
    "test_dynamics.py": ["test_batch_in_groups_equals_the_vmapped_batch"],
    "test_periodic.py": ["test_a_mobile_sphere_crosses_several_cells_on_a_continuous_path"],
    "test_twobody_table.py": ["test_vmap_jit_and_broadcasting_agree"],
    "test_iterative.py": ["test_warm_start_from_the_previous_solution"],
}
for _file, _names in (
    *TIER2_MORE.items(), *TIER2_THIRD.items(), *TIER2_FOURTH.items(), *TIER2_FIFTH.items()
):  # fmt: skip
    TIER2.setdefault(_file, set()).update(_names)


# By hand only (``pytest -m slow``; not in .ci/run): the paper-scale accuracy checks of the
# two-sphere generator (NumPy series and multipole solves of 1-5 min each at load 4-6 on
# 2 cores, measured 2026-12-17), run when the generator or the shipped table changes. Each
# keeps a cheaper sibling in a tier (the table at lam = 1; the blend checks of
# test_blends_unequal_spheres). Entries: a test function, or one parameter set of it. (The
# X^C checks against Jeffery's exact solution at lam = 0.1 and 10 were here until the
# generator learnt to solve only the systems a scalar needs: 80-140 s -> 2-8 s each.)
SLOW = {
    "test_twobody_table.py": ["test_shipped_table_matches_generator_off_node_lam"],
    "test_twobody_multipole.py": ["test_evaluate_near_contact_and_blend"],
    # 2026-12-18, for the whole .ci/run's budget (23 min here, ~17 min on CI): the series
    # generator's reciprocity at lam = 0.1 (9-18 s each; lam = 0.4 stays in the second
    # tier) and the reference implementation fed the generator's series scalars instead of
    # the table (18-24 s; the table-fed reference checks stay in the first tier).
    "test_twobody_series.py": [
        f"test_reciprocity_lambda_inverse[0.1-{name}]"
        for name in ("X12A", "Y12A", "X12C", "Y12C", "X12M", "Y12M", "Z12M")
    ],
    "test_reference.py": ["test_reference_with_series_scalars"],
}


def pytest_collection_modifyitems(config, items):
    import pytest

    seen: dict[str, set] = {}
    for item in items:
        name = getattr(item, "originalname", item.name)
        seen.setdefault(item.path.name, set()).update({name, item.name})
        slow = SLOW.get(item.path.name, ())
        if name in slow or item.name in slow:
            item.add_marker(pytest.mark.slow)
        elif name in TIER2.get(item.path.name, ()) or item.name in TIER2.get(item.path.name, ()):
            item.add_marker(pytest.mark.tier2)
    # A renamed or removed test must not drop silently out of both tiers' bookkeeping.
    stale = sorted(f"{file}::{name}" for file, names in seen.items()
                   for name in (*TIER2.get(file, ()), *SLOW.get(file, ()))
                   if name not in names)  # fmt: skip
    selected = config.getoption("keyword") or any("::" in arg for arg in config.args)
    if stale and not selected:
        raise pytest.UsageError(f"tests/conftest.py TIER2 names tests that do not exist: {stale}")
