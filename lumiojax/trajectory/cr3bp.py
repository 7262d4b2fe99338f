"""The Earth–Moon circular restricted three-body problem (CR3BP) and its synodic frames.

**Model.** Nondimensional, barycentric, rotating (synodic) frame: the Earth sits at
``(-μ, 0, 0)``, the Moon at ``(1 - μ, 0, 0)``, the z-axis is along the orbital angular momentum,
and the frame turns at unit rate. The equations of motion are

    ẍ - 2ẏ = ∂Ω/∂x,   ÿ + 2ẋ = ∂Ω/∂y,   z̈ = ∂Ω/∂z,
    Ω(x, y, z) = (x² + y²)/2 + (1 - μ)/r₁ + μ/r₂,

with r₁, r₂ the distances to the Earth and the Moon.

**Jacobi constant convention.** ``C = 2Ω - v²`` with the Ω above (Szebehely 1967): with it the
Earth–Moon L2 point has C ≈ 3.17216. The Politecnico di Milano group that designed LUMIO (Topputo,
Cervone et al.) writes Ω with the extra constant μ(1-μ)/2 (as in Koon, Lo, Marsden & Ross 2011),
which raises C by μ(1-μ) ≈ 0.0120: ``convention="klmr"`` gives that value. LUMIO's "C = 3.09" is
in that convention: the reference LUMIO ephemeris orbit, mapped to the synodic frame, has
Szebehely C = 3.077 ± 0.003 and a 14.0 d revolution, which match the Szebehely-C = 3.078 member
(13.97 d), not the Szebehely-C = 3.09 one (14.19 d); see `tests/test_halo.py`.

**Units (choices stated).** μ = GM_MOON / (GM_EARTH + GM_MOON) from DE421
(`lumiojax.constants`), μ ≈ 0.0121506. The characteristic length is the mean Earth–Moon distance
L* = 384 400 km (the customary round value of the Moon's mean distance; the semi-major axis of the
Moon's orbit is 384 399 km), and the characteristic time is T* = sqrt(L*³ / (GM_EARTH + GM_MOON))
≈ 375 190 s ≈ 4.3425 d, so that the primaries' mean motion is one. These constants only convert
CR3BP solutions to km and days; `rotating_to_inertial` instead uses the instantaneous real
Earth–Moon geometry.
"""

from typing import Literal

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from .._types import Array, ArrayLike, Float, State6, Vec3
from ..constants import DAY, GM_EARTH, GM_MOON
from ..propagation import SolverOptions

__all__ = [
    "CR3BP_OPTIONS",
    "MU",
    "LENGTH_UNIT",
    "TIME_UNIT",
    "VELOCITY_UNIT",
    "pseudo_potential",
    "vector_field",
    "jacobi_constant",
    "l2_point",
    "flow",
    "rotating_to_inertial",
    "inertial_to_rotating",
]

#: Earth–Moon mass parameter μ = GM_MOON / (GM_EARTH + GM_MOON) (DE421, ≈ 0.012150585).
MU: float = GM_MOON / (GM_EARTH + GM_MOON)
#: Characteristic length L* [km]: mean Earth–Moon distance (round value 384 400 km).
LENGTH_UNIT: float = 384_400.0
#: Characteristic time T* = sqrt(L*³ / (GM_EARTH + GM_MOON)) [s] (≈ 4.3425 d).
TIME_UNIT: float = float((LENGTH_UNIT**3 / (GM_EARTH + GM_MOON)) ** 0.5)
#: Characteristic velocity L*/T* [km/s] (≈ 1.0245 km/s).
VELOCITY_UNIT: float = LENGTH_UNIT / TIME_UNIT
#: T* in days, for reporting.
TIME_UNIT_DAYS: float = TIME_UNIT / DAY

#: Integrator settings of every CR3BP propagation (`flow`, `HaloOrbit.propagate`): Dopri8 with
#: tolerances near float64 resolution, so that periodicity and Jacobi drift are ~1e-12; the first
#: step chosen by diffrax; a budget of 100 000 steps.
CR3BP_OPTIONS = SolverOptions(rtol=1e-13, atol=1e-13, dt0=None, max_steps=100_000)


def pseudo_potential(r: Float[Array, "3"], mu: Float[ArrayLike, ""] = MU) -> Float[Array, ""]:
    """The CR3BP effective potential Ω in the rotating frame.

    Ω = (x² + y²)/2 + (1 - μ)/r₁ + μ/r₂, r₁ = |r - (-μ, 0, 0)|, r₂ = |r - (1 - μ, 0, 0)|.

    **Arguments:**

    - `r`: rotating-frame position (nondimensional, units of L*).
    - `mu`: mass parameter μ.

    **Returns:**

    Ω (nondimensional).
    """
    x, y, z = r[0], r[1], r[2]
    r1 = jnp.sqrt((x + mu) ** 2 + y**2 + z**2)
    r2 = jnp.sqrt((x - 1.0 + mu) ** 2 + y**2 + z**2)
    return 0.5 * (x**2 + y**2) + (1.0 - mu) / r1 + mu / r2


def vector_field(t: Float[ArrayLike, ""], y: State6, mu: Float[ArrayLike, ""] = MU) -> State6:
    """The CR3BP equations of motion, in the diffrax ``f(t, y, args)`` form.

    ẍ = 2ẏ + x - (1-μ)(x+μ)/r₁³ - μ(x-1+μ)/r₂³,
    ÿ = -2ẋ + y - (1-μ)y/r₁³ - μy/r₂³,
    z̈ = -(1-μ)z/r₁³ - μz/r₂³.

    **Arguments:**

    - `t`: nondimensional time (unused: the CR3BP is autonomous).
    - `y`: rotating-frame state (x, y, z, ẋ, ẏ, ż), nondimensional.
    - `mu`: mass parameter μ (the diffrax ``args``).

    **Returns:**

    dy/dt, nondimensional.
    """
    del t
    x, yy, z, vx, vy, vz = y[0], y[1], y[2], y[3], y[4], y[5]
    r1 = jnp.sqrt((x + mu) ** 2 + yy**2 + z**2)
    r2 = jnp.sqrt((x - 1.0 + mu) ** 2 + yy**2 + z**2)
    k1 = (1.0 - mu) / r1**3
    k2 = mu / r2**3
    ax = 2.0 * vy + x - k1 * (x + mu) - k2 * (x - 1.0 + mu)
    ay = -2.0 * vx + yy - (k1 + k2) * yy
    az = -(k1 + k2) * z
    return jnp.stack([vx, vy, vz, ax, ay, az])


def jacobi_constant(
    y: Float[Array, "... 6"],
    mu: Float[ArrayLike, ""] = MU,
    *,
    convention: Literal["szebehely", "klmr"] = "szebehely",
) -> Float[Array, "..."]:
    """The Jacobi constant C = 2Ω - v² of a rotating-frame state.

    ``convention="szebehely"`` (default, used everywhere in lumiojax): Ω as in `pseudo_potential`.
    ``convention="klmr"``: Ω + μ(1-μ)/2 (Koon, Lo, Marsden & Ross 2011; the LUMIO papers), i.e.
    C + μ(1-μ).

    **Arguments:**

    - `y`: rotating-frame state(s), nondimensional; any leading batch shape.
    - `mu`: mass parameter μ.
    - `convention`: "szebehely" or "klmr".

    **Returns:**

    C (nondimensional); the L2 point has 3.17216 (szebehely), LUMIO's halo 3.09 (klmr).
    """
    if convention not in ("szebehely", "klmr"):
        raise ValueError(f"convention must be 'szebehely' or 'klmr', got {convention!r}")
    y = jnp.asarray(y)
    omega = jnp.vectorize(lambda r: pseudo_potential(r, mu), signature="(3)->()")(y[..., :3])
    c = 2.0 * omega - jnp.sum(y[..., 3:] ** 2, axis=-1)
    return c + mu * (1.0 - mu) if convention == "klmr" else c


@jax.jit
def l2_point(mu: Float[ArrayLike, ""] = MU) -> Float[Array, ""]:
    """The x-coordinate of the L2 point, beyond the Moon, by a Newton root find.

    Solves ∂Ω/∂x (x, 0, 0) = 0 for x > 1 - μ, starting from the Hill-sphere estimate
    x ≈ 1 - μ + (μ/3)^{1/3}.

    **Arguments:**

    - `mu`: mass parameter μ.

    **Returns:**

    x_L2 (nondimensional, barycentric rotating frame); ≈ 1.15568 for the Earth–Moon μ.
    """
    mu = jnp.asarray(mu, dtype=float)

    def domega_dx(x, mu):
        return jax.grad(lambda x_: pseudo_potential(jnp.stack([x_, 0.0 * x_, 0.0 * x_]), mu))(x)

    x0 = 1.0 - mu + jnp.cbrt(mu / 3.0)
    sol = optx.root_find(domega_dx, optx.Newton(rtol=1e-14, atol=1e-14), x0, args=mu)
    return sol.value


def _scaled_field(s, y, args):
    # Time scaled to s ∈ [0, 1]: dy/ds = τ f(y). The duration τ then enters through `args`, so
    # Newton can treat a (half) period as an unknown; jacfwd then gives ∂y/∂τ with no event.
    tau, mu = args
    return tau * vector_field(s, y, mu)


@eqx.filter_jit
def flow(
    y0: State6,
    duration: Float[ArrayLike, ""],
    mu: Float[ArrayLike, ""] = MU,
    *,
    options: SolverOptions = CR3BP_OPTIONS,
) -> State6:
    """The CR3BP flow map φ(duration; y0), differentiable (forward mode) in all its inputs.

    Integrates dy/ds = τ f(y) on s ∈ [0, 1] with τ = duration (an 8th-order Dormand–Prince pair,
    `dfx.ForwardMode`), so `jax.jacfwd(flow)(y0, τ)` is the state transition matrix and
    `jax.jacfwd(flow, 1)` is f(φ).

    **Arguments:**

    - `y0`: rotating-frame initial state, nondimensional.
    - `duration`: propagation time (nondimensional, may be negative).
    - `mu`: mass parameter μ.
    - `options`: the integrator's `SolverOptions` (default `CR3BP_OPTIONS`).

    **Returns:**

    The state after `duration`, nondimensional.
    """
    sol = dfx.diffeqsolve(
        dfx.ODETerm(_scaled_field),
        options.diffrax_solver,
        t0=0.0,
        t1=1.0,
        dt0=options.dt0,
        y0=jnp.asarray(y0, dtype=float),
        args=(jnp.asarray(duration, dtype=float), jnp.asarray(mu, dtype=float)),
        stepsize_controller=options.controller(),
        adjoint=dfx.ForwardMode(),
        max_steps=options.max_steps,
    )
    return sol.ys[-1]


# -------------------------------------------------------------------------------------------------
# The pulsating synodic frame of the real Earth–Moon geometry.


def _synodic_geometry(r_earth, v_earth, r_moon, v_moon, mu):
    # Instantaneous Earth→Moon geometry: axes (x̂ Earth→Moon, ẑ along r×v, ŷ = ẑ×x̂), distance
    # ℓ, its rate ℓ̇, the angular rate ω = |r×v|/ℓ², and the barycentre's position/velocity.
    r = r_moon - r_earth
    v = v_moon - v_earth
    h = jnp.cross(r, v)
    ell = jnp.linalg.norm(r)
    hn = jnp.linalg.norm(h)
    xh = r / ell
    zh = h / hn
    yh = jnp.cross(zh, xh)
    rot = jnp.stack([xh, yh, zh], axis=1)  # columns: rotating axes in inertial coordinates
    ell_dot = jnp.dot(r, v) / ell
    omega = hn / ell**2
    r_b = (1.0 - mu) * r_earth + mu * r_moon
    v_b = (1.0 - mu) * v_earth + mu * v_moon
    return rot, ell, ell_dot, omega, r_b, v_b


def rotating_to_inertial(
    x_rot: State6,
    r_earth: Vec3,
    v_earth: Vec3,
    r_moon: Vec3,
    v_moon: Vec3,
    mu: Float[ArrayLike, ""] = MU,
) -> State6:
    """Map a nondimensional synodic state to an inertial state with the real Earth–Moon geometry.

    The pulsating synodic frame has its origin at the Earth–Moon barycentre
    R_b = (1-μ) r_E + μ r_M, its x-axis along Earth→Moon, z along the instantaneous orbital
    angular momentum r×v (r = r_M - r_E, v = v_M - v_E), length unit ℓ = |r| and time rate the
    instantaneous angular velocity ω = |r×v|/ℓ² (so dξ/dτ with dτ/dt = ω). With C = [x̂ ŷ ẑ],

        R = R_b + ℓ C ξ,
        Ṙ = V_b + ℓ̇ C ξ + ℓ ω C (ẑ × ξ + ξ').

    The small rotation of ẑ itself (the Moon's orbital-plane precession, needing accelerations)
    is left out, as usual for seeding ephemeris-model corrections; the map is exactly inverted
    by `inertial_to_rotating`.

    **Arguments:**

    - `x_rot`: synodic state (ξ, ξ'), nondimensional (position in units of ℓ, velocity in ℓω).
    - `r_earth`, `v_earth`: the Earth's inertial position [km] and velocity [km/s].
    - `r_moon`, `v_moon`: the Moon's inertial position [km] and velocity [km/s], same frame and
      origin as the Earth's (e.g. ICRF, Earth-centred, SSB- or EMB-centred).
    - `mu`: mass parameter μ that places the barycentre.

    **Returns:**

    Inertial state (km, km/s) in the frame and origin of the inputs.
    """
    rot, ell, ell_dot, omega, r_b, v_b = _synodic_geometry(r_earth, v_earth, r_moon, v_moon, mu)
    xi, dxi = x_rot[:3], x_rot[3:]
    zcross = jnp.stack([-xi[1], xi[0], jnp.zeros_like(xi[0])])  # ẑ × ξ in synodic axes
    pos = r_b + ell * (rot @ xi)
    vel = v_b + rot @ (ell_dot * xi + ell * omega * (zcross + dxi))
    return jnp.concatenate([pos, vel])


def inertial_to_rotating(
    x_inertial: State6,
    r_earth: Vec3,
    v_earth: Vec3,
    r_moon: Vec3,
    v_moon: Vec3,
    mu: Float[ArrayLike, ""] = MU,
) -> State6:
    """Map an inertial state to the nondimensional pulsating synodic frame (inverse map).

    ξ = Cᵀ (R - R_b) / ℓ,   ξ' = [Cᵀ (Ṙ - V_b) - ℓ̇ ξ] / (ℓ ω) - ẑ × ξ;
    see `rotating_to_inertial` for the frame definition.

    **Arguments:**

    - `x_inertial`: inertial state (km, km/s), same frame and origin as the body states.
    - `r_earth`, `v_earth`, `r_moon`, `v_moon`: the Earth's and Moon's inertial states [km, km/s].
    - `mu`: mass parameter μ that places the barycentre.

    **Returns:**

    Synodic state (ξ, ξ'), nondimensional.
    """
    rot, ell, ell_dot, omega, r_b, v_b = _synodic_geometry(r_earth, v_earth, r_moon, v_moon, mu)
    xi = rot.T @ (x_inertial[:3] - r_b) / ell
    zcross = jnp.stack([-xi[1], xi[0], jnp.zeros_like(xi[0])])
    dxi = (rot.T @ (x_inertial[3:] - v_b) - ell_dot * xi) / (ell * omega) - zcross
    return jnp.concatenate([xi, dxi])
