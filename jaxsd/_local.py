r"""One mobile sphere in a large still bed: the bed solved once, the disturbance locally.

The direct elimination of ``_constraint.DirectElimination`` (Durlofsky, Brady & Bossis,
J. Fluid Mech. 180, 21, 1987; fixed spheres by block inversion) writes the far-field force
moments of the still bed s and the moving sphere d as

    y_s = M_ss^-1 V_s,     r_d = M_ds y_s,     S = M_dd - M_ds M_ss^-1 M_sd,
    lambda_d = S^-1 (V_d - r_d),     lambda_s = y_s - M_ss^-1 M_sd lambda_d,

with V the generalised velocities relative to the flow. ``y_s`` is the still bed's force
distribution without the mobile sphere and ``r_d`` the velocity (and rotation, strain)
that distribution induces where the mobile sphere is: the flow through the bed, seen by
the sphere. Both depend on the mobile position only through r_d's receiver, so
:meth:`LocalSolve.prepare` computes ``y_s`` once per bed, matrix-free (conjugate gradients
on the scaled far-field mobility, SPD; products by ``_farfield.farfield_operator``), and
each evaluation reads ``r_d`` at the sphere: in a periodic cell from the spectral Ewald
field of ``y_s`` on its grid (kept from the preparation; read with the sphere's own Gaussian
kernel, Lindbo & Tornberg, J. Comput. Phys. 229, 8994, 2010) plus the real-space pairs
within the Ewald cutoff; in unbounded fluid by the direct sum over the bed.

What the mobile sphere adds is a disturbance: the Schur complement S, the resistance of
the bed to the sphere's motion relative to that flow, and the change M_ss^-1 M_sd lambda_d
of the bed's forces. In a porous bed a point force is screened: the fixed spheres
absorb it within a few screening lengths (Brinkman's medium; for a bed of spheres the
screening length is ~ a / sqrt(phi) and smaller, Howells, J. Fluid Mech. 64, 449, 1974;
Durlofsky & Brady, Phys. Fluids 30, 3329, 1987). So S is computed with the ``neighbours``
bed spheres nearest to the mobile sphere in place of the whole bed,

    S ~ M_dd - M_dc M_cc^-1 M_cd      (c: the K nearest bed spheres),

which is exact when c holds the whole bed and converges with K as the screening decays
(the error against K is measured, benchmarks/README.md "One sphere in a large bed"). The
cluster's mobilities are the unbounded RPY tensors of the images nearest the sphere; in a
periodic cell every pair block (and the self block) gets the images' correction at zero
separation, the periodic one-sphere mobility minus the unbounded one (the leading term
of the lattice sum for a cluster small against the box: Hasimoto, J. Fluid Mech. 5, 317,
1959, the -2.837 a / L of a cubic cell), so that a cluster holding the whole bed of a
small cell is exact to O(r^2 / L^2) of that correction, not exact. Lubrication acts
between the mobile sphere and the cluster's spheres within the range (the cluster must
hold them all: checked, ``overflow``).

Cost per evaluation: a distance to every bed sphere and a top-K selection (O(N)), the
cluster's (K k)^3 / 3 Cholesky factor, K pair kernels, and the spectral read (P^3 nodes
and the real-space pairs): independent of the bed size but for the O(N) selection. The
preparation costs one matrix-free solve of the bed (tens to hundreds of far-field
products) and its field on the grid. Only for one mobile sphere in a still bed
(``IterativeSolve`` for several, or for a bed with a prescribed motion).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import lineax as lx
import numpy as np
from jaxtyping import Array

from ._boundary import Unbounded
from ._constraint import (
    AbstractConstraint,
    ConstraintSolution,
    fixed_motion,
    prescribed_load,
    sizes,
)
from ._mobility import grand_mobility, self_mobility_block

__all__ = ["LocalSolution", "LocalSolve"]

#: Default number of bed spheres in the mobile sphere's cluster (benchmarks/README.md,
#: "One sphere in a large bed": the error against K).
DEFAULT_NEIGHBOURS = 64

_UNCONVERGED = (
    "LocalSolve: the still bed's conjugate-gradient solve did not reach its tolerance "
    "(raise max_steps, or pass throw=False to get the answer with converged=False)"
)
_OVERFLOW = (
    "LocalSolve: a bed sphere within the lubrication range of the mobile sphere is not "
    "in its cluster; raise LocalSolve(neighbours=...)"
)


class LocalSolution(ConstraintSolution):
    """A :class:`jaxsd._constraint.ConstraintSolution` with the local solve's report.

    ``iterations`` and ``residual``: the conjugate-gradient steps and relative residual
    of the still bed's solve (once per bed); ``converged``: that solve reached its
    tolerance and the cluster held every lubrication partner; ``overflow``: it did not
    hold them all; ``cluster``: (K,) indices of the cluster's bed spheres."""

    converged: Array
    overflow: Array
    cluster: Array


class LocalSolve(AbstractConstraint):
    """One mobile sphere in a large still bed: the bed once, the disturbance locally.

    The still bed's far-field forces are solved once per bed, matrix-free; each
    evaluation reads the flow they make at the mobile sphere and solves the sphere's
    disturbance among its ``neighbours`` nearest bed spheres (module docstring; the
    screening of a porous bed makes the error fall quickly with ``neighbours``, measured
    in benchmarks/README.md). Cost per evaluation independent of the bed size but for an
    O(N) nearest-neighbour selection; the same quantities as :class:`DirectElimination`
    (gluing forces: the still bed's plus the cluster's change).

    Arguments:
        neighbours: bed spheres in the cluster (default 64; all of a smaller bed).
        tolerance: of the still bed's solve (relative residual of the scaled conjugate
            gradients) and of its periodic far-field products (spectral Ewald), default
            1e-8.
        max_steps: conjugate-gradient steps allowed (default 1000).
        throw: raise (``eqx.error_if``) on an unconverged bed solve or a lubrication
            partner outside the cluster (default); False returns the answer flagged.
    """

    neighbours: int = eqx.field(static=True, default=DEFAULT_NEIGHBOURS)
    tolerance: float = eqx.field(static=True, default=1e-8)
    max_steps: int = eqx.field(static=True, default=1000)
    throw: bool = eqx.field(static=True, default=True)
    ewald_cluster: bool = eqx.field(static=True, default=False)

    def __check_init__(self):
        for name in ("neighbours", "max_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"LocalSolve {name} must be a positive int; got {value!r}")
        if not (isinstance(self.tolerance, (int, float)) and 1e-12 <= self.tolerance < 1.0):
            raise ValueError(f"LocalSolve tolerance must lie in [1e-12, 1); got {self.tolerance!r}")

    def converged(self, solution):
        return solution.converged

    @property
    def reports_convergence(self) -> bool:
        return True

    def _check(self, scene):
        if scene.n_mobile != 1:
            raise ValueError(
                f"LocalSolve is for one mobile sphere; the scene has {scene.n_mobile} "
                "(use IterativeSolve(far_field=jaxsd.matrix_free_far_field) for several)"
            )
        if len(scene.moving_fixed):
            raise ValueError("LocalSolve needs a still bed; this one has prescribed motions "
                             "(use DirectElimination or IterativeSolve)")  # fmt: skip
        if scene.n_fixed == 0:
            raise ValueError("LocalSolve needs a bed (the scene has no fixed spheres)")

    def prepare(self, scene, model):
        """The still bed's far-field forces y_s = M_ss^-1 V_s (conjugate gradients), its
        own lubrication forces, and in a periodic cell the spectral Ewald field of y_s on
        the grid."""
        from ._iterative import IterativeSolve

        self._check(scene)
        k, q = sizes(model)
        m = scene.n_fixed
        x_s, a_s = scene.fixed, scene.fixed_radius
        v_s = jnp.pad(fixed_motion(scene, 0.0, q), ((0, 0), (0, k - q)))
        scale = jnp.sqrt(jnp.diagonal(self_mobility_block(a_s, model.level), axis1=1, axis2=2))
        forces = IterativeSolve().prepare(scene, model)["forces_static"]
        out = dict(forces_static=forces)
        if not model.interactions:
            out.update(y=v_s / (scale * scale), iterations=jnp.asarray(0),
                       residual=jnp.asarray(0.0))  # fmt: skip
            return out
        operator, params = _bed_operator(scene, model, self.tolerance)

        def scaled(z):
            return operator((z / scale).reshape(-1)).reshape(m, k) / scale

        # lineax scales its tolerance per component (atol + rtol |b_i|): with the zero
        # components of b (the flow's other axes) only an absolute tolerance on a
        # normalised right-hand side stops it (as in ``_iterative``).
        rhs = v_s / scale
        size = jnp.max(jnp.abs(rhs))
        size = jnp.where(size > 0, size, 1.0)
        structure = jax.eval_shape(lambda: rhs)
        op = lx.FunctionLinearOperator(
            scaled, structure, tags=(lx.symmetric_tag, lx.positive_semidefinite_tag)
        )
        solver = lx.CG(rtol=0.0, atol=self.tolerance, max_steps=self.max_steps)
        sol = lx.linear_solve(op, rhs / size, solver, throw=False)
        z = sol.value * size
        residual = jnp.max(jnp.abs(rhs - scaled(z))) / size
        residual = jax.lax.stop_gradient(residual)
        y = z / scale
        out.update(y=y, iterations=sol.stats["num_steps"], residual=residual)
        if params is not None:
            from ._spectral_ewald import _wave_field

            out["field"] = _wave_field(x_s, a_s, y, params, scene.box, model.level)
        return out

    def solve(self, cache, scene, mobile, t, model, guess=None) -> LocalSolution:
        """The mobile sphere's velocity at centre ``mobile`` (1, 3) and the gluing forces."""
        self._check(scene)
        if cache is None:
            cache = self.prepare(scene, model)
        k, q = sizes(model)
        m = scene.n_fixed
        x_m, a_m = mobile[0], scene.mobile_radius[0]
        x_s, a_s = scene.fixed, scene.fixed_radius
        v_fixed = fixed_motion(scene, t, q)
        y = cache["y"]

        # The cluster: the K bed spheres nearest the mobile sphere (nearest images).
        delta = scene.separation(x_s - x_m)
        r2 = jnp.sum(delta * delta, axis=-1)
        count = min(self.neighbours, m)
        if count < m:
            _, cluster = jax.lax.top_k(-jax.lax.stop_gradient(r2), count)
        else:
            cluster = jnp.arange(m)
        rel, a_c, v_c = delta[cluster], a_s[cluster], v_fixed[cluster]

        # Lubrication between the mobile sphere and the cluster; every partner inside it.
        position = jnp.concatenate([jnp.zeros((1, 3), rel.dtype), rel])
        radius = jnp.concatenate([a_m[None], a_c])
        reach = 0.5 * model.lubrication_range * (a_m + a_s)
        within = r2 < reach * reach
        blocks, inside = _lubrication(position, radius, model, scene.uniform_radius)
        overflow = jnp.sum(within) > jnp.sum(inside)

        if model.interactions:
            if self.ewald_cluster:
                mob = scene.boundary.grand_mobility(position, radius, model.level)
            else:
                mob = grand_mobility(position, radius, model.level)
            m_dd, m_dc, m_cc = mob[:k, :k], mob[:k, k:], mob[k:, k:]
            chol = jsl.cho_factor(0.5 * (m_cc + m_cc.T), lower=True)
            z = jsl.cho_solve(chol, m_dc.T)  # M_cc^-1 M_cd, (K k, k)
            schur = m_dd - m_dc @ z
            g = jnp.linalg.inv(0.5 * (schur + schur.T))
            r_d = _background(scene, cache, x_m, a_m, model, self.tolerance)
        else:
            z = jnp.zeros((count * k, k))
            g = jnp.diag(1.0 / jnp.diagonal(self_mobility_block(a_m[None], model.level)[0]))
            r_d = jnp.zeros(k)

        l_mm = jnp.sum(blocks[:, :q, :q], axis=0)
        l_mb_v = jnp.einsum("pab,pb->a", blocks[:, :q, q:], v_c)
        matrix = g[:q, :q] + l_mm
        rhs = prescribed_load(scene, q)[0] + g[:q] @ r_d - l_mb_v
        u = jnp.linalg.solve(matrix, rhs)

        f_d = g @ (jnp.pad(u, (0, k - q)) - r_d)
        change = (-(z @ f_d)).reshape(count, k)[:, :q]
        lub_c = jnp.einsum("pab,b->pa", blocks[:, q:, :q], u)
        lub_c = lub_c + jnp.einsum("pab,pb->pa", blocks[:, q:, q:], v_c)
        gluing = y[:, :q] + cache["forces_static"]
        gluing = gluing.at[cluster].add(change + lub_c)

        converged = (cache["residual"] <= self.tolerance) & jnp.logical_not(overflow)
        if self.throw:
            u = eqx.error_if(u, overflow, _OVERFLOW)
            u = eqx.error_if(u, cache["residual"] > self.tolerance, _UNCONVERGED)
        return LocalSolution(
            motion=u[None], gluing=gluing, iterations=cache["iterations"],
            residual=cache["residual"], converged=converged, overflow=overflow,
            cluster=cluster,
        )  # fmt: skip


def _bed_parameters(scene, model, tolerance):
    """Spectral Ewald parameters of the still bed (None in unbounded fluid), those of
    ``_farfield.farfield_operator`` at the tolerance clipped to [1e-10, 1e-3]."""
    from ._spectral_ewald import spectral_ewald_parameters

    if isinstance(scene.boundary, Unbounded):
        return None
    box, a_max = scene.box, float(scene.boundary.radius_max)
    tol = min(max(tolerance, 1e-10), 1e-3)
    params = spectral_ewald_parameters(box, model.level, radius=a_max, count=scene.n_fixed,
                                       tolerance=tol)  # fmt: skip
    return params


def _bed_operator(scene, model, tolerance):
    """The still bed's far-field operator (``_farfield.farfield_operator``) and its
    spectral Ewald parameters (None in unbounded fluid)."""
    from ._farfield import farfield_operator

    x_s, a_s = scene.fixed, scene.fixed_radius
    params = _bed_parameters(scene, model, tolerance)
    if params is None:
        return farfield_operator(x_s, a_s, None, model.level), None
    operator = farfield_operator(
        x_s, a_s, scene.box, model.level, tolerance=params.tolerance,
        radius_max=float(scene.boundary.radius_max), real_cutoff=params.real_cutoff,
    )  # fmt: skip
    return operator, params


def _background(scene, cache, x_m, a_m, model, tolerance):
    """r_d = M_ds y_s: the still bed's far-field velocity (rotation, strain) at the mobile
    sphere, with its Faxen factors (k,)."""
    k, _ = sizes(model)
    x_s, a_s, y = scene.fixed, scene.fixed_radius, cache["y"]
    if "field" not in cache:
        return scene.boundary.cross_mobility(x_m[None], a_m[None], x_s, a_s, model.level) @ (
            y.reshape(-1)
        )
    from ._spectral_ewald import _interpolate, _real_rows

    params = _bed_parameters(scene, model, tolerance)
    box = scene.box
    wave = _interpolate(x_m[None], a_m[None], cache["field"], params, box, model.level)[0]
    # Real space: the bed spheres (their images within the cutoff) around the sphere.
    rho = -scene.separation(x_s - x_m)  # x_m - x_j, nearest image
    if params.real_cutoff > 0.5 * min(box) * (1.0 - 1e-12):
        shifts = np.array(list(np.ndindex(3, 3, 3)), dtype=float) - 1.0
        rho = (rho[None] - jnp.asarray(shifts * np.asarray(box))[:, None]).reshape(-1, 3)
        index = jnp.tile(jnp.arange(scene.n_fixed), len(shifts))
    else:
        index = jnp.arange(scene.n_fixed)
    real = _real_rows(
        a_m[None], rho[None], jnp.ones((1, rho.shape[0]), bool), a_s[index][None],
        y[index][None], params, model.level, True,
    )[0]  # fmt: skip
    return wave + real


def _lubrication(position, radius, model, uniform):
    """(K, 2q, 2q) force-velocity lubrication blocks of the pairs (sphere 0, j) for
    j = 1..K (relative positions, no images), zero beyond the range; and the in-range
    mask (K,)."""
    from ._sparse_lubrication import pair_blocks

    _, q = sizes(model)
    count = position.shape[0] - 1
    if not model.lubrication or count == 0:
        return jnp.zeros((count, 2 * q, 2 * q)), jnp.zeros((count,), bool)
    pi = np.zeros(count, dtype=np.int64)
    pj = np.arange(1, count + 1)
    r = jnp.sqrt(jnp.sum(position[1:] ** 2, axis=-1))
    inside = 2.0 * r / (radius[0] + radius[1:]) < model.lubrication_range
    blocks = pair_blocks(position, radius, pi, pj, model, uniform=uniform, velocity_only=True)
    return jnp.where(inside[:, None, None], blocks, 0.0), inside
