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

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._ewald import _check_spheres
from ._mobility import (
    FUNCTION_NAMES,
    STRESSLET_BASIS,
    frame_reflection,
    level_size,
    mobility_functions,
    pair_frame_basis,
    self_mobility_block,
)
from ._operator import FarFieldOperator
from ._spectral_ewald import spectral_ewald_operator

__all__ = ["FarFieldOperator", "DirectSumOperator", "farfield_operator", "pair_product"]

#: Bytes of pair blocks a direct-sum chunk may hold at once (rows x N x k x k doubles, a
#: few temporaries each); sets the chunk size, not the result.
DIRECT_SUM_CHUNK_BYTES = 32 * 2**20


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
    return _frame_product(d, functions, x_j, level)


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


def _frame_product(d, functions, x, level: str):
    """(..., k) Q X Q^T x for the pair frame of d and the block X of the scalar
    ``functions`` (row, reverse mappings)."""
    k = level_size(level)
    p, pseudo = frame_reflection(d)  # (..., 3, 3): P for polar vectors, -H for pseudo-vectors
    parts = [_apply_t(p, x[..., :3])]
    if k > 3:
        parts.append(_apply_t(pseudo, x[..., 3:6]))
    if k > 6:
        parts.append(_stresslet_to_frame(p, x[..., 6:]))
    local = jnp.concatenate(parts, axis=-1) if len(parts) > 1 else parts[0]
    names = FUNCTION_NAMES[level]
    f = [functions[0][n] for n in names] + [functions[1][n] for n in names]
    rows = [None] * k
    for a, b, terms in _frame_entries(level):
        value = sum(c * f[n] for n, c in terms) * local[..., b]
        rows[a] = value if rows[a] is None else rows[a] + value
    zero = jnp.zeros_like(local[..., 0])
    y = jnp.stack([zero if row is None else row for row in rows], axis=-1)
    out = [_apply(p, y[..., :3])]
    if k > 3:
        out.append(_apply(pseudo, y[..., 3:6]))
    if k > 6:
        out.append(_stresslet_from_frame(p, y[..., 6:]))
    return jnp.concatenate(out, axis=-1) if len(out) > 1 else out[0]


def _apply(m, v):  # (..., 3, 3) @ (..., 3)
    return jnp.sum(m * v[..., None, :], axis=-1)


def _apply_t(m, v):  # (..., 3, 3)^T @ (..., 3)
    return jnp.sum(m * v[..., :, None], axis=-2)


def _stresslet_matrix(s):  # (..., 5) -> (..., 3, 3): sum_m s_m B^m
    return jnp.sum(s[..., :, None, None] * jnp.asarray(STRESSLET_BASIS, s.dtype), axis=-3)


def _stresslet_vector(m):  # (..., 3, 3) -> (..., 5): B^m : M
    return jnp.sum(m[..., None, :, :] * jnp.asarray(STRESSLET_BASIS, m.dtype), axis=(-2, -1))


def _congruence(p, m):  # P^T M P
    left = jnp.sum(p[..., :, :, None] * m[..., :, None, :], axis=-3)  # (P^T M)[a, j]
    return jnp.sum(left[..., :, :, None] * p[..., None, :, :], axis=-2)


def _stresslet_to_frame(p, s):  # S' = Q5^T S: P^T S P
    return _stresslet_vector(_congruence(p, _stresslet_matrix(s)))


def _stresslet_from_frame(p, s):  # S = Q5 S': P S' P^T
    return _stresslet_vector(_congruence(jnp.swapaxes(p, -1, -2), _stresslet_matrix(s)))


class DirectSumOperator(FarFieldOperator):
    """Unbounded far-field grand mobility applied by direct summation over all pairs.

    ``(M x)_i = M_ii x_i + sum_{j != i} M_ij x_j`` with the blocks of
    :func:`jaxsd._mobility.grand_mobility` (the generalised RPY tensor with the
    overlapping forms of Zuk et al. 2014): exact to rounding, O(N^2) work, O(N) memory
    (``chunk`` rows at a time, ``lax.map``).
    """

    chunk: int = eqx.field(static=True)

    def _apply(self, x):
        position, radius, level = self.position, self.radius, self.level
        n = self.count
        own = self_mobility_block(radius, level)
        self_part = jnp.einsum("nab,nb->na", own, x)
        if n < 2:
            return self_part

        def row(i):
            delta = position - position[i]  # x_j - x_i
            same = jnp.arange(n) == i
            # Self pair: a stand-in distance keeps inf/nan out of the masked branch.
            stand_in = jnp.asarray([2.0, 0.0, 0.0], x.dtype) * (radius[i] + radius)[:, None]
            delta = jnp.where(same[:, None], stand_in, delta)
            r = jnp.sqrt(jnp.sum(delta * delta, axis=-1))
            y = pair_product(delta / r[:, None], r, radius[i], radius, x, level)
            return jnp.sum(jnp.where(same[:, None], 0.0, y), axis=0)

        pairs = jax.lax.map(row, jnp.arange(n), batch_size=min(self.chunk, n))
        return self_part + pairs


def _direct_chunk(n: int, level: str) -> int:
    k = level_size(level)
    return max(1, min(n, DIRECT_SUM_CHUNK_BYTES // max(1, 8 * 6 * n * k * k)))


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
