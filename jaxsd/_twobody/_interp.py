"""Smooth, differentiable JAX interpolation of the 22 two-sphere resistance scalars.

The scalars f(s, lam) of Jeffrey & Onishi (1984) and Jeffrey (1992) are read from the table
that `jaxsd/_twobody/_table.py` generates (`jaxsd/data/twobody_table.npz`; grid, accuracy and
how to rebuild it: `jaxsd/data/README.md`, "Interpolation table"). Variables:

    s_JO = 2 s / (1 + lam)                      (JO84 distance; s = r / a1, lam = a2 / a1)
    xi   = s_JO - 2 = (r - a1 - a2) / ((a1 + a2) / 2)        (dimensionless gap)
    u    = ln xi,      x = ln(lam) mapped linearly from [ln 0.1, ln 10] onto [-1, 1]

Three regions in u, joined so that every scalar is C1 in s (C2 except at the clamp):

1. Table, u_0 <= u <= u_far: piecewise quintic Hermite in u (node values of g, g_u, g_uu,
   so C2 in u) times a Chebyshev series in x (C-infinity in lam), where g = xi^m s_JO^p f
   with m = 1 for the scalars with a 1/xi lubrication singularity (X^A, X^G, X^M), m = 0
   otherwise (their ln(1/xi) singularity is linear in u), and p the leading far-field power
   (f ~ s_JO^-p), so that g is slowly varying in u at both ends.
2. Small gaps: u is replaced by the C1 clamp u~(u) = u for u >= u_0 + w,
   u_0 + (u - u_0 + w)^2 / (4 w) for |u - u_0| < w, and u_0 below, so every gap smaller
   than xi_0 e^-w gets the values of the first node xi_0 (overlapping spheres included).
   Because the same u~ is used for all scalars, the clamped values are those of a real
   configuration (the resistance matrix stays symmetric positive definite).
3. Far field, u >= u_far: the series of JO84 in canonical form (`_series.series_coefficients`)

       f = sum_k (sum_q C[k, q] lam^q) (1 + lam)^-(k + e) s_JO^-k,

   evaluated for the given lam; on [u_blend, u_far] table and series are blended with the C2
   weight 10 t^3 - 15 t^4 + 6 t^5, so value and first two derivatives are continuous.

Inside `jax.jit` the inputs cannot be checked: lam is clipped to [0.1, 10] (at the same s),
s <= 1 + lam (touching or overlapping, s <= 0 included) gets the clamped contact values, and
NaN propagates.
"""

from __future__ import annotations

import collections.abc
import functools
import importlib.resources
import json
import math

import jax
import jax.numpy as jnp
import numpy as np

from .._compile import jit
from .._constants import SCALAR_NAMES, TWOBODY_LAM_MAX, TWOBODY_LAM_MIN
from .._custom_types import RealScalarLike, ScalarValues, SeparationLike

TABLE_FILE = "twobody_table.npz"

# Relative slack on the lam range check, so that e.g. lam = 1 / 0.1 computed in floating point
# is accepted; the kernel clips x to [-1, 1] anyway.
_LAM_RANGE_SLACK = 1e-9


class TwoBodyTable:
    """The tabulated scalars (NumPy float64) and their grid; see `_table.build_table`.

    Arrays (F = number of scalars, N = Chebyshev nodes in lam, n = nodes in u):
        coef (F, N, n, 3): Chebyshev coefficients in x of g, dg/du, d2g/du2 at each u node.
        power (F,), decay (F,): the exponents m and p of g = xi^m s_JO^p f.
        series_c (F, K + 1, Q), series_e (F,): far-field series, canonical form.
    Scalars: u0, step (node spacing in u), u_blend, u_far, clamp_half_width, lam_min, lam_max.
    """

    _ARRAYS = ("coef", "power", "decay", "series_c", "series_e")
    _FLOATS = ("u0", "step", "u_blend", "u_far", "clamp_half_width", "lam_min", "lam_max")

    def __init__(self, data):
        self.names = tuple(str(n) for n in np.asarray(data["names"]))
        for key in self._ARRAYS:
            setattr(self, key, np.asarray(data[key], dtype=np.float64))
        for key in self._FLOATS:
            setattr(self, key, float(np.asarray(data[key])))
        self.metadata = json.loads(str(np.asarray(data["metadata"]))) if "metadata" in data else {}
        self._constants = {}

    @property
    def n_nodes(self) -> int:
        return self.coef.shape[2]

    def constants(self, dtype) -> dict:
        """The arrays cast to `dtype`, cached per dtype. They stay NumPy arrays, so that under
        `jit` they become constants of the compiled function (no tracer is ever cached)."""
        key = np.dtype(dtype).name
        if key not in self._constants:
            f, n_cheb, n, _ = self.coef.shape
            self._constants[key] = {
                # The layouts the two contractions over lam read as plain matrix products:
                # (N, F * 3 * n) for one lam, (n, N, F * 3) gathered per point for many.
                "coef_by_lam": self.coef.transpose(1, 0, 3, 2).reshape(n_cheb, -1).astype(key),
                "coef_by_node": self.coef.transpose(2, 1, 0, 3).reshape(n, n_cheb, -1).astype(key),
                "power": self.power.astype(key),
                "decay": self.decay.astype(key),
                "series_c": self.series_c.astype(key),
                "series_e": self.series_e.astype(key),
            }
        return self._constants[key]

    def unit_ratio(self, dtype) -> dict:
        """The table reduced to lam = 1 (equal spheres) in NumPy, cached per dtype: ``coef``
        (F, 3, n), the Chebyshev sum in lam at x(1), and ``series_a`` (F, K + 1), the
        far-field coefficients at lam = 1 (what `_reduce_lam` computes for a traced lam).
        As constants they spare every evaluation of a monodisperse scene the reduction
        over lam, a (N,) x (N, F * 3 * n) product: in a profile of one 2d-11 FTS velocity
        solve (``jax.profiler``, per-operation tracing on) it was 170 of 717 us. (Inside a
        trajectory XLA hoists it out of the time loop anyway.)"""
        key = ("unit", np.dtype(dtype).name)
        if key not in self._constants:
            f, n_cheb, n, _ = self.coef.shape
            lo, hi = math.log(self.lam_min), math.log(self.lam_max)
            x = min(max((2.0 * math.log(1.0) - (lo + hi)) / (hi - lo), -1.0), 1.0)
            cheb = np.polynomial.chebyshev.chebvander(x, n_cheb - 1)
            by_lam = self.coef.transpose(1, 0, 3, 2).reshape(n_cheb, -1)
            k = np.arange(self.series_c.shape[1])
            series = self.series_c.sum(axis=2) * 2.0 ** -(k[None, :] + self.series_e[:, None])
            self._constants[key] = {
                "coef": (cheb @ by_lam).reshape(f, 3, n).astype(key[1]),
                "series_a": series.astype(key[1]),
            }
        return self._constants[key]


@functools.lru_cache(maxsize=1)
def load_table() -> TwoBodyTable:
    """The shipped table, read once from the installed package (never the working directory)."""
    resource = importlib.resources.files("jaxsd").joinpath("data").joinpath(TABLE_FILE)
    with resource.open("rb") as handle, np.load(handle, allow_pickle=False) as data:
        table = TwoBodyTable({key: data[key] for key in data.files})
    if table.names != SCALAR_NAMES:
        raise RuntimeError(f"{TABLE_FILE} holds {table.names}, expected {SCALAR_NAMES}")
    if (table.lam_min, table.lam_max) != (TWOBODY_LAM_MIN, TWOBODY_LAM_MAX):
        raise RuntimeError(f"{TABLE_FILE} covers lam in [{table.lam_min}, {table.lam_max}]")
    return table


# ----------------------------------------------------------------------------- kernels


def _smooth_clamp(u, u0, w):
    """C1 clamp of u from below at u0 (module docstring, region 2)."""
    blend = u0 + (u - u0 + w) ** 2 / (4.0 * w)
    return jnp.where(u >= u0 + w, u, jnp.where(u <= u0 - w, u0, blend))


def _smoothstep(t):
    """C2 step 10 t^3 - 15 t^4 + 6 t^5 on [0, 1], constant outside."""
    t = jnp.clip(t, 0.0, 1.0)
    return t**3 * (10.0 + t * (-15.0 + 6.0 * t))


def _hermite_basis(t):
    """Quintic Hermite basis on [0, 1]: weights of g0, g0', g0'', g1, g1', g1''."""
    t2 = t * t
    t3 = t2 * t
    return (
        1.0 + t3 * (-10.0 + t * (15.0 - 6.0 * t)),
        t + t3 * (-6.0 + t * (8.0 - 3.0 * t)),
        0.5 * t2 + t3 * (-1.5 + t * (1.5 - 0.5 * t)),
        t3 * (10.0 + t * (-15.0 + 6.0 * t)),
        t3 * (-4.0 + t * (7.0 - 3.0 * t)),
        t3 * (0.5 + t * (-1.0 + 0.5 * t)),
    )


def _chebyshev_weights(x, n):
    """T_0(x), ..., T_{n-1}(x), stacked on the last axis, by doubling with the product rule
    T_{m+j} = 2 T_m T_j - T_{m-j} (j = 1..m): log2(n) vector steps. (The three-term
    recurrence as n scalar steps was measured to cost 0.8 s of XLA compile time; the closed
    form cos(k arccos x) has an infinite derivative at x = +-1.)"""
    t = jnp.stack([jnp.ones_like(x), x], axis=-1)
    while t.shape[-1] < n:
        m = t.shape[-1] - 1
        t = jnp.concatenate([t, 2.0 * t[..., m : m + 1] * t[..., 1:] - t[..., m - 1 :: -1]], -1)
    return t[..., :n]


def _lam_to_x(lam, table: TwoBodyTable):
    lo, hi = math.log(table.lam_min), math.log(table.lam_max)
    x = (2.0 * jnp.log(lam) - (lo + hi)) / (hi - lo)
    return jnp.clip(x, -1.0, 1.0)


def _series_at_lam(lam, consts):
    """a[f, k, ...] = sum_q C[f, k, q] lam^q (1 + lam)^-(k + e_f) for lam of any shape.

    lam^q <= 10^Q and (1 + lam)^-k >= 11^-K stay within float32 range for the shipped
    K, Q <= 30, so the basis is formed as a product of the two (K + Q exponentials)."""
    c = consts["series_c"]
    n_f, n_k, n_q = c.shape
    flat = jnp.reshape(lam, (-1, 1))
    log_lam, log_1p = jnp.log(flat), jnp.log1p(flat)
    lam_q = jnp.exp(jnp.arange(n_q, dtype=c.dtype) * log_lam)  # (P, Q)
    lam_k = jnp.exp(-jnp.arange(n_k, dtype=c.dtype) * log_1p)  # (P, K)
    basis = lam_k[:, :, None] * lam_q[:, None, :]  # (P, K, Q)
    scale = jnp.exp(-consts["series_e"][:, None] * log_1p[:, 0])  # (F, P): (1 + lam)^-e
    a = jnp.einsum("fkq,pkq->fkp", c, basis) * scale[:, None, :]
    return a.reshape((n_f, n_k) + jnp.shape(lam))


def _grid_position(xi, table: TwoBodyTable):
    """u = ln xi, the clamped table coordinate u~ (<= u_far), node index i and t in [0, 1]."""
    u0, w = table.u0, table.clamp_half_width
    # Gradient-safe log: below the clamp's constant region u~ does not depend on xi at all.
    xi_floor = math.exp(u0 - w)
    u = jnp.log(jnp.where(xi > xi_floor, xi, xi_floor))
    u_tab = jnp.minimum(_smooth_clamp(u, u0, w), table.u_far)
    z = (u_tab - u0) / table.step
    i = jnp.clip(jnp.floor(z).astype(jnp.int32), 0, table.n_nodes - 2)
    return u, u_tab, i, z - i


def _one_scalar(shared, left, right, series_a, power, decay, table: TwoBodyTable):
    """One scalar at P points: quintic Hermite in u between the node data `left`, `right`
    (g, g_u, g_uu; each (3, P)), times xi^-m s_JO^-p (m = `power`, p = `decay`), the far-field
    series sum_k a_k s_JO^-k with `series_a` (K + 1,) or (K + 1, P), and the C2 blend."""
    basis, (log_gap, log_s_jo), inv_s, weight = shared
    g = sum(basis[0][c] * left[c] + basis[1][c] * right[c] for c in range(3))
    f_table = g * jnp.exp(-(power * log_gap + decay * log_s_jo))
    f_series = series_a[-1]
    for k in range(series_a.shape[0] - 2, -1, -1):  # Horner in 1 / s_JO
        f_series = f_series * inv_s + series_a[k]
    return (1.0 - weight) * f_table + weight * f_series  # exact where weight is 0 or 1


def _shared(xi, u, u_tab, t, table: TwoBodyTable):
    """What all scalars share: Hermite weights (scaled by h), ln xi and ln s_JO of the table
    coordinate, 1 / s_JO for the series, the blend weight."""
    h = table.step
    b = _hermite_basis(t)
    basis = ((b[0], b[1] * h, b[2] * (h * h)), (b[3], b[4] * h, b[5] * (h * h)))
    # ln xi and ln s_JO of the (clamped) table coordinate, for the factor xi^-m s_JO^-p.
    logs = (u_tab, jnp.log(2.0 + jnp.exp(u_tab)))
    # The series' argument is kept inside its domain of use (no overflow, no NaN gradient).
    inv_s = 1.0 / (2.0 + jnp.maximum(xi, math.exp(table.u_blend)))
    weight = _smoothstep((u - table.u_blend) / (table.u_far - table.u_blend))
    return basis, logs, inv_s, weight


# Few points (the pairs of one velocity evaluation): all scalars at once as (F, P) arrays,
# a few fused loops instead of a `lax.map` whose body runs 22 times (one while loop less
# in the compiled solve). Many points: the scalars one after another by `lax.map` over the
# table's first axis, each scalar's (P,) result materialised (XLA on CPU was measured 5x
# slower at P = 1e6 when all 22 were fused into one (22, P) computation and sliced).
_VECTOR_POINTS = 2048


def _all_scalars(shared, left, right, series_a, consts, table: TwoBodyTable, vector: bool):
    """``_one_scalar`` for every scalar: left, right (F, 3, P), series_a (F, K + 1) or
    (F, K + 1, P); vectorised over F (``vector``) or mapped over it."""
    if vector:
        a = jnp.swapaxes(series_a, 0, 1)
        a = a[..., None] if a.ndim == 2 else a  # (K + 1, F, 1 or P)
        power, decay = consts["power"][:, None], consts["decay"][:, None]
        return _one_scalar(shared, jnp.swapaxes(left, 0, 1), jnp.swapaxes(right, 0, 1), a,
                           power, decay, table)  # fmt: skip

    def body(args):
        left_f, right_f, a_f, power_f, decay_f = args
        return _one_scalar(shared, left_f, right_f, a_f, power_f, decay_f, table)

    return jax.lax.map(body, (left, right, series_a, consts["power"], consts["decay"]))


def _reduce_lam(lam, consts, table: TwoBodyTable):
    """The table at one lam: coef (F, 3, n) and the series coefficients (F, K + 1)."""
    cheb = _chebyshev_weights(_lam_to_x(lam, table), table.coef.shape[1])
    coef = (cheb @ consts["coef_by_lam"]).reshape(len(table.names), 3, table.n_nodes)
    return coef, _series_at_lam(lam, consts)


def _scalar_lam(xi, coef, series_a, consts, table: TwoBodyTable):
    """All scalars (F, P) at the gaps xi (P,) for one lam, from the table reduced to that
    lam (`_reduce_lam`, or `TwoBodyTable.unit_ratio`): interpolated in u only."""
    u, u_tab, i, t = _grid_position(xi, table)
    shared = _shared(xi, u, u_tab, t, table)
    if xi.shape[0] <= _VECTOR_POINTS:
        return _all_scalars(shared, coef[:, :, i], coef[:, :, i + 1], series_a, consts, table, True)

    def body(args):  # gathered per scalar: (3, P) at a time, not (F, 3, P)
        coef_f, a_f, power_f, decay_f = args
        return _one_scalar(shared, coef_f[:, i], coef_f[:, i + 1], a_f, power_f, decay_f, table)

    return jax.lax.map(body, (coef, series_a, consts["power"], consts["decay"]))


def _array_lam(xi, lam, consts, table: TwoBodyTable):
    """All scalars (F, P) at points (xi, lam), both (P,): the Chebyshev sum in lam is taken
    at the two neighbouring u nodes of each point only."""
    cheb = _chebyshev_weights(_lam_to_x(lam, table), table.coef.shape[1])  # (P, N)
    series_a = _series_at_lam(lam, consts)  # (F, K + 1, P)
    u, u_tab, i, t = _grid_position(xi, table)
    shared = _shared(xi, u, u_tab, t, table)
    coef = consts["coef_by_node"]  # (n, N, F * 3)
    n_f = len(table.names)
    left, right = (jnp.einsum("pnm,pn->mp", coef[j], cheb).reshape(n_f, 3, -1) for j in (i, i + 1))
    return _all_scalars(shared, left, right, series_a, consts, table, xi.shape[0] <= _VECTOR_POINTS)


# Points per chunk of the array-lam path (bounds its (F, N, chunk, 3) gathers to ~20 MB).
_ARRAY_LAM_CHUNK = 512


def interpolate(table: TwoBodyTable, s, lam=1.0) -> dict:
    """The scalars of `table` at s = r / a1 and lam = a2 / a1 (no input checks; see
    `resistance_scalars`). Returns a dict name -> array of the broadcast shape."""
    rows = interpolate_rows(table, s, lam)
    return {name: rows[name] for name in table.names}


def interpolate_rows(table: TwoBodyTable, s, lam=1.0) -> ScalarRows:
    """`interpolate` as one (F,) + shape array (a :class:`ScalarRows`)."""
    # lam = 1 given as a number (equal spheres, a monodisperse scene): the table's own
    # reduction to lam = 1 (`TwoBodyTable.unit_ratio`) instead of one per call.
    unit = isinstance(lam, (int, float)) and not isinstance(lam, bool) and lam == 1.0
    return ScalarRows(table.names, _interpolate(table, jnp.asarray(s), jnp.asarray(lam), unit))


class ScalarRows(collections.abc.Mapping):
    """The scalars as one (F,) + shape array, read as a mapping name -> row.

    What the pair kernels consume: :meth:`take` stacks several scalars as one gather of
    rows. A dict of 22 separate rows made XLA:CPU fuse the whole interpolation (Hermite
    weights, far-field Horner sum, blend) into every consumer of every row, 22 copies of
    the same code to generate: the 22 scalars at 11 points compiled in 0.62 s as 22
    outputs against 0.12 s as one (2026-12-18, this module's kernel alone)."""

    def __init__(self, names, values):
        self.names = tuple(names)
        self.values = values
        self._index = {name: f for f, name in enumerate(self.names)}

    def __getitem__(self, name):
        return self.values[self._index[name]]

    def __iter__(self):
        return iter(self.names)

    def __len__(self):
        return len(self.names)

    def take(self, names):
        """The scalars ``names`` stacked on a new last axis, (...) + (len(names),)."""
        index = np.array([self._index[name] for name in names])
        return jnp.moveaxis(self.values[index], 0, -1)

    def rows(self, where):
        """The same scalars at ``values[:, where]`` (points of a flat input)."""
        return ScalarRows(self.names, self.values[:, where])


@jit  # the table and `unit` are static (not arrays)
def _interpolate(table: TwoBodyTable, s, lam, unit: bool = False):
    """`interpolate`, jitted, with the table static (hashed by identity): one compilation
    per table, input shape and dtype (called eagerly, its ~1000 small operations would
    each be dispatched). ``unit``: lam is 1 (its value is then not read). Returns the
    (F,) + broadcast shape array of the scalars, in ``table.names`` order."""
    dtype = jnp.result_type(s, lam)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)  # the default float type (float64 only with x64)
    s = jnp.asarray(s, dtype)
    lam = jnp.clip(jnp.asarray(lam, dtype), table.lam_min, table.lam_max)
    consts = {key: jnp.asarray(value) for key, value in table.constants(dtype).items()}
    n_f = len(table.names)
    if jnp.size(s) == 0 or jnp.size(lam) == 0:
        shape = jnp.broadcast_shapes(s.shape, lam.shape)
        return jnp.zeros((n_f,) + shape, dtype)
    # xi = 2 (s - 1 - lam) / (1 + lam): the difference is exact for near-touching spheres
    # (Sterbenz), so xi carries the full precision of s (2 s / (1 + lam) - 2 would lose it).
    if unit:  # lam = 1 exactly: xi = s - 2, the table reduced beforehand
        shape = s.shape
        unit_consts = table.unit_ratio(dtype)
        coef, series_a = (jnp.asarray(unit_consts[key]) for key in ("coef", "series_a"))
        values = _scalar_lam(s.ravel() - 2.0, coef, series_a, consts, table)
    elif lam.ndim == 0:
        shape = s.shape
        xi = (s.ravel() - (1.0 + lam)) * (2.0 / (1.0 + lam))
        values = _scalar_lam(xi, *_reduce_lam(lam, consts, table), consts, table)
    else:
        s_b, lam_b = jnp.broadcast_arrays(s, lam)
        shape = s_b.shape
        xi = ((s_b - (1.0 + lam_b)) * (2.0 / (1.0 + lam_b))).ravel()
        n = xi.shape[0]
        chunk = max(1, min(_ARRAY_LAM_CHUNK, n))
        n_chunks = -(-n // chunk)
        pad = n_chunks * chunk - n
        # Padding with a valid far-field point keeps every chunk finite.
        xi = jnp.concatenate([xi, jnp.full((pad,), 1e3, dtype)]).reshape(n_chunks, -1)
        lam_p = jnp.concatenate([lam_b.ravel(), jnp.ones((pad,), dtype)]).reshape(n_chunks, -1)
        values = jax.lax.map(lambda args: _array_lam(*args, consts, table), (xi, lam_p))
        values = jnp.moveaxis(values, 1, 0).reshape(n_f, -1)[:, :n]
    return values.reshape((n_f,) + shape)


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def resistance_scalars(
    s: SeparationLike, lam: RealScalarLike | SeparationLike = 1.0
) -> dict[str, ScalarValues]:
    """The 22 two-sphere resistance scalars of Jeffrey & Onishi (1984) and Jeffrey (1992).

    Normalisation of JO84 (e.g. A^(ab) = 3 pi mu (a_a + a_b) [X^A_ab d d + Y^A_ab (I - d d)],
    X11A -> 1 for s -> infinity); docs/ARCHITECTURE.md lists the dimensional prefactors.
    Interpolated from the shipped table (module docstring; accuracy in jaxsd/data/README.md):
    jit, vmap and grad safe, C1 in s, float32 or float64 following the inputs.

    Arguments:
        s: centre distance over the radius of sphere 1 (array, any shape; s > 0; s = inf
            gives the isolated-sphere limit). Gaps xi = 2 s / (1 + lam) - 2 below 7.8e-7
            (including overlap) get the values at xi = 1e-6 (C1 clamp; exact values from
            xi = 1.28e-6; the lubrication cutoff 1e-5 is applied by the caller).
        lam: radius of sphere 2 over radius of sphere 1, in [0.1, 10]; scalar or an array
            that broadcasts with s.

    Returns:
        dict name -> jnp array of the broadcast shape of s and lam, names as in
        `jaxsd._constants.SCALAR_NAMES` ("X11A", "X12A", ..., "Z12M").

    Raises:
        ValueError: for concrete inputs with s <= 0 or NaN, or lam outside [0.1, 10]. Under
            jit nothing is raised: lam is clipped to [0.1, 10], s <= 1 + lam gets the
            contact (clamped) values, NaN gives NaN.
        TypeError: for non-numeric or complex inputs.

    Source: Jeffrey & Onishi, J. Fluid Mech. 139, 261 (1984); Jeffrey, Phys. Fluids A 4, 16
    (1992); values from `jaxsd._twobody._series.evaluate`, tabulated by `_table`.
    """
    _check_inputs(s, lam)
    return interpolate(load_table(), s, lam)


def resistance_scalar_rows(s: SeparationLike, lam: RealScalarLike | SeparationLike = 1.0):
    """:func:`resistance_scalars` as a :class:`ScalarRows` (one array of all scalars): what
    jaxsd's pair kernels read (see :class:`ScalarRows` for why)."""
    _check_inputs(s, lam)
    return interpolate_rows(load_table(), s, lam)


def _check_inputs(s, lam) -> None:
    """The concrete-input checks of :func:`resistance_scalars`."""
    for name, value in (("s", s), ("lam", lam)):
        if _is_concrete(value):
            arr = np.asarray(value)
            if not (np.issubdtype(arr.dtype, np.number) and not np.iscomplexobj(arr)):
                raise TypeError(f"{name} must be real numbers, got dtype {arr.dtype}")
    if _is_concrete(s):
        arr = np.asarray(s, dtype=np.float64)
        if arr.size and not np.all(arr > 0.0):
            bad = arr[~(arr > 0.0)].ravel()[0]
            raise ValueError(f"s (centre distance / a1) must be positive and not NaN; got {bad}")
    if _is_concrete(lam):
        arr = np.asarray(lam, dtype=np.float64)
        lo = TWOBODY_LAM_MIN * (1.0 - _LAM_RANGE_SLACK)
        hi = TWOBODY_LAM_MAX * (1.0 + _LAM_RANGE_SLACK)
        if arr.size and not np.all((arr >= lo) & (arr <= hi)):
            bad = arr[~((arr >= lo) & (arr <= hi))].ravel()[0]
            raise ValueError(
                f"lam (a2 / a1) must lie in [{TWOBODY_LAM_MIN}, {TWOBODY_LAM_MAX}], the range "
                f"of the two-sphere table; got {bad}"
            )
