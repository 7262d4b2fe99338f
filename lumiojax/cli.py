"""The ``lumiojax`` command line.

``lumiojax summary`` prints the environment of the LUMIO period: the ephemeris window, the
Earth–Moon geometry, the Earth-orientation tables and their extrapolation, the Moon's frame, and
LUMIO's CR3BP halo member. It writes the same numbers to ``--out/summary.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time as _time
from datetime import UTC
from pathlib import Path

__all__ = ["main"]


def _summary(args) -> int:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from tqdm import tqdm

    from . import __version__, frames, time as ljt
    from .ephemeris import Ephemeris
    from .lumio import BASELINE

    out: dict = {"lumiojax": __version__, "device": str(jax.devices()[0])}
    steps = tqdm(total=4, desc="summary", disable=not args.progress)
    t0, t1 = ljt.tdb(BASELINE.start_utc), ljt.tdb(BASELINE.end_utc)
    eph = Ephemeris.default()
    ts = jnp.linspace(t0, t1, 2000)
    em = np.asarray(jax.jit(jax.vmap(lambda t: eph.position("moon", t, "earth")))(ts))
    d = np.linalg.norm(em, axis=1)
    out["period"] = {"start_utc": BASELINE.start_utc, "end_utc": BASELINE.end_utc,
                     "start_tdb_s": t0, "end_tdb_s": t1}
    out["ephemeris"] = {"kernel": eph.kernel_name, "window_utc": [ljt.utc_iso(eph.t_start, 0),
                        ljt.utc_iso(eph.t_stop, 0)], "bodies": list(eph.bodies)}
    out["earth_moon_distance_km"] = {"min": float(d.min()), "max": float(d.max())}
    steps.update()

    eo = frames.EarthOrientation.build(eph.t_start, eph.t_stop)
    R = np.asarray(jax.jit(jax.vmap(lambda t: frames.itrs_to_gcrs(eo, t)))(ts))
    orth = float(np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)).max())
    out["earth_orientation"] = {"iers_predictions_end": eo.predictions_end,
                                "itrs_to_gcrs_orthonormality": orth}
    steps.update()

    pa = jax.jit(jax.vmap(lambda t: frames.moon_pa_rotation(eph, t)))(ts)
    iau = jax.jit(jax.vmap(frames.moon_pa_rotation_iau))(ts)
    cosang = (np.einsum("nij,nij->n", np.asarray(pa), np.asarray(iau)) - 1.0) / 2.0
    ang = np.degrees(np.arccos(np.clip(cosang, -1, 1))) * 3600.0
    out["moon_frame"] = {"model": "DE421 librations (principal axes)",
                         "iau_fallback_max_diff_arcsec": float(ang.max())}
    steps.update()

    from .trajectory.halo import lumio_halo

    halo = lumio_halo()
    amp = halo.amplitudes_km()
    ax, ay, az = (float(amp[k]) for k in ("Ax", "Ay", "Az"))
    out["cr3bp_halo"] = {"jacobi_lumio_convention": 3.09, "period_days": float(halo.period_days),
                         "amplitudes_km": {"x": ax, "y": ay, "z": az}}
    steps.update()
    steps.close()

    print(f"lumiojax {__version__} on {out['device']}")
    print(f"LUMIO period      {BASELINE.start_utc} .. {BASELINE.end_utc} UTC "
          f"(TDB s {t0:.0f} .. {t1:.0f})")
    print(f"Ephemeris         {eph.kernel_name}, loaded {out['ephemeris']['window_utc'][0]} .. "
          f"{out['ephemeris']['window_utc'][1]}")
    print(f"Earth-Moon dist.  {d.min():,.0f} .. {d.max():,.0f} km")
    print(f"Earth orientation IAU 2006/2000A; IERS predictions end {eo.predictions_end} "
          f"(extrapolated after); orthonormal to {orth:.1e}")
    print("Moon frame        DE421 principal axes; IAU fallback differs by "
          f"<= {ang.max():.1f} arcsec")
    print(f"CR3BP L2 halo     C = 3.09 (LUMIO convention): period {halo.period_days:.3f} d, "
          f"Ax/Ay/Az = {ax:,.0f}/{ay:,.0f}/{az:,.0f} km")
    outdir = Path(args.out)
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "summary.json").write_text(json.dumps(out, indent=2))
    print(f"written           {outdir / 'summary.json'}")
    return 0


def _reference_hz(text: str) -> float:
    """--iono-reference: S, X or a frequency in MHz, to Hz."""
    from .measurements.media import S_BAND_REFERENCE_HZ, X_BAND_REFERENCE_HZ

    bands = {"S": S_BAND_REFERENCE_HZ, "X": X_BAND_REFERENCE_HZ}
    if text.upper() in bands:
        return bands[text.upper()]
    try:
        mhz = float(text)
    except ValueError:
        mhz = float("nan")
    if not (mhz > 0 and mhz < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r}: give S, X or a positive frequency in MHz")
    return mhz * 1e6


def _positive(unit: str, zero: bool = False):
    """An argparse type: a finite number > 0 (>= 0 with `zero`) in `unit`."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (math.isfinite(v) and (v >= 0 if zero else v > 0)):
            need = "zero or positive" if zero else "positive"
            raise argparse.ArgumentTypeError(f"must be a {need}, finite number [{unit}], got "
                                             f"{text}")
        return v

    return parse


def _at_least_one(what: str, below: str):
    """An argparse type: an integer >= 1; `what` names it in the error for a non-integer,
    `below` (with ``{v}``) is the error for one below 1."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(below.format(v=v))
        return v

    return parse


#: An argparse type: a science cycle number.
_cycle_number = _at_least_one("a cycle number (an integer)", "cycle numbers start at 1, got {v}")
#: An argparse type: a number of processes.
_process_count = _at_least_one("a number of processes", "at least one process, got {v}")




def _doppler_sigma_km_s(args) -> float:
    """The Doppler sigma [km/s of one-way-equivalent range rate] from --doppler-sigma [mm/s] or
    --doppler-sigma-hz (two-way X-band: Δf = 2 f_down ρ̇ / c)."""
    if args.doppler_sigma_hz is not None:
        from .measurements.doppler import hz_to_range_rate

        return float(hz_to_range_rate(args.doppler_sigma_hz))
    return args.doppler_sigma * 1e-6


class UsageError(Exception):
    """A bad command-line input: `main` prints it argparse-style and exits with code 2."""


#: The files `lumiojax study` writes (what ``--force`` clears, and nothing else).
STUDY_FILES = ("cycles.csv", "cycles.md", "consider_budget.csv", "consider_crossings.csv",
               "media_variants.csv", "sensitivity_noise.csv", "sensitivity_shape.csv",
               "sensitivity_variants.csv", "localisation.csv", "timing_models.csv",
               "autonomous.csv",
               "trajectory_fit.csv", "comparison.md", "summary.json")
_STUDY_PATTERNS = ("sigma_rtn_*.png", "localisation_cycle*.png", "timing_sigmas_cycle*.png",
                   ".*.part")


def _own_files(out: Path) -> list[Path]:
    found = [out / n for n in STUDY_FILES if (out / n).is_file()]
    for pattern in _STUDY_PATTERNS:
        found += sorted(f for f in out.glob(pattern) if f.is_file())
    return found


def _prepare_out(out: Path, force: bool) -> None:
    """Refuse an output folder that holds anything unless `force` (which removes this tool's own
    files only), and check that it can be written, before any expensive work."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: is a file, not a folder; give a folder path")
    if out.is_dir():
        entries = sorted(e.name for e in out.iterdir())
        if entries and not force:
            shown = ", ".join(entries[:6]) + (" ..." if len(entries) > 6 else "")
            raise UsageError(f"--out {out}: the folder is not empty ({shown}); give a new "
                             "folder, or --force to replace this tool's own files there")
        if force:
            others = sorted(set(entries) - {f.name for f in _own_files(out)})
            if others:
                raise UsageError(f"--out {out}: --force clears only lumiojax's own files, and "
                                 f"the folder also holds {', '.join(others[:6])}; give a new "
                                 "folder")
            for f in _own_files(out):
                f.unlink()
    parent = out if out.exists() else next((p for p in out.parents if p.exists()), Path("."))
    if not parent.is_dir():
        raise UsageError(f"--out {out}: cannot write there ({parent} is not a folder); give a "
                         "folder you can write to")
    # Try it: create the folder and a probe file (permissions alone do not tell, e.g. as root
    # on a read-only file system).
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".lumiojax_write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise UsageError(f"--out {out}: cannot write there ({e.strerror or e}); give a folder "
                         "you can write to") from None


def _mark_incomplete(out: Path, reason: str) -> None:
    """An interrupted run's marker: ``summary.json`` with ``"complete": false`` (a finished run
    writes its own, last, with ``"complete": true``)."""
    if out.is_dir() and not (out / "summary.json").exists():
        from datetime import datetime

        (out / "summary.json").write_text(json.dumps(
            {"complete": False, "reason": reason,
             "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
             "files": sorted(f.name for f in out.iterdir())}, indent=1))


def _study(args) -> int:
    from .study import StudyConfig, run_study

    try:
        cfg = StudyConfig(occultation_sigma_s=args.occultation_sigma,
                          shape_model=args.shape_model, shape_sigma_km=args.shape_sigma / 1e3,
                          star_sigma=args.star_sigma, doppler_sigma_km_s=_doppler_sigma_km_s(args),
                          iono_reference_hz=args.iono_reference, doppler_media=args.doppler_media,
                          pass_placement=args.pass_placement,
                          pass_max_shift_h=args.pass_max_shift, timing_model=args.timing_model,
                          frame_s=args.frame_time, pointing_sigma_arcsec=args.pointing_sigma,
                          localisation_step_s=args.localisation_step * 3600.0,
                          autonomous=args.autonomous)
    except ValueError as e:
        raise UsageError(str(e)) from None
    reference = None
    if args.trajectory is not None:
        from .trajectory.external import ExternalReference, read_trajectory

        span = [None, None] if args.span is None else args.span
        table = read_trajectory(
            args.trajectory, format=args.trajectory_format, naif_id=args.naif_id, t0=span[0],
            t1=span[1], step=args.spk_step, frame=args.frame, time_scale=args.time_scale,
            time_format=args.time_format, units=args.units, center=args.center,
            columns=args.columns)
        from .time import tdb

        reference = ExternalReference.from_table(
            table, degree_earth=cfg.degree_earth, degree_moon=cfg.degree_moon,
            t_start=None if args.span is None else tdb(span[0]),
            t_stop=None if args.span is None else tdb(span[1]))
        print(f"trajectory {table.source}: {len(table)} states, {len(reference.cycles)} science "
              f"cycles in {reference.metadata['period_utc'][0]} .. "
              f"{reference.metadata['period_utc'][1]}")
    if reference is None:
        from .lumio import reference_trajectory

        reference = reference_trajectory(progress=args.progress)
    if args.cycles is not None:
        from .study.run import check_cycles

        try:
            check_cycles(args.cycles, [c.number for c in reference.cycles])
        except ValueError as e:
            raise UsageError(f"--cycles: {e}") from None
    out = Path(args.out)
    rank = args.process_id or 0
    if rank == 0:  # the one that writes (the others' parts go there at the end)
        _prepare_out(out, args.force)
    try:
        s = run_study(out, full=args.full, cycles=args.cycles, config=cfg,
                      progress=args.progress, reference=reference)
    except KeyboardInterrupt:
        if rank == 0:
            _mark_incomplete(out, "interrupted by the user (Ctrl-C)")
        print(f"\ninterrupted: the partial results in {out} are marked incomplete "
              "(summary.json: \"complete\": false)", file=sys.stderr)
        return 130
    if rank != 0:
        print(f"process {rank} of {s['processes']}: analysed cycles {s['cycles_analysed']}; "
              f"process 0 writes the results in {args.out}")
        return 0
    a, paper = s["average"], s["paper_average_ratios"]
    print(f"science cycles: {len(s['science_cycles'])}; analysed: {s['cycles_analysed']}")
    print(f"{'cycle':>6} {'occ':>5} {'R rad':>8} {'R occ':>8} {'T rad':>8} {'T occ':>8} "
          f"{'N rad':>8} {'N occ':>8}   [m]")
    for r in s["cycles"] + [a]:
        print(f"{r['cycle']!s:>6} {r['n_occultations']:>5} {r['R_rad_m']:8.2f} {r['R_occ_m']:8.2f} "
              f"{r['T_rad_m']:8.2f} {r['T_occ_m']:8.2f} {r['N_rad_m']:8.2f} {r['N_occ_m']:8.2f}")
    print("average ratios occ/rad  R {:.2f}  T {:.2f}  N {:.2f}   (paper: {:.2f} {:.2f} {:.2f})"
          .format(a["R_ratio"], a["T_ratio"], a["N_ratio"], paper["R"], paper["T"], paper["N"]))
    for r in s.get("autonomous", []):
        if r["cycle"] == "all":
            print(f"autonomous (filter, occultations only): R/T/N {r['R_auto_m']:.2f} "
                  f"{r['T_auto_m']:.2f} {r['N_auto_m']:.2f} m")
    for r in s.get("timing_models", []):
        if r["cycle"] == "all":
            print(f"timing model {r['timing_model']:>10}: event sigma median "
                  f"{r['event_sigma_median_s']:.3g} s; R/T/N occ {r['R_occ_m']:.2f} "
                  f"{r['T_occ_m']:.2f} {r['N_occ_m']:.2f} m")
    print(f"results in {args.out}: cycles.csv, cycles.md, consider_budget.csv, "
          "consider_crossings.csv, media_variants.csv, sensitivity_noise.csv, "
          "sensitivity_shape.csv, sensitivity_variants.csv, localisation.csv, comparison.md "
          "(vs the paper), "
          "summary.json, PNG figures")
    return 0


def _join_processes(args) -> None:
    """`jax.distributed.initialize` from ``--coordinator``, ``--num-processes`` and
    ``--process-id`` (all three or none), before any JAX computation."""
    given = [args.coordinator, args.num_processes, args.process_id]
    if all(v is None for v in given):
        return
    if any(v is None for v in given):
        raise UsageError("several processes need all three of --coordinator HOST:PORT, "
                         "--num-processes N and --process-id I")
    host, _, port = args.coordinator.rpartition(":")
    if not host or not port.isdigit():
        raise UsageError(f"--coordinator {args.coordinator}: give HOST:PORT, e.g. "
                         "localhost:8476")
    if not 0 <= args.process_id < args.num_processes:
        raise UsageError(f"--process-id {args.process_id}: must be in 0 .. "
                         f"{args.num_processes - 1} for --num-processes {args.num_processes}")
    if args.num_processes == 1:
        return
    import jax

    jax.distributed.initialize(coordinator_address=args.coordinator,
                               num_processes=args.num_processes, process_id=args.process_id)


_NO_CACHE_HELP = ("do not read or write JAX's persistent compilation cache (by default in the "
                  "user cache folder, or $LUMIOJAX_CACHE_DIR; see lumiojax.compilation_cache)")


def main(argv=None) -> int:
    """Entry point of the ``lumiojax`` command."""
    from .lumio import BASELINE  # the paper's numbers (standard library only: a light import)

    parser = argparse.ArgumentParser(
        prog="lumiojax",
        description="Differentiable orbit determination with stellar occultations for LUMIO "
        "(Earth-Moon L2), reproducing AAS 25-744.",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"lumiojax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("summary", help="print the ephemeris, frames and halo summary of the "
                       "LUMIO period (and write summary.json)")
    p.add_argument("--out", default="results/summary", help="output folder (default: %(default)s)")
    p.add_argument("--no-cache", dest="cache", action="store_false", help=_NO_CACHE_HELP)
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="hide progress bars")
    p.set_defaults(func=_summary)
    q = sub.add_parser(
        "study",
        help="reproduce the paper: per-cycle RTN uncertainty, radiometric-only vs "
        "+occultations, timing-noise and Moon-shape sweeps (quick setting by default)",
        description="Runs the covariance analysis of AAS 25-744 on lumiojax's LUMIO reference "
        "orbit (shipped with the package: 22 science cycles, 2027-09 .. 2029-03). Every cycle "
        "is planned (tracking passes, occultations of V < 6 stars); the quick default then "
        "analyses three (richest, poorest and median in occultations, ~1.5 min on 2 cores, "
        "under 1 min with a warm compilation cache), --full all 22 (~6 min, ~4 min warm). "
        "Results go to --out: cycles.csv/.md (the paper's per-cycle "
        "table), sensitivity_noise/shape.csv (Tables 4 and 5), sensitivity_variants.csv (both "
        "Moon-shape models x both star sigmas), comparison.md (side by side with the paper), "
        "summary.json (every number, configuration, provenance) and PNG figures.",
    )
    q.add_argument("--full", action="store_true", help="analyse every science cycle")
    q.add_argument("--cycles", type=_cycle_number, nargs="+", help="analyse these cycle numbers")
    q.add_argument("--out", default="results/study", help="output folder, new or empty "
                   "(default: %(default)s)")
    q.add_argument("--force", action="store_true", help="write into a folder that holds an "
                   "earlier study, replacing its files (lumiojax's own files only)")
    q.add_argument("--occultation-sigma", type=_positive("s"),
                   default=BASELINE.occultation_sigma_s,
                   help="occultation timing noise [s] (paper: %(default)s)")
    q.add_argument("--timing-model", choices=("flat", "lightcurve"), default="flat",
                   help="occultation timing noise: one sigma for every event (flat, default: "
                   "--occultation-sigma) or each event's own from its diffraction light curve "
                   "in LUMIO-Cam's frames (lightcurve; both then reported, timing_models.csv)")
    q.add_argument("--frame-time", type=_positive("s"), default=0.06,
                   help="LUMIO-Cam's frame time for --timing-model lightcurve [s] (default "
                   "%(default)s)")
    q.add_argument("--autonomous", action="store_true",
                   help="add the autonomous scenario: a sequential (Schmidt-Kalman) filter on "
                   "the occultation times alone after the radiometric-only batch solution at "
                   "each cycle's start (autonomous.csv, comparison.md, the sigma figures)")
    q.add_argument("--pointing-sigma", type=_positive("arcsec"), default=10.0,
                   help="impact-flash localisation: LUMIO-Cam's 1-sigma pointing knowledge per "
                   "camera axis [arcsec] (default %(default)s, an assumption: no LUMIO figure is "
                   "public)")
    q.add_argument("--localisation-step", type=_positive("h"), default=6.0,
                   help="impact-flash localisation: hours between the epochs mapped (default "
                   "%(default)s; the mapping grid's step, 1/6 h, maps every epoch, ~36x the time)")
    q.add_argument("--shape-model", choices=("limb", "radius"), default="limb",
                   help="Moon-shape error: independent limb height per event (default) or one "
                   "solve-for radius per arc (the paper's Table 3)")
    q.add_argument("--shape-sigma", type=_positive("m"), default=BASELINE.sigma_moon_radius_m,
                   help="Moon-shape sigma [m] (paper: %(default)s)")
    q.add_argument("--star-sigma", choices=("hipparcos", "paper"), default="hipparcos",
                   help="star-direction consider sigmas: Hipparcos' own (default) or the "
                   "paper's 8.54e-4 deg")
    dop = q.add_mutually_exclusive_group()
    dop.add_argument("--doppler-sigma", type=_positive("mm/s"),
                     default=BASELINE.doppler_sigma_mm_s,
                     help="Doppler noise [mm/s] of the one-way-equivalent range rate at 60 s "
                     "(default %(default)s; the paper's 2.8e-3 Hz is 0.05)")
    dop.add_argument("--doppler-sigma-hz", type=_positive("Hz"), default=None,
                     help="Doppler noise as an X-band two-way frequency [Hz] (2.8e-3 is the "
                     "paper's), converted by Δf = 2 f ρ̇/c")
    q.add_argument("--iono-reference", type=_reference_hz, default="S",
                   help="frequency the ionosphere's zenith delays and Table 3 sigmas refer to: "
                   "S (2295 MHz, the convention of media calibrations; default), X (8.4 GHz) "
                   "or a value in MHz")
    q.add_argument("--doppler-media", choices=("rate", "none"), default="rate",
                   help="media in Doppler as the delay change over the count (default) or not "
                   "at all (range rows only)")
    q.add_argument("--pass-placement", choices=("best_elevation", "culmination", "nearest"),
                   default="best_elevation",
                   help="where each tracking pass goes within the allowed shift: highest minimum "
                   "elevation (default), centred on culmination, or the nearest fully visible "
                   "window (the earlier rule)")
    q.add_argument("--pass-max-shift", type=_positive("h", zero=True), default=12.0,
                   help="largest shift of a pass from its nominal window [h] (default 12)")
    t = q.add_argument_group("trajectory file", "run the study on a trajectory read from a "
                             "file instead of lumiojax's LUMIO reference: per science cycle the "
                             "force model is fitted to it (initial state, SRP scale)")
    t.add_argument("--trajectory", metavar="FILE",
                   help="a CCSDS OEM (KVN/XML), a spacecraft SPK (.bsp) or a plain state table")
    t.add_argument("--trajectory-format", choices=("auto", "oem", "spk", "table"),
                   default="auto", help="file format (default: by extension)")
    t.add_argument("--span", nargs=2, metavar=("START", "END"),
                   help="restrict the period (UTC, ISO); required for an SPK")
    t.add_argument("--naif-id", type=int, help="the spacecraft's NAIF id (SPK)")
    t.add_argument("--spk-step", type=float, default=3600.0,
                   help="SPK sampling step [s] (default %(default)s)")
    t.add_argument("--frame", choices=("icrf", "gcrf", "j2000", "eme2000"),
                   help="state table: frame (j2000/eme2000 get the IAU 2000 frame bias)")
    t.add_argument("--time-scale", choices=("tdb", "tt", "utc", "tai"),
                   help="state table: time scale of the epochs")
    t.add_argument("--time-format", choices=("seconds_past_j2000", "mjd", "jd", "iso"),
                   help="state table: format of the epochs")
    t.add_argument("--units", choices=("km,km/s", "m,m/s"), default="km,km/s",
                   help="state table: units (default %(default)s)")
    t.add_argument("--center", choices=("earth", "moon", "emb"), default="earth",
                   help="state table: centre of the states (default %(default)s)")
    t.add_argument("--columns", type=int, nargs=7, metavar="I",
                   help="state table: column indices (from 0) of epoch, x, y, z, vx, vy, vz")
    q.add_argument("--no-cache", dest="cache", action="store_false", help=_NO_CACHE_HELP)
    q.add_argument("--no-progress", dest="progress", action="store_false",
                   help="hide progress bars")
    m = q.add_argument_group(
        "several processes", "start the same command in every process, each with its own "
        "--process-id: the processes join through jax.distributed, each analyses its share of "
        "the cycles, process 0 writes the merged results to --out (one folder all of them see)")
    m.add_argument("--coordinator", metavar="HOST:PORT",
                   help="process 0's address and a free port (e.g. localhost:8476 on one host)")
    m.add_argument("--num-processes", type=_process_count, metavar="N",
                   help="how many processes take part")
    m.add_argument("--process-id", type=int, metavar="I", help="this process: 0 .. N-1")
    q.set_defaults(func=_study)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    start = _time.perf_counter()
    try:
        if args.command == "study":
            _join_processes(args)
        if args.cache:
            from . import compilation_cache

            try:
                folder = compilation_cache.enable()
            except ValueError as e:
                raise UsageError(str(e)) from None
            if folder is not None:
                print(f"compilation cache: {folder} (--no-cache or {compilation_cache.ENV_OFF}=1 "
                      "turns it off)")
        rc = args.func(args)
    except UsageError as e:
        parser.exit(2, f"{parser.prog} {args.command}: error: {e}\n")
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return 130
    print(f"done in {_time.perf_counter() - start:.1f} s")
    return rc


if __name__ == "__main__":
    sys.exit(main())
