"""The study pipeline on one short arc: structure, scenarios and monotone sweeps."""

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import QUICK, WIDE_EXTRA_BATCHES

from lumiojax.compiled import trace_counts
from lumiojax.study import (
    OCCULTATION,
    StudyConfig,
    analyse_arc,
    arc_noise,
    arc_parameters,
    arc_sensitivity,
    choose_quick_cycles,
    sweep_arc,
)
from lumiojax.study.jacobians import _measurement_names


def test_config_errors():
    with pytest.raises(ValueError, match="must be positive"):
        StudyConfig(occultation_sigma_s=0.0)
    with pytest.raises(ValueError, match="shape_model"):
        StudyConfig(shape_model="ellipsoid")
    with pytest.raises(ValueError, match="star_sigma"):
        StudyConfig(star_sigma="ucac")


def test_measurement_names_follow_the_estimation_scheme():
    st = ("CEBREROS", "KOUROU")
    got = _measurement_names(["station_dx[1,2]", "trop_wet[0]", "iono_night[1]", "eop.ut1"], st)
    assert got == ["station.KOUROU[2]", "trop_wet.CEBREROS", "iono_night.KOUROU", "eop.ut1"]


_CFG = QUICK


@pytest.fixture(scope="module")
def tables(earth_orientation, catalog):
    return earth_orientation, catalog


@pytest.fixture(scope="module")
def arc(study_arc):
    # The synthetic arc (tests/conftest.py): a state 40,000 km out of the Earth–Moon line at the
    # L2 distance, so the Earth stays clear of the camera boresight and occultations are
    # visible; padded as `lumiojax study` pads its cycles (one compilation with tests/test_cli.py).
    return study_arc


@pytest.mark.slow
def test_arc_structure_and_scenarios(arc):
    plan, J = arc
    n_occ = int(np.sum((J.kind == OCCULTATION) & J.mask))
    print(f"events: {plan.visibility_counts}; rows {J.H.shape[0]}, columns {J.H.shape[1]}")
    assert n_occ == plan.events["t"].size > 0
    assert int(J.mask.sum()) == int(plan.schedule.mask.sum()) + n_occ
    assert J.H.shape == (J.kind.size, len(J.names))
    assert J.names[:6] == [f"y0[{i}]" for i in range(6)]
    assert {"gm.moon", "gm.earth", "srp_scale", "moon_radius", "eop.ut1"} <= set(J.names)
    # Occultation times do not depend on station or media parameters, ranges not on stars.
    occ = (J.kind == OCCULTATION) & J.mask
    st_cols = [i for i, n in enumerate(J.names) if n.startswith(("station.", "trop_", "iono_"))]
    star_cols = [i for i, n in enumerate(J.names) if n.startswith("star.")]
    assert np.all(J.H[np.ix_(occ, st_cols)] == 0.0)
    assert np.all(J.H[np.ix_(J.kind != OCCULTATION, star_cols)] == 0.0)
    # An event time moves by ~1/|dE/dt| s per km of Moon radius (IFT: dt/dξ = 1/(dE/dt)).
    r = J.names.index("moon_radius")
    np.testing.assert_allclose(J.H[occ, r], 1.0 / J.dEdt[occ], rtol=1e-9)
    # The Jacobians carry no sigma: noise and a priori sigmas come with the configuration.
    assert not {"sigma_obs", "parameters"} & set(vars(J))
    res = analyse_arc(J, _CFG)
    rad, both = np.asarray(res.average)[:, :3]
    print(f"arc-average sigma R/T/N [m]: radiometric {rad * 1e3}, +occultations {both * 1e3}")
    assert np.all(both <= rad * (1 + 1e-9))


@pytest.mark.slow
def test_padding_changes_nothing_and_arcs_share_one_compilation(study_arc_unpadded, padded_arc,
                                                                arc_tools, wide_padding):
    # Padding (more stochastic batches than the arc needs, more tracking rows, event slots and
    # grid epochs: what lets every arc of a study share one compilation) leaves the real rows of
    # H and the covariance as an unpadded computation gives them. The padded batches carry no
    # column (a mask over the parameter pytree, not their names). `padded_arc` (conftest) is the
    # same plan with 4 more batches and `wide_padding` (>= 64 more tracking rows, >= 32 more
    # event slots, >= 7 more grid epochs); the unpadded arc has its own batch count and padding
    # (the command line's shapes for its cycle, conftest.study_arc).
    plan, J = study_arc_unpadded
    plan_p, Jp = padded_arc
    cfg, pad = _CFG, wide_padding
    need = plan.dynamics.stochastic_edges.size - 1
    assert need == np.ceil((plan.t1 - plan.t0) / 28800.0)  # the arc's own 8-h batches, no more
    assert plan_p.dynamics.stochastic_edges.size - 1 == need + WIDE_EXTRA_BATCHES
    n_tr, n_ev = int(np.sum(J.kind == 0)), int(np.sum(J.kind == OCCULTATION))
    assert pad.n_tracking - n_tr >= 64 and pad.n_events - n_ev >= 32
    assert pad.n_grid >= J.grid_ts.size + 7
    assert Jp.names == J.names
    assert Jp.H.shape[0] == J.H.shape[0] + 2 * (pad.n_tracking - n_tr) + (pad.n_events - n_ev)
    for kind in (0, 1, OCCULTATION):
        a = J.H[(J.kind == kind) & J.mask]
        b = Jp.H[(Jp.kind == kind) & Jp.mask]
        np.testing.assert_allclose(b, a, rtol=1e-7, atol=1e-9 * np.abs(a).max())
    np.testing.assert_allclose(np.asarray(analyse_arc(Jp, cfg).average),
                               np.asarray(analyse_arc(J, cfg).average), rtol=1e-7)
    # A second arc (a day later, as long) with the same batch count and padding: every compiled
    # stage of plan_arc and arc_jacobians is reused (eqx.debug.assert_max_traces counts).
    plan_fn, jacobians_fn = arc_tools
    before = trace_counts()
    plan_2 = plan_fn(2, plan.t0 + 86400.0, plan.t1 + 86400.0, np.asarray(
        plan_p.trajectory.state(plan.t0 + 86400.0)), n_batches=need + WIDE_EXTRA_BATCHES)
    J2 = jacobians_fn(plan_2, pad)
    assert J2.H.shape[0] == Jp.H.shape[0]  # same padded rows (columns: its own stars)
    after = trace_counts()
    stages = ("study.propagate_arc", "study.visibility", "study.arc_solution",
              "study.tracking_rows", "study.event_rows")
    print(f"\ntraces before/after the second arc: "
          f"{ {k: (before[k], after[k]) for k in stages} }")
    assert all(after[k] == before[k] for k in stages), (before, after)


@pytest.mark.slow
def test_sweeps_are_monotone(arc):
    _, J = arc
    model = arc_sensitivity(J, _CFG)
    noise = sweep_arc(model, np.array([10.0, 1.0, 0.1]), np.full(3, 0.1))
    shape = sweep_arc(model, np.full(3, 1.0), np.array([1.0, 0.1, 0.01]))
    for s in (noise, shape):
        assert np.all(np.diff(s, axis=0) <= 1e-12), s


def test_quick_cycles_pick_richest_and_poorest():
    class P:
        def __init__(self, n):
            self.events = {"t": np.zeros(n)}

    plans = {1: P(0), 2: P(50), 3: P(10), 4: P(200), 5: P(30)}
    # richest 4 (200), poorest with any 3 (10), median of (10, 30, 50, 200) is 2 (50)
    assert choose_quick_cycles(plans) == [2, 3, 4]
    # Ties go to the first cycle (as report.write_comparison and the figures take them).
    plans = {1: P(5), 2: P(200), 3: P(5), 4: P(200), 5: P(30)}
    assert choose_quick_cycles(plans) == [1, 2, 5]


@pytest.mark.slow
def test_sensitivity_model_value_and_gradient(arc):
    # ArcSensitivity at the nominal settings equals the covariance analysis (another code path:
    # covariance_analysis with its own column selection); its gradients w.r.t. the log noise and
    # log shape sigma are finite and equal central differences (the arc does not use every
    # station: unused consider columns must not turn the QR derivative into NaN).
    import dataclasses
    import math

    import jax
    import jax.numpy as jnp

    _, J = arc
    model = arc_sensitivity(J, _CFG)
    np.testing.assert_allclose(np.asarray(model(1.0, 0.1)),
                               np.asarray(analyse_arc(J, _CFG).average)[1, :3], rtol=1e-8)
    # Another noise setting of the same arc reuses the compiled covariance analysis.
    before = trace_counts()["estimation.covariance_analysis"]
    analyse_arc(J, dataclasses.replace(_CFG, occultation_sigma_s=3.0, doppler_sigma_km_s=5e-8))
    assert trace_counts()["estimation.covariance_analysis"] == before
    f = jax.jit(lambda a, b: model(jnp.exp(a), jnp.exp(b))[1:])
    x = (0.0, math.log(0.1))
    g = np.asarray(jax.jacfwd(lambda v: f(v[0], v[1]))(jnp.asarray(x)))
    assert np.all(np.isfinite(g))
    h = 1e-4
    fd = np.stack([(np.asarray(f(x[0] + h * (i == 0), x[1] + h * (i == 1)))
                    - np.asarray(f(x[0] - h * (i == 0), x[1] - h * (i == 1)))) / (2 * h)
                   for i in range(2)], axis=1)
    print(f"d sigma_T,N / d(ln sigma_t, ln sigma_shape): {g.ravel()}; FD {fd.ravel()}")
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6 * np.abs(fd).max())


def test_media_config_errors():
    with pytest.raises(ValueError, match="doppler_media"):
        StudyConfig(doppler_media="integrated")
    for bad in (0.0, -2.3e9, float("nan")):
        with pytest.raises(ValueError, match="iono_reference_hz"):
            StudyConfig(iono_reference_hz=bad)


@pytest.mark.slow
def test_with_media_equals_recomputed_measurement_jacobian(arc, tables):
    """`with_media` (column scaling, zeroed Doppler media rows) against the
    measurement-parameter Jacobian recomputed with the other media model: `two_way_rows` on the
    reference trajectory, differentiated directly, with the ionosphere at X-band and no media
    in Doppler. The Doppler sigma
    is a covariance setting (`arc_noise`), not part of the Jacobians."""
    import dataclasses

    import jax.numpy as jnp

    from lumiojax.measurements.range import default_params
    from lumiojax.stations import DOPPLER, ESTRACK
    from lumiojax.study import with_media

    plan, J = arc
    eo, _ = tables
    eph = plan.dynamics.ephemeris
    Jx = with_media(J, iono_reference_hz=8.4e9, doppler_media="none")
    assert (Jx.iono_reference_hz, Jx.doppler_media) == (8.4e9, "none")
    sig = arc_noise(Jx, dataclasses.replace(_CFG, doppler_sigma_km_s=5e-8))
    assert np.all(sig[J.kind == DOPPLER] == 5e-8)
    assert np.all(sig[J.kind != DOPPLER] == arc_noise(J, _CFG)[J.kind != DOPPLER])
    # Recompute the measurement-parameter columns of the radiometric rows with the other media
    # model: two_way_rows on the reference trajectory, differentiated in its own program.
    import jax

    from lumiojax.measurements import two_way_rows

    sch = plan.schedule
    stations = tuple(ESTRACK[n] for n in sch.stations)
    kind, mask = np.asarray(sch.kind), np.asarray(sch.mask)
    ir = np.flatnonzero((kind == 0) & mask)
    idp = np.flatnonzero((kind == 1) & mask)
    t_rx, s_rx = np.asarray(sch.t_receive), np.asarray(sch.station)
    pm = default_params(stations)

    def rows(p):
        r, d = two_way_rows(p, jnp.asarray(t_rx[ir]), jnp.asarray(s_rx[ir]),
                            jnp.asarray(t_rx[idp]), jnp.asarray(s_rx[idp]),
                            spacecraft_state=plan.trajectory, eph=eph, eo=eo, stations=stations,
                            doppler_media=False, iono_reference_hz=8.4e9)
        return jnp.concatenate([r, d])

    H2 = np.concatenate([np.asarray(a).reshape(a.shape[0], -1) for a in
                         jax.tree.leaves(jax.jit(jax.jacfwd(rows))(pm))], axis=1)
    from lumiojax.propagation import flatten_names

    names = _measurement_names(flatten_names(pm), tuple(sch.stations))
    rows = np.concatenate([np.flatnonzero((J.kind == 0) & J.mask),
                           np.flatnonzero((J.kind == DOPPLER) & J.mask)])
    cols = [J.names.index(n) for n in names]
    got, want = Jx.H[np.ix_(rows, cols)], H2[:, : len(names)]
    media = np.array([n.startswith(("trop_", "iono_")) for n in names])
    print(f"\nwith_media vs recomputed: media columns {np.max(np.abs(got - want)[:, media]):.2e}"
          f", other columns {np.max(np.abs(got - want)[:, ~media]):.2e} (max |H| "
          f"{np.max(np.abs(want)):.2e})")
    np.testing.assert_allclose(got[:, media], want[:, media], rtol=1e-10, atol=1e-13)
    # Other measurement columns (stations, EOP) see the media only through second-order
    # geometry (the elevation's dependence on the station position).
    np.testing.assert_allclose(got[:, ~media], want[:, ~media], rtol=1e-6,
                               atol=1e-9 * np.abs(want).max())
    with pytest.raises(ValueError, match="recompute"):
        with_media(Jx, doppler_media="rate")
    with pytest.raises(ValueError, match="doppler_sigma_km_s"):
        arc_noise(J, dataclasses.replace(_CFG, doppler_sigma_km_s=-1.0))


@pytest.mark.slow
def test_consider_budget_adds_up_and_matches_removing_each_group(arc):
    """Formal + group variances = the consider variance of `analyse_arc`; and each group's
    variance equals what the consider variance loses when that group alone is set to
    'ignore' and the covariance recomputed (an independent path: a new batch solve)."""

    from lumiojax.estimation.mapping import CONSIDER_GROUPS, covariance_analysis
    from lumiojax.study import budget_arc

    _, J = arc
    res = analyse_arc(J, _CFG)
    b = budget_arc(J, _CFG, res)
    sig = np.asarray(res.sigma_rtn)[:, :, :3]
    total = np.asarray(b.formal_var) + np.asarray(b.group_var).sum(axis=1)
    np.testing.assert_allclose(np.sqrt(total), sig, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.asarray(b.formal_var),
                               np.asarray(res.formal_sigma_rtn)[:, :, :3] ** 2, rtol=1e-9,
                               atol=1e-15)
    # shares add up to the arc-averaged consider sigma
    np.testing.assert_allclose(np.asarray(b.share).sum(axis=1), np.asarray(res.average)[:, :3],
                               rtol=1e-10)
    prefixes = dict(CONSIDER_GROUPS)
    checked = []
    for g, name in enumerate(b.groups):
        ps = arc_parameters(J, _CFG)
        for pre in prefixes[name]:
            ps = ps.with_role(pre + "*", "ignore")
        r2 = covariance_analysis(J, ps, arc_noise(J, _CFG), unknown="ignore")
        lost = sig**2 - np.asarray(r2.sigma_rtn)[:, :, :3] ** 2
        np.testing.assert_allclose(lost, np.asarray(b.group_var)[:, g], rtol=1e-6,
                                   atol=1e-9 * (sig**2).max())
        checked.append(name)
    print(f"\ngroups checked by removal: {checked}")
    rows = b.rows()
    assert {r["group"] for r in rows} == {"formal", "total", *b.groups}


def test_study_programs_hold_no_host_callback(study_arc, arc_tools, monkeypatch):
    def _callbacks(lowered) -> int:
        return lowered.as_text().count("python_cpu_callback")

    # What JAX's persistent compilation cache needs: no host callback in the plan's
    # propagation, the Jacobian programs, the covariance analysis, the budget and the sweep.
    import lumiojax.estimation.mapping as mapping
    import lumiojax.estimation.sensitivity as sensitivity
    import lumiojax.study.jacobians as sj
    import lumiojax.study.plan as sp
    from lumiojax.study import StudyConfig, analyse_arc, arc_sensitivity, budget_arc

    plan, J = study_arc
    captured = {}

    def capture(name, module, attr):
        real = getattr(module, attr)

        def spy(*args):
            captured[name] = (real, args)
            return real(*args)

        monkeypatch.setattr(module, attr, spy)

    capture("solution", sj, "_arc_solution")
    capture("tracking_rows", sj, "_tracking_rows")
    capture("event_rows", sj, "_event_rows")
    capture("analysis", mapping, "_analysis")
    capture("budget", mapping, "_budget")
    capture("propagation", sp, "_propagate_arc")
    _, jacobians = arc_tools
    jacobians(plan)  # the fixture's shapes: the compiled program is reused
    cfg = StudyConfig()
    budget_arc(J, cfg, analyse_arc(J, cfg))
    params = {**plan.dynamics.default_params(), "srp_scale": jnp.asarray(plan.srp_scale)}
    sp.propagate_arc(plan.dynamics, plan.y0, jnp.asarray(plan.t0), jnp.asarray(plan.t1),
                     cfg.solver_options, params)
    model = arc_sensitivity(J, cfg)
    counts = {name: _callbacks(fn.lower(*args)) for name, (fn, args) in captured.items()}
    counts["sweep"] = _callbacks(sensitivity._sweep.lower(model, jnp.ones(2), jnp.ones(2)))
    assert counts == {"solution": 0, "tracking_rows": 0, "event_rows": 0, "analysis": 0,
                      "budget": 0, "propagation": 0, "sweep": 0}


@pytest.mark.slow
def test_compile_ahead_serves_arc_jacobians(study_arc, arc_tools, eph, earth_orientation,
                                            catalog):
    # compile_ahead, started before any plan, compiles the programs arc_jacobians then calls:
    # with a mapping grid of another length (so the solution program is new), it traces the
    # solution program once and the row programs not at all (the session's arc compiled them
    # with the same shapes), and arc_jacobians traces nothing after it.
    from lumiojax.study import ArcPadding
    from lumiojax.study.jacobians import compile_ahead

    plan, J = study_arc
    _, jacobians = arc_tools
    pad = ArcPadding.for_plans([plan], QUICK)
    wider = dataclasses.replace(pad, n_grid=pad.n_grid + 3)
    stages = ("study.arc_solution", "study.tracking_rows", "study.event_rows")
    before = trace_counts()
    # y0 as run_study gives it: a function called in the thread.
    thread = compile_ahead(plan.t0, plan.t1, lambda: plan.y0, eph=eph, eo=earth_orientation,
                           catalog=catalog, n_batches=plan.dynamics.stochastic_edges.size - 1,
                           n_grid=wider.n_grid, config=QUICK)
    thread.join()
    assert thread.error is None, thread.error
    ahead = trace_counts()
    J2 = jacobians(plan, wider)
    after = trace_counts()
    assert [ahead[k] - before[k] for k in stages] == [1, 0, 0], (before, ahead)
    assert all(after[k] == ahead[k] for k in stages), (ahead, after)
    np.testing.assert_array_equal(J2.H, J.H)
    np.testing.assert_array_equal(J2.phi, J.phi)


@pytest.mark.slow
def test_rows_in_several_calls_equal_one(study_arc, arc_tools, monkeypatch):
    # The radiometric rows go TRACKING_CHUNK pairs per call and the events EVENT_CHUNK: in calls
    # of 100 pairs and 2 events (several, the last one padded, range and Doppler counts apart)
    # the Jacobian is the one of fewer, larger calls.
    import lumiojax.study.jacobians as sj

    plan, J = study_arc
    n_range, n_doppler, n_ev = (int(np.sum((J.kind == k) & J.mask)) for k in (0, 1, OCCULTATION))
    print(f"\n{n_range} range, {n_doppler} Doppler rows, {n_ev} events")
    assert max(n_range, n_doppler) > 2 * 100 and n_ev > 2 * 2 and n_ev % 2, (n_range, n_ev)
    assert max(n_range, n_doppler) <= sj.TRACKING_CHUNK
    monkeypatch.setattr(sj, "TRACKING_CHUNK", 100)
    monkeypatch.setattr(sj, "EVENT_CHUNK", 2)
    _, jacobians = arc_tools
    J2 = jacobians(plan)
    np.testing.assert_array_equal(J2.mask, J.mask)
    real = J.mask
    scale = np.maximum(np.abs(J.H[real]).max(axis=0), 1e-300)
    rel = np.abs(J2.H[real] - J.H[real]) / scale
    print(f"largest difference / column scale: {rel.max():.2e}")
    assert rel.max() <= 1e-13


def test_arc_jacobians_refuses_an_arc_without_tracking(study_arc, arc_tools):
    # No range or no Doppler row: a clear error before anything is compiled or run (the rows
    # would otherwise be indexed out of an empty array).
    plan, _ = study_arc
    _, jacobians = arc_tools
    sch = plan.schedule
    no_doppler = dataclasses.replace(sch, mask=np.asarray(sch.mask) & (np.asarray(sch.kind) == 0))
    with pytest.raises(ValueError, match=r"has \d+ range and 0 Doppler rows; the study needs "
                                         r"both"):
        jacobians(dataclasses.replace(plan, schedule=no_doppler))


def test_arc_jacobians_checks_the_event_brackets_on_the_host(study_arc, arc_tools):
    # The Jacobian program is traced without its per-evaluation checks: a bracket outside the
    # arc is refused on the host, before anything runs.
    import dataclasses

    plan, _ = study_arc
    _, jacobians = arc_tools
    ev = dict(plan.events)
    ev["upper"] = np.asarray(ev["upper"], dtype=float).copy()
    ev["upper"][0] = plan.t1 + 60.0
    with pytest.raises(ValueError, match="an event bracket lies outside the arc"):
        jacobians(dataclasses.replace(plan, events=ev))


# -- the flash localisation stage (study.localisation) -------------------------------------------
def _rtn_rows(r, v):
    # The RTN axes built here from their definition (independent of frames.rtn_matrix).
    R = r / np.linalg.norm(r)
    N = np.cross(r, v) / np.linalg.norm(np.cross(r, v))
    return np.stack([R, np.cross(N, R), N])


@pytest.fixture(scope="module")
def arc_localisation(arc, eph):
    from lumiojax.study.localisation import localise_arc

    plan, J = arc
    res = analyse_arc(J, _CFG)
    return J, res, localise_arc(J, res, _CFG, eph=eph)


def test_localisation_config_errors():
    for bad in (0.0, -10.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="pointing_sigma_arcsec must be positive"):
            StudyConfig(pointing_sigma_arcsec=bad)
    for bad in (0.0, 95.0):
        with pytest.raises(ValueError, match=r"localisation_max_emission_deg must be in \(0, 90\]"):
            StudyConfig(localisation_max_emission_deg=bad)
    with pytest.raises(ValueError, match="must divide 180"):
        StudyConfig(localisation_grid_deg=7.0)
    with pytest.raises(ValueError, match="localisation_step_s must be positive"):
        StudyConfig(localisation_step_s=0.0)


def test_position_covariance_icrf_inverts_the_rtn_rotation():
    from lumiojax.estimation.mapping import rtn_covariance
    from lumiojax.study.localisation import position_covariance_icrf

    rng = np.random.default_rng(3)
    r = rng.normal(size=(5, 3)) * 4e5
    v = rng.normal(size=(5, 3))
    A = rng.normal(size=(2, 5, 6, 6))
    P_rtn = A @ np.swapaxes(A, -1, -2) * 1e-4
    got = np.asarray(position_covariance_icrf(P_rtn, np.concatenate([r, v], axis=1)))
    for k in range(2):
        for g in range(5):
            M = _rtn_rows(r[g], v[g])
            np.testing.assert_allclose(got[k, g], M.T @ P_rtn[k, g, :3, :3] @ M, rtol=1e-12,
                                       atol=1e-18)
            # The variance along the radial and normal directions is the RTN diagonal's.
            assert M[0] @ got[k, g] @ M[0] == pytest.approx(P_rtn[k, g, 0, 0], rel=1e-12)
            assert M[2] @ got[k, g] @ M[2] == pytest.approx(P_rtn[k, g, 2, 2], rel=1e-12)
        # And back: estimation.mapping.rtn_covariance of the ICRF block gives the RTN block.
        P6 = np.zeros((5, 6, 6))
        P6[:, :3, :3] = got[k]
        back = np.asarray(rtn_covariance(jnp.asarray(P6), r, v))[:, :3, :3]
        np.testing.assert_allclose(back, P_rtn[k, :, :3, :3], rtol=1e-10, atol=1e-16)
    with pytest.raises(ValueError, match="must be \\(..., grid, n, n\\)"):
        position_covariance_icrf(P_rtn[:, :4], np.concatenate([r, v], axis=1))


def test_weighted_quantile_against_repeated_values():
    from lumiojax.study.localisation import weighted_quantile

    rng = np.random.default_rng(5)
    v = rng.normal(size=200)
    w = rng.integers(0, 5, size=200)
    rep = np.repeat(v, w)
    for q in (0.0, 0.05, 0.5, 0.95, 1.0):
        assert weighted_quantile(v, w, q) == np.quantile(rep, q, method="inverted_cdf")
    # Scaling the weights changes nothing.
    assert weighted_quantile(v, 2.5 * w, 0.5) == weighted_quantile(v, w, 0.5)
    assert np.isnan(weighted_quantile(v, np.zeros(200), 0.5))
    with pytest.raises(ValueError, match="weights must be >= 0"):
        weighted_quantile(v, -np.ones(200), 0.5)
    with pytest.raises(ValueError, match=r"q must be in \[0, 1\]"):
        weighted_quantile(v, w, 1.5)


@pytest.mark.slow
def test_localisation_stage_matches_surface_covariance(arc_localisation, eph):
    # One epoch of the stage against `localisation.surface_covariance` called directly at a
    # few grid points, with the ICRF covariance rotated here from the RTN one by hand.
    from lumiojax.localisation import EpochGeometry, dark_hemisphere_grid, surface_covariance

    J, res, loc = arc_localisation
    stride = round(_CFG.localisation_step_s / _CFG.grid_step_s)
    assert loc.stride == stride
    np.testing.assert_array_equal(loc.ts, np.asarray(J.grid_ts)[::stride])
    i = loc.map_epoch()
    g_idx = i * stride
    y = np.asarray(J.grid_states)[g_idx]
    g = EpochGeometry.from_ephemeris(eph, float(J.grid_ts[g_idx]), y[:3], y[3:])
    n_lat = round(180.0 / _CFG.localisation_grid_deg)
    grid = dark_hemisphere_grid(g, n_lat, 2 * n_lat,
                                max_emission=math.radians(_CFG.localisation_max_emission_deg))
    mask = np.asarray(grid.mask)
    np.testing.assert_array_equal(loc.mask[i], mask)
    assert mask.sum() > 100
    np.testing.assert_allclose(loc.area, np.asarray(grid.area), rtol=1e-14)
    # Points: the most and least oblique used, and three more spread over the used ones.
    used = np.flatnonzero(mask)
    ce = np.asarray(grid.cos_emission)[used]
    pts = {used[np.argmin(ce)], used[np.argmax(ce)], *used[np.linspace(0, used.size - 1, 3)
                                                            .astype(int)]}
    M = _rtn_rows(y[:3], y[3:])
    sig = np.radians(_CFG.pointing_sigma_arcsec / 3600.0)
    for k in range(2):
        P = M.T @ np.asarray(res.covariance_rtn)[k, g_idx, :3, :3] @ M
        for p in pts:
            sc = surface_covariance(g, np.asarray(grid.u_cam[p]), P, sig)
            major = lambda C: np.sqrt(np.linalg.eigvalsh(np.asarray(C))[-1])  # noqa: E731
            np.testing.assert_allclose(
                loc.sigma[k, :, i, p],
                [float(sc.sigma_major), major(sc.parts[0]), major(sc.parts[1])], rtol=1e-9)
    # Unused points hold nothing; the pointing part does not depend on the scenario.
    assert np.all(loc.sigma[:, :, ~loc.mask] == 0.0)
    np.testing.assert_array_equal(loc.sigma[0, 2], loc.sigma[1, 2])


@pytest.mark.slow
def test_localisation_follows_the_position_covariance(arc_localisation):
    # Where the +occultations position covariance is below the radiometric-only one (their
    # difference positive semi-definite), every flash is placed at least as well, and the
    # statistics follow; the whole is never below either of its parts.
    from lumiojax.study.localisation import position_covariance_icrf

    J, res, loc = arc_localisation
    stride = loc.stride
    P = np.asarray(position_covariance_icrf(np.asarray(res.covariance_rtn)[:, ::stride],
                                            np.asarray(J.grid_states)[::stride]))
    smaller = np.array([np.linalg.eigvalsh(P[0, e] - P[1, e]).min()
                        >= -1e-12 * np.abs(P[0, e]).max() for e in range(P.shape[1])])
    print(f"\nepochs with P_occ <= P_rad: {smaller.sum()} of {smaller.size}")
    assert smaller.any()
    m = loc.mask[smaller]
    for kind in range(2):  # total, orbit
        rad, occ = loc.sigma[0, kind][smaller][m], loc.sigma[1, kind][smaller][m]
        assert np.all(occ <= rad * (1 + 1e-9))
    tot, orb, pnt = loc.sigma[:, 0], loc.sigma[:, 1], loc.sigma[:, 2]
    assert np.all(tot >= np.maximum(orb, pnt) * (1 - 1e-12))
    rows = {r["scenario"]: r for r in loc.statistics()}
    rad, occ = rows["radiometric"], rows["radiometric+occultations"]
    print({k: (rad[k], occ[k]) for k in ("median_km", "orbit_median_km", "pointing_median_km")})
    if smaller.all():
        assert occ["orbit_median_km"] < rad["orbit_median_km"]
        assert occ["median_km"] <= rad["median_km"]
    for r in (rad, occ):
        assert r["median_km"] >= max(r["orbit_median_km"], r["pointing_median_km"])
        assert r["p95_km"] >= r["median_km"] > 0.0
        assert r["n_epochs"] == loc.ts.size
    assert rad["pointing_median_km"] == occ["pointing_median_km"]
    # The pointing part is linear in the pointing sigma: the break-even sigma is where the two
    # medians meet.
    assert rad["break_even_pointing_arcsec"] == pytest.approx(
        _CFG.pointing_sigma_arcsec * rad["orbit_median_km"] / rad["pointing_median_km"])


@pytest.mark.slow
def test_localisation_program_holds_no_host_callback(arc, arc_localisation, eph, monkeypatch):
    import lumiojax.study.localisation as sl

    J, res, _ = arc_localisation
    captured = {}
    real = sl._localise

    def spy(*args):
        captured["args"] = args
        return real(*args)

    monkeypatch.setattr(sl, "_localise", spy)
    before = trace_counts()["study.localisation"]
    sl.localise_arc(J, res, _CFG, eph=eph)
    assert trace_counts()["study.localisation"] == before  # every batch reuses one program
    assert real.lower(*captured["args"]).as_text().count("python_cpu_callback") == 0
    with pytest.raises(ValueError, match="do not match the arc's"):
        sl.localise_arc(J, eqx.tree_at(lambda r: r.covariance_rtn, res,
                                       res.covariance_rtn[:, :-1]), _CFG, eph=eph)


# -- the light-curve timing model (study.timing) -----------------------------------------------
@pytest.fixture(scope="module")
def arc_timing(arc, catalog):
    from lumiojax.study.timing import event_geometry, event_timing_sigmas

    plan, J = arc
    eph = plan.dynamics.ephemeris
    cfg = dataclasses.replace(_CFG, timing_model="lightcurve")
    return plan, J, cfg, event_geometry(plan, catalog, eph), \
        event_timing_sigmas(plan, catalog, eph, cfg)


@pytest.mark.slow
def test_event_timing_sigmas_from_the_events_geometry(arc_timing, catalog):
    # Each event's sigma is lightcurve.timing_sigma of its own star, limb rate and distance, one
    # scalar call at a time; the distance from the Moon's position read by jplephem directly
    # (DE421, independent of lumiojax.ephemeris) and the spacecraft's.
    from jplephem.spk import SPK

    from lumiojax.constants import R_MOON
    from lumiojax.ephemeris import default_kernel_path
    from lumiojax.lightcurve import DEFAULT_B_V, timing_sigma

    plan, J, cfg, g, sig = arc_timing
    n = plan.events["t"].size
    assert n > 3 and sig.shape == (n,) and np.all(np.isfinite(sig)) and np.all(sig > 0)
    kernel = SPK.open(default_kernel_path())
    stars = catalog.select(np.asarray(plan.events["star"], dtype=int))
    for i in (0, n // 2, n - 1):
        t = float(plan.events["t"][i])
        jd = 2451545.0 + t / 86400.0
        moon = kernel[3, 301].compute(jd) - kernel[3, 399].compute(jd)
        d = np.linalg.norm(np.asarray(plan.trajectory.position(t)) - moon)
        assert g["distance"][i] == pytest.approx(math.sqrt(d**2 - R_MOON**2), abs=1e-6)
        bv = float(stars.b_v[i]) if np.isfinite(stars.b_v[i]) else DEFAULT_B_V
        one = float(timing_sigma(float(stars.v[i]), abs(float(plan.events["dEdt"][i])),
                                 g["distance"][i], cfg.frame_s, b_v=bv))
        assert sig[i] == pytest.approx(one, rel=1e-12)
    # The light curve puts V < 6 stars in the millisecond range at 60 ms frames (0.12-0.49 ms
    # at V = 3-6 and 0.1 km/s, tests/test_lightcurve.py): far below the paper's 1 s.
    print(f"{n} events: light-curve sigma median {np.median(sig) * 1e3:.3g} ms, "
          f"{sig.min() * 1e3:.3g}-{sig.max() * 1e3:.3g} ms")
    assert np.median(sig) < 0.1


@pytest.mark.slow
def test_lightcurve_timing_model_enters_the_occultation_rows(arc_timing):
    from lumiojax.study.covariance import arc_noise

    plan, J, cfg, g, sig = arc_timing
    occ = np.asarray(J.kind) == OCCULTATION
    with pytest.raises(ValueError, match="needs the Jacobians' per-event sigmas"):
        arc_noise(J, cfg)
    real = np.asarray(J.mask)[occ]
    # Padded rows repeat the last event, as arc_jacobians pads them.
    j_lc = dataclasses.replace(J, event_sigma_s=np.concatenate(
        [sig, np.full(int(occ.sum()) - sig.size, sig[-1])]))
    rows = arc_noise(j_lc, cfg)
    np.testing.assert_array_equal(rows[occ][real], sig)
    np.testing.assert_array_equal(rows[~occ], arc_noise(J, _CFG)[~occ])
    # Every event weighted more than at the flat 1 s: the formal covariance can only shrink
    # (information adds), radiometric-only unchanged.
    assert np.all(sig < _CFG.occultation_sigma_s)
    flat, lc = analyse_arc(J, _CFG), analyse_arc(j_lc, cfg)
    fa, fl = np.asarray(flat.formal_average), np.asarray(lc.formal_average)
    np.testing.assert_allclose(fl[0], fa[0], rtol=1e-12)
    assert np.all(fl[1, :3] <= fa[1, :3] * (1 + 1e-12))


def test_timing_model_config_errors():
    with pytest.raises(ValueError, match="timing_model='fancy': use 'flat'"):
        StudyConfig(timing_model="fancy")
    with pytest.raises(ValueError, match="frame_s must be positive"):
        StudyConfig(frame_s=0.0)
