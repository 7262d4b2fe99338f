r"""Two-way range between an ESTRACK station and the spacecraft, with light time, Shapiro and media.

**Observable.** The *one-way-equivalent* two-way range at receive time tag $t_R$ [TDB s],

$$\rho = \tfrac{c}{2}\,(t_R - t_T) + \tfrac12\,(\Delta_{up} + \Delta_{down})\quad[\mathrm{km}],$$

with $t_T$ the transmit epoch solved from the light-time equations and $\Delta$ the media delays
(`lumiojax.measurements.media`) of each leg; noise `RANGE_SIGMA` = 15 m (the paper's).

**Light time, positions and the Shapiro delay** (Moyer 2000): see
`lumiojax.measurements.lighttime`, which solves the light-time equations of each
observation.

**Neglected** (each stated with its size in range): the GCRS→BCRS Lorentz and scale terms of the
station's geocentric vector ($(v_E\cdot x)v_E/2c^2$, $L_C x$: ≲ 0.1 m, nearly constant over a pass);
the station's proper time vs TDB (the time tag is taken as TDB; the rate difference ~1.5e-8 over
a 3-s round trip is ~1 cm of range); tides, plate motion (in `station_dx`); the media's effect
on the light-time solution (a 10-m delay moves $t_B$ by 3e-8 s: 3e-8 km); the antenna offsets and
transponder/station delays (calibrated out in practice).

**Parameters** (a dict pytree; every leaf differentiable, `default_params` gives the nominal one):

- ``"station_dx"``: (S, 3) ITRS offsets of the station positions [km];
- ``"trop_dry"``, ``"trop_wet"``: (S,) zenith tropospheric delays [km] (Niell mapping);
- ``"iono_day"``, ``"iono_night"``: (S,) zenith ionospheric group delays [km] at the reference
  frequency `iono_reference_hz` (default `media.IONO_REFERENCE_HZ`, S-band 2295 MHz, the
  convention of media calibrations), scaled by $(f_{ref}/f)^2$ to each leg's frequency;
- ``"eop"``: ``{"xp", "yp"}`` polar-motion offsets [rad] and ``"ut1"``: UT1 offset [s];

plus whatever the `spacecraft_state(t, params)` callable reads (e.g. an initial state). The
paper's consider sigmas (Table 3) are `consider_sigmas`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import jax.numpy as jnp
import numpy as np

from .._types import TDB, Array, Float
from ..constants import C_LIGHT
from ..frames import EarthOrientation
from ..lumio import BASELINE
from ..stations import ESTRACK, Station, as_station_tuple
from . import media as md
from .common import as_state_fn, check_params, resolve_station, station_daytime
from .lighttime import LightTime, solve_light_time

__all__ = [
    "range_2way",
    "light_time",
    "LightTime",
    "default_params",
    "consider_sigmas",
    "noise_sigmas",
    "RANGE_SIGMA",
    "TURNAROUND",
    "F_X_DOWNLINK",
    "F_X_UPLINK",
    "LIGHT_TIME_ITERATIONS",
    "resolved_range",
]

#: Range noise [km] (the paper: a conservative 15 m; `lumio.BASELINE`).
RANGE_SIGMA = BASELINE.range_sigma_km
#: X-band downlink carrier [Hz] and the DSN/ESA X-band transponder turnaround ratio 880/749.
F_X_DOWNLINK = 8.4e9
TURNAROUND = 880.0 / 749.0
#: X-band uplink carrier [Hz] (= downlink / turnaround, 7.15 GHz).
F_X_UPLINK = F_X_DOWNLINK / TURNAROUND
#: Fixed-point steps per leg of the light-time solution (3 reach float64; one more for margin).
LIGHT_TIME_ITERATIONS = 4

# The paper's Table 3 consider sigmas of the measurement parameters, in internal units, from the
# one statement of the baseline (`lumio.BASELINE.table3()`).
_T3 = BASELINE.table3()
_TABLE3 = {
    "station_dx": _T3["station_km"],  # 0.1 m per ITRS component
    "trop_dry": _T3["trop_dry_km"],  # 0.04 m
    "trop_wet": _T3["trop_wet_km"],  # 0.04 m
    "iono_day": _T3["iono_day_km"],  # 0.55 m
    "iono_night": _T3["iono_night_km"],  # 0.6 m
    "xp": _T3["pole_rad"],  # rad
    "yp": _T3["pole_rad"],  # rad
    "ut1": _T3["ut1_s"],  # s
}


# -- parameters ----------------------------------------------------------------------------------
def default_params(stations: Mapping[str, Station] | tuple = ESTRACK) -> dict:
    """Nominal measurement parameters for `stations` (default `ESTRACK`), internal units.

    Station offsets 0; zenith hydrostatic delay from Saastamoinen at the station height
    (≈ 2.0–2.3 m); zenith wet 0.1 m; zenith ionosphere at the default reference frequency
    (S-band) of 25 TECU by day, 5 TECU by night (1.91 m and 0.38 m; 0.14 m and 0.03 m at the
    X-band downlink); EOP offsets 0. See `lumiojax.measurements.media`.

    **Returns:** the parameter dict (see the module docstring for keys and shapes).
    """
    st = as_station_tuple(stations)
    n = len(st)
    dry = [md.saastamoinen_zenith_hydrostatic(math.radians(s.lat_deg), s.alt_km) for s in st]
    return {
        "station_dx": jnp.zeros((n, 3)),
        "trop_dry": jnp.asarray(dry),
        "trop_wet": jnp.full((n,), md.NOMINAL_ZENITH_WET),
        "iono_day": jnp.full((n,), md.NOMINAL_IONO_DAY),
        "iono_night": jnp.full((n,), md.NOMINAL_IONO_NIGHT),
        "eop": {"xp": jnp.asarray(0.0), "yp": jnp.asarray(0.0), "ut1": jnp.asarray(0.0)},
    }


def _positive(name, v):
    v = float(v)
    if not (v > 0.0 and math.isfinite(v)):
        raise ValueError(f"sigma {name!r} must be positive and finite, got {v}")
    return v


def consider_sigmas(stations: Mapping[str, Station] | tuple = ESTRACK, **overrides: float) -> dict:
    """The paper's Table 3 consider sigmas, as a pytree shaped like `default_params`.

    Station position 0.1 m per component; troposphere wet and dry 0.04 m; ionosphere day 0.55 m,
    night 0.6 m (zenith delays at the parameters' reference frequency, S-band by default; each
    for every station); pole x, y 15e-9 rad; UT1 25e-5 s. Internal units
    (km, rad, s).

    **Arguments:**

    - `stations`: as `default_params`.
    - `overrides`: replace a sigma by key (``station_dx``, ``trop_dry``, ``trop_wet``,
      ``iono_day``, ``iono_night``, ``xp``, ``yp``, ``ut1``), internal units; must be positive.

    **Returns:** the sigma pytree.
    """
    unknown = set(overrides) - set(_TABLE3)
    if unknown:
        raise ValueError(f"unknown sigma(s) {sorted(unknown)}; known: {sorted(_TABLE3)}")
    s = {k: _positive(k, overrides.get(k, v)) for k, v in _TABLE3.items()}
    n = len(as_station_tuple(stations))
    return {
        "station_dx": jnp.full((n, 3), s["station_dx"]),
        "trop_dry": jnp.full((n,), s["trop_dry"]),
        "trop_wet": jnp.full((n,), s["trop_wet"]),
        "iono_day": jnp.full((n,), s["iono_day"]),
        "iono_night": jnp.full((n,), s["iono_night"]),
        "eop": {k: jnp.asarray(s[k]) for k in ("xp", "yp", "ut1")},
    }


def noise_sigmas(range_sigma: float = RANGE_SIGMA, doppler_sigma: float | None = None) -> dict:
    """Measurement noise: ``{"range": km, "doppler": km/s}`` (defaults 15 m and 0.1 mm/s).

    Non-positive sigmas raise `ValueError`.
    """
    from .doppler import DOPPLER_SIGMA

    d = DOPPLER_SIGMA if doppler_sigma is None else doppler_sigma
    return {"range": _positive("range", range_sigma), "doppler": _positive("doppler", d)}


def _media_delay(params, idx, lt, t_r, stations, iono_sign, day, iono_ref_hz):
    """One-way-equivalent media delay ½(Δ_up + Δ_down) [km]; `iono_sign` −1 for phase; the
    ionosphere parameters refer to `iono_ref_hz` and are scaled by (f_ref/f)² per leg."""
    st = as_station_tuple(stations)
    # Niell's coefficients depend on the station latitude only: tabulate them at trace time.
    co = [md.niell_coefficients(s.lat_deg) for s in st]
    avg, amp, wet = (jnp.asarray(np.stack([c[k] for c in co]))[idx] for k in range(3))
    south = jnp.asarray([1.0 if s.lat_deg < 0 else 0.0 for s in st])[idx]
    h = jnp.asarray([s.alt_km for s in st])[idx]
    zd, zw = params["trop_dry"][idx], params["trop_wet"][idx]
    zi = jnp.where(day, params["iono_day"][idx], params["iono_night"][idx])

    def leg(el, iono_scale):
        trop = (md.hydrostatic_mapping(el, avg, amp, south, h, t_r) * zd
                + md.wet_mapping(el, wet) * zw)
        return trop + iono_sign * iono_scale * md.ionosphere_mapping(el) * zi

    # Dispersive: each leg's delay is the reference-frequency delay times (f_ref/f_leg)², so the
    # uplink (7.15 GHz) carries turnaround² = (f_down/f_up)² times the downlink's.
    return 0.5 * (leg(lt.el_transmit, md.dispersive_scale(iono_ref_hz, F_X_UPLINK))
                  + leg(lt.el_receive, md.dispersive_scale(iono_ref_hz, F_X_DOWNLINK)))


def resolved_range(params, t_r, idx, sc_fn, eph, eo, stations, shapiro, media, iterations,
                   iono_sign, day, iono_ref_hz=md.IONO_REFERENCE_HZ, media_weight=None):
    """The one-way-equivalent two-way range [km] for resolved inputs: what `range_2way` and
    `lumiojax.measurements.doppler_2way` evaluate. `idx`, `sc_fn` as `solve_light_time`;
    `iono_sign` +1 (group delay) or −1 (phase), a number or an array (so that range and phase
    rows can share one trace); `day` the ionosphere's day flag (`station_daytime`);
    `iono_ref_hz` the frequency of the ionosphere parameters; `media_weight` (with `media`):
    None, or a boolean per row, to keep or drop the media delay (a select: exact either way)."""
    lt = solve_light_time(params, t_r, idx, sc_fn, eph, eo, stations, shapiro, iterations)
    rho = 0.5 * C_LIGHT * (lt.tau_down + lt.tau_up)
    if media:
        delay = _media_delay(params, idx, lt, t_r, stations, iono_sign, day, iono_ref_hz)
        rho = rho + delay if media_weight is None else jnp.where(media_weight, rho + delay, rho)
    return rho


def light_time(
    params: dict,
    t_receive: TDB,
    station: int | str | Station,
    *,
    spacecraft_state: Callable,
    eph,
    eo: EarthOrientation,
    stations=ESTRACK,
    shapiro: bool = True,
    iterations: int = LIGHT_TIME_ITERATIONS,
) -> LightTime:
    """The two-way light-time solution (diagnostics: convergence, Shapiro, elevations).

    **Arguments:** as `range_2way`.

    **Returns:** a `LightTime`.
    """
    st = as_station_tuple(stations)
    check_params(params, len(st))
    return solve_light_time(params, t_receive, resolve_station(station, st),
                            as_state_fn(spacecraft_state), eph, eo, st, shapiro, iterations)


def range_2way(
    params: dict,
    t_receive: TDB,
    station: int | str | Station,
    *,
    spacecraft_state: Callable,
    eph,
    eo: EarthOrientation,
    stations=ESTRACK,
    shapiro: bool = True,
    media: bool = True,
    phase: bool = False,
    iterations: int = LIGHT_TIME_ITERATIONS,
    iono_reference_hz: float = md.IONO_REFERENCE_HZ,
) -> Float[Array, ""]:
    r"""Two-way range (one-way equivalent) at receive time tag `t_receive` [km].

    $\rho = \frac c2 (\tau_d + \tau_u) + \frac12(\Delta_{up} + \Delta_{down})$; see the module
    docstring. A pure function of `params`: ``jax.vmap`` it over epochs and stations,
    ``jax.jacfwd`` it for the partials.

    **Arguments:**

    - `params`: the parameter pytree (`default_params` plus what `spacecraft_state` reads).
    - `t_receive`: receive time tag [TDB s past J2000], scalar.
    - `station`: index into `stations` (int, may be traced), or a name / `Station` (host-side).
    - `spacecraft_state`: ``(t, params) -> (6,)`` geocentric ICRF state [km, km/s], or a
      `Trajectory` (then independent of `params`).
    - `eph`: the `Ephemeris`; `eo`: Earth orientation tables covering the epochs.
    - `stations`: the station set the index refers to (default `ESTRACK`).
    - `shapiro`, `media`: include the Shapiro delay / the media delays (static).
    - `phase`: phase (Doppler) instead of group (range) delay: the ionosphere enters negative.
    - `iterations`: fixed-point steps per leg (static).
    - `iono_reference_hz`: the frequency [Hz] that the ``iono_day``/``iono_night`` zenith
      delays refer to (static; default S-band 2295 MHz, see `lumiojax.measurements.media`).

    **Returns:**

    The range [km], scalar. An epoch outside the trajectory, ephemeris or Earth orientation
    span raises (an `eqx.error_if` of that object).
    """
    st = as_station_tuple(stations)
    check_params(params, len(st))
    idx = resolve_station(station, st)
    md.dispersive_scale(iono_reference_hz, F_X_DOWNLINK)  # validates the frequency
    return resolved_range(params, t_receive, idx, as_state_fn(spacecraft_state), eph, eo, st,
                          shapiro, media, iterations, -1.0 if phase else 1.0,
                          station_daytime(t_receive, idx, st), float(iono_reference_hz))
