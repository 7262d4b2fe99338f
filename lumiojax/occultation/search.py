r"""The occultation search over a catalogue and an arc: `find_events` and its `Events`.

Host-side orchestration of four jitted, vmapped stages (a Lipschitz bound from a speed scan, a
screen of every star by matrix products, subdivision of the flagged intervals, bisection of
every bracket), with static shapes padded to powers of two (`lumiojax.padding`) so that
repeated calls do not recompile; see `find_events`. The stages are traced without the
per-evaluation input checks (`checks.unchecked`): `find_events` checks the arc against the
ephemeris, the observer and ξ on the host first, so the compiled stages hold no host callback.

**Ingress and egress (sign convention).** Here *ingress* is the disappearance of the star (the
observer enters the shadow cylinder: $E$ goes from + to −, $\dot E < 0$) and *egress* its
reappearance ($\dot E > 0$). The paper (Measurement Model) states the opposite labels for the
same $E = \|\delta\| - \xi$: "If the partial derivative of the equation E(t)=‖δ‖−ξ=0 is positive,
an ingress is observed. If it is negative, an egress is recorded instead." That matches ours if
read for a function of the opposite sign, $\xi - \|\delta\|$ (as in Betts' umbra formulation,
negative outside the shadow), or for the star's *ingress into view*. Use `kind` (`INGRESS`,
`EGRESS`) and the sign of `dEdt`, which are unambiguous.
"""

from __future__ import annotations

import math
import threading
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..compiled import prechecked, stage, trace_counts
from ..constants import R_MOON
from ..padding import (
    MAX_FINE_PER_INTERVAL,
    MIN_CANDIDATES,
    MIN_CAPACITY,
    MIN_COARSE,
    MIN_SCAN,
    next_pow2,
    pad_index,
    pad_pow2,
)
from ..protocols import TrajectoryLike, span
from ..stars import JULIAN_YEAR, T_HIPPARCOS, Star, catalog_stars, direction_terms
from .event import GRAZE_THRESHOLD, solve_bracket
from .geometry import event_from_geometry, moon_geometry, packed_event_function

__all__ = ["find_events", "Events", "INGRESS", "EGRESS"]

#: `Events.kind` of a disappearance (E goes + → −, dE/dt < 0).
INGRESS = 0
#: `Events.kind` of a reappearance (E goes − → +, dE/dt > 0).
EGRESS = 1
#: Margin [km/s] added to the Lipschitz bound of E: covers the rotation of û (proper motion and
#: parallax: < 1e-6 km/s at lunar distance for any Hipparcos star) many times over.
_LIPSCHITZ_MARGIN = 1e-3
#: Slots of the subdivision's work list per (padded) candidate; an overflow is retried with 4x.
WIDTH_FACTOR = 4
#: Default coarse step as a multiple of ξ/L: a slack L·H of 4ξ flags a few more intervals but
#: screens 4x fewer epochs than H = ξ/L (15-day EML2 arc: 359 against 349 candidates, the
#: screen 6 ms against 19 ms).
_SLACK = 4.0
#: Sub-intervals (and brackets) evaluated together: the work unit of the subdivision's passes
#: and of the refinement, so their work follows the count of live entries, not the padding.
_CHUNK = 128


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
    coarse-interval pairs that were subdivided).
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
    # ḋ = v_moon − v_obs − (τ v_M − ½τ² a_M)˙ (`geometry.moon_geometry`); the light-time terms,
    # τ̇ v_M ≲ 1e-4 km/s and τ a_M ≲ 1e-5 km/s, are covered by the 10 % margin of the Lipschitz
    # bound. The observer's own velocity is used (not a JVP of its position), which is right at
    # the ends of a propagated arc too.
    v_obs = observer.state(t)[3:]
    return eph.state("moon", t, "earth")[3:] - v_obs


@stage("occultation.speed_scan")
@prechecked
def _speed_scan(observer, eph, ts):
    """Largest relative speed and largest change of the relative velocity on a scan grid."""
    v = jax.vmap(lambda t: _relative_velocity(observer, eph, t))(ts)
    dv = jnp.linalg.norm(v[1:] - v[:-1], axis=1)
    return jnp.max(jnp.linalg.norm(v, axis=1)), jnp.max(dv)


def _may_hold_root(ea, eb, slack):
    """Whether an interval with end values ea, eb of an L-Lipschitz E, and L × width = slack,
    can hold a root: a sign change, or neither bound excludes one. On the interval
    min E ≥ (ea + eb − slack)/2 and max E ≤ (ea + eb + slack)/2, so ends of one sign with
    |ea| + |eb| > slack leave no root (above the limb, or hidden all through)."""
    return ((ea > 0.0) != (eb > 0.0)) | (jnp.abs(ea) + jnp.abs(eb) <= slack)


def _screen_values(terms, tau, d, b, ξ):
    """E [km] of the stars with `direction_terms` `terms` at epochs with Julian years `tau`,
    geometry d, b (observer's barycentric position): (n_stars, n_epochs), by matrix products."""
    r0, m, c = terms
    dd = jnp.sum(d * d, axis=1)
    # u ∝ x = r0 + τ m − c b, so x·d and |x|² are sums of products of a star term and an
    # epoch term: matrix products over the whole batch of stars.
    xd = r0 @ d.T + (m @ d.T) * tau - c[:, None] * jnp.sum(b * d, axis=1)
    xx = (
        jnp.sum(r0 * r0, axis=1)[:, None]
        + 2.0 * jnp.sum(r0 * m, axis=1)[:, None] * tau
        + jnp.sum(m * m, axis=1)[:, None] * tau**2
        - 2.0 * c[:, None] * (r0 @ b.T + (m @ b.T) * tau)
        + (c**2)[:, None] * jnp.sum(b * b, axis=1)
    )
    s = xd / jnp.sqrt(xx)
    # ρ = |d − (û·d) û| where û·d > 0, |d| otherwise (`geometry._ray_distance`).
    rho = jnp.where(s > 0.0, jnp.sqrt(jnp.maximum(dd - s * s, 0.0)), jnp.sqrt(dd))
    return rho - ξ


@stage("occultation.screen")
@prechecked
def _screen(observer, eph, stars, tc, ξ, *, batch_size):
    """Flags of the (star, interval) pairs that may hold a root (`_may_hold_root`), and L_k."""
    d, b, _ = jax.vmap(lambda t: moon_geometry(observer, eph, t))(tc)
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
    tau = (tc - T_HIPPARCOS) / JULIAN_YEAR
    terms = direction_terms(stars)

    def batch(tr):
        e = _screen_values(tr, tau, d, b, ξ)
        return _may_hold_root(e[:, :-1], e[:, 1:], slack)

    n = terms[2].shape[0]
    nb = -(-n // batch_size)
    pad = lambda x: jnp.concatenate([x, jnp.repeat(x[:1], nb * batch_size - n, axis=0)])
    tb = jax.tree_util.tree_map(lambda x: pad(x).reshape(nb, batch_size, *x.shape[1:]), terms)
    flags = jax.lax.map(batch, tb).reshape(nb * batch_size, -1)[:n]
    return flags, L


@stage("occultation.subdivide")
@prechecked
def _subdivide(observer, eph, stars, a, w, L, level, ξ, *, width):
    """Brackets of every sign change of E on the dyadic fine grids of the candidate intervals.

    Candidate c is the coarse interval [a_c, a_c + w_c] of star c, whose fine grid has
    2^level_c steps. Each pass halves every active sub-interval and keeps a half only where it
    may hold a root (`_may_hold_root`: a sign change, or neither Lipschitz bound excludes one):
    exactly the sign changes of the full fine grid, at the cost of the sub-intervals near E = 0.
    `width` slots of work. Returns ((c, lo, hi, E(lo), E(hi)) of up to `width` brackets,
    their count, whether the work list overflowed).
    """

    def node(c, i, lv):
        # The fine grid's epochs as the dense search would write them, a + w (i / 2^level).
        return a[c] + w[c] * (i.astype(float) * jnp.exp2(-lv.astype(float)))

    def e_at(c, t):
        st = jax.tree_util.tree_map(lambda x: x[c], stars)
        dd, rr, _ = moon_geometry(observer, eph, t)
        return event_from_geometry(st, t, dd, rr, ξ)

    n = a.shape[0]
    e_of = jax.vmap(e_at)
    c0 = jnp.arange(n)
    zero = jnp.zeros(n, int)
    nq = max(width, 2 * n)  # slots of an evaluation pass

    def pad(x, fill, size=width):
        return jnp.concatenate([x, jnp.full(size - x.shape[0], fill, x.dtype)])

    # Pass 0 evaluates E at both ends of every candidate interval, through the same chunked
    # evaluation as the midpoints of the later passes (one copy of E in the program).
    c2 = jnp.concatenate([c0, c0])
    q0_c = pad(c2, 0, nq)
    q0_t = pad(node(c2, jnp.concatenate([zero, zero + 1]), 0 * c2), a[0], nq)
    init = dict(
        lv=jnp.asarray(-1),
        n_act=jnp.asarray(n),
        c=pad(c0, 0),
        i=pad(zero, 0),
        ea=jnp.ones(width),
        eb=jnp.ones(width),
        out_c=jnp.zeros(width, int),
        out_lo=jnp.zeros(width),
        out_hi=jnp.zeros(width),
        out_ea=jnp.zeros(width),
        out_eb=jnp.zeros(width),
        n_out=jnp.asarray(0),
        overflow=jnp.asarray(False),
    )

    def compact(keep, values, fill_to, offset, dest):
        pos = jnp.where(keep, offset + jnp.cumsum(keep) - 1, fill_to)
        return [d.at[pos].set(v, mode="drop") for d, v in zip(dest, values)]

    def evaluate(qc, qt, count):
        # E at the first `count` queries only, `_CHUNK` at a time (work ∝ the active count).
        def chunk(k, em):
            at = k * _CHUNK
            cc = jax.lax.dynamic_slice_in_dim(qc, at, _CHUNK)
            tt = jax.lax.dynamic_slice_in_dim(qt, at, _CHUNK)
            return jax.lax.dynamic_update_slice_in_dim(em, e_of(cc, tt), at, 0)

        return jax.lax.fori_loop(0, (count + _CHUNK - 1) // _CHUNK, chunk, jnp.ones(nq))

    def start(s, em):
        return dict(s, lv=jnp.asarray(0), ea=pad(em[:n], 1.0), eb=pad(em[n : 2 * n], 1.0))

    def split_pass(s, em):
        lv = s["lv"]
        active = jnp.arange(width) < s["n_act"]
        change = (s["ea"] > 0.0) != (s["eb"] > 0.0)
        done = lv >= level[s["c"]]
        emit = active & done & change
        split = active & ~done
        lvv = jnp.full(width, lv)
        out_c, out_lo, out_hi, out_ea, out_eb = compact(
            emit,
            (s["c"], node(s["c"], s["i"], lvv), node(s["c"], s["i"] + 1, lvv), s["ea"], s["eb"]),
            width,
            s["n_out"],
            (s["out_c"], s["out_lo"], s["out_hi"], s["out_ea"], s["out_eb"]),
        )
        n_out = s["n_out"] + jnp.sum(emit)
        # Children of the split sub-intervals, at level lv + 1 (em: E at their midpoints).
        half = w[s["c"]] * jnp.exp2(-(lv + 1.0))
        ch_c = jnp.concatenate([s["c"], s["c"]])
        ch_i = jnp.concatenate([2 * s["i"], 2 * s["i"] + 1])
        em = em[:width]
        ch_a = jnp.concatenate([s["ea"], em])
        ch_b = jnp.concatenate([em, s["eb"]])
        h2 = jnp.concatenate([half, half])
        keep = jnp.concatenate([split, split]) & _may_hold_root(ch_a, ch_b, L[ch_c] * h2)
        n_act = jnp.sum(keep)
        blank = (jnp.zeros(width, int), jnp.zeros(width, int), jnp.ones(width), jnp.ones(width))
        c, i, ea_, eb_ = compact(keep, (ch_c, ch_i, ch_a, ch_b), width, 0, blank)
        return dict(
            lv=lv + 1,
            n_act=jnp.minimum(n_act, width),
            c=c,
            i=i,
            ea=ea_,
            eb=eb_,
            out_c=out_c,
            out_lo=out_lo,
            out_hi=out_hi,
            out_ea=out_ea,
            out_eb=out_eb,
            n_out=n_out,
            overflow=s["overflow"] | (n_act > width) | (n_out > width),
        )

    def body(s):
        first = s["lv"] < 0
        mid = node(s["c"], 2 * s["i"] + 1, jnp.full(width, s["lv"] + 1))
        em = evaluate(
            jnp.where(first, q0_c, pad(s["c"], 0, nq)),
            jnp.where(first, q0_t, pad(mid, a[0], nq)),
            jnp.where(first, 2 * n, s["n_act"]),
        )
        return jax.lax.cond(first, start, split_pass, s, em)

    s = jax.lax.while_loop(lambda s: (s["n_act"] > 0) & ~s["overflow"], body, init)
    out = tuple(s[k] for k in ("out_c", "out_lo", "out_hi", "out_ea", "out_eb"))
    return out, s["n_out"], s["overflow"]


@stage("occultation.refine")
@prechecked
def _refine(observer, eph, stars, lo, hi, e_lo, e_hi, used, ξ, g):
    """Bisection on every bracket; dE/dt, kind, grazing and mask, sorted by time.

    The used slots come first; they are solved `_CHUNK` at a time, so the work follows the
    number of brackets, not the capacity (the last chunk may overlap the one before it: the
    start of a dynamic slice is clamped, and the overlap is solved again to the same values).
    """
    cap = lo.shape[0]
    size = min(_CHUNK, cap)

    def solve(st, a, b, ea, eb):
        args = (observer, eph, st, ξ)
        return solve_bracket(
            packed_event_function, args, a, b, ends=(ea, eb), slope_in_loop=True
        )

    def chunk(k, out):
        at = k * size
        sl = lambda x: jax.lax.dynamic_slice_in_dim(x, at, size)
        res = jax.vmap(solve)(
            jax.tree_util.tree_map(sl, stars), sl(lo), sl(hi), sl(e_lo), sl(e_hi)
        )
        return tuple(jax.lax.dynamic_update_slice_in_dim(o, r, at, 0) for o, r in zip(out, res))

    n_chunks = (jnp.sum(used) + size - 1) // size
    blank = (lo, jnp.zeros(cap), jnp.zeros(cap, bool), e_lo)
    t, dEdt, conv, _ = jax.lax.fori_loop(0, n_chunks, chunk, blank)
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


def _compile_ahead(observer, eph, cap: int, t0: float, ξ, g) -> threading.Thread:
    """Start a thread that compiles `_refine` for `cap` slots (by a call on as many empty
    slots, which solves nothing). XLA compiles without holding Python's lock, so this runs
    beside the speed scan, the screen and the subdivision; `find_events` joins it before its
    own call, which then finds the program compiled. A failure here only means the main
    thread compiles it itself."""
    z = np.zeros(cap)
    args = (observer, eph, Star(z, z, z, z, z), z + t0, z + t0 + 1.0, z + 1.0, z + 1.0,
            np.zeros(cap, bool), ξ, g)  # fmt: skip

    def run():
        try:
            jax.block_until_ready(_refine(*args))
        except Exception:  # noqa: BLE001 - the main thread's own call reports any real error
            pass

    th = threading.Thread(target=run, name="lumiojax-compile-refine", daemon=True)
    th.start()
    return th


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
    # The observer's span (`protocols.span`; None while traced). An observer without one (any
    # object with a `state(t)`) is taken as valid over the arc, as the docstring allows.
    sp = span(observer) if isinstance(observer, TrajectoryLike) else None
    if sp is not None:
        a0, a1 = sp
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
    batch_size: int = 2048,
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
    2. **Screen, all stars.** E of every star at every coarse epoch, as matrix products of the
       stars' `direction_terms` with the epochs' geometry (the same direction model: linear
       in τ and in the observer's position), in star batches of `batch_size`. On interval $k$
       of length $H_k$, $(E_k + E_{k+1} - L_k H_k)/2 \le E \le (E_k + E_{k+1} + L_k H_k)/2$;
       only intervals whose ends change sign, or where neither bound excludes a root, can hold
       an event: a provably conservative pre-filter (it also drops intervals during which the
       star stays hidden). Default $H = 4\xi/L$ (at most 6 h), $L$ the bound over the whole
       arc from a 30-min scan.
    3. **Subdivision** of the flagged (star, interval) pairs, in one compiled loop. The fine
       grid of interval $k$ has $m_k$ (a power of two) steps of $h_k \le \xi g/L_k^2$ ($g$ =
       `graze_threshold`; or `step`). Each pass halves every kept sub-interval and keeps the
       halves that may hold a root by the bounds of step 2 (with their own width), down to
       the fine step: the brackets are exactly the sign changes the whole fine grid would
       give (`tests/test_occultation.py` checks this against dense sampling), while E is
       evaluated only near $E = 0$. With a locally straight relative track at transverse
       speed $w \le L_k$, a chord of duration $D$ has $|\dot E| = w^2 D/(2\xi)$ at both ends.
       A chord that falls between two fine epochs has $D < h_k$, hence
       $|\dot E| < L_k^2 h_k/(2\xi) \le g/2$: **only grazing events can be missed** (a factor 2
       of safety against track curvature over ≤ 1 min). Near EML2 ($L ≈ 0.2$–1.3 km/s) $h$ is
       1–60 s; from the ground ($L ≈ 1.6$ km/s) about 0.7 s. The work list has
       `WIDTH_FACTOR` × the candidates' slots; a longer list (never seen here) is retried
       with 4× more.
    4. **Refinement** of every bracket by `optimistix.Bisection` to 2e-7 s (< 1 µs), from the
       end values of step 3; dE/dt from the bisection's last evaluation (within 2e-7 s of the
       root), ingress/egress from the sign, grazing flags, sorting by time. Only the used
       slots are solved.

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
    - `batch_size`: stars per batch of the screen's matrix products (memory: about
      10 × batch × coarse epochs × 8 bytes).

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
    ξ_arr, g_arr = np.float64(ξ), np.float64(g)
    # The refinement's shape is known now when the default capacity will do (≤ 512 events):
    # compile it in a second thread while the first three stages run (a first call's
    # compilation, not later calls': see `_compile_ahead`).
    ahead = None
    if capacity is None and trace_counts()["occultation.refine"] == 0:
        ahead = _compile_ahead(observer, ephemeris, MIN_CAPACITY, t0, ξ_arr, g_arr)

    # 1. Global Lipschitz bound of E from a scan of the relative velocity: sets the coarse grid.
    # The scan and the coarse grid are padded (MIN_SCAN, MIN_COARSE) by repeating t1: a
    # repeated epoch adds nothing to a maximum, and its zero-width intervals are cut off again.
    n_scan = max(8, math.ceil((t1 - t0) / 1800.0))
    ts_scan = pad_pow2(np.linspace(t0, t1, n_scan + 1), MIN_SCAN, t1)
    vmax, dv = _speed_scan(observer, ephemeris, ts_scan)
    L_glob = 1.1 * (float(vmax) + float(dv)) + _LIPSCHITZ_MARGIN
    if step is not None and not (math.isfinite(float(step)) and float(step) > 0.0):
        raise ValueError(f"step must be a positive number of seconds, got {step}")
    if coarse_step is not None and not (
        math.isfinite(float(coarse_step)) and float(coarse_step) > 0.0
    ):
        raise ValueError(f"coarse_step must be a positive number of seconds, got {coarse_step}")
    H = float(coarse_step) if coarse_step is not None else min(6 * 3600.0, _SLACK * ξ / L_glob)
    nc = max(1, math.ceil((t1 - t0) / H - 1e-9))
    tc_np = np.minimum(t0 + H * np.arange(nc + 1), t1)
    tc_np[-1] = t1
    tc = pad_pow2(tc_np, MIN_COARSE, t1)

    # 2. Coarse screen of every star (local Lipschitz bounds per interval).
    stars = catalog_stars(catalog)
    flags, L_k = _screen(observer, ephemeris, stars, tc, ξ_arr, batch_size=batch_size)
    si, ki = np.nonzero(np.asarray(flags)[:, :nc])
    n_cand = int(si.size)

    # 3. The fine grid of interval k has 2^level_k steps of at most h_k = ξ g / L_k² (or
    # `step`); its sign changes are found by subdivision (`_subdivide`), which evaluates E only
    # on the sub-intervals whose Lipschitz bound does not exclude a root.
    widths = np.diff(tc_np)
    L_k = np.asarray(L_k)[:nc]
    h_k = np.full(nc, float(step)) if step is not None else np.clip(ξ * g / L_k**2, 1e-2, 60.0)
    m_k = np.array([next_pow2(int(math.ceil(w / hh - 1e-9)), 1) for w, hh in zip(widths, h_k)])
    m_k = np.minimum(m_k, MAX_FINE_PER_INTERVAL)
    if n_cand:
        # MIN_CANDIDATES candidates per call (the last call padded by repeating its first,
        # whose duplicate brackets are dropped): one compiled subdivision for every arc.
        blocks = []
        for start in range(0, n_cand, MIN_CANDIDATES):
            idx = np.arange(start, min(start + MIN_CANDIDATES, n_cand))
            sel = idx[pad_index(idx.size, MIN_CANDIDATES)]
            cs = Star(*(np.asarray(x)[si[sel]] for x in stars))
            width = WIDTH_FACTOR * MIN_CANDIDATES
            while True:
                out_b, n_b, over = _subdivide(
                    observer,
                    ephemeris,
                    cs,
                    tc_np[ki[sel]],
                    widths[ki[sel]],
                    L_k[ki[sel]],
                    np.log2(m_k[ki[sel]]).astype(int),
                    ξ_arr,
                    width=width,
                )
                if not bool(over):
                    break
                width *= 4  # more sub-intervals near E = 0 than slots: again, with more (rare)
            n_b = int(n_b)
            c_b, b_lo, b_hi, b_elo, b_ehi = (np.asarray(x)[:n_b] for x in out_b)
            real = c_b < idx.size
            blocks.append((b_lo[real], b_hi[real], b_elo[real], b_ehi[real],
                           si[idx[c_b[real]]]))
        lo, hi, e_lo, e_hi, rows = (np.concatenate(z) for z in zip(*blocks))
    else:
        lo = hi = e_lo = e_hi = np.zeros(0)
        rows = np.zeros(0, np.int64)
    count = int(lo.size)
    cap = next_pow2(count, MIN_CAPACITY) if capacity is None else int(capacity)
    # Earliest brackets first, so an overflow drops the latest events. Unused slots repeat the
    # first bracket (or a dummy one without a sign change) and are not solved.
    first = np.argsort(lo, kind="stable")[:cap]
    n_used = first.size
    fill = (
        lambda a, dummy: np.r_[a[first], np.full(cap - n_used, a[first[0]] if n_used else dummy)]
    )
    lo_p, hi_p = fill(lo, t0), fill(hi, min(t0 + 1.0, t1))
    e_lo_p, e_hi_p = fill(e_lo, 1.0), fill(e_hi, 1.0)
    rows_p = fill(rows, 0).astype(np.int64)
    used = np.arange(cap) < n_used

    # 4. Refinement.
    if ahead is not None:
        ahead.join()
    out, order = _refine(
        observer,
        ephemeris,
        Star(*(np.asarray(x)[rows_p] for x in stars)),
        lo_p,
        hi_p,
        e_lo_p,
        e_hi_p,
        used,
        ξ_arr,
        g_arr,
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
