"""The bed's fluid velocity at points, throat fluxes of its Stokes flow, their balancing,
the flux rule and the largest-outflow rule (jaxsd.network)."""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxsd.network._tessellation import PoreNetwork

__all__ = ["throat_points", "bed_gap", "fluid_velocity", "bed_flux", "flux_imbalance",
           "balance_flux", "superficial_flux", "flux_rule", "largest_outflow_rule"]  # fmt: skip


def throat_points(network: PoreNetwork, strata: int = 3):
    """Quadrature of the throat faces for a flux: the centroids of the ``strata``^2
    congruent sub-triangles of each face (the midpoint rule), with weight area / strata^2,
    zero where the point lies inside a bed sphere (minimum image over the whole bed).

    Returns:
        (points (T, strata^2, 3), weights (T, strata^2)).
    """
    bary = []
    for i in range(strata):
        for j in range(strata - i):
            bary.append(((i + 1 / 3) / strata, (j + 1 / 3) / strata))
            if i + j < strata - 1:
                bary.append(((i + 2 / 3) / strata, (j + 2 / 3) / strata))
    bary = np.array(bary)  # (strata^2, 2): coordinates along edges 1 and 2
    tri = network.throat_vertices
    points = (tri[:, None, 0] + bary[None, :, :1] * (tri[:, None, 1] - tri[:, None, 0])
              + bary[None, :, 1:] * (tri[:, None, 2] - tri[:, None, 0]))  # fmt: skip
    d = points[:, :, None, :] - network.bed_centre[None, None]
    d -= network.box * np.round(d / network.box)
    void = np.all(np.linalg.norm(d, axis=-1) > network.bed_radius, axis=-1)
    weights = np.where(void, network.throat_area[:, None] / len(bary), 0.0)
    return points, weights


def bed_gap(network: PoreNetwork, points) -> np.ndarray:
    """(M,) surface gap from each point to the nearest bed sphere, min_i (|x - c_i| - a_i)
    over the bed (minimum image; negative inside a sphere)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    gap = np.full(len(points), np.inf)
    for start in range(0, len(points), 1024):
        d = points[start : start + 1024, None, :] - network.bed_centre[None]
        d -= network.box * np.round(d / network.box)
        gap[start : start + 1024] = np.min(np.linalg.norm(d, axis=-1) - network.bed_radius, 1)
    return gap


def fluid_velocity(scene, points, *, model=None, tracer_radius: float = 0.01,
                   chunk: int = 16) -> np.ndarray:  # fmt: skip
    """(M, 3) the fluid velocity of the bed's Stokes flow at (M, 3) points (unwrapped
    positions are fine): the velocity of a force-free tracer sphere of radius
    ``tracer_radius`` there, ``jaxsd.velocities`` on the bed plus ``chunk`` tracers at a
    time (a tracer's own disturbance is of order its radius cubed, Faxen's correction of
    order its radius squared). The tracers of one call interact through that disturbance
    only.

    Every call has exactly ``chunk`` tracers, one compiled shape: the points are grouped so
    that no two tracers of a call are within four tracer radii of each other (minimum
    image), and a group short of ``chunk`` is filled with *parking* tracers, seeded points
    clear of the bed by 0.1 and of the group by four tracer radii, whose velocities are
    dropped. A point inside a bed sphere or within two tracer radii of its surface (where a
    tracer would overlap it) gets the no-slip velocity 0 without a solve.

    Arguments:
        scene: the periodic bed (its fixed spheres and ``flow``; mobile spheres in it are
            ignored).
        model: the model of ``jaxsd.velocities`` (default ``StokesianDynamics(level="FTS",
            lubrication=False)``, the far field: the two-sphere lubrication table does not
            reach the tracer's size ratio).
        chunk: tracers per call (about 4 ms a point at 16 on the E7 quick bed, 13 ms at 1,
            5 ms at 64: the solve grows as the cube of the spheres in it).
    """
    import jaxsd

    if model is None:
        model = jaxsd.StokesianDynamics(level="FTS", lubrication=False)
    box = np.asarray(scene.box, dtype=float)
    bed = np.mod(np.asarray(scene.fixed, dtype=float), box)
    bed_radius = np.asarray(scene.fixed_radius, dtype=float)
    points = np.mod(np.asarray(points, dtype=float).reshape(-1, 3), box)
    velocity = np.zeros_like(points)
    d = points[:, None, :] - bed[None]
    d -= box * np.round(d / box)
    clear = np.all(np.linalg.norm(d, axis=-1) > bed_radius + 2 * tracer_radius, axis=1)
    wanted = np.nonzero(clear)[0]
    if len(wanted) == 0:
        return velocity
    spacing = 4.0 * tracer_radius
    parking = _parking(bed, bed_radius, box, 3 * chunk + 8, spacing)
    radius = np.concatenate([np.full(chunk, tracer_radius), bed_radius])
    for group in _groups(points[wanted], box, chunk, spacing):
        index = wanted[group]
        batch = points[index]
        if len(index) < chunk:
            e = parking[:, None, :] - batch[None]
            e -= box * np.round(e / box)
            free = parking[np.all(np.linalg.norm(e, axis=-1) > spacing, axis=1)]
            if len(free) < chunk - len(index):
                raise ValueError("fluid_velocity: too few parking tracers clear of the points")
            batch = np.concatenate([batch, free[: chunk - len(index)]])
        tracer_scene = jaxsd.Scene(batch, scene.fixed, radius=radius, flow=scene.flow,
                                   box=scene.box)  # fmt: skip
        out = jaxsd.velocities(tracer_scene, model=model)
        velocity[index] = np.asarray(out.velocity)[: len(index)]
    return velocity


def _groups(points, box, size: int, spacing: float) -> list:
    """Greedy partition of (M, 3) points into index groups of at most ``size`` points, no
    two of a group closer than ``spacing`` (minimum image); in order where possible."""
    from scipy.spatial import cKDTree

    wrapped = np.mod(points, box)
    wrapped = np.where(wrapped >= box, 0.0, wrapped)  # np.mod can round up to the box
    if len(cKDTree(wrapped, boxsize=box).query_pairs(spacing, output_type="ndarray")) == 0:
        # the usual case: consecutive runs of ``size``
        return [np.arange(k, min(k + size, len(points))) for k in range(0, len(points), size)]
    groups, members = [], []
    for i, p in enumerate(points):
        for g, m in zip(groups, members, strict=True):
            if len(g) < size:
                e = np.asarray(m) - p
                e -= box * np.round(e / box)
                if np.all(np.linalg.norm(e, axis=-1) > spacing):
                    g.append(i), m.append(p)
                    break
        else:
            groups.append([i]), members.append([p])
    return [np.array(g) for g in groups]


_PARKING: dict = {}


def _parking(bed, bed_radius, box, count: int, spacing: float) -> np.ndarray:
    """``count`` seeded points clear of the bed by 0.1 and of each other by ``spacing``
    (kept for the last few beds: a streamline trace asks for them at every stage)."""
    key = (bed.tobytes(), bed_radius.tobytes(), box.tobytes(), count, spacing)
    if key not in _PARKING:
        _PARKING[key] = _new_parking(bed, bed_radius, box, count, spacing)
        while len(_PARKING) > 8:
            _PARKING.pop(next(iter(_PARKING)))
    return _PARKING[key]


def _new_parking(bed, bed_radius, box, count: int, spacing: float) -> np.ndarray:
    rng = np.random.default_rng(12345)
    out = []
    for _ in range(1000):
        p = rng.uniform(0.0, 1.0, (256, 3)) * box
        d = p[:, None, :] - bed[None]
        d -= box * np.round(d / box)
        for q in p[np.all(np.linalg.norm(d, axis=-1) > bed_radius + 0.1, axis=1)]:
            if out:
                e = np.asarray(out) - q
                e -= box * np.round(e / box)
                if np.any(np.linalg.norm(e, axis=-1) <= spacing):
                    continue
            out.append(q)
            if len(out) == count:
                return np.asarray(out)
    raise ValueError("fluid_velocity: no room for parking tracers clear of the bed")


def bed_flux(network: PoreNetwork, scene, *, model=None, strata: int = 3,
             tracer_radius: float = 0.01, chunk: int = 64) -> PoreNetwork:  # fmt: skip
    """The network with ``throat_flux`` set: the volume flux of the bed's Stokes flow
    through each throat, integrated by :func:`throat_points`.

    The fluid velocity at a point is :func:`fluid_velocity`'s: that of a force-free tracer
    sphere of radius ``tracer_radius`` there (``jaxsd.velocities`` on the bed plus
    ``chunk`` tracers at a time). The default model is ``StokesianDynamics(level="FTS",
    lubrication=False)``, the far field (the two-sphere lubrication table does not reach
    the tracer's size ratio). Points inside a bed sphere get no weight, points within two
    tracer radii of a bed surface the no-slip velocity 0; the flux through a
    closed tetrahedron sums to zero only to the accuracy of that quadrature and of the
    model's no-slip on the bed. In dense beds the far field's no-slip is poor and fluid
    crosses the bed spheres (docs/network.md, "Fluxes": at phi = 0.5 the throats carry
    about 0.3 of the superficial flux); :func:`balance_flux` then restores conservation.

    Arguments:
        network: the bed's network; scene: the periodic bed (its ``flow``, the superficial
            velocity, drives it; mobile spheres in it are ignored).
        model: the model of ``jaxsd.velocities``; strata: points per face edge.
    """
    points, weights = throat_points(network, strata)
    flat = points.reshape(-1, 3)
    wanted = np.nonzero(weights.ravel() > 0)[0]
    velocity = np.zeros_like(flat)
    velocity[wanted] = fluid_velocity(scene, flat[wanted], model=model,
                                      tracer_radius=tracer_radius, chunk=chunk)  # fmt: skip
    normal_velocity = np.sum(velocity.reshape(points.shape) * network.throat_normal[:, None], -1)
    return dataclasses.replace(network, throat_flux=np.sum(weights * normal_velocity, axis=1))


def flux_imbalance(network: PoreNetwork) -> np.ndarray:
    """(P,) each pore's net outflow over half its summed |flux| (0: conserved; 1: all
    inflow or all outflow)."""
    out = _outflow(network)
    scale = 0.5 * np.abs(out).sum(axis=1)
    return np.divide(np.abs(out.sum(axis=1)), scale, out=np.zeros(len(scale)), where=scale > 0)


def balance_flux(network: PoreNetwork, weight=None) -> PoreNetwork:
    """The network with its throat fluxes made to conserve volume in every pore: the
    smallest correction delta (in the norm sum_t delta_t^2 / w_t, weights ``weight``,
    default the throat areas) with B (Q + delta) = 0, B the pore-throat incidence matrix:
    delta = -W B^T (B W B^T)^+ B Q, a weighted graph-Laplacian solve (least squares: the
    Laplacian of a periodic network is singular, constant pressures). A quadrature of the
    flow (:func:`bed_flux`) conserves volume only to its accuracy; the junction rules need
    every pore that takes fluid in to let it out."""
    _outflow(network)  # raises if there is no flux
    w = network.throat_area if weight is None else np.asarray(weight, dtype=float)
    incidence = np.zeros((network.n_pores, network.n_throats))
    t = np.arange(network.n_throats)
    np.add.at(incidence, (network.throat_conns[:, 0], t), 1.0)
    np.add.at(incidence, (network.throat_conns[:, 1], t), -1.0)
    laplacian = (incidence * w) @ incidence.T
    pressure = np.linalg.lstsq(laplacian, incidence @ network.throat_flux, rcond=None)[0]
    flux = network.throat_flux - w * (incidence.T @ pressure)
    return dataclasses.replace(network, throat_flux=flux)


def superficial_flux(network: PoreNetwork, axis: int = 0) -> float:
    """The network's net flux through the cell's face normal to ``axis``, over that face's
    area: sum_t Q_t s_t / (L_j L_k), s_t the throat's periodic shift along ``axis`` (each
    throat that crosses the face once, either way). For a conserving flux it is the
    superficial velocity of the flow along ``axis``."""
    if network.throat_flux is None:
        raise ValueError("the network has no throat_flux: use bed_flux or set it")
    area = np.prod(np.delete(network.box, axis))
    return float(np.sum(network.throat_flux * network.throat_shift[:, axis]) / area)


def _outflow(network: PoreNetwork) -> np.ndarray:
    if network.throat_flux is None:
        raise ValueError("the network has no throat_flux: use bed_flux or set it")
    return network.pore_face_sign * network.throat_flux[network.pore_throats]  # (P, 4)


def flux_rule(network: PoreNetwork) -> np.ndarray:
    """The flux rule, as tracers: (P, 4) the probability of leaving each pore through each
    face, the face's outflow over the pore's total outflow (0 for inflow faces)."""
    out = np.maximum(_outflow(network), 0.0)
    total = out.sum(axis=1, keepdims=True)
    return np.divide(out, total, out=np.zeros_like(out), where=total > 0)


def largest_outflow_rule(network: PoreNetwork) -> np.ndarray:
    """The exit of largest outflow: (P, 4), 1 for the face of each pore with the largest
    outflow, 0 elsewhere. A deterministic rule, the limit of a particle that keeps to the
    main stream; until the geometric :func:`streamline_rule` it stood in for the streamline
    rule (the largest outflow carries the most streamlines, but not every streamline)."""
    out = _outflow(network)
    rule = np.zeros_like(out)
    rule[np.arange(len(out)), np.argmax(out, axis=1)] = 1.0
    return rule
