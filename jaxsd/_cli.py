"""The ``jaxsd`` command line: ``jaxsd list``, ``jaxsd run E0 [--quick] [--out DIR]``,
``jaxsd simulate SCENE.toml [--out DIR] [--animate] [--export xyz|vtk]`` (scene files:
docs/cli.md).

Library code never calls ``sys.exit``; only :func:`main` turns errors into exit codes.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import shlex
import sys
from pathlib import Path

#: Experiment name -> (module of the ``experiments`` package, one-line description). The
#: drivers live in the source checkout's experiments/ folder, not in the installed package.
EXPERIMENTS = {
    "E0": ("e0", "checks: one fixed + one mobile sphere against the exact two-sphere values"),
    "E1": (
        "e1",
        "fractional particle flux, 2d-11: FPF_A against FCW_A from the dividing offset d*",
    ),
    "E2": ("e2", "fractional particle flux, 3d-13: FPF_C against FCA_C, stratified sweep"),
    "E3": ("e3", "waiting time at a stagnation point: 2d-11, 3d-13, two spheres, noise"),
    "E4": ("e4", "a waiting sphere perturbed by a passing one: T_w(d_p), extrema, mechanisms"),
    "E5": ("e5", "relaunching trapped spheres: relaunch intervals of d, push/lead, probability"),
    "E6": ("e6", "drag of periodic beds: sc/bcc/fcc arrays and random packings against phi"),
    "E7": ("e7", "filtration through a random packing: capture, junction rules, pore network"),
}


_MAIN_EPILOG = """\
examples:
  jaxsd list                                   the experiments, one line each
  jaxsd run E0 --quick                         a reduced run of experiment E0
  jaxsd simulate examples/two_spheres.toml     one trajectory from a scene file
  jaxsd simulate my_bed.toml --check           validate a scene file, run nothing

Each command has its own --help. Scene files are described in docs/cli.md.
"""

_RUN_EPILOG = """\
examples:
  jaxsd run E0                  writes results/E0/summary.json, data and figures
  jaxsd run E0 --quick          a reduced run (a minute or two), every headline number
  jaxsd run E0 --out /tmp/res   writes /tmp/res/E0/...
  jaxsd run E1 --no-cache       compile everything afresh (no persistent cache)

`jaxsd list` names the experiments; docs/experiments.md draws their geometries. Compiled
functions are kept in a persistent XLA cache (--cache-dir, default $JAXSD_CACHE_DIR or
~/.cache/jaxsd/xla), so a second run of an experiment skips most of its compilation;
--no-cache turns it off.
"""

_SIMULATE_EPILOG = """\
examples:
  jaxsd simulate examples/two_spheres.toml
      writes results/two_spheres/{trajectory.npz, trajectory.png, summary.json, scene.toml}
  jaxsd simulate examples/two_d_11.toml --out runs --animate
      also writes runs/two_d_11/trajectory.gif (Pillow) or .mp4 (ffmpeg)
  jaxsd simulate my_bed.toml --check
      parse and validate only (prints what would run; nothing is compiled or written)
  jaxsd simulate my_bed.toml --t1 5
      override [solver] t1 for a short look
  jaxsd simulate examples/two_spheres.toml --export xyz --export vtk
      also writes trajectory.xyz (extended XYZ: OVITO, ASE) and trajectory.pvd with the
      frames in trajectory/ (VTK: ParaView; needs meshio, pip install 'jaxsd[export]')

The scene file (TOML) has tables [scene] (mobile, fixed, radius, flow), [model],
[constraint], [solver] (t1 required) and [stop]; docs/cli.md has the full format. The bed
may come from a file: [scene] fixed = "bed.csv" (.xyz, .csv or .npy, relative to the scene
file). summary.json records the units, the jaxsd version, the git revision and the
command line.
The output folder is checked before compiling: an earlier run's outputs there are
refused unless --overwrite is given (which replaces them and removes the stale ones), and
every file is written under a temporary name and then renamed into place.
Exit status: 0 when the run reached t1 or a stop condition, 1 when it ended otherwise
(overlap, non-finite velocity, max_steps; the outputs are still written), 2 for a bad
scene file, bad arguments or an output folder that cannot be written (then nothing is
written), 130 when interrupted (Ctrl-C; nothing is written).
"""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxsd",
        description="Stokesian Dynamics of spheres moving through a bed of fixed spheres.",
        epilog=_MAIN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser(
        "list",
        help="list the experiments, one line each",
        description="List the experiments that `jaxsd run` knows (E0-E5: the reference\n"
        "study of Lee & Koplik, Phys. Fluids 1999; geometries in docs/experiments.md;\n"
        "E6: the drag of periodic beds; E7: filtration through a random packing).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run = sub.add_parser(
        "run",
        help="run an experiment (E0-E7) with its defaults",
        description="Run one experiment (E0-E5: Lee & Koplik's study, docs/experiments.md;\n"
        "E6: periodic beds; E7: filtration through a random packing) with its defaults\n"
        "and write its summary.json, data and figures to OUT/NAME/.",
        epilog=_RUN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    run.add_argument("experiment", help="experiment name, e.g. E0 (see `jaxsd list`)")
    run.add_argument("--quick", action="store_true", help="reduced run (a minute or two)")
    run.add_argument(
        "--protocol", default=None, metavar="NAME",
        help="the experiment's protocol, for experiments that have one (E5: jaxsd = settle "
        "the trapped sphere alone, then start the passer (default); reference = the "
        "reference study's: trapped sphere at gap 1e-3 / 1e-2 and passer started together, "
        "no settling; both: each part under both); an error for the other experiments "
        "(e.g. jaxsd run E5 --quick --protocol reference)",
    )  # fmt: skip
    run.add_argument(
        "--strata", type=int, default=None, metavar="N",
        help="E2 only: strata per edge of the inlet half-triangle, 2 N^2 runs per b (default "
        "3 with --quick, 6 without; e.g. jaxsd run E2 --strata 23: 1058 runs per b)",
    )  # fmt: skip
    run.add_argument(
        "--medium", action="store_true",
        help="E7 only: the intermediate run, between --quick and the default (capture "
        "statistics: 120 dilute trajectories over five ratios; about an hour on 2 cores)",
    )  # fmt: skip
    run.add_argument(
        "--out", type=Path, default=Path("results"), help="output folder (default: results/)"
    )
    _add_cache_options(run)
    _add_simulate_parser(sub)
    cache = sub.add_parser(
        "cache",
        help="show (or --clear) the persistent compilation cache",
        description="Show where the persistent XLA compilation cache lives and how large it\n"
        "is ($JAXSD_CACHE_DIR, else ~/.cache/jaxsd/xla; --cache-dir DIR for another).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    cache.add_argument("--clear", action="store_true", help="delete every cached compilation")
    cache.add_argument("--cache-dir", type=Path, default=None, metavar="DIR")
    return parser


def _add_cache_options(parser) -> None:
    parser.add_argument(
        "--cache-dir", type=Path, default=None, metavar="DIR",
        help="persistent XLA compilation cache (default: $JAXSD_CACHE_DIR, else "
        "~/.cache/jaxsd/xla); a second run skips most compilation",
    )  # fmt: skip
    parser.add_argument(
        "--no-cache", action="store_true", help="do not read or write the compilation cache"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    args = _parser().parse_args(argv)
    args.command_line = shlex.join(["jaxsd", *argv])  # recorded in summary.json
    if args.command == "simulate":
        with _compilation_cache(None if args.no_cache else _cache_dir(args.cache_dir)):
            return _simulate_command(args)
    if args.command == "cache":
        return _cache_command(args)
    if args.command == "list":
        for name, (_, description) in EXPERIMENTS.items():
            print(f"{name}  {description}")
        return 0
    name = args.experiment.upper()
    if name not in EXPERIMENTS:
        known = ", ".join(EXPERIMENTS)
        print(f"jaxsd: unknown experiment {args.experiment!r}; known: {known}", file=sys.stderr)
        return 2
    import jax

    jax.config.update("jax_enable_x64", True)  # experiments run in float64
    module = _experiment_module(name)
    if isinstance(module, str):
        print(f"jaxsd run: {module}", file=sys.stderr)
        return 2
    # --protocol goes only to a driver whose run takes a protocol (E5), and must be one of
    # its PROTOCOLS: anything else is a one-line error before anything is compiled.
    options = {}
    if args.protocol is not None:
        import inspect

        choices = getattr(module, "PROTOCOLS", None)
        if "protocol" not in inspect.signature(module.run).parameters:
            print(f"jaxsd run: {name} has no --protocol option (only experiments with a "
                  "protocol choice take it: E5)", file=sys.stderr)  # fmt: skip
            return 2
        if choices is not None and args.protocol not in choices:
            print(f"jaxsd run: {name} --protocol must be one of {', '.join(choices)}; got "
                  f"{args.protocol!r}", file=sys.stderr)  # fmt: skip
            return 2
        options["protocol"] = args.protocol
    if args.strata is not None:  # E2's strata per edge (its run's n); a one-line error else
        import inspect

        if name != "E2" or "n" not in inspect.signature(module.run).parameters:
            print(f"jaxsd run: {name} has no --strata option (only E2 takes it)",
                  file=sys.stderr)  # fmt: skip
            return 2
        if args.strata < 1:
            print(f"jaxsd run: E2 --strata must be >= 1; got {args.strata}", file=sys.stderr)
            return 2
        options["n"] = args.strata
    if args.medium:  # E7's intermediate size; a one-line error elsewhere
        if name != "E7":
            print(f"jaxsd run: {name} has no --medium option (only E7 takes it)",
                  file=sys.stderr)  # fmt: skip
            return 2
        if args.quick:
            print("jaxsd run: E7 --quick and --medium are two run sizes: choose one",
                  file=sys.stderr)  # fmt: skip
            return 2
        options["medium"] = True
    with _compilation_cache(None if args.no_cache else _cache_dir(args.cache_dir)):
        summary_path = module.run(out=args.out / name, quick=args.quick, **options)
    print(f"{name}: wrote {summary_path}")
    return 0


def _experiment_module(name: str):
    """The driver of experiment ``name`` (``experiments.<module>`` of :data:`EXPERIMENTS`), or
    a one-line message saying why it cannot be imported. The drivers are not in the
    installed package: an editable install (``pip install -e .``) puts the source
    checkout's root on the import path, so ``experiments`` imports from any folder; a wheel
    has no experiments."""
    module = EXPERIMENTS[name][0]
    try:
        driver = importlib.import_module(f"experiments.{module}")
    except ModuleNotFoundError as error:
        if error.name not in ("experiments", f"experiments.{module}"):
            raise  # the driver itself needs something that is missing
        return (f"the experiment drivers are not importable (no module {error.name!r}): they "
                "live in the experiments/ folder of jaxsd's source checkout and are not "
                "installed with the package. Run from a source checkout: clone the "
                "repository, `pip install -e \".[test]\"` in it (the README's install), then "
                f"`jaxsd run {name}` from any folder, or `python -m jaxsd run {name}` from the "
                "checkout's root")  # fmt: skip
    if not callable(getattr(driver, "run", None)):
        return (f"{driver.__name__} ({getattr(driver, '__file__', None)}) is not a jaxsd "
                "experiment driver (it has no run function); another package named "
                "'experiments' shadows the source checkout's")  # fmt: skip
    return driver


def _cache_command(args) -> int:
    """``jaxsd cache [--clear]``: the cache folder, its entries and size; --clear empties it."""
    import shutil

    path = _cache_dir(args.cache_dir)
    files = [f for f in path.rglob("*") if f.is_file()] if path.is_dir() else []
    size = sum(f.stat().st_size for f in files)
    if args.clear:
        if path.is_dir():
            shutil.rmtree(path)
        print(f"jaxsd cache: removed {len(files)} entries ({size / 1e6:.1f} MB) from {path}")
        return 0
    print(f"jaxsd cache: {path}: {len(files)} entries, {size / 1e6:.1f} MB "
          "(jaxsd cache --clear empties it)")  # fmt: skip
    return 0


def _cache_dir(given: Path | None) -> Path:
    """``--cache-dir``, else ``$JAXSD_CACHE_DIR``, else ``$XDG_CACHE_HOME/jaxsd/xla``
    (``~/.cache/jaxsd/xla``)."""
    from ._compile import default_cache_dir

    return default_cache_dir() if given is None else given


@contextlib.contextmanager
def _compilation_cache(path: Path | None):
    """:func:`jaxsd.setup_compilation` for one command (``None``: the cache off): an
    experiment or a scene file compiles a handful of large functions (seconds each, against
    a fraction of a second of solving); with the cache a second run loads them instead.
    The previous cache setting is restored afterwards, so an in-process caller (tests) is
    left as it was."""
    import jax

    from ._compile import setup_compilation
    from ._executables import EXECUTABLES

    previous = jax.config.jax_compilation_cache_dir
    previous_executables = EXECUTABLES.directory
    # XLA logs a warning line ("Assume version compatibility") for every executable loaded
    # from the cache; the command's own output is what a user should see. A JAX logging
    # level the user chose (JAX_LOGGING_LEVEL) is left alone.
    level = jax.config.jax_logging_level
    quiet = path is not None and "JAX_LOGGING_LEVEL" not in os.environ
    if quiet:
        jax.config.update("jax_logging_level", "ERROR")
    try:
        used = setup_compilation(path, cache=path is not None)
    except OSError as error:
        print(f"jaxsd: compilation cache off ({error})", file=sys.stderr)
        used = None
    try:
        yield
    finally:
        if quiet:
            jax.config.update("jax_logging_level", level)
        if used is not None:
            from jax.experimental.compilation_cache import compilation_cache

            jax.config.update("jax_compilation_cache_dir", previous)
            compilation_cache.reset_cache()
        if previous_executables is None:
            EXECUTABLES.disable()
        else:
            EXECUTABLES.enable(previous_executables)


# -- jaxsd simulate SCENE.toml -------------------------------------------------------------
def _add_simulate_parser(sub) -> None:
    simulate = sub.add_parser(
        "simulate",
        help="run one trajectory described by a scene file (TOML)",
        description="Run jaxsd.simulate on the scene, model, constraint, solver settings\n"
        "and stop conditions of a TOML scene file, in float64, and write\n"
        "OUT/STEM/trajectory.npz, trajectory.png, summary.json and a copy of the scene\n"
        "file (STEM: the file's name without .toml).",
        epilog=_SIMULATE_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    simulate.add_argument("scene_file", type=Path, metavar="SCENE.toml", help="scene file")
    simulate.add_argument(
        "--out", type=Path, default=Path("results"), help="output folder (default: results/)"
    )
    simulate.add_argument(
        "--check", action="store_true", help="validate the file and print the run; no solve"
    )
    simulate.add_argument("--t1", type=float, help="override the end time [solver] t1")
    simulate.add_argument(
        "--animate", action="store_true", help="also write trajectory.gif (or .mp4 via ffmpeg)"
    )
    simulate.add_argument("--no-plot", action="store_true", help="do not draw trajectory.png")
    simulate.add_argument(
        "--export", action="append", choices=EXPORT_FORMATS, default=[], metavar="FORMAT",
        help="also write the trajectory for a visualisation program: xyz (extended XYZ, "
        "trajectory.xyz: OVITO, ASE) or vtk (trajectory.pvd + trajectory/*.vtu: ParaView; "
        "needs meshio); may be given twice",
    )  # fmt: skip
    simulate.add_argument(
        "--overwrite", action="store_true",
        help="replace the outputs of an earlier run in OUT/STEM (and remove its stale ones)",
    )  # fmt: skip
    _add_cache_options(simulate)


def _fail(message: str) -> int:
    print(f"jaxsd simulate: {message}", file=sys.stderr)
    return 2


def _simulate_command(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)  # before the Scene's arrays are made
    from ._scenefile import ScenefileError, read_scene_file

    try:
        spec = read_scene_file(args.scene_file)
    except ScenefileError as error:
        return _fail(str(error))
    options = dict(spec.options)
    if args.t1 is not None:
        if not args.t1 > 0 or args.t1 == float("inf"):
            return _fail(f"--t1 must be a positive finite number, got {args.t1}")
        import numpy as np

        options["t1"] = args.t1
        options["ts"] = np.linspace(0.0, args.t1, len(options["ts"]))
    scene = spec.scene
    if args.check:
        stops = ", ".join(spec.stop_names) or "none"
        print(f"{args.scene_file}: OK: {scene.n_mobile} mobile and {scene.n_fixed} fixed "
              f"spheres, model {spec.model}, constraint {spec.constraint}, t1 = "
              f"{options['t1']:g}, {len(options['ts'])} save points, stops: {stops}")  # fmt: skip
        return 0
    if not args.no_plot or args.animate:
        try:
            from .plot import _matplotlib

            _matplotlib()
        except ImportError as error:
            return _fail(f"{error} (or pass --no-plot)")
    stem = args.scene_file.stem
    folder = args.out / stem
    # The output folder is checked (and made) before anything is compiled, so that an
    # impossible --out or an earlier run's outputs cost nothing (docs/cli.md, "Outputs").
    stale = _earlier_outputs(folder)
    if stale and not args.overwrite:
        return _fail(f"output folder {folder} holds the outputs of an earlier run "
                     f"({', '.join(stale)}); pass --overwrite to replace them, or choose "
                     "another --out")  # fmt: skip
    try:
        created = _prepare_folder(folder)
    except OSError as error:
        return _fail(str(error))
    import time

    start = time.perf_counter()
    try:
        trajectory = spec.simulate(**options)
        jax.block_until_ready(trajectory.position)
    except (ValueError, TypeError) as error:  # a combination the library refuses
        _remove_folders(created)
        return _fail(f"{args.scene_file}: {str(error).splitlines()[0]}")
    except KeyboardInterrupt:
        return _interrupted(created)
    wall = time.perf_counter() - start
    try:
        summary, removed = _write_outputs(args, spec, trajectory, folder, wall)
    except OSError as error:
        _remove_folders(created)
        return _fail(f"cannot write the outputs to {folder} (nothing written): {error}")
    except KeyboardInterrupt:
        return _interrupted(created)
    if stale:
        gone = f"; removed stale {', '.join(removed)}" if removed else ""
        print(f"{stem}: replaced the outputs of an earlier run in {folder}{gone}")
    ok = summary["result"] in ("successful", "event")
    stopped = f" ({summary['event']})" if summary["event"] else ""
    print(f"{stem}: {summary['result']}{stopped} at t = {summary['t_end']:.6g}, "
          f"{summary['steps']} steps, min gap {summary['min_gap']:.3g}, {wall:.1f} s; "
          f"wrote {folder}")  # fmt: skip
    if not ok:
        where = folder / "summary.json"
        message = f"the run ended with {summary['result']!r} at t = {summary['t_end']:.6g}"
        print(f"jaxsd simulate: {message}; see {where}", file=sys.stderr)
    return 0 if ok else 1


#: Every file ``jaxsd simulate`` writes into its output folder (``trajectory``: the folder of
#: the VTK frames that ``trajectory.pvd`` names).
OUTPUT_FILES = ("trajectory.npz", "trajectory.png", "trajectory.gif", "trajectory.mp4",
                "summary.json", "scene.toml", "trajectory.xyz", "trajectory.pvd",
                "trajectory")  # fmt: skip

#: ``--export`` formats -> the file each writes (``jaxsd._export``).
EXPORT_FORMATS = ("xyz", "vtk")


def _earlier_outputs(folder: Path) -> list[str]:
    """Names of :data:`OUTPUT_FILES` already in ``folder``."""
    if not folder.is_dir():
        return []
    return [name for name in OUTPUT_FILES if (folder / name).exists()]


def _prepare_folder(folder: Path) -> list[Path]:
    """Make ``folder`` (and its parents) and check that a file can be written there, before
    the run. Returns the folders made (removed again if the run ends with nothing written);
    raises OSError with a one-line message."""
    import tempfile

    if folder.exists() and not folder.is_dir():
        raise OSError(f"output folder {folder} exists and is not a folder")
    missing = [p for p in [folder, *folder.parents] if not p.exists()]
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OSError(f"cannot create output folder {folder}: {error}") from None
    created = [p for p in missing if p.is_dir()]
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        _remove_folders(created)
        raise OSError(f"cannot write to output folder {folder}: {error}") from None
    return created


def _interrupted(created) -> int:
    """Ctrl-C during ``jaxsd simulate``: remove what this run created, one line, exit 130."""
    _remove_folders(created)
    print("jaxsd simulate: interrupted; nothing written", file=sys.stderr)
    return 130


def _remove_folders(created: list[Path]) -> None:
    """Remove the folders :func:`_prepare_folder` made, innermost first, if still empty."""
    for path in created:
        try:
            path.rmdir()
        except OSError:
            break


def _write_outputs(args, spec, trajectory, folder: Path, wall: float) -> tuple[dict, list]:
    """trajectory.npz, summary.json, scene.toml, trajectory.png (and the animation), each
    written into a temporary folder inside ``folder`` and then renamed into place, so that
    a file that cannot be written leaves the earlier outputs as they were (OSError) and an
    interruption leaves nothing partial. Returns the summary and the names of the earlier
    outputs removed as stale (in :data:`OUTPUT_FILES` but not written by this run)."""
    import os
    import shutil
    import tempfile

    staging = Path(tempfile.mkdtemp(prefix=".jaxsd-writing-", dir=folder))
    try:
        summary = _write_files(args, spec, trajectory, staging, wall)
        for name in summary["files"]:
            if (staging / name).is_dir() and (folder / name).is_dir():
                shutil.rmtree(folder / name)  # a folder is not replaced by os.replace
            os.replace(staging / name, folder / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    removed = []
    for name in OUTPUT_FILES:
        if name not in summary["files"] and (folder / name).exists():
            if (folder / name).is_dir():
                shutil.rmtree(folder / name)
            else:
                (folder / name).unlink()
            removed.append(name)
    return summary, removed


def _write_files(args, spec, trajectory, folder: Path, wall: float) -> dict:
    """trajectory.npz, summary.json, scene.toml, trajectory.png (and the animation)."""
    import json
    import shutil

    import numpy as np

    from ._stops import Result
    from .plot import trajectory_path

    scene = spec.scene
    ts, position = np.asarray(trajectory.ts), np.asarray(trajectory.position)
    keep = np.isfinite(ts) & np.all(np.isfinite(position), axis=(1, 2))
    path_ts, path = trajectory_path(trajectory)
    code, event = int(trajectory.result), int(trajectory.event)
    stats = {
        name: int(getattr(trajectory, name))
        for name in ("num_steps", "num_accepted_steps", "num_rejected_steps", "overlap_steps")
    }
    data = dict(
        ts=ts[keep], position=position[keep], t_end=float(trajectory.t_end),
        end_position=path[-1] if len(path) else np.full(scene.mobile.shape, np.nan),
        result=code, result_name=Result.name(code), event=event,
        min_gap=float(trajectory.min_gap), max_overlap=float(trajectory.max_overlap),
        mobile_start=np.asarray(scene.mobile), fixed=np.asarray(scene.fixed),
        radius=np.asarray(scene.radius), flow=np.asarray(scene.flow), **stats,
    )  # fmt: skip
    if trajectory.velocity is not None:
        for name in ("velocity", "angular_velocity", "gluing_force", "gluing_torque"):
            data[name] = np.asarray(getattr(trajectory, name))[keep]
    np.savez(folder / "trajectory.npz", **data)
    shutil.copyfile(args.scene_file, folder / "scene.toml")
    files = ["trajectory.npz", "scene.toml", "summary.json"]
    if not args.no_plot:
        from matplotlib.figure import Figure

        from .plot import plot_trajectory

        figure = Figure(figsize=(7.0, 5.0), layout="constrained")
        ax = figure.add_subplot()
        title = spec.description or args.scene_file.name
        plot_trajectory(trajectory, scene, ax=ax, title=title)
        figure.savefig(folder / "trajectory.png", dpi=130)
        files.append("trajectory.png")
    if args.animate:
        from .plot import animate_trajectory

        written = animate_trajectory(trajectory, scene, folder / "trajectory.gif")
        files.append(written.name)
    from ._export import FORMATS, frame_folder

    for format in dict.fromkeys(args.export):  # each format once, in the order given
        written = trajectory.export(folder / f"trajectory{FORMATS[format]}", scene,
                                    format=format)  # fmt: skip
        files.append(written.name)
        if format == "vtk":
            files.append(frame_folder(written).name)
    summary = dict(
        scene_file=str(args.scene_file), description=spec.description,
        bed_file=None if spec.bed_file is None else str(spec.bed_file),
        result=Result.name(code),
        event=spec.stop_names[event] if code == Result.event and 0 <= event else None,
        t_end=float(trajectory.t_end), t1=float(spec.options["t1"] if args.t1 is None
                                                else args.t1),
        steps=stats["num_steps"], accepted_steps=stats["num_accepted_steps"],
        rejected_steps=stats["num_rejected_steps"], min_gap=float(trajectory.min_gap),
        max_overlap=float(trajectory.max_overlap), overlap_steps=stats["overlap_steps"],
        n_mobile=scene.n_mobile, n_fixed=scene.n_fixed, model=str(spec.model),
        constraint=str(spec.constraint), start_position=np.asarray(scene.mobile).tolist(),
        end_position=np.asarray(data["end_position"]).tolist(),
        end_time=float(path_ts[-1]) if len(path_ts) else None,
        wall_time_s=round(wall, 3), files=sorted(files), units=UNITS,
        jaxsd_version=_version(), git_revision=_git_revision(),
        command_line=getattr(args, "command_line", None), working_directory=str(Path.cwd()),
    )  # fmt: skip
    (folder / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


#: The units of every number in summary.json and trajectory.npz (docs/physics.md, "Units").
UNITS = {
    "length": "the unit of the scene file's coordinates and radii (sphere radius 1 by "
    "default: lengths in sphere radii)",
    "viscosity": "mu = 1",
    "velocity": "the unit of [scene] flow (ambient speed 1 by default)",
    "time": "length / velocity (a / U for radius a and ambient speed U)",
    "force": "mu * length * velocity (forces exerted by the spheres on the fluid)",
    "torque": "mu * length^2 * velocity",
}


def _version() -> str:
    from . import __version__

    return __version__


def _git_revision() -> str | None:
    """The commit of the git checkout jaxsd runs from (``HEAD``, with ``-dirty`` when the
    checkout has uncommitted changes), or None when jaxsd is not run from a git checkout
    of its own (an installed wheel, no git)."""
    import subprocess

    root = Path(__file__).resolve().parent.parent

    def git(*arguments):
        return subprocess.run(
            ["git", "--no-optional-locks", "-C", str(root), *arguments],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip

    try:
        if Path(git("rev-parse", "--show-toplevel")).resolve() != root:
            return None  # jaxsd installed inside some other repository
        revision = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None
    return revision + ("-dirty" if dirty else "")


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
