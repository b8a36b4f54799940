"""jaxsd beside the public Stokesian Dynamics code JFSD (pip package ``jfsd`` 0.2.2), same
machine, same run, on the shared scenes (``../shared/bench/positions_N{12,16,64,256}.npy``:
radius 1, all spheres mobile, open domain). Run by hand, never as a test::

    python benchmarks/bench_jfsd.py                  # N = 12, 16, 64, 256, ~10-15 min
    python benchmarks/bench_jfsd.py --sizes 12 16    # a subset

Every sphere carries the force (1, 0, 0), no torque, no ambient flow, no thermal noise, no
shear, float64. For each N, one after another: jaxsd, then JFSD.

* jaxsd: the path of ``bench_harness.py --section shared`` (``DirectElimination.prepare``
  outside, ``jax.jit`` of ``DirectElimination.solve`` at ``StokesianDynamics()`` = FTS +
  lubrication), with ``bench_harness.best_time``: compile (first call) and best of 20
  velocity evaluations.
* JFSD: ``_jfsd_worker.py`` in JFSD's own virtual environment (``--jfsd-python``, default
  ``/work/venv_jfsd/bin/python``; it needs jax 0.4.x, so it cannot share the project's),
  one subprocess per N, answering JSON: ``jfsd.main.main`` at Stokesian-dynamics level with
  open boundaries (compile = cold minus warm one-step run; per step from a warm 1 + k step
  run: JFSD's step includes host work, a scipy preconditioner and neighbour lists), the
  jitted saddle-point solve alone (best of 20), and the velocities.

``--cpus 1`` pins everything (jaxsd and the JFSD workers) to one CPU: on the shared
machine jax 0.9.2's multi-threaded CPU runtime loses up to 20x when one of the two cores is
busy with another job (threads wait for each other across cores), while pinned runs are
steady; both codes then run single-core. With ``--rounds R`` (default 2) the timings are
taken R times over all N (each time jaxsd, then JFSD); the first table gives each
figure's best over the rounds, the JSON every round.

Velocities are compared where both codes compute the same quantity (JFSD's units are
6 pi mu a = 1, so jaxsd's velocities, mu = 1, are multiplied by 6 pi). Rows of the second
table, "level | jaxsd side | JFSD side":

* ``FTS + lub | jaxsd default | JFSD step``: ``StokesianDynamics()`` against JFSD's step 0.
* ``... | jaxsd, JFSD's cutoff | ...``: jaxsd's far-field resistance plus its full
  two-sphere correction for centre distances r < 3.99, none beyond (JFSD's neighbour-list
  rule; jaxsd's default switches the correction off smoothly over 3.4 < r < 4).
* ``... | jaxsd, JFSD's rule | ...``: the same with each pair's correction minus its value
  at r = 4 (JFSD's table holds the correction shifted to vanish at r = 4: ``table_check``).
* ``... | JFSD dense, sign fixed``: JFSD's own operators as a dense matrix, solved
  directly, with the sign of its rotation-stresslet coupling made label-independent (in
  jfsd 0.2.2 ``generalized_mobility_open`` gives Omega_i <- S_j and E_j <- T_i the
  opposite sign for i < j as for i > j; a rotation by pi that swaps two spheres shows the
  two must be equal, and jaxsd, whose far field is checked against the exact two-sphere
  resistance, matches JFSD's i > j sign).
* ``FTS far field``: ``StokesianDynamics(lubrication=False)`` against JFSD's solve with its
  lubrication list emptied (and its dense, sign-fixed form).
* ``FT RPY``: ``StokesianDynamics(level="FT", lubrication=False)`` and ``F (RPY)``:
  ``RotnePragerYamakawa()`` (U only) against JFSD's open-boundary RPY kernel (whose
  translation-rotation coupling has the opposite sign: compare W with -W).

Also the two-sphere lubrication FU matrices (JFSD's table against jaxsd's R2B_exact -
R2B_inf) at a few distances. Output: markdown tables on stdout and
``benchmarks/jfsd_side_by_side.json``. Exit status 2 (with how to build it) when JFSD's
environment is missing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_harness import SHARED, best_time  # noqa: E402

WORKER = HERE / "_jfsd_worker.py"
DEFAULT_PYTHON = Path(os.environ.get("JFSD_PYTHON", "/work/venv_jfsd/bin/python"))
DEFAULT_FILES = Path(os.environ.get("JFSD_FILES", "/work/venv_jfsd/share/jfsd-0.2.2"))
OUT = HERE / "jfsd_side_by_side.json"
SIZES = (12, 16, 64, 256)
STEPS = {12: 20, 16: 20, 64: 10, 256: 4}  # k of JFSD's warm 1 + k step run
FORCE = (1.0, 0.0, 0.0)
REPEAT = 20  # best of, for jaxsd's evaluation and JFSD's solve (the load is bursty)
JFSD_LUB_CUTOFF = 3.99  # jfsd/main.py: cpu_nlist(..., ewald_cut, 3.99, 2.1, xy)
TABLE_DISTANCES = (2.5, 3.0, 3.3, 3.7, 3.95)
PUBLISHED = {12: "10 ms", 16: "-", 64: "37 ms", 256: "0.57 s"}  # ../shared/bench/README.md

SETUP = """\
JFSD's environment was not found or does not work. Build it (jfsd 0.2.2 pins jax 0.4.17,
whose jaxlib is not on the package index; jax/jaxlib 0.4.18 is the nearest working pair;
the wheel lacks JFSD's resistance tables, which ship in its source archive):

    python3.11 -m venv /work/venv_jfsd
    /work/venv_jfsd/bin/pip install "jfsd==0.2.2"
    /work/venv_jfsd/bin/pip install --no-deps "jax==0.4.18" "jaxlib==0.4.18"
    /work/venv_jfsd/bin/pip download --no-deps --no-binary :all: -d /tmp/jfsd_sdist "jfsd==0.2.2"
    mkdir -p /work/venv_jfsd/share
    tar xzf /tmp/jfsd_sdist/jfsd-0.2.2.tar.gz -C /work/venv_jfsd/share

or point --jfsd-python / --jfsd-files (env JFSD_PYTHON / JFSD_FILES) at yours."""


def check_jfsd(python: Path, files: Path) -> str | None:
    """None if the JFSD worker can run, else what is wrong."""
    if not WORKER.exists():
        return f"worker {WORKER} is missing"
    if not python.exists():
        return f"{python} does not exist"
    if not (files / "files" / "ResTableDist.npy").exists():
        return f"{files}/files/ResTableDist.npy (JFSD's resistance table) does not exist"
    probe = "import jax, jfsd.main; jax.numpy.zeros(1).block_until_ready()"
    try:
        done = subprocess.run(
            [str(python), "-c", probe], capture_output=True, text=True, timeout=300
        )
    except subprocess.TimeoutExpired:
        return f"{python} -c 'import jfsd.main' did not finish in 300 s"
    if done.returncode != 0:
        tail = done.stderr.strip().splitlines()[-1:] or ["?"]
        return f"{python} cannot import jfsd: {tail[0]}"
    return None


def run_metadata(**extra) -> dict:
    """What every side-by-side run records about itself (date, machine, jax, command),
    with ``extra`` fields and an empty ``rows`` list; jax imported with x64 on."""
    import jax

    jax.config.update("jax_enable_x64", True)
    return dict(
        date_utc=time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        machine=platform.platform(),
        cpus=os.cpu_count(),
        jaxsd_jax=jax.__version__,
        command=" ".join([Path(sys.executable).name, *sys.argv]),
        **extra,
        rows=[],
    )


def run_worker(python, files, position_file, n, table, timeout, timing_only=False):
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "jfsd.json"
        command = [
            str(python),
            str(WORKER),
            "--positions",
            str(position_file),
            "--out",
            str(out),
            "--files",
            str(files),
            "--force",
            *map(str, FORCE),
            "--steps",
            str(STEPS.get(n, 10)),
            "--repeat",
            str(REPEAT),
        ]
        if table:
            command += ["--table-distances", *map(str, TABLE_DISTANCES)]
        if timing_only:
            command += ["--timing-only"]
        t = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
        wall = time.perf_counter() - t
        if done.returncode != 0 or not out.exists():
            sys.stderr.write(done.stderr[-4000:])
            raise RuntimeError(f"JFSD worker failed for N = {n} (exit {done.returncode})")
        result = json.loads(out.read_text())
    result["worker_wall_s"] = wall
    return result


def compare(jfsd, ours, with_spin=True):
    """Largest differences of JFSD's (N, 6) velocities from ours (N, 6), jaxsd scaled to
    JFSD's units. u_rel: max |dU| / max |U|; u_pointwise: max |dU_i| / |U_i|; w_rel:
    max |dOmega| / max |Omega|; w_rel_flipped: the same with JFSD's Omega negated."""
    import numpy as np

    jfsd, ours = np.asarray(jfsd), np.asarray(ours)
    du = np.linalg.norm(jfsd[:, :3] - ours[:, :3], axis=1)
    speed = np.linalg.norm(ours[:, :3], axis=1)
    out = dict(u_rel=float(du.max() / speed.max()), u_pointwise=float((du / speed).max()))
    if with_spin:
        spin = np.linalg.norm(ours[:, 3:], axis=1).max()
        out["w_rel"] = float(np.linalg.norm(jfsd[:, 3:] - ours[:, 3:], axis=1).max() / spin)
        flipped = np.linalg.norm(-jfsd[:, 3:] - ours[:, 3:], axis=1).max() / spin
        out["w_rel_flipped"] = float(flipped)
    return out


def jaxsd_velocities(position, model):
    """(N, 6) [U, Omega] of jaxsd (public ``velocities``), in JFSD's units."""
    import numpy as np

    import jaxsd

    scene = jaxsd.Scene(mobile=position, flow=(0.0, 0.0, 0.0), external_force=_forces(position))
    v = jaxsd.velocities(scene, model=model)
    return 6.0 * math.pi * np.hstack([np.asarray(v.velocity), np.asarray(v.angular_velocity)])


_PAIR_FUNCTIONS = {}


def _pair_corrections(pairs_xyz):
    """jaxsd's two-sphere lubrication corrections at FTS, FU block of R2B_exact - R2B_inf
    with weight 1 (range beyond 4), for P sphere pairs (P, 2, 3): (P, 12, 12), mu = 1."""
    import jax
    import numpy as np

    import jaxsd

    if "fn" not in _PAIR_FUNCTIONS:
        full = jaxsd.StokesianDynamics(lubrication_range=JFSD_LUB_CUTOFF / 0.85 + 0.1)
        bare = jaxsd.StokesianDynamics(lubrication=False)
        _PAIR_FUNCTIONS["fn"] = jax.jit(
            jax.vmap(
                lambda p: (
                    jaxsd.resistance_matrix(p, model=full) - jaxsd.resistance_matrix(p, model=bare)
                )
            )
        )
    return np.asarray(_PAIR_FUNCTIONS["fn"](pairs_xyz))


def jaxsd_with_jfsd_rule(position, shift):
    """jaxsd's far-field FTS resistance plus JFSD's lubrication rule, solved densely:
    the full two-sphere correction for pairs with r < 3.99, none beyond (jaxsd switches
    it off smoothly over 3.4 < r < 4); with ``shift``, each pair's correction minus its
    value at r = 4 along the same line of centres (what JFSD's table holds, see
    ``table_check``). Returns (N, 6) [U, Omega] in JFSD's units and the pair count."""
    import numpy as np

    import jaxsd

    n = position.shape[0]
    i, j = np.triu_indices(n, 1)
    separation = position[j] - position[i]
    distance = np.linalg.norm(separation, axis=1)
    near = distance < JFSD_LUB_CUTOFF
    i, j, separation, distance = i[near], j[near], separation[near], distance[near]
    resistance = np.array(
        jaxsd.resistance_matrix(position, model=jaxsd.StokesianDynamics(lubrication=False))
    )
    if near.any():
        pair = np.stack([position[i], position[j]], axis=1)
        delta = _pair_corrections(pair)
        if shift:
            unit = separation / distance[:, None]
            at_four = np.stack([position[i], position[i] + 4.0 * unit], axis=1)
            delta = delta - _pair_corrections(at_four)
        for k in range(len(i)):
            a, b = 6 * i[k], 6 * j[k]
            resistance[a : a + 6, a : a + 6] += delta[k, :6, :6]
            resistance[a : a + 6, b : b + 6] += delta[k, :6, 6:]
            resistance[b : b + 6, a : a + 6] += delta[k, 6:, :6]
            resistance[b : b + 6, b : b + 6] += delta[k, 6:, 6:]
    load = np.hstack([_forces(position), np.zeros((n, 3))]).ravel()
    motion = np.linalg.solve(resistance, load).reshape(n, 6)
    return 6.0 * math.pi * motion, int(near.sum())


def jaxsd_lubrication_fu(distance):
    """jaxsd's two-sphere lubrication correction (FU block, weight 1) along x, 12 x 12,
    in JFSD's units."""
    import numpy as np

    pair = np.array([[[0.0, 0.0, 0.0], [distance, 0.0, 0.0]]])
    return _pair_corrections(pair)[0] / (6.0 * math.pi)


def _forces(position):
    import numpy as np

    return np.tile(np.asarray(FORCE), (position.shape[0], 1))


def time_jaxsd(position):
    """The ``bench_harness.py --section shared`` path, with the applied force."""
    import jax
    import numpy as np

    from jaxsd import DirectElimination, Scene, StokesianDynamics

    scene = Scene(mobile=position, flow=(0.0, 0.0, 0.0), external_force=_forces(position))
    model = StokesianDynamics()
    direct = DirectElimination()
    cache = direct.prepare(scene, model)
    solve = jax.jit(lambda s, x, c: direct.solve(c, s, x, 0.0, model).motion)
    compile_s, eval_s = best_time(solve, scene, scene.mobile, cache, repeat=REPEAT, budget=30.0)
    motion = np.asarray(solve(scene, scene.mobile, cache))
    return compile_s, eval_s, 6.0 * math.pi * motion


def table_check(jfsd_matrices):
    """JFSD's two-sphere lubrication FU matrix against jaxsd's R2B_exact - R2B_inf (FU
    block), as is and shifted by jaxsd's value at r = 4 (JFSD's table is zero there)."""
    import numpy as np

    at_four = jaxsd_lubrication_fu(4.0)
    rows = []
    for r, theirs in zip(TABLE_DISTANCES, jfsd_matrices, strict=True):
        theirs, ours = np.asarray(theirs), jaxsd_lubrication_fu(r)
        shifted = ours - at_four
        rows.append(
            dict(
                r=r,
                rel_frobenius=float(np.linalg.norm(theirs - ours) / np.linalg.norm(ours)),
                rel_frobenius_shifted=float(
                    np.linalg.norm(theirs - shifted) / np.linalg.norm(shifted)
                ),
                max_abs_shifted=float(np.abs(theirs - shifted).max()),
                xa11_jfsd=float(theirs[0, 0]),
                xa11_jaxsd=float(ours[0, 0]),
                xa11_jaxsd_shifted=float(shifted[0, 0]),
                ya11_jfsd=float(theirs[1, 1]),
                ya11_jaxsd=float(ours[1, 1]),
            )
        )
    return rows


def _round_timings(compile_s, eval_s, jf, load_before):
    return dict(
        N=jf["N"],
        load_before=load_before,
        load_after=os.getloadavg(),
        jaxsd_compile_s=compile_s,
        jaxsd_eval_s=eval_s,
        jfsd_compile_s=jf["step"]["compile_s"],
        jfsd_step_s=jf["step"]["step_s"],
        jfsd_solve_s=jf["solve"]["eval_s"],
        jfsd_step_detail={k: v for k, v in jf["step"].items() if k != "velocities"},
        jfsd_worker_wall_s=jf["worker_wall_s"],
    )


def _print_round(round_, r):
    print(
        f"round {round_}, N = {r['N']}: jaxsd {_fmt_s(r['jaxsd_eval_s'])} (compile "
        f"{r['jaxsd_compile_s']:.1f} s), JFSD step {_fmt_s(r['jfsd_step_s'])} (compile "
        f"{r['jfsd_compile_s']:.1f} s), solve {_fmt_s(r['jfsd_solve_s'])}; load "
        f"{r['load_before'][0]:.1f}-{r['load_after'][0]:.1f}",
        flush=True,
    )


def _fmt_s(seconds):
    return f"{seconds * 1e3:.1f} ms" if seconds < 1.0 else f"{seconds:.2f} s"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="jaxsd beside JFSD on the shared scenes")
    parser.add_argument("--sizes", type=int, nargs="*", default=SIZES)
    parser.add_argument("--jfsd-python", type=Path, default=DEFAULT_PYTHON)
    parser.add_argument("--jfsd-files", type=Path, default=DEFAULT_FILES)
    parser.add_argument("--worker-timeout", type=float, default=900.0)
    parser.add_argument(
        "--rounds",
        type=int,
        default=2,
        help="timing rounds over all N (jaxsd then JFSD each time); tables give the best",
    )
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument(
        "--cpus",
        type=int,
        nargs="*",
        default=None,
        help="pin this process and the JFSD workers to these CPUs (e.g. --cpus 1)",
    )
    args = parser.parse_args(argv)
    if args.cpus:
        os.sched_setaffinity(0, set(args.cpus))  # before jax starts its threads; inherited

    problem = check_jfsd(args.jfsd_python, args.jfsd_files)
    if problem:
        print(f"bench_jfsd: {problem}.\n\n{SETUP}", file=sys.stderr)
        return 2

    out = run_metadata(
        load_start=os.getloadavg(),
        force=FORCE,
        cpus_pinned=sorted(os.sched_getaffinity(0)) if args.cpus else None,
    )
    import jax
    import numpy as np

    import jaxsd

    print(
        f"machine {out['machine']}, {out['cpus']} CPUs, jaxsd on jax {jax.__version__}, "
        f"load {out['load_start']}, {out['date_utc']} UTC",
        flush=True,
    )
    models = {
        "FTS far field": jaxsd.StokesianDynamics(lubrication=False),
        "FT RPY": jaxsd.StokesianDynamics(level="FT", lubrication=False),
        "F (RPY)": jaxsd.RotnePragerYamakawa(),
    }
    for k, n in enumerate(args.sizes):
        path = SHARED / f"positions_N{n}.npy"
        position = np.load(path)
        load_before = os.getloadavg()
        compile_s, eval_s, ours = time_jaxsd(position)
        level = {name: jaxsd_velocities(position, m) for name, m in models.items()}
        ours_cut, n_cut = jaxsd_with_jfsd_rule(position, shift=False)
        ours_rule, _ = jaxsd_with_jfsd_rule(position, shift=True)
        jf = run_worker(args.jfsd_python, args.jfsd_files, path, n, k == 0, args.worker_timeout)
        if k == 0:
            out["jfsd_versions"] = jf["versions"]
            out["lubrication_table"] = table_check(jf["lubrication_fu"])
        sd = np.asarray(jf["step"]["velocities"])
        row = dict(
            N=n,
            rounds=[_round_timings(compile_s, eval_s, jf, load_before)],
            jfsd_solve_first_s=jf["solve"]["first_s"],
            jfsd_rpy_eval_s=jf["rpy"]["eval_s"],
            jfsd_lubricated_pairs=n_cut,
            jfsd_solve_vs_step=float(np.abs(np.asarray(jf["solve"]["velocities"]) - sd).max()),
            jfsd_gmres_vs_dense=compare(sd, jf["dense"]["as_is"]),
            compare={
                "FTS + lub | jaxsd default | JFSD step": compare(sd, ours),
                "FTS + lub | jaxsd, JFSD's cutoff | JFSD step": compare(sd, ours_cut),
                "FTS + lub | jaxsd, JFSD's rule | JFSD step": compare(sd, ours_rule),
                "FTS + lub | jaxsd, JFSD's rule | JFSD dense, sign fixed": compare(
                    jf["dense"]["sign_fixed"], ours_rule
                ),
                "FTS far field | jaxsd | JFSD solve": compare(
                    jf["solve_nolub"]["velocities"], level["FTS far field"]
                ),
                "FTS far field | jaxsd | JFSD dense, sign fixed": compare(
                    jf["dense_nolub"]["sign_fixed"], level["FTS far field"]
                ),
                "FT RPY | jaxsd | JFSD RPY kernel": compare(
                    jf["rpy"]["velocities"], level["FT RPY"]
                ),
                "F (RPY) | jaxsd | JFSD RPY kernel": compare(
                    jf["rpy"]["velocities"], level["F (RPY)"], False
                ),
            },
            jaxsd_default_vs_jfsd_rule=compare(ours_rule, ours),
        )
        out["rows"].append(row)
        _print_round(1, row["rounds"][-1])
    for round_ in range(2, args.rounds + 1):
        for row in out["rows"]:
            path = SHARED / f"positions_N{row['N']}.npy"
            load_before = os.getloadavg()
            compile_s, eval_s, _ = time_jaxsd(np.load(path))
            jf = run_worker(
                args.jfsd_python, args.jfsd_files, path, row["N"], False, args.worker_timeout, True
            )
            row["rounds"].append(_round_timings(compile_s, eval_s, jf, load_before))
            _print_round(round_, row["rounds"][-1])
    for row in out["rows"]:
        for key in ("jaxsd_compile_s", "jaxsd_eval_s", "jfsd_compile_s", "jfsd_step_s"):
            row[key] = min(r[key] for r in row["rounds"])
        row["jfsd_solve_s"] = min(r["jfsd_solve_s"] for r in row["rounds"])
        row["ratio_step"] = row["jfsd_step_s"] / row["jaxsd_eval_s"]
        row["ratio_solve"] = row["jfsd_solve_s"] / row["jaxsd_eval_s"]
    out["load_end"] = os.getloadavg()

    print(
        "\n| N | jaxsd compile | jaxsd eval | JFSD compile | JFSD step | ratio (JFSD step / "
        "jaxsd eval) | JFSD solve only | ratio (solve / jaxsd eval) | JFSD published |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in out["rows"]:
        print(
            f"| {r['N']} | {r['jaxsd_compile_s']:.1f} s | {_fmt_s(r['jaxsd_eval_s'])} | "
            f"{r['jfsd_compile_s']:.1f} s | {_fmt_s(r['jfsd_step_s'])} | {r['ratio_step']:.2f} | "
            f"{_fmt_s(r['jfsd_solve_s'])} | {r['ratio_solve']:.2f} | {PUBLISHED.get(r['N'], '-')} |"
        )
    rows = out["rows"]
    print(
        "\nVelocity differences, JFSD against jaxsd: U = max_i |dU_i| / max_i |U_i|, "
        "W = the same for Omega (-W: with JFSD's Omega negated)\n"
    )
    print("| level | jaxsd | JFSD | " + " | ".join(f"N = {r['N']}" for r in rows) + " |")
    print("|---|---|---|" + "---|" * len(rows))
    for name in rows[0]["compare"] if rows else ():
        cells = []
        for r in rows:
            c = r["compare"][name]
            cell = f"U {c['u_rel']:.1e}"
            if "w_rel" in c:
                cell += f", W {c['w_rel']:.1e} (-W {c['w_rel_flipped']:.1e})"
            cells.append(cell)
        print("| " + name + " | " + " | ".join(cells) + " |")
    if "lubrication_table" in out:
        print("\nTwo-sphere lubrication FU matrix, JFSD's table against jaxsd (JFSD units):\n")
        print(
            "| r | X11A JFSD | X11A jaxsd | X11A jaxsd - its value at r = 4 | "
            "rel. difference | rel. difference, jaxsd shifted | max abs, shifted |"
        )
        print("|---|---|---|---|---|---|---|")
        for t in out["lubrication_table"]:
            print(
                f"| {t['r']} | {t['xa11_jfsd']:.5g} | {t['xa11_jaxsd']:.5g} | "
                f"{t['xa11_jaxsd_shifted']:.5g} | {t['rel_frobenius']:.2e} | "
                f"{t['rel_frobenius_shifted']:.2e} | {t['max_abs_shifted']:.1e} |"
            )
    print(f"\nload average at the end: {out['load_end']}")
    args.out.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
