"""Measured junction rules and filtration by straining on the network (jaxsd.network)."""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxsd.network._flux import _outflow, flux_rule, largest_outflow_rule
from jaxsd.network._tessellation import PoreNetwork

__all__ = ["JunctionTable", "junction_table", "measured_rule", "Filtration", "filtration",
           "capture_profile"]  # fmt: skip


@dataclasses.dataclass(frozen=True)
class JunctionTable:
    """Measured junction rule (from :func:`junction_table`): one row per (pore, entry
    throat, exit throat) seen, with the same as face indices 0-3 of the pore.
    ``p`` = count / n_entry, ``stderr`` its binomial standard error
    sqrt(p (1 - p) / n_entry); ``p_flux``, ``p_streamline`` and ``p_largest_outflow``
    the rules' probabilities for the same exit (the flux rule; the streamline rule given
    to :func:`junction_table`, NaN without one; the exit of largest outflow, 1 or 0);
    ``blocked`` counts the ends at that exit (a held sphere pressed against a throat
    narrower than itself)."""

    pore: np.ndarray
    entry: np.ndarray
    exit: np.ndarray
    entry_face: np.ndarray
    exit_face: np.ndarray
    count: np.ndarray
    n_entry: np.ndarray
    p: np.ndarray
    stderr: np.ndarray
    p_flux: np.ndarray
    p_streamline: np.ndarray
    p_largest_outflow: np.ndarray
    blocked: np.ndarray

    def rows(self) -> list[dict]:
        """The table as a list of dicts (for a JSON summary)."""
        names = [f.name for f in dataclasses.fields(self)]
        return [{k: getattr(self, k)[i].item() for k in names} for i in range(len(self.pore))]


def junction_table(network: PoreNetwork, passages, blocked=(), *,
                   streamline=None) -> JunctionTable:  # fmt: skip
    """Counts of (pore, entry face, exit face) over many :class:`Passages` (visits with an
    unknown entry or exit are left out), P(exit | entry) with its binomial error, beside
    the flux rule, the streamline rule and the exit of largest outflow.

    Arguments:
        passages: a sequence of :class:`Passages`.
        blocked: (pore, entry face, face) triples of spheres that ended held in a pore,
            pressed against that face: counted as an exit attempt (the capture of the
            network model), flagged in ``blocked``.
        streamline: the streamline rule to set beside the measured one, (P, 5, 4) by entry
            face (:func:`streamline_rule` for the particles' radius) or (P, 4); None: NaN.
    """
    flux, largest = flux_rule(network), largest_outflow_rule(network)
    if streamline is None:
        streamline = np.full((network.n_pores, 5, 4), np.nan)
    streamline = np.asarray(streamline, dtype=float)
    if streamline.shape == (network.n_pores, 4):
        streamline = np.repeat(streamline[:, None, :], 5, axis=1)
    counts: dict = {}
    for path in passages:
        ok = (path.entry_face >= 0) & (path.exit_face >= 0)
        for p, e, x in zip(path.pore[ok], path.entry_face[ok], path.exit_face[ok], strict=True):
            counts.setdefault((int(p), int(e), int(x)), [0, 0])[0] += 1
    for p, e, x in blocked:
        if e >= 0 and x >= 0:
            row = counts.setdefault((int(p), int(e), int(x)), [0, 0])
            row[0] += 1
            row[1] += 1
    keys = sorted(counts)
    totals: dict = {}
    for (p, e, _), (c, _) in counts.items():
        totals[(p, e)] = totals.get((p, e), 0) + c
    if not keys:
        empty = np.zeros(0, dtype=int)
        return JunctionTable(*(empty,) * 7, *(np.zeros(0),) * 5, empty)
    pore, entry, face = (np.array(v) for v in zip(*keys, strict=True))
    count = np.array([counts[k][0] for k in keys])
    n_entry = np.array([totals[(p, e)] for p, e, _ in keys])
    p = count / n_entry
    return JunctionTable(
        pore=pore, entry=network.pore_throats[pore, entry], exit=network.pore_throats[pore, face],
        entry_face=entry, exit_face=face, count=count, n_entry=n_entry, p=p,
        stderr=np.sqrt(p * (1 - p) / n_entry),
        p_flux=flux[pore, face], p_streamline=streamline[pore, entry, face],
        p_largest_outflow=largest[pore, face],
        blocked=np.array([counts[k][1] for k in keys]),
    )  # fmt: skip


def measured_rule(network: PoreNetwork, table: JunctionTable, *, fallback=None) -> np.ndarray:
    """A (P, 5, 4) rule for :func:`filtration` from a measured table: P(exit face | pore,
    entry face) where the (pore, entry) pair was seen, ``fallback`` (default the flux
    rule) elsewhere; entry index 4 is "started in the pore" (the fallback)."""
    base = flux_rule(network) if fallback is None else np.asarray(fallback)
    rule = np.repeat(base[:, None, :], 5, axis=1).copy()
    seen = set()
    for p, ef, xf, c in zip(table.pore, table.entry_face, table.exit_face, table.count,
                            strict=True):  # fmt: skip
        if (p, ef) not in seen:
            rule[p, ef] = 0.0
            seen.add((p, ef))
        rule[p, ef, xf] += c
    total = rule.sum(axis=2, keepdims=True)
    return np.divide(rule, total, out=np.zeros_like(rule), where=total > 0)


@dataclasses.dataclass(frozen=True)
class Filtration:
    """Result of :func:`filtration` for N particles.

    Attributes:
        depth: (N,) cells crossed along the flow when the particle was captured (NaN: not).
        captured: (N,) strained at a throat narrower than the particle.
        passed: (N,) crossed ``cells`` cells.
        stuck: (N,) in a pore without outflow under the rule (not captured, not passed).
        steps: junctions taken in all.
        cells: the depth simulated.
    """

    depth: np.ndarray
    captured: np.ndarray
    passed: np.ndarray
    stuck: np.ndarray
    steps: int
    cells: int

    def profile(self) -> np.ndarray:
        """(cells,) fraction captured within 1, 2, ..., ``cells`` cells."""
        return capture_profile(self.depth, self.cells)


def capture_profile(depth, cells: int) -> np.ndarray:
    """(cells,) fraction of particles captured within 1, ..., ``cells`` cells, from their
    capture depths (cells crossed; NaN for a particle that was not captured)."""
    depth = np.asarray(depth, dtype=float)
    if depth.size == 0:
        return np.full(cells, np.nan)
    captured = np.where(np.isfinite(depth), depth, np.inf)
    return np.array([np.mean(captured < k) for k in range(1, cells + 1)])


def filtration(network: PoreNetwork, particle_radius: float, rule, *, particles: int = 1000,
               cells: int = 20, axis: int = 0, seed: int = 0,
               max_steps: int | None = None) -> Filtration:  # fmt: skip
    """Deep-bed filtration by straining on the network: particles walk from pore to pore,
    each junction's exit drawn from ``rule``; a particle that picks a throat narrower than
    itself (``throat_radius < particle_radius``) is captured there.

    Particles start in a pore drawn in proportion to its inflow, with the start state
    (entry index 4) of the rule; the depth is the distance along ``axis`` from the start
    pore's centroid, in box lengths (the unwrapped walk). Vectorised over the particles.

    Arguments:
        network: a :class:`PoreNetwork` with ``throat_flux``.
        particle_radius: a_p, in the bed's length unit.
        rule: (P, 4) exit probabilities (:func:`flux_rule`,
            :func:`largest_outflow_rule`) or (P, 5, 4) by entry face (:func:`measured_rule`,
            :func:`streamline_rule`).
        particles, cells: how many, and how deep (box lengths along ``axis``).
        max_steps: junctions per particle at most (default 500 per cell).

    Returns:
        :class:`Filtration`.
    """
    rule = np.asarray(rule, dtype=float)
    if rule.shape == (network.n_pores, 4):
        rule = np.repeat(rule[:, None, :], 5, axis=1)
    if rule.shape != (network.n_pores, 5, 4):
        raise ValueError(f"rule must have shape (P, 4) or (P, 5, 4), P = {network.n_pores}")
    rng = np.random.default_rng(seed)
    inflow = np.maximum(-_outflow(network), 0.0).sum(axis=1)
    pore = rng.choice(network.n_pores, size=particles, p=inflow / inflow.sum())
    entry = np.full(particles, 4)
    offset = np.zeros(particles)  # unwrapped coordinate of the current pore image along axis
    start = network.pore_coords[pore, axis].copy()
    length = network.box[axis]
    depth = np.full(particles, np.nan)
    active = np.ones(particles, dtype=bool)
    captured, passed, stuck = (np.zeros(particles, dtype=bool) for _ in range(3))
    cumulative = np.cumsum(rule, axis=2)
    steps = 0
    for _ in range(max_steps or 500 * cells):
        i = np.nonzero(active)[0]
        if len(i) == 0:
            break
        probs = cumulative[pore[i], entry[i]]  # (m, 4)
        dead = probs[:, -1] <= 0
        stuck[i[dead]] = True
        active[i[dead]] = False
        i, probs = i[~dead], probs[~dead]
        u = rng.random(len(i)) * probs[:, -1]
        face = np.minimum(np.sum(probs <= u[:, None], axis=1), 3)
        throat = network.pore_throats[pore[i], face]
        here = (network.pore_coords[pore[i], axis] + offset[i] - start[i]) / length
        small = network.throat_radius[throat] < particle_radius
        captured[i[small]] = True
        depth[i[small]] = np.maximum(here[small], 0.0)
        active[i[small]] = False
        i, face, throat = i[~small], face[~small], throat[~small]
        sign = network.pore_face_sign[pore[i], face]
        forward = sign > 0
        nxt = np.where(forward, network.throat_conns[throat, 1], network.throat_conns[throat, 0])
        offset[i] += np.where(forward, 1, -1) * network.throat_shift[throat, axis] * length
        entry[i] = np.where(forward, network.throat_face[throat, 1], network.throat_face[throat, 0])
        pore[i] = nxt
        steps += len(i)
        far = (network.pore_coords[pore[i], axis] + offset[i] - start[i]) / length >= cells
        passed[i[far]] = True
        active[i[far]] = False
    return Filtration(depth=depth, captured=captured, passed=passed, stuck=stuck, steps=steps,
                      cells=cells)  # fmt: skip
