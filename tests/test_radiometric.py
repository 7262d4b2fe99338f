"""Two-way range and Doppler against an independent numpy light-time solution and differences.

The spacecraft is the EML2 test geometry k·x_moon(t) + (0, 0, 20000 km),
k = 1 + 61350 km/|r_moon(t0)|
(the offset, like a halo's amplitude, keeps the Earth–spacecraft line off the lunar disc): the model
reads it from `lumiojax.Ephemeris`, the numpy reference from jplephem directly (two-part Julian
dates), so "the same positions" come from two independent readers of DE421.
"""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jplephem.spk import SPK

import lumiojax as lj
from lumiojax import measurements as M, stations as S
from lumiojax.constants import C_LIGHT, DAY, GM, JD_J2000
from lumiojax.ephemeris import default_kernel_path
from lumiojax.frames import EarthOrientation, itrs_to_gcrs_and_rate
from lumiojax.measurements import media as md

T0 = lj.time.tdb("2028-01-01T00:00:00")
T1 = T0 + 15 * DAY
OFFSET = np.array([0.0, 0.0, 20_000.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def eo():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # past the IERS predictions: extrapolated, by design
        return EarthOrientation.build(T0 - 2 * DAY, T1 + 2 * DAY)


@pytest.fixture(scope="module")
def k_scale(eph):
    m = np.asarray(eph.state("moon", T0, "earth"))
    return 1.0 + 61_350.0 / np.linalg.norm(m[:3])


@pytest.fixture(scope="module")
def ctx(eph, eo, k_scale):
    return dict(spacecraft_state=lambda t, p: k_scale * eph.state("moon", t, "earth") + OFFSET,
                eph=eph, eo=eo)


@pytest.fixture(scope="module")
def schedule(ctx, eo):
    sc = ctx["spacecraft_state"]
    return S.build_schedule(lambda t: sc(t, None), T0, T1, eo)


@pytest.fixture(scope="module")
def samples(schedule):
    # Two samples of each pass: the first and one in the middle (the lowest and a higher elevation).
    rows = []
    for p in schedule.passes:
        sel = np.flatnonzero(schedule.mask & (schedule.kind == S.RANGE)
                             & (schedule.t_receive > p.start) & (schedule.t_receive < p.end))
        rows += [sel[0], sel[len(sel) // 2]]
    return jnp.asarray(schedule.t_receive[rows]), jnp.asarray(schedule.station[rows])


@pytest.fixture(scope="module")
def p0():
    return M.default_params()


# -- independent numpy light time ----------------------------------------------------------------
class _NumpyLightTime:
    """Moyer's two-way light time, by plain fixed-point iteration with jplephem and numpy."""

    def __init__(self, eo, k):
        self.kern = SPK.open(default_kernel_path())
        self.eo, self.k = eo, k

    def _seg(self, c, t, tau):
        # Two-part JD: whole day of t_R plus the fraction minus τ, so no digit of τ is lost.
        d = math.floor(t / DAY)
        frac = ((t - d * DAY) - tau) / DAY
        p, v = self.kern[c].compute_and_differentiate(JD_J2000 + d, frac)
        return p, v / DAY

    def earth(self, t, tau):
        p1, v1 = self._seg((0, 3), t, tau)
        p2, v2 = self._seg((3, 399), t, tau)
        return p1 + p2, v1 + v2

    def sun(self, t, tau):
        return self._seg((0, 10), t, tau)

    def sc_geo(self, t, tau):
        pm, vm = self._seg((3, 301), t, tau)
        pe, ve = self._seg((3, 399), t, tau)
        return self.k * (pm - pe) + OFFSET[:3], self.k * (vm - ve)

    def station_geo(self, r_itrs, t, tau):
        R, dR = (np.asarray(a) for a in itrs_to_gcrs_and_rate(self.eo, t - tau))
        return R @ r_itrs, dR @ r_itrs, R

    def solve(self, t_r, r_itrs, with_shapiro=True, bodies=("sun", "earth")):
        e_r, _ = self.earth(t_r, 0.0)
        x_r, _, R_r = self.station_geo(r_itrs, t_r, 0.0)
        s_r = e_r + x_r

        def centre(b, tau):
            e = self.earth(t_r, tau)[0]
            if b == "sun":
                return self.sun(t_r, tau)[0]
            if b == "earth":
                return e
            return e + self._seg((3, 301), t_r, tau)[0] - self._seg((3, 399), t_r, tau)[0]

        def delay(p1, tau1, p2, tau2):
            # Moyer (8-38): each end relative to the body at that end's epoch.
            out = {}
            for b, gm in (("sun", GM["sun"]), ("earth", GM["earth"]), ("moon", GM["moon"])):
                g = 2 * gm / C_LIGHT**2
                r1 = np.linalg.norm(p1 - centre(b, tau1))
                r2 = np.linalg.norm(p2 - centre(b, tau2))
                r12 = np.linalg.norm(p2 - p1)
                out[b] = g / C_LIGHT * np.log((r1 + r2 + r12 + g) / (r1 + r2 - r12 + g))
            return out

        tau_d = 0.0
        for _ in range(12):
            b = self.earth(t_r, tau_d)[0] + self.sc_geo(t_r, tau_d)[0]
            sh = delay(s_r, 0.0, b, tau_d)
            tau_d = np.linalg.norm(b - s_r) / C_LIGHT + (
                sum(sh[x] for x in bodies) if with_shapiro else 0.0)
        sh_d = sh
        tau_u = tau_d
        for _ in range(12):
            x_t, _, R_t = self.station_geo(r_itrs, t_r, tau_d + tau_u)
            s_t = self.earth(t_r, tau_d + tau_u)[0] + x_t
            sh = delay(s_t, tau_d + tau_u, b, tau_d)
            tau_u = np.linalg.norm(b - s_t) / C_LIGHT + (
                sum(sh[x] for x in bodies) if with_shapiro else 0.0)
        # Velocities at the solution, for the analytic partials.
        v_b = self.earth(t_r, tau_d)[1] + self.sc_geo(t_r, tau_d)[1]
        x_t, v_t, R_t = self.station_geo(r_itrs, t_r, tau_d + tau_u)
        u_t = self.earth(t_r, tau_d + tau_u)[1] + v_t
        s_t = self.earth(t_r, tau_d + tau_u)[0] + x_t
        return dict(tau_d=tau_d, tau_u=tau_u, sh_d=sh_d, sh_u=sh, b=b, s_r=s_r, s_t=s_t, v_b=v_b,
                    u_t=u_t, R_r=R_r, R_t=R_t)


@pytest.fixture(scope="module")
def ref(eo, k_scale):
    return _NumpyLightTime(eo, k_scale)


def _np_elevation(R, d, st):
    lat, lon = math.radians(st.lat_deg), math.radians(st.lon_deg)
    up = np.array([math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)])
    d_itrs = R.T @ d
    return math.asin(up @ d_itrs / np.linalg.norm(d_itrs))


# -- compiled model functions shared by the tests ------------------------------------------------
@pytest.fixture(scope="module")
def geometric(ctx, p0, samples):
    """Range without media and Shapiro, and its station partials, at the sample epochs."""
    ts, ss = samples

    def f(p):
        return jax.vmap(lambda t, s: M.range_2way(p, t, s, shapiro=False, media=False, **ctx))(
            ts, ss)

    return jax.jit(lambda p: (f(p), jax.jacfwd(f)(p)))(p0)


@pytest.fixture(scope="module")
def diagnostics(ctx, p0, samples):
    ts, ss = samples
    return jax.jit(jax.vmap(lambda t, s: M.light_time(p0, t, s, **ctx)))(ts, ss)


@pytest.fixture(scope="module")
def full_model(ctx, samples):
    """Range and Doppler with everything on: values and the full Jacobian (one compile)."""
    ts, ss = samples

    def f(p):
        obs = lambda t, s: jnp.stack([M.range_2way(p, t, s, **ctx), M.doppler_2way(p, t, s, **ctx)])
        return jax.vmap(obs)(ts, ss)

    return jax.jit(f), jax.jit(jax.jacfwd(f))


# -- tests ---------------------------------------------------------------------------------------
def test_light_time_vs_numpy(diagnostics, geometric, ref, samples):
    ts, ss = samples
    worst, worst_geo = 0.0, 0.0
    print()
    for i, (t, s) in enumerate(zip(np.asarray(ts), np.asarray(ss))):
        st = S.ESTRACK[S.ESTRACK_NAMES[s]]
        r = np.asarray(st.r_itrs)
        sol = ref.solve(float(t), r)
        rho_np = 0.5 * C_LIGHT * (sol["tau_d"] + sol["tau_u"])
        rho = 0.5 * C_LIGHT * float(diagnostics.tau_down[i] + diagnostics.tau_up[i])
        geo = ref.solve(float(t), r, with_shapiro=False)
        rho_geo = 0.5 * C_LIGHT * (geo["tau_d"] + geo["tau_u"])
        worst = max(worst, abs(rho - rho_np))
        worst_geo = max(worst_geo, abs(float(geometric[0][i]) - rho_geo))
        # Shapiro: the model's per-body delays vs the numpy formula, and their sizes.
        sh = {b: (sol["sh_d"][b] + sol["sh_u"][b]) * C_LIGHT / 2 * 1e3 for b in sol["sh_d"]}
        np.testing.assert_allclose(np.asarray(diagnostics.shapiro_down[i]) * C_LIGHT * 1e3,
                                   [sol["sh_d"]["sun"] * C_LIGHT * 1e3,
                                    sol["sh_d"]["earth"] * C_LIGHT * 1e3], rtol=1e-6)
        print(f"{st.name:<11} rho {rho:.6f} km  |model - numpy| {abs(rho - rho_np) * 1e6:.4f} mm"
              f"  Shapiro (one-way equiv.) Sun {sh['sun']:.3f} m, Earth {sh['earth'] * 1e3:.2f}"
              f" mm, Moon {sh['moon'] * 1e3:.3f} mm  last steps "
              f"{float(diagnostics.step_down[i]):.1e} / {float(diagnostics.step_up[i]):.1e} s")
        assert sh["earth"] > 1e-3  # m: significant, so included
        assert sh["moon"] < 1e-3  # m: not included
    print(f"worst |range - numpy|: {worst * 1e6:.4f} mm (with Shapiro), "
          f"{worst_geo * 1e6:.4f} mm (geometric)")
    assert worst < 1e-6 and worst_geo < 1e-6  # km: < 1 mm
    # Convergence: the last fixed-point step is at float64 resolution of ~1.5 s.
    assert np.all(np.abs(np.asarray(diagnostics.step_down)) < 1e-14)
    assert np.all(np.abs(np.asarray(diagnostics.step_up)) < 1e-14)


def test_station_partial_is_line_of_sight(geometric, ref, samples):
    ts, ss = samples
    J = np.asarray(geometric[1]["station_dx"])  # (n, S, 3)
    worst, worst_plain = 0.0, 0.0
    for i, (t, s) in enumerate(zip(np.asarray(ts), np.asarray(ss))):
        st = S.ESTRACK[S.ESTRACK_NAMES[s]]
        sol = ref.solve(float(t), np.asarray(st.r_itrs), with_shapiro=False)
        n_d = (sol["b"] - sol["s_r"]) / np.linalg.norm(sol["b"] - sol["s_r"])
        n_u = (sol["b"] - sol["s_t"]) / np.linalg.norm(sol["b"] - sol["s_t"])
        # Implicit differentiation of c τ_d = |B(t_R − τ_d) − S(t_R)| and
        # c τ_u = |B(t_B) − S(t_B − τ_u)| with respect to the ITRS station vector.
        dtd = -(sol["R_r"].T @ n_d) / (C_LIGHT + n_d @ sol["v_b"])
        dtu = (-(n_u @ (sol["v_b"] - sol["u_t"])) * dtd - sol["R_t"].T @ n_u) / (
            C_LIGHT - n_u @ sol["u_t"])
        expected = 0.5 * C_LIGHT * (dtd + dtu)
        plain = -0.5 * (sol["R_r"].T @ n_d + sol["R_t"].T @ n_u)  # uplink + downlink LOS
        worst = max(worst, np.max(np.abs(J[i, s] - expected)))
        worst_plain = max(worst_plain, np.max(np.abs(J[i, s] - plain)))
        others = np.delete(J[i], s, axis=0)
        assert np.all(others == 0.0)
    print(f"\nd range / d station: vs implicit light-time partial {worst:.2e}, vs plain "
          f"(up + down)/2 line of sight {worst_plain:.2e} (the v/c terms)")
    assert worst < 1e-9
    assert worst_plain < 3e-4


def test_media_partials_are_mapping_functions(full_model, p0, ref, samples):
    _, jac = full_model
    ts, ss = samples
    J = jac(p0)
    print()
    for i, (t, s) in enumerate(zip(np.asarray(ts), np.asarray(ss))):
        st = S.ESTRACK[S.ESTRACK_NAMES[s]]
        sol = ref.solve(float(t), np.asarray(st.r_itrs))
        el_r = _np_elevation(sol["R_r"], sol["b"] - sol["s_r"], st)
        el_t = _np_elevation(sol["R_t"], sol["b"] - sol["s_t"], st)
        lat = math.radians(st.lat_deg)
        mh = [float(md.niell_hydrostatic(e, lat, st.alt_km, t)) for e in (el_t, el_r)]
        mw = [float(md.niell_wet(e, lat)) for e in (el_t, el_r)]
        mi = [float(md.ionosphere_mapping(e)) for e in (el_t, el_r)]
        np.testing.assert_allclose(J["trop_dry"][i, 0, s], 0.5 * sum(mh), rtol=0, atol=1e-9)
        np.testing.assert_allclose(J["trop_wet"][i, 0, s], 0.5 * sum(mw), rtol=0, atol=1e-9)
        day = 6.0 <= ((float(t) - 69.184) / 3600 + 12 + st.lon_deg / 15) % 24 < 18.0
        # The parameters are zenith delays at S-band (2295 MHz): 40.3 TEC / f² per leg, so the
        # uplink (749/880 · 8.4 GHz) and downlink (8.4 GHz) partials are (2.295/f)² times m.
        up, down = (2.295e9 / (8.4e9 * 749 / 880)) ** 2, (2.295e9 / 8.4e9) ** 2
        iono = 0.5 * (up * mi[0] + down * mi[1])
        key, other = ("iono_day", "iono_night") if day else ("iono_night", "iono_day")
        np.testing.assert_allclose(J[key][i, 0, s], iono, rtol=0, atol=1e-9)
        assert J[other][i, 0, s] == 0.0
        print(f"{st.name:<11} el {math.degrees(el_r):6.2f} deg: d rho/d z_dry {mh[1]:.4f}, "
              f"d z_wet {mw[1]:.4f}, iono ({'day' if day else 'night'}) {iono:.4f}")


def test_ionosphere_reference_band_and_doppler_media(ctx, p0, samples, full_model):
    """The reference frequency scales the ionosphere partials by (f_b/f_a)² on every leg, and
    Doppler without media has no media partials. The S-band, media-in-Doppler Jacobian is
    `full_model`'s (the defaults: its compiled function is reused)."""
    ts, ss = samples
    media = ("trop_dry", "trop_wet", "iono_day", "iono_night")

    def jac(f_ref, doppler_media):
        def f(p):
            obs = lambda t, s: jnp.stack([  # noqa: E731
                M.range_2way(p, t, s, iono_reference_hz=f_ref, **ctx),
                M.doppler_2way(p, t, s, iono_reference_hz=f_ref, media=doppler_media, **ctx)])
            return jax.vmap(obs)(ts, ss)

        return jax.jit(jax.jacfwd(f))(p0)

    # full_model = range_2way / doppler_2way at their defaults: S-band reference, media on.
    assert md.IONO_REFERENCE_HZ == md.S_BAND_REFERENCE_HZ
    J_s, J_x = full_model[1](p0), jac(md.X_BAND_REFERENCE_HZ, False)
    scale = (8.4e9 / 2.295e9) ** 2  # an X-band zenith delay is (f_S/f_X)² of the S-band one
    for k in ("iono_day", "iono_night"):
        np.testing.assert_allclose(np.asarray(J_x[k])[:, 0], scale * np.asarray(J_s[k])[:, 0],
                                   rtol=1e-12, atol=0)
    for k in media:
        assert np.any(np.asarray(J_s[k])[:, 1] != 0.0)  # media in Doppler: the delay rate
        assert np.all(np.asarray(J_x[k])[:, 1] == 0.0)  # media=False: none
    # Table 3's 0.55 m read at S-band is ~7 TECU; at X-band it would be ~96 TECU.
    assert md.zenith_delay_to_tec(5.5e-4, md.S_BAND_REFERENCE_HZ) == pytest.approx(
        0.55 * 2.295e9**2 / 40.3e16)
    assert md.dispersive_scale(2.295e9, 8.4e9) == pytest.approx((2.295 / 8.4) ** 2)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="positive frequency"):
            md.dispersive_scale(bad, 8.4e9)
        with pytest.raises(ValueError, match="positive frequency"):
            M.range_2way(p0, ts[0], ss[0], iono_reference_hz=bad, **ctx)


def test_two_way_rows_equal_single_rows(ctx, p0, samples, full_model):
    """`two_way_rows` (one vmapped light-time solution for range rows and both ends of every
    Doppler count) against `range_2way` and `doppler_2way` row by row: values and the full
    Jacobian bit for bit (`full_model`), and without media in the Doppler rows."""
    ts, ss = samples
    rows = lambda p, **kw: M.two_way_rows(p, ts, ss, ts[::-1], ss[::-1], **ctx, **kw)  # noqa: E731
    value, jac = full_model
    want, got = np.asarray(value(p0)), jax.jit(rows)(p0)
    np.testing.assert_array_equal(np.asarray(got[0]), want[:, 0])
    np.testing.assert_array_equal(np.asarray(got[1]), want[::-1, 1])
    J_rows, J_one = jax.jit(jax.jacfwd(rows))(p0), jac(p0)
    pairs = [(J_rows[0], jax.tree.map(lambda a: a[:, 0], J_one)),
             (J_rows[1], jax.tree.map(lambda a: a[::-1, 1], J_one))]
    for a, b in pairs:
        assert jax.tree.structure(a) == jax.tree.structure(b)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    no_media = jax.jit(lambda p: rows(p, doppler_media=False))(p0)
    single = jax.jit(jax.vmap(lambda t, s: M.doppler_2way(p0, t, s, media=False, **ctx)))(ts, ss)
    np.testing.assert_array_equal(np.asarray(no_media[0]), want[:, 0])
    # Without Doppler media the rows differ from doppler_2way(media=False) by < 1 ulp of the
    # 4e5 km range over the 60 s count (5.8e-11 km / 60 s = 1e-12 km/s): the two programs are
    # compiled differently (not isolated further: the media-off rows take the light time of a
    # program that also holds the media, a select then drops the delay).
    np.testing.assert_allclose(np.asarray(no_media[1]), np.asarray(single)[::-1], rtol=0,
                               atol=1e-12)
    assert np.all(np.asarray(no_media[1]) != np.asarray(got[1]))  # the media did enter before
    with pytest.raises(ValueError, match="count_time must be positive"):
        M.two_way_rows(p0, ts, ss, ts, ss, count_time=0.0, **ctx)


def test_doppler_is_the_cycle_count_of_the_two_way_link(ctx, p0, samples):
    """Count cycles through the light-time solution: a carrier sent at f_T = 749/880 · 8.4 GHz,
    returned times M = 880/749, received with phase M f_T t_T(t_R). The mean frequency offset
    over the count, M f_T [τ(b) − τ(a)] / T_c (τ = t_R − t_T), must be the `range_rate_to_hz`
    of `doppler_2way`'s one-way-equivalent range rate, and 0.1 mm/s must be 5.6 mHz."""
    ts, ss = samples
    f_t = M.F_X_UPLINK
    m_turn = 880.0 / 749.0
    tc = 60.0

    def both(t, s):
        ends = jnp.stack([t - 0.5 * tc, t + 0.5 * tc])
        lt = jax.vmap(lambda e: M.light_time(p0, e, s, **ctx))(ends)
        tau = lt.tau_down + lt.tau_up
        count_hz = m_turn * f_t * (tau[1] - tau[0]) / (ends[1] - ends[0])
        rate = M.doppler_2way(p0, t, s, media=False, count_time=tc, **ctx)
        return count_hz, rate

    count_hz, rate = jax.jit(jax.vmap(both))(ts, ss)
    hz = np.asarray(M.range_rate_to_hz(rate))
    print(f"\nDoppler: cycle count vs 2 f ρ̇ / c, worst {np.max(np.abs(hz - count_hz)):.2e} Hz "
          f"(of up to {np.max(np.abs(hz)):.1f} Hz)")
    np.testing.assert_allclose(hz, np.asarray(count_hz), rtol=1e-9, atol=1e-7)
    assert m_turn * f_t == pytest.approx(8.4e9, rel=1e-15)
    assert float(M.range_rate_to_hz(1e-7)) == pytest.approx(5.6035e-3, rel=1e-4)
    assert float(M.hz_to_range_rate(2.8e-3)) == pytest.approx(0.5e-7, rel=2e-3)


def test_niell_against_closed_forms():
    lat, h = math.radians(40.45), 0.794
    t = T0 + 100 * DAY
    # At the zenith every continued-fraction mapping function is exactly 1.
    assert abs(float(md.niell_hydrostatic(math.pi / 2, lat, h, t)) - 1.0) < 1e-14
    assert abs(float(md.niell_wet(math.pi / 2, lat)) - 1.0) < 1e-14
    # Chao (1972, JPL TR 32-1587) dry/wet mapping functions, an independent published form:
    # within 1 % of Niell's down to 10 deg (their known spread); 1/sin(el) within 0.1 % at 70 deg.
    for deg in (10.0, 15.0, 30.0, 60.0):
        e = math.radians(deg)
        chao_d = 1.0 / (math.sin(e) + 0.00143 / (math.tan(e) + 0.0445))
        chao_w = 1.0 / (math.sin(e) + 0.00035 / (math.tan(e) + 0.017))
        assert abs(float(md.niell_hydrostatic(e, lat, h, t)) / chao_d - 1.0) < 1e-2
        assert abs(float(md.niell_wet(e, lat)) / chao_w - 1.0) < 1e-2
    assert abs(float(md.niell_hydrostatic(math.radians(70), lat, 0.0, t)) * math.sin(
        math.radians(70)) - 1.0) < 1e-3
    # Thin shell at 350 km: closed form at 10 deg.
    x = 6371.0 * math.cos(math.radians(10)) / 6721.0
    assert abs(float(md.ionosphere_mapping(math.radians(10))) - 1 / math.sqrt(1 - x * x)) < 1e-14


def test_doppler_vs_range_difference(ctx, p0, samples):
    ts, ss = samples
    tc = 60.0

    @jax.jit
    def both(t, s):
        integ = M.doppler_2way(p0, t, s, method="integrated", **ctx)
        ends = jnp.stack([t - tc / 2, t + tc / 2])
        r = jax.vmap(lambda τ: M.range_2way(p0, τ, s, phase=True, **ctx))(ends)
        return integ, (r[1] - r[0]) / (ends[1] - ends[0])

    worst = 0.0
    print()
    for t, s in zip(ts, ss):
        lon = S.ESTRACK[S.ESTRACK_NAMES[int(s)]].lon_deg
        flags = [md.is_daytime(float(t) + d, math.radians(lon)) for d in (-30, 0, 30)]
        assert len(set(map(bool, flags))) == 1  # no day/night switch inside the interval
        integ, fd = (float(x) for x in both(t, s))
        worst = max(worst, abs(integ - fd))
        print(f"Doppler {integ * 1e6:12.4f} mm/s   integrated range rate - FD of range over "
              f"60 s: {(integ - fd) * 1e6:.2e} mm/s")
    print(f"worst {worst * 1e6:.2e} mm/s vs requirement {M.DOPPLER_SIGMA / 100 * 1e6:.0e} mm/s")
    assert worst < M.DOPPLER_SIGMA / 100


def test_frequency_conversion():
    f_down = M.F_X_DOWNLINK
    assert M.F_X_UPLINK == pytest.approx(7.1495454545e9, rel=1e-10)  # 8.4 GHz · 749/880
    # Two-way shift of a one-way-equivalent range rate: 2 f v / c.
    assert float(M.range_rate_to_hz(1e-7)) == pytest.approx(2 * 8.4e9 * 1e-7 / 299_792.458)
    print(f"\n0.1 mm/s: 2 f v/c = {M.range_rate_to_hz(1e-7) * 1e3:.3f} mHz (two-way, one-way-"
          f"equivalent rate); f v/c = {f_down * 1e-7 / C_LIGHT * 1e3:.3f} mHz (the paper's 2.8)")
    # The paper's pairing 0.1 mm/s <-> 2.8e-3 Hz is f v / c (v: rate of the round-trip path).
    assert f_down * 1e-7 / C_LIGHT == pytest.approx(M.PAPER_DOPPLER_SIGMA_HZ, rel=2e-3)
    assert float(M.hz_to_range_rate(M.PAPER_DOPPLER_SIGMA_HZ)) == pytest.approx(0.5e-7, rel=2e-3)
    assert float(M.hz_to_range_rate(M.range_rate_to_hz(3.3e-6))) == pytest.approx(3.3e-6)


def test_eop_and_all_jacobians_vs_central_differences(full_model, p0):
    f, jac = full_model
    J = jac(p0)
    # Every parameter has its Jacobian column.
    for k in ("station_dx", "trop_dry", "trop_wet", "iono_day", "iono_night"):
        assert np.any(np.asarray(J[k]) != 0.0)
    # Physical steps (64 m and 4.6 m at the station): the range carries ~1e-9 km of float64 noise
    # (a few ulp of 4.6e5 km through the light-time steps), the third derivatives are ~6e3 km.
    steps = {"xp": 1e-5, "yp": 1e-5, "ut1": 1e-2}  # rad, rad, s
    print()
    for k, h in steps.items():
        plus = {**p0, "eop": {**p0["eop"], k: p0["eop"][k] + h}}
        minus = {**p0, "eop": {**p0["eop"], k: p0["eop"][k] - h}}
        cd = (np.asarray(f(plus)) - np.asarray(f(minus))) / (2 * h)
        ad = np.asarray(J["eop"][k])
        np.testing.assert_allclose(ad[:, 0], cd[:, 0], rtol=1e-6, atol=1e-8 / h)
        np.testing.assert_allclose(ad[:, 1], cd[:, 1], rtol=1e-5, atol=1e-10 / h)
        print(f"d/d {k}: range {np.max(np.abs(ad[:, 0])):.4e} (max |jacfwd - CD| "
              f"{np.max(np.abs(ad[:, 0] - cd[:, 0])):.1e}), Doppler {np.max(np.abs(ad[:, 1])):.3e}")
    # Consider sigmas times the partials: the range effect of each Table 3 EOP sigma [m].
    sig = M.consider_sigmas()
    for k in steps:
        print(f"  {k}: sigma {float(sig['eop'][k]):.2e} -> range "
              f"{np.max(np.abs(np.asarray(J['eop'][k])[:, 0])) * float(sig['eop'][k]) * 1e3:.3f} m")


def test_sigmas_and_param_errors(ctx, p0):
    sig = M.consider_sigmas()
    assert float(sig["station_dx"][0, 0]) == 1e-4  # 0.1 m
    assert float(sig["trop_wet"][0]) == float(sig["trop_dry"][0]) == 4e-5  # 0.04 m
    assert (float(sig["iono_day"][0]), float(sig["iono_night"][0])) == (5.5e-4, 6e-4)
    assert float(sig["eop"]["xp"]) == 15e-9 and float(sig["eop"]["ut1"]) == 25e-5
    assert jax.tree.structure(sig) == jax.tree.structure(p0)
    assert M.noise_sigmas() == {"range": 0.015, "doppler": 1e-7}
    with pytest.raises(ValueError, match="sigma 'trop_wet' must be positive"):
        M.consider_sigmas(trop_wet=0.0)
    with pytest.raises(ValueError, match="sigma 'range' must be positive"):
        M.noise_sigmas(range_sigma=-1.0)
    with pytest.raises(ValueError, match="unknown sigma"):
        M.consider_sigmas(tropo=1.0)
    with pytest.raises(ValueError, match="unknown station"):
        M.range_2way(p0, T0 + DAY, "GOLDSTONE", **ctx)
    with pytest.raises(ValueError, match="lack \\['eop'\\]"):
        M.range_2way({k: v for k, v in p0.items() if k != "eop"}, T0 + DAY, 0, **ctx)
    with pytest.raises(ValueError, match="station_dx'\\] must have shape \\(4, 3\\)"):
        M.range_2way({**p0, "station_dx": jnp.zeros(3)}, T0 + DAY, 0, **ctx)
    with pytest.raises(ValueError, match="method must be"):
        M.doppler_2way(p0, T0 + DAY, 0, method="instant", **ctx)


def test_epoch_outside_spans(ctx, p0):
    # Outside the Earth orientation tables (and, for a Trajectory, outside its arc): an
    # eqx.error_if raises at run time, also under jit.
    f = jax.jit(lambda t: M.range_2way(p0, t, 0, **ctx))
    with pytest.raises(Exception, match="outside the EarthOrientation span"):
        jax.block_until_ready(f(T1 + 10 * DAY))


@pytest.mark.slow
def test_with_propagated_trajectory(eph, eo, k_scale):
    # A propagated point-mass trajectory as `spacecraft_state`, and its arc bound enforced.
    from lumiojax.dynamics import Dynamics
    from lumiojax.propagation import propagate

    m = np.asarray(eph.state("moon", T0, "earth"))
    traj = propagate(Dynamics(eph, relativity=False), jnp.asarray(k_scale * m), T0, T0 + DAY)
    p = M.default_params()
    ctx = dict(spacecraft_state=traj, eph=eph, eo=eo)
    rho = float(M.range_2way(p, T0 + 0.5 * DAY, "NEW_NORCIA", **ctx))
    assert 3e5 < rho < 5e5
    # (the light-time solution's own message: tests/test_reliability.py)
    with pytest.raises(Exception, match="spacecraft epoch of a two-way observation .* is outside "
                                        "the trajectory's span"):
        jax.block_until_ready(M.range_2way(p, T0 + 2 * DAY, "NEW_NORCIA", **ctx))
