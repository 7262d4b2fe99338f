"""The study pipeline on one short arc: structure, scenarios and monotone sweeps."""

import numpy as np
import pytest

import lumiojax as lj
from lumiojax.frames import EarthOrientation
from lumiojax.study import (
    OCCULTATION,
    ArcPadding,
    StudyConfig,
    _measurement_names,
    analyse_arc,
    arc_jacobians,
    choose_quick_cycles,
    plan_arc,
    sweep_arc,
)

T0 = lj.time.tdb("2028-01-01T00:00:00")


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


_CFG = StudyConfig(degree_earth=2, degree_moon=4, grid_step_s=1800.0)


@pytest.fixture(scope="module")
def tables(eph):
    return EarthOrientation.build(eph.t_start, eph.t_stop), lj.load_catalog(6.0)


@pytest.fixture(scope="module")
def arc(eph, tables):
    eo, cat = tables
    # A state 40,000 km out of the Earth–Moon line at the L2 distance: the Earth stays clear of
    # the camera boresight, so occultations are visible.
    m = np.asarray(eph.state("moon", T0, "earth"))
    k = 1.0 + 61_350.0 / np.linalg.norm(m[:3])
    y0 = k * m
    n = np.cross(m[:3], m[3:])
    y0[:3] += 40_000.0 * n / np.linalg.norm(n)
    cfg = _CFG
    plan = plan_arc(1, T0, T0 + 3 * 86400.0, y0, eph=eph, eo=eo, catalog=cat, config=cfg)
    return plan, arc_jacobians(plan, eph=eph, eo=eo, catalog=cat, config=cfg)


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
    res = analyse_arc(J)
    rad, both = np.asarray(res.average)[:, :3]
    print(f"arc-average sigma R/T/N [m]: radiometric {rad * 1e3}, +occultations {both * 1e3}")
    assert np.all(both <= rad * (1 + 1e-9))


@pytest.mark.slow
def test_padding_changes_nothing(arc, tables):
    # Padding (more stochastic batches than the arc needs, more tracking rows, event slots and
    # grid epochs: what lets every arc of a study share one compilation) leaves the real rows of
    # H and the covariance as an unpadded computation gives them.
    plan, J = arc
    eph, (eo, cat), cfg = plan.dynamics.ephemeris, tables, _CFG
    need = plan.dynamics.stochastic_edges.size - 1
    plan_p = plan_arc(1, plan.t0, plan.t1, plan.y0, eph=eph, eo=eo, catalog=cat, config=cfg,
                      n_batches=need + 4)
    base = ArcPadding.for_plans([plan_p], cfg)
    pad = ArcPadding(base.n_tracking + 64, base.n_events + 32, base.n_grid + 7)
    Jp = arc_jacobians(plan_p, eph=eph, eo=eo, catalog=cat, config=cfg, padding=pad)
    assert Jp.names == J.names
    assert Jp.H.shape[0] == J.H.shape[0] + 2 * 64 + 32
    for kind in (0, 1, OCCULTATION):
        a = J.H[(J.kind == kind) & J.mask]
        b = Jp.H[(Jp.kind == kind) & Jp.mask]
        np.testing.assert_allclose(b, a, rtol=1e-7, atol=1e-9 * np.abs(a).max())
    np.testing.assert_allclose(np.asarray(analyse_arc(Jp).average),
                               np.asarray(analyse_arc(J).average), rtol=1e-7)


@pytest.mark.slow
def test_sweeps_are_monotone(arc):
    _, J = arc
    noise = sweep_arc(J, np.array([10.0, 1.0, 0.1]), np.full(3, 0.1))
    shape = sweep_arc(J, np.full(3, 1.0), np.array([1.0, 0.1, 0.01]))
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
    import math

    import jax
    import jax.numpy as jnp

    from lumiojax.study import ArcSensitivity

    _, J = arc
    model = ArcSensitivity(J)
    np.testing.assert_allclose(np.asarray(model(1.0, 0.1)),
                               np.asarray(analyse_arc(J).average)[1, :3], rtol=1e-8)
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
