"""Types and extension points of the public API.

* The option enums (``Level``, ``OnOverlap``, ``Direction``): members and plain values are
  the same option (equal, same hash, same compiled function), print and serialise as the
  plain value; anything else is refused naming the valid values.
* The abstract bases (``AbstractModel``, ``AbstractConstraint``, ``AbstractContact``,
  ``AbstractStopCondition``): cannot be instantiated, a subclass missing a method or an
  attribute cannot either, and user subclasses work where the built-in strategies go
  (checked against exact free-draining answers: velocity U^inf + F / (6 pi a)).
* ``simulate_batch`` has ``simulate``'s keyword arguments, defaults and annotations.
* The jaxtyping shapes of the public signatures and fields resolve (``typing.get_type_hints``).
"""

import inspect
import json
import math
import typing

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsd
from jaxsd import (
    AbstractConstraint,
    AbstractContact,
    AbstractModel,
    AbstractStopCondition,
    CrossPlane,
    DirectElimination,
    Direction,
    GluingForces,
    Level,
    OnOverlap,
    Repulsion,
    RotnePragerYamakawa,
    Scene,
    StokesDrag,
    StokesianDynamics,
)

# -- option enums -----------------------------------------------------------------------

MEMBERS = [(Level.F, "F"), (Level.FT, "FT"), (Level.FTS, "FTS"), (OnOverlap.STOP, "stop"),
           (OnOverlap.CONTINUE, "continue"), (Direction.INCREASING, 1),
           (Direction.DECREASING, -1), (Direction.EITHER, 0)]  # fmt: skip


@pytest.mark.parametrize("member, value", MEMBERS, ids=[m.name for m, _ in MEMBERS])
def test_members_are_their_plain_values(member, value):
    assert member == value and hash(member) == hash(value)
    assert {value: "found"}[member] == "found"  # dictionary look-ups keyed by plain values
    assert type(member).convert(value, "x") is member
    assert type(member).convert(member, "x") is member
    assert str(member) == f"{member}" == str(value)
    assert json.dumps(member) == json.dumps(value)
    assert repr(member) == repr(value)  # reprs of models and stops read as before


@pytest.mark.parametrize(
    "enum, bad, message",
    [
        (Level, "fts", r"level must be 'F', 'FT' or 'FTS' \(jaxsd.Level\), got 'fts'"),
        (Level, 3, r"got 3"),
        (Level, ["F"], r"got \['F'\]"),
        (OnOverlap, "ignore", r"must be 'stop' or 'continue' \(jaxsd.OnOverlap\), got 'ignore'"),
        (Direction, 2, r"must be -1, 0 or \+1 \(jaxsd.Direction\), got 2"),
        # diffrax's event directions are True (up) / False (down); False == 0 would mean
        # "either way" here, so bools are refused rather than read as integers.
        (Direction, False, r"got False"),
        (Direction, True, r"got True"),
    ],
)
def test_enum_conversion_names_the_valid_values(enum, bad, message):
    what = {Level: "level", OnOverlap: "on_overlap", Direction: "direction"}[enum]
    with pytest.raises(ValueError, match=message):
        enum.convert(bad, what)


def test_levels_of_the_models():
    for level in ("F", "FT", "FTS"):
        by_string, by_member = StokesianDynamics(level=level), StokesianDynamics(level=Level(level))
        assert by_string.level is Level(level) and by_member.level is Level(level)
        # Equal and equally hashed: one compiled function for both spellings.
        assert by_string == by_member and hash(by_string) == hash(by_member)
        assert eqx.tree_equal(by_string, by_member)
    assert StokesianDynamics().level is Level.FTS
    assert RotnePragerYamakawa().level is Level.F and StokesDrag().level is Level.FT
    assert jaxsd._models.LEVEL_SIZE[StokesianDynamics().level] == 11
    with pytest.raises(ValueError, match=r"level must be 'F', 'FT' or 'FTS'"):
        StokesianDynamics(level="FTT")
    # Printed as with plain strings (experiment summaries record repr(model)).
    model = StokesianDynamics(level=Level.F, lubrication=False)
    assert repr(model) == "StokesianDynamics(level='F', lubrication=False)"


def test_crossplane_direction():
    for value, member, event in ((1, Direction.INCREASING, True),
                                 (-1, Direction.DECREASING, False),
                                 (0, Direction.EITHER, None)):  # fmt: skip
        for given in (value, member, float(value)):
            plane = CrossPlane(x=1.0, sphere=0, direction=given)
            assert plane.direction is member and plane.event_direction is event
    assert CrossPlane(x=1.0).direction is Direction.INCREASING
    assert CrossPlane(x=1.0, direction=-1) == CrossPlane(x=1.0, direction=Direction.DECREASING)
    assert repr(CrossPlane(x=1.0, direction=Direction.DECREASING)).endswith("direction=-1)")


def test_on_overlap_reaches_the_solve_as_given(monkeypatch):
    """Strings and members configure the same solve (captured before compiling)."""
    seen = []

    def capture(scene, cache, mobile, t0, t1, rtol, atol, ts, config):
        seen.append(config)
        raise _Captured

    monkeypatch.setattr(jaxsd._dynamics, "_bed_cache", lambda *args: None)
    monkeypatch.setattr(jaxsd._dynamics, "_run", capture)
    scene = Scene([[-5.0, 0.5, 0.0]], [[0.0, 0.0, 0.0]])
    for on_overlap in ("stop", OnOverlap.STOP, "continue", OnOverlap.CONTINUE):
        with pytest.raises(_Captured):
            jaxsd.simulate(scene, t1=1.0, model=StokesDrag(), on_overlap=on_overlap)
    assert [c.stop_on_overlap for c in seen] == [True, True, False, False]
    assert seen[0] == seen[1] and seen[2] == seen[3]


class _Captured(Exception):
    pass


# -- abstract bases ---------------------------------------------------------------------


def test_bases_are_exported_and_abstract():
    assert jaxsd._stops.StopCondition is AbstractStopCondition  # the former name
    bases = {
        AbstractModel: (StokesianDynamics, RotnePragerYamakawa, StokesDrag),
        AbstractConstraint: (DirectElimination, GluingForces, jaxsd._constraint.DenseElimination),
        AbstractContact: (Repulsion,),
        AbstractStopCondition: (CrossPlane, jaxsd.LeaveBox, jaxsd.Trapped),
    }
    for base, concrete in bases.items():
        assert issubclass(base, eqx.Module)
        with pytest.raises(TypeError, match="abstract"):
            base()
        for cls in concrete:
            assert issubclass(cls, base)


def test_a_subclass_must_give_every_abstract_member():
    class NoInteractions(AbstractModel):
        level: Level = Level.FT
        lubrication: bool = False
        lubrication_range: float = 0.0
        lubrication_cutoff: float = 1e-5

    class NoSolve(AbstractConstraint):
        pass

    class NoForce(AbstractContact):
        pass

    class NoSphere(AbstractStopCondition):
        def cond_fn(self, embed):
            return lambda t, y, args, **kwargs: 1.0

    for cls, missing in ((NoInteractions, "interactions"), (NoSolve, "solve"),
                         (NoForce, "force"), (NoSphere, "sphere")):  # fmt: skip
        with pytest.raises(TypeError, match=missing):
            cls()


class FreeDraining(AbstractModel):
    """A user's model: every sphere feels its own drag only (as StokesDrag)."""

    level: Level = eqx.field(static=True, default=Level.FT)
    lubrication: bool = eqx.field(static=True, default=False)
    lubrication_range: float = eqx.field(static=True, default=0.0)
    lubrication_cutoff: float = eqx.field(static=True, default=1e-5)
    interactions: bool = eqx.field(static=True, default=False)


class ConstantPush(AbstractContact):
    """A user's contact model: one constant force on every mobile sphere."""

    push: jnp.ndarray

    def force(self, scene, mobile, t=0.0):
        return jnp.broadcast_to(self.push, mobile.shape)


class PastPlane(AbstractStopCondition):
    """A user's stop condition: the first mobile sphere passes x = ``x``."""

    x: float
    sphere: int | None = None

    def cond_fn(self, embed):
        return lambda t, y, args, **kwargs: embed(y["position"])[0, 0] - self.x

    @property
    def event_direction(self):
        return True


def test_user_model_and_contact_in_velocities():
    # Free draining, no interactions: U = U^inf + F / (6 pi a) exactly, whatever the bed.
    scene = Scene([[-5.0, 0.5, 0.0]], [[0.0, 0.0, 0.0], [0.0, 3.0, 0.0]], radius=[2.0, 1.0, 1.0])
    out = jaxsd.velocities(
        scene, model=FreeDraining(), contact=ConstantPush(jnp.array([0.0, 3.0, 0.0]))
    )
    expected = np.array([[1.0, 3.0 / (6 * math.pi * 2.0), 0.0]])
    np.testing.assert_allclose(out.velocity, expected, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(out.angular_velocity, 0.0, atol=1e-15)
    # The bed holds itself: each fixed sphere's gluing force is minus its own drag.
    np.testing.assert_allclose(out.gluing_force, [[-6 * math.pi, 0, 0]] * 2, rtol=1e-14)


def test_user_model_without_interactions_in_resistance_matrix():
    # Dispatched on model.interactions, not on the class: a user's free-draining model gets
    # the block-diagonal single-sphere drag 6 pi a (translation), 8 pi a^3 (rotation).
    radius = np.array([2.0, 1.0])
    matrix = np.asarray(jaxsd.resistance_matrix([[0.0, 0.0, 0.0], [2.5, 0.0, 0.0]], radius,
                                                model=FreeDraining()))  # fmt: skip
    diagonal = np.concatenate([[6 * math.pi * a] * 3 + [8 * math.pi * a**3] * 3 for a in radius])
    np.testing.assert_allclose(matrix, np.diag(diagonal), rtol=1e-14, atol=1e-14)


def test_user_stop_condition_in_simulate():
    # Carried by the flow at speed 1 from x = -5: passes x = 3 at t = 8.
    scene = Scene([[-5.0, 0.5, 0.0]], [[0.0, 5.0, 0.0]])
    out = jaxsd.simulate(scene, t1=100.0, model=StokesDrag(), stop=PastPlane(3.0), dense=False)
    assert jaxsd.Result.name(out.result) == "event" and int(out.event) == 0
    np.testing.assert_allclose(out.t_end, 8.0, rtol=1e-10)
    np.testing.assert_allclose(out.position[-1, 0, 0], 3.0, rtol=1e-10)


def test_stop_sphere_is_checked_for_user_conditions():
    scene = Scene([[-5.0, 0.5, 0.0]], [[0.0, 5.0, 0.0]])
    with pytest.raises(ValueError, match=r"PastPlane\(sphere=3\) names mobile sphere 3"):
        jaxsd.simulate(scene, t1=1.0, model=StokesDrag(), stop=PastPlane(3.0, sphere=3))
    with pytest.raises(TypeError, match="stop must be a stop condition"):
        jaxsd.simulate(scene, t1=1.0, model=StokesDrag(), stop="plane")


# -- signatures and shapes --------------------------------------------------------------


def test_simulate_batch_shares_simulate_signature():
    single = inspect.signature(jaxsd.simulate).parameters
    batch = inspect.signature(jaxsd.simulate_batch).parameters
    keywords = [p for p in single.values() if p.kind is inspect.Parameter.KEYWORD_ONLY]
    # Every keyword of simulate, in its order and with its default, then the batch's own:
    # batch_size ("auto": groups of a few members on a CPU, one vmap elsewhere).
    batch_keywords = [p for p in batch.values() if p.kind is inspect.Parameter.KEYWORD_ONLY]
    assert batch_keywords[:-1] == keywords
    assert batch_keywords[-1].name == "batch_size" and batch_keywords[-1].default == "auto"
    assert not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in batch.values())
    assert list(batch)[:2] == ["scene", "mobile_positions"]
    assert single["t1"].default is inspect.Parameter.empty  # required in both
    assert single["on_overlap"].default is OnOverlap.STOP
    assert (single["rtol"].default, single["atol"].default) == (1e-6, 1e-8)
    assert single["max_steps"].default == 4096


def _dims(hint):
    """The jaxtyping dimension strings of an annotation (also inside unions)."""
    if hasattr(hint, "dim_str"):
        return {hint.dim_str}
    return set().union(*(_dims(arg) for arg in typing.get_args(hint)))


@pytest.mark.parametrize(
    "obj, name, dims",
    [
        (jaxsd.Scene, "mobile", {"n 3"}),
        (jaxsd.Scene, "fixed", {"m 3"}),
        (jaxsd.Scene, "radius", {"N"}),
        (jaxsd.Scene.__init__, "radius", {"", "N"}),
        (jaxsd.Velocities, "velocity", {"n 3"}),
        (jaxsd.Velocities, "gluing_force", {"m 3"}),
        (jaxsd.Trajectory, "ts", {"*batch T"}),
        (jaxsd.Trajectory, "position", {"*batch T n 3"}),
        (jaxsd.Trajectory, "gluing_force", {"*batch T m 3"}),
        (jaxsd.Trajectory, "t_end", {"*batch"}),
        (jaxsd.velocities, "guess", {"m q"}),
        (jaxsd.simulate, "ts", {"T"}),
        (jaxsd.simulate_batch, "mobile_positions", {"B n 3"}),
        (jaxsd.resistance_matrix, "position", {"count 3"}),
        (jaxsd.resistance_matrix, "return", {"6*N 6*N"}),
        (jaxsd.resistance_scalars, "s", {"*shape"}),
        (jaxsd.waiting_time, "return", {"*batch"}),
    ],
    ids=lambda v: getattr(v, "__qualname__", str(v)),
)
def test_public_shapes(obj, name, dims):
    assert _dims(typing.get_type_hints(obj)[name]) == dims


def test_option_annotations():
    hints = typing.get_type_hints(jaxsd.simulate)
    assert set(typing.get_args(hints["on_overlap"])) >= {OnOverlap}
    assert typing.get_type_hints(StokesianDynamics)["level"] is Level
    assert typing.get_type_hints(CrossPlane)["direction"] is Direction
