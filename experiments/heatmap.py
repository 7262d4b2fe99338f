# %% [markdown]
# # Dense sensitivity map: timing noise × Moon-shape sigma
#
# The paper sweeps the occultation timing noise (Table 4: 0.1, 1, 10 s) and the Moon-shape
# sigma (Table 5: 10 m, 100 m, 1 km) one at a time. With the Jacobians of one science cycle
# stored, every configuration is one `jax.vmap`ped covariance (`study.sweep_arc`), so a dense
# 32 × 32 log grid (1024 configurations) costs seconds: the arc-averaged consider σ_T and σ_N
# (radiometric + occultations) as heat maps, the paper's points marked, and a check that σ never
# increases as either sigma decreases. (For the *formal* σ that is a theorem; the consider σ
# need not obey it: more weight on data whose errors carry consider parameters can map more of
# them into the state. The script checks both, and the consider σ also over the paper's range.)
#
# Run: `python experiments/heatmap.py [--out DIR] [--cycle N] [--quick] [--n 32]`.

# %%
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from tqdm import tqdm

from lumiojax.study import OCCULTATION, StudyConfig, arc_jacobians, arc_sensitivity, sweep_arc

import _common as C

AMONG = (1, 6, 12, 18)
#: The paper's sweep points (Tables 4 and 5): (timing noise [s], shape sigma [km]).
PAPER_POINTS = ((0.1, 0.1), (1.0, 0.1), (10.0, 0.1), (1.0, 0.01), (1.0, 1.0))


def parse(argv=None):
    ap = C.arc_parser("heatmap", __doc__, AMONG)
    ap.add_argument("--n", type=int, default=32, help="grid points per axis")
    ap.add_argument("--chunk", type=int, default=128, help="configurations per compiled sweep call")
    return ap.parse_args(argv)


def sweep_chunked(model, sig_t, sig_s, chunk, progress=True):
    """`sweep_arc` of one built `ArcSensitivity` in equal chunks (the last one padded: one
    compilation), for a progress bar over the chunks."""
    n = sig_t.size
    out = []
    for a in tqdm(range(0, n, chunk), desc="sweep (chunks)", disable=not progress):
        idx = np.minimum(np.arange(a, a + chunk), n - 1)
        out.append(sweep_arc(model, sig_t[idx], sig_s[idx], batch_size=chunk)[: min(chunk, n - a)])
    return np.concatenate(out)


# %%
args = parse(sys.argv[1:] if __name__ == "__main__" else [])
args.out.mkdir(parents=True, exist_ok=True)
timings: dict = {}
config = C.QUICK_CONFIG if args.quick else StudyConfig()
T_ALL = time.perf_counter()
setup = C.load_setup(config)
with C.Timer(timings, "plan_s"):
    cycle, plan, counts = C.choose_arc(setup, args, config=config)
arc = "synthetic 3-day arc" if cycle is None else f"science cycle {cycle}"
print(f"{arc}; visible events per candidate cycle: {counts}")
with C.Timer(timings, "jacobians_s"):
    J = arc_jacobians(plan, eph=setup.eph, eo=setup.eo, catalog=setup.catalog,
                      config=config)
n_occ = int(np.sum((J.kind == OCCULTATION) & J.mask))

# %% [markdown]
# ## The sweep

# %%
noise = np.geomspace(0.01, 30.0, args.n)  # [s]
shape = np.geomspace(0.001, 3.0, args.n)  # [km]
TT, SS = np.meshgrid(noise, shape, indexing="ij")
with C.Timer(timings, "sweep_s"):
    # The model (the radiometric rows reduced once) is built once for every sweep below.
    model = arc_sensitivity(J, config)
    sig = sweep_chunked(model, TT.ravel(), SS.ravel(), args.chunk).reshape(args.n, args.n, 3)
paper = sweep_arc(model, np.array([p[0] for p in PAPER_POINTS]),
                  np.array([p[1] for p in PAPER_POINTS]))
rad = np.asarray(arc_sensitivity(J, config, "radiometric")(1.0, 0.1))  # no occultation rows
viol = {c: C.monotone_violation(sig[:, :, k]) for k, c in enumerate("RTN")}
mono = all(max(v) <= 1e-12 for v in viol.values())
# the paper's range: noise >= 0.1 s, shape sigma >= 10 m
i0, j0 = int(np.searchsorted(noise, 0.1 - 1e-12)), int(np.searchsorted(shape, 0.01 - 1e-12))
viol_paper = {c: C.monotone_violation(sig[i0:, j0:, k]) for k, c in enumerate("RTN")}
mono_paper = all(max(v) <= 1e-12 for v in viol_paper.values())
with C.Timer(timings, "formal_sweep_s"):
    formal = sweep_chunked(arc_sensitivity(C.without_consider(J, config), config), TT.ravel(),
                           SS.ravel(),
                           args.chunk).reshape(args.n, args.n, 3)
viol_formal = {c: C.monotone_violation(formal[:, :, k]) for k, c in enumerate("RTN")}
mono_formal = all(max(v) <= 1e-12 for v in viol_formal.values())
print(f"{TT.size} configurations in {timings['sweep_s']} s "
      f"({1e3 * timings['sweep_s'] / TT.size:.1f} ms each), {n_occ} occultations")
for c, (a, b) in viol.items():
    print(f"  sigma_{c}: largest increase as noise decreases {a * 1e3:+.3e} m, as shape "
          f"sigma decreases {b * 1e3:+.3e} m")
print(f"consider sigma monotone (never increasing as either sigma decreases): {mono}")
if not mono:
    both = np.maximum(np.pad(-np.diff(sig, axis=0), ((0, 1), (0, 0), (0, 0))),
                      np.pad(-np.diff(sig, axis=1), ((0, 0), (0, 1), (0, 0)))).max(axis=-1)
    where = np.argwhere(both > 1e-12)
    print(f"  increases at {where.shape[0]} grid points, all with noise <= "
          f"{noise[where[:, 0].max()]:.3g} s and shape sigma <= "
          f"{shape[where[:, 1].max()] * 1e3:.3g} m")
print(f"consider sigma monotone over the paper's range (noise >= 0.1 s, shape >= 10 m): "
      f"{mono_paper}")
print(f"formal sigma monotone: {mono_formal} (largest increase "
      f"{max(max(v) for v in viol_formal.values()) * 1e3:+.2e} m)")
print("paper points (noise s, shape m): sigma R/T/N [m]")
for p, s in zip(PAPER_POINTS, paper):
    print(f"  ({p[0]:5g} s, {p[1] * 1e3:6g} m): {np.round(s * 1e3, 3)}")
print(f"  best corner (0.01 s, 1 m): {np.round(sig[0, 0] * 1e3, 3)}; worst (30 s, 3 km): "
      f"{np.round(sig[-1, -1] * 1e3, 3)}; radiometric only: "
      f"{np.round(rad * 1e3, 3)}")

rows = [dict(occultation_sigma_s=TT.flat[i], shape_sigma_m=SS.flat[i] * 1e3,
             sigma_R_m=sig.reshape(-1, 3)[i, 0] * 1e3, sigma_T_m=sig.reshape(-1, 3)[i, 1] * 1e3,
             sigma_N_m=sig.reshape(-1, 3)[i, 2] * 1e3) for i in range(TT.size)]
C.write_csv(args.out / "heatmap.csv", rows, list(rows[0]))

# %% [markdown]
# ## Heat maps

# %%
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.colors import LogNorm

fig, axes = plt.subplots(1, 2, figsize=(12, 5), sharey=True)
for ax, k, c in zip(axes, (1, 2), "TN"):
    z = sig[:, :, k].T * 1e3  # rows: shape sigma, columns: noise
    im = ax.pcolormesh(noise, shape * 1e3, z, norm=LogNorm(vmin=z.min(), vmax=z.max()),
                       shading="nearest", cmap="viridis")
    ax.contour(noise, shape * 1e3, z, levels=np.geomspace(z.min(), z.max(), 8),
               colors="w", linewidths=0.5, norm=LogNorm())
    ax.plot([p[0] for p in PAPER_POINTS[:3]], [p[1] * 1e3 for p in PAPER_POINTS[:3]], "o",
            mfc="none", mec="r", ms=9, mew=2, label="paper Table 4 (noise)")
    ax.plot([p[0] for p in PAPER_POINTS[3:]], [p[1] * 1e3 for p in PAPER_POINTS[3:]], "s",
            mfc="none", mec="orange", ms=9, mew=2, label="paper Table 5 (shape)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("occultation timing noise [s]")
    ax.set_title(f"arc-averaged σ_{c} [m]")
    fig.colorbar(im, ax=ax)
axes[0].set_ylabel("Moon-shape sigma [m]")
axes[0].legend(loc="lower right", fontsize=8)
fig.suptitle(f"{arc}, radiometric + {n_occ} occultations (consider covariance)")
fig.tight_layout()
fig.savefig(args.out / "heatmap.png", dpi=120)
timings["total_s"] = round(time.perf_counter() - T_ALL, 1)
C.write_json(args.out / "heatmap.json", dict(
    arc=arc, cycle=cycle, candidate_counts=counts, n_occultations=n_occ,
    n_configurations=int(TT.size), noise_s=noise, shape_km=shape,
    paper_points=[dict(occultation_sigma_s=p[0], shape_sigma_km=p[1], sigma_rtn_m=s * 1e3)
                  for p, s in zip(PAPER_POINTS, paper)],
    sigma_radiometric_only_m=rad * 1e3, monotone=mono, monotone_paper_range=mono_paper,
    monotone_formal=mono_formal,
    max_increase_formal_m={c: [a * 1e3, b * 1e3] for c, (a, b) in viol_formal.items()},
    max_increase_m={c: [a * 1e3, b * 1e3] for c, (a, b) in viol.items()},
    timings_s=timings))
print(f"timings [s]: {timings}; files in {args.out}")
if not mono_formal:
    raise SystemExit("the formal sigma is not monotone: that would be a bug")
