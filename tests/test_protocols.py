"""The one trajectory protocol (`lumiojax.protocols`) and the one solver-options object.

Every trajectory-like class is a `TrajectoryLike`, `span` reads its floats, `check_trajectory`
says what an object lacks; `SolverOptions` holds the former defaults and refuses bad values.
"""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lumiojax as lj
from lumiojax.dynamics import Dynamics
from lumiojax.frames import EarthOrientation
from lumiojax.observers import GroundObserver
from lumiojax.propagation import LinearTrajectory, SolverOptions, Trajectory, linearised, propagate
from lumiojax.protocols import TrajectoryLike, check_trajectory, span
from lumiojax.time import tdb
from lumiojax.trajectory.cr3bp import CR3BP_OPTIONS
from lumiojax.trajectory.external import FIT_OPTIONS, FileTrajectory
from lumiojax.trajectory.reference import ReferenceTrajectory

T0 = tdb("2028-01-01T00:00:00")
HOURS = 3 * 3600.0


@pytest.fixture(scope="module")
def arc(eph):
    # A few hours of a state near EML2 in point masses: cheap to compile and to integrate.
    m = np.asarray(eph.state("moon", T0, "earth"))
    k = 1.0 + 61_350.0 / np.linalg.norm(m[:3])
    return Dynamics(eph, third_bodies=("moon",), relativity=False), jnp.asarray(k * m)


@pytest.fixture(scope="module")
def trajectories(arc):
    dyn, y0 = arc
    traj = propagate(dyn, y0, T0, T0 + HOURS)
    lin, _ = linearised(dyn, y0, T0, T0 + HOURS, wrt=[])
    epochs = T0 + np.linspace(0.0, HOURS, 4)
    states = np.asarray(traj.states(epochs))
    ref = ReferenceTrajectory(jnp.asarray(epochs), jnp.asarray(states), jnp.zeros(4),
                              jnp.asarray(epochs[[0, -1]]), jnp.asarray(states[[0, -1]]), (),
                              "{}", "{}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # EOP extrapolation past the IERS predictions
        eo = EarthOrientation.build(T0, T0 + 2 * 86400.0)
    return {
        "Trajectory": (traj, (T0, T0 + HOURS)),
        "LinearTrajectory": (lin, (T0, T0 + HOURS)),
        "ReferenceTrajectory": (ref, (epochs[0], epochs[-1])),
        "FileTrajectory": (FileTrajectory(epochs, states, "test"), (epochs[0], epochs[-1])),
        "GroundObserver": (GroundObserver(52.0, 4.4, 0.0, eo), (eo.t_start, eo.t_stop)),
    }


@pytest.mark.parametrize("name", ["Trajectory", "LinearTrajectory", "ReferenceTrajectory",
                                  "FileTrajectory", "GroundObserver"])
def test_every_trajectory_is_trajectory_like(trajectories, name):
    traj, (a, b) = trajectories[name]
    assert type(traj).__name__ == name
    assert isinstance(traj, TrajectoryLike)
    assert check_trajectory(traj) is traj
    got = span(traj)
    assert all(type(x) is float for x in got)
    assert got == (float(a), float(b))
    # The state at the span's ends is the geocentric ICRF (6,) state.
    for t in got:
        assert np.asarray(traj.state(t)).shape == (6,)
    assert np.all(np.isfinite(np.asarray(traj.state(0.5 * (got[0] + got[1])))))


@pytest.mark.parametrize("name", ["Trajectory", "LinearTrajectory", "ReferenceTrajectory",
                                  "FileTrajectory", "GroundObserver"])
def test_jax_jit_of_the_bound_state(trajectories, name):
    # Issue 21: jax.jit(traj.state) failed with "unhashable type: ArrayImpl" (an equinox bound
    # method hashes its module's array fields). It now compiles with the arrays as constants,
    # like jax.jit(lambda t: traj.state(t)), and gives the eager state (to rounding: XLA fuses
    # the compiled arithmetic differently).
    traj, (a, b) = trajectories[name]
    t = 0.5 * (float(a) + float(b))
    np.testing.assert_allclose(np.asarray(jax.jit(traj.state)(t)), np.asarray(traj.state(t)),
                               rtol=1e-12, atol=0)
    assert hash(traj) == hash(traj) and hash(traj.state) == hash(traj.state)


def test_propagated_classes(trajectories):
    assert isinstance(trajectories["Trajectory"][0], Trajectory)
    assert isinstance(trajectories["LinearTrajectory"][0], LinearTrajectory)


def test_span_is_none_while_traced(trajectories):
    traj = trajectories["Trajectory"][0]
    seen = []

    @jax.jit
    def f(tr):
        seen.append(span(tr))
        return tr.state(tr.t0)

    f(traj)
    assert seen == [None]


def test_check_trajectory_names_what_is_missing():
    class NoState:
        t0, t1 = 0.0, 1.0

    class Nothing:
        pass

    class StateNotCallable:
        t0, t1, state = 0.0, 1.0, 3.0

    assert not isinstance(NoState(), TrajectoryLike)
    with pytest.raises(TypeError, match="NoState lacks state"):
        check_trajectory(NoState())
    with pytest.raises(TypeError, match="lacks t0, t1, state"):
        span(Nothing())
    with pytest.raises(TypeError, match=r"lacks state\(\)"):
        check_trajectory(StateNotCallable(), "observer")


# -- SolverOptions -------------------------------------------------------------------------------
def test_solver_options_defaults_and_named_instances():
    o = lj.SolverOptions()
    assert (o.rtol, o.atol, o.dt0, o.max_steps, o.solver) == (1e-12, 1e-12, 60.0, 4096, None)
    assert type(o.diffrax_solver).__name__ == "Dopri8"
    assert hash(o) == hash(SolverOptions()) and o == SolverOptions()
    assert (CR3BP_OPTIONS.rtol, CR3BP_OPTIONS.atol, CR3BP_OPTIONS.dt0,
            CR3BP_OPTIONS.max_steps) == (1e-13, 1e-13, None, 100_000)
    assert (FIT_OPTIONS.rtol, FIT_OPTIONS.atol, FIT_OPTIONS.dt0,
            FIT_OPTIONS.max_steps) == (1e-10, 1e-10, 60.0, 16384)
    r = o.replace(max_steps=10)
    assert (r.max_steps, r.rtol) == (10, 1e-12) and o.max_steps == 4096
    a = o.with_array_tolerances()
    assert isinstance(a.rtol, jax.Array) and float(a.rtol) == 1e-12


@pytest.mark.parametrize("kwargs, match", [
    ({"rtol": -1.0, "atol": -1.0}, "rtol must be a positive finite number"),
    ({"atol": 0.0}, "atol must be a positive finite number"),
    ({"rtol": float("nan")}, "rtol must be a positive finite number"),
    ({"rtol": float("inf")}, "rtol must be a positive finite number"),
    ({"rtol": "1e-12"}, "rtol must be"),
    ({"atol": None}, "atol must be"),
    ({"rtol": np.ones(2)}, "rtol must be"),
    ({"max_steps": 0}, "max_steps must be a positive integer"),
    ({"max_steps": 100.0}, "max_steps must be a positive integer"),
    ({"max_steps": True}, "max_steps must be a positive integer"),
    ({"dt0": -60.0}, "dt0 must be a positive"),
    ({"solver": "dopri8"}, "solver must be a diffrax solver"),
])
def test_solver_options_refuses_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SolverOptions(**kwargs)


def test_solver_options_replace_refuses_unknown_fields():
    with pytest.raises(ValueError, match="no field"):
        SolverOptions().replace(tol=1e-9)
