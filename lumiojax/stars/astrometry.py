"""Star directions at an epoch: Hipparcos astrometry with proper motion and parallax.

The model half of `lumiojax.stars`, jittable and vmappable: `star_direction` propagates one
star from the catalogue epoch J1991.25 to an epoch t with linear space motion and parallax, as
seen from an observer at barycentric position r_obs; `aberration` turns such a geometric
direction into an apparent one for an observer moving with velocity v_obs. `Star` holds one
star's astrometric parameters (as `lumiojax.occultation` takes them), `star_from_catalog` and
`catalog_stars` read them from a `Catalog`.

Units follow `lumiojax.constants` (km, s TDB past J2000, rad); the star's parameters keep the
astrometrist's units: parallax in mas, proper motions in mas/yr. Positions are ICRS (= ICRF
axes) at epoch J1991.25.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from astropy.time import Time
from jaxtyping import Array, ArrayLike, Float

from .. import checks
from .._types import TDB, Vec3
from ..constants import AU, C_LIGHT, DAY
from ..time import tdb

__all__ = [
    "Star",
    "star_from_catalog",
    "catalog_stars",
    "star_direction",
    "direction_partials",
    "direction_terms",
    "aberration",
    "T_HIPPARCOS",
    "MAS",
    "JULIAN_YEAR",
]

# -- Constants (with provenance) -----------------------------------------------------------------
#: One milliarcsecond in radians.
MAS = math.pi / (180.0 * 3600.0 * 1000.0)
#: Julian year [s]: the time unit of the proper motions (IAU; ESA 1997 Vol. 1 §1.2.2).
JULIAN_YEAR = 365.25 * DAY
#: Catalogue epoch of I/311 (and I/239), J1991.25, in TDB seconds past J2000. The epoch is
#: JD 2448349.0625 TT (ESA 1997, Vol. 1 §1.2.3); astropy turns it into TDB (the 1.6 ms TDB−TT
#: difference moves a star by < 1e-8 mas). Computed once here, at import, on the host.
T_HIPPARCOS: float = float(tdb(Time(1991.25, format="jyear", scale="tt")))


class Star(NamedTuple):
    """Astrometric parameters of one star (ICRS, epoch J1991.25), as in `Catalog`.

    `ra`, `dec` [rad]; `plx` parallax [mas]; `pm_ra` = μα cos δ, `pm_dec` [mas/yr].
    """

    ra: Any
    dec: Any
    plx: Any
    pm_ra: Any
    pm_dec: Any


def star_from_catalog(catalog, i: int) -> Star:
    """The `Star` at row `i` of a `lumiojax.stars.Catalog`."""
    return Star(
        catalog.ra[i], catalog.dec[i], catalog.parallax[i], catalog.pm_ra[i], catalog.pm_dec[i]
    )


def catalog_stars(catalog) -> Star:
    """All stars of a `lumiojax.stars.Catalog` as one `Star` of arrays (one entry per star)."""
    return Star(catalog.ra, catalog.dec, catalog.parallax, catalog.pm_ra, catalog.pm_dec)


# -- Directions (jittable) -------------------------------------------------------------------------
def _check_scalar(name: str, x) -> None:
    if jnp.ndim(x) != 0:
        raise ValueError(
            f"{name} must be a scalar (one star, one epoch), got shape {jnp.shape(x)}; "
            "use jax.vmap for many stars, or Catalog.directions"
        )


def _normal_triad(ra, dec, *, axis: int):
    """r₀, p₀, q₀ of `star_direction` (components along `axis`)."""
    sa, ca = jnp.sin(ra), jnp.cos(ra)
    sd, cd = jnp.sin(dec), jnp.cos(dec)
    r0 = jnp.stack([cd * ca, cd * sa, sd], axis=axis)
    p0 = jnp.stack([-sa, ca, jnp.zeros_like(sa)], axis=axis)
    q0 = jnp.stack([-sd * ca, -sd * sa, cd], axis=axis)
    return r0, p0, q0


def direction_terms(stars: Star) -> tuple[Float[Array, "n 3"], Float[Array, "n 3"], Array]:
    r"""The linear terms of `star_direction` for many stars at once: (r₀, m, c).

    `star_direction` is the unit vector of $x(t) = r_0 + \tau(t)\,m - c\,b_O(t)$, with
    $m = p_0 μ_{α*} + q_0 μ_δ$ [rad per Julian year], $c = ϖ/A$ [1/km] and τ the Julian years
    since J1991.25 (`T_HIPPARCOS`, `JULIAN_YEAR`). Linear in τ and in the observer's position,
    so the direction's projections on many epochs' vectors are matrix products: this is what
    the occultation search's screen uses for a whole catalogue.

    **Arguments:**

    - `stars`: a `Star` of arrays of shape (n,) (`catalog_stars`).

    **Returns:**

    r₀ (n, 3), m (n, 3) [rad/yr], c (n,) [1/km].
    """
    r0, p0, q0 = _normal_triad(stars.ra, stars.dec, axis=-1)
    m = MAS * (stars.pm_ra[..., None] * p0 + stars.pm_dec[..., None] * q0)
    return r0, m, stars.plx * (MAS / AU)


def star_direction(
    ra: Float[ArrayLike, ""],
    dec: Float[ArrayLike, ""],
    plx: Float[ArrayLike, ""],
    pm_ra: Float[ArrayLike, ""],
    pm_dec: Float[ArrayLike, ""],
    t: TDB,
    r_obs: Vec3,
) -> Vec3:
    """Geometric (astrometric) unit direction to one star at epoch t, from an observer at r_obs.

    The rigorous vector model of the Hipparcos catalogue (ESA 1997, Vol. 1 §1.2.8 and §1.5.5;
    Butkevich & Lindegren 2014, A&A 570, A62) with linear space motion. With the normal triad at
    the catalogue epoch T₀ = J1991.25,

        r₀ = (cos δ cos α, cos δ sin α, sin δ),
        p₀ = (−sin α, cos α, 0),   q₀ = (−sin δ cos α, −sin δ sin α, cos δ),

    the star's barycentric position divided by its distance A/ϖ at T₀ is
    r₀ + τ (p₀ μα* + q₀ μδ), τ = t − T₀ [Julian years], and the observer at b_O sees it along

        u ∝ r₀ + τ (p₀ μα* + q₀ μδ) − ϖ b_O / A,

    normalised. No division by ϖ occurs, so ϖ ≤ 0 (distant stars with a negative measured
    parallax) is handled as the catalogue intends.

    Neglected: the radial velocity (I/311 gives none), i.e. perspective acceleration
    ≈ μ μr τ² with μr = v_r ϖ / A; for α Cen A (v_r = −22 km/s) this is ≈ 0.085" by 2028, for
    most stars well below 1 mas. Also not applied: aberration (see `aberration`), light
    deflection, and the star's light-time (as in the Hipparcos model).

    **Arguments:**

    - `ra`, `dec`: α, δ [rad], ICRS at J1991.25 (scalars; vmap for many stars).
    - `plx`: parallax ϖ [mas].
    - `pm_ra`: μα* = μα cos δ [mas/yr]; `pm_dec`: μδ [mas/yr].
    - `t`: epoch [TDB s past J2000].
    - `r_obs`: the observer's barycentric position b_O [km, ICRF], shape (3,).

    **Returns:**

    Unit vector (3,), ICRF, from the observer to the star, at the epoch t.
    """
    for name, x in (("ra", ra), ("dec", dec), ("plx", plx), ("pm_ra", pm_ra),
                    ("pm_dec", pm_dec), ("t", t)):  # fmt: skip
        _check_scalar(name, x)
    if jnp.shape(r_obs) != (3,):
        raise ValueError(
            f"r_obs must be one barycentric position of shape (3,) [km], got {jnp.shape(r_obs)}; "
            "use jax.vmap for many observer positions"
        )
    r0, p0, q0 = _normal_triad(ra, dec, axis=0)
    # The normal triad is fixed at T0: the motion is linear in Cartesian space, not along a
    # great circle, which is what makes the model rigorous over decades.
    tau = (t - T_HIPPARCOS) / JULIAN_YEAR  # Julian years since J1991.25
    # Everything scaled by ϖ/A: the star sits at r0 + τ μ, the observer at ϖ b_O / A.
    x = r0 + (tau * MAS) * (pm_ra * p0 + pm_dec * q0) - (plx * MAS / AU) * jnp.asarray(r_obs)
    return x / jnp.linalg.norm(x)


def direction_partials(
    ra: Float[ArrayLike, ""],
    dec: Float[ArrayLike, ""],
    plx: Float[ArrayLike, ""],
    pm_ra: Float[ArrayLike, ""],
    pm_dec: Float[ArrayLike, ""],
    t: TDB,
    r_obs: Vec3,
) -> Float[Array, "3 2"]:
    """Partial derivatives of `star_direction` with respect to the star's α and δ.

    Forward mode (`jax.jacfwd`) through `star_direction`; well defined everywhere except at the
    poles (|δ| = π/2, where α is not a coordinate). For a star with no parallax or proper
    motion the columns are cos δ p₀ and q₀.

    **Arguments:**

    As `star_direction`.

    **Returns:**

    (3, 2) matrix [∂u/∂α, ∂u/∂δ] [1/rad], ICRF.
    """
    f = lambda a, d: star_direction(a, d, plx, pm_ra, pm_dec, t, r_obs)
    du_da, du_dd = jax.jacfwd(f, argnums=(0, 1))(
        jnp.asarray(ra, dtype=float), jnp.asarray(dec, dtype=float)
    )
    return jnp.stack([du_da, du_dd], axis=-1)


def aberration(u: Vec3, v_obs: Vec3) -> Vec3:
    """Apparent direction of a star for a moving observer (special-relativistic aberration).

    Exact special-relativistic aberration, all orders in β = v/c (e.g. Klioner 2003, AJ 125,
    1580, eq. 29; the form of ERFA's ``eraAb`` without its solar light-deflection term):

        u' = [u/γ + (1 + (u·β)/(1 + 1/γ)) β] / (1 + u·β),   γ = (1 − β²)^(−1/2).

    Use for apparent directions (camera field-of-view checks); `star_direction` stays geometric.
    For LUMIO (|v| ≈ 30 km/s, β ≈ 1e-4) the shift is up to ≈ 20".

    **Arguments:**

    - `u`: geometric unit direction to the star (3,), ICRF (e.g. from `star_direction`).
    - `v_obs`: the observer's barycentric velocity [km/s, ICRF], shape (3,).

    **Returns:**

    Apparent unit direction (3,), ICRF.
    """
    if jnp.shape(u) != (3,) or jnp.shape(v_obs) != (3,):
        raise ValueError(
            f"u and v_obs must have shape (3,), got {jnp.shape(u)} and {jnp.shape(v_obs)}; "
            "use jax.vmap for many stars"
        )
    # Kept out of star_direction: the observer's aberration shifts the star and the lunar limb
    # behind it alike, so occultation geometry needs none; camera FoV checks need apparent ones.
    beta = jnp.asarray(v_obs) / C_LIGHT
    b2 = jnp.dot(beta, beta)
    beta = checks.check(
        beta, b2 >= 1.0, "observer speed >= c: v_obs must be in km/s (|v_obs| < 299792.458)"
    )
    inv_gamma = jnp.sqrt(1.0 - b2)
    f = jnp.dot(u, beta)
    w = inv_gamma * u + (1.0 + f / (1.0 + inv_gamma)) * beta
    # The exact formula yields a unit vector already; normalising removes rounding only.
    return w / jnp.linalg.norm(w)
