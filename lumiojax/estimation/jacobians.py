r"""The estimation-level Jacobian container: one arc's linearisation, free of every sigma.

`Jacobians` holds what autodiff gives once per arc: the stacked observables' Jacobian $H$ with
its column names, each row's kind and mask, the occultation rows' $dE/dt$, and the state
partials $\Phi(t)$ on the mapping grid with the reference states there. Noise sigmas and a priori
sigmas are *not* part of it: they enter only the covariance calls
(`mapping.covariance_analysis`, `sensitivity.ArcSensitivity`, `sensitivity.sweep_arc`), so one
set of Jacobians serves every noise setting, Moon-shape model and star sigma. `row_sigmas` turns
per-kind noise sigmas into the per-row vector those calls take.

Row kinds: `RANGE` and `DOPPLER` (`stations`), `OCCULTATION` (event times).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..stations import DOPPLER, RANGE

__all__ = ["Jacobians", "OCCULTATION", "ROW_KINDS", "RADIOMETRIC", "WITH_OCCULTATIONS",
           "row_sigmas"]

OCCULTATION = 2  #: row kind of an occultation time (after stations.RANGE = 0, DOPPLER = 1)
#: Row kinds and their names (for messages and reports).
ROW_KINDS = {RANGE: "range", DOPPLER: "doppler", OCCULTATION: "occultation"}
#: The two scenarios of the paper: radiometric rows only, and with the occultation rows.
RADIOMETRIC, WITH_OCCULTATIONS = "radiometric", "radiometric+occultations"


@dataclasses.dataclass
class Jacobians:
    r"""One arc's linearisation (autodiff, computed once; no sigmas).

    **Fields:**

    - `H`: (m, n) Jacobian of the stacked observables [row units per column unit].
    - `names`: (n,) column names (the `estimation.parameters` scheme).
    - `kind`: (m,) row kinds (`RANGE`, `DOPPLER`, `OCCULTATION`).
    - `mask`: (m,) True for a real row (padding rows are False).
    - `dEdt`: (m,) $dE/dt$ [km/s] of the occultation rows (1 elsewhere).
    - `phi`: (grid, 6, p) state partials $\partial x(t)/\partial p$ on the mapping grid, with
      column names `phi_names`.
    - `grid_ts`: (grid,) epochs [TDB s]; `grid_states`: (grid, 6) reference states there
      (geocentric ICRF, km, km/s).
    """

    H: np.ndarray
    names: list
    kind: np.ndarray
    mask: np.ndarray
    dEdt: np.ndarray
    phi: np.ndarray
    phi_names: list
    grid_ts: np.ndarray
    grid_states: np.ndarray

    @property
    def occultation(self) -> np.ndarray:
        """(m,) True on the occultation rows."""
        return np.asarray(self.kind) == OCCULTATION

    def scenarios(self) -> dict[str, np.ndarray]:
        """The paper's two scenarios as row masks: radiometric-only, and with occultations."""
        mask = np.asarray(self.mask, dtype=bool)
        return {RADIOMETRIC: mask & ~self.occultation, WITH_OCCULTATIONS: mask}

    def row_sigmas(self, range_km: float, doppler_km_s: float,
                   occultation_s: float) -> np.ndarray:
        """(m,) noise sigmas of the rows from one sigma per kind (`row_sigmas`)."""
        return row_sigmas(self.kind, range_km, doppler_km_s, occultation_s)


def row_sigmas(kind, range_km: float, doppler_km_s: float, occultation_s: float) -> np.ndarray:
    """(m,) noise sigma of each row from its kind: range [km], Doppler (one-way-equivalent
    range rate) [km/s], occultation time [s]. Each must be positive and finite."""
    kind = np.asarray(kind)
    out = np.empty(kind.shape, dtype=float)
    for k, v in ((RANGE, range_km), (DOPPLER, doppler_km_s), (OCCULTATION, occultation_s)):
        v = float(v)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"the {ROW_KINDS[k]} noise sigma must be positive and finite, got "
                             f"{v}; give the standard deviation in the row's units (km, km/s, s)")
        out[kind == k] = v
    unknown = ~np.isin(kind, list(ROW_KINDS))
    if np.any(unknown):
        raise ValueError(f"unknown row kinds {sorted(set(kind[unknown].tolist()))}; "
                         f"known: {ROW_KINDS}")
    return out
