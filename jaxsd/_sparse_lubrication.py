r"""Lubrication as a sparse operator: per-pair blocks over a pair list, applied in O(P).

The pairwise correction of Stokesian Dynamics (Durlofsky, Brady & Bossis, J. Fluid Mech.
180, 21, 1987; Brady & Bossis, Annu. Rev. Fluid Mech. 20, 111, 1988),

    L = sum over pairs (i, j) within range  w(s) [R2B_exact - R2B_inf]_(ij),

is a sum of (2c, 2c) blocks, one per pair, each acting on the two spheres' components only.
The blocks are those of the dense path, from :func:`jaxsd._resistance.lubrication_pairs`
(the same kernel, cutoff, switch-off and nearest-image rule); here they are stored per pair
and applied as a product

    (L v)_i = sum_{pairs p = (i, j)} [B_p]_(ii) v_i + [B_p]_(ij) v_j      (and likewise j),

so the dense (N c, N c) matrix is never formed: memory and work are O(P), with P about
N times the number of neighbours within the range (s = 2 r / (a_i + a_j) < range, default
4; about 10 per sphere in a packing at volume fraction 0.3).

Pair lists, two ways:

* :func:`host_pairs`: scipy's ``cKDTree`` on concrete centres (periodic boxes through its
  ``boxsize``), once per static bed; the fixed-fixed pairs of a still bed never change.
* :func:`neighbour_candidates`: a jit-friendly list for the pairs that involve a moving
  sphere, of fixed capacity per listed sphere (the ``capacity`` nearest partners by
  ``jax.lax.top_k``, each flagged valid when within range) or of a fixed total room
  (the valid pairs compacted by ``jnp.nonzero``); it reports an overflow flag when the
  pairs within range do not fit (a caller must not ignore it).

Components ``c``: the grand components k (3, 6, 11 at "F", "FT", "FTS") or, with
``velocity_only``, the force-velocity components q (3 or 6) that the constraint solves
use with E^inf = 0 (the FU rows and columns of the same blocks).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from . import _resistance
from ._boundary import UNBOUNDED, Unbounded
from ._compile import jit
from ._constraint import apply_pairs
from ._mobility import level_size

__all__ = [
    "SparseLubrication",
    "host_neighbours",
    "host_pairs",
    "neighbour_candidates",
    "pair_blocks",
    "sparse_lubrication",
]

#: Partners listed per moving sphere by default in :func:`neighbour_candidates`. Equal
#: spheres within the default range s < 4 have their centres in the shell 2 a < r < 4 a,
#: 56 sphere volumes: 17 neighbours at volume fraction 0.3, 36 at random close packing
#: (0.64); the overflow flag catches anything denser.
DEFAULT_CAPACITY = 64


def _components(model, velocity_only: bool) -> tuple[int, np.ndarray | None]:
    """(c, keep): components per sphere and the indices of a (2k, 2k) block to keep."""
    k = level_size(model.level)
    q = 3 if k == 3 else 6
    if not velocity_only or q == k:
        return k, None
    return q, np.concatenate([np.arange(q), k + np.arange(q)])


def pair_blocks(
    position, radius, pair_i, pair_j, model, *, boundary=UNBOUNDED, uniform=False,
    velocity_only=False,
) -> Array:  # fmt: skip
    """(P, 2c, 2c) lubrication blocks ``w(s) [R2B_exact - R2B_inf]`` of listed pairs.

    The kernel is :func:`jaxsd._resistance.lubrication_pairs`; in a periodic ``boundary``
    the second sphere is moved to its nearest image of the first (as the dense path does).

    Arguments:
        position: (N, 3) centres.
        radius: (N,) radii.
        pair_i, pair_j: (P,) integer indices (concrete or traced).
        model: the model strategy object.
        boundary: ``scene.boundary`` (``Unbounded`` or ``EwaldSum``).
        uniform: every sphere has radius ``radius[0]`` (the two-sphere table's fast path
            for the size ratio 1).
        velocity_only: keep the force-velocity components q only (see module docstring).

    Returns:
        (P, 2c, 2c) blocks ordered [sphere i_p, sphere j_p].
    """
    c, keep = _components(model, velocity_only)
    p = jnp.shape(pair_i)[0]
    if p == 0 or not model.lubrication:
        return jnp.zeros((p, 2 * c, 2 * c), dtype=position.dtype)
    x_i, x_j = position[pair_i], position[pair_j]
    if not isinstance(boundary, Unbounded):
        x_j = x_i + boundary.separation(x_j - x_i)
    if uniform:
        a_i = a_j = radius[0]  # one object: the kernel's monodisperse path
    else:
        a_i, a_j = radius[pair_i], radius[pair_j]
    # keep (FTS, velocity only): the force-velocity part, built without the stresslet's.
    return _resistance.lubrication_pairs(x_i, x_j, a_i, a_j, model,
                                         force_velocity=keep is not None)  # fmt: skip


class SparseLubrication(eqx.Module):
    """The lubrication resistance as per-pair blocks: ``L v`` without the dense matrix.

    Attributes:
        pair_i, pair_j: (P,) indices of the two spheres of each pair.
        blocks: (P, 2c, 2c) blocks (zero for listed pairs that are out of range or masked).
        size: N, the number of spheres (static).
    """

    pair_i: Array
    pair_j: Array
    blocks: Array
    size: int = eqx.field(static=True)

    @property
    def components(self) -> int:
        """c, the components per sphere the blocks act on."""
        return self.blocks.shape[-1] // 2

    def __call__(self, v: Array) -> Array:
        """``L v`` for v (N, c) (or its flat (N c,) form, returned flat): O(P)."""
        c = self.components
        flat = v.ndim == 1
        v = v.reshape(self.size, c)
        out = apply_pairs(self.blocks, self.pair_i, self.pair_j, v)
        return out.reshape(-1) if flat else out

    def diagonal_blocks(self) -> Array:
        """(N, c, c) the sphere-diagonal blocks of L (sum of each sphere's self parts)."""
        c = self.components
        out = jnp.zeros((self.size, c, c), self.blocks.dtype)
        out = out.at[self.pair_i].add(self.blocks[:, :c, :c])
        return out.at[self.pair_j].add(self.blocks[:, c:, c:])


def host_pairs(position, radius, lubrication_range: float, box=None) -> np.ndarray:
    """(P, 2) pairs i < j with s = 2 r / (a_i + a_j) < ``lubrication_range``, on the host.

    By ``scipy.spatial.cKDTree`` (periodic ``box`` through its ``boxsize``; minimum-image
    distances), in O(N log N). ``position`` and ``radius`` must be concrete.

    Arguments:
        position: (N, 3) centres.
        radius: scalar or (N,) radii.
        lubrication_range: the model's ``lubrication_range``.
        box: None (unbounded) or (Lx, Ly, Lz).

    Returns:
        (P, 2) int array, rows sorted.
    """
    from scipy.spatial import cKDTree

    x = np.asarray(position, dtype=float)
    n = x.shape[0]
    a = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    if n < 2 or lubrication_range <= 0:
        return np.zeros((0, 2), dtype=np.int64)
    reach = lubrication_range * float(np.max(a))
    if box is None:
        tree = cKDTree(x)
    else:
        side = np.asarray(box, dtype=float)
        wrapped = np.mod(x, side)
        wrapped = np.where(wrapped >= side, 0.0, wrapped)  # mod can round up to the side
        tree = cKDTree(wrapped, boxsize=side)
    pairs = tree.query_pairs(reach, output_type="ndarray")
    if pairs.shape[0] == 0:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = np.sort(pairs, axis=1)
    delta = x[pairs[:, 1]] - x[pairs[:, 0]]
    if box is not None:
        delta = delta - side * np.round(delta / side)
    s = 2.0 * np.linalg.norm(delta, axis=1) / (a[pairs[:, 0]] + a[pairs[:, 1]])
    pairs = pairs[s < lubrication_range]
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))].astype(np.int64)


def listed_pairs(position, radius, rows, lubrication_range: float, box=None) -> int:
    """How many pairs within the lubrication range involve a sphere of ``rows`` (each
    pair once), on the host: ``cKDTree`` balls around the listed spheres only, of radius
    ``range (a_i + a_max) / 2`` (an upper bound where radii differ)."""
    from scipy.spatial import cKDTree

    rows = np.asarray(rows, dtype=np.int64)
    x = np.asarray(position, dtype=float)
    n = x.shape[0]
    if rows.size == 0 or n < 2:
        return 0
    a = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    reach = 0.5 * lubrication_range * (a[rows] + np.max(a))
    if box is None:
        tree = cKDTree(x)
        points = x[rows]
    else:
        side = np.asarray(box, dtype=float)
        wrapped = np.mod(x, side)
        wrapped = np.where(wrapped >= side, 0.0, wrapped)
        tree = cKDTree(wrapped, boxsize=side)
        points = wrapped[rows]
    listed = np.zeros(n, dtype=bool)
    listed[rows] = True
    count = 0
    for row, partners in zip(rows, tree.query_ball_point(points, reach), strict=True):
        partners = np.asarray(partners, dtype=np.int64)
        # A pair of two listed spheres is counted from the smaller index only.
        count += int(np.sum((partners != row) & (~listed[partners] | (partners > row))))
    return count


def host_neighbours(position, radius, lubrication_range: float, box=None,
                    capacity: int = DEFAULT_CAPACITY):  # fmt: skip
    """Jit-friendly :func:`host_pairs`: each sphere's partners, by ``cKDTree`` on the host.

    A ``jax.pure_callback`` (static output shape, so it works under ``jit``; the centres
    enter without derivative: the list is piecewise constant in them), O(N log N) time and
    O(N capacity) memory, no N x N distances.

    Returns:
        ``(partners, overflow)``: (N, K) int32 indices (K = capacity clipped to N - 1) of
        the spheres within ``lubrication_range`` times the largest radius, nearest first,
        padded with N; and a scalar bool, True when some sphere has more than K.
    """
    position = jax.lax.stop_gradient(jnp.asarray(position))
    n = position.shape[0]
    width = max(1, min(capacity, n - 1))
    radius = jax.lax.stop_gradient(jnp.broadcast_to(jnp.asarray(radius, position.dtype), (n,)))

    def host(x, a):
        from scipy.spatial import cKDTree

        x, a = np.asarray(x, dtype=float), np.asarray(a, dtype=float)
        if box is None:
            tree, points = cKDTree(x), x
        else:
            side = np.asarray(box, dtype=float)
            points = np.mod(x, side)
            points = np.where(points >= side, 0.0, points)
            tree = cKDTree(points, boxsize=side)
        # Self, K partners and one more (to see an overflow).
        k = min(width + 2, n)
        _, index = tree.query(points, k=k, distance_upper_bound=lubrication_range * a.max())
        index = np.asarray(index).reshape(n, k)
        index = np.where(index == np.arange(n)[:, None], n, index)  # drop self
        index = np.sort(index, axis=1, kind="stable")  # valid first (index < n), pad n
        overflow = bool(np.any(index[:, width:] < n)) if index.shape[1] > width else False
        out = np.full((n, width), n, dtype=np.int32)
        out[:, : min(width, index.shape[1])] = index[:, :width]
        return out, np.asarray(overflow)

    shapes = (jax.ShapeDtypeStruct((n, width), jnp.int32), jax.ShapeDtypeStruct((), jnp.bool_))
    return jax.pure_callback(host, shapes, position, radius, vmap_method="sequential")


def neighbour_candidates(position, radius, rows, rank, lubrication_range, *, separation,
                         capacity=DEFAULT_CAPACITY, total=None):  # fmt: skip
    """Jit-friendly pair list: for each listed sphere its ``capacity`` nearest partners,
    or (``total`` given) the first ``total`` pairs within range of all listed spheres.

    Arguments:
        position: (N, 3) centres (may be traced).
        radius: (N,) radii.
        rows: (R,) static indices of the spheres to list partners for.
        rank: (N,) static ints: sphere j is never a partner of row r when ``rank[j] <= r``
            (give each listed sphere its row number and the others R or more: then a
            sphere is not its own partner and a pair of listed spheres is listed once).
        lubrication_range: pairs with s = 2 r / (a_i + a_j) below it are valid.
        separation: ``scene.separation`` (minimum image in a periodic box).
        capacity: partners kept per row (at most N), when ``total`` is None.
        total: room for pairs in all: the valid pairs compacted into one list of that
            length (``jnp.nonzero`` with a static size) instead of ``capacity`` slots per
            row. A row's slots are mostly empty where the pairs of two listed spheres are
            listed once (all spheres mobile: ~1 in 8 slots used at capacity 18, each slot
            a pair kernel), so the compacted list is the cheaper one there.

    Returns:
        ``(pair_i, pair_j, valid, overflow)``: (R K,) (or (total,)) indices and validity,
        K = capacity clipped to N, and a scalar bool, True when some row has more valid
        partners than K (or the pairs are more than ``total``: the list dropped some).
    """
    rows = np.asarray(rows, dtype=np.int64)
    n = position.shape[0]
    if rows.size == 0:
        empty = jnp.zeros((0,), jnp.int32)
        return empty, empty, jnp.zeros((0,), bool), jnp.asarray(False)
    delta = separation(position[None, :, :] - position[rows][:, None, :])
    r2 = jnp.sum(delta * delta, axis=-1)
    reach = 0.5 * lubrication_range * (radius[rows][:, None] + radius[None, :])
    # Built in the program, not as an (R, N) constant (R N can be 10^8 for many mobile
    # spheres in a large bed).
    exclude = jnp.asarray(np.asarray(rank))[None, :] <= jnp.arange(rows.size)[:, None]
    within = jnp.logical_and(r2 < reach * reach, jnp.logical_not(exclude))
    if total is not None:
        found = jnp.sum(within)
        row, partner = jnp.nonzero(within, size=total, fill_value=0)
        valid = jnp.arange(total) < found
        pair_i = jnp.asarray(rows)[row]
        # Empty slots: a pair of the row's sphere with itself stays out of every kernel's
        # way (masked by ``valid``; a distinct stand-in partner keeps its blocks finite).
        partner = jnp.where(valid, partner, jnp.where(pair_i == 0, 1, 0))
        return pair_i, partner, valid, found > total
    overflow = jnp.any(jnp.sum(within, axis=1) > min(capacity, n))
    key = jnp.where(exclude, jnp.inf, r2)
    if capacity >= n:
        order = jnp.broadcast_to(jnp.arange(n), key.shape)
    else:
        _, order = jax.lax.top_k(-key, capacity)
    valid = jnp.take_along_axis(within, order, axis=1)
    pair_i = jnp.broadcast_to(jnp.asarray(rows)[:, None], order.shape)
    return pair_i.reshape(-1), order.reshape(-1), valid.reshape(-1), overflow


def sparse_lubrication(
    position, radius, model, *, box=None, pairs=None, velocity_only=False
) -> SparseLubrication:
    """The :class:`SparseLubrication` of N spheres, pairs from :func:`host_pairs`.

    Arguments:
        position: (N, 3) centres (concrete unless ``pairs`` is given).
        radius: scalar (uniform: the table's fast path) or (N,) radii.
        model: the model strategy object.
        box: None (unbounded) or (Lx, Ly, Lz): lubrication between nearest images.
        pairs: optional (P, 2) pair list (default: :func:`host_pairs` within the range).
        velocity_only: keep the force-velocity components (module docstring).

    Returns:
        :class:`SparseLubrication` acting on (N, c) vectors.
    """
    from ._boundary import EwaldSum

    position = jnp.asarray(position)
    n = position.shape[0]
    uniform = jnp.ndim(radius) == 0
    radius_array = jnp.broadcast_to(jnp.asarray(radius, position.dtype), (n,))
    if pairs is None:
        rng = model.lubrication_range if model.lubrication else 0.0
        pairs = host_pairs(position, radius_array, rng, box)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    boundary = UNBOUNDED if box is None else EwaldSum(tuple(float(b) for b in box), 0.0)
    pi, pj = jnp.asarray(pairs[:, 0]), jnp.asarray(pairs[:, 1])
    blocks = jitted_pair_blocks(position, radius_array, pi, pj, model, boundary, uniform,
                              velocity_only)  # fmt: skip
    return SparseLubrication(pi, pj, blocks, n)


@jit(what="the lubrication blocks")
def jitted_pair_blocks(position, radius, pair_i, pair_j, model, boundary, uniform, velocity_only):
    return pair_blocks(position, radius, pair_i, pair_j, model, boundary=boundary,
                       uniform=uniform, velocity_only=velocity_only)  # fmt: skip
