"""Scenes: mobile spheres, a bed of fixed spheres, the ambient flow.

A :class:`Scene` holds arrays only, so that ``jax.vmap`` over scenes and ``jax.grad`` with
respect to any leaf work; the model, the constraint method and the tolerances are arguments
of :func:`jaxsd.velocities` / :func:`jaxsd.simulate`. Fixed spheres are still unless a
:class:`PrescribedMotion` (e.g. :class:`Oscillation`) names them; the index of the moved
sphere is static (part of the PyTree structure), its parameters are leaves.

Validation (shapes, finite values, radius > 0, a sphere given twice, initial overlap beyond
``OVERLAP_TOLERANCE``) runs on construction when the values are concrete and is skipped
under tracing (``jit``/``vmap`` of a function that builds a scene; ``simulate`` then ends a
run whose start overlaps or is not finite at t0 with that result code). Size ratios depend
on the model (only lubrication reads the two-sphere table's [0.1, 10]), so they are checked
where the model is known: :func:`check_size_ratios`, called by ``simulate`` and scene files.
"""

from __future__ import annotations

import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._constants import EWALD_TOLERANCE, OVERLAP_TOLERANCE
from ._custom_types import (
    FixedArray,
    FixedLike,
    FixedRadii,
    MobileArray,
    MobileLike,
    MobileRadii,
    RadiusArray,
    RadiusLike,
    RealScalarLike,
    Vector3,
    Vector3Like,
)

__all__ = [
    "Scene",
    "PrescribedMotion",
    "Oscillation",
    "surface_gap",
    "check_scene_argument",
    "check_size_ratios",
    "check_box",
]


def surface_gap(distance, radius_i, radius_j):
    """Surface gap in mean radii, xi = 2 r / (a_i + a_j) - 2 (Jeffrey & Onishi's gap; the
    convention of ``_resistance``'s cutoff and overlap policy). For equal spheres of radius
    1 this is ``s - 2``, s the centre distance. Negative values are overlaps."""
    return 2.0 * distance / (radius_i + radius_j) - 2.0


class PrescribedMotion(eqx.Module):
    """Prescribed motion of one fixed sphere: its centre is
    ``scene.fixed[index] + displacement(t)`` and it translates at ``velocity(t)`` (by default
    the time derivative of ``displacement``, by forward-mode autodiff) and rotates at
    ``angular_velocity(t)`` (default zero).

    Subclass and implement :meth:`displacement`; ``index`` (static) is the fixed sphere's
    index in ``scene.fixed``.
    """

    index: int = eqx.field(static=True)

    def displacement(self, t: RealScalarLike) -> Vector3:
        """(3,) displacement of the sphere's centre from ``scene.fixed[index]`` at time t."""
        raise NotImplementedError

    def velocity(self, t: RealScalarLike) -> Vector3:
        t = jnp.asarray(t, dtype=float)
        return jax.jvp(self.displacement, (t,), (jnp.ones_like(t),))[1]

    def angular_velocity(self, t: RealScalarLike) -> Vector3:
        return jnp.zeros(3)


class Oscillation(PrescribedMotion):
    """Harmonic oscillation of fixed sphere ``index`` along ``axis`` about ``scene.fixed[index]``:

        x(t) = x_0 + amplitude * sin(2 pi frequency t + phase) * axis / |axis|

    (``frequency`` is cyclic: one period takes 1 / frequency; experiment E3(iv): amplitude 1,
    frequency 0.1, along y).
    """

    amplitude: Array
    frequency: Array
    axis: Array
    phase: Array

    def __init__(self, index: int, amplitude, frequency, axis=(0.0, 1.0, 0.0), phase=0.0):
        if not isinstance(index, (int, np.integer)) or isinstance(index, bool) or index < 0:
            raise TypeError(f"Oscillation index must be a non-negative int, got {index!r}")
        self.index = int(index)
        self.amplitude = jnp.asarray(amplitude, dtype=float)
        self.frequency = jnp.asarray(frequency, dtype=float)
        axis = jnp.asarray(axis, dtype=float)
        if axis.shape != (3,):
            raise ValueError(f"Oscillation axis must have shape (3,), got {axis.shape}")
        self.phase = jnp.asarray(phase, dtype=float)
        values = dict(amplitude=self.amplitude, frequency=self.frequency, phase=self.phase,
                      axis=axis)  # fmt: skip
        if _is_concrete(*values.values()):  # traced parameters (a sweep) are not checked
            for name, value in values.items():
                if not np.all(np.isfinite(np.asarray(value))):
                    raise ValueError(f"Oscillation {name} must be finite, got "
                                     f"{np.asarray(value).tolist()}")  # fmt: skip
            if not np.any(np.asarray(axis) != 0.0):
                raise ValueError("Oscillation axis must be a non-zero vector, got [0, 0, 0]")
        self.axis = axis / jnp.linalg.norm(axis)

    def displacement(self, t) -> Array:
        angle = 2.0 * math.pi * self.frequency * t + self.phase
        return self.amplitude * jnp.sin(angle) * self.axis


def _is_concrete(*values) -> bool:
    return not any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves(values))


def _as_points(name: str, value) -> Array:
    if value is None:
        value = np.zeros((0, 3))
    array = jnp.asarray(value, dtype=float)
    if array.ndim == 1 and array.shape[0] == 0:
        array = array.reshape(0, 3)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"Scene {name} must have shape (count, 3), got {array.shape}")
    return array


class Scene(eqx.Module):
    """Mobile spheres, a bed of fixed spheres and a uniform ambient flow (docs/physics.md).

    Arguments:
        mobile: (n, 3) centres of the mobile (force- and torque-free unless an external force
            is given) spheres, n >= 1.
        fixed: (m, 3) centres of the fixed spheres (velocity prescribed: zero, or by
            ``motions``); m = 0 (an empty bed) is allowed.
        radius: a scalar (one radius for all: ``uniform_radius``, the fast path, lubrication
            evaluated with the single size ratio 1) or an (n + m,) array, mobile spheres
            first, then the fixed ones.
        flow: (3,) ambient velocity U^inf (no ambient rotation or strain).
        external_force, external_torque: (n, 3) prescribed force and torque on the mobile
            spheres (default zero): the F^P of the mobility problem.
        motions: tuple of :class:`PrescribedMotion`, at most one per fixed sphere.
        box: None (unbounded fluid, the default) or (Lx, Ly, Lz): the scene is one cell of
            a periodic array, periodic in x, y and z (docs/physics.md, "Periodic beds").
            Centres are never wrapped (trajectories stay continuous); the far field is the
            Ewald sum and lubrication acts between nearest images. ``flow`` is then the
            superficial velocity. Checked: positive sides, the shortest at least the
            largest diameter, no overlap under the minimum image (and, where the model is
            known, that only nearest images are lubricated: :func:`check_box`).
        ewald_tolerance: with a box, the bound on the error of every entry of the Ewald-summed
            dimensionless mobility (default ``EWALD_TOLERANCE`` = 1e-10; docs/physics.md,
            "Periodic beds"); velocities and forces carry it times the bed's conditioning.

    With a box, ``mobile`` may be empty (shape (0, 3)): a fixed bed alone, whose
    ``jaxsd.velocities(scene).gluing_force`` is minus the drag on each bed sphere; an
    unbounded scene needs at least one mobile sphere or one fixed sphere.

    Attributes are arrays (leaves) except ``motions``' indices, ``uniform_radius`` (static:
    whether ``radius`` was given as one number), ``box``, ``ewald_radius`` and
    ``ewald_tolerance`` (static: the radius and tolerance the Ewald sums are truncated for).
    ``radius`` is stored as the (n + m,) array.
    A gradient with respect to ``radius`` of a uniform scene is meaningful summed over the
    spheres (one radius); give a per-sphere array for per-sphere sensitivities.
    """

    mobile: MobileArray
    fixed: FixedArray
    radius: RadiusArray
    uniform_radius: bool = eqx.field(static=True)
    flow: Vector3
    external_force: MobileArray
    external_torque: MobileArray
    motions: tuple[PrescribedMotion, ...]
    box: tuple[float, float, float] | None = eqx.field(static=True)
    ewald_radius: float | None = eqx.field(static=True)
    ewald_tolerance: float = eqx.field(static=True)

    def __init__(
        self,
        mobile: MobileLike,
        fixed: FixedLike | None = None,
        radius: RadiusLike = 1.0,
        flow: Vector3Like = (1.0, 0.0, 0.0),
        *,
        external_force: MobileLike | None = None,
        external_torque: MobileLike | None = None,
        motions: PrescribedMotion | tuple[PrescribedMotion, ...] = (),
        box=None,
        ewald_tolerance: float = EWALD_TOLERANCE,
    ):
        self.mobile = _as_points("mobile", mobile)
        self.fixed = _as_points("fixed", fixed)
        n, m = self.mobile.shape[0], self.fixed.shape[0]
        self.box = _as_box(box)
        if n + m == 0:
            raise ValueError("Scene needs at least one sphere (mobile and fixed are empty)")
        radius = jnp.asarray(radius, dtype=float)
        self.uniform_radius = radius.ndim == 0
        if radius.ndim == 0:
            radius = jnp.full((n + m,), radius)
        if radius.shape != (n + m,):
            raise ValueError(
                f"Scene radius must be a scalar or have shape (n_mobile + n_fixed,) = "
                f"({n + m},), mobile spheres first; got {radius.shape}"
            )
        self.radius = radius
        self.flow = jnp.asarray(flow, dtype=float)
        if self.flow.shape != (3,):
            raise ValueError(f"Scene flow must have shape (3,), got {self.flow.shape}")
        zeros = jnp.zeros((n, 3))
        self.external_force = zeros if external_force is None else jnp.asarray(external_force)
        self.external_torque = zeros if external_torque is None else jnp.asarray(external_torque)
        for name in ("external_force", "external_torque"):
            shape = getattr(self, name).shape
            if shape != (n, 3):
                raise ValueError(f"Scene {name} must have shape ({n}, 3), got {shape}")
        motions = tuple(motions) if isinstance(motions, (tuple, list)) else (motions,)
        for motion in motions:
            if not isinstance(motion, PrescribedMotion):
                raise TypeError(f"Scene motions must be PrescribedMotion objects, got {motion}")
            if not 0 <= motion.index < m:
                raise ValueError(f"motion names fixed sphere {motion.index}; the bed has {m}")
        indices = [motion.index for motion in motions]
        if len(set(indices)) != len(indices):
            raise ValueError(f"a fixed sphere has more than one prescribed motion: {indices}")
        self.motions = motions
        self.ewald_radius = None
        self.ewald_tolerance = float(ewald_tolerance)
        if not 0.0 < self.ewald_tolerance < 1.0:
            raise ValueError(f"Scene ewald_tolerance must be in (0, 1), got {ewald_tolerance!r}")
        if self.box is not None:
            # One truncation radius for every Ewald sum of the scene (one plan, one
            # compilation); traced radii: the largest a sphere fitting the box can have.
            from ._boundary import quantised_radius

            largest = float(np.max(radius)) if _is_concrete(radius) else 0.5 * min(self.box)
            self.ewald_radius = quantised_radius(min(largest, 0.5 * min(self.box)), self.box)
        if _is_concrete(self.mobile, self.fixed, self.radius, self.flow):
            self._validate()

    @property
    def boundary(self):
        """The far field's boundary strategy (``jaxsd._boundary``): :class:`Unbounded`, or
        :class:`EwaldSum` of ``box`` with the scene's one truncation radius."""
        from ._boundary import UNBOUNDED, EwaldSum

        if self.box is None:
            return UNBOUNDED
        return EwaldSum(self.box, self.ewald_radius, self.ewald_tolerance)

    def separation(self, delta):
        """Separation vectors for raw differences of centres ``delta`` (..., 3): unchanged
        in unbounded fluid, the minimum image in a periodic box."""
        return delta if self.box is None else self.boundary.separation(delta)

    # -- structure (static) -------------------------------------------------------------
    @property
    def n_mobile(self) -> int:
        """Number of mobile spheres, n."""
        return self.mobile.shape[0]

    @property
    def n_fixed(self) -> int:
        """Number of fixed spheres, m."""
        return self.fixed.shape[0]

    @property
    def mobile_radius(self) -> MobileRadii:
        """(n,) radii of the mobile spheres."""
        return self.radius[: self.n_mobile]

    @property
    def fixed_radius(self) -> FixedRadii:
        """(m,) radii of the fixed spheres."""
        return self.radius[self.n_mobile :]

    @property
    def moving_fixed(self) -> tuple[int, ...]:
        """Indices (static) of the fixed spheres with a prescribed motion, sorted."""
        return tuple(sorted(motion.index for motion in self.motions))

    @property
    def static_fixed(self) -> tuple[int, ...]:
        """Indices (static) of the fixed spheres that never move."""
        moving = set(self.moving_fixed)
        return tuple(i for i in range(self.n_fixed) if i not in moving)

    # -- prescribed motion ---------------------------------------------------------------
    def _by_index(self):
        return {motion.index: motion for motion in self.motions}

    def fixed_position(self, t: RealScalarLike = 0.0) -> FixedArray:
        """(m, 3) centres of the fixed spheres at time t."""
        position = self.fixed
        for index, motion in self._by_index().items():
            position = position.at[index].add(motion.displacement(t))
        return position

    def fixed_velocity(self, t: RealScalarLike = 0.0) -> tuple[FixedArray, FixedArray]:
        """(m, 3) velocities and (m, 3) angular velocities of the fixed spheres at time t."""
        velocity = jnp.zeros_like(self.fixed)
        angular = jnp.zeros_like(self.fixed)
        for index, motion in self._by_index().items():
            velocity = velocity.at[index].set(motion.velocity(t))
            angular = angular.at[index].set(motion.angular_velocity(t))
        return velocity, angular

    def is_planar(self) -> bool:
        """Whether every centre, the flow, the forces and the prescribed motions lie in the
        plane z = 0 (torques along z), so that the motion stays in that plane. False when any
        of them is traced (not known before run time)."""
        leaves = (self.mobile, self.fixed, self.flow, self.external_force, self.external_torque)
        if not _is_concrete(*leaves, self.motions):
            return False
        in_plane = [
            np.all(np.asarray(self.mobile)[:, 2] == 0.0),
            np.all(np.asarray(self.fixed)[:, 2] == 0.0),
            float(self.flow[2]) == 0.0,
            np.all(np.asarray(self.external_force)[:, 2] == 0.0),
            np.all(np.asarray(self.external_torque)[:, :2] == 0.0),
        ]
        for motion in self.motions:
            # Only an Oscillation can be judged from its parameters; other motions are
            # treated as three-dimensional (conservative: the run is then 3-D).
            in_plane.append(isinstance(motion, Oscillation) and float(motion.axis[2]) == 0.0)
        return bool(all(in_plane))

    # -- validation ----------------------------------------------------------------------
    def _validate(self) -> None:
        mobile, fixed = np.asarray(self.mobile), np.asarray(self.fixed)
        radius, flow = np.asarray(self.radius), np.asarray(self.flow)
        for name, value in [
            ("mobile", mobile),
            ("fixed", fixed),
            ("radius", radius),
            ("flow", flow),
            ("external_force", np.asarray(self.external_force)),
            ("external_torque", np.asarray(self.external_torque)),
        ]:
            if not np.all(np.isfinite(value)):
                bad = tuple(int(i) for i in np.argwhere(~np.isfinite(value))[0])
                raise ValueError(f"Scene {name} has a non-finite value at index {bad}")
        if np.any(radius <= 0.0):
            raise ValueError(f"Scene radius must be > 0; sphere {int(np.argmin(radius))} has "
                             f"{radius.min()}")  # fmt: skip
        names = [f"mobile sphere {i}" for i in range(len(mobile))]
        names += [f"fixed sphere {i}" for i in range(len(fixed))]
        centres = np.concatenate([mobile, np.asarray(self.fixed_position(0.0))])
        if self.box is not None and 2.0 * radius.max() > min(self.box) * (1.0 + 1e-12):
            big = int(np.argmax(radius))
            raise ValueError(
                f"Scene box {list(self.box)} is smaller than {names[big]} (diameter "
                f"{2 * radius[big]:g}): it would overlap its own periodic image; use a box "
                "whose shortest side is at least the largest diameter"
            )
        _check_overlaps(centres, radius, names, self.box)
        _warn_if_float32(self.mobile.dtype)


def _as_box(box):
    """None or a tuple of three positive finite floats (static)."""
    if box is None:
        return None
    if isinstance(box, jax.core.Tracer):
        raise ValueError("Scene box must be concrete (it sets the Ewald sums' truncation)")
    try:
        out = tuple(float(x) for x in np.asarray(box, dtype=float).reshape(-1))
    except (TypeError, ValueError):
        message = f"Scene box must be three side lengths (Lx, Ly, Lz); got {box!r}"
        raise ValueError(message) from None
    if len(out) != 3 or not all(math.isfinite(x) and x > 0.0 for x in out):
        raise ValueError(f"Scene box must be three positive finite side lengths; got {box!r}")
    return out


def _check_overlaps(centres: np.ndarray, radius: np.ndarray, names: list[str], box=None) -> None:
    """Raise ValueError naming the first pair given twice or overlapping beyond tolerance
    (under the minimum image when ``box`` is given: across the boundary too).

    The candidate pairs (centres closer than the largest two radii allow) come from a k-d
    tree (``scipy.spatial.cKDTree``, periodic through ``boxsize``): O(N log N), so that
    building a scene of 10^4 bed spheres takes milliseconds, not the seconds of all N^2
    distances; each candidate is then tested exactly as before.
    """
    from scipy.spatial import cKDTree

    count = len(centres)
    if count < 2:
        return
    reach = 2.0 * float(np.max(radius))
    if box is None:
        tree = cKDTree(centres)
    else:
        side = np.asarray(box, dtype=float)
        wrapped = np.mod(centres, side)
        wrapped = np.where(wrapped >= side, wrapped - side, wrapped)
        tree = cKDTree(wrapped, boxsize=side)  # distances under the minimum image
    pairs = tree.query_pairs(reach, output_type="ndarray")
    if len(pairs) == 0:
        return
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]  # row-major: the first pair first
    i, j = pairs[:, 0], pairs[:, 1]
    delta = centres[i] - centres[j]
    if box is not None:
        delta -= np.asarray(box) * np.round(delta / np.asarray(box))
    distance = np.linalg.norm(delta, axis=-1)
    a_i, a_j = radius[i], radius[j]
    gap = 2.0 * distance / (a_i + a_j) - 2.0
    same = distance <= 1e-12 * (a_i + a_j)
    if np.any(same):
        k = int(np.argmax(same))
        raise ValueError(
            f"Scene: {names[i[k]]} and {names[j[k]]} are the same sphere (centre "
            f"{centres[j[k]].tolist()} given twice)"
        )
    over = gap < -OVERLAP_TOLERANCE
    if np.any(over):
        k = int(np.argmax(over))
        raise ValueError(
            f"Scene: {names[i[k]]} and {names[j[k]]} overlap by {-gap[k]:.3g} radii "
            f"(tolerance {OVERLAP_TOLERANCE:g}); centres {centres[i[k]].tolist()} "
            f"and {centres[j[k]].tolist()}"
            + ("" if box is None else f" (minimum image in the periodic box {list(box)})")
        )


#: Why float32 is not the default (measured, tests/test_extremes.py::test_float32_*).
FLOAT32_WARNING = (
    "jaxsd: jax_enable_x64 is off, so the scene is float32. Far from contact float32 "
    "agrees with float64 to ~1e-6, but near contact it fails: gaps below ~1e-7 |x| are "
    "lost, velocities are off by ~5e-8 / gap (0.5 % at the lubrication cutoff), and "
    "trajectories that slide at contact end with max_steps_reached or failed at the default "
    "tolerances (rtol 1e-6 is below float32's resolution). Call "
    "jax.config.update('jax_enable_x64', True) before building scenes."
)


def _warn_if_float32(dtype) -> None:
    """A float32 scene is allowed (benchmarks compare it) but never silent."""
    if dtype == np.float32 and not jax.config.jax_enable_x64:
        warnings.warn(FLOAT32_WARNING, UserWarning, stacklevel=4)


def check_size_ratios(scene, model, caller: str) -> None:
    """Lubricated models read the two-sphere table, which covers size ratios in
    [TWOBODY_LAM_MIN, TWOBODY_LAM_MAX] = [0.1, 10] only (beyond it the table would be
    clipped: a silently wrong resistance). A ValueError naming the two spheres, before
    compilation, as ``resistance_matrix`` does for the same radii; models without
    lubrication take any ratio. Skipped for traced radii."""
    from ._constants import TWOBODY_LAM_MAX, TWOBODY_LAM_MIN

    if not model.lubrication or not _is_concrete(scene.radius):
        return
    radius = np.asarray(scene.radius)
    if radius.size < 2 or not np.all(np.isfinite(radius)) or np.any(radius <= 0.0):
        return
    limit = min(TWOBODY_LAM_MAX, 1.0 / TWOBODY_LAM_MIN)
    big, small = int(np.argmax(radius)), int(np.argmin(radius))
    ratio = float(radius[big] / radius[small])
    if ratio > limit * (1 + 1e-9):
        n = scene.n_mobile
        name = lambda i: f"mobile sphere {i}" if i < n else f"fixed sphere {i - n}"  # noqa: E731
        raise ValueError(
            f"{caller}: size ratio {ratio:.4g} ({name(big)}, radius {radius[big]:g}, to "
            f"{name(small)}, radius {radius[small]:g}) exceeds {limit:g}, the range of the "
            "two-sphere lubrication table; models without lubrication "
            "(StokesianDynamics(lubrication=False), RotnePragerYamakawa(), StokesDrag()) "
            "take any ratio"
        )


def check_box(scene, model, caller: str) -> None:
    """A periodic scene lubricates the nearest image of each pair only, which is exact when
    no other image is within the lubrication range: a pair (i, j) is lubricated for
    r < range (a_i + a_j) / 2 and its second-nearest image lies beyond L_min / 2, so
    L_min >= range (a_i + a_j) for the two largest spheres (and range a_max for a sphere
    and its own image). A ValueError before compilation otherwise."""
    if scene.box is None or not model.lubrication or not _is_concrete(scene.radius):
        return
    radius = np.sort(np.asarray(scene.radius))[::-1]
    reach = model.lubrication_range * (radius[0] + (radius[1] if radius.size > 1 else 0.0))
    side = min(scene.box)
    if side < reach * (1.0 - 1e-12):
        raise ValueError(
            f"{caller}: the periodic box {list(scene.box)} is too small for the lubrication "
            f"range: pairs are lubricated within s = 2 r / (a_i + a_j) < "
            f"{model.lubrication_range:g}, and only the nearest image may be, which needs a "
            f"shortest side of at least {reach:g} (lubrication_range times the sum of the "
            f"two largest radii), got {side:g}. Use a larger cell (more cells, e.g. "
            f"jaxsd.scenes.cubic_array(..., cells=n)), a smaller "
            f"StokesianDynamics(lubrication_range=...) (at most "
            f"{side / reach * model.lubrication_range:.4g} fits), or a model without "
            "lubrication"
        )


def check_scene_argument(scene, caller: str, contact=None, model=None) -> None:
    """Checks of the ``scene`` argument of ``velocities`` / ``simulate`` before tracing:
    its type, the size ratios for a lubricated ``model`` (:func:`check_size_ratios`; when
    given), and a warning when nothing drives the flow (zero ambient flow, no external
    force or torque, no prescribed bed motion, no contact model): every velocity is then
    zero. Skipped for traced scenes."""
    if not isinstance(scene, Scene):
        raise TypeError(f"{caller}: scene must be a jaxsd.Scene, got {type(scene).__name__}")
    if model is not None:
        check_size_ratios(scene, model, caller)
        check_box(scene, model, caller)
    leaves = (scene.flow, scene.external_force, scene.external_torque)
    if contact is not None or scene.motions or not _is_concrete(*leaves):
        return
    if not any(np.any(np.asarray(leaf) != 0.0) for leaf in leaves):
        warnings.warn(
            f"{caller}: nothing drives the flow (scene.flow is zero, no external force or "
            "torque, no prescribed motion): every velocity is zero",
            UserWarning,
            stacklevel=3,
        )
