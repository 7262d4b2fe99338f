r"""The event time t* of an occultation: bisection on a bracket, and its IFT derivative.

`solve_bracket` finds the root of an event function in a bracket (shared with the search's
refinement); `event_time` wraps it in a custom JVP by the implicit function theorem, and
`occultation_time` applies it to `lumiojax.occultation.event_function`.

**Grazing events.** At a crossing, $|\dot E| = w\,a/\xi$ for a relative transverse speed $w$
and a chord half-length $a$; the timing carries information $\propto |\dot E|$: a 100 m limb
error (the paper's a priori Moon-shape sigma) is $0.1/|\dot E|$ s of timing. Below
`GRAZE_THRESHOLD` = 1e-3 km/s that is > 100 s, a hundred times the paper's 1 s noise, and the
linearisation $dt^*/dp = -(\partial E/\partial p)/\dot E$ is meaningless; such events are
flagged (`Events.grazing`) and left out (`Events.mask`), and `event_time` gives them a zero
tangent and ``valid = False`` instead of dividing by ~0.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float

from .. import checks
from .._types import TDB
from ..stars import Star
from .geometry import packed_event_function

__all__ = ["EventTime", "event_time", "occultation_time", "solve_bracket", "GRAZE_THRESHOLD"]

#: |dE/dt| [km/s] below which an event is grazing (see the module docstring).
GRAZE_THRESHOLD = 1e-3
#: Bisection tolerance, both in the bracket width [s] and in the slope-normalised residual [s].
#: 2e-7 s puts the midpoint within 1e-7 s of the root, next to the 1.2e-7 s float64 epoch floor.
_ROOT_ATOL = 2e-7
_ROOT_MAX_STEPS = 100


def solve_bracket(fn, args, lower, upper, *, ends=None, slope_in_loop: bool = False):
    """Root of fn(t, args) in [lower, upper] by bisection; (t, dE/dt, converged, E(lower)).

    `ends`: (E(lower), E(upper)) where the caller has them (the search does), else evaluated
    here. `slope_in_loop`: take dE/dt from a JVP inside the bisection's own evaluations, at the
    last midpoint evaluated (within the 2e-7 s tolerance of t: a relative change of dE/dt of
    |Ë/Ė| · 2e-7 s, ~1e-10 for an occultation), instead of a separate JVP at t: one copy of fn
    in the compiled program instead of two, for the search's refinement.
    """
    width = upper - lower
    if ends is None:
        # Both ends in one vmapped evaluation: one copy of fn in the program, not two.
        e_lo, e_hi = jax.vmap(fn, in_axes=(0, None))(jnp.stack([lower, upper]), args)
    else:
        e_lo, e_hi = ends
    ok = (e_lo > 0.0) != (e_hi > 0.0)
    slope = e_hi - e_lo
    slope = jnp.where(ok & (slope != 0.0), slope / width, 1.0)

    # Divided by the secant slope the residual is increasing and measured in seconds, so one
    # tolerance serves both of Bisection's tests. A bracket with no sign change gets a dummy
    # residual (root at the midpoint) rather than an error, so padded slots run under vmap.
    def residual(s, a):
        if slope_in_loop:
            e, de = jax.jvp(lambda τ: fn(τ, a), (lower + s,), (jnp.ones_like(s),))
        else:
            e, de = fn(lower + s, a), None
        return jnp.where(ok, e / slope, s - 0.5 * width), de

    sol = optx.root_find(
        residual,
        optx.Bisection(rtol=0.0, atol=_ROOT_ATOL, flip=False),
        0.5 * width,
        args=args,
        options=dict(lower=jnp.zeros_like(width), upper=width),
        has_aux=True,
        max_steps=_ROOT_MAX_STEPS,
        throw=False,
    )
    t = lower + sol.value
    if slope_in_loop:
        dEdt = sol.aux
    else:
        dEdt = jax.jvp(lambda τ: fn(τ, args), (t,), (jnp.ones_like(t),))[1]
    converged = ok & (sol.result == optx.RESULTS.successful)
    return t, dEdt, converged, e_lo


@eqx.filter_custom_jvp
def _event_time_core(args, lower, upper, *, fn, graze_threshold):
    return solve_bracket(fn, args, lower, upper)[0]


@_event_time_core.def_jvp
def _event_time_core_jvp(primals, tangents, *, fn, graze_threshold):
    args, lower, upper = primals
    t_args = tangents[0]
    t, dEdt, _, _ = solve_bracket(fn, args, lower, upper)
    if t_args is None or not jax.tree_util.tree_leaves(t_args):
        return t, None
    # Implicit function theorem on E(t*(p), p) = 0: dt* = −(∂E/∂p · dp) / (∂E/∂t). The bracket
    # ends do not move the root, so their tangents play no part.
    _, dE = eqx.filter_jvp(lambda a: fn(t, a), (args,), (t_args,))
    steep = jnp.abs(dEdt) >= graze_threshold
    dt = jnp.where(steep, -dE / jnp.where(steep, dEdt, 1.0), 0.0)
    return t, dt


class EventTime(eqx.Module):
    """An event time found on a bracket.

    **Fields:** `t` [TDB s] (differentiable by the implicit function theorem); `dEdt` [km/s] at
    `t`; `valid`: the bracket held a sign change, bisection converged, and the event is not
    grazing (|dE/dt| ≥ the threshold). Where not valid, `t`'s tangent is zero.
    """

    t: Float[Array, ""]
    dEdt: Float[Array, ""]
    valid: Bool[Array, ""]


def event_time(
    fn,
    args,
    lower: TDB,
    upper: TDB,
    *,
    graze_threshold: float = GRAZE_THRESHOLD,
    throw: bool = False,
) -> EventTime:
    r"""The root $t^*$ of ``fn(t, args)`` in a bracket, differentiable in `args` by the IFT.

    The root is found by `optimistix.Bisection` (to 2e-7 s) on $[lower, upper]$, which must hold
    one sign change. Its derivative is, by the implicit function theorem,

    $$\frac{dt^*}{dp} = -\frac{\partial E/\partial p}{\partial E/\partial t}\Big|_{t^*},$$

    supplied as a custom JVP, so `jax.jacfwd` (and `jax.jacrev`) of anything built on $t^*$
    works, with respect to every floating-point array in `args` (e.g. a `Trajectory` built from
    an initial state, a Moon radius, a star's α and δ). Where $|\partial E/\partial t|$ <
    `graze_threshold` the tangent is set to zero and `valid` is False: no division by ~0.

    **Arguments:**

    - `fn`: ``fn(t, args) -> E`` [km], a pure function (static, module level is best).
    - `args`: a pytree of the parameters.
    - `lower`, `upper`: the bracket [TDB s], typically from `find_events` on a reference.
    - `graze_threshold`: [km/s], see the module docstring.
    - `throw`: raise (`eqx.error_if`) instead of returning ``valid = False``.

    **Returns:**

    An `EventTime`.
    """
    lower = jnp.asarray(lower, dtype=float)
    upper = jnp.asarray(upper, dtype=float)
    t = _event_time_core(args, lower, upper, fn=fn, graze_threshold=float(graze_threshold))
    t_nd = jax.lax.stop_gradient(t)
    # Checked a posteriori, at the root itself, so they need nothing back from the solver.
    e_lo, e_hi = fn(lower, args), fn(upper, args)
    dEdt = jax.jvp(lambda τ: fn(τ, args), (t_nd,), (jnp.ones_like(t_nd),))[1]
    e_star = fn(t_nd, args)
    converged = jnp.abs(e_star) <= jnp.abs(dEdt) * 10 * _ROOT_ATOL + 1e-9
    valid = ((e_lo > 0) != (e_hi > 0)) & converged & (jnp.abs(dEdt) >= graze_threshold)
    if throw:
        t = checks.check(
            t,
            ~valid,
            "no valid event in the bracket: no sign change of E, no convergence, or a grazing "
            f"event (|dE/dt| < {graze_threshold} km/s) whose time carries no information",
        )
    return EventTime(t=t, dEdt=jax.lax.stop_gradient(dEdt), valid=valid)


def occultation_time(
    observer,
    eph,
    star: Star | tuple,
    moon_radius: Float[ArrayLike, ""],
    lower: TDB,
    upper: TDB,
    *,
    graze_threshold: float = GRAZE_THRESHOLD,
    throw: bool = False,
) -> EventTime:
    """Occultation time of ONE star in one reference bracket, differentiable in everything.

    `event_time` applied to `event_function`. For the estimation layer: build the observer
    from the parameters, e.g. ::

        def h(p):
            traj = propagate(dyn, p["y0"], t0, t1)
            star = Star(p["ra"], p["dec"], plx, pm_ra, pm_dec)
            return occultation_time(traj, eph, star, p["moon_radius"], lo, hi).t

        H = jax.jacfwd(h)(p0)

    **Arguments:**

    - `observer`, `eph`, `star`, `moon_radius`: as `event_function`.
    - `lower`, `upper`: bracket [TDB s] with one sign change of E (from `Events.lower/upper`).
    - `graze_threshold`, `throw`: as `event_time`.

    **Returns:**

    An `EventTime` (`t` [TDB s], `dEdt` [km/s], `valid`).
    """
    args = (observer, eph, Star(*star), jnp.asarray(moon_radius, dtype=float))
    return event_time(
        packed_event_function, args, lower, upper, graze_threshold=graze_threshold, throw=throw
    )
