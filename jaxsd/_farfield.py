r"""Far field without matrices: the grand mobility as an operator x -> M x.

One interface for both boundaries (a constraint solve never asks which it is in):

* unbounded scenes: :class:`DirectSumOperator`, the RPY grand mobility of
  :func:`jaxsd._mobility.grand_mobility` applied pair by pair, O(N^2) work and O(N)
  memory (rows in chunks, no N x N storage);
* periodic cells: :class:`jaxsd._spectral_ewald.SpectralEwaldOperator`, the Ewald sum of
  :func:`jaxsd._ewald.periodic_grand_mobility` in O(N log N) by the spectral Ewald method
  (Lindbo & Tornberg, J. Comput. Phys. 229, 8994, 2010; Fiore, Balboa Usabiaga, Donev &
  Swan, J. Chem. Phys. 146, 124116, 2017; Fiore & Swan, J. Fluid Mech. 878, 544, 2019).

:func:`farfield_operator` picks one. The vector layout is that of the dense matrices:
sphere-major, per sphere [F(3)], [F(3), T(3)] or [F(3), T(3), S(5)] (stresslet basis of
``_mobility``), so that ``operator(x)`` is ``M @ x``; the result is the generalised
velocity (U, Omega, -E) in the same order. Operators are ``eqx.Module`` PyTrees: they can
be built and applied inside ``jit``, and differentiated with respect to the positions
(gradients flow through every pair displacement and, in a periodic cell, through the
Gaussian spreading and interpolation; the neighbour list itself is piecewise constant).
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._ewald import _check_spheres
from ._mobility import (
    FUNCTION_NAMES,
    level_size,
    mobility_functions,
    pair_frame_basis,
    self_mobility_block,
)
from ._operator import FarFieldOperator
from ._spectral_ewald import spectral_ewald_operator

__all__ = ["FarFieldOperator", "DirectSumOperator", "farfield_operator", "pair_product"]

#: Pairs a direct-sum chunk computes at once (rows x N; some 45 temporaries of one double
#: per pair at FTS, ~6 MB): sets the chunk size, not the result. Measured at N = 1024,
#: FTS: 136 ms a product with 5 rows a chunk, 97-107 ms with 10-80 (2-core CPU).
DIRECT_SUM_CHUNK_PAIRS = 16384

#: From this many spheres the direct sum computes each pair once for both directions
#: (M_ji = M_ij^T), in square tiles of TILE x TILE pairs. Measured (one process, 2-core
#: CPU, best of 5): a product at N = 512 FTS 27.5 -> 22.6 ms, N = 1024 FTS 124-127 ->
#: 113-115 ms, N = 1024 FT 110 -> 65 ms; at N = 256 FTS the rows were faster (5.2
#: against 10.5 ms with tiles of 128). Tiles of 64, 128 and 256 pairs a side were slower
#: at N = 1024 (108, 130, 142 ms): the pair kernel is bound by the memory traffic of its
#: intermediates, which a tile of 32 x 32 keeps in cache.
TILED_FROM = 512
TILE = 32


# --------------------------------------------------------------------------------------
# Unbounded: the chunked direct sum
# --------------------------------------------------------------------------------------


def pair_product(d, r, a_i, a_j, x_j, level: str):
    """(..., k) M_ij x_j for pairs with unit vectors d from sphere i to j, distances r > 0
    and radii (a_i, a_j): the RPY blocks of :func:`jaxsd._mobility.pair_mobility_block`
    (overlapping forms included) applied as Q X Q^T x_j without forming any block.

    x_j is taken into the pair frame (forces with P^T, torques with -H^T, stresslets as
    P^T S P), multiplied by the pair-frame block's non-zero entries (25 of 121 at FTS, one
    scalar function each) and taken back; every intermediate is a few numbers per pair.
    Forming the (..., k, k) rotations and blocks and multiplying them out had cost ~20x
    the arithmetic (and memory traffic) of this (benchmarks/README.md, "Pair kernels")."""
    functions = (mobility_functions(r, a_i, a_j, level), mobility_functions(r, a_j, a_i, level))
    d = [d[..., c] for c in range(3)]
    x_j = [x_j[..., c] for c in range(level_size(level))]
    return jnp.stack(_frame_product(d, functions, x_j, level), axis=-1)


@functools.cache
def _frame_entries(level: str):
    """The non-zero entries (a, b, function number, coefficient) of the pair-frame block
    :func:`jaxsd._mobility.pair_frame_block` (row functions first, then reverse)."""
    basis = pair_frame_basis(level, 1, -1)
    flat = basis.reshape((-1,) + basis.shape[2:])
    entries = []
    for a, b in zip(*np.nonzero(np.any(np.abs(flat) > 1e-15, axis=0)), strict=True):
        (numbers,) = np.nonzero(np.abs(flat[:, a, b]) > 1e-15)
        entries.append((int(a), int(b), [(int(n), float(flat[n, a, b])) for n in numbers]))
    return entries


def _frame_product(d, functions, x, level: str, transpose: bool = False):
    """Q X Q^T x for the pair frame of d and the block X of the scalar ``functions``
    (row, reverse mappings): d a list of 3 arrays (the components), x of k, the result k.

    Written component by component, every quantity a (...) array of pairs: the pairs
    are then the arrays' minor axis, which XLA:CPU vectorises, where (..., 3, 3) forms
    reduce over axes of length 3 (measured 3-4x slower for the same arithmetic). The
    frame map is the reflection H = I - c v v^T of :func:`jaxsd._mobility.pair_rotation`
    (c = 2 / |v|^2, P = sigma H, pseudo-vectors by -H), applied as x - c v (v . x), and
    a stresslet as H S H = S - c (v w^T + w v^T) + c^2 (v . w) v v^T with w = S v: the
    same map into the pair frame and out of it (H and P are symmetric, sigma^2 = 1).

    ``transpose``: Q X^T Q^T x, the block M_ij^T = M_ji (the grand mobility is symmetric)
    applied to x: the other direction of the same pair from the same functions."""
    k = level_size(level)
    sigma, v, c = _frame_components(d)
    local = [sigma * e for e in _reflect(v, c, x[:3])]
    if k > 3:
        local += [-e for e in _reflect(v, c, x[3:6])]
    if k > 6:
        local += _reflect_stresslet(v, c, x[6:])
    names = FUNCTION_NAMES[level]
    f = [functions[0][n] for n in names] + [functions[1][n] for n in names]
    rows = [None] * k
    for a, b, terms in _frame_entries(level):
        if transpose:
            a, b = b, a
        value = _combination([(f[n], c_) for n, c_ in terms]) * local[b]
        rows[a] = value if rows[a] is None else rows[a] + value
    zero = jnp.zeros_like(local[0])
    y = [zero if row is None else row for row in rows]
    out = [sigma * e for e in _reflect(v, c, y[:3])]
    if k > 3:
        out += [-e for e in _reflect(v, c, y[3:6])]
    if k > 6:
        out += _reflect_stresslet(v, c, y[6:])
    return out


def _combination(terms):
    """sum c_n f_n for (array, coefficient) terms, skipping the unit coefficients' products."""
    total = None
    for value, c in terms:
        term = value if c == 1.0 else (-value if c == -1.0 else c * value)
        total = term if total is None else total + term
    return total


def _frame_components(d):
    """sigma, v and c = 2 / |v|^2 of the reflection H = I - c v v^T with v = e_z - sigma
    d (sigma = +1 if d_z < 0 else -1, so |v|^2 >= 2) of :func:`jaxsd._mobility.frame_reflection`."""
    sigma = jnp.where(d[2] < 0.0, 1.0, -1.0).astype(d[2].dtype)
    v = [-sigma * d[0], -sigma * d[1], 1.0 - sigma * d[2]]
    return sigma, v, 2.0 / (v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _reflect(v, c, x):
    """H x = x - c v (v . x) for lists of three arrays."""
    t = c * (v[0] * x[0] + v[1] * x[1] + v[2] * x[2])
    return [x[0] - t * v[0], x[1] - t * v[1], x[2] - t * v[2]]


_R2, _R6 = 1.0 / math.sqrt(2.0), 1.0 / math.sqrt(6.0)


def _reflect_stresslet(v, c, s):
    """H S H for the stresslet 5-vector s (S = sum_m s_m B^m, STRESSLET_BASIS), read back
    as B^m : (H S H)."""
    xx, yy, zz = _R2 * s[0] + _R6 * s[1], _R6 * s[1] - _R2 * s[0], -2.0 * _R6 * s[1]
    xy, xz, yz = _R2 * s[2], _R2 * s[3], _R2 * s[4]
    w = [xx * v[0] + xy * v[1] + xz * v[2],
         xy * v[0] + yy * v[1] + yz * v[2],
         xz * v[0] + yz * v[1] + zz * v[2]]  # fmt: skip
    g = c * c * (v[0] * w[0] + v[1] * w[1] + v[2] * w[2])

    def entry(plain, a, b):
        return plain - c * (v[a] * w[b] + w[a] * v[b]) + g * v[a] * v[b]

    mxx, myy, mzz = entry(xx, 0, 0), entry(yy, 1, 1), entry(zz, 2, 2)
    mxy, mxz, myz = entry(xy, 0, 1), entry(xz, 0, 2), entry(yz, 1, 2)
    return [_R2 * (mxx - myy), _R6 * (mxx + myy - 2.0 * mzz),
            2.0 * _R2 * mxy, 2.0 * _R2 * mxz, 2.0 * _R2 * myz]  # fmt: skip


class DirectSumOperator(FarFieldOperator):
    """Unbounded far-field grand mobility applied by direct summation over all pairs.

    ``(M x)_i = M_ii x_i + sum_{j != i} M_ij x_j`` with the blocks of
    :func:`jaxsd._mobility.grand_mobility` (the generalised RPY tensor with the
    overlapping forms of Zuk et al. 2014): exact to rounding, O(N^2) work, O(N) memory
    (``chunk`` rows at a time, ``lax.map``; from :data:`TILED_FROM` spheres each pair
    once for both directions, in tiles).
    """

    chunk: int = eqx.field(static=True)

    def _apply(self, x):
        position, radius, level = self.position, self.radius, self.level
        n = self.count
        own = self_mobility_block(radius, level)
        self_part = jnp.einsum("nab,nb->na", own, x)
        if n < 2:
            return self_part
        if n >= TILED_FROM:
            return self_part + self._tiled(x)

        columns = [position[:, c] for c in range(3)]
        parts = [x[:, c] for c in range(x.shape[1])]

        def row(i):
            # Component by component, the N partners on the minor axis (_frame_product).
            same = jnp.arange(n) == i
            # Self pair: a stand-in direction keeps inf/nan out of the masked branch.
            delta = [jnp.where(same, 1.0 if c == 0 else 0.0, columns[c] - position[i, c])
                     for c in range(3)]  # fmt: skip
            r = jnp.sqrt(delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2])
            r = jnp.where(same, 2.0 * (radius[i] + radius), r)
            functions = (mobility_functions(r, radius[i], radius, level),
                         mobility_functions(r, radius, radius[i], level))  # fmt: skip
            y = _frame_product([c / r for c in delta], functions, parts, level)
            return jnp.sum(jnp.where(same, 0.0, jnp.stack(y)), axis=-1)

        pairs = jax.lax.map(row, jnp.arange(n), batch_size=min(self.chunk, n))
        return self_part + pairs

    def _tiled(self, x):
        """sum_{j != i} M_ij x_j with each pair computed once for both directions: square
        tiles of ``TILE`` x ``TILE`` pairs (row block I, column block J >= I; below the
        diagonal of a diagonal tile masked out), each giving M_ij x_j to its rows and
        M_ji x_i = M_ij^T x_i to its columns from one evaluation of the geometry and the
        scalar functions."""
        position, radius, level = self.position, self.radius, self.level
        n, k = self.count, x.shape[1]
        blocks = -(-n // TILE)
        size = blocks * TILE
        pad = size - n
        radius = jnp.broadcast_to(radius, (n,))
        # Padding spheres (copies of the last) are masked out of every pair, as are the
        # diagonal and lower triangle of the diagonal tiles.
        filler = jnp.broadcast_to(position[-1], (pad, 3))
        position = jnp.concatenate([position, filler])
        radius = jnp.concatenate([radius, jnp.broadcast_to(radius[-1], (pad,))])
        x = jnp.concatenate([x, jnp.zeros((pad, k), x.dtype)])
        span = jnp.arange(TILE)

        def tile(total, t):
            i, j = _upper_pair(t, blocks)
            i, j = i * TILE, j * TILE
            p_i = jax.lax.dynamic_slice_in_dim(position, i, TILE)
            p_j = jax.lax.dynamic_slice_in_dim(position, j, TILE)
            a_i = jax.lax.dynamic_slice_in_dim(radius, i, TILE)[:, None]
            a_j = jax.lax.dynamic_slice_in_dim(radius, j, TILE)[None, :]
            x_i = jax.lax.dynamic_slice_in_dim(x, i, TILE)
            x_j = jax.lax.dynamic_slice_in_dim(x, j, TILE)
            rows, cols = (i + span)[:, None], (j + span)[None, :]
            keep = (cols > rows) & (cols < n)
            # Masked pairs: a stand-in direction and distance keep inf/nan out of them.
            delta = [jnp.where(keep, p_j[None, :, c] - p_i[:, None, c], 1.0 if c == 0 else 0.0)
                     for c in range(3)]  # fmt: skip
            r = jnp.sqrt(delta[0] * delta[0] + delta[1] * delta[1] + delta[2] * delta[2])
            r = jnp.where(keep, r, 2.0 * (a_i + a_j))
            a_i, a_j = jnp.broadcast_to(a_i, r.shape), jnp.broadcast_to(a_j, r.shape)
            functions = (mobility_functions(r, a_i, a_j, level),
                         mobility_functions(r, a_j, a_i, level))  # fmt: skip
            d = [c / r for c in delta]
            to_rows = _frame_product(d, functions, [x_j[None, :, c] for c in range(k)], level)
            to_cols = _frame_product(d, functions, [x_i[:, None, c] for c in range(k)], level,
                                     transpose=True)  # fmt: skip
            y_i = jnp.stack([jnp.sum(jnp.where(keep, e, 0.0), axis=1) for e in to_rows], -1)
            y_j = jnp.stack([jnp.sum(jnp.where(keep, e, 0.0), axis=0) for e in to_cols], -1)
            total = jax.lax.dynamic_update_slice_in_dim(
                total, jax.lax.dynamic_slice_in_dim(total, i, TILE) + y_i, i, 0
            )
            total = jax.lax.dynamic_update_slice_in_dim(
                total, jax.lax.dynamic_slice_in_dim(total, j, TILE) + y_j, j, 0
            )
            return total, None

        tiles = jnp.arange(blocks * (blocks + 1) // 2)
        total, _ = jax.lax.scan(tile, jnp.zeros((size, k), x.dtype), tiles)
        return total[:n]


def _upper_pair(t, blocks: int):
    """(I, J), I <= J < blocks, of the t-th tile of the upper triangle in row-major order
    (row I starts at I B - I (I - 1) / 2): the root of that quadratic, then one integer
    correction either way for its rounding."""
    start = lambda i: i * blocks - i * (i - 1) // 2  # noqa: E731
    b = 2.0 * blocks + 1.0
    i = jnp.floor((b - jnp.sqrt(b * b - 8.0 * t)) / 2.0).astype(t.dtype)
    i = jnp.clip(i, 0, blocks - 1)
    i = jnp.where(start(i) > t, i - 1, i)
    i = jnp.where((i + 1 < blocks) & (start(i + 1) <= t), i + 1, i)
    return i, i + t - start(i)


def _direct_chunk(n: int, level: str) -> int:
    return max(1, min(n, DIRECT_SUM_CHUNK_PAIRS // max(1, n)))


def farfield_operator(
    position,
    radius,
    box=None,
    level: str = "FTS",
    *,
    tolerance: float = 1e-8,
    radius_max: float | None = None,
    **options,
) -> FarFieldOperator:
    """The far-field grand mobility of N spheres as an operator x -> M x.

    Unbounded (``box=None``): :class:`DirectSumOperator`, exact (``tolerance`` unused),
    equal to ``jaxsd._mobility.grand_mobility(position, radius, level) @ x``.
    Periodic (``box`` given): :class:`jaxsd._spectral_ewald.SpectralEwaldOperator`, equal
    to ``jaxsd._ewald.periodic_grand_mobility(position, radius, box, level) @ x`` to
    ``tolerance`` (relative error of the product; parameters and error estimates in
    :func:`jaxsd._spectral_ewald.spectral_ewald_parameters`).

    Arguments:
        position: (N, 3) centres (may be traced).
        radius: scalar or (N,) radii (may be traced).
        box: (Lx, Ly, Lz) of a periodic cell (concrete), or None.
        level: "F", "FT" or "FTS".
        tolerance: periodic: the requested accuracy, 1e-3 ... 1e-10 (float64 needed).
        radius_max: the largest radius, for the periodic truncation (default: from
            concrete radii, else required).
        **options: passed to the periodic operator's builder
            (:func:`jaxsd._spectral_ewald.spectral_ewald_operator`: ``real_cutoff``,
            ``max_neighbours``, ``cell_capacity``) or to the direct sum (``chunk``).

    Returns:
        A :class:`FarFieldOperator`: ``op(x)`` for x of shape (N k,) or (N, k);
        symmetric positive definite for non-overlapping spheres. Jit-compatible and
        differentiable with respect to ``position`` (and ``radius``).
    """
    position, radius = _check_spheres(position, radius)  # the dense Ewald sum's checks
    n = position.shape[0]
    level_size(level)
    if box is None:
        chunk = int(options.pop("chunk", _direct_chunk(n, level)))
        if options:
            raise TypeError(f"unknown options for the direct sum: {sorted(options)}")
        return DirectSumOperator(position, radius, level, chunk)
    return spectral_ewald_operator(
        position, radius, box, level, tolerance=tolerance, radius_max=radius_max, **options
    )
