"""How many threads the BLAS/LAPACK libraries of NumPy and SciPy may use.

jaxlib's CPU linear algebra (Cholesky, LU, triangular solves: every constraint solve of
jaxsd) calls the LAPACK of SciPy's OpenBLAS, whose threads are started beside XLA's own
intra-op threads. On a 2-core machine the two pools oversubscribe the cores, and for the
small matrices of a velocity evaluation OpenBLAS's threads spend their time waiting for
each other: measured on the 2-core CPU (benchmarks/README.md, "BLAS threads"), a
Cholesky factor of a 384 x 384 matrix took 240 ms with OpenBLAS's default two threads at
load ~3.6 against 1.7 ms with one, and the 2d-11 trajectory 76 ms against 43 ms. Only large
dense factorisations (a bed's preparation by direct elimination, thousands of unknowns)
gain from BLAS threads (a 4000 x 4000 inverse: 2.2 s with two, 5.1 s with one).

So jaxsd limits those libraries to one thread when it is imported (with threadpoolctl, the
scientific Python stack's tool for it), unless the user chose: any of
``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS`` set in the environment
leaves them alone, and ``JAXSD_BLAS_THREADS=N`` sets N (``0``: leave them alone). Call
:func:`blas_threads` to change it in a running process.
"""

from __future__ import annotations

import os

_USER_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_limits = None


def blas_threads(threads: int | None) -> None:
    """Limit the BLAS/LAPACK thread pools of NumPy and SciPy (which jaxlib's CPU linear
    algebra uses) to ``threads``; None restores what they had before jaxsd's limit."""
    global _limits
    try:
        import threadpoolctl
    except ImportError:  # an optional speed-up; without it the libraries keep their default
        return
    if threads is not None and (isinstance(threads, bool) or int(threads) < 1):
        raise ValueError(f"blas_threads: threads must be a positive int or None; got {threads!r}")
    if _limits is not None:
        _limits.restore_original_limits()
        _limits = None
    if threads is not None:
        import scipy.linalg  # noqa: F401  (loads SciPy's OpenBLAS, the one jaxlib calls)

        _limits = threadpoolctl.threadpool_limits(limits=int(threads), user_api="blas")


def limit_at_import() -> None:
    """The import-time default (module docstring)."""
    setting = os.environ.get("JAXSD_BLAS_THREADS", "").strip()
    if setting:
        if setting != "0":
            blas_threads(int(setting))
        return
    if any(name in os.environ for name in _USER_VARIABLES):
        return
    blas_threads(1)
