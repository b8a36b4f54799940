"""Cold first-call times (fresh process, no persistent cache) of the four headline calls,
for one or more git revisions side by side in one run.

    python benchmarks/bench_compile.py                 # the working tree only
    python benchmarks/bench_compile.py --rev 10bbba0   # a revision beside the working tree
    python benchmarks/bench_compile.py --repeat 3 --json out.json

Each case runs in its own Python process (so nothing is compiled beforehand), with
``JAX_ENABLE_X64`` on and the persistent compilation cache off. A revision is checked out
into a temporary ``git worktree`` and imported from there (``PYTHONPATH``), with the same
installed dependencies. Cases (2d-11 bed, a = 4.5, b = 0, d = 0.3, FTS + lubrication,
direct elimination, the defaults):

* ``velocities``: ``jaxsd.velocities(scene)``, first call.
* ``simulate``: ``jaxsd.simulate(scene, t1=60, stop=CrossPlane(x=12))``, first call.
* ``grad``: ``jax.grad`` of the end point's y with respect to d through ``simulate``
  (the README's gradient), first call. ``grad_setup``: the same after
  ``jaxsd.setup_compilation(cache=False)`` (its XLA flags, which reach the compilations
  JAX makes under ``jax.grad``; no cache).
* ``e1_quick``: ``jaxsd run E1 --quick --no-cache`` as a whole (its wall time).
* ``percall``: not a first call: ``jaxsd.velocities(scene)`` on 2d-11 after the first,
  process (CPU) time per call, best of 5 x 200 calls (all threads: XLA's worker thread
  included). ``percall_wall``: the same calls' wall time, best of 5 x 1000 (the figure
  users of a loop wait for).

The load average is printed with each row, since these machines are shared.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CASE = r"""
import sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jaxsd
case = sys.argv[1]
start = time.perf_counter()
if case == "velocities":
    scene = jaxsd.scenes.two_d_11(4.5, 0.0, 0.3)
    jax.block_until_ready(jaxsd.velocities(scene).velocity)
elif case == "simulate":
    scene = jaxsd.scenes.two_d_11(4.5, 0.0, 0.3)
    traj = jaxsd.simulate(scene, t1=60.0, stop=jaxsd.CrossPlane(x=12.0))
    jax.block_until_ready(traj.position)
elif case in ("percall", "percall_wall"):
    scene = jaxsd.scenes.two_d_11(4.5, 0.0, 0.3)
    jax.block_until_ready(jaxsd.velocities(scene).velocity)
    clock = time.process_time if case == "percall" else time.perf_counter
    calls = 200 if case == "percall" else 1000
    best = float("inf")
    for _ in range(5):
        begin = clock()
        for _ in range(calls):
            jax.block_until_ready(jaxsd.velocities(scene).velocity)
        best = min(best, (clock() - begin) / calls)
    print(best)
    sys.exit(0)
elif case in ("grad", "grad_setup"):
    if case == "grad_setup":
        jaxsd.setup_compilation(cache=False)
    def end_y(d):
        scene = jaxsd.scenes.two_d_11(4.5, 0.0, d)
        return jaxsd.simulate(scene, t1=60.0).position[-1, 0, 1]
    try:
        jax.block_until_ready(jax.grad(end_y)(0.3))
    except Exception as error:  # the revision before differentiable scenes
        print("FAILED", type(error).__name__, file=sys.stderr)
        sys.exit(3)
print(time.perf_counter() - start)
"""


def _run_case(case: str, source: Path, env: dict) -> float | None:
    if case == "e1_quick":
        with tempfile.TemporaryDirectory() as out:
            code = "import sys; from jaxsd._cli import main; sys.exit(main(sys.argv[1:]))"
            args = [sys.executable, "-c", code, "run", "E1", "--quick", "--no-cache", "--out", out]
            start = time.perf_counter()
            done = subprocess.run(args, env=env, cwd=source, capture_output=True, text=True)
            elapsed = time.perf_counter() - start
            return elapsed if done.returncode == 0 else None
    done = subprocess.run([sys.executable, "-c", _CASE, case], env=env, cwd=source,
                          capture_output=True, text=True)  # fmt: skip
    if done.returncode != 0:
        return None
    return float(done.stdout.strip().splitlines()[-1])


def _source(rev: str | None, stack: list) -> Path:
    if rev is None:
        return ROOT
    where = Path(tempfile.mkdtemp(prefix=f"jaxsd-{rev}-"))
    subprocess.run(["git", "worktree", "add", "--detach", str(where), rev], cwd=ROOT,
                   check=True, capture_output=True)  # fmt: skip
    stack.append(where)
    return where


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rev", action="append", default=[], help="git revision to compare")
    parser.add_argument("--cases", default="velocities,simulate,grad,e1_quick")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    worktrees: list[Path] = []
    labels = [*args.rev, None]
    rows = []
    try:
        sources = {label: _source(label, worktrees) for label in labels}
        for case in args.cases.split(","):
            for _ in range(args.repeat):
                for label in labels:  # interleaved, so that load drifts hit all alike
                    env = dict(os.environ, PYTHONPATH=str(sources[label]),
                               JAX_ENABLE_X64="1", JAXSD_CACHE_DIR="")  # fmt: skip
                    env.pop("JAX_COMPILATION_CACHE_DIR", None)
                    seconds = _run_case(case, sources[label], env)
                    load = os.getloadavg()[0]
                    name = label or "working tree"
                    shown = ("failed" if seconds is None else f"{seconds * 1e3:.3f} ms"
                             if case.startswith("percall") else f"{seconds:.2f} s")  # fmt: skip
                    print(f"{case:12s} {name:14s} {shown:>9s}   load {load:.2f}", flush=True)
                    rows.append(dict(case=case, rev=name, seconds=seconds, load=load))
    finally:
        for where in worktrees:
            subprocess.run(["git", "worktree", "remove", "--force", str(where)], cwd=ROOT,
                           capture_output=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
