"""Figures of scenes and trajectories: spheres to scale, paths, animations.

Everything is drawn in a 2-D projection (``plane="xy"`` by default, or ``"xz"``, ``"yz"``)
with equal aspect, so a sphere of radius a is a circle of radius a. matplotlib is an optional
dependency (``pip install 'jaxsd[plot]'``), imported only when a function here is called.

* :func:`draw_spheres` -- circles for sphere centres and radii, on an existing axes;
* :func:`plot_trajectory` -- the fixed bed (grey), each mobile sphere's path (coloured), its
  start (dashed outline) and end (filled) drawn to scale;
* :func:`animate_trajectory` -- the same as a GIF (Pillow) or MP4 (ffmpeg);
* :func:`trajectory_path` -- the finite part of a trajectory as NumPy arrays (the saved
  points up to the end of the run, plus the end point itself when a stop fired between two
  save times);
* :func:`draw_cells` -- the outlines of periodic cells (a scene with ``box`` set).

A periodic scene (``Scene(..., box=...)``) is drawn with its cell: the trajectory is
unwrapped, so :func:`plot_trajectory` outlines every cell the paths pass through (in the
projection plane) and draws the bed's periodic image in each of them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["draw_spheres", "draw_cells", "plot_trajectory", "animate_trajectory", "trajectory_path"]

_PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2), "yx": (1, 0), "zx": (2, 0), "zy": (2, 1)}

#: Colour of the fixed spheres.
FIXED_COLOR = "0.72"


def _matplotlib():
    """Import matplotlib lazily, with a message that says how to get it."""
    try:
        import matplotlib
        import matplotlib.animation  # noqa: F401
        import matplotlib.collections  # noqa: F401
        import matplotlib.patches  # noqa: F401
    except ImportError as error:
        raise ImportError(
            "jaxsd.plot needs matplotlib, an optional dependency: pip install 'jaxsd[plot]' "
            "(or pip install matplotlib)"
        ) from error
    return matplotlib


def _axes_of(plane: str) -> tuple[int, int]:
    if plane not in _PLANES:
        raise ValueError(f"plane must be one of {', '.join(_PLANES)}; got {plane!r}")
    return _PLANES[plane]


def _radii(radius, count: int) -> np.ndarray:
    radius = np.asarray(radius, dtype=float)
    if radius.ndim == 0:
        return np.full(count, float(radius))
    if radius.shape != (count,):
        raise ValueError(f"radius must be a scalar or have shape ({count},), got {radius.shape}")
    return radius


def draw_spheres(
    ax, centres, radius=1.0, *, plane: str = "xy", facecolor=FIXED_COLOR, edgecolor="0.35",
    linewidth: float = 0.8, alpha: float = 1.0, zorder: float = 1.0, **kwargs
):  # fmt: skip
    """Draw spheres to scale as circles in a 2-D projection and set an equal aspect.

    Arguments:
        ax: a matplotlib ``Axes``.
        centres: (n, 3) sphere centres.
        radius: a scalar or (n,) radii.
        plane: projection plane, ``"xy"`` (default), ``"xz"`` or ``"yz"`` (first letter
            horizontal).
        facecolor, edgecolor, linewidth, alpha, zorder, kwargs: passed to matplotlib's
            ``PatchCollection`` (e.g. ``linestyle="--"``, ``label=``).

    Returns:
        The ``PatchCollection`` added to ``ax``.
    """
    matplotlib = _matplotlib()
    i, j = _axes_of(plane)
    centres = np.asarray(centres, dtype=float).reshape(-1, 3)
    radii = _radii(radius, len(centres))
    circles = [
        matplotlib.patches.Circle((c[i], c[j]), a) for c, a in zip(centres, radii, strict=True)
    ]
    collection = matplotlib.collections.PatchCollection(
        circles, facecolor=facecolor, edgecolor=edgecolor, linewidth=linewidth, alpha=alpha,
        zorder=zorder, **kwargs,
    )  # fmt: skip
    ax.add_collection(collection, autolim=True)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    return collection


def draw_cells(
    ax, box, cells=((0, 0, 0),), *, plane: str = "xy", edgecolor="0.45", linestyle="--",
    linewidth: float = 0.8, zorder: float = 0.5, **kwargs
):  # fmt: skip
    """Outline periodic cells of side ``box`` = (Lx, Ly, Lz) as rectangles in a 2-D projection.

    Cell (i, j, k) is the box [i Lx, (i + 1) Lx) x [j Ly, (j + 1) Ly) x [k Lz, (k + 1) Lz)
    (the base cell (0, 0, 0) holds the centres of ``jaxsd.scenes.cubic_array`` and
    ``random_packing``); cells that project onto the same rectangle are drawn once.

    Arguments:
        ax: a matplotlib ``Axes``.
        box: (Lx, Ly, Lz), e.g. ``scene.box``.
        cells: integer cell indices (k, 3) (default: the base cell alone).
        plane: projection plane, as for :func:`draw_spheres`.
        edgecolor, linestyle, linewidth, zorder, kwargs: passed to matplotlib's
            ``PatchCollection``.

    Returns:
        The ``PatchCollection`` of the rectangles added to ``ax``.
    """
    matplotlib = _matplotlib()
    i, j = _axes_of(plane)
    box = np.asarray(box, dtype=float).reshape(-1)
    if box.shape != (3,) or not np.all(np.isfinite(box) & (box > 0.0)):
        raise ValueError(f"box must be three positive side lengths (Lx, Ly, Lz), got {box}")
    cells = np.asarray(cells, dtype=int).reshape(-1, 3)
    corners = sorted({(int(c[i]), int(c[j])) for c in cells})
    rectangles = [
        matplotlib.patches.Rectangle((p * box[i], q * box[j]), box[i], box[j]) for p, q in corners
    ]
    collection = matplotlib.collections.PatchCollection(
        rectangles, facecolor="none", edgecolor=edgecolor, linestyle=linestyle,
        linewidth=linewidth, zorder=zorder, **kwargs,
    )  # fmt: skip
    ax.add_collection(collection, autolim=True)
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    return collection


def _visited_cells(paths, box) -> np.ndarray:
    """Integer indices (k, 3) of the periodic cells the centres of ``paths`` pass through
    (the base cell always included)."""
    box = np.asarray(box, dtype=float)
    points = [np.asarray(path).reshape(-1, 3) for path in paths if len(path)]
    visited = [np.zeros((1, 3), dtype=int)]
    visited += [np.floor(p / box).astype(int) for p in points]
    return np.unique(np.concatenate(visited), axis=0)


def _single(trajectory, index: int):
    """Member ``index`` of a batched trajectory (every array leaf indexed)."""
    import types

    import equinox as eqx
    import jax

    if np.ndim(trajectory.ts) == 1:
        return trajectory
    if isinstance(trajectory, eqx.Module):
        return jax.tree_util.tree_map(
            lambda leaf: leaf[index] if hasattr(leaf, "ndim") and leaf.ndim >= 1 else leaf,
            trajectory,
        )
    t_end = getattr(trajectory, "t_end", None)
    return types.SimpleNamespace(
        ts=np.asarray(trajectory.ts)[index],
        position=np.asarray(trajectory.position)[index],
        t_end=None if t_end is None else np.asarray(t_end)[index],
    )


def trajectory_path(trajectory) -> tuple[np.ndarray, np.ndarray]:
    """The finite part of a (single, unbatched) trajectory.

    Save times after the end of a run are ``inf`` (diffrax's convention); they are dropped.
    When the run ended (a stop condition) after the last finite save time, the end point
    ``(t_end, position_at(t_end))`` is appended from the dense output if there is one.

    Arguments:
        trajectory: a :class:`jaxsd.Trajectory`, or any object with ``.ts`` (T,) and
            ``.position`` (T, n, 3) (and optionally ``.t_end``).

    Returns:
        ``(ts (T',), position (T', n, 3))`` as NumPy arrays.
    """
    ts = np.asarray(trajectory.ts, dtype=float)
    position = np.asarray(trajectory.position, dtype=float)
    if ts.ndim != 1 or position.ndim != 3:
        raise ValueError(
            f"trajectory_path needs one trajectory (ts (T,), position (T, n, 3)); got ts "
            f"{ts.shape} and position {position.shape} (index a batch first)"
        )
    keep = np.isfinite(ts) & np.all(np.isfinite(position), axis=(1, 2))
    ts, position = ts[keep], position[keep]
    t_end = getattr(trajectory, "t_end", None)
    t_end = None if t_end is None else float(t_end)
    later = t_end is not None and np.isfinite(t_end) and (len(ts) == 0 or t_end > ts[-1])
    if later and getattr(getattr(trajectory, "solution", None), "interpolation", None):
        end = np.asarray(trajectory.position_at(t_end), dtype=float)
        if np.all(np.isfinite(end)):
            ts = np.append(ts, t_end)
            position = np.concatenate([position, end[None]])
    return ts, position


def _paths(trajectory) -> list[np.ndarray]:
    """(T, n, 3) finite positions of each member of a trajectory (batched or not)."""
    ts = np.asarray(trajectory.ts)
    if ts.ndim == 1:
        return [trajectory_path(trajectory)[1]]
    return [trajectory_path(_single(trajectory, b))[1] for b in range(ts.shape[0])]


def _colors(count: int):
    matplotlib = _matplotlib()
    cmap = matplotlib.colormaps["tab10"]
    return [cmap(k % 10) for k in range(count)]


def _fixed_centres(scene, t=0.0) -> np.ndarray:
    if hasattr(scene, "fixed_position"):
        return np.asarray(scene.fixed_position(t), dtype=float)
    return np.asarray(scene.fixed, dtype=float)


def plot_trajectory(
    trajectory, scene, ax=None, *, plane: str = "xy", colors=None, show_start: bool = True,
    show_end: bool = True, linewidth: float = 1.5, title: str | None = None,
    periodic_images: bool = True,
):  # fmt: skip
    """The bed and the mobile spheres' paths, to scale, in one 2-D projection.

    Fixed spheres are grey discs (at t = 0 if they move); each mobile sphere's centre path is
    a coloured line, its start a dashed outline and its end a filled disc of its radius.
    A batched trajectory (from :func:`jaxsd.simulate_batch` or ``jax.vmap``) draws every
    member's paths; ``colors`` then cycles over the members. A periodic scene (``box``
    set) is drawn with the outline of its cell (:func:`draw_cells`) and, as its
    trajectories are unwrapped, with every cell the paths pass through, the bed's image
    in each (``periodic_images=False``: the base cell and the bed as given only).

    Arguments:
        trajectory: a :class:`jaxsd.Trajectory` (single or batched).
        scene: the :class:`jaxsd.Scene` it was run on (radii, the bed).
        ax: matplotlib ``Axes`` (default: a new figure).
        plane: ``"xy"`` (default), ``"xz"`` or ``"yz"``.
        colors: one matplotlib colour per mobile sphere (per member for a batch).
        show_start, show_end: draw the spheres at the start and end of each path.
        linewidth: path line width.
        title: axes title.
        periodic_images: with a box, draw the cells the paths visit and the bed's image in
            each (default True).

    Returns:
        The ``Axes``.
    """
    _matplotlib()
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(6.4, 4.8), layout="constrained")
    i, j = _axes_of(plane)
    radius = np.asarray(scene.radius, dtype=float)
    n = int(np.asarray(scene.mobile).shape[0])
    mobile_radius, fixed_radius = radius[:n], radius[n:]
    fixed = _fixed_centres(scene)
    paths = _paths(trajectory)
    box = getattr(scene, "box", None)
    cells = np.zeros((1, 3), dtype=int)
    if box is not None and periodic_images:
        cells = _visited_cells(paths, box)
    shifts = cells * np.asarray(box if box is not None else (0.0, 0.0, 0.0), dtype=float)
    if len(fixed):
        images = (fixed[None] + shifts[:, None]).reshape(-1, 3)
        draw_spheres(ax, images, np.tile(fixed_radius, len(shifts)), plane=plane, zorder=1)
    if box is not None:
        draw_cells(ax, box, cells, plane=plane)
    batched = len(paths) > 1 or np.ndim(trajectory.ts) > 1
    colors = list(colors) if colors is not None else _colors(len(paths) if batched else n)
    for b, path in enumerate(paths):
        for k in range(n):
            color = colors[(b if batched else k) % len(colors)]
            if len(path) == 0:
                continue
            label = f"mobile {k}" if not batched else (f"run {b}" if k == 0 else None)
            ax.plot(path[:, k, i], path[:, k, j], color=color, lw=linewidth, label=label,
                    zorder=3)  # fmt: skip
            if show_start:
                draw_spheres(ax, path[0, k], mobile_radius[k], plane=plane, facecolor="none",
                             edgecolor=color, linestyle="--", zorder=2)  # fmt: skip
            if show_end:
                draw_spheres(ax, path[-1, k], mobile_radius[k], plane=plane, facecolor=color,
                             edgecolor="0.2", alpha=0.85, zorder=4)  # fmt: skip
    ax.set_xlabel(plane[0])
    ax.set_ylabel(plane[1])
    if title is not None:
        ax.set_title(title)
    ax.autoscale_view()
    return ax


def _writer_for(path: Path, fps: int):
    """(writer, path): PillowWriter for .gif if Pillow is there, else ffmpeg MP4."""
    matplotlib = _matplotlib()
    writers = matplotlib.animation.writers
    suffix = path.suffix.lower()
    has_pillow, has_ffmpeg = writers.is_available("pillow"), writers.is_available("ffmpeg")
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"animation path must end in .gif or .mp4, got {path.name!r}")
    if suffix == ".gif" and has_pillow:
        return matplotlib.animation.PillowWriter(fps=fps), path
    if has_ffmpeg:
        return matplotlib.animation.FFMpegWriter(fps=fps), path.with_suffix(".mp4")
    if suffix == ".mp4":
        raise RuntimeError(f"cannot write {path}: MP4 needs ffmpeg on the PATH (not found)")
    raise RuntimeError(
        f"cannot write {path}: a GIF needs Pillow (pip install pillow) and an MP4 needs "
        "ffmpeg on the PATH; neither was found"
    )


def animate_trajectory(
    trajectory, scene, path, *, plane: str = "xy", fps: int = 20, frames: int = 120,
    trail: bool = True, dpi: int = 80,
) -> Path:  # fmt: skip
    """Write an animation of a (single) trajectory: the bed, the mobile spheres to scale
    moving along their paths (fixed spheres with a prescribed motion move too).

    Arguments:
        trajectory: a :class:`jaxsd.Trajectory` (not batched).
        scene: its :class:`jaxsd.Scene`.
        path: output file, ``.gif`` (Pillow; falls back to ``.mp4`` with ffmpeg if Pillow is
            missing) or ``.mp4`` (ffmpeg).
        plane: ``"xy"`` (default), ``"xz"`` or ``"yz"``.
        fps: frames per second.
        frames: at most this many frames, taken evenly from the saved points.
        trail: draw each path up to the current frame.
        dpi: resolution.

    Returns:
        The path written (its suffix may be ``.mp4`` after the fallback).

    Raises:
        RuntimeError: neither Pillow nor ffmpeg is available.
    """
    matplotlib = _matplotlib()
    from matplotlib.figure import Figure

    writer, path = _writer_for(Path(path), fps)
    i, j = _axes_of(plane)
    ts, position = trajectory_path(trajectory)
    if len(ts) == 0:
        raise ValueError("the trajectory has no finite points to animate")
    picks = np.unique(np.linspace(0, len(ts) - 1, min(frames, len(ts))).round().astype(int))
    radius = np.asarray(scene.radius, dtype=float)
    n = position.shape[1]
    figure = Figure(figsize=(6.4, 4.8), dpi=dpi, layout="constrained")
    ax = figure.add_subplot()
    plot_trajectory(trajectory, scene, ax=ax, plane=plane, show_end=False, linewidth=0.6)
    for line in ax.lines:
        line.set_alpha(0.25)
    colors = _colors(n)
    moving = tuple(getattr(scene, "moving_fixed", ()))
    fixed_patches = {}
    for index in moving:
        centre = _fixed_centres(scene)[index]
        patch = matplotlib.patches.Circle((centre[i], centre[j]), radius[n + index],
                                          facecolor="0.45", edgecolor="0.2", zorder=2)  # fmt: skip
        fixed_patches[index] = ax.add_patch(patch)
    spheres = [
        ax.add_patch(
            matplotlib.patches.Circle(
                (position[0, k, i], position[0, k, j]),
                radius[k],
                facecolor=colors[k],
                edgecolor="0.2",
                zorder=4,
            )
        )  # fmt: skip
        for k in range(n)
    ]
    trails = [ax.plot([], [], color=colors[k], lw=1.5, zorder=3)[0] for k in range(n)]
    label = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top")
    moving_artists = [*spheres, *trails, label, *fixed_patches.values()]

    def update(frame):
        for k in range(n):
            spheres[k].center = (position[frame, k, i], position[frame, k, j])
            if trail:
                trails[k].set_data(position[: frame + 1, k, i], position[: frame + 1, k, j])
        if fixed_patches:
            centres = _fixed_centres(scene, ts[frame])
            for index, patch in fixed_patches.items():
                patch.center = (centres[index, i], centres[index, j])
        label.set_text(f"t = {ts[frame]:.3g}")
        return moving_artists

    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(writer, matplotlib.animation.PillowWriter):
        _write_gif(figure, ax, moving_artists, update, picks, path, fps)
        return path
    animation = matplotlib.animation.FuncAnimation(figure, update, frames=picks, blit=False)
    animation.save(str(path), writer=writer, dpi=dpi)
    return path


def _write_gif(figure, ax, moving_artists, update, picks, path: Path, fps: int) -> None:
    """The GIF frames by blitting: the still part (axes, ticks, bed, faint paths) is drawn
    once, each frame draws only the moving artists over a copy of it. A full redraw per
    frame (what ``FuncAnimation.save`` does) spends most of its time laying out the tick
    labels again: ~0.1 s a frame. Measured for 120 frames of a two-sphere run, the whole
    ``animate_trajectory`` call: 12.7 s that way, 2.7 s this way (drawing the path and
    encoding the GIF included)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    canvas = FigureCanvasAgg(figure)
    for artist in moving_artists:
        artist.set_animated(True)
    canvas.draw()
    still = canvas.copy_from_bbox(figure.bbox)
    images = []
    for frame in picks:
        update(frame)
        canvas.restore_region(still)
        for artist in moving_artists:
            ax.draw_artist(artist)
        images.append(Image.fromarray(np.asarray(canvas.buffer_rgba())).convert("RGB"))
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps),
                   loop=0)  # fmt: skip
