"""Generate docs/api.md, the API reference, from the docstrings of the public names.

The public names are ``jaxsd.__all__`` when the package defines it, else every name that
``jaxsd/__init__.py`` re-exports without a leading underscore (modules excluded), plus
``jaxsd.scenes.__all__`` and ``jaxsd.plot.__all__``. For each: its signature (standard
library ``inspect``) and its docstring; for a class also its own public methods and
properties. Names are grouped by topic (``GROUPS``); a name that no group lists is put in
the group of the module that defines it (``MODULE_GROUPS``), or under "Other".

Usage::

    python docs/gen_api.py            # (re)write docs/api.md
    python docs/gen_api.py --check    # exit 1 if docs/api.md is not up to date

tests/test_docs.py runs the check. The output depends only on the code (no memory
addresses, no terminal width), so it is the same on every machine with the same sources.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import io
import os
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUTPUT = ROOT / "docs" / "api.md"

#: (title, one-line introduction, names) in reading order. ``scenes.X`` / ``plot.X`` are the
#: functions of those modules.
GROUPS = [
    (
        "Scenes",
        "What is simulated: mobile and fixed spheres, the ambient flow, prescribed motion of "
        "bed spheres, and the reference geometries of Lee & Koplik's study (`jaxsd.scenes`).",
        ["Scene", "Oscillation", "module:scenes"],
    ),
    (
        "Models",
        "The hydrodynamic model levels (strategy objects), the contact model, the choice of "
        "a setting by accuracy, and what the models compute: the two-sphere scalars and the "
        "resistance matrix.",
        [
            "StokesianDynamics",
            "RotnePragerYamakawa",
            "StokesDrag",
            "Repulsion",
            "settings_for",
            "resistance_scalars",
            "resistance_matrix",
            "grand_resistance_matrix",
            "ResistanceDiagnostics",
        ],
    ),
    (
        "Constraints",
        "How the fixed spheres are held in place, and one velocity evaluation.",
        ["DirectElimination", "GluingForces", "velocities", "Velocities"],
    ),
    (
        "Dynamics",
        "Trajectories: the diffrax solve, stop conditions, result codes.",
        ["simulate", "simulate_batch", "Trajectory", "CrossPlane", "LeaveBox", "Trapped", "Result"],
    ),
    ("Analysis", "Quantities read off a trajectory.", ["waiting_time"]),
    (
        "Streamlines",
        "Channel choice, stagnation points and dividing streamlines (E1, E2).",
        [
            "DividingProblem",
            "dividing_offset",
            "dividing_offset_bisection",
            "stagnation_angle",
            "channel_2d11",
            "channel_3d13",
        ],
    ),
    (
        "Scale-out",
        "Sweeps in chunks with progress, sharded over devices (docs/scale-out.md), and "
        "fast first calls (the persistent compilation cache).",
        ["chunked_vmap", "sharded_vmap", "setup_compilation", "default_cache_dir"],
    ),
    (
        "Files and command line",
        "Scene files (TOML, format in docs/cli.md) and the `jaxsd` command.",
        ["SceneFile", "ScenefileError", "read_scene_file", "cli:"],
    ),
    (
        "Plots",
        "Figures of scenes and trajectories (`jaxsd.plot`; matplotlib is an optional extra).",
        ["module:plot"],
    ),
]

#: Group of a public name that GROUPS does not list, by the module that defines it.
MODULE_GROUPS = {
    "jaxsd._scene": "Scenes",
    "jaxsd.scenes": "Scenes",
    "jaxsd._models": "Models",
    "jaxsd._resistance": "Models",
    "jaxsd._mobility": "Models",
    "jaxsd._twobody": "Models",
    "jaxsd._contact": "Models",
    "jaxsd._settings": "Models",
    "jaxsd._constraint": "Constraints",
    "jaxsd._velocities": "Constraints",
    "jaxsd._dynamics": "Dynamics",
    "jaxsd._stops": "Dynamics",
    "jaxsd._trajectory": "Dynamics",
    "jaxsd._analysis": "Analysis",
    "jaxsd._streamline": "Streamlines",
    "jaxsd._progress": "Scale-out",
    "jaxsd._sharding": "Scale-out",
    "jaxsd._scenefile": "Files and command line",
    "jaxsd._cli": "Files and command line",
    "jaxsd.plot": "Plots",
}

#: Width of the command-line help (argparse reads the terminal width otherwise).
HELP_COLUMNS = 100

_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
_FORWARD_REF = re.compile(r"ForwardRef\('([^']*)'\)")


def public_names(package) -> list[str]:
    """The public names of ``jaxsd``: ``__all__`` if defined, else the re-exports."""
    names = getattr(package, "__all__", None)
    if names is None:
        names = [n for n in vars(package) if not n.startswith("_")]
    return sorted(n for n in names if not inspect.ismodule(getattr(package, n)))


def documented_objects():
    """[(qualified name, object)] of everything the reference documents (top-level names,
    ``jaxsd.scenes`` and ``jaxsd.plot`` functions)."""
    import jaxsd

    out = [(f"jaxsd.{n}", getattr(jaxsd, n)) for n in public_names(jaxsd)]
    for module in (jaxsd.scenes, jaxsd.plot):
        out += [(f"{module.__name__}.{n}", getattr(module, n)) for n in module.__all__]
    return out


def own_docstring(obj) -> str | None:
    """The object's own docstring (for a class: not inherited and not the placeholder that
    ``dataclasses`` writes), cleaned by ``inspect.cleandoc``; None if it has none."""
    if inspect.isclass(obj):
        doc = obj.__dict__.get("__doc__")
        if doc and doc.startswith(obj.__name__ + "(") and "\n" not in doc.strip():
            doc = None  # dataclasses' generated "Name(field, ...)"
    else:
        doc = getattr(obj, "__doc__", None)
    return inspect.cleandoc(doc) if doc and doc.strip() else None


def _format_annotation(annotation) -> str:
    if isinstance(annotation, str):
        return annotation
    return _FORWARD_REF.sub(r"\1", inspect.formatannotation(annotation))


def _format_default(value, module) -> str:
    text = repr(value)
    if "<" in text and module is not None:
        # An object without a readable repr (e.g. an optax optimiser): name the module-level
        # constant it is, if any.
        for name, candidate in vars(module).items():
            if candidate is value and not name.startswith("__"):
                return name
    return _ADDRESS.sub("", text)


def format_signature(obj) -> str:
    """``(a, b=1, *, c: int = 2) -> T``, stable across runs (no memory addresses)."""
    try:
        signature = inspect.signature(obj)
    except (TypeError, ValueError):
        return ""
    module = sys.modules.get(getattr(obj, "__module__", None) or "")
    parts, star_done, slash = [], False, False
    for p in signature.parameters.values():
        if p.kind is p.POSITIONAL_ONLY:
            slash = True
        elif slash:
            parts.append("/")
            slash = False
        if p.kind is p.KEYWORD_ONLY and not star_done:
            parts.append("*")
            star_done = True
        if p.kind is p.VAR_POSITIONAL:
            star_done = True
            text = f"*{p.name}"
        elif p.kind is p.VAR_KEYWORD:
            text = f"**{p.name}"
        else:
            text = p.name
        if p.annotation is not p.empty:
            text += f": {_format_annotation(p.annotation)}"
        if p.default is not p.empty:
            default = _format_default(p.default, module)
            text += f" = {default}" if p.annotation is not p.empty else f"={default}"
        parts.append(text)
    if slash:
        parts.append("/")
    text = "(" + ", ".join(parts) + ")"
    if signature.return_annotation is not signature.empty:
        text += f" -> {_format_annotation(signature.return_annotation)}"
    return text


def _members(cls):
    """(name, kind, object) of the public methods and properties a class defines itself
    (inherited docstrings of overridden methods are used by :func:`inspect.getdoc`)."""
    out = []
    for name, value in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(value, property):
            out.append((name, "property", value.fget))
        elif isinstance(value, classmethod | staticmethod):
            out.append((name, "method", getattr(cls, name)))
        elif inspect.isfunction(value) or callable(getattr(value, "__wrapped__", None)):
            out.append((name, "method", getattr(cls, name)))
    return out


def _doc_block(doc: str | None) -> list[str]:
    if doc is None:
        return ["*(no docstring)*", ""]
    return ["```text", doc, "```", ""]


def _anchor(qualname: str) -> str:
    return re.sub(r"[^a-z0-9_-]", "", qualname.lower().replace(" ", "-"))


def _contents_link(qualname: str) -> str:
    if qualname == "cli:":
        return "the `jaxsd` command"
    return f"[`{qualname.removeprefix('jaxsd.')}`](#{_anchor(qualname)})"


def render_object(qualname: str, obj) -> list[str]:
    """Markdown for one documented name."""
    short = qualname.rsplit(".", 1)[-1]
    lines = [f"### `{qualname}`", ""]
    if inspect.isclass(obj):
        bases = [b.__name__ for b in obj.__bases__ if b is not object]
        base_text = f"({', '.join(bases)})" if issubclass(obj, BaseException) else ""
        signature = "" if issubclass(obj, BaseException) else format_signature(obj)
        lines += ["```python", f"class {short}{base_text}{signature}", "```", ""]
        lines += _doc_block(own_docstring(obj))
        for name, kind, member in _members(obj):
            doc = inspect.getdoc(member)
            if not doc:  # undocumented strategy-interface hooks (solve, cond_fn, ...)
                continue
            if kind == "property":
                lines.append(f"**`{short}.{name}`** (property)")
            else:
                lines.append(f"**`{short}.{name}{format_signature(member)}`**")
            lines += [""] + _doc_block(inspect.cleandoc(doc))
    else:
        lines += ["```python", f"{short}{format_signature(obj)}", "```", ""]
        lines += _doc_block(own_docstring(obj))
    return lines


def _cli_help() -> list[str]:
    from jaxsd import _cli

    previous = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = str(HELP_COLUMNS)
    try:
        parser = _cli._parser()
        sections = [("jaxsd --help", parser)]
        for action in parser._subparsers._group_actions:  # the sub-commands, in order
            for name, sub in action.choices.items():
                sections.append((f"jaxsd {name} --help", sub))
        lines = ["### The `jaxsd` command", ""]
        for title, sub in sections:
            buffer = io.StringIO()
            with contextlib.redirect_stdout(buffer):
                sub.print_help()
            lines += [f"`{title}`:", "", "```text", buffer.getvalue().rstrip(), "```", ""]
        return lines
    finally:
        if previous is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = previous


def render() -> str:
    """The whole of docs/api.md."""
    import jaxsd

    objects = dict(documented_objects())
    titles = [title for title, _, _ in GROUPS] + ["Other"]
    entries: dict[str, list[str]] = {title: [] for title in titles}
    listed = set()
    for title, _, names in GROUPS:
        for name in names:
            if name.startswith("module:"):
                module = getattr(jaxsd, name.split(":", 1)[1])
                found = [f"{module.__name__}.{n}" for n in module.__all__]
            elif name == "cli:":
                found = ["cli:"]
            else:
                found = [f"jaxsd.{name}"] if f"jaxsd.{name}" in objects else []
            entries[title] += found
            listed.update(found)
    for qualname, obj in objects.items():
        if qualname not in listed:
            module = getattr(obj, "__module__", "") or ""
            group = next(
                (g for m, g in MODULE_GROUPS.items() if module == m or module.startswith(m + ".")),
                "Other",
            )
            entries[group].append(qualname)

    intro = {title: text for title, text, _ in GROUPS}
    intro["Other"] = "Public names not yet placed in a group (add them to GROUPS)."
    lines = [
        "# jaxsd API reference",
        "",
        "Generated from the docstrings by `docs/gen_api.py` (do not edit by hand: run",
        "`python docs/gen_api.py` after changing a public name or its docstring;",
        "`tests/test_docs.py` checks that this file is up to date). Public names are those",
        "re-exported by `jaxsd/__init__.py`, plus the functions of `jaxsd.scenes` and",
        "`jaxsd.plot`. Conventions (units, orderings, normalisations) are in",
        "`docs/physics.md` and `docs/ARCHITECTURE.md`; these public names are kept stable.",
        "",
        "x64 is never switched on by `import jaxsd`: call",
        '`jax.config.update("jax_enable_x64", True)` first for float64.',
        "",
        "## Contents",
        "",
    ]
    for title in titles:
        if not entries[title]:
            continue
        names = ", ".join(_contents_link(q) for q in entries[title])
        lines.append(f"* **{title}**: {names}")
    lines.append("")
    for title in titles:
        if not entries[title]:
            continue
        lines += [f"## {title}", "", intro[title], ""]
        modules_seen = set()
        for qualname in entries[title]:
            if qualname == "cli:":
                lines += _cli_help()
                continue
            module_name = qualname.rsplit(".", 1)[0]
            if module_name in ("jaxsd.scenes", "jaxsd.plot") and module_name not in modules_seen:
                modules_seen.add(module_name)
                module = sys.modules[module_name]
                lines += [f"Module `{module_name}`:", ""] + _doc_block(own_docstring(module))
            lines += render_object(qualname, objects[qualname])
    return "\n".join(lines).rstrip() + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if api.md is stale")
    args = parser.parse_args(argv)
    text = render()
    if args.check:
        current = OUTPUT.read_text() if OUTPUT.exists() else ""
        if current != text:
            print(f"{OUTPUT} is out of date: run python docs/gen_api.py", file=sys.stderr)
            return 1
        return 0
    OUTPUT.write_text(text)
    print(f"wrote {OUTPUT}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    raise SystemExit(main())
