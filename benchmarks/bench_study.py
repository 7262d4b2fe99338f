"""Benchmark: the paper's study end to end, its stages, against one propagation measured here.

Run:  python benchmarks/bench_study.py [--full] [--cycles N ...] [--out DIR] [--cache DIR]

Runs `lumiojax.study.run_study` (the quick setting by default: all 22 cycles planned, three
analysed; ``--full``: all analysed) on the packaged reference and prints the wall time of each
stage — reference (load), plans (propagation, tracking schedule, occultation search, camera
rules, and the rest: each cycle's exact initial state), Jacobians (three jacfwd programs,
compiled in a thread beside the plans), filter (covariance analysis of both scenarios),
consider budget and media variants, localisation, sweeps
(Tables 4 and 5 for four modelling options), the rest (figures, files) — with JAX compilation
inside the first cycle of each stage. The baseline, measured in the same run once everything is
compiled: one propagation of a science cycle in the full force model (20×20 Earth and Moon,
SRP, 1PN, stochastic batches; Dopri8, rtol = atol = 1e-12). Each stage is printed as seconds,
share of the total and in units of that propagation; the Jacobian stage also as first cycle
(with compile) against the later ones (compiled once, shared by all cycles).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import lumiojax  # noqa: F401  (float64)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="analyse all 22 science cycles")
    ap.add_argument("--cycles", type=int, nargs="+", help="analyse these cycles")
    ap.add_argument("--out", default=None, help="study output folder (default: a temp dir)")
    ap.add_argument("--cache", default=None, metavar="DIR",
                    help="JAX's persistent compilation cache in DIR (lumiojax.compilation_cache; "
                    "an empty DIR measures a cold start, a second run a warm one); default off")
    args = ap.parse_args(argv)
    if args.cache is not None:
        from lumiojax import compilation_cache

        folder = Path(args.cache)
        n_before = len(list(folder.glob("*"))) if folder.is_dir() else 0
        compilation_cache.enable(folder)
        print(f"compilation cache {folder}: {n_before} entries before this run")

    from lumiojax.dynamics import Dynamics
    from lumiojax.study import StudyConfig, prepare_study, run_study
    from lumiojax.study.plan import propagate_arc

    out = args.out or tempfile.mkdtemp(prefix="lumiojax_bench_study_")
    tic = time.perf_counter()
    s = run_study(out, full=args.full, cycles=args.cycles, progress=True)
    wall = time.perf_counter() - tic
    t = s["timings_s"]

    # Baseline: one propagation of the longest analysed cycle, compiled (run_study compiled it),
    # on the study's own set-up.
    cfg = StudyConfig()
    setup = prepare_study(cfg)
    ref = setup.reference
    c = max((ref.science_cycle(k) for k in s["cycles_analysed"]), key=lambda c: c.duration_days)
    dyn = Dynamics.lumio(setup.eph, t0=c.start, t1=c.end, earth_orientation=setup.eo,
                         n_batches=setup.n_batches)
    y0 = jnp.asarray(ref.exact_state(c.start, setup.dynamics))
    args_ = (dyn, y0, jnp.asarray(c.start), jnp.asarray(c.end), cfg.solver_options)
    jax.block_until_ready(propagate_arc(*args_))
    reps = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(propagate_arc(*args_).solution.ys)
        reps.append(time.perf_counter() - t0)
    prop = float(np.median(reps))

    pc = t["per_cycle"]
    stages = [
        ("reference (load)", t["reference_s"]),
        ("plans: propagation", t["plan_propagation_s"]),
        ("plans: tracking schedule", t["plan_schedule_s"]),
        ("plans: occultation search", t["plan_events_s"]),
        ("plans: camera rules", t["plan_visibility_s"]),
        ("plans: exact states, the rest", t["plans_s"] - sum(
            t[f"plan_{k}_s"] for k in ("propagation", "schedule", "events", "visibility"))),
        ("Jacobian compile: wait after plans", t.get("jacobian_compile_wait_s", 0.0)),
        ("Jacobians (compiled beside the plans)", float(np.sum(pc["jacobians_s"]))),
        ("filter (covariance, 2 scenarios)", float(np.sum(pc["covariance_s"]))),
        ("consider budget, media variants", float(np.sum(pc["budget_and_media_s"]))),
        ("localisation (stage and maps)", t["localisation_s"]),
        ("sweeps (Tables 4/5 x 4 options)", float(np.sum(pc["sweeps_s"]))),
    ]
    rest = t["total_s"] - sum(v for _, v in stages)
    stages.append(("figures, files, set-up", rest))
    print(f"\nlumiojax study ({s['setting']}, cycles {s['cycles_analysed']}) on {s['device']}: "
          f"{t['total_s']:.1f} s ({wall:.1f} s with imports)")
    print(f"baseline: one {c.duration_days:.1f}-day propagation of cycle {c.number}, full model, "
          f"compiled: {prop * 1e3:.0f} ms")
    print(f"{'stage':36s} {'s':>9s} {'share':>7s} {'propagations':>13s}")
    for name, v in stages:
        print(f"{name:36s} {v:9.1f} {v / t['total_s']:7.1%} {v / prop:13.0f}")
    j = pc["jacobians_s"]
    if len(j) > 1:
        later = float(np.mean(j[1:]))
        print(f"Jacobians: first cycle {j[0]:.1f} s (with compile), later cycles {later:.1f} s "
              f"each = {later / prop:.0f} propagations; compile share "
              f"{(j[0] - later) / sum(j):.0%} of the stage")
    # Issue 18's targets for a cold start (no compilation cache) on an idle 2-core host.
    print(f"time to first result: study {wall:.1f} s with imports (target < 60 s quick, cold); "
          f"first cycle's Jacobians {j[0]:.1f} s (target < 20 s cold); plans + compile wait + "
          f"Jacobians {t['plans_s'] + t.get('jacobian_compile_wait_s', 0.0) + float(np.sum(j)):.1f}"
          " s (the programs compile during the plans)")
    rec = {"device": s["device"], "setting": s["setting"], "cycles": s["cycles_analysed"],
           "total_s": t["total_s"], "baseline_propagation_s": prop,
           "stages_s": dict(stages), "per_cycle": pc}
    if args.cache is not None:
        rec["cache"] = {"dir": str(folder), "entries_before": n_before,
                        "entries_after": len(list(folder.glob("*")))}
        print(f"compilation cache: {n_before} entries before, {rec['cache']['entries_after']} "
              "after")
    Path(out, "bench_study.json").write_text(json.dumps(rec, indent=2))
    print(f"written {Path(out, 'bench_study.json')}")


if __name__ == "__main__":
    main()
