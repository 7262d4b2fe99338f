"""Trajectories read from files (OEM, SPK, state tables), their interpolant and the force-model fit.

Every expected number comes from an independent computation: epochs from astropy directly, the
frame bias from ERFA (``erfa.bp00``) and astropy's ICRS→FK5 transformation, states from DE421
(the Moon, scaled), the interpolation error from the cubic-Hermite remainder bound, the fit from
a closed loop on the project's own model. The real LUMIO table is read from ``shared/`` beside
the clone (not packaged: no licence) and those tests skip without it.

To keep the file short on 2 cores, the force model of the fits has 8×8 Earth and Moon fields
(the study's are 20×20), and every fit shares one compilation: one ephemeris and one Earth
orientation for the whole module, and arcs padded to the same observation capacity and
stochastic batch count.
"""

import hashlib
import json
import math
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from astropy.time import Time, TimeDelta

from lumiojax.constants import DAY, JD_J2000
from lumiojax.dynamics import Dynamics
from lumiojax.ephemeris import Ephemeris, default_kernel_path
from lumiojax.frames import EarthOrientation, EOPExtrapolationWarning
from lumiojax.propagation import SolverOptions, propagate_states
from lumiojax.trajectory.arcs import sun_phase_angle
from lumiojax.trajectory.external import (
    ExternalReference,
    FileTrajectory,
    StateTable,
    fit_arc,
    frame_bias_matrix,
    read_oem,
    read_spk,
    read_state_table,
    read_trajectory,
)

LUMIO_FILE = (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "lumio"
              / "LUMIO_Halo_Cj3p09_states_J2000_Earth_centered.txt")
ESTRACK_SPK = (Path(__file__).resolve().parents[1].parent / "shared" / "data" / "estrack"
               / "estrack_v04.bsp")
needs_lumio = pytest.mark.skipif(
    not LUMIO_FILE.exists(),
    reason=f"the LUMIO state table is not packaged (no licence); expected at {LUMIO_FILE}",
)
DEGREE = 8  # fields of the fitted model in these tests (the study uses 20x20)


def _tdb_seconds(t: Time) -> np.ndarray:
    """TDB seconds past J2000 straight from astropy (the expected epochs)."""
    t = t.tdb
    return np.asarray((t.jd1 - JD_J2000) * DAY + t.jd2 * DAY)


# -- shared set-up -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def eph():
    """DE421 over 2025-01 .. 2026-10 (the LUMIO table's last 21 months and the synthetic files)."""
    t = Time(["2025-01-01T00:00:00", "2026-10-20T00:00:00"], scale="utc")
    return Ephemeris.default(*_tdb_seconds(t))


@pytest.fixture(scope="module")
def eo_and_warnings(eph):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        eo = EarthOrientation.build(eph.t_start, eph.t_stop)
    return eo, [w for w in caught if issubclass(w.category, EOPExtrapolationWarning)]


@pytest.fixture(scope="module")
def eo(eo_and_warnings):
    return eo_and_warnings[0]


@pytest.fixture(scope="module")
def moon_states(eph):
    f = jax.jit(jax.vmap(lambda t: eph.state("moon", t, "earth")))
    return lambda ts: np.asarray(f(jnp.asarray(ts, dtype=float)))


@pytest.fixture(scope="module")
def emb_states(eph):
    f = jax.jit(jax.vmap(lambda t: eph.state("emb", t, "earth")))
    return lambda ts: np.asarray(f(jnp.asarray(ts, dtype=float)))


@pytest.fixture(scope="module")
def lumio_table():
    if not LUMIO_FILE.exists():
        pytest.skip(f"the LUMIO state table is not packaged (no licence); expected at {LUMIO_FILE}")
    # Column 0 is the epoch as a UTC MJD, column 1 the same epoch in TDB seconds past J2000.
    # "J2000" is taken as ICRF (SPICE's convention): the 4-day fit below is slightly better
    # than with the 23-mas frame bias applied (63.0 m against 64.7 m RMS).
    return read_state_table(LUMIO_FILE, frame="icrf", time_scale="tdb",
                            time_format="seconds_past_j2000", units="km,km/s",
                            columns=range(1, 8))


@pytest.fixture(scope="module")
def lumio_ref(lumio_table, eph, eo):
    # A window holding one whole science cycle (2025-10-28 .. 2025-11-10 UTC).
    t0, t1 = _tdb_seconds(Time(["2025-10-20T00:00:00", "2025-11-15T00:00:00"], scale="utc"))
    return ExternalReference.from_table(lumio_table, eph=eph, eo=eo, degree_earth=DEGREE,
                                        degree_moon=DEGREE, t_start=t0, t_stop=t1)


@pytest.fixture(scope="module")
def propagate():
    # One compilation for every reference propagation of the module (tolerances as arrays).
    @eqx.filter_jit
    def run(dyn, y0, t0, ts, params, tol):
        return propagate_states(dyn, y0, t0, ts, params,
                                options=SolverOptions(rtol=tol, atol=tol, max_steps=16384))

    return lambda dyn, y0, t0, ts, params, tol: np.asarray(run(
        dyn, jnp.asarray(y0), jnp.asarray(t0), jnp.asarray(ts), params, jnp.asarray(tol)))


@pytest.fixture(scope="module")
def arc(lumio_ref, lumio_table, eph, eo):
    """The first 4 days of the reference's cycle, with its force model padded like the cycle's."""
    c = lumio_ref.cycles[0]
    t0, t1 = c.start, c.start + 4 * DAY
    dyn = Dynamics.lumio(eph, t0=t0, t1=t1, degree_earth=DEGREE, degree_moon=DEGREE,
                         earth_orientation=eo, n_batches=lumio_ref.n_batches)
    ep = lumio_table.epochs
    # The file's epochs inside the arc, with its two ends (none of them is a file epoch).
    ts = np.r_[t0, ep[(ep > t0) & (ep < t1)], t1]
    return t0, t1, dyn, ts


# -- frames --------------------------------------------------------------------------------------
def test_frame_bias_against_erfa():
    import erfa

    B = frame_bias_matrix()
    rb = erfa.bp00(JD_J2000, 0.0)[0]  # ERFA's IAU 2000 bias matrix, GCRS -> mean J2000
    np.testing.assert_allclose(B, rb, rtol=0, atol=1e-17)
    # The IAU 2006 formulation (Fukushima-Williams angles at J2000) agrees to ~0.2 µas.
    np.testing.assert_allclose(B, erfa.bp06(JD_J2000, 0.0)[0], rtol=0, atol=2e-12)
    angle_mas = math.degrees(math.acos((np.trace(B) - 1) / 2)) * 3.6e6
    assert 22.9 < angle_mas < 23.1, angle_mas
    # (astropy's FK5 frame is not EME2000: its ICRS -> FK5 matrix is USNO Circular 179's
    # catalogue offsets, ~20 mas from this dynamical bias.)


# -- OEM -----------------------------------------------------------------------------------------
def _oem(path, segments, version="2.0"):
    """Write a KVN OEM by hand: segments = [(center, frame, time_system, [(iso, state6)])]."""
    lines = [f"CCSDS_OEM_VERS = {version}", "CREATION_DATE = 2025-01-01T00:00:00",
             "ORIGINATOR = lumiojax tests", ""]
    for center, frame, system, rows in segments:
        lines += ["META_START", "OBJECT_NAME = TESTSAT", "OBJECT_ID = 2025-000A",
                  f"CENTER_NAME = {center}", f"REF_FRAME = {frame}", f"TIME_SYSTEM = {system}",
                  f"START_TIME = {rows[0][0]}", f"STOP_TIME = {rows[-1][0]}", "META_STOP", "",
                  "COMMENT states: the Moon's DE421 state scaled by 1.15"]
        lines += [f"{iso} " + " ".join(f"{x:.17e}" for x in st) for iso, st in rows]
        lines.append("")
    path.write_text("\n".join(lines))
    return path


def _iso_grid(start: str, n: int, step_h: float) -> list[str]:
    t = Time(start, scale="utc") + TimeDelta(np.arange(n) * step_h * 3600.0, format="sec")
    return [s.replace(" ", "T") for s in t.isot]


def test_read_oem_two_segments_eme2000_utc(tmp_path, moon_states):
    import erfa

    iso = _iso_grid("2025-03-01T00:00:00", 16, 3.0)
    t_expected = _tdb_seconds(Time(iso, scale="utc"))
    truth = 1.15 * moon_states(t_expected)  # geocentric ICRF
    rb = erfa.bp00(JD_J2000, 0.0)[0]
    in_file = np.concatenate([truth[:, :3] @ rb.T, truth[:, 3:] @ rb.T], axis=1)  # EME2000
    rows = list(zip(iso, in_file))
    # The segments share their boundary epoch (allowed by the standard; the later one is kept).
    path = _oem(tmp_path / "two.oem", [("EARTH", "EME2000", "UTC", rows[:8]),
                                      ("EARTH", "EME2000", "UTC", rows[7:])])
    tab = read_oem(path)
    assert isinstance(tab, StateTable) and len(tab) == 16
    assert tab.meta["duplicate_epochs_dropped"] == 1
    np.testing.assert_allclose(tab.epochs, t_expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(tab.states[:, :3], truth[:, :3], rtol=1e-14, atol=1e-8)
    np.testing.assert_allclose(tab.states[:, 3:], truth[:, 3:], rtol=1e-14, atol=1e-13)
    # Without the bias the positions would be off by ~23 mas x 4.4e5 km ≈ 50 m.
    assert np.abs(in_file[:, :3] - truth[:, :3]).max() > 0.02
    assert tab.meta["frame_bias_applied"] and len(tab.meta["segments"]) == 2
    assert tab.meta["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("system,center,frame", [
    ("TDB", "MOON", "ICRF"),
    ("TT", "EARTH-MOON BARYCENTER", "GCRF"),
    ("TAI", "EARTH", "ICRF"),
])
def test_read_oem_time_systems_and_centres(tmp_path, moon_states, emb_states, system, center,
                                           frame):
    t = Time("2025-06-10T00:00:00", scale=system.lower()) + TimeDelta(
        np.arange(6) * 0.25, format="jd")
    iso = [s for s in t.isot]
    t_expected = _tdb_seconds(Time(iso, scale=system.lower()))
    truth = 1.15 * moon_states(t_expected)
    origin = {"MOON": moon_states, "EARTH-MOON BARYCENTER": emb_states}.get(center)
    in_file = truth - (origin(t_expected) if origin else 0.0)
    tab = read_oem(_oem(tmp_path / "one.oem", [(center, frame, system, list(zip(iso, in_file)))]))
    np.testing.assert_allclose(tab.epochs, t_expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(tab.states, truth, rtol=1e-13, atol=1e-8)
    assert not tab.meta["frame_bias_applied"]


@pytest.mark.parametrize("field,value", [
    ("REF_FRAME", "ITRF"), ("REF_FRAME", "TOD"), ("CENTER_NAME", "MARS"),
    ("TIME_SYSTEM", "UT1"), ("TIME_SYSTEM", "GPS"),
])
def test_read_oem_rejects_unsupported_metadata(tmp_path, field, value):
    meta = {"CENTER_NAME": "EARTH", "REF_FRAME": "ICRF", "TIME_SYSTEM": "UTC", field: value}
    rows = [(s, np.arange(6.0) + 7000.0) for s in _iso_grid("2025-03-01T00:00:00", 3, 1.0)]
    path = _oem(tmp_path / "bad.oem",
                [(meta["CENTER_NAME"], meta["REF_FRAME"], meta["TIME_SYSTEM"], rows)])
    with pytest.raises(ValueError, match=rf"bad\.oem.*unsupported {field} = '{value}'.*"
                                         "supported"):
        read_oem(path)


def test_read_oem_rejects_mixed_segments_and_garbage(tmp_path):
    iso = _iso_grid("2025-03-01T00:00:00", 6, 1.0)
    rows = [(s, np.arange(6.0) + 7000.0) for s in iso]
    path = _oem(tmp_path / "mixed.oem", [("EARTH", "ICRF", "UTC", rows[:3]),
                                        ("MOON", "ICRF", "UTC", rows[3:])])
    with pytest.raises(ValueError, match=r"mixed\.oem \(segment 2\).*one centre and one frame"):
        read_oem(path)
    (tmp_path / "junk.oem").write_text("not an OEM\n")
    with pytest.raises(ValueError, match=r"junk\.oem: not a readable CCSDS OEM"):
        read_oem(tmp_path / "junk.oem")
    with pytest.raises(FileNotFoundError, match="no trajectory file"):
        read_oem(tmp_path / "missing.oem")


# -- state tables --------------------------------------------------------------------------------
def test_read_state_table_metres_mjd_utc(tmp_path, moon_states):
    mjd = 60800.0 + np.arange(10) * 0.25 + np.r_[0, 0.01, 0, 0, 0.05, 0, 0, 0, 0, 0]  # uneven
    t_expected = _tdb_seconds(Time(mjd, format="mjd", scale="utc"))
    truth = 1.15 * moon_states(t_expected)
    text = ["# made by a test", "mjd_utc,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s"]
    text += [f"{m:.12f}," + ",".join(f"{x:.17e}" for x in 1e3 * s) for m, s in zip(mjd, truth)]
    path = tmp_path / "states.csv"
    path.write_text("\n".join(text) + "\n")
    tab = read_state_table(path, frame="icrf", time_scale="utc", time_format="mjd",
                           units="m,m/s")
    # MJD with 12 decimals in float64: ~1 µs.
    np.testing.assert_allclose(tab.epochs, t_expected, rtol=0, atol=2e-6)
    np.testing.assert_allclose(tab.states, truth, rtol=1e-14, atol=1e-9)
    assert tab.meta["header"] == text[1:2]


def test_read_state_table_iso_tt_eme2000_columns(tmp_path, moon_states):
    import erfa

    t = Time("2025-08-01T00:00:00", scale="tt") + TimeDelta(np.arange(5) / 8.0, format="jd")
    iso = list(t.isot)
    t_expected = _tdb_seconds(Time(iso, scale="tt"))
    truth = 1.15 * moon_states(t_expected)
    rb = erfa.bp00(JD_J2000, 0.0)[0]
    in_file = np.concatenate([truth[:, :3] @ rb.T, truth[:, 3:] @ rb.T], axis=1)
    text = ["index epoch vx vy vz x y z"]  # extra column and another order
    text += [f"{k} {s} " + " ".join(f"{x:.17e}" for x in np.r_[v[3:], v[:3]])
             for k, (s, v) in enumerate(zip(iso, in_file))]
    path = tmp_path / "states.txt"
    path.write_text("\n".join(text) + "\n")
    tab = read_state_table(path, frame="EME2000", time_scale="TT", time_format="iso",
                           units="km, km/s", columns=(1, 5, 6, 7, 2, 3, 4))
    np.testing.assert_allclose(tab.epochs, t_expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(tab.states, truth, rtol=1e-14, atol=1e-8)


def _table(tmp_path, rows, name="bad.csv"):
    path = tmp_path / name
    path.write_text("t,x,y,z,vx,vy,vz\n" + "\n".join(rows) + "\n")
    return path


_GOOD = ["0,7000,0,0,0,7.5,0", "60,7000,450,0,-0.5,7.5,0", "120,6990,900,0,-1,7.4,0"]


@pytest.mark.parametrize("bad,match", [
    ("180,6980,1300,0,-1.5,7.3", r"bad\.csv, line 5: 6 columns, expected 7"),
    ("180,6980,abc,0,-1.5,7.3,0", r"bad\.csv, line 5: non-numeric or non-finite"),
    ("180,6980,inf,0,-1.5,7.3,0", r"bad\.csv, line 5: non-numeric or non-finite"),
    ("180,nan,1300,0,-1.5,7.3,0", r"bad\.csv, line 5: non-numeric or non-finite"),
    ("120,6980,1300,0,-1.5,7.3,0", r"bad\.csv, line 5: epoch .* does not follow .*line 4.*"
                                   "strictly increasing"),
])
def test_read_state_table_malformed_rows(tmp_path, bad, match):
    path = _table(tmp_path, _GOOD + [bad])
    with pytest.raises(ValueError, match=match):
        read_state_table(path, frame="icrf", time_scale="tdb", time_format="seconds_past_j2000",
                         units="km,km/s")


def test_read_state_table_bad_iso_epoch(tmp_path):
    path = tmp_path / "iso.txt"
    path.write_text("2025-01-01T00:00:00 1 2 3 4 5 6\n2025-01-01T01:00:00 1 2 3 4 5 6\n"
                    "2025-13-01T02:00:00 1 2 3 4 5 6\n")
    with pytest.raises(ValueError, match=r"iso\.txt, line 3: epoch '2025-13-01T02:00:00'"):
        read_state_table(path, frame="icrf", time_scale="utc", time_format="iso",
                         units="km,km/s")


@pytest.mark.parametrize("kwargs,match", [
    ({"frame": "itrf"}, r"unsupported frame 'itrf'; supported: .*'icrf'"),
    ({"time_scale": "gps"}, r"unsupported time_scale 'gps'"),
    ({"time_format": "unix"}, r"unsupported time_format 'unix'"),
    ({"units": "au,au/d"}, r"unsupported units"),
    ({"center": "mars"}, r"unsupported center 'mars'"),
    ({"time_scale": "utc"}, r"'seconds_past_j2000' in UTC is ambiguous"),
    ({"columns": (0, 1, 2)}, r"columns must be 7 distinct indices"),
])
def test_read_state_table_bad_declarations(tmp_path, kwargs, match):
    args = {"frame": "icrf", "time_scale": "tdb", "time_format": "seconds_past_j2000",
            "units": "km,km/s", **kwargs}
    with pytest.raises(ValueError, match=match):
        read_state_table(_table(tmp_path, _GOOD), **args)


# -- SPK -----------------------------------------------------------------------------------------
def test_read_spk_de421_moon(eph, moon_states):
    # DE421's Moon segment (301 about the EMB, type 2) as if it were a spacecraft kernel: the
    # loader (jplephem + the EMB shift) against lumiojax's own Chebyshev evaluation.
    t0 = float(_tdb_seconds(Time("2025-04-01T00:00:00", scale="utc")))
    tab = read_spk(default_kernel_path(), 301, t0, t0 + 2 * DAY, step=6 * 3600.0, eph=eph)
    assert len(tab) == 9 and tab.epochs[0] == t0 and tab.epochs[-1] == t0 + 2 * DAY
    # The loader hands jplephem one float64 JD (2451545 + t/86400: ~40 µs resolution, ~1 cm
    # at the Moon's 1 km/s; 8 mm seen), not a two-part date, hence these tolerances.
    expected = moon_states(tab.epochs)
    np.testing.assert_allclose(tab.states[:, :3], expected[:, :3], rtol=0, atol=5e-5)
    np.testing.assert_allclose(tab.states[:, 3:], expected[:, 3:], rtol=0, atol=1e-10)
    assert tab.meta["naif_id"] == 301 and not tab.meta["frame_bias_applied"]


def test_read_spk_estrack_type8_needs_spiceypy(eph):
    # The ESTRACK kernel holds only type-8 (Lagrange) station segments, which jplephem cannot
    # read; a round trip would need a type-2/3 writer, which nothing installed provides.
    if not ESTRACK_SPK.exists():
        pytest.skip(f"no ESTRACK kernel at {ESTRACK_SPK}")
    try:
        import spiceypy  # noqa: F401

        pytest.skip("spiceypy is installed: the type-8 path is spiceypy's")
    except ImportError:
        pass
    t0 = float(_tdb_seconds(Time("2025-04-01T00:00:00", scale="utc")))
    with pytest.raises(ImportError, match="spiceypy"):
        read_spk(ESTRACK_SPK, 399500, t0, t0 + DAY, eph=eph)


# -- the interpolant -----------------------------------------------------------------------------
@needs_lumio
def test_file_trajectory_exact_at_nodes(lumio_table):
    traj = lumio_table.trajectory()
    idx = np.r_[0, np.random.default_rng(0).choice(len(lumio_table), 300), len(lumio_table) - 1]
    got = np.asarray(eqx.filter_jit(lambda tr, t: tr.states(t))(traj, lumio_table.epochs[idx]))
    np.testing.assert_array_equal(got, lumio_table.states[idx])
    assert traj.t0 == lumio_table.epochs[0] and traj.t1 == lumio_table.epochs[-1]


def test_file_trajectory_hermite_error_bound():
    # r(t) = R (cos ωt, sin ωt, a sin ωt) on an uneven grid: on an interval of length h the
    # cubic Hermite error is at most M4 h⁴/384 in position and √3 M4 h³/216 in velocity, with
    # M4 = max |r''''| = amplitude · ω⁴.
    R, a, ω = 4.0e5, 0.3, 2 * np.pi / (14 * DAY)
    rng = np.random.default_rng(1)
    h = 21600.0 * rng.uniform(0.3, 1.7, 40)
    nodes = np.r_[0.0, np.cumsum(h)]

    def f(t):
        c, s = np.cos(ω * t), np.sin(ω * t)
        return np.stack([R * c, R * s, R * a * s, -R * ω * s, R * ω * c, R * a * ω * c], axis=-1)

    traj = FileTrajectory(nodes, f(nodes), source="circle")
    u = np.linspace(0.0, 1.0, 23)[1:-1]
    ts = (nodes[:-1, None] + u[None, :] * h[:, None]).ravel()
    err = np.abs(np.asarray(jax.jit(jax.vmap(traj.state))(ts)) - f(ts)).reshape(h.size, -1, 6)
    amp = R * np.array([1.0, 1.0, a])
    bound_r = amp[None, :] * ω**4 * h[:, None] ** 4 / 384
    bound_v = amp[None, :] * ω**4 * np.sqrt(3) * h[:, None] ** 3 / 216
    ratio_r = err[..., :3].max(axis=1) / bound_r
    ratio_v = err[..., 3:].max(axis=1) / bound_v
    assert ratio_r.max() <= 1.0 and ratio_v.max() <= 1.0, (ratio_r.max(), ratio_v.max())
    assert ratio_r.max() > 0.5  # the bound is nearly reached: it is the cubic Hermite
    # The velocity is the position's time derivative.
    t = jnp.asarray(ts[37])
    np.testing.assert_allclose(jax.jacfwd(traj.position)(t), traj.velocity(t), rtol=1e-12)


def test_file_trajectory_epoch_outside_span_raises():
    traj = FileTrajectory([0.0, 10.0, 25.0], np.ones((3, 6)), source="tiny.oem")
    state = eqx.filter_jit(lambda tr, t: tr.state(t))
    for t in (-1.0, 25.1, np.nan):
        with pytest.raises(eqx.EquinoxRuntimeError, match=r"outside tiny\.oem, which covers"):
            state(traj, jnp.asarray(t))
    with pytest.raises(eqx.EquinoxRuntimeError, match=r"\[0\.000, 25\.000\] s TDB"):
        eqx.filter_jit(lambda tr, ts: tr.states(ts))(traj, jnp.array([1.0, 30.0]))
    with pytest.raises(ValueError, match="strictly increasing"):
        FileTrajectory([0.0, 10.0, 10.0], np.ones((3, 6)), source="tiny.oem")
    with pytest.raises(ValueError, match="use states"):
        traj.state(jnp.array([1.0, 2.0]))


# -- the science cycles of the file --------------------------------------------------------------
@needs_lumio
def test_external_reference_cycles(lumio_ref, lumio_table, eph, eo_and_warnings):
    assert not eo_and_warnings[1], "EOP extrapolated over 2025-2026"
    (c,) = lumio_ref.cycles
    assert not c.truncated and not c.short and 12.0 < c.duration_days < 15.0
    angle = jax.jit(jax.vmap(lambda t: sun_phase_angle(eph, t, lumio_ref.state(t)[:3])))
    edge = np.asarray(angle(jnp.array([c.start, c.end])))
    np.testing.assert_allclose(edge, np.pi / 2, atol=1e-7)
    inside = np.asarray(angle(jnp.linspace(c.start + 600, c.end - 600, 50)))
    outside = np.asarray(angle(jnp.array([c.start - 3600.0, c.end + 3600.0])))
    assert inside.min() > np.pi / 2 > outside.max()
    meta = lumio_ref.metadata
    assert meta["sha256"] == hashlib.sha256(LUMIO_FILE.read_bytes()).hexdigest()
    assert meta["science_cycles"] == 1 and meta["fit_settings"]["degree_earth"] == DEGREE


# -- fits ----------------------------------------------------------------------------------------
@needs_lumio
def test_fit_real_lumio_arc(lumio_ref, lumio_table, arc, propagate):
    # The file's own model differs from ours: adding piecewise-constant accelerations (8 per
    # 8 days) to the fit takes the residual to 0.6 m RMS, with ~5e-11 km/s² needed (about SRP's
    # size, mostly in body -x/-z). With only y0 and the SRP scale free, the 4-day arc leaves
    # 67 m RMS / 125 m max; the bound below is ~2x that, and unfitted (the file's state at t0
    # propagated with the nominal scale) the residual is kilometres.
    t0, t1, dyn, ts_all = arc
    fit = fit_arc(lumio_table, t0, t1, dynamics=dyn, capacity=lumio_ref.capacity)
    print("\nreal LUMIO arc:", fit.summary())
    assert fit.converged, fit.message
    assert fit.n_points == 16 and np.isfinite(fit.srp_scale) and 0.0 < fit.srp_scale < 10.0
    assert fit.rms_position_km < 0.15 and fit.max_position_km < 0.3
    assert fit.rms_velocity_kms < 3e-6 and fit.max_velocity_kms < 6e-6
    sel = (lumio_table.epochs >= t0) & (lumio_table.epochs <= t1)
    np.testing.assert_array_equal(fit.epochs, ts_all[1:-1])
    np.testing.assert_array_equal(fit.epochs, lumio_table.epochs[sel])
    # The residuals are file minus a propagation of the fitted state (re-propagated here, with
    # its own step sequence: two solves at 1e-10 differ by up to ~7 cm over these 4 days).
    params = {**dyn.default_params(), "srp_scale": jnp.asarray(fit.srp_scale)}
    model = propagate(dyn, fit.y0, t0, ts_all, params, 1e-10)[1:-1]
    file = lumio_table.states[sel]
    np.testing.assert_allclose(fit.residuals[:, :3], file[:, :3] - model[:, :3], rtol=0,
                               atol=2e-4)
    np.testing.assert_allclose(fit.residuals[:, 3:], file[:, 3:] - model[:, 3:], rtol=0,
                               atol=2e-9)
    y_file = np.asarray(lumio_ref.state(jnp.asarray(t0)))
    raw = file - propagate(dyn, y_file, t0, ts_all, dyn.default_params(), 1e-10)[1:-1]
    raw_rms = np.sqrt(np.mean(np.sum(raw[:, :3] ** 2, axis=1)))
    print(f"unfitted (file state at t0, scale 1): position RMS {raw_rms * 1e3:.1f} m")
    assert raw_rms > 10 * fit.rms_position_km


@needs_lumio
def test_fit_closed_loop_recovers_truth(lumio_ref, lumio_table, arc, propagate):
    # Truth: the project's model from a realistic state with SRP scale 1.3, sampled at the
    # file's epochs (at 1e-13); the fit (at 1e-12) starts 1 km and 1 m/s away, scale 1.
    t0, t1, dyn, ts = arc
    y_true = np.asarray(lumio_ref.state(jnp.asarray(t0)))
    params = {**dyn.default_params(), "srp_scale": jnp.asarray(1.3)}
    truth = StateTable(ts, propagate(dyn, y_true, t0, ts, params, 1e-13), "closed loop", {})
    guess = y_true + np.r_[1.0, -1.0, 1.0, 1e-3, 1e-3, -1e-3] / np.sqrt(3)
    fit = fit_arc(truth, t0, t1, dynamics=dyn, y0_guess=guess, capacity=lumio_ref.capacity,
                  options=SolverOptions(rtol=1e-12, atol=1e-12, max_steps=16384))
    print("\nclosed loop:", fit.summary())
    dr = np.linalg.norm(fit.y0[:3] - y_true[:3])
    dv = np.linalg.norm(fit.y0[3:] - y_true[3:])
    print(f"closed loop: |dr0| = {dr * 1e6:.3f} mm, |dv0| = {dv * 1e9:.3f} µm/s, "
          f"scale - 1.3 = {fit.srp_scale - 1.3:.2e}")
    # Bounds: the jitter of the iterates at 1e-12 (~1e-6 km, ~1e-6 in the scale, see fit_arc)
    # and the 1e-12 / 1e-13 integration difference (~1 mm at the arc's end).
    assert fit.converged, fit.message
    assert dr < 2e-6 and dv < 2e-11 and abs(fit.srp_scale - 1.3) < 2e-6
    assert fit.max_position_km < 5e-6 and fit.max_velocity_kms < 5e-11


@needs_lumio
def test_external_reference_fit_and_exact_state(lumio_ref, lumio_table):
    c = lumio_ref.cycles[0]
    fit = lumio_ref.fit(c.number)
    print("\ncycle fit:", fit.summary())
    assert fit.converged, fit.message
    assert fit is lumio_ref.fit(c.number)  # cached
    # Over a whole cycle the model's mismatch accumulates (≈ 380 m RMS on this one).
    assert fit.rms_position_km < 0.8 and fit.max_position_km < 1.5
    np.testing.assert_array_equal(lumio_ref.exact_state(c.start), fit.y0)
    assert lumio_ref.srp_scale(c.number) == fit.srp_scale
    dyn = lumio_ref.dynamics()
    assert dyn.earth_field.degree == DEGREE and dyn.stochastic_edges is None
    # Inside the cycle: the fitted state propagated, i.e. the file minus the fit's residual at
    # a file epoch (to the ~cm by which two solves at 1e-10 differ).
    k = 20
    mid = fit.epochs[k]
    expected = lumio_table.states[np.searchsorted(lumio_table.epochs, mid)] - fit.residuals[k]
    got = lumio_ref.exact_state(mid, dyn)
    np.testing.assert_allclose(got[:3], expected[:3], rtol=0, atol=2e-4)
    np.testing.assert_allclose(got[3:], expected[3:], rtol=0, atol=2e-9)
    with pytest.raises(ValueError, match="in no science cycle"):
        lumio_ref.exact_state(c.start - DAY)
    rows = lumio_ref.fit_table().splitlines()
    assert rows[0].startswith("cycle,start_utc") and rows[1].startswith(f"{c.number},")
    meta = json.loads(json.dumps(lumio_ref.metadata))  # JSON-serialisable, as the study needs
    assert meta["fits"][str(c.number)]["n_points"] == fit.n_points


@needs_lumio
def test_fit_arcs_shares_one_compilation(lumio_ref, lumio_table, arc):
    from lumiojax.trajectory.external import fit_arcs

    t0, t1, dyn, _ = arc
    arcs = [(t0, t0 + 2 * DAY), (t0 + DAY, t1)]
    fits = fit_arcs(lumio_table, arcs, dynamics=dyn, capacity=lumio_ref.capacity)
    assert [f.converged for f in fits] == [True, True]
    assert [(f.t0, f.t1) for f in fits] == arcs
    assert fits[0].n_points == 8 and fits[1].n_points == 12
    assert fits[1].elapsed_s < 10.0  # the first arc's compilation serves the second


@needs_lumio
def test_fit_arc_errors_and_non_convergence(lumio_table, eph):
    t0 = lumio_table.epochs[-8]
    with pytest.raises(ValueError, match="is not inside .* which covers"):
        fit_arc(lumio_table, t0, t0 + 10 * DAY, eph=eph)
    with pytest.raises(ValueError, match="fewer than two samples"):
        fit_arc(lumio_table, t0 + 60.0, t0 + 120.0, eph=eph)
    with pytest.raises(ValueError, match="solver must be"):
        fit_arc(lumio_table, t0, t0 + DAY, eph=eph, solver="bfgs")
    # A cheap model (Moon and Sun point masses) for the two failure modes, which must be
    # reported, not raised.
    dyn = Dynamics(eph, third_bodies=("moon", "sun"), relativity=False)
    with pytest.raises(ValueError, match="fit_srp=True needs a force model with SRP"):
        fit_arc(lumio_table, t0, t0 + DAY, dynamics=dyn)
    kw = {"dynamics": dyn, "fit_srp": False, "solver": "gauss_newton", "max_iterations": 2}
    fit = fit_arc(lumio_table, t0, t0 + DAY, **kw)
    assert not fit.converged and "raise max_iterations" in fit.message
    # Started inside the Earth: the propagation fails, and says so.
    fit = fit_arc(lumio_table, t0, t0 + DAY, y0_guess=np.r_[1.0, 0, 0, 0, 0, 0], **kw)
    assert not fit.converged and "propagation failed" in fit.message, fit.message


def test_read_trajectory_dispatch_and_errors(tmp_path, moon_states):
    """`read_trajectory` picks the reader by extension and asks for what a format needs."""
    iso = _iso_grid("2025-03-01T00:00:00", 8, 3.0)
    t = _tdb_seconds(Time(iso, scale="utc"))
    truth = 1.15 * moon_states(t)
    oem = _oem(tmp_path / "a.oem", [("EARTH", "ICRF", "UTC", list(zip(iso, truth)))])
    np.testing.assert_array_equal(read_trajectory(oem).states, read_oem(oem).states)
    table = tmp_path / "a.txt"
    table.write_text("".join(f"{x:.6f} " + " ".join(f"{v:.17e}" for v in s) + "\n"
                             for x, s in zip(t, truth)))
    got = read_trajectory(table, frame="icrf", time_scale="tdb",
                          time_format="seconds_past_j2000")
    np.testing.assert_allclose(got.states, truth, rtol=1e-15)
    with pytest.raises(ValueError, match="frame, time_scale, time_format must be declared"):
        read_trajectory(table)
    with pytest.raises(ValueError, match="NAIF id"):
        read_trajectory(tmp_path / "a.oem", format="spk")
    with pytest.raises(ValueError, match="format="):
        read_trajectory(table, format="sp3")
