r"""The occultation search over a catalogue and an arc: `find_events` and its `Events`.

Host-side orchestration of four jitted, vmapped stages (a Lipschitz bound from a speed scan, a
coarse screen of every star, fine sampling of the flagged intervals, bisection of every
bracket), with static shapes padded to powers of two (`lumiojax.padding`) so that repeated
calls do not recompile; see `find_events`.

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
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..compiled import stage
from ..constants import R_MOON
from ..padding import (
    MAX_FINE_PER_INTERVAL,
    MAX_GROUP_ROW_FLOOR,
    MIN_CAPACITY,
    MIN_COARSE,
    MIN_FINE_SAMPLES,
    MIN_SCAN,
    next_pow2,
    pad_pow2,
)
from ..protocols import TrajectoryLike, span
from ..stars import catalog_stars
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


@stage("occultation.speed_scan")
def _speed_scan(observer, eph, ts):
    """Largest relative speed and largest change of the relative velocity on a scan grid."""
    v = jax.vmap(lambda t: _relative_velocity(observer, eph, t))(ts)
    dv = jnp.linalg.norm(v[1:] - v[:-1], axis=1)
    return jnp.max(jnp.linalg.norm(v, axis=1)), jnp.max(dv)


@stage("occultation.coarse_flags")
def _coarse_flags(observer, eph, stars, tc, ξ, *, batch_size):
    """Flag (star, interval) pairs where a Lipschitz lower bound of E is ≤ 0; also L."""
    d, r_obs, _ = jax.vmap(lambda t: moon_geometry(observer, eph, t))(tc)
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
        e = jax.vmap(lambda t, dd, rr: event_from_geometry(star, t, dd, rr, ξ))(tc, d, r_obs)
        # min over [t_k, t_{k+1}] of E ≥ (E_k + E_{k+1} − L_k (t_{k+1} − t_k)) / 2.
        return 0.5 * (e[:-1] + e[1:] - slack) <= 0.0

    return jax.lax.map(one_star, stars, batch_size=batch_size), L


@stage("occultation.flat_geometry")
def _flat_geometry(observer, eph, ts, *, batch_size):
    """d and r_obs at a flat list of epochs (the fine samples of all flagged intervals)."""
    d, r_obs, _ = jax.lax.map(lambda t: moon_geometry(observer, eph, t), ts, batch_size=batch_size)
    return d, r_obs


@stage("occultation.candidate_changes")
def _candidate_changes(stars, ts, d, r_obs, idx, ξ, *, batch_size):
    """Sign changes of E along each candidate's fine samples (rows of idx into the flat arrays).

    vmapped over a candidate's samples with the star fixed, so the star's trigonometry is done
    once per candidate, not once per sample.
    """

    def one(args):
        star, ii = args
        e = jax.vmap(lambda i: event_from_geometry(star, ts[i], d[i], r_obs[i], ξ))(ii)
        neg = e <= 0.0
        return neg[1:] != neg[:-1]

    return jax.lax.map(one, (stars, idx), batch_size=batch_size)


@stage("occultation.refine")
def _refine(observer, eph, stars, lo, hi, used, ξ, g):
    """Bisection on every bracket; dE/dt, kind, grazing and mask, sorted by time."""

    def solve(st, a, b):
        return solve_bracket(packed_event_function, (observer, eph, st, ξ), a, b)

    t, dEdt, conv = jax.vmap(solve)(stars, lo, hi)
    e_lo = jax.vmap(lambda st, a: packed_event_function(a, (observer, eph, st, ξ)))(stars, lo)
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
    # The scan and the coarse grid are padded (MIN_SCAN, MIN_COARSE) by repeating t1: a
    # repeated epoch adds nothing to a maximum, and its zero-width intervals are cut off again.
    n_scan = max(8, math.ceil((t1 - t0) / 1800.0))
    ts_scan = pad_pow2(np.linspace(t0, t1, n_scan + 1), MIN_SCAN, t1)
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
    tc = jnp.asarray(pad_pow2(tc_np, MIN_COARSE, t1))

    # 2. Coarse screen of every star (local Lipschitz bounds per interval).
    stars = catalog_stars(catalog)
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
    m_k = np.array([next_pow2(int(math.ceil(w / hh - 1e-9)), 1) for w, hh in zip(widths, h_k)])
    m_k = np.minimum(m_k, MAX_FINE_PER_INTERVAL)
    # The fine epochs of all flagged intervals as one flat, padded list (the geometry is
    # star-independent and computed once there); then E of each candidate on its interval's rows.
    if n_cand:
        ku, uc = np.unique(ki, return_inverse=True)
        mu = m_k[ku]
        off = np.r_[0, np.cumsum(mu + 1)]
        ts_f = np.concatenate(
            [tc_np[k] + widths[k] * (np.arange(mm + 1) / mm) for k, mm in zip(ku, mu)]
        )
        ts_fp = jnp.asarray(pad_pow2(ts_f, MIN_FINE_SAMPLES, ts_f[0]))
        d_f, r_f = _flat_geometry(observer, ephemeris, ts_fp, batch_size=1024)
        lo_l, hi_l, row_l = [], [], []
        # One static shape per power-of-two sample count (few: the counts are powers of two).
        for mb in np.unique(mu[uc]):
            sel = np.flatnonzero(mu[uc] == mb)
            # At least ~MIN_FINE_SAMPLES samples per group (and at most MAX_GROUP_ROW_FLOOR =
            # 512 rows of padding).
            floor = min(MAX_GROUP_ROW_FLOOR, max(1, MIN_FINE_SAMPLES // int(mb)))
            selp = pad_pow2(sel, floor, sel[0])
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
    cap = next_pow2(count, MIN_CAPACITY) if capacity is None else int(capacity)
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
