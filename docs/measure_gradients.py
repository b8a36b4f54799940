"""The measurements of docs/gradients.md (run by hand; minutes on 2 CPU cores).

    python docs/measure_gradients.py adjoints rca|direct|forward [t1]
        first-call (compile + run) and second-call times of a run, its jax.grad and its
        jax.jacfwd with one diffrax adjoint (one process per adjoint).
    D=0.3 python docs/measure_gradients.py fd LEVEL T1 RTOLS
        jax.grad and jax.jacfwd (ForwardMode) of the end y against central differences,
        e.g. ``D=0.3 python docs/measure_gradients.py fd FTS 60 1e-6,1e-8,1e-10``.

Scene: 2d-11, a = 4.5, b = 0, the mobile sphere from (-2, y_c + D, 0); planar runs.
"""

import os
import sys
import time

os.environ.setdefault(
    "XLA_FLAGS",
    "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1 "
    "--xla_cpu_use_fusion_emitters=false",
)

import diffrax  # noqa: E402
import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jaxsd  # noqa: E402

ADJOINTS = dict(rca=diffrax.RecursiveCheckpointAdjoint(), direct=diffrax.DirectAdjoint(),
                forward=diffrax.ForwardMode())  # fmt: skip


def adjoints(which: str, t1: float = 60.0) -> None:
    adjoint = ADJOINTS[which]
    base = jaxsd.scenes.two_d_11(4.5, 0.0, 0.0)

    def end_y(d):
        scene = eqx.tree_at(lambda s: s.mobile, base, base.mobile.at[0, 1].add(d))
        return jaxsd.simulate(scene, t1=t1, planar=True, adjoint=adjoint).position[-1, 0, 1]

    for mode, f in dict(primal=jax.jit(end_y), grad=jax.jit(jax.grad(end_y)),
                        jacfwd=jax.jit(jax.jacfwd(end_y))).items():  # fmt: skip
        try:
            start = time.perf_counter()
            jax.block_until_ready(f(0.3))
            first = time.perf_counter() - start
            start = time.perf_counter()
            out = jax.block_until_ready(f(0.3))
            second = time.perf_counter() - start
            print(f"{which:8s} {mode:8s} first {first:7.2f} s  second {second * 1e3:8.1f} ms  "
                  f"value {float(out):.12g}", flush=True)  # fmt: skip
        except Exception as err:  # noqa: BLE001 - report and go on
            print(f"{which:8s} {mode:8s} FAILS: {type(err).__name__}: {str(err)[:150]}")


def finite_differences(level: str, t1: float, rtols) -> None:
    model = jaxsd.StokesianDynamics(level=level)
    d0 = float(os.environ.get("D", "0.3"))

    def run(d, rtol, adjoint=None):
        return jaxsd.simulate(jaxsd.scenes.two_d_11(4.5, 0.0, d), t1=t1, planar=True,
                              rtol=rtol, atol=rtol * 1e-2, model=model, dense=False,
                              adjoint=adjoint)  # fmt: skip

    def end_y(d, rtol):
        return run(d, rtol).position[-1, 0, 1]

    def end_y_forward(d, rtol):
        return run(d, rtol, diffrax.ForwardMode()).position[-1, 0, 1]

    primal, grad = jax.jit(end_y), jax.jit(jax.grad(end_y))
    forward = jax.jit(jax.jacfwd(end_y_forward))
    start = time.perf_counter()
    tr = jax.jit(run)(d0, 1e-10)
    print(f"run compile+run {time.perf_counter() - start:.1f}s  steps "
          f"{int(tr.num_accepted_steps)} min_gap {float(tr.min_gap):.3g} below_cutoff "
          f"{float(tr.time_below_cutoff):.3g}")  # fmt: skip
    for rtol in rtols:
        start = time.perf_counter()
        g = float(grad(d0, rtol))
        t_grad = time.perf_counter() - start
        start = time.perf_counter()
        j = float(forward(d0, rtol))
        t_fwd = time.perf_counter() - start
        print(f"rtol {rtol:g}: jax.grad {g:.10f} ({t_grad:.1f}s)  jacfwd {j:.10f} ({t_fwd:.1f}s)"
              f"  |grad-jacfwd|/|grad| {abs(g - j) / abs(g):.2e}")  # fmt: skip
        for h in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
            fd = float((primal(d0 + h, rtol) - primal(d0 - h, rtol)) / (2 * h))
            print(f"    h {h:g}: central difference {fd:.10f}  rel. diff from jax.grad "
                  f"{abs(fd - g) / abs(g):.2e}")  # fmt: skip
        near = d0 + np.arange(-2, 3) * 1e-3
        fds = [float((primal(d + 1e-4, rtol) - primal(d - 1e-4, rtol)) / 2e-4) for d in near]
        gs = np.array([float(grad(d, rtol)) for d in near])
        print(f"    d = D + (-2..2)e-3, h 1e-4: (fd - grad)/grad = "
              f"{np.round((np.array(fds) - gs) / gs, 6).tolist()}")  # fmt: skip


if __name__ == "__main__":
    if sys.argv[1] == "adjoints":
        adjoints(sys.argv[2], *(float(v) for v in sys.argv[3:4]))
    else:
        finite_differences(sys.argv[2], float(sys.argv[3]),
                           [float(v) for v in sys.argv[4].split(",")])  # fmt: skip
