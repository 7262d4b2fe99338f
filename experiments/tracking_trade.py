# %% [markdown]
# # Tracking trade: where should the 8 hours of ground tracking go?
#
# The paper tracks each science cycle with a 3-h pass at the start, 2 h in the middle and 3 h at
# the end. Here the same total is redistributed by gradient descent: the pass lengths are a
# softmax of two free logits, $L = L_{tot}\,\mathrm{softmax}(z_1, z_2, 0)$, each pass a smooth
# window over candidate rows: each pass planned as long as it stays at its nominal place, up to
# `--planned-hours` (default the 8-h total; `_common.longest_nominal_passes`, `SmoothArc`), and
# `optimistix.minimise` (BFGS) minimises the RSS of the arc-averaged consider σ_R, σ_T, σ_N
# (radiometric + occultations, the paper's noise settings). The optimum is then verified with the
# hard rule: re-planned with its lengths rounded to whole 60-s count intervals and recomputed with
# `arc_jacobians` + `ArcSensitivity`, beside the nominal 3/2/3-h plan. Pass positions stay the
# paper's (start, middle, end).
#
# Run: `python experiments/tracking_trade.py [--out DIR] [--cycle N] [--quick]`.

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
import optimistix as optx

from lumiojax.stations import COUNT_TIME, DEFAULT_PASSES
from lumiojax.study import StudyConfig, arc_jacobians, arc_sensitivity

import _common as C

AMONG = (1, 6, 12, 18)


def parse(argv=None):
    ap = C.arc_parser("tracking_trade", __doc__, AMONG)
    ap.add_argument("--planned-hours", type=float, default=None,
                    help="longest candidate pass [h] (default: the total, 8 h)")
    ap.add_argument("--tau", type=float, default=120.0, help="window edge width [s]")
    return ap.parse_args(argv)


def allocation(z, total_s):
    """Pass lengths [s] from two logits: L = total · softmax(z1, z2, 0) (sums to the total)."""
    return total_s * jax.nn.softmax(jnp.concatenate([jnp.asarray(z, dtype=float),
                                                     jnp.zeros(1)]))


def round_to_counts(lengths_s, total_s, count=COUNT_TIME):
    """Lengths rounded to whole count intervals, keeping the total (largest remainders)."""
    x = np.asarray(lengths_s, dtype=float) / count
    n = np.floor(x).astype(int)
    left = int(round(total_s / count)) - int(n.sum())
    n[np.argsort(-(x - n))[:left]] += 1
    return n * count


# %%
args = parse(sys.argv[1:] if __name__ == "__main__" else [])
args.out.mkdir(parents=True, exist_ok=True)
timings: dict = {}
config = C.QUICK_CONFIG if args.quick else StudyConfig()
T_ALL = time.perf_counter()
nominal = np.array([p[1] for p in DEFAULT_PASSES])
total = float(nominal.sum())
cap = args.planned_hours * 3600.0 if args.planned_hours else total
setup = C.load_setup(config)
with C.Timer(timings, "plan_s"):
    cycle, plan_nom, counts = C.choose_arc(setup, args, config=config)
    # Candidate passes: each as long as it stays at its nominal place (≤ the total), so every
    # window of the smooth model sits where build_schedule would put a pass of that length.
    planned = C.longest_nominal_passes(plan_nom, setup.eo, DEFAULT_PASSES, cap_s=cap)
    plan = C.plan(setup, cycle, config=config, passes=planned)
arc = "synthetic 3-day arc" if cycle is None else f"science cycle {cycle}"
print(f"{arc}; visible events per candidate cycle: {counts}")
print("candidate passes:\n" + plan.schedule.table())
with C.Timer(timings, "jacobians_s"):
    J = arc_jacobians(plan, eph=setup.eph, eo=setup.eo, catalog=setup.catalog, config=config)
windows = C.PassWindows.build(plan, J, DEFAULT_PASSES)
model = C.SmoothArc(J, config, windows, None, tau=args.tau)  # hard Sun/Earth rule: as planned
dropped = C.unseen_consider(model.model, J, config)


def sigmas(lengths, m=model):
    return m(jnp.log(config.occultation_sigma_s), jnp.log(config.shape_sigma_km), lengths,
             C.NOMINAL_EXCLUSION_DEG)


L_max = jnp.asarray(windows.planned_length)


def objective(z, m):
    # RSS of the arc-averaged R, T, N sigmas [m]; the model is an argument (its arrays are
    # inputs of the compiled program, not constants folded into it). Beyond its candidate rows
    # a pass would gain nothing (its window runs off the rows): a quadratic penalty [m per h²]
    # keeps each length inside, and is zero wherever the allocation is feasible.
    L = allocation(z, total)
    over = jnp.maximum(L - L_max, 0.0) / 3600.0
    return jnp.sqrt(jnp.sum((1e3 * sigmas(L, m)) ** 2)) + 100.0 * jnp.sum(over ** 2)


# %% [markdown]
# ## BFGS on the simplex of allocations

# %%
z0 = jnp.log(jnp.asarray(nominal[:2] / nominal[2]))
fz = eqx.filter_jit(objective)
f0 = float(fz(z0, model))
with C.Timer(timings, "optimise_s"):
    sol = optx.minimise(objective, optx.BFGS(rtol=1e-7, atol=1e-7), z0, args=model,
                        max_steps=200,
                        throw=False)
z_opt = np.asarray(sol.value)
L_opt = np.asarray(allocation(z_opt, total))
f_opt = float(fz(sol.value, model))
grad_opt = np.asarray(eqx.filter_jit(jax.grad(objective))(sol.value, model))
steps = int(sol.stats["num_steps"])
print(f"BFGS: {sol.result == optx.RESULTS.successful and 'converged' or sol.result} in "
      f"{steps} steps; |grad| at the optimum {np.linalg.norm(grad_opt):.2e} m per logit")
fs = eqx.filter_jit(sigmas)
s_nom_smooth = np.asarray(fs(jnp.asarray(nominal), model)) * 1e3
s_opt_smooth = np.asarray(fs(jnp.asarray(L_opt), model)) * 1e3
at_bound = bool(np.any(L_opt > windows.planned_length - 60.0))
print(f"candidate lengths [h] {windows.planned_length / 3600}; optimum at a candidate bound: "
      f"{at_bound}")
C.check_lengths(np.minimum(L_opt, windows.planned_length), windows)

# %% [markdown]
# ## Verification with the hard rule
# Re-plan with the optimised lengths rounded to count intervals (a pass rounded to zero is
# left out), recompute σ with the study's own pipeline; the nominal plan beside it.

# %%
L_round = round_to_counts(L_opt, total)
opt_passes = tuple((p[0], float(L), p[2]) for p, L in zip(DEFAULT_PASSES, L_round) if L > 0)
with C.Timer(timings, "hard_rule_s"):
    hard = {}
    for name, passes in (("nominal", DEFAULT_PASSES), ("optimised", opt_passes)):
        p = plan_nom if name == "nominal" else C.plan(setup, cycle, config=config, passes=passes)
        Jh = arc_jacobians(p, eph=setup.eph, eo=setup.eo, catalog=setup.catalog, config=config)
        hard[name] = dict(
            sigma=np.asarray(arc_sensitivity(Jh, config)(config.occultation_sigma_s,
                                                         config.shape_sigma_km)) * 1e3,
            passes=[dict(label=r.label, station=r.station, status=r.status,
                         hours=(r.end - r.start) / 3600.0) for r in p.schedule.passes])
s_round_smooth = np.asarray(fs(jnp.asarray(L_round, dtype=float), model)) * 1e3
rss = lambda s: float(np.sqrt(np.sum(np.asarray(s) ** 2)))  # noqa: E731

print(f"{'':<32} {'start':>7} {'middle':>7} {'end':>7}   sigma R/T/N [m]          RSS [m]")
for label, L, s in (("nominal (smooth)", nominal, s_nom_smooth),
                    ("optimised (smooth)", L_opt, s_opt_smooth),
                    ("optimised, rounded (smooth)", L_round, s_round_smooth),
                    ("nominal (hard rule)", nominal, hard["nominal"]["sigma"]),
                    ("optimised, rounded (hard rule)", L_round, hard["optimised"]["sigma"])):
    print(f"{label:<32} {L[0] / 3600:7.3f} {L[1] / 3600:7.3f} {L[2] / 3600:7.3f}   "
          f"{np.array2string(np.asarray(s), precision=3):<24} {rss(s):8.4f}")
gain = 1.0 - rss(hard["optimised"]["sigma"]) / rss(hard["nominal"]["sigma"])
print(f"hard-rule RSS: nominal {rss(hard['nominal']['sigma']):.4f} m → optimised "
      f"{rss(hard['optimised']['sigma']):.4f} m ({100 * gain:+.2f} % better)")

# %% [markdown]
# ## Along the way from the nominal to the optimum

# %%
ts = np.linspace(0.0, 1.0, 11)
line = [float(fz(jnp.asarray((1 - t) * np.asarray(z0) + t * z_opt), model)) for t in ts]

rows = []
for label, L, s in (("nominal_smooth", nominal, s_nom_smooth),
                    ("optimised_smooth", L_opt, s_opt_smooth),
                    ("optimised_rounded_smooth", L_round, s_round_smooth),
                    ("nominal_hard", nominal, hard["nominal"]["sigma"]),
                    ("optimised_rounded_hard", L_round, hard["optimised"]["sigma"])):
    rows.append(dict(case=label, start_h=L[0] / 3600, middle_h=L[1] / 3600, end_h=L[2] / 3600,
                     sigma_R_m=s[0], sigma_T_m=s[1], sigma_N_m=s[2], rss_m=rss(s)))
C.write_csv(args.out / "tracking_trade.csv", rows, list(rows[0]))

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
x = np.arange(3)
a1.bar(x - 0.2, nominal / 3600, 0.4,
       label=f"nominal (hard RSS {rss(hard['nominal']['sigma']):.2f} m)")
a1.bar(x + 0.2, L_round / 3600, 0.4,
       label=f"optimised (hard RSS {rss(hard['optimised']['sigma']):.2f} m)")
a1.set_xticks(x, [p[2] for p in DEFAULT_PASSES])
a1.set_ylabel("pass length [h]")
a1.set_title(f"{arc}: {total / 3600:g} h of tracking")
a1.legend(fontsize=8)
a2.plot(ts, line, "o-")
a2.set_xlabel("fraction of the way from nominal to optimum (in logits)")
a2.set_ylabel("RSS of arc-averaged σ_R,T,N [m] (smooth)")
a2.grid(alpha=0.3)
fig.tight_layout()
fig.savefig(args.out / "tracking_trade.png", dpi=120)
timings["total_s"] = round(time.perf_counter() - T_ALL, 1)
C.write_json(args.out / "tracking_trade.json", dict(
    arc=arc, cycle=cycle, candidate_counts=counts, total_hours=total / 3600,
    planned_passes=[dict(label=r.label, station=r.station, status=r.status,
                         hours=(r.end - r.start) / 3600) for r in plan.schedule.passes],
    tau_s=args.tau, optimum_at_candidate_bound=at_bound, dropped_columns=dropped,
    bfgs=dict(steps=steps, result=str(sol.result), grad_norm=float(np.linalg.norm(grad_opt))),
    objective_nominal_m=f0, objective_optimised_m=f_opt, lengths_optimised_s=L_opt,
    lengths_rounded_s=L_round, cases=rows, hard_rule=hard, hard_rss_gain=gain, line_t=ts,
    line_objective_m=line, timings_s=timings))
print(f"timings [s]: {timings}; files in {args.out}")
