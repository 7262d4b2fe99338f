"""Star catalogue (Hipparcos new reduction) and star directions at an epoch.

Two halves, as the rest of lumiojax:

- **set-up, on the host, with numpy**: `load_catalog` parses the fixed-width file ``hip2.dat`` of
  the Hipparcos new reduction (van Leeuwen 2007, A&A 474, 653; CDS catalogue I/311, 117 955
  stars), converts the Hipparcos magnitude Hp to Johnson V (Bessell 2000) and cuts on V;
  `Catalog.from_arrays` builds a catalogue from a user's own lists. Both validate their input.
- **in the model, jittable and vmappable**: `star_direction` propagates one star from the
  catalogue epoch J1991.25 to an epoch t with linear space motion and parallax, as seen from an
  observer at barycentric position r_obs; `aberration` turns such a geometric direction into an
  apparent one for an observer moving with velocity v_obs. `Catalog.directions` vmaps the former
  over the stars.

Units follow `lumiojax.constants` in the model (km, s TDB past J2000, rad); the catalogue keeps
the astrometrist's units: parallax in mas, proper motions in mas/yr, standard errors in mas or
mas/yr, magnitudes in mag. Positions are ICRS (= ICRF axes) at epoch J1991.25.

**Modules:** `astrometry` (`star_direction`, `direction_terms` (its linear terms for a
catalogue), `direction_partials`, `aberration`, `T_HIPPARCOS`,
the `Star` of one star's parameters), `hipparcos` (the ``hip2.dat`` reader `load_catalog`, its
row checks, `Catalog`, `Rejection`), `photometry` (Hp → V, `v_minus_hp`).
"""

from .astrometry import (
    JULIAN_YEAR as JULIAN_YEAR,
    MAS as MAS,
    T_HIPPARCOS as T_HIPPARCOS,
    Star as Star,
    aberration as aberration,
    catalog_stars as catalog_stars,
    direction_partials as direction_partials,
    direction_terms as direction_terms,
    star_direction as star_direction,
    star_from_catalog as star_from_catalog,
)
from .hipparcos import Catalog as Catalog, Rejection as Rejection, load_catalog as load_catalog
from .photometry import BV_RANGE as BV_RANGE, v_minus_hp as v_minus_hp

__all__ = [
    "Catalog",
    "Rejection",
    "load_catalog",
    "star_direction",
    "direction_partials",
    "direction_terms",
    "aberration",
    "v_minus_hp",
    "T_HIPPARCOS",
    "MAS",
    "Star",
    "star_from_catalog",
]
