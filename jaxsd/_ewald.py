r"""Periodic far field: the Ewald-summed Rotne-Prager-Yamakawa grand mobility (F, FT, FTS).

N spheres in a box (Lx, Ly, Lz), periodic in x, y and z; the dense (N k, N k) form, same
block layout, stresslet basis and sign conventions as the unbounded ``_mobility`` (k = 3,
6, 11 per sphere: (U|Omega|-E) against (F|T|S), F exerted by the spheres on the fluid).

Physics. The unbounded pair blocks of ``_mobility`` are differential operators applied to
the Oseen tensor G = (I lap - grad grad) chi, chi = r / (8 pi) (mu = 1): sphere j's field
and sphere i's Faxen laws give, with rho = x_i - x_j and c_U = c_F = 1/6, c_E = c_S = 1/10,
c_Omega = c_T = 0,

    U_i  <- (1 + c_U a_i^2 lap) G (1 + c_F a_j^2 lap) F_j,
    Omega_i = curl(u)/2,   E-rows (1 + c_E a_i^2 lap) sym grad u,
    torque T_j: u = curl(G T_j) / 2,   stresslet S_j: u_a = -(1 + c_S a_j^2 lap) d_b G_ac S_cb,

i.e. in Fourier space (u(x) = int d^3k/(2 pi)^3 e^{i k.x} u^(k)) the block is
``R_i(k) G^(k) R_j(k)^H e^{i k.rho}`` with G^(k) = (I - k k / k^2) / k^2 and the receiver
operator R_i(k) = [(1 - a_i^2 k^2/6) I ; (i/2) k x ; i (1 - a_i^2 k^2/10) (B^m k)^T] (rows
U, Omega, E; B^m the stresslet basis). For non-overlapping spheres this is the double
surface average of the Oseen tensor (the generalised RPY tensor; Rotne & Prager 1969,
Yamakawa 1970; polydisperse: Zuk, Wajnryb, Mizerski & Szymczak, J. Fluid Mech. 741, R5,
2014). The lattice sum over all periodic images is conditionally convergent; the Ewald
form below defines it, as Hasimoto (J. Fluid Mech. 5, 317, 1959) did for point forces, by
leaving out the k = 0 term: a mean pressure gradient balances the total force on the
cell, and the cell average of the velocity field (fluid and sphere interiors) is the
imposed U^inf. Beenakker (J. Chem. Phys. 85, 1581, 1986) summed the translational RPY
tensor this way; Brady, Phillips, Lester & Bossis (J. Fluid Mech. 195, 257, 1988) added
the rotation and stresslet couplings of Stokesian Dynamics. The same operators are used
here on Beenakker's splitting of the Oseen tensor (splitting parameter alpha):

    phi(k) = (1 + s + 2 s^2) e^{-s},   s = k^2 / (4 alpha^2)      (Beenakker 1986, eq. 2.7)
    G = G^(real) + G^(wave),   G^(wave)^(k) = phi(k) G^(k),  G^(real)^(k) = (1 - phi) G^(k).

* Real space: ``G^(real) = (I lap - grad grad) chi_r`` with the radial function
  (obtained from lap chi_r = FT^-1[(1 - phi)/k^2] = erfc(alpha r)/(4 pi r) -
  (alpha / pi^(3/2)) (1 - alpha^2 r^2 / 2) e^{-alpha^2 r^2}, integrated once)

      (1/r) d chi_r/dr = erfc(alpha r) / (8 pi r) - alpha e^{-alpha^2 r^2} / (4 pi^(3/2)).

  Every block is then ``O_i (I lap - grad grad) O_j^T chi_r`` with the operators above, a
  contraction of the derivative tensors of radial functions of up to fourth order: with
  D = (1/r) d/dr, ``d_a1...d_am f = sum over pairings of the indices of (product of
  deltas) (product of x's) D^(m - #pairs) f`` (exact; every term stays of the form
  polynomial(r) erfc(alpha r) + polynomial(r) e^{-alpha^2 r^2}). The Faxen operators act
  on chi_r itself: ``(1 + c a_i^2 lap)(1 + c' a_j^2 lap) chi_r = chi_r + (c a_i^2 +
  c' a_j^2) lap chi_r + c c' a_i^2 a_j^2 lap^2 chi_r`` (the last term vanishes for the
  unbounded Oseen tensor off the origin, not for its split part). The blocks are built at
  d = e_z in the pair frame as exact linear maps of those radial functions (tables made
  once per alpha, in NumPy) and rotated like the unbounded ones (``_mobility``). With
  alpha = 0 they are the unbounded RPY blocks (tested against ``_mobility``).
* Wave space: ``(1/V) sum_{k != 0} phi(k)/k^2 (R_i P)(R_j P)^H e^{i k.(x_i - x_j)}``,
  P = I - k k/k^2 = e1 e1^T + e2 e2^T; as a real Gram product ``Z_i Z_j^T`` over the
  half-space of wavevectors (k and -k give complex conjugates), so the wave-space part
  is positive semi-definite by construction and one matrix product.
* Self: the single-sphere mobilities (``_mobility.self_mobility_block``) minus the
  wave-space self interaction at rho = 0, ``int d^3k/(2 pi)^3 phi R P R^H / k^2``, in
  closed form with I_m = int_0^inf k^(2m) phi(k) dk = (2 alpha)^(2m+1) [Gamma(m + 1/2) +
  Gamma(m + 3/2) + 2 Gamma(m + 5/2)] / 2:

      U:      [I_0 - (a^2/3) I_1 + (a^4/36) I_2] / (3 pi^2)
      Omega:  I_1 / (12 pi^2)
      E:      [I_1 - (a^2/5) I_2 + (a^4/100) I_3] / (10 pi^2)

  (the translational one is Beenakker's 6 alpha a / sqrt(pi) - 40 alpha^3 a^3 / (3
  sqrt(pi)) per 6 pi a, plus the a^4 term of the product form of the Faxen operators); the
  real-space images of a sphere itself (n != 0) enter the real-space sum.
* Overlapping pairs (r < a_i + a_j) take the overlapping forms of Zuk et al. (2014) at
  F and FT (the ``_mobility`` functions minus their far-field forms, added to the
  minimum image; a non-minimum image can overlap only in a box shorter than 2 (a_i + a_j),
  which lubrication never admits).

Truncation. ``tolerance`` (default 1e-10) bounds the error of every entry of the
dimensionless mobility ``D^-1/2 M D^-1/2`` (D the single-sphere mobilities 1/(6 pi a),
1/(8 pi a^3), 3/(20 pi a^3) at the largest radius): the real-space sum keeps the images
with |rho| < r_c, the wave-space sum the wavevectors with |k| < k_c, each chosen so that
the estimated tail (the first left-out term plus the integral of the scaled block
envelope over the rest) is below tolerance / 2. The splitting parameter is chosen for
speed (:func:`ewald_splitting`: the real space keeps the nearest shell of images, the
balance measured in docs/physics.md, "Periodic beds"); the result does not depend on it
to the tolerance (tests/test_ewald.py).
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import erfc

from ._compile import jit
from ._constants import EWALD_REAL_SHELLS, EWALD_TOLERANCE
from ._mobility import (
    _LEVI_CIVITA,
    FUNCTION_NAMES,
    STRESSLET_BASIS,
    level_size,
    mobility_functions,
    pair_frame_block,
    pair_rotation,
    rotate_block,
    self_mobility_block,
)

__all__ = [
    "EwaldSplitting",
    "BedDrag",
    "ewald_splitting",
    "periodic_grand_mobility",
    "periodic_cross_mobility",
    "periodic_bed_drag",
    "minimum_image",
    "minimum_image_gaps",
]

_SQRT_PI = math.sqrt(math.pi)

# --------------------------------------------------------------------------------------
# Radial functions: sums of c alpha^j r^p erfc(alpha r) ("e") and c alpha^j r^p
# exp(-alpha^2 r^2) ("g"), keyed (kind, p, j); alpha stays a run-time value
# --------------------------------------------------------------------------------------


def _add(out: dict, key, c: float) -> None:
    if c != 0.0:
        out[key] = out.get(key, 0.0) + c


def _radial_d(f: dict) -> dict:
    """D f = (1/r) df/dr: D(r^p erfc) = p r^(p-2) erfc - (2 alpha/sqrt(pi)) r^(p-1) g,
    D(r^p g) = p r^(p-2) g - 2 alpha^2 r^p g."""
    out: dict = {}
    for (kind, p, j), c in f.items():
        if kind == "e":
            _add(out, ("e", p - 2, j), p * c)
            _add(out, ("g", p - 1, j + 1), -2.0 / _SQRT_PI * c)
        else:
            _add(out, ("g", p - 2, j), p * c)
            _add(out, ("g", p, j + 2), -2.0 * c)
    return {k: v for k, v in out.items() if v != 0.0}


def _radial_times(f: dict, power: int, scale: float = 1.0) -> dict:
    return {(kind, p + power, j): scale * c for (kind, p, j), c in f.items()}


def _radial_sum(*terms: dict) -> dict:
    out: dict = {}
    for f in terms:
        for key, c in f.items():
            _add(out, key, c)
    return {k: v for k, v in out.items() if abs(v) > 1e-300}


@functools.cache
def _generating_functions() -> tuple:
    """D^q g_t for q = 0..4 (index 0 unused for chi_r) and g_t = chi_r, lap chi_r,
    lap^2 chi_r (module docstring); lap f = 3 D f + r^2 D^2 f."""
    d_chi = {("e", -1, 0): 1.0 / (8.0 * math.pi), ("g", 0, 1): -1.0 / (4.0 * math.pi**1.5)}

    def laplacian(df):
        return _radial_sum(_radial_times(df, 0, 3.0), _radial_times(_radial_d(df), 2))

    lap_chi = laplacian(d_chi)
    lap2_chi = laplacian(_radial_d(lap_chi))
    out = []
    for first, zeroth in ((d_chi, None), (_radial_d(lap_chi), lap_chi),
                          (_radial_d(lap2_chi), lap2_chi)):  # fmt: skip
        orders = [zeroth, first]
        for _ in range(3):
            orders.append(_radial_d(orders[-1]))
        out.append(tuple(orders))
    return tuple(out)


# --------------------------------------------------------------------------------------
# Pair-frame blocks of the real-space (and, at alpha = 0, the unbounded) RPY tensor
# --------------------------------------------------------------------------------------


def _pairings(positions: tuple):
    """All partial matchings of ``positions``: (pairs, unpaired)."""
    if not positions:
        yield [], []
        return
    first, rest = positions[0], positions[1:]
    for pairs, single in _pairings(rest):
        yield pairs, [first, *single]
    for n, partner in enumerate(rest):
        for pairs, single in _pairings(rest[:n] + rest[n + 1 :]):
            yield [(first, partner), *pairs], single


@functools.cache
def _derivative_tensor(m: int) -> np.ndarray:
    """(3,)*m + (m+1,): c with ``d_a1..am f = sum_q c[a, q] r^(2q - m) D^q f`` at
    rho = -r e_z (the pair frame: the column sphere at +r e_z from the row sphere)."""
    out = np.zeros((3,) * m + (m + 1,))
    for idx in itertools.product(range(3), repeat=m):
        for pairs, single in _pairings(tuple(range(m))):
            if all(idx[a] == idx[b] for a, b in pairs) and all(idx[s] == 2 for s in single):
                out[idx + (m - len(pairs),)] += (-1.0) ** len(single)
    return out


@functools.cache
def _operator_blocks() -> dict:
    """(row, column) -> (m, K[row, col, q]): the block's entries are
    ``sum_q K r^(2q - m) D^q g`` for the block's generating function g (module
    docstring). Rows U, O (Omega), E; columns F, T, S."""
    eps, basis, eye = _LEVI_CIVITA, STRESSLET_BASIS, np.eye(3)
    t2, t3, t4 = (_derivative_tensor(m) for m in (2, 3, 4))
    g2 = eye[:, :, None] * np.einsum("ccq->q", t2) - t2  # G_ab
    g3 = eye[None, :, :, None] * np.einsum("cddq->cq", t3)[:, None, None, :] - t3  # d_c G_ab
    trace4 = np.einsum("cfggq->cfq", t4)[:, :, None, None, :]
    g4 = eye[None, None, :, :, None] * trace4 - t4  # d_c d_f G_ab
    blocks = {
        ("U", "F"): (2, g2),
        ("O", "F"): (3, 0.5 * np.einsum("acd,cdbq->abq", eps, g3)),
        ("E", "F"): (3, np.einsum("mac,cabq->mbq", basis, g3)),
        ("U", "T"): (3, 0.5 * np.einsum("dcb,cadq->abq", eps, g3)),
        ("O", "T"): (4, 0.25 * np.einsum("acd,efb,cfdeq->abq", eps, eps, g4)),
        ("E", "T"): (4, 0.5 * np.einsum("mac,efb,cfaeq->mbq", basis, eps, g4)),
        ("U", "S"): (3, -np.einsum("nbe,eabq->anq", basis, g3)),
        ("O", "S"): (4, -0.5 * np.einsum("acd,nbe,cedbq->anq", eps, basis, g4)),
        ("E", "S"): (4, -np.einsum("mac,nbe,ceabq->mnq", basis, basis, g4)),
    }
    return {key: (m, np.where(np.abs(k) < 1e-13, 0.0, k)) for key, (m, k) in blocks.items()}


_ROWS = {"F": "U", "FT": "UO", "FTS": "UOE"}
_COLUMNS = {"F": "F", "FT": "FT", "FTS": "FTS"}
_OFFSET = {"U": 0, "O": 3, "E": 6, "F": 0, "T": 3, "S": 6}
#: Faxen coefficients c of (1 + c a^2 lap) per row (receiver) and column (source) type.
_FAXEN = {"U": 1.0 / 6.0, "O": 0.0, "E": 0.1, "F": 1.0 / 6.0, "T": 0.0, "S": 0.1}


class _RealTables(NamedTuple):
    kinds: np.ndarray  # (B,) 0 = erfc, 1 = gaussian
    powers: np.ndarray  # (B,) powers p of r
    alpha_powers: np.ndarray  # (B,) powers j of alpha
    table: np.ndarray  # (4, B, E): radius weights (1, a_i^2, a_j^2, a_i^2 a_j^2) x basis
    rows: np.ndarray  # (E,) entry row in the k x k pair-frame block
    cols: np.ndarray  # (E,) entry column


@functools.cache
def _real_tables(level: str) -> _RealTables:
    """The pair-frame real-space block as one linear map of the basis functions
    alpha^j r^p erfc(alpha r) and alpha^j r^p exp(-alpha^2 r^2) (module docstring)."""
    gens = _generating_functions()
    blocks = _operator_blocks()
    entries: dict = {}
    for row_type in _ROWS[level]:
        for col_type in _COLUMNS[level]:
            m, coef = blocks[(row_type, col_type)]
            c_i, c_j = _FAXEN[row_type], _FAXEN[col_type]
            weights = ((0, 0, 1.0), (1, 1, c_i), (2, 1, c_j), (3, 2, c_i * c_j))
            for x, y in itertools.product(range(coef.shape[0]), range(coef.shape[1])):
                for q in range(1, m + 1):
                    if coef[x, y, q] == 0.0:
                        continue
                    for w, t, c in weights:
                        if c == 0.0:
                            continue
                        key = (w, _OFFSET[row_type] + x, _OFFSET[col_type] + y)
                        term = _radial_times(gens[t][q], 2 * q - m, coef[x, y, q] * c)
                        entries[key] = _radial_sum(entries.get(key, {}), term)
    positions = sorted({(x, y) for (_, x, y), f in entries.items() if f})
    basis = sorted({key for f in entries.values() for key in f})
    table = np.zeros((4, len(basis), len(positions)))
    where_b = {key: n for n, key in enumerate(basis)}
    where_e = {xy: n for n, xy in enumerate(positions)}
    for (w, x, y), f in entries.items():
        for key, c in f.items():
            table[w, where_b[key], where_e[(x, y)]] += c
    return _RealTables(
        kinds=np.array([0 if kind == "e" else 1 for kind, _, _ in basis]),
        powers=np.array([p for _, p, _ in basis], dtype=float),
        alpha_powers=np.array([j for _, _, j in basis], dtype=float),
        table=table,
        rows=np.array([x for x, _ in positions]),
        cols=np.array([y for _, y in positions]),
    )


def _radius_weights(a_i, a_j, xp=jnp):
    """(..., 4): (1, a_i^2, a_j^2, a_i^2 a_j^2), the weights of the table's four parts."""
    a_i2, a_j2 = a_i * a_i, a_j * a_j
    powers = xp.asarray([[0.0, 1.0, 0.0, 1.0], [0.0, 0.0, 1.0, 1.0]], a_i2.dtype)
    return a_i2[..., None] ** powers[0] * a_j2[..., None] ** powers[1]


def _integer_powers(x, powers: np.ndarray, xp=jnp):
    """``x ** powers`` (x (..., 1), integer-valued ``powers`` (B,)) by repeated products of
    x and 1 / x, gathered: a float power is an exp and a log per entry, which made up most
    of the real-space Ewald kernel (34 of them per pair at FTS)."""
    low, high = int(min(powers.min(), 0)), int(max(powers.max(), 0))
    table, up, down = [xp.ones_like(x)], xp.ones_like(x), xp.ones_like(x)
    inverse = 1.0 / x
    for _ in range(high):
        up = up * x
        table.append(up)
    for _ in range(-low):
        down = down * inverse
        table.insert(0, down)
    table = xp.concatenate(table, axis=-1)  # powers low ... high
    return table[..., np.asarray(powers, dtype=int) - low]


def real_space_local(r, a_i, a_j, alpha, level: str, xp=jnp):
    """(..., k, k) pair-frame real-space block (d = e_z, row sphere i of radius a_i, column
    sphere j at distance r > 0) for splitting parameter alpha (a run-time value, scalar or
    broadcasting with r); alpha = 0 gives the unbounded RPY block of ``_mobility``."""
    tables = _real_tables(level)
    k = level_size(level)
    if xp is np:
        from scipy.special import erfc as erfc_
    else:
        erfc_ = erfc
    r = xp.asarray(r)
    dtype = r.dtype
    alpha = xp.asarray(alpha, dtype)[..., None]  # a scalar stays one: its powers once
    a_i, a_j = (xp.broadcast_to(xp.asarray(a, dtype), r.shape) for a in (a_i, a_j))
    # One pass over the basis alpha^j r^p (erfc | gaussian): vectorised, since a stack of
    # many small arrays compiles slowly on XLA:CPU.
    x = r[..., None]
    part = xp.where(tables.kinds == 0, erfc_(alpha * x), xp.exp(-((alpha * x) ** 2)))
    values = (
        part
        * _integer_powers(x, tables.powers, xp)
        * alpha ** xp.asarray(tables.alpha_powers, dtype)
    )
    w = _radius_weights(a_i, a_j, xp)
    entries = xp.einsum("...w,...b,wbe->...e", w, values, xp.asarray(tables.table, dtype))
    shape = entries.shape[:-1]
    if xp is np:
        out = np.zeros(shape + (k, k))
        out[..., tables.rows, tables.cols] = entries
        return out
    return jnp.zeros(shape + (k, k), dtype).at[..., tables.rows, tables.cols].set(entries)


def _far_functions(r, a_i, a_j, level: str) -> dict:
    """The unbounded RPY scalar functions of ``_mobility`` in their far-field forms, for
    the translation and rotation couplings (zero elsewhere: the stresslet couplings have
    no separate overlapping form)."""
    pi = jnp.pi
    asq = a_i**2 + a_j**2
    zero = jnp.zeros_like(r * asq)
    f = {name: zero for name in FUNCTION_NAMES[level]}
    f["xa"] = (1.0 - asq / (3.0 * r * r)) / (4.0 * pi * r)
    f["ya"] = (1.0 + asq / (3.0 * r * r)) / (8.0 * pi * r)
    if level != "F":
        f["yb"] = -1.0 / (8.0 * pi * r * r) + zero
        f["xc"] = 1.0 / (8.0 * pi * r**3) + zero
        f["yc"] = -1.0 / (16.0 * pi * r**3) + zero
    return f


def _overlap_correction_local(r, a_i, a_j, level: str):
    """(..., k, k) pair-frame difference between the overlapping forms of Zuk et al.
    (2014) and the far-field RPY forms, zero for r >= a_i + a_j."""
    names = ("xa", "ya") if level == "F" else ("xa", "ya", "yb", "xc", "yc")

    def difference(a_row, a_col):
        close = mobility_functions(r, a_row, a_col, level)
        far = _far_functions(r, a_row, a_col, level)
        out = {name: jnp.zeros_like(close["xa"]) for name in FUNCTION_NAMES[level]}
        for name in names:
            out[name] = close[name] - far[name]
        return out

    local = pair_frame_block(difference(a_i, a_j), difference(a_j, a_i), level)
    return jnp.where((r < a_i + a_j)[..., None, None], local, 0.0)


# --------------------------------------------------------------------------------------
# Truncation and the splitting parameter
# --------------------------------------------------------------------------------------


class EwaldSplitting(NamedTuple):
    """Parameters of one Ewald sum (static: hashable Python numbers).

    Attributes:
        alpha: splitting parameter (inverse length) of Beenakker's splitting function.
        real_cutoff: real-space images with |rho| < real_cutoff are summed.
        shells: image shifts n_a = -shells[a] .. shells[a] per axis (enough for the cutoff
            after the minimum-image reduction).
        wave_cutoff: wavevectors with |k| < wave_cutoff are summed.
        tolerance: the error bound the cutoffs were chosen for (module docstring).
    """

    alpha: float
    real_cutoff: float
    shells: tuple
    wave_cutoff: float
    tolerance: float


def _scales(a: float, level: str) -> np.ndarray:
    """sqrt of the inverse single-sphere mobilities per generalised component."""
    s = [6.0 * math.pi * a] * 3 + [8.0 * math.pi * a**3] * 3 + [20.0 * math.pi * a**3 / 3] * 5
    return np.sqrt(np.array(s[: level_size(level)]))


def _real_error(alpha, cutoff, volume, a_max, level) -> float:
    """Estimated largest error of a scaled entry from the images beyond ``cutoff``."""
    scale = _scales(a_max, level)
    span = cutoff + np.linspace(0.0, 12.0 / alpha, 481)
    block = real_space_local(span, a_max, a_max, alpha, level, xp=np)
    envelope = np.max(np.abs(block * scale[:, None] * scale[None, :]), axis=(-2, -1))
    tail = np.trapezoid(4.0 * np.pi * span**2 * envelope, span) / volume
    return float(envelope[0] + tail)


def _wave_error(alpha, cutoff, volume, a_max, level) -> float:
    """Estimated largest error of a scaled entry from the wavevectors beyond ``cutoff``."""
    k = cutoff + np.linspace(0.0, 24.0 * alpha, 961)
    s = k * k / (4.0 * alpha * alpha)
    phi = (1.0 + s + 2.0 * s * s) * np.exp(-s)
    a = a_max
    weight = [6.0 * np.pi * a * (1.0 - a * a * k * k / 6.0) ** 2]
    if level != "F":
        weight.append(8.0 * np.pi * a**3 * k * k / 4.0)
    if level == "FTS":
        weight.append(20.0 * np.pi * a**3 / 3.0 * k * k * (1.0 - a * a * k * k / 10.0) ** 2)
    weight = np.max(np.stack(weight), axis=0) * phi
    tail = np.trapezoid(weight, k) / (2.0 * np.pi**2)
    return float(weight[0] / (k[0] ** 2 * volume) * 2.0 + tail)


def _smallest(error, lo, hi, target) -> float:
    """Smallest x in [lo, hi] with error(x) <= target, for error decreasing in x."""
    if error(hi) > target:
        raise ValueError("Ewald truncation: no cutoff reaches the tolerance (internal)")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if error(mid) <= target else (mid, hi)
        if hi - lo < 1e-3 * hi:
            break
    return hi


def _check_box(box) -> tuple:
    try:
        box = tuple(float(x) for x in box)
    except TypeError:
        raise ValueError(f"box must be three side lengths (Lx, Ly, Lz); got {box!r}") from None
    if len(box) != 3 or not all(math.isfinite(x) and x > 0 for x in box):
        raise ValueError(f"box must be three positive finite side lengths; got {box!r}")
    return box


def ewald_splitting(
    box,
    level: str = "FTS",
    *,
    radius: float = 1.0,
    tolerance: float = EWALD_TOLERANCE,
    alpha: float | None = None,
    shells: int | None = None,
) -> EwaldSplitting:
    """Choose the splitting parameter and both cutoffs of the Ewald sum.

    Default (speed): the real-space cutoff is ``(shells + 1/2) min(box)`` with ``shells =
    EWALD_REAL_SHELLS`` (the nearest shell of image shifts, 27 in a cubic box; the cost
    balance is measured in docs/physics.md, "Periodic beds"), alpha the smallest splitting
    parameter whose real-space tail is below ``tolerance / 2`` at that cutoff, and the
    wave-space cutoff the smallest whose tail is below ``tolerance / 2``. With ``alpha``
    given, the real-space cutoff is the smallest that reaches the tolerance instead.

    Arguments:
        box: (Lx, Ly, Lz).
        level: "F", "FT" or "FTS" (the stresslet rows need larger wavevectors).
        radius: the largest sphere radius (the Faxen terms grow with a^2 k^2).
        tolerance: bound on the error of each entry of the dimensionless mobility
            ``D^-1/2 M D^-1/2`` (module docstring).
        alpha: a splitting parameter to use instead of the fastest one.
        shells: real-space shells instead of ``EWALD_REAL_SHELLS`` (ignored with alpha).

    Returns:
        An :class:`EwaldSplitting`.
    """
    box = _check_box(box)
    level_size(level)
    if not (math.isfinite(tolerance) and 1e-15 <= tolerance < 1.0):
        raise ValueError(f"tolerance must lie in [1e-15, 1); got {tolerance!r}")
    volume = box[0] * box[1] * box[2]
    l_min = min(box)
    radius = float(radius)
    target = 0.5 * tolerance
    if alpha is None:
        shells = EWALD_REAL_SHELLS if shells is None else int(shells)
        cutoff = (shells + 0.5) * l_min
        alpha = _smallest(
            lambda x: _real_error(x, cutoff, volume, radius, level),
            0.1 / cutoff, 100.0 / cutoff, target,
        )  # fmt: skip
    else:
        alpha = float(alpha)
        if not (math.isfinite(alpha) and alpha > 0):
            raise ValueError(f"alpha must be positive; got {alpha!r}")
        cutoff = _smallest(
            lambda c: _real_error(alpha, c, volume, radius, level),
            1e-3 / alpha, 50.0 / alpha, target,
        )  # fmt: skip
    wave = _smallest(
        lambda k: _wave_error(alpha, k, volume, radius, level), 1e-3 * alpha, 200.0 * alpha,
        target,
    )  # fmt: skip
    shell = tuple(max(0, math.ceil(cutoff / side - 0.5 - 1e-9)) for side in box)
    return EwaldSplitting(float(alpha), float(cutoff), shell, float(wave), float(tolerance))


@functools.lru_cache(maxsize=64)
def _wavevectors(box: tuple, wave_cutoff: float):
    """Half-space wavevectors 2 pi (n_x/Lx, n_y/Ly, n_z/Lz), 0 < |k| < cutoff, with two unit
    vectors perpendicular to each: (k (K, 3), e (K, 2, 3))."""
    top = [math.ceil(wave_cutoff * side / (2.0 * math.pi)) for side in box]
    axes = [np.arange(-t, t + 1) for t in top]
    n = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    x_zero, xy_zero = n[:, 0] == 0, (n[:, :2] == 0).all(axis=1)
    half = (n[:, 0] > 0) | (x_zero & (n[:, 1] > 0)) | (xy_zero & (n[:, 2] > 0))
    k = 2.0 * np.pi * n[half] / np.array(box)
    k = k[np.linalg.norm(k, axis=1) < wave_cutoff]
    unit = k / np.linalg.norm(k, axis=1, keepdims=True)
    helper = np.eye(3)[np.argmin(np.abs(unit), axis=1)]
    e1 = np.cross(unit, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(unit, e1)
    return k, np.stack([e1, e2], axis=1)


def _self_coefficients(alpha: float, level: str) -> np.ndarray:
    """(3, k) c with the wave-space self interaction at rho = 0 equal to
    diag(c_0 + c_1 a^2 + c_2 a^4) (module docstring, "Self")."""

    def moment(m):
        gam = math.gamma(m + 0.5) + math.gamma(m + 1.5) + 2.0 * math.gamma(m + 2.5)
        return (2.0 * alpha) ** (2 * m + 1) * gam / 2.0

    i0, i1, i2, i3 = (moment(m) for m in range(4))
    pi2 = math.pi**2
    columns = [np.array([i0, -i1 / 3.0, i2 / 36.0]) / (3.0 * pi2)] * 3
    if level != "F":
        columns += [np.array([i1, 0.0, 0.0]) / (12.0 * pi2)] * 3
    if level == "FTS":
        columns += [np.array([i1, -i2 / 5.0, i3 / 100.0]) / (10.0 * pi2)] * 5
    return np.stack(columns, axis=1)


def _bucket(count: int) -> int:
    """Padded wavevector count: 64, then steps of about 2^(1/4), so that boxes of similar
    size share one compilation (at most ~19% of zero-weighted padding)."""
    size = 64
    while size < count:
        size = math.ceil(size * 2**0.25 / 8) * 8
    return size


class _Plan(NamedTuple):
    """Run-time arrays of one Ewald sum (only their shapes are static)."""

    # Fields are NumPy arrays when built, tracers inside the jitted sums.

    box: jax.Array  # (3,)
    alpha: jax.Array  # ()
    real_cutoff: jax.Array  # ()
    shifts: jax.Array  # (S, 3) image shifts n * box
    wavevectors: jax.Array  # (K, 3), padded
    polarisations: jax.Array  # (K, 2, 3) unit vectors perpendicular to k
    wave_weight: jax.Array  # (K,) sqrt(2 phi(k) / (V k^2)), zero on the padding
    self_coefficients: jax.Array  # (3, k) of :func:`_self_coefficients`


def _plan(box: tuple, split: EwaldSplitting, level: str) -> _Plan:
    k, e = _wavevectors(box, split.wave_cutoff)
    k2 = np.sum(k * k, axis=-1)
    s = k2 / (4.0 * split.alpha**2)
    weight = np.sqrt(2.0 * (1.0 + s + 2.0 * s * s) * np.exp(-s) / (np.prod(box) * k2))
    pad = _bucket(len(k)) - len(k)
    k = np.concatenate([k, np.tile([[1.0, 0.0, 0.0]], (pad, 1))])
    e = np.concatenate([e, np.tile([[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]], (pad, 1, 1))])
    axes = [np.arange(-n, n + 1) for n in split.shells]
    shifts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3) * np.array(box)
    # NumPy arrays (traced as arguments of the jitted sums; a cached plan must not hold
    # arrays created under some caller's trace).
    return _Plan(
        box=np.asarray(box),
        alpha=np.asarray(split.alpha),
        real_cutoff=np.asarray(split.real_cutoff),
        shifts=shifts,
        wavevectors=k,
        polarisations=e,
        wave_weight=np.concatenate([weight, np.zeros(pad)]),
        self_coefficients=_self_coefficients(split.alpha, level),
    )


def _self_correction(a, plan: _Plan):
    """(N, k, k) wave-space self interaction at rho = 0 for radii a (N,)."""
    a2 = (a * a)[:, None]
    c = jnp.asarray(plan.self_coefficients, a.dtype)
    diag = c[0] + a2 * c[1] + a2 * a2 * c[2]
    return diag[..., :, None] * jnp.eye(diag.shape[-1], dtype=diag.dtype)


# --------------------------------------------------------------------------------------
# The sums
# --------------------------------------------------------------------------------------


def minimum_image(delta, box):
    """Each component of ``delta`` (..., 3) reduced into [-L/2, L/2] (nearest image)."""
    side = jnp.asarray(box, jnp.asarray(delta).dtype)
    return delta - side * jnp.round(delta / side)


def _wave_factors(position, radius, plan: _Plan, level: str):
    """(N k, 4K) real factor Z with wave-space part = Z_a Z_b^T (module docstring)."""
    dtype = position.dtype
    k, e = jnp.asarray(plan.wavevectors, dtype), jnp.asarray(plan.polarisations, dtype)
    k2 = jnp.sum(k * k, axis=-1)
    theta = position @ k.T  # (N, K)
    cos, sin = jnp.cos(theta)[..., None, None], jnp.sin(theta)[..., None, None]
    a2 = (radius * radius)[:, None, None, None]
    n = position.shape[0]
    # Real part of R P (U rows) and imaginary part (Omega, E rows), per polarisation c.
    u = (1.0 - a2 * k2[None, :, None, None] / 6.0) * jnp.swapaxes(e, 1, 2)[None]  # (N,K,3,2)
    rows = [jnp.concatenate([cos * u, sin * u], axis=-1)]
    if level != "F":
        omega = 0.5 * jnp.cross(k[:, None, :], e, axis=-1)  # (K, 2, 3)
        omega = jnp.broadcast_to(jnp.swapaxes(omega, 1, 2)[None], (n,) + omega.shape[:1] + (3, 2))
        rows.append(jnp.concatenate([-sin * omega, cos * omega], axis=-1))
    if level == "FTS":
        basis = jnp.asarray(STRESSLET_BASIS, dtype)
        strain = jnp.einsum("ka,mab,kcb->kmc", k, basis, e)  # (K, 5, 2)
        strain = (1.0 - a2 * k2[None, :, None, None] / 10.0) * strain[None]
        rows.append(jnp.concatenate([-sin * strain, cos * strain], axis=-1))
    z = jnp.concatenate(rows, axis=2) * jnp.asarray(plan.wave_weight, dtype)[None, :, None, None]
    return jnp.transpose(z, (0, 2, 1, 3)).reshape(n * level_size(level), -1)


def _real_space(x_a, a_a, x_b, a_b, plan: _Plan, level: str, overlaps: bool):
    """(..., k, k) real-space sums for pairs (x_a[p], x_b[p]) (leading axes broadcast)
    over all images (a coincident pair, a sphere with itself at shift 0, left out), plus,
    with ``overlaps``, the overlapping forms on the minimum image."""
    k = level_size(level)
    dtype = x_a.dtype
    base = minimum_image(x_a - x_b, plan.box)  # rho = x_i - x_j
    a_i = jnp.broadcast_to(a_a, base.shape[:-1])
    a_j = jnp.broadcast_to(a_b, base.shape[:-1])
    cutoff2 = jnp.asarray(plan.real_cutoff, dtype) ** 2
    axis = jnp.array([0.0, 0.0, 1.0], dtype)

    def body(total, shift):
        rho = base + shift
        r2 = jnp.sum(rho * rho, axis=-1)
        keep = (r2 > 0.0) & (r2 < cutoff2)
        r = jnp.sqrt(jnp.where(keep, r2, cutoff2))
        d = -jnp.where(keep[..., None], rho, axis) / r[..., None]  # row -> column sphere
        local = real_space_local(r, a_i, a_j, plan.alpha, level)
        block = rotate_block(pair_rotation(d, level), local)
        return total + jnp.where(keep[..., None, None], block, 0.0), None

    total = jnp.zeros(base.shape[:-1] + (k, k), dtype)
    total, _ = jax.lax.scan(body, total, jnp.asarray(plan.shifts, dtype))
    if not overlaps:
        return total
    r2 = jnp.sum(base * base, axis=-1)
    near = (r2 > 0.0) & (r2 < (a_i + a_j) ** 2)
    r = jnp.sqrt(jnp.where(near, r2, (a_i + a_j) ** 2))
    d = -jnp.where(near[..., None], base, axis) / r[..., None]
    fix = rotate_block(pair_rotation(d, level), _overlap_correction_local(r, a_i, a_j, level))
    return total + jnp.where(near[..., None, None], fix, 0.0)


def _to_matrix(blocks):
    n_a, n_b, k, _ = blocks.shape
    return blocks.transpose(0, 2, 1, 3).reshape(n_a * k, n_b * k)


def _grand(position, radius, plan, level, overlaps):
    n = position.shape[0]
    # Real space for i <= j only: block (j, i) is block (i, j)^T (reciprocity; the images
    # of a sphere itself come in pairs +-n whose blocks are each other's transposes).
    upper_i, upper_j = np.triu_indices(n)
    upper = _real_space(position[upper_i], radius[upper_i], position[upper_j],
                        radius[upper_j], plan, level, overlaps)  # fmt: skip
    k = level_size(level)
    real = (
        jnp.zeros((n, n, k, k), position.dtype)
        .at[upper_j, upper_i]
        .set(jnp.swapaxes(upper, -1, -2))
    )
    real = real.at[upper_i, upper_j].set(upper)
    own = self_mobility_block(radius, level) - _self_correction(radius, plan)
    idx = jnp.arange(n)
    real = real.at[idx, idx].add(own)
    z = _wave_factors(position, radius, plan, level)
    out = _to_matrix(real) + z @ z.T
    return 0.5 * (out + out.T)


_grand_impl = jit(_grand, what="the periodic grand mobility")


@jit(what="the periodic cross mobility")
def _cross_impl(x_a, a_a, x_b, a_b, plan, level, overlaps):
    real = _real_space(x_a[:, None], a_a[:, None], x_b[None], a_b[None], plan, level, overlaps)
    z_a = _wave_factors(x_a, a_a, plan, level)
    z_b = _wave_factors(x_b, a_b, plan, level)
    return _to_matrix(real) + z_a @ z_b.T


def _is_concrete(*values) -> bool:
    return not any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves(values))


def _quantised_ratio(ratio: float) -> float:
    """The smallest of 1/2, 1/2 2^(-1/4), 1/2 2^(-1/2), ... at or above ``ratio``."""
    steps = max(0, math.floor(-4.0 * math.log2(2.0 * ratio) + 1e-9))
    return 0.5 * 2.0 ** (-steps / 4.0)


@functools.lru_cache(maxsize=128)
def _unit_splitting(shape, level, ratio, tolerance):
    return ewald_splitting(shape, level, radius=ratio, tolerance=tolerance)


def _automatic_splitting(box, level, radius_max, tolerance) -> EwaldSplitting:
    """:func:`ewald_splitting` for the box scaled to a shortest side of 1 and the largest
    radius rounded up to ``_quantised_ratio`` of that side, scaled back: boxes of one
    shape and similar a / L get the same wavevector and image counts (one compilation),
    and rounding the radius up only tightens the truncation."""
    side = min(box)
    shape = tuple(b / side for b in box)
    unit = _unit_splitting(shape, level, _quantised_ratio(radius_max / side), tolerance)
    return EwaldSplitting(unit.alpha / side, unit.real_cutoff * side, unit.shells,
                          unit.wave_cutoff / side, unit.tolerance)  # fmt: skip


@functools.lru_cache(maxsize=128)
def _cached_plan(box, split, level):
    return _plan(box, split, level)


def _check_spheres(position, radius):
    position = jnp.asarray(position)
    if not jnp.issubdtype(position.dtype, jnp.floating):
        position = position.astype(float)
    if position.ndim != 2 or position.shape[-1] != 3:
        raise ValueError(f"position must have shape (N, 3); got {tuple(position.shape)}")
    n = position.shape[0]
    radius = jnp.asarray(radius, position.dtype)
    if radius.ndim not in (0, 1) or (radius.ndim == 1 and radius.shape[0] != n):
        raise ValueError(f"radius must be a scalar or have shape ({n},); got {radius.shape}")
    radius = jnp.broadcast_to(radius, (n,))
    if _is_concrete(position, radius):
        if not bool(jnp.all(jnp.isfinite(position))):
            raise ValueError("position contains NaN or inf")
        if n and not bool(jnp.all(radius > 0)):
            raise ValueError("radius must be positive")
    return position, radius


def _largest_radius(radius, box, radius_max):
    if radius_max is not None:
        return float(radius_max)
    if _is_concrete(radius) and radius.shape[0]:
        return float(jnp.max(radius))
    return 0.5 * min(box)  # traced radii: the largest a sphere that fits the box can have


def _setup(box, level, tolerance, splitting, radius_max):
    box = _check_box(box)
    level_size(level)
    if 2.0 * radius_max > min(box) * (1.0 + 1e-12):
        raise ValueError(
            f"box {box} is smaller than a sphere (diameter {2 * radius_max:g}): a sphere "
            "would overlap its own periodic image"
        )
    if splitting is None:
        splitting = _automatic_splitting(box, level, radius_max, float(tolerance))
    return box, splitting, _cached_plan(box, splitting, level)


def _may_overlap(x_a, a_a, x_b, a_b, box) -> bool:
    """Whether any pair overlaps under the minimum image (True when traced)."""
    if not _is_concrete(x_a, a_a, x_b, a_b):
        return True
    side = np.asarray(box)
    delta = np.asarray(x_a)[:, None, :] - np.asarray(x_b)[None, :, :]
    delta -= side * np.round(delta / side)
    r2 = np.sum(delta * delta, axis=-1)
    reach = (np.asarray(a_a)[:, None] + np.asarray(a_b)[None, :]) ** 2
    return bool(np.any((r2 > 0.0) & (r2 < reach)))


def periodic_grand_mobility(
    position,
    radius,
    box,
    level: str = "FTS",
    *,
    tolerance: float = EWALD_TOLERANCE,
    splitting: EwaldSplitting | None = None,
    radius_max: float | None = None,
):
    """Ewald-summed far-field grand mobility of N spheres in a periodic box, (N k, N k).

    The periodic counterpart of :func:`jaxsd._mobility.grand_mobility` (same layout,
    basis and signs; module docstring): block (i, j) is the sum over all periodic images
    of sphere j, the k = 0 wavevector left out (the cell-averaged velocity is U^inf).

    Arguments:
        position: (N, 3) centres (anywhere: only differences modulo the box matter).
        radius: scalar or (N,) radii.
        box: (Lx, Ly, Lz), concrete.
        level: "F", "FT" or "FTS".
        tolerance: truncation tolerance (module docstring), default 1e-10.
        splitting: an :class:`EwaldSplitting` to use instead of :func:`ewald_splitting`'s.
        radius_max: the largest radius, for the truncation; default the concrete radii's
            largest, or half the shortest side when the radii are traced.

    Returns:
        Symmetric positive-definite (N k, N k) array (for non-overlapping spheres; at F
        and FT also for overlapping ones). Only the box's wavevector and image counts are
        compile-time constants: boxes of similar shape share one compilation.

    Raises:
        ValueError: a malformed box or shapes, or a box in which a sphere overlaps its
            own image (before tracing).
    """
    position, radius = _check_spheres(position, radius)
    box, _, plan = _setup(
        box, level, tolerance, splitting, _largest_radius(radius, _check_box(box), radius_max)
    )
    overlaps = _may_overlap(position, radius, position, radius, box)
    return _grand_impl(position, radius, plan, level, overlaps)


def periodic_cross_mobility(
    x_a, a_a, x_b, a_b, box, level: str = "FTS", *, tolerance: float = EWALD_TOLERANCE,
    splitting: EwaldSplitting | None = None, radius_max: float | None = None,
):  # fmt: skip
    """(n_a k, n_b k) periodic far-field mobility between two disjoint sets of spheres
    (the off-diagonal part of :func:`periodic_grand_mobility` of their union; pass the
    same ``splitting`` or ``radius_max`` to both for the same truncation)."""
    x_a, a_a = _check_spheres(x_a, a_a)
    x_b, a_b = _check_spheres(x_b, a_b)
    side = _check_box(box)
    if radius_max is None:
        radius_max = max(_largest_radius(a, side, None) for a in (a_a, a_b))
    box, _, plan = _setup(box, level, tolerance, splitting, radius_max)
    overlaps = _may_overlap(x_a, a_a, x_b, a_b, box)
    return _cross_impl(x_a, a_a, x_b, a_b, plan, level, overlaps)


# --------------------------------------------------------------------------------------
# Fixed beds in a mean flow
# --------------------------------------------------------------------------------------


def minimum_image_gaps(position, radius, box) -> np.ndarray:
    """(N, N) NumPy surface gaps r_ij - a_i - a_j under the minimum image (inf on the
    diagonal), for concrete centres; a negative entry is an overlap (across the boundary
    too)."""
    position = np.asarray(position, dtype=float)
    n = position.shape[0]
    radius = np.broadcast_to(np.asarray(radius, dtype=float), (n,))
    side = np.asarray(_check_box(box))
    delta = position[:, None, :] - position[None, :, :]
    delta -= side * np.round(delta / side)
    gaps = np.linalg.norm(delta, axis=-1) - radius[:, None] - radius[None, :]
    np.fill_diagonal(gaps, np.inf)
    return gaps


class BedDrag(NamedTuple):
    """Drag on the spheres of a fixed periodic bed (:func:`periodic_bed_drag`).

    Attributes:
        force: (N, 3) hydrodynamic force of the fluid on each sphere (along the flow);
            the gluing force of jaxsd's constraint methods is its negative.
        torque: (N, 3) hydrodynamic torque on each sphere (zero at level F).
        stresslet: (N, 5) stresslet each sphere exerts on the fluid, stresslet basis of
            ``_mobility`` (zero below FTS).
        drag_coefficient: (N,) K_i = force_i . U / (6 pi mu a_i |U|^2).
        pressure_gradient: (3,) the mean pressure gradient, -grad p = sum_i force_i / V,
            that drives the superficial flow U through the cell.
    """

    force: jax.Array
    torque: jax.Array
    stresslet: jax.Array
    drag_coefficient: jax.Array
    pressure_gradient: jax.Array


def periodic_bed_drag(
    fixed,
    radius,
    box,
    flow=(1.0, 0.0, 0.0),
    level: str = "FTS",
    *,
    tolerance: float = EWALD_TOLERANCE,
    splitting: EwaldSplitting | None = None,
    radius_max: float | None = None,
) -> BedDrag:
    r"""Drag on every sphere of a fixed periodic bed in a uniform superficial flow, at the
    far-field level (Ewald-summed RPY, no lubrication).

    Convention (docs/physics.md, "Periodic beds"): ``flow`` is the superficial (Darcy)
    velocity U, the volume flux per unit area through the cell. The Ewald sum leaves out
    the k = 0 wavevector, so the cell average of the velocity field is U^inf (the mean
    pressure gradient balances the total force, Hasimoto 1959); in a fixed bed the solid is
    at rest, so that cell average is the superficial velocity and U^inf = U. The spheres
    are held still (U_i = Omega_i = 0) and rigid (E_i = 0), so the forces follow from

        M (F, T, S) = (-U, 0, 0) per sphere,

    F the force exerted by the sphere on the fluid, and the drag is -F. For one sphere in
    a cube of side L at level F this is K = 1 / (1 - 2.837297 a/L + (4 pi/3)(a/L)^3), the
    dilute series of Hasimoto (1959) and Sangani & Acrivos (Int. J. Multiphase Flow 8, 343,
    1982) through O(phi).

    Arguments:
        fixed: (N, 3) centres.
        radius: scalar or (N,) radii.
        box: (Lx, Ly, Lz).
        flow: (3,) superficial velocity.
        level: "F", "FT" or "FTS".
        tolerance, splitting, radius_max: as :func:`periodic_grand_mobility`.

    Returns:
        A :class:`BedDrag`. The tolerance bounds the entries of the mobility; the forces
        solved from it carry that error amplified by the conditioning, about K times (a
        dense bed's forces to ~ K N tolerance, relative).

    Raises:
        ValueError: bad shapes, a box smaller than a sphere, or (concrete centres)
            overlapping spheres, across the boundary included.
    """
    position, radius_n = _check_spheres(fixed, radius)
    n = position.shape[0]
    if n == 0:
        raise ValueError("a bed needs at least one sphere")
    side = _check_box(box)
    box, _, plan = _setup(side, level, tolerance, splitting,
                          _largest_radius(radius_n, side, radius_max))  # fmt: skip
    overlaps = True
    if _is_concrete(position, radius_n):
        gaps = minimum_image_gaps(position, radius_n, box)
        worst = float(gaps.min()) if n > 1 else np.inf
        if worst < -1e-9 * float(np.max(radius_n)):
            i, j = np.unravel_index(np.argmin(gaps), gaps.shape)
            raise ValueError(
                f"spheres {i} and {j} overlap by {-worst:.3g} (minimum image, box {box})"
            )
        overlaps = False
    flow = jnp.broadcast_to(jnp.asarray(flow, position.dtype), (3,))
    return _bed_drag_impl(position, radius_n, plan, level, overlaps, flow)


@jit(what="the periodic bed drag")
def _bed_drag_impl(position, radius, plan, level, overlaps, flow):
    n = position.shape[0]
    k = level_size(level)
    mobility = _grand(position, radius, plan, level, overlaps)
    rhs = jnp.zeros((n, k), position.dtype).at[:, :3].set(-flow).reshape(-1)
    chol = jnp.linalg.cholesky(mobility)
    generalised = jax.scipy.linalg.cho_solve((chol, True), rhs).reshape(n, k)
    force = -generalised[:, :3]
    torque = -generalised[:, 3:6] if k > 3 else jnp.zeros_like(force)
    stresslet = generalised[:, 6:] if k > 6 else jnp.zeros((n, 5), position.dtype)
    speed2 = jnp.sum(flow * flow)
    coefficient = (force @ flow) / (6.0 * jnp.pi * radius * speed2)
    volume = jnp.prod(jnp.asarray(plan.box, position.dtype))
    return BedDrag(force, torque, stresslet, coefficient, jnp.sum(force, axis=0) / volume)
