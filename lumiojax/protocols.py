"""The one trajectory protocol: anything with a span and a state.

Every object that hands a spacecraft or observer state to the rest of lumiojax implements
`TrajectoryLike`: `Trajectory` and `LinearTrajectory` (`lumiojax.propagation`), the LUMIO
reference (`trajectory.reference.ReferenceTrajectory`), a trajectory read from a file
(`trajectory.external.FileTrajectory`) and a ground site (`observers.GroundObserver`, whose span
is that of its Earth orientation tables). Consumers (measurements, occultation search, study)
take a `TrajectoryLike` and read its span with `span`, never by probing attributes.

**Protocol:**

- `t0`, `t1`: the span [TDB s past J2000] over which `state` is valid (scalars; JAX arrays
  are fine, and may be traced inside a transformation);
- `state(t)`: the geocentric ICRF state (km, km/s) at one epoch `t` [TDB s], jittable,
  vmappable over `t` and differentiable.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import jax

__all__ = ["TrajectoryLike", "span", "check_trajectory", "identity_hash"]


@runtime_checkable
class TrajectoryLike(Protocol):
    """A span ``[t0, t1]`` [TDB s] and a geocentric ICRF `state(t)` (km, km/s) within it."""

    t0: object
    t1: object

    def state(self, t): ...


def identity_hash(self) -> int:
    """Hash by identity, for the trajectory classes (``__hash__ = identity_hash``).

    An `equinox.Module` hashes its fields, and a trajectory's fields are arrays, which have no
    hash; ``traj.state`` is an `equinox` bound method that hashes its module, so
    ``jax.jit(traj.state)`` failed with ``unhashable type: ArrayImpl``. With this hash it compiles
    `state` with the trajectory's arrays as constants, as ``jax.jit(lambda t: traj.state(t))``
    does. Equality stays equinox's (equal trees); two equal trajectories hash differently,
    which only costs a cache miss.
    """
    return id(self)


def check_trajectory(obj, what: str = "trajectory") -> TrajectoryLike:
    """`obj` if it implements `TrajectoryLike`, else a `TypeError` that says what is missing."""
    missing = [a for a in ("t0", "t1", "state") if not hasattr(obj, a)]
    if missing or not callable(getattr(obj, "state", None)):
        raise TypeError(
            f"{what} must implement lumiojax.protocols.TrajectoryLike (attributes t0, t1 and a "
            f"method state(t)); {type(obj).__name__} lacks {', '.join(missing) or 'state()'}. "
            "Use lumiojax.propagate(...), a trajectory from lumiojax.trajectory.external, or a "
            "GroundObserver"
        )
    return obj


def span(traj: TrajectoryLike) -> tuple[float, float] | None:
    """The span ``(t0, t1)`` of `traj` as Python floats, or None while it is traced (inside a
    transformation, where a host-side check cannot read it)."""
    check_trajectory(traj)
    try:
        return float(traj.t0), float(traj.t1)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return None
