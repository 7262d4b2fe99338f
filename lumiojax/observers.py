"""Observers for occultation geometry: anything that implements `TrajectoryLike`.

The occultation code (`lumiojax.occultation`) takes an observer that implements
`lumiojax.protocols.TrajectoryLike`: a span `t0`, `t1` [TDB s] and a method

    state(t) -> (6,)   geocentric ICRF position [km] and velocity [km/s] at TDB epoch t.

A `lumiojax.propagation.Trajectory` is such an observer (the spacecraft). This module adds
`GroundObserver`, a fixed site on the Earth given by geodetic coordinates: its ITRS position
comes from the closed-form geodetic → Cartesian map on the reference ellipsoid, and its GCRS
(= ICRF-aligned, geocentric) state from the ITRS → GCRS rotation of `lumiojax.frames`,

    r = R(t) r_ITRS,    v = Ṙ(t) r_ITRS.

Ignored: tides and plate motion (cm), which no occultation timing here resolves.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

from ._types import TDB, State6, Vec3
from .frames import EarthOrientation, itrs_to_gcrs_and_rate
from .protocols import identity_hash

__all__ = ["GroundObserver", "ELLIPSOIDS", "geodetic_to_itrs"]

#: Reference ellipsoids (equatorial radius a [km], flattening f).
#: WGS84: NIMA TR8350.2 (3rd ed., 2000), a = 6378137 m, 1/f = 298.257223563.
#: GRS80: Moritz (2000), J. Geodesy 74, 128, a = 6378137 m, 1/f = 298.257222101.
ELLIPSOIDS: dict[str, tuple[float, float]] = {
    "WGS84": (6378.137, 1.0 / 298.257223563),
    "GRS80": (6378.137, 1.0 / 298.257222101),
}


def geodetic_to_itrs(
    lat: Float[ArrayLike, ""],
    lon: Float[ArrayLike, ""],
    height: Float[ArrayLike, ""],
    ellipsoid: str = "WGS84",
) -> Vec3:
    r"""Geodetic latitude, longitude and ellipsoidal height → ITRS Cartesian position.

    The closed form on an ellipsoid of equatorial radius $a$ and flattening $f$
    ($e^2 = f(2 - f)$, prime-vertical radius $N = a/\sqrt{1 - e^2\sin^2\varphi}$):

    $$x = (N + h)\cos\varphi\cos\lambda,\quad y = (N + h)\cos\varphi\sin\lambda,\quad
    z = \big(N(1 - e^2) + h\big)\sin\varphi.$$

    **Arguments:**

    - `lat`: geodetic latitude φ [rad].
    - `lon`: longitude λ [rad], east positive.
    - `height`: height above the ellipsoid h [km].
    - `ellipsoid`: ``"WGS84"`` (default, as astropy's `EarthLocation.from_geodetic`) or
      ``"GRS80"`` (static).

    **Returns:**

    ITRS position (3,) [km].
    """
    if ellipsoid not in ELLIPSOIDS:
        raise ValueError(f"unknown ellipsoid {ellipsoid!r}; choose one of {sorted(ELLIPSOIDS)}")
    a, f = ELLIPSOIDS[ellipsoid]
    e2 = f * (2.0 - f)
    sφ, cφ = jnp.sin(lat), jnp.cos(lat)
    n = a / jnp.sqrt(1.0 - e2 * sφ * sφ)
    return jnp.stack(
        [
            (n + height) * cφ * jnp.cos(lon),
            (n + height) * cφ * jnp.sin(lon),
            (n * (1.0 - e2) + height) * sφ,
        ]
    )


class GroundObserver(eqx.Module):
    """A fixed site on the Earth, as an observer with a geocentric ICRF `state(t)`.

    **Arguments:**

    - `lat_deg`: geodetic latitude [deg], in [−90, 90].
    - `lon_deg`: longitude [deg], east positive, in [−180, 360].
    - `height_m`: height above the ellipsoid [m], in [−11 000, 100 000] (the deepest trench to
      the edge of space: anything else is a unit mistake).
    - `earth_orientation`: the ITRS ↔ GCRS tables (`lumiojax.frames.EarthOrientation.build`)
      covering every epoch the observer is used at; default: built over the LUMIO period
      (2027-08 .. 2029-03); pass your own for other epochs.
    - `ellipsoid`: ``"WGS84"`` (default) or ``"GRS80"``.

    The coordinates are stored as arrays, so `jax.jacfwd` gives partials of anything built on
    `state` with respect to the site (e.g. a station position as a consider parameter).

    Implements `lumiojax.protocols.TrajectoryLike`: `t0`, `t1` are the span of its
    `earth_orientation` tables (``t_start``, ``t_stop``), over which `state` is valid.
    """

    __hash__ = identity_hash  # jax.jit(traj.state) works (lumiojax.protocols)

    lat_deg: Float[Array, ""]
    lon_deg: Float[Array, ""]
    height_m: Float[Array, ""]
    earth_orientation: EarthOrientation
    ellipsoid: str = eqx.field(static=True)

    def __init__(
        self,
        lat_deg: float,
        lon_deg: float,
        height_m: float,
        earth_orientation: EarthOrientation | None = None,
        ellipsoid: str = "WGS84",
    ):
        for name, x in (("lat_deg", lat_deg), ("lon_deg", lon_deg), ("height_m", height_m)):
            if jnp.ndim(x) != 0:
                raise ValueError(
                    f"{name} must be a scalar, got shape {jnp.shape(x)}; one site per observer"
                )
        self.lat_deg = jnp.asarray(lat_deg, dtype=float)
        self.lon_deg = jnp.asarray(lon_deg, dtype=float)
        self.height_m = jnp.asarray(height_m, dtype=float)
        # Before the (seconds-long) default Earth orientation tables are built.
        _check_site(self.lat_deg, self.lon_deg, self.height_m)
        self.earth_orientation = (
            EarthOrientation.build() if earth_orientation is None else earth_orientation
        )
        self.ellipsoid = ellipsoid

    def __check_init__(self):
        if self.ellipsoid not in ELLIPSOIDS:
            raise ValueError(
                f"unknown ellipsoid {self.ellipsoid!r}; choose one of {sorted(ELLIPSOIDS)}"
            )
        if not isinstance(self.earth_orientation, EarthOrientation):
            raise ValueError(
                "earth_orientation must be a lumiojax.frames.EarthOrientation "
                "(build it with EarthOrientation.build(t_start, t_stop))"
            )
        _check_site(self.lat_deg, self.lon_deg, self.height_m)

    @property
    def t0(self) -> float:
        """Start of the span [TDB s]: that of the `earth_orientation` tables."""
        return float(self.earth_orientation.t_start)

    @property
    def t1(self) -> float:
        """End of the span [TDB s]: that of the `earth_orientation` tables."""
        return float(self.earth_orientation.t_stop)

    @property
    def itrs_position(self) -> Vec3:
        """ITRS position of the site [km]."""
        return geodetic_to_itrs(
            jnp.deg2rad(self.lat_deg),
            jnp.deg2rad(self.lon_deg),
            self.height_m * 1e-3,
            self.ellipsoid,
        )

    def state(self, t: TDB) -> State6:
        """Geocentric ICRF (GCRS-aligned) state of the site at epoch `t`.

        **Arguments:**

        - `t`: epoch [TDB s past J2000], inside the `earth_orientation` span (else an
          `eqx.error_if` error).

        **Returns:**

        (6,) position [km] and velocity [km/s], $r = R\\,r_{ITRS}$, $v = \\dot R\\,r_{ITRS}$.
        """
        t = jnp.asarray(t, dtype=float)
        if t.ndim != 0:
            raise ValueError(
                f"GroundObserver.state takes one epoch, got shape {t.shape}; use jax.vmap"
            )
        r_itrs = self.itrs_position
        R, dR = itrs_to_gcrs_and_rate(self.earth_orientation, t)
        return jnp.concatenate([R @ r_itrs, dR @ r_itrs])

    def position(self, t: TDB) -> Vec3:
        """Geocentric ICRF position [km] at `t`."""
        return self.state(t)[:3]


def _check_site(lat_deg, lon_deg, height_m) -> None:
    """The site's ranges (concrete values only; traced ones, under jit, pass through)."""
    try:
        lat, lon, h = float(lat_deg), float(lon_deg), float(height_m)
    except (TypeError, jax.errors.ConcretizationTypeError):
        return
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ValueError(f"lat_deg = {lat} is outside [-90, 90] degrees (geodetic latitude)")
    if not (math.isfinite(lon) and -180.0 <= lon <= 360.0):
        raise ValueError(f"lon_deg = {lon} is outside [-180, 360] degrees (east longitude)")
    if not (math.isfinite(h) and -11_000.0 <= h <= 100_000.0):
        raise ValueError(
            f"height_m = {h} is outside [-11000, 100000] m; give the ellipsoidal height "
            "in metres"
        )
