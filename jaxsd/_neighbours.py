r"""Neighbour lists: a cell list of fixed capacity, jit-friendly, periodic or unbounded.

Every pair (i, j, image) whose centre distance |x_i - x_j - n L| is below ``cutoff`` is
listed once per row i (so each unordered pair twice, once from each side), with the
integer image n = (n_x, n_y, n_z) of the periodic box (always 0 when unbounded). A sphere
meets its own images n != 0 when the box is shorter than the cutoff. The list holds
indices and images only, so displacements are recomputed from the positions where the
list is used and gradients with respect to the positions flow through them (the list is
piecewise constant in the positions).

Algorithm (a standard cell list, e.g. Allen & Tildesley, *Computer Simulation of Liquids*,
2nd ed., 2017, sec. 5.3): the box is cut into n_a = max(1, floor(L_a / cutoff)) cells per
axis, of side w_a = L_a / n_a >= cutoff when the box is longer than the cutoff; a
sphere's candidates are the spheres of the cells within s_a = ceil(cutoff / w_a) cells of
its own (27 cells for s = 1). In a periodic box the cells are counted without wrapping
(cell c + o, image floor((c + o) / n_a)), so each (sphere, image) pair is a candidate
exactly once even when the stencil is wider than the box. Unbounded scenes use a grid of
a fixed number of cells over the spheres' bounding box at run time.

Shapes are fixed (jit): at most ``cell_capacity`` spheres per cell and
``max_neighbours`` per sphere. Spheres beyond either capacity are dropped and
``overflow`` is set; a caller must check it (the far-field operators refuse to give a
result from an overflowed list, ``eqx.error_if``). :func:`neighbour_list` measures the
capacities when the positions are concrete.

jax-md's ``partition.neighbor_list`` does the same job; it is not a jaxsd dependency and
brings its own space/displacement conventions, and the far field needs the integer
images (several per pair in small boxes), so jaxsd keeps this ~200-line list.
"""

from __future__ import annotations

import itertools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["NeighbourList", "neighbour_list", "cell_grid"]


class NeighbourList(eqx.Module):
    """Fixed-capacity neighbour list (module docstring).

    Attributes:
        index: (N, C) int32 neighbour indices j; the padding holds N.
        image: (N, C, 3) int32 periodic images n: the neighbour is at x_j + n * box
            (zero when unbounded, and on the padding).
        count: (N,) int32 neighbours found per sphere (may exceed C on overflow).
        overflow: () bool, True if a cell or a row ran out of room (entries lost).
        cutoff: the cutoff distance (static).
        box: the periodic box (Lx, Ly, Lz) or None (static).
    """

    index: jax.Array
    image: jax.Array
    count: jax.Array
    overflow: jax.Array
    cutoff: float = eqx.field(static=True)
    box: tuple | None = eqx.field(static=True)

    def displacement(self, position):
        """(N, C, 3) rho = x_i - (x_j + n box) for every entry (x_i - x_i on the padding:
        mask with ``self.valid``)."""
        n = position.shape[0]
        j = jnp.where(self.index < n, self.index, jnp.arange(n)[:, None])
        rho = position[:, None, :] - position[j]
        if self.box is not None:
            rho = rho - self.image * jnp.asarray(self.box, position.dtype)
        return rho

    @property
    def valid(self):
        """(N, C) bool: the entries that hold a neighbour."""
        return self.index < self.index.shape[0]


def cell_grid(box, cutoff: float) -> tuple:
    """Cells per axis and stencil half-widths of a periodic box: ``(cells, reach)`` with
    cells_a = max(1, floor(L_a / cutoff)) and reach_a = ceil(cutoff / (L_a / cells_a))."""
    cells = tuple(max(1, math.floor(side / cutoff)) for side in box)
    reach = tuple(
        math.ceil(cutoff / (side / c) - 1e-12) for side, c in zip(box, cells, strict=False)
    )
    return cells, reach


def _cell_table(cell, n_cells: int, capacity: int):
    """(n_cells, capacity) sphere indices per cell (padding N), and the overflow flag."""
    n = cell.shape[0]
    order = jnp.argsort(cell)
    sorted_cell = cell[order]
    start = jnp.searchsorted(sorted_cell, jnp.arange(n_cells))
    rank = jnp.arange(n) - start[sorted_cell]
    table = jnp.full((n_cells, capacity), n, jnp.int32)
    table = table.at[sorted_cell, rank].set(order.astype(jnp.int32), mode="drop")
    return table, jnp.any(rank >= capacity)


def _build(position, cutoff, box, cells, reach, cell_capacity, max_neighbours, chunk):
    n = position.shape[0]
    dtype = position.dtype
    cells_arr = jnp.asarray(cells)
    if box is not None:
        side = jnp.asarray(box, dtype)
        wraps = jnp.floor(position / side)
        inside = position - wraps * side
        width = side / cells_arr
        origin = jnp.zeros(3, dtype)
    else:
        wraps = jnp.zeros_like(position)
        lo, hi = jnp.min(position, axis=0), jnp.max(position, axis=0)
        # Cells at least as wide as the cutoff; the grid covers the bounding box.
        width = jnp.maximum((hi - lo) / cells_arr * (1.0 + 1e-9), cutoff)
        inside, origin = position, lo
    coord = jnp.clip(jnp.floor((inside - origin) / width).astype(jnp.int32), 0, cells_arr - 1)
    strides = jnp.asarray([cells[1] * cells[2], cells[2], 1])
    table, cell_overflow = _cell_table(coord @ strides, math.prod(cells), cell_capacity)
    offsets = jnp.asarray(list(itertools.product(*(range(-r, r + 1) for r in reach))))
    wraps_i = wraps.astype(jnp.int32)
    cut2 = cutoff * cutoff

    def row(i):
        target = coord[i] + offsets  # (S, 3) unwrapped cells
        if box is not None:
            image = jnp.floor_divide(target, cells_arr)  # (S, 3)
            where_cell = target - image * cells_arr
            ok = jnp.ones(target.shape[0], bool)
        else:
            image = jnp.zeros_like(target)
            ok = jnp.all((target >= 0) & (target < cells_arr), axis=-1)
            where_cell = jnp.clip(target, 0, cells_arr - 1)
        j = table[where_cell @ strides]  # (S, capacity)
        j = jnp.where(ok[:, None], j, n)
        image = jnp.broadcast_to(image[:, None, :], j.shape + (3,))
        j, image = j.reshape(-1), image.reshape(-1, 3)
        real = j < n
        j_safe = jnp.where(real, j, 0)
        # Image relative to the unwrapped positions: x_j + n L with n = s + q_i - q_j.
        image = image + wraps_i[i] - wraps_i[j_safe]
        rho = position[i] - position[j_safe]
        if box is not None:
            rho = rho - image * side
        r2 = jnp.sum(rho * rho, axis=-1)
        is_self = (j == i) & jnp.all(image == 0, axis=-1)
        keep = real & (r2 < cut2) & ~is_self
        (slot,) = jnp.nonzero(keep, size=max_neighbours, fill_value=j.shape[0])
        found = slot < j.shape[0]
        slot = jnp.where(found, slot, 0)
        return (
            jnp.where(found, j[slot], n).astype(jnp.int32),
            jnp.where(found[:, None], image[slot], 0).astype(jnp.int32),
            jnp.sum(keep).astype(jnp.int32),
        )

    position = jax.lax.stop_gradient(position)
    index, image, count = jax.lax.map(row, jnp.arange(n), batch_size=min(chunk, max(n, 1)))
    overflow = cell_overflow | jnp.any(count > max_neighbours)
    return index, image, count, overflow


_build_jit = jax.jit(_build, static_argnums=(1, 2, 3, 4, 5, 6, 7))


def _unbounded_cells(position: np.ndarray, cutoff: float, max_cells: int) -> tuple:
    span = np.ptp(position, axis=0) if len(position) else np.zeros(3)
    cells = [max(1, math.floor(s / cutoff)) for s in span]
    while math.prod(cells) > max_cells:  # a sparse, wide scene: coarser cells
        cells = [max(1, c // 2) for c in cells]
    return tuple(cells)


def _measure(position, cutoff, box, cells):
    """Largest cell occupancy (NumPy, concrete positions)."""
    position = np.asarray(position, float)
    cells_arr = np.array(cells)
    if box is not None:
        side = np.array(box)
        inside = position - np.floor(position / side) * side
        width = side / cells_arr
        lo = np.zeros(3)
    else:
        lo, hi = position.min(axis=0), position.max(axis=0)
        width = np.maximum((hi - lo) / cells_arr * (1.0 + 1e-9), cutoff)
        inside = position
    coord = np.clip(np.floor((inside - lo) / width).astype(int), 0, cells_arr - 1)
    flat = np.ravel_multi_index(coord.T, cells)
    return int(np.bincount(flat, minlength=math.prod(cells)).max())


def _room(position, cutoff, box, cells, reach, cell_capacity, max_neighbours, chunk):
    """(cell_capacity, max_neighbours): the given ones, or measured from the concrete
    positions with a margin (25% + 2 per cell, 25% + 4 per sphere), within their bounds."""
    n = position.shape[0]
    if cell_capacity is None:
        cell_capacity = max(1, math.ceil(1.25 * _measure(position, cutoff, box, cells)) + 2)
    stencil = math.prod(2 * r + 1 for r in reach)
    cell_capacity = int(min(cell_capacity, max(n, 1)))
    if max_neighbours is None:
        probe = _build_jit(position, cutoff, box, cells, reach, cell_capacity,
                           stencil * cell_capacity, chunk)  # fmt: skip
        most = int(jnp.max(probe[2])) if n else 0
        max_neighbours = max(1, math.ceil(1.25 * most) + 4)
    return cell_capacity, int(min(max_neighbours, max(1, stencil * cell_capacity)))


def measured_room(position, cutoff: float, box) -> tuple[int, int]:
    """(cell_capacity, max_neighbours) that :func:`neighbour_list` would choose for these
    concrete positions in a periodic ``box``: to pass to a later build of the same
    positions under ``jit``, where only the hard-sphere bounds (several times larger in a
    loose packing) are known otherwise."""
    box = tuple(float(b) for b in box)
    cells, reach = cell_grid(box, float(cutoff))
    return _room(jnp.asarray(position), float(cutoff), box, cells, reach, None, None, 256)


def neighbour_list(
    position,
    cutoff: float,
    box=None,
    *,
    max_neighbours: int | None = None,
    cell_capacity: int | None = None,
    cells: tuple | None = None,
    chunk: int = 256,
) -> NeighbourList:
    """All pairs closer than ``cutoff`` (module docstring), periodic when ``box`` is given.

    Arguments:
        position: (N, 3) centres (anywhere; a periodic list wraps them itself).
        cutoff: the pair distance below which pairs are listed (concrete).
        box: (Lx, Ly, Lz) for a periodic cell, or None (unbounded).
        max_neighbours: room per sphere; default (concrete positions) the largest count
            found, plus a margin of 25% + 4 for later steps.
        cell_capacity: room per cell; default (concrete positions) the largest occupancy
            plus a margin of 25% + 2.
        cells: cells per axis of an unbounded list (default: from the concrete positions'
            extent, one cutoff wide); a periodic list takes :func:`cell_grid`'s.
        chunk: spheres per vectorised batch while building.

    Returns:
        A :class:`NeighbourList`; ``overflow`` says whether entries were lost.

    Raises:
        ValueError: traced positions without ``max_neighbours`` and ``cell_capacity``
            (the shapes must be known before tracing), or a bad cutoff or box.
    """
    cutoff = float(cutoff)
    if not (math.isfinite(cutoff) and cutoff > 0.0):
        raise ValueError(f"cutoff must be positive and finite; got {cutoff!r}")
    position = jnp.asarray(position)
    if position.ndim != 2 or position.shape[-1] != 3:
        raise ValueError(f"position must have shape (N, 3); got {tuple(position.shape)}")
    if box is not None:
        box = tuple(float(b) for b in box)
        if len(box) != 3 or not all(math.isfinite(b) and b > 0 for b in box):
            raise ValueError(f"box must be three positive side lengths; got {box!r}")
    concrete = not isinstance(position, jax.core.Tracer)
    if box is not None:
        cells, reach = cell_grid(box, cutoff)
    else:
        if cells is None:
            if not concrete:
                raise ValueError("an unbounded list of traced positions needs cells=")
            cells = _unbounded_cells(np.asarray(position), cutoff, 4 * position.shape[0] + 8)
        cells = tuple(int(c) for c in cells)
        reach = (1, 1, 1)
    if cell_capacity is None or max_neighbours is None:
        if not concrete:
            raise ValueError(
                "traced positions need max_neighbours= and cell_capacity= (static shapes)"
            )
    cell_capacity, max_neighbours = _room(
        position, cutoff, box, cells, reach, cell_capacity, max_neighbours, chunk
    )
    index, image, count, overflow = _build_jit(
        position, cutoff, box, cells, reach, cell_capacity, max_neighbours, chunk
    )
    return NeighbourList(index, image, count, overflow, cutoff, box)
