"""Claim 5: the 3-D triangular trap, scanned over passer positions and tilts.

Lee & Koplik see the trapped sphere of the three-sphere (triangular) trap relaunched "in a
similar manner" to the two-sphere trap; E5 saw no relaunch in its six untilted runs
(passers at (y, z) = (0, +-1)). Here, with E5's protocol (:mod:`experiments.relaunch`:
settle alone, then the passer from (-5, y, z)), the passer scans a (y, z) grid over and
around the triangle, for the untilted trap and for the triangle tilted about the y axis by
theta (its +z vertex moved downstream: the analogue of the tilted two-sphere trap, whose
relaunches E5 found only near the tilt at which the trap stops holding).

``--quick``: side r = 2.5, tilts 0, 15, 30 deg, a 3 x 3 grid (y, z in {-1.5, 0, 1.5});
the full run: r = 2, 2.5, tilts 0, 10, 20, 30, 40 deg, a 5 x 5 grid on [-2, 2]^2.
``--tilts 20,25`` runs other tilts; cases are merged into ``results/against/triangle_scan.json``
by (r, tilt). ``--grid Y0,Y1,Z0,Z1,STEP`` replaces the passer grid by the points
y = Y0, Y0 + STEP, ..., Y1 and z = Z0, ..., Z1 (e.g. ``--grid 0,1.5,0,2.5,0.25``: y >= 0
suffices, the tilted triangle and the flow being symmetric under y -> -y); those cases go
to ``results/against/triangle_scan_grid.json``, keyed by (r, tilt, grid). ``--rtol`` sets
the solver tolerance of settling and relaunch (default 1e-6, E5's; another value goes into
the key of the grid file).
"""

from __future__ import annotations

import time

import numpy as np

from experiments.against.common import parse, write
from experiments.relaunch import tilted_triangle, triangle_start  # noqa: F401  (re-exported)


def _geometry(model, rtol=1e-6):
    """E5's triangle geometry (``theta`` read as the tilt about the y axis; the trapped
    sphere starts on the axis at gap TRAP_START_GAP from all three), at tolerance ``rtol``."""
    from experiments import e5

    return e5._Geometry("triangle", model, rtol)


def passer_grid(y0, y1, z0, z1, step) -> np.ndarray:
    """(m, 2) passer starts (y, z): every y of y0, y0 + step, ..., y1 with every z of
    z0, ..., z1 (ends included when a whole number of steps away), y outer."""
    if not step > 0 or y1 < y0 or z1 < z0:
        raise ValueError(f"grid needs step > 0, y1 >= y0, z1 >= z0; got {y0, y1, z0, z1, step}")

    def axis(lo, hi):
        return lo + step * np.arange(int(np.floor((hi - lo) / step + 1e-9)) + 1)

    return np.array([[y, z] for y in axis(y0, y1) for z in axis(z0, z1)])


def run(out, quick: bool, tilts=None, grid=None, rtol=1e-6) -> dict:
    """The scan with E5's own scan function (:func:`experiments.e5._triangle_scan`, E5's
    protocol), merged into ``out/against/triangle_scan.json`` by (r, tilt); with ``grid``
    (y0, y1, z0, z1, step: :func:`passer_grid`) into ``triangle_scan_grid.json`` by
    (r, tilt, grid)."""
    from experiments import e5
    from jaxsd import StokesianDynamics

    started = time.perf_counter()
    rs = (2.5,) if quick else (2.0, 2.5)
    if tilts is None:
        tilts = (0.0, 15.0, 30.0) if quick else (0.0, 10.0, 20.0, 30.0, 40.0)
    axis = np.array([-1.5, 0.0, 1.5]) if quick else np.linspace(-2.0, 2.0, 5)
    passers = np.array([[y, z] for y in axis for z in axis])
    if grid is not None:
        passers = passer_grid(*grid)
    tag = "" if grid is None else "_grid" + "_".join(f"{g:g}" for g in grid)
    tag += "" if rtol == 1e-6 else f"_rtol{rtol:g}"
    rows, _ = e5._triangle_scan(_geometry(StokesianDynamics(), rtol), rs, tilts, passers, 16)
    for row in rows:
        print(f"triangle r={row['r']} tilt={row['tilt_deg']}: held={row['held']} relaunched "
              f"{row.get('relaunched', '-')}/{len(passers)} at {row.get('passers_relaunching')}",
              flush=True)  # fmt: skip
    summary = {"passers_yz": passers, "quick": quick,
               "cases": {f"r{row['r']:g}_tilt{row['tilt_deg']:g}{tag}":
                         dict(row, grid=grid, rtol=rtol) for row in rows},
               "protocol": "E5: settle alone (start gap 1e-2), then passer from (-5, y, z); "
                           "relaunched = crosses one radius past the most downstream trap "
                           "centre within t = 200"}  # fmt: skip
    name = "triangle_scan" + ("" if grid is None and rtol == 1e-6 else "_grid")
    write(out, name, summary, started, merge=True)
    return summary


if __name__ == "__main__":

    def tilt_option(parser):
        parser.add_argument("--tilts", help="comma-separated tilts, degrees (default: --quick's)")
        parser.add_argument("--grid", help="passer grid Y0,Y1,Z0,Z1,STEP (default: --quick's)")
        parser.add_argument("--rtol", type=float, default=1e-6, help="solver rtol (1e-6)")

    args = parse(__doc__.splitlines()[0], extra=tilt_option)
    tilts = None if args.tilts is None else tuple(float(t) for t in args.tilts.split(","))
    grid = None if args.grid is None else tuple(float(g) for g in args.grid.split(","))
    if grid is not None and len(grid) != 5:
        raise SystemExit("--grid takes five numbers: Y0,Y1,Z0,Z1,STEP")
    run(args.out, args.quick, tilts, grid, args.rtol)
