"""Test configuration: jaxsd works in float64 in its tests (the library itself never
changes global JAX configuration at import).

XLA's CPU runtime is kept to one intra-op thread per test process: the suite runs on two
xdist workers on two cores, so more threads per worker would only oversubscribe them. (A
deadlock seen in earlier multi-threaded runs was jaxlib 0.10.x's batched-LAPACK bug, excluded
by the pin in pyproject.toml; see benchmarks/repro_lapack_deadlock.py.)
"""

import os

os.environ.setdefault(
    "XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
