"""The 64-offset 2d-11 sweep of ``bench_harness.py --section sweep`` by ``simulate_batch``
with each ``batch_size`` side by side in one process: None (one vmap of all members) and
groups of a few members one after another (``jax.lax.map``). Run by hand::

    python benchmarks/bench_sweep.py                       # batch sizes none,1,4,16
    python benchmarks/bench_sweep.py --batch-sizes none,1 --offsets 32

2d-11 (a = 4.5, b = -0.45), FTS + lubrication, rtol 1e-6, offsets d in [-2, 2] to the
plane x = 4.5, ``dense=False``, ``planar=True``: the harness's case. Each variant is
compiled and run once, then the variants are timed in turn (interleaved, so that load
drifts hit all alike), best of ``--repeat``; wall and process (CPU) time, the steps the
members took in all and the largest, and the largest difference of the end points from
the vmapped batch.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", default="none,1,4,16")
    parser.add_argument("--offsets", type=int, default=64)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import jaxsd
    from jaxsd import CrossPlane, StokesianDynamics, scenes

    sizes = [None if b == "none" else int(b) for b in args.batch_sizes.split(",")]
    bed = scenes.two_d_11(4.5, -0.45, 0.0)
    start = np.asarray(bed.mobile)[None].repeat(args.offsets, 0)
    start[:, 0, 1] += np.linspace(-2.0, 2.0, args.offsets)

    def run(batch_size):
        trajectory = jaxsd.simulate_batch(
            bed, start, t1=2000.0, model=StokesianDynamics(), stop=CrossPlane(4.5, sphere=0),
            dense=False, planar=True, batch_size=batch_size,
        )  # fmt: skip
        jax.block_until_ready(trajectory.position)
        return trajectory

    rows = {}
    for size in sizes:
        begin = time.perf_counter()
        trajectory = run(size)
        rows[size] = dict(first=time.perf_counter() - begin, wall=np.inf, cpu=np.inf,
                          steps=int(np.sum(trajectory.num_steps)),
                          longest=int(np.max(trajectory.num_steps)),
                          end=np.asarray(trajectory.position[:, -1]))  # fmt: skip
    for _ in range(args.repeat):
        for size in sizes:
            wall, cpu = time.perf_counter(), time.process_time()
            run(size)
            rows[size]["wall"] = min(rows[size]["wall"], time.perf_counter() - wall)
            rows[size]["cpu"] = min(rows[size]["cpu"], time.process_time() - cpu)
    reference = rows[sizes[0]]["end"]
    print(f"{args.offsets} offsets, load average {os.getloadavg()[0]:.2f}\n")
    print("| batch_size | compile + first run | run (wall) | run (CPU) | per trajectory | "
          "steps in all (largest) | end points vs first row |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for size, row in rows.items():
        diff = float(np.max(np.abs(row["end"] - reference)))
        print(f"| {size} | {row['first']:.1f} s | {row['wall']:.2f} s | {row['cpu']:.2f} s | "
              f"{row['wall'] / args.offsets * 1e3:.0f} ms | {row['steps']} "
              f"({row['longest']}) | {diff:.1e} |")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
