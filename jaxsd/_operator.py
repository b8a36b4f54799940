"""The far-field operator's common base (``jaxsd._farfield`` picks the operator for a
boundary; ``jaxsd._spectral_ewald`` implements the periodic one): x -> M x in the layout
of the dense grand mobility, as an ``eqx.Module``."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

from ._mobility import level_size

__all__ = ["FarFieldOperator"]


class FarFieldOperator(eqx.Module):
    """x -> M x for the far-field grand mobility of N spheres (module docstring).

    Subclasses hold the positions and radii and implement ``__call__``. Common API:

    * ``operator(x)``: x of shape (N k,) (or (N, k)), returns M x of the same shape;
    * ``operator.size``: N k;
    * ``operator.as_linear_operator()``: a ``lineax`` operator tagged symmetric and
      positive semi-definite (for ``lineax.CG`` and friends).
    """

    position: jax.Array
    radius: jax.Array
    level: str = eqx.field(static=True)

    @property
    def count(self) -> int:
        return self.position.shape[0]

    @property
    def size(self) -> int:
        return self.count * level_size(self.level)

    def _apply(self, x):  # (N, k) -> (N, k)
        raise NotImplementedError

    def __call__(self, x):
        x = jnp.asarray(x)
        k = level_size(self.level)
        if x.shape not in ((self.size,), (self.count, k)):
            raise ValueError(
                f"x must have shape ({self.size},) or ({self.count}, {k}); got {x.shape}"
            )
        return _apply_jit(self, x.reshape(self.count, k).astype(self.position.dtype)).reshape(
            x.shape
        )

    def as_linear_operator(self) -> lx.FunctionLinearOperator:
        structure = jax.ShapeDtypeStruct((self.size,), self.position.dtype)
        return lx.FunctionLinearOperator(
            self, structure, tags=(lx.symmetric_tag, lx.positive_semidefinite_tag)
        )


@eqx.filter_jit
def _apply_jit(operator, x):
    return operator._apply(x)


def _is_concrete(*values) -> bool:
    return not any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves(values))


def _largest(radius, radius_max) -> float:
    if radius_max is not None:
        return float(radius_max)
    if not _is_concrete(radius):
        raise ValueError("traced radii need radius_max= (the truncation depends on it)")
    return float(np.max(np.asarray(radius))) if radius.shape[0] else 1.0
