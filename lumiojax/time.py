"""Calendar epochs ↔ the internal time, TDB seconds past J2000.0.

Everything here runs at set-up, on the host, with astropy; nothing inside jitted code converts
time scales. The internal epoch is a float64 count of TDB seconds since 2000-01-01 12:00:00 TDB
(JD 2451545.0 TDB). UTC epochs after the end of astropy's leap-second table are converted assuming
no further leap seconds (ERFA's "dubious year" warning is silenced for that reason). float64
resolves 2.5e-8 s at 30 years from J2000, far below the 1 µs round-trip requirement.
"""

from __future__ import annotations

import contextlib
import warnings

import numpy as np
from astropy.time import Time

from .constants import DAY, JD_J2000

__all__ = ["tdb", "to_time", "utc_iso", "days"]


@contextlib.contextmanager
def _future_utc_ok():
    # ERFA flags UTC epochs past the end of its leap-second table as "dubious year". lumiojax's
    # period (2027-2029) is there by design; the documented assumption is that no leap second is
    # added after the table's last one, which is what ERFA then does. Silence only that warning.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*dubious year.*")
        yield


def _as_time(epoch) -> Time:
    if isinstance(epoch, Time):
        return epoch
    if isinstance(epoch, (str, np.str_)) or (
        isinstance(epoch, (list, tuple, np.ndarray))
        and len(epoch) > 0
        and all(isinstance(e, (str, np.str_)) for e in np.ravel(epoch))
    ):
        try:
            return Time(epoch, scale="utc")
        except ValueError as err:
            raise ValueError(
                f"could not parse {epoch!r} as a UTC calendar epoch; give an ISO string such as "
                "'2028-03-01T12:00:00' or an astropy Time"
            ) from err
    raise TypeError(
        f"expected a UTC string (or list of them) or an astropy Time, got {type(epoch).__name__}; "
        "numbers are ambiguous here: pass Time(value, format=..., scale=...) to say what they are"
    )


def tdb(epoch) -> np.ndarray | float:
    """Convert a calendar epoch to TDB seconds past J2000.

    **Arguments:**

    - `epoch`: an ISO/ISOT string taken as **UTC** (e.g. ``"2028-01-15T06:30:00"``), a list of
      them, or an astropy `Time` in any scale (astropy converts it to TDB).

    **Returns:**

    float64 TDB seconds past J2000.0 (a Python float for a scalar input, else a numpy array).
    The two-part Julian date is differenced before scaling, so no precision is lost.
    """
    with _future_utc_ok():
        t = _as_time(epoch).tdb
    sec = ((t.jd1 - JD_J2000) + t.jd2) * DAY
    sec = np.asarray(sec, dtype=np.float64)
    return float(sec) if sec.ndim == 0 else sec


def to_time(t_tdb) -> Time:
    """Convert TDB seconds past J2000 to an astropy `Time` (scale TDB).

    **Arguments:**

    - `t_tdb`: float or array of TDB seconds past J2000.

    **Returns:**

    An astropy `Time` in the TDB scale; use ``.utc`` (or `utc_iso`) for a civil epoch.
    """
    t = np.asarray(t_tdb, dtype=np.float64)
    # Split into whole days + fraction so the two-part JD keeps full precision.
    d = np.floor(t / DAY)
    return Time(JD_J2000 + d, (t - d * DAY) / DAY, format="jd", scale="tdb")


def utc_iso(t_tdb, precision: int = 6) -> str | np.ndarray:
    """TDB seconds past J2000 → UTC ISO string(s) (``YYYY-MM-DDTHH:MM:SS.ffffff``)."""
    with _future_utc_ok():
        t = to_time(t_tdb).utc
        t.precision = precision
        return t.isot


def days(n: float) -> float:
    """A duration of `n` days in seconds (the internal time unit)."""
    return float(n) * DAY
