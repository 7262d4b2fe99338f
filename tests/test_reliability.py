"""Bad input gets a clear error before any expensive work (issue 21's table, the rows done so far).

Each test names the row of the table it covers. The references are the rules themselves (the
packaged field's own maximum degree read from its file, the brightest star's V), not the code
under test.
"""

import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import lumiojax  # noqa: F401
from lumiojax.estimation import Jacobians, batch_covariance, lumio_table3
from lumiojax.estimation.jacobians import OCCULTATION
from lumiojax.estimation.sensitivity import ArcSensitivity
from lumiojax.gravity import GravityField
from lumiojax.propagation import SolverOptions
from lumiojax.stations import ESTRACK, get_station
from lumiojax.study import StudyConfig


# -- `StudyConfig(vmax=-5)`, `degree_moon=500`: accepted, failed ~10 s into the run -------------
@pytest.mark.parametrize("kw, match", [
    (dict(vmax=-5.0), r"vmax=-5.0: the magnitude cut must be a finite V above -1.46"),
    (dict(vmax=float("nan")), r"vmax=nan"),
    (dict(degree_moon=500), r"degree_moon=500: the Moon's field .* integer in 0\.\.20"),
    (dict(degree_earth=31), r"degree_earth=31: the Earth's field .* integer in 0\.\.30"),
    (dict(degree_earth=2.5), r"degree_earth=2.5"),
    (dict(degree_moon=-1), r"degree_moon=-1"),
])
def test_study_config_refuses_impossible_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        StudyConfig(**kw)


def test_config_degree_limits_are_the_packaged_files():
    # The limits are what the files hold: loading one degree more fails, the limit itself loads.
    for model in ("EGM2008", "GL0660B"):
        top = GravityField.max_degree(model)
        assert GravityField.load(model, top).degree == top
        with pytest.raises(ValueError, match="holds coefficients only up to degree"):
            GravityField.load(model, top + 1)
    StudyConfig(degree_earth=30, degree_moon=20, vmax=-1.0)  # the extremes are accepted
    with pytest.raises(ValueError, match="unknown packaged field"):
        GravityField.max_degree("EIGEN-GL04C")


# -- NaN in an unmasked row of H (`batch_covariance`): NaN covariance, no error ----------------
def test_batch_covariance_refuses_a_non_finite_unmasked_row():
    rng = np.random.default_rng(1)
    H = rng.normal(size=(8, 3))
    sig, ap = np.ones(8), np.full(3, 10.0)
    mask = np.ones(8, bool)
    good = batch_covariance(H, sig, mask, [0, 1], [2], ap)
    H_bad = H.copy()
    H_bad[5, 1] = np.nan
    with pytest.raises(Exception, match="H has a NaN or infinite entry in an unmasked row"):
        np.asarray(batch_covariance(H_bad, sig, mask, [0, 1], [2], ap).covariance)
    # The same row masked out (padding may hold anything): the other rows' covariance.
    m2 = mask.copy()
    m2[5] = False
    ref = batch_covariance(np.delete(H, 5, 0), np.delete(sig, 5), np.delete(mask, 5), [0, 1],
                           [2], ap)
    got = batch_covariance(H_bad, sig, m2, [0, 1], [2], ap)
    np.testing.assert_allclose(np.asarray(got.covariance), np.asarray(ref.covariance),
                               rtol=1e-12)
    assert np.all(np.isfinite(np.asarray(good.covariance)))


def test_arc_sensitivity_refuses_a_non_finite_unmasked_row():
    # A small synthetic arc (as tests/test_parallel.py): one NaN in a real radiometric row.
    rng = np.random.default_rng(0)
    ps = lumio_table3(3, [101], ["CEBREROS"])
    names = ps.names
    dyn = [n for n in names if n.startswith(("y0", "gm.", "srp_scale", "stochastic"))]
    kind = np.concatenate([np.zeros(10, int), np.ones(10, int), np.full(4, OCCULTATION)])
    H = rng.normal(size=(kind.size, len(names)))
    n_grid = 5
    states = np.tile([4e5, 5e4, 1e4, -0.1, 1.0, 0.05], (n_grid, 1))
    J = Jacobians(H, names, kind, np.ones(kind.size, bool), np.where(kind == OCCULTATION, 0.5, 1),
                  rng.normal(size=(n_grid, 6, len(dyn))), dyn, np.linspace(0, 86400, n_grid),
                  states)
    sig = J.row_sigmas(0.015, 1e-7, 1.0)
    assert np.all(np.isfinite(np.asarray(ArcSensitivity(J, ps, sig)(1.0, 0.1))))
    H[3, 7] = np.inf
    with pytest.raises(ValueError, match="NaN or infinite entries in 1 unmasked rows .*row 3"):
        ArcSensitivity(J, ps, sig)


# -- `rtol = atol = -1`: accepted ----------------------------------------------------------------
def test_negative_tolerances_are_refused():
    for kw in (dict(rtol=-1.0, atol=-1.0), dict(rtol=0.0), dict(atol=float("inf"))):
        with pytest.raises(ValueError, match="SolverOptions"):
            SolverOptions(**kw)
    with pytest.raises(ValueError, match="rtol"):
        StudyConfig(rtol=-1.0)


# -- `ESTRACK['cebreros']`: KeyError, while `range_2way` takes lower case ------------------------
def test_station_table_takes_every_spelling_get_station_takes():
    for name in ("cebreros", "Cebreros", "DSA 2", "new norcia", "NEW_NORCIA", "kourou"):
        assert ESTRACK[name] is ESTRACK[get_station(name).name]
        assert name in ESTRACK
    assert list(ESTRACK) == ["CEBREROS", "MALARGUE", "NEW_NORCIA", "KOUROU"]
    with pytest.raises(KeyError, match="no station 'goldstone' here; known: .*CEBREROS"):
        ESTRACK["goldstone"]
    assert ESTRACK.get("goldstone") is None and "goldstone" not in ESTRACK
    # Still a pytree of its stations (jit and tree_map see the Station leaves).
    import jax

    doubled = jax.tree.map(lambda x: 2 * x, ESTRACK)
    np.testing.assert_allclose(np.asarray(doubled["kourou"].r_itrs),
                               2 * np.asarray(ESTRACK["KOUROU"].r_itrs))
    assert float(jax.jit(lambda t: jnp.sum(t["cebreros"].r_itrs))(ESTRACK)) == pytest.approx(
        float(np.sum(np.asarray(ESTRACK["CEBREROS"].r_itrs))))


# -- README: no `--version` ----------------------------------------------------------------------
def test_version_flag():
    r = subprocess.run([sys.executable, "-m", "lumiojax.cli", "--version"], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"lumiojax {lumiojax.__version__}"


# -- `summary.json`: no versions, XLA_FLAGS, timestamp or dirty flag ---------------------------
def test_provenance_helpers():
    from importlib.metadata import version

    from lumiojax.study.run import _git_state, _versions

    v = _versions()
    assert v["jax"] == version("jax") and v["numpy"] == np.__version__
    assert {"python", "jaxlib", "diffrax", "equinox", "optimistix", "lineax", "astropy"} <= set(v)
    commit, dirty = _git_state()
    assert (commit is None and dirty is None) or (len(commit) == 40 and isinstance(dirty, bool))


# -- `GroundObserver(95, 0, 0)`: rejected, but only after building Earth-orientation tables -----
def test_ground_observer_checks_the_site_before_building_tables(monkeypatch):
    from lumiojax import frames, observers

    def refuse(*a, **k):
        raise AssertionError("Earth orientation tables built for an invalid site")

    monkeypatch.setattr(frames.EarthOrientation, "build", staticmethod(refuse))
    for args, match in (((95.0, 0.0, 0.0), r"lat_deg = 95.0 is outside \[-90, 90\]"),
                        ((0.0, 400.0, 0.0), r"lon_deg = 400.0 is outside"),
                        ((0.0, 0.0, 5e5), r"height_m = 500000.0 is outside")):
        with pytest.raises(ValueError, match=match):
            observers.GroundObserver(*args)


# -- `t1 < t0` or `t1 == t0` as JAX arrays to `propagate`; `t0 = NaN` ---------------------------
def test_propagate_checks_its_span_for_arrays_too(eph):
    import equinox as eqx

    from lumiojax.dynamics import Dynamics
    from lumiojax.propagation import propagate
    from lumiojax.time import tdb

    t0 = tdb("2028-01-01T00:00:00")
    y0 = jnp.asarray(1.16 * np.asarray(eph.state("moon", t0, "earth")))
    dyn = Dynamics(eph, relativity=False)
    for a, b, match in ((t0, t0 - 10.0, "must be after t0"), (t0, t0, "must be after t0"),
                        (float("nan"), t0, r"t0 \(nan\) and t1 .* must be finite epochs"),
                        (t0, float("inf"), "must be finite epochs")):
        for conv in (float, jnp.asarray):  # Python numbers and concrete JAX arrays alike
            with pytest.raises(ValueError, match=match):
                propagate(dyn, y0, conv(a), conv(b))
    # Traced epochs (under jit) are checked inside the compiled program, before the solve (the
    # check feeds its initial state). (Not `.state(b)`: its own epoch check would race it.)
    f = eqx.filter_jit(lambda a, b: propagate(dyn, y0, a, b).solution.ys)
    with pytest.raises(Exception, match="t1 must be after t0"):
        f(jnp.asarray(t0), jnp.asarray(t0 - 10.0))


# -- epoch outside the ephemeris: message buried in `CpuCallback error` / a 2.6 KB Equinox error --
def test_epoch_outside_the_ephemeris_is_refused_on_the_host_with_the_text_alone(eph):
    import equinox as eqx
    import jax

    from lumiojax.checks import InputError

    text = "epoch outside the loaded ephemeris window"
    t = eph.t_stop + 86400.0
    # Eagerly (concrete epoch): checked on the host before anything is traced; the message is
    # the check's text alone, and the error is a ValueError as well as an EquinoxRuntimeError.
    with pytest.raises(InputError) as e:
        eph.state("moon", t, "earth")
    assert str(e.value).startswith(text) and "stack" not in str(e.value)
    assert isinstance(e.value, ValueError) and isinstance(e.value, eqx.EquinoxRuntimeError)
    # Under eqx.filter_jit (every compiled stage of lumiojax) the text comes first.
    with pytest.raises(eqx.EquinoxRuntimeError) as e:
        eqx.filter_jit(lambda x: eph.state("moon", x, "earth"))(jnp.asarray(t))
    first = [ln for ln in str(e.value).splitlines() if "EquinoxRuntimeError" in ln][0]
    assert text in first
    # Under a plain jax.jit the text arrives inside JAX's callback error (JAX's formatting).
    with pytest.raises(Exception, match=text):
        jax.jit(lambda x: eph.state("moon", x, "earth"))(t).block_until_ready()


# -- `range_2way` just after the arc start: "epoch outside the propagated arc" ----------------
@pytest.fixture(scope="module")
def short_arc(eph):
    from lumiojax.dynamics import Dynamics
    from lumiojax.propagation import propagate
    from lumiojax.time import tdb

    t0 = tdb("2028-01-01T00:00:00")
    m = np.asarray(eph.state("moon", t0, "earth"))
    dyn = Dynamics(eph, third_bodies=("moon",), relativity=False)
    return propagate(dyn, jnp.asarray((1.0 + 61_350.0 / np.linalg.norm(m[:3])) * m), t0,
                     t0 + 3600.0)


def test_range_2way_names_the_light_time_epoch(eph, earth_orientation, short_arc):
    from lumiojax.measurements import default_params, range_2way

    traj = short_arc
    # The downlink light time from EML2 is |r|/c (~1.5 s): a reception 0.5 s after the arc's
    # start asks for the spacecraft 1 s before it.
    tau = float(np.linalg.norm(np.asarray(traj.state(traj.t0))[:3])) / 299_792.458
    assert 1.3 < tau < 1.7
    kw = dict(spacecraft_state=traj, eph=eph, eo=earth_orientation, media=False)
    with pytest.raises(Exception, match="spacecraft epoch of a two-way observation"):
        jnp.asarray(range_2way(default_params(), traj.t0 + 0.5, "cebreros", **kw))
    ok = range_2way(default_params(), traj.t0 + 60.0, "cebreros", **kw)
    assert np.isfinite(float(ok))
    # And the trajectory itself, asked eagerly for an epoch before its start, says which epoch
    # and which arc.
    with pytest.raises(ValueError, match=r"epoch outside the propagated arc: \d+\.\d{3} s TDB is "
                                         r"not in \[\d+\.\d{3}, \d+\.\d{3}\]"):
        traj.state(traj.t0 - 1.0)


# -- `Ephemeris.from_kernel` on a text file or a truncated kernel -------------------------------
def test_from_kernel_on_a_file_that_is_not_a_kernel(tmp_path):
    from lumiojax.ephemeris import Ephemeris, default_kernel_path

    window = ("2028-01-01", "2028-02-01")
    with pytest.raises(FileNotFoundError, match=r"no SPK kernel at .*missing\.bsp"):
        Ephemeris.from_kernel(tmp_path / "missing.bsp", *window)
    text = tmp_path / "notes.bsp"
    text.write_text("not a kernel\n" * 20)
    with pytest.raises(ValueError, match=r"notes\.bsp \(260 bytes\) is not a readable SPK kernel"):
        Ephemeris.from_kernel(text, *window)
    data = open(default_kernel_path(), "rb").read()
    for n in (4096, len(data) // 2):  # cut inside the file record area / inside the data
        cut = tmp_path / f"cut{n}.bsp"
        cut.write_bytes(data[:n])
        with pytest.raises(ValueError, match=rf"cut{n}\.bsp \({n} bytes\) is not a readable SPK "
                                             r"kernel: jplephem says .*fetched again"):
            Ephemeris.from_kernel(cut, *window)


# -- `EOPExtrapolationWarning` printed three times where the README says once -------------------
def test_study_setup_warns_once_about_eop_extrapolation():
    import warnings

    from lumiojax.frames import EOPExtrapolationWarning
    from lumiojax.lumio import reference_trajectory
    from lumiojax.study import StudyConfig, prepare_study

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = reference_trajectory()  # loaded (cached) first: only the set-up is counted
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        setup = prepare_study(StudyConfig(degree_earth=2, degree_moon=2), reference=reference)
    eop = [w for w in seen if issubclass(w.category, EOPExtrapolationWarning)]
    assert len(eop) == 1, [str(w.message)[:80] for w in eop]
    assert setup.dynamics.earth_orientation is setup.eo


# -- the figures: axes for any set of cycles, legends off the data, plain ticks -----------------
def test_figure_labels_legend_and_ticks():
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.ticker import ScalarFormatter

    from lumiojax.study.figures import all_cycles_figure, sigma_rtn_figure

    d = np.linspace(0.0, 5.0, 40)
    rad, occ = np.full((40, 3), 60.0) * (1 + d[:, None]), np.full((40, 3), 20.0) * (1 + d[:, None])
    for segs, title in (([(d + 0.0, rad, occ)], "1σ position uncertainty, 1 science cycle"),
                        ([(d, rad, occ), (d + 20.0, rad, occ)],
                         "1σ position uncertainty, 2 science cycles")):
        fig = all_cycles_figure(segs, "2028-08-23T05:40")
        FigureCanvasAgg(fig).draw()
        axes = fig.axes
        assert axes[0].get_title() == title
        assert axes[-1].get_xlabel() == "days from 2028-08-23T05:40 UTC"
        # The curves start at the first segment's own day 0 (the stated epoch), not elsewhere.
        assert axes[0].dataLim.x0 == pytest.approx(0.0)
        assert axes[0].dataLim.x1 == pytest.approx(segs[-1][0][-1])
        (legend,) = fig.legends
        assert [t.get_text() for t in legend.get_texts()] == ["radiometric",
                                                             "radiometric + occultations"]
        box = legend.get_window_extent()
        assert all(box.y1 <= ax.get_window_extent().y0 for ax in axes)  # below every panel
        for ax in axes:
            assert type(ax.yaxis.get_major_formatter()) is ScalarFormatter
            assert not any("^" in t.get_text() for t in ax.get_yticklabels())  # no 10^k
    fig = sigma_rtn_figure(d, {"radiometric": rad, "radiometric + occultations": occ}, "cycle 3")
    FigureCanvasAgg(fig).draw()
    assert fig.axes[-1].get_xlabel() == "days from cycle start"
    assert [ax.get_ylabel() for ax in fig.axes] == ["σ_R [m]", "σ_T [m]", "σ_N [m]"]
