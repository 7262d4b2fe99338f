"""Tests of lumiojax.occultation and lumiojax.observers against independent numbers.

- the geodetic → ITRS closed form against astropy's `EarthLocation.from_geodetic`;
- the event search on a 15-day EML2 arc against a brute-force search written here in numpy
  (jplephem positions, the Hipparcos direction model coded again, 1 s sampling, bisection);
- implicit-function-theorem event-time derivatives against central differences of refound times;
- a lunar occultation seen from the ground against astropy's own topocentric Moon and the star's
  apparent place;
- error paths.
"""

from __future__ import annotations

import math
import os
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

import lumiojax  # noqa: F401
from lumiojax import occultation as occ
from lumiojax.constants import R_MOON
from lumiojax.frames import EarthOrientation, eop_table
from lumiojax.observers import GroundObserver, geodetic_to_itrs
from lumiojax.stars import load_catalog
from lumiojax.time import tdb, utc_iso

T0_UTC = "2028-01-01T00:00:00"
ARC_DAYS = 15.0
C = 299_792.458
AU = 149_597_870.7


# -- fixtures ------------------------------------------------------------------------------------
# `catalog` (V < 6) and `eph` are tests/conftest.py's session fixtures.
@pytest.fixture(scope="session")
def eml2(eph):
    """A 15-day point-mass arc from a state at the L2 distance co-rotating with the Moon."""
    from lumiojax.dynamics import Dynamics
    from lumiojax.propagation import propagate

    t0 = tdb(T0_UTC)
    t1 = t0 + ARC_DAYS * 86400.0
    ms = np.asarray(eph.state("moon", t0, "earth"))
    k = 1.0 + 61350.0 / np.linalg.norm(ms[:3])
    dyn = Dynamics(eph, relativity=False)
    traj = propagate(dyn, jnp.asarray(k * ms), t0, t1)
    return dict(t0=t0, t1=t1, y0=jnp.asarray(k * ms), dyn=dyn, traj=traj)


@pytest.fixture(scope="session")
def eml2_events(eml2, catalog, eph):
    return occ.find_events(eml2["traj"], catalog, eph, eml2["t0"], eml2["t1"])


# -- observers -----------------------------------------------------------------------------------
def test_geodetic_to_itrs_matches_astropy():
    import astropy.units as u
    from astropy.coordinates import EarthLocation

    worst = 0.0
    sites = [(45.3, -120.5, 1234.0), (-33.9, 18.4, 10.0), (89.9, 10.0, 0.0),
             (0.0, 0.0, 0.0), (-89.5, 200.0, 4500.0), (28.76, -17.88, 2396.0)]  # fmt: skip
    for lat, lon, h in sites:
        loc = EarthLocation.from_geodetic(lon * u.deg, lat * u.deg, h * u.m)  # WGS84
        ref = np.array([loc.x.to_value(u.km), loc.y.to_value(u.km), loc.z.to_value(u.km)])
        got = np.asarray(geodetic_to_itrs(math.radians(lat), math.radians(lon), h * 1e-3))
        worst = max(worst, float(np.max(np.abs(got - ref))))
    print(f"geodetic -> ITRS vs astropy: max |diff| = {worst * 1e6:.3g} mm")
    assert worst < 1e-8  # km, i.e. 10 µm


def test_ground_observer_validation():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # EOP extrapolation past the IERS predictions
        eo = EarthOrientation.build(tdb("2028-01-01T00:00:00"), tdb("2028-01-03T00:00:00"))
    with pytest.raises(ValueError, match="lat_deg"):
        GroundObserver(91.0, 0.0, 0.0, eo)
    with pytest.raises(ValueError, match="lon_deg"):
        GroundObserver(0.0, -181.0, 0.0, eo)
    with pytest.raises(ValueError, match="height_m"):
        GroundObserver(0.0, 0.0, 2.0e6, eo)
    with pytest.raises(ValueError, match="ellipsoid"):
        GroundObserver(0.0, 0.0, 0.0, eo, ellipsoid="Clarke1866")
    with pytest.raises(ValueError, match="EarthOrientation"):
        GroundObserver(0.0, 0.0, 0.0, "ITRS")
    obs = GroundObserver(0.0, 0.0, 0.0, eo)
    with pytest.raises(Exception, match="outside the EarthOrientation span"):
        obs.state(tdb("2028-02-01T00:00:00")).block_until_ready()


# -- independent brute-force geometry (numpy + jplephem) ------------------------------------------
def _kernel():
    import skyfield_data
    from jplephem.spk import SPK

    return SPK.open(os.path.join(os.path.dirname(skyfield_data.__file__), "data", "de421.bsp"))


def _bary(kernel, t):
    """Barycentric Earth and Moon positions [km] and velocities [km/s] at TDB seconds t."""
    t = np.asarray(t, dtype=float)
    day = np.floor(t / 86400.0)
    jd1, jd2 = 2451545.0 + day, (t - day * 86400.0) / 86400.0
    out = {}
    emb_p, emb_v = kernel[0, 3].compute_and_differentiate(jd1, jd2)
    for name, tgt in (("earth", 399), ("moon", 301)):
        p, v = kernel[3, tgt].compute_and_differentiate(jd1, jd2)
        out[name] = ((emb_p + p).T, (emb_v + v).T / 86400.0)
    return out


def _np_star_dirs(stars, t, r_obs):
    """Hipparcos rigorous model (ESA 1997 Vol. 1 §1.2.8), written again in numpy.

    `stars`: (n, 5) or (5,) of ra, dec [rad], plx [mas], pm_ra, pm_dec [mas/yr]; `t` (n,);
    `r_obs` (n, 3) barycentric [km]. Returns (n, 3) unit vectors.
    """
    ra, dec, plx, pmra, pmde = np.broadcast_to(np.asarray(stars, float), (len(t), 5)).T
    mas = math.pi / 180.0 / 3600.0 / 1000.0
    ca, sa, cd, sd = np.cos(ra), np.sin(ra), np.cos(dec), np.sin(dec)
    r0 = np.stack([cd * ca, cd * sa, sd], axis=1)
    p0 = np.stack([-sa, ca, np.zeros_like(sa)], axis=1)
    q0 = np.stack([-sd * ca, -sd * sa, cd], axis=1)
    t_h = (2448349.0625 - 2451545.0) * 86400.0  # J1991.25 (TT ≈ TDB to 1.6 ms)
    tau = (np.asarray(t) - t_h) / (365.25 * 86400.0)
    x = (r0 + (tau * mas)[:, None] * (pmra[:, None] * p0 + pmde[:, None] * q0)
         - (plx * mas / AU)[:, None] * r_obs)  # fmt: skip
    return x / np.linalg.norm(x, axis=1, keepdims=True)


def _np_e(stars, t, d, r_obs, xi=R_MOON):
    u = _np_star_dirs(stars, t, r_obs)
    s = np.sum(u * d, axis=1)
    perp = np.linalg.norm(d - s[:, None] * u, axis=1)
    return np.where(s > 0, perp, np.linalg.norm(d, axis=1)) - xi


class _BruteGeometry:
    """d = r_moon(t − τ) − r_obs(t) (barycentric) from jplephem and observer samples."""

    def __init__(self, kernel, obs_t, obs_states):
        from scipy.interpolate import CubicHermiteSpline

        self.kernel = kernel
        self.spline = CubicHermiteSpline(obs_t, obs_states[:, :3], obs_states[:, 3:], axis=0)

    def __call__(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        b = _bary(self.kernel, t)
        r_obs = b["earth"][0] + self.spline(t)
        rm, vm = b["moon"]
        tau = np.linalg.norm(rm - r_obs, axis=1) / C
        for _ in range(3):  # fixed point; r_moon(t − τ) by its Taylor series to first order
            tau = np.linalg.norm(rm - tau[:, None] * vm - r_obs, axis=1) / C
        return rm - tau[:, None] * vm - r_obs, r_obs

    def E(self, stars, t):
        d, r_obs = self(t)
        return _np_e(stars, np.atleast_1d(t), d, r_obs)


def _brute_force_events(geo, catalog, t0, t1):
    """All sign changes of E at 1 s sampling, refined by bisection (vectorised), numpy only."""
    ra, dec = np.asarray(catalog.ra), np.asarray(catalog.dec)
    params = np.stack(
        [ra, dec] + [np.asarray(a) for a in (catalog.parallax, catalog.pm_ra, catalog.pm_dec)],
        axis=1,
    )
    hip = np.asarray(catalog.hip)
    ts = np.arange(t0, t1, 1.0)
    d, r_obs = geo(ts)
    # Screening windows on a 10-min grid: a star can be hidden only when its angular distance
    # from the Moon's centre is below the Moon's angular radius. The Moon moves < 4e-5 rad/s
    # across the sky from anywhere on this arc (< 1.3 km/s at > 3e4 km), i.e. < 0.7 deg per
    # 5 min; a 3 deg margin is conservative.
    g = np.arange(0, ts.size, 600)
    dn = d[g] / np.linalg.norm(d[g], axis=1, keepdims=True)
    rad = np.arcsin(R_MOON / np.linalg.norm(d[g], axis=1))
    r0 = np.stack([np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)], axis=1)
    sep = np.arccos(np.clip(r0 @ dn.T, -1.0, 1.0))  # (stars, times)
    near = sep < rad[None, :] + math.radians(3.0)
    rows_l, lo_l = [], []
    for j in np.flatnonzero(near.any(axis=1)):
        k = np.flatnonzero(near[j])
        for run in np.split(k, np.flatnonzero(np.diff(k) > 1) + 1):
            a = max(0, g[run[0]] - 600)
            b = min(ts.size, g[run[-1]] + 601)
            e = _np_e(params[j], ts[a:b], d[a:b], r_obs[a:b])
            i = np.flatnonzero((e[:-1] > 0) != (e[1:] > 0))
            rows_l.append(np.full(i.size, j))
            lo_l.append(ts[a + i])
    rows = np.concatenate(rows_l)
    lo = np.concatenate(lo_l)
    hi = lo + 1.0
    st = params[rows]
    # Bisection of every bracket at once: 1 s / 2^34 = 6e-11 s.
    e_lo = geo.E(st, lo)
    for _ in range(34):
        mid = 0.5 * (lo + hi)
        e_mid = geo.E(st, mid)
        same = (e_mid > 0) == (e_lo > 0)
        lo, e_lo = np.where(same, mid, lo), np.where(same, e_mid, e_lo)
        hi = np.where(same, hi, mid)
    t = 0.5 * (lo + hi)
    slope = geo.E(st, t + 0.5) - geo.E(st, t - 0.5)
    return rows, hip[rows], t, slope


def test_eml2_search_matches_brute_force(eml2, eml2_events, catalog, eph):
    ev = eml2_events
    a = ev.to_numpy(include_grazing=True)
    print(
        f"\nEML2 15-day arc, {len(catalog)} stars V<6: {ev.count} sign changes, "
        f"{int(np.sum(~a['grazing']))} events ({int(np.sum(a['kind'] == occ.INGRESS))} ingress), "
        f"{int(np.sum(a['grazing']))} grazing; {ev.candidates} candidate star-intervals; "
        f"fine step >= {ev.step:.3g} s, coarse step {ev.coarse_step:.0f} s"
    )
    assert not bool(ev.overflow) and ev.count == a["t"].size
    # Independent reference: observer sampled every 1 s from the same Trajectory.
    t0, t1 = eml2["t0"], eml2["t1"]
    ts = np.arange(t0, t1 + 0.5, 1.0)
    ts[-1] = min(ts[-1], t1)
    states = np.asarray(eqx.filter_jit(lambda tr, x: jax.vmap(tr.state)(x))(eml2["traj"], ts))
    geo = _BruteGeometry(_kernel(), ts, states)
    rows, hips, tb, slope = _brute_force_events(geo, catalog, t0, t1)
    print(f"brute force (1 s sampling, numpy/jplephem): {tb.size} sign changes")
    graze = occ.GRAZE_THRESHOLD
    # Every brute-force event that is clearly not grazing is found, within 1 ms.
    ours_t, ours_hip = a["t"], a["hip"]
    worst = 0.0
    for h, t, s in zip(hips, tb, slope):
        if abs(s) < 2 * graze:
            continue
        same = ours_hip == h
        assert np.any(same), f"missed the event of HIP {h} at {utc_iso(t, 3)}"
        dt = np.min(np.abs(ours_t[same] - t))
        assert dt < 1e-3, f"HIP {h} at {utc_iso(t, 3)}: ours differs by {dt} s"
        worst = max(worst, dt)
    # None extra: every one of ours that is not grazing is in the brute-force list.
    for h, t, s in zip(a["hip"], a["t"], a["dEdt"]):
        if abs(s) < 2 * graze:
            continue
        assert np.min(np.abs(tb[hips == h] - t), initial=np.inf) < 1e-3, (
            f"extra event HIP {h} at {utc_iso(t, 3)}"
        )
    # The kinds agree with the brute-force slopes.
    for h, t, s, k in zip(a["hip"], a["t"], a["dEdt"], a["kind"]):
        i = np.argmin(np.abs(tb - t) + 1e9 * (hips != h))
        assert (slope[i] < 0) == (k == occ.INGRESS) == (s < 0)
    print(f"max |t_ours - t_brute| = {worst * 1e3:.4f} ms (tolerance 1 ms)")


def test_subdivision_finds_every_sign_change_of_the_dense_fine_grid(eml2, catalog, eph):
    # The search's guarantee rests on this: its subdivision returns exactly the brackets that
    # sampling every star on the whole fine grid would give. The 15-day arc, coarse step
    # 16384 s (so that short chords fall inside one coarse interval, both ends above the
    # limb, where only the Lipschitz bound keeps them) and fine step 32 s. The dense
    # reference evaluates our own E at every fine epoch, written as the search's docstring
    # defines them (t_k + w_k i / m_k), for every star that comes within 3 deg of the Moon's
    # limb (an angular prefilter in numpy on a 10-min grid: the Moon moves < 0.7 deg per
    # 5 min across the sky here). A subdivision that pruned with a bound 500x too tight
    # found 643 of the 1909 brackets (checked when this test was written).
    t0, t1 = eml2["t0"], eml2["t1"]
    H, h = 16384.0, 32.0
    ev = occ.find_events(eml2["traj"], catalog, eph, t0, t1, coarse_step=H, step=h)
    nc = math.ceil((t1 - t0) / H - 1e-9)
    tc = np.minimum(t0 + H * np.arange(nc + 1), t1)
    tc[-1] = t1
    w = np.diff(tc)
    m = [1 << max(0, math.ceil(wk / h - 1e-9) - 1).bit_length() for wk in w]
    fine = [tc[k] + w[k] * (np.arange(m[k] + 1) / m[k]) for k in range(nc)]

    ts = np.arange(t0, t1 + 1.0, 600.0)
    states = np.asarray(eqx.filter_jit(lambda tr, x: jax.vmap(tr.state)(x))(eml2["traj"], ts))
    geo = _BruteGeometry(_kernel(), ts, states)
    d, _ = geo(ts)
    ra, dec = np.asarray(catalog.ra), np.asarray(catalog.dec)
    r0 = np.stack([np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)], axis=1)
    dist = np.linalg.norm(d, axis=1)
    sep = np.arccos(np.clip(r0 @ (d / dist[:, None]).T, -1.0, 1.0))
    near = np.flatnonzero(np.any(sep < np.arcsin(R_MOON / dist) + math.radians(3.0), axis=1))
    assert near.size > 0

    e_of = eqx.filter_jit(
        jax.vmap(jax.vmap(lambda tr, st, t: occ.event_function(tr, eph, st, t, R_MOON),
                          in_axes=(None, None, 0)), in_axes=(None, 0, None))
    )  # fmt: skip
    cols = (catalog.ra, catalog.dec, catalog.parallax, catalog.pm_ra, catalog.pm_dec)
    stars = occ.Star(*(np.asarray(x)[near] for x in cols))
    ref = set()
    for tk in fine:
        e = np.asarray(e_of(eml2["traj"], stars, jnp.asarray(tk)))
        for j, i in zip(*np.nonzero((e[:, :-1] > 0) != (e[:, 1:] > 0))):
            ref.add((int(near[j]), float(tk[i]), float(tk[i + 1])))
    a = ev.to_numpy(include_grazing=True)
    ours = {(int(r), float(lo), float(hi)) for r, lo, hi in zip(a["star"], a["lower"], a["upper"])}
    print(f"\n15 days: {len(ours)} brackets from the subdivision, {len(ref)} on the dense grid of "
          f"{near.size} stars near the Moon; {ev.candidates} candidate intervals")
    assert int(ev.count) == len(ours) and len(ref) > 0
    assert ours == ref


@pytest.mark.slow  # compiles the subdivision for two more work-list sizes (~3 s)
def test_subdivision_overflow_retries_with_more_slots(eml2, eml2_events, catalog, eph,
                                                      monkeypatch):
    # With a work list only as long as the candidate list, the subdivision's first pass
    # overflows (each candidate interval has two halves): find_events must retry with 4x the
    # slots until the list holds, and return the events of the default search.
    from lumiojax.occultation import search

    calls = []
    real = search._subdivide
    monkeypatch.setattr(search, "_subdivide",
                        lambda *a, **k: calls.append(k["width"]) or real(*a, **k))  # fmt: skip
    monkeypatch.setattr(search, "WIDTH_FACTOR", 1)
    ev = occ.find_events(eml2["traj"], catalog, eph, eml2["t0"], eml2["t1"])
    print(f"\nsubdivision work-list sizes tried: {calls}; {int(ev.count)} events")
    # One call per block of MIN_CANDIDATES candidates, each retried with 4x the slots until
    # its list holds: the sizes restart at the block's first size.
    first = search.MIN_CANDIDATES
    runs = [[]]
    for w in calls:
        if w == first and runs[-1]:
            runs.append([])
        runs[-1].append(w)
    assert all(r[0] == first and all(b == 4 * a for a, b in zip(r, r[1:])) for r in runs)
    assert any(len(r) >= 2 for r in runs), calls
    for k in ("t", "star", "lower", "upper", "kind", "mask", "dEdt"):
        np.testing.assert_array_equal(np.asarray(getattr(ev, k)),
                                      np.asarray(getattr(eml2_events, k)))  # fmt: skip


def test_eml2_roots_are_refined_below_1us(eml2, eml2_events, catalog, eph):
    # E at t* ± 1 µs must straddle zero: the root is within 1 µs (our own E, checked on a slope).
    a = eml2_events.to_numpy()
    sel = np.argsort(-np.abs(a["dEdt"]))[:16]
    f = eqx.filter_jit(
        lambda tr, st, t: occ.event_function(tr, eph, st, t, R_MOON)
    )
    for i in sel:
        st = occ.star_from_catalog(catalog, int(a["star"][i]))
        e_m = float(f(eml2["traj"], st, a["t"][i] - 1e-6))
        e_p = float(f(eml2["traj"], st, a["t"][i] + 1e-6))
        assert (e_m > 0) != (e_p > 0)


# -- implicit derivatives ------------------------------------------------------------------------
@pytest.mark.slow
def test_event_time_derivatives_vs_finite_differences(eml2, eml2_events, catalog, eph):
    from lumiojax.propagation import propagate

    a = eml2_events.to_numpy()
    # An early, steep event keeps the arc short.
    cand = np.flatnonzero((np.abs(a["dEdt"]) > 0.05) & (a["t"] < eml2["t0"] + 2 * 86400.0))
    i = int(cand[0])
    lo, hi = float(a["lower"][i]), float(a["upper"][i])
    row = int(a["star"][i])
    plx, pmra, pmde = (float(x[row]) for x in (catalog.parallax, catalog.pm_ra, catalog.pm_dec))
    t0, t_end = eml2["t0"], hi + 60.0
    dyn = eml2["dyn"]
    p0 = {
        "y0": eml2["y0"],
        "moon_radius": jnp.asarray(R_MOON),
        "ra": catalog.ra[row],
        "dec": catalog.dec[row],
    }
    flat0, unravel = ravel_pytree(p0)

    def h(x):
        p = unravel(x)
        traj = propagate(dyn, p["y0"], t0, t_end)
        star = occ.Star(p["ra"], p["dec"], plx, pmra, pmde)
        # Widen the reference bracket so perturbed roots stay inside it.
        return occ.occultation_time(traj, eph, star, p["moon_radius"], lo - 30.0, hi + 30.0)

    h_jit = jax.jit(h)  # one compilation for the nominal solve and every difference
    h_t = lambda x: float(h_jit(x).t) - lo  # noqa: E731
    jac = np.asarray(jax.jit(jax.jacfwd(lambda x: h(x).t))(flat0))
    res0 = h_jit(flat0)
    assert bool(res0.valid) and abs(float(res0.t) - a["t"][i]) < 1e-4
    from lumiojax.propagation import flatten_names

    names = flatten_names(p0)  # ravel_pytree order: dec, moon_radius, ra, y0[0..5]
    worst = 0.0
    for j, name in enumerate(names):
        # Steps that move the event by about 2 s: far above the 1.2e-7 s float64 epoch floor,
        # well inside the linear regime (a few hundred metres across a 1737 km disc).
        step = 2.0 / abs(jac[j])
        e = jnp.zeros_like(flat0).at[j].set(step)
        fd = (h_t(flat0 + e) - h_t(flat0 - e)) / (2 * step)
        rel = abs(jac[j] - fd) / abs(fd)
        worst = max(worst, rel)
        print(f"  dt*/d{name:12s}: IFT {jac[j]: .9e}  FD {fd: .9e}  rel {rel:.2e}")
        assert rel < 1e-6, name
    print(f"max relative difference IFT vs central FD: {worst:.2e} (tolerance 1e-6)")


def test_event_time_grazing_has_zero_tangent_and_is_invalid(eml2, catalog, eph):
    # A synthetic E with a double root (tangency) at t = 1: |dE/dt| = 0 there.
    def fn(t, p):
        return (t - 1.0) ** 2 * p - 1e-16

    f = lambda p: occ.event_time(fn, p, 0.5, 1.0).t
    res = occ.event_time(fn, jnp.asarray(1.0), 0.5, 1.0)
    assert not bool(res.valid)
    g = jax.jacfwd(f)(jnp.asarray(1.0))
    assert float(g) == 0.0 and np.isfinite(float(g))
    with pytest.raises(Exception, match="no valid event in the bracket"):
        jax.block_until_ready(occ.event_time(fn, jnp.asarray(1.0), 0.5, 1.0, throw=True).t)
    # A steep root: derivative from the IFT matches the closed form t* = 1 + sqrt(c/p).
    fn2 = lambda t, p: (t - 1.0) ** 2 * p[0] - p[1]
    p = jnp.array([2.0, 0.5])
    t_star = lambda p: occ.event_time(fn2, p, 1.0, 3.0).t
    g = np.asarray(jax.jacfwd(t_star)(p))
    exact = np.array([-0.5 * math.sqrt(0.5) * 2.0**-1.5, 0.5 / math.sqrt(0.5 * 2.0)])
    # The root is found to 2e-7 (bisection tolerance); the derivative, evaluated there, carries
    # a relative error of the same order (here 1.2e-7).
    np.testing.assert_allclose(g, exact, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(jax.jacrev(t_star)(p)), exact, rtol=1e-6)
    # And it matches the IFT formula at the found root to rounding.
    ts = float(t_star(p))
    ift = np.array([-(ts - 1.0) ** 2, 1.0]) / (2.0 * (ts - 1.0) * 2.0)
    np.testing.assert_allclose(g, ift, rtol=1e-12)


def test_error_paths(eml2, catalog, eph):
    traj = eml2["traj"]
    t0, t1 = eml2["t0"], eml2["t1"]
    with pytest.raises(ValueError, match="must be after t0"):
        occ.find_events(traj, catalog, eph, t0, t0)
    with pytest.raises(ValueError, match="moon_radius must be a positive"):
        occ.find_events(traj, catalog, eph, t0, t1, moon_radius=0.0)
    with pytest.raises(ValueError, match="moon_radius must be a positive"):
        occ.find_events(traj, catalog, eph, t0, t1, moon_radius=-5.0)
    with pytest.raises(ValueError, match="outside the ephemeris window"):
        occ.find_events(traj, catalog, eph, eph.t_stop - 10.0, eph.t_stop + 10.0)
    with pytest.raises(ValueError, match="outside the observer's trajectory"):
        occ.find_events(traj, catalog, eph, t0, t1 + 86400.0)
    with pytest.raises(ValueError, match="capacity must be a positive integer"):
        occ.find_events(traj, catalog, eph, t0, t1, capacity=0)
    star = occ.star_from_catalog(catalog, 0)
    with pytest.raises(Exception, match="moon_radius must be a positive"):
        jax.block_until_ready(occ.event_function(traj, eph, star, t0 + 100.0, -1.0))
    with pytest.raises(Exception, match="outside the loaded ephemeris window"):
        far = eph.t_stop + 1e6
        jax.block_until_ready(occ.event_function(_FixedObserver(), eph, star, far, R_MOON))
    with pytest.raises(ValueError, match="use jax.vmap"):
        occ.event_function(traj, eph, star, jnp.array([t0, t0]), R_MOON)


class _FixedObserver(eqx.Module):
    """An observer at the geocentre (for error paths only)."""

    def state(self, t):
        return jnp.zeros(6) + 0.0 * t


@pytest.mark.slow  # recompiles the refinement stage for a new capacity (~30 s)
def test_capacity_overflow_is_reported(eml2, eml2_events, catalog, eph):
    # The same arc and catalogue as the fixture (compiled stages reused), too few slots.
    with pytest.warns(UserWarning, match="capacity is 64"):
        ev = occ.find_events(eml2["traj"], catalog, eph, eml2["t0"], eml2["t1"], capacity=64)
    full = eml2_events
    assert bool(ev.overflow) and int(ev.count) == int(full.count) > 64 and ev.capacity == 64
    assert not bool(full.overflow)
    # The earliest events are kept, and they are the full search's first 64.
    np.testing.assert_array_equal(np.asarray(ev.t)[np.asarray(ev.mask)], np.asarray(full.t)[:64])


@pytest.mark.slow
def test_an_arc_of_equal_length_reuses_the_compiled_search(eml2, eml2_events, catalog, eph):
    # The search's stages take every arc-dependent value as an array, padded to powers of two,
    # so a second 15-day arc (a day later) runs the compiled speed scan, screen, subdivision
    # and refinement of the first (counted by eqx.debug.assert_max_traces).
    from lumiojax.compiled import trace_counts
    from lumiojax.propagation import propagate

    t0, t1 = eml2["t0"] + 86400.0, eml2["t1"] + 86400.0
    traj = propagate(eml2["dyn"], eml2["traj"].state(t0), t0, t1)
    before = trace_counts()
    ev = occ.find_events(traj, catalog, eph, t0, t1)
    after = trace_counts()
    stages = ("occultation.speed_scan", "occultation.screen", "occultation.subdivide",
              "occultation.refine")
    print(f"\ntraces before/after: { {k: (before[k], after[k]) for k in stages} }; "
          f"{int(ev.count)} events")
    assert int(ev.count) > 0
    assert all(after[k] == before[k] for k in stages), (before, after)


# -- ground site vs astropy ----------------------------------------------------------------------
#: A site near Madrid; our search over 2028-01/02 for V < 3 stars found an occultation of
#: Antares (HIP 80763) there on 2028-01-21 near 23:17 UTC (the Antares series of 2023-2028).
SITE = (40.0, -3.7, 500.0)
WINDOW_UTC = ("2028-01-21T22:00:00", "2028-01-22T01:00:00")


@pytest.mark.slow
def test_ground_occultation_matches_astropy(eph):
    import astropy.units as u
    from astropy.coordinates import (
        GCRS,
        AltAz,
        EarthLocation,
        SkyCoord,
        get_body,
        solar_system_ephemeris,
    )
    from astropy.time import Time
    from astropy.utils import iers
    from scipy.optimize import brentq

    t0, t1 = tdb(WINDOW_UTC[0]), tdb(WINDOW_UTC[1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        eo = EarthOrientation.build(t0 - 86400.0, t1 + 86400.0)
    obs = GroundObserver(*SITE, eo)
    cat = load_catalog(3.0)
    ev = occ.find_events(obs, cat, eph, t0, t1)
    a = ev.to_numpy()
    print(f"\nground site {SITE}: {ev.count} events of V<3 stars in {WINDOW_UTC}, "
          f"fine step {ev.step:.3g} s")
    assert set(a["hip"].tolist()) == {80763} and a["t"].size == 2
    assert a["kind"].tolist() == [occ.INGRESS, occ.EGRESS]

    # astropy, independently: its own DE421 Moon (light time included) seen from the site,
    # and the star's apparent place (space motion, light deflection, aberration), both in the
    # site's GCRS; the event is where their separation equals the Moon's angular radius.
    import skyfield_data

    de421 = os.path.join(os.path.dirname(skyfield_data.__file__), "data", "de421.bsp")
    loc = EarthLocation.from_geodetic(SITE[1] * u.deg, SITE[0] * u.deg, SITE[2] * u.m)
    row = int(np.flatnonzero(np.asarray(cat.hip) == 80763)[0])
    star = SkyCoord(
        ra=float(cat.ra[row]) * u.rad, dec=float(cat.dec[row]) * u.rad,
        distance=(1000.0 / float(cat.parallax[row])) * u.pc,
        pm_ra_cosdec=float(cat.pm_ra[row]) * u.mas / u.yr,
        pm_dec=float(cat.pm_dec[row]) * u.mas / u.yr,
        radial_velocity=0.0 * u.km / u.s,
        obstime=Time(1991.25, format="jyear", scale="tt"), frame="icrs",
    )  # fmt: skip
    table, _ = eop_table(60000.0, 62000.0)  # the same UT1/polar-motion extrapolation as eo

    def f(t):
        tt = Time(2451545.0, t / 86400.0, format="jd", scale="tdb")
        moon = get_body("moon", tt, loc)
        pos, vel = loc.get_gcrs_posvel(tt)
        frame = GCRS(obstime=tt, obsgeoloc=pos, obsgeovel=vel)
        s = star.apply_space_motion(new_obstime=tt).transform_to(frame)
        m = moon.transform_to(frame)
        return (s.separation(m).to_value(u.rad)
                - math.asin(R_MOON / m.distance.to_value(u.km)))  # fmt: skip

    with warnings.catch_warnings(), solar_system_ephemeris.set(de421), \
            iers.conf.set_temp("auto_download", False), \
            iers.earth_orientation_table.set(table):  # fmt: skip
        warnings.simplefilter("ignore")
        ref = [brentq(f, t - 20.0, t + 20.0, xtol=1e-4) for t in a["t"]]
        t_in = Time(2451545.0, a["t"][0] / 86400.0, format="jd", scale="tdb")
        alt = get_body("moon", t_in, loc).transform_to(AltAz(obstime=t_in, location=loc)).alt.deg
    diff = np.asarray(a["t"]) - np.asarray(ref)
    for k, t, dd in zip(a["kind"], a["t"], diff):
        print(f"  {'ingress' if k == occ.INGRESS else 'egress '} {utc_iso(t, 3)} UTC: "
              f"ours - astropy = {dd * 1e3:+.1f} ms")
    print(f"  Moon altitude at ingress: {alt:.1f} deg")
    # The differences (about +0.14 s at ingress, -0.11 s at egress: a chord shorter by 0.25 s)
    # are of the size of the aberrational change of the Moon's angular radius (beta ~ 1e-4 of
    # 15', i.e. ~0.1"): astropy compares the aberrated apparent separation with the geometric
    # asin(R/D); the barycentric cylinder condition used by lumiojax needs no aberration. Also
    # the Sun's light deflection, which astropy applies to the star only (~10 ms).
    assert np.all(np.abs(diff) < 0.3)
