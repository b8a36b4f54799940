"""Bad input gets a clear error naming the problem, before compilation (SPEC section 8).

Cases already covered elsewhere are not repeated: Scene shapes, non-finite values, radius
<= 0, a fixed sphere given twice, a mobile sphere inside a fixed one and no mobile sphere
(tests/test_scene.py); resistance_matrix shapes, NaN, radii, pairs and the model level
(tests/test_resistance.py::test_input_errors, ::test_model_validation); simulate_batch
shapes, planar, stop conditions (tests/test_dynamics.py); waiting_time arguments
(tests/test_analysis.py). This file adds the rest of the list in SPEC section 8 and the
arguments of velocities / simulate that are checked before tracing.

Decisions (the spec is silent):

* No mobile sphere: a :class:`Scene` cannot be built without one (test_scene), so
  ``velocities`` and ``simulate`` never see such a scene; the resistance of a bed alone is
  ``resistance_matrix``.
* Zero flow, no force, no prescribed motion, no contact model: a warning (every velocity is
  zero, which is a valid answer, e.g. as a baseline), not an error.
* x64 off: float32 is allowed (the benchmarks compare it) but never silent: building a scene
  or an eager ``resistance_matrix`` warns (where float32 fails: tests/test_extremes.py).
"""

import json
import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

import jaxsd
from jaxsd import Repulsion, Scene, StokesDrag, simulate, velocities

TWO = dict(mobile=[[-5.0, 0.5, 0.0]], fixed=[[0.0, 0.0, 0.0]])


@pytest.mark.parametrize(
    "kwargs, message",
    [
        # A mobile sphere on a fixed sphere's centre, and two mobile spheres in one place.
        (dict(mobile=[[1.0, 2.0, 0.0]], fixed=[[0.0, 0.0, 0.0], [1.0, 2.0, 0.0]]),
         r"Scene: mobile sphere 0 and fixed sphere 1 are the same sphere \(centre \[1.0, 2.0"),
        (dict(mobile=[[0.0, 0.0, 5.0], [-5.0, 0.0, 0.0], [0.0, 0.0, 5.0]]),
         "Scene: mobile sphere 0 and mobile sphere 2 are the same sphere"),
        # A mobile sphere entirely inside a larger fixed one (polydisperse).
        (dict(mobile=[[0.5, 0.0, 0.0]], fixed=[[0.0, 0.0, 0.0]], radius=[0.2, 3.0]),
         "Scene: mobile sphere 0 and fixed sphere 0 overlap by 1.69 radii"),
        # Empty scenes.
        (dict(mobile=[]), r"at least one mobile sphere \(mobile has shape \(0, 3\)\)"),
        (dict(mobile=None, fixed=[[0.0, 0.0, 0.0]]), "at least one mobile sphere"),
        (dict(mobile=np.zeros((1, 3, 1))), r"mobile must have shape \(count, 3\), got \(1, 3, 1\)"),
        (dict(mobile=[[0.0, 0.0, 0.0]], external_torque=[1.0, 0.0, 0.0]),
         r"external_torque must have shape \(1, 3\)"),
    ],
)  # fmt: skip
def test_scene_errors_name_the_spheres(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Scene(**kwargs)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_loads_are_errors(bad):
    with pytest.raises(
        ValueError, match=r"external_force has a non-finite value at index \(0, 1\)"
    ):
        Scene(**TWO, external_force=[[0.0, bad, 0.0]])
    with pytest.raises(ValueError, match="external_torque has a non-finite value"):
        Scene(**TWO, external_torque=[[bad, 0.0, 0.0]])


@pytest.mark.parametrize("run", ["velocities", "simulate"])
def test_wrong_kinds_of_arguments(run):
    # Checked before tracing: a TypeError naming the argument, not an error from deep inside.
    scene = Scene(**TWO)

    def call(*args, **kwargs):
        if run == "velocities":
            return velocities(*args, **kwargs)
        return simulate(*args, t1=1.0, **kwargs)

    with pytest.raises(TypeError, match="model must be StokesianDynamics"):
        call(scene, model="FTS")
    with pytest.raises(TypeError, match="constraint must be DirectElimination"):
        call(scene, constraint="direct")
    with pytest.raises(TypeError, match="contact must be None or a contact model"):
        call(scene, contact="repulsion")
    with pytest.raises(TypeError, match=f"{run}: scene must be a jaxsd.Scene, got ndarray"):
        call(np.zeros((1, 3)))


def test_simulate_times_and_tolerances():
    scene = Scene(**TWO)
    for kwargs, message in [
        (dict(t1=np.nan), "t1 not NaN"),
        (dict(t1=1.0, t0=np.inf), "t0 must be finite"),
        (dict(t1=-1.0), "t1 must be greater than t0"),
        (dict(t1=0.0), "t1 must be greater than t0"),
        (dict(t1=1.0, rtol=0.0), "rtol must be finite and > 0"),
        (dict(t1=1.0, atol=-1e-8), "atol must be finite and >= 0"),
        (dict(t1=np.ones(2)), "t1 must be a scalar"),
        (dict(t1=1.0, max_steps=0), "max_steps must be a positive int"),
        (dict(t1=1.0, on_overlap="ignore"), "on_overlap must be 'stop' or 'continue'"),
    ]:
        with pytest.raises(ValueError, match=message):
            simulate(scene, model=StokesDrag(), **kwargs)
    with pytest.raises(TypeError, match="solver must be a diffrax solver"):
        simulate(scene, t1=1.0, solver="tsit5")
    # t1 = inf is allowed (run until a stop condition or max_steps).
    out = simulate(scene, t1=np.inf, model=StokesDrag(), max_steps=4)
    assert jaxsd.Result.name(out.result) == "max_steps_reached"
    assert np.all(np.isfinite(np.asarray(out.position)))


def test_repulsion_arguments():
    for kwargs, error, message in [
        (dict(strength=-1.0, range=1e-4), ValueError, "strength must be >= 0, got -1.0"),
        (dict(strength=1.0, range=0.0), ValueError, "range must be > 0, got 0.0"),
        (dict(strength=np.nan, range=1e-4), ValueError, "strength must be finite"),
        (dict(strength=1.0, range=np.inf), ValueError, "range must be finite"),
        (dict(strength=[1.0, 2.0], range=1e-4), ValueError, r"strength must be a scalar"),
        (dict(strength=1.0, range=1e-4, cutoff=-2.0), ValueError, "cutoff must be finite"),
        (dict(strength=1.0, range=1e-4, cutoff="20"), TypeError, "cutoff must be a number"),
    ]:
        with pytest.raises(error, match=message):
            Repulsion(**kwargs)


def test_zero_drive_warns_and_gives_zero_velocities():
    still = Scene(**TWO, flow=(0.0, 0.0, 0.0))
    with pytest.warns(UserWarning, match="velocities: nothing drives the flow"):
        v = velocities(still, model=StokesDrag())
    assert np.all(np.asarray(v.velocity) == 0.0) and np.all(np.asarray(v.gluing_force) == 0.0)
    with pytest.warns(UserWarning, match="simulate: nothing drives the flow"):
        simulate(still, t1=1.0, model=StokesDrag())
    # Anything that drives the flow silences it: a force, a prescribed motion, a contact.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        velocities(Scene(**TWO, flow=(0.0, 0.0, 0.0), external_force=[[1.0, 0, 0]]),
                   model=StokesDrag())  # fmt: skip
        velocities(Scene(**TWO, flow=(0.0, 0.0, 0.0), motions=jaxsd.Oscillation(0, 1.0, 0.1)),
                   model=StokesDrag())  # fmt: skip
        velocities(still, model=StokesDrag(), contact=Repulsion(1.0, 1e-3))
        velocities(Scene(**TWO), model=StokesDrag())


FLOAT32_SCRIPT = textwrap.dedent(
    """
    import json, warnings
    import numpy as np
    import jax
    import jaxsd
    out = {"x64": bool(jax.config.jax_enable_x64)}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = jaxsd.Scene(mobile=np.array([[-5.0, 0.5, 0.0]]), fixed=[[0.0, 0.0, 0.0]])
        r = jaxsd.resistance_matrix(np.array([[0.0, 0, 0], [3.0, 0, 0]]))
    out["warnings"] = [str(w.message) for w in caught]
    out["dtypes"] = [str(scene.mobile.dtype), str(r.dtype)]
    print(json.dumps(out))
    """
)


def test_x64_off_is_not_silent():
    # A fresh interpreter without x64 (tests/conftest.py switches it on in this one).
    env = dict(os.environ, JAX_ENABLE_X64="0")
    run = subprocess.run([sys.executable, "-c", FLOAT32_SCRIPT], env=env, capture_output=True,
                         text=True, timeout=300)  # fmt: skip
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["x64"] is False and out["dtypes"] == ["float32", "float32"]
    ours = [w for w in out["warnings"] if w.startswith("jaxsd: jax_enable_x64 is off")]
    assert len(ours) == 2, out["warnings"]  # one from Scene, one from resistance_matrix
