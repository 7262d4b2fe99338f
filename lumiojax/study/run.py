"""Stage 6 of the study: every science cycle of a reference, the paper's tables, files.

`prepare_study` is the one set-up (ephemeris and Earth orientation over the reference's span,
the V < `vmax` catalogue, the padded stochastic batch count) that the command line, the
experiments and the benchmarks share; `plan_cycles` plans cycles on it; `run_study` runs the
whole study and writes its tables (`study.report`) and figures (`study.figures`).
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import os
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from .. import __version__, constants
from ..estimation.jacobians import OCCULTATION
from ..estimation.sensitivity import sweep_arc
from ..forces.stochastic import batch_edges
from ..lumio import BASELINE
from ..measurements.media import S_BAND_REFERENCE_HZ as _S, X_BAND_REFERENCE_HZ as _X
from . import report
from .config import StudyConfig
from .covariance import analyse_arc, arc_sensitivity, budget_arc, consider_crossings
from .jacobians import ArcPadding, arc_jacobians, compile_ahead, mapping_grid, with_media
from .localisation import KINDS, LOCALISATION_COLUMNS, localise_arc
from .plan import ArcPlan, plan_arc
from .sequential import autonomous_arc

__all__ = ["StudySetup", "prepare_study", "plan_cycles", "run_study", "choose_quick_cycles",
           "check_cycles",
           "MEDIA_VARIANTS", "VARIANTS", "NOISE_SWEEP_S", "SHAPE_SWEEP_KM"]


@dataclasses.dataclass
class StudySetup:
    """What every study, experiment and benchmark starts from (`prepare_study`).

    **Fields:** `reference` (the `ReferenceTrajectory` or `ExternalReference`), `eph`
    (`Ephemeris` over its span ± 30 days), `eo` (`EarthOrientation` over the same window),
    `catalog` (V < `config.vmax`), `dynamics` (the reference's force model, for its exact
    cycle states), `n_batches` (the stochastic batch count of the reference's longest cycle:
    `plan_cycles` of every cycle pads each to it, so one compilation serves all), `config`.
    """

    reference: object
    eph: object
    eo: object
    catalog: object
    dynamics: object
    n_batches: int
    config: StudyConfig

    def cycle(self, number: int):
        """The reference's science cycle `number` (a clear error for an unknown one)."""
        cycles = {c.number: c for c in self.reference.cycles}
        if int(number) not in cycles:
            raise ValueError(f"no science cycle {number}; the reference has "
                             f"{min(cycles)}..{max(cycles)}")
        return cycles[int(number)]


def prepare_study(config: StudyConfig = StudyConfig(), *, reference=None,
                  progress: bool = False) -> StudySetup:
    """The study's set-up on `reference` (default: `lumio.reference_trajectory()`, cached):
    ephemeris and Earth orientation over its span ± 30 days, the star catalogue, its dynamics
    and the padded stochastic batch count."""
    from ..ephemeris import Ephemeris
    from ..frames import EarthOrientation
    from ..stars import load_catalog

    if reference is None:
        from ..lumio import reference_trajectory

        reference = reference_trajectory(progress=progress)
    # Ephemeris and Earth orientation over the reference's span (the LUMIO period ± 30 days for
    # the packaged reference, a trajectory file's own span otherwise).
    margin = 30.0 * constants.DAY
    eph = Ephemeris.default(reference.t0 - margin, reference.t1 + margin)
    eo = EarthOrientation.build(eph.t_start, eph.t_stop)
    catalog = load_catalog(config.vmax)
    n_batches = max(batch_edges(c.start, c.end).size - 1 for c in reference.cycles)
    dynamics = reference.dynamics(eph, earth_orientation=eo)  # the tables (and warning) once
    return StudySetup(reference, eph, eo, catalog, dynamics, n_batches, config)


def plan_cycles(setup: StudySetup, numbers: Sequence[int] | None = None, *,
                progress: bool = False, n_batches: int | None = None,
                **plan_kwargs) -> dict[int, ArcPlan]:
    """`plan_arc` of the reference's cycles `numbers` (default: all), from each cycle's exact
    reference state, each padded to the stochastic batch count of the longest of them (for
    every cycle, the setup's `n_batches`) or to `n_batches` where given: one compilation serves
    the cycles planned together, and a few chosen short cycles do not pay for the longest of
    the reference. `plan_kwargs` go to `plan_arc` (e.g. ``rules=``, ``passes=``)."""
    from tqdm import tqdm

    chosen = [setup.cycle(n) for n in numbers] if numbers is not None else setup.reference.cycles
    if n_batches is None:
        n_batches = max((batch_edges(c.start, c.end).size - 1 for c in chosen), default=0)
    plans = {}
    for c in tqdm(chosen, desc="observation plans (events, passes)", disable=not progress):
        y0 = setup.reference.exact_state(c.start, setup.dynamics)
        plans[c.number] = plan_arc(c.number, c.start, c.end, y0, eph=setup.eph, eo=setup.eo,
                                   catalog=setup.catalog, config=setup.config,
                                   n_batches=n_batches,
                                   srp_scale=setup.reference.srp_scale(c.number), **plan_kwargs)
    return plans


_CYCLE_COLUMNS = ["cycle", "start_utc", "end_utc", "n_occultations", "R_rad_m", "T_rad_m",
                  "N_rad_m", "R_occ_m", "T_occ_m", "N_occ_m", "R_rad_formal_m", "T_rad_formal_m",
                  "N_rad_formal_m", "R_occ_formal_m", "T_occ_formal_m", "N_occ_formal_m"]
_SIGMA_COLUMNS = _CYCLE_COLUMNS[4:]
_BUDGET_COLUMNS = ["cycle", "scenario", "group", "R_m", "T_m", "N_m", "R_rss_m", "T_rss_m",
                   "N_rss_m"]
_MEDIA_COLUMNS = ["variant", "iono_reference_mhz", "doppler_media", "doppler_sigma_mm_s",
                  "cycle"] + _SIGMA_COLUMNS
_FIT_COLUMNS = ["cycle", "start_utc", "end_utc", "n_points", "iterations", "converged",
                "srp_scale", "rms_position_m", "max_position_m", "rms_velocity_mm_s",
                "max_velocity_mm_s"]
_CROSSING_COLUMNS = ["cycle", "setting", "axis", "start_day", "end_day", "max_excess_m",
                     "group", "group_increase_m"]
_SD = BASELINE.doppler_sigma_km_s  # the paper's 0.1 mm/s
#: Media and Doppler settings compared on the stored Jacobians of every cycle analysed
#: (`with_media`, exact): (key, ionosphere reference [Hz], media in Doppler, Doppler sigma
#: [km/s]). The first is the default `StudyConfig`; "iono_X" is Table 3's ionosphere read as
#: X-band delays (this project's model before the setting existed); "doppler_2.8mHz" is the
#: paper's frequency statement of the Doppler noise (0.05 mm/s of one-way-equivalent rate).
MEDIA_VARIANTS = (
    ("iono_S", _S, "rate", _SD),
    ("iono_X", _X, "rate", _SD),
    ("iono_S_range_only", _S, "none", _SD),
    ("iono_X_range_only", _X, "none", _SD),
    ("iono_S_doppler_2.8mHz", _S, "rate", 5e-8),
    ("iono_X_doppler_2.8mHz", _X, "rate", 5e-8),
)
_SWEEP_COLUMNS = ["cycle", "sigma", "R_m", "T_m", "N_m"]
_TIMING_STATS = ["event_sigma_median_s", "event_sigma_min_s", "event_sigma_max_s"]
_TIMING_COLUMNS = ["cycle", "timing_model", "n_occultations"] + _TIMING_STATS + _SIGMA_COLUMNS
#: `autonomous.csv`: the batch scenarios' consider averages and the autonomous filter's
#: (Schmidt consider, formal, largest) [m].
_AUTONOMOUS_COLUMNS = (["cycle", "n_occultations"]
                       + [f"{c}_{s}_m" for s in ("rad", "occ", "auto") for c in "RTN"]
                       + [f"{c}_auto_formal_m" for c in "RTN"]
                       + [f"{c}_auto_max_m" for c in "RTN"])
#: The modelling options compared for Tables 4 and 5: (Moon-shape model, star-direction sigma).
VARIANTS = (("limb", "hipparcos"), ("radius", "hipparcos"), ("limb", "paper"), ("radius", "paper"))
NOISE_SWEEP_S = (0.1, 1.0, 10.0)  #: the paper's Table 4 timing noises [s]
SHAPE_SWEEP_KM = (0.01, 0.1, 1.0)  #: the paper's Table 5 Moon-shape sigmas [km]


def _sigma_row(res) -> dict:
    """Arc-averaged consider and formal σ_R,T,N [m] of both scenarios as `cycles.csv` columns."""
    avg = np.asarray(res.average)[:, :3] * 1e3
    fav = np.asarray(res.formal_average)[:, :3] * 1e3
    out = {}
    for k, sc in enumerate(("rad", "occ")):
        for i, a in enumerate("RTN"):
            out[f"{a}_{sc}_m"] = float(avg[k, i])
            out[f"{a}_{sc}_formal_m"] = float(fav[k, i])
    return out


def _mean_rows(rows: list[dict], keys: Sequence[str], columns: Sequence[str]) -> list[dict]:
    """An ``all`` row (column means over cycles) for every distinct value of `keys`."""
    out = []
    for key in dict.fromkeys(tuple(r[k] for k in keys) for r in rows):
        sel = [r for r in rows if tuple(r[k] for k in keys) == key]
        out.append({**dict(zip(keys, key)), "cycle": "all",
                    **{c: float(np.mean([r[c] for r in sel])) for c in columns}})
    return out


def choose_quick_cycles(plans: dict[int, ArcPlan], n: int = 3) -> list[int]:
    """The quick setting's cycles: the richest and the poorest in visible occultations (among
    cycles with at least one), plus the median one, `n` in all. A tie goes to the first cycle,
    as in the comparison report and the figures."""
    counts = {k: int(p.events["t"].size) for k, p in plans.items()}
    with_occ = sorted((c, k) for k, c in counts.items() if c > 0)
    if not with_occ:
        return sorted(plans)[:n]
    richest = min(k for c, k in with_occ if c == with_occ[-1][0])
    chosen = [richest, with_occ[0][1]]
    if n > 2 and len(with_occ) > 2:
        chosen.append(with_occ[len(with_occ) // 2][1])
    return sorted(set(chosen))[:n]


def run_study(out_dir, *, full: bool = False, cycles=None, config: StudyConfig = StudyConfig(),
              progress: bool = True, reference=None) -> dict:
    """The paper's study: per-cycle covariance analysis, sensitivity sweeps, files.

    **Arguments:**

    - `out_dir`: folder for the results (created).
    - `full`: analyse every science cycle (else the quick setting, `choose_quick_cycles`).
    - `cycles`: explicit cycle numbers (overrides `full`).
    - `config`: `StudyConfig`.
    - `progress`: tqdm progress bars.
    - `reference`: a `ReferenceTrajectory` (default: `lumio.reference_trajectory()`, cached),
      or a trajectory file's `trajectory.external.ExternalReference` (its cycles follow the
      file's span; each cycle's initial state and SRP scale are the force model fitted to the
      file, whose residuals go to ``trajectory_fit.csv``).

    **Several processes.** Called in every process of a `jax.distributed` run with the same
    arguments and one `out_dir` that all of them see, process i analyses the i-th, (i+n)-th,
    ... of the cycles analysed (with `full` or `cycles`, it also plans only those; the quick
    setting plans every cycle in every process to choose its three), each on its own devices;
    process 0 gathers the cycles' results (files in ``out_dir/.processes``), writes the tables
    and figures, the same as one process would, and returns the summary; the others return
    ``{"process": i, "processes": n, "cycles_analysed": [...], "timings_s": ...,
    "complete": False}``.

    **Returns:**

    The summary dict (also written to ``summary.json``).
    """
    from tqdm import tqdm

    from ..lumio import published_results
    from ..time import utc_iso
    from . import figures  # matplotlib (~2 s to import) only where figures are written

    out = Path(out_dir)
    timings = {}
    T_all = time.perf_counter()
    T = time.perf_counter()
    setup = prepare_study(config, reference=reference, progress=progress)
    reference, eph = setup.reference, setup.eph
    timings["reference_s"] = time.perf_counter() - T

    T = time.perf_counter()
    # One stochastic batch count and one padding for every cycle: one compilation serves all.
    numbers = [c.number for c in reference.cycles]
    if cycles is not None:
        check_cycles(cycles, numbers)
    # Several processes (jax.distributed): each analyses every n-th cycle, process 0 writes.
    rank, n_proc = jax.process_index(), jax.process_count()
    # Nothing is written before the inputs are known to be valid.
    out.mkdir(parents=True, exist_ok=True)
    # Explicit cycles: plan only those; otherwise every cycle (the quick setting picks from all).
    to_plan = None if cycles is None else [n for n in numbers if n in set(map(int, cycles))]
    # The Jacobian programs' shapes are known before the plans: compile them beside planning.
    ahead = _compile_jacobians_ahead(
        setup, (to_plan if to_plan is not None else numbers), config)
    if n_proc > 1 and (full or cycles is not None):
        # The cycles analysed are known before planning: each process plans its own share,
        # padded as one process planning them all would (the batch count of the longest, and
        # the padding every process's plans agree on).
        chosen = to_plan if to_plan is not None else numbers
        plans = plan_cycles(setup, chosen[rank::n_proc], progress=progress,
                            n_batches=_batch_count(setup, chosen))
        padding = _common_padding(plans, config)
    else:
        plans = plan_cycles(setup, to_plan, progress=progress)
        padding = ArcPadding.for_plans(plans.values(), config)
        chosen = sorted(plans) if full or cycles is not None else choose_quick_cycles(plans)
    timings["plans_s"] = time.perf_counter() - T
    # A reference fitted to a trajectory file reports its per-cycle fits in its metadata.
    fit_rows = [{"cycle": int(k), **{c: v for c, v in f.items() if c in _FIT_COLUMNS}}
                for k, f in reference.metadata.get("fits", {}).items()]
    if fit_rows and rank == 0:
        report.write_csv(out / "trajectory_fit.csv", fit_rows, _FIT_COLUMNS)
    for stage in ("propagation_s", "schedule_s", "events_s", "visibility_s"):
        timings[f"plan_{stage}"] = float(sum(p.timings.get(stage, 0.0) for p in plans.values()))

    # This process's share of the cycles (all of them in a single process).
    mine = chosen[rank::n_proc]
    T = time.perf_counter()
    ahead.join()  # the Jacobian programs: whatever of their compilation outlasted the plans
    timings["jacobian_compile_wait_s"] = time.perf_counter() - T
    records = {k: _analyse_cycle(plans[k], setup, config, padding)
               for k in tqdm(mine, desc="Jacobians and covariances", disable=not progress)}
    planned = {k: {"t0": p.t0, "visible_occultations": int(p.events["t"].size),
                   "candidates": p.visibility_counts} for k, p in plans.items()}
    if n_proc > 1:
        timings["process_s"] = time.perf_counter() - T_all
        gathered = _gather(out, rank, n_proc, {"records": records, "planned": planned,
                                                 "timings": timings, "cycles": mine})
        if gathered is None:  # not process 0: its share is with process 0, which writes
            return {"process": rank, "processes": n_proc, "cycles_analysed": mine,
                    "timings_s": timings, "complete": False}
        records, planned = {}, {}
        for part in gathered:
            records.update(part["records"])
            planned.update(part["planned"])
        timings["processes"] = [{"process": i, "cycles": part["cycles"],
                                 **{key: v for key, v in part["timings"].items()
                                    if key not in ("per_cycle", "processes")}}
                                for i, part in enumerate(gathered)]
    # The tables, in cycle order, from every cycle's record.
    rows, noise_rows, shape_rows, variant_rows, budget_rows, crossing_rows, media_rows, \
        loc_rows, timing_rows, auto_rows = (
            [r for k in chosen for r in records[k][name]]
            for name in ("cycle", "noise", "shape", "variants", "budget", "crossings", "media",
                         "localisation", "timing", "autonomous"))
    curves = {k: records[k]["curve"] for k in chosen}
    loc_maps = {k: records[k]["localisation_map"] for k in chosen}
    stages = list(records[chosen[0]]["timings"])
    per_cycle = {stage: [records[k]["timings"][stage] for k in chosen] for stage in stages}
    timings["jacobians_s"] = float(sum(per_cycle["jacobians_s"]))
    timings["covariance_and_sweeps_s"] = float(sum(
        sum(per_cycle[st]) for st in ("covariance_s", "budget_and_media_s", "sweeps_s")))
    timings["localisation_s"] = float(sum(per_cycle["localisation_s"]))
    timings["per_cycle"] = {"cycle": chosen, **per_cycle}

    # Averages: the ratio of averages, as the paper's "Avg." row (6.55/9.08 = 0.72).
    avg_row = {"cycle": "all", "start_utc": "", "end_utc": "",
               "n_occultations": int(sum(r["n_occultations"] for r in rows))}
    for c in _SIGMA_COLUMNS:
        avg_row[c] = float(np.mean([r[c] for r in rows]))
    for c in "RTN":
        avg_row[f"{c}_ratio"] = avg_row[f"{c}_occ_m"] / avg_row[f"{c}_rad_m"]
    for r in rows:
        for c in "RTN":
            r[f"{c}_ratio"] = r[f"{c}_occ_m"] / r[f"{c}_rad_m"]
    for sweep in (noise_rows, shape_rows):
        for s in sorted({r["sigma"] for r in sweep}):
            sel = [r for r in sweep if r["sigma"] == s]
            sweep.append({"cycle": "all", "sigma": s,
                          **{c: float(np.mean([r[c] for r in sel]))
                             for c in ("R_m", "T_m", "N_m")}})
    for key in sorted({(r["sweep"], r["shape_model"], r["star_sigma"], r["sigma"])
                       for r in variant_rows}, key=str):
        sel = [r for r in variant_rows if (r["sweep"], r["shape_model"], r["star_sigma"],
                                            r["sigma"]) == key]
        variant_rows.append({"sweep": key[0], "shape_model": key[1], "star_sigma": key[2],
                             "cycle": "all", "sigma": key[3],
                             **{c: float(np.mean([r[c] for r in sel]))
                                for c in ("R_m", "T_m", "N_m")}})

    report.write_csv(out / "cycles.csv", rows + [avg_row], _CYCLE_COLUMNS)
    md_cols = ["cycle", "n_occultations", "R_rad_m", "R_occ_m", "R_ratio", "T_rad_m", "T_occ_m",
               "T_ratio", "N_rad_m", "N_occ_m", "N_ratio"]
    report.write_markdown(out / "cycles.md", rows + [avg_row], md_cols,
                          "Average 1σ RTN position uncertainty per science cycle [m] "
                          "(consider covariance; 'all' = mean over the cycles analysed, ratio of "
                          "averages)")
    budget_cols = [c for c in _BUDGET_COLUMNS if c not in ("cycle", "scenario", "group")]
    budget_rows += _mean_rows(budget_rows, ("scenario", "group"), budget_cols)
    report.write_csv(out / "consider_budget.csv", budget_rows, _BUDGET_COLUMNS)
    report.write_csv(out / "consider_crossings.csv", crossing_rows, _CROSSING_COLUMNS)
    media_rows += _mean_rows(media_rows, ("variant", "iono_reference_mhz", "doppler_media",
                                          "doppler_sigma_mm_s"), _SIGMA_COLUMNS)
    for r in media_rows:
        for c in "RTN":
            r[f"{c}_ratio"] = r[f"{c}_occ_m"] / r[f"{c}_rad_m"]
    report.write_csv(out / "media_variants.csv", media_rows,
                     _MEDIA_COLUMNS + [f"{c}_ratio" for c in "RTN"])
    report.write_csv(out / "sensitivity_noise.csv", noise_rows, _SWEEP_COLUMNS)
    report.write_csv(out / "sensitivity_shape.csv", shape_rows, _SWEEP_COLUMNS)
    report.write_csv(out / "sensitivity_variants.csv", variant_rows,
                     ["sweep", "shape_model", "star_sigma"] + _SWEEP_COLUMNS)
    loc_rows += _mean_rows(loc_rows, ("scenario",), LOCALISATION_COLUMNS[2:])
    report.write_csv(out / "localisation.csv", loc_rows, LOCALISATION_COLUMNS)
    if timing_rows:  # timing_model="lightcurve": both models, and their ratios
        timing_rows += _mean_rows(timing_rows, ("timing_model",), _SIGMA_COLUMNS)
        pooled = np.concatenate([records[k]["event_sigmas"] for k in chosen])
        for r in timing_rows[-2:]:  # the "all" rows: events counted and pooled over cycles
            sig = pooled if r["timing_model"] == "lightcurve" else \
                np.full(pooled.size, config.occultation_sigma_s)
            r["n_occultations"] = int(pooled.size)
            r.update(zip(_TIMING_STATS, [float(np.median(sig)), float(sig.min()),
                                         float(sig.max())] if sig.size else [float("nan")] * 3))
        for r in timing_rows:
            for c in "RTN":
                r[f"{c}_ratio"] = r[f"{c}_occ_m"] / r[f"{c}_rad_m"]
        report.write_csv(out / "timing_models.csv", timing_rows,
                         _TIMING_COLUMNS + [f"{c}_ratio" for c in "RTN"])

    if auto_rows:  # the autonomous scenario beside the batch ones
        auto_rows += _mean_rows(auto_rows, (), _AUTONOMOUS_COLUMNS[2:])
        auto_rows[-1]["n_occultations"] = int(sum(r["n_occultations"] for r in auto_rows[:-1]))
        report.write_csv(out / "autonomous.csv", auto_rows, _AUTONOMOUS_COLUMNS)

    # Figures like the paper's 4 (richest), 5 (poorest) and 6 (all cycles analysed).
    # max/min take the first cycle of a tie, as report.write_comparison does.
    richest = max(rows, key=lambda r: r["n_occultations"])
    poorest = min(rows, key=lambda r: r["n_occultations"])
    figs = {}
    for label, r in (("richest", richest), ("poorest", poorest)):
        if label == "poorest" and r["cycle"] == richest["cycle"]:
            figs[label] = figs["richest"]  # one cycle is both: one figure
            continue
        d, s = curves[r["cycle"]]
        name = (f"sigma_rtn_cycle{r['cycle']:02d}.png" if poorest["cycle"] == richest["cycle"]
                else f"sigma_rtn_cycle{r['cycle']:02d}_{label}.png")
        scen = {"radiometric": s[0], "radiometric + occultations": s[1]}
        if len(s) > 2:
            scen["autonomous (filter, occultations only)"] = s[2]
        figures.plot_sigma_rtn(out / name, d, scen,
                               f"Science cycle {r['cycle']} ({r['n_occultations']} occultations)")
        figs[label] = name
    # Days from the first *analysed* cycle's start, which the axis label names.
    start = planned[chosen[0]]["t0"]
    segs = [((np.asarray(curves[k][0]) * 86400.0 + planned[k]["t0"] - start) / 86400.0,
             curves[k][1][0], curves[k][1][1]) for k in chosen]
    figures.plot_all_cycles(out / "sigma_rtn_all_cycles.png", segs, utc_iso(start, 0)[:16])
    figs["all"] = "sigma_rtn_all_cycles.png"
    if timing_rows:
        k = richest["cycle"]
        name = f"timing_sigmas_cycle{k:02d}.png"
        figures.plot_event_sigmas(out / name, records[k]["event_sigmas"],
                                  config.occultation_sigma_s,
                                  f"Science cycle {k}: light-curve timing sigma of its "
                                  f"{records[k]['event_sigmas'].size} occultations "
                                  f"({config.frame_s * 1e3:g}-ms frames)")
        figs["timing_sigmas"] = name
    T = time.perf_counter()
    figs["localisation"] = _localisation_maps(out, loc_maps, richest, poorest, config)
    timings["localisation_s"] += time.perf_counter() - T

    timings["total_s"] = time.perf_counter() - T_all
    paper = published_results()
    commit, dirty = _git_state()
    setting = "cycles" if cycles is not None else ("full" if full else "quick")
    summary = {
        "lumiojax": __version__, "git_commit": commit, "git_dirty": dirty,
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "versions": _versions(), "xla_flags": os.environ.get("XLA_FLAGS"),
        "device": str(jax.devices()[0]), "processes": n_proc,
        "config": dataclasses.asdict(config), "setting": setting,
        "cycles_analysed": chosen,
        "science_cycles": [{"cycle": c.number, "start_utc": utc_iso(c.start, 0)[:19],
                            "end_utc": utc_iso(c.end, 0)[:19], "duration_days": c.duration_days,
                            "short": c.short,
                            "visible_occultations": planned[c.number]["visible_occultations"],
                            "candidates": planned[c.number]["candidates"]}
                           for c in reference.cycles if c.number in planned],
        "cycles": rows, "average": avg_row, "sensitivity_noise": noise_rows,
        "sensitivity_shape": shape_rows, "sensitivity_variants": variant_rows,
        "consider_budget": budget_rows, "consider_crossings": crossing_rows,
        "media_variants": media_rows, "trajectory_fit": fit_rows, "localisation": loc_rows,
        "timing_models": timing_rows, "autonomous": auto_rows, "paper": paper,
        "paper_average_ratios": {c: paper["table_big_label"]["average"][f"{c}_ratio"]
                                 for c in "RTN"},
        "figures": figs, "timings_s": timings,
        "provenance": {"ephemeris": eph.kernel_name, "catalogue": "Hipparcos 2 (ESA/CDS I/311)",
                       "earth_field": "EGM2008", "moon_field": "GL0660B",
                       "reference": reference.metadata},
    }
    summary["comparison"] = report.write_comparison(out / "comparison.md", summary)
    # Written last: "complete" marks a finished result set (an interrupted run has none, or the
    # command line's "complete": false).
    summary["complete"] = True
    report.write_json(out / "summary.json", summary)
    return summary


def _analyse_cycle(p: ArcPlan, setup: StudySetup, config: StudyConfig,
                   padding: ArcPadding) -> dict:
    """One planned cycle's part of the study: Jacobians, both scenarios' covariance, the
    consider budget and its crossings, the media variants, the localisation and the Tables 4
    and 5 sweeps. Returns the cycle's rows of each table, its σ curves, its localisation map
    and its stage timings [s], as plain numbers, strings and arrays (a process hands them to
    another by file). The sweeps run on this process's devices alone: with several processes,
    each analyses cycles of its own."""
    from ..time import utc_iso

    k, eph, clock = p.number, setup.eph, {}
    T = time.perf_counter()
    J = arc_jacobians(p, eph=eph, eo=setup.eo, catalog=setup.catalog, config=config,
                      padding=padding)
    clock["jacobians_s"] = time.perf_counter() - T
    T = time.perf_counter()
    res = analyse_arc(J, config)
    jax.block_until_ready(res.average)
    clock["covariance_s"] = time.perf_counter() - T
    n_occ = int(np.sum((J.kind == OCCULTATION) & J.mask))
    rows = [{"cycle": k, "start_utc": utc_iso(p.t0, 0)[:19], "end_utc": utc_iso(p.t1, 0)[:19],
             "n_occultations": n_occ, **_sigma_row(res)}]
    # With the light-curve timing model, the flat one beside it (the same Jacobians).
    timing_rows, event_sigmas = [], np.zeros(0)
    if config.timing_model == "lightcurve":
        real = np.asarray(J.mask)[np.asarray(J.kind) == OCCULTATION]
        event_sigmas = np.asarray(J.event_sigma_s)[real]
        flat = dataclasses.replace(config, timing_model="flat")
        for model, r, sig in (("lightcurve", res, event_sigmas),
                              ("flat", analyse_arc(J, flat),
                               np.full(event_sigmas.size, config.occultation_sigma_s))):
            stats = ([float(np.median(sig)), float(sig.min()), float(sig.max())] if sig.size
                     else [float("nan")] * 3)
            timing_rows.append({"cycle": k, "timing_model": model, "n_occultations": n_occ,
                                **dict(zip(_TIMING_STATS, stats)), **_sigma_row(r)})
    # The consider budget by parameter group, and where + occultations is above
    # radiometric-only (with the default media model, and with Table 3's ionosphere read as
    # X-band delays, where the inflation was first seen).
    T = time.perf_counter()
    budget = budget_arc(J, config, res)
    budget_rows = [{"cycle": k, **{c if c in ("scenario", "group") else f"{c}_m": v
                                   for c, v in r.items()}} for r in budget.rows()]
    crossing_rows = [{"cycle": k, "setting": "default", **r} for r in consider_crossings(budget)]
    # Analyses by (ionosphere reference, Doppler media, Doppler sigma), each done once.
    done = {(J.iono_reference_hz, J.doppler_media, config.doppler_sigma_km_s): res}

    def analysis(f_ref, dm, sd):
        if (f_ref, dm, sd) not in done:
            done[f_ref, dm, sd] = analyse_arc(
                with_media(J, iono_reference_hz=f_ref, doppler_media=dm),
                dataclasses.replace(config, doppler_sigma_km_s=sd))
        return done[f_ref, dm, sd]

    if config.iono_reference_hz != _X:
        jx = with_media(J, iono_reference_hz=_X)
        bx = budget_arc(jx, config, analysis(_X, J.doppler_media, config.doppler_sigma_km_s))
        crossing_rows += [{"cycle": k, "setting": "iono_X", **r} for r in consider_crossings(bx)]
    # The media and Doppler settings on the same Jacobians (exact: `with_media`).
    media_rows = []
    for key, f_ref, dm, sd in MEDIA_VARIANTS:
        if dm == "rate" and J.doppler_media != "rate":
            continue  # not derivable from Jacobians without media in Doppler
        r_v = analysis(f_ref, dm, sd)
        media_rows.append({"variant": key, "iono_reference_mhz": f_ref / 1e6,
                           "doppler_media": dm, "doppler_sigma_mm_s": sd * 1e6, "cycle": k,
                           **_sigma_row(r_v)})
    clock["budget_and_media_s"] = time.perf_counter() - T
    # Where a flash on the dark visible surface is placed, and how well (both scenarios'
    # consider position covariance, plus the camera's pointing error).
    T = time.perf_counter()
    loc = localise_arc(J, res, config, eph=eph)
    loc_rows = [{"cycle": k, **r} for r in loc.statistics()]
    loc_map = loc.snapshot()  # one epoch of the maps; the full arrays are dropped
    del loc
    clock["localisation_s"] = time.perf_counter() - T
    curve = ((np.asarray(res.ts) - p.t0) / 86400.0, np.asarray(res.sigma_rtn)[:, :, :3] * 1e3)
    # The autonomous scenario: the sequential filter on the occultations alone after the
    # radiometric-only batch solution at the cycle start (`study.sequential`).
    auto_rows = []
    if config.autonomous:
        T = time.perf_counter()
        a = autonomous_arc(p, J, padding, config)
        auto_rows = [{"cycle": k, "n_occultations": n_occ, **rows[0],
                      **{f"{c}_auto_m": float(a["average"][i] * 1e3) for i, c in enumerate("RTN")},
                      **{f"{c}_auto_formal_m": float(a["formal_average"][i] * 1e3)
                         for i, c in enumerate("RTN")},
                      **{f"{c}_auto_max_m": float(np.max(a["sigma_rtn"][:, i]) * 1e3)
                         for i, c in enumerate("RTN")}}]
        curve = (curve[0], np.concatenate([curve[1], a["sigma_rtn"][None, :, :3] * 1e3]))
        clock["autonomous_s"] = time.perf_counter() - T
    # Tables 4 and 5 for each modelling option (Moon shape: per-event limb / one radius; star
    # directions: Hipparcos / the paper's 3"), on the same Jacobians. Both sweeps in one vmap:
    # noise at the nominal shape sigma, then shape at the nominal noise.
    T = time.perf_counter()
    sig_t = np.concatenate([NOISE_SWEEP_S, np.full(3, config.occultation_sigma_s)])
    sig_s = np.concatenate([np.full(3, config.shape_sigma_km), SHAPE_SWEEP_KM])
    noise_rows, shape_rows, variant_rows = [], [], []
    for shape_model, star_sigma in VARIANTS:
        cfg_v = dataclasses.replace(config, shape_model=shape_model, star_sigma=star_sigma)
        sw = sweep_arc(arc_sensitivity(J, cfg_v), sig_t, sig_s, shard=jax.local_devices()) * 1e3
        default = shape_model == config.shape_model and star_sigma == config.star_sigma
        for name, sigmas, vals, unit in (("noise", NOISE_SWEEP_S, sw[:3], 1.0),
                                         ("shape", SHAPE_SWEEP_KM, sw[3:], 1e3)):
            for sv, v in zip(sigmas, vals):
                row = {"cycle": k, "sigma": sv * unit, "R_m": v[0], "T_m": v[1], "N_m": v[2]}
                variant_rows.append({"sweep": name, "shape_model": shape_model,
                                     "star_sigma": star_sigma, **row})
                if default:
                    (noise_rows if name == "noise" else shape_rows).append(row)
    clock["sweeps_s"] = time.perf_counter() - T
    return {"cycle": rows, "noise": noise_rows, "shape": shape_rows, "variants": variant_rows,
            "budget": budget_rows, "crossings": crossing_rows, "media": media_rows,
            "localisation": loc_rows, "curve": curve, "localisation_map": loc_map,
            "timing": timing_rows, "event_sigmas": event_sigmas, "autonomous": auto_rows,
            "timings": clock}


def _compile_jacobians_ahead(setup: StudySetup, numbers: Sequence[int], config: StudyConfig):
    """`jacobians.compile_ahead` for the cycles `numbers` planned together (their batch count
    and mapping grid, as `plan_cycles` and `ArcPadding.for_plans` will size them), from the
    reference's tabulated state at the first cycle's start (in the thread: only shapes matter
    there, and the exact state would compile the segment propagation a second time)."""
    cs = [setup.cycle(n) for n in numbers]
    n_grid = max(mapping_grid(c.start, c.end, config.grid_step_s).size for c in cs)
    y0 = functools.partial(setup.reference.state, cs[0].start)
    return compile_ahead(cs[0].start, cs[0].end, y0, eph=setup.eph, eo=setup.eo,
                         catalog=setup.catalog, n_batches=_batch_count(setup, numbers),
                         n_grid=n_grid, config=config)


def _batch_count(setup: StudySetup, numbers: Sequence[int]) -> int:
    """The stochastic batch count of the longest of the cycles `numbers` (`plan_cycles`)."""
    return max((batch_edges(c.start, c.end).size - 1 for c in map(setup.cycle, numbers)),
               default=0)


def _common_padding(plans: dict[int, ArcPlan], config: StudyConfig) -> ArcPadding:
    """`ArcPadding.for_plans` of every process's plans together: each process's own (zeros
    where it has none), the largest of each size over all processes (`process_allgather`; the
    rounding up commutes with the maximum)."""
    from jax.experimental import multihost_utils

    own = (dataclasses.astuple(ArcPadding.for_plans(plans.values(), config)) if plans
           else (0, 0, 0))
    every = np.asarray(multihost_utils.process_allgather(np.asarray(own, dtype=np.int64)))
    return ArcPadding(*(int(v) for v in every.reshape(-1, 3).max(axis=0)))


def _gather(out: Path, rank: int, n_proc: int, part: dict) -> list[dict] | None:
    """Every process's `part`, in process order, on process 0 (None on the others), through
    files in ``out/.processes`` (so `out` must be one folder every process sees: on separate
    hosts a shared file system), after a barrier of all processes' devices."""
    import pickle

    from jax.experimental import multihost_utils

    folder = out / ".processes"
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f"process{rank}.pkl.part"
    tmp.write_bytes(pickle.dumps(part))
    tmp.replace(folder / f"process{rank}.pkl")
    multihost_utils.sync_global_devices("lumiojax.study: every process's cycles written")
    if rank != 0:
        return None
    parts = []
    for i in range(n_proc):
        f = folder / f"process{i}.pkl"
        if not f.is_file():
            raise RuntimeError(f"process 0 cannot see process {i}'s results ({f}): with several "
                               "processes the output folder must be one folder that all of them "
                               "share (on separate hosts, a network file system)")
        parts.append(pickle.loads(f.read_bytes()))
    for f in folder.iterdir():
        f.unlink()
    folder.rmdir()
    return parts


#: File tags of the scenarios in the localisation maps' names (as the cycle table's columns).
_SCENARIO_TAGS = {"radiometric": "rad", "radiometric+occultations": "occ"}


def _localisation_maps(out: Path, maps: dict, richest: dict, poorest: dict,
                       config: StudyConfig) -> dict:
    """The localisation maps (`figures.plot_localisation_map`) of the richest and the poorest
    cycle, one file per scenario, each with the total 1σ and the orbit's part beside it, colour
    ranges shared by the two scenarios of a cycle. Returns label → scenario → file name."""
    from ..constants import R_MOON
    from ..time import utc_iso
    from . import figures

    names = {}
    one = richest["cycle"] == poorest["cycle"]
    for label, r in (("richest", richest), ("poorest", poorest)):
        k = r["cycle"]
        if label == "poorest" and one:
            names[label] = names["richest"]
            continue
        m = maps[k]
        sig, used = m["sigma"], m["used"]
        ranges = [(float(sig[:, j][:, used].min()), float(sig[:, j][:, used].max()))
                  for j in range(len(KINDS))]
        names[label] = {}
        for s_i, sc in enumerate(maps[k]["scenarios"]):
            name = (f"localisation_cycle{k:02d}_{_SCENARIO_TAGS.get(sc, sc)}.png" if one
                    else f"localisation_cycle{k:02d}_{label}_{_SCENARIO_TAGS.get(sc, sc)}.png")
            panels = {f"{sc}: total (orbit + pointing {config.pointing_sigma_arcsec:g}″)":
                      (sig[s_i, 0], ranges[0]), f"{sc}: orbit part alone": (sig[s_i, 1], ranges[1])}
            title = (f"Science cycle {k} ({r['n_occultations']} occultations), "
                     f"{utc_iso(m['t'], 0)[:16]} UTC, {m['range_km']:,.0f} km from the Moon: "
                     f"1σ localisation of a flash on the dark side (emission ≤ "
                     f"{config.localisation_max_emission_deg:g}°)")
            figures.plot_localisation_map(
                out / name, m["h"], m["v"], panels, used, m["facing"], m["graticule"], R_MOON,
                title, R_MOON * np.radians(config.localisation_grid_deg))
            names[label][sc] = name
    return names


def check_cycles(cycles, numbers) -> list[int]:
    """`cycles` as sorted ints, each one of `numbers` (the reference's cycles), else a
    `ValueError` that names the bad ones and the valid range."""
    bad = []
    for c in cycles:
        if isinstance(c, bool) or not isinstance(c, (int, np.integer)):
            bad.append(c)
    if bad:
        raise ValueError(f"science cycle numbers must be integers, got {bad}")
    unknown = sorted({int(c) for c in cycles} - set(numbers))
    if unknown:
        raise ValueError(f"no science cycles {unknown}; the reference has {min(numbers)}.."
                         f"{max(numbers)}")
    return sorted({int(c) for c in cycles})


def _git_state() -> tuple[str | None, bool | None]:
    """(commit, uncommitted changes?) of the source tree lumiojax runs from, or (None, None)
    outside a git checkout (an installed package)."""
    here = Path(__file__).parent
    try:
        run = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True,  # noqa: E731
                                        cwd=here, timeout=5)
        head = run("rev-parse", "HEAD")
        # This very file must be tracked there: an installed copy that merely sits inside some
        # other checkout (a virtual environment in a project folder) has no commit of its own.
        tracked = run("ls-files", "--error-unmatch", Path(__file__).name)
        if head.returncode != 0 or tracked.returncode != 0:
            return None, None
        status = run("status", "--porcelain", "--untracked-files=no", "--", str(here.parent))
        return head.stdout.strip() or None, bool(status.stdout.strip())
    except (OSError, subprocess.SubprocessError):
        return None, None


def _versions() -> dict[str, str | None]:
    """Python and the versions of the packages the numbers depend on."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for pkg in ("jax", "jaxlib", "diffrax", "equinox", "optimistix", "lineax", "numpy", "scipy",
                "astropy", "jplephem"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out
