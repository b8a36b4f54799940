"""Reproducer for the jaxlib 0.10.x CPU deadlock that made jaxsd pin ``jax!=0.10.*``.

Two independent batched Cholesky solves in one jitted function. XLA's CPU runtime may run the
two LAPACK custom calls at the same time on its intra-op thread pool; in jaxlib 0.10.2 each
splits its batch with ``ParallelBatchMap``, queues the chunks on that same pool and blocks
until they are done. With both pool threads blocked (this machine has two cores) nothing runs
the chunks: the process sits at 0 % CPU with every thread in a futex wait.

    timeout 120 python benchmarks/repro_lapack_deadlock.py

Measured on the 2-core development machine (2026-12-15): jax/jaxlib 0.10.2 hung within the
120 s limit (exit 124); 0.9.2 finished the 3000 calls in 2.5 s. With
``XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"`` 0.10.2
also finished (7.9 s), which is why the earlier test runs only hung now and then.
"""

import time

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_factor, cho_solve

jax.config.update("jax_enable_x64", True)


@jax.jit
def two_batched_solves(A, B, b1, b2):
    x = cho_solve(cho_factor(A), b1[..., None])
    y = cho_solve(cho_factor(B), b2[..., None])
    return x.sum() + y.sum()


def main(calls: int = 3000, batch: int = 64, n: int = 30) -> None:
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    M = jax.random.normal(k[0], (batch, n, n))
    A = M @ M.transpose(0, 2, 1) + n * jnp.eye(n)
    M = jax.random.normal(k[1], (batch, n, n))
    B = M @ M.transpose(0, 2, 1) + n * jnp.eye(n)
    b1 = jax.random.normal(k[2], (batch, n))
    b2 = jax.random.normal(k[3], (batch, n))
    t0 = time.perf_counter()
    for i in range(calls):
        two_batched_solves(A, B, b1 + i, b2).block_until_ready()
    print(f"jax {jax.__version__}: {calls} calls ok in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
