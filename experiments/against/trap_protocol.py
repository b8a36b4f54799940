"""Claim 3: E5's open two-sphere trap against the study's protocol, criteria and cutoff.

Lee & Koplik find, for the two-sphere trap (E5 (i)), a finite interval of passer offsets d
that relaunches the trapped sphere at theta = 10 deg for r = 2, shrinking with r and gone at
r = 3. E5 finds none below theta ~ 15 deg. E5's protocol settles the trapped sphere alone
first (start gap 1e-2, held when slower than 1e-4 for 1 time unit; it comes to rest at
the cutoff gap) and only then starts the passer at (-5, d, 0). The study inserts the
trapped sphere "barely touching" both trap spheres and the passer together. This module
maps the relaunch set on one d grid for each of:

* ``e5``: E5's protocol (settle, then passer), horizon 200 (the baseline);
* ``together_gap<g>``: the study's protocol: trapped sphere at gap g = 1e-3 or 1e-2 from
  both trap spheres and the passer started at the same time, no settling;
  ``control_leaves`` says whether the trapped sphere leaves within the horizon without a
  passer (then the trap does not hold it and a "relaunch" means nothing);
* ``e5_horizon<T>``: E5's protocol with a longer horizon;
* ``cutoff<c>_together_gap0.001``: another lubrication cutoff (1e-4, and the smallest the
  model accepts, 1.28e-6), with the study's protocol (gap 1e-3) and a no-passer control,
  and E5's settling test recorded beside it;
* ``static``: the trap's critical tilt from a static start: the sphere put at the notch at
  the cutoff gap (1e-5) and left alone for the horizon (leaves or not, and when), beside
  E5's settling test (start gap 1e-2) on the same tilts.

Relaunched, as in E5 (:mod:`experiments.relaunch`): the trapped centre crosses the release
plane (one radius past the most downstream trap centre) within the horizon. Intervals are
read off the grid (edges at the midpoints between grid points: a resolution of half the
local grid step). ``--quick``: grid step 1 on [-4, 4] plus 0.1 on [-0.4, 1.9]; the full run
0.05 on the window. ``--parts`` runs a subset (``e5,together,horizon,cutoff,static,fine``;
``fine``: r = 2 at 10 and 12.5 deg, step 0.02 over [-1, 2.5], both protocols); each
part is merged into ``results/against/trap_protocol.json`` as it finishes.
"""

from __future__ import annotations

import time

import numpy as np

from experiments.against.common import parse, write

CASES = ((2.0, 0.0), (2.0, 10.0), (2.0, 20.0), (2.5, 10.0), (3.0, 10.0))
TOGETHER_GAPS = (1e-3, 1e-2)
HORIZON = 200.0
LONG_HORIZON = 1000.0
#: Lubrication cutoffs besides the default 1e-5 (None: the smallest the model accepts).
CUTOFFS = (1e-4, None)
PARTS = ("e5", "together", "horizon", "cutoff", "static", "fine", "medium")
#: The ``medium`` part (claim 4): E5's medium (the trap in place of 2d-11's centre sphere,
#: a = 8) beside the bare pair, E5's protocol, r = 2, on one fine grid of offsets.
MEDIUM_THETAS, MEDIUM_WINDOW, MEDIUM_STEP = (12.5, 20.0), (-0.2, 1.8), 0.01
#: The ``fine`` part: r = 2 below E5's first relaunch tilt, on a grid of step FINE_STEP over
#: FINE_WINDOW (relaunch sets near onset can be narrower than the 0.1 of the other parts).
FINE_CASES = ((2.0, 10.0), (2.0, 12.5))
FINE_WINDOW, FINE_STEP = (-1.0, 2.5), 0.02
#: Tilts of the static check (r = 2).
STATIC_THETAS = tuple(np.arange(16.0, 30.5, 1.0))


def grid(quick: bool) -> np.ndarray:
    """The passer offsets: a coarse grid on [-4, 4] and a fine one where E5 saw relaunches."""
    coarse = np.linspace(-4.0, 4.0, 9 if quick else 21)
    fine = np.arange(-0.4, 1.95, 0.1 if quick else 0.05)
    return np.unique(np.round(np.concatenate([coarse, fine]), 9))


def _geometry(model, horizon):
    """E5's two-sphere trap geometry with a given horizon (the relaunch run's t1)."""
    from experiments import e5
    from experiments.relaunch import relaunch

    class Geometry(e5._Geometry):
        def relaunch(self, r, theta, rest, offset):
            scene, trap = self.scene(r, theta, rest, offset)
            return relaunch(scene, trap, t1=horizon, model=self.model, rtol=self.rtol,
                            atol=self.rtol * 1e-2, planar=self.planar)  # fmt: skip

        def alone(self, r, theta, rest):
            from jaxsd import Scene

            trap = self.trap(r, theta)
            scene = Scene(mobile=rest[None], fixed=self.fixed(trap))
            return relaunch(scene, trap, t1=horizon, model=self.model, rtol=self.rtol,
                            atol=self.rtol * 1e-2, planar=self.planar)  # fmt: skip

    return Geometry("pair", model, 1e-6)


def relaunch_map(geometry, cases, rests, offsets, chunk=16) -> list[dict]:
    """Relaunched / mechanism on ``offsets`` for each case (r, theta_deg) with the trapped
    sphere starting at ``rests[k]`` (3,), and the intervals read off the grid."""
    from experiments.relaunch import MECHANISMS, label_intervals

    _, relaunch_fn = geometry.chunked(chunk)
    rs = np.repeat([c[0] for c in cases], len(offsets)).astype(float)
    ths = np.repeat(np.deg2rad([c[1] for c in cases]), len(offsets))
    starts = np.repeat(np.asarray(rests, float), len(offsets), axis=0)
    out = relaunch_fn(rs, ths, starts, np.tile(offsets, len(cases)))
    lab = np.asarray(out.relaunched).reshape(len(cases), -1)
    mech = np.asarray(out.mechanism).reshape(len(cases), -1)
    t_rel = np.asarray(out.t_release).reshape(len(cases), -1)
    overlap = np.asarray(out.max_overlap).reshape(len(cases), -1)
    rows = []
    for k, (r, th) in enumerate(cases):
        names = sorted({MECHANISMS[m] for m in mech[k][lab[k]]})
        rows.append({"r": r, "theta_deg": th, "relaunch_d": label_intervals(offsets, lab[k]),
                     "mechanisms": names, "relaunched_on_grid": int(lab[k].sum()),
                     "latest_release": float(np.max(t_rel[k][lab[k]])) if lab[k].any() else None,
                     "max_overlap": float(overlap[k].max())})  # fmt: skip
    return rows


def controls(geometry, cases, rests, chunk=16) -> list[dict]:
    """Does the trapped sphere leave from ``rests[k]`` without a passer within the horizon?"""
    fn = geometry.chunked_alone(chunk)  # compiled once per geometry
    rs = np.array([c[0] for c in cases], float)
    ths = np.deg2rad([c[1] for c in cases])
    out = fn(rs, ths, np.asarray(rests, float))
    return [{"r": c[0], "theta_deg": c[1], "leaves": bool(out.relaunched[k]),
             "t_release": float(out.t_release[k]) if bool(out.relaunched[k]) else None}
            for k, c in enumerate(cases)]  # fmt: skip


def _settled(geometry, cases, chunk=16):
    settle_fn, _ = geometry.chunked(chunk)
    rs = np.array([c[0] for c in cases], float)
    s = settle_fn(rs, np.deg2rad([c[1] for c in cases]))
    return np.asarray(s.held), np.asarray(s.position), np.asarray(s.gaps), np.asarray(s.t)


def _print(label, rows):
    for e in rows:
        print(f"{label} r={e['r']} theta={e['theta_deg']}: {e.get('relaunch_d')} "
              f"{e.get('mechanisms', '')} {e.get('note', '')}", flush=True)  # fmt: skip


def run(out, quick: bool, parts=PARTS) -> dict:
    from experiments.relaunch import pair_trap, trapped_start
    from jaxsd import StokesianDynamics
    from jaxsd._models import minimum_lubrication_cutoff

    started = time.perf_counter()
    offsets = grid(quick)
    variants, walls = {}, {}
    summary = {"cases": CASES, "offsets": offsets, "horizon": HORIZON,
               "long_horizon": LONG_HORIZON, "variants": variants, "wall_parts_s": walls,
               "quick": quick,
               "resolution": "intervals read off the grid: edges at midpoints"}  # fmt: skip

    def save():  # after every part, merged into the file of earlier parts
        write(out, "trap_protocol", summary, started, merge=True)

    unknown = set(parts) - set(PARTS)
    if unknown:
        raise ValueError(f"unknown parts {sorted(unknown)}; choose from {PARTS}")
    base = _geometry(StokesianDynamics(), HORIZON)
    long = _geometry(StokesianDynamics(), LONG_HORIZON)
    if "e5" in parts or "horizon" in parts:
        held, rests, gaps, t_settle = _settled(base, CASES)
    if "e5" in parts:
        _e5_part(base, held, rests, gaps, t_settle, offsets, variants, walls)
        save()
    if "together" in parts:
        _together_part(base, offsets, variants, walls, pair_trap, trapped_start)
        save()
    if "horizon" in parts:
        _horizon_part(long, held, rests, offsets, variants, walls)
        save()
    if "cutoff" in parts:
        cutoffs = [minimum_lubrication_cutoff() if c is None else c for c in CUTOFFS]
        _cutoff_part(cutoffs, offsets, variants, walls, pair_trap, trapped_start)
        save()
    if "static" in parts:
        summary["static_r2"] = _static_part(base, long, quick, walls, pair_trap, trapped_start)
        save()
    if "medium" in parts:
        summary["medium_fine"] = _medium_part(base, walls)
        save()
    if "fine" in parts:
        key = "fine_" + "_".join(f"{r:g}:{th:g}" for r, th in FINE_CASES) + f"_step{FINE_STEP:g}"
        summary[key] = _fine_part(base, walls, pair_trap, trapped_start)
        save()
    return summary


def _medium_part(base, walls):
    """Relaunch sets of the trap alone and inside the medium on the same fine grid; the
    medium factor is the ratio of their total widths (E5 reads it at 20 deg only)."""
    from experiments import e5
    from jaxsd import StokesianDynamics

    t = time.perf_counter()
    offsets = np.round(np.arange(MEDIUM_WINDOW[0], MEDIUM_WINDOW[1] + 1e-9, MEDIUM_STEP), 9)
    cases = [(e5.MEDIUM_R, th) for th in MEDIUM_THETAS]
    out = {"offsets": offsets, "step": MEDIUM_STEP}
    medium = e5._Geometry("medium", StokesianDynamics(), 1e-6)
    for name, geometry in (("pair", base), ("medium", medium)):
        held, rests, gaps, _ = _settled(geometry, cases)
        rows = relaunch_map(geometry, cases, rests, offsets)
        for k, e in enumerate(rows):
            width = sum(hi - lo for lo, hi in e["relaunch_d"])
            e.update(held=bool(held[k]), total_width=width)
        out[name] = rows
        _print(f"medium part, {name}", rows)
    out["factor"] = [p["total_width"] / m["total_width"] if m["total_width"] else None
                     for p, m in zip(out["pair"], out["medium"], strict=True)]  # fmt: skip
    print("medium factor (pair width / medium width) at", MEDIUM_THETAS, ":", out["factor"])
    walls["medium_fine"] = time.perf_counter() - t
    return out


def _fine_part(base, walls, pair_trap, trapped_start):
    """FINE_CASES on the fine grid, E5's protocol and the study's (gap 1e-3, together);
    each call's cases and grid are kept under their own key (``--fine-cases``,
    ``--fine-window``)."""
    t = time.perf_counter()
    offsets = np.round(np.arange(FINE_WINDOW[0], FINE_WINDOW[1] + 1e-9, FINE_STEP), 9)
    held, rests, gaps, _ = _settled(base, FINE_CASES)
    e5_rows = relaunch_map(base, FINE_CASES, rests, offsets)
    for k, e in enumerate(e5_rows):
        e.update(held=bool(held[k]), rest_gaps=gaps[k])
    _print("fine e5", e5_rows)
    starts = np.stack([np.asarray(trapped_start(pair_trap(r, np.deg2rad(th)), 1e-3))
                       for r, th in FINE_CASES])  # fmt: skip
    together = relaunch_map(base, FINE_CASES, starts, offsets)
    for e, c in zip(together, controls(base, FINE_CASES, starts), strict=True):
        e.update(start_gap=1e-3, control_leaves=c["leaves"])
    _print("fine together gap 0.001", together)
    walls["fine"] = time.perf_counter() - t
    return {
        "cases": FINE_CASES,
        "offsets": offsets,
        "step": FINE_STEP,
        "e5": e5_rows,
        "together_gap0.001": together,
    }


def _e5_part(base, held, rests, gaps, t_settle, offsets, variants, walls):
    t = time.perf_counter()
    rows = relaunch_map(base, CASES, rests, offsets)
    for k, e in enumerate(rows):
        e.update(held=bool(held[k]), rest_gaps=gaps[k], settle_time=float(t_settle[k]))
        if not held[k]:
            e.update(relaunch_d=[], note="not held")
    variants["e5"] = rows
    _print("e5", rows)
    walls["e5"] = time.perf_counter() - t


def _together_part(base, offsets, variants, walls, pair_trap, trapped_start):
    """The study's protocol: trapped sphere and passer together, no settling."""
    for gap in TOGETHER_GAPS:
        t = time.perf_counter()
        starts = np.stack([np.asarray(trapped_start(pair_trap(r, np.deg2rad(th)), gap))
                           for r, th in CASES])  # fmt: skip
        rows = relaunch_map(base, CASES, starts, offsets)
        control = controls(base, CASES, starts)
        for e, c in zip(rows, control, strict=True):
            e.update(start_gap=gap, control_leaves=c["leaves"], control_t_release=c["t_release"])
            if c["leaves"]:
                e["note"] = "leaves without a passer"
        variants[f"together_gap{gap:g}"] = rows
        _print(f"together gap {gap:g}", rows)
        walls[f"together_gap{gap:g}"] = time.perf_counter() - t


def _horizon_part(long, held, rests, offsets, variants, walls):
    """E5's protocol, the cases that hold, run to LONG_HORIZON."""
    t = time.perf_counter()
    keep = [k for k in range(len(CASES)) if held[k]]
    rows = relaunch_map(long, [CASES[k] for k in keep], rests[keep], offsets)
    control = controls(long, [CASES[k] for k in keep], rests[keep])
    for e, c in zip(rows, control, strict=True):
        e.update(control_leaves=c["leaves"], control_t_release=c["t_release"])
    variants[f"e5_horizon{LONG_HORIZON:g}"] = rows
    _print(f"e5 horizon {LONG_HORIZON:g}", rows)
    walls["horizon"] = time.perf_counter() - t


def _cutoff_part(cutoffs, offsets, variants, walls, pair_trap, trapped_start):
    """Another lubrication cutoff, r = 2. E5's settling test is recorded, but the map uses
    the study's protocol (start gap 1e-3, passer together) with a no-passer control: the
    settling test's speed threshold (1e-4) is not met by a sphere that creeps into overlap
    at a speed that grows with the cutoff (found with cutoff 1e-4: 'not held' at theta = 0)."""
    from jaxsd import StokesianDynamics

    cut_cases = [c for c in CASES if c[0] == 2.0]
    for cutoff in cutoffs:
        t = time.perf_counter()
        geometry = _geometry(StokesianDynamics(lubrication_cutoff=cutoff), HORIZON)
        c_held, _, c_gaps, c_t = _settled(geometry, cut_cases)
        starts = np.stack([np.asarray(trapped_start(pair_trap(r, np.deg2rad(th)), 1e-3))
                           for r, th in cut_cases])  # fmt: skip
        rows = relaunch_map(geometry, cut_cases, starts, offsets)
        control = controls(geometry, cut_cases, starts)
        for k, (e, c) in enumerate(zip(rows, control, strict=True)):
            e.update(lubrication_cutoff=cutoff, start_gap=1e-3, control_leaves=c["leaves"],
                     control_t_release=c["t_release"], e5_settle_held=bool(c_held[k]),
                     e5_settle_end_gaps=c_gaps[k], e5_settle_t=float(c_t[k]))  # fmt: skip
            if c["leaves"]:
                e["note"] = "leaves without a passer"
        variants[f"cutoff{cutoff:.3g}_together_gap0.001"] = rows
        _print(f"cutoff {cutoff:.3g} (together, gap 1e-3)", rows)
        walls[f"cutoff{cutoff:.3g}"] = time.perf_counter() - t


def _static_part(base, long, quick, walls, pair_trap, trapped_start):
    """Static stability of the tilted trap (r = 2): the sphere at the notch at the cutoff
    gap, alone, against E5's settling test from gap 1e-2."""
    t = time.perf_counter()
    thetas = STATIC_THETAS[::2] if quick else STATIC_THETAS
    static_cases = [(2.0, float(th)) for th in thetas]
    notch = np.stack([np.asarray(trapped_start(pair_trap(2.0, np.deg2rad(th)), 1e-5))
                      for th in thetas])  # fmt: skip
    alone = controls(long, static_cases, notch)
    s_held, *_ = _settled(base, static_cases)
    static = [{"theta_deg": c[1], "notch_start_leaves": a["leaves"],
               "notch_start_t_release": a["t_release"], "e5_settle_held": bool(h)}
              for c, a, h in zip(static_cases, alone, s_held, strict=True)]  # fmt: skip
    for s in static:
        print(f"static r=2 theta={s['theta_deg']}: notch start leaves={s['notch_start_leaves']}"
              f" (t={s['notch_start_t_release']}), E5 settle held={s['e5_settle_held']}",
              flush=True)  # fmt: skip
    walls["static"] = time.perf_counter() - t
    return {"horizon": LONG_HORIZON, "start_gap": 1e-5, "rows": static}


def _fine_options(parser):
    parser.add_argument("--fine-cases", default=None, metavar="R:THETA,...",
                        help="the fine part's cases (default 2:10,2:12.5)")  # fmt: skip
    parser.add_argument("--fine-window", default=None, metavar="LO,HI,STEP",
                        help="the fine part's offsets (default -1,2.5,0.02)")  # fmt: skip


if __name__ == "__main__":
    args = parse(__doc__.splitlines()[0], parts=PARTS, extra=_fine_options)
    if args.fine_cases:
        FINE_CASES = tuple(
            tuple(float(v) for v in c.split(":")) for c in args.fine_cases.split(",")
        )
    if args.fine_window:
        lo, hi, FINE_STEP = (float(v) for v in args.fine_window.split(","))
        FINE_WINDOW = (lo, hi)
    run(args.out, args.quick, tuple(args.parts.split(",")))
