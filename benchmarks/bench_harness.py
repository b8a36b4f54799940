"""Benchmark harness: cost per velocity evaluation, per trajectory, per 64-offset sweep and
compile time, for the reference scenes, model levels, constraint methods and precisions,
with the NumPy reference in the same run (SPEC section 7). Run by hand, never as a test::

    nice -n 10 python benchmarks/bench_harness.py                  # all sections, ~15 min
    nice -n 10 python benchmarks/bench_harness.py --section eval --precision float32
    nice -n 10 python benchmarks/bench_harness.py --section shared  # ../shared/bench scenes

Sections:

* ``eval``: one velocity evaluation (``constraint.solve`` jitted, the bed's ``prepare``
  outside it, as in a trajectory step), best of several, for two spheres, 2d-11, 3d-13 and
  random beds of 50, 100, 400 fixed spheres with one mobile (``bench_constraint.random_bed``),
  every model level, DirectElimination and GluingForces (warm-started, as in a step), and the
  NumPy reference (dense R of all spheres, its mobile rows solved; pairs within the
  lubrication range listed beforehand) on the same scene.
* ``trajectory``: one trajectory per scene (2d-11: a = 4.5, b = -0.45, d = 0.3 to the plane
  x = a; two spheres: d = 0.1 to x = 2; 3d-13: a = 10, b = 0, (y, z) = (1, 1) to layer 2),
  compile time and run time after compilation, steps.
* ``beds``: one FTS + lub trajectory through each random bed (50, 100, 400 fixed spheres),
  from upstream of the bed to two radii past it; DirectElimination.
* ``sweep``: 64 offsets as one ``simulate_batch`` call (two spheres, d in [0.01, 1];
  2d-11, d in [-2, 2]), compile and run.
* ``shared``: the scenes of ``../shared/bench`` (N = 12, 16, 64, 256, all spheres mobile,
  radius 1) at FTS with lubrication, beside the published Pecnut / JFSD numbers.

``--precision float32`` runs with x64 off. Output: markdown tables
on stdout and ``benchmarks/harness_<precision>.json``; ``--plot`` draws
``benchmarks/figures/cost_vs_bed.png`` and ``--report`` prints the eval table (float64 and
float32 side by side) from the json files present.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared" / "bench"
if not SHARED.exists():
    SHARED = Path("/work/shared/bench")


def _setup(precision):
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    return jax


def best_time(fn, *args, repeat=5, budget=20.0):
    """Compile (first call) and best run time of fn(*args); repeats stop after ``budget`` s."""
    import jax

    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    times, spent = [], 0.0
    for _ in range(repeat):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
        spent += times[-1]
        if spent > budget:
            break
    return first, min(times)


def models():
    from jaxsd import RotnePragerYamakawa, StokesDrag, StokesianDynamics

    return {
        "StokesDrag": StokesDrag(),
        "F (RPY)": RotnePragerYamakawa(),
        "F + lub": StokesianDynamics(level="F"),
        "FT": StokesianDynamics(level="FT", lubrication=False),
        "FT + lub": StokesianDynamics(level="FT"),
        "FTS": StokesianDynamics(level="FTS", lubrication=False),
        "FTS + lub": StokesianDynamics(level="FTS"),
    }


def _random_bed(m: int):
    """``bench_constraint.random_bed(m)`` in the current precision (that module's import
    switches x64 on; it is restored here)."""
    import jax

    sys.path.insert(0, str(HERE))
    x64 = jax.config.jax_enable_x64
    from bench_constraint import random_bed

    jax.config.update("jax_enable_x64", x64)
    return random_bed(m)


def scenes_for_eval():
    from jaxsd import scenes

    return {
        "two spheres": scenes.single_sphere(d=0.5, x0=-2.5),
        "2d-11": scenes.two_d_11(4.5, -0.45, 0.3),
        "3d-13": scenes.three_d_13(10.0, 0.0, 1.0, 1.0),
        "random 50": _random_bed(50),
        "random 100": _random_bed(100),
        "random 400": _random_bed(400),
    }


def reference_velocity(scene, model):
    """NumPy reference: dense R_FU of all spheres (mobile first), mobile rows solved for
    force- and torque-free mobile spheres with the bed still; (time, velocity (n, 3))."""
    import numpy as np

    from jaxsd import reference

    t = time.perf_counter()
    mobile, fixed = np.asarray(scene.mobile, float), np.asarray(scene.fixed, float)
    position = np.concatenate([mobile, fixed])
    n, total = len(mobile), len(position)
    pairs = None
    if model.lubrication:
        i, j = np.triu_indices(total, 1)
        s = np.linalg.norm(position[i] - position[j], axis=1) / 1.0
        keep = s < model.lubrication_range
        pairs = list(zip(i[keep].tolist(), j[keep].tolist(), strict=True))
    r = reference.resistance_matrix(position, 1.0, model=model, pairs=pairs)
    flow = np.asarray(scene.flow, float)
    v_f = np.concatenate([np.tile(-flow, (total - n, 1)), np.zeros((total - n, 3))], 1).reshape(-1)
    m = 6 * n
    u = np.linalg.solve(r[:m, :m], -r[:m, m:] @ v_f).reshape(n, 6)[:, :3] + flow
    return time.perf_counter() - t, u


def section_eval(precision, out, sizes_limit=None):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxsd import DirectElimination, GluingForces

    print(f"\n## Per velocity evaluation ({precision}), one mobile sphere\n")
    print(
        "| scene | model | direct: compile | direct: eval | gluing (warm): eval (its) | "
        "NumPy reference: eval | reference / direct | max abs(U_jax - U_ref) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for scene_name, scene in scenes_for_eval().items():
        m = scene.n_fixed
        assert scene.fixed.dtype == np.dtype(precision), (scene_name, scene.fixed.dtype)
        for model_name, model in models().items():
            if m >= 400 and model_name not in ("F (RPY)", "FT + lub", "FTS + lub"):
                continue
            direct = DirectElimination()
            cache = jax.jit(lambda s, direct=direct, model=model: direct.prepare(s, model))(scene)
            solve = jax.jit(
                lambda s, c, x, direct=direct, model=model: direct.solve(c, s, x, 0.0, model).motion
            )
            compile_s, eval_s = best_time(solve, scene, cache, scene.mobile)
            u_jax = np.asarray(solve(scene, cache, scene.mobile))[:, :3] + np.asarray(scene.flow)
            row = dict(
                scene=scene_name,
                fixed=m,
                model=model_name,
                precision=precision,
                direct_compile_s=compile_s,
                direct_eval_s=eval_s,
            )
            if m <= 100:
                gluing = GluingForces()

                def solve_g(s, x, guess, gluing=gluing, model=model):
                    r = gluing.solve(None, s, x, 0.0, model, guess)
                    return r.motion, r.gluing, r.iterations

                solve_g = jax.jit(solve_g)
                moved = scene.mobile + jnp.array([0.05, 0.0, 0.0])
                guess = solve_g(scene, moved, None)[1]
                _, g_s = best_time(solve_g, scene, scene.mobile, guess, repeat=3)
                row.update(
                    gluing_eval_s=g_s, gluing_iterations=int(solve_g(scene, scene.mobile, guess)[2])
                )
            if m <= 100 or model_name != "FTS + lub":
                ref_s, u_ref = reference_velocity(scene, model)
                row.update(reference_eval_s=ref_s, max_diff=float(np.max(np.abs(u_jax - u_ref))))
            rows.append(row)
            g = (
                f"{row['gluing_eval_s'] * 1e3:.2f} ms ({row['gluing_iterations']})"
                if "gluing_eval_s" in row
                else "-"
            )
            ref = (
                f"{row['reference_eval_s'] * 1e3:.1f} ms | "
                f"{row['reference_eval_s'] / eval_s:.0f}x | {row['max_diff']:.1e}"
                if "reference_eval_s" in row
                else "- | - | -"
            )
            print(
                f"| {scene_name} ({m} fixed) | {model_name} | {compile_s:.1f} s | "
                f"{eval_s * 1e3:.3f} ms | {g} | {ref} |",
                flush=True,
            )
    out["eval"] = rows


def section_trajectory(precision, out):
    import jax

    import jaxsd
    from jaxsd import CrossPlane, StokesianDynamics, scenes

    print(f"\n## One trajectory ({precision}, DirectElimination, rtol 1e-6, atol 1e-8)\n")
    print("| scene | model | compile + first run | run | steps (rejected) | result |")
    print("|---|---|---|---|---|---|")
    cases = {
        "two spheres, d = 0.1": (scenes.single_sphere(d=0.1), CrossPlane(2.0, sphere=0)),
        "2d-11, d = 0.3": (scenes.two_d_11(4.5, -0.45, 0.3), CrossPlane(4.5, sphere=0)),
        "3d-13, (y, z) = (1, 1)": (
            scenes.three_d_13(10.0, 0.0, 1.0, 1.0),
            CrossPlane(10.0 * math.sqrt(2 / 3), sphere=0),
        ),
    }
    rows = []
    for name, (scene, stop) in cases.items():
        for model_name in ("F + lub", "FT + lub", "FTS + lub"):
            model = StokesianDynamics(level=model_name.split()[0])

            def run(s, model=model, stop=stop):
                return jaxsd.simulate(s, t1=2000.0, model=model, stop=stop, dense=False)

            first, best = best_time(lambda s: run(s).position, scene, repeat=3)
            tr = run(scene)
            jax.block_until_ready(tr.position)
            rows.append(
                dict(
                    scene=name,
                    model=model_name,
                    precision=precision,
                    first_s=first,
                    run_s=best,
                    steps=int(tr.num_steps),
                    rejected=int(tr.num_rejected_steps),
                    result=jaxsd.Result.name(int(tr.result)),
                )
            )
            print(
                f"| {name} | {model_name} | {first:.1f} s | {best * 1e3:.0f} ms | "
                f"{int(tr.num_steps)} ({int(tr.num_rejected_steps)}) | "
                f"{rows[-1]['result']} |",
                flush=True,
            )
    out["trajectory"] = rows


def section_beds(precision, out):
    """One trajectory through each random bed (50, 100, 400 fixed spheres), FTS + lub."""
    import numpy as np

    import jaxsd
    from jaxsd import CrossPlane, DirectElimination, Scene

    print(f"\n## One trajectory through a random bed ({precision}, FTS + lub, rtol 1e-6)\n")
    print("| bed | constraint | compile + first run | run | steps (rejected) | result | t_end |")
    print("|---|---|---|---|---|---|---|")
    rows = []
    for m in (50, 100, 400):
        fixed = np.asarray(_random_bed(m).fixed)
        side = float(fixed.max())
        # Start upstream of the bed, level with its centre (slightly off any symmetry line),
        # and stop two radii past its far face.
        start = [[-2.0, 0.5 * side + 0.1, 0.5 * side - 0.1]]
        scene = Scene(mobile=start, fixed=fixed)
        stop = CrossPlane(side + 2.0, sphere=0)
        # GluingForces is left out: on the 50-sphere bed its run (which slides at contact for
        # most of t_end ~ 1300) had not finished after 9 min (2026-12-15); its per-evaluation
        # cost against DirectElimination is in the eval section.
        constraints = {"direct": DirectElimination()}
        for c_name, constraint in constraints.items():

            def run(s, constraint=constraint, stop=stop):
                return jaxsd.simulate(s, t1=2000.0, stop=stop, constraint=constraint,
                                      on_overlap="continue", dense=False)  # fmt: skip

            first, best = best_time(lambda s: run(s).position, scene, repeat=2)
            tr = run(scene)
            row = dict(fixed=m, constraint=c_name, precision=precision, first_s=first,
                       run_s=best, steps=int(tr.num_steps),
                       rejected=int(tr.num_rejected_steps),
                       result=jaxsd.Result.name(int(tr.result)), t_end=float(tr.t_end))  # fmt: skip
            rows.append(row)
            print(f"| random {m} | {c_name} | {first:.1f} s | {best:.2f} s | {row['steps']} "
                  f"({row['rejected']}) | {row['result']} | {row['t_end']:.1f} |",
                  flush=True)  # fmt: skip
    out["beds"] = rows


def section_sweep(precision, out):
    import jax
    import numpy as np

    import jaxsd
    from jaxsd import CrossPlane, StokesianDynamics, scenes

    print(f"\n## 64-offset sweep ({precision}, one simulate_batch call, FTS + lub, rtol 1e-6)\n")
    print("| scene | compile + first run | run | run per trajectory | max steps |")
    print("|---|---|---|---|---|")
    rows = []
    two = scenes.single_sphere(d=0.0)
    offsets = np.geomspace(0.01, 1.0, 64)
    bed = scenes.two_d_11(4.5, -0.45, 0.0)
    cases = {
        "two spheres, d in [0.01, 1]": (two, offsets, CrossPlane(2.0, sphere=0)),
        "2d-11, d in [-2, 2]": (bed, np.linspace(-2.0, 2.0, 64), CrossPlane(4.5, sphere=0)),
    }
    model = StokesianDynamics()
    for name, (scene, ds, stop) in cases.items():
        start = np.asarray(scene.mobile)[None].repeat(len(ds), 0)
        start[:, 0, 1] += ds

        def run(x, scene=scene, stop=stop):
            return jaxsd.simulate_batch(
                scene, x, t1=2000.0, model=model, stop=stop, dense=False, planar=True
            )

        first, best = best_time(lambda x: run(x).position, start, repeat=2)
        tr = run(start)
        jax.block_until_ready(tr.position)
        rows.append(
            dict(
                scene=name,
                precision=precision,
                first_s=first,
                run_s=best,
                max_steps=int(np.max(tr.num_steps)),
            )
        )
        print(
            f"| {name} | {first:.1f} s | {best:.2f} s | {best / 64 * 1e3:.0f} ms | "
            f"{rows[-1]['max_steps']} |",
            flush=True,
        )
    out["sweep"] = rows


def section_shared(precision, out):
    import jax
    import numpy as np

    from jaxsd import DirectElimination, Scene, StokesianDynamics

    print(f"\n## Shared benchmark scenes ({precision}): all spheres mobile, FTS + lub\n")
    print("| N | jaxsd compile | jaxsd eval | Pecnut (published) | JFSD (published) |")
    print("|---|---|---|---|---|")
    published = {
        12: ("11 ms", "10 ms"),
        16: ("-", "-"),
        64: ("0.39 s", "37 ms"),
        256: ("10.7-19.5 s", "0.57 s"),
    }
    rows = []
    model = StokesianDynamics()
    direct = DirectElimination()
    for n in (12, 16, 64, 256):
        position = np.load(SHARED / f"positions_N{n}.npy")
        scene = Scene(mobile=position)
        cache = direct.prepare(scene, model)
        solve = jax.jit(lambda s, x, c: direct.solve(c, s, x, 0.0, model).motion)
        compile_s, eval_s = best_time(solve, scene, scene.mobile, cache, repeat=5, budget=30.0)
        rows.append(dict(N=n, precision=precision, compile_s=compile_s, eval_s=eval_s))
        p, j = published[n]
        print(f"| {n} | {compile_s:.1f} s | {eval_s * 1e3:.1f} ms | {p} | {j} |", flush=True)
    out["shared"] = rows


def report(paths) -> str:
    """One markdown table of the ``eval`` rows of every json present: float64 and float32
    side by side (each precision's numbers come from its own run; see their dates)."""
    runs = {json.loads(p.read_text())["precision"]: json.loads(p.read_text()) for p in paths}
    f64, f32 = runs.get("float64", {}), runs.get("float32", {})
    key = lambda r: (r["scene"], r["model"])  # noqa: E731
    single = {key(r): r for r in f32.get("eval", [])}
    ms = lambda v: "-" if v is None else f"{v * 1e3:.3g} ms"  # noqa: E731
    lines = [
        f"float64 run {f64.get('eval_run', f64).get('date', '-')} (load {_load(f64)}); "
        f"float32 run {f32.get('eval_run', f32).get('date', '-')} (load {_load(f32)})",
        "",
        "| scene | model | direct compile | direct eval f64 | f32 | f64/f32 | gluing eval (its) "
        "| NumPy reference | reference / direct | max abs(U - U_ref) f64 / f32 |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in f64.get("eval", []):
        q = single.get(key(r), {})
        ratio = (f"{r['direct_eval_s'] / q['direct_eval_s']:.1f}"
                 if "direct_eval_s" in q else "-")  # fmt: skip
        gluing = (f"{ms(r['gluing_eval_s'])} ({r['gluing_iterations']})"
                  if "gluing_eval_s" in r else "-")  # fmt: skip
        ref = r.get("reference_eval_s")
        speedup = "-" if ref is None else f"{ref / r['direct_eval_s']:.0f}x"
        diffs = f"{r['max_diff']:.1e} / {q['max_diff']:.1e}" if "max_diff" in q else "-"
        lines.append(
            f"| {r['scene']} | {r['model']} | {r['direct_compile_s']:.1f} s | "
            f"{ms(r['direct_eval_s'])} | {ms(q.get('direct_eval_s'))} | {ratio} | {gluing} | "
            f"{ms(ref)} | {speedup} | "
            f"{diffs} |"
        )
    return "\n".join(lines)


def _load(run) -> str:
    run = run.get("eval_run", run)
    a, b = run.get("load_start"), run.get("load_end")
    return "-" if a is None else f"{a[0]:.1f}-{b[0]:.1f}" if b else f"{a[0]:.1f}"


def plot(paths, target):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    for path in paths:
        data = json.loads(path.read_text())
        rows = [
            r
            for r in data.get("eval", [])
            if r["scene"].startswith("random") or r["scene"] == "2d-11"
        ]
        colours = {"F (RPY)": "C0", "FT + lub": "C1", "FTS + lub": "C2"}
        for model, colour in colours.items():
            sel = sorted((r for r in rows if r["model"] == model), key=lambda r: r["fixed"])
            if not sel:
                continue
            fixed = [r["fixed"] for r in sel]
            f32 = data["precision"] == "float32"
            ax.plot(fixed, [r["direct_eval_s"] for r in sel], "--" if f32 else "-",
                    color=colour, marker="o", mfc="none" if f32 else colour,
                    label=f"jaxsd, {model}, {data['precision']}")  # fmt: skip
            ref = [(r["fixed"], r["reference_eval_s"]) for r in sel if "reference_eval_s" in r]
            if ref and not f32:
                ax.plot(*zip(*ref, strict=True), ":", color=colour, marker="s", ms=3,
                        label=f"NumPy reference (dense), {model}")  # fmt: skip
    m = [11, 400]
    ax.plot(m, [1e-3 * (x / 100) ** 2 for x in m], "k-", lw=0.6, label="slope 2")
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="fixed spheres in the bed (one mobile)",
        ylabel="seconds per velocity evaluation",
        title="cost against bed size",
    )
    ax.legend(fontsize=6)
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, dpi=130)
    plt.close(fig)


SECTIONS = {
    "eval": section_eval,
    "trajectory": section_trajectory,
    "beds": section_beds,
    "sweep": section_sweep,
    "shared": section_shared,
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="jaxsd benchmark harness")
    parser.add_argument("--section", choices=(*SECTIONS, "all"), default="all")
    parser.add_argument("--precision", choices=("float64", "float32"), default="float64")
    parser.add_argument("--plot", action="store_true", help="only draw the figure")
    parser.add_argument("--report", action="store_true",
                        help="only print the eval table of the json files present")  # fmt: skip
    args = parser.parse_args(argv)
    if args.report:
        print(report(sorted(HERE.glob("harness_*.json"))))
        return 0
    if args.plot:
        paths = sorted(HERE.glob("harness_*.json"))
        plot(paths, HERE / "figures" / "cost_vs_bed.png")
        return 0
    jax = _setup(args.precision)
    path = HERE / f"harness_{args.precision}.json"
    out = json.loads(path.read_text()) if path.exists() else {}
    out.update(
        precision=args.precision,
        date=time.strftime("%Y-%m-%d %H:%M"),
        machine=platform.platform(),
        cpus=os.cpu_count(),
        jax=jax.__version__,
        load_start=os.getloadavg(),
    )
    print(
        f"machine {out['machine']}, {out['cpus']} CPUs, jax {out['jax']}, "
        f"load {out['load_start']}, {out['date']}"
    )
    for name in SECTIONS if args.section == "all" else (args.section,):
        started, load = time.strftime("%Y-%m-%d %H:%M"), os.getloadavg()
        SECTIONS[name](args.precision, out)
        out[f"{name}_run"] = dict(date=started, load_start=load, load_end=os.getloadavg())
    out["load_end"] = os.getloadavg()
    print(f"load average at the end: {out['load_end']}")
    path.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
