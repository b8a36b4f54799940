r"""Restarted GMRES that stops at its tolerance, as a ``lineax`` solver.

Left-preconditioned GMRES(m) (Saad, *Iterative Methods for Sparse Linear Systems*, 2nd
ed., SIAM 2003: Algorithm 6.9 with the Givens rotations of sec. 6.5.3, preconditioned as
in Algorithm 9.4): each cycle builds an orthonormal basis of the Krylov space of
K~^-1 K from the preconditioned residual (classical Gram-Schmidt, applied twice), and the
Givens-rotated Hessenberg matrix gives the 2-norm of the preconditioned residual after
every step at no cost. The cycle ends as soon as that norm is below ``tolerance`` (or
after ``restart`` steps), not at the end of a full cycle.

Why not ``lineax.GMRES``: its stopping test also asks the last cycle's update of the
solution to be below the tolerance, so a solve runs at least one whole cycle past the
one that converged, and every cycle runs all ``restart`` steps. On the 256 all-mobile
spheres of the shared benchmark scene (FTS + lubrication, tolerance 1e-6, restart 10)
that was 35 products where ~20 reach the tolerance (benchmarks/README.md, "All spheres
mobile").

The tolerance is on the 2-norm of the preconditioned residual, which bounds its largest
component: a solve stopped here passes :class:`jaxsd.IterativeSolve`'s own test (the
largest component) with the same number. Derivatives: through ``lineax.linear_solve``,
implicitly (the transposed system is solved with this solver again).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import lineax as lx
from jax.flatten_util import ravel_pytree

__all__ = ["GMRES"]


class GMRES(lx.AbstractLinearSolver):
    """Restarted, left-preconditioned GMRES that stops at ``tolerance`` (module docstring).

    Arguments:
        tolerance: stop when the 2-norm of the preconditioned residual is below it.
        restart: Krylov steps per cycle.
        max_cycles: cycles allowed; the result is ``max_steps_reached`` past them.

    Options of ``lineax.linear_solve``: ``preconditioner`` (a linear operator applied to
    residuals) and ``y0`` (the starting point). Stats: ``num_steps`` (cycles that took a
    Krylov step: 0 when ``y0`` already meets the tolerance) and ``products`` (products with
    the operator, the residual at every cycle's start included).
    """

    tolerance: float = eqx.field(static=True)
    restart: int = eqx.field(static=True, default=30)
    max_cycles: int = eqx.field(static=True, default=50)

    def init(self, operator, options):
        del options
        return operator

    def compute(self, state, vector, options: dict[str, Any]):
        operator = state
        flat_b, unravel = ravel_pytree(vector)
        dtype = flat_b.dtype
        size = flat_b.size
        preconditioner = options.get("preconditioner")
        y0 = options.get("y0")
        y = jnp.zeros_like(flat_b) if y0 is None else ravel_pytree(y0)[0].astype(dtype)

        def product(v):
            out = operator.mv(unravel(v))
            if preconditioner is not None:
                out = preconditioner.mv(out)
            return ravel_pytree(out)[0].astype(dtype)

        def residual(y):
            r = flat_b - ravel_pytree(operator.mv(unravel(y)))[0].astype(dtype)
            if preconditioner is not None:
                r = ravel_pytree(preconditioner.mv(unravel(r)))[0].astype(dtype)
            return r

        m = max(1, min(self.restart, size))
        tolerance = jnp.asarray(self.tolerance, dtype)

        def cycle(y):
            r = residual(y)
            beta = jnp.sqrt(jnp.sum(r * r))
            basis = jnp.zeros((m + 1, size), dtype)
            basis = basis.at[0].set(r / jnp.where(beta > 0, beta, 1.0))
            carry = (0, basis, jnp.zeros((m + 1, m), dtype), jnp.zeros(m, dtype),
                     jnp.zeros(m, dtype), jnp.zeros(m + 1, dtype).at[0].set(beta))  # fmt: skip

            def going(carry):
                j, *_, g = carry
                return (j < m) & (jnp.abs(g[j]) > tolerance)

            def step(carry):
                j, basis, hessenberg, cos, sin, g = carry
                w = product(basis[j])
                h = basis @ w  # rows beyond j are zero
                w = w - h @ basis
                again = basis @ w  # the second pass of Gram-Schmidt
                w = w - again @ basis
                h = h + again
                norm = jnp.sqrt(jnp.sum(w * w))
                basis = basis.at[j + 1].set(w / jnp.where(norm > 0, norm, 1.0))
                column = h.at[j + 1].set(norm)

                def rotate(i, column):  # the earlier rotations, in order
                    a, b = column[i], column[i + 1]
                    return (
                        column.at[i]
                        .set(cos[i] * a + sin[i] * b)
                        .at[i + 1]
                        .set(cos[i] * b - sin[i] * a)
                    )

                column = jax.lax.fori_loop(0, j, rotate, column)
                a, b = column[j], column[j + 1]
                radius = jnp.sqrt(a * a + b * b)
                c = jnp.where(radius > 0, a / jnp.where(radius > 0, radius, 1.0), 1.0)
                s = jnp.where(radius > 0, b / jnp.where(radius > 0, radius, 1.0), 0.0)
                column = column.at[j].set(radius).at[j + 1].set(0.0)
                g = g.at[j + 1].set(-s * g[j]).at[j].set(c * g[j])
                hessenberg = hessenberg.at[:, j].set(column)
                return j + 1, basis, hessenberg, cos.at[j].set(c), sin.at[j].set(s), g

            steps, basis, hessenberg, _, _, g = jax.lax.while_loop(going, step, carry)
            used = jnp.arange(m) < steps
            triangle = jnp.where(used[:, None] & used[None, :], hessenberg[:m], 0.0)
            diagonal = jnp.where(used & (jnp.diagonal(triangle) != 0), 0.0, 1.0)
            triangle = triangle + jnp.diag(diagonal)  # the unused (and broken-down) rows
            z = jsl.solve_triangular(triangle, jnp.where(used, g[:m], 0.0), lower=False)
            return y + z @ basis[:m], jnp.abs(g[steps]), steps

        def more(carry):
            _, estimate, tries, _, _ = carry
            return (estimate > tolerance) & (tries < self.max_cycles)

        def again(carry):
            y, _, tries, cycles, products = carry
            y, estimate, steps = cycle(y)
            return y, estimate, tries + 1, cycles + (steps > 0), products + steps + 1

        zero = jnp.asarray(0)
        start = (y, jnp.asarray(jnp.inf, dtype), zero, zero, zero)
        y, estimate, _, cycles, products = jax.lax.while_loop(more, again, start)
        result = lx.RESULTS.where(
            estimate <= tolerance, lx.RESULTS.successful, lx.RESULTS.max_steps_reached
        )
        return unravel(y), result, {"num_steps": cycles, "products": products}

    def transpose(self, state, options: dict[str, Any]):
        transposed = {}
        if "preconditioner" in options:
            transposed["preconditioner"] = options["preconditioner"].transpose()
        return state.transpose(), transposed

    def conj(self, state, options: dict[str, Any]):
        conjugated = {}
        if "preconditioner" in options:
            conjugated["preconditioner"] = lx.conj(options["preconditioner"])
        return lx.conj(state), conjugated

    def assume_full_rank(self):
        return True
