r"""Periodic far field without matrices: the spectral Ewald product M x in O(N log N).

The matrix is :func:`jaxsd._ewald.periodic_grand_mobility` (Beenakker's splitting of the
Oseen tensor with the Faxen operators of the RPY tensor at F, FT and FTS; its module
docstring has the physics). Its three parts are applied without forming it:

    M x = (self) x + (real space) x + (wave space) x.

* Self: the single-sphere mobilities minus the wave-space self interaction at rho = 0
  (diagonal; ``_ewald._self_coefficients``).
* Real space: the pair blocks of ``_ewald.real_space_local`` (splitting parameter alpha)
  over a neighbour list of the pairs and images closer than r_c (``_neighbours``), each
  applied as Q X Q^T x_j; the overlapping forms of Zuk et al. (2014) added for
  overlapping pairs as the dense sum does.
* Wave space, the spectral Ewald method (Lindbo & Tornberg, J. Comput. Phys. 229, 8994,
  2010; the same grid as the wave-space part of Positively Split Ewald, Fiore, Balboa
  Usabiaga, Donev & Swan, J. Chem. Phys. 146, 124116, 2017, and Fast Stokesian Dynamics,
  Fiore & Swan, J. Fluid Mech. 878, 544, 2019). With the Gaussian
  g(x) = (2 pi sigma^2)^(-3/2) exp(-|x|^2 / (2 sigma^2)), g^(k) = exp(-sigma^2 k^2 / 2),
  the wave-space sum (1/V) sum_{k != 0} phi(k)/k^2 R_i P R_j^H e^{i k.(x_i - x_j)} equals

      (1/V) sum_k [g^ R_i] [phi e^{sigma^2 k^2} P / k^2] [g^ R_j]^H e^{i k.(x_i - x_j)},

  so every source is spread to a uniform grid with a derivative of g, the grid is Fourier
  transformed (``jnp.fft.rfftn``), multiplied by the scaled Green's function
  phi(k) e^{sigma^2 k^2} (I - k k / k^2) / k^2 (k = 0 left out), transformed back, and
  read at every sphere with the same kernels (the adjoint of the spreading, so the wave
  part is symmetric positive semi-definite). The receiver/source operators R become
  derivatives of the Gaussian (d = x_node - x_sphere, q = |d|^2 / sigma^2):

      spread:  f(x) = sum_j g [ F_j (1 + a_j^2 (q - 3) / (6 sigma^2))
                                + T_j x d / (2 sigma^2)
                                + S_j d / sigma^2 (1 + a_j^2 (q - 5) / (10 sigma^2)) ],
      read:    U_i = h^3 sum g (1 + a_i^2 (q - 3) / (6 sigma^2)) u,
               Omega_i = h^3 / (2 sigma^2) sum g d x u,
               (-E_i)_m = h^3 / sigma^2 sum g (1 + a_i^2 (q - 5) / (10 sigma^2)) d.B^m.u,

  i.e. (1 + c a^2 lap) g for the Faxen factors (1 - c a^2 k^2), curl g / 2 for the
  torque and rotation, and grad g contracted with the stresslet basis for the stresslet
  and strain rows; one 3-component grid carries all of F, T and S.

Truncation (:func:`spectral_ewald_parameters`). ``tolerance`` bounds the error of the
dimensionless product ``D^-1/2 M D^-1/2 x`` relative to |x| (D the single-sphere
mobilities at the largest radius), split in four equal parts:

* real space: ``_ewald._real_error`` at r_c (the block envelope at r_c plus its integral
  over the spheres beyond, at the number density N/V);
* wave space: ``_ewald._wave_error`` at k_c; the grid has M_a >= k_c L_a / pi points
  (its Nyquist wavenumber pi M_a / L_a >= k_c);
* aliasing: the spread field's content at k' = 2 pi / h - k folds onto k; with the
  deconvolution e^{sigma^2 k^2} its relative weight is e^{-sigma^2 (k'^2 - k^2) / 2}
  (Lindbo & Tornberg 2010, sec. 4: e^{-2 pi^2 sigma^2 / h^2} at small k); the estimate
  integrates that against the scaled Green's function up to pi / h, with the source
  factors at k' (:func:`_alias_error`); sigma is the smallest that meets it;
* window: the Gaussian is cut at a half-width w = m sigma (the support is P = 2 ceil(w/h)
  + 2 nodes per axis); its derivatives lose a fraction ~ (1 + m^2)(1 + a^2 m^2 /
  (6 sigma^2)) e^{-m^2/2} of the wave-space self interaction (:func:`_window_error`).

Splitting. The splitting parameter is set by the real-space cutoff. By default the
cutoffs ``REAL_CUTOFF_SCAN`` (5 to 10 radii, none beyond the shortest side of the box)
are tried, and, for each, the grid oversampling factors that meet the tolerance; the
cheapest by a cost model measured on the 2-core CPU is taken (:func:`_cost`: kernel nodes
N P^3, grid points M log M, and real-space pair entries at ``PAIR_COST`` nodes each). A
longer cutoff means a smaller alpha, so a coarser grid (fewer points, and a Gaussian
wider against the radius, so milder Faxen factors per grid spacing and a smaller P) at
more pairs; at N = 10^3, phi = 0.3, the product was ~1.8 times faster at r_c = 6.5-10
than at 5 (F, 1e-4; benchmarks/README.md).

Evaluation. The Gaussian factorises per axis, so each sphere's kernel is a sum of
products of three 1-D factors e_a(d) d^p (:func:`_axis_factors`; the module docstring's
kernels are polynomials of degree <= 3 in d times g, :func:`_stencil_maps`): spreading
forms one sphere's P^3 block at a time from them and adds it to its window of a padded
grid in place (``fori_loop``; spheres in the order of the grid blocks they start in, for
the cache), and interpolation reads the window and contracts it axis by axis to the
monomial moments, then applies the transposed map. The real-space blocks are one matrix
product of ``_ewald``'s basis functions to the block's non-zero entries, applied in the
pair frame of ``_mobility.pair_rotation`` without forming the rotation.

The estimates are estimates, not bounds; measured against the dense sum
(tests/test_farfield.py, benchmarks/README.md "Matrix-free far field"), the product's
relative error is 15-100 times below the tolerance at 1e-4 and 1e-8 at r_c = 5 (13-17
times at r_c = 8, F), and the estimates
are not far from sharp: a 25% smaller sigma gives errors of 0.7 (F) to 1.7 (FTS) times
the tolerance at 1e-4 and 5-9 times it at 1e-8; a 25% smaller support, 6-8 times it at
1e-8 (F and FTS, the 12-sphere scene of the tests).
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._ewald import (
    _check_box,
    _integer_powers,
    _overlap_correction_local,
    _real_error,
    _real_tables,
    _self_coefficients,
    _smallest,
    _wave_error,
)
from ._mobility import STRESSLET_BASIS, level_size, self_mobility_block
from ._neighbours import NeighbourList, cell_grid, neighbour_list
from ._operator import FarFieldOperator, _is_concrete, _largest

__all__ = ["SpectralEwaldParameters", "SpectralEwaldOperator", "spectral_ewald_parameters",
           "spectral_ewald_operator"]  # fmt: skip

#: Real-space cutoffs tried (units of the largest radius; each sets alpha), the cheapest
#: by the cost model taken (:func:`_cost`).
REAL_CUTOFF_SCAN = (5.0, 6.5, 8.0, 10.0)
#: Cost of one real-space pair entry of the neighbour list relative to one kernel node
#: of the spreading (measured on the 2-core CPU, benchmarks/README.md).
PAIR_COST = {"F": 40.0, "FT": 60.0, "FTS": 90.0}
#: Tolerances accepted by the spectral Ewald sum (float64; the deconvolution factor
#: e^{sigma^2 k^2} reaches ~1/tolerance^(1/2) at the grid's edge).
TOLERANCE_RANGE = (1e-12, 1e-2)
#: Grid oversampling factors tried (pi M / L against the wave cutoff) and the cost of one
#: FFT grid point per log2 of the grid size relative to one kernel node per sphere (a
#: rough model of the two, used only to choose among accurate parameter sets).
OVERSAMPLING = tuple(1.0 + 0.1 * i for i in range(11))
FFT_COST = 0.4
#: Pair entries (spheres x neighbour-list room) per batch of the real-space rows: keeps
#: the per-pair temporaries in cache.
REAL_CHUNK_PAIRS = 2**13


class SpectralEwaldParameters(NamedTuple):
    """Parameters of one spectral Ewald sum (static, hashable).

    Attributes:
        alpha: Beenakker's splitting parameter.
        real_cutoff: real-space pairs and images with |rho| < real_cutoff are summed.
        wave_cutoff: the wavenumber the grid resolves at least (pi M_a / L_a >= it).
        grid: grid points per axis (M_x, M_y, M_z).
        sigma: standard deviation of the Gaussian spreading kernel.
        support: grid points per axis in a sphere's kernel (even).
        tolerance: the requested tolerance.
        estimates: (real, wave, alias, window) error estimates (module docstring).
    """

    alpha: float
    real_cutoff: float
    wave_cutoff: float
    grid: tuple
    sigma: float
    support: int
    tolerance: float
    estimates: tuple


def _fft_size(n: int) -> int:
    """Smallest even 2^a 3^b 5^c >= n."""
    m = max(2, n + (n % 2))
    while True:
        r = m
        for p in (2, 3, 5):
            while r % p == 0:
                r //= p
        if r == 1 and m % 2 == 0:
            return m
        m += 2


def _scaled_weight(k, a, level):
    """Largest scaled squared source/receiver factor per wavenumber (as ``_wave_error``)."""
    weight = [6.0 * np.pi * a * (1.0 - a * a * k * k / 6.0) ** 2]
    if level != "F":
        weight.append(8.0 * np.pi * a**3 * k * k / 4.0)
    if level == "FTS":
        weight.append(20.0 * np.pi * a**3 / 3.0 * k * k * (1.0 - a * a * k * k / 10.0) ** 2)
    return np.max(np.stack(weight), axis=0)


def _phi(k, alpha):
    s = k * k / (4.0 * alpha * alpha)
    return (1.0 + s + 2.0 * s * s) * np.exp(-s)


def _alias_error(sigma, h, alpha, a, level) -> float:
    """Estimated error from aliasing (module docstring): the six nearest images fold
    k' = 2 pi / h - k onto k, weighted by the scaled source and receiver factors."""
    k = np.linspace(0.0, math.pi / h, 801)
    folded = 2.0 * math.pi / h - k
    ratio = np.exp(-0.5 * sigma**2 * (folded**2 - k**2))
    weight = np.sqrt(_scaled_weight(k, a, level) * _scaled_weight(folded, a, level))
    return float(np.trapezoid(6.0 * _phi(k, alpha) * weight * ratio, k) / (2.0 * np.pi**2))


def _self_wave(alpha, a, level) -> float:
    """The scaled wave-space self interaction, int W(k) phi(k) dk / (2 pi^2)."""
    k = np.linspace(0.0, 30.0 * alpha, 3001)
    return float(np.trapezoid(_scaled_weight(k, a, level) * _phi(k, alpha), k) / (2 * np.pi**2))


def _window_error(m, sigma, alpha, a, level) -> float:
    """Estimated error from cutting the Gaussian at m sigma (module docstring)."""
    faxen = 1.0 + a * a * m * m / (6.0 * sigma * sigma)
    return 3.0 * (1.0 + m * m) * faxen * math.exp(-0.5 * m * m) * _self_wave(alpha, a, level)


def spectral_ewald_parameters(
    box,
    level: str = "FTS",
    *,
    radius: float = 1.0,
    count: int = 1,
    tolerance: float = 1e-8,
    real_cutoff: float | None = None,
    hard_sphere_room: bool = False,
) -> SpectralEwaldParameters:
    """Choose alpha, the real-space cutoff, the grid and the Gaussian for a tolerance.

    Arguments:
        box: (Lx, Ly, Lz).
        level: "F", "FT" or "FTS".
        radius: the largest radius.
        count: the number of spheres (the real-space tail counts the spheres beyond the
            cutoff at the number density count / V).
        tolerance: the requested accuracy (module docstring, "Truncation").
        real_cutoff: the real-space cutoff, at least 2.05 radii (the overlapping forms
            need every touching pair in the list). Default: the cheapest of
            ``REAL_CUTOFF_SCAN`` radii by the cost model of :func:`_cost` (module
            docstring, "Splitting").
        hard_sphere_room: let the cost model count the hard-sphere room per sphere (a
            neighbour list built for traced positions without ``max_neighbours``) instead
            of the measured one (``spectral_ewald_operator`` does not: its choice must
            not depend on whether the positions are traced).

    Returns:
        A :class:`SpectralEwaldParameters` with its four error estimates.
    """
    box = _check_box(box)
    level_size(level)
    tolerance = float(tolerance)
    lo, hi = TOLERANCE_RANGE
    if not (math.isfinite(tolerance) and lo <= tolerance <= hi):
        raise ValueError(f"tolerance must lie in [{lo:g}, {hi:g}]; got {tolerance!r}")
    radius, count = float(radius), int(count)
    if real_cutoff is not None:
        return _parameters(box, level, radius, count, tolerance, float(real_cutoff))
    # Cutoffs beyond the shortest side are left out: there (r_c = 10 in an 8 x 9 x 10
    # box, tests/test_farfield.py's scene) the error estimates missed the measured error
    # by 12-19 times; the first cutoff of the scan is always tried.
    scan = [c * radius for c in REAL_CUTOFF_SCAN]
    scan = [scan[0]] + [c for c in scan[1:] if c <= min(box)]
    options = [_parameters(box, level, radius, count, tolerance, c) for c in scan]
    return min(options, key=lambda p: _cost(p, box, level, radius, count, hard_sphere_room))


def _cost(params, box, level, radius, count, hard_sphere_room) -> float:
    """Modelled time of one product (arbitrary units: one kernel node of one sphere):
    N P^3 kernel nodes (spread and interpolation), the FFTs and grid passes, and the
    real-space pair entries, each weighted by its measured cost on a 2-core CPU
    (benchmarks/README.md, "Matrix-free far field")."""
    points = math.prod(params.grid)
    density = count / math.prod(box)
    if hard_sphere_room:
        room = ((params.real_cutoff + radius) / radius) ** 3
    else:
        room = 1.25 * 4.0 * math.pi * params.real_cutoff**3 / 3.0 * density + 4.0
    room = min(room, 27.0 * count * math.ceil(params.real_cutoff / min(box) + 1.0) ** 3)
    wave = count * params.support**3 + FFT_COST * points * math.log2(max(points, 2))
    return wave + PAIR_COST[level] * count * room


@functools.lru_cache(maxsize=256)
def _parameters(box, level, radius, count, tolerance, real_cutoff) -> SpectralEwaldParameters:
    """:func:`spectral_ewald_parameters` at a given real-space cutoff."""
    volume = math.prod(box)
    target = tolerance / 4.0
    cutoff = max(real_cutoff, 2.05 * radius)
    density_volume = volume / max(1, count)

    def real(x):
        return _real_error(x, cutoff, density_volume, radius, level)

    alpha = _smallest(real, 0.1 / cutoff, 100.0 / cutoff, target)
    wave_cut = _smallest(lambda k: _wave_error(alpha, k, volume, radius, level),
                         1e-3 * alpha, 200.0 * alpha, target)  # fmt: skip
    best = None
    for oversampling in OVERSAMPLING:
        grid = [_fft_size(math.ceil(oversampling * wave_cut * side / math.pi)) for side in box]
        h = max(side / m for side, m in zip(box, grid, strict=True))
        widest = min(5.0 * h, 0.5 / alpha)  # sigma^2 <= 1 / (4 alpha^2): no growth in c(k)
        if _alias_error(widest, h, alpha, radius, level) > target:
            continue
        sigma = _smallest(lambda s, h=h: _alias_error(s, h, alpha, radius, level),
                          0.05 * h, widest, target)  # fmt: skip
        m = _smallest(lambda m, s=sigma: _window_error(m, s, alpha, radius, level), 1.0,
                      40.0, target)  # fmt: skip
        support = 2 * math.ceil(m * sigma / h) + 2
        grid = [_fft_size(max(g, support)) for g in grid]  # no kernel wraps onto itself
        points = math.prod(grid)
        cost = count * support**3 + FFT_COST * points * math.log2(points)
        if best is None or cost < best[0]:
            best = (cost, grid, h, sigma, m, support)
    if best is None:
        raise ValueError(f"spectral Ewald: no grid reaches tolerance {tolerance:g} (internal)")
    _, grid, h, sigma, m, support = best
    estimates = (real(alpha), _wave_error(alpha, wave_cut, volume, radius, level),
                 _alias_error(sigma, h, alpha, radius, level),
                 _window_error(m, sigma, alpha, radius, level))  # fmt: skip
    return SpectralEwaldParameters(
        float(alpha), float(cutoff), float(wave_cut), tuple(int(g) for g in grid),
        float(sigma), int(support), tolerance, tuple(float(e) for e in estimates),
    )  # fmt: skip


# --------------------------------------------------------------------------------------
# Wave space: spread, FFT, Green's function, interpolate
# --------------------------------------------------------------------------------------


def _powers(level: str) -> int:
    """Powers 0 .. n - 1 of each axis' offset that the kernels reach (module docstring:
    q d is cubic at FTS; the Faxen factor's q is quadratic)."""
    return 4 if level == "FTS" else 3


@functools.lru_cache(maxsize=64)
def _stencil_maps(level: str, sigma: float) -> tuple:
    """Constant maps (k, 3 n^3) from a sphere's (F, T, S) to the coefficients of its
    source kernel in the monomials of the offset d = node - x, per grid component c:

        f_c(d) = g(d) sum_{p in {0..n-1}^3} C[c, p] d_x^px d_y^py d_z^pz,
        C = x L0 + a^2 x L1

    (the module docstring's kernels written out: F_c (1 + a^2 (q - 3) / (6 sigma^2)),
    eps_cab T_a d_b / (2 sigma^2), (S d)_c (1 + a^2 (q - 5) / (10 sigma^2)) / sigma^2
    with q = |d|^2 / sigma^2). The interpolation applies the transpose."""
    k, n = level_size(level), _powers(level)
    s2 = float(sigma) ** 2
    l0 = np.zeros((k, 3, n, n, n))
    l1 = np.zeros((k, 3, n, n, n))
    unit = np.eye(3, dtype=int)
    for c in range(3):
        l0[c, c, 0, 0, 0] = 1.0
        l1[c, c, 0, 0, 0] = -0.5 / s2
        for e in unit:
            l1[(c, c, *(2 * e))] += 1.0 / (6.0 * s2 * s2)
    if level != "F":
        for c, a, b in itertools.permutations(range(3)):
            sign = float(round(np.linalg.det(unit[[c, a, b]])))
            l0[(3 + a, c, *unit[b])] += 0.5 * sign / s2
    if level == "FTS":
        for m, c, b in itertools.product(range(5), range(3), range(3)):
            s_cb = float(STRESSLET_BASIS[m, c, b])
            if s_cb == 0.0:
                continue
            l0[(6 + m, c, *unit[b])] += s_cb / s2
            l1[(6 + m, c, *unit[b])] += -0.5 * s_cb / (s2 * s2)
            for e in unit:
                l1[(6 + m, c, *(unit[b] + 2 * e))] += 0.1 * s_cb / (s2 * s2 * s2)
    return l0.reshape(k, -1), l1.reshape(k, -1)


def _scaled_maps(level: str, sigma: float, dtype):
    l0, l1 = _stencil_maps(level, float(sigma))
    return jnp.asarray(l0, dtype), jnp.asarray(l1, dtype)


def _axis_factors(x, params: SpectralEwaldParameters, box, level):
    """Each sphere's corner in the padded grid (N, 3) and its per-axis kernel factors
    (N, 3, n, P): e_a(d) d^p with e_a = exp(-d^2 / (2 sigma^2)) along axis a at the P
    nodes of its block (the Gaussian's normalisation in axis 0), d = node - x.

    The padded grid has M_a + P - 1 nodes per axis: padded node p is grid node
    (p - o) mod M_a with o = P/2 - 1, so every block is one contiguous window. The P^3
    kernel of a sphere is the product of its three axis factors (the Gaussian factorises
    per axis), never formed for all spheres at once."""
    dtype = x.dtype
    grid = jnp.asarray(params.grid)
    side = jnp.asarray(box, dtype)
    h = side / grid
    p = params.support
    x = x - side * jnp.floor(x / side)
    first = jnp.floor(x / h).astype(jnp.int32) - (p // 2 - 1)  # (N, 3) unwrapped node
    d = (first[:, :, None] + jnp.arange(p)) * h[None, :, None] - x[:, :, None]  # (N, 3, P)
    e = jnp.exp(-0.5 * d * d / params.sigma**2)
    norm = jnp.asarray([(2.0 * math.pi * params.sigma**2) ** -1.5, 1.0, 1.0], dtype)
    e = e * norm[None, :, None]
    powers = jnp.stack([e * d**q for q in range(_powers(level))], axis=2)  # (N, 3, n, P)
    return first + (p // 2 - 1), powers


def _block_order(start, params):
    """Spheres sorted by the block of P^3 nodes their kernel starts in: consecutive
    kernels then touch the same few blocks of the grid (cache), the result unchanged
    but for the order of the sums (rounding)."""
    p = params.support
    blocks = [-(-(m + p) // p) for m in params.grid]
    b = start // p
    key = (b[:, 0] * blocks[1] + b[:, 1]) * blocks[2] + b[:, 2]
    return jnp.argsort(key)


def _fold(padded, params):
    """Padded grid (3, M + P - 1 per axis) -> periodic grid (3, M_x, M_y, M_z)."""
    offset = params.support // 2 - 1
    out = padded
    for axis, m in enumerate(params.grid, start=1):
        extra = 2 * m - out.shape[axis]
        widths = [(0, 0)] * 4
        widths[axis] = (0, extra)
        out = jnp.pad(out, widths)
        shape = out.shape[:axis] + (2, m) + out.shape[axis + 1 :]
        out = jnp.roll(out.reshape(shape).sum(axis=axis), -offset, axis=axis)
    return out


def _unfold(u, params):
    """Periodic grid (3, M_x, M_y, M_z) -> padded grid (padded node p = node p - o)."""
    offset = params.support // 2 - 1
    for axis, m in enumerate(params.grid, start=1):
        index = (np.arange(m + params.support - 1) - offset) % m
        u = jnp.take(u, jnp.asarray(index), axis=axis)
    return u


def _spread(position, radius, x, params, box, level):
    """(3, M_x, M_y, M_z) grid values of the spread source field f (module docstring).

    One sphere at a time (``fori_loop``): its kernel is formed from its three axis
    factors by three small contractions and added to its window of the padded grid in
    place (on XLA:CPU far faster than a scatter of all kernels, and no N P^3 temporary)."""
    n_pow = _powers(level)
    p = params.support
    l0, l1 = _scaled_maps(level, params.sigma, x.dtype)
    coef = (x @ l0 + (radius * radius)[:, None] * (x @ l1)).reshape(-1, 3, n_pow, n_pow, n_pow)
    start, powers = _axis_factors(position, params, box, level)
    order = _block_order(start, params)
    start, powers, coef = start[order], powers[order], coef[order]
    zero = jnp.zeros((), start.dtype)

    def add(i, grid):
        fx, fy, fz = powers[i, 0], powers[i, 1], powers[i, 2]  # (n, P)
        # Elementwise products and sums (XLA:CPU fuses them into the window update; small
        # dot_generals in a loop body run far slower): the (y, z) planes per x power,
        # then the kernel as their sum against the x factors.
        zc = jnp.sum(coef[i][..., None] * fz, axis=-2)  # (3, n_x, n_y, P)
        plane = jnp.sum(zc[:, :, :, None, :] * fy[None, None, :, :, None], axis=2)
        window = jnp.sum(fx[None, :, :, None, None] * plane[:, :, None], axis=1)
        corner = (zero, start[i, 0], start[i, 1], start[i, 2])
        window = jax.lax.dynamic_slice(grid, corner, window.shape) + window
        return jax.lax.dynamic_update_slice(grid, window, corner)

    padded = jnp.zeros((3,) + tuple(m + p - 1 for m in params.grid), x.dtype)
    padded = jax.lax.fori_loop(0, position.shape[0], add, padded)
    return _fold(padded, params)


def _interpolate(position, radius, u, params, box, level):
    """(N, k) generalised velocities read from the grid velocity u (3, M_x, M_y, M_z):
    the transpose of :func:`_spread` times the cell volume h^3 (module docstring)."""
    return _read_padded(position, radius, _unfold(u, params), params, box, level)


def _read_padded(position, radius, padded, params, box, level):
    """:func:`_interpolate` from the padded grid ``_unfold(u, params)`` (kept by a caller
    that reads the same field many times)."""
    n = position.shape[0]
    p = params.support
    cell = math.prod(b / m for b, m in zip(box, params.grid, strict=True))
    l0, l1 = _scaled_maps(level, params.sigma, padded.dtype)
    start, powers = _axis_factors(position, params, box, level)
    zero = jnp.zeros((), start.dtype)

    def moments(args):
        corner, f = args
        window = jax.lax.dynamic_slice(padded, (zero, corner[0], corner[1], corner[2]),
                                       (3, p, p, p))  # fmt: skip
        t = (window.reshape(-1, p) @ f[2].T).reshape(3, p, p, -1)  # (3, P_x, P_y, n_z)
        t = jnp.einsum("cijz,yj->ciyz", t, f[1])
        return jnp.einsum("ciyz,xi->cxyz", t, f[0]).reshape(-1)  # (3 n^3,)

    order = _block_order(start, params)
    mom = jax.lax.map(moments, (start[order], powers[order]))  # (N, 3 n^3), sorted
    mom = mom[jnp.argsort(order)]
    out = mom @ l0.T + (radius * radius)[:, None] * (mom @ l1.T)
    return cell * out.reshape(n, -1)


def _green(params: SpectralEwaldParameters, box, dtype):
    """Scaled Green's function c(k) on the rfft grid and the wavevectors (3 arrays)."""
    grid = params.grid
    ks = [
        2.0 * math.pi * jnp.fft.fftfreq(grid[0], box[0] / grid[0]).astype(dtype),
        2.0 * math.pi * jnp.fft.fftfreq(grid[1], box[1] / grid[1]).astype(dtype),
        2.0 * math.pi * jnp.fft.rfftfreq(grid[2], box[2] / grid[2]).astype(dtype),
    ]
    kx, ky, kz = jnp.meshgrid(*ks, indexing="ij")
    k2 = kx * kx + ky * ky + kz * kz
    safe = jnp.where(k2 > 0.0, k2, 1.0)
    s = safe / (4.0 * params.alpha**2)
    # phi(k) e^{sigma^2 k^2} / k^2, with the exponents combined (no overflow).
    c = (1.0 + s + 2.0 * s * s) * jnp.exp(-safe * (0.25 / params.alpha**2 - params.sigma**2))
    c = jnp.where(k2 > 0.0, c / safe, 0.0)
    return c, (kx, ky, kz), safe


def _wave_field(position, radius, x, params, box, level):
    """(3, M_x, M_y, M_z) wave-space velocity on the grid of the sources x at ``position``:
    spread, Fourier transformed, multiplied by the scaled Green's function, transformed
    back (module docstring). :func:`_interpolate` reads it at any spheres."""
    f = _spread(position, radius, x, params, box, level)
    fk = jnp.fft.rfftn(f, axes=(1, 2, 3))
    c, (kx, ky, kz), k2 = _green(params, box, position.dtype)
    k_dot_f = (kx * fk[0] + ky * fk[1] + kz * fk[2]) / k2
    uk = jnp.stack([fk[0] - kx * k_dot_f, fk[1] - ky * k_dot_f, fk[2] - kz * k_dot_f]) * c
    return jnp.fft.irfftn(uk, s=params.grid, axes=(1, 2, 3))


def _wave_product(position, radius, x, params, box, level):
    u = _wave_field(position, radius, x, params, box, level)
    return _interpolate(position, radius, u, params, box, level)


# --------------------------------------------------------------------------------------
# Real space and self
# --------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def _real_map(level: str, alpha: float) -> tuple:
    """``_ewald.real_space_local`` as one constant matrix: the features
    (radius weights x basis alpha^j r^p {erfc | gaussian}) (4 B,) map to the E non-zero
    entries of the pair-frame block (alpha's powers folded in), with their rows/columns."""
    tables = _real_tables(level)
    _, nb, ne = tables.table.shape
    scaled = tables.table * float(alpha) ** tables.alpha_powers[None, :, None]
    return (tables.kinds, tables.powers.astype(int), scaled.reshape(4 * nb, ne),
            tuple(int(r) for r in tables.rows), tuple(int(c) for c in tables.cols))  # fmt: skip


def _real_entries(r, a_i, a_j, alpha, level):
    """(..., E) non-zero entries of ``_ewald.real_space_local(r, a_i, a_j, alpha, level)``
    (the same tables, so equal to rounding), as one matrix product of the basis functions
    (a batched scatter and einsum run slowly on XLA:CPU)."""
    kinds, powers, full, _, _ = _real_map(level, float(alpha))
    ar = (alpha * r)[..., None]
    part = jnp.where(kinds == 0, jax.scipy.special.erfc(ar), jnp.exp(-ar * ar))
    basis = part * _integer_powers(r[..., None], powers)
    a_i2, a_j2 = a_i * a_i, a_j * a_j
    w = jnp.stack([jnp.ones_like(a_i2), a_i2, a_j2, a_i2 * a_j2], axis=-1)
    features = (w[..., :, None] * basis[..., None, :]).reshape(-1, full.shape[0])
    return (features @ jnp.asarray(full, r.dtype)).reshape(r.shape + (-1,))


def _sparse_apply(entries, rows, cols, x, k):
    """(..., k) X x for a block X given by its entries at (rows, cols)."""
    out = [0.0] * k
    for e, (a, b) in enumerate(zip(rows, cols, strict=True)):
        out[a] = out[a] + entries[..., e] * x[..., b]
    zero = jnp.zeros(x.shape[:-1], x.dtype)
    return jnp.stack([zero if isinstance(v, float) else v for v in out], axis=-1)


def _frame_map(w, sign, x, level):
    """Q^T x = Q x for the pair-frame map of ``_mobility.pair_rotation`` (its docstring),
    applied without forming Q: with the unit Householder vector w (H = I - 2 w w^T) and
    sign sigma, polar parts go with sigma H, pseudo-vectors with -H, and the stresslet
    5-vectors as S -> H S H on S = sum_m s_m B^m (read back as B^m : S)."""

    def house(v):
        return v - 2.0 * jnp.sum(v * w, axis=-1, keepdims=True) * w

    parts = [sign * house(x[..., :3])]
    if level != "F":
        parts.append(-house(x[..., 3:6]))
    if level == "FTS":
        basis = jnp.asarray(STRESSLET_BASIS, x.dtype)
        s = sum(x[..., 6 + m, None, None] * basis[m] for m in range(5))
        sw = jnp.sum(s * w[..., None, :], axis=-1)  # S w
        wsw = jnp.sum(sw * w, axis=-1)[..., None, None]
        ww = w[..., :, None] * w[..., None, :]
        hsh = (s - 2.0 * (w[..., :, None] * sw[..., None, :] + sw[..., :, None] * w[..., None, :])
               + 4.0 * wsw * ww)  # fmt: skip
        parts.append(jnp.stack([jnp.sum(hsh * basis[m], axis=(-2, -1)) for m in range(5)], -1))
    return jnp.concatenate(parts, axis=-1)


def _real_rows(a_i, rho, valid, a_j, x_j, params, level, overlaps):
    """(T, k) real-space part of sum_j M_ij x_j for T receivers of radii a_i (T,) from C
    candidate sources each: displacements rho = x_i - x_j (T, C, 3), a mask ``valid``
    (T, C), the sources' radii a_j (T, C) and vectors x_j (T, C, k); only pairs closer
    than the real-space cutoff count (and r > 0: a sphere is not its own source)."""
    k = level_size(level)
    axis = jnp.asarray([0.0, 0.0, 1.0], rho.dtype)
    cutoff2 = params.real_cutoff**2
    _, _, _, rows, cols = _real_map(level, float(params.alpha))
    r2 = jnp.sum(rho * rho, axis=-1)
    keep = valid & (r2 > 0.0) & (r2 < cutoff2)
    r = jnp.sqrt(jnp.where(keep, r2, cutoff2))
    d = -jnp.where(keep[..., None], rho, axis) / r[..., None]  # row -> column sphere
    a_i = jnp.broadcast_to(a_i[..., None], r.shape)
    # pair_rotation's frame: v = e_z - sigma d, sigma = +1 if d_z < 0 else -1.
    sign = jnp.where(d[..., 2:] < 0.0, 1.0, -1.0).astype(d.dtype)
    v = axis - sign * d
    w = v / jnp.sqrt(jnp.sum(v * v, axis=-1, keepdims=True))
    t = _frame_map(w, sign, x_j, level)
    entries = _real_entries(r, a_i, a_j, params.alpha, level)
    y = _sparse_apply(entries, rows, cols, t, k)
    if overlaps:
        near = keep & (r < a_i + a_j)
        rn = jnp.where(near, r, a_i + a_j)
        fix = _overlap_correction_local(rn, a_i, a_j, level)
        fix = jnp.where(near[..., None, None], fix, 0.0)
        y = y + jnp.sum(fix * t[..., None, :], axis=-1)
    y = _frame_map(w, sign, y, level)
    return jnp.sum(jnp.where(keep[..., None], y, 0.0), axis=-2)


def _real_product(position, radius, x, neighbours: NeighbourList, params, level, overlaps):
    n = position.shape[0]
    rho_all = neighbours.displacement(position)  # (N, C, 3)
    valid_all = neighbours.valid

    def row(args):
        i, rho, valid, index = args
        j = jnp.where(valid, index, 0)
        return _real_rows(radius[i], rho, valid, radius[j], x[j], params, level, overlaps)

    size, count = _chunks(n, max(1, REAL_CHUNK_PAIRS // max(1, neighbours.index.shape[1])))
    pad = size * count - n

    def blocks(a, fill=0):
        a = jnp.pad(a, ((0, pad),) + ((0, 0),) * (a.ndim - 1), constant_values=fill)
        return a.reshape((count, size) + a.shape[1:])

    args = (blocks(jnp.arange(n)), blocks(rho_all), blocks(valid_all), blocks(neighbours.index))
    return jax.lax.map(row, args).reshape(size * count, -1)[:n]


def _chunks(n: int, size: int) -> tuple:
    size = max(1, min(size, n))
    return size, -(-n // size)


def _self_product(radius, x, params, level):
    a2 = (radius * radius)[:, None]
    c = jnp.asarray(_self_coefficients(params.alpha, level), x.dtype)
    correction = c[0] + a2 * c[1] + a2 * a2 * c[2]
    own = jnp.diagonal(self_mobility_block(radius, level), axis1=-2, axis2=-1)
    return (own - correction) * x


class SpectralEwaldOperator(FarFieldOperator):
    """Periodic far-field grand mobility x -> M x by spectral Ewald (module docstring).

    Equal to ``periodic_grand_mobility(position, radius, box, level) @ x`` to the
    tolerance of ``params``. Build it with :func:`spectral_ewald_operator` (or
    :func:`jaxsd._farfield.farfield_operator`). An overflowed neighbour list (the
    positions moved too far from those it was sized for) is an error at run time.
    """

    neighbours: NeighbourList
    params: SpectralEwaldParameters = eqx.field(static=True)
    box: tuple = eqx.field(static=True)
    overlaps: bool = eqx.field(static=True)

    def _apply(self, x):
        position, radius = self.position, self.radius
        y = _self_product(radius, x, self.params, self.level)
        y = y + _real_product(position, radius, x, self.neighbours, self.params, self.level,
                              self.overlaps)  # fmt: skip
        y = y + _wave_product(position, radius, x, self.params, self.box, self.level)
        return eqx.error_if(
            y, self.neighbours.overflow,
            "spectral Ewald: the neighbour list overflowed (give larger capacities)",
        )  # fmt: skip


def _hard_sphere_capacities(params, box, a_min, a_max, n):
    """Room per cell and per sphere that no non-overlapping packing can exceed (each
    sphere's volume lies in the region grown by its radius, volume fraction <= 1)."""
    cells, reach = cell_grid(box, params.real_cutoff)
    ball = 4.0 * math.pi * a_min**3 / 3.0
    cell_volume = math.prod(side / c + 2.0 * a_max for side, c in zip(box, cells, strict=False))
    per_cell = math.ceil(cell_volume / ball)
    per_sphere = math.ceil(4.0 * math.pi * (params.real_cutoff + a_max) ** 3 / 3.0 / ball)
    stencil = math.prod(2 * r + 1 for r in reach)
    return min(per_cell, n), min(per_sphere, n * stencil)


def spectral_ewald_operator(
    position,
    radius,
    box,
    level: str = "FTS",
    *,
    tolerance: float = 1e-8,
    radius_max: float | None = None,
    radius_min: float | None = None,
    real_cutoff: float | None = None,
    max_neighbours: int | None = None,
    cell_capacity: int | None = None,
) -> SpectralEwaldOperator:
    """Build the :class:`SpectralEwaldOperator` of N spheres in a periodic box.

    Arguments:
        position: (N, 3) centres (may be traced).
        radius: scalar or (N,) radii.
        box: (Lx, Ly, Lz), concrete.
        level: "F", "FT" or "FTS".
        tolerance: :func:`spectral_ewald_parameters`.
        radius_max, radius_min: radius bounds for traced radii (truncation; room in the
            neighbour list).
        real_cutoff: :func:`spectral_ewald_parameters`.
        max_neighbours, cell_capacity: room in the neighbour list (default: measured from
            concrete positions with a margin; for traced positions the hard-sphere bound).

    Returns:
        A :class:`SpectralEwaldOperator`.

    Raises:
        ValueError: bad shapes or tolerance, or a box shorter than a sphere's diameter.
    """
    box = _check_box(box)
    position = jnp.asarray(position)
    if not jnp.issubdtype(position.dtype, jnp.floating):
        position = position.astype(float)
    n = position.shape[0]
    radius = jnp.broadcast_to(jnp.asarray(radius, position.dtype), (n,))
    a_max = _largest(radius, radius_max)
    if 2.0 * a_max > min(box) * (1.0 + 1e-12):
        raise ValueError(f"box {box} is shorter than a sphere's diameter {2 * a_max:g}")
    concrete = _is_concrete(position, radius)
    # The same parameters for traced and concrete positions (a build inside jit gives
    # the operator built outside), so the cost model counts the measured room.
    params = spectral_ewald_parameters(box, level, radius=a_max, count=n,
                                       tolerance=tolerance, real_cutoff=real_cutoff)  # fmt: skip
    if not concrete and (max_neighbours is None or cell_capacity is None):
        if radius_min is None:
            radius_min = float(np.min(np.asarray(radius))) if _is_concrete(radius) else a_max
        cells, per = _hard_sphere_capacities(params, box, radius_min, a_max, n)
        cell_capacity = cell_capacity or cells
        max_neighbours = max_neighbours or per
    neighbours = neighbour_list(
        position, params.real_cutoff, box, max_neighbours=max_neighbours,
        cell_capacity=cell_capacity,
    )  # fmt: skip
    overlaps = True
    if concrete and n > 1:
        rho = neighbours.displacement(position)
        r = np.sqrt(np.sum(np.asarray(rho) ** 2, axis=-1))
        j = np.where(np.asarray(neighbours.valid), np.asarray(neighbours.index), 0)
        reach = np.asarray(radius)[:, None] + np.asarray(radius)[j]
        overlaps = bool(np.any(np.asarray(neighbours.valid) & (r < reach)))
    elif concrete:
        overlaps = False
    return SpectralEwaldOperator(position, radius, level, neighbours, params, box, overlaps)
