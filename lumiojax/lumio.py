"""The LUMIO baseline scenario of AAS 25-744: every number of the paper's set-up, with units and
sources.

Values are stated in the units the paper uses and converted to internal units (km, s, kg, rad; see
`lumiojax.constants`) by the properties below, so a reader can check each against the paper.
`reference_trajectory()` gives the generated LUMIO quasi-halo and its science cycles (cached).
`published_results()` gives the paper's tables for comparison.
"""

from __future__ import annotations

import dataclasses
import json
import math
from importlib import resources

__all__ = ["LumioScenario", "BASELINE", "published_results", "reference_trajectory"]

_DEG = math.pi / 180.0


@dataclasses.dataclass(frozen=True)
class LumioScenario:
    """The paper's baseline (AAS 25-744 §Simulation procedure, Tables 2 and 3).

    Fields carry the paper's units in their names; use them through the helpers of the modules that
    need them (`forces.srp.lumio_spacecraft`, `estimation`, `stations`, `visibility`).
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

    # -- Radiometric tracking (§Measurement model) ----------------------------------------------
    stations: tuple[str, ...] = ("CEBREROS", "MALARGUE", "NEW_NORCIA", "KOUROU")
    pass_hours: tuple[float, float, float] = (3.0, 2.0, 3.0)  # start / middle / end of a cycle
    count_time_s: float = 60.0
    range_sigma_m: float = 15.0
    doppler_sigma_mm_s: float = 0.1  # "corresponding to a frequency variation of 2.8e-3 Hz"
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

    @property
    def sigma_star_rad(self) -> float:
        """The paper's star-position sigma per axis [rad] (8.54e-4° = 3.07″)."""
        return self.sigma_star_deg * _DEG

    @property
    def sigma_moon_radius_km(self) -> float:
        return self.sigma_moon_radius_m * 1e-3


#: The paper's baseline scenario.
BASELINE = LumioScenario()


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
