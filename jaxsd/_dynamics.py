"""Trajectories of the mobile spheres: dx/dt = U(x, t) solved with diffrax (SPEC section 3).

The state is a dict: ``position`` (n, 3), or (n, 2) for a planar scene (every centre, the
flow and the loads in z = 0: only x and y are integrated; the hydrodynamics stay 3-D);
``nonfinite`` (flag integral, see below); ``clock`` (one per :class:`Trapped` stop); and, for
:class:`GluingForces`, ``impulse`` (n_fixed, q), the time integral of the gluing forces.

Warm start of :class:`GluingForces`: a thin wrapper solver keeps the last accepted step's
mean gluing force, (impulse(t1) - impulse(t0)) / (t1 - t0), in its solver state and hands it
to every stage of the next step as the optimiser's starting point (a rejected step keeps
the old one). Only ``position`` enters the step-size control.

Built-in stops: an overlap beyond ``OVERLAP_TOLERANCE`` (root-found; see ``on_overlap``) and
a non-finite velocity (the vector field then returns zero and raises the ``nonfinite``
flag, so that the run stops at the end of that step instead of shrinking its step to
nothing). The returned :class:`Trajectory` is built in ``_trajectory.py``.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ._constants import OVERLAP_TOLERANCE
from ._constraint import GluingForces, sizes
from ._stops import CrossPlane, EventBisection, LeaveBox, Result, StopCondition, Trapped
from ._trajectory import Trajectory, _embed, _trajectory
from ._velocities import mobile_min_gap

__all__ = ["simulate", "simulate_batch", "Trajectory", "Result", "CrossPlane", "LeaveBox",
           "Trapped"]  # fmt: skip


class _WarmStart(diffrax.AbstractWrappedSolver):
    """Passes the previous accepted step's mean gluing force to the vector field as ``args``."""

    solver: diffrax.AbstractSolver

    @property
    def term_structure(self):
        return self.solver.term_structure

    @property
    def interpolation_cls(self):
        return self.solver.interpolation_cls

    def order(self, terms):
        return self.solver.order(terms)

    def strong_order(self, terms):
        return self.solver.strong_order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def init(self, terms, t0, t1, y0, args):
        return self.solver.init(terms, t0, t1, y0, args), args

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        inner, guess = solver_state
        y1, y_error, dense, inner, result = self.solver.step(
            terms, t0, t1, y0, guess, inner, made_jump
        )
        span = jnp.where(t1 > t0, t1 - t0, 1.0)
        mean = jax.lax.stop_gradient((y1["impulse"] - y0["impulse"]) / span)
        guess = jnp.where(jnp.all(jnp.isfinite(mean)), mean, guess)
        return y1, y_error, dense, (inner, guess), result

    def func(self, terms, t0, y0, args):
        return self.solver.func(terms, t0, y0, args)


class _Config(eqx.Module):
    """Static configuration of one compiled solve."""

    model: eqx.Module
    constraint: eqx.Module
    solver: diffrax.AbstractSolver
    stops: tuple
    max_steps: int
    planar: bool
    dense: bool
    save_velocities: bool
    has_ts: bool
    adjoint: diffrax.AbstractAdjoint
    stop_on_overlap: bool


def _vector_field(scene, cache, config: _Config):
    model, constraint = config.model, config.constraint
    dims = 2 if config.planar else 3
    trapped = [s for s in config.stops if isinstance(s, Trapped)]

    def field(t, y, guess):
        x = _embed(y["position"])
        solution = constraint.solve(cache, scene, x, t, model, guess)
        u = solution.motion[:, :3] + scene.flow
        bad = jnp.logical_not(jnp.all(jnp.isfinite(u)))
        u = jnp.where(bad, 0.0, u)
        out = dict(position=u[:, :dims], nonfinite=jnp.where(bad, 1.0, 0.0))
        if trapped:
            clock = y["clock"]
            slow = jnp.stack([stop.is_slow(u) for stop in trapped])
            out["clock"] = jnp.where(slow, 1.0, jnp.where(clock > 0, -1.0, 0.0))
        if "impulse" in y:
            out["impulse"] = jnp.where(bad, 0.0, solution.gluing)
        return out

    return field


def _solve_one(scene, cache, mobile0, t0, t1, rtol, atol, ts, config: _Config):
    """One trajectory from mobile centres ``mobile0`` (n, 3); cache from constraint.prepare."""
    _, q = sizes(config.model)
    gluing = isinstance(getattr(config.constraint, "inner", config.constraint), GluingForces)
    dims = 2 if config.planar else 3
    y0 = dict(position=mobile0[:, :dims], nonfinite=jnp.asarray(0.0))
    trapped = [s for s in config.stops if isinstance(s, Trapped)]
    if trapped:
        y0["clock"] = jnp.zeros(len(trapped))
    guess0 = None
    if gluing:
        first = config.constraint.solve(cache, scene, mobile0, t0, config.model, None)
        guess0 = jax.lax.stop_gradient(first.gluing)
        y0["impulse"] = jnp.zeros((scene.n_fixed, q))
    solver = _WarmStart(config.solver) if gluing else config.solver

    def gap(t, y, args, **kwargs):
        return mobile_min_gap(scene, _embed(y["position"]), t)

    def overlap(t, y, args, **kwargs):
        return gap(t, y, args) + OVERLAP_TOLERANCE

    def nonfinite(t, y, args, **kwargs):
        return y["nonfinite"] != 0.0

    conds, directions = [overlap, nonfinite], [False, None]
    if not config.stop_on_overlap:
        conds[0] = lambda t, y, args, **kwargs: jnp.asarray(False)  # never fires
    clock_index = 0
    for stop in config.stops:
        if isinstance(stop, Trapped):
            conds.append(stop.cond_fn(_embed, clock_index))
            clock_index += 1
        else:
            conds.append(stop.cond_fn(_embed))
        directions.append(stop.event_direction)
    event = diffrax.Event(conds, EventBisection(rtol=1e-13, atol=1e-13), directions)

    main = diffrax.SubSaveAt(ts=ts) if config.has_ts else diffrax.SubSaveAt(t0=True, t1=True)
    steps = diffrax.SubSaveAt(t0=True, steps=True, fn=lambda t, y, args: gap(t, y, args))
    saveat = diffrax.SaveAt(subs=[main, steps], dense=config.dense)
    norm = lambda y: optx.rms_norm(y["position"])  # noqa: E731
    controller = diffrax.PIDController(rtol=rtol, atol=atol, norm=norm)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_vector_field(scene, cache, config)), solver, t0, t1, None, y0,
        args=guess0, saveat=saveat, stepsize_controller=controller, event=event,
        max_steps=config.max_steps, throw=False, adjoint=config.adjoint,
    )  # fmt: skip
    return _trajectory(scene, cache, sol, config, guess0)


@eqx.filter_jit
def _run(scene, mobile0, t0, t1, rtol, atol, ts, config):
    cache = config.constraint.prepare(scene, config.model)
    return _solve_one(scene, cache, mobile0, t0, t1, rtol, atol, ts, config)


@eqx.filter_jit
def _run_batch(scene, mobile0, t0, t1, rtol, atol, ts, config):
    cache = config.constraint.prepare(scene, config.model)  # once for the whole batch
    one = lambda x: _solve_one(scene, cache, x, t0, t1, rtol, atol, ts, config)  # noqa: E731
    return jax.vmap(one)(mobile0)


def _config(scene, model, constraint, solver, stop, max_steps, planar, dense, save_velocities,
            has_ts, adjoint, planar_ok, on_overlap, contact=None) -> _Config:  # fmt: skip
    from ._constraint import AbstractConstraint, DirectElimination
    from ._contact import WithContact, check_contact
    from ._models import StokesianDynamics, check_model
    from ._scene import check_scene_argument

    # Argument checks before any tracing (tests/test_bad_input.py).
    check_scene_argument(scene, "simulate", contact)
    if model is not None:
        check_model(model)
    if constraint is not None and not isinstance(constraint, AbstractConstraint):
        raise TypeError(f"simulate: constraint must be DirectElimination(), GluingForces(...) "
                        f"or DenseElimination(); got {type(constraint).__name__}")  # fmt: skip
    check_contact(contact)
    if solver is not None and not isinstance(solver, diffrax.AbstractSolver):
        raise TypeError(f"simulate: solver must be a diffrax solver, got {solver!r}")
    constraint = DirectElimination() if constraint is None else constraint
    if contact is not None:
        constraint = WithContact(constraint, contact)

    stops = () if stop is None else (tuple(stop) if isinstance(stop, (tuple, list)) else (stop,))
    for s in stops:
        if not isinstance(s, StopCondition):
            raise TypeError(f"stop conditions must be StopCondition objects, got {s!r}")
    known, in_plane = planar_ok
    if planar is None:
        planar = known and in_plane
    elif planar and known and not in_plane:
        raise ValueError("planar=True needs every centre, the flow and the loads in z = 0")
    if on_overlap not in ("stop", "continue"):
        raise ValueError(f"on_overlap must be 'stop' or 'continue', got {on_overlap!r}")
    if not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
    return _Config(
        model=StokesianDynamics() if model is None else model,
        constraint=constraint,
        solver=diffrax.Tsit5() if solver is None else solver,
        stops=stops, max_steps=max_steps, planar=bool(planar), dense=bool(dense),
        save_velocities=bool(save_velocities), has_ts=has_ts,
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        stop_on_overlap=on_overlap == "stop",
    )  # fmt: skip


def _planarity(scene) -> tuple[bool, bool]:
    """(known, planar): whether the scene's planarity is known before run time (its arrays
    are concrete) and, if so, whether it is planar."""
    from ._scene import Scene, _is_concrete

    if not isinstance(scene, Scene):
        return False, False  # _config raises the TypeError
    leaves = (scene.mobile, scene.fixed, scene.flow, scene.external_force, scene.external_torque)
    known = _is_concrete(*leaves, scene.motions)
    return known, known and scene.is_planar()


def _times(t0, t1, rtol, atol, ts):
    as_float = lambda v: jnp.asarray(v, dtype=float)  # noqa: E731  (traced: no recompile)
    ts = None if ts is None else as_float(ts)
    if ts is not None and ts.ndim != 1:
        raise ValueError(f"ts must be one-dimensional, got shape {ts.shape}")
    _check_times(t0, t1, rtol, atol)
    return as_float(t0), as_float(t1), as_float(rtol), as_float(atol), ts


def _check_times(t0, t1, rtol, atol) -> None:
    """Concrete times and tolerances are checked before tracing (a NaN t1 would otherwise
    end the run at t0 with ``successful``, a t1 < t0 integrate backwards)."""
    from ._scene import _is_concrete

    values = dict(t0=t0, t1=t1, rtol=rtol, atol=atol)
    if not _is_concrete(*values.values()):
        return
    values = {name: np.asarray(v, dtype=float) for name, v in values.items()}
    for name, value in values.items():
        if value.shape != ():
            raise ValueError(f"simulate: {name} must be a scalar, got shape {value.shape}")
    if not np.isfinite(values["t0"]) or np.isnan(values["t1"]):
        raise ValueError(f"simulate: t0 must be finite and t1 not NaN; got t0={float(t0)}, "
                         f"t1={float(t1)}")  # fmt: skip
    if not values["t1"] > values["t0"]:
        raise ValueError(f"simulate: t1 must be greater than t0; got t0={float(t0)}, "
                         f"t1={float(t1)}")  # fmt: skip
    if not (np.isfinite(values["rtol"]) and values["rtol"] > 0):
        raise ValueError(f"simulate: rtol must be finite and > 0, got {float(rtol)}")
    if not (np.isfinite(values["atol"]) and values["atol"] >= 0):
        raise ValueError(f"simulate: atol must be finite and >= 0, got {float(atol)}")


def simulate(
    scene,
    *,
    t1,
    t0=0.0,
    model=None,
    constraint=None,
    rtol=1e-6,
    atol=1e-8,
    solver=None,
    max_steps: int = 4096,
    ts=None,
    stop=None,
    throw: bool = False,
    planar: bool | None = None,
    dense: bool = True,
    save_velocities: bool = False,
    adjoint=None,
    on_overlap: str = "stop",
    contact=None,
) -> Trajectory:
    """Trajectory of the mobile spheres, dx/dt = U(x, t) (SPEC section 3).

    A diffrax ``diffeqsolve`` (default ``Tsit5``) with ``PIDController(rtol, atol)`` on the
    positions, velocities from :func:`jaxsd.velocities` (``model``, ``constraint``; the
    constraint's static-bed work done once per call), events for ``stop`` and the built-in
    overlap / non-finite stops. Compiled once per configuration: ``t0, t1, rtol, atol, ts``
    and the scene's arrays are traced, so changing them does not recompile.

    Arguments:
        scene: a :class:`jaxsd.Scene` (its ``mobile`` centres are the initial condition).
        t1, t0: end and start times.
        model, constraint: as for :func:`jaxsd.velocities`.
        rtol, atol: step-size controller tolerances on the positions.
        solver: a diffrax solver (default ``diffrax.Tsit5()``; ``Dopri5`` works too).
        max_steps: solver step limit (the run then ends with ``Result.max_steps_reached``).
        ts: save times (default: t0 and the end of the run).
        stop: a :class:`StopCondition` or a tuple of them (:class:`CrossPlane`,
            :class:`LeaveBox`, :class:`Trapped`).
        throw: raise (``eqx.error_if``) if the run did not end with ``successful`` or a user
            stop; default False: the code is in ``Trajectory.result`` (for sweeps).
        planar: integrate only x, y; default: when :meth:`Scene.is_planar` (concrete scenes
            only: a traced scene is integrated in 3-D unless ``planar=True`` is given).
        dense: keep the dense output (needed by :func:`jaxsd.waiting_time`).
        save_velocities: also return velocities and gluing forces at ``ts``.
        adjoint: a diffrax adjoint (default ``RecursiveCheckpointAdjoint``; ``jax.grad`` of a
            trajectory works with the direct constraint methods).
        on_overlap: ``"stop"`` (default): end the run (``Result.overlap``) where a gap
            crosses ``-OVERLAP_TOLERANCE``; ``"continue"``: carry on (the lubrication stays
            clamped at ``LUBRICATION_GAP_CUTOFF``) and count the steps beyond the tolerance
            in ``Trajectory.overlap_steps_beyond_tolerance``.
        contact: a contact model (e.g. :class:`jaxsd.Repulsion`: short-range repulsion
            between surfaces, added to the mobile spheres' external force at every
            evaluation); None (default): the lubrication clamp and ``on_overlap`` alone.

    Returns:
        :class:`Trajectory`.

    Batches: ``jax.vmap`` over a function that builds the scene and calls ``simulate``
    works (pass ``planar=True`` for planar sweeps); :func:`simulate_batch` does the common
    case (many initial positions, one bed, the bed factored once).
    """
    config = _config(scene, model, constraint, solver, stop, max_steps, planar, dense,
                     save_velocities, ts is not None, adjoint,
                     planar_ok=_planarity(scene), on_overlap=on_overlap,
                     contact=contact)  # fmt: skip
    t0, t1, rtol, atol, ts = _times(t0, t1, rtol, atol, ts)
    trajectory = _run(scene, scene.mobile, t0, t1, rtol, atol, ts, config)
    return _maybe_throw(trajectory, throw)


def simulate_batch(scene, mobile_positions, **kwargs) -> Trajectory:
    """:func:`simulate` for a batch of initial positions (B, n_mobile, 3) of the same scene,
    as one compiled, vmapped call (the bed factored once for the whole batch). Returns a
    :class:`Trajectory` whose leaves have a leading batch axis B; equal to a Python loop of
    :func:`simulate` over the batch."""
    positions = jnp.asarray(mobile_positions, dtype=float)
    if positions.ndim != 3 or positions.shape[1:] != scene.mobile.shape:
        raise ValueError(f"mobile_positions must have shape (B, {scene.n_mobile}, 3), got "
                         f"{positions.shape}")  # fmt: skip
    _check_starts(scene, positions)
    planar = kwargs.pop("planar", None)
    known, in_plane = _planarity(scene)
    if isinstance(positions, jax.core.Tracer):
        known = False
    else:
        in_plane = in_plane and bool(np.all(np.asarray(positions)[..., 2] == 0.0))
    planar_ok = (known, in_plane)
    throw = kwargs.pop("throw", False)
    t1 = kwargs.pop("t1")
    config = _config(scene, kwargs.pop("model", None), kwargs.pop("constraint", None),
                     kwargs.pop("solver", None), kwargs.pop("stop", None),
                     kwargs.pop("max_steps", 4096), planar, kwargs.pop("dense", True),
                     kwargs.pop("save_velocities", False), kwargs.get("ts") is not None,
                     kwargs.pop("adjoint", None), planar_ok,
                     kwargs.pop("on_overlap", "stop"), kwargs.pop("contact", None))  # fmt: skip
    t0, t1, rtol, atol, ts = _times(kwargs.pop("t0", 0.0), t1, kwargs.pop("rtol", 1e-6),
                                    kwargs.pop("atol", 1e-8), kwargs.pop("ts", None))  # fmt: skip
    if kwargs:
        raise TypeError(f"simulate_batch got unexpected arguments {sorted(kwargs)}")
    trajectory = _run_batch(scene, positions, t0, t1, rtol, atol, ts, config)
    return _maybe_throw(trajectory, throw)


def _check_starts(scene, positions) -> None:
    """For a concrete batch of starting positions, the Scene's own checks (finite; no
    sphere given twice; no overlap beyond ``OVERLAP_TOLERANCE``), vectorised over the batch
    (the bed itself was checked when the scene was built), naming the batch index."""
    from ._scene import Scene, _is_concrete

    if not isinstance(scene, Scene) or not _is_concrete(positions, scene.fixed, scene.radius):
        return
    starts = np.asarray(positions)
    finite = np.all(np.isfinite(starts), axis=(1, 2))
    if not np.all(finite):
        raise ValueError(f"mobile_positions[{int(np.argmin(finite))}] has a non-finite value")
    n = scene.n_mobile
    radius = np.asarray(scene.radius)
    others = np.concatenate(
        [starts, np.broadcast_to(np.asarray(scene.fixed_position(0.0)), (len(starts),) +
                                 scene.fixed.shape)], axis=1)  # fmt: skip
    distance = np.linalg.norm(starts[:, :, None, :] - others[:, None, :, :], axis=-1)
    gap = 2.0 * distance / (radius[:n, None] + radius[None, :]) - 2.0  # (B, n, n + m)
    pair = np.arange(len(radius))[None, :] > np.arange(n)[:, None]  # pairs i < j
    bad = pair[None] & (gap < -OVERLAP_TOLERANCE)
    if np.any(bad):
        b, i, j = (int(k) for k in np.argwhere(bad)[0])
        other = f"mobile sphere {j}" if j < n else f"fixed sphere {j - n}"
        raise ValueError(
            f"mobile_positions[{b}]: mobile sphere {i} and {other} overlap by "
            f"{-gap[b, i, j]:.3g} radii (tolerance {OVERLAP_TOLERANCE:g})"
        )


def _maybe_throw(trajectory: Trajectory, throw: bool) -> Trajectory:
    if not throw:
        return trajectory
    bad = (trajectory.result != Result.successful) & (trajectory.result != Result.event)
    return eqx.error_if(trajectory, jnp.any(bad), "simulate: the run failed (see .result)")
