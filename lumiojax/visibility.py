r"""Which occultation events LUMIO-Cam can observe: the paper's camera rules, as masks.

Masks only: nothing here moves an event time. The rules are those of Banzi, Lasagni Manghi &
Zannoni (AAS 25-744, "Measurement Model"), applied to ONE event (vmap over events); each can be
switched off, and each is reported per event together with the first rule that failed.

Geometry of an event. The camera boresight points at the Moon's centre. With positions about any
common centre (ICRF, km) the spacecraft sees

- the Moon along $\hat x = (r_m - r_{sc})/|r_m - r_{sc}|$ (the LMRF x-axis, `lmrf_matrix`),
- the star along $\hat u$, its astrometric (barycentric coordinate) unit direction, as in
  `lumiojax.occultation`.

**1. Sun and Earth exclusion** (``"sun"``, ``"earth"``). *"we discarded all events occurring when
the two bodies had an angular separation of less than 17.5 degrees from the LUMIO-Cam boresight"*:
pass iff the angle between the boresight and the body's centre is $\ge$ `exclusion_deg`. Stray
light is a camera matter, so the angles are between **apparent** directions: each geometric
direction is aberrated with the spacecraft's barycentric velocity (`lumiojax.stars.aberration`).
(Aberration moves all directions nearly alike; it changes these angles by about β = v/c
≈ 10⁻⁴ of the angle itself, ~0.002° at 17.5°.)

**2. Lit limb** (``"lit_limb"``), geometric. The star vanishes at the limb point where its ray is
tangent to the Moon. The ray from the spacecraft along $\hat u$ passes the Moon's centre closest
at the point $r_{sc} + (\hat u\cdot d)\hat u$, $d = r_m - r_{sc}$; relative to the Moon's centre,

$$\mathbf{St} = (\hat u\cdot d)\,\hat u - d \qquad(|\mathbf{St}| = R_{Moon}\ \text{at the event}).$$

This is the paper's **St** in the default reading (`lit_limb_st="limb"`); see below for the other.
In the LMRF (x to the Moon, z in the probe–Moon–Sun plane towards the Sun, $y = z\times x$) the
Moon→Sun unit vector is $\hat s = (-\cos\phi,\ 0,\ \sin\phi)$, where $\phi$ is the **Sun phase
angle**, the angle Sun–Moon–spacecraft ($\phi = 0$: the probe sees a full disc). The
**terminator plane** is the plane through the Moon's centre perpendicular to $\hat s$; it
contains the y-axis and cuts the x–z plane along $(\sin\phi, 0, \cos\phi)$. The paper's angles:

- $\theta$, between the x-axis and the terminator plane: $\theta = \arcsin|\hat x\cdot\hat s|
  = |90^\circ - \phi|$;
- $\alpha^*$, between the x-axis and the projection $(St_x, St_z)$ of **St** on the x–z plane:
  $\alpha^* = \arctan(|St_z| / |St_x|) \in [0, 90^\circ]$.

Rules, verbatim from the paper: for $\phi < 90^\circ$ the event is discarded if $St_z > 0$
(illuminated side), or if $St_z < 0$ but $\alpha^* < \theta$ (conservatively: those pixels may be
saturated); for $\phi \ge 90^\circ$ it is discarded if $St_z > 0$ (the sunlit half perimeter).
$St_z = 0$ with $\phi < 90^\circ$ counts as lit ($\alpha^* = 0 < \theta$), with $\phi \ge 90^\circ$
as dark. *Why this is the lit side:* the limb point has $St_x < 0$ (it lies slightly towards the
probe, $St_x = -|d|\sin^2\beta$); writing its projection as $a(-\cos\alpha^*, -\sin\alpha^*)$
for $St_z < 0$, $\mathbf{St}\cdot\hat s = a\cos(\phi + \alpha^*)$, positive (sunlit) exactly when
$\alpha^* < 90^\circ - \phi = \theta$. So for $\phi < 90^\circ$ the rule rejects exactly the
illuminated limb points; for $\phi \ge 90^\circ$ it rejects the whole half with $St_z > 0$, which
is sunlit except for a sliver near the cusps (conservative, as the paper says). The tests check
this equivalence against $\mathbf{St}\cdot\hat s$.

*Other reading* (`lit_limb_st="direction"`): **St** = the star direction $\hat u$ from the
probe. Its z-sign is the same (so the $\phi \ge 90^\circ$ rule is unchanged), but its projection
is within $\arcsin(R/d) \le 2.9^\circ$ of the x-axis, so for $\theta > \arcsin(R/d)$, i.e.
$\phi \lesssim 87^\circ$–$89^\circ$, every event on the dark half is discarded as well. The
paper's figure (not available here) would decide; the limb reading is the default because it
makes the rule a statement about the limb point where the star disappears.

**3. Field of view** (``"fov"``), apparent: LUMIO-Cam's field is 6° (Cervone et al. 2023); taken as
the cone of half-angle `fov_deg`/2 about the boresight, i.e. the circle inscribed in a square
6° × 6° field. That circle is what the camera covers at every roll about the boresight (the roll
is not modelled); a square field would also accept its corners (up to 4.2° off axis). Pass iff
the angle between the apparent star and the apparent boresight is $\le$ `fov_deg`/2. An occulted
star sits on the limb, $\arcsin(R_{Moon}/d)$ from the centre, so this is the question whether the
Moon's disc fits the field (`moon_disc_margin`): for a 3° half-angle it does for
$d \ge R_{Moon}/\sin 3^\circ = 33\,197$ km, i.e. over LUMIO's whole range (≈ 34 000–87 000 km).

**4. Magnitude** (``"magnitude"``): *"only stars having a visual magnitude lower than 6"*: pass
iff V < `vmax` (strict, as `lumiojax.stars.load_catalog`).

**Smooth twin.** `event_visibility_smooth` returns $\sigma(k\,m/s)$ for each rule's signed margin
$m$ (positive = passes): angles scaled by $s = 1^\circ$, magnitudes by 1 mag, $k$ the sharpness.
The lit-limb margin is $\gamma - \theta_{eff}$ with $\gamma = \operatorname{atan2}(-St_z, |St_x|)$
(the signed $\alpha^*$, positive on the dark side) and $\theta_{eff} = \theta$ for
$\phi < 90^\circ$, $0$ above: continuous in $\phi$, and $m \ge 0$ iff the hard rule passes. As
$k \to \infty$ each weight tends to the hard rule (off the boundaries). The hard rule stays the
reference; the twin is for gradient studies only, never used in its place. Its thresholds can
be differentiable leaves (`SmoothThresholds`: `VisibilityRules` holds them static), and
`smooth_exclusion_weight` gives the Sun/Earth part from angles already computed (a study plan
keeps them for every event).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from . import checks
from ._types import Vec3
from .constants import R_MOON
from .frames import lmrf_matrix
from .lumio import BASELINE
from .stars import aberration

__all__ = [
    "VisibilityRules",
    "REASONS",
    "VISIBLE",
    "SUN",
    "EARTH",
    "LIT_LIMB",
    "FOV",
    "MAGNITUDE",
    "event_visibility",
    "event_visibility_smooth",
    "SmoothThresholds",
    "smooth_exclusion_weight",
    "summarise",
    "moon_disc_margin",
    "min_distance_for_disc",
]

_DEG = math.pi / 180.0

#: Reason codes, in the order the rules are tried; ``REASONS[code]`` is its name.
REASONS: tuple[str, ...] = ("visible", "sun", "earth", "lit_limb", "fov", "magnitude")
VISIBLE, SUN, EARTH, LIT_LIMB, FOV, MAGNITUDE = range(len(REASONS))
#: How far |u_star| may be from 1 before it is taken for a mistake (a position, a sum).
_UNIT_TOL = 1e-6
_ST_CHOICES = ("limb", "direction")


class VisibilityRules(eqx.Module):
    """The camera rules and their switches (all static: part of the compiled program).

    **Fields:**

    - `exclusion_deg`: least angle between the boresight and the Sun or Earth centre [deg]
      (paper: 17.5).
    - `fov_deg`: full field of view [deg] (LUMIO-Cam: 6.0); the rule uses the cone of
      half-angle `fov_deg`/2 about the boresight (see the module docstring).
    - `vmax`: keep stars with V < `vmax` [mag] (paper: 6).
    - `use_sun_earth`, `use_lit_limb`, `use_fov`, `use_magnitude`: switch each rule on/off.
      A switched-off rule is still evaluated and reported, but does not enter ``visible`` or
      ``reason``.
    - `lit_limb_st`: what the paper's **St** is: ``"limb"`` (default: the Moon-centre → limb
      point vector) or ``"direction"`` (the star direction from the probe).
    """

    exclusion_deg: float = eqx.field(default=BASELINE.exclusion_deg, static=True)
    fov_deg: float = eqx.field(default=BASELINE.fov_deg, static=True)
    vmax: float = eqx.field(default=BASELINE.vmax, static=True)
    use_sun_earth: bool = eqx.field(default=True, static=True)
    use_lit_limb: bool = eqx.field(default=True, static=True)
    use_fov: bool = eqx.field(default=True, static=True)
    use_magnitude: bool = eqx.field(default=True, static=True)
    lit_limb_st: str = eqx.field(default="limb", static=True)

    def __check_init__(self):
        for name in ("exclusion_deg", "fov_deg", "vmax"):
            x = getattr(self, name)
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise ValueError(f"VisibilityRules.{name} must be a finite number, got {x!r}")
        if not 0.0 <= self.exclusion_deg < 180.0:
            raise ValueError(
                f"VisibilityRules.exclusion_deg must be in [0, 180) deg, got "
                f"{self.exclusion_deg}; use 0 (or use_sun_earth=False) for no exclusion"
            )
        if not 0.0 < self.fov_deg < 360.0:
            raise ValueError(
                f"VisibilityRules.fov_deg is the full field of view and must be in (0, 360) deg, "
                f"got {self.fov_deg}; use use_fov=False to drop the rule"
            )
        for name in ("use_sun_earth", "use_lit_limb", "use_fov", "use_magnitude"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"VisibilityRules.{name} must be True or False, got {getattr(self, name)!r}"
                )
        if self.lit_limb_st not in _ST_CHOICES:
            raise ValueError(
                f"VisibilityRules.lit_limb_st must be one of {_ST_CHOICES}, got "
                f"{self.lit_limb_st!r}"
            )

    def enabled(self) -> tuple[bool, ...]:
        """Whether each rule of `REASONS[1:]` is switched on (Sun, Earth, lit limb, FoV, V)."""
        return (self.use_sun_earth, self.use_sun_earth, self.use_lit_limb, self.use_fov,
                self.use_magnitude)  # fmt: skip


# -- Geometry -------------------------------------------------------------------------------------
def _safe_norm(x: Array) -> Array:
    # Zero-safe norm: the gradient at x = 0 is 0 instead of NaN (e.g. a star at the disc centre).
    s = jnp.sum(x * x)
    pos = s > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, s, 1.0)), 0.0)


def _angle(a: Vec3, b: Vec3) -> Array:
    # atan2(|a×b|, a·b): accurate at small and large angles, unlike arccos of the dot product.
    return jnp.arctan2(_safe_norm(jnp.cross(a, b)), jnp.dot(a, b))


def _unit(v: Vec3) -> Vec3:
    return v / jnp.linalg.norm(v)


def _check_inputs(r_sc, v_sc, r_moon, r_sun, r_earth, u_star, vmag):
    vecs = dict(r_sc=r_sc, v_sc=v_sc, r_moon=r_moon, r_sun=r_sun, r_earth=r_earth,
                u_star=u_star)  # fmt: skip
    out = []
    for name, v in vecs.items():
        if jnp.shape(v) != (3,):
            raise ValueError(
                f"{name} must have shape (3,) (one event), got {jnp.shape(v)}; use jax.vmap "
                "over events"
            )
        out.append(jnp.asarray(v, dtype=float))
    if jnp.ndim(vmag) != 0:
        raise ValueError(
            f"vmag must be a scalar (one event), got shape {jnp.shape(vmag)}; use jax.vmap"
        )
    u = out[-1]
    # An error, not a silent normalisation: a non-unit u_star is almost always a position or an
    # unnormalised sum passed by mistake, and normalising it would hide that.
    out[-1] = checks.check(
        u,
        jnp.abs(jnp.linalg.norm(u) - 1.0) > _UNIT_TOL,
        f"u_star must be a unit vector (| |u| - 1 | <= {_UNIT_TOL}); pass the star's "
        "astrometric direction (lumiojax.stars.star_direction), normalised",
    )
    return (*out, jnp.asarray(vmag, dtype=float))


def _geometry(r_sc, v_sc, r_moon, r_sun, r_earth, u_star, rules: VisibilityRules):
    """The angles every rule needs, all in rad (see the module docstring)."""
    d = r_moon - r_sc
    # Apparent directions for what the camera sees: boresight, Sun, Earth, star.
    bore = aberration(_unit(d), v_sc)
    sun_app = aberration(_unit(r_sun - r_sc), v_sc)
    earth_app = aberration(_unit(r_earth - r_sc), v_sc)
    star_app = aberration(u_star, v_sc)
    # The lit-limb rule is geometric, in the LMRF.
    M = lmrf_matrix(r_sc, r_moon, r_sun)
    s_hat = _unit(r_sun - r_moon)
    x_hat = M[0]
    phase = _angle(s_hat, -x_hat)
    θ = jnp.arcsin(jnp.clip(jnp.abs(jnp.dot(x_hat, s_hat)), 0.0, 1.0))
    if rules.lit_limb_st == "limb":
        st = jnp.dot(u_star, d) * u_star - d
    else:
        st = u_star
    st_l = M @ st
    st_x, st_z = st_l[0], st_l[2]
    α_star = jnp.arctan2(jnp.abs(st_z), jnp.abs(st_x))
    γ = jnp.arctan2(-st_z, jnp.abs(st_x))
    return dict(
        sun_angle=_angle(bore, sun_app),
        earth_angle=_angle(bore, earth_app),
        star_offset=_angle(bore, star_app),
        moon_radius_angle=jnp.arcsin(jnp.clip(R_MOON / jnp.linalg.norm(d), 0.0, 1.0)),
        phase_angle=phase,
        theta=θ,
        alpha_star=α_star,
        gamma=γ,
        st_z=st_z,
    )


def _first_failure(passes: list[Array], rules: VisibilityRules) -> Int[Array, ""]:
    fails = jnp.stack([~p if on else jnp.zeros_like(p)
                       for p, on in zip(passes, rules.enabled())])  # fmt: skip
    codes = jnp.arange(1, len(REASONS))
    return jnp.where(jnp.any(fails), codes[jnp.argmax(fails)], VISIBLE)


def event_visibility(
    r_sc: Vec3,
    v_sc: Vec3,
    r_moon: Vec3,
    r_sun: Vec3,
    r_earth: Vec3,
    u_star: Vec3,
    vmag: Float[ArrayLike, ""],
    rules: VisibilityRules = VisibilityRules(),
) -> dict[str, Array]:
    r"""The paper's visibility rules for one occultation event (hard rule; vmap over events).

    See the module docstring for the geometry of each rule.

    **Arguments:**

    - `r_sc`, `r_moon`, `r_sun`, `r_earth`: positions of the spacecraft, Moon, Sun and Earth
      at the event [km, ICRF], about any common centre (for the Moon and the star ray to agree
      with `lumiojax.occultation`, use the light-time-retarded Moon; the masks do not care).
    - `v_sc`: the spacecraft's barycentric velocity [km/s, ICRF], for the aberration.
    - `u_star`: the star's astrometric unit direction (`lumiojax.stars.star_direction`); a
      non-unit vector raises an error.
    - `vmag`: the star's V magnitude [mag].
    - `rules`: the `VisibilityRules` (static).

    Padding slots of a vmapped batch must hold a valid event (e.g. a copy of a real one, masked
    afterwards): zeros give a zero `u_star`, which is an error, and NaN geometry.

    **Returns:**

    A dict of scalars:

    - ``"sun"``, ``"earth"``, ``"lit_limb"``, ``"fov"``, ``"magnitude"``: bool, True where that
      rule passes (evaluated even when switched off);
    - ``"visible"``: bool, all switched-on rules pass;
    - ``"reason"``: int, 0 (`VISIBLE`) or the code of the first failing switched-on rule in the
      order of `REASONS` (`SUN`, `EARTH`, `LIT_LIMB`, `FOV`, `MAGNITUDE`);
    - diagnostics [rad]: ``"sun_angle"``, ``"earth_angle"`` (from the boresight, apparent),
      ``"star_offset"`` (star from the boresight, apparent), ``"moon_radius_angle"``
      ($\arcsin(R_{Moon}/d)$), ``"phase_angle"`` $\phi$, ``"theta"`` $\theta$,
      ``"alpha_star"`` $\alpha^*$; and ``"st_z"``, St's LMRF z-component [km] (or unitless for
      ``lit_limb_st="direction"``).
    """
    r_sc, v_sc, r_moon, r_sun, r_earth, u_star, vmag = _check_inputs(
        r_sc, v_sc, r_moon, r_sun, r_earth, u_star, vmag
    )
    g = _geometry(r_sc, v_sc, r_moon, r_sun, r_earth, u_star, rules)
    excl = rules.exclusion_deg * _DEG
    sun_ok = g["sun_angle"] >= excl
    earth_ok = g["earth_angle"] >= excl
    # The paper's two cases, literally; the equivalence with "limb point sunlit" is in the docs.
    low_phase = g["phase_angle"] < 0.5 * jnp.pi
    reject_low = (g["st_z"] > 0) | (g["alpha_star"] < g["theta"])
    reject_high = g["st_z"] > 0
    lit_ok = ~jnp.where(low_phase, reject_low, reject_high)
    fov_ok = g["star_offset"] <= 0.5 * rules.fov_deg * _DEG
    mag_ok = vmag < rules.vmax
    passes = [sun_ok, earth_ok, lit_ok, fov_ok, mag_ok]
    reason = _first_failure(passes, rules)
    out: dict[str, Array] = dict(zip(REASONS[1:], passes))
    out["visible"] = reason == VISIBLE
    out["reason"] = reason
    out.update({k: v for k, v in g.items() if k != "gamma"})
    return out


def event_visibility_smooth(
    r_sc: Vec3,
    v_sc: Vec3,
    r_moon: Vec3,
    r_sun: Vec3,
    r_earth: Vec3,
    u_star: Vec3,
    vmag: Float[ArrayLike, ""],
    rules: VisibilityRules = VisibilityRules(),
    sharpness: Float[ArrayLike, ""] = 10.0,
    thresholds: SmoothThresholds | None = None,
) -> dict[str, Array]:
    r"""Smooth twin of `event_visibility`: weights in (0, 1) instead of booleans.

    Each rule's weight is $\sigma(k\,m/s)$, $\sigma$ the logistic function, $m$ the signed
    margin (positive = passes) and $s$ its scale: 1° for the angles, 1 mag for V. Margins:
    Sun/Earth angle − `exclusion_deg`; `fov_deg`/2 − star offset; `vmax` − V; and for the lit
    limb $\gamma - \theta_{eff}$ (module docstring). ``"visible"`` is the product of the weights
    of the switched-on rules. For gradient studies only; the hard rule is the reference and the
    limit $k\to\infty$.

    **Arguments:**

    As `event_visibility`, plus

    - `sharpness`: $k > 0$ (dimensionless); the weight goes from 0.27 to 0.73 over a margin of
      $\pm 1/k$ degree (or magnitude).
    - `thresholds`: a `SmoothThresholds`: its (differentiable) exclusion angle, field of view,
      magnitude cut and sharpness replace those of `rules` and `sharpness` (the rules' switches
      and `lit_limb_st` still apply).

    **Returns:**

    A dict of scalar float weights ``"sun"``, ``"earth"``, ``"lit_limb"``, ``"fov"``,
    ``"magnitude"``, ``"visible"``, and the margins ``"margin_<rule>"`` [rad for angles, mag].
    """
    if thresholds is not None:
        sharpness = thresholds.sharpness
    if isinstance(sharpness, (int, float)) and not sharpness > 0:
        raise ValueError(
            f"sharpness must be > 0, got {sharpness}; larger is closer to the hard rule"
        )
    sharpness = jnp.asarray(sharpness, dtype=float)
    sharpness = checks.check(
        sharpness, ~(sharpness > 0), "sharpness must be > 0; larger is closer to the hard rule"
    )
    r_sc, v_sc, r_moon, r_sun, r_earth, u_star, vmag = _check_inputs(
        r_sc, v_sc, r_moon, r_sun, r_earth, u_star, vmag
    )
    g = _geometry(r_sc, v_sc, r_moon, r_sun, r_earth, u_star, rules)
    th = rules if thresholds is None else thresholds
    excl = th.exclusion_deg * _DEG
    θ_eff = jnp.where(g["phase_angle"] < 0.5 * jnp.pi, g["theta"], 0.0)
    margins = dict(
        sun=g["sun_angle"] - excl,
        earth=g["earth_angle"] - excl,
        lit_limb=g["gamma"] - θ_eff,
        fov=0.5 * th.fov_deg * _DEG - g["star_offset"],
        magnitude=th.vmax - vmag,
    )
    scales = dict(sun=_DEG, earth=_DEG, lit_limb=_DEG, fov=_DEG, magnitude=1.0)
    w = {k: jax.nn.sigmoid(sharpness * m / scales[k]) for k, m in margins.items()}
    vis = jnp.ones_like(sharpness)
    for name, on in zip(REASONS[1:], rules.enabled()):
        if on:
            vis = vis * w[name]
    out = dict(w)
    out["visible"] = vis
    out.update({f"margin_{k}": m for k, m in margins.items()})
    return out


class SmoothThresholds(eqx.Module):
    r"""The camera rules' thresholds as differentiable leaves, for smooth relaxations.

    `VisibilityRules` holds its thresholds static (they are part of the compiled hard rule);
    here they are arrays, so `jax.grad` of anything built on `event_visibility_smooth` or
    `smooth_exclusion_weight` reaches them (trade studies of the exclusion angle, the field of
    view, the magnitude cut). Defaults: the paper's, `lumio.BASELINE`.

    **Fields:** `exclusion_deg` [deg], `fov_deg` [deg] (full field), `vmax` [mag], `sharpness`
    $k > 0$ (dimensionless: a weight goes 0.27 → 0.73 over ±1/k degree or magnitude).
    """

    exclusion_deg: Float[Array, ""]
    fov_deg: Float[Array, ""]
    vmax: Float[Array, ""]
    sharpness: Float[Array, ""]

    def __init__(self, exclusion_deg=BASELINE.exclusion_deg, fov_deg=BASELINE.fov_deg,
                 vmax=BASELINE.vmax, sharpness=10.0):
        for name, v in (("exclusion_deg", exclusion_deg), ("fov_deg", fov_deg), ("vmax", vmax),
                        ("sharpness", sharpness)):
            if isinstance(v, (int, float)) and not math.isfinite(v):
                raise ValueError(f"SmoothThresholds.{name} must be finite, got {v}")
        if isinstance(sharpness, (int, float)) and not sharpness > 0:
            raise ValueError(f"sharpness must be > 0, got {sharpness}; larger is closer to the "
                             "hard rule")
        self.exclusion_deg = jnp.asarray(exclusion_deg, dtype=float)
        self.fov_deg = jnp.asarray(fov_deg, dtype=float)
        self.vmax = jnp.asarray(vmax, dtype=float)
        self.sharpness = jnp.asarray(sharpness, dtype=float)

    @classmethod
    def from_rules(cls, rules: VisibilityRules, sharpness=10.0) -> SmoothThresholds:
        """The thresholds of `rules` as leaves."""
        return cls(rules.exclusion_deg, rules.fov_deg, rules.vmax, sharpness)


def smooth_exclusion_weight(
    sun_angle: Float[ArrayLike, "..."],
    earth_angle: Float[ArrayLike, "..."],
    exclusion_deg: Float[ArrayLike, ""],
    sharpness: Float[ArrayLike, ""] = 10.0,
) -> Float[Array, "..."]:
    r"""Smooth Sun/Earth exclusion weight $\sigma(k(lpha_\odot-\epsilon)/1^\circ)\,
    \sigma(k(lpha_\oplus-\epsilon)/1^\circ)$ of events whose angles are known.

    The product of `event_visibility_smooth`'s ``"sun"`` and ``"earth"`` weights, from the
    apparent angles from the boresight (`event_visibility`'s diagnostics, kept for every event
    of a study plan: `study.plan.EVENT_ANGLES`), evaluated in log space so that a far-excluded
    event gets a tiny positive weight instead of an underflow to 0.

    **Arguments:** `sun_angle`, `earth_angle` [rad]; `exclusion_deg` $\epsilon$ [deg] (may be
    traced: `SmoothThresholds.exclusion_deg`); `sharpness` $k > 0$.

    **Returns:** weights in (0, 1], the shape of the angles.
    """
    if isinstance(sharpness, (int, float)) and not sharpness > 0:
        raise ValueError(f"sharpness must be > 0, got {sharpness}; larger is closer to the hard "
                         "rule")
    k = jnp.asarray(sharpness, dtype=float)
    k = checks.check(k, ~(k > 0), "sharpness must be > 0; larger is closer to the hard rule")
    excl = jnp.asarray(exclusion_deg, dtype=float) * _DEG
    logw = (jax.nn.log_sigmoid(k * (jnp.asarray(sun_angle) - excl) / _DEG)
            + jax.nn.log_sigmoid(k * (jnp.asarray(earth_angle) - excl) / _DEG))
    return jnp.exp(logw)


# -- Reports and checks ---------------------------------------------------------------------------
def summarise(
    reasons: Int[ArrayLike, "..."], mask: Bool[ArrayLike, "..."] | None = None
) -> dict[str, int]:
    """Count candidate events, visible ones, and the rejected ones per reason (host side).

    **Arguments:**

    - `reasons`: reason codes from `event_visibility` (any shape, e.g. vmapped over events).
    - `mask`: optional bool array of the same shape; False marks padding slots, not counted.

    **Returns:**

    ``{"candidates": n, "visible": n0, "sun": n1, "earth": n2, "lit_limb": n3, "fov": n4,
    "magnitude": n5}`` as Python ints (the counts of the names sum to ``candidates``).
    """
    r = np.asarray(reasons)
    if r.dtype.kind not in "iu":
        raise ValueError(f"reasons must be integer reason codes, got dtype {r.dtype}")
    if mask is not None:
        m = np.asarray(mask)
        if m.dtype != bool or m.shape != r.shape:
            raise ValueError(
                f"mask must be a bool array of the shape of reasons {r.shape}, got {m.dtype} "
                f"{m.shape}"
            )
        r = r[m]
    r = r.ravel()
    if r.size and (r.min() < 0 or r.max() >= len(REASONS)):
        raise ValueError(
            f"reason codes must be in 0..{len(REASONS) - 1} ({', '.join(REASONS)}); got values "
            f"in [{r.min()}, {r.max()}]"
        )
    counts = np.bincount(r, minlength=len(REASONS))
    out = {"candidates": int(r.size)}
    out.update({name: int(c) for name, c in zip(REASONS, counts)})
    return out


def moon_disc_margin(
    distance: Float[ArrayLike, "..."], rules: VisibilityRules = VisibilityRules()
) -> Float[Array, "..."]:
    r"""How much room the Moon's disc leaves in the field: $\mathrm{fov}/2 - \arcsin(R/d)$ [rad].

    Positive where the whole disc (and so every limb occultation) lies inside the circular
    field centred on the Moon.

    **Arguments:**

    - `distance`: spacecraft–Moon-centre distance $d$ [km], any shape, $d > R_{Moon}$.
    - `rules`: supplies `fov_deg`.

    **Returns:**

    The margin [rad], same shape as `distance`.
    """
    d = jnp.asarray(distance, dtype=float)
    d = checks.check(
        d, jnp.any(d <= R_MOON), f"distance must exceed the Moon's radius {R_MOON} km"
    )
    return 0.5 * rules.fov_deg * _DEG - jnp.arcsin(R_MOON / d)


def min_distance_for_disc(rules: VisibilityRules = VisibilityRules()) -> float:
    """Smallest spacecraft–Moon distance at which the whole disc fits the field [km].

    $d_{min} = R_{Moon} / \\sin(\\mathrm{fov}/2)$: 33 197 km for the 6° field.

    **Arguments:**

    - `rules`: supplies `fov_deg` (must be < 180° for a finite answer).

    **Returns:**

    $d_{min}$ [km]; a `ValueError` for `fov_deg` ≥ 180°, where every distance fits.
    """
    if rules.fov_deg >= 180.0:
        raise ValueError(f"fov_deg = {rules.fov_deg} >= 180: the disc fits at every distance")
    return R_MOON / math.sin(0.5 * rules.fov_deg * _DEG)
