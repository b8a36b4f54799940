r"""Stokesian Dynamics resistance: far-field inverse plus pairwise lubrication.

Durlofsky, Brady & Bossis (J. Fluid Mech. 180, 21, 1987) and Brady & Bossis (Annu. Rev.
Fluid Mech. 20, 111, 1988):

    R = (M^inf)^-1 + sum_pairs w(s) [R2B_exact - R2B_inf],     R2B_inf = (M2B^inf)^-1,

with M^inf the far-field grand mobility of ``_mobility`` and M2B^inf the same for the pair
alone, so that for two spheres the method is exact. Generalised velocity
(U - U^inf, Omega - Omega^inf, -E^inf), generalised force (F, T, S) exerted by the spheres
on the fluid; ``F^H = -R_FU (U - U^inf)``. The stresslet basis is that of ``_mobility``.

Exact two-sphere resistance (Jeffrey & Onishi, J. Fluid Mech. 139, 261, 1984, sec. 1;
Jeffrey, Phys. Fluids A 4, 16, 1992; forms restated in Kim & Karrila 1991, sec. 7.2 and
Townsend, arXiv:1802.08226), in the tensor forms of
``_mobility.pair_tensors`` with d the unit vector from sphere 1 to sphere 2 and the
dimensional factors (the Jeffrey-Onishi normalisation; verified, see below)

    A^(ab) = 3 pi (a_a + a_b) [X^A_ab, Y^A_ab]      B^(ab) = pi (a_a + a_b)^2 Y^B_ab
    C^(ab) = pi (a_a + a_b)^3 [X^C_ab, Y^C_ab]      G^(ab) = pi (a_a + a_b)^2 [X^G_ab, Y^G_ab]
    H^(ab) = pi (a_a + a_b)^3 Y^H_ab                M^(ab) = (5/6) pi (a_a + a_b)^3 [X^M, Y^M, Z^M]

(so 6 pi a, 4 pi a^2, 8 pi a^3, 4 pi a^2, 8 pi a^3, 20/3 pi a^3 for the "11" functions).
The scalars come from ``jaxsd.resistance_scalars(s, lam)`` (s = r / a_1, lam = a_2 / a_1).
Sphere 2's rows use the relabelling relations of JO84 and Jeffrey (1992): exchanging the
spheres sends lam -> 1/lam, s -> s / lam (s_JO is unchanged) and d -> -d,

    X^A_22(s, lam) = X^A_11(s/lam, 1/lam),  Y^B_22(s, lam) = -Y^B_11(s/lam, 1/lam),
    X^A_21(s, lam) = X^A_12(s/lam, 1/lam),  Y^B_21(s, lam) = -Y^B_12(s/lam, 1/lam), ...

(the sign flips for B and G, whose tensors are odd in d); here this is done by evaluating
the "11" and "12" scalars at (s/lam, 1/lam) and building sphere 2's rows with -d. The
(2, 1) block is the transpose of the (1, 2) block (reciprocal theorem), so R2B_exact is
exactly symmetric. A^(12), C^(12) and M^(12) (even in d, equal to their "21" partners in
exact arithmetic) use the mean of both evaluations, so that relabelling the spheres leaves
the matrix unchanged to rounding even where the scalar table's interpolation error is not
symmetric (about 1e-8 relative).

Normalisation check (tests/test_resistance.py): at large separation R2B_exact must agree
with R2B_inf = (M2B^inf)^-1 up to the reflections the far-field mobility leaves out;
every block agrees, the mismatch falling off as s^-4 or faster relative to the block,
which fixes every prefactor and sign above (a factor 2 in B, G or H, or a sign, would
leave an O(1) relative mismatch in the "12" blocks).

Policies (``_constants``):

* Gap: xi = 2 r / (a_i + a_j) - 2 (Jeffrey & Onishi's gap, in mean radii). Below
  ``LUBRICATION_GAP_CUTOFF`` the exact two-sphere resistance at xi = cutoff is used;
  R2B_inf is evaluated at the true distance, so a lone pair is exact at max(xi, cutoff).
* Range and switch-off: pairs with s = 2 r / (a_i + a_j) below ``model.lubrication_range``
  (default 4) are corrected, with weight w = t^2 (3 - 2 t), t = (range - s) / (f range),
  f = ``LUBRICATION_TAPER_FRACTION`` = 0.15 (w = 1 for s <= 0.85 range, C1 at both ends).
  What is neglected beyond the range is the correction itself. Measured for two equal
  spheres (series evaluator of ``jaxsd._twobody``), as |Delta X11A| / X11A with
  Delta = R2B_exact - R2B_inf: at FTS 2.0e-3 at s = 4 (6.2e-3 at 3.4, 1.5e-4 at 6,
  2.6e-5 at 8, 6.6e-6 at 10), falling off as about s^-6.2; at F and FT (no stresslet
  in M^inf, so the far field misses more) 1.8e-2 at s = 4, 3.2e-3 at 6, 3.9e-4 at 10,
  about s^-4.2. Transverse (Y11A) parts are 5-10x smaller. Inside the switch-off band
  the neglected part grows smoothly from 0 to these values.
  ``tests/test_resistance.py::test_neglected_correction_beyond_range`` checks them.
* Overlaps (xi < 0): the clamped lubrication (xi = cutoff) and the overlapping far-field
  forms of ``_mobility`` are used; overlaps up to ``OVERLAP_TOLERANCE`` are tolerated,
  all are counted in the diagnostics (``return_diagnostics=True``).
"""

from __future__ import annotations

import functools
import math
import warnings
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from ._compile import jit
from ._constants import (
    LUBRICATION_GAP_CUTOFF,
    LUBRICATION_TAPER_FRACTION,
    OVERLAP_TOLERANCE,
    TWOBODY_LAM_MAX,
    TWOBODY_LAM_MIN,
)
from ._custom_types import (
    GrandResistanceMatrix,
    PairsLike,
    PointsLike,
    RadiusLike,
    ResistanceMatrix,
)
from ._mobility import (
    FUNCTION_NAMES,
    grand_mobility,
    level_size,
    mobility_functions,
    pair_frame_basis,
    pair_rotation,
    rotate_block,
    self_mobility_block,
)
from ._models import AbstractModel, StokesianDynamics, check_model
from ._twobody._interp import ScalarRows

#: Default model of the public functions: FTS with lubrication for s < 4.
DEFAULT_MODEL = StokesianDynamics()


def _resistance_scalars(s, lam):
    # Imported on first use: jaxsd._twobody is built by its own module and may import
    # this package's constants; a late import keeps the module graph acyclic.
    from ._twobody import resistance_scalar_rows

    return resistance_scalar_rows(s, lam)


# --------------------------------------------------------------------------------------
# Two-sphere matrices
# --------------------------------------------------------------------------------------


#: Per scalar function of ``_mobility.FUNCTION_NAMES``: the Jeffrey-Onishi scalar's letters
#: (X11A is "X" + "11" + "A") and its dimensional factor c (a_a + a_b)^p (module docstring).
_JO_FUNCTIONS = {
    "xa": ("X", "A", 3.0 * math.pi, 1), "ya": ("Y", "A", 3.0 * math.pi, 1),
    "yb": ("Y", "B", math.pi, 2),
    "xc": ("X", "C", math.pi, 3), "yc": ("Y", "C", math.pi, 3),
    "xg": ("X", "G", math.pi, 2), "yg": ("Y", "G", math.pi, 2),
    "yh": ("Y", "H", math.pi, 3),
    "xm": ("X", "M", 5.0 / 6.0 * math.pi, 3), "ym": ("Y", "M", 5.0 / 6.0 * math.pi, 3),
    "zm": ("Z", "M", 5.0 / 6.0 * math.pi, 3),
}  # fmt: skip

#: The scalar functions of the blocks that are even in d (A, C, M).
_EVEN_FUNCTIONS = ("xa", "ya", "xc", "yc", "xm", "ym", "zm")


def _dimensional(sc, a_1, a_2, level):
    """Dimensional functions of sphere 1's rows, as ("11", "12") vectors over
    ``FUNCTION_NAMES[level]``: the scalars times c (2 a_1)^p and c (a_1 + a_2)^p."""
    names = FUNCTION_NAMES[level]
    const = np.array([_JO_FUNCTIONS[n][2] for n in names])
    power = np.array([_JO_FUNCTIONS[n][3] for n in names]) - 1

    def scaled(pair, length):
        letters = [_JO_FUNCTIONS[n] for n in names]
        keys = [f"{x}{pair}{y}" for x, y, _, _ in letters]
        if isinstance(sc, ScalarRows):
            values = sc.take(keys)
        else:
            values = jnp.stack([sc[k] for k in keys], axis=-1)
        length = jnp.asarray(length)[..., None]
        powers = jnp.concatenate([length, length * length, length * length * length], -1)
        return values * (const * powers[..., power])

    return scaled("11", 2.0 * a_1), scaled("12", a_1 + a_2)


@functools.cache
def _pair_matrix_basis(level: str, exact: bool) -> np.ndarray:
    """(4F or 2F, 2k, 2k) constants: the pair-frame two-sphere matrix as one linear map.

    ``exact``: R2B_exact from the function vectors (f11, f12, f21, f22) (sphere 2's rows
    with d = -e_z); else the off-diagonal blocks of M2B^inf from the (i <- j, j <- i)
    mobility functions (the self blocks are added separately)."""
    k = level_size(level)

    def place(block, at):
        out = np.zeros((block.shape[0], 2 * k, 2 * k))
        i, j = at
        out[:, i * k : (i + 1) * k, j * k : (j + 1) * k] = block
        if i != j:
            out[:, j * k : (j + 1) * k, i * k : (i + 1) * k] = block.transpose(0, 2, 1)
        return out

    if not exact:
        cross = pair_frame_basis(level, 1, -1)
        return np.concatenate([place(cross[0], (0, 1)), place(cross[1], (0, 1))])
    same_1, cross, same_2 = (
        pair_frame_basis(level, *signs) for signs in ((1, 1), (1, -1), (-1, -1))
    )
    return np.concatenate([
        place(same_1[0] + same_1[1], (0, 0)), place(cross[0], (0, 1)),
        place(cross[1], (0, 1)), place(same_2[0] + same_2[1], (1, 1)),
    ])  # fmt: skip


def _basis_product(f, basis: np.ndarray):
    """sum_n f[..., n] basis[n]: (..., F) with (F, a, b) constants -> (..., a, b), as one
    matrix product of the materialised functions. (Without the barrier XLA:CPU folds the
    sparse constant basis into one elementwise loop that recomputes every function for
    each of the 4k^2 entries: in a profile of one 2d-11 FTS velocity solve, per-operation
    tracing on, that loop took 71 us, the largest operation left.)"""
    f = jax.lax.optimization_barrier(f)
    out = f @ jnp.asarray(basis.reshape(basis.shape[0], -1), f.dtype)
    return out.reshape(f.shape[:-1] + basis.shape[1:])


@functools.cache
def _force_velocity_entries(level: str) -> np.ndarray:
    """Rows / columns of the (2k, 2k) pair matrix in the force-velocity part (U, Omega of
    both spheres: 2q of them), in order."""
    k = level_size(level)
    q = min(k, 6)
    return np.concatenate([np.arange(q), k + np.arange(q)])


def _two_sphere_local(a_1, a_2, level, view_1, view_2, keep=None):
    """R2B_exact in the pair frame (d = e_z), (..., 2k, 2k), from the scalars of sphere 1's
    view (s = r/a_1, lam = a_2/a_1) and of sphere 2's view (s = r/a_2, lam = a_1/a_2); see
    the module docstring. Sphere 2's rows are built with -d (d = -e_z)."""
    f11, f12 = _dimensional(view_1, a_1, a_2, level)
    f22, f21 = _dimensional(view_2, a_2, a_1, level)
    # A^(12), C^(12), M^(12) are even in d and equal A^(21), ... in exact arithmetic; the
    # mean of both views makes the matrix exactly invariant under relabelling the spheres
    # (the table's interpolation error is not symmetric).
    even = np.array([n in _EVEN_FUNCTIONS for n in FUNCTION_NAMES[level]])
    mean = 0.5 * (f12 + f21)
    f12, f21 = jnp.where(even, mean, f12), jnp.where(even, mean, f21)
    f = jnp.concatenate([f11, f12, f21, f22], axis=-1)
    basis = _pair_matrix_basis(level, True)
    return _basis_product(f, basis if keep is None else basis[:, keep][:, :, keep])


def _two_sphere_mobility_local(r, a_1, a_2, level):
    """M2B^inf in the pair frame (d = e_z), (..., 2k, 2k), for distances r (...)."""
    names = FUNCTION_NAMES[level]
    f_12, f_21 = mobility_functions(r, a_1, a_2, level), mobility_functions(r, a_2, a_1, level)
    f = jnp.stack([g[n] for g in (f_12, f_21) for n in names], axis=-1)
    out = _basis_product(f, _pair_matrix_basis(level, False))
    k = level_size(level)
    shape = jnp.shape(r)
    lead = [(0, 0)] * len(shape)
    # The self blocks on the diagonal by padding (fused), not `.at[].add` (a scatter loop).
    self_1 = jnp.broadcast_to(self_mobility_block(a_1, level), shape + (k, k))
    self_2 = jnp.broadcast_to(self_mobility_block(a_2, level), shape + (k, k))
    return out + jnp.pad(self_1, lead + [(0, k), (0, k)]) + jnp.pad(self_2, lead + [(k, 0), (k, 0)])


def _both_views(r, a_1, a_2, scalars):
    """Scalars of both views for P pairs in one flat call of ``scalars`` (2P points), or
    two calls with a scalar lam when both radii are scalars (the table's fast path)."""
    scalars = _resistance_scalars if scalars is None else scalars
    if jnp.ndim(a_1) == 0 and jnp.ndim(a_2) == 0:
        if a_2 is a_1:  # one radius for both (a monodisperse scene): the views coincide
            view_1 = scalars(r / a_1, 1.0)  # lam = 1 as a number: the table's fast path
            return view_1, view_1
        return scalars(r / a_1, a_2 / a_1), scalars(r / a_2, a_1 / a_2)
    a_1, a_2 = jnp.broadcast_to(a_1, r.shape), jnp.broadcast_to(a_2, r.shape)
    p = r.shape[0]
    both = scalars(jnp.concatenate([r / a_1, r / a_2]), jnp.concatenate([a_2 / a_1, a_1 / a_2]))
    if isinstance(both, ScalarRows):
        return both.rows(slice(None, p)), both.rows(slice(p, None))
    return {k: v[:p] for k, v in both.items()}, {k: v[p:] for k, v in both.items()}


def two_sphere_resistance(r, d, a_1, a_2, level: str, scalars=None):
    """Exact two-sphere grand resistance R2B_exact, (2k, 2k), ordering [sphere 1, sphere 2].

    Arguments:
        r: centre distance (> 0).
        d: (3,) unit vector from sphere 1 to sphere 2.
        a_1, a_2: radii.
        level: "F" (A blocks), "FT" (A, B, C) or "FTS" (A, B, C, G, H, M).
        scalars: ``(s, lam) -> mapping`` of the 22 Jeffrey-Onishi scalars (s an array,
            lam a scalar or an array like s); default ``jaxsd.resistance_scalars``.

    Returns:
        Symmetric (2k, 2k) array, dimensional (mu = 1), forces on the fluid.
    """
    r = jnp.reshape(jnp.asarray(r), (1,))
    view_1, view_2 = _both_views(r, jnp.asarray(a_1), jnp.asarray(a_2), scalars)
    view_1 = {k: v[0] for k, v in view_1.items()}
    view_2 = {k: v[0] for k, v in view_2.items()}
    local = _two_sphere_local(a_1, a_2, level, view_1, view_2)
    return rotate_block(pair_rotation(jnp.asarray(d), level), local)


def two_sphere_mobility(r, d, a_1, a_2, level: str):
    """Far-field mobility M2B^inf of a lone pair, (2k, 2k) (``_mobility`` forms)."""
    local = _two_sphere_mobility_local(r, a_1, a_2, level)
    return rotate_block(pair_rotation(jnp.asarray(d), level), local)


def _spd_inverse(matrix):
    """Inverse of symmetric positive-definite matrices (..., n, n), by Cholesky."""
    chol = jnp.linalg.cholesky(matrix)
    eye = jnp.broadcast_to(jnp.eye(matrix.shape[-1], dtype=matrix.dtype), matrix.shape)
    return jsl.cho_solve((chol, True), eye)


@functools.cache
def _pair_frame_groups(level: str) -> tuple:
    """The pair-frame two-sphere matrices (d = e_z) are block diagonal after a permutation:
    rotations about the line of centres and reflections through planes containing it
    decouple the components by azimuthal mode and parity (FTS: blocks of 6, 6, 4, 2, 2, 2
    of the 22; Kim & Karrila 1991 sec. 7.2). The groups of coupled components, found from
    the sparsity of the pair-frame basis, as (size, (G, size) index array) per size."""
    k = level_size(level)
    pattern = np.abs(_pair_matrix_basis(level, False)).sum(axis=0) > 0
    pattern |= np.abs(_pair_matrix_basis(level, True)).sum(axis=0) > 0
    pattern |= np.eye(2 * k, dtype=bool)
    label = -np.ones(2 * k, dtype=int)
    for start in range(2 * k):
        if label[start] >= 0:
            continue
        label[start], stack = start, [start]
        while stack:
            for j in np.flatnonzero(pattern[stack.pop()]):
                if label[j] < 0:
                    label[j] = start
                    stack.append(j)
    groups = [np.flatnonzero(label == g) for g in np.unique(label)]
    sizes = sorted({len(g) for g in groups})
    return tuple((n, np.stack([g for g in groups if len(g) == n])) for n in sizes)


def _gauss_jordan_inverse(m):
    """Inverse of small symmetric positive-definite matrices (..., n, n) by Gauss-Jordan
    elimination without pivoting (stable for SPD: the pivots are those of the Cholesky
    factor squared), unrolled: n fused steps, no LAPACK call."""
    n = m.shape[-1]
    a = jnp.concatenate([m, jnp.broadcast_to(jnp.eye(n, dtype=m.dtype), m.shape)], axis=-1)
    for i in range(n):
        row = a[..., i : i + 1, :] / a[..., i : i + 1, i : i + 1]
        # Row i becomes the scaled pivot row, the others lose their multiple of it (one
        # select: no scatter).
        a = jnp.where((np.arange(n) == i)[:, None], row, a - a[..., :, i : i + 1] * row)
    return a[..., n:]


def _pair_frame_inverse(matrix, level: str):
    """Inverse of pair-frame two-sphere matrices (..., 2k, 2k) (SPD, block diagonal after
    the permutation of :func:`_pair_frame_groups`): the blocks, padded with the identity
    to the largest size, inverted together by :func:`_gauss_jordan_inverse` and put back
    by one gather. Measured against the batched 22 x 22 Cholesky factorisation and solve
    it replaces (FTS, one process, best of 7; benchmarks/README.md, "Compile time"):
    75 against 109 us at 11 pairs, 1.7 against 6.0 ms at 1000 (2026-12-18)."""
    size = matrix.shape[-1]
    groups = [index for _, stacked in _pair_frame_groups(level) for index in stacked]
    width = max(len(g) for g in groups)
    padded = np.full((len(groups), width), size)  # `size`: the zero row / column below
    for g, index in enumerate(groups):
        padded[g, : len(index)] = index
    extended = jnp.pad(matrix, [(0, 0)] * (matrix.ndim - 2) + [(0, 1), (0, 1)])
    blocks = extended[..., padded[:, :, None], padded[:, None, :]]  # (..., G, w, w)
    blocks = blocks + np.eye(width) * (padded == size)[:, :, None]  # identity in the padding
    flat = _gauss_jordan_inverse(blocks).reshape(matrix.shape[:-2] + (-1,))
    table = np.full((size + 1, size + 1), flat.shape[-1])  # the zero entry appended below
    entries = np.arange(len(groups) * width * width).reshape(len(groups), width, width)
    table[padded[:, :, None], padded[:, None, :]] = entries
    flat = jnp.concatenate([flat, jnp.zeros(matrix.shape[:-2] + (1,), matrix.dtype)], -1)
    return flat[..., table[:size, :size]]


def switch_weight(s, lubrication_range):
    """C1 switch-off of the lubrication correction: 1 for s <= (1 - f) range, cubic
    smoothstep t^2 (3 - 2t), t = (range - s) / (f range), down to 0 at s >= range."""
    width = LUBRICATION_TAPER_FRACTION * lubrication_range
    t = jnp.clip((lubrication_range - s) / width, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _pair_geometry(x_i, x_j, a_i, a_j, lubrication_range, gap_cutoff=LUBRICATION_GAP_CUTOFF):
    """Per pair (leading axes of x_i, x_j): unit vector d (i -> j), switch weight, the
    distance for R2B_exact (gap clamped at ``gap_cutoff``) and for R2B_inf (true
    distance); out-of-range pairs are evaluated at the range edge (finite everything, zero
    weight and gradient)."""
    delta = x_j - x_i
    r2 = jnp.sum(delta * delta, axis=-1)
    positive = r2 > 0.0
    r = jnp.sqrt(jnp.where(positive, r2, 1.0))
    d = jnp.where(positive[..., None], delta, jnp.array([1.0, 0.0, 0.0], delta.dtype))
    d = d / r[..., None]
    mean = 0.5 * (a_i + a_j)
    s = r / mean
    weight = switch_weight(s, lubrication_range)
    s_eval = jnp.where(s < lubrication_range, s, lubrication_range)
    r_exact = mean * (2.0 + jnp.maximum(s_eval - 2.0, gap_cutoff))
    r_inf = mean * jnp.where(positive, s_eval, lubrication_range)
    return d, weight, r_exact, r_inf


def lubrication_pairs(x_i, x_j, a_i, a_j, model, *, scalars=None, force_velocity=False):
    """Pair corrections ``w(s) [R2B_exact - R2B_inf]`` for P pairs at once, (P, 2k, 2k).

    The batched form of :func:`lubrication_pair` (use this one for many pairs: the
    two-sphere scalars are evaluated in one flat call, not once per pair under vmap).

    Arguments:
        x_i, x_j: (P, 3) centres of the first and second sphere of each pair.
        a_i, a_j: radii, scalars (monodisperse: the table's fast path) or (P,) arrays.
        model: a model strategy object (``_models``).
        scalars: optional ``(s, lam) -> mapping`` replacing ``jaxsd.resistance_scalars``.
        force_velocity: only the force/torque-velocity part, (P, 2q, 2q) with q = 3 ("F")
            or 6: what the constraint solves use. The same numbers as slicing the full
            blocks (rotations act on U, Omega and E separately), without building and
            rotating the stresslet rows and columns of R2B_exact (R2B_inf is still the
            inverse of the whole pair mobility).

    Returns:
        (P, 2k, 2k) (or (P, 2q, 2q)); pair p is ordered [sphere i_p, sphere j_p].
    """
    k = level_size(model.level)
    x_i = jnp.asarray(x_i)
    x_j = jnp.asarray(x_j)
    same = a_j is a_i  # one radius object for both: the views coincide (monodisperse)
    a_i = jnp.asarray(a_i, x_i.dtype)
    a_j = a_i if same else jnp.asarray(a_j, x_i.dtype)
    p = x_i.shape[0]
    if not model.lubrication or p == 0:
        return jnp.zeros((p, 2 * k, 2 * k), dtype=x_i.dtype)
    level = model.level
    d, weight, r_exact, r_inf = _pair_geometry(
        x_i, x_j, a_i, a_j, model.lubrication_range, model.lubrication_cutoff
    )
    view_1, view_2 = _both_views(r_exact, a_i, a_j, scalars)
    # Built in the pair frame, where it depends on the distance and radii only, and rotated
    # once per pair; every step broadcasts over the pairs (no vmap: cheaper to trace).
    keep = _force_velocity_entries(level) if force_velocity and k > 6 else None
    exact = _two_sphere_local(a_i, a_j, level, view_1, view_2, keep)
    far = _pair_frame_inverse(_two_sphere_mobility_local(r_inf, a_i, a_j, level), level)
    if keep is not None:  # FTS: the U, Omega rows and columns, rotated as at level FT
        far, level = far[:, keep][:, :, keep], "FT"
    return weight[:, None, None] * rotate_block(pair_rotation(d, level), exact - far)


def lubrication_pair(x_i, x_j, a_i, a_j, model, *, scalars=None):
    """Pair correction ``w(s) [R2B_exact - R2B_inf]`` for spheres i, j, (2k, 2k).

    Ordering [sphere i, sphere j], k components each at ``model.level``. Zero when
    ``model.lubrication`` is False or s = 2 r / (a_i + a_j) >= ``model.lubrication_range``;
    switched off C1 over the last ``LUBRICATION_TAPER_FRACTION`` of the range (module
    docstring). Gaps below ``LUBRICATION_GAP_CUTOFF`` use R2B_exact at the cutoff;
    R2B_inf is always taken at the true distance (so a lone pair is exact). For many
    pairs prefer :func:`lubrication_pairs` (one scalar evaluation for all pairs).

    Arguments:
        x_i, x_j: (3,) centres.
        a_i, a_j: radii (ratio within the scalar table, [0.1, 10]).
        model: a model strategy object (``_models``).
        scalars: optional ``(s, lam) -> mapping`` replacing ``jaxsd.resistance_scalars``.

    Returns:
        (2k, 2k) symmetric array. jit, vmap and grad safe (no inf/nan for any finite
        centres: out-of-range pairs are evaluated at the range edge).
    """
    x_i = jnp.asarray(x_i)
    out = lubrication_pairs(x_i[None], jnp.asarray(x_j)[None], a_i, a_j, model, scalars=scalars)
    return out[0]


# --------------------------------------------------------------------------------------
# Assembly
# --------------------------------------------------------------------------------------


class ResistanceDiagnostics(NamedTuple):
    """Contact statistics of the candidate pairs (all pairs unless ``pairs`` is given).

    Gaps xi = 2 r / (a_i + a_j) - 2 are in mean radii (Jeffrey & Onishi's xi).

    Attributes:
        min_gap: smallest xi (inf when there are no pairs); negative means overlap.
        max_overlap: largest overlap -xi, 0 when nothing overlaps.
        n_contact: pairs with xi < LUBRICATION_GAP_CUTOFF (their lubrication is clamped).
        n_overlap_beyond_tolerance: pairs overlapping by more than OVERLAP_TOLERANCE.
        n_lubricated: pairs with s < lubrication_range that get a correction (0 when the
            model has no lubrication).
    """

    min_gap: jax.Array
    max_overlap: jax.Array
    n_contact: jax.Array
    n_overlap_beyond_tolerance: jax.Array
    n_lubricated: jax.Array


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _validate(position, radius, model, pairs):
    """Shape and value checks before tracing; returns (position, radius, pairs array)."""
    check_model(model)
    if _is_concrete(position):
        position = np.asarray(position)
        if not np.issubdtype(position.dtype, np.floating):
            position = position.astype(np.float64)
    if position.ndim != 2 or position.shape[-1] != 3:
        raise ValueError(f"position must have shape (N, 3); got {tuple(position.shape)}")
    n = position.shape[0]
    if n < 1:
        raise ValueError("position must hold at least one sphere (N >= 1)")
    if _is_concrete(position) and not np.all(np.isfinite(position)):
        raise ValueError("position contains NaN or inf")
    if _is_concrete(radius):
        radius = np.asarray(radius, dtype=np.result_type(position.dtype, np.float32))
        if radius.ndim not in (0, 1) or (radius.ndim == 1 and radius.shape[0] != n):
            raise ValueError(
                f"radius must be a scalar or have shape ({n},); got {tuple(radius.shape)}"
            )
        if not np.all(np.isfinite(radius)) or not np.all(radius > 0):
            raise ValueError("radius must be finite and positive")
        if model.lubrication and radius.ndim == 1 and n > 1:
            ratio = float(np.max(radius) / np.min(radius))
            limit = min(TWOBODY_LAM_MAX, 1.0 / TWOBODY_LAM_MIN)
            if ratio > limit * (1 + 1e-9):
                raise ValueError(
                    f"radius ratio {ratio:.4g} exceeds {limit:g}, the range of the "
                    "two-sphere lubrication table"
                )
    elif jnp.ndim(radius) not in (0, 1) or (jnp.ndim(radius) == 1 and jnp.shape(radius)[0] != n):
        raise ValueError(f"radius must be a scalar or have shape ({n},)")
    if pairs is None:
        pi, pj = np.triu_indices(n, 1)
        pairs = np.stack([pi, pj], axis=1)
    else:
        if not _is_concrete(pairs):
            raise ValueError("pairs must be a concrete (P, 2) integer array, not traced")
        pairs = np.asarray(pairs)
        if pairs.size == 0:
            pairs = np.zeros((0, 2), dtype=int)
        if pairs.ndim != 2 or pairs.shape[1] != 2 or not np.issubdtype(pairs.dtype, np.integer):
            raise ValueError(f"pairs must be a (P, 2) integer array; got shape {pairs.shape}")
        if np.any(pairs < 0) or np.any(pairs >= n) or np.any(pairs[:, 0] == pairs[:, 1]):
            raise ValueError("pairs must index distinct spheres 0 <= i, j < N")
        if len(np.unique(np.sort(pairs, axis=1), axis=0)) != len(pairs):
            raise ValueError("pairs must not list a pair twice")
    return position, radius, pairs.astype(np.int32)


def _scatter_pairs(matrix, corrections, pairs, k):
    """Add (P, 2k, 2k) pair blocks into the (N k, N k) matrix."""
    n = matrix.shape[0] // k
    out = matrix.reshape(n, k, n, k)
    c = corrections.reshape(-1, 2, k, 2, k)
    for a in (0, 1):
        for b in (0, 1):
            out = out.at[pairs[:, a], :, pairs[:, b], :].add(c[:, a, :, b, :])
    return out.reshape(n * k, n * k)


def _fu_indices(n):
    per = np.arange(6)
    return (np.arange(n)[:, None] * 11 + per[None, :]).reshape(-1)


def _diagnostics(position, radius, pairs, model):
    if pairs.shape[0] == 0:
        inf = jnp.asarray(jnp.inf, position.dtype)
        zero = jnp.asarray(0, jnp.int32)
        return ResistanceDiagnostics(inf, jnp.zeros((), position.dtype), zero, zero, zero)
    delta = position[pairs[:, 1]] - position[pairs[:, 0]]
    mean = 0.5 * (radius[pairs[:, 0]] + radius[pairs[:, 1]])
    s = jnp.sqrt(jnp.sum(delta * delta, axis=-1)) / mean
    gap = s - 2.0
    lubricated = (s < model.lubrication_range) if model.lubrication else jnp.zeros_like(s, bool)
    return ResistanceDiagnostics(
        min_gap=jnp.min(gap),
        max_overlap=jnp.maximum(-jnp.min(gap), 0.0),
        n_contact=jnp.sum(gap < model.lubrication_cutoff).astype(jnp.int32),
        n_overlap_beyond_tolerance=jnp.sum(-gap > OVERLAP_TOLERANCE).astype(jnp.int32),
        n_lubricated=jnp.sum(lubricated).astype(jnp.int32),
    )


def _corrections(position, radius, pairs, model, scalars, monodisperse):
    if pairs.shape[0] == 0 or not model.lubrication:
        return None
    a_i = radius[0] if monodisperse else radius[pairs[:, 0]]
    a_j = a_i if monodisperse else radius[pairs[:, 1]]
    return lubrication_pairs(
        position[pairs[:, 0]], position[pairs[:, 1]], a_i, a_j, model, scalars=scalars
    )


def _grand(position, radius, pairs, model, scalars, monodisperse):
    """(M^inf)^-1 + lubrication, (N k, N k) at model.level."""
    k = level_size(model.level)
    out = _spd_inverse(grand_mobility(position, radius, model.level))
    corrections = _corrections(position, radius, pairs, model, scalars, monodisperse)
    if corrections is not None:
        out = _scatter_pairs(out, corrections, pairs, k)
    return out


def _drag(radius, level):
    blocks = jax.vmap(lambda a: jnp.linalg.inv(self_mobility_block(a, level)))(radius)
    n, k = radius.shape[0], blocks.shape[-1]
    eye = jnp.eye(n, dtype=blocks.dtype)
    return (eye[:, None, :, None] * blocks[:, :, None, :]).reshape(n * k, n * k)


@jit(what="the resistance matrix")  # model, scalars and fu_only are static
def _resistance_impl(position, radius, pairs, model, scalars, fu_only):
    n = position.shape[0]
    # A scalar radius is known to be monodisperse: the scalar table's lam = 1 fast path.
    monodisperse = jnp.ndim(radius) == 0
    radius = jnp.broadcast_to(jnp.asarray(radius, position.dtype), (n,))
    diagnostics = _diagnostics(position, radius, pairs, model)
    if not model.interactions:  # free draining (StokesDrag, or a user model without them)
        return _drag(radius, "FT"), diagnostics
    level = model.level
    if not fu_only:
        return _grand(position, radius, pairs, model, scalars, monodisperse), diagnostics
    if level == "FT":
        return _grand(position, radius, pairs, model, scalars, monodisperse), diagnostics
    if level == "F":
        translational = _grand(position, radius, pairs, model, scalars, monodisperse)
        rotational = jax.vmap(lambda a: 8.0 * jnp.pi * a**3 * jnp.eye(3, dtype=position.dtype))(
            radius
        )
        out = jnp.zeros((n, 6, n, 6), position.dtype)
        out = out.at[:, :3, :, :3].set(translational.reshape(n, 3, n, 3))
        out = out.at[jnp.arange(n), 3:, jnp.arange(n), 3:].set(rotational)
        return out.reshape(6 * n, 6 * n), diagnostics
    # FTS: the FU block of (M^inf)^-1 is the inverse of the Schur complement of the
    # stresslet block, M_pp - M_ps M_ss^-1 M_sp (block inversion).
    mobility = grand_mobility(position, radius, "FTS")
    p = _fu_indices(n)
    q = np.setdiff1d(np.arange(11 * n), p)
    chol_s = jnp.linalg.cholesky(mobility[np.ix_(q, q)])
    x = jsl.solve_triangular(chol_s, mobility[np.ix_(q, p)], lower=True)
    out = _spd_inverse(mobility[np.ix_(p, p)] - x.T @ x)
    corrections = _corrections(position, radius, pairs, model, scalars, monodisperse)
    if corrections is not None:
        keep = np.concatenate([np.arange(6), 11 + np.arange(6)])
        out = _scatter_pairs(out, corrections[:, keep][:, :, keep], pairs, 6)
    return out, diagnostics


def resistance_matrix(
    position: PointsLike,
    radius: RadiusLike = 1.0,
    *,
    model: AbstractModel = DEFAULT_MODEL,
    pairs: PairsLike | None = None,
    return_diagnostics: bool = False,
    scalars=None,
) -> ResistanceMatrix | tuple[ResistanceMatrix, ResistanceDiagnostics]:
    """Dimensional (mu = 1) resistance R_FU of N spheres, (6N, 6N).

    ``F = R_FU (U - U^inf)`` with F, T exerted by the spheres on the fluid, ordering
    [F_1, T_1, F_2, T_2, ...] x [U_1, Omega_1, ...]. A lone sphere of radius a has 6 pi a
    and 8 pi a^3 on the diagonal. Per model (``_models``):

    * ``StokesianDynamics(level=...)``: (M^inf)^-1 plus the lubrication correction (module
      docstring). At "FTS" the FU block of the 11N grand resistance (E^inf = 0); at "F" the
      translational block, with the single-sphere 8 pi a^3 for rotation.
    * ``RotnePragerYamakawa()``: as level "F" without lubrication.
    * ``StokesDrag()``: block-diagonal single-sphere drag.

    Arguments:
        position: (N, 3) centres, N >= 1.
        radius: scalar or (N,) positive radii. Size ratios must lie within the scalar
            table's [0.1, 10] when lubricated (checked for concrete radii; under tracing
            the table clips them). A scalar radius takes the table's fast lam = 1 path.
        model: the model strategy object (default ``StokesianDynamics()``: FTS, lubrication
            within s < 4).
        pairs: optional concrete (P, 2) integer array of candidate pairs (e.g. a neighbour
            list); only these get lubrication and enter the diagnostics. Default: all
            N (N - 1) / 2 pairs. Pairs beyond the range contribute exactly zero either
            way, but cost a pair kernel each (N = 256, FTS, one core: 0.54 s for all pairs
            against 5 ms for the 584 within s < 4).
        return_diagnostics: also return a :class:`ResistanceDiagnostics`.
        scalars: optional ``(s, lam) -> mapping`` replacing ``jaxsd.resistance_scalars``
            (static; for tests and studies of the two-sphere input).

    Returns:
        (6N, 6N) symmetric positive-definite array, or ``(R, diagnostics)``. Overlaps
        far beyond ``OVERLAP_TOLERANCE`` (above ~0.1 mean radii at FTS) can make M^inf
        indefinite and R NaN; ``diagnostics.n_overlap_beyond_tolerance`` flags them.

    Raises:
        ValueError: wrong shapes, non-finite positions, non-positive radii, size ratios
            outside the two-sphere table, malformed ``pairs`` (before tracing).
        TypeError: if ``model`` is not a model object.
    """
    position, radius, pairs = _validate(position, radius, model, pairs)
    out, diagnostics = _resistance_impl(
        jnp.asarray(position), jnp.asarray(radius), jnp.asarray(pairs), model, scalars, True
    )
    _check_finite(out, diagnostics)
    return (out, diagnostics) if return_diagnostics else out


def _check_finite(out, diagnostics) -> None:
    """Concrete results (an eager call) are checked: a non-finite R is an error naming the
    likely cause, never a silent NaN. Under tracing (jaxsd's own solvers, a user's jit)
    nothing is raised: the callers turn a non-finite velocity into a result code or an
    error, and ``diagnostics.n_overlap_beyond_tolerance`` flags the overlaps."""
    if isinstance(out, jax.core.Tracer):
        return
    if out.dtype == jnp.float32 and not jax.config.jax_enable_x64:
        from ._scene import FLOAT32_WARNING

        warnings.warn(FLOAT32_WARNING, UserWarning, stacklevel=3)
    if bool(jnp.all(jnp.isfinite(out))):
        return
    overlap = float(diagnostics.max_overlap)
    raise ValueError(
        "resistance_matrix: the result is not finite (NaN or inf). Largest overlap "
        f"{overlap:.3g} mean radii (tolerance {OVERLAP_TOLERANCE:g}); at level FTS an "
        "overlap between 0.2 and 0.5 (measured for two spheres) makes the far-field "
        "mobility indefinite" + ("" if jax.config.jax_enable_x64 else "; float32 in use")
    )


def grand_resistance_matrix(
    position: PointsLike,
    radius: RadiusLike = 1.0,
    *,
    model: AbstractModel = DEFAULT_MODEL,
    pairs: PairsLike | None = None,
    scalars=None,
) -> GrandResistanceMatrix:
    """The (N k, N k) grand resistance ``(M^inf)^-1 + lubrication`` at ``model.level``
    (k = 3, 6, 11; sphere-major; stresslet basis of ``_mobility``), e.g. for ambient
    strain. ``StokesDrag()`` gives its (6N, 6N) block-diagonal drag. Arguments as
    :func:`resistance_matrix`."""
    position, radius, pairs = _validate(position, radius, model, pairs)
    out, _ = _resistance_impl(
        jnp.asarray(position), jnp.asarray(radius), jnp.asarray(pairs), model, scalars, False
    )
    return out


__all__ = [
    "ResistanceDiagnostics",
    "grand_resistance_matrix",
    "lubrication_pair",
    "lubrication_pairs",
    "resistance_matrix",
    "switch_weight",
    "two_sphere_mobility",
    "two_sphere_resistance",
]
