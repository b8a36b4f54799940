"""E2 — fractional particle flux through the 3d-13 bed (docs/experiments.md).

a = 10, b = -2, 0, 2, 4. Starting points (x = -2, y, z) are drawn uniformly over the inlet
(layer-1) triangle, *stratified*: the triangle's right half (y >= 0; the bed and the flow
are symmetric under y -> -y, and so is channel C) is cut into n^2 congruent sub-triangles
with two independent uniform points in each. Every run is stopped where it crosses layer 2
(x = h) and labelled by :func:`jaxsd.channel_3d13`. FPF_C is the stratified
mean of the indicator "left through C", its standard error the stratified estimate
sqrt(sum_h s_h^2 / m) / H (m = 2 points in each of H strata). FCA_C comes from
:func:`jaxsd.scenes.three_d_13_channel_areas`.

The whole sweep (all b and all points) is one vmapped function of (b, y, z), run in chunks
with a progress line (:func:`jaxsd.chunked_vmap`): the bed is built from b inside, so one
compilation serves every geometry.

``quick``: n = 3 (9 strata, 18 runs per b) at model level FT, rtol 1e-5; full: n = 6
(36 strata, 72 runs per b) at FTS, rtol 1e-6. ``n`` (``jaxsd run E2 --strata N``) sets the
strata per edge for either: 2 n^2 runs per b (n = 23: 1058; the cost is linear in the runs,
the compilation is the same).
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from experiments import command_line, pyplot
from jaxsd import (
    CrossPlane,
    Result,
    StokesianDynamics,
    channel_3d13,
    chunked_vmap,
    scenes,
    simulate,
    stratified_mean,
    stratified_triangle_points,
)

A = 10.0
B_VALUES = (-2.0, 0.0, 2.0, 4.0)
CHANNELS = ("30", "150", "C")
T1 = 200.0
SEED = 20240611


def _layer2_mask(a: float) -> np.ndarray:
    """(13, 3) with 1 in the z column of the layer-2 spheres: fixed(b) = fixed(0) + b mask."""
    f0, _ = scenes.three_d_13_bed(a, 0.0)
    f1, _ = scenes.three_d_13_bed(a, 1.0)
    return f1 - f0


def sweep_function(a: float, model, rtol: float):
    """(b, y, z) -> (channel, result, crossing position) of one run from (-2, y, z)."""
    base = scenes.three_d_13(a, 0.0)
    fixed0, mask = jnp.asarray(base.fixed), jnp.asarray(_layer2_mask(a))
    h = a * math.sqrt(2.0 / 3.0)

    def one(b, y, z):
        scene = eqx.tree_at(lambda s: (s.mobile, s.fixed), base,
                            (jnp.stack([-2.0, y, z])[None, :], fixed0 + b * mask))  # fmt: skip
        trajectory = simulate(scene, t1=T1, planar=False, model=model, rtol=rtol,
                              atol=rtol * 1e-2, dense=False,
                              stop=CrossPlane(h, sphere=0))  # fmt: skip
        end = trajectory.position[-1, 0]
        return channel_3d13(end, a, b), trajectory.result, end

    return one


def right_half_triangle(a: float):
    """(y, z) vertices of the y >= 0 half of the inlet triangle: top, bottom middle, right."""
    rho = a / math.sqrt(3.0)
    return (0.0, rho), (0.0, -0.5 * rho), (0.5 * math.sqrt(3.0) * rho, -0.5 * rho)


def run(out: Path, quick: bool = False, *, model=None, n=None, b_values=B_VALUES) -> Path:
    """Run E2; ``model``, ``n`` (strata per edge) and ``b_values`` override the defaults."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    n = (3 if quick else 6) if n is None else n
    if model is None:
        model = StokesianDynamics(level="FT") if quick else StokesianDynamics()
    rtol = 1e-5 if quick else 1e-6
    start, cpu_start = time.perf_counter(), time.process_time()
    rng = np.random.default_rng(SEED)
    points = stratified_triangle_points(right_half_triangle(A), n, 2, rng)  # (H, 2, 2)
    strata = points.shape[0]
    flat = points.reshape(-1, 2)
    bs = np.repeat(np.asarray(b_values, dtype=float), flat.shape[0])
    ys, zs = np.tile(flat[:, 0], len(b_values)), np.tile(flat[:, 1], len(b_values))
    sweep = chunked_vmap(sweep_function(A, model, rtol), chunk=16, description="E2 sweep",
                         progress=True)  # fmt: skip
    channel, result, end = sweep(bs, ys, zs)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu_start
    cases = []
    for k, b in enumerate(b_values):
        sel = slice(k * flat.shape[0], (k + 1) * flat.shape[0])
        in_c = (channel[sel] == 2).astype(float).reshape(strata, 2)
        fpf, stderr = stratified_mean(in_c)
        fca = scenes.three_d_13_channel_areas(A, b)
        counts = {name: int(np.sum(channel[sel] == i)) for i, name in enumerate(CHANNELS)}
        ended = {Result.name(c): int(np.sum(result[sel] == c)) for c in np.unique(result[sel])}
        cases.append({"a": A, "b": b, "fca_C": fca["C"], "fpf_C": fpf, "fpf_C_stderr": stderr,
                      "fpf_minus_fca": fpf - fca["C"], "runs": int(in_c.size),
                      "strata": strata, "channel_counts_half": counts,
                      "result_counts": ended})  # fmt: skip
        print(f"E2 b={b:+.1f}: FPF_C={fpf:.4f} +- {stderr:.4f}  FCA_C={fca['C']:.4f}  "
              f"runs={in_c.size} ends={ended}", flush=True)  # fmt: skip
    summary = {
        "cases": cases,
        "model": repr(model), "rtol": rtol, "quick": quick, "seed": SEED,
        "sampling": f"stratified: y >= 0 half of the inlet triangle in {strata} sub-triangles,"
                    " 2 uniform points each (mirror symmetry y -> -y)",
        "wall_time_s": wall, "runs_total": int(bs.size),
        "cpu_time_s": cpu, "strata_per_edge": n, "runs_per_b": int(flat.shape[0]),
    }  # fmt: skip
    np.savez(out / "e2.npz", b=bs, y=ys, z=zs, channel=channel, result=result, end=end)
    _figure(out / "e2.png", cases, bs, ys, zs, channel, b_values)
    path = out / "summary.json"
    path.write_text(json.dumps(summary, indent=2))
    return path


def _figure(path, cases, bs, ys, zs, channel, b_values) -> None:
    plt = pyplot()
    if plt is None:  # plotting is an optional extra
        return
    fig, axes = plt.subplots(1, 1 + len(b_values), figsize=(4 * (1 + len(b_values)), 4),
                             constrained_layout=True)  # fmt: skip
    ax = axes[0]
    ax.plot([0, 1], [0, 1], "k-", lw=0.8, label="FPF = FCA")
    ax.errorbar([c["fca_C"] for c in cases], [c["fpf_C"] for c in cases],
                yerr=[c["fpf_C_stderr"] for c in cases], fmt="o", mfc="none",
                label="jaxsd (1 s.e.)")  # fmt: skip
    ax.set(xlabel="FCA_C", ylabel="FPF_C", title="3d-13, a = 10")
    ax.legend(fontsize=8)
    rho = A / math.sqrt(3.0)
    tri = np.array([[0, rho], [-0.5 * math.sqrt(3) * rho, -0.5 * rho],
                    [0.5 * math.sqrt(3) * rho, -0.5 * rho], [0, rho]])  # fmt: skip
    colours = np.array(["tab:blue", "tab:orange", "tab:green"])
    for ax, b in zip(axes[1:], b_values, strict=True):
        sel = bs == b
        ax.plot(tri[:, 0], tri[:, 1], "k-", lw=0.8)
        ax.scatter(ys[sel], zs[sel], c=colours[np.asarray(channel[sel])], s=12)
        ax.plot([0], [b], "k+")
        ax.set(aspect="equal", title=f"b = {b}: start (y, z) by channel", xlabel="y",
               ylabel="z")  # fmt: skip
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":  # python experiments/e2.py [--quick] [--out DIR] = jaxsd run E2 ...
    command_line("E2")
