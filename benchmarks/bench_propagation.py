"""Benchmark: a 15-day EML2 arc and its Jacobian, lumiojax (diffrax Dopri8 + jacfwd) vs scipy
and heyoka.

Run:  python benchmarks/bench_propagation.py [--quick] [--repeats 7] [--degree 20]
      [--heyoka-noncompact]

`--quick` runs Part 1 only (about a minute) and scales scipy's STM time from one integration.
heyoka is timed in compact mode (compiles in seconds); `--heyoka-noncompact` adds its
non-compact mode, which runs faster (2.8 ms instead of 4.4 ms for the 6x6 STM on the 2-core host,
2026-12-15) and compiles slower (113 s with the GM columns); the faster mode is the one compared.

Arc: 15 days from 2028-01-01 00:00 UTC (as TDB s), starting near EML2 on the Earth–Moon line,
y0 = k·(geocentric Moon state), k = 1 + 61350 km / |r_moon|.

**Part 1, the same point-mass model on every side** (Earth central, Moon and Sun third bodies with
their indirect terms, DE421 GMs): final state and the 6×6 state transition matrix (STM).

- lumiojax: `state_transition` (Dopri8, PID rtol = atol = 1e-12): the variational equations,
  the vector field's Jacobian by `jax.jacfwd` integrated with the state, Moon and Sun from
  `Ephemeris` (DE421 Chebyshev in JAX); also `jax.jacfwd` through `propagate` (diffrax forward
  mode), which gives the same STM (printed) at a higher cost.
- scipy: `solve_ivp(method="DOP853", rtol=1e-12, atol=1e-12)` with a numpy right-hand side that
  calls jplephem for the Moon and Sun, and a central-difference STM (12 extra integrations).
- heyoka (when importable; PyPI `heyoka`, Taylor method, tol = 1e-12) with its variational
  equations. heyoka cannot call jplephem, so the fair equivalent used here integrates the
  Moon and the Sun too, as a geocentric Earth–Moon–Sun 3-body problem started from the DE421
  states at t0 (the same force terms on the spacecraft; the bodies' orbits come from the
  integration instead of a table, and heyoka also carries their variational equations, which
  are identically zero). Its final state therefore differs from the DE421 model by the bodies'
  drift, which is printed.

**Part 2, the full force model** (`Dynamics.lumio`: Earth and Moon fields to degree/order 20,
Sun and planets, 1PN, SRP with shadows, 45 stochastic 8-h batches): states at four epochs and the
full Jacobian (y0 6 + srp_scale 1 + stochastic 135 + the 10 GMs = 152 columns) with
`lumiojax.propagation.state_jacobian` (variational equations), compiled once and then timed. No
other tool here has
this model, so it is set against the point-mass model of Part 1 with the GM columns: lumiojax
(6 + 3 columns), heyoka variational equations (6 + 3 columns) and scipy central differences, whose
cost is 1 + 2·P integrations for P columns, measured per integration and scaled to P = 152.

All times are after compilation (compile time printed separately), with `jax.block_until_ready`,
best of the repeats. The host's load average is printed because the machine may be shared.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

os.environ.setdefault("ASTROPY_IERS_AUTO_DOWNLOAD", "0")

import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jplephem.spk import SPK
from scipy.integrate import solve_ivp

import lumiojax  # noqa: F401  (turns on float64 before any array is made)
from lumiojax import constants
from lumiojax.dynamics import Dynamics
from lumiojax.ephemeris import Ephemeris, default_kernel_path
from lumiojax.propagation import SolverOptions, propagate, state_jacobian, state_transition
from lumiojax.time import tdb

DAY = 86400.0
RTOL = ATOL = 1e-12
#: The issue's reference figure for heyoka (Earth+Moon+Sun point masses, 15 days, 6×6 STM) [s].
HEYOKA_REFERENCE_S = 5.9e-3
GM_E, GM_M, GM_S = (constants.GM[b] for b in ("earth", "moon", "sun"))


def load() -> str:
    """The 1-, 5- and 15-minute load averages, as text."""
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def best_of(fn, repeats: int) -> float:
    """Best wall time [s] of `fn()` over `repeats` calls."""
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


# -- scipy + jplephem, the point-mass model --------------------------------------------------------


class ScipyPointMass:
    """Earth-centred spacecraft under Earth, Moon and Sun point masses; jplephem for the bodies."""

    def __init__(self, kernel: SPK):
        self.seg = {p: kernel[p] for p in ((3, 301), (3, 399), (0, 10), (0, 3))}

    def rhs(self, t, y, gm_e, gm_m, gm_s):
        # Two-part JD (J2000 + t/day) keeps the epoch to float64 rounding of t/day.
        d = t / DAY
        s = self.seg
        earth = s[3, 399].compute(2451545.0, d)
        rm = s[3, 301].compute(2451545.0, d) - earth
        rs = s[0, 10].compute(2451545.0, d) - s[0, 3].compute(2451545.0, d) - earth
        r = y[:3]
        a = -gm_e * r / np.dot(r, r) ** 1.5
        for rb, gm in ((rm, gm_m), (rs, gm_s)):
            db = rb - r
            a += gm * (db / np.dot(db, db) ** 1.5 - rb / np.dot(rb, rb) ** 1.5)
        return np.concatenate([y[3:], a])

    def final_state(self, y0, t0, t1, gms=(GM_E, GM_M, GM_S)):
        sol = solve_ivp(
            self.rhs, (t0, t1), y0, method="DOP853", rtol=RTOL, atol=ATOL, args=tuple(gms)
        )
        return sol.y[:, -1], sol.nfev

    def jacobian(self, y0, t0, t1, with_gm: bool):
        """Final state and its central-difference Jacobian in y0 (and the 3 GMs)."""
        x0 = np.concatenate([y0, [GM_E, GM_M, GM_S]]) if with_gm else np.asarray(y0)
        # Steps balance truncation (∝ h²) against integration noise (∝ rtol·|x|/h).
        h = np.concatenate([np.full(3, 1e-2), np.full(3, 1e-8), 1e-6 * x0[6:]])[: x0.size]

        def f(x):
            gms = x[6:] if with_gm else (GM_E, GM_M, GM_S)
            return self.final_state(x[:6], t0, t1, gms)[0]

        yf = f(x0)
        cols = []
        for k in range(x0.size):
            e = np.zeros(x0.size)
            e[k] = h[k]
            cols.append((f(x0 + e) - f(x0 - e)) / (2 * h[k]))
        return yf, np.stack(cols, axis=1)


# -- heyoka: Earth–Moon–Sun 3-body + spacecraft, variational equations ----------------------------


def heyoka_ems(hy):
    """Geocentric EMS 3-body problem plus a massless spacecraft, as heyoka (var, rhs) pairs, and
    the spacecraft's, Moon's and Sun's state variables. The spacecraft's accelerations use the
    parameters par[0..2] = GM of Earth, Moon, Sun (their derivatives are the GM columns); the
    bodies' own motion uses the nominal numbers, as a fixed ephemeris would."""
    names = ["x", "y", "z", "vx", "vy", "vz"]
    sc = hy.make_vars(*names)
    moon = hy.make_vars(*[f"m_{n}" for n in names])
    sun = hy.make_vars(*[f"s_{n}" for n in names])

    def cube(v):
        return (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) ** -1.5

    def third(r, rb, gm):
        d = [rb[i] - r[i] for i in range(3)]
        kd, kb = cube(d), cube(rb)
        return [gm * (d[i] * kd - rb[i] * kb) for i in range(3)]

    ge, gmn, gs = (hy.par[i] for i in range(3))
    r, rm, rs = sc[:3], moon[:3], sun[:3]
    km, ks = cube(rm), cube(rs)
    a_sc = [
        -ge * r[i] * cube(r) + tm + ts
        for i, tm, ts in zip(range(3), third(r, rm, gmn), third(r, rs, gs))
    ]
    a_m = [-(GM_E + GM_M) * rm[i] * km + t for i, t in zip(range(3), third(rm, rs, GM_S))]
    a_s = [-(GM_E + GM_S) * rs[i] * ks + t for i, t in zip(range(3), third(rs, rm, GM_M))]
    sys = []
    for v, a in ((sc, a_sc), (moon, a_m), (sun, a_s)):
        sys += [(v[i], v[i + 3]) for i in range(3)] + [(v[i + 3], a[i]) for i in range(3)]
    return sys, (sc, moon, sun)


def heyoka_system(hy, with_gm: bool):
    """`heyoka_ems` with its variational equations in the spacecraft's state (and the GMs)."""
    sys, (sc, _, _) = heyoka_ems(hy)
    args = list(sc) + ([hy.par[0], hy.par[1], hy.par[2]] if with_gm else [])
    return hy.var_ode_sys(sys, args, order=1)


class Heyoka:
    """A compiled heyoka integrator of `heyoka_system`, restartable from the same initial state."""

    def __init__(self, hy, y0, moon0, sun0, with_gm: bool, compact_mode: bool):
        t = time.perf_counter()
        self.ta = hy.taylor_adaptive(
            heyoka_system(hy, with_gm),
            np.concatenate([y0, moon0, sun0]),
            tol=RTOL,
            pars=[GM_E, GM_M, GM_S],
            compact_mode=compact_mode,
        )
        self.compile_s = time.perf_counter() - t
        self.ic = np.array(self.ta.state)  # original state + identity variational block
        self.ncols = 6 + 3 * with_gm

    def run(self, duration: float):
        self.ta.time = 0.0
        self.ta.state[:] = self.ic
        out = self.ta.propagate_until(duration)
        if out[0].name != "time_limit":
            raise RuntimeError(f"heyoka stopped early: {out[0]}")
        st = self.ta.state
        # Row i (one per original state component, in system order: the spacecraft first) holds
        # d(state_i)/d(args), so the spacecraft's block is the first 6 rows.
        return st[:6].copy(), st[18 : 18 + 6 * self.ncols].reshape(6, self.ncols).copy()


# -- lumiojax -------------------------------------------------------------------------------------


def lumiojax_jacobian(dyn: Dynamics, y0, t0, t1, ts, params, wrt, **kwargs):
    """`state_jacobian` as a callable, and its compile time [s] (first call minus a second).

    `state_jacobian` compiles once per shapes (a module-level `eqx.filter_jit`), so the first
    call holds the compilation and later calls reuse it.
    """

    def fn():
        return jax.block_until_ready(state_jacobian(dyn, y0, t0, t1, ts, params, wrt=wrt, **kwargs))

    t = time.perf_counter()
    fn()
    first = time.perf_counter() - t
    t = time.perf_counter()
    out = fn()
    return fn, first - (time.perf_counter() - t), out


def compiled(fn, *args):
    """(compiled executable, compile time [s])."""
    t = time.perf_counter()
    c = (jax.jit(fn).lower(*args).compile() if not hasattr(fn, "lower")
         else fn.lower(*args).compile())
    return c, time.perf_counter() - t


def row(name, t, note=""):
    print(f"  {name:<52}{1e3 * t:>12.2f}  {note}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="Part 1 only, fewer repeats, scipy's STM time scaled from one integration")
    ap.add_argument("--degree", type=int, default=20, help="Part 2: degree/order of both fields")
    ap.add_argument("--max-steps", type=int, default=None,
                    help="Part 2: max_steps of the solves (the dense propagation row keeps a "
                    "buffer of that many steps); default: propagate's own")
    ap.add_argument("--heyoka-noncompact", action="store_true",
                    help="also time heyoka with compact_mode=False (faster run, slower compile: "
                    "~2 min with the GM columns)")
    ap.add_argument("--repeats", type=int, default=None, help="timed repeats (best is reported)")
    args = ap.parse_args()
    rep = args.repeats or 10

    print(f"jax {jax.__version__}, devices: {jax.devices()}, "
          f"{platform.processor() or platform.machine()},"
          f" {os.cpu_count()} CPUs; {load()}")
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r} (lumiojax raises XLA:CPU's "
          "small-while-loop threshold at import unless told not to: lumiojax._xla_flags)")
    try:
        import heyoka as hy

        print(f"heyoka {hy.__version__}")
    except ImportError:
        hy = None
        print(f"heyoka not installed: its reference figure {1e3 * HEYOKA_REFERENCE_S:.1f} ms "
              "from the issue text is used instead")

    t0 = float(tdb("2028-01-01T00:00:00"))
    t1 = t0 + 15 * DAY
    eph = Ephemeris.default()
    moon0 = np.asarray(eph.state("moon", t0, "earth"))
    sun0 = np.asarray(eph.state("sun", t0, "earth"))
    y0 = (1.0 + 61350.0 / np.linalg.norm(moon0[:3])) * moon0
    y0j = jnp.asarray(y0)
    kernel = SPK.open(default_kernel_path())
    sp = ScipyPointMass(kernel)

    # == Part 1 ===================================================================================
    print("\nPart 1: Earth+Moon+Sun point masses, 15 days near EML2, final state + 6x6 STM "
          f"(rtol = atol = {RTOL:g})")
    pm = Dynamics(eph, third_bodies=("moon", "sun"), relativity=False)
    p_pm = pm.default_params()

    def final(y):
        return propagate(pm, y, t0, t1, p_pm).solution.ys[-1]

    prop_c, prop_compile = compiled(final, y0j)
    jfwd_c, jfwd_compile = compiled(lambda y: (final(y), jax.jacfwd(final)(y)), y0j)
    # The library's STM: variational equations (lumiojax.propagation.state_transition).
    stm_c, stm_compile = compiled(lambda y: state_transition(pm, y, t0, t1, p_pm), y0j)
    steps = int(jax.jit(lambda y: propagate(pm, y, t0, t1, p_pm).num_steps)(y0j))
    yj, Pj = (np.asarray(a) for a in jax.block_until_ready(stm_c(y0j)))
    t_prop = best_of(lambda: jax.block_until_ready(prop_c(y0j)), rep)
    t_stm = best_of(lambda: jax.block_until_ready(stm_c(y0j)), rep)
    t_jfwd = best_of(lambda: jax.block_until_ready(jfwd_c(y0j)), rep)
    Pf = np.asarray(jfwd_c(y0j)[1])

    ys, nfev = sp.final_state(y0, t0, t1)
    t_sp_one = best_of(lambda: sp.final_state(y0, t0, t1), 2)
    if args.quick:
        t_sp_stm, Ps = 13 * t_sp_one, None
    else:  # one timed run: 13 integrations take about a minute
        t = time.perf_counter()
        _, Ps = sp.jacobian(y0, t0, t1, with_gm=False)
        t_sp_stm = time.perf_counter() - t

    print(f"  {'method':<52}{'time [ms]':>12}")
    row("lumiojax compile: propagation", prop_compile)
    row("lumiojax compile: propagation + STM, variational", stm_compile)
    row("lumiojax compile: propagation + STM, jacfwd through the solve", jfwd_compile)
    row("lumiojax propagation", t_prop, f"({steps} steps)")
    row("lumiojax state + 6x6 STM, variational (state_transition)", t_stm)
    row("lumiojax state + 6x6 STM, jax.jacfwd through the solve", t_jfwd)
    row("scipy DOP853 + jplephem, one integration", t_sp_one, f"({nfev} rhs calls)")
    row("scipy DOP853 + jplephem, state + central-diff STM (13 int.)", t_sp_stm,
        "(one integration x 13)" if args.quick else "(one run)")
    t_hy = HEYOKA_REFERENCE_S
    hy_note = "(reference figure from the issue, not measured here)"
    if hy is not None:
        best_mode = None
        for cm in (True, False) if args.heyoka_noncompact else (True,):
            h = Heyoka(hy, y0, moon0, sun0, with_gm=False, compact_mode=cm)
            yh, Ph = h.run(t1 - t0)
            t_h = best_of(lambda: h.run(t1 - t0), rep)
            row(f"heyoka compile (compact_mode={cm})", h.compile_s)
            row(f"heyoka state + 6x6 STM, variational (compact_mode={cm})", t_h)
            if best_mode is None or t_h < best_mode[0]:
                best_mode = (t_h, yh, Ph, cm)
        t_hy, yh, Ph, cm_best = best_mode
        hy_note = f"(heyoka measured, compact_mode={cm_best})"
    print("  checks:")
    print(f"    |r_lumiojax - r_scipy| at t1 = {1e3 * np.linalg.norm(yj[:3] - ys[:3]):.3g} m")
    print(f"    variational vs jacfwd STM: max |dSTM|/max|STM| = "
          f"{np.abs(Pj - Pf).max() / np.abs(Pf).max():.2e}")
    if Ps is not None:
        print(f"    max |STM_lumiojax - STM_fd| / max|STM| = "
              f"{np.abs(Pj - Ps).max() / np.abs(Pj).max():.2e} (finite-difference error)")
    if hy is not None:
        print(f"    heyoka (integrated Moon/Sun) vs DE421 model: |dr(t1)| = "
              f"{np.linalg.norm(yh[:3] - yj[:3]):.3g} km, max |dSTM|/max|STM| = "
              f"{np.abs(Ph - Pj).max() / np.abs(Pj).max():.2e} (model difference, not error)")
    print("  ratios (time / time, after compile; < 1 means lumiojax is faster):")
    print(f"    lumiojax / scipy   (state + STM): {t_stm / t_sp_stm:.4f}  "
          f"(scipy / lumiojax = {t_sp_stm / t_stm:.0f}x)")
    print(f"    lumiojax / heyoka  (state + STM): {t_stm / t_hy:.2f}  {hy_note}"
          "  (target from the issue: <= 1)")

    if args.quick:
        print("\nPart 2 (full model) skipped with --quick: its Jacobian compiles for minutes."
              f"\n{load()}")
        kernel.close()
        return

    # == Part 2 ===================================================================================
    deg = args.degree
    print(f"\nPart 2: full model (Dynamics.lumio, fields to degree {deg}, SRP, 1PN, planets, "
          "8-h stochastic batches), states at 4 epochs + full Jacobian")
    ts = jnp.asarray(t0 + DAY * np.array([3.75, 7.5, 11.25, 15.0]))
    full = Dynamics.lumio(eph, t0=t0, t1=t1, degree_earth=deg, degree_moon=deg)
    p_full = full.default_params()
    wrt = ["gm", "srp_scale", "stochastic"]
    kw = {} if args.max_steps is None else {"options": SolverOptions(max_steps=args.max_steps)}
    jac_fn, jac_compile, (_, J_full, names_full) = lumiojax_jacobian(
        full, y0, t0, t1, ts, p_full, wrt, **kw)
    ncols = len(names_full)
    steps_full = int(jax.jit(lambda y: propagate(full, y, t0, t1, p_full).num_steps)(y0j))
    # The compiled executable's first call is already a clean run (tens of seconds): best of 2.
    t_full = best_of(jac_fn, 2)
    fprop_c, fprop_compile = compiled(
        lambda y: propagate(full, y, t0, t1, p_full, **kw).states(ts), y0j
    )
    jax.block_until_ready(fprop_c(y0j))
    t_fprop = best_of(lambda: jax.block_until_ready(fprop_c(y0j)), 3)

    # The point-mass model with its GM columns (6 + 3), on every side.
    jac_pm, jac_pm_compile, _ = lumiojax_jacobian(pm, y0, t0, t1, ts[-1:], p_pm, ["gm"], **kw)
    t_pm9 = best_of(jac_pm, rep)
    t_sp9 = t_sp_one * (1 + 2 * 9)
    t_sp_scaled = t_sp_one * (1 + 2 * ncols)

    print(f"  {'method':<52}{'time [ms]':>12}")
    row("lumiojax compile: full-model propagation", fprop_compile)
    row(f"lumiojax compile: full-model states + Jacobian ({ncols} col.)", jac_compile)
    row("lumiojax full model, propagation only", t_fprop, f"({steps_full} steps)")
    row(f"lumiojax full model, states + Jacobian ({ncols} col.)", t_full)
    row("lumiojax point masses, state + Jacobian (9 col.)", t_pm9,
        f"(compile {jac_pm_compile:.1f} s)")
    row("scipy point masses, central diff. 9 col. (19 int.)", t_sp9, "(per-integration time x 19)")
    row(f"scipy point masses, central diff. scaled to {ncols} col.", t_sp_scaled,
        f"(x {1 + 2 * ncols} integrations)")
    t_hy9 = None
    if hy is not None:
        h9 = Heyoka(hy, y0, moon0, sun0, with_gm=True, compact_mode=cm_best)
        h9.run(t1 - t0)
        t_hy9 = best_of(lambda: h9.run(t1 - t0), rep)
        row("heyoka point masses, state + Jacobian (9 col.)", t_hy9,
            f"(compile {h9.compile_s:.1f} s)")
    print("  ratios (time / time, after compile):")
    print(f"    lumiojax full model {ncols} col. / scipy point masses scaled to {ncols} col.: "
          f"{t_full / t_sp_scaled:.3f}")
    print(f"    lumiojax point masses 9 col. / scipy point masses 9 col.: {t_pm9 / t_sp9:.4f}")
    ref9 = t_hy9 if t_hy9 is not None else HEYOKA_REFERENCE_S
    what = "heyoka point masses 9 col." if t_hy9 is not None else "heyoka reference 5.9 ms (6 col.)"
    print(f"    lumiojax point masses 9 col. / {what}: {t_pm9 / ref9:.2f}  "
          "(the full model's code path, all columns, on heyoka's model; target: <= 1)")
    print(f"    lumiojax full model {ncols} col. / {what}: {t_full / ref9:.1f}  "
          "(different models: fields, SRP, 152 columns against point masses; no target)")
    print(f"\n{load()}")
    kernel.close()


if __name__ == "__main__":
    with warnings.catch_warnings():
        # EarthOrientation.build over a window reaching past the IERS table predicts polar motion.
        warnings.simplefilter("ignore")
        main()
