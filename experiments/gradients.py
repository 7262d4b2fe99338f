# %% [markdown]
# # Gradients of the arc-averaged position uncertainty
#
# On one science cycle: the derivatives of the arc-averaged consider σ_T and σ_N (radiometric +
# occultations) with respect to
#
# - the log occultation timing noise and the log Moon-shape sigma (`ArcSensitivity` inputs),
# - each tracking pass length (smooth pass windows over candidate rows, `_common.SmoothArc`),
# - the Sun/Earth exclusion angle (smooth relaxation of the hard 17.5° rule),
#
# each by reverse-mode autodiff (`jax.jacrev`) and checked against central finite differences of
# the same function. The hard-rule σ (the study's own pipeline: default camera rules, the
# paper's 3/2/3-h passes) is reported beside the relaxed one.
#
# Run: `python experiments/gradients.py [--out DIR] [--cycle N] [--quick]`.

# %%
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from lumiojax.stations import DEFAULT_PASSES
from lumiojax.study import OCCULTATION, StudyConfig, arc_jacobians, arc_sensitivity
from lumiojax.visibility import VisibilityRules

import _common as C

#: Default cycles to choose the richest in occultations from (spread over the 18 months).
AMONG = (1, 6, 12, 18)
#: Relative agreement required between autodiff and finite differences.
RTOL = 1e-4


def parse(argv=None):
    ap = C.arc_parser("gradients", __doc__, AMONG)
    ap.add_argument("--extend", type=float, default=1.5,
                    help="planned (candidate) pass length / nominal")
    ap.add_argument("--tau", type=float, default=120.0, help="window edge width [s]")
    ap.add_argument("--sharpness", type=float, default=10.0,
                    help="k of the smooth exclusion weight (0.27-0.73 over ±1/k deg)")
    return ap.parse_args(argv)


args = parse(sys.argv[1:] if __name__ == "__main__" else [])
args.out.mkdir(parents=True, exist_ok=True)
timings: dict = {}
config = C.QUICK_CONFIG if args.quick else StudyConfig()
T_ALL = time.perf_counter()

# %% [markdown]
# ## Plan with candidate rows, Jacobians once
# Passes planned `--extend` × nominal; the Sun/Earth rule off at planning, so events it would
# remove have rows (their weight comes from the smooth rule below).

# %%
setup = C.load_setup(config)
relaxed_rules = VisibilityRules(vmax=config.vmax, use_sun_earth=False)
planned = C.extend_passes(DEFAULT_PASSES, factor=args.extend)
with C.Timer(timings, "plan_s"):
    cycle, plan, counts = C.choose_arc(setup, args, config=config, rules=relaxed_rules,
                                       passes=planned)
print(f"arc: {'synthetic 3-day' if cycle is None else f'science cycle {cycle}'}; events "
      f"(Sun/Earth rule off) per candidate cycle: {counts}")
print(plan.schedule.table())
with C.Timer(timings, "jacobians_s"):
    J = arc_jacobians(plan, eph=setup.eph, eo=setup.eo, catalog=setup.catalog, config=config)
windows = C.PassWindows.build(plan, J, DEFAULT_PASSES)
angles = plan.events  # the camera rules' Sun/Earth angles of every event (study.plan_arc)
model = C.SmoothArc(J, config, windows, angles, tau=args.tau, sharpness=args.sharpness)
margin = (np.degrees(np.minimum(angles["sun_angle"], angles["earth_angle"]))
          - C.NOMINAL_EXCLUSION_DEG)
dropped = C.unseen_consider(model.model, J, config)
print(f"H {J.H.shape}; consider columns no row sees (left out): {dropped}")
print(f"{margin.size} events; Sun/Earth margin to 17.5 deg: {np.sum(margin < 0)} excluded by the "
      f"hard rule, {np.sum(np.abs(margin) < 1.0)} within ±1 deg")

# %% [markdown]
# ## Autodiff and central finite differences
# θ = (ln σ_t [s], ln σ_shape [km], L_start, L_middle, L_end [s], ε [deg]), at the paper's values.
# Where no event lies within reach of the smooth exclusion at 17.5° (|margin| < 5/k deg) its
# derivative there is zero to machine precision (as the hard rule's); the exclusion derivative is
# then also checked at the angle where the rule starts to bite: 0.3° above the smallest Sun/Earth
# angle of the arc's events (that event's weight σ(-0.3 k) = 0.05 for k = 10).

# %%
names = ["log_occultation_sigma", "log_shape_sigma"] + [f"pass_length_{p[2]}" for p in
                                                      DEFAULT_PASSES] + ["exclusion_deg"]
x0 = np.array([np.log(config.occultation_sigma_s), np.log(config.shape_sigma_km)]
              + [p[1] for p in DEFAULT_PASSES] + [C.NOMINAL_EXCLUSION_DEG])
# Steps: absolute 1e-4 in the logs; relative 1e-5 of the lengths (0.07-0.1 s) and the angle.
steps = np.array([1e-4, 1e-4] + [1e-5 * p[1] for p in DEFAULT_PASSES]
                 + [1e-5 * C.NOMINAL_EXCLUSION_DEG])
reach = 5.0 / args.sharpness
active = bool(np.any(np.abs(margin) < reach))
eps_bite = float(np.degrees(np.minimum(angles["sun_angle"], angles["earth_angle"]).min()) + 0.3)


def sigma_of(x, m):
    # the model is an argument: its arrays are inputs of the compiled program, not constants
    return m(x[0], x[1], x[2:5], x[5])


f_jit = eqx.filter_jit(sigma_of)
jac_jit = eqx.filter_jit(jax.jacrev(sigma_of))
f = lambda x: np.asarray(f_jit(jnp.asarray(x), model))  # noqa: E731
with C.Timer(timings, "value_s"):
    s0 = f(x0)
with C.Timer(timings, "jacrev_s"):
    jac = np.asarray(jac_jit(jnp.asarray(x0), model))  # (3, 6)
checks = [(i, names[i], x0, jac) for i in range(len(names))]
if not active:
    x_b = x0.copy()
    x_b[5] = eps_bite
    checks.append((5, f"exclusion_deg@{eps_bite:.2f}", x_b, np.asarray(jac_jit(jnp.asarray(x_b),
                                                                                model))))
rows = []
with C.Timer(timings, "finite_differences_s"):
    for i, name, x, jx in checks:
        h = steps[i] if name != names[5] or x[5] == x0[5] else 1e-5 * x[5]
        fd = C.central_difference(f, x, i, h)
        sx = f(x)
        for k, out in ((1, "sigma_T_km"), (2, "sigma_N_km")):
            zero = name == "exclusion_deg" and not active
            rel = abs(jx[k, i] - fd[k]) / abs(fd[k]) if fd[k] != 0 else float("inf")
            rows.append(dict(parameter=name, output=out, autodiff=float(jx[k, i]),
                             finite_difference=float(fd[k]), rel_error=float(rel), step=float(h),
                             at=float(x[i]), elasticity=float(jx[k, i] / sx[k] *
                                                              (1.0 if i < 2 else x[i])),
                             note=(f"zero: no event within {reach:g} deg of the angle "
                                   f"(|autodiff - FD| = {abs(jx[k, i] - fd[k]):.1e})"
                                   if zero else "")))
print(f"{'parameter':<26} {'output':<11} {'autodiff':>14} {'central FD':>14} {'rel err':>9}")
for r in rows:
    print(f"{r['parameter']:<26} {r['output']:<11} {r['autodiff']:14.6e} "
          f"{r['finite_difference']:14.6e} {r['rel_error']:9.1e}  {r['note']}")
worst = max(r["rel_error"] for r in rows if not r["note"])
print(f"worst relative error {worst:.2e} (requirement < {RTOL:g}; rows marked zero excluded)")
C.write_csv(args.out / "gradients.csv", rows, ["parameter", "output", "autodiff",
                                               "finite_difference", "rel_error", "step", "at",
                                               "elasticity", "note"])

# %% [markdown]
# ## σ against the exclusion angle: hard rule (0/1 event weights) and the smooth relaxation

# %%
eps_scan = np.unique(np.concatenate([np.linspace(5.0, max(45.0, eps_bite + 5.0), 41),
                                     [C.NOMINAL_EXCLUSION_DEG, eps_bite]]))
occ = np.flatnonzero((J.kind == OCCULTATION) & J.mask)
min_angle = np.degrees(np.minimum(angles["sun_angle"], angles["earth_angle"]))
w_scan = C.hard_row_weight(windows, x0[2:5])  # hard passes of the nominal lengths
hard_jit = eqx.filter_jit(lambda m, w: m(config.occultation_sigma_s, config.shape_sigma_km, w))
scan = []
for e in eps_scan:
    ws = w_scan.copy()
    ws[occ] = np.where(min_angle >= e, 1.0, 1e-200)
    hard_e = np.asarray(hard_jit(model.model, jnp.asarray(ws)))
    x = x0.copy()
    x[5] = e
    smooth_e = f(x)
    scan.append(dict(exclusion_deg=e, events_kept=int(np.sum(min_angle >= e)),
                     sigma_T_smooth_m=smooth_e[1] * 1e3, sigma_N_smooth_m=smooth_e[2] * 1e3,
                     sigma_T_hard_m=hard_e[1] * 1e3, sigma_N_hard_m=hard_e[2] * 1e3))
C.write_csv(args.out / "exclusion_scan.csv", scan, list(scan[0]))

# %% [markdown]
# ## Hard rule beside the relaxation
# (a) the study's pipeline at the nominal settings (default rules, 3/2/3-h passes): its own
# plan and Jacobian; (b) the same hard choice as 0/1 row weights on the relaxed Jacobian (a check
# of the row mapping: equal to (a) when the passes get the same stations); (c) the smooth σ.

# %%
with C.Timer(timings, "hard_rule_s"):
    plan_h = C.plan(setup, cycle, config=config, passes=DEFAULT_PASSES)
    J_h = arc_jacobians(plan_h, eph=setup.eph, eo=setup.eo, catalog=setup.catalog, config=config)
    s_hard = np.asarray(arc_sensitivity(J_h, config)(config.occultation_sigma_s,
                                                     config.shape_sigma_km))
w_hard = C.hard_row_weight(windows, x0[2:5])
w_hard[occ] = np.where(margin >= 0, 1.0, 1e-200)
s_hard_w = np.asarray(hard_jit(model.model, jnp.asarray(w_hard)))
same_stations = [r.station for r in plan_h.schedule.passes] == list(windows.stations)
print("arc-averaged sigma R/T/N [m]:")
print(f"  hard rule, study pipeline        {s_hard * 1e3}")
print(f"  hard 0/1 weights, relaxed J      {s_hard_w * 1e3}  (same stations: {same_stations})")
print(f"  smooth (tau {args.tau:g} s, k {args.sharpness:g})      {s0 * 1e3}")
rel_smooth = (s0 - s_hard) / s_hard
print(f"  smooth vs hard: {rel_smooth * 100} %")

# %%
summary = dict(
    arc="synthetic 3-day" if cycle is None else f"science cycle {cycle}", cycle=cycle,
    candidate_counts=counts, config=dict(degree_earth=config.degree_earth,
                                         degree_moon=config.degree_moon,
                                         grid_step_s=config.grid_step_s),
    extend=args.extend, tau_s=args.tau, sharpness=args.sharpness, n_rows=int(J.mask.sum()),
    n_events_relaxed=int(occ.size), n_events_hard=int(plan_h.events["t"].size),
    events_within_1deg=int(np.sum(np.abs(margin) < 1.0)), dropped_columns=dropped,
    parameters=names, x0=x0, steps=steps, sigma_smooth_km=s0, jacobian_km=jac,
    gradients=rows, worst_rel_error=worst, requirement=RTOL,
    sigma_hard_pipeline_km=s_hard, sigma_hard_weights_km=s_hard_w,
    same_stations=same_stations, stations_planned=list(windows.stations),
    stations_nominal=[r.station for r in plan_h.schedule.passes],
    smooth_vs_hard_rel=rel_smooth, exclusion_active_at_nominal=active,
    exclusion_bite_deg=eps_bite, exclusion_scan=scan, timings_s=timings,
)

# %%
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 4.5))
base = [r for r in rows if r["parameter"] in names]
el = np.array([[r["elasticity"] for r in base if r["output"] == o] for o in ("sigma_T_km",
                                                                             "sigma_N_km")])
xx = np.arange(len(names))
ax.bar(xx - 0.2, el[0], 0.4, label="σ_T")
ax.bar(xx + 0.2, el[1], 0.4, label="σ_N")
ax.set_xticks(xx, [n.replace("pass_length_", "L_").replace("log_", "ln ") for n in names],
              rotation=20)
ax.axhline(0, color="k", lw=0.5)
ax.set_ylabel("∂ln σ / ∂ln θ  (∂ln σ/∂θ for the logs)")
ax.set_title(f"{summary['arc']}: elasticities of the arc-averaged σ")
ax.legend()
for key, c in (("T", "C0"), ("N", "C1")):
    ax2.step([r["exclusion_deg"] for r in scan], [r[f"sigma_{key}_hard_m"] for r in scan],
             where="post", color=c, label=f"σ_{key} hard rule")
    ax2.plot([r["exclusion_deg"] for r in scan], [r[f"sigma_{key}_smooth_m"] for r in scan],
             "--", color=c, label=f"σ_{key} smooth (k = {args.sharpness:g})")
ax2.axvline(C.NOMINAL_EXCLUSION_DEG, color="k", lw=0.5)
ax2.set_xlabel("Sun/Earth exclusion angle [deg]")
ax2.set_ylabel("arc-averaged σ [m]")
ax2.legend(fontsize=8)
ax2.grid(alpha=0.3)
fig.tight_layout()
fig.savefig(args.out / "gradients.png", dpi=120)
timings["total_s"] = round(time.perf_counter() - T_ALL, 1)
C.write_json(args.out / "gradients.json", summary)
print(f"timings [s]: {timings}; files in {args.out}")
if worst >= RTOL:
    raise SystemExit(f"autodiff and finite differences disagree: worst {worst:.2e} >= {RTOL:g}")
