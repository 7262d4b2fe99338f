"""Studies on any trajectory: read a spacecraft trajectory from a file, fit the force model to it.

**Readers** (host-side, numpy; every time-scale conversion by astropy, through `lumiojax.time`):

- `read_oem`: a CCSDS Orbit Ephemeris Message (KVN or XML) through the PyPI package ``oem``;
- `read_spk`: a spacecraft SPK kernel sampled on a grid (wraps
  `lumiojax.trajectory.reference.load_spk_trajectory`, jplephem);
- `read_state_table`: a plain text / CSV table of epoch + 6 state columns whose frame, time
  scale, time format and units are declared by the caller.

Each returns a `StateTable`: epochs [TDB s past J2000] and **geocentric ICRF** states
[km, km/s], with the file's name, its sha256 and what was done to it (`meta`). Frames: ICRF and
GCRF are taken as they are (GCRS axes are ICRS axes; the relativistic scale difference is not
a rotation and is neglected), EME2000 / J2000 (the mean equator and equinox of J2000.0) is
rotated to ICRF by the IAU 2000 frame bias (`frame_bias_matrix`, ~23 mas: ~45 m at LUMIO's
400 000 km). Centres other than the Earth (the Moon, the Earth–Moon barycentre) are shifted to
the geocentre with the DE ephemeris (`lumiojax.ephemeris.Ephemeris`).

**Trajectory.** `FileTrajectory` implements `lumiojax.protocols.TrajectoryLike` (`t0`, `t1`,
`state(t)`; also `states(ts)`, `position(t)`): a piecewise cubic Hermite interpolant of the file's
positions and velocities on its own (possibly non-uniform) epochs, jittable and vmappable.

**Fit.** `fit_arc` fits the project's force model (`Dynamics.lumio`) to the file over one arc:
the initial state and the SRP scale by nonlinear least squares (`optimistix`), with the
Jacobian from the variational equations (`lumiojax.propagation.state_jacobian`) fed to the
solver through a `jax.custom_jvp`. `ExternalReference` turns a file into what `lumiojax.study`
needs from a reference (science cycles, `dynamics`, `exact_state`, `metadata`), the state at a
cycle start being the fitted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import time as _time
import warnings
from collections.abc import Sequence
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from .. import checks
from ..constants import DAY, JD_J2000
from ..dynamics import Dynamics
from ..ephemeris import Ephemeris
from ..propagation import SolverOptions, propagate_states, state_jacobian
from ..protocols import identity_hash
from ..time import tdb, utc_iso
from .arcs import SHORT_CYCLE_DAYS, ScienceCycle, find_science_cycles, sun_phase_angle

__all__ = [
    "StateTable",
    "FileTrajectory",
    "ArcFit",
    "ExternalReference",
    "read_oem",
    "read_spk",
    "read_state_table",
    "read_trajectory",
    "FORMATS",
    "frame_bias_matrix",
    "fit_arc",
    "fit_arcs",
    "FIT_OPTIONS",
]

#: Centres a file may use, with the `Ephemeris` body that shifts them to the geocentre.
_CENTERS = {
    "earth": "earth",
    "moon": "moon",
    "emb": "emb",
    "earth-moon barycenter": "emb",
    "earth moon barycenter": "emb",
    "earth-moon barycentre": "emb",
}
_FRAMES = {"icrf": "icrf", "gcrf": "icrf", "eme2000": "eme2000", "j2000": "eme2000"}
_SCALES = ("tdb", "tt", "utc", "tai")
_TIME_FORMATS = ("seconds_past_j2000", "mjd", "jd", "iso")
_UNITS = {"km,km/s": 1.0, "m,m/s": 1e-3}
#: Days of ephemeris margin around a file's span (centre shifts, fits that start at its ends).
_EPH_MARGIN_DAYS = 2.0
#: Integrator settings of the force-model fits (`fit_arc`, `ExternalReference`): rtol = atol =
#: 1e-10 (the fit's noise floor, see `fit_arc`), dt0 60 s, a budget of 16 384 steps.
FIT_OPTIONS = SolverOptions(rtol=1e-10, atol=1e-10, max_steps=16384)


# =================================================================================================
# The table every reader returns
# =================================================================================================
@dataclasses.dataclass(frozen=True, eq=False)
class StateTable:
    """States read from a file: epochs [TDB s past J2000] and geocentric ICRF states.

    **Fields:**

    - `epochs`: (n,) TDB seconds past J2000, strictly increasing.
    - `states`: (n, 6) geocentric ICRF position [km] and velocity [km/s].
    - `source`: the file's name.
    - `meta`: what the reader found and did (reader, sha256, frame, centre, time system,
      segments, frame bias, centre shift; JSON-serialisable).

    The arrays are read-only copies. `trajectory()` gives the interpolating `FileTrajectory`.
    """

    epochs: np.ndarray
    states: np.ndarray
    source: str
    meta: dict

    def __post_init__(self):
        ep = np.array(self.epochs, dtype=np.float64)
        st = np.array(self.states, dtype=np.float64)
        if ep.ndim != 1 or ep.size < 2 or st.shape != (ep.size, 6):
            raise ValueError(
                f"{self.source}: need >= 2 epochs (n,) and states (n, 6), got {ep.shape} and "
                f"{st.shape}"
            )
        if not (np.all(np.isfinite(ep)) and np.all(np.isfinite(st))):
            raise ValueError(f"{self.source}: epochs and states must be finite")
        bad = np.nonzero(np.diff(ep) <= 0)[0]
        if bad.size:
            k = int(bad[0])
            raise ValueError(
                f"{self.source}: epochs must be strictly increasing; epoch {k + 1} "
                f"({ep[k + 1]!r} s TDB) does not follow epoch {k} ({ep[k]!r} s TDB)"
            )
        ep.flags.writeable = False
        st.flags.writeable = False
        object.__setattr__(self, "epochs", ep)
        object.__setattr__(self, "states", st)
        object.__setattr__(self, "meta", dict(self.meta))

    def __len__(self) -> int:
        return int(self.epochs.size)

    @property
    def t0(self) -> float:
        """First epoch [TDB s]."""
        return float(self.epochs[0])

    @property
    def t1(self) -> float:
        """Last epoch [TDB s]."""
        return float(self.epochs[-1])

    def select(self, t0: float, t1: float) -> StateTable:
        """The rows with epochs in ``[t0, t1]`` [TDB s] (at least two)."""
        sel = (self.epochs >= t0) & (self.epochs <= t1)
        if sel.sum() < 2:
            raise ValueError(
                f"{self.source}: fewer than two epochs in [{t0}, {t1}] s TDB; the file covers "
                f"{_span_text(self.t0, self.t1)}"
            )
        return StateTable(self.epochs[sel], self.states[sel], self.source,
                          {**self.meta, "selected_tdb_s": [float(t0), float(t1)]})

    def trajectory(self) -> FileTrajectory:
        """The cubic Hermite `FileTrajectory` through these states."""
        return FileTrajectory(self.epochs, self.states, source=self.source)


def _span_text(t0: float, t1: float) -> str:
    return f"[{t0:.3f}, {t1:.3f}] s TDB ({utc_iso(t0, 0)} .. {utc_iso(t1, 0)} UTC)"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _existing(path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no trajectory file at {path}")
    return path


# =================================================================================================
# Frames, centres and time scales (host-side)
# =================================================================================================
def frame_bias_matrix() -> np.ndarray:
    r"""The IAU 2000 frame bias $B$: ICRS (GCRS) → mean equator and equinox of J2000.0 (EME2000).

    $B = R_1(-\delta\epsilon_0)\,R_2(\delta\psi_0 \sin\epsilon_0)\,R_3(d\alpha_0)$ with the
    offsets of ``erfa.bi00`` ($\delta\psi_0 = -41.775$ mas, $\delta\epsilon_0 = -6.8192$ mas,
    $d\alpha_0 = -14.6$ mas) and $\epsilon_0 = 84381.448''$: a rotation by ~23 mas (~45 m at
    400 000 km). An EME2000 vector $x$ is $B^\mathsf{T} x$ in ICRF.

    **Returns:**

    The (3, 3) rotation matrix (numpy).
    """
    import erfa

    dpsibi, depsbi, dra0 = erfa.bi00()
    eps0 = 84381.448 / 3600.0 * math.pi / 180.0
    return erfa.rx(-depsbi, erfa.ry(dpsibi * math.sin(eps0), erfa.rz(dra0, np.eye(3))))


def _to_icrf(states: np.ndarray, frame: str) -> np.ndarray:
    if frame == "icrf":
        return states
    B = frame_bias_matrix()
    # x_icrf = Bᵀ x_eme2000 for position and velocity alike (B is constant).
    return np.concatenate([states[:, :3] @ B, states[:, 3:] @ B], axis=1)


def _default_ephemeris(epochs: np.ndarray) -> Ephemeris:
    return Ephemeris.default(float(epochs[0]) - _EPH_MARGIN_DAYS * DAY,
                             float(epochs[-1]) + _EPH_MARGIN_DAYS * DAY)


def _to_geocentre(epochs, states, center: str, eph: Ephemeris | None, source: str):
    # Returns (states, ephemeris name or None); `center` is a key of _CENTERS' values.
    if center == "earth":
        return states, None
    eph = _default_ephemeris(epochs) if eph is None else eph
    if epochs[0] < eph.t_start or epochs[-1] > eph.t_stop:
        raise ValueError(
            f"{source}: shifting the centre {center!r} to the Earth needs the ephemeris over "
            f"{_span_text(epochs[0], epochs[-1])}, but {eph.kernel_name} is loaded over "
            f"{_span_text(eph.t_start, eph.t_stop)}; pass eph=Ephemeris.default(t_start, t_stop) "
            "covering the file"
        )
    shift = jax.jit(jax.vmap(lambda t: eph.state(center, t, "earth")))(jnp.asarray(epochs))
    return states + np.asarray(shift), eph.kernel_name


def _choice(value, table, what: str, source: str):
    key = str(value).strip().lower()
    if key not in table:
        allowed = sorted(set(table)) if isinstance(table, dict) else list(table)
        raise ValueError(f"{source}: unsupported {what} {value!r}; supported: {allowed}")
    return table[key] if isinstance(table, dict) else key


def _time_to_tdb(values, scale: str, fmt: str, source: str) -> np.ndarray:
    """Epochs in a declared scale and format → TDB seconds past J2000 (astropy)."""
    from astropy.time import Time

    if fmt == "iso":
        try:
            t = Time(list(values), scale=scale)
        except ValueError as err:
            raise ValueError(f"{source}: epochs not readable as ISO dates ({err})") from err
        return np.atleast_1d(tdb(t))
    v = np.asarray(values, dtype=np.float64)
    if fmt == "seconds_past_j2000":
        if scale == "tdb":
            return v.copy()  # the internal time itself: no conversion, no rounding
        if scale == "utc":
            raise ValueError(
                f"{source}: 'seconds_past_j2000' in UTC is ambiguous across leap seconds; "
                "give UTC epochs as 'iso', 'mjd' or 'jd'"
            )
        # Seconds past JD 2451545.0 of the declared scale, as a two-part JD (whole days first).
        d = np.floor(v / DAY)
        t = Time(JD_J2000 + d, (v - d * DAY) / DAY, format="jd", scale=scale)
    elif fmt == "mjd":
        d = np.floor(v)
        t = Time(2400000.5 + d, v - d, format="jd", scale=scale)
    else:  # jd
        d = np.floor(v)
        t = Time(d, v - d, format="jd", scale=scale)
    return np.atleast_1d(tdb(t))


# =================================================================================================
# Readers
# =================================================================================================
def read_oem(path: str | os.PathLike, *, eph: Ephemeris | None = None) -> StateTable:
    """Read a CCSDS Orbit Ephemeris Message (KVN, or XML) into geocentric ICRF states.

    Parsed with the PyPI package ``oem`` (`oem.OrbitEphemerisMessage`); epochs are converted from
    the message's TIME_SYSTEM to TDB with astropy (`lumiojax.time.tdb`). Segments are sorted by
    start time and concatenated; an epoch repeated at a segment boundary keeps the later
    segment's state (recorded in `meta`). Accelerations and covariances are ignored.

    Supported metadata: CENTER_NAME EARTH, MOON, EARTH-MOON BARYCENTER (shifted to the
    geocentre with `eph`); REF_FRAME ICRF, GCRF (taken as ICRF) and EME2000 (rotated by the
    IAU 2000 frame bias, ~23 mas, `frame_bias_matrix`); TIME_SYSTEM TDB, TT, UTC, TAI.
    Anything else is a `ValueError` naming the field, its value and what is supported.

    **Arguments:**

    - `path`: the OEM file.
    - `eph`: ephemeris for a centre shift (default: DE421 over the file's span ± 2 days).

    **Returns:**

    A `StateTable` (TDB s; km, km/s; geocentric ICRF).
    """
    try:
        from oem import OrbitEphemerisMessage
    except ImportError as err:  # pragma: no cover - the package is a dependency of this reader
        raise ImportError(
            "read_oem needs the PyPI package 'oem' (CCSDS OEM reader): pip install oem"
        ) from err
    import oem as oem_pkg

    path = _existing(path)
    name = path.name
    try:
        with warnings.catch_warnings():
            # The package falls back to datetimes for time systems astropy lacks (GPS, MET):
            # rejected below with a clear error anyway.
            warnings.filterwarnings("ignore", message="Unsupported TIME_SYSTEM")
            message = OrbitEphemerisMessage.open(path)
            segments = sorted(message.segments, key=lambda s: s.useable_start_time)
    except Exception as err:
        raise ValueError(f"{name}: not a readable CCSDS OEM ({err})") from err
    epochs, states, seg_meta = [], [], []
    center = frame = None
    for k, seg in enumerate(segments):
        md = seg.metadata
        fields = {f: str(md[f]).strip() for f in ("CENTER_NAME", "REF_FRAME", "TIME_SYSTEM")}
        where = f"{name} (segment {k + 1})"
        c = _choice_field(fields["CENTER_NAME"], _CENTERS, "CENTER_NAME", where)
        f = _choice_field(fields["REF_FRAME"], _FRAMES, "REF_FRAME", where)
        scale = _choice_field(fields["TIME_SYSTEM"], {s: s for s in _SCALES}, "TIME_SYSTEM",
                              where)
        if (center, frame) != (None, None) and (c, f) != (center, frame):
            raise ValueError(
                f"{where}: CENTER_NAME/REF_FRAME {fields['CENTER_NAME']}/{fields['REF_FRAME']} "
                "differ from the first segment's; one file must use one centre and one frame"
            )
        center, frame = c, f
        rows = list(seg.states)
        if not rows:
            raise ValueError(f"{where}: the segment has no states")
        from astropy.time import Time

        t = Time([r.epoch for r in rows])
        if t.scale != scale:  # the oem package labels epochs with TIME_SYSTEM's scale
            raise ValueError(f"{where}: epochs parsed in scale {t.scale!r}, not {scale!r}")
        epochs.append(np.atleast_1d(tdb(t)))
        states.append(np.array([np.concatenate([r.position, r.velocity]) for r in rows],
                               dtype=np.float64))
        seg_meta.append({
            **{key.lower(): val for key, val in fields.items()},
            "object_name": str(md["OBJECT_NAME"]), "object_id": str(md["OBJECT_ID"]),
            "n": len(rows),
        })
    ep, st, dropped = _concatenate_segments(epochs, states, name)
    st = _to_icrf(st, frame)
    st, kernel = _to_geocentre(ep, st, center, eph, name)
    meta = {
        "reader": f"read_oem (oem {getattr(oem_pkg, '__version__', _dist_version('oem'))}, "
                  f"CCSDS OEM v{message.version})",
        "path": str(path.resolve()),
        "sha256": _sha256(path),
        "segments": seg_meta,
        "frame": frame.upper(),
        "frame_bias_applied": frame == "eme2000",
        "center": center,
        "center_shift_ephemeris": kernel,
        "duplicate_epochs_dropped": dropped,
    }
    return StateTable(ep, st, name, meta)


def _choice_field(value: str, table: dict, field: str, where: str) -> str:
    key = value.strip().lower()
    if key not in table:
        raise ValueError(
            f"{where}: unsupported {field} = {value!r}; supported: "
            f"{sorted({k.upper() for k in table})}"
        )
    return table[key]


def _dist_version(name: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:  # pragma: no cover
        return "unknown"


def _concatenate_segments(epochs, states, name):
    # Segments in time order; an epoch shared by the end of one and the start of the next keeps
    # the later segment's state (an OEM may repeat the boundary epoch).
    ep, st = [epochs[0]], [states[0]]
    dropped = 0
    for e, s in zip(epochs[1:], states[1:]):
        last = ep[-1][-1]
        if e[0] == last:
            ep[-1], st[-1] = ep[-1][:-1], st[-1][:-1]
            dropped += 1
        elif e[0] < last:
            raise ValueError(
                f"{name}: segments overlap in time (a segment starts at {e[0]!r} s TDB, before "
                f"the previous one ends at {last!r} s TDB)"
            )
        ep.append(e)
        st.append(s)
    return np.concatenate(ep), np.concatenate(st), dropped


def read_spk(
    path: str | os.PathLike,
    naif_id: int,
    t0,
    t1,
    step: float = 3600.0,
    *,
    eph: Ephemeris | None = None,
) -> StateTable:
    """Sample a spacecraft's SPK kernel on a grid as a `StateTable`.

    A thin wrapper of `lumiojax.trajectory.reference.load_spk_trajectory` (jplephem for type
    2/3 segments, the optional ``spiceypy`` for others; centres other than the Earth shifted to
    the geocentre). SPK's "J2000" frame is ICRF in SPICE's own convention, so no frame bias is
    applied.

    **Arguments:**

    - `path`: the ``.bsp`` file; `naif_id`: the spacecraft's NAIF id.
    - `t0`, `t1`: the span, TDB s past J2000 (or UTC strings / astropy `Time`);
      `step`: sampling step [s].
    - `eph`: ephemeris for the centre shift (default `Ephemeris.default()` of the loader).

    **Returns:**

    A `StateTable` (TDB s; km, km/s; geocentric ICRF).
    """
    from .reference import load_spk_trajectory

    path = _existing(path)
    t0 = float(t0) if isinstance(t0, (int, float, np.floating)) else tdb(t0)
    t1 = float(t1) if isinstance(t1, (int, float, np.floating)) else tdb(t1)
    if eph is None:
        eph = _default_ephemeris(np.array([t0, t1]))
    ts, states = load_spk_trajectory(path, int(naif_id), t0, t1, step, ephemeris=eph)
    meta = {
        "reader": f"read_spk (lumiojax.trajectory.reference.load_spk_trajectory, jplephem "
                  f"{_dist_version('jplephem')})",
        "path": str(path.resolve()),
        "sha256": _sha256(path),
        "naif_id": int(naif_id),
        "step_s": float(step),
        "frame": "ICRF (SPK J2000)",
        "frame_bias_applied": False,
        "center": "earth (shifted by the loader where needed)",
    }
    return StateTable(ts, states, path.name, meta)


def read_state_table(
    path: str | os.PathLike,
    *,
    frame: str,
    time_scale: str,
    time_format: str,
    units: str,
    center: str = "earth",
    delimiter: str | None = None,
    columns: Sequence[int] | None = None,
    skip_header: int | None = None,
    eph: Ephemeris | None = None,
) -> StateTable:
    """Read a text / CSV table of epoch + 6 Cartesian state columns.

    Nothing is guessed about the contents: the frame, time scale, time format, units and centre
    are declared by the arguments. Numbers are read with `numpy.genfromtxt`, calendar epochs
    with astropy. Blank lines and lines starting with ``#`` are skipped anywhere; header lines
    are the leading lines before the first row whose selected fields are all numbers (or
    `skip_header` lines). JD/MJD epochs in one float64 resolve ~40 µs / ~1 µs.

    **Arguments:**

    - `path`: the file.
    - `frame`: ``"icrf"`` (or ``"gcrf"``), or ``"j2000"`` / ``"eme2000"`` (mean equator and
      equinox of J2000.0: rotated to ICRF by the IAU 2000 frame bias, ~23 mas). A file written
      by SPICE in its "J2000" frame is ICRF by SPICE's convention: declare ``"icrf"``.
    - `time_scale`: ``"tdb"``, ``"tt"``, ``"utc"`` or ``"tai"``.
    - `time_format`: ``"seconds_past_j2000"`` (seconds past JD 2451545.0 of `time_scale`; not
      for UTC), ``"mjd"``, ``"jd"`` or ``"iso"`` (ISO / ISOT strings).
    - `units`: ``"km,km/s"`` or ``"m,m/s"``.
    - `center`: ``"earth"``, ``"moon"`` or ``"emb"`` (shifted to the geocentre with `eph`).
    - `delimiter`: field separator; None: ``,`` if the first data line has one, else whitespace.
    - `columns`: the 7 column indices (from 0) of epoch, x, y, z, vx, vy, vz; None: the file has
      exactly those 7 columns.
    - `skip_header`: the number of header lines (None: detected as above).
    - `eph`: ephemeris for a centre shift (default: DE421 over the file's span ± 2 days).

    **Returns:**

    A `StateTable` (TDB s; km, km/s; geocentric ICRF).

    **Raises:** `ValueError` naming the file and line of a malformed row (column count,
    non-numeric or non-finite value) or of an epoch that does not increase.
    """
    path = _existing(path)
    name = path.name
    fr = _choice(frame, _FRAMES, "frame", name)
    scale = _choice(time_scale, _SCALES, "time_scale", name)
    fmt = _choice(time_format, _TIME_FORMATS, "time_format", name)
    to_km = _choice(units.replace(" ", ""), _UNITS, "units", name)
    ctr = _choice(center, _CENTERS, "center", name)
    cols = tuple(range(7)) if columns is None else tuple(int(c) for c in columns)
    if len(cols) != 7 or len(set(cols)) != 7 or min(cols) < 0:
        raise ValueError(
            f"{name}: columns must be 7 distinct indices >= 0 (epoch, x, y, z, vx, vy, vz), "
            f"got {columns!r}"
        )
    with open(path, encoding="utf-8") as f:
        lines = f.read().splitlines()
    body = [(k + 1, s) for k, s in enumerate(lines) if s.strip() and not s.lstrip().startswith("#")]
    if not body:
        raise ValueError(f"{name}: no data rows")
    if delimiter is None:
        delimiter = "," if "," in body[-1][1] else None
    n_fields = None if columns is None else max(cols) + 1

    def fields(s):
        return [x.strip() for x in (s.split(delimiter) if delimiter else s.split())]

    def numeric(parts):
        want = cols[1:] if fmt == "iso" else cols
        try:
            return all(math.isfinite(float(parts[c])) for c in want)
        except (ValueError, IndexError):
            return False

    if skip_header is None:
        n_head = 0
        while n_head < len(body) and not numeric(fields(body[n_head][1])):
            n_head += 1
        if n_head == len(body):
            raise ValueError(
                f"{name}: no data row (every line has non-numeric fields in columns {cols})"
            )
    else:
        n_head = int(skip_header)
    header = [s for _, s in body[:n_head]]
    rows = body[n_head:]
    if len(rows) < 2:
        raise ValueError(f"{name}: fewer than two data rows")
    # Every row must have as many fields as the first data row (at least the selected ones).
    width = len(fields(rows[0][1]))
    if n_fields is None and width != 7:
        raise ValueError(
            f"{name}, line {rows[0][0]}: {width} columns, expected 7 (epoch and 6 state "
            "components); pass columns=... to pick them"
        )
    if n_fields is not None and width < n_fields:
        raise ValueError(
            f"{name}, line {rows[0][0]}: {width} columns, but columns={cols} needs {n_fields}"
        )
    for lineno, s in rows:
        w = len(fields(s))
        if w != width:
            raise ValueError(f"{name}, line {lineno}: {w} columns, expected {width}")
    text = [s for _, s in rows]
    num_cols = cols[1:] if fmt == "iso" else cols
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # non-numbers become NaN, reported below by line
        data = np.genfromtxt(text, delimiter=delimiter, usecols=num_cols, dtype=np.float64,
                             comments=None, invalid_raise=True, ndmin=2)
    bad = np.nonzero(~np.all(np.isfinite(data), axis=1))[0]
    if bad.size:
        lineno, s = rows[int(bad[0])]
        raise ValueError(
            f"{name}, line {lineno}: non-numeric or non-finite value in {s.strip()[:80]!r}"
        )
    if fmt == "iso":
        raw = [fields(s)[cols[0]] for s in text]
        epochs = _iso_epochs(raw, scale, name, [k for k, _ in rows])
        vec = data
    else:
        epochs = _time_to_tdb(data[:, 0], scale, fmt, name)
        vec = data[:, 1:]
    steps = np.diff(epochs)
    if np.any(steps <= 0):
        k = int(np.nonzero(steps <= 0)[0][0])
        raise ValueError(
            f"{name}, line {rows[k + 1][0]}: epoch {epochs[k + 1]!r} s TDB does not follow the "
            f"previous one ({epochs[k]!r} s TDB, line {rows[k][0]}); epochs must be strictly "
            "increasing"
        )
    st = _to_icrf(vec * to_km, fr)
    st, kernel = _to_geocentre(epochs, st, ctr, eph, name)
    meta = {
        "reader": "read_state_table (numpy.genfromtxt; astropy time scales)",
        "path": str(path.resolve()),
        "sha256": _sha256(path),
        "header": header,
        "columns": list(cols),
        "frame": frame,
        "frame_bias_applied": fr == "eme2000",
        "time_scale": scale,
        "time_format": fmt,
        "units": units,
        "center": ctr,
        "center_shift_ephemeris": kernel,
    }
    return StateTable(epochs, st, name, meta)


def _iso_epochs(raw, scale, name, linenos) -> np.ndarray:
    try:
        return _time_to_tdb(raw, scale, "iso", name)
    except ValueError:
        from astropy.time import Time

        for s, k in zip(raw, linenos):  # find the offending line for the message
            try:
                Time(s, scale=scale)
            except ValueError:
                raise ValueError(f"{name}, line {k}: epoch {s!r} is not an ISO date") from None
        raise



#: Trajectory file formats `read_trajectory` knows ("auto": by the file's extension).
FORMATS = ("auto", "oem", "spk", "table")
_OEM_SUFFIXES = (".oem", ".kvn", ".xml")
_SPK_SUFFIXES = (".bsp",)


def read_trajectory(
    path: str | os.PathLike,
    *,
    format: str = "auto",
    naif_id: int | None = None,
    t0=None,
    t1=None,
    step: float = 3600.0,
    frame: str | None = None,
    time_scale: str | None = None,
    time_format: str | None = None,
    units: str = "km,km/s",
    center: str = "earth",
    columns: Sequence[int] | None = None,
    delimiter: str | None = None,
    eph: Ephemeris | None = None,
) -> StateTable:
    """Read a spacecraft trajectory file of any supported kind as a `StateTable`.

    **Arguments:**

    - `path`: the file; `format`: ``"oem"`` (`read_oem`), ``"spk"`` (`read_spk`), ``"table"``
      (`read_state_table`) or ``"auto"`` (``.oem``/``.kvn``/``.xml`` → OEM, ``.bsp`` → SPK,
      anything else a state table).
    - SPK: `naif_id` (required), `t0`, `t1` (the span to sample, required: TDB s or UTC
      strings) and `step` [s].
    - State table: `frame`, `time_scale`, `time_format` (required: nothing is guessed), `units`,
      `center`, `columns`, `delimiter` (see `read_state_table`).
    - `eph`: ephemeris for centre shifts.

    **Returns:** the `StateTable`. Raises ValueError naming what is missing or unknown.
    """
    if format not in FORMATS:
        raise ValueError(f"format={format!r}: use one of {FORMATS}")
    path = _existing(path)
    if format == "auto":
        suffix = path.suffix.lower()
        format = ("oem" if suffix in _OEM_SUFFIXES else "spk" if suffix in _SPK_SUFFIXES
                  else "table")
    if format == "oem":
        return read_oem(path, eph=eph)
    if format == "spk":
        if naif_id is None or t0 is None or t1 is None:
            raise ValueError(f"{path.name} is read as an SPK kernel: give the spacecraft's NAIF "
                             "id and the span to sample (naif_id, t0, t1; CLI --naif-id, --span)")
        return read_spk(path, int(naif_id), t0, t1, step, eph=eph)
    missing = [k for k, v in (("frame", frame), ("time_scale", time_scale),
                              ("time_format", time_format)) if v is None]
    if missing:
        raise ValueError(f"{path.name} is read as a state table, whose {', '.join(missing)} "
                         "must be declared (CLI --frame, --time-scale, --time-format): nothing "
                         "is guessed about a plain table")
    return read_state_table(path, frame=frame, time_scale=time_scale, time_format=time_format,
                            units=units, center=center, delimiter=delimiter, columns=columns,
                            eph=eph)


# =================================================================================================
# The trajectory
# =================================================================================================
class FileTrajectory(eqx.Module):
    r"""A trajectory read from a file: cubic Hermite interpolation of its states (jittable).

    On node interval $[t_i, t_{i+1}]$, $h = t_{i+1} - t_i$, $s = (t - t_i)/h$, the position is
    the cubic through $(r_i, v_i)$ and $(r_{i+1}, v_{i+1})$,

    $r(t) = h_{00}(s)\,r_i + h_{01}(s)\,r_{i+1} + h\,[h_{10}(s)\,v_i + h_{11}(s)\,v_{i+1}]$,

    and the velocity is its time derivative (so `jax.jacfwd` of `position` is `state`'s
    velocity). Nodes may be unevenly spaced (the interval is found by `jnp.searchsorted`). At a
    node the file's state is returned exactly; between nodes the position error is at most
    $h^4 \max|r^{(4)}|/384$.

    **Fields:** `epochs` (n,) [TDB s]; `node_states` (n, 6) [km, km/s], geocentric ICRF;
    `source` (the file's name, for messages). (Not `states`: that is the protocol's method.)

    Implements `lumiojax.protocols.TrajectoryLike`: `t0`, `t1` (the first and last node
    epochs, Python floats) and `state(t)`.
    """

    __hash__ = identity_hash  # jax.jit(traj.state) works (lumiojax.protocols)

    epochs: Float[Array, " n"]
    node_states: Float[Array, "n 6"]
    source: str = eqx.field(static=True)
    span: tuple[float, float] = eqx.field(static=True)
    _span_message: str = eqx.field(static=True)

    def __init__(self, epochs, states, source: str = "trajectory file"):
        ep = np.asarray(epochs, dtype=np.float64)
        st = np.asarray(states, dtype=np.float64)
        # Validated once, host-side, by the table's own checks.
        StateTable(ep, st, source, {})
        self.epochs = jnp.asarray(ep)
        self.node_states = jnp.asarray(st)
        self.source = str(source)
        self.span = (float(ep[0]), float(ep[-1]))
        self._span_message = (
            f"epoch outside {source}, which covers {_span_text(*self.span)}, or not finite; "
            "use epochs inside the file's span"
        )

    @classmethod
    def from_table(cls, table: StateTable) -> FileTrajectory:
        """The interpolant of a `StateTable`."""
        return cls(table.epochs, table.states, source=table.source)

    @property
    def t0(self) -> float:
        """First epoch [TDB s]."""
        return self.span[0]

    @property
    def t1(self) -> float:
        """Last epoch [TDB s]."""
        return self.span[1]

    def state(self, t: Float[Array, ""]) -> Float[Array, "6"]:
        """Geocentric ICRF state [km, km/s] at `t` [TDB s] inside the file's span.

        Epochs outside ``[t0, t1]`` (1 µs slack) or not finite are an `eqx.error_if` error
        that names the span; it survives `jax.jit` and `jax.vmap`.
        """
        t = jnp.asarray(t, dtype=float)
        if t.ndim != 0:
            raise ValueError(f"state takes one epoch, got shape {t.shape}; use states() or vmap")
        lo, hi = self.span
        t = checks.error_if(t, (t < lo - 1e-6) | (t > hi + 1e-6) | ~jnp.isfinite(t),
                            self._span_message)
        n = self.epochs.shape[0]
        i = jnp.clip(jnp.searchsorted(self.epochs, t, side="right") - 1, 0, n - 2)
        ta, tb = self.epochs[i], self.epochs[i + 1]
        h = tb - ta
        s = (t - ta) / h
        ya, yb = self.node_states[i], self.node_states[i + 1]
        s2, s3 = s * s, s * s * s
        h00, h01 = 2 * s3 - 3 * s2 + 1, -2 * s3 + 3 * s2
        h10, h11 = s3 - 2 * s2 + s, s3 - s2
        # Velocities enter unscaled (not as h v / h), so the nodes are reproduced bit for bit.
        pos = h00 * ya[:3] + h01 * yb[:3] + h * (h10 * ya[3:] + h11 * yb[3:])
        d00, d01 = 6 * s2 - 6 * s, -6 * s2 + 6 * s
        d10, d11 = 3 * s2 - 4 * s + 1, 3 * s2 - 2 * s
        vel = (d00 * ya[:3] + d01 * yb[:3]) / h + d10 * ya[3:] + d11 * yb[3:]
        return jnp.concatenate([pos, vel])

    def states(self, ts: Float[Array, " k"]) -> Float[Array, "k 6"]:
        """`state` at many epochs (vmapped)."""
        return jax.vmap(self.state)(jnp.asarray(ts, dtype=float))

    def position(self, t: Float[Array, ""]) -> Float[Array, "3"]:
        """Geocentric ICRF position [km] at `t` [TDB s]."""
        return self.state(t)[:3]

    def velocity(self, t: Float[Array, ""]) -> Float[Array, "3"]:
        """Geocentric ICRF velocity [km/s] at `t` [TDB s]."""
        return self.state(t)[3:]


# =================================================================================================
# Fitting the force model to the file
# =================================================================================================
@dataclasses.dataclass(frozen=True, eq=False)
class ArcFit:
    """The force model fitted to a file over one arc (host-side numbers).

    **Fields:**

    - `t0`, `t1`: the arc [TDB s]; `epochs`: (n,) the observation epochs used.
    - `y0`: (6,) fitted geocentric ICRF state at `t0` [km, km/s]; `srp_scale`: fitted (or held)
      SRP scale factor.
    - `residuals`: (n, 6) file minus fit [km, km/s].
    - `rms_position_km`, `max_position_km`: RMS and maximum of |Δr| [km];
      `rms_velocity_kms`, `max_velocity_kms`: the same of |Δv| [km/s].
    - `n_points`, `iterations` (solver steps), `converged`, `message` (the solver's result, or
      why it failed), `elapsed_s` (wall time of the fit, compilation included).
    - `settings`: the model and solver settings (dict).
    """

    t0: float
    t1: float
    epochs: np.ndarray
    y0: np.ndarray
    srp_scale: float
    residuals: np.ndarray
    rms_position_km: float
    max_position_km: float
    rms_velocity_kms: float
    max_velocity_kms: float
    n_points: int
    iterations: int
    converged: bool
    message: str
    elapsed_s: float
    settings: dict

    def summary(self) -> str:
        """One-paragraph text: arc, fit quality, SRP scale, iterations."""
        return (
            f"arc {utc_iso(self.t0, 0)} .. {utc_iso(self.t1, 0)} UTC "
            f"({(self.t1 - self.t0) / DAY:.2f} d, {self.n_points} points): "
            f"position RMS {self.rms_position_km * 1e3:.3f} m, max "
            f"{self.max_position_km * 1e3:.3f} m; velocity RMS "
            f"{self.rms_velocity_kms * 1e6:.4f} mm/s, max {self.max_velocity_kms * 1e6:.4f} mm/s; "
            f"SRP scale {self.srp_scale:.6f}; {self.iterations} iterations, "
            f"{'converged' if self.converged else 'NOT converged'} ({self.message}); "
            f"{self.elapsed_s:.1f} s"
        )

    def as_dict(self) -> dict:
        """The scalar results and settings (JSON-serialisable)."""
        return {
            "t0_tdb_s": self.t0, "t1_tdb_s": self.t1,
            "start_utc": str(utc_iso(self.t0, 0)), "end_utc": str(utc_iso(self.t1, 0)),
            "n_points": self.n_points, "iterations": self.iterations,
            "converged": self.converged, "message": self.message,
            "srp_scale": self.srp_scale,
            "rms_position_m": self.rms_position_km * 1e3,
            "max_position_m": self.max_position_km * 1e3,
            "rms_velocity_mm_s": self.rms_velocity_kms * 1e6,
            "max_velocity_mm_s": self.max_velocity_kms * 1e6,
            "y0_km_kms": [float(x) for x in self.y0],
            "elapsed_s": self.elapsed_s,
        }


def _as_trajectory(data) -> FileTrajectory:
    if isinstance(data, StateTable):
        return data.trajectory()
    if isinstance(data, FileTrajectory):
        return data
    raise TypeError(
        f"expected a StateTable or a FileTrajectory, got {type(data).__name__}; read the file "
        "with read_oem, read_spk or read_state_table"
    )


@eqx.filter_jit
def _interpolate(traj, ts):
    return traj.states(ts)


def _pad_size(n: int) -> int:
    # Observation rows padded to a multiple of 32: arcs of similar length share a compilation.
    return max(32, 32 * math.ceil(n / 32))


def _result_name(result) -> str:
    for name in ("successful", "max_steps_reached", "nonlinear_divergence",
                 "nonlinear_max_steps_reached"):
        item = getattr(optx.RESULTS, name, None)
        if item is not None and bool(result == item):
            return name
    return "solver failure (optimistix result not successful)"


@eqx.filter_jit
def _fit_core(dyn, params, z_ref, t0, ts, obs, w, vel_time, scale, fit_srp, integ, solver,
              max_iterations):
    # Unknowns x: offsets of (r0 [km], v0 * vel_time [km], SRP scale) from z_ref, all of order
    # km in their effect, so the solver's step and termination norms treat them alike.
    wrt = ["srp_scale"] if fit_srp else []

    def unpack(z):
        p = {**params, "srp_scale": z[6]} if fit_srp else params
        return z[:6], p

    # The model's states at ts, with their derivative from the variational equations (one solve
    # of state and Jacobian) instead of forward-mode tangents pushed through the solver. The
    # solvers only linearise `residual`, so only the JVP rule is compiled.
    @jax.custom_jvp
    def predict(z):
        y0, p = unpack(z)
        return propagate_states(dyn, y0, t0, ts, p, options=integ, throw=False)

    @predict.defjvp
    def _predict_jvp(primals, tangents):
        (z,), (dz,) = primals, tangents
        y0, p = unpack(z)
        states, jac, _ = state_jacobian(dyn, y0, t0, ts[-1], ts, p, wrt=wrt, options=integ,
                                        throw=False)
        return states, jac @ dz

    def residual(x, _):
        z = z_ref + x * scale
        # A diverged iterate (non-finite) must not reach the propagator's own input checks,
        # which raise: it gets infinite residuals instead, reported as not converged.
        ok = jnp.all(jnp.isfinite(z))
        d = obs - predict(jnp.where(ok, z, z_ref))
        r = jnp.concatenate([d[:, :3], d[:, 3:] * vel_time], axis=1) * w[:, None]
        return jnp.where(ok, r, jnp.inf)

    sol = optx.least_squares(residual, solver, jnp.zeros_like(z_ref), max_steps=max_iterations,
                             throw=False)
    # The residual at the returned value is the one the (Gauss-Newton family) solver holds for
    # it: reading it back avoids compiling a second, plain propagation.
    r = sol.state.f_info.residual
    d = jnp.concatenate([r[:, :3], r[:, 3:] / vel_time], axis=1)
    return z_ref + sol.value * scale, d, sol.result, sol.stats["num_steps"]


def fit_arc(
    data: StateTable | FileTrajectory,
    t0: float,
    t1: float,
    *,
    eph: Ephemeris | None = None,
    dynamics: Dynamics | None = None,
    degree_earth: int = 20,
    degree_moon: int = 20,
    eo=None,
    step: float | None = None,
    fit_srp: bool = True,
    srp_scale: float = 1.0,
    velocity_weight_s: float | None = None,
    y0_guess: Float[Array, "6"] | None = None,
    options: SolverOptions = FIT_OPTIONS,
    solver: str = "auto",
    solver_rtol: float = 1e-8,
    solver_atol: float | None = None,
    max_iterations: int = 30,
    n_batches: int | None = None,
    capacity: int | None = None,
) -> ArcFit:
    r"""Fit the force model to a file's states over ``[t0, t1]``: initial state and SRP scale.

    Minimises, over $y_0$ (at `t0`) and the SRP scale $k$ (stochastic accelerations zero),

    $\sum_i \lVert r_i - \hat r_i(y_0, k)\rVert^2 + T^2 \lVert v_i - \hat v_i(y_0, k)\rVert^2$

    over the file's epochs $t_i \in [t_0, t_1]$ (or a grid of `step` on the interpolant), with
    $\hat x_i$ the propagated states (Dopri8; the solve of `lumiojax.propagation.state_jacobian`,
    which carries their Jacobian along). Velocities are weighted by the
    characteristic time $T$ (`velocity_weight_s`; default the median sample spacing of the
    arc): a velocity error $\delta v$ costs what the position error $T\,\delta v$ it makes over
    one sampling interval costs (6 h: 1 mm/s ≙ 21.6 m). Solved with `optimistix.least_squares`
    (Gauss–Newton, or Levenberg–Marquardt) from the file's state at `t0`; the Jacobian comes
    from the variational equations (`state_jacobian`) through a `jax.custom_jvp`. The epochs
    are padded (zero weight) to `capacity` rows and the stochastic batches to `n_batches`, so
    arcs of similar length share one compilation.

    **Arguments:**

    - `data`: a `StateTable` or `FileTrajectory`; `t0 < t1` inside its span [TDB s].
    - `eph`: ephemeris (default DE421 over the arc ± 2 days); `dynamics`: the force model
      (default ``Dynamics.lumio(eph, t0=t0, t1=t1, degree_earth=..., degree_moon=...,
      earth_orientation=eo, n_batches=...)``).
    - `step`: observation spacing [s] on the interpolant; None: the file's own epochs.
    - `fit_srp`: estimate the SRP scale (else hold it at `srp_scale`); `srp_scale`: its
      starting (or held) value.
    - `velocity_weight_s`: $T$ [s] (default: the median spacing of the arc's epochs).
    - `y0_guess`: starting state at `t0` (default: the file's, interpolated).
    - `options`: the integrator's `SolverOptions` (default `FIT_OPTIONS`: rtol = atol = 1e-10,
      16 384 steps).
    - `solver`: ``"auto"`` (Gauss–Newton, then Levenberg–Marquardt from the same start if it
      did not converge), ``"gauss_newton"`` or ``"levenberg_marquardt"``; `solver_rtol`,
      `solver_atol` [km]: its Cauchy termination on the scaled unknowns and residuals (default
      atol: 1e7 × ``options.rtol``, at least 1 mm: above the integration's noise, see the
      code);
      `max_iterations`: its step budget (per solver).
    - `n_batches`, `capacity`: paddings (see above; defaults are the arc's own, rounded up).

    **Returns:**

    An `ArcFit`. A solver that does not terminate, or a propagation that fails, gives
    ``converged=False`` with the reason in `message` (nothing is raised for that).
    """
    tic = _time.perf_counter()
    traj = _as_trajectory(data)
    t0, t1 = float(t0), float(t1)
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        raise ValueError(f"need finite t0 < t1 [TDB s], got t0={t0}, t1={t1}")
    if t0 < traj.t0 - 1e-6 or t1 > traj.t1 + 1e-6:
        raise ValueError(
            f"the arc {_span_text(t0, t1)} is not inside {traj.source}, which covers "
            f"{_span_text(traj.t0, traj.t1)}"
        )
    if solver not in ("auto", "levenberg_marquardt", "gauss_newton"):
        raise ValueError(
            f"solver must be 'auto', 'gauss_newton' or 'levenberg_marquardt', got {solver!r}"
        )
    epochs = np.asarray(traj.epochs)
    if step is None:
        ts = epochs[(epochs >= t0) & (epochs <= t1)]
        obs = np.asarray(traj.node_states)[(epochs >= t0) & (epochs <= t1)]
    else:
        if not step > 0:
            raise ValueError(f"step must be > 0 s, got {step}")
        ts = np.arange(t0, t1 + 0.5 * step, float(step))
        ts[-1] = min(ts[-1], t1)
        obs = np.asarray(_interpolate(traj, jnp.asarray(ts)))
    n = int(ts.size)
    if n < 2:
        raise ValueError(
            f"fewer than two samples of {traj.source} in {_span_text(t0, t1)}; take a longer arc"
        )
    if dynamics is None:
        if eph is None:
            eph = _default_ephemeris(np.array([t0, t1]))
        dynamics = Dynamics.lumio(eph, t0=t0, t1=t1, degree_earth=degree_earth,
                                  degree_moon=degree_moon, earth_orientation=eo,
                                  n_batches=n_batches)
    if fit_srp and dynamics.spacecraft is None:
        raise ValueError("fit_srp=True needs a force model with SRP (dynamics.spacecraft is None)")
    T = float(np.median(np.diff(ts))) if velocity_weight_s is None else float(velocity_weight_s)
    if not T > 0:
        raise ValueError(f"velocity_weight_s must be > 0 s, got {velocity_weight_s}")
    cap = _pad_size(n) if capacity is None else int(capacity)
    if cap < n:
        raise ValueError(f"capacity={cap} is smaller than the {n} observations of the arc")
    # Padding: the last epoch repeated (ts stays non-decreasing), weight zero.
    ts_p = np.concatenate([ts, np.full(cap - n, ts[-1])])
    obs_p = np.concatenate([obs, np.repeat(obs[-1:], cap - n, axis=0)])
    w = np.concatenate([np.ones(n), np.zeros(cap - n)])
    if y0_guess is None:
        y_start = np.asarray(_interpolate(traj, jnp.asarray([t0]))[0])
    else:
        y_start = np.asarray(y0_guess, dtype=np.float64).reshape(6)
    params = dynamics.default_params()
    z_ref = np.concatenate([y_start, [srp_scale]]) if fit_srp else y_start
    if not fit_srp and "srp_scale" in params:
        params = {**params, "srp_scale": jnp.asarray(float(srp_scale))}
    scale = np.concatenate([np.ones(3), np.full(3, 1.0 / T), [1.0] if fit_srp else []])
    if solver_atol is None:
        # Above the noise floor of the adaptive integration: the computed states are not smooth
        # in (y0, k) below ~rtol |y| times the arc's growth, and the iterates jitter there
        # (measured: ~1 cm at rtol 1e-10 on a 12-day halo arc, ~1e-6 km and ~1e-6 in the SRP
        # scale at 1e-12 on a 4-day one), so a tolerance below it is never met. The value
        # returned is the iterate after the step that met it: Gauss-Newton converges
        # quadratically, so its error is far below this tolerance.
        solver_atol = max(1e-6, 1e7 * float(options.rtol))
    # Tolerances as arrays: arcs fitted at other tolerances reuse the compiled solve.
    tols = {"rtol": jnp.asarray(float(solver_rtol)), "atol": jnp.asarray(float(solver_atol))}
    integ = options.with_array_tolerances()

    def run(name):
        opt = (optx.GaussNewton(**tols) if name == "gauss_newton"
               else optx.LevenbergMarquardt(**tols))
        z, res, result, steps = _fit_core(
            dynamics, params, jnp.asarray(z_ref), jnp.asarray(t0), jnp.asarray(ts_p),
            jnp.asarray(obs_p), jnp.asarray(w), jnp.asarray(T), jnp.asarray(scale),
            bool(fit_srp), integ, opt, int(max_iterations),
        )
        z, res = np.asarray(z), np.asarray(res)[:n]
        message = _result_name(result)
        ok = message == "successful"
        if not (np.all(np.isfinite(res)) and np.all(np.isfinite(z))):
            ok = False
            message = (
                f"propagation failed (non-finite states; the integrator may have used its whole "
                f"budget max_steps={options.max_steps}, or the state diverged); {name}: "
                f"{message}"
            )
        elif not ok:
            message = (f"{name}: {message} after {int(steps)} iterations without meeting its "
                       "tolerance; raise max_iterations or loosen solver_atol")
        else:
            message = f"{name}: {message}"
        return z, res, int(steps), ok, message

    # "auto": Gauss-Newton (few steps from the file's own state), and Levenberg-Marquardt from
    # the same start if it did not converge (robust further out, slower to terminate).
    z, res, steps, converged, message = run("gauss_newton" if solver == "auto" else solver)
    if solver == "auto" and not converged:
        first = message
        z, res, more, converged, message = run("levenberg_marquardt")
        steps += more
        message = f"{message} (after {first})"
    dr = np.linalg.norm(res[:, :3], axis=1)
    dv = np.linalg.norm(res[:, 3:], axis=1)
    settings = {
        "degree_earth": int(dynamics.earth_field.degree) if dynamics.earth_field else 0,
        "degree_moon": int(dynamics.moon_field.degree) if dynamics.moon_field else 0,
        "srp": dynamics.spacecraft is not None, "relativity": dynamics.relativity,
        "fit_srp": bool(fit_srp), "velocity_weight_s": T,
        "observations": "file epochs" if step is None else f"interpolant every {step:g} s",
        "integrator": {"solver": type(options.diffrax_solver).__name__,
                       "rtol": float(options.rtol), "atol": float(options.atol),
                       "max_steps": int(options.max_steps)},
        "least_squares": {"solver": solver, "rtol": float(solver_rtol),
                          "atol_km": float(solver_atol),
                          "max_iterations": int(max_iterations)},
        "ephemeris": dynamics.ephemeris.kernel_name,
    }
    return ArcFit(
        t0=t0, t1=t1, epochs=ts, y0=z[:6], srp_scale=float(z[6]) if fit_srp else float(srp_scale),
        residuals=res,
        rms_position_km=float(np.sqrt(np.mean(dr**2))), max_position_km=float(dr.max()),
        rms_velocity_kms=float(np.sqrt(np.mean(dv**2))), max_velocity_kms=float(dv.max()),
        n_points=n, iterations=steps, converged=bool(converged), message=message,
        elapsed_s=_time.perf_counter() - tic, settings=settings,
    )


def fit_arcs(
    data: StateTable | FileTrajectory,
    arcs: Sequence[tuple[float, float]],
    **kwargs,
) -> list[ArcFit]:
    """`fit_arc` over several arcs ``[(t0, t1), ...]``, sharing one compilation.

    The observation capacity and the stochastic batch count are padded to the largest arc's, so
    every arc runs the same compiled solve. `kwargs` are `fit_arc`'s (an explicit `dynamics`
    applies to every arc).
    """
    traj = _as_trajectory(data)
    arcs = [(float(a), float(b)) for a, b in arcs]
    if not arcs:
        return []
    ep = np.asarray(traj.epochs)
    if kwargs.get("step") is None:
        counts = [int(((ep >= a) & (ep <= b)).sum()) for a, b in arcs]
    else:
        counts = [int(np.arange(a, b + 0.5 * kwargs["step"], kwargs["step"]).size)
                  for a, b in arcs]
    kwargs.setdefault("capacity", _pad_size(max(counts)))
    if kwargs.get("dynamics") is None:
        from ..forces.stochastic import batch_edges

        kwargs.setdefault("n_batches", max(batch_edges(a, b).size - 1 for a, b in arcs))
        if kwargs.get("eph") is None:
            kwargs["eph"] = _default_ephemeris(np.array([min(a for a, _ in arcs),
                                                         max(b for _, b in arcs)]))
    return [fit_arc(traj, a, b, **kwargs) for a, b in arcs]


# =================================================================================================
# A reference for the study
# =================================================================================================
class ExternalReference:
    """A trajectory file as the study's reference: its science cycles and fitted arc states.

    The interface `lumiojax.study.run_study` uses of a reference: `cycles`, `dynamics(eph)`,
    `exact_state(t, dyn)`, `metadata`, and `lumiojax.protocols.TrajectoryLike`: `t0`, `t1`
    (the period) and `state(t)` (the file's interpolant). The state at a cycle start is not
    the file's: it is the initial state of the force model fitted to the file over the cycle
    (`fit_arc`, cached per cycle, residuals kept in `fits` and `fit_table()`), so a propagation
    from it follows the file as closely as the model can. With ``fit_srp=True`` each cycle has
    its own fitted SRP scale (`srp_scale(n)`); a caller propagating with the nominal scale 1
    should build the reference with ``fit_srp=False``.

    Build it with `ExternalReference.from_table`.
    """

    def __init__(self, table: StateTable, cycles: tuple[ScienceCycle, ...], ephemeris: Ephemeris,
                 earth_orientation, period: tuple[float, float], settings: dict,
                 fit_kwargs: dict | None = None):
        """Low-level constructor; use `ExternalReference.from_table`."""
        self.table = table
        self.trajectory = table.trajectory()
        self.cycles = tuple(cycles)
        self.ephemeris = ephemeris
        self.earth_orientation = earth_orientation
        self.period = (float(period[0]), float(period[1]))
        self.settings = dict(settings)
        # Passed to fit_arc for every cycle (the force model is built here, see `fit`).
        self._fit_kwargs = {"options": FIT_OPTIONS, **(fit_kwargs or {})}
        self.fits: dict[int, ArcFit] = {}
        from ..forces.stochastic import batch_edges

        # One stochastic batch count and one observation capacity for every cycle.
        ep = table.epochs
        self._n_batches = max([batch_edges(c.start, c.end).size - 1 for c in self.cycles],
                              default=1)
        self._capacity = _pad_size(max(
            [int(((ep >= c.start) & (ep <= c.end)).sum()) for c in self.cycles], default=2))

    @property
    def n_batches(self) -> int:
        """Stochastic batch count every cycle's force model is padded to (one compilation)."""
        return self._n_batches

    @property
    def capacity(self) -> int:
        """Observation rows every cycle's fit is padded to (one compilation)."""
        return self._capacity

    @classmethod
    def from_table(
        cls,
        table: StateTable,
        *,
        eph: Ephemeris | None = None,
        eo=None,
        degree_earth: int = 20,
        degree_moon: int = 20,
        threshold_deg: float = 90.0,
        t_start: float | None = None,
        t_stop: float | None = None,
        min_gap_days: float = 0.0,
        min_duration_days: float = 0.0,
        short_days: float = SHORT_CYCLE_DAYS,
        fit_srp: bool = True,
        options: SolverOptions = FIT_OPTIONS,
        **fit_kwargs,
    ) -> ExternalReference:
        """Science cycles of a file's trajectory, with the fits of the force model done lazily.

        Cycles are the intervals with the Sun phase angle above `threshold_deg`
        (`arcs.sun_phase_angle` on the file's samples, crossings refined by bisection on the
        interpolant, `arcs.find_science_cycles`), as `generate_reference` finds them.

        **Arguments:**

        - `table`: the file's states (`read_oem`, `read_spk`, `read_state_table`).
        - `eph`: ephemeris (default DE421 over the period ± 2 days); `eo`: Earth orientation
          (default `EarthOrientation.build` over the ephemeris window; the bundled IERS tables
          cover the past and predictions about a year ahead).
        - `degree_earth`, `degree_moon`: the fields of the fitted force model.
        - `threshold_deg`, `min_gap_days`, `min_duration_days`, `short_days`: as
          `find_science_cycles`.
        - `t_start`, `t_stop`: restrict the period [TDB s] (default the file's span).
        - `fit_srp`, `options`, `fit_kwargs`: passed to `fit_arc` for every cycle (`options`
          also propagates `exact_state`).

        **Returns:**

        An `ExternalReference`.
        """
        from ..frames import EarthOrientation

        traj = table.trajectory()
        lo = traj.t0 if t_start is None else max(float(t_start), traj.t0)
        hi = traj.t1 if t_stop is None else min(float(t_stop), traj.t1)
        if not hi > lo:
            raise ValueError(
                f"empty period [{t_start}, {t_stop}] s TDB for {table.source}, which covers "
                f"{_span_text(traj.t0, traj.t1)}"
            )
        if eph is None:
            eph = _default_ephemeris(np.array([lo, hi]))
        if eo is None and degree_earth >= 2:
            eo = EarthOrientation.build(eph.t_start, eph.t_stop)
        inner = table.epochs[(table.epochs > lo) & (table.epochs < hi)]
        grid = np.concatenate([[lo], inner, [hi]])

        def angle_fn(t):
            return sun_phase_angle(eph, t, traj.position(t))

        phase = np.asarray(jax.jit(jax.vmap(angle_fn))(jnp.asarray(grid)))
        cycles = find_science_cycles(
            grid, phase, angle_fn, threshold_deg=threshold_deg, min_gap_days=min_gap_days,
            min_duration_days=min_duration_days, short_days=short_days,
        )
        settings = {
            "degree_earth": int(degree_earth), "degree_moon": int(degree_moon),
            "threshold_deg": float(threshold_deg), "min_gap_days": float(min_gap_days),
            "min_duration_days": float(min_duration_days), "short_days": float(short_days),
            "fit_srp": bool(fit_srp), "rtol": float(options.rtol), "atol": float(options.atol),
            "max_steps": int(options.max_steps),
            **{k: v for k, v in fit_kwargs.items() if isinstance(v, (int, float, str, bool))},
        }
        return cls(table, cycles, eph, eo, (lo, hi), settings,
                   {"fit_srp": fit_srp, "options": options, **fit_kwargs})

    # -- the protocol ----------------------------------------------------------------------------
    @property
    def t0(self) -> float:
        """Start of the period [TDB s]."""
        return self.period[0]

    @property
    def t1(self) -> float:
        """End of the period [TDB s]."""
        return self.period[1]

    def state(self, t: Float[Array, ""]) -> Float[Array, "6"]:
        """The file's interpolated state [km, km/s] at `t` [TDB s] (`FileTrajectory.state`)."""
        return self.trajectory.state(t)

    def dynamics(self, ephemeris: Ephemeris | None = None, *,
                 earth_orientation=None) -> Dynamics:
        """The force model fitted to the file (``Dynamics.lumio`` with this reference's fields).

        **Arguments:**

        - `ephemeris`: default this reference's own; another one gets Earth orientation tables
          over its own window (unless this reference's cover it).
        - `earth_orientation`: tables to use (default: this reference's own, as above).
        """
        eph = self.ephemeris if ephemeris is None else ephemeris
        eo = self.earth_orientation if earth_orientation is None else earth_orientation
        if eo is not None and (eph.t_start < eo.t_start or eph.t_stop > eo.t_stop):
            eo = None  # Dynamics.lumio builds tables over the ephemeris window
        return Dynamics.lumio(eph, degree_earth=self.settings["degree_earth"],
                              degree_moon=self.settings["degree_moon"], earth_orientation=eo)

    def science_cycle(self, number: int) -> ScienceCycle:
        """The science cycle with this number (from 1)."""
        for c in self.cycles:
            if c.number == number:
                return c
        raise ValueError(f"no science cycle {number}: this reference has 1..{len(self.cycles)}")

    # -- fits ------------------------------------------------------------------------------------
    def fit(self, cycle_number: int) -> ArcFit:
        """The force model fitted over a science cycle (computed once, then cached in `fits`)."""
        c = self.science_cycle(int(cycle_number))
        if c.number not in self.fits:
            dyn = Dynamics.lumio(
                self.ephemeris, t0=c.start, t1=c.end,
                degree_earth=self.settings["degree_earth"],
                degree_moon=self.settings["degree_moon"],
                earth_orientation=self.earth_orientation, n_batches=self._n_batches,
            )
            self.fits[c.number] = fit_arc(self.trajectory, c.start, c.end, dynamics=dyn,
                                          capacity=self._capacity, **self._fit_kwargs)
        return self.fits[c.number]

    def srp_scale(self, cycle_number: int) -> float:
        """The SRP scale fitted over a cycle (fits it if needed)."""
        return self.fit(cycle_number).srp_scale

    def exact_state(self, t: float, dynamics: Dynamics | None = None) -> np.ndarray:
        """The fitted model's state at `t`, inside a science cycle.

        At a cycle start this is the fitted initial state of that cycle's arc; later in the
        cycle it is that state propagated to `t` (with `dynamics`, default `self.dynamics()`,
        and the cycle's fitted SRP scale). The fit itself always uses this reference's model.

        **Arguments:**

        - `t`: epoch [TDB s] inside a science cycle.
        - `dynamics`: the force model to propagate with when `t` is not a cycle start.

        **Returns:**

        Geocentric ICRF state (6,) [km, km/s].
        """
        t = float(t)
        for c in self.cycles:
            if c.start - 1e-6 <= t <= c.end + 1e-6:
                fit = self.fit(c.number)
                if abs(t - c.start) <= 1e-6:
                    return np.array(fit.y0)
                dyn = self.dynamics() if dynamics is None else dynamics
                params = dyn.default_params()
                if "srp_scale" in params:
                    params = {**params, "srp_scale": jnp.asarray(fit.srp_scale)}
                y = propagate_states(dyn, jnp.asarray(fit.y0), c.start, jnp.asarray([t]), params,
                                     options=self._fit_kwargs["options"])
                return np.asarray(y[0])
        raise ValueError(
            f"t = {t} s TDB ({utc_iso(t, 0)} UTC) is in no science cycle of {self.table.source}; "
            "exact_state is defined on the cycles (use state(t) for the file's interpolant)"
        )

    def fit_table(self) -> str:
        """The fits done so far as CSV text (one row per cycle, metres and mm/s)."""
        head = ("cycle,start_utc,end_utc,n_points,iterations,converged,srp_scale,rms_position_m,"
                "max_position_m,rms_velocity_mm_s,max_velocity_mm_s")
        rows = [head]
        for k in sorted(self.fits):
            d = self.fits[k].as_dict()
            rows.append(
                f"{k},{d['start_utc']},{d['end_utc']},{d['n_points']},{d['iterations']},"
                f"{int(d['converged'])},{d['srp_scale']:.6f},{d['rms_position_m']:.4f},"
                f"{d['max_position_m']:.4f},{d['rms_velocity_mm_s']:.6f},"
                f"{d['max_velocity_mm_s']:.6f}"
            )
        return "\n".join(rows) + "\n"

    @property
    def metadata(self) -> dict:
        """Provenance: the file (name, sha256, reader, span), fit settings and per-cycle fits."""
        meta = {k: v for k, v in self.table.meta.items() if k != "header"}
        return {
            "source": self.table.source,
            "sha256": self.table.meta.get("sha256"),
            "reader": self.table.meta.get("reader"),
            "file": meta,
            "file_span_utc": [str(utc_iso(self.table.t0, 0)), str(utc_iso(self.table.t1, 0))],
            "period_tdb_s": list(self.period),
            "period_utc": [str(utc_iso(self.period[0], 0)), str(utc_iso(self.period[1], 0))],
            "n_points": len(self.table),
            "ephemeris": self.ephemeris.kernel_name,
            "earth_orientation_predictions_end": getattr(self.earth_orientation,
                                                         "predictions_end", None),
            "science_cycles": len(self.cycles),
            "fit_settings": self.settings,
            "fits": {str(k): f.as_dict() for k, f in sorted(self.fits.items())},
            "state_at_cycle_start": "initial state of the force model fitted to the file over "
                                    "the cycle (fit_arc)",
        }
