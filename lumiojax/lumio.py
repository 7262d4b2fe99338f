"""The LUMIO baseline scenario of AAS 25-744: every number of the paper's set-up, once, with units
and sources.

`Scenario` states each value in the units the paper uses, with the line of the paper (or of the
source that fills a gap) beside it; its properties convert to internal units (km, s, kg, rad; see
`lumiojax.constants`), so a reader can check each against the paper. `BASELINE` is the paper's
baseline; every default elsewhere reads it: `Dynamics.lumio` (field degrees, batch length),
`estimation.lumio_table3` (Table 3), `measurements.noise_sigmas`/`default_params` (noise and
media sigmas), `visibility.VisibilityRules` (camera rules, magnitude cut), `stations`
(tracking passes, count time), `study.StudyConfig` and the command line, the experiments and the
benchmarks. Settings that are lumiojax's own choices (the mapping grid, integration tolerances)
are marked as such.
`reference_trajectory()` gives the generated LUMIO quasi-halo and its science cycles (cached).
`published_results()` gives the paper's tables for comparison.
"""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources

__all__ = ["Scenario", "BASELINE", "published_results", "reference_trajectory"]

_DEG = math.pi / 180.0


@dataclasses.dataclass(frozen=True)
class Scenario:
    """The paper's baseline (AAS 25-744 §Simulation procedure, Tables 2 and 3), every number once.

    Fields carry the paper's units in their names and the source beside them; the properties
    give internal units. Build a variant with `dataclasses.replace(BASELINE, ...)`.
    """

    # -- Period (§Dynamical model: "September 2027 and February 2029") -------------------------
    start_utc: str = "2027-09-01T00:00:00"
    end_utc: str = "2029-03-01T00:00:00"

    # -- Spacecraft (Table 2; mass: Cervone et al. 2023, with margins) -------------------------
    mass_kg: float = 28.7
    bus_areas_m2: tuple[float, float, float] = (0.04, 0.06, 0.06)  # front / top / side
    bus_reflectivity: float = 0.0
    bus_diffusivity: float = 0.25
    panel_area_m2: float = 0.144
    panel_reflectivity: float = 0.115
    panel_diffusivity: float = 0.25

    # -- Dynamics (§Dynamical model: "spherical harmonics up to the degree and order 20") ------
    degree_earth: int = 20
    degree_moon: int = 20

    # -- Radiometric tracking (§Measurement model) ----------------------------------------------
    stations: tuple[str, ...] = ("CEBREROS", "MALARGUE", "NEW_NORCIA", "KOUROU")
    pass_hours: tuple[float, float, float] = (3.0, 2.0, 3.0)  # start / middle / end of a cycle
    count_time_s: float = 60.0
    range_sigma_m: float = 15.0
    doppler_sigma_mm_s: float = 0.1  # at 60 s count time
    doppler_sigma_hz: float = 2.8e-3  # "corresponding to a frequency variation of 2.8e-3 Hz"
    elevation_mask_deg: float = 10.0  # not stated in the paper; the ESTRACK usual minimum

    # -- Occultations (§Measurement model) -------------------------------------------------------
    vmax: float = 6.0
    occultation_sigma_s: float = 1.0
    exclusion_deg: float = 17.5  # Sun and Earth from the LUMIO-Cam boresight
    fov_deg: float = 6.0  # LUMIO-Cam field of view (Cervone et al. 2023)

    # -- A priori / consider (Table 3) -----------------------------------------------------------
    sigma_position_km: float = 100.0
    sigma_velocity_km_s: float = 0.1
    sigma_stochastic_km_s2: float = 1e-12
    stochastic_batch_h: float = 8.0
    sigma_srp_scale: float = 1.0
    sigma_moon_radius_m: float = 100.0
    sigma_gm_moon_km3_s2: float = 1.4e-4
    sigma_gm_earth_km3_s2: float = 5e-4
    sigma_star_deg: float = 8.54e-4  # UCACT-PI, per RA/Dec axis
    sigma_station_m: float = 0.1
    sigma_trop_wet_m: float = 0.04
    sigma_trop_dry_m: float = 0.04
    sigma_iono_day_m: float = 0.55
    sigma_iono_night_m: float = 0.6
    sigma_pole_rad: float = 15e-9
    sigma_ut1_s: float = 25e-5

    # -- lumiojax's own choices (not in the paper) ----------------------------------------------
    grid_step_s: float = 600.0  # mapping grid of σ_RTN(t): 10 min
    rtol: float = 1e-12  # integration tolerances of the reference and its variational equations
    atol: float = 1e-12

    @property
    def sigma_star_rad(self) -> float:
        """The paper's star-position sigma per axis [rad] (8.54e-4° = 3.07″)."""
        return self.sigma_star_deg * _DEG

    @property
    def sigma_moon_radius_km(self) -> float:
        """Table 3's Moon-shape (radius) sigma [km]."""
        return self.sigma_moon_radius_m * 1e-3

    @property
    def range_sigma_km(self) -> float:
        """Two-way range noise [km]."""
        return self.range_sigma_m * 1e-3

    @property
    def doppler_sigma_km_s(self) -> float:
        """Doppler noise as a one-way-equivalent range rate [km/s]."""
        return self.doppler_sigma_mm_s * 1e-6

    @property
    def batch_length_s(self) -> float:
        """Length of a stochastic-acceleration batch [s]."""
        return self.stochastic_batch_h * 3600.0

    @property
    def pass_lengths_s(self) -> tuple[float, float, float]:
        """Tracking pass lengths [s] at the start, middle and end of a cycle."""
        return tuple(h * 3600.0 for h in self.pass_hours)

    def table3(self) -> dict[str, float]:
        """Table 3's a priori and consider sigmas in internal units (km, km/s, km/s², km³/s²,
        rad, s; the star sigma in degrees as the paper states it)."""
        return {
            "position_km": self.sigma_position_km,  # "Widely open"
            "velocity_km_s": self.sigma_velocity_km_s,
            "stochastic_km_s2": self.sigma_stochastic_km_s2,  # body axes, per batch
            "srp_scale": self.sigma_srp_scale,  # "100% of the acceleration"
            "moon_radius_km": self.sigma_moon_radius_km,  # Fok et al. 2011
            "gm_moon_km3_s2": self.sigma_gm_moon_km3_s2,
            "gm_earth_km3_s2": self.sigma_gm_earth_km3_s2,
            "star_deg": self.sigma_star_deg,  # "From UCACT-PI", per RA/Dec axis
            "station_km": self.sigma_station_m * 1e-3,  # per axis
            "trop_wet_km": self.sigma_trop_wet_m * 1e-3,
            "trop_dry_km": self.sigma_trop_dry_m * 1e-3,
            "iono_day_km": self.sigma_iono_day_m * 1e-3,
            "iono_night_km": self.sigma_iono_night_m * 1e-3,
            "pole_rad": self.sigma_pole_rad,
            "ut1_s": self.sigma_ut1_s,
        }


#: The paper's baseline scenario.
BASELINE = Scenario()


def published_results() -> dict:
    """The paper's published tables (per-cycle RTN averages, Tables 4 and 5) as a dict.

    Transcribed from the LaTeX source; see ``lumiojax/data/PROVENANCE.md``.
    """
    text = resources.files("lumiojax").joinpath("data/paper_aas25744.json").read_text()
    return json.loads(text)


def reference_trajectory(*args, **kwargs):
    """LUMIO's reference quasi-halo over the paper's period and its science cycles (cached).

    See `lumiojax.trajectory.reference.reference_trajectory` for the arguments.
    """
    from .trajectory.reference import reference_trajectory as _reference

    return _reference(*args, **kwargs)
