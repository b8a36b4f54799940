r"""Far-field grand mobility M^inf of N spheres in unbounded fluid (levels F, FT, FTS).

Physics (Durlofsky, Brady & Bossis, J. Fluid Mech. 180, 21, 1987, "DBB"; Kim & Karrila,
*Microhydrodynamics*, 1991, ch. 7-8). Sphere j exerts force F, torque T and stresslet S on
the fluid; its far field with the finite-size (Faxen) terms is, with rho = x - x_j, mu = 1,

    u(x) = 1/(8 pi) [ (1 + a_j^2/6 lap) J . F  +  T x rho / rho^3
                      - (1 + a_j^2/10 lap) (d_k J_ij) S_jk ],      J = I/rho + rho rho/rho^3,

and sphere i answers through Faxen's laws
``U_i = (1 + a_i^2/6 lap) u``, ``Omega_i = curl(u)/2``, ``-E_i = (1 + a_i^2/10 lap) e(u)``
(e = symmetric velocity gradient), all at x_i. This is the generalised Rotne-Prager-
Yamakawa (RPY) approximation: for non-overlapping spheres it equals the double surface
average of the Oseen tensor with the single-sphere surface tractions as weights, so M^inf
is symmetric positive definite. The generalised velocity is (U - U^inf, Omega - Omega^inf,
-E^inf), the generalised force (F, T, S) exerted by the spheres on the fluid.

Pair blocks are written in the axisymmetric tensor forms of Jeffrey & Onishi (1984) and
Jeffrey (1992) -- the same forms as the two-sphere resistance, see :func:`pair_tensors` --
with scalar mobility functions x^a, y^a, y^b, x^c, y^c, x^g, y^g, y^h, x^m, y^m, z^m of
r = |x_j - x_i| and both radii (receiver a_i, source a_j; d = (x_j - x_i) / r):

    x^a = (1 - (a_i^2 + a_j^2)/(3 r^2)) / (4 pi r)
    y^a = (1 + (a_i^2 + a_j^2)/(3 r^2)) / (8 pi r)
    y^b = -1 / (8 pi r^2)                                [Omega_i from F_j]
    x^c = 1 / (8 pi r^3)                                 y^c = -1 / (16 pi r^3)
    x^g = (3/r^2 - 9 c_g / r^4) / (8 pi)                 y^g = 3 c_g / (8 pi r^4),
          c_g = a_i^2/5 + a_j^2/3                        [-E_i from F_j]
    y^h = -3 / (16 pi r^3)                               [-E_i from T_j]
    x^m = (-6/r^3 + 36 c_m/r^5) / (8 pi)   y^m = (3/r^3 - 24 c_m/r^5) / (8 pi)
    z^m = 6 c_m / (8 pi r^5),   c_m = (a_i^2 + a_j^2)/5  [-E_i from S_j]

The ``U_i from T_j``, ``U_i from S_j`` and ``Omega_i from S_j`` blocks are the transposes
of the reverse-pair blocks (reciprocity), built from the same functions with i, j swapped.
Self blocks: 1/(6 pi a), 1/(8 pi a^3), 3/(20 pi a^3).

Overlapping spheres (r < a_i + a_j): the translation-translation, rotation-rotation and
rotation-translation functions switch to the overlapping forms of Zuk, Wajnryb, Mizerski &
Szymczak (J. Fluid Mech. 741, R5, 2014) -- exact double surface averages, so levels F and
FT stay positive definite for any overlap, including one sphere inside another (continuous
at contact; value and first derivative). The stresslet couplings keep the far-field form
continued below contact (no unequal-sphere overlapping form is published); at FTS, M^inf
is positive definite for overlaps within ``OVERLAP_TOLERANCE`` and beyond (tested), but not
guaranteed for deep overlaps.

Stresslet basis (the one place it is defined). A symmetric traceless 3x3 tensor S is
stored as the 5-vector s_m = S : B^m in the orthonormal basis (B^m : B^n = delta_mn)

    B^1 = (e_x e_x - e_y e_y) / sqrt(2)          B^2 = (e_x e_x + e_y e_y - 2 e_z e_z) / sqrt(6)
    B^3 = (e_x e_y + e_y e_x) / sqrt(2)          B^4 = (e_x e_z + e_z e_x) / sqrt(2)
    B^5 = (e_y e_z + e_z e_y) / sqrt(2)

so S = sum_m s_m B^m and S : E = sum_m s_m e_m; the 11N x 11N matrices stay symmetric.
``STRESSLET_BASIS[m]`` is B^(m+1). The rate of strain E is stored the same way.

Ordering is sphere-major: per sphere [F(3)], [F(3), T(3)] or [F(3), T(3), S(5)].
"""

from __future__ import annotations

import functools
import math

import jax.numpy as jnp
import numpy as np

from ._models import LEVEL_SIZE, _check_level

_S2 = 1.0 / math.sqrt(2.0)
_S6 = 1.0 / math.sqrt(6.0)

#: Orthonormal symmetric-traceless basis B^1..B^5 (see module docstring), shape (5, 3, 3).
STRESSLET_BASIS = np.array(
    [
        [[_S2, 0, 0], [0, -_S2, 0], [0, 0, 0]],
        [[_S6, 0, 0], [0, _S6, 0], [0, 0, -2 * _S6]],
        [[0, _S2, 0], [_S2, 0, 0], [0, 0, 0]],
        [[0, 0, _S2], [0, 0, 0], [_S2, 0, 0]],
        [[0, 0, 0], [0, 0, _S2], [0, _S2, 0]],
    ],
    dtype=np.float64,
)

_LEVI_CIVITA = np.zeros((3, 3, 3))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _LEVI_CIVITA[_i, _j, _k] = 1.0
    _LEVI_CIVITA[_i, _k, _j] = -1.0

#: Names of the scalar functions a pair kernel needs at each level.
FUNCTION_NAMES = {
    "F": ("xa", "ya"),
    "FT": ("xa", "ya", "yb", "xc", "yc"),
    "FTS": ("xa", "ya", "yb", "xc", "yc", "xg", "yg", "yh", "xm", "ym", "zm"),
}


def level_size(level: str) -> int:
    """Generalised components per sphere: 3 (F), 6 (FT), 11 (FTS)."""
    _check_level(level)
    return LEVEL_SIZE[level]


# --------------------------------------------------------------------------------------
# Axisymmetric tensor forms (shared with the two-sphere resistance in _resistance.py)
# --------------------------------------------------------------------------------------


def pair_tensors(d, f, level: str, xp=jnp) -> dict:
    r"""Row blocks of one ordered pair (p <- q) from its scalar functions.

    With d the unit vector from sphere p to sphere q (Jeffrey & Onishi 1984 sec. 1;
    Jeffrey 1992; Kim & Karrila 1991 sec. 7.2):

        A_ij  = x^a d_i d_j + y^a (delta_ij - d_i d_j)
        B_ij  = y^b eps_ijk d_k
        C_ij  = x^c d_i d_j + y^c (delta_ij - d_i d_j)
        G_ijk = x^g (d_i d_j - delta_ij/3) d_k + y^g (d_i delta_jk + d_j delta_ik - 2 d_i d_j d_k)
        H_ijk = y^h (eps_ikl d_l d_j + eps_jkl d_l d_i)
        M     = x^m d0 + y^m d1 + z^m d2      (d0, d1, d2 of Kim & Karrila, projectors onto
                                             the m = 0, +-1, +-2 parts about d)

    G, H and M are contracted with the stresslet basis in closed form:
    ``G5[m,k] = x^g b_m d_k + 2 y^g (v_mk - b_m d_k)``, ``H5[m,k] = 2 y^h (d x v_m)_k``,
    ``M5 = x^m (3/2) b b^T + 2 y^m (V - b b^T) + z^m (I - (3/2) b b^T - 2 (V - b b^T))``,
    with v_m = B^m d, b_m = d . B^m . d, V = [v_m . v_n].

    The kernels evaluate these forms once, in NumPy, in the pair frame (d = e_z; see
    :func:`pair_frame_basis`) and rotate the result (:func:`pair_rotation`); this
    function is their one definition.

    Arguments:
        d: (3,) unit vector from the row sphere p to the column sphere q.
        f: mapping of the names in ``FUNCTION_NAMES[level]`` to scalars (dimensional).
        level: "F", "FT" or "FTS".
        xp: the array module (``jax.numpy``, or ``numpy`` for the pair-frame basis).

    Returns:
        dict with ``A`` (3,3) and, from FT, ``B``, ``C`` (3,3) and, at FTS, ``G``, ``H``
        (5,3) and ``M`` (5,5): the rows (U|Omega|E) or (F|T|S) of sphere p against the
        columns (F|U), (F|U), (S|E) of sphere q.
    """
    eye = xp.eye(3, dtype=d.dtype)
    dd = xp.outer(d, d)
    out = {"A": f["xa"] * dd + f["ya"] * (eye - dd)}
    if level == "F":
        return out
    out["B"] = f["yb"] * xp.einsum("ijk,k->ij", xp.asarray(_LEVI_CIVITA, d.dtype), d)
    out["C"] = f["xc"] * dd + f["yc"] * (eye - dd)
    if level == "FT":
        return out
    basis = xp.asarray(STRESSLET_BASIS, d.dtype)
    v = xp.einsum("mij,j->mi", basis, d)  # (5, 3)
    b = v @ d  # (5,)
    bd = xp.outer(b, d)
    out["G"] = f["xg"] * bd + 2.0 * f["yg"] * (v - bd)
    out["H"] = 2.0 * f["yh"] * xp.cross(xp.broadcast_to(d, v.shape), v)
    p0 = 1.5 * xp.outer(b, b)
    p1 = 2.0 * (v @ v.T - xp.outer(b, b))
    out["M"] = f["xm"] * p0 + f["ym"] * p1 + f["zm"] * (xp.eye(5, dtype=d.dtype) - p0 - p1)
    return out


def assemble_pair_block(row: dict, reverse: dict, level: str, xp=jnp):
    """The (k, k) block (p, q) of a symmetric grand matrix from row blocks.

    ``row`` holds the blocks of (p <- q) and ``reverse`` those of (q <- p) (from
    :func:`pair_tensors` with d reversed and the radii swapped); the upper blocks follow
    from reciprocity, e.g. ``(U_p from T_q) = (Omega_q from F_p)^T``:

        [[A,  B'^T, G'^T],
         [B,  C,    H'^T],
         [G,  H,    M   ]]
    """
    if level == "F":
        return row["A"]
    if level == "FT":
        return xp.block([[row["A"], reverse["B"].T], [row["B"], row["C"]]])
    return xp.block(
        [
            [row["A"], reverse["B"].T, reverse["G"].T],
            [row["B"], row["C"], reverse["H"].T],
            [row["G"], row["H"], row["M"]],
        ]
    )


# --------------------------------------------------------------------------------------
# The pair frame: blocks built at d = e_z and rotated
# --------------------------------------------------------------------------------------


@functools.cache
def pair_frame_basis(level: str, row_sign: int, reverse_sign: int) -> np.ndarray:
    """(2, F, k, k) NumPy float64: the block :func:`assemble_pair_block` in the pair frame,
    as a linear map of the scalar functions. With ``row`` built at d = row_sign e_z and
    ``reverse`` at d = reverse_sign e_z, the block is
    ``sum_n f_n basis[0, n] + sum_n g_n basis[1, n]`` for row functions f and reverse
    functions g in the order of ``FUNCTION_NAMES[level]``.

    Building the blocks this way is one contraction with a constant (a few XLA operations
    per pair) instead of the tensor forms of :func:`pair_tensors` written out per pair
    (hundreds), which was most of the compile time of every jaxsd solve."""
    names = FUNCTION_NAMES[level]
    e_z = np.array([0.0, 0.0, 1.0])
    zero = dict.fromkeys(names, 0.0)

    def block(row_f, reverse_f):
        row = pair_tensors(row_sign * e_z, row_f, level, xp=np)
        reverse = pair_tensors(reverse_sign * e_z, reverse_f, level, xp=np)
        return assemble_pair_block(row, reverse, level, xp=np)

    rows = [block({**zero, name: 1.0}, zero) for name in names]
    reverses = [block(zero, {**zero, name: 1.0}) for name in names]
    return np.stack([np.stack(rows), np.stack(reverses)])


def pair_frame_block(row_f: dict, reverse_f: dict, level: str, row_sign=1, reverse_sign=-1):
    """The (..., k, k) pair-frame blocks of :func:`pair_frame_basis` for the scalar
    functions ``row_f`` and ``reverse_f`` (mappings of ``FUNCTION_NAMES[level]`` to arrays
    of one batch shape ``...``)."""
    names = FUNCTION_NAMES[level]
    basis = pair_frame_basis(level, row_sign, reverse_sign)
    f = jnp.stack([jnp.asarray(g[n]) for g in (row_f, reverse_f) for n in names], axis=-1)
    flat = jnp.asarray(basis.reshape((-1,) + basis.shape[2:]), f.dtype)
    return jnp.einsum("...n,nab->...ab", f, flat)


def frame_reflection(d):
    """(P, -H) of :func:`pair_rotation` for unit vectors d (..., 3): the (..., 3, 3) maps
    of polar and of pseudo-vectors from the pair frame (d = e_z) to the lab frame."""
    d = jnp.asarray(d)
    sigma = jnp.where(d[..., 2:] < 0.0, 1.0, -1.0).astype(d.dtype)  # (..., 1)
    v = jnp.asarray([0.0, 0.0, 1.0], d.dtype) - sigma * d
    vv = v[..., :, None] * v[..., None, :]
    h = jnp.eye(3, dtype=d.dtype) - 2.0 * vv / jnp.sum(v * v, axis=-1)[..., None, None]
    return sigma[..., None] * h, -h


def pair_rotation(d, level: str):
    """(..., k, k) orthogonal Q taking pair-frame generalised vectors (d = e_z) to the lab
    frame, for unit vectors d (..., 3), so that a block X built in the pair frame is
    ``Q X Q^T`` in the lab frame.

    The frame map is a reflection H = I - 2 v v^T / |v|^2 with v = e_z - sigma d, sigma =
    +1 if d_z < 0 else -1 (so |v|^2 >= 2: no degenerate direction), which sends e_z to
    sigma d. P = sigma H maps e_z to d. Polar vectors (U, F) transform with P,
    pseudo-vectors (Omega, T) with det(P) P = -H, the stresslet 5-vectors with
    Q5[m, n] = B^m : (P B^n P^T). Any map with P e_z = d gives the same lab blocks, since
    the pair-frame blocks are invariant under rotations about e_z and covariant under
    reflections (the pseudo-vector sign), so the choice of sigma leaves no seam."""
    p, minus_h = frame_reflection(d)
    h = -minus_h
    if level == "F":
        return p
    k = level_size(level)
    q = jnp.zeros(d.shape[:-1] + (k, k), d.dtype)
    q = q.at[..., :3, :3].set(p).at[..., 3:6, 3:6].set(-h)
    if level == "FT":
        return q
    basis = jnp.asarray(STRESSLET_BASIS, d.dtype)
    q5 = jnp.einsum("mij,...ia,nab,...jb->...mn", basis, p, basis, p)
    return q.at[..., 6:, 6:].set(q5)


def rotate_block(q, block):
    """``Q X Q^T`` for rotations q (..., k, k): pair-frame blocks (..., k, k) or pair
    matrices (..., 2k, 2k) (both spheres' components rotated alike) in the lab frame."""
    # As broadcast products summed over one axis (XLA fuses each into one loop), not as
    # einsums: XLA:CPU's batched dot of 6 x 6 and 11 x 11 matrices was 2-6x slower
    # (4428 FTS blocks: 1.40 against 5.71 ms; 11 blocks: 16 against 35 us; one process,
    # jitted alone, 2026-12-18).
    k = q.shape[-1]
    if block.shape[-1] == k:
        left = jnp.sum(q[..., :, :, None] * block[..., None, :, :], axis=-2)  # Q X
        return jnp.sum(left[..., :, None, :] * q[..., None, :, :], axis=-1)  # (Q X) Q^T
    n = block.shape[-1] // k
    x = block.reshape(block.shape[:-2] + (n, k, n, k))  # (..., i, b, j, c)
    left = jnp.sum(q[..., None, :, :, None, None] * x[..., :, None, :, :, :], axis=-3)
    out = jnp.sum(left[..., :, :, :, None, :] * q[..., None, None, None, :, :], axis=-1)
    return out.reshape(block.shape)


# --------------------------------------------------------------------------------------
# Scalar mobility functions
# --------------------------------------------------------------------------------------


def _rotlet_coefficient(r, a_u, a_t):
    """c with ``U_u = c eps_ijk e_k T_j`` (e = (x_u - x_t)/r): velocity of sphere u from
    the torque on sphere t. Far: 1/(8 pi r^2) (rotlet). Overlapping: Zuk et al. (2014)
    rotation-translation function; one sphere inside the other: rigid rotation of the
    outer sphere's interior (r / (8 pi a_t^3)) if t is outer, zero if u is outer."""
    far = 1.0 / (8.0 * jnp.pi * r**2)
    close = (
        (a_t - a_u + r) ** 2
        * (a_u**2 + 2.0 * a_u * (a_t + r) - 3.0 * (a_t - r) ** 2)
        / (8.0 * r**2)
        / (16.0 * jnp.pi * a_t**3 * a_u)
    )
    inside = jnp.where(a_t > a_u, r / (8.0 * jnp.pi * a_t**3), 0.0)
    return jnp.where(r > a_u + a_t, far, jnp.where(r > jnp.abs(a_u - a_t), close, inside))


def mobility_functions(r, a_i, a_j, level: str) -> dict:
    """Scalar mobility functions of the pair block (i <- j) (module docstring), for
    centre distance r > 0, receiver radius a_i and source radius a_j.

    Translation-translation, rotation-rotation and rotation-translation switch to the
    overlapping forms of Zuk et al. (2014) below contact; one sphere inside the other
    gives the self mobility of the outer one (and rigid rotation for U from T).
    """
    pi = jnp.pi
    r2 = r * r
    r3 = r2 * r
    far_close = r > a_i + a_j
    outside = r > jnp.abs(a_i - a_j)
    a_big = jnp.maximum(a_i, a_j)
    asq = a_i**2 + a_j**2
    # Translation: Rotne-Prager-Yamakawa (far), Zuk et al. (close), outer sphere (inside).
    xa_far = (1.0 - asq / (3.0 * r2)) / (4.0 * pi * r)
    ya_far = (1.0 + asq / (3.0 * r2)) / (8.0 * pi * r)
    pre = 1.0 / (6.0 * pi * a_i * a_j * 32.0 * r3)
    iso = (16.0 * r3 * (a_i + a_j) - ((a_i - a_j) ** 2 + 3.0 * r2) ** 2) * pre
    rr_part = 3.0 * ((a_i - a_j) ** 2 - r2) ** 2 * pre
    self_t = 1.0 / (6.0 * pi * a_big)
    f = {
        "xa": jnp.where(far_close, xa_far, jnp.where(outside, iso + rr_part, self_t)),
        "ya": jnp.where(far_close, ya_far, jnp.where(outside, iso, self_t)),
    }
    if level == "F":
        return f
    # Rotation-translation: Omega_i from F_j = (U_j from T_i)^T; d = -e.
    f["yb"] = -_rotlet_coefficient(r, a_j, a_i)
    # Rotation-rotation.
    pre_r = 1.0 / (8.0 * pi * a_i**3 * a_j**3 * 64.0 * r3)
    iso_r = (
        5.0 * r2**3
        - 27.0 * r2**2 * asq
        + 32.0 * r3 * (a_i**3 + a_j**3)
        - 9.0 * r2 * (a_i**2 - a_j**2) ** 2
        - (a_i - a_j) ** 4 * (a_i**2 + 4.0 * a_i * a_j + a_j**2)
    ) * pre_r
    rr_r = 3.0 * ((a_i - a_j) ** 2 - r2) ** 2 * (a_i**2 + 4.0 * a_i * a_j + a_j**2 - r2) * pre_r
    self_r = 1.0 / (8.0 * pi * a_big**3)
    f["xc"] = jnp.where(far_close, 1.0 / (8.0 * pi * r3), jnp.where(outside, iso_r + rr_r, self_r))
    f["yc"] = jnp.where(far_close, -1.0 / (16.0 * pi * r3), jnp.where(outside, iso_r, self_r))
    if level == "FT":
        return f
    # Stresslet couplings: far-field (Faxen) forms, continued below contact.
    r4 = r2 * r2
    r5 = r4 * r
    c_g = a_i**2 / 5.0 + a_j**2 / 3.0
    c_m = asq / 5.0
    f["xg"] = (3.0 / r2 - 9.0 * c_g / r4) / (8.0 * pi)
    f["yg"] = 3.0 * c_g / (8.0 * pi * r4)
    f["yh"] = -3.0 / (16.0 * pi * r3)
    f["xm"] = (-6.0 / r3 + 36.0 * c_m / r5) / (8.0 * pi)
    f["ym"] = (3.0 / r3 - 24.0 * c_m / r5) / (8.0 * pi)
    f["zm"] = 6.0 * c_m / (8.0 * pi * r5)
    return f


# --------------------------------------------------------------------------------------
# Blocks and the lift to N spheres
# --------------------------------------------------------------------------------------


def self_mobility_block(a, level: str):
    """Single-sphere mobility: diag(1/(6 pi a) I3 [, 1/(8 pi a^3) I3 [, 3/(20 pi a^3) I5]]).

    Arguments:
        a: radius (scalar, or an array of radii: one block each).
        level: "F", "FT" or "FTS".

    Returns:
        (..., k, k) array, k = 3, 6, 11.
    """
    k = level_size(level)
    a = jnp.asarray(a)[..., None]
    diag = [jnp.broadcast_to(1.0 / (6.0 * jnp.pi * a), a.shape[:-1] + (3,))]
    if k > 3:
        diag.append(jnp.broadcast_to(1.0 / (8.0 * jnp.pi * a**3), a.shape[:-1] + (3,)))
    if k > 6:
        diag.append(jnp.broadcast_to(3.0 / (20.0 * jnp.pi * a**3), a.shape[:-1] + (5,)))
    diag = jnp.concatenate(diag, axis=-1)
    return diag[..., :, None] * jnp.eye(k, dtype=diag.dtype)


def pair_mobility_block(x_i, x_j, a_i, a_j, level: str):
    """Block M_ij (i != j) of the grand mobility: the generalised velocity of sphere i
    (radius a_i, centre x_i) due to the generalised force on sphere j.

    Arguments:
        x_i, x_j: (..., 3) centres; they must differ. Leading axes are pairs (broadcast).
        a_i, a_j: radii (scalars or arrays broadcasting with the leading axes).
        level: "F", "FT" or "FTS".

    Returns:
        (..., k, k) array. ``pair_mobility_block(x_j, x_i, a_j, a_i, level)`` is its
        transpose. Built in the pair frame and rotated (:func:`pair_rotation`), batched by
        broadcasting rather than ``vmap`` (cheaper to trace and to compile).
    """
    level_size(level)
    delta = jnp.asarray(x_j) - jnp.asarray(x_i)
    r = jnp.sqrt(jnp.sum(delta * delta, axis=-1))
    d = delta / r[..., None]
    local = pair_frame_block(
        mobility_functions(r, a_i, a_j, level), mobility_functions(r, a_j, a_i, level), level
    )
    return rotate_block(pair_rotation(d, level), local)


def cross_mobility(x_a, a_a, x_b, a_b, level: str):
    """(n_a k, n_b k) far-field mobility between two disjoint sets of spheres, every block
    :func:`pair_mobility_block` (i in a, j in b)."""
    k = level_size(level)
    blocks = pair_mobility_block(
        x_a[:, None, :], x_b[None, :, :], a_a[:, None], a_b[None, :], level
    )
    return blocks.transpose(0, 2, 1, 3).reshape(x_a.shape[0] * k, x_b.shape[0] * k)


def grand_mobility(position, radius, level: str):
    """Far-field grand mobility M^inf of N spheres, (N k, N k), sphere-major.

    Arguments:
        position: (N, 3) centres.
        radius: scalar or (N,) radii.
        level: "F", "FT" or "FTS".

    Returns:
        Symmetric (N k, N k) array; block (i, j) is :func:`pair_mobility_block` for
        i != j and :func:`self_mobility_block` on the diagonal.
    """
    k = level_size(level)
    position = jnp.asarray(position)
    if position.ndim != 2 or position.shape[-1] != 3:
        raise ValueError(f"position must have shape (N, 3); got {position.shape}")
    n = position.shape[0]
    radius = jnp.broadcast_to(jnp.asarray(radius, position.dtype), (n,))
    same = np.eye(n, dtype=bool)
    a_i, a_j = radius[:, None], radius[None, :]
    # Self pairs get a safe stand-in displacement so that no inf/nan reaches the
    # gradient of the masked branch (the "double where").
    stand_in = position[:, None, :] + jnp.array([2.0, 0.0, 0.0]) * (a_i + a_j)[..., None]
    x_j = jnp.where(same[..., None], stand_in, position[None, :, :])
    pair = pair_mobility_block(position[:, None, :], x_j, a_i, a_j, level)
    own = jnp.broadcast_to(self_mobility_block(radius, level)[:, None], pair.shape)
    blocks = jnp.where(same[..., None, None], own, pair)
    return blocks.transpose(0, 2, 1, 3).reshape(n * k, n * k)
