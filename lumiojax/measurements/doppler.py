r"""Two-way X-band Doppler, averaged over the count time, as a range rate [km/s].

**Observable.** The DSN/ESTRACK two-way Doppler counts the cycles of the received carrier over
a count interval $[t_R - T_c/2,\ t_R + T_c/2]$; the count is the change of the round-trip
*phase* path over the interval (Moyer 2000, §13.3), so, in one-way-equivalent range-rate units,

$$\dot\rho = \frac{\rho_\phi(t_R + T_c/2) - \rho_\phi(t_R - T_c/2)}{T_c}\quad[\mathrm{km/s}],$$

with $\rho_\phi$ the two-way range of `lumiojax.measurements.range_2way` with *phase* delays
(the ionosphere advances the phase: it enters with a negative sign), light time and Shapiro as
for range. The ionosphere's day/night switch is taken at the time tag $t_R$ for the whole
interval, so it never produces a spurious jump. `method="integrated"` instead integrates the
instantaneous range rate $d\rho_\phi/dt_R$ (forward-mode derivative of the light-time solution)
over the interval by Gauss–Legendre quadrature; the two agree to ~1e-12 km/s (tested), the
first is cheaper. Default count time 60 s, noise `DOPPLER_SIGMA` = 0.1 mm/s.

**What `doppler_2way` returns.** The mean, over the count interval, of the rate of the
*one-way-equivalent* two-way phase range $\rho_\phi = \frac c2(t_R - t_T) + $ media, in km/s:
half the rate of the round-trip light path. Positive when the spacecraft recedes.

**Frequency.** The station transmits at $f_T$ (X-band uplink, `F_X_UPLINK` = 7.1495 GHz); the
transponder returns the carrier coherently times $M$ = 880/749 (`range.TURNAROUND`), so the
downlink is $f_{down} = M f_T$ = 8.4 GHz. The received phase at $t_R$ is $M f_T\,t_T(t_R)$, so the
two-way Doppler averaged over the count (reference minus received frequency, the DSN sign) is

$$\bar D = M f_T\,\frac{\tau(t_R + T_c/2) - \tau(t_R - T_c/2)}{T_c}
         = \frac{2 f_{down}}{c}\,\dot\rho\qquad(\tau = t_R - t_T = 2\rho/c),$$

`range_rate_to_hz`; the test suite checks it by counting cycles through `light_time` at the
two ends of a count. So 0.1 mm/s of $\dot\rho$ is 5.60e-3 Hz, and the paper's pairing "0.1 mm/s
at 60 s ... 2.8e-3 Hz" is $f_{down}\,v/c$: it holds when the 0.1 mm/s is the rate of the
**round-trip** path $2\dot\rho$, i.e. 0.05 mm/s of the one-way-equivalent rate returned here.
The two readings differ by a factor 2 in the Doppler weight.

`DOPPLER_SIGMA` is 0.1 mm/s of $\dot\rho$ (the paper's first statement, in the units in which
Doppler accuracy is conventionally quoted, one-way-equivalent range rate); the study takes the
sigma as a setting (`StudyConfig.doppler_sigma_km_s`, CLI ``--doppler-sigma`` in mm/s or
``--doppler-sigma-hz``), and reports the paper's 2.8e-3 Hz reading (0.05 mm/s) beside the default.

**Media.** With ``media=True`` the troposphere and ionosphere enter as the change of their
(phase) delay over the count (`lumiojax.measurements.media`, "Media in Doppler"); the
ionosphere's zenith delays refer to `iono_reference_hz` and are scaled per leg.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .._types import TDB, Array, Float
from ..constants import C_LIGHT
from ..frames import EarthOrientation
from ..lumio import BASELINE
from ..stations import COUNT_TIME, ESTRACK, Station, as_station_tuple
from . import media as md
from .common import as_state_fn, check_params, resolve_station, station_daytime
from .range import F_X_DOWNLINK, LIGHT_TIME_ITERATIONS, resolved_range

__all__ = [
    "two_way_rows",
    "doppler_2way",
    "range_rate_to_hz",
    "hz_to_range_rate",
    "DOPPLER_SIGMA",
    "PAPER_DOPPLER_SIGMA_HZ",
]

#: Doppler noise on the one-way-equivalent range rate [km/s] (0.1 mm/s at 60 s count time;
#: `lumio.BASELINE`).
DOPPLER_SIGMA = BASELINE.doppler_sigma_km_s
#: The paper's frequency statement of the Doppler noise [Hz] (= f_down · 0.1 mm/s / c).
PAPER_DOPPLER_SIGMA_HZ = BASELINE.doppler_sigma_hz


def range_rate_to_hz(range_rate, f_downlink: float = F_X_DOWNLINK):
    r"""Two-way Doppler shift [Hz] of a one-way-equivalent range rate [km/s]: $2 f\,\dot\rho/c$.

    Positive for a receding spacecraft (the DSN sign: reference minus received frequency).
    E.g. ``range_rate_to_hz(1e-7)`` = 5.60e-3 Hz at 8.4 GHz.
    """
    return 2.0 * f_downlink * range_rate / C_LIGHT


def hz_to_range_rate(doppler_hz, f_downlink: float = F_X_DOWNLINK):
    r"""Inverse of `range_rate_to_hz`: $\dot\rho = c\,\Delta f / (2 f)$ [km/s]."""
    return C_LIGHT * doppler_hz / (2.0 * f_downlink)


def doppler_2way(
    params: dict,
    t_receive: TDB,
    station: int | str | Station,
    *,
    spacecraft_state: Callable,
    eph,
    eo: EarthOrientation,
    stations=ESTRACK,
    count_time: float = COUNT_TIME,
    method: str = "difference",
    shapiro: bool = True,
    media: bool = True,
    iterations: int = LIGHT_TIME_ITERATIONS,
    nodes: int = 4,
    iono_reference_hz: float = md.IONO_REFERENCE_HZ,
) -> Float[Array, ""]:
    r"""Two-way Doppler averaged over the count interval centred on `t_receive` [km/s].

    **Arguments:**

    - `params`, `t_receive`, `station`, `spacecraft_state`, `eph`, `eo`, `stations`,
      `shapiro`, `media`, `iterations`: as `lumiojax.measurements.range_2way`; `t_receive` is
      the centre of the count interval.
    - `count_time`: $T_c$ [s] (default 60).
    - `method`: ``"difference"`` (differenced phase range, Moyer's formulation) or
      ``"integrated"`` (Gauss–Legendre integral of the instantaneous range rate, `nodes` nodes).
    - `iono_reference_hz`: the frequency [Hz] the ionosphere parameters refer to (static).

    **Returns:**

    The mean range rate over the interval [km/s] (positive when receding); multiply by
    `range_rate_to_hz` for Hz.
    """
    st = as_station_tuple(stations)
    check_params(params, len(st))
    if not count_time > 0:
        raise ValueError(f"count_time must be positive [s], got {count_time}")
    idx = resolve_station(station, st)
    sc_fn = as_state_fn(spacecraft_state)
    t_r = jnp.asarray(t_receive, dtype=float)
    day = station_daytime(t_r, idx, st)
    f_ref = float(iono_reference_hz)
    md.dispersive_scale(f_ref, F_X_DOWNLINK)  # validates the frequency

    def rho(t):
        return resolved_range(params, t, idx, sc_fn, eph, eo, st, shapiro, media, iterations,
                              -1.0, day, f_ref)

    if method == "difference":
        ends = jnp.stack([t_r - 0.5 * count_time, t_r + 0.5 * count_time])
        r = jax.vmap(rho)(ends)  # one trace for both ends
        # Divide by the interval the two float64 epochs actually span (their difference is exact):
        # the tags near 9e8 s round at 6e-8 s, which would otherwise show as 1e-9 km/s.
        return (r[1] - r[0]) / (ends[1] - ends[0])
    if method == "integrated":
        x, w = np.polynomial.legendre.leggauss(int(nodes))
        rate = lambda t: jax.jvp(rho, (t,), (jnp.ones_like(t),))[1]
        rates = jax.vmap(rate)(t_r + 0.5 * count_time * jnp.asarray(x))
        return 0.5 * jnp.dot(jnp.asarray(w), rates)
    raise ValueError(f"method must be 'difference' or 'integrated', got {method!r}")


def two_way_rows(
    params: dict,
    t_range: Float[Array, " n"],
    s_range,
    t_doppler: Float[Array, " m"],
    s_doppler,
    *,
    spacecraft_state: Callable,
    eph,
    eo: EarthOrientation,
    stations=ESTRACK,
    count_time: float = COUNT_TIME,
    shapiro: bool = True,
    media: bool = True,
    doppler_media: bool = True,
    iterations: int = LIGHT_TIME_ITERATIONS,
    iono_reference_hz: float = md.IONO_REFERENCE_HZ,
) -> tuple[Float[Array, " n"], Float[Array, " m"]]:
    r"""A tracking schedule's range and Doppler rows, with the light time traced once.

    ``range_2way`` at every ``(t_range[i], s_range[i])`` and ``doppler_2way`` (``method=
    "difference"``) at every ``(t_doppler[j], s_doppler[j])``, the same numbers bit for bit, as
    one `jax.vmap` of the range over the range epochs and both ends of every count (group or
    phase delay, day flag and media as per-row arrays). A program holding both kinds of row
    then holds one light-time solution instead of two, which is what its compile time follows.

    **Arguments:** as `range_2way` and `doppler_2way`, with stations as (possibly traced)
    integer indices into `stations`; `media` for the range rows, `doppler_media` for the
    Doppler rows (media in the Doppler rows, static).

    **Returns:** ``(range [km] (n,), doppler [km/s] (m,))``.
    """
    st = as_station_tuple(stations)
    check_params(params, len(st))
    if not count_time > 0:
        raise ValueError(f"count_time must be positive [s], got {count_time}")
    f_ref = float(iono_reference_hz)
    md.dispersive_scale(f_ref, F_X_DOWNLINK)  # validates the frequency
    sc_fn = as_state_fn(spacecraft_state)
    t_r, t_d = jnp.asarray(t_range, dtype=float), jnp.asarray(t_doppler, dtype=float)
    s_r, s_d = jnp.asarray(s_range), jnp.asarray(s_doppler)
    n, m = t_r.shape[0], t_d.shape[0]
    day = jax.vmap(lambda t, i: station_daytime(t, i, st))
    day_d = day(t_d, s_d)  # the whole count takes the time tag's day flag
    lo, hi = t_d - 0.5 * count_time, t_d + 0.5 * count_time
    ts = jnp.concatenate([t_r, lo, hi])
    idx = jnp.concatenate([s_r, s_d, s_d])
    days = jnp.concatenate([day(t_r, s_r), day_d, day_d])
    sign = jnp.concatenate([jnp.ones(n), -jnp.ones(2 * m)])  # group delay; phase delay
    any_media = media or doppler_media
    weight = None
    if any_media and not (media and doppler_media):
        weight = jnp.concatenate([jnp.full(n, media), jnp.full(2 * m, doppler_media)])

    def rho(t, i, dy, sg, w):
        return resolved_range(params, t, i, sc_fn, eph, eo, st, shapiro, any_media, iterations,
                              sg, dy, f_ref, w)

    if weight is None:
        r = jax.vmap(lambda t, i, dy, sg: rho(t, i, dy, sg, None))(ts, idx, days, sign)
    else:
        r = jax.vmap(rho)(ts, idx, days, sign, weight)
    # Divided by the interval the two float64 epochs span, as doppler_2way.
    return r[:n], (r[n + m:] - r[n:n + m]) / (hi - lo)
