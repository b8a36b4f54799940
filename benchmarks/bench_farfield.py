"""Matrix-free far field (issue 17): time per product M x against N.

Run by hand (not a test), x64 on, under ``nice`` on a shared machine:

    nice -n 10 python benchmarks/bench_farfield.py [--sizes 100 300 1000 3000 10000]
        [--levels F FT FTS] [--tolerances 1e-4 1e-8] [--dense-max 1000] [--out FILE]
        [--baseline FOLDER]

``--baseline`` times another version's operator beside the current one, interleaved, on
the same scene and vector (the speed-up is a ratio of two times taken together, robust
to the load of a shared machine); e.g. for the last commit:
``mkdir -p /tmp/base && git show HEAD:jaxsd/_spectral_ewald.py > /tmp/base/_spectral_ewald.py
&& git show HEAD:jaxsd/_operator.py > /tmp/base/_operator.py``. Each invocation appends
one run to the JSON file's ``runs``.

Scene: N spheres of radius 1 in a periodic cube at volume fraction phi = 0.3, by random
sequential addition on a cell grid (fast at every N; ``jaxsd.scenes.random_packing``
adds Monte Carlo sweeps, too slow at 10^4 and beyond). Per (N, level, tolerance): the
spectral Ewald operator's parameters, its build time (neighbour list; first call, with
compilation, and again), the first product (compilation + run), and the best of
``--repeats`` products after it; the dense ``periodic_grand_mobility`` (tolerance 1e-10)
where it fits: its build and one matrix-vector product, and the relative difference of
the two products. Prints a markdown table and the log-log slope of the time per product
between the two largest N, and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxsd._ewald import periodic_grand_mobility  # noqa: E402
from jaxsd._farfield import farfield_operator  # noqa: E402
from jaxsd._mobility import level_size  # noqa: E402


def random_sequential(n, phi, seed=0, radius=1.0):
    """n non-overlapping spheres in a periodic cube at volume fraction phi (RSA, grid)."""
    side = (n * 4.0 * math.pi * radius**3 / 3.0 / phi) ** (1.0 / 3.0)
    cells = max(1, int(side // (2.0 * radius)))
    width = side / cells
    grid: dict = {}
    rng = np.random.default_rng(seed)
    placed = []
    tries = 0
    while len(placed) < n:
        tries += 1
        if tries > 10000 * n:
            raise RuntimeError("random sequential addition stalled")
        p = rng.uniform(0.0, side, 3)
        c = tuple((p // width).astype(int) % cells)
        ok = True
        for o in np.ndindex(3, 3, 3):
            key = tuple((np.array(c) + np.array(o) - 1) % cells)
            for q in grid.get(key, ()):
                d = p - q
                d -= side * np.round(d / side)
                if d @ d < (2.0 * radius) ** 2:
                    ok = False
                    break
            if not ok:
                break
        if ok:
            grid.setdefault(c, []).append(p)
            placed.append(p)
    return np.array(placed), (side, side, side)


def best_of(fn, repeats):
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - start)
    return best


def load_baseline(folder):
    """The spectral Ewald module of another version (``folder``/_spectral_ewald.py, with
    its ``_operator.py`` for the pair product it calls), loaded beside the current one:
    the side-by-side columns (e.g. ``git show HEAD:jaxsd/_spectral_ewald.py``)."""
    import importlib.util
    import sys

    modules = {}
    for name in ("_operator", "_spectral_ewald"):
        spec = importlib.util.spec_from_file_location(
            f"jaxsd._baseline{name}", os.path.join(folder, f"{name}.py")
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        modules[name] = module
    if hasattr(modules["_operator"], "rotated_product"):  # versions before 2026-12-18
        modules["_spectral_ewald"].rotated_product = modules["_operator"].rotated_product
    return modules["_spectral_ewald"]


def run_one(position, box, level, tolerance, repeats, dense_max, baseline=None):
    n = position.shape[0]
    rng = np.random.default_rng(1)
    x = rng.normal(size=n * level_size(level))
    start = time.perf_counter()
    op = farfield_operator(position, 1.0, box, level, tolerance=tolerance)
    first_build = time.perf_counter() - start
    build = best_of(lambda: farfield_operator(position, 1.0, box, level,
                                              tolerance=tolerance).neighbours.index, 1)  # fmt: skip
    start = time.perf_counter()
    y = jax.block_until_ready(op(x))
    first = time.perf_counter() - start
    product = best_of(lambda: op(x), repeats)
    if baseline is not None:  # interleaved with the current operator (load drifts)
        base = baseline.spectral_ewald_operator(position, 1.0, box, level, tolerance=tolerance)
        jax.block_until_ready(base(x))
        times = [np.inf, np.inf]
        for _ in range(repeats):
            times[0] = min(times[0], best_of(lambda: base(x), 1))
            times[1] = min(times[1], best_of(lambda: op(x), 1))
        product = min(product, times[1])
        y_base = np.asarray(base(x))
    p = op.params
    row = dict(
        n=n, level=level, tolerance=tolerance, grid=list(p.grid), support=p.support,
        alpha=p.alpha, real_cutoff=p.real_cutoff, neighbours=int(op.neighbours.index.shape[1]),
        first_build_s=first_build, build_s=build, first_product_s=first, product_s=product,
    )  # fmt: skip
    if baseline is not None:
        row.update(baseline_product_s=times[0], speedup=times[0] / product,
                   baseline_grid=list(base.params.grid), baseline_support=base.params.support,
                   baseline_real_cutoff=base.params.real_cutoff,
                   baseline_difference=float(np.linalg.norm(np.asarray(y) - y_base)
                                             / np.linalg.norm(y_base)))  # fmt: skip
    if n * level_size(level) <= dense_max * 3:
        start = time.perf_counter()
        matrix = jax.block_until_ready(periodic_grand_mobility(position, 1.0, box, level))
        row["dense_build_s"] = time.perf_counter() - start
        row["dense_product_s"] = best_of(lambda: matrix @ x, repeats)
        reference = np.asarray(matrix @ x)
        row["relative_error"] = float(
            np.linalg.norm(np.asarray(y) - reference) / np.linalg.norm(reference)
        )
        del matrix
    return row


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 300, 1000, 3000, 10000])
    parser.add_argument("--levels", nargs="+", default=["F", "FT", "FTS"])
    parser.add_argument("--tolerances", type=float, nargs="+", default=[1e-4, 1e-8])
    parser.add_argument("--phi", type=float, default=0.3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--dense-max", type=int, default=1000,
                        help="dense reference up to this many F-equivalent rows / 3")  # fmt: skip
    parser.add_argument("--out", default="benchmarks/farfield.json")
    parser.add_argument("--baseline", default=None,
                        help="folder with another version's _spectral_ewald.py and "
                        "_operator.py: time it beside the current one")  # fmt: skip
    args = parser.parse_args()
    baseline = load_baseline(args.baseline) if args.baseline else None
    meta = dict(
        date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        machine=f"{platform.machine()} {os.cpu_count()} cores, {platform.processor()}",
        jax=jax.__version__,
        load_before=os.getloadavg(),
    )
    rows = []
    print("| N | level | tol | grid | P | nbrs | build (s) | first (s) | product (s) "
          "| dense build (s) | dense M x (s) | rel. diff |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for n in args.sizes:
        position, box = random_sequential(n, args.phi)
        for level in args.levels:
            for tol in args.tolerances:
                row = run_one(position, box, level, tol, args.repeats, args.dense_max, baseline)
                rows.append(row)
                if baseline is not None:
                    print(f"  baseline {row['baseline_product_s']:.3g} s "
                          f"({'x'.join(map(str, row['baseline_grid']))}, "
                          f"P = {row['baseline_support']}, r_c = {row['baseline_real_cutoff']:g})"
                          f", speed-up {row['speedup']:.2f}, rel. diff "
                          f"{row['baseline_difference']:.1e}", flush=True)  # fmt: skip
                dense = (f"{row['dense_build_s']:.3g} | {row['dense_product_s']:.3g} | "
                         f"{row['relative_error']:.1e}") if "dense_build_s" in row \
                    else "- | - | -"  # fmt: skip
                print(f"| {n} | {level} | {tol:g} | {'x'.join(map(str, row['grid']))} | "
                      f"{row['support']} | {row['neighbours']} | {row['build_s']:.3g} | "
                      f"{row['first_product_s']:.3g} | {row['product_s']:.3g} | {dense} |",
                      flush=True)  # fmt: skip
    meta["load_after"] = os.getloadavg()
    print("\nlog-log slope of the time per product between the two largest N:")
    for level in args.levels:
        for tol in args.tolerances:
            sel = sorted((r["n"], r["product_s"]) for r in rows
                         if r["level"] == level and r["tolerance"] == tol)  # fmt: skip
            if len(sel) >= 2:
                (n0, t0), (n1, t1) = sel[-2], sel[-1]
                print(f"  {level} {tol:g}: {math.log(t1 / t0) / math.log(n1 / n0):.2f} "
                      f"(N = {n0} -> {n1})")  # fmt: skip
    print(json.dumps(meta))
    meta["argv"] = " ".join(os.sys.argv[1:])
    runs = []
    if os.path.exists(args.out):  # earlier runs are kept: {"runs": [{meta, rows}, ...]}
        with open(args.out) as f:
            runs = json.load(f).get("runs", [])
    runs.append({"meta": meta, "rows": rows})
    with open(args.out, "w") as f:
        json.dump({"runs": runs}, f, indent=1)


if __name__ == "__main__":
    main()
