r"""Contact models: what keeps spheres apart below the lubrication cutoff.

With ``contact=None`` (the default of :func:`jaxsd.velocities` and :func:`jaxsd.simulate`)
the only contact handling is the lubrication clamp (below a gap of
``LUBRICATION_GAP_CUTOFF`` the resistance at the cutoff is used) and the overlap stop of
``simulate``. The clamped resistance no longer grows as the gap closes, so a sphere pushed
against a fixed one by the flow creeps into it (two spheres, mobile from (-5, 1e-4, 0):
overlap 1.2e-3, beyond ``OVERLAP_TOLERANCE``).

:class:`Repulsion` is the alternative: a short-range pairwise repulsive force between
surfaces, a model of surface roughness (or of a stabilising double layer), added to the
external force on the mobile spheres,

    F_i = sum_{j != i} f(h_ij) n_ij,      n_ij = (x_i - x_j) / |x_i - x_j|,
    f(h) = F0 exp(-h / delta)                         (the exponential repulsion),

h_ij = 2 r / (a_i + a_j) - 2 the surface gap in mean radii (:func:`jaxsd._scene.surface_gap`,
the convention of the lubrication cutoff). j runs over every other sphere, mobile or fixed:
between two mobile spheres the forces are equal and opposite; on a fixed sphere the force
is absorbed by the constraint (it appears in the gluing force). Form and references: the
exponential F0 exp(-h / delta) is the short-range repulsion of Mari, Seto, Morris & Denn
(J. Rheol. 58, 1693, 2014); Bossis & Brady (J. Chem. Phys. 80, 5141, 1984) used
F0 tau exp(-tau h) / (1 - exp(-tau h)), tau = 1 / delta. That form diverges as F0 / h at
contact and changes sign (becomes attractive) for overlaps h < 0, which a run with the
lubrication clamp does reach; the plain exponential is finite at contact and repulsive for
every h, so it is the one used here. Two numerical changes to it, both documented on the
class: a C1 cut-off at h = ``cutoff`` delta (force and slope go to zero there, so the force
is exactly zero beyond a few delta and the change inside is exp(-cutoff) of F0, 2e-9 for
the default 20), and, for overlaps, the linear (C1) continuation of f through h = 0 instead
of the exponential growth (finite, still repulsive, no overflow).

Balance: a sphere pushed against another by a force F_push comes to rest where
f(h) = F_push, at h* ~ delta ln(F0 / F_push). Near contact the normal resistance is large
(~ 6 pi / (4 h) for equal spheres, frozen at the cutoff), so the relaxation rate to h*,
~ F_push / (delta R_normal), is O(1) in units of a / U for delta between 1e-5 and 1e-3: the
force makes the ODE no stiffer.
"""

from __future__ import annotations

import abc
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._constraint import AbstractConstraint, ConstraintSolution
from ._custom_types import FloatScalar, MobileArray
from ._scene import surface_gap

__all__ = ["AbstractContact", "Repulsion", "WithContact", "check_contact"]


class AbstractContact(eqx.Module):
    """A contact model: the ``contact`` argument of :func:`jaxsd.velocities` and
    :func:`jaxsd.simulate`. Subclass it and give ``force`` (:class:`jaxsd.Repulsion` is
    final): ``force(scene, mobile, t)`` gives the (n_mobile, 3) force it adds to the
    prescribed (external) force on the mobile spheres at centres ``mobile`` (n_mobile, 3)
    at time ``t``. It is called inside the traced right-hand side: write it in ``jax.numpy``.
    """

    @abc.abstractmethod
    def force(self, scene, mobile: MobileArray, t=0.0) -> MobileArray:
        """(n_mobile, 3) force on the mobile spheres at centres ``mobile``."""


def _as_float(value) -> Array:
    return jnp.asarray(value, dtype=float)


class Repulsion(AbstractContact):
    r"""Short-range exponential repulsion between sphere surfaces (module docstring).

    Per pair, with x = h / ``range`` (h the surface gap in mean radii) and c = ``cutoff``:

        f = F0 [exp(-x) - exp(-c) (1 + c - x)]     0 <= x <= c
        f = 0                                       x >= c
        f = f(0) + F0 (1 - exp(-c)) (-x)            x < 0 (overlap: linear, C1)

    i.e. F0 exp(-h / delta) with the force and its slope shifted to zero at x = c.
    Differentiable (C1 in the positions; smooth in ``strength`` and ``range``) and
    vmappable: ``strength`` and ``range`` are array leaves (traced in a jit, so changing
    them does not recompile, and ``jax.grad`` with respect to them works).

    Arguments:
        strength: F0, the force at contact (mu = 1, lengths in radii, speed of the flow:
            the drag of an isolated sphere is 6 pi a U). F0 >= 0.
        range: delta, the decay length, in mean radii (same units as the gap). > 0.
        cutoff: c (static), the force vanishes beyond h = c delta. > 0.

    A sphere pushed against another by a force F_push settles at a gap
    h* ~ delta ln(F0 / F_push). Measured in the two-sphere runs of
    ``tests/test_extremes.py`` (mobile from (-5, d, 0), d = 1e-4 ... 1e-2, which without a
    contact model overlap the fixed sphere by up to 1.19e-3): ``Repulsion(60 * pi, 1e-5)``
    (ten times the drag 6 pi of an isolated sphere) keeps the gap at 2.27e-5, above the
    lubrication cutoff, and shortens T_w by 2.5-2.8 %; ``Repulsion(60 * pi, 1e-4)`` keeps
    it at 2.67e-4 and shortens T_w by 8.7-9.7 % (docs/physics.md).
    """

    strength: FloatScalar = eqx.field(converter=_as_float)
    range: FloatScalar = eqx.field(converter=_as_float)
    cutoff: float = eqx.field(static=True, default=20.0)

    def __check_init__(self):
        if isinstance(self.cutoff, bool) or not isinstance(self.cutoff, (int, float)):
            raise TypeError(f"Repulsion cutoff must be a number, got {self.cutoff!r}")
        if not (math.isfinite(self.cutoff) and self.cutoff > 0):
            raise ValueError(f"Repulsion cutoff must be finite and > 0, got {self.cutoff!r}")
        for name in ("strength", "range"):
            value = getattr(self, name)
            if jnp.ndim(value) != 0:
                raise ValueError(f"Repulsion {name} must be a scalar, got shape {value.shape}")
            if isinstance(value, jax.core.Tracer):
                continue
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"Repulsion {name} must be finite, got {value}")
        if not isinstance(self.strength, jax.core.Tracer) and float(self.strength) < 0:
            raise ValueError(f"Repulsion strength must be >= 0, got {float(self.strength)}")
        if not isinstance(self.range, jax.core.Tracer) and float(self.range) <= 0:
            raise ValueError(f"Repulsion range must be > 0, got {float(self.range)}")

    def magnitude(self, gap: Array) -> Array:
        """f(h) for surface gaps ``gap`` (any shape), the formula of the class docstring."""
        c = self.cutoff
        tail = math.exp(-c)
        x = gap / self.range
        inside = jnp.clip(x, 0.0, c)  # exp(-x) only where it is used: no overflow, no NaN
        shifted = jnp.exp(-inside) - tail * (1.0 + c - inside)
        overlap = (1.0 - tail * (1.0 + c)) - (1.0 - tail) * jnp.minimum(x, 0.0)
        value = jnp.where(x < 0.0, overlap, shifted)
        return self.strength * jnp.where(x < c, value, 0.0)  # exactly zero beyond

    def force(self, scene, mobile: MobileArray, t=0.0) -> MobileArray:
        """(n_mobile, 3) repulsive force on each mobile sphere at centres ``mobile``."""
        n = scene.n_mobile
        others = jnp.concatenate([mobile, scene.fixed_position(t)])
        a_m, a_all = scene.mobile_radius[:, None], scene.radius[None, :]
        self_pair = np.arange(others.shape[0])[None, :] == np.arange(n)[:, None]
        # Mask the self pairs before the norm (gradient-safe: no norm of a zero vector).
        # Nearest images in a periodic scene (the repulsion's range is far below the box).
        separation = scene.separation(mobile[:, None, :] - others[None, :, :])
        separation = jnp.where(self_pair[..., None], 1.0, separation)
        distance = jnp.linalg.norm(separation, axis=-1)
        f = self.magnitude(surface_gap(distance, a_m, a_all))
        f = jnp.where(self_pair, 0.0, f)
        return jnp.sum((f / distance)[..., None] * separation, axis=1)


def check_contact(contact) -> None:
    """Raise ``TypeError`` unless ``contact`` is None or a contact model."""
    if contact is not None and not isinstance(contact, AbstractContact):
        raise TypeError(
            f"contact must be None or a contact model (an AbstractContact, such as "
            f"jaxsd.Repulsion(strength, range)); got {type(contact).__name__}"
        )


class WithContact(AbstractConstraint):
    """A constraint strategy with a contact force added to the mobile spheres' load: every
    evaluation solves ``inner`` for the scene whose ``external_force`` is the given one plus
    ``contact.force`` at the current centres. Used by ``velocities`` and ``simulate`` for
    ``contact=...`` (so that every path through a constraint, the ODE right-hand side and
    the saved velocities alike, sees the force)."""

    inner: AbstractConstraint
    contact: AbstractContact

    def prepare(self, scene, model):
        return self.inner.prepare(scene, model)

    @property
    def warm_start(self) -> bool:
        return self.inner.warm_start

    def converged(self, solution):
        return self.inner.converged(solution)

    @property
    def reports_convergence(self) -> bool:
        return self.inner.reports_convergence

    def memory_estimate(self, scene, model, batch=1):
        return self.inner.memory_estimate(scene, model, batch)

    def for_scene(self, scene, model):
        return WithContact(self.inner.for_scene(scene, model), self.contact)

    def solve(self, cache, scene, mobile, t, model, guess=None) -> ConstraintSolution:
        load = scene.external_force + self.contact.force(scene, mobile, t)
        loaded = eqx.tree_at(lambda s: s.external_force, scene, load)
        return self.inner.solve(cache, loaded, mobile, t, model, guess)
