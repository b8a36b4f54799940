r"""Matrix-free constraint solve: fixed spheres and force-free mobile ones by GMRES.

The resistance problem with fixed spheres (Durlofsky, Brady & Bossis, J. Fluid Mech. 180,
21, 1987; ``_constraint``) is written, as Fast Stokesian Dynamics does (Fiore & Swan,
J. Fluid Mech. 878, 544, 2019, sec. 2-3), as a saddle-point system in which the far-field
mobility M^inf and the lubrication resistance L appear only through products. With
lambda the far-field force moments (F, T, S per sphere: (M^inf)^-1 V = lambda) and V the
generalised velocity (U - U^inf, Omega, -E^inf = 0),

    M^inf lambda = V,       F_total = lambda + L V.

Known: every fixed sphere's V_f (still: -U^inf; or a prescribed motion), every E (zero),
the mobile load F^P. Unknown: lambda (N k), the mobile V_m (n q). Projecting the second
equation on the mobile force-torque rows (P: the mobile FU components of an N k vector)
gives the symmetric, indefinite system

    [  M^inf   -P^T  ] [ lambda ]   [ V^known                 ]
    [  -P      -L_mm ] [ V_m    ] = [ [L V^known]_m - F^P     ],

with V^known the known generalised velocities (V_m = 0 in it) padded to N k components.
The gluing forces follow as F_f = lambda_f + [L V]_f (the fixed-fixed pairs of a still
bed enter only here, once per bed). Its Schur complement in V_m is the mobile block of
the full resistance R_mm = P (M^inf)^-1 P^T + L_mm, so the solution is exactly that of
the direct elimination of ``_constraint``.

Scaling. Every unknown and equation is scaled by the single-sphere mobility D (diagonal:
1/(6 pi a), 1/(8 pi a^3), 3/(20 pi a^3)): lambda = D^-1/2 lambda^, V_m = D^1/2 V^, so
that the scaled system keeps its symmetry and has unit self terms,

    K^ = [ D^-1/2 M^inf D^-1/2    -P^T              ]
         [ -P                     -D^1/2 L_mm D^1/2 ].

Preconditioner (after FSD, sec. 3.3: the far field by its self part, the lubrication
kept): K~ = K^ with D^-1/2 M^inf D^-1/2 replaced by the identity, inverted by its Schur
complement S = I + D^1/2 L~_mm D^1/2 (the lubrication plus the single-sphere drag, the
"near-field plus self" resistance of FSD):

    V^ = S^-1 (-r_2 - P r_1),      lambda^ = r_1 + P^T V^.

``BlockDiagonal`` keeps the sphere-diagonal q x q blocks of L_mm (exact for one mobile
sphere, whose lubrication with the bed is all in its diagonal block); ``PairBlocks`` (the
default) adds each mobile-mobile pair's exact 2q x 2q inverse as an additive Schwarz
correction (about half the GMRES products of block Jacobi on suspensions); ``MobileCholesky``
the whole mobile-mobile block, factored densely (for many mobile spheres close to each
other; O((n q)^3), meant for n q up to about 10^3). FSD uses an incomplete Cholesky
factor of the same matrix for all-mobile suspensions.

Solver: restarted GMRES (``jaxsd._gmres.GMRES``, a ``lineax`` solver that ends a cycle
as soon as the preconditioned residual's 2-norm is below the tolerance; the system is
symmetric but indefinite, so CG does not apply to it), left-preconditioned, on the
system divided by the largest entry of its right-hand side. Converged: the largest
component of the preconditioned residual
K~^-1 (b - K^ x) is below ``tolerance`` (relative to the right-hand side's largest; the
preconditioned residual approximates the error of the scaled unknowns); it is checked
after the solve and reported in the result (``residual``, ``converged``), with the
GMRES restart cycles (``iterations``; at most ``restart`` Krylov products each). An
unconverged solve raises (``throw=True``, default) or says so in the result. Derivatives:
``lineax.linear_solve`` differentiates implicitly (one more solve with the transposed,
here the same symmetric, operator), not through the iterations.

The far field is a callable argument, ``far_field(boundary, position, radius, level)``
returning the product ``x -> M^inf x`` for flat (N k,) vectors in the sphere-major layout
of ``_mobility.grand_mobility``: :func:`dense_far_field` forms the dense matrix (unbounded
or Ewald-summed, the scene's boundary); a matrix-free product plugs in unchanged.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import lineax as lx
import numpy as np
from jaxtyping import Array

from ._compile import jit
from ._constraint import (
    MEMORY_FACTORS,
    AbstractConstraint,
    ConstraintSolution,
    DirectElimination,
    apply_pairs,
    fixed_motion,
    prescribed_load,
    sizes,
)
from ._gmres import GMRES
from ._mobility import self_mobility_block
from ._sparse_lubrication import (
    DEFAULT_CAPACITY,
    SparseLubrication,
    host_neighbours,
    host_pairs,
    jitted_pair_blocks,
    listed_pairs,
    neighbour_candidates,
    pair_blocks,
)

__all__ = [
    "AbstractPreconditioner",
    "BlockDiagonal",
    "IterativeSolution",
    "IterativeSolve",
    "MobileCholesky",
    "PairBlocks",
    "default_constraint",
    "dense_far_field",
    "iterative_solve",
    "matrix_free_far_field",
]

#: Default tolerance of :class:`IterativeSolve`: the largest preconditioned residual
#: component relative to the right-hand side (module docstring).
DEFAULT_TOLERANCE = 1e-8

_UNCONVERGED = (
    "IterativeSolve: GMRES did not reach its tolerance (raise max_steps or restart, or "
    "pass throw=False to get the unconverged answer with converged=False)"
)
_OVERFLOW = (
    "IterativeSolve: a sphere has more neighbours within the lubrication range "
    "than the pair list's capacity; raise IterativeSolve(capacity=...)"
)


def dense_far_field(boundary, position, radius, level: str) -> Callable[[Array], Array]:
    """The product with the dense far-field grand mobility of ``boundary``.

    ``boundary.grand_mobility`` (unbounded: :func:`jaxsd._mobility.grand_mobility`;
    periodic: the Ewald sum of :func:`jaxsd._ewald.periodic_grand_mobility`), formed once
    per call and applied to flat (N k,) vectors. The reference operator of the tests; a
    matrix-free far field has the same signature."""
    matrix = boundary.grand_mobility(position, radius, level)
    return lambda x: matrix @ x


def matrix_free_far_field(boundary, position, radius, level: str) -> Callable[[Array], Array]:
    """The product with the far-field grand mobility of ``boundary`` without forming it:
    the chunked direct sum in unbounded fluid, the spectral Ewald sum in a periodic cell
    (``jaxsd._farfield.farfield_operator``, default tolerance 1e-8; the Ewald truncation
    radius of the scene). Pass it as ``IterativeSolve(far_field=matrix_free_far_field)``
    for beds too large for dense matrices (docs/physics.md, "Large beds")."""
    from ._farfield import farfield_operator

    box = getattr(boundary, "box", None)
    radius_max = getattr(boundary, "radius_max", None)
    operator = farfield_operator(position, radius, box, level, radius_max=radius_max)
    return lambda x: operator(x)


class AbstractPreconditioner(eqx.Module):
    """How the lubrication enters the preconditioner (module docstring).

    ``factor(lubrication, n, q)`` gets the scaled velocity-level :class:`SparseLubrication`
    of the pairs with a mobile sphere (spheres 0 .. n-1 mobile, always first in a pair)
    and returns a function applying S^-1 = (I + L~_mm)^-1 to (n, q) arrays."""

    @abc.abstractmethod
    def factor(self, lubrication: SparseLubrication, n: int, q: int) -> Callable:
        """S^-1 as a function of (n, q) arrays."""


class BlockDiagonal(AbstractPreconditioner):
    """S from the sphere-diagonal q x q lubrication blocks of the mobile spheres plus the
    (scaled) drag: O(n q^3)."""

    def factor(self, lubrication, n, q):
        diagonal = lubrication.diagonal_blocks()[:n] + jnp.eye(q, dtype=lubrication.blocks.dtype)
        inverse = jnp.linalg.inv(diagonal)
        return lambda r: jnp.einsum("nab,nb->na", inverse, r)


class PairBlocks(AbstractPreconditioner):
    """S from the sphere-diagonal blocks (as :class:`BlockDiagonal`) plus, for each pair of
    two mobile spheres, the exact inverse of S restricted to the pair in place of its two
    diagonal blocks' inverses: an additive Schwarz correction over the pairs (Smith,
    Bjorstad & Gropp, Domain Decomposition, 1996, ch. 1; Saad 2003, sec. 14.3),

        S^-1 ~ D^-1 + sum_p R_p^T ([[S_ii, L_ij], [L_ji, S_jj]]^-1 - diag(S_ii^-1, S_jj^-1)) R_p,

    with S_ii = I + L~_ii the diagonal blocks. It keeps what block Jacobi loses: two
    spheres close together moving as one (that mode is nearly free of lubrication, so
    diag(S_ii)^-1 makes it ~0). Symmetric, O(pairs q^3) to build and O(pairs q^2) to
    apply; the same as :class:`BlockDiagonal` for one mobile sphere. Measured on the
    all-mobile suspensions of ``benchmarks/bench_suspension.py`` (GMRES products at
    1e-5): 18 -> 12 at N = 256 (:class:`MobileCholesky`'s dense factor: 12), 24 -> 13 at
    1024; at 1e-8 31 -> 17 at 1024."""

    def factor(self, lubrication, n, q):
        dtype = lubrication.blocks.dtype
        diagonal = lubrication.diagonal_blocks()[:n] + jnp.eye(q, dtype=dtype)
        inverse = jnp.linalg.inv(diagonal)
        i, j, b = lubrication.pair_i, lubrication.pair_j, lubrication.blocks
        both = j < n  # a pair of two mobile spheres (a fixed partner is not an unknown)
        j_safe = jnp.where(both, j, 0)
        pair = jnp.concatenate([
            jnp.concatenate([diagonal[i], b[:, :q, q:]], axis=-1),
            jnp.concatenate([b[:, q:, :q], diagonal[j_safe]], axis=-1),
        ], axis=-2)  # fmt: skip
        pair = jnp.where(both[:, None, None], pair, jnp.eye(2 * q, dtype=dtype))
        zero = jnp.zeros_like(inverse[i])
        separate = jnp.concatenate([
            jnp.concatenate([inverse[i], zero], axis=-1),
            jnp.concatenate([zero, inverse[j_safe]], axis=-1),
        ], axis=-2)  # fmt: skip
        correction = jnp.where(both[:, None, None], jnp.linalg.inv(pair) - separate, 0.0)

        return lambda r: (
            jnp.einsum("nab,nb->na", inverse, r) + apply_pairs(correction, i, j_safe, r)
        )


class MobileCholesky(AbstractPreconditioner):
    """S from the whole mobile-mobile lubrication block plus the drag, by a dense
    Cholesky factor: O((n q)^3), for n q up to about 10^3."""

    def factor(self, lubrication, n, q):
        dense = _mobile_dense(lubrication, n, q) + jnp.eye(n * q, dtype=lubrication.blocks.dtype)
        chol = jsl.cho_factor(0.5 * (dense + dense.T), lower=True)
        return lambda r: jsl.cho_solve(chol, r.reshape(-1)).reshape(n, q)


def _mobile_dense(lubrication: SparseLubrication, n: int, q: int) -> Array:
    """(n q, n q) mobile-mobile part of L; every listed pair has a mobile first sphere."""
    b = lubrication.blocks
    i, j = lubrication.pair_i, lubrication.pair_j
    both = (j < n)[:, None, None]
    j_safe = jnp.where(j < n, j, 0)
    out = jnp.zeros((n, n, q, q), b.dtype)
    out = out.at[i, i].add(b[:, :q, :q])
    out = out.at[j_safe, j_safe].add(jnp.where(both, b[:, q:, q:], 0.0))
    out = out.at[i, j_safe].add(jnp.where(both, b[:, :q, q:], 0.0))
    out = out.at[j_safe, i].add(jnp.where(both, b[:, q:, :q], 0.0))
    return out.transpose(0, 2, 1, 3).reshape(n * q, n * q)


class IterativeSolution(ConstraintSolution):
    """A :class:`jaxsd._constraint.ConstraintSolution` with the solver's report.

    ``iterations``: GMRES restart cycles (at most ``restart`` Krylov products each);
    ``products``: products with the far field, the final residual check included;
    ``residual``: largest component of the preconditioned residual relative to the
    right-hand side (the converged test); ``converged``: it is below the tolerance and
    the pair list held every neighbour; ``overflow``: a moving sphere had more partners
    within range than the capacity; ``state``: the scaled solution (lambda^, V^), the
    ``initial`` of a warm-started next solve."""

    converged: Array
    overflow: Array
    state: tuple
    products: Array


class _System(eqx.Module):
    """One solve's scaled system (:meth:`IterativeSolve.system`)."""

    operator: lx.AbstractLinearOperator
    preconditioner: lx.AbstractLinearOperator
    rhs: tuple
    size: Array
    scale: Array
    lubrication: SparseLubrication
    overflow: Array
    v_known: Array
    lv_known: Array
    forces_static: Array


class IterativeSolve(AbstractConstraint):
    """Matrix-free solve of the fixed-sphere problem by preconditioned GMRES.

    The saddle-point system of Fast Stokesian Dynamics (Fiore & Swan 2019; module
    docstring): the far field only through ``far_field`` products, the lubrication as
    per-pair blocks (``jaxsd._sparse_lubrication``), the static bed's own lubrication
    once per bed (:meth:`prepare`). Same quantities as :class:`DirectElimination`.

    Arguments:
        tolerance: converged when the largest preconditioned residual component is below
            it, relative to the right-hand side (default 1e-8).
        max_steps: GMRES restart cycles allowed (default 50).
        restart: Krylov vectors per cycle (default 30).
        preconditioner: :class:`PairBlocks` (default), :class:`BlockDiagonal` or
            :class:`MobileCholesky`.
        far_field: ``(boundary, position, radius, level) -> (x -> M^inf x)`` (default
            :func:`dense_far_field`).
        capacity: the pair list's room per moving sphere: it holds ``capacity`` times the
            number of moving spheres pairs within the lubrication range, each pair once;
            more is an overflow, reported. Default None: measured from the concrete scene
            by :meth:`for_scene` (``jaxsd.velocities`` and ``jaxsd.simulate`` call it),
            room for twice the pairs at the start, plus 8; 64 per moving sphere where it
            cannot be measured (a traced scene). Every slot costs a pair kernel per
            evaluation: on the 256 all-mobile spheres of the shared benchmark scene (~580
            pairs) 64 slots per sphere took 84 ms of an FTS evaluation's lubrication.
        throw: raise (``eqx.error_if``) on an unconverged solve or an overflow (default);
            False returns the answer flagged (``converged`` False).
    """

    tolerance: float = eqx.field(static=True, default=DEFAULT_TOLERANCE)
    max_steps: int = eqx.field(static=True, default=50)
    restart: int = eqx.field(static=True, default=30)
    preconditioner: AbstractPreconditioner = PairBlocks()
    far_field: Callable = eqx.field(static=True, default=dense_far_field)
    capacity: int | None = eqx.field(static=True, default=None)
    throw: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        if not (isinstance(self.tolerance, (int, float)) and 0.0 < self.tolerance < 1.0):
            raise ValueError(f"IterativeSolve tolerance must lie in (0, 1); got {self.tolerance!r}")
        for name in ("max_steps", "restart", "capacity"):
            value = getattr(self, name)
            if name == "capacity" and value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"IterativeSolve {name} must be a positive int; got {value!r}")
        if not isinstance(self.preconditioner, AbstractPreconditioner):
            raise TypeError("IterativeSolve preconditioner must be PairBlocks(), "
                            "BlockDiagonal() or MobileCholesky(); got "
                            f"{self.preconditioner!r}")  # fmt: skip

    @property
    def _capacity(self) -> int:
        return DEFAULT_CAPACITY if self.capacity is None else self.capacity

    def for_scene(self, scene, model):
        """The pair list's room measured from the concrete scene (``capacity=None``; see
        the class docstring); itself otherwise."""
        from ._scene import _is_concrete

        if self.capacity is not None or not model.lubrication:
            return self
        if not _is_concrete(scene.mobile, scene.fixed, scene.radius):
            return self
        moving = scene.n_mobile + np.asarray(scene.moving_fixed, dtype=np.int64)
        rows = np.concatenate([np.arange(scene.n_mobile), moving]).astype(np.int64)
        if rows.size == 0:
            return self
        position = np.concatenate([np.asarray(scene.mobile), np.asarray(scene.fixed)])
        pairs = listed_pairs(position, np.asarray(scene.radius), rows,
                             model.lubrication_range, scene.box)  # fmt: skip
        room = -(-(2 * pairs + 8) // rows.size)  # ceil
        return dataclasses.replace(self, capacity=int(room))

    @property
    def warm_start(self) -> bool:
        # False: ``simulate`` then keeps no gluing guess for it. The guess it would pass
        # (the last step's mean gluing force) is carried as the time integral of every
        # bed sphere's gluing force in the ODE state, and diffrax allocates the step
        # history and dense output of that state for all max_steps steps up front: 16 x
        # q N_fixed x (max_steps + 1) doubles, 29 GiB at N = 10^4 (FT, max_steps 4096;
        # ``jaxsd._dynamics.run_memory``), O(N) but with a constant of ~3 MB per bed
        # sphere. And a solve started from that guess took as many GMRES cycles as a
        # cold one (a 100-sphere packing's centres, unbounded, FT and FTS, tolerance 1e-4
        # and 1e-8, moves of 1e-3 to 0.1; benchmarks/README.md, "Scaling to large beds").
        # ``solve`` still takes ``guess`` and ``initial``.
        return False

    def converged(self, solution):
        return solution.converged

    @property
    def reports_convergence(self) -> bool:
        return True

    def memory_estimate(self, scene, model, batch: int = 1) -> int | None:
        """The dense far field's matrix (MEMORY_FACTORS); None for a matrix-free one."""
        if self.far_field is not dense_far_field or not model.interactions:
            return None
        k, _ = sizes(model)
        size = (scene.n_mobile + scene.n_fixed) * k
        return 8 * int(batch * MEMORY_FACTORS["iterative_dense"] * size * size)

    def prepare(self, scene, model):
        """The still bed's own lubrication forces ``[L_ss V_s]`` (for the gluing forces),
        pairs by ``cKDTree`` (directly for a concrete bed, through a callback when traced:
        O(m) memory either way)."""
        _, q = sizes(model)
        m = scene.n_fixed
        forces = jnp.zeros((m, q))
        static = np.asarray(scene.static_fixed, dtype=np.int64)
        if not model.lubrication or len(static) < 2:
            return dict(forces_static=forces)
        x_s, a_s = scene.fixed[static], scene.fixed_radius[static]
        v_s = fixed_motion(scene, 0.0, q)[static]
        if _concrete(x_s, a_s):
            pairs = host_pairs(x_s, a_s, model.lubrication_range, scene.box)
            pi, pj = jnp.asarray(pairs[:, 0]), jnp.asarray(pairs[:, 1])
            blocks = jitted_pair_blocks(x_s, a_s, pi, pj, model, scene.boundary,
                                      scene.uniform_radius, True)  # fmt: skip
        else:  # traced (e.g. under jaxsd.velocities' jit): the same search, by callback
            count = len(static)
            partners, overflow = host_neighbours(x_s, a_s, model.lubrication_range,
                                                 scene.box, max(DEFAULT_CAPACITY,
                                                 self._capacity))  # fmt: skip
            own = np.repeat(np.arange(count), partners.shape[1])
            partners = partners.reshape(-1)
            valid = partners > jnp.asarray(own)  # each pair once; padding (count) excluded
            valid = valid & (partners < count)
            pi, pj = own, jnp.where(valid, partners, jnp.asarray(own))
            blocks = pair_blocks(x_s, a_s, pi, pj, model, boundary=scene.boundary,
                                 uniform=scene.uniform_radius, velocity_only=True)  # fmt: skip
            blocks = jnp.where(valid[:, None, None], blocks, 0.0)
            blocks = eqx.error_if(blocks, overflow, _OVERFLOW)
        lub = SparseLubrication(jnp.asarray(pi), jnp.asarray(pj), blocks, len(static))
        return dict(forces_static=forces.at[static].set(lub(v_s)))

    def system(self, cache, scene, mobile, t, model) -> _System:
        """The scaled saddle-point system of one solve (module docstring): its operator
        K^, the preconditioner K~^-1 (``lineax`` operators on (lambda^, V^)) and the
        right-hand side, with what :meth:`solve` needs to undo the scaling."""
        if cache is None:
            cache = self.prepare(scene, model)
        k, q = sizes(model)
        n, m = scene.n_mobile, scene.n_fixed
        count = n + m
        position = jnp.concatenate([mobile, scene.fixed_position(t)])
        radius = scene.radius
        v_known = jnp.concatenate([jnp.zeros((n, q)), fixed_motion(scene, t, q)])
        scale = jnp.sqrt(jnp.diagonal(self_mobility_block(radius, model.level), axis1=1, axis2=2))
        scale_u = scale[:n, :q]
        if model.interactions:
            far = self.far_field(scene.boundary, position, radius, model.level)
        else:
            self_diag = (scale * scale).reshape(-1)
            far = lambda x: self_diag * x  # noqa: E731

        lub, overflow = self._moving_pairs(scene, position, radius, model)

        def pad(v):  # (count, q) -> (count, k)
            return jnp.pad(v, ((0, 0), (0, k - q)))

        def mobile_velocity(u_hat):  # scaled (n, q) -> V (count, q)
            return jnp.zeros((count, q), u_hat.dtype).at[:n].set(scale_u * u_hat)

        def operator(x):
            lam_hat, u_hat = x
            first = far((lam_hat / scale).reshape(-1)).reshape(count, k) / scale
            first = first.at[:n, :q].add(-u_hat)
            second = -lam_hat[:n, :q] - scale_u * lub(mobile_velocity(u_hat))[:n]
            return first, second

        lv_known = lub(v_known)
        b = (pad(v_known) / scale, scale_u * (lv_known[:n] - prescribed_load(scene, q)))
        size = jnp.maximum(jnp.max(jnp.abs(b[0])), jnp.max(jnp.abs(b[1]), initial=0.0))
        size = jnp.where(size > 0, size, 1.0)
        b = (b[0] / size, b[1] / size)

        scaled_lub = SparseLubrication(
            lub.pair_i, lub.pair_j, _scale_blocks(lub.blocks, scale[:, :q], lub), count
        )
        s_inverse = self.preconditioner.factor(jax.lax.stop_gradient(scaled_lub), n, q)

        def preconditioner(r):
            r_1, r_2 = r
            u_hat = s_inverse(-r_2 - r_1[:n, :q])
            return r_1.at[:n, :q].add(u_hat), u_hat

        structure = jax.eval_shape(lambda: b)
        return _System(
            operator=lx.FunctionLinearOperator(operator, structure, tags=lx.symmetric_tag),
            preconditioner=lx.FunctionLinearOperator(preconditioner, structure,
                                                     tags=lx.symmetric_tag),
            rhs=b, size=size, scale=scale, lubrication=lub, overflow=overflow,
            v_known=v_known, lv_known=lv_known, forces_static=cache["forces_static"],
        )  # fmt: skip

    def solve(self, cache, scene, mobile, t, model, guess=None, initial=None) -> IterativeSolution:
        """The solution at mobile centres ``mobile`` and time ``t``; ``guess``: gluing
        forces (n_fixed, q) to start from, or ``initial``: a previous ``state``."""
        k, q = sizes(model)
        n = scene.n_mobile
        count = n + scene.n_fixed
        system = self.system(cache, scene, mobile, t, model)
        b, size, scale, lub = system.rhs, system.size, system.scale, system.lubrication
        scale_u = scale[:n, :q]
        if initial is not None:
            y0 = (initial[0] / size, initial[1] / size)
        elif guess is not None:
            lam = (
                jnp.zeros((count, k))
                .at[n:, :q]
                .set(guess - system.lv_known[n:] - system.forces_static)
            )
            y0 = (lam * scale / size, jnp.zeros((n, q)))
        else:
            y0 = jax.tree_util.tree_map(jnp.zeros_like, b)
        y0 = jax.lax.stop_gradient(y0)

        solver = GMRES(tolerance=self.tolerance, restart=self.restart, max_cycles=self.max_steps)
        options = dict(preconditioner=system.preconditioner, y0=y0)
        sol = lx.linear_solve(system.operator, b, solver, options=options, throw=False)
        x = sol.value
        # The converged test, on the largest component (GMRES stops on the 2-norm, which
        # bounds it).
        r = jax.tree_util.tree_map(jnp.subtract, b, system.operator.mv(x))
        pr = system.preconditioner.mv(jax.lax.stop_gradient(r))
        residual = jnp.maximum(jnp.max(jnp.abs(pr[0])), jnp.max(jnp.abs(pr[1]), initial=0.0))
        overflow = system.overflow
        converged = (residual <= self.tolerance) & jnp.logical_not(overflow)

        lam = x[0] * size / scale
        u = scale_u * x[1] * size
        v_all = system.v_known.at[:n].set(u)
        gluing = lam[n:, :q] + lub(v_all)[n:] + system.forces_static
        if self.throw:
            u = eqx.error_if(u, overflow, _OVERFLOW)
            u = eqx.error_if(u, residual > self.tolerance, _UNCONVERGED)
        state = jax.lax.stop_gradient((x[0] * size, x[1] * size))
        return IterativeSolution(
            motion=u, gluing=gluing, iterations=sol.stats["num_steps"],
            residual=residual, converged=converged, overflow=overflow, state=state,
            products=sol.stats["products"] + 1,
        )  # fmt: skip

    def _moving_pairs(self, scene, position, radius, model):
        """Velocity-level :class:`SparseLubrication` of every pair with a moving sphere
        (mobile, or fixed with a prescribed motion), moving sphere first; overflow flag."""
        _, q = sizes(model)
        n = scene.n_mobile
        count = position.shape[0]
        rows = np.concatenate([np.arange(n), n + np.asarray(scene.moving_fixed, dtype=np.int64)])
        rows = rows.astype(np.int64)
        if not model.lubrication or count < 2 or rows.size == 0:
            empty = jnp.zeros((0,), jnp.int32)
            return SparseLubrication(empty, empty, jnp.zeros((0, 2 * q, 2 * q)), count), False
        rank = np.full(count, count, dtype=np.int64)
        rank[rows] = np.arange(rows.size)
        # A pair of two moving spheres is listed once, from the one listed first.
        pi, pj, valid, overflow = neighbour_candidates(
            position, radius, rows, rank, model.lubrication_range,
            separation=scene.separation, total=self._capacity * rows.size,
        )  # fmt: skip
        blocks = pair_blocks(position, radius, pi, pj, model, boundary=scene.boundary,
                             uniform=scene.uniform_radius, velocity_only=True)  # fmt: skip
        blocks = jnp.where(valid[:, None, None], blocks, 0.0)
        return SparseLubrication(jnp.asarray(pi), pj, blocks, count), overflow


def _scale_blocks(blocks, scale, lub):
    """D^1/2 B D^1/2 for each pair block (scale: (N, q) square roots of the mobility)."""
    s = jnp.concatenate([scale[lub.pair_i], scale[lub.pair_j]], axis=1)
    return s[:, :, None] * blocks * s[:, None, :]


def _concrete(*values) -> bool:
    return not any(isinstance(v, jax.core.Tracer) for v in values)


@jit(what="the iterative constraint solve")
def _iterative_solve(solver, cache, scene, model, t, initial):
    return solver.solve(cache, scene, scene.mobile, t, model, initial=initial)


def iterative_solve(scene, *, model=None, solver: IterativeSolve | None = None, t=0.0,
                    initial=None, cache=None) -> IterativeSolution:  # fmt: skip
    """Solve the fixed-sphere problem of ``scene`` matrix-free (:class:`IterativeSolve`).

    Arguments:
        scene: a :class:`jaxsd.Scene`.
        model: the model (default ``StokesianDynamics()``: FTS + lubrication).
        solver: an :class:`IterativeSolve` (default ``IterativeSolve()``).
        t: time (for prescribed bed motion).
        initial: the ``state`` of a previous solution, to warm-start from.
        cache: ``solver.prepare(scene, model)`` to reuse (default: prepared here).

    Returns:
        :class:`IterativeSolution`: ``motion`` (n, q) velocities relative to the flow,
        ``gluing`` (m, q), ``iterations``, ``residual``, ``converged``, ``state``.
    """
    from ._models import StokesianDynamics

    model = StokesianDynamics() if model is None else model
    solver = IterativeSolve() if solver is None else solver
    if cache is None:
        cache = solver.prepare(scene, model)
    return _iterative_solve(solver, cache, scene, model, jnp.asarray(t, dtype=float), initial)


#: Mobile spheres from which ``constraint=None`` means the matrix-free solve in an
#: unbounded scene (:func:`default_constraint`). Measured per evaluation on all-mobile
#: scenes (FTS + lubrication, phi = 0.1; benchmarks/README.md, "All spheres mobile"):
#: direct elimination 2.1, 4.6, 9.4, 64.7, 87.9 ms against this solve's 2.0, 1.8, 5.6,
#: 5.5, 10.2 ms at 16, 24, 32, 48, 64 spheres; its first call compiles ~4 s longer,
#: which 48 spheres repay in ~70 evaluations (a trajectory's first dozen steps).
MATRIX_FREE_FROM = 48

_DIRECT = DirectElimination()
_MATRIX_FREE = IterativeSolve(far_field=matrix_free_far_field)


def default_constraint(scene, model=None) -> AbstractConstraint:
    """The constraint strategy of ``constraint=None`` in :func:`jaxsd.velocities` and
    :func:`jaxsd.simulate`: :class:`DirectElimination` (exact), or, for
    :data:`MATRIX_FREE_FROM` or more mobile spheres in an unbounded scene with
    hydrodynamic interactions, ``IterativeSolve(far_field=matrix_free_far_field)`` (GMRES
    to 1e-8, chunked direct far field: O(N^2) work, O(N) memory; 21x faster than the direct
    elimination at 256 all-mobile spheres). Periodic scenes keep the direct elimination:
    their matrix-free far field (spectral Ewald) costs 0.5-5 s a product at these sizes."""
    if scene.n_mobile < MATRIX_FREE_FROM or scene.box is not None:
        return _DIRECT
    if model is not None and not model.interactions:
        return _DIRECT
    return _MATRIX_FREE
