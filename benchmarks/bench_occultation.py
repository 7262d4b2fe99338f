"""Benchmark: the occultation event search, all V < 6 stars, one 15-day EML2 arc (issue 18).

The arc: the corrected halo state of issue 18 (2028-01-01T00:00:00 TDB, geocentric ICRF),
Earth, Moon and Sun point masses. Three searches, in one process, on the same stars:

- **lumiojax** `occultation.find_events` (the full star model: proper motion, parallax, the
  Moon's light time): the first call (compilation included) and the median of `--repeat`
  further calls.
- **heyoka** (when importable; PyPI ``heyoka``): what a user of a Taylor integrator would write,
  one non-terminal event per star, ``|d|² − (û·d)² − ξ² = 0`` with d the Moon's position from
  the spacecraft and û the star's catalogue direction (fixed at J1991.25, no parallax, no light
  time), integrated with the spacecraft, the Moon and the Sun as one Earth-centred system
  (heyoka cannot call jplephem), at its default tolerance, in compact mode; the callback keeps
  the crossings on the Moon's side (û·d > 0). Compilation (once) and the median run are timed.
- **numpy + brentq**: the same geometry and star model as lumiojax in plain numpy (jplephem
  Earth and Moon, the observer sampled from the same Trajectory), every star on a 60-s grid,
  ``scipy.optimize.brentq`` on each bracket. It misses chords shorter than 60 s.

Then the time differences on the common events, and what explains them, each effect alone: the
numpy search is rerun (untimed) with heyoka's star model (fixed directions, no light
time); ours − numpy is the implementation, numpy − numpy(heyoka's model) the star model and
light time, and heyoka − numpy(heyoka's model) heyoka's own integrated Moon and spacecraft.

Run: ``python benchmarks/bench_occultation.py [--repeat 5]``.
"""

from __future__ import annotations

import argparse
import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from bench_propagation import GM_E, GM_M, GM_S, heyoka_ems, load

import lumiojax  # noqa: F401
from lumiojax import occultation as occ
from lumiojax.constants import AU, C_LIGHT, R_MOON
from lumiojax.dynamics import Dynamics
from lumiojax.ephemeris import Ephemeris, default_kernel_path
from lumiojax.lumio import BASELINE
from lumiojax.propagation import propagate
from lumiojax.stars import JULIAN_YEAR, MAS, T_HIPPARCOS, load_catalog
from lumiojax.time import tdb

#: Issue 18's corrected halo state at 2028-01-01T00:00:00 TDB (geocentric ICRF, km, km/s).
Y0 = (3.8391928704431816e05, -2.7889020060989133e05, -4.1112157010285235e04,
      5.2210675789507710e-01, 6.7664827888502499e-01, 3.8703660672349277e-01)  # fmt: skip
GRID_S = 60.0


# -- numpy + brentq ---------------------------------------------------------------------------
class NumpyGeometry:
    """d = r_moon(t − τ) − r_obs(t) and r_obs (barycentric) in numpy, from jplephem."""

    def __init__(self, traj_t, traj_y, light_time: bool = True):
        from jplephem.spk import SPK
        from scipy.interpolate import CubicHermiteSpline

        kern = SPK.open(default_kernel_path())
        self.seg = kern[0, 3], kern[3, 301], kern[3, 399]
        self.spline = CubicHermiteSpline(traj_t, traj_y[:, :3], traj_y[:, 3:], axis=0)
        self.light_time = light_time

    def __call__(self, t):
        t = np.atleast_1d(t)
        day = np.floor(t / 86400.0)
        jd1, jd2 = 2451545.0 + day, (t - day * 86400.0) / 86400.0
        (pe, ve), (pm, vm), (p3, _) = (s.compute_and_differentiate(jd1, jd2) for s in self.seg)
        x_obs = self.spline(t)
        rm, vm = (pm - p3).T, (ve + vm).T / 86400.0  # geocentric Moon; barycentric Moon velocity
        d = rm - x_obs
        if self.light_time:
            tau = np.linalg.norm(d, axis=1) / C_LIGHT
            for _ in range(2):
                tau = np.linalg.norm(rm - tau[:, None] * vm - x_obs, axis=1) / C_LIGHT
            d = rm - tau[:, None] * vm - x_obs
        return d, (pe + p3).T + x_obs


def star_e(cat, j, t, d, r_obs, full_model: bool = True):
    """E [km] of catalogue row j at epochs t (the Hipparcos model, or its fixed J1991.25 û)."""
    ra, dec = float(cat.ra[j]), float(cat.dec[j])
    r0 = np.array([math.cos(dec) * math.cos(ra), math.cos(dec) * math.sin(ra), math.sin(dec)])
    if full_model:
        plx, pmra, pmde = (float(a[j]) for a in (cat.parallax, cat.pm_ra, cat.pm_dec))
        p0 = np.array([-math.sin(ra), math.cos(ra), 0.0])
        q0 = np.array([-math.sin(dec) * math.cos(ra), -math.sin(dec) * math.sin(ra),
                       math.cos(dec)])  # fmt: skip
        tau = (t - T_HIPPARCOS) / JULIAN_YEAR
        x = r0 + (tau[:, None] * MAS) * (pmra * p0 + pmde * q0) - (plx * MAS / AU) * r_obs
        u = x / np.linalg.norm(x, axis=1, keepdims=True)
    else:
        u = np.broadcast_to(r0, d.shape)
    s = np.sum(u * d, axis=1)
    perp = np.linalg.norm(d - s[:, None] * u, axis=1)
    return np.where(s > 0, perp, np.linalg.norm(d, axis=1)) - R_MOON


def numpy_search(geo, cat, t0, t1, step, full_model=True):
    """Stars on a `step` grid, brentq on every bracket: (events (j, t), brackets).

    Written as a user would: the geometry once on the grid, an angular pre-filter of the whole
    catalogue by one matrix product (catalogue directions against the Moon's, a margin of
    0.01 rad for proper motion since J1991.25, < 1e-3 rad for any V < 6 star, and for the
    Moon's motion between grid epochs, 5e-4 rad per minute here), then E of the stars that
    pass, and brentq.
    """
    from scipy.optimize import brentq

    def root(j, a, b):
        f = lambda t: star_e(cat, j, np.array([t]), *geo(np.array([t])), full_model)[0]
        return brentq(f, a, b, xtol=1e-7, rtol=1e-15)

    ts = np.arange(t0, t1, step)
    d, r_obs = geo(ts)
    dist = np.linalg.norm(d, axis=1)
    cos_lim = np.cos(np.arcsin(R_MOON / dist) + 0.01)
    ra, dec = np.asarray(cat.ra), np.asarray(cat.dec)
    u0 = np.stack([np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)], axis=1)
    near = np.flatnonzero(np.any(u0 @ (d / dist[:, None]).T > cos_lim, axis=1))
    events, found = [], []
    for j in near:
        e = star_e(cat, j, ts, d, r_obs, full_model)
        for i in np.flatnonzero((e[:-1] > 0) != (e[1:] > 0)):
            found.append((j, ts[i], ts[i + 1]))
            events.append((j, root(j, ts[i], ts[i + 1])))
    return events, found


# -- heyoka -----------------------------------------------------------------------------------
def heyoka_search(hy, cat, y0, moon0, sun0):
    """A compiled heyoka integrator of `bench_propagation.heyoka_ems` with one event per star;
    returns (run, compile seconds)."""
    sys, (sc, mo, _) = heyoka_ems(hy)
    r, rm = sc[:3], mo[:3]
    ra, dec = np.asarray(cat.ra), np.asarray(cat.dec)
    U = np.stack([np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)], axis=1)
    d = [rm[i] - r[i] for i in range(3)]
    dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
    found: list = []
    events = []
    for j, u in enumerate(U):
        s = u[0] * d[0] + u[1] * d[1] + u[2] * d[2]

        def cb(ta, t, sign, j=j, u=u):
            st = ta.state
            if u @ (st[6:9] - st[0:3]) > 0:  # the Moon's side of the observer
                found.append((j, t))

        events.append(hy.nt_event(dd - s * s - R_MOON * R_MOON, cb))
    tic = time.perf_counter()
    # Compact mode: the default (non-compact) mode compiles each of the 5067 event equations
    # into straight-line code, which did not finish within 5 minutes here.
    ta = hy.taylor_adaptive(sys, np.concatenate([y0, moon0, sun0]), nt_events=events,
                            pars=[GM_E, GM_M, GM_S], compact_mode=True)  # fmt: skip
    compile_s = time.perf_counter() - tic
    ic = np.array(ta.state)

    def run(duration):
        found.clear()
        ta.time = 0.0
        ta.state[:] = ic
        out = ta.propagate_until(duration)
        if out[0].name != "time_limit":
            raise RuntimeError(f"heyoka stopped early: {out[0]}")
        return list(found)

    return run, compile_s


def common(ours_j, ours_t, other):
    """|Δt| [s] of each event of `other` (j, t) against ours of the same star (nearest)."""
    out = []
    for j, t in other:
        same = ours_t[ours_j == j]
        if same.size:
            out.append(float(np.min(np.abs(same - t))))
    return np.array(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; {load()}")
    eph = Ephemeris.default()
    t0 = float(tdb("2028-01-01T00:00:00"))
    t1 = t0 + 15 * 86400.0
    dyn = Dynamics(eph, third_bodies=("moon", "sun"), relativity=False)
    traj = propagate(dyn, jnp.asarray(Y0), t0, t1)
    jax.block_until_ready(traj.state(t0))
    cat = load_catalog(BASELINE.vmax)
    print(f"{len(cat)} stars V < {BASELINE.vmax}; 15-day EML2 arc from 2028-01-01 (issue 18's "
          "halo state), Earth + Moon + Sun point masses\n")

    tic = time.perf_counter()
    ev = occ.find_events(traj, cat, eph, t0, t1)
    jax.block_until_ready(ev.t)
    first = time.perf_counter() - tic
    runs = []
    for _ in range(args.repeat):
        tic = time.perf_counter()
        ev = occ.find_events(traj, cat, eph, t0, t1)
        jax.block_until_ready(ev.t)
        runs.append(time.perf_counter() - tic)
    ours = float(np.median(runs))
    a = ev.to_numpy()
    rows = [("lumiojax find_events", ours, first, ev.n_events)]
    print(f"lumiojax: {ev.n_events} events ({int(ev.count)} sign changes), {ev.candidates} "
          f"candidate intervals, fine step >= {ev.step:.3g} s; first call {first:.2f} s, "
          f"run {1e3 * ours:.1f} ms (median of {args.repeat}: "
          f"{', '.join(f'{1e3 * r:.1f}' for r in runs)} ms)")

    try:
        import heyoka as hy
    except ImportError:
        hy = None
        print("heyoka not installed (pip install heyoka): its column is left out")
    hy_events = None
    if hy is not None:
        moon0 = np.asarray(eph.state("moon", t0, "earth"))
        sun0 = np.asarray(eph.state("sun", t0, "earth"))
        run, hy_compile = heyoka_search(hy, cat, np.asarray(Y0), moon0, sun0)
        hy_runs = []
        for _ in range(args.repeat):
            tic = time.perf_counter()
            hy_events = run(t1 - t0)
            hy_runs.append(time.perf_counter() - tic)
        t_hy = float(np.median(hy_runs))
        rows.append((f"heyoka {hy.__version__} events", t_hy, hy_compile + hy_runs[0],
                     len(hy_events)))  # fmt: skip
        print(f"heyoka {hy.__version__}: {len(hy_events)} events; compile {hy_compile:.2f} s, "
              f"run {1e3 * t_hy:.1f} ms (median of {args.repeat})")

    traj_t = np.arange(t0, t1 + 1.0, 10.0)
    traj_t[-1] = min(traj_t[-1], t1)
    traj_y = np.asarray(eqx.filter_jit(lambda tr, x: jax.vmap(tr.state)(x))(traj, traj_t))
    geo = NumpyGeometry(traj_t, traj_y)
    tic = time.perf_counter()
    np_events, np_brackets = numpy_search(geo, cat, t0, t1, GRID_S)
    t_np = time.perf_counter() - tic
    rows.append((f"numpy + brentq, {GRID_S:.0f}-s grid", t_np, t_np, len(np_events)))
    print(f"numpy + brentq ({GRID_S:.0f}-s grid): {len(np_events)} events, {t_np:.2f} s")

    print("\n| search | run | first call | events | run / lumiojax |\n|---|---|---|---|---|")
    for name, t, f, n in rows:
        print(f"| {name} | {1e3 * t:.1f} ms | {f:.2f} s | {n} | {t / ours:.2f} |")
    if hy is not None:
        print(f"\nlumiojax / heyoka (run): {ours / t_hy:.2f} (target <= 1)")

    # What the differences are made of, each effect alone.
    oj, ot = a["star"], a["t"]
    d_np = common(oj, ot, np_events)
    print(f"\nnumpy (same model) vs lumiojax: {d_np.size} common events, max |dt| = "
          f"{1e3 * d_np.max():.4f} ms; lumiojax events the 60-s grid missed: "
          f"{ev.n_events - len(np_events)}")
    if hy_events is not None:
        geo_h = NumpyGeometry(traj_t, traj_y, light_time=False)
        np_h, _ = numpy_search(geo_h, cat, t0, t1, GRID_S, full_model=False)
        np_lt, _ = numpy_search(geo_h, cat, t0, t1, GRID_S, full_model=True)
        nj, nt = np.array([j for j, _ in np_events]), np.array([t for _, t in np_events])
        d_model = common(nj, nt, np_h)
        d_lt = common(nj, nt, np_lt)
        lj, lt = np.array([j for j, _ in np_lt]), np.array([t for _, t in np_lt])
        d_star = common(lj, lt, np_h)
        hy_abs = [(j, t + t0) for j, t in hy_events]
        d_dyn = common(np.array([j for j, _ in np_h]), np.array([t for _, t in np_h]), hy_abs)
        d_hy = common(oj, ot, hy_abs)
        print(f"heyoka vs lumiojax: {d_hy.size} common events, max |dt| = {d_hy.max():.3f} s, "
              f"median {np.median(d_hy):.3f} s")
        print(f"  star model + light time alone (numpy, full model vs fixed J1991.25 directions "
              f"without light time): max {d_model.max():.3f} s, median {np.median(d_model):.3f} s")
        print(f"    of which the light time alone (numpy, with and without): max "
              f"{d_lt.max():.3f} s, median {np.median(d_lt):.3f} s; the star model alone "
              f"(proper motion and parallax, both without light time): max {d_star.max():.3f} s, "
              f"median {np.median(d_star):.3f} s")
        print(f"  heyoka's integrated Moon and spacecraft alone (heyoka vs numpy with heyoka's "
              f"star model): max {d_dyn.max():.3f} s, median {np.median(d_dyn):.3f} s")


if __name__ == "__main__":
    main()
