"""Stage 2 of the study: one arc's Jacobians, by autodiff only, free of every sigma.

The stacked observables — two-way range and Doppler rows, then occultation times — as a
function of every parameter, by `jax.jacfwd` in three compiled programs:

- `_arc_solution`: one dense solve of the variational equations (`propagation.linearised`)
  for the *dynamical* parameters (initial state, SRP scale, stochastic batches, GM of the Earth
  and Moon), which also gives Φ(t) = ∂x(t)/∂p on the mapping grid;
- `_tracking_rows`: range and Doppler rows (one light-time solution for both,
  `measurements.two_way_rows`), `TRACKING_CHUNK` pairs per call, differentiated with respect to
  the dynamical parameters through the solve's `LinearTrajectory` y(t) + Φ(t)·δp at δp = 0
  (the same Jacobian as `jax.jacfwd` through `propagate`, to 1e-14 on cycle 14, at a quarter of
  the cost) and to the radiometric parameters (stations, media, EOP) in the same `jax.jacfwd`;
- `_event_rows`: occultation times, `EVENT_CHUNK` events per call, differentiated by the
  implicit function theorem with respect to the dynamical parameters, the Moon's radius and
  the event's own star direction.

Their shapes depend on the force model's stochastic batch count and the mapping grid alone,
not on how many rows a study's cycles have, so `compile_ahead` compiles them in a thread while
the study plans its cycles (`study.run`). Until 2026-12-22 this was one program with every row
and every column (a star's columns on every row): the same Jacobians bit for bit on cycles 9
and 16 (`benchmarks/README.md`).

Rows are ordered: radiometric rows of the padded schedule (range and Doppler, with their mask),
then one row per visible occultation event. Noise and a priori sigmas are not here: they enter
the covariance calls (`study.covariance`).
"""

from __future__ import annotations

import dataclasses
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .. import constants
from ..compiled import prechecked, stage
from ..dynamics import Dynamics
from ..estimation.jacobians import OCCULTATION, Jacobians
from ..estimation.parameters import catalogue_star_sigma
from ..measurements import two_way_rows
from ..measurements.common import check_light_time_span
from ..measurements.media import IONO_REFERENCE_HZ, dispersive_scale
from ..measurements.range import default_params as radiometric_params
from ..occultation import Star, occultation_time
from ..padding import EVENT_QUANTUM, TRACKING_QUANTUM, pad_index, round_up
from ..propagation import (
    check_arc,
    flatten_names,
    linearised_split,
    raise_solve_failure,
    solve_failure,
)
from ..stars import T_HIPPARCOS
from ..stations import COUNT_TIME, DOPPLER, ESTRACK, RANGE
from .config import DOPPLER_MEDIA, StudyConfig
from .plan import ArcPlan
from .timing import event_timing_sigmas

__all__ = ["ArcJacobians", "ArcPadding", "arc_jacobians", "compile_ahead", "with_media",
           "mapping_grid", "state_partials", "row_epochs"]

#: Column-name prefixes of the media parameters (troposphere and ionosphere).
MEDIA_PREFIXES = ("trop_dry.", "trop_wet.", "iono_day.", "iono_night.")
#: Column-name prefixes of the ionosphere parameters.
IONO_PREFIXES = ("iono_day.", "iono_night.")


@dataclasses.dataclass
class ArcJacobians(Jacobians):
    """One science cycle's `estimation.Jacobians` (no sigmas) and what the study's parameter set
    and media variants need beside them.

    **Fields:** those of `estimation.jacobians.Jacobians` (`H`, `names`, `kind`, `mask`,
    `dEdt`, `phi`, `phi_names`, `grid_ts`, `grid_states`), then `hip` (stars observed, in
    column order), `n_batches` (real stochastic batches: the padded ones of `plan_arc` carry no
    column), `stations` (names, in the order of the station columns), `star_catalogue_sigma`
    ((stars, 2) Hipparcos 2 sigmas [rad] at the arc, or None), and the media model the rows were
    computed with (`iono_reference_hz`, `doppler_media`; see `StudyConfig` and `with_media`).
    Noise and a priori sigmas come from a `StudyConfig` at the covariance call
    (`study.covariance`), except `event_sigma_s`: with ``StudyConfig(timing_model="lightcurve")``
    the light-curve timing sigma [s] of each occultation row (`study.timing`; padded rows
    repeat the last event's), else None.
    """

    hip: np.ndarray
    n_batches: int
    stations: tuple
    star_catalogue_sigma: np.ndarray | None
    iono_reference_hz: float = IONO_REFERENCE_HZ
    doppler_media: str = "rate"
    event_sigma_s: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class ArcPadding:
    """Padded sizes shared by the arcs of a study, so that one compilation serves them all.

    **Fields:** `n_tracking` (rows per radiometric observable: range rows = Doppler rows),
    `n_events` (occultation rows), `n_grid` (mapping epochs). The stochastic batch count is
    the plan's (`plan_arc(n_batches=…)`).
    """

    n_tracking: int
    n_events: int
    n_grid: int

    @classmethod
    def for_plans(cls, plans, config: StudyConfig = StudyConfig()) -> ArcPadding:
        """The smallest padding holding every plan in `plans` (rounded up, so a few more arcs
        fit the same shapes)."""
        plans = list(plans)
        n_tr = max(int(np.sum(np.asarray(p.schedule.kind)[np.asarray(p.schedule.mask)] == RANGE))
                   for p in plans)
        n_ev = max(int(p.events["t"].size) for p in plans)
        n_grid = max(mapping_grid(p.t0, p.t1, config.grid_step_s).size for p in plans)
        return cls(round_up(n_tr, TRACKING_QUANTUM),
                   round_up(n_ev, EVENT_QUANTUM) if n_ev else 0, n_grid)


def mapping_grid(t0: float, t1: float, step: float) -> np.ndarray:
    """The mapping grid of one arc: every `step` seconds from `t0`, and `t1` [TDB s]."""
    grid = np.arange(t0, t1, step)
    return np.append(grid, t1) if grid[-1] < t1 else grid


def _measurement_names(flat: list[str], stations: tuple[str, ...]) -> list[str]:
    # radiometric parameter arrays are indexed by station: rename them to the estimation scheme
    out = []
    for n in flat:
        head, _, rest = n.partition("[")
        if head == "station_dx":
            i, j = rest.rstrip("]").split(",")
            out.append(f"station.{stations[int(i)]}[{j}]")
        elif head in ("trop_dry", "trop_wet", "iono_day", "iono_night"):
            out.append(f"{head}.{stations[int(rest.rstrip(']'))]}")
        else:
            out.append(n)
    return out


def _merge_dynamical(base, sub):
    # The free dynamical parameters into the model's: a subset of the GMs, the rest whole.
    return {**base, **sub, "gm": {**base["gm"], **sub["gm"]}}


def _free_dynamical(plan: ArcPlan):
    # The differentiated dynamical parameters of an arc: (y0, {GMs of the Earth and Moon,
    # SRP scale, stochastic batches}), in the order of the Jacobian's columns.
    return _free_parameters(plan.dynamics, plan.y0, plan.srp_scale)


def _free_parameters(dyn, y0, srp_scale):
    base = dyn.default_params()
    return (jnp.asarray(y0), {"gm": {"earth": base["gm"]["earth"], "moon": base["gm"]["moon"]},
                              "srp_scale": jnp.asarray(srp_scale),
                              "stochastic": base["stochastic"]})


def _used_columns(plan: ArcPlan, free_dyn):
    # Stochastic batches starting at or after t1 are padding: no observable or state sees them.
    # A mask with the structure of the free parameters, flattened in the columns' order.
    # Returns (kept column indices, their names, number of real batches).
    names_all = flatten_names({"y0": free_dyn[0]}) + flatten_names(free_dyn[1])
    edges = np.asarray(plan.dynamics.stochastic_edges)
    real_batch = edges[:-1] < plan.t1
    used = {**jax.tree.map(lambda x: np.ones(np.shape(x), dtype=bool), free_dyn[1]),
            "stochastic": np.broadcast_to(real_batch[:, None],
                                          np.shape(free_dyn[1]["stochastic"]))}
    column_used = np.concatenate([np.ones(np.size(free_dyn[0]), dtype=bool)]
                                 + [np.ravel(u) for u in jax.tree.leaves(used)])
    keep = np.flatnonzero(column_used)
    return keep, [names_all[i] for i in keep], int(np.sum(real_batch))


@stage("study.state_partials")
@prechecked
def _state_partials(dyn, free_dyn, t0, t1, ts, options):
    lin = linearised_split(dyn, free_dyn, dyn.default_params(), t0, t1, _merge_dynamical,
                           options, throw=False)
    return jax.vmap(lin.jacobian)(ts), solve_failure(lin.solution)


def state_partials(plan: ArcPlan, ts, config: StudyConfig = StudyConfig()) -> np.ndarray:
    r"""$\partial x(t)/\partial p$ at the epochs `ts` [TDB s] of the arc, (len(ts), 6, p),
    columns those of `arc_jacobians`' `phi_names` (one solve of the variational equations,
    the same as the Jacobian program's). The sequential filter needs them at every row's
    epoch (`study.sequential`)."""
    ts = np.asarray(ts, dtype=float)
    if ts.size and not (ts.min() >= plan.t0 - 1e-6 and ts.max() <= plan.t1 + 1e-6):
        raise ValueError(f"state_partials: epochs outside arc {plan.number} "
                         f"[{plan.t0:.3f}, {plan.t1:.3f}] s TDB")
    free_dyn = _free_dynamical(plan)
    check_arc(plan.dynamics, plan.y0, plan.t0, plan.t1)
    phi, (max_steps, failed) = _state_partials(
        plan.dynamics, free_dyn, jnp.asarray(plan.t0), jnp.asarray(plan.t1),
        jnp.asarray(np.clip(ts, plan.t0, plan.t1)), config.solver_options)
    raise_solve_failure(max_steps, failed, config.solver_options)
    keep, _, _ = _used_columns(plan, free_dyn)
    return np.asarray(phi)[:, :, keep]


def row_epochs(plan: ArcPlan, padding: ArcPadding) -> np.ndarray:
    """The epoch [TDB s] of each row of `arc_jacobians(plan, padding=padding)`, in its order:
    range and Doppler reception epochs, then event times (padded rows repeat the first)."""
    sch, ev = plan.schedule, plan.events
    kind_s, mask_s = np.asarray(sch.kind), np.asarray(sch.mask)
    t_rx = np.asarray(sch.t_receive)
    ir = np.flatnonzero((kind_s == RANGE) & mask_s)
    idp = np.flatnonzero((kind_s == DOPPLER) & mask_s)
    n_ev = int(ev["t"].size)
    parts = [t_rx[ir][pad_index(ir.size, padding.n_tracking)],
             t_rx[idp][pad_index(idp.size, padding.n_tracking)]]
    if n_ev:
        parts.append(np.asarray(ev["t"], dtype=float)[pad_index(n_ev, padding.n_events)])
    return np.concatenate(parts)


#: Rows per call of the Jacobian programs: range + Doppler pairs, and occultation events. The
#: programs' shapes then depend on the force model alone (its stochastic batch count), not on a
#: study's padding, so they can be compiled before the plans exist (`compile_ahead`).
TRACKING_CHUNK = 512
EVENT_CHUNK = 64


@stage("study.arc_solution")
@prechecked
def _arc_solution(dyn, free_dyn, t0, t1, grid, options):
    # One dense solve of the variational equations gives y(t) and Φ(t) = ∂y(t)/∂x for every
    # dynamical column x; the rows are differentiated (`_tracking_rows`, `_event_rows`) through
    # the trajectory y(t) + Φ(t)·dx at dx = 0, without carrying each column through the solver.
    # Traced without its per-evaluation checks (`compiled.prechecked`), which `arc_jacobians`
    # makes on the host, and without throwing: the solve's failure flags are returned. No
    # program here holds a host callback, so JAX's persistent compilation cache keeps them.
    lin = linearised_split(dyn, free_dyn, dyn.default_params(), t0, t1, _merge_dynamical,
                           options, throw=False)
    states = jax.vmap(lin.state)(grid)
    phi = jax.vmap(lin.jacobian)(grid)
    return lin, states, phi, solve_failure(lin.solution)


@stage("study.tracking_rows")
@prechecked
def _tracking_rows(lin, pm, t_range, s_range, t_doppler, s_doppler, eph, eo, stations,
                   media_model):
    # Range and Doppler rows (one vmapped light-time solution, `measurements.two_way_rows`) and
    # their Jacobian w.r.t. the dynamical offset and the radiometric parameters (one jacfwd).
    f_ref, doppler_media = media_model
    x_pm, unravel = ravel_pytree(pm)
    n_dyn = lin.dp.size

    def h(x):
        traj = eqx.tree_at(lambda tr: tr.dp, lin, x[:n_dyn])
        rng, dop = two_way_rows(unravel(x[n_dyn:]), t_range, s_range, t_doppler, s_doppler,
                                spacecraft_state=traj, eph=eph, eo=eo, stations=stations,
                                doppler_media=doppler_media, iono_reference_hz=f_ref)
        return jnp.concatenate([rng, dop])

    H = jax.jacfwd(h)(jnp.concatenate([lin.dp, x_pm]))
    return H[:, :n_dyn], H[:, n_dyn:]


@stage("study.event_rows")
@prechecked
def _event_rows(lin, radius, ra, dec, parallax, pm_ra, pm_dec, lower, upper, eph):
    # Occultation times by the implicit function theorem, each event's row w.r.t. the dynamical
    # offset, the Moon's radius and its own star's tangent-plane offsets α* = Δα cos δ (east)
    # and δ (north), as the estimation names them: (events, n_dyn + 3).
    n_dyn = lin.dp.size

    def occ(x, a, d, plx, pmr, pmd, lo, hi):
        traj = eqx.tree_at(lambda tr: tr.dp, lin, x[:n_dyn])
        star = Star(a + x[n_dyn + 1] / jnp.cos(d), d + x[n_dyn + 2], plx, pmr, pmd)
        return occultation_time(traj, eph, star, x[n_dyn], lo, hi).t

    x0 = jnp.concatenate([lin.dp, jnp.stack([radius, jnp.zeros_like(radius),
                                             jnp.zeros_like(radius)])])
    return jax.vmap(jax.jacfwd(occ), in_axes=(None, 0, 0, 0, 0, 0, 0, 0))(
        x0, ra, dec, parallax, pm_ra, pm_dec, lower, upper)


def _chunks(n: int, size: int, calls: int | None = None) -> list[np.ndarray]:
    # Indices of n rows in `calls` calls of `size` rows each (default: as few as hold them);
    # the padding repeats row 0.
    calls = max(1, -(-n // size)) if calls is None else calls
    idx = pad_index(n, calls * size)
    return [idx[i:i + size] for i in range(0, idx.size, size)]


def compile_ahead(t0: float, t1: float, y0, *, eph, eo, catalog, n_batches: int, n_grid: int,
                  config: StudyConfig = StudyConfig(), stations: tuple[str, ...] | None = None,
                  ) -> threading.Thread:
    """Start a thread that compiles the Jacobian programs of `arc_jacobians` for arcs with
    `n_batches` stochastic batches (`plan_arc(n_batches=)`) and an `ArcPadding` of `n_grid`
    mapping epochs, before any plan exists: their shapes depend on nothing else (rows go in
    calls of `TRACKING_CHUNK` and `EVENT_CHUNK`).

    XLA compiles without holding Python's lock, so on a machine with a core to spare the
    ~25 s of the first cycle's Jacobian programs (tracing, then XLA) run beside the plans of
    the study's cycles. The thread solves the variational equations of the arc [`t0`, `t1`]
    from `y0` once (the row programs are compiled on its trajectory; `y0` may be a function
    returning it, called in the thread); `eph`, `eo`, `catalog` and `config` must be those the
    study then passes to `arc_jacobians` (`stations`: the schedule's, default every ESTRACK
    station), or the later calls compile their own programs.
    Join the thread before the first `arc_jacobians` call; a failure in it only means that call
    compiles (and reports any real error) itself (the thread's exception, if any, is left in
    its `error` attribute).
    """
    st_all = tuple(ESTRACK[n] for n in (tuple(ESTRACK) if stations is None else stations))

    def run():
        try:
            y = np.asarray(y0() if callable(y0) else y0, dtype=float)
            dyn = Dynamics.lumio(eph, t0=t0, t1=t1, degree_earth=config.degree_earth,
                                 degree_moon=config.degree_moon, earth_orientation=eo,
                                 n_batches=n_batches)
            # Arrays as arc_jacobians makes them (numpy in, the same dtypes and weak types).
            grid = jnp.asarray(np.full(n_grid, float(t0)))
            lin, *_ = _arc_solution(dyn, _free_parameters(dyn, y, 1.0), jnp.asarray(t0),
                                    jnp.asarray(t1), grid, config.solver_options)
            z = jnp.asarray(np.full(TRACKING_CHUNK, float(t0)))
            s = jnp.asarray(np.zeros(TRACKING_CHUNK, dtype=np.int32))
            e = np.zeros(EVENT_CHUNK, dtype=int)
            _tracking_rows.lower(lin, radiometric_params(st_all), z, s, z, s, eph, eo, st_all,
                                 config.media_model).compile()
            st = catalog.select(e)
            lo = np.full(EVENT_CHUNK, float(t0))
            _event_rows.lower(lin, jnp.asarray(constants.R_MOON), st.ra, st.dec, st.parallax,
                              st.pm_ra, st.pm_dec, jnp.asarray(lo), jnp.asarray(lo + 1.0),
                              eph).compile()
        except Exception as err:  # noqa: BLE001 - arc_jacobians' own call reports real errors
            th.error = err

    th = threading.Thread(target=run, name="lumiojax-compile-jacobians", daemon=True)
    th.error = None
    th.start()
    return th


def arc_jacobians(plan: ArcPlan, *, eph, eo, catalog, config=StudyConfig(),
                  padding: ArcPadding | None = None) -> ArcJacobians:
    """The Jacobians of one arc's observables and of its state on the mapping grid.

    See the module docstring: one `jax.jacfwd`, dynamical parameters through the propagation,
    measurement parameters on the same reference trajectory. Rows, events and grid epochs are
    padded to `padding` (masked rows; repeated epochs) so that every arc of a study runs the same
    compiled program; stochastic batches after the arc's end (padding of `plan_arc`) are dropped
    from the columns.

    **Arguments:**

    - `plan`: the `ArcPlan` from `plan_arc`.
    - `eph`, `eo`, `catalog`, `config`: as `plan_arc`.
    - `padding`: the shared `ArcPadding` (default: this plan's own, `ArcPadding.for_plans`).

    **Returns:**

    An `ArcJacobians`.
    """
    dyn, t0, t1 = plan.dynamics, plan.t0, plan.t1
    sch, ev = plan.schedule, plan.events
    pad = ArcPadding.for_plans([plan], config) if padding is None else padding
    st_names = tuple(sch.stations)
    stations = tuple(ESTRACK[n] for n in st_names)
    grid = mapping_grid(t0, t1, config.grid_step_s)
    n_grid = grid.size
    if n_grid > pad.n_grid:
        raise ValueError(f"arc {plan.number} needs {n_grid} grid epochs, padding has {pad.n_grid}")
    grid_p = np.concatenate([grid, np.full(pad.n_grid - n_grid, grid[-1])])

    kind_s, mask_s = np.asarray(sch.kind), np.asarray(sch.mask)
    ir = np.flatnonzero((kind_s == RANGE) & mask_s)
    idp = np.flatnonzero((kind_s == DOPPLER) & mask_s)
    n_ev = int(ev["t"].size)
    if ir.size > pad.n_tracking or idp.size > pad.n_tracking or n_ev > pad.n_events:
        raise ValueError(
            f"arc {plan.number} ({ir.size} tracking samples, {n_ev} events) does not fit the "
            f"padding {pad}; build it with ArcPadding.for_plans over all arcs"
        )
    rr, rd = pad_index(ir.size, pad.n_tracking), pad_index(idp.size, pad.n_tracking)
    # Station indices as int32 whatever the schedule holds (compile_ahead makes the same).
    t_rx, s_rx = np.asarray(sch.t_receive), np.asarray(sch.station, dtype=np.int32)
    m_ev = pad.n_events if n_ev else 0
    re = pad_index(n_ev, m_ev) if n_ev else np.zeros(0, dtype=int)
    if ir.size == 0 or idp.size == 0:
        raise ValueError(f"arc {plan.number} has {ir.size} range and {idp.size} Doppler rows; "
                         "the study needs both: plan it with tracking passes (plan_arc(passes=))")
    p_meas0 = radiometric_params(stations)
    free_dyn = _free_dynamical(plan)
    # The checks the programs leave out, on the host: the arc (with the occultation search's
    # 5 s of light-time margin before it), the event brackets inside it (the mapping grid is,
    # by construction) and the light-time epochs once the trajectory is known.
    check_arc(dyn, plan.y0, t0, t1)
    if t0 - 5.0 < eph.t_start:
        raise ValueError(f"arc {plan.number} starts less than 5 s (the Moon's light time, with "
                         "margin) after the ephemeris window; build the Ephemeris over a wider "
                         "window")
    lo_ev, hi_ev = np.asarray(ev["lower"], dtype=float), np.asarray(ev["upper"], dtype=float)
    if n_ev and not (np.all(lo_ev >= t0 - 1e-6) and np.all(hi_ev <= t1 + 1e-6)
                     and np.all(lo_ev < hi_ev)):
        raise ValueError(f"arc {plan.number}: an event bracket lies outside the arc "
                         f"[{t0:.3f}, {t1:.3f}] s TDB; take the events of this arc's plan_arc")
    lin, states, phi, (max_steps, failed) = _arc_solution(
        dyn, free_dyn, jnp.asarray(t0), jnp.asarray(t1), jnp.asarray(grid_p),
        config.solver_options)
    raise_solve_failure(max_steps, failed, config.solver_options)
    states = np.asarray(states)[:n_grid]
    # Reception epochs (both ends of every Doppler count) against the trajectory's span, with
    # the light time bounded by the largest distance on the mapping grid and the motion
    # between two grid epochs.
    r_max = float(np.max(np.linalg.norm(states[:, :3], axis=1))
                  + 0.5 * config.grid_step_s * np.max(np.linalg.norm(states[:, 3:], axis=1)))
    half = 0.5 * COUNT_TIME  # two_way_rows' count, as `_tracking_rows` calls it
    check_light_time_span(np.concatenate([t_rx[ir], t_rx[idp] - half, t_rx[idp] + half]),
                          t0, t1, r_max)
    # Range and Doppler rows, TRACKING_CHUNK of each per call.
    n_dyn = int(lin.dp.size)
    n_calls = -(-max(ir.size, idp.size) // TRACKING_CHUNK)
    parts = []
    for jr, jd in zip(_chunks(ir.size, TRACKING_CHUNK, n_calls),
                      _chunks(idp.size, TRACKING_CHUNK, n_calls)):
        parts.append(_tracking_rows(
            lin, p_meas0, jnp.asarray(t_rx[ir][jr]), jnp.asarray(s_rx[ir][jr]),
            jnp.asarray(t_rx[idp][jd]), jnp.asarray(s_rx[idp][jd]), eph, eo, stations,
            config.media_model))
    H_tr_dyn = np.concatenate([np.asarray(d) for d, _ in parts]).reshape(
        n_calls, 2, TRACKING_CHUNK, n_dyn)
    H_tr_pm = np.concatenate([np.asarray(m) for _, m in parts]).reshape(
        n_calls, 2, TRACKING_CHUNK, -1)
    n_pm = H_tr_pm.shape[-1]
    # Rows in call order -> real rows -> the study's padded layout (pad_index: copies of row 0).
    flat = lambda a, i: a[:, i].reshape(-1, a.shape[-1])  # noqa: E731
    Hr_dyn, Hd_dyn = flat(H_tr_dyn, 0)[rr], flat(H_tr_dyn, 1)[rd]
    Hr_pm, Hd_pm = flat(H_tr_pm, 0)[rr], flat(H_tr_pm, 1)[rd]
    # Occultation rows, EVENT_CHUNK per call: d t / d(dynamical, Moon radius, own star α*, δ).
    He = np.zeros((0, n_dyn + 3))
    if n_ev:
        ev_parts = []
        for je in _chunks(n_ev, EVENT_CHUNK):
            st = catalog.select(np.asarray(ev["star"], dtype=int)[je])
            ev_parts.append(np.asarray(_event_rows(
                lin, jnp.asarray(constants.R_MOON), st.ra, st.dec, st.parallax, st.pm_ra,
                st.pm_dec, jnp.asarray(lo_ev[je]), jnp.asarray(hi_ev[je]), eph)))
        He = np.concatenate(ev_parts)[:n_ev][re]
    nt = pad.n_tracking
    H_dyn = np.concatenate([Hr_dyn, Hd_dyn, He[:, :n_dyn]])
    keep, names_dyn, n_used = _used_columns(plan, free_dyn)
    H_dyn, phi = H_dyn[:, keep], np.asarray(phi)[:n_grid][:, :, keep]
    names_pm = _measurement_names(flatten_names(p_meas0), st_names)
    if len(names_pm) != n_pm:
        raise AssertionError(f"{len(names_pm)} radiometric parameter names for {n_pm} columns")
    cols = [np.concatenate([Hr_pm, Hd_pm, np.zeros((m_ev, n_pm))]),
            np.concatenate([np.zeros(2 * nt), He[:, n_dyn]])[:, None]]
    hips = np.asarray(ev["hip"], dtype=int)
    uniq, first = np.unique(hips, return_index=True)
    # One star seen in several events is one parameter: its column holds each of its (real)
    # events' derivatives; padded rows have none.
    real_ev = np.arange(m_ev) < n_ev
    star_names = []
    for hip in uniq:
        sel = real_ev & (hips[re] == hip) if n_ev else np.zeros(0, dtype=bool)
        for k in (1, 2):
            c = np.zeros(2 * nt + m_ev)
            c[2 * nt:][sel] = He[sel, n_dyn + k]
            cols.append(c[:, None])
        star_names += [f"star.{hip}.ra", f"star.{hip}.dec"]
    H = np.concatenate([H_dyn] + cols, axis=1)
    names = names_dyn + names_pm + ["moon_radius"] + star_names

    kind = np.concatenate([np.full(nt, RANGE), np.full(nt, DOPPLER), np.full(m_ev, OCCULTATION)])
    real = lambda n, size: np.arange(size) < n  # noqa: E731
    mask = np.concatenate([real(ir.size, nt), real(idp.size, nt), real(n_ev, m_ev)])
    dEdt = np.concatenate([np.ones(2 * nt), np.asarray(ev["dEdt"])[re]])
    star_sig = None
    if uniq.size:
        # Hipparcos 2 sigmas propagated from J1991.25 to the arc with the proper-motion errors.
        obs = catalog.select(np.asarray(ev["star"], dtype=int)[first])
        years = (t0 - T_HIPPARCOS) / (365.25 * constants.DAY)
        star_sig = np.stack([
            catalogue_star_sigma(np.asarray(obs.e_ra), np.asarray(obs.e_pm_ra), years),
            catalogue_star_sigma(np.asarray(obs.e_dec), np.asarray(obs.e_pm_dec), years),
        ], axis=1)
    event_sigma = None
    if config.timing_model == "lightcurve":
        event_sigma = event_timing_sigmas(plan, catalog, eph, config)[re] if n_ev else \
            np.zeros(0)
    return ArcJacobians(H, names, kind, mask, dEdt, phi, names_dyn, grid, states, uniq, n_used,
                        st_names, star_sig, float(config.iono_reference_hz),
                        config.doppler_media, event_sigma)


def with_media(j: ArcJacobians, *, iono_reference_hz: float | None = None,
               doppler_media: str | None = None) -> ArcJacobians:
    r"""The same Jacobians under another media model, without recomputing anything (the Doppler
    noise is a covariance setting: `StudyConfig.doppler_sigma_km_s`).

    - Ionosphere reference frequency $f_a \to f_b$: each leg's delay is $z_{ref}(f_{ref}/f)^2$,
      so the partial with respect to $z_b$ is $(f_b/f_a)^2$ times the one w.r.t. $z_a$; the
      ionosphere columns are scaled by that factor (the a priori sigma stays Table 3's, now read
      at $f_b$).
    - ``doppler_media="none"`` from ``"rate"``: the media columns of the Doppler rows are zeroed
      (a media delay then enters range only). The reverse needs the rates: recompute with
      `arc_jacobians` and ``StudyConfig(doppler_media="rate")``.

    Arguments left as None keep `j`'s value. The media columns equal those `arc_jacobians`
    computes under the new settings to round-off; the other columns of the Doppler rows differ
    by the media's second-order dependence on the geometry (a media delay's partial with
    respect to a station or spacecraft position, through the elevation: ≲ 1e-6 of the column,
    tested), which is neglected.
    """
    H = np.array(j.H, dtype=float)
    f_new = j.iono_reference_hz if iono_reference_hz is None else float(iono_reference_hz)
    media_new = j.doppler_media if doppler_media is None else doppler_media
    if media_new not in DOPPLER_MEDIA:
        raise ValueError(f"doppler_media={media_new!r}: use one of {DOPPLER_MEDIA}")
    iono = np.array([n.startswith(IONO_PREFIXES) for n in j.names])
    H[:, iono] *= dispersive_scale(f_new, j.iono_reference_hz)
    if media_new != j.doppler_media:
        if media_new == "rate":
            raise ValueError("these Jacobians were computed without media in the Doppler rows; "
                             "recompute them with arc_jacobians(config=StudyConfig("
                             "doppler_media='rate'))")
        media = np.array([n.startswith(MEDIA_PREFIXES) for n in j.names])
        H[np.ix_(j.kind == DOPPLER, media)] = 0.0
    return dataclasses.replace(j, H=H, iono_reference_hz=f_new, doppler_media=media_new)


