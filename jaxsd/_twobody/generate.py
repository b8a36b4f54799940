"""Generator of the two-sphere series coefficients (Jeffrey & Onishi 1984; Jeffrey 1992).

Run ``python -m jaxsd._twobody.generate`` to rewrite ``jaxsd/data/twobody_coefficients.npz``.

The twin-multipole method of Jeffrey & Onishi (J. Fluid Mech. 139, 261, 1984; "JO84") and
Jeffrey (Phys. Fluids A 4, 16, 1992; "J92") writes every scalar resistance function as a
power series in 1/s_JO (s_JO = 2 r / (a1 + a2)) whose coefficients are polynomials in
lam = a2 / a1,

    f_k(lam) = 2^k sum_q  P_{n0 (k-q) q}  lam^(q + delta_k),

with P_{npq} (and its companions V_{npq}, Q_{npq}) rational numbers independent of lam,
fixed by recurrences in increasing order p + q. The recurrences used here are those of
JO84 (3.9)-(3.11) [axisymmetric, X^A, X^G, X^M], JO84 (4.6)-(4.11) [m = 1, Y^A, Y^B, Y^C,
Y^G, Y^H, Y^M] and J92 (73)-(76) [m = 2, Z^M], as corrected by Townsend (arXiv 1802.08226,
eqs. 5-8 and 18); they were checked here against independent truths (exact bispherical
solutions and the lubrication coefficients, see tests/test_twobody_series.py).

X^C (rotation about the line of centres) is the purely toroidal axisymmetric problem. Its
recurrence, JO84 section 6, is the m = 0 member of the toroidal family seen in JO84 (4.8)
and J92 (76) with no poloidal coupling:

    Q_{npq} = sum_{s=1}^{q} C(n+s, n) s/(n+1) Q_{s (q-s-1) (p-n)},   Q_{n00} = delta_{1n};

it reproduces Jeffery's (1915) exact bispherical torques (tested).

All recurrences are evaluated level by level in p + q, vectorised over p and s, in any
number type: float64 (shipped), numpy.longdouble (precision check) or fractions.Fraction
(exact check at small order). Measured by ``--check``: float64 agrees with exact fractions to
7.5e-15 at order 24 and with an 80-bit longdouble run to 1e-13 (per coefficient row) at
order 160.
"""

from __future__ import annotations

import argparse
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

DATA_PATH = Path(__file__).resolve().parent.parent / "data" / "twobody_coefficients.npz"

# Default series order (terms s_JO^0 ... s_JO^-K) shipped in the data file.
DEFAULT_ORDER = 300

# problem name -> (family, initial array, initial n). Families: "X" axisymmetric poloidal
# (P, V), "C" axisymmetric toroidal (Q), "Y" m = 1 (P, V, Q), "Z" m = 2 (P, V, Q).
PROBLEMS = {
    "XA": ("X", "PV", 1),  # X^A (n0 = 1) and X^G (n0 = 2 of the same arrays)
    "XM": ("X", "PV", 2),
    "XC": ("C", "Q", 1),
    "YA": ("Y", "PV", 1),  # Y^A, Y^B (Q), Y^G (n = 2)
    "YC": ("Y", "Q", 1),  # Y^C, Y^H (n = 2)
    "YM": ("Y", "PV", 2),
    "ZM": ("Z", "PV", 2),
}

# function family -> (problem, array, n, factor, lambda shift per odd k).
# f_k(lam) = factor * 2^k * sum_q ARRAY_{n (k-q) q} lam^(q + shift * (k % 2)).
SERIES = {
    "XA": ("XA", "P", 1, Fraction(1), 0),  # JO84 (3.15)
    "YA": ("YA", "P", 1, Fraction(1), 0),  # JO84 (4.13)
    "YB": ("YA", "Q", 1, Fraction(2), 0),  # JO84 (5.3)
    "XC": ("XC", "Q", 1, Fraction(1), 1),  # JO84 (6.x)
    "YC": ("YC", "Q", 1, Fraction(1), 1),  # JO84 (7.x)
    "XG": ("XA", "P", 2, Fraction(3, 4), 0),  # J92 / Ichiki et al. (2013) (94)
    "YG": ("YA", "P", 2, Fraction(3, 4), 0),  # Ichiki et al. (115)
    "YH": ("YC", "P", 2, Fraction(-3, 8), 1),  # Ichiki et al. (120)
    "XM": ("XM", "P", 2, Fraction(1), 1),  # Ichiki et al. (105)
    "YM": ("YM", "P", 2, Fraction(1), 1),  # Ichiki et al. (125)
    "ZM": ("ZM", "P", 2, Fraction(1), 1),  # Ichiki et al. (131)
}


def _numbers(dtype):
    """Converter int -> number of the working type, and the numpy dtype of the arrays."""
    if dtype is Fraction:
        return Fraction, object
    return (lambda v: np.asarray(v, dtype=dtype)), dtype


def _binomial_table(size, dtype):
    """C(N, k) for 0 <= k <= N < size by Pascal's rule (exact ints, or rounded floats)."""
    conv, adt = _numbers(dtype)
    table = np.zeros((size, size), dtype=adt)
    if adt is object:
        table[...] = 0
    table[:, 0] = conv(1)
    for big_n in range(1, size):
        table[big_n, 1 : big_n + 1] = table[big_n - 1, 0:big_n] + table[big_n - 1, 1 : big_n + 1]
    return table


def _coefficients(family, n_max, dtype, binomial=True, s_max=None):
    """Coefficient tables c[name][n, s] of the recurrence terms, binomials included.

    With ``binomial=False`` the factor C(n+s, n+m) is left out (it overflows float64 for
    n + s > 1029; ``_multipole`` multiplies it in with the powers of a/r, in logs), and
    the table may be rectangular, s <= s_max.
    """
    conv, adt = _numbers(dtype)
    idx = np.arange(n_max + 1)
    if adt is object:
        n = np.array([[Fraction(int(i)) for _ in idx] for i in idx], dtype=object)
        s = n.T.copy()
    else:
        cols = np.arange((n_max if s_max is None else s_max) + 1)
        n = np.asarray(idx[:, None] * np.ones_like(cols)[None, :], dtype=adt)
        s = np.asarray(np.ones_like(idx)[:, None] * cols[None, :], dtype=adt)
    one = conv(1)
    m = {"X": 0, "C": 0, "Y": 1, "Z": 2}[family]
    if binomial:
        binom = _binomial_table(2 * n_max + 3, dtype)
        b = binom[idx[:, None] + idx[None, :], (idx[:, None] + m) * np.ones_like(idx)[None, :]]
    else:
        b = np.full(n.shape, one, dtype=adt)
    # Entries with n < m or s < max(m, 1) are never used: guard the divisions.
    safe_n = np.where(n == 0, one, n)
    safe_s = np.where(s == 0, one, s)
    safe_2s1 = np.where(2 * s - 1 == 0, one, 2 * s - 1)
    safe_ns = np.where(n + s == 0, one, n + s)
    c = {}
    if family == "X":  # JO84 (3.9)-(3.10), Townsend (5)-(8)
        c["P_P+"] = b * (
            n * (2 * n + 1) * (2 * n * s - n - s + 2) / (2 * (n + 1) * safe_2s1 * safe_ns)
        )
        c["P_P-"] = -b * (n * (2 * n - 1) / (2 * (n + 1)))
        c["P_V"] = -b * (n * (4 * n * n - 1) / (2 * (n + 1) * (2 * s + 1)))
        c["V_P"] = -b * (2 * n / ((n + 1) * (2 * n + 3)))
    elif family == "C":  # m = 0 toroidal (see module docstring)
        c["Q_Q"] = b * (s / (n + 1))
    elif family == "Y":  # JO84 (4.6)-(4.11), Townsend (18)
        c["P_P+"] = b * (
            (2 * n + 1)
            / (2 * (n + 1))
            * (3 * (n + s) - (n * s + 1) * (2 * n * s - s - n + 2))
            / (safe_s * safe_ns * safe_2s1)
        )
        c["P_P-"] = b * (n * (2 * n - 1) / (2 * (n + 1)))
        c["P_V"] = b * (n * (4 * n * n - 1) / (2 * (n + 1) * (2 * s + 1)))
        c["P_Q"] = -b * (2 * (4 * n * n - 1) / (3 * (n + 1)))
        c["Q_Q"] = b * (s / (n + 1))
        c["Q_P"] = -b * (3 / (2 * safe_n * safe_s * (n + 1)))
        c["V_P"] = b * (2 * n / ((n + 1) * (2 * n + 3)))
    else:  # "Z": J92 (73)-(76)
        c["P_Q"] = -b * (2 * (2 * n + 1) * (2 * n - 1) / (n + 1))
        c["P_V"] = b * (n * (2 * n + 1) * (2 * n - 1) / (2 * (n + 1) * (2 * s + 1)))
        c["P_P+"] = b * (
            (2 * n + 1)
            / (n + 1)
            * (n * s * (n + s - 2 * n * s - 2) - 4 * (2 * n * s - 4 * s - 4 * n + 2))
            / (2 * safe_s * safe_ns * safe_2s1)
        )
        c["P_P-"] = b * (n * (2 * n - 1) / (2 * (n + 1)))
        c["Q_Q"] = b * (s / (n + 1))
        c["Q_P"] = -b * (2 / (safe_n * safe_s * (n + 1)))
        c["V_P"] = b * (2 * n / ((n + 1) * (2 * n + 3)))
    return c


# term name -> (source array, offset of the source's p-slot from q - s, offset of the
# source's q-slot from p - n). E.g. "P_V": V_{s, q-s-2, p-n+1} contributes to P.
_TERMS = {
    "P_P+": ("P", 0, 1),
    "P_P-": ("P", 0, -1),
    "P_V": ("V", -2, 1),
    "P_Q": ("Q", -1, 1),
    "Q_Q": ("Q", -1, 0),
    "Q_P": ("P", 0, 0),
    "V_P": ("P", 0, -1),
}


def recurrence(problem, order, dtype=np.float64):
    """Arrays {"P", "V", "Q"}[n, p, q] of one JO problem for p + q <= order.

    Only n <= order // 2 + 3 is kept: a source term X_{s, a, b} is non-zero only for
    a >= s - 1 (or the initial term), so s <= (q + 1) / 2 + 1 and the output rows n = 1, 2
    never need more.
    """
    family, init, n0 = PROBLEMS[problem]
    conv, adt = _numbers(dtype)
    n_max = order // 2 + 3
    shape = (n_max + 1, order + 1, order + 1)
    arrays = {}
    for name in ("P", "V", "Q"):
        a = np.zeros(shape, dtype=adt)
        if adt is object:
            a[...] = Fraction(0)
        if name in init:
            a[n0, 0, 0] = conv(1)
        arrays[name] = a
    coef = _coefficients(family, n_max, dtype)
    s_min = 2 if family == "Z" else 1
    n_min = 2 if family == "Z" else 1
    flat = {k: v.reshape(-1) for k, v in arrays.items()}
    stride_n, stride_p = (order + 1) ** 2, order + 1
    # Output arrays and the terms that build them, in dependency order within a level.
    plan = {
        "X": [("P", ("P_P+", "P_P-", "P_V")), ("V", ("V_P",))],
        "C": [("Q", ("Q_Q",))],
        "Y": [("P", ("P_P+", "P_P-", "P_V", "P_Q")), ("V", ("V_P",)), ("Q", ("Q_Q", "Q_P"))],
        "Z": [("P", ("P_P+", "P_P-", "P_V", "P_Q")), ("V", ("V_P",)), ("Q", ("Q_Q", "Q_P"))],
    }[family]
    for level in range(1, order + 1):
        for n in range(n_min, n_max + 1):
            p = np.arange(max(0, n - 1), level)  # q = level - p >= 1
            if p.size == 0:
                continue
            q = level - p
            s = np.arange(s_min, min(int(q.max()), n_max) + 1)
            if s.size == 0:
                continue
            qs = q[:, None] - s[None, :]  # q - s
            pn = (p - n)[:, None]  # p - n
            for out, terms in plan:
                total = None
                for term in terms:
                    src, da, db = _TERMS[term]
                    a_idx = qs + da
                    b_idx = pn + db
                    ok = (a_idx >= 0) & (b_idx >= 0)
                    if not ok.any():
                        continue
                    flat_idx = np.where(ok, s[None, :] * stride_n + a_idx * stride_p + b_idx, 0)
                    vals = np.where(ok, flat[src][flat_idx], conv(0))
                    contrib = (vals * coef[term][n, s][None, :]).sum(axis=1)
                    total = contrib if total is None else total + contrib
                if out == "V":  # V = P + sum (JO84 3.10, 4.7)
                    base = arrays["P"][n, p, q]
                    total = base if total is None else base + total
                if total is not None:
                    arrays[out][n, p, q] = total
    return arrays


def series_table(name, arrays, order):
    """Canonical coefficients c[k, j] with f_k(lam) = sum_j c[k, j] lam^j (JO84 3.15 form).

    f_k = factor 2^k sum_q ARRAY_{n, k-q, q} lam^(q + shift (k % 2)).
    """
    _, array, n, factor, shift = SERIES[name]
    a = arrays[array]
    is_exact = a.dtype == object
    table = np.zeros((order + 1, order + 1), dtype=object if is_exact else a.dtype)
    if is_exact:
        table[...] = Fraction(0)
    for k in range(order + 1):
        q = np.arange(k + 1)
        vals = a[n, k - q, q]
        j = q + shift * (k % 2)
        keep = j <= order
        if not np.all(keep):
            assert not np.any(vals[~keep] != 0), "lam power beyond the table"
        table[k, j[keep]] = vals[keep] * (factor if is_exact else float(factor)) * 2**k
    return table


def build(order=DEFAULT_ORDER, dtype=np.float64):
    """All eleven f_k(lam) tables {family: (order+1, order+1)}."""
    cache = {}
    out = {}
    for name, (problem, *_rest) in SERIES.items():
        if problem not in cache:
            cache[problem] = recurrence(problem, order, dtype)
        out[name] = series_table(name, cache[problem], order)
    return out


def _check(order_exact=24, order_long=160):
    """Precision checks: float64 vs Fraction (exact) and float64 vs longdouble."""
    t0 = time.perf_counter()
    exact = build(order_exact, Fraction)
    f64 = build(order_exact, np.float64)
    worst = 0.0
    for name in exact:
        e = np.array(exact[name], dtype=np.float64)
        scale = np.maximum(np.abs(e).max(axis=1, keepdims=True), 1e-300)
        worst = max(worst, float(np.max(np.abs(f64[name] - e) / scale)))
    print(f"order {order_exact}: float64 vs Fraction, max rel. error {worst:.2e} "
          f"({time.perf_counter() - t0:.1f} s)")  # fmt: skip
    t0 = time.perf_counter()
    ld = build(order_long, np.longdouble)
    f64 = build(order_long, np.float64)
    worst = 0.0
    for name in ld:
        scale = np.maximum(np.abs(ld[name]).max(axis=1, keepdims=True), 1e-300)
        worst = max(worst, float(np.max(np.abs(f64[name] - ld[name]) / scale)))
    print(f"order {order_long}: float64 vs longdouble, max rel. error (per k) {worst:.2e} "
          f"({time.perf_counter() - t0:.1f} s)")  # fmt: skip


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--order", type=int, default=DEFAULT_ORDER)
    parser.add_argument("--output", type=Path, default=DATA_PATH)
    parser.add_argument("--check", action="store_true", help="run the precision checks")
    args = parser.parse_args(argv)
    if args.check:
        _check()
        return
    t0 = time.perf_counter()
    tables = build(args.order, np.float64)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        args.output,
        order=np.int64(args.order),
        **{f"f_{name}": table for name, table in tables.items()},
    )
    print(f"wrote {args.output} (order {args.order}) in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
