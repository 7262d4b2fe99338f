r"""Lunar occultations of stars: the event function, the search over a catalogue, event times.

**Geometry (barycentric, BCRS/ICRF axes).** The light of a star that reaches the observer at
epoch $t$ travelled along $-\hat u$, where $\hat u$ is the star's astrometric direction from the
observer (`lumiojax.stars.star_direction` at the observer's barycentric position $r_o(t)$). It
passed the Moon at $t - \tau$, with the light time $\tau$ solving

$$|r_o(t) - r_m(t - \tau)| = c\,\tau .$$

With $d = r_m(t - \tau) - r_o(t)$, the ray from the observer towards the star passes the Moon's
centre at the distance

$$\rho = \begin{cases}\|d - (\hat u\cdot d)\,\hat u\| = \|\delta\| & \hat u\cdot d > 0
\ \text{(Moon between observer and star)},\\ \|d\| & \text{otherwise (the Moon is behind
the observer: the nearest point of the ray is the observer)}, \end{cases}$$

and the **event function** is $E(t) = \rho - \xi$, $\xi$ the Moon's radius (spherical Moon,
parallel rays: the paper's umbral cylinder, whose radius is $\xi$). The star is hidden exactly
when $E < 0$. The two branches meet continuously (and with a continuous derivative) at
$\hat u\cdot d = 0$, so $E$ has no spurious roots behind the observer.

**No stellar aberration.** Whether a photon grazes the Moon is a frame-independent fact, so the
condition can be evaluated in the barycentric frame with the coordinate direction of the ray,
which is the astrometric $\hat u$. Aberration (the observer's velocity) shifts the apparent star
and the apparent lunar limb alike and cancels; it must *not* be applied to $\hat u$ here. The
Moon's light-time is what matters (its motion during $\tau$: ≈ 1 km/s · 1.3 s from the ground).
Neglected: gravitational light deflection (Sun: ≲ 10 mas near the Moon, i.e. ≲ 20 ms of
timing from the ground), the Shapiro delay (≲ 10 ns), the lunar topography (sphere of radius ξ).

**Light time.** Fixed-point iteration $\tau_{k+1} = |d(\tau_k)|/c$ from $\tau_0 = |r_m(t) -
r_o(t)|/c$. The map contracts with factor $|\hat d\cdot v_m|/c \le 1.1\times10^{-4}$
(barycentric lunar speed ≤ 33 km/s), and $|\tau_0 - \tau| \le \tau\cdot 1.1\times10^{-4}$, so after
the two iterations used (`_LIGHT_TIME_ITERATIONS`) the error is ≤ 1.3 s · (1.1e-4)³ ≈ 2e-12 s,
i.e. ≤ 1e-10 km of lunar motion. Derivatives flow through the iterations.

**Rounding.** $d$ is built from geocentric pieces (Moon about the Earth, the observer about the
Earth) plus the Earth's barycentric displacement over τ by its Taylor series
$-\tau v_E + \tfrac12\tau^2 a_E$ (the cubic term is < 1e-12 km), never as a difference of two
barycentric positions of 1.5e8 km (whose rounding, 3e-8 km, would be 0.3 µs of timing noise and
ruin finite-difference checks). What remains is the epoch itself: float64 resolves 1.2e-7 s
at 2028 (8.8e8 s past J2000), the floor of every event time here.

**Ingress and egress (sign convention).** Here *ingress* is the disappearance of the star (the
observer enters the shadow cylinder: $E$ goes from + to −, $\dot E < 0$) and *egress* its
reappearance ($\dot E > 0$). The paper (Measurement Model) states the opposite labels for the
same $E = \|\delta\| - \xi$: "If the partial derivative of the equation E(t)=‖δ‖−ξ=0 is positive,
an ingress is observed. If it is negative, an egress is recorded instead." That matches ours if
read for a function of the opposite sign, $\xi - \|\delta\|$ (as in Betts' umbra formulation,
negative outside the shadow), or for the star's *ingress into view*. Use `kind` (`INGRESS`,
`EGRESS`) and the sign of `dEdt`, which are unambiguous.

**Grazing events.** At a crossing, $|\dot E| = w\,a/\xi$ for a relative transverse speed $w$
and a chord half-length $a$; the timing carries information $\propto |\dot E|$: a 100 m limb
error (the paper's a priori Moon-shape sigma) is $0.1/|\dot E|$ s of timing. Below
`GRAZE_THRESHOLD` = 1e-3 km/s that is > 100 s, a hundred times the paper's 1 s noise, and the
linearisation $dt^*/dp = -(\partial E/\partial p)/\dot E$ is meaningless; such events are
flagged (`Events.grazing`) and left out (`Events.mask`), and `event_time` gives them a zero
tangent and ``valid = False`` instead of dividing by ~0.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from ._types import TDB, Vec3
from .constants import C_LIGHT, R_MOON
from .stars import star_direction

__all__ = [
    "Star",
    "star_from_catalog",
    "event_function",
    "light_time",
    "find_events",
    "Events",
    "EventTime",
    "event_time",
    "occultation_time",
    "INGRESS",
    "EGRESS",
    "GRAZE_THRESHOLD",
]

#: `Events.kind` of a disappearance (E goes + → −, dE/dt < 0).
INGRESS = 0
#: `Events.kind` of a reappearance (E goes − → +, dE/dt > 0).
EGRESS = 1
#: |dE/dt| [km/s] below which an event is grazing (see the module docstring).
GRAZE_THRESHOLD = 1e-3
#: Fixed-point iterations of the light time after the instantaneous guess (error ≤ 2e-12 s).
_LIGHT_TIME_ITERATIONS = 2
#: Bisection tolerance, both in the bracket width [s] and in the slope-normalised residual [s].
#: 2e-7 s puts the midpoint within 1e-7 s of the root, next to the 1.2e-7 s float64 epoch floor.
_ROOT_ATOL = 2e-7
_ROOT_MAX_STEPS = 100
#: Margin [km/s] added to the Lipschitz bound of E: covers the rotation of û (proper motion and
#: parallax: < 1e-6 km/s at lunar distance for any Hipparcos star) many times over.
_LIPSCHITZ_MARGIN = 1e-3


class Star(NamedTuple):
    """Astrometric parameters of one star (ICRS, epoch J1991.25), as in `Catalog`.

    `ra`, `dec` [rad]; `plx` parallax [mas]; `pm_ra` = μα cos δ, `pm_dec` [mas/yr].
    """

    ra: Any
    dec: Any
    plx: Any
    pm_ra: Any
    pm_dec: Any


def star_from_catalog(catalog, i: int) -> Star:
    """The `Star` at row `i` of a `lumiojax.stars.Catalog`."""
    return Star(
        catalog.ra[i], catalog.dec[i], catalog.parallax[i], catalog.pm_ra[i], catalog.pm_dec[i]
    )


def _catalog_stars(catalog) -> Star:
    return Star(catalog.ra, catalog.dec, catalog.parallax, catalog.pm_ra, catalog.pm_dec)


# =================================================================================================
# Geometry
# =================================================================================================
def _safe_norm(x: Array) -> Array:
    # A zero vector (star exactly behind the Moon's centre) gives norm 0 with a finite gradient.
    x2 = jnp.dot(x, x)
    pos = x2 > 0.0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x2, 1.0)), 0.0)


def _earth_kinematics(eph, t):
    """The Earth's barycentric position, velocity and acceleration at t (ICRF, km, s)."""
    pos = lambda s: eph.position("earth", s, "ssb")
    vel = lambda s: jax.jvp(pos, (s,), (jnp.ones_like(s),))[1]
    r = pos(t)
    v, a = jax.jvp(vel, (t,), (jnp.ones_like(t),))
    return r, v, a


def _geometry(observer, eph, t) -> tuple[Vec3, Vec3, Array]:
    """d = r_moon(t − τ) − r_obs(t), the observer's barycentric position, and τ."""
    t = jnp.asarray(t, dtype=float)
    x_obs = observer.state(t)[:3]
    r_e, v_e, a_e = _earth_kinematics(eph, t)

    def d_of(τ):
        # Geocentric pieces plus the Earth's barycentric displacement over τ (see "Rounding").
        return eph.position("moon", t - τ, "earth") - x_obs - τ * v_e + (0.5 * τ * τ) * a_e

    τ = jnp.linalg.norm(eph.position("moon", t, "earth") - x_obs) / C_LIGHT
    for _ in range(_LIGHT_TIME_ITERATIONS):
        τ = jnp.linalg.norm(d_of(τ)) / C_LIGHT
    return d_of(τ), r_e + x_obs, τ


def light_time(observer, eph, t: TDB) -> Float[Array, ""]:
    """Light time τ [s] from the Moon's centre to the observer arriving at epoch `t`.

    Solves $|r_o(t) - r_m(t - τ)| = cτ$ by the fixed-point iteration of the module docstring.

    **Arguments:**

    - `observer`: anything with a geocentric ICRF `state(t)` [km, km/s].
    - `eph`: the `lumiojax.ephemeris.Ephemeris`.
    - `t`: reception epoch [TDB s past J2000].

    **Returns:**

    τ [s].
    """
    return _geometry(observer, eph, t)[2]


def _ray_distance(d: Vec3, u: Vec3) -> Array:
    """Distance [km] from the Moon's centre (at d from the observer) to the ray along u."""
    s = jnp.dot(u, d)
    δ = d - s * u
    return jnp.where(s > 0.0, _safe_norm(δ), _safe_norm(d))


def _check_radius(moon_radius):
    ξ = jnp.asarray(moon_radius, dtype=float)
    return eqx.error_if(
        ξ,
        ~(ξ > 0.0) | ~jnp.isfinite(ξ),
        "moon_radius must be a positive, finite length in km (R_MOON = 1737.4 km)",
    )


def _e_at(star: Star, t, d, r_obs, ξ):
    u = star_direction(star.ra, star.dec, star.plx, star.pm_ra, star.pm_dec, t, r_obs)
    return _ray_distance(d, u) - ξ


def event_function(
    observer,
    eph,
    star: Star | tuple,
    t: TDB,
    moon_radius: Float[ArrayLike, ""] = R_MOON,
) -> Float[Array, ""]:
    r"""The occultation event function $E(t) = \rho - \xi$ of one star [km].

    $\rho$ is the distance from the Moon's centre, at its light-time-retarded position, to the ray
    from the observer towards the star (module docstring); $E < 0$ while the star is hidden.
    No aberration is applied (it cancels in this barycentric condition).

    **Arguments:**

    - `observer`: anything with a geocentric ICRF `state(t)` [km, km/s] (a
      `lumiojax.propagation.Trajectory`, a `lumiojax.observers.GroundObserver`).
    - `eph`: the `lumiojax.ephemeris.Ephemeris` (Earth and Moon about the SSB).
    - `star`: a `Star` (or a tuple ra [rad], dec [rad], plx [mas], pm_ra, pm_dec [mas/yr]).
    - `t`: reception epoch at the observer [TDB s past J2000].
    - `moon_radius`: ξ [km], > 0 (checked with `eqx.error_if`).

    **Returns:**

    E [km], a scalar. Differentiable in `t` and in every array inside the arguments.
    """
    star = Star(*star)
    ξ = _check_radius(moon_radius)
    t = jnp.asarray(t, dtype=float)
    if t.ndim != 0:
        raise ValueError(f"event_function takes one epoch, got shape {t.shape}; use jax.vmap")
    d, r_obs, _ = _geometry(observer, eph, t)
    return _e_at(star, t, d, r_obs, ξ)


def _args_event_function(t, args):
    observer, eph, star, ξ = args
    return event_function(observer, eph, star, t, ξ)


# =================================================================================================
# Root finding on a bracket (shared by the search and by the differentiable event time)
# =================================================================================================
def _solve_bracket(fn, args, lower, upper):
    """Root of fn(t, args) in [lower, upper] by bisection; (t, dE/dt, converged)."""
    width = upper - lower
    e_lo = fn(lower, args)
    e_hi = fn(upper, args)
    ok = (e_lo > 0.0) != (e_hi > 0.0)
    slope = e_hi - e_lo
    slope = jnp.where(ok & (slope != 0.0), slope / width, 1.0)

    # Divided by the secant slope the residual is increasing and measured in seconds, so one
    # tolerance serves both of Bisection's tests. A bracket with no sign change gets a dummy
    # residual (root at the midpoint) rather than an error, so padded slots run under vmap.
    def residual(s, a):
        return jnp.where(ok, fn(lower + s, a) / slope, s - 0.5 * width)

    sol = optx.root_find(
        residual,
        optx.Bisection(rtol=0.0, atol=_ROOT_ATOL, flip=False),
        0.5 * width,
        args=args,
        options=dict(lower=jnp.zeros_like(width), upper=width),
        max_steps=_ROOT_MAX_STEPS,
        throw=False,
    )
    t = lower + sol.value
    dEdt = jax.jvp(lambda τ: fn(τ, args), (t,), (jnp.ones_like(t),))[1]
    converged = ok & (sol.result == optx.RESULTS.successful)
    return t, dEdt, converged


@eqx.filter_custom_jvp
def _event_time_core(args, lower, upper, *, fn, graze_threshold):
    return _solve_bracket(fn, args, lower, upper)[0]


@_event_time_core.def_jvp
def _event_time_core_jvp(primals, tangents, *, fn, graze_threshold):
    args, lower, upper = primals
    t_args = tangents[0]
    t, dEdt, _ = _solve_bracket(fn, args, lower, upper)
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
        t = eqx.error_if(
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
        _args_event_function, args, lower, upper, graze_threshold=graze_threshold, throw=throw
    )


# =================================================================================================
# Event search
# =================================================================================================
class Events(eqx.Module):
    """Occultation events of a catalogue over an arc, padded to a fixed capacity.

    Slots are sorted by time; the used ones come first. **Fields** (all of length `capacity`):

    - `t`: event epoch [TDB s past J2000] (0 in unused slots);
    - `star`: row in the catalogue searched (−1 unused); `hip`: HIP number (−1 unused);
    - `kind`: `INGRESS` (0, disappearance) or `EGRESS` (1, reappearance) (−1 unused);
    - `dEdt`: dE/dt at the event [km/s] (< 0 at ingress);
    - `lower`, `upper`: the bracket [TDB s] the root was refined in (for `occultation_time`);
    - `grazing`: |dE/dt| < `graze_threshold`;
    - `mask`: a found, converged, non-grazing event (the ones to use).

    and scalars `count` (sign changes found, which may exceed the capacity), `overflow`
    (count > capacity: events were dropped), plus the static search settings `step`,
    `coarse_step` [s], `moon_radius` [km], `graze_threshold` [km/s], `candidates` (star ×
    coarse-interval pairs that were sampled finely).
    """

    t: Float[Array, " capacity"]
    star: Int[Array, " capacity"]
    hip: Int[Array, " capacity"]
    kind: Int[Array, " capacity"]
    dEdt: Float[Array, " capacity"]
    lower: Float[Array, " capacity"]
    upper: Float[Array, " capacity"]
    grazing: Bool[Array, " capacity"]
    mask: Bool[Array, " capacity"]
    count: Int[Array, ""]
    overflow: Bool[Array, ""]
    step: float = eqx.field(static=True)
    coarse_step: float = eqx.field(static=True)
    moon_radius: float = eqx.field(static=True)
    graze_threshold: float = eqx.field(static=True)
    candidates: int = eqx.field(static=True)

    @property
    def capacity(self) -> int:
        return int(self.t.shape[0])

    @property
    def n_events(self) -> int:
        """Number of usable events (mask)."""
        return int(np.sum(np.asarray(self.mask)))

    def to_numpy(self, include_grazing: bool = False) -> dict[str, np.ndarray]:
        """The used slots as numpy arrays (host), sorted by time.

        **Arguments:**

        - `include_grazing`: also return grazing events (then see the `grazing` column).

        **Returns:**

        A dict of equal-length arrays: t, star, hip, kind, dEdt, lower, upper, grazing.
        """
        keep = np.asarray(self.mask)
        if include_grazing:
            keep = keep | (np.asarray(self.grazing) & (np.asarray(self.star) >= 0))
        names = ("t", "star", "hip", "kind", "dEdt", "lower", "upper", "grazing")
        return {k: np.asarray(getattr(self, k))[keep] for k in names}

    def to_table(self, include_grazing: bool = False):
        """The events as an astropy `Table` with a UTC column and kind names (host only)."""
        from astropy.table import Table

        from .time import utc_iso

        a = self.to_numpy(include_grazing)
        utc = utc_iso(a["t"], 3) if a["t"].size else np.array([], dtype=str)
        return Table(
            {
                "t_tdb": a["t"],
                "utc": np.atleast_1d(utc),
                "star": a["star"],
                "hip": a["hip"],
                "kind": np.where(a["kind"] == INGRESS, "ingress", "egress"),
                "dEdt": a["dEdt"],
                "grazing": a["grazing"],
            }
        )


# -- Stages (jitted) -------------------------------------------------------------------------------
def _relative_velocity(observer, eph, t):
    # ḋ = v_moon(t − τ)(1 − τ̇) − v_obs(t) − (Earth's τ-displacement)˙; the τ̇ terms are 1e-4 of it
    # and covered by the 10 % margin of the Lipschitz bound. The observer's own velocity is used
    # (not a JVP of its position), which is right at the ends of a propagated arc too.
    v_obs = observer.state(t)[3:]
    return eph.state("moon", t, "earth")[3:] - v_obs


@eqx.filter_jit
def _speed_scan(observer, eph, ts):
    """Largest relative speed and largest change of the relative velocity on a scan grid."""
    v = jax.vmap(lambda t: _relative_velocity(observer, eph, t))(ts)
    dv = jnp.linalg.norm(v[1:] - v[:-1], axis=1)
    return jnp.max(jnp.linalg.norm(v, axis=1)), jnp.max(dv)


@eqx.filter_jit
def _coarse_flags(observer, eph, stars, tc, ξ, *, batch_size):
    """Flag (star, interval) pairs where a Lipschitz lower bound of E is ≤ 0; also L."""
    d, r_obs, _ = jax.vmap(lambda t: _geometry(observer, eph, t))(tc)
    v = jax.vmap(lambda t: _relative_velocity(observer, eph, t))(tc)
    speed = jnp.linalg.norm(v, axis=1)
    # Local bound of |dE/dt| on each interval: the larger end speed, +10 %, plus the change of
    # the relative velocity across the interval (twice the ½‖d̈‖Δt of a Taylor bound).
    L = (
        1.1 * jnp.maximum(speed[:-1], speed[1:])
        + jnp.linalg.norm(v[1:] - v[:-1], axis=1)
        + _LIPSCHITZ_MARGIN
    )
    slack = L * (tc[1:] - tc[:-1])

    def one_star(star):
        e = jax.vmap(lambda t, dd, rr: _e_at(star, t, dd, rr, ξ))(tc, d, r_obs)
        # min over [t_k, t_{k+1}] of E ≥ (E_k + E_{k+1} − L_k (t_{k+1} − t_k)) / 2.
        return 0.5 * (e[:-1] + e[1:] - slack) <= 0.0

    return jax.lax.map(one_star, stars, batch_size=batch_size), L


@eqx.filter_jit
def _flat_geometry(observer, eph, ts, *, batch_size):
    """d and r_obs at a flat list of epochs (the fine samples of all flagged intervals)."""
    d, r_obs, _ = jax.lax.map(lambda t: _geometry(observer, eph, t), ts, batch_size=batch_size)
    return d, r_obs


@eqx.filter_jit
def _candidate_changes(stars, ts, d, r_obs, idx, ξ, *, batch_size):
    """Sign changes of E along each candidate's fine samples (rows of idx into the flat arrays).

    vmapped over a candidate's samples with the star fixed, so the star's trigonometry is done
    once per candidate, not once per sample.
    """

    def one(args):
        star, ii = args
        e = jax.vmap(lambda i: _e_at(star, ts[i], d[i], r_obs[i], ξ))(ii)
        neg = e <= 0.0
        return neg[1:] != neg[:-1]

    return jax.lax.map(one, (stars, idx), batch_size=batch_size)


@eqx.filter_jit
def _refine(observer, eph, stars, lo, hi, used, ξ, g):
    """Bisection on every bracket; dE/dt, kind, grazing and mask, sorted by time."""

    def solve(st, a, b):
        return _solve_bracket(_args_event_function, (observer, eph, st, ξ), a, b)

    t, dEdt, conv = jax.vmap(solve)(stars, lo, hi)
    e_lo = jax.vmap(lambda st, a: _args_event_function(a, (observer, eph, st, ξ)))(stars, lo)
    kind = jnp.where(e_lo > 0.0, INGRESS, EGRESS)
    grazing = (jnp.abs(dEdt) < g) & used
    mask = used & conv & ~grazing
    order = jnp.argsort(jnp.where(used, t, jnp.inf))
    take = lambda a, fill: jnp.where(used, a, fill)[order]
    return dict(
        t=take(t, 0.0),
        kind=take(kind, -1),
        dEdt=take(dEdt, 0.0),
        lower=take(lo, 0.0),
        upper=take(hi, 0.0),
        grazing=grazing[order],
        mask=mask[order],
    ), order


#: Floors of the padded shapes (powers of two) of the search's stages: the speed scan's epochs,
#: the coarse grid's epochs, the fine samples of the flat geometry and the event slots of the
#: refinement. Arcs of different lengths and counts then reuse one compiled program per stage
#: (a new shape costs 0.5–6 s of compilation per stage; the padding costs milliseconds).
_MIN_SCAN = 1024
_MIN_COARSE = 512
_MIN_FINE_SAMPLES = 1 << 17
_MIN_CAPACITY = 512


def _next_pow2(n: int, lo: int = 16) -> int:
    return max(lo, 1 << max(0, int(n) - 1).bit_length())


def _pad_pow2(a, lo: int, fill) -> np.ndarray:
    """1-D `a` padded with `fill` to `_next_pow2(a.size, lo)` entries."""
    a = np.asarray(a)
    return np.r_[a, np.full(_next_pow2(a.size, lo) - a.size, fill, dtype=a.dtype)]


def _as_epoch(x, name: str) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be an epoch in TDB seconds past J2000, got {x!r}") from err
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def _check_span(observer, eph, t0: float, t1: float) -> None:
    # The Moon is evaluated at t − τ (τ ≤ 1.4 s anywhere in cislunar space): keep a margin.
    if t0 - 5.0 < eph.t_start or t1 > eph.t_stop:
        raise ValueError(
            f"the search arc [{t0:.3f}, {t1:.3f}] s TDB (less 5 s of light time) is outside the "
            f"ephemeris window [{eph.t_start:.3f}, {eph.t_stop:.3f}] s TDB; build the Ephemeris "
            "over a window that covers the arc"
        )
    eo = getattr(observer, "earth_orientation", None)
    if eo is not None and (t0 < eo.t_start or t1 > eo.t_stop):
        raise ValueError(
            f"the search arc [{t0:.3f}, {t1:.3f}] s TDB is outside the observer's "
            f"EarthOrientation span [{eo.t_start:.3f}, {eo.t_stop:.3f}]; rebuild it to cover it"
        )
    a0, a1 = getattr(observer, "t0", None), getattr(observer, "t1", None)
    if a0 is not None and a1 is not None:
        try:
            a0, a1 = float(a0), float(a1)
        except (TypeError, jax.errors.ConcretizationTypeError):
            return
        if t0 < a0 - 1e-6 or t1 > a1 + 1e-6:
            raise ValueError(
                f"the search arc [{t0:.3f}, {t1:.3f}] s TDB is outside the observer's "
                f"trajectory [{a0:.3f}, {a1:.3f}]; propagate over the whole arc"
            )


def find_events(
    observer,
    catalog,
    ephemeris,
    t0: float,
    t1: float,
    *,
    moon_radius: float = R_MOON,
    step: float | None = None,
    coarse_step: float | None = None,
    capacity: int | None = None,
    graze_threshold: float = GRAZE_THRESHOLD,
    batch_size: int = 128,
) -> Events:
    r"""All lunar occultations (ingress and egress) of a catalogue's stars over ``[t0, t1]``.

    Set-up code (host-side orchestration of four jitted, vmapped stages, static shapes padded
    to powers of two so repeated calls do not recompile):

    1. **Lipschitz bound.** $E$ is 1-Lipschitz in $d$ and $\|d\|$-Lipschitz in $\hat u$, so
       $|\dot E| \le \sup\|\dot d\| + \|d\|\sup\|\dot{\hat u}\|$. On each coarse interval,
       $L_k$ = 1.1 × the larger end value of $\|\dot d\|$ + the change of $\dot d$ across the
       interval (twice the ½‖d̈‖Δt a Taylor bound needs) + `_LIPSCHITZ_MARGIN` (1e-3 km/s, which
       covers the $\hat u$ term, < 1e-6 km/s, many times). Valid while the coarse step is short
       against the time scale of the relative acceleration (hours near EML2, a day for a site).
    2. **Coarse screen, all stars** (vmapped over the time grid, `lax.map` over star batches of
       `batch_size`: memory O(batch × grid)). On interval $k$ of length $H_k$,
       $\min E \ge (E_k + E_{k+1} - L_k H_k)/2$; only intervals where this lower bound is ≤ 0
       can hold an event: a provably conservative pre-filter. Default $H = \xi/L$, with $L$
       the bound over the whole arc from a 30-min scan (slack ≤ ξ/2).
    3. **Fine sampling** of the flagged (star, interval) pairs with a local step
       $h_k \le \xi g/L_k^2$ ($g$ = `graze_threshold`; or `step`), and brackets at sign
       changes. With a locally straight relative track at transverse speed $w \le L_k$, a chord
       of duration $D$ has $|\dot E| = w^2 D/(2\xi)$ at both ends. A chord that falls between
       two samples has $D < h_k$, hence $|\dot E| < L_k^2 h_k/(2\xi) \le g/2$: **only grazing
       events can be missed** (a factor 2 of safety against track curvature over ≤ 1 min).
       Two events closer than one step exist only on such chords. The step is rounded down to
       a power-of-two split of the coarse interval, so few static shapes are compiled. Near EML2
       ($L ≈ 0.2$–1.3 km/s) $h$ is 1–60 s; from the ground ($L ≈ 1.6$ km/s) about 0.7 s. The
       star-independent geometry is computed once per flagged interval, then E per star.
    4. **Refinement** of every bracket by `optimistix.Bisection` to 2e-7 s (< 1 µs), dE/dt at the
       root, ingress/egress from the sign, grazing flags, sorting by time.

    Brackets at the start of the arc: a star already hidden at `t0` gives only its egress.

    **Arguments:**

    - `observer`: anything with a geocentric ICRF `state(t)` (a `Trajectory`, a
      `GroundObserver`), valid over the arc.
    - `catalog`: a `lumiojax.stars.Catalog` (all of its stars are searched).
    - `ephemeris`: the `Ephemeris`.
    - `t0`, `t1`: the arc [TDB s past J2000], ``t1 > t0``, inside the ephemeris window.
    - `moon_radius`: ξ [km] > 0.
    - `step`, `coarse_step`: override the fine and coarse steps [s] (see above); `Events.step`
      reports the smallest fine step used.
    - `capacity`: event slots; default: the number found, rounded up to a power of two, at least
      512 (so that arcs with different counts share one compiled refinement). When
      more events are found than slots, `overflow` is set and a `UserWarning` says so.
    - `graze_threshold`: [km/s].
    - `batch_size`: stars (and candidates) per vectorised batch; memory knob.

    **Returns:**

    An `Events`.
    """
    t0 = _as_epoch(t0, "t0")
    t1 = _as_epoch(t1, "t1")
    if not t1 > t0:
        raise ValueError(f"t1 ({t1}) must be after t0 ({t0}) (TDB s past J2000)")
    try:
        ξ = float(moon_radius)
    except (TypeError, ValueError) as err:
        raise ValueError(f"moon_radius must be a number in km, got {moon_radius!r}") from err
    if not (math.isfinite(ξ) and ξ > 0.0):
        raise ValueError(f"moon_radius must be a positive length in km (R_MOON = 1737.4), got {ξ}")
    g = float(graze_threshold)
    if not (math.isfinite(g) and g > 0.0):
        raise ValueError(f"graze_threshold must be positive [km/s], got {graze_threshold}")
    if capacity is not None and (int(capacity) != capacity or capacity < 1):
        raise ValueError(f"capacity must be a positive integer (event slots), got {capacity}")
    if len(catalog) < 1:
        raise ValueError("the catalogue holds no star")
    _check_span(observer, ephemeris, t0, t1)

    # 1. Global Lipschitz bound of E from a scan of the relative velocity: sets the coarse grid.
    # The scan and the coarse grid are padded (_MIN_SCAN, _MIN_COARSE) by repeating t1: a
    # repeated epoch adds nothing to a maximum, and its zero-width intervals are cut off again.
    n_scan = max(8, math.ceil((t1 - t0) / 1800.0))
    ts_scan = _pad_pow2(np.linspace(t0, t1, n_scan + 1), _MIN_SCAN, t1)
    vmax, dv = _speed_scan(observer, ephemeris, jnp.asarray(ts_scan))
    L_glob = 1.1 * (float(vmax) + float(dv)) + _LIPSCHITZ_MARGIN
    if step is not None and not (math.isfinite(float(step)) and float(step) > 0.0):
        raise ValueError(f"step must be a positive number of seconds, got {step}")
    if coarse_step is not None and not (
        math.isfinite(float(coarse_step)) and float(coarse_step) > 0.0
    ):
        raise ValueError(f"coarse_step must be a positive number of seconds, got {coarse_step}")
    H = float(coarse_step) if coarse_step is not None else min(6 * 3600.0, ξ / L_glob)
    nc = max(1, math.ceil((t1 - t0) / H - 1e-9))
    tc_np = np.minimum(t0 + H * np.arange(nc + 1), t1)
    tc_np[-1] = t1
    tc = jnp.asarray(_pad_pow2(tc_np, _MIN_COARSE, t1))

    # 2. Coarse screen of every star (local Lipschitz bounds per interval).
    stars = _catalog_stars(catalog)
    flags, L_k = _coarse_flags(
        observer, ephemeris, stars, tc, jnp.asarray(ξ), batch_size=batch_size
    )
    si, ki = np.nonzero(np.asarray(flags)[:, :nc])
    n_cand = int(si.size)

    # 3. Fine sampling. The step of interval k is h_k = ξ g / L_k² (or `step`); intervals are
    # grouped by the power of two of their sample count, so each group is one static shape.
    # The star-independent geometry is computed once per flagged interval.
    widths = np.diff(tc_np)
    L_k = np.asarray(L_k)[:nc]
    h_k = np.full(nc, float(step)) if step is not None else np.clip(ξ * g / L_k**2, 1e-2, 60.0)
    m_k = np.array([_next_pow2(int(math.ceil(w / hh - 1e-9)), 1) for w, hh in zip(widths, h_k)])
    m_k = np.minimum(m_k, 1 << 14)
    # The fine epochs of all flagged intervals as one flat, padded list (the geometry is
    # star-independent and computed once there); then E of each candidate on its interval's rows.
    if n_cand:
        ku, uc = np.unique(ki, return_inverse=True)
        mu = m_k[ku]
        off = np.r_[0, np.cumsum(mu + 1)]
        ts_f = np.concatenate(
            [tc_np[k] + widths[k] * (np.arange(mm + 1) / mm) for k, mm in zip(ku, mu)]
        )
        ts_fp = jnp.asarray(_pad_pow2(ts_f, _MIN_FINE_SAMPLES, ts_f[0]))
        d_f, r_f = _flat_geometry(observer, ephemeris, ts_fp, batch_size=1024)
        lo_l, hi_l, row_l = [], [], []
        # One static shape per power-of-two sample count (few: the counts are powers of two).
        for mb in np.unique(mu[uc]):
            sel = np.flatnonzero(mu[uc] == mb)
            # At least ~_MIN_FINE_SAMPLES samples per group (and at most 512 rows of padding).
            selp = _pad_pow2(sel, min(512, max(1, _MIN_FINE_SAMPLES // int(mb))), sel[0])
            idx = off[uc[selp]][:, None] + np.arange(mb + 1)[None, :]
            stars_b = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[jnp.asarray(si[selp])], stars)
            ch = np.asarray(
                _candidate_changes(stars_b, ts_fp, d_f, r_f, jnp.asarray(idx), jnp.asarray(ξ),
                                   batch_size=max(1, 65536 // int(mb)))
            )[: sel.size]  # fmt: skip
            ci, j = np.nonzero(ch)
            lo_l.append(ts_f[idx[ci, j]])
            hi_l.append(ts_f[idx[ci, j + 1]])
            row_l.append(si[sel[ci]])
        lo, hi, rows = (np.concatenate(x) for x in (lo_l, hi_l, row_l))
    else:
        lo = hi = np.zeros(0)
        rows = np.zeros(0, np.int64)
    count = int(lo.size)
    cap = _next_pow2(count, _MIN_CAPACITY) if capacity is None else int(capacity)
    # Earliest brackets first, so an overflow drops the latest events.
    first = np.argsort(lo, kind="stable")[:cap]
    n_used = first.size
    padn = cap - n_used
    fill_lo = lo[first[0]] if n_used else t0
    fill_hi = hi[first[0]] if n_used else min(t0 + 1.0, t1)
    lo_p = np.r_[lo[first], np.full(padn, fill_lo)]
    hi_p = np.r_[hi[first], np.full(padn, fill_hi)]
    rows_p = np.r_[rows[first], np.zeros(padn, np.int64)]
    used = np.r_[np.ones(n_used, bool), np.zeros(padn, bool)]

    # 4. Refinement.
    stars_e = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[jnp.asarray(rows_p)], stars)
    out, order = _refine(
        observer,
        ephemeris,
        stars_e,
        jnp.asarray(lo_p),
        jnp.asarray(hi_p),
        jnp.asarray(used),
        jnp.asarray(ξ),
        jnp.asarray(g),
    )
    order = np.asarray(order)
    star_rows = np.where(used, rows_p, -1)[order]
    hip_all = np.asarray(catalog.hip)
    events = Events(
        **out,
        star=jnp.asarray(star_rows),
        hip=jnp.asarray(np.where(star_rows >= 0, hip_all[np.maximum(star_rows, 0)], -1)),
        count=jnp.asarray(count),
        overflow=jnp.asarray(count > cap),
        step=float(np.min(widths / m_k)),
        coarse_step=H,
        moon_radius=ξ,
        graze_threshold=g,
        candidates=n_cand,
    )
    if count > cap:
        warnings.warn(
            f"find_events found {count} sign changes but capacity is {cap}: "
            f"{count - cap} events were dropped (Events.overflow is set); raise capacity",
            UserWarning,
            stacklevel=2,
        )
    return events
