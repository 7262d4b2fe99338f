"""Study results → files a person can open: CSV and Markdown tables, JSON, PNG figures. No
science."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

__all__ = ["write_csv", "write_markdown", "write_json", "plot_sigma_rtn", "plot_all_cycles"]

_COMPONENTS = ("R", "T", "N")


def write_csv(path: Path, rows: list[dict], columns: list[str]) -> Path:
    """Write `rows` (dicts) with the given column order."""
    path = Path(path)
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: _fmt(r.get(k)) for k in columns})
    return path


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.6g}"
    return "" if v is None else v


def write_markdown(path: Path, rows: list[dict], columns: list[str], title: str = "") -> Path:
    """A Markdown table of `rows` (floats with 2 decimals)."""
    lines = [f"## {title}", ""] if title else []
    lines.append("| " + " | ".join(columns) + " |")
    lines.append("|" + "---|" * len(columns))
    for r in rows:
        cells = []
        for k in columns:
            v = r.get(k)
            cells.append(f"{v:.2f}" if isinstance(v, float) else ("" if v is None else str(v)))
        lines.append("| " + " | ".join(cells) + " |")
    Path(path).write_text("\n".join(lines) + "\n")
    return Path(path)


def write_json(path: Path, data: dict) -> Path:
    """JSON with numpy values converted."""

    def conv(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, (np.floating, np.integer)):
            return o.item()
        raise TypeError(f"cannot write {type(o).__name__} to JSON")

    Path(path).write_text(json.dumps(data, indent=1, default=conv))
    return Path(path)


def _finish(fig, axes, title: str, xlabel: str, path) -> Path:
    # Legend, labels, save and close: the same for every σ_RTN figure.
    import matplotlib.pyplot as plt

    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel(xlabel)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)


def plot_sigma_rtn(path: Path, days, curves: dict, title: str) -> Path:
    """σ_R/T/N(t) [m] of several scenarios (like the paper's Figures 4 and 5).

    **Arguments:** `days` (grid,) days from the cycle start; `curves` scenario → (grid, 3) [m].
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    styles = ["-", "--", ":", "-."]
    for j, (ax, c) in enumerate(zip(axes, _COMPONENTS)):
        for k, (name, s) in enumerate(curves.items()):
            ax.semilogy(days, np.asarray(s)[:, j], styles[k % 4], label=name)
        ax.set_ylabel(f"σ_{c} [m]")
        ax.grid(True, which="both", alpha=0.3)
    return _finish(fig, axes, title, "days from cycle start", path)


def plot_all_cycles(path: Path, segments: list[tuple], title: str) -> Path:
    """σ_R/T/N(t) over all analysed cycles on one time axis (like the paper's Figure 6).

    **Arguments:** `segments`: list of ``(days_since_period_start (grid,), rad (grid, 3) [m],
    occ (grid, 3) [m])`` per cycle.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for j, (ax, c) in enumerate(zip(axes, _COMPONENTS)):
        for i, (d, rad, occ) in enumerate(segments):
            ax.semilogy(d, np.asarray(rad)[:, j], "k-", lw=0.8,
                        label="radiometric" if i == 0 else None)
            ax.semilogy(d, np.asarray(occ)[:, j], "C3-", lw=0.8,
                        label="radiometric + occultations" if i == 0 else None)
        ax.set_ylabel(f"σ_{c} [m]")
        ax.grid(True, which="both", alpha=0.3)
    return _finish(fig, axes, title, "days from 2027-09-01", path)


def _ratio(a, b):
    return a / b if b else float("nan")


def write_comparison(path: Path, summary: dict) -> dict:
    """Side-by-side comparison of a study with the paper's published values, as Markdown.

    Three parts: the per-cycle table's average row (ours: the mean over the cycles analysed of
    each column, and the ratio of those means, as the paper's "Avg." row is built:
    6.55/9.08 = 0.72); the occultation counts; Tables 4 and 5 (the paper's cycle 20, its richest,
    against our richest cycle and our all-cycle mean, for each Moon-shape model and
    star-direction sigma), as values and as ratios to the radiometric-only sigma, which is what
    transfers between two different trajectories.

    **Returns:** the numbers of the comparison as a dict (also stored in ``summary.json``).
    """
    paper = summary["paper"]
    avg, pavg = summary["average"], paper["table_big_label"]["average"]
    rows = summary["cycles"]
    richest = max(rows, key=lambda r: r["n_occultations"])
    lines = [
        "# lumiojax vs AAS 25-744 (Banzi et al.)",
        "",
        f"Cycles analysed: {summary['cycles_analysed']} ({summary['setting']} setting). Our "
        "average row is the mean over those cycles of each column and the ratio of the means "
        "(the paper's \"Avg.\" row is a ratio of averages too, 6.55/9.08 = 0.72, and is not the "
        "plain mean of the cycles it lists).",
        "",
        "## Average 1σ position uncertainty per science cycle [m]",
        "",
        "| | R rad | R occ | R ratio | T rad | T occ | T ratio | N rad | N occ | N ratio |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    cols = [f"{c}_{k}" for c in "RTN" for k in ("rad_m", "occ_m", "ratio")]
    for label, r in (("paper", pavg), ("lumiojax", avg)):
        lines.append(f"| {label} | " + " | ".join(f"{r[c]:.2f}" for c in cols) + " |")
    comp = {"average": {"paper": {c: pavg[c] for c in cols}, "lumiojax": {c: avg[c] for c in cols}}}
    counts = [r["n_occultations"] for r in rows]
    every = [c["visible_occultations"] for c in summary["science_cycles"]]
    pc = paper["occultation_counts"]
    lines += [
        "",
        "## Occultations used per cycle",
        "",
        f"- paper: richest cycle 20 with {pc['cycle_20']}, poorest (with any) cycle 18 with "
        f"{pc['cycle_18']}; cycles {paper['table_big_label']['no_visible_occultations']} none.",
        f"- lumiojax, the {len(every)} cycles planned: min {min(every)}, median "
        f"{int(np.median(every))}, max {max(every)}; analysed cycles: {counts}.",
    ]
    comp["occultations"] = {"paper": pc, "lumiojax_all_cycles": every}

    variants = summary["sensitivity_variants"]
    for table, sweep, unit, key in (("table4_noise_cycle20", "noise", "s", "sigma_s"),
                                    ("table5_shape_cycle20", "shape", "m", "sigma_m")):
        prow = paper[table]["rows"]
        prad = next(r for r in prow if r["case"] == "radiometric")
        pocc = sorted((r for r in prow if r["case"] != "radiometric"), key=lambda r: -r[key])
        head = "timing noise" if sweep == "noise" else "Moon-shape sigma"
        lines += ["", f"## Table {4 if sweep == 'noise' else 5}: {head} [{unit}] (values [m]; "
                  "in brackets: ratio to radiometric-only)", "",
                  "| model | cycle | " + " | ".join(f"{r[key]:g} {unit}: T" for r in pocc)
                  + " | " + " | ".join(f"{r[key]:g} {unit}: N" for r in pocc) + " |",
                  "|---|---|" + "---|" * (2 * len(pocc))]

        def cells(vals, rad):
            return " | ".join(f"{v[c]:.2f} ({_ratio(v[c], rad[c]):.2f})"
                              for c in ("T_m",) for v in vals) + " | " + " | ".join(
                f"{v[c]:.2f} ({_ratio(v[c], rad[c]):.2f})" for c in ("N_m",) for v in vals)

        lines.append(f"| paper | 20 (richest) | {cells(pocc, prad)} |")
        comp[sweep] = {"paper": {f"{r[key]:g}": {c: r[c] for c in ('R_m', 'T_m', 'N_m')}
                                 for r in pocc}}
        for cyc, label in ((richest["cycle"], f"{richest['cycle']} (richest)"), ("all", "all")):
            rad = ({"T_m": richest["T_rad_m"], "N_m": richest["N_rad_m"]} if cyc != "all"
                   else {"T_m": avg["T_rad_m"], "N_m": avg["N_rad_m"]})
            for sm, ss in sorted({(r["shape_model"], r["star_sigma"]) for r in variants}):
                vals = sorted((r for r in variants if r["sweep"] == sweep and r["cycle"] == cyc
                               and r["shape_model"] == sm and r["star_sigma"] == ss),
                              key=lambda r: -r["sigma"])
                if not vals:
                    continue
                # How close the trend is to the paper's: RMS difference of the ratios to
                # radiometric-only over the sweep points, T and N.
                diff = [_ratio(v[c], rad[c]) - _ratio(p[c], prad[c])
                        for v, p in zip(vals, pocc) for c in ("T_m", "N_m")]
                rms = float(np.sqrt(np.mean(np.square(diff))))
                lines.append(f"| {sm} / {ss} stars | {label} | {cells(vals, rad)} |")
                comp[sweep][f"{sm}/{ss}/{cyc}"] = {
                    "rms_ratio_difference": rms,
                    **{f"{r['sigma']:g}": {c: r[c] for c in ("R_m", "T_m", "N_m")} for r in vals}}
        # The paper's table is its richest cycle: score our richest cycle against it.
        tag = f"/{richest['cycle']}"
        scored = sorted((v["rms_ratio_difference"], k[: -len(tag)])
                        for k, v in comp[sweep].items() if k.endswith(tag))
        if scored:
            comp[sweep]["closest_to_paper"] = scored[0][1]
            lines += ["", f"Closest to the paper's trend (richest cycles, RMS difference of the "
                      f"T and N ratios to radiometric-only): **{scored[0][1]}** "
                      f"({scored[0][0]:.3f}); the others: "
                      + ", ".join(f"{k} {v:.3f}" for v, k in scored[1:]) + "."]
    lines += [
        "",
        "## Why the numbers differ",
        "",
        "- **Trajectory.** The paper used LUMIO's operational kernels (not public); ours is an "
        "ephemeris-model quasi-halo generated here from the CR3BP member C = 3.09. Cycle "
        "numbering, dates, the Sun–Earth–Moon–spacecraft geometry of each cycle and hence the "
        "tracking geometry and the stars occulted differ, so compare averages and ratios, not "
        "cycle by cycle.",
        "- **Ephemeris.** DE421 here, DE440 in the paper: negligible at this level (the "
        "Moon differs by metres), but event epochs shift slightly.",
        "- **Star catalogue.** Hipparcos 2 with Bessell's V here, UCAC-PI in the paper: the "
        "V < 6 selection and the star-direction sigmas differ (Hipparcos ~1 mas against the "
        "paper's 3\" = 8.54e-4 deg per axis).",
        "- **Modelling options.** 'limb' = an independent limb-height error per event "
        "(σ_shape/|dE/dt| added to the timing noise), 'radius' = one solve-for Moon radius per "
        "arc (the paper's Table 3); 'hipparcos'/'paper' = the star-direction consider sigmas. "
        "A single radius per arc is pinned by the events themselves, so it hardly depends on "
        "its a priori; the per-event limb error makes σ grow with the shape sigma as the "
        "paper's Table 5 does (0.87 of radiometric-only at 1 km in T). The scores above say "
        "which option reproduces the paper's trends here.",
    ]
    Path(path).write_text("\n".join(lines) + "\n")
    return comp
