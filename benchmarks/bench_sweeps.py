"""Benchmark: 1000 noise / shape-sigma configurations on stored Jacobians vs the base run.

Run:  python benchmarks/bench_sweeps.py [--cycle 14] [--configs 1000] [--qr-configs 50]
                                        [--repeats 2] [--methods LIST] [--out FILE.json]

Base run (what one science cycle costs before any sweep), exactly as `study.run_study` does it
for that cycle on the study's set-up (`prepare_study`: the packaged reference, ephemeris, Earth
orientation, catalogue; timed apart, not in the base run): the cycle's exact start state,
`plan_arc` (propagation, tracking schedule, occultation search, camera rules; stochastic batches
padded to the longest cycle's count) and `arc_jacobians` (one `jax.jacfwd` program; rows padded
with `ArcPadding.for_plans`). Timed (a) as the first call in the process, compilation included,
and (b) warm: the best of `--repeats` further calls with the same shapes.

Sweep: `--configs` configurations, log-uniform timing noise in [0.01, 100] s and Moon-shape
sigma in [1e-4, 1] km, through `study.sweep_arc` (arc-averaged consider σ_R/T/N of the
radiometric + occultations scenario, default per-event limb model): the default whitened path
(``method="whitened"``) on the full 10-min grid (``grid_stride=1``) and hourly
(``grid_stride=6``), the square-root information update (``method="sqrt"``) and the
normal-equation path (``method="gram"``) on the full grid, and the QR path
(``method="qr"``, `batch_covariance` per configuration) on the first `--qr-configs` of them,
scaled linearly to `--configs` (`--methods` picks a subset, e.g. ``whitened,qr`` on an
accelerator whose time is short). Each is timed after compilation (its first call, minus the best
later one, is reported as compile time), best of `--repeats`; the construction of the
`ArcSensitivity` (the stored radiometric information, the RTN rows of Φ) is inside each
`sweep_arc` call and is also timed alone. Prints the ratios sweep/base (warm and fresh) against
the 1 % target, the largest relative differences stride 6 vs 1 and whitened / sqrt / gram vs QR,
the condition
number of the scaled information matrix, the device and the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import time

# One BLAS thread: the LAPACK behind numpy and jaxlib's CPU linear algebra (OpenBLAS) otherwise
# spins threads against XLA's own pool; on the 2-core host a 340 x 147 QR took 0.7 s instead
# of 2 ms. Set before numpy loads; an explicit setting in the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import jax
import jax.numpy as jnp
import numpy as np

import lumiojax  # noqa: F401  (float64)


def _reference():
    """`reference_trajectory()` as run_study calls it, without a silent regeneration: when no
    stored product matches `DEFAULT_CONFIG` (it would re-run the shooting, minutes), load the
    packaged file and say so."""
    from lumiojax.trajectory import reference as R

    def refuse(*a, **k):
        raise LookupError

    orig, R.generate_reference = R.generate_reference, refuse
    try:
        return R.reference_trajectory(progress=False), "reference_trajectory()"
    except LookupError:
        return (R.ReferenceTrajectory.load(R.PACKAGED_REFERENCE),
                "packaged file loaded directly (its stored configuration differs from "
                "DEFAULT_CONFIG, so reference_trajectory() would regenerate it)")
    finally:
        R.generate_reference = orig


#: The sweeps timed: key -> (label, `ArcSensitivity` options).
SWEEPS = {
    "whitened": ("whitened, stride 1", dict(grid_stride=1)),
    "whitened6": ("whitened, stride 6", dict(grid_stride=6)),
    "sqrt": ("sqrt, stride 1", dict(method="sqrt")),
    "gram": ("gram, stride 1", dict(method="gram")),
    "qr": ("qr, stride 1", dict(method="qr")),
}


def base_run(number, setup, config):
    """One cycle's plan and Jacobians, as `run_study(cycles=[number])` makes them (on the
    study's own set-up, `prepare_study`)."""
    from lumiojax.study import ArcPadding, arc_jacobians, plan_cycles

    plan = plan_cycles(setup, [number])[number]
    padding = ArcPadding.for_plans([plan], config)
    J = arc_jacobians(plan, eph=setup.eph, eo=setup.eo, catalog=setup.catalog, config=config,
                      padding=padding)
    return plan, J


def timed(f, repeats):
    """(first call [s], best of `repeats` later calls [s], last result)."""
    t = time.perf_counter()
    out = f()
    first = time.perf_counter() - t
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return first, best, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycle", type=int, default=14, help="science cycle (default 14)")
    ap.add_argument("--configs", type=int, default=1000)
    ap.add_argument("--qr-configs", type=int, default=50,
                    help="configurations timed on the QR path (scaled to --configs)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--methods", default=",".join(SWEEPS),
                    help=f"comma-separated subset of {','.join(SWEEPS)} (default: all)")
    ap.add_argument("--out", default=None, help="also write the numbers to this JSON file")
    a = ap.parse_args(argv)
    if a.configs < 1 or not 1 <= a.qr_configs <= a.configs or a.repeats < 1:
        ap.error("need --configs >= 1, 1 <= --qr-configs <= --configs, --repeats >= 1")
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    if not methods or any(m not in SWEEPS for m in methods):
        ap.error(f"--methods: give a comma-separated subset of {','.join(SWEEPS)}")

    from lumiojax.study import (
        OCCULTATION,
        StudyConfig,
        arc_noise,
        arc_parameters,
        arc_sensitivity,
        prepare_study,
        sweep_arc,
    )

    load = [os.getloadavg()]
    config = StudyConfig()
    ref, how = _reference()
    t = time.perf_counter()
    setup = prepare_study(config, reference=ref)
    t_setup = time.perf_counter() - t

    # -- base run ------------------------------------------------------------------------------
    base_first, base_warm, (plan, J) = timed(lambda: base_run(a.cycle, setup, config), a.repeats)
    n_occ = int(np.sum((J.kind == OCCULTATION) & J.mask))
    print(f"device {jax.devices()[0]}; cycle {a.cycle}: {(plan.t1 - plan.t0) / 86400:.2f} d, "
          f"{n_occ} occultations, H {J.H.shape[0]} x {J.H.shape[1]}, Phi {J.phi.shape}")
    print(f"reference: {how}; OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    print(f"set-up (prepare_study: ephemeris, Earth orientation, catalogue; not in the base run) "
          f"{t_setup:.1f} s")
    print(f"base run (plan + Jacobians): first call {base_first:.1f} s (with "
          f"compile), warm {base_warm:.2f} s (best of {a.repeats})")

    # -- sweeps ----------------------------------------------------------------------------------
    rng = np.random.default_rng(0)
    sig_t = 10 ** rng.uniform(-2, 2, a.configs)  # [s]
    sig_s = 10 ** rng.uniform(-4, 0, a.configs)  # [km]
    q = slice(0, a.qr_configs)
    runs = {}
    for key in methods:
        label, kw = SWEEPS[key]
        sl = q if key == "qr" else slice(None)
        first, best, out = timed(lambda: sweep_arc(J, sig_t[sl], sig_s[sl],
                                                   parameters=arc_parameters(J, config),
                                                   sigma_obs=arc_noise(J, config), **kw),
                                 a.repeats)
        n = out.shape[0]
        build, _, model = timed(lambda: arc_sensitivity(J, config, **kw), 0)
        scale = a.configs / n
        runs[label] = dict(configs=n, first_s=first, best_s=best, compile_s=first - best,
                           build_s=build, scaled_s=best * scale, out=out,
                           grid=int(model.ts.size), finite=bool(np.all(np.isfinite(out))))
    ok = all(r["finite"] for r in runs.values())
    outs = {key: runs[SWEEPS[key][0]]["out"] for key in methods}

    def rel(x, y, sl=slice(None)):
        # Largest relative difference of two sweeps (None when one of them was not run).
        return None if x not in outs or y not in outs else float(
            np.max(np.abs(outs[x][sl] / outs[y][sl] - 1)))

    d_stride = rel("whitened6", "whitened")
    d_qr, d_sqrt, d_gram = (rel(k, "qr", q) for k in ("whitened", "sqrt", "gram"))
    model = arc_sensitivity(J, config)
    cond = {}
    for x in ((config.occultation_sigma_s, config.shape_sigma_km), (0.01, 1e-4)):
        N = model.scaled_information(*x)
        d = 1.0 / jnp.sqrt(jnp.diagonal(N))  # Cholesky's accuracy: the equilibrated one
        cond[f"{x[0]:g} s, {x[1] * 1e3:g} m"] = {
            "N": float(jnp.linalg.cond(N)),
            "equilibrated": float(jnp.linalg.cond(N * d[:, None] * d[None, :]))}
    load.append(os.getloadavg())

    print(f"\n{'sweep':<16}{'configs':>8}{'grid':>6}{'compile s':>11}{'build s':>9}"
          f"{'run s':>9}{'per 1000 s':>12}{'/ warm':>10}{'/ fresh':>10}")
    for label, r in runs.items():
        per = r["scaled_s"] * 1000 / a.configs
        print(f"{label:<16}{r['configs']:>8}{r['grid']:>6}{r['compile_s']:>11.1f}"
              f"{r['build_s']:>9.3f}{r['best_s']:>9.3f}{per:>12.3f}"
              f"{100 * r['scaled_s'] / base_warm:>9.2f}%{100 * r['scaled_s'] / base_first:>9.2f}%")
    print(f"(QR path timed on {a.qr_configs} configurations, scaled linearly to {a.configs}; "
          "'run s' includes building the ArcSensitivity, shown alone under 'build s')")
    print(f"target: {a.configs} configurations < 1 % of the base run")
    fmt = lambda x: "not run" if x is None else f"{x:.2e}"  # noqa: E731
    print(f"max |stride 6 / stride 1 - 1| over {a.configs} configurations: {fmt(d_stride)}")
    print(f"max |whitened / qr - 1| over {a.qr_configs} configurations: {fmt(d_qr)}; "
          f"max |sqrt / qr - 1|: {fmt(d_sqrt)}; max |gram / qr - 1|: {fmt(d_gram)}")
    for k, v in cond.items():
        print(f"cond(scaled information N_ss) at {k}: {v['N']:.3e}; diagonally equilibrated "
              f"{v['equilibrated']:.3e}")
    first_out = next(iter(outs.values()))
    print(f"all finite: {ok}; example (1st configuration: {sig_t[0]:.3g} s, {sig_s[0] * 1e3:.3g} "
          f"m, {methods[0]}) sigma R/T/N = {np.round(first_out[0] * 1e3, 3)} m")
    print(f"load average (1, 5, 15 min) at start {load[0]}, at end "
          f"{tuple(round(x, 2) for x in load[1])}"
          f" on {os.cpu_count()} CPUs")

    if a.out:
        res = dict(device=str(jax.devices()[0]), cycle=a.cycle, occultations=n_occ,
                   H_shape=list(J.H.shape), reference=how, setup_s=t_setup,
                   base_first_s=base_first, base_warm_s=base_warm, configs=a.configs,
                   qr_configs=a.qr_configs, max_rel_diff_stride6=d_stride,
                   max_rel_diff_whitened_qr=d_qr, max_rel_diff_sqrt_qr=d_sqrt,
                   max_rel_diff_gram_qr=d_gram,
                   condition_number=cond, loadavg=load,
                   sweeps={k: {kk: vv for kk, vv in r.items() if kk != "out"}
                           | {"ratio_warm": r["scaled_s"] / base_warm,
                              "ratio_fresh": r["scaled_s"] / base_first,
                              # the first configurations' sigmas [km], to compare devices
                              "first_sigmas_km": np.asarray(r["out"][:20]).tolist()}
                           for k, r in runs.items()})
        with open(a.out, "w") as f:
            json.dump(res, f, indent=2)
        print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
