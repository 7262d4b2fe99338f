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
