"""The geometric streamline rule: tracer streamlines of the bed's flow traced through a
pore to the throat they leave by (jaxsd.network).

The streamline rule of pore-network models says that a particle leaves a junction by the
throat that the fluid streamline through its centre leaves by. :func:`streamline_exits`
integrates dx/dt = u(x), u the bed's fluid velocity (:func:`fluid_velocity`, the tracer
flow that :func:`bed_flux` integrates), from given points until the point leaves its
tetrahedron; :func:`junction_streamlines` does it from the points where a trajectory's
centre entered each pore, and :func:`streamline_agreement` compares the exits with the
ones the particle took. :func:`throat_streamlines` traces streamlines from points spread
over every throat, each standing for the flux through its part of the face, and
:func:`streamline_rule` turns them into a junction rule for :func:`filtration`, P(exit |
pore, entry) for a particle of radius a_p (the finite-size streamline rule).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxsd.network._flux import _outflow, bed_gap, fluid_velocity, flux_rule, throat_points
from jaxsd.network._tessellation import PoreNetwork

__all__ = ["EXITED", "INSIDE", "WALL", "STALLED", "UNFINISHED", "FLAT", "STATUS_NAMES",
           "Streamlines", "streamline_exits", "throat_streamlines", "streamline_rule",
           "junction_entries", "junction_streamlines", "streamline_agreement"]  # fmt: skip

#: Status codes of :class:`Streamlines` (``STATUS_NAMES[code]`` names them).
EXITED, INSIDE, WALL, STALLED, UNFINISHED, FLAT = range(6)
STATUS_NAMES = ("exited", "inside", "wall", "stalled", "unfinished", "flat")

# Bogacki & Shampine's embedded 3(2) pair (Appl. Math. Lett. 2, 321, 1989): stages at 0,
# 1/2, 3/4 and 1 (the last is the first of the next step), the third-order solution
# y + h (2/9 k1 + 1/3 k2 + 4/9 k3), and the error of the second-order one,
# h (-5/72 k1 + 1/12 k2 + 1/9 k3 - 1/8 k4).
_B3 = (2 / 9, 1 / 3, 4 / 9)
_E = (-5 / 72, 1 / 12, 1 / 9, -1 / 8)


@dataclasses.dataclass(frozen=True, eq=False)
class Streamlines:
    """Tracer streamlines traced through one pore each (:func:`streamline_exits`); M of
    them.

    Attributes:
        pore: (M,) the pore traced through; cell: (M, 3) which image of it (box units).
        start: (M, 3) the starting point (unwrapped); entry_face: (M,) the face of the pore
            it starts on (-1: not given).
        clearance: (M,) the start's surface gap to the nearest bed sphere (a particle of
            radius a_p centred there fits only where it exceeds a_p).
        start_velocity: (M, 3) the fluid velocity at the start.
        weight: (M,) the volume flux the start stands for (:func:`throat_streamlines`;
            0 for points given directly).
        status: (M,) ``EXITED``: left the pore; ``INSIDE``: starts inside a bed sphere;
            ``WALL``: came within ``wall_gap`` of a bed surface (started there, or the
            model's flow carries it into the sphere: the far field's no-slip is poor);
            ``STALLED``: the speed fell below ``stall_speed`` (a stagnation point);
            ``UNFINISHED``: ``max_steps`` accepted steps (or four times as many tries, or a
            step size collapsed to nothing) without leaving; ``FLAT``: the pore
            is a flat sliver of a lattice (no volume to trace through).
        exit_face, exit: (M,) the face (0-3) and throat it left by (-1 unless EXITED).
        time: (M,) when it left (or stopped); end: (M, 3) where (unwrapped).
        steps: (M,) accepted integration steps.
    """

    pore: np.ndarray
    cell: np.ndarray
    start: np.ndarray
    entry_face: np.ndarray
    clearance: np.ndarray
    start_velocity: np.ndarray
    weight: np.ndarray
    status: np.ndarray
    exit_face: np.ndarray
    exit: np.ndarray
    time: np.ndarray
    end: np.ndarray
    steps: np.ndarray

    def counts(self) -> dict:
        """How many streamlines ended in each status, by name."""
        return {name: int(np.sum(self.status == code)) for code, name in enumerate(STATUS_NAMES)}

    def take(self, index) -> Streamlines:
        """The streamlines ``index`` (an index array or a boolean mask)."""
        return Streamlines(**{f.name: getattr(self, f.name)[index]
                              for f in dataclasses.fields(self)})  # fmt: skip


def _concatenate(parts) -> Streamlines:
    return Streamlines(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                          for f in dataclasses.fields(Streamlines)})  # fmt: skip


def streamline_exits(network: PoreNetwork, scene, points, pore=None, cell=None, *,
                     entry_face=None, velocity=None, model=None, tracer_radius: float = 0.01,
                     chunk: int = 16, tolerance: float = 1e-3, max_length: float = 0.1,
                     wall_gap: float | None = None, stall_speed: float = 1e-3,
                     max_steps: int = 400) -> Streamlines:  # fmt: skip
    """Trace the tracer streamline from each point through its pore, to the throat it
    leaves by: dx/dt = u(x) until x leaves the tetrahedron.

    **Step control.** Bogacki & Shampine's embedded Runge-Kutta 3(2) pair, one step size
    per streamline, all streamlines' stages evaluated together (each stage is one batched
    tracer solve, :func:`fluid_velocity`: the cost, so a low-order pair with three new
    stages a step, the last reused as the next step's first). A step is accepted when the
    difference of the two solutions is below ``tolerance`` (a length, bed units), and is
    also kept to at most ``max_length`` of path (h |u| <= max_length), so that the exit is
    found to a fraction of a pore; the next step is h * min(4, max(0.2, 0.9 (tolerance /
    error)^(1/3))). A step whose stages would fall within two tracer radii of a bed
    surface (where the tracer flow is the no-slip 0, a jump) is rejected and halved. The
    exit is where the chord of the step that leaves the tetrahedron crosses its first face
    (barycentric coordinates are affine: exact for a straight streamline; for a curved
    one the chord is within about |curvature| max_length^2 / 8 of it).

    Arguments:
        network: the bed's :class:`PoreNetwork`.
        scene: the periodic bed (its ``flow`` drives it), for :func:`fluid_velocity`; not
            used when ``velocity`` is given.
        points: (M, 3) starting points, unwrapped (e.g. a particle's centre where it
            entered the pore).
        pore, cell: (M,), (M, 3) the pore (and its image) to trace through (default:
            :func:`locate`'s; give them for points on a face, which belong to two pores).
        entry_face: (M,) the face of the pore each point lies on (kept in the result).
        velocity: a function (M, 3) -> (M, 3) to use instead of the bed's tracer flow (an
            analytic flow, for tests).
        model, tracer_radius, chunk: of :func:`fluid_velocity`.
        wall_gap: a streamline that comes this close to a bed surface stops as ``WALL``
            (default three tracer radii: just outside the no-slip layer).
        stall_speed: below this speed (the flow's units) it stops as ``STALLED``.
        max_steps: accepted steps at most (then ``UNFINISHED``).

    Returns:
        :class:`Streamlines` (weight 0).
    """
    from jaxsd.network._passages import _locate

    x = np.asarray(points, dtype=float).reshape(-1, 3)
    if pore is None or cell is None:
        located = _locate(network, x)
        pore = located[0] if pore is None else pore
        cell = located[1] if cell is None else cell
    pore = np.asarray(pore, dtype=int).reshape(-1)
    cell = np.asarray(cell, dtype=int).reshape(-1, 3)
    field = _field(scene, velocity, model, tracer_radius, chunk)
    u0 = np.zeros_like(x)
    clearance = bed_gap(network, x)
    wall = 3.0 * tracer_radius if wall_gap is None else wall_gap
    ok = clearance > wall
    if np.any(ok):
        u0[ok] = field(x[ok])
    entry = np.full(len(x), -1) if entry_face is None else np.asarray(entry_face, dtype=int)
    return _trace(network, field, x, pore, cell, entry, u0, clearance,
                  np.zeros(len(x)), tolerance=tolerance, max_length=max_length,
                  wall_gap=wall, stall_speed=stall_speed, max_steps=max_steps,
                  tracer_radius=tracer_radius)  # fmt: skip


def _field(scene, velocity, model, tracer_radius, chunk):
    if velocity is not None:
        return lambda p: np.asarray(velocity(p), dtype=float).reshape(-1, 3)
    if scene is None:
        raise ValueError("streamline_exits needs the bed's scene (or a velocity function)")
    return lambda p: fluid_velocity(scene, p, model=model, tracer_radius=tracer_radius,
                                    chunk=chunk)  # fmt: skip


def _trace(network, field, x, pore, cell, entry, u0, clearance, weight, *, tolerance,
           max_length, wall_gap, stall_speed, max_steps, tracer_radius) -> Streamlines:  # fmt: skip
    """The integration of :func:`streamline_exits`, from starts x with velocities u0."""
    m = len(x)
    box = network.box
    vertices = network.pore_vertices()[pore] + (cell * box)[:, None, :]  # (M, 4, 3)
    flat = network.pore_volume[pore] <= 1e-12 * np.prod(box) / network.n_pores
    edges = (vertices[:, 1:] - vertices[:, :1]).swapaxes(1, 2)
    inverse = np.linalg.inv(np.where(flat[:, None, None], np.eye(3), edges))

    def bary(i, p):  # (len(i), 4): the coordinate of each vertex; face k is opposite vertex k
        lam = np.einsum("mij,mj->mi", inverse[i], p - vertices[i, 0])
        return np.column_stack([1.0 - lam.sum(1), lam])

    status = np.full(m, -1)
    status[flat] = FLAT
    status[(status < 0) & (clearance <= 0.0)] = INSIDE
    status[(status < 0) & (clearance <= wall_gap)] = WALL
    speed = np.linalg.norm(u0, axis=1)
    status[(status < 0) & (speed < stall_speed)] = STALLED
    position, k1, time = x.copy(), u0.copy(), np.zeros(m)
    steps, attempts = np.zeros(m, dtype=int), np.zeros(m, dtype=int)
    exit_face = np.full(m, -1)
    h = np.where(speed > 0, max_length / np.maximum(speed, 1e-300), 0.0)
    layer = 2.0 * tracer_radius
    while True:
        i = np.nonzero(status < 0)[0]
        if len(i) == 0:
            break
        y, hh, a = position[i], h[i, None], k1[i]
        attempts[i] += 1
        good = np.ones(len(i), dtype=bool)
        stages = [a]
        for weights in ((0.5,), (0.0, 0.75)):  # the stages at h / 2 and 3 h / 4
            p = y + hh * sum(w * k for w, k in zip(weights, stages, strict=False))
            good &= bed_gap(network, p) > layer
            k = np.zeros_like(p)
            if np.any(good):
                k[good] = field(p[good])
            stages.append(k)
        new = y + hh * sum(b * k for b, k in zip(_B3, stages, strict=True))
        good &= bed_gap(network, new) > layer
        k4 = np.zeros_like(new)
        if np.any(good):
            k4[good] = field(new[good])
        error = np.linalg.norm(hh * sum(e * k for e, k in zip(_E, (*stages, k4), strict=True)),
                               axis=1)  # fmt: skip
        accept = good & (error <= tolerance)
        # rejected: halved where a stage reached the no-slip layer, else the usual control
        factor = np.minimum(4.0, np.maximum(0.2, 0.9 * (tolerance / np.maximum(error, 1e-300))
                                            ** (1 / 3)))  # fmt: skip
        factor = np.where(good, factor, 0.5)
        # the chord of an accepted step leaves the tetrahedron: where it first crosses a face
        lam0, lam1 = bary(i, y), bary(i, new)
        crossing = accept[:, None] & (lam1 < 0.0) & (lam1 < lam0)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(crossing, np.clip(lam0 / (lam0 - lam1), 0.0, 1.0), np.inf)
        face = np.argmin(s, axis=1)
        s_first = s[np.arange(len(i)), face]
        left = np.isfinite(s_first)
        j = i[left]
        exit_face[j] = face[left]
        status[j] = EXITED
        time[j] = time[j] + s_first[left] * h[j]
        position[j] = y[left] + s_first[left, None] * (new[left] - y[left])
        steps[j] += 1
        moved = accept & ~left
        j = i[moved]
        position[j], k1[j], time[j] = new[moved], k4[moved], time[j] + h[j]
        steps[j] += 1
        new_speed = np.linalg.norm(k4[moved], axis=1)
        status[j[new_speed < stall_speed]] = STALLED
        status[j[(status[j] < 0) & (bed_gap(network, new[moved]) <= wall_gap)]] = WALL
        status[j[(status[j] < 0) & (steps[j] >= max_steps)]] = UNFINISHED
        cap = max_length / np.maximum(np.linalg.norm(k1[i], axis=1), 1e-300)
        h[i] = np.minimum(h[i] * factor, cap)
        # a step size that collapsed, or steps rejected over and over, end it too
        stuck = (h[i] * np.linalg.norm(k1[i], axis=1) < 1e-9 * max_length) | (
            attempts[i] >= 4 * max_steps
        )
        status[i[stuck & (status[i] < 0)]] = UNFINISHED
    throat = np.where(exit_face >= 0, network.pore_throats[pore, np.maximum(exit_face, 0)], -1)
    return Streamlines(pore=pore, cell=cell, start=x, entry_face=entry, clearance=clearance,
                       start_velocity=u0, weight=weight, status=status, exit_face=exit_face,
                       exit=throat, time=time, end=position, steps=steps)  # fmt: skip


def throat_streamlines(network: PoreNetwork, scene, *, strata: int = 3, velocity=None,
                       **options) -> Streamlines:  # fmt: skip
    """Streamlines from points spread over every throat, for :func:`streamline_rule`.

    The points are :func:`throat_points`' (the centroids of ``strata``^2 congruent
    sub-triangles of each face; those inside a bed sphere left out). Each is traced
    (:func:`streamline_exits`) through the pore the flow there enters (u . n > 0: the
    throat's second pore, else its first), with weight |u . n| times its sub-triangle's
    area: the volume flux through its part of the face. Points where u . n = 0 (the
    no-slip layer) are left out. Flat slivers of a lattice get status ``FLAT``.

    Arguments:
        network, scene: as :func:`streamline_exits`; strata: points per face edge.
        velocity: an analytic flow instead of the bed's (as :func:`streamline_exits`).
        options: of :func:`streamline_exits` (model, tracer_radius, chunk, tolerance,
            max_length, wall_gap, stall_speed, max_steps).
    """
    points, weights = throat_points(network, strata)
    t, q = np.nonzero(weights > 0)
    x = points[t, q]
    tracer_radius = options.pop("tracer_radius", 0.01)
    field = _field(scene, velocity, options.pop("model", None), tracer_radius,
                   options.pop("chunk", 16))  # fmt: skip
    wall = options.pop("wall_gap", None)
    wall = 3.0 * tracer_radius if wall is None else wall
    clearance = bed_gap(network, x)
    u = np.zeros_like(x)
    ok = clearance > wall
    if np.any(ok):
        u[ok] = field(x[ok])
    normal = np.sum(u * network.throat_normal[t], axis=1)
    keep = normal != 0.0
    t, q, x, u = t[keep], q[keep], x[keep], u[keep]
    normal, clearance = normal[keep], clearance[keep]
    forward = normal > 0
    pore = np.where(forward, network.throat_conns[t, 1], network.throat_conns[t, 0])
    cell = np.where(forward[:, None], network.throat_shift[t], 0)
    entry = np.where(forward, network.throat_face[t, 1], network.throat_face[t, 0])
    weight = np.abs(normal) * weights[t, q]
    return _trace(network, field, x, pore, cell, entry, u, clearance, weight,
                  tracer_radius=tracer_radius, wall_gap=wall,
                  **{"tolerance": 1e-3, "max_length": 0.1, "stall_speed": 1e-3,
                     "max_steps": 400, **options})  # fmt: skip


def streamline_rule(network: PoreNetwork, streamlines: Streamlines,
                    particle_radius: float = 0.0) -> np.ndarray:  # fmt: skip
    """The streamline rule, traced: (P, 5, 4) P(exit face | pore, entry face) for
    :func:`filtration` and :func:`junction_table`, from :func:`throat_streamlines`.

    A particle entering pore p by face e leaves by the exit of the streamline through its
    centre; over the entry points of face e weighted by the flux they carry, P(exit k | p,
    e) is the flux of the streamlines from face e that leave by face k over the flux of
    those that leave at all. **Finite size**: only entry points farther than
    ``particle_radius`` from every bed sphere count (a particle's centre keeps at least
    a_p from the walls, so it samples the inner streamlines of a throat only). Entry index
    4 (started in the pore) mixes the entries by their flux. Streamlines that did not
    exit (wall, stalled, unfinished) are left out; an entry with none left (a throat
    narrower than a_p, a flat pore) falls back on :func:`flux_rule`.

    Arguments:
        network: the :class:`PoreNetwork` (with ``throat_flux``, for the fallback).
        streamlines: :func:`throat_streamlines` of the bed (weights and entry faces set).
        particle_radius: a_p (0: the tracer streamline rule).
    """
    s = streamlines
    rule = np.zeros((network.n_pores, 5, 4))
    ok = (s.status == EXITED) & (s.clearance > particle_radius) & (s.entry_face >= 0)
    np.add.at(rule, (s.pore[ok], s.entry_face[ok], s.exit_face[ok]), s.weight[ok])
    rule[:, 4] = rule[:, :4].sum(axis=1)
    total = rule.sum(axis=2, keepdims=True)
    fallback = np.repeat(flux_rule(network)[:, None, :], 5, axis=1)
    rule = np.where(total > 0, rule / np.where(total > 0, total, 1.0), fallback)
    return rule


def junction_entries(passages, ts, positions) -> np.ndarray:
    """(K, 3) where the centre entered each pore of :class:`Passages` (unwrapped): the
    sampled path, linear between samples, at the entry time (on the entry face's plane,
    as :func:`junction_passages` places the crossing); NaN where the entry is unknown."""
    ts = np.asarray(ts, dtype=float)
    x = np.asarray(positions, dtype=float).reshape(-1, 3)
    out = np.column_stack([np.interp(passages.t_in, ts, x[:, k]) for k in range(3)])
    out[passages.entry_face < 0] = np.nan
    return out


def junction_streamlines(network: PoreNetwork, scene, runs, **options) -> Streamlines:
    """The tracer streamline from the point where the centre entered each junction, for
    the junctions of ``runs`` whose entry and exit are both known (those
    :func:`junction_table` counts), in order: traced through the pore (and image) the
    passage names, from its entry face, all in one :func:`streamline_exits`.

    Arguments:
        runs: a sequence of (:class:`Passages`, ts, positions), each from
            :func:`junction_passages` of that sampled path.
        options: of :func:`streamline_exits`.
    """
    points, pores, cells, faces = [], [], [], []
    for passages, ts, positions in runs:
        ok = (passages.entry_face >= 0) & (passages.exit_face >= 0)
        points.append(junction_entries(passages, ts, positions)[ok])
        pores.append(passages.pore[ok]), cells.append(passages.cell[ok])
        faces.append(passages.entry_face[ok])
    if not points or sum(len(p) for p in points) == 0:
        empty = np.zeros(0, dtype=int)
        return Streamlines(pore=empty, cell=np.zeros((0, 3), int), start=np.zeros((0, 3)),
                           entry_face=empty, clearance=np.zeros(0),
                           start_velocity=np.zeros((0, 3)), weight=np.zeros(0), status=empty,
                           exit_face=empty, exit=empty, time=np.zeros(0),
                           end=np.zeros((0, 3)), steps=empty)  # fmt: skip
    return streamline_exits(network, scene, np.concatenate(points), np.concatenate(pores),
                            np.concatenate(cells), entry_face=np.concatenate(faces),
                            **options)  # fmt: skip


def _binomial(k: int, n: int) -> tuple[float, float]:
    if n == 0:
        return float("nan"), float("nan")
    p = k / n
    return p, float(np.sqrt(p * (1 - p) / n))


def streamline_agreement(network: PoreNetwork, passages, streamlines: Streamlines) -> dict:
    """How often a particle leaves a junction by the exit of the tracer streamline through
    its entry point, beside what the flux rule expects for the same junctions.

    Over the junctions with known entry and exit (in the order of
    :func:`junction_streamlines`, whose ``streamlines`` these are) whose streamline exited:
    ``streamline_exit`` the fraction where the particle's exit is the streamline's (with
    its binomial error), ``flux_rule_expected_streamline_exit`` the mean flux-rule
    probability of the streamline's exit (the fraction expected if the particle chose by
    the flux rule), ``streamline_exit_is_largest_outflow`` how often the streamline's exit
    is the exit of largest outflow, ``streamline_back_through_entry`` how many streamlines
    leave by the face they entered (the fluid there flows out: the particle entered
    against it), and ``streamline_status`` the count of each ending
    (:attr:`Streamlines.status`)."""
    flux = flux_rule(network)
    out = _outflow(network)
    taken = []
    for path in passages:
        ok = (path.entry_face >= 0) & (path.exit_face >= 0)
        taken.append(path.exit_face[ok])
    taken = np.concatenate(taken) if taken else np.zeros(0, dtype=int)
    if len(taken) != len(streamlines.pore):
        raise ValueError(
            f"streamline_agreement: {len(streamlines.pore)} streamlines for {len(taken)} "
            "junctions with known entry and exit (use junction_streamlines of the same runs)"
        )
    s = streamlines.take(streamlines.status == EXITED)
    taken = taken[streamlines.status == EXITED]
    hits = int(np.sum(taken == s.exit_face))
    fraction, stderr = _binomial(hits, len(taken))
    expected = flux[s.pore, s.exit_face]
    largest = np.argmax(out[s.pore], axis=1) == s.exit_face if len(s.pore) else np.zeros(0)
    return dict(
        streamline_junctions=int(len(streamlines.pore)), streamline_traced=int(len(taken)),
        streamline_exit=fraction, streamline_exit_stderr=stderr,
        flux_rule_expected_streamline_exit=float(np.mean(expected)) if len(taken)
        else float("nan"),
        streamline_exit_is_largest_outflow=float(np.mean(largest)) if len(taken)
        else float("nan"),
        streamline_back_through_entry=int(np.sum(s.exit_face == s.entry_face)),
        streamline_status=streamlines.counts(),
    )  # fmt: skip
