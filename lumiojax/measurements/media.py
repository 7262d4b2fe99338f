r"""Propagation-media delays of the radio signal: troposphere and ionosphere (one-way, km).

**Troposphere.** Zenith hydrostatic ("dry") and wet delays times the **Niell (1996) mapping
functions** (A. E. Niell, "Global mapping functions for the atmosphere delay at radio
wavelengths", J. Geophys. Res. 101(B2), 3227–3246), the navigation standard before VMF/GMF:

$$m(\epsilon) = \frac{1 + \frac{a}{1 + \frac{b}{1 + c}}}
{\sin\epsilon + \frac{a}{\sin\epsilon + \frac{b}{\sin\epsilon + c}}},$$

with latitude-interpolated (15°…75°, clamped) coefficients, a seasonal term for the hydrostatic
part, $a = \bar a - a_{amp}\cos(2\pi(\mathrm{doy} - 28)/365.25)$ (half a year later in the south),
and the hydrostatic height correction $(1/\sin\epsilon - m(\epsilon; a_{ht}, b_{ht}, c_{ht}))\,h$
[h in km]. Coefficients are Niell's Tables 3 and 4. At ε ≥ 10° Niell's model is good to ≲ 1 cm
of slant delay, far below the paper's zenith-delay consider sigma of 4 cm times m(10°) ≈ 5.6.

Nominal zenith delays: hydrostatic from Saastamoinen (1972) with the standard-atmosphere
pressure at the station height, $Z_h = 0.0022768\,P/(1 - 0.00266\cos 2\varphi - 0.00028\,h)$ [m,
P in hPa, h in km]; wet 0.1 m. Only their partials matter for the covariance analysis.

**Ionosphere.** A thin-shell (single-layer) mapping function at height $H$ = 350 km,
$m(\epsilon) = 1/\sqrt{1 - (R_E\cos\epsilon / (R_E + H))^2}$ (the IGS/Klobuchar single-layer
model), times a zenith delay $z$ that switches between a **day** and a **night** parameter by
the station's **local mean solar time** at the receive time tag: day for 06:00 ≤ LMST < 18:00,
night otherwise (one day and one night bias per station for the whole arc; a Doppler count takes
the value at its time tag for both ends, so the switch never produces a jump).

*Reference band.* The ionosphere is dispersive: a group delay is $40.3\,\mathrm{TEC}/f^2$, so a
zenith delay means nothing without the frequency it refers to. The parameters ``iono_day`` and
``iono_night`` are zenith delays **at a reference frequency** $f_{ref}$ (`IONO_REFERENCE_HZ` by
default), and each leg of a link at frequency $f$ is scaled by $(f_{ref}/f)^2$
(`dispersive_scale`): for the X-band link, $(f_{ref}/7.15\,\mathrm{GHz})^2$ on the uplink and
$(f_{ref}/8.4\,\mathrm{GHz})^2$ on the downlink. The troposphere is not dispersive at radio
frequencies and is never scaled.

*Why S-band is the default reference.* The DSN delivers its ionospheric calibrations, and
navigation teams quote their uncertainties, as **one-way zenith range delays at the nominal
S-band frequency of 2295 MHz**; the orbit-determination program scales them to the frequency
actually tracked (DSN 820-013, TRK-2-23 "Media Calibration Interface": "the calibration
represents the one-way ionospheric range delay to the spacecraft, in meters at a nominal S-band
frequency of 2295 MHz. The Orbit Determination Program (ODP) adjusts the calibration to the
tracking frequency"; the MESSENGER radio-science archive describes its ION files, which are
TRK-2-23 files, the same way). ESOC flight dynamics, which calibrates
ESTRACK data from GNSS-derived TEC maps (Feltens et al. 2018, "Tropospheric and ionospheric
media calibrations based on global navigation satellite system observation data", J. Space
Weather Space Clim. 8, A30), works in TEC and scales to each link's frequency the same way.
Read in that convention, Table 3's 0.55 m (day) and 0.6 m (night) are 7.2 and 7.8 TECU of
zenith calibration error, the order of the error of GNSS-derived TEC maps; read as X-band delays
they would be 96 and 105 TECU, more than the whole daytime ionosphere at mid-latitudes. So the
default is $f_{ref}$ = 2295 MHz; `X_BAND_REFERENCE_HZ` (8.4 GHz) gives the other reading. (The
DSN Telecommunications Link Design Handbook, 810-005, has media modules too; their text was not
available here, so nothing is cited from them.)

*Media in Doppler.* A Doppler count measures the change of the phase path over the count, so a
media delay enters it as its change over the count interval: IERS Conventions (2010), ch. 9,
"for Doppler techniques which use time-differenced phases as observables, the models ...
should be time-differenced as well". With a constant zenith bias $z$ that change is
$z\,[m(\epsilon(t_R + T_c/2)) - m(\epsilon(t_R - T_c/2))]/T_c$, i.e. the bias times the rate
of the mapping function, which is what `doppler_2way` computes with ``media=True``. The study's
``doppler_media="none"`` drops media from the Doppler rows (as if Doppler were calibrated
independently, or the media were modelled in range only); it is a setting for comparison, not
physics.

*Sign.* The group delay (range) is positive, the phase delay (Doppler) is its negative (the
ionosphere advances the carrier phase); `lumiojax.measurements.doppler` takes the phase delay.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from .._types import Array, Float

__all__ = [
    "niell_hydrostatic",
    "niell_wet",
    "niell_coefficients",
    "ionosphere_mapping",
    "saastamoinen_zenith_hydrostatic",
    "NOMINAL_ZENITH_WET",
    "NOMINAL_IONO_DAY",
    "NOMINAL_IONO_NIGHT",
    "IONO_REFERENCE_HZ",
    "S_BAND_REFERENCE_HZ",
    "X_BAND_REFERENCE_HZ",
    "TECU_DELAY_M",
    "dispersive_scale",
    "tec_to_zenith_delay",
    "zenith_delay_to_tec",
    "IONO_SHELL_HEIGHT",
    "local_mean_solar_hours",
    "is_daytime",
    "day_of_year",
    "hydrostatic_mapping",
    "wet_mapping",
]

# Niell (1996), Table 3 (hydrostatic: average and amplitude) and Table 4 (wet), at |lat| =
# 15, 30, 45, 60, 75 deg; a, b, c per row.
_LATS = np.array([15.0, 30.0, 45.0, 60.0, 75.0])
_H_AVG = np.array([
    [1.2769934e-3, 2.9153695e-3, 62.610505e-3],
    [1.2683230e-3, 2.9152299e-3, 62.837393e-3],
    [1.2465397e-3, 2.9288445e-3, 63.721774e-3],
    [1.2196049e-3, 2.9022565e-3, 63.824265e-3],
    [1.2045996e-3, 2.9024912e-3, 64.258455e-3],
])  # fmt: skip
_H_AMP = np.array([
    [0.0, 0.0, 0.0],
    [1.2709626e-5, 2.1414979e-5, 9.0128400e-5],
    [2.6523662e-5, 3.0160779e-5, 4.3497037e-5],
    [3.4000452e-5, 7.2562722e-5, 84.795348e-5],
    [4.1202191e-5, 11.723375e-5, 170.37206e-5],
])  # fmt: skip
_W = np.array([
    [5.8021897e-4, 1.4275268e-3, 4.3472961e-2],
    [5.6794847e-4, 1.5138625e-3, 4.6729510e-2],
    [5.8118019e-4, 1.4572752e-3, 4.3908931e-2],
    [5.9727542e-4, 1.5007428e-3, 4.4626982e-2],
    [6.1641693e-4, 1.7599082e-3, 5.4736038e-2],
])  # fmt: skip
_H_HT = (2.53e-5, 5.49e-3, 1.14e-3)  # height correction a, b, c (per km)

#: Nominal zenith wet delay [km] (0.1 m, a typical mid-latitude value).
NOMINAL_ZENITH_WET = 1e-4
#: Nominal S-band (2295 MHz) of the DSN's ionospheric calibrations [Hz] (TRK-2-23).
S_BAND_REFERENCE_HZ = 2.295e9
#: The X-band downlink (8.4 GHz) as a reference [Hz]: the other reading of a zenith delay.
X_BAND_REFERENCE_HZ = 8.4e9
#: Default reference frequency of the ``iono_day``/``iono_night`` parameters and their sigmas
#: [Hz]: S-band, the convention in which media calibration uncertainties are quoted.
IONO_REFERENCE_HZ = S_BAND_REFERENCE_HZ
#: Group delay of 1 TECU (1e16 electrons/m²) at 1 Hz, times f²: [m·Hz²].
TECU_DELAY_M = 40.3e16


def tec_to_zenith_delay(tec_u, f_hz: float):
    """Ionospheric group delay [km] of `tec_u` TECU at frequency `f_hz`: 40.3·TEC/f²."""
    return TECU_DELAY_M * tec_u / f_hz**2 * 1e-3


def zenith_delay_to_tec(delay_km, f_hz: float):
    """TEC [TECU] whose group delay at `f_hz` is `delay_km` (inverse of `tec_to_zenith_delay`)."""
    return delay_km * 1e3 * f_hz**2 / TECU_DELAY_M


def dispersive_scale(f_reference_hz: float, f_link_hz: float) -> float:
    """Factor $(f_{ref}/f)^2$ from an ionospheric delay at `f_reference_hz` to one at
    `f_link_hz` (host floats). Raises ValueError unless both are positive and finite."""
    for name, f in (("f_reference_hz", f_reference_hz), ("f_link_hz", f_link_hz)):
        if not (math.isfinite(f) and f > 0):
            raise ValueError(f"{name} must be a positive frequency in Hz, got {f!r}")
    return (float(f_reference_hz) / float(f_link_hz)) ** 2


#: Nominal zenith ionospheric group delay at `IONO_REFERENCE_HZ`, day and night [km]: TEC = 25
#: and 5 TECU (1.91 m and 0.38 m at S-band; 0.14 m and 0.03 m at X-band). Only the partials
#: matter to a covariance analysis; the nominal value enters only the computed observable.
NOMINAL_IONO_DAY = tec_to_zenith_delay(25.0, IONO_REFERENCE_HZ)
NOMINAL_IONO_NIGHT = tec_to_zenith_delay(5.0, IONO_REFERENCE_HZ)
#: Height of the ionospheric thin shell [km].
IONO_SHELL_HEIGHT = 350.0
_R_IONO = 6371.0  # mean Earth radius of the single-layer model [km]


def _continued_fraction(sin_el, a, b, c):
    top = 1.0 + a / (1.0 + b / (1.0 + c))
    return top / (sin_el + a / (sin_el + b / (sin_el + c)))


def day_of_year(t: Float[Array, ""]) -> Float[Array, ""]:
    """Day of year (1 = Jan 1.0, fractional) of TDB epoch `t` [s past J2000], mean-year form.

    Days since 2000-01-01T00 modulo 365.25, plus 1: within a day of the calendar value, which is
    all Niell's annual term (1/365.25 per day) needs.
    """
    return jnp.mod(t / 86400.0 + 0.5, 365.25) + 1.0


def niell_coefficients(lat_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Niell's (a, b, c) at geodetic latitude `lat_deg` (host-side, numpy): hydrostatic average,
    hydrostatic amplitude and wet, each (3,), linear in |lat| and clamped outside 15..75 deg."""
    x = min(max(abs(float(lat_deg)), 15.0), 75.0)
    return tuple(np.array([np.interp(x, _LATS, tab[:, k]) for k in range(3)])
                 for tab in (_H_AVG, _H_AMP, _W))


def hydrostatic_mapping(el, avg, amp, south, height_km, t):
    """Niell hydrostatic mapping from tabulated coefficients (`niell_coefficients`): `avg`,
    `amp` (..., 3), `south` 1.0 for a southern station (else 0.0), `height_km` [km], `t`
    [TDB s]; `niell_hydrostatic` for one station by latitude."""
    # `south` is 1.0 for a southern station: its seasons are half a year later, cos(x + π) = −cos x.
    season = jnp.cos(2.0 * jnp.pi * (day_of_year(t) - 28.0) / 365.25) * (1.0 - 2.0 * south)
    a, b, c = (avg[..., k] - amp[..., k] * season for k in range(3))
    s = jnp.sin(el)
    dm = (1.0 / s - _continued_fraction(s, *_H_HT)) * height_km
    return _continued_fraction(s, a, b, c) + dm


def wet_mapping(el, w):
    """Niell wet mapping from its tabulated coefficients `w` (..., 3) (`niell_coefficients`)."""
    return _continued_fraction(jnp.sin(el), w[..., 0], w[..., 1], w[..., 2])


def niell_hydrostatic(
    el: Float[Array, ""], lat: float, height_km: float, t: Float[Array, ""]
) -> Float[Array, ""]:
    """Niell (1996) hydrostatic mapping function (with the height correction).

    **Arguments:**

    - `el`: elevation [rad] (meaningful ≳ 3°).
    - `lat`: geodetic latitude [rad] (a host float: the coefficients are looked up at set-up);
      `height_km`: ellipsoidal height [km].
    - `t`: epoch [TDB s past J2000] (for the annual term; southern stations get doy + 365.25/2).

    **Returns:**

    The dimensionless mapping function (1 at the zenith).
    """
    avg, amp, _ = niell_coefficients(math.degrees(lat))
    return hydrostatic_mapping(el, avg, amp, 1.0 if lat < 0 else 0.0, height_km, t)


def niell_wet(el: Float[Array, ""], lat: float) -> Float[Array, ""]:
    """Niell (1996) wet mapping function.

    **Arguments:** `el` [rad]; `lat`: geodetic latitude [rad] (host float).

    **Returns:** the dimensionless mapping function.
    """
    return wet_mapping(el, niell_coefficients(math.degrees(lat))[2])


def ionosphere_mapping(el: Float[Array, ""], shell_height: float = IONO_SHELL_HEIGHT):
    r"""Thin-shell ionospheric mapping function $1/\sqrt{1-(R\cos\epsilon/(R+H))^2}$.

    **Arguments:** `el` [rad]; `shell_height` H [km] (default 350).

    **Returns:** the obliquity factor (1 at the zenith, ≈ 2.6 at 10°… for H = 350 km).
    """
    x = _R_IONO * jnp.cos(el) / (_R_IONO + shell_height)
    return 1.0 / jnp.sqrt(1.0 - x * x)


def saastamoinen_zenith_hydrostatic(lat: float, height_km: float) -> float:
    """Nominal zenith hydrostatic delay [km]: Saastamoinen with standard-atmosphere pressure.

    $P = 1013.25\\,(1 - 2.2557\\times10^{-5} h_m)^{5.2568}$ hPa (Berg 1948), then
    $Z_h = 0.0022768\\,P / (1 - 0.00266\\cos 2\\varphi - 0.00028\\,h_{km})$ m.

    **Arguments:** `lat` [rad], `height_km` [km] (host-side floats).

    **Returns:** the zenith hydrostatic delay [km] (≈ 2.3e-3 at sea level).
    """
    p = 1013.25 * (1.0 - 2.2557e-5 * height_km * 1e3) ** 5.2568
    return 0.0022768 * p / (1.0 - 0.00266 * math.cos(2.0 * lat) - 0.00028 * height_km) * 1e-3


def local_mean_solar_hours(t: Float[Array, ""], lon: float) -> Float[Array, ""]:
    """Local mean solar time [h, 0..24) at east longitude `lon` [rad] for TDB epoch `t`.

    UT is taken as TDB − 69.184 s (TT − TAI = 32.184 s plus the 37 leap seconds; UT1 − UTC and
    TDB − TT, < 1 s and 2 ms, do not matter to a day/night switch).
    """
    ut_hours = (t - 69.184) / 3600.0 + 12.0  # J2000 is 12:00
    return jnp.mod(ut_hours + jnp.degrees(lon) / 15.0, 24.0)


def is_daytime(t: Float[Array, ""], lon: float) -> Float[Array, ""]:
    """True when 06:00 ≤ local mean solar time < 18:00 at the station (ionosphere day value)."""
    h = local_mean_solar_hours(t, lon)
    return (h >= 6.0) & (h < 18.0)
