"""The spacecraft's equations of motion: the sum of configured force terms as a diffrax vector
field.

**Frame and centre.** The state ``y = (r, v)`` is the spacecraft's position [km] and velocity [km/s]
relative to the **Earth's centre**, on **ICRF axes** (GCRS-aligned, non-rotating). LUMIO's ranging
stations and its RTN frame are Earth-centred, and the Moon enters as a (strong) third body. Every
third-body term carries its indirect part (the Earth's own acceleration towards that body), so the
equations hold in the accelerating, non-rotating geocentric frame.

**Force model** (the paper's, § Dynamical model):

- point masses of the Earth (central), the Moon, the Sun and the planetary system barycentres
  Mercury…Neptune from the ephemeris, GMs from DE421 (`lumiojax.constants.GM`);
- 1PN Schwarzschild terms of the Earth (central body) and of the Sun (differential: spacecraft
  minus Earth, see `forces.point_mass.solar_schwarzschild_differential`);
- spherical harmonics of the Earth (ITRS, EGM2008) and of the Moon (DE421 principal axes, GL0660B),
  degree and order 20 by default; only their non-central parts (the central terms are the point
  masses above). The Moon's harmonics act on the spacecraft only: their pull on the Earth
  (indirect term, ~1e-16 km/s² at the Earth) is neglected;
- flat-plate SRP with conical Earth and Moon shadows and a per-arc scale factor;
- piecewise-constant stochastic accelerations in body axes (8-h batches).

**Parameters** are a dict pytree (`Dynamics.default_params`), every leaf differentiable:

- ``"gm"``: ``{body: GM [km³/s²]}`` for the centre and every third body;
- ``"srp_scale"``: scalar SRP scale factor (nominal 1);
- ``"stochastic"``: ``(n_batches, 3)`` body-axes accelerations [km/s²] (nominal 0);
- ``"earth_C"``, ``"earth_S"``, ``"moon_C"``, ``"moon_S"``: normalised field coefficients, when
  those fields are configured.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import constants
from .attitude import body_to_icrf
from .ephemeris import Ephemeris
from .forces import point_mass as pm
from .forces.harmonics import spherical_harmonics_acceleration
from .forces.srp import LUMIO_SPACECRAFT, SpacecraftSurfaces, srp_acceleration
from .forces.stochastic import BATCH_LENGTH, batch_edges, stochastic_acceleration
from .frames import EarthOrientation, gcrs_to_itrs, moon_pa_rotation
from .gravity import GravityField
from .lumio import BASELINE

__all__ = ["Dynamics", "PLANETS"]

#: The planetary system barycentres perturbing LUMIO (Pluto's pull, ~1e-19 km/s², is left out).
PLANETS = ("mercury", "venus", "mars", "jupiter", "saturn", "uranus", "neptune")

Params = dict


#: Gap [s] between an arc's end and its first padding batch (see `Dynamics.lumio`).
_PAD_GAP = 1.0


class Dynamics(eqx.Module):
    r"""Geocentric ICRF equations of motion $\dot y = f(t, y, p)$ of the spacecraft.

    Build the paper's model with `Dynamics.lumio(...)`, or configure terms one by one. Call it as a
    diffrax vector field: ``Dynamics(...)(t, y, params)`` returns $(\mathbf v, \mathbf a)$.

    **Arguments:**

    - `ephemeris`: the `Ephemeris` supplying body positions (and lunar librations when the Moon's
      field is on).
    - `third_bodies`: names of the point-mass perturbers (the Moon and Sun included).
    - `relativity`: include the Earth's and the Sun's 1PN Schwarzschild terms.
    - `earth_field`, `earth_orientation`: the Earth's field (ITRS) and the ITRS↔GCRS tables it
      needs; both or neither.
    - `moon_field`: the Moon's field (principal axes; the ephemeris must carry librations).
    - `spacecraft`: the flat-plate model for SRP, or None for no SRP.
    - `stochastic_edges`: batch edges [TDB s] of the stochastic accelerations, or None for none.
    """

    ephemeris: Ephemeris
    third_bodies: tuple[str, ...] = eqx.field(static=True)
    relativity: bool = eqx.field(static=True)
    earth_field: GravityField | None
    earth_orientation: EarthOrientation | None
    moon_field: GravityField | None
    spacecraft: SpacecraftSurfaces | None
    # An array leaf, not a static field: arcs with the same number of batches share one compiled
    # propagation (the study pads every arc to one batch count); the edges are the solver's jump
    # times.
    stochastic_edges: Float[Array, " n+1"] | None

    def __init__(
        self,
        ephemeris: Ephemeris,
        third_bodies=("moon", "sun", *PLANETS),
        relativity: bool = True,
        earth_field: GravityField | None = None,
        earth_orientation: EarthOrientation | None = None,
        moon_field: GravityField | None = None,
        spacecraft: SpacecraftSurfaces | None = None,
        stochastic_edges=None,
    ):
        self.ephemeris = ephemeris
        self.third_bodies = tuple(third_bodies)
        self.relativity = bool(relativity)
        self.earth_field = earth_field
        self.earth_orientation = earth_orientation
        self.moon_field = moon_field
        self.spacecraft = spacecraft
        if stochastic_edges is None:
            self.stochastic_edges = None
        elif isinstance(stochastic_edges, jax.core.Tracer):
            self.stochastic_edges = jnp.ravel(stochastic_edges)
        else:
            self.stochastic_edges = jnp.asarray(
                np.asarray(stochastic_edges, dtype=np.float64).ravel()
            )

    def __check_init__(self):
        unknown = [b for b in self.third_bodies if b not in constants.GM or b == "earth"]
        if unknown:
            raise ValueError(
                f"unknown third bodies {unknown}; choose from "
                f"{sorted(k for k in constants.GM if k not in ('earth', 'emb'))}"
            )
        missing = [b for b in ("earth", *self.third_bodies) if b not in self.ephemeris.bodies]
        if missing:
            raise ValueError(
                f"the ephemeris ({self.ephemeris.kernel_name}) has no {missing}; it knows "
                f"{list(self.ephemeris.bodies)}"
            )
        if (self.earth_field is None) != (self.earth_orientation is None):
            raise ValueError(
                "the Earth's field needs an EarthOrientation (ITRS<->GCRS) and vice versa: give "
                "both earth_field and earth_orientation, or neither"
            )
        if self.earth_field is not None and self.earth_field.frame != "itrs":
            raise ValueError(
                f"earth_field must be in the 'itrs' frame, got {self.earth_field.frame!r}"
            )
        if self.moon_field is not None and self.moon_field.frame != "moon_pa":
            raise ValueError(
                f"moon_field must be in the 'moon_pa' frame, got {self.moon_field.frame!r}"
            )
        if self.stochastic_edges is not None and not isinstance(
            self.stochastic_edges, jax.core.Tracer
        ):
            e = np.asarray(self.stochastic_edges)
            if e.size < 2 or not np.all(np.diff(e) > 0):
                raise ValueError(
                    "stochastic_edges must be a strictly increasing sequence of >= 2 epochs "
                    "(use lumiojax.forces.stochastic.batch_edges)"
                )

    # -- construction ----------------------------------------------------------------------------

    @classmethod
    def lumio(
        cls,
        ephemeris: Ephemeris | None = None,
        *,
        t0: float | None = None,
        t1: float | None = None,
        degree_earth: int = BASELINE.degree_earth,
        degree_moon: int = BASELINE.degree_moon,
        srp: bool = True,
        spacecraft: SpacecraftSurfaces = LUMIO_SPACECRAFT,
        batch_length: float = BATCH_LENGTH,
        n_batches: int | None = None,
        earth_orientation: EarthOrientation | None = None,
        relativity: bool = True,
    ) -> Dynamics:
        """The paper's force model (see the module docstring).

        **Arguments:**

        - `ephemeris`: defaults to `Ephemeris.default()` (DE421 over the LUMIO period).
        - `t0`, `t1`: the arc [TDB s]; when both are given, stochastic batches of `batch_length`
          seconds cover it (else no stochastic accelerations).
        - `n_batches`: pad to exactly this many batches of `batch_length` from `t0` (the ones
          after `t1` have no effect on the arc): arcs of different lengths then share one
          compiled propagation. Default: just enough to cover the arc (the last one shorter).
          The real batches are the unpadded ones; the padding starts 1 s after `t1`.
        - `degree_earth`, `degree_moon`: spherical-harmonic degree and order (0 turns a field off).
        - `srp`, `spacecraft`: SRP on/off and the plate model (paper's Table 2 by default).
        - `earth_orientation`: ITRS↔GCRS tables (built over the ephemeris window if needed).
        - `relativity`: the 1PN terms.

        **Returns:**

        A `Dynamics`.
        """
        eph = Ephemeris.default() if ephemeris is None else ephemeris
        earth_field = eo = moon_field = None
        if degree_earth >= 2:
            earth_field = GravityField.earth(degree=degree_earth)
            eo = earth_orientation or EarthOrientation.build(eph.t_start, eph.t_stop)
        if degree_moon >= 2:
            moon_field = GravityField.moon(degree=degree_moon)
        edges = None
        if t0 is not None and t1 is not None:
            edges = batch_edges(t0, t1, batch_length)
            if n_batches is not None:
                need = edges.size - 1
                if int(n_batches) != n_batches or n_batches < need:
                    raise ValueError(
                        f"n_batches={n_batches} cannot cover the arc: it needs at least {need} "
                        f"batches of {batch_length:g} s; pass a larger integer or None"
                    )
                # Padding batches start 1 s after the arc's end: the vector field at t1 itself
                # (the end point of the last step, which the dense output uses) must still see
                # the arc's last batch, as it does unpadded (clamped), or the forward-mode
                # derivatives of the last step's interpolant lose that batch's contribution.
                extra = float(t1) + _PAD_GAP + batch_length * np.arange(int(n_batches) - need + 1)
                edges = np.concatenate([edges[:-1], extra])
        return cls(
            eph,
            relativity=relativity,
            earth_field=earth_field,
            earth_orientation=eo,
            moon_field=moon_field,
            spacecraft=spacecraft if srp else None,
            stochastic_edges=edges,
        )

    def default_params(self) -> Params:
        """The nominal parameter pytree (DE421 GMs, scale 1, zero stochastic, the fields' own
        C/S)."""
        p: Params = {
            "gm": {b: jnp.asarray(constants.GM[b]) for b in ("earth", *self.third_bodies)}
        }
        if self.spacecraft is not None:
            p["srp_scale"] = jnp.asarray(1.0)
        if self.stochastic_edges is not None:
            p["stochastic"] = jnp.zeros((self.stochastic_edges.shape[0] - 1, 3))
        if self.earth_field is not None:
            p["earth_C"], p["earth_S"] = self.earth_field.C, self.earth_field.S
        if self.moon_field is not None:
            p["moon_C"], p["moon_S"] = self.moon_field.C, self.moon_field.S
        return p

    @property
    def velocity_dependent(self) -> bool:
        """Whether any configured acceleration depends on the velocity (only the 1PN terms do:
        gravity, SRP, the attitude law and the stochastic terms depend on position and time)."""
        return self.relativity

    @property
    def jump_ts(self) -> Float[Array, " n+1"] | None:
        """Epochs where the vector field jumps (stochastic batch edges), for the step controller."""
        return self.stochastic_edges

    # -- the vector field ------------------------------------------------------------------------

    def accelerations(
        self, t: Float[Array, ""], y: Float[Array, "6"], params: Params
    ) -> dict[str, Float[Array, "3"]]:
        """Each force term's acceleration [km/s², ICRF] at `t`, state `y`, as a dict
        (diagnostics)."""
        eph = self.ephemeris
        r, v = y[:3], y[3:]
        gm = params["gm"]
        out = {"earth": pm.central_acceleration(r, gm["earth"])}
        need_moon = self.moon_field is not None or self.spacecraft is not None
        need_sun = self.spacecraft is not None or self.stochastic_edges is not None
        # Every body this model reads, in one ephemeris evaluation (each segment once: the
        # Earth's chain is shared by all of them).
        bodies = list(self.third_bodies) + [b for b, need in (("moon", need_moon),
                                                              ("sun", need_sun))
                                            if need and b not in self.third_bodies]
        rows = eph.positions(bodies, t, "earth") if bodies else jnp.zeros((0, 3))
        pos = {b: rows[i] for i, b in enumerate(bodies)}
        for b in self.third_bodies:
            out[b] = pm.third_body_acceleration(r, pos[b], gm[b])
        if self.relativity:
            out["1pn_earth"] = pm.schwarzschild_acceleration(r, v, gm["earth"])
            if "sun" in self.third_bodies:
                sun = eph.state("sun", t, "earth")
                out["1pn_sun"] = pm.solar_schwarzschild_differential(
                    r, v, sun[:3], sun[3:], gm["sun"]
                )
        if self.earth_field is not None:
            f = self.earth_field
            R = gcrs_to_itrs(self.earth_orientation, t)
            a_bf = spherical_harmonics_acceleration(
                R @ r, gm["earth"], f.radius, params["earth_C"], params["earth_S"], f.degree,
                include_central=False,
            )
            out["earth_sh"] = R.T @ a_bf
        r_moon = pos.get("moon")
        if self.moon_field is not None:
            f = self.moon_field
            R = moon_pa_rotation(eph, t)
            a_bf = spherical_harmonics_acceleration(
                R @ (r - r_moon), gm["moon"], f.radius, params["moon_C"], params["moon_S"],
                f.degree,
                include_central=False,
            )
            out["moon_sh"] = R.T @ a_bf
        if self.spacecraft is not None or self.stochastic_edges is not None:
            r_sun = pos["sun"]
            att = body_to_icrf(r, r_moon, r_sun)
            if self.spacecraft is not None:
                out["srp"] = srp_acceleration(
                    r, r_sun, jnp.zeros(3), r_moon, att, self.spacecraft, params["srp_scale"]
                )
            if self.stochastic_edges is not None:
                out["stochastic"] = stochastic_acceleration(
                    t, self.stochastic_edges, params["stochastic"], att
                )
        return out

    def __call__(self, t, y: Float[Array, "6"], params: Params) -> Float[Array, "6"]:
        """$\\dot y = (\\mathbf v, \\sum \\mathbf a_i)$ [km/s, km/s²]."""
        acc = self.accelerations(t, y, params)
        return jnp.concatenate([y[3:], sum(acc.values())])
