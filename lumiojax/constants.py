"""The one statement of lumiojax's internal units, and the physical constants used everywhere.

**Internal units.** Every number inside lumiojax is in

- length: kilometre (km)
- time: second (s) of **TDB**, and epochs are **TDB seconds past J2000.0** (2000-01-01 12:00:00 TDB)
- mass: kilogram (kg)
- angle: radian (rad)
- velocity km/s, acceleration km/s², gravitational parameters km³/s², areas m² *only* at the
  spacecraft-description boundary (converted to km² there, see `forces.srp`).

Positions and velocities are in the ICRF (the DE kernels' frame, J2000 equator/equinox axes to
within the frame tie) unless a function says otherwise. Conversions between calendar time scales
happen once, at set-up, in `lumiojax.time` (astropy), never inside jitted code.
"""

from __future__ import annotations

# -- Exact or defining constants -----------------------------------------------------------------
#: Speed of light in vacuum [km/s] (exact, SI definition).
C_LIGHT = 299_792.458
#: Astronomical unit [km] (IAU 2012 Resolution B2, exact).
AU = 149_597_870.700
#: Seconds per day.
DAY = 86_400.0
#: Julian date of the J2000.0 epoch (2000-01-01 12:00:00 TDB).
JD_J2000 = 2_451_545.0

# -- Gravitational parameters [km^3/s^2] ---------------------------------------------------------
# DE421 values (Folkner, Williams & Boggs 2009, IPN PR 42-178; constants shipped in the `de421`
# PyPI package, given there in AU^3/day^2 and converted with DE421's AU and DAY below). GM_EARTH and
# GM_MOON
# come from GMB and EMRAT. The Moon's GM of GL0660B (4902.80030555 km^3/s^2) differs from DE421's
# by 4e-5 km^3/s^2, far below the paper's consider sigma of 1.4e-4 km^3/s^2.
_GM_AU3_DAY2 = {
    "sun": 2.959122082855911e-04,
    "mercury": 4.91254957186794e-11,
    "venus": 7.243452332698441e-10,
    "emb": 8.997011408268049e-10,
    "mars": 9.54954869562239e-11,
    "jupiter": 2.82534584085505e-07,
    "saturn": 8.459706073308477e-08,
    "uranus": 1.29202482579265e-08,
    "neptune": 1.52435910924974e-08,
    "pluto": 2.17844105199052e-12,
}
EMRAT = 81.3005690699153  #: Earth/Moon mass ratio of DE421.
#: DE421's own astronomical unit [km], with which its GMs in AU^3/day^2 were fitted.
AU_DE421 = 149_597_870.6996262
_AU3_DAY2_TO_KM3_S2 = AU_DE421**3 / DAY**2
GM: dict[str, float] = {k: v * _AU3_DAY2_TO_KM3_S2 for k, v in _GM_AU3_DAY2.items()}
GM["earth"] = GM["emb"] * EMRAT / (1.0 + EMRAT)
GM["moon"] = GM["emb"] / (1.0 + EMRAT)

GM_SUN = GM["sun"]
GM_EARTH = GM["earth"]
GM_MOON = GM["moon"]

# -- Radii [km] ----------------------------------------------------------------------------------
#: Mean radius of the Moon [km] (IAU WGCCRE 2015; also GL0660B's reference radius is 1738.0 km).
R_MOON = 1737.4
#: Reference radius of the GL0660B lunar gravity field [km].
R_MOON_GRAVITY = 1738.0
#: Equatorial radius of the Earth [km] (IERS 2010 conventions, GRS80/EGM2008 value 6378.1363).
R_EARTH = 6378.1363
#: Photospheric radius of the Sun [km] (IAU 2015 Resolution B3 nominal solar radius).
R_SUN = 695_700.0

# -- Solar radiation ----------------------------------------------------------------------------
#: Total solar irradiance at 1 AU [W/m^2] (Kopp & Lean 2011, 1360.8 W/m^2).
SOLAR_IRRADIANCE_1AU = 1360.8
