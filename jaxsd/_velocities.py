"""Velocities of the mobile spheres and gluing forces on the fixed ones: the resistance
problem of Durlofsky, Brady & Bossis (1987) with the bed held fixed (docs/physics.md)."""

from __future__ import annotations

import collections

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._compile import _at_top_level, _Notice, _signature, compile_beside, jit, options_for
from ._constraint import AbstractConstraint, check_memory, sizes
from ._contact import AbstractContact
from ._custom_types import (
    BoolScalar,
    FixedArray,
    FloatScalar,
    GluingGuessLike,
    IntScalar,
    MobileArray,
    RealScalarLike,
)
from ._iterative import default_constraint
from ._models import AbstractModel, StokesianDynamics, check_model
from ._scene import (
    Scene,
    _is_concrete,
    check_box,
    check_scene_argument,
    check_size_ratios,
    surface_gap,
)

__all__ = ["Velocities", "velocities", "mobile_min_gap"]


class Velocities(eqx.Module):
    """Result of :func:`velocities`.

    Attributes:
        velocity: (n_mobile, 3) U of the mobile spheres (lab frame, U^inf included).
        angular_velocity: (n_mobile, 3) Omega (zero at model level "F", which has no
            rotation).
        gluing_force: (n_fixed, 3) force the constraint exerts on each fixed sphere (minus
            the hydrodynamic force; -6 pi a U^inf for an isolated sphere).
        gluing_torque: (n_fixed, 3) torque likewise (zero at level "F").
        iterations: optimiser updates (:class:`GluingForces`), GMRES restart cycles
            (:class:`jaxsd.IterativeSolve`); 0 for the direct methods.
        residual: mean fixed-sphere speed over the speed scale (:class:`GluingForces`),
            largest preconditioned residual component (:class:`jaxsd.IterativeSolve`);
            0 for the direct methods, exact by construction.
        converged: (bool) whether an iterative method reached its tolerance
            (:class:`jaxsd.IterativeSolve`: its residual and pair-list check, flagged
            here when it was built with ``throw=False``; :class:`GluingForces`: residual
            below its tolerance); True for the direct methods.
        min_gap: smallest surface gap (units of the smaller radius, see
            :func:`jaxsd._scene.surface_gap`) over pairs with a mobile sphere; +inf if none.
    """

    velocity: MobileArray
    angular_velocity: MobileArray
    gluing_force: FixedArray
    gluing_torque: FixedArray
    iterations: IntScalar
    residual: FloatScalar
    min_gap: FloatScalar
    converged: BoolScalar


def mobile_min_gap(scene, mobile: Array, t=0.0) -> Array:
    """Smallest surface gap between a mobile sphere and any other sphere (scalar); in a
    periodic scene between nearest images (a mobile sphere and its own images are never
    closer than the box allows, checked when the scene is built)."""
    n = scene.n_mobile
    others = jnp.concatenate([mobile, scene.fixed_position(t)])
    a_m, a_all = scene.mobile_radius[:, None], scene.radius[None, :]
    self_pair = np.arange(others.shape[0])[None, :] <= np.arange(n)[:, None]
    # Mask the separations before the norm (gradient-safe: no norm of a zero vector).
    separation = scene.separation(mobile[:, None, :] - others[None, :, :])
    separation = jnp.where(self_pair[..., None], 1.0, separation)
    distance = jnp.linalg.norm(separation, axis=-1)
    gap = jnp.where(self_pair, jnp.inf, surface_gap(distance, a_m, a_all))
    return jnp.min(gap) if gap.size else jnp.asarray(jnp.inf)


def from_solution(scene, mobile, t, solution, model, constraint=None) -> Velocities:
    """Lab-frame :class:`Velocities` from a :class:`ConstraintSolution` (``constraint``:
    the strategy that gave it, for its ``converged`` report; None: True)."""
    _, q = sizes(model)
    n, m = scene.n_mobile, scene.n_fixed
    motion, gluing = solution.motion, solution.gluing
    spin = motion[:, 3:] if q == 6 else jnp.zeros((n, 3))
    torque = gluing[:, 3:] if q == 6 else jnp.zeros((m, 3))
    return Velocities(
        velocity=motion[:, :3] + scene.flow,
        angular_velocity=spin,
        gluing_force=gluing[:, :3],
        gluing_torque=torque,
        iterations=solution.iterations,
        residual=solution.residual,
        min_gap=mobile_min_gap(scene, mobile, t),
        converged=(jnp.asarray(True) if constraint is None
                   else jnp.asarray(constraint.converged(solution), dtype=bool)),
    )  # fmt: skip


def velocities(
    scene: Scene,
    *,
    model: AbstractModel | None = None,
    constraint: AbstractConstraint | None = None,
    t: RealScalarLike = 0.0,
    guess: GluingGuessLike | None = None,
    contact: AbstractContact | None = None,
) -> Velocities:
    """Velocities of the mobile spheres and gluing forces on the fixed ones.

    Solves ``R (U - U^inf, Omega) = (F, T)`` with mobile spheres carrying their prescribed
    load (zero unless ``scene.external_force`` / ``external_torque``) and fixed spheres
    moving as prescribed (still, or ``scene.motions`` at time ``t``); R as in Durlofsky,
    Brady & Bossis (1987; docs/physics.md). jit / vmap / grad safe (grad: direct methods).

    Arguments:
        scene: a :class:`jaxsd.Scene`.
        model: the hydrodynamic model, an :class:`jaxsd.AbstractModel` (default
            ``StokesianDynamics()``: FTS + lubrication).
        constraint: how the fixed spheres are held, an :class:`jaxsd.AbstractConstraint`
            (default :class:`DirectElimination`; for 48 or more mobile spheres in
            unbounded fluid the matrix-free ``IterativeSolve``, faster there:
            :func:`jaxsd._iterative.default_constraint`).
        t: time (matters only for prescribed motion).
        guess: (n_fixed, 6) (3 at level "F") gluing forces and torques to warm-start
            :class:`GluingForces` with; ignored by the direct methods.
        contact: a contact model, an :class:`jaxsd.AbstractContact` (e.g.
            :class:`jaxsd.Repulsion`), whose force is added to the mobile spheres' external
            force; None (default): lubrication clamp only.

    Returns:
        :class:`Velocities`.

    Raises:
        TypeError: ``scene``, ``model``, ``constraint`` or ``contact`` of the wrong kind.
        ValueError: before compiling, when the constraint's dense matrices would not fit
            in the memory here (:func:`jaxsd._constraint.check_memory`: the estimate, the
            memory and the matrix-free ``IterativeSolve`` to use instead).
        ValueError / ``EquinoxRuntimeError``: a non-finite velocity (raised eagerly for
            concrete input, by ``eqx.error_if`` under ``jit``); with the message naming
            the likely causes. No NaN is returned silently.
    """
    model = _DEFAULT_MODEL if model is None else model
    if not isinstance(scene, Scene):
        check_scene_argument(scene, "velocities")  # raises the TypeError
    constraint = default_constraint(scene, model) if constraint is None else constraint
    # A repeated call on the same bed objects (a loop that moves the mobile spheres with
    # ``scene.replace`` or ``eqx.tree_at`` keeps them) skips the checks and the bed's
    # value key: they ran on these very objects, and JAX arrays cannot change.
    entry = _RECENT.get(scene, model, constraint, contact)
    if entry is None:
        entry = _checked_entry(scene, model, constraint, contact)
    guess = None if guess is None else jnp.asarray(guess, dtype=float)
    # A number stays on the host (NumPy): jnp.asarray would dispatch a conversion on every
    # call (~0.1 ms, as much as the compiled solve of a small scene).
    t = _as_float(t)
    if entry is _UNCACHED:  # a traced scene: prepared inside the caller's trace
        constraint = _checked_constraint(scene, model, constraint, contact)
        out, bad = _velocities(scene, model, constraint, t, guess)
    else:
        out, bad = entry.solve(scene, t, guess)
    if isinstance(bad, jax.core.Tracer):
        return eqx.error_if(out, bad, _NON_FINITE)
    if bool(bad):
        raise ValueError(_NON_FINITE)
    return out


def _checked_entry(scene, model, constraint, contact):
    """The argument checks, then the prepared bed (:func:`_prepared_bed`), remembered by
    the identity of the bed's objects when they cannot change (:class:`_Recent`)."""
    from ._contact import check_contact

    check_model(model)
    check_contact(contact)
    check_scene_argument(scene, "velocities", contact)  # its type; the driving-flow warning
    if not isinstance(constraint, AbstractConstraint):
        raise TypeError(
            "velocities: constraint must be DirectElimination(), GluingForces(...), "
            "IterativeSolve(...) or "
            f"another AbstractConstraint; got {type(constraint).__name__}"
        )
    entry = _prepared_bed(scene, model, constraint, contact)
    if entry is not _UNCACHED:
        _RECENT.put(scene, model, constraint, contact, entry)
    return entry


class _Recent:
    """The prepared beds of the last few calls, by the identity of what a call's checks and
    bed key read: the scene's bed, flow and load arrays, its static fields, and the model,
    constraint and contact objects. Only where none of them holds a NumPy array (which can
    be changed in place): JAX arrays and equinox modules are immutable, so the same objects
    are the same values. The objects themselves are kept (strong references), so that an
    id is never reused for another object while its entry lives. Costs ~5 us a call,
    against ~0.1 ms for the value key (the bed's bytes, the equinox hashes) and the checks."""

    SIZE = 8

    def __init__(self):
        self.entries: collections.OrderedDict = collections.OrderedDict()

    @staticmethod
    def _objects(scene, model, constraint, contact):
        fields = scene.__dict__  # one equinox attribute lookup instead of ten
        return (
            fields["fixed"], fields["radius"], fields["flow"], fields["external_force"],
            fields["external_torque"], fields["motions"], model, constraint, contact,
        ), (
            fields["mobile"].shape, fields["uniform_radius"], fields["box"],
            fields["ewald_radius"], fields["ewald_tolerance"],
        )  # fmt: skip

    def get(self, scene, model, constraint, contact):
        objects, static = self._objects(scene, model, constraint, contact)
        found = self.entries.get(tuple(map(id, objects)) + static)
        if found is None or not _at_top_level():
            return None
        return found[1]

    def put(self, scene, model, constraint, contact, entry):
        objects, static = self._objects(scene, model, constraint, contact)
        if any(isinstance(leaf, np.ndarray) for leaf in jax.tree_util.tree_leaves(objects)):
            return
        self.entries[tuple(map(id, objects)) + static] = (objects, entry)
        while len(self.entries) > self.SIZE:
            self.entries.popitem(last=False)

    def clear(self):
        self.entries.clear()


def _checked_constraint(scene, model, constraint, contact):
    """The bed-dependent checks (size ratios, periodic box, memory) and the strategy the
    solve uses (the contact model added, :meth:`AbstractConstraint.for_scene` applied)."""
    from ._contact import WithContact

    check_size_ratios(scene, model, "velocities")
    check_box(scene, model, "velocities")
    if contact is not None:
        constraint = WithContact(constraint, contact)
    constraint = constraint.for_scene(scene, model)
    check_memory("velocities", scene, model, constraint)
    return constraint


def _as_float(value):
    """``value`` as a scalar of JAX's default float type: a NumPy scalar array for a number
    (no device dispatch), ``jnp.asarray`` for anything else (arrays, tracers)."""
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return np.asarray(value, dtype=np.float64 if jax.config.jax_enable_x64 else np.float32)
    return jnp.asarray(value, dtype=float)


#: Prepared beds of recent concrete scenes (:class:`_Prepared`: ``constraint.prepare``, the
#: static bed's factorisation, and the compiled solve), so that repeated calls on one bed
#: (a loop over mobile positions) pay only the per-evaluation solve. Keyed by the bed's
#: values, not the Scene object, since a loop usually builds a new Scene per call.
_PREPARED: collections.OrderedDict = collections.OrderedDict()
_PREPARED_SIZE = 8
_RECENT = _Recent()
_UNCACHED = object()
_DEFAULT_MODEL = StokesianDynamics()


class _Kernel:
    """The velocity solve for one (model, strategy), compiled by ``jax.jit`` directly with
    both closed over (static): one compilation per scene structure and shapes, shared by
    every bed of those shapes. A repeated call costs the compiled kernel and a flatten of
    the scene; ``eqx.filter_jit``'s dispatch, building the strategy objects and repeating
    the bed's checks had cost ~0.6 ms per call on 2d-11, twice the kernel
    (benchmarks/README.md, "Compile time")."""

    def __init__(self, model, constraint, options):
        def run(scene, cache, t, guess):
            # Traced only when jax.jit misses its cache (a first call for these shapes): the
            # compile notice starts here, so a call that hits costs nothing for it (a
            # signature of the arguments had cost ~40 us a call).
            if self.notice is None:
                self.notice = _Notice("the velocity solve").__enter__()
            self.compilations += 1
            solution = constraint.solve(cache, scene, scene.mobile, t, model, guess)
            out = from_solution(scene, scene.mobile, t, solution, model, constraint)
            return out, _non_finite(out)

        self.compiled = jax.jit(run, compiler_options=options)
        self.compilations = 0  # traces of ``run``: one per new signature
        self.notice = None
        self.warmed = set()  # signatures compiled ahead by ``warm``

    def warm(self, scene, cache_avals) -> None:
        """Trace and compile the solve for ``scene`` and a bed preparation of the shapes
        ``cache_avals`` (``jax.ShapeDtypeStruct`` leaves; :func:`jaxsd._compile.
        compile_beside`), once per signature: the first call then finds it compiled."""
        t = _as_float(0.0)
        key = _signature((scene, cache_avals, t), {})
        if key is None or key in self.warmed:
            return
        self.compiled.lower(scene, cache_avals, t, None).compile()
        self.warmed.add(key)

    def __call__(self, *args):
        try:
            out = self.compiled(*args)
            if self.notice is not None:
                jax.block_until_ready(out)
        finally:
            if self.notice is not None:
                notice, self.notice = self.notice, None
                notice.__exit__(None, None, None)
        return out


_KERNELS: collections.OrderedDict = collections.OrderedDict()
_KERNELS_SIZE = 16


def _kernel(model, constraint, options) -> _Kernel:
    key = (_value_key(model), _value_key(constraint), tuple(sorted(options.items())))
    return _remember(_KERNELS, _KERNELS_SIZE, key, lambda: _Kernel(model, constraint, options))


class _Prepared:
    """One prepared bed: the checked strategy, its preparation and its compiled solve."""

    def __init__(self, scene, model, constraint):
        self.kernel = _kernel(model, constraint, options_for((scene,)))
        # The solve is traced and compiled while the factorisation compiles (two cores).
        warm = lambda avals: self.kernel.warm(scene, avals)  # noqa: E731
        self.cache = compile_beside(_prepare, (scene, model, constraint), warm)

    def solve(self, scene, t, guess):
        return self.kernel(scene, self.cache, t, guess)


def _value_key(obj):
    """``obj`` where it hashes, else its tree structure and its leaves by value (the bytes
    of its arrays): a model or strategy with array-valued options, e.g. a contact model."""
    try:
        hash(obj)
        return obj
    except TypeError:
        leaves, tree = jax.tree_util.tree_flatten(obj)
        return tree, tuple(
            (np.shape(x), np.asarray(x).dtype.str, np.asarray(x).tobytes())
            if hasattr(x, "shape") else x
            for x in leaves
        )  # fmt: skip


def _bed_key(scene, *statics, transformed: bool = False, by_value: bool = False):
    """A hashable key of the bed's values (fixed centres, radii, flow, prescribed motions,
    the static fields) and ``statics`` (the model, the strategy, ...) for a concrete bed
    outside every trace (``transformed``: also under ``jax.grad`` / ``jvp`` / ``vmap``
    over evaluation, where a concrete bed's preparation is computed eagerly); None under
    another trace (a cached tracer would leak out of it), for a traced bed, or where a
    static cannot be hashed (an array-valued option; ``by_value``: those are keyed by their
    values, :func:`_value_key`). The mobile centres and loads are not part of it: a bed's
    preparation does not read them."""
    from ._compile import _over_evaluation

    leaves = (scene.fixed, scene.radius, scene.flow, scene.motions)
    if not (_at_top_level() or (transformed and _over_evaluation())):
        return None
    if not _is_concrete(*leaves, *statics):
        return None
    arrays = [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(leaves)]
    if by_value:
        statics = tuple(_value_key(x) for x in statics)
    key = (
        *statics, scene.uniform_radius, scene.n_mobile, scene.box,
        scene.ewald_radius, scene.ewald_tolerance,
        jax.tree_util.tree_structure(scene.motions),
        tuple((a.shape, a.dtype.str, a.tobytes()) for a in arrays),
    )  # fmt: skip
    try:
        hash(key)
    except TypeError:  # e.g. GluingForces' tolerance array
        return None
    return key


def _remember(store: collections.OrderedDict, size: int, key, make):
    """``store[key]``, made by ``make()`` on a miss; the ``size`` most recent kept."""
    entry = store.get(key)
    if entry is None:
        entry = store[key] = make()
        while len(store) > size:
            store.popitem(last=False)
    else:
        store.move_to_end(key)
    return entry


def _prepared_bed(scene, model, constraint, contact=None):
    """The :class:`_Prepared` bed of a concrete scene, from the cache when the same bed,
    model, constraint and contact model were prepared before (the bed's checks ran then);
    ``_UNCACHED`` for a traced scene (array-valued options, such as a contact model's,
    are keyed by their values)."""
    key = _bed_key(scene, model, constraint, contact, by_value=True)
    if key is None:
        return _UNCACHED

    def make():
        checked = _checked_constraint(scene, model, constraint, contact)
        return _Prepared(scene, model, checked)

    return _remember(_PREPARED, _PREPARED_SIZE, key, make)


#: Bed preparations of trajectory solves (:func:`prepared_cache`), by the bed's values.
_CACHES: collections.OrderedDict = collections.OrderedDict()
_CACHES_SIZE = 4


def prepared_cache(scene, model, constraint, beside=None):
    """``constraint.prepare(scene, model)`` for a model and strategy already resolved and
    checked (``simulate``'s), by the compiled bed factorisation that ``velocities`` uses
    too. For a concrete bed the result is remembered by the bed's values (the last
    :data:`_CACHES_SIZE` beds): a second ``simulate`` on one bed, or the several programs
    of ``dividing_offset``, then skip the preparation (for ``LocalSolve`` in a large bed,
    minutes). That holds under ``jax.grad``, ``jax.jvp`` and ``jax.vmap`` of a run whose
    starts, not its bed, are the inputs: the bed is prepared eagerly and the
    differentiated program does not contain its preparation. Under ``jax.jit``, or for a
    traced bed, it is computed in the caller's trace. ``beside(avals)``: run, at top level,
    while a new preparation compiles (:func:`jaxsd._compile.compile_beside`)."""
    from ._contact import WithContact

    while isinstance(constraint, WithContact):  # a contact model does not enter the bed's
        constraint = constraint.inner  # preparation (WithContact.prepare is the inner one's)
    key = _bed_key(scene, "trajectory", model, constraint, transformed=True, by_value=True)
    if key is None:
        return _prepare(scene, model, constraint)
    cache = _CACHES.get(key)
    if cache is None:
        # Under grad / jvp / vmap a call whose inputs are all concrete is evaluated as is
        # (no tangent, no batch axis): with the mobile centres and loads, the inputs those
        # transformations trace, replaced by concrete zeros, the preparation is concrete.
        args = (_bed_only(scene), model, constraint)
        if beside is not None and _at_top_level():
            cache = compile_beside(_prepare, args, beside)
        else:
            cache = _prepare(*args)
        if not _is_concrete(cache):  # it was traced after all: computed there, not kept
            return _prepare(scene, model, constraint)
    return _remember(_CACHES, _CACHES_SIZE, key, lambda: cache)


def _bed_only(scene):
    """The scene with its mobile centres and loads (the inputs a caller's transformation
    may trace; a bed's preparation reads neither) replaced by concrete zeros."""
    return eqx.tree_at(
        lambda s: (s.mobile, s.external_force, s.external_torque), scene,
        tuple(np.zeros(np.shape(a)) for a in (scene.mobile, scene.external_force,
                                               scene.external_torque)),
    )  # fmt: skip


_NON_FINITE = (
    "velocities: the velocity is not finite (NaN or inf). Likely causes: a scene built "
    "under tracing with non-finite or overlapping centres (validation is skipped there), "
    "overlaps far beyond the tolerance (the far-field mobility loses positive "
    "definiteness), or float32 (jax_enable_x64 off) near contact"
)


def _non_finite(out: Velocities):
    return jnp.logical_not(
        jnp.all(jnp.isfinite(out.velocity)) & jnp.all(jnp.isfinite(out.angular_velocity))
    )


@jit(what="the bed factorisation")
def _prepare(scene, model, constraint):
    return constraint.prepare(scene, model)


@jit(what="the velocity solve")
def _velocities(scene, model, constraint, t, guess):
    cache = constraint.prepare(scene, model)
    solution = constraint.solve(cache, scene, scene.mobile, t, model, guess)
    out = from_solution(scene, scene.mobile, t, solution, model, constraint)
    return out, _non_finite(out)
