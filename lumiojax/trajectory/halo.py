"""The CR3BP halo family about Earth–Moon L2, and LUMIO's member (Jacobi constant C = 3.09).

**Symmetry and unknowns.** Halo orbits are symmetric under (x, y, z, t) → (x, -y, z, -t). An orbit
that crosses y = 0 perpendicularly (ẋ = ż = 0) at t = 0 is periodic iff it crosses perpendicularly
again at t = τ, and its period is then T = 2τ. With the state at the first crossing
y₀ = (x₀, 0, z₀, 0, ẏ₀, 0), the differential corrector solves for u = (x₀, z₀, ẏ₀, τ)

    F(u) = [ y(τ), ẋ(τ), ż(τ), g(u) ] = 0,

where g fixes one family parameter: either z₀ (natural-parameter continuation in amplitude) or
the Jacobi constant C(y₀) (to land on a requested member). The half period is an unknown, so no
event location is needed; the Jacobian ∂F/∂u comes from `jax.jacfwd` through `diffrax`.

**Conventions.** ``state0`` is the perpendicular crossing farthest from the Moon (apolune, on the
far side of L2 for small halos), where the out-of-plane excursion is largest. "north" members
have z₀ > 0 there, "south" members z₀ < 0; the two are mirror images in z. Units: the
nondimensional CR3BP units of `lumiojax.trajectory.cr3bp` (L* = 384 400 km, T* ≈ 4.3425 d)
unless a name ends in ``_km`` or ``_days``. The Jacobi constant is C = 2Ω - v².

**Reference.** LUMIO's operational orbit is a quasi-halo about Earth–Moon L2 with C = 3.09 in a
2:1 resonance with the synodic month (Cervone et al. 2022, Acta Astronautica 195, 309–317).
The initial guess is Richardson's third-order solution (Richardson 1980, Celestial Mechanics 22,
241–253).
"""

import functools as ft
import math
from typing import Literal

import diffrax as dfx
import equinox as eqx
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._types import Array, ArrayLike, Float
from ..propagation import SolverOptions
from .cr3bp import (
    CR3BP_OPTIONS,
    LENGTH_UNIT,
    MU,
    TIME_UNIT,
    TIME_UNIT_DAYS,
    VELOCITY_UNIT,
    flow,
    inertial_to_rotating,
    jacobi_constant,
    l2_point,
    rotating_to_inertial,
    vector_field,
)

__all__ = [
    "HaloOrbit",
    "richardson_guess",
    "correct_halo",
    "halo_family",
    "lumio_halo",
    "rotating_to_inertial",
    "inertial_to_rotating",
    "LUMIO_JACOBI",
    "SYNODIC_MONTH_DAYS",
]

#: LUMIO's halo Jacobi constant (Cervone et al. 2022), C = 2Ω - v².
LUMIO_JACOBI = 3.09
#: Mean synodic month [d] (29.530589 d, Chapront-Touzé & Chapront 1988); LUMIO is 2:1 resonant.
SYNODIC_MONTH_DAYS = 29.530589

Family = Literal["north", "south"]


class HaloOrbit(eqx.Module):
    """One periodic member of the CR3BP L2 halo family.

    **Fields:**

    - `state0`: rotating-frame state at the apolune perpendicular y = 0 crossing,
      (x₀, 0, z₀, 0, ẏ₀, 0), nondimensional.
    - `period`: the orbital period T, nondimensional (multiply by T* for seconds).
    - `jacobi`: the Jacobi constant C = 2Ω - v² of `state0`.
    - `mu`: the mass parameter μ (static).
    - `family`: "north" (z₀ > 0) or "south" (z₀ < 0) (static); the libration point is L2.
    """

    state0: Float[Array, "6"]
    period: Float[Array, ""]
    jacobi: Float[Array, ""]
    mu: float = eqx.field(static=True, default=MU)
    family: str = eqx.field(static=True, default="north")
    libration_point: str = eqx.field(static=True, default="L2")

    def __check_init__(self):
        if self.family not in ("north", "south"):
            raise ValueError(f"family must be 'north' or 'south', got {self.family!r}")

    # -- dimensional helpers ---------------------------------------------------------------------
    @property
    def period_days(self) -> float:
        """Period [d], with T* = sqrt(L*³/(GM_E + GM_M))."""
        return float(self.period) * TIME_UNIT_DAYS

    @property
    def period_s(self) -> float:
        """Period [s]."""
        return float(self.period) * TIME_UNIT

    @property
    def state0_km(self) -> np.ndarray:
        """`state0` in km and km/s (rotating frame, barycentric, scaled by L* and L*/T*)."""
        s = np.asarray(self.state0)
        return np.concatenate([s[:3] * LENGTH_UNIT, s[3:] * VELOCITY_UNIT])

    # -- propagation -----------------------------------------------------------------------------
    def propagate(
        self, ts: Float[ArrayLike, " n"], options: SolverOptions = CR3BP_OPTIONS
    ) -> Float[Array, "n 6"]:
        """Rotating-frame states at nondimensional times ``ts`` (ascending, from 0) after `state0`.

        **Arguments:**

        - `ts`: nondimensional times ≥ 0, ascending.
        - `options`: the integrator's `SolverOptions` (default `cr3bp.CR3BP_OPTIONS`); steps
          land on `ts`.

        **Returns:**

        States (n, 6), nondimensional.
        """
        return _propagate(self.state0, jnp.asarray(ts, dtype=float), self.mu, options)

    def states(self, n: int = 1001) -> Float[Array, "n 6"]:
        """``n`` rotating-frame states equally spaced in time over one period [0, T].

        **Arguments:**

        - `n`: number of samples (first and last are both `state0` up to the periodicity error).

        **Returns:**

        States (n, 6), nondimensional.
        """
        return self.propagate(jnp.linspace(0.0, self.period, n))

    def amplitudes_km(self, n: int = 2001) -> dict[str, float]:
        """Half peak-to-peak extents Ax, Ay, Az [km] along the rotating axes, sampled on ``n``.

        **Arguments:**

        - `n`: number of samples over one period.

        **Returns:**

        ``{"Ax": …, "Ay": …, "Az": …}`` in km (Az is the half extent of z, not max |z|).
        """
        ys = np.asarray(self.states(n))[:, :3] * LENGTH_UNIT
        half = 0.5 * (ys.max(axis=0) - ys.min(axis=0))
        return {"Ax": float(half[0]), "Ay": float(half[1]), "Az": float(half[2])}

    def moon_distance_range_km(self, n: int = 2001) -> tuple[float, float]:
        """Minimum and maximum distance from the Moon [km] over one period (scaled by L*).

        **Arguments:**

        - `n`: number of samples over one period.

        **Returns:**

        ``(r_min, r_max)`` in km.
        """
        ys = np.asarray(self.states(n))[:, :3]
        d = np.linalg.norm(ys - np.array([1.0 - self.mu, 0.0, 0.0]), axis=1) * LENGTH_UNIT
        return float(d.min()), float(d.max())

    def summary(self) -> str:
        """A one-line human-readable summary (C, period, amplitudes)."""
        a = self.amplitudes_km()
        return (
            f"L2 {self.family} halo: C = {float(self.jacobi):.12f}, T = {float(self.period):.10f} "
            f"(= {self.period_days:.4f} d), Ax = {a['Ax']:.0f} km, Ay = {a['Ay']:.0f} km, "
            f"Az = {a['Az']:.0f} km, z0 = {float(self.state0[2]) * LENGTH_UNIT:.0f} km"
        )


@eqx.filter_jit
def _propagate(y0, ts, mu, options=CR3BP_OPTIONS):
    sol = dfx.diffeqsolve(
        dfx.ODETerm(lambda t, y, args: vector_field(t, y, args)),
        options.diffrax_solver,
        t0=0.0,
        t1=ts[-1],
        dt0=options.dt0,
        y0=y0,
        args=mu,
        saveat=dfx.SaveAt(ts=ts),
        # Steps land on the requested times (step_ts), so saved states are step endpoints, not
        # Dopri8's lower-order dense interpolant: that keeps the Jacobi drift at ~1e-12.
        stepsize_controller=options.controller(step_ts=ts),
        max_steps=options.max_steps,
    )
    return sol.ys


# -------------------------------------------------------------------------------------------------
# Richardson's third-order initial guess.


def richardson_guess(
    az_km: float, family: Family = "north", mu: float = MU
) -> tuple[np.ndarray, float]:
    """Richardson's third-order analytic halo about L2, evaluated at the apolune crossing.

    The libration-point-centred coordinates (unit γ = distance Moon–L2) obey, with τ₁ = λωt + φ,

        x = a₂₁Ax² + a₂₂Az² - Ax cos τ₁ + (a₂₃Ax² - a₂₄Az²) cos 2τ₁ + (a₃₁Ax³ - a₃₂AxAz²) cos 3τ₁,
        y = k Ax sin τ₁ + (b₂₁Ax² - b₂₂Az²) sin 2τ₁ + (b₃₁Ax³ - b₃₂AxAz²) sin 3τ₁,
        z = δ Az cos τ₁ + δ d₂₁ AxAz (cos 2τ₁ - 3) + δ (d₃₂AzAx² - d₃₁Az³) cos 3τ₁,

    with the amplitude constraint l₁Ax² + l₂Az² + Δ = 0 and frequency ω = 1 + s₁Ax² + s₂Az²
    (Richardson 1980; coefficients as in Koon, Lo, Marsden & Ross, *Dynamical Systems, the
    Three-Body Problem and Space Mission Design*, 2011). Evaluated at τ₁ = π, the far crossing.

    **Arguments:**

    - `az_km`: out-of-plane amplitude Az [km], > 0.
    - `family`: "north" (z > 0 at the far crossing) or "south".
    - `mu`: mass parameter μ.

    **Returns:**

    ``(state0, half_period)``: the nondimensional rotating-frame state (6,) and T/2.
    """
    if not az_km > 0:
        raise ValueError(f"az_km must be a positive amplitude in km, got {az_km!r}")
    if family not in ("north", "south"):
        raise ValueError(f"family must be 'north' or 'south', got {family!r}")
    xl2 = float(l2_point(mu))
    g = xl2 - (1.0 - mu)

    def c(n):
        return ((-1) ** n * mu + (-1) ** n * (1 - mu) * g ** (n + 1) / (1 + g) ** (n + 1)) / g**3

    c2, c3, c4 = c(2), c(3), c(4)
    lam = math.sqrt(0.5 * (2 - c2 + math.sqrt((c2 - 2) ** 2 + 4 * (c2 - 1) * (1 + 2 * c2))))
    k = (lam**2 + 1 + 2 * c2) / (2 * lam)
    d1 = 3 * lam**2 / k * (k * (6 * lam**2 - 1) - 2 * lam)
    d2 = 8 * lam**2 / k * (k * (11 * lam**2 - 1) - 2 * lam)
    a21 = 3 * c3 * (k**2 - 2) / (4 * (1 + 2 * c2))
    a22 = 3 * c3 / (4 * (1 + 2 * c2))
    a23 = -3 * c3 * lam / (4 * k * d1) * (3 * k**3 * lam - 6 * k * (k - lam) + 4)
    a24 = -3 * c3 * lam / (4 * k * d1) * (2 + 3 * k * lam)
    b21 = -3 * c3 * lam / (2 * d1) * (3 * k * lam - 4)
    b22 = 3 * c3 * lam / d1
    d21 = -c3 / (2 * lam**2)
    a31 = -9 * lam / (4 * d2) * (4 * c3 * (k * a23 - b21) + k * c4 * (4 + k**2)) + (
        9 * lam**2 + 1 - c2
    ) / (2 * d2) * (3 * c3 * (2 * a23 - k * b21) + c4 * (2 + 3 * k**2))
    a32 = (
        -1
        / d2
        * (
            9 * lam / 4 * (4 * c3 * (k * a24 - b22) + k * c4)
            + 1.5 * (9 * lam**2 + 1 - c2) * (c3 * (k * b22 + d21 - 2 * a24) - c4)
        )
    )
    b31 = (
        3
        / (8 * d2)
        * (
            8 * lam * (3 * c3 * (k * b21 - 2 * a23) - c4 * (2 + 3 * k**2))
            + (9 * lam**2 + 1 + 2 * c2) * (4 * c3 * (k * a23 - b21) + k * c4 * (4 + k**2))
        )
    )
    b32 = (
        1
        / d2
        * (
            9 * lam * (c3 * (k * b22 + d21 - 2 * a24) - c4)
            + 3 / 8 * (9 * lam**2 + 1 + 2 * c2) * (4 * c3 * (k * a24 - b22) + k * c4)
        )
    )
    d31 = 3 / (64 * lam**2) * (4 * c3 * a24 + c4)
    d32 = 3 / (64 * lam**2) * (4 * c3 * (a23 - d21) + c4 * (4 + k**2))
    den = 2 * lam * (lam * (1 + k**2) - 2 * k)
    s1 = (
        1.5 * c3 * (2 * a21 * (k**2 - 2) - a23 * (k**2 + 2) - 2 * k * b21)
        - 3 / 8 * c4 * (3 * k**4 - 8 * k**2 + 8)
    ) / den
    s2 = (
        1.5 * c3 * (2 * a22 * (k**2 - 2) + a24 * (k**2 + 2) + 2 * k * b22 + 5 * d21)
        + 3 / 8 * c4 * (12 - k**2)
    ) / den
    l1 = -1.5 * c3 * (2 * a21 + a23 + 5 * d21) - 3 / 8 * c4 * (12 - k**2) + 2 * lam**2 * s1
    l2 = 1.5 * c3 * (a24 - 2 * a22) + 9 / 8 * c4 + 2 * lam**2 * s2
    delta = lam**2 - c2

    az = az_km / (g * LENGTH_UNIT)
    ax2 = -(l2 * az**2 + delta) / l1
    if ax2 <= 0:
        raise ValueError(f"Richardson's expansion has no halo for Az = {az_km} km (Ax² = {ax2})")
    ax = math.sqrt(ax2)
    om = 1 + s1 * ax**2 + s2 * az**2
    # Far crossing τ₁ = π; z there is -δ·Az(1 + 2d₂₁Ax) to first orders, so δ = -1 gives z > 0.
    dn = -1.0 if family == "north" else 1.0
    t1 = math.pi
    x = (
        a21 * ax**2
        + a22 * az**2
        - ax * math.cos(t1)
        + (a23 * ax**2 - a24 * az**2) * math.cos(2 * t1)
        + (a31 * ax**3 - a32 * ax * az**2) * math.cos(3 * t1)
    )
    z = (
        dn * az * math.cos(t1)
        + dn * d21 * ax * az * (math.cos(2 * t1) - 3)
        + dn * (d32 * az * ax**2 - d31 * az**3) * math.cos(3 * t1)
    )
    # dy/dt at τ₁ = π (d/dt = λω d/dτ₁).
    dy = (
        lam
        * om
        * (
            k * ax * math.cos(t1)
            + 2 * (b21 * ax**2 - b22 * az**2) * math.cos(2 * t1)
            + 3 * (b31 * ax**3 - b32 * ax * az**2) * math.cos(3 * t1)
        )
    )
    state0 = np.array([xl2 + g * x, 0.0, g * z, 0.0, g * dy, 0.0])
    half_period = math.pi / (lam * om)
    return state0, half_period


# -------------------------------------------------------------------------------------------------
# Differential correction.


def _unpack(u):
    # u = (x₀, z₀, ẏ₀, τ) → the perpendicular-crossing state and the half period.
    zero = jnp.zeros_like(u[0])
    return jnp.stack([u[0], zero, u[1], zero, u[2], zero]), u[3]


def _residual(u, args, options=CR3BP_OPTIONS):
    # F(u) = [y, ẋ, ż at τ; the family-parameter condition a·u + b·C(y₀) - target]. Keeping the
    # selector (a, b, target) as traced data means one compilation serves both continuation in z₀
    # and landing on a requested Jacobi constant.
    a, b, target, mu = args
    y0, tau = _unpack(u)
    yt = flow(y0, tau, mu, options=options)
    g = jnp.dot(a, u) + b * jacobi_constant(y0, mu) - target
    return jnp.stack([yt[1], yt[3], yt[5], g])


@eqx.filter_jit
def _correct(u0, a, b, target, mu, max_steps, options):
    # Newton on the square system; ∂F/∂u by jacfwd through diffeqsolve (dfx.ForwardMode).
    solver = optx.Newton(rtol=1e-13, atol=1e-13)
    residual = ft.partial(_residual, options=options)
    sol = optx.root_find(
        residual, solver, u0, args=(a, b, target, mu), max_steps=max_steps, throw=False
    )
    res = residual(sol.value, (a, b, target, mu))
    return sol.value, res, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]


#: Largest accepted half-period residual ‖[y, ẋ, ż, g]‖∞ after correction (nondimensional).
_RESIDUAL_TOL = 1e-11


def correct_halo(
    guess: HaloOrbit | tuple[ArrayLike, float],
    *,
    fix: Literal["z0", "jacobi"] = "z0",
    jacobi: float | None = None,
    family: Family | None = None,
    mu: float = MU,
    max_steps: int = 30,
    options: SolverOptions = CR3BP_OPTIONS,
) -> HaloOrbit:
    """Differentially correct a halo guess into a periodic orbit (Newton, optimistix).

    Solves F(u) = [y(τ), ẋ(τ), ż(τ), g(u)] = 0 for u = (x₀, z₀, ẏ₀, τ) (see the module
    docstring), with g = z₀ - z₀,guess (``fix="z0"``) or g = C(y₀) - `jacobi` (``fix="jacobi"``).

    **Arguments:**

    - `guess`: a `HaloOrbit`, or ``(state0, half_period)`` as returned by `richardson_guess`;
      only x₀, z₀, ẏ₀ of the state and the half period are used.
    - `fix`: which family parameter is held: ``"z0"`` (keep the guess's z₀) or ``"jacobi"``.
    - `jacobi`: the target Jacobi constant, required with ``fix="jacobi"``.
    - `family`: "north"/"south"; by default the sign of the guess's z₀.
    - `mu`: mass parameter μ (ignored for a `HaloOrbit` guess, whose own μ is used).
    - `max_steps`: Newton iteration limit.
    - `options`: the integrator's `SolverOptions` for the flow (default `cr3bp.CR3BP_OPTIONS`).

    **Returns:**

    The corrected `HaloOrbit`.

    **Raises:**

    `ValueError` for a bad `fix`/`jacobi`; `RuntimeError` naming the final residual if Newton does
    not converge to ‖F‖∞ < 1e-11.
    """
    if isinstance(guess, HaloOrbit):
        s0, tau0, mu = np.asarray(guess.state0), float(guess.period) / 2, guess.mu
    else:
        s0, tau0 = np.asarray(guess[0], dtype=float), float(guess[1])
    if s0.shape != (6,):
        raise ValueError(f"guess state must have shape (6,), got {s0.shape}")
    u0 = jnp.asarray([s0[0], s0[2], s0[4], tau0])
    if fix == "z0":
        a, b, target = jnp.asarray([0.0, 1.0, 0.0, 0.0]), 0.0, float(s0[2])
    elif fix == "jacobi":
        if jacobi is None:
            raise ValueError("fix='jacobi' needs the target `jacobi` value")
        a, b, target = jnp.zeros(4), 1.0, float(jacobi)
    else:
        raise ValueError(f"fix must be 'z0' or 'jacobi', got {fix!r}")
    u, res, ok, nsteps = _correct(
        u0, a, jnp.asarray(b), jnp.asarray(target), jnp.asarray(mu), max_steps, options
    )
    res_norm = float(jnp.max(jnp.abs(res)))
    if not (bool(ok) and res_norm < _RESIDUAL_TOL) or not np.all(np.isfinite(np.asarray(u))):
        raise RuntimeError(
            f"halo differential correction did not converge after {int(nsteps)} Newton steps: "
            f"residual ‖[y, ẋ, ż, g]‖∞ at the half period = {res_norm:.3e} (needs < "
            f"{_RESIDUAL_TOL:.0e}); start from a closer guess (a neighbouring family member) or "
            "raise max_steps"
        )
    y0, tau = _unpack(u)
    fam = family if family is not None else ("north" if float(u[1]) > 0 else "south")
    return HaloOrbit(
        state0=y0, period=2.0 * tau, jacobi=jacobi_constant(y0, mu), mu=float(mu), family=fam
    )


# -------------------------------------------------------------------------------------------------
# Continuation along the family, and LUMIO's member.


def halo_family(az_km: ArrayLike, family: Family = "north", *, mu: float = MU) -> list[HaloOrbit]:
    """Members of the L2 halo family by natural-parameter continuation in z₀.

    The first member is corrected from Richardson's guess; each later one from the secant
    extrapolation of the two before it, holding z₀ = ±``az_km``/L* at the far crossing.

    **Arguments:**

    - `az_km`: increasing positive |z₀| values [km] (z at the far perpendicular crossing, close
      to the largest out-of-plane excursion); the first should be small (≲ 20 000 km) so that
      Richardson's expansion is accurate.
    - `family`: "north" (z₀ > 0) or "south" (z₀ < 0).
    - `mu`: mass parameter μ.

    **Returns:**

    A list of `HaloOrbit`, one per value. Raises `RuntimeError` (naming the residual) if a step is
    too long for Newton to converge.
    """
    az = np.asarray(az_km, dtype=float).ravel()
    if az.size == 0 or np.any(az <= 0) or np.any(np.diff(az) <= 0):
        raise ValueError(f"az_km must be positive and strictly increasing, got {az}")
    sign = 1.0 if family == "north" else -1.0
    members: list[HaloOrbit] = []
    for zkm in az:
        z0 = sign * zkm / LENGTH_UNIT
        if not members:
            guess = richardson_guess(float(zkm), family, mu)
        else:
            s1, t1 = np.asarray(members[-1].state0), float(members[-1].period) / 2
            if len(members) == 1:
                s, t = s1.copy(), t1
            else:
                # Secant predictor in the natural parameter z₀.
                s0, t0 = np.asarray(members[-2].state0), float(members[-2].period) / 2
                f = (z0 - s1[2]) / (s1[2] - s0[2])
                s, t = s1 + f * (s1 - s0), t1 + f * (t1 - t0)
            s[2] = z0
            guess = (s, t)
        members.append(correct_halo(guess, fix="z0", family=family, mu=mu))
    return members


#: The continuation grid behind `lumio_halo` [km]: |z₀| from near the Lyapunov bifurcation to
#: where the family starts to bend towards the near-rectilinear orbits.
_FAMILY_GRID_KM = tuple(float(v) for v in np.arange(4000.0, 72001.0, 4000.0))


@ft.lru_cache(maxsize=4)
def _cached_family(family: str, mu: float) -> tuple[HaloOrbit, ...]:
    return tuple(halo_family(_FAMILY_GRID_KM, family, mu=mu))  # pyright: ignore


def lumio_halo(
    jacobi: float = LUMIO_JACOBI,
    *,
    family: Family = "south",
    convention: Literal["szebehely", "klmr"] = "klmr",
    mu: float = MU,
) -> HaloOrbit:
    """The L2 halo member with a given Jacobi constant (default: LUMIO's, C = 3.09).

    The family is continued on |z₀| ∈ [4 000, 72 000] km (cached); the two members whose Jacobi
    constants bracket the request are interpolated linearly in C into a guess, which is then
    corrected with C(y₀) = C_target held. LUMIO's orbit is a southern halo (z < 0 at the far
    crossing, like the reference ephemeris orbit) and its C = 3.09 is in the ``"klmr"``
    convention (Szebehely C = 3.09 - μ(1-μ) ≈ 3.078; see `lumiojax.trajectory.cr3bp`).

    **Arguments:**

    - `jacobi`: the requested Jacobi constant, in `convention`.
    - `family`: "north" or "south".
    - `convention`: "klmr" (the LUMIO papers' C, default) or "szebehely" (C = 2Ω - v²).
    - `mu`: mass parameter μ.

    **Returns:**

    The corrected `HaloOrbit` (its ``jacobi`` field is Szebehely's C).

    **Raises:**

    `ValueError` if `jacobi` lies outside the Jacobi range of the continued family.
    """
    if convention not in ("szebehely", "klmr"):
        raise ValueError(f"convention must be 'szebehely' or 'klmr', got {convention!r}")
    if family not in ("north", "south"):
        raise ValueError(f"family must be 'north' or 'south', got {family!r}")
    shift = mu * (1.0 - mu) if convention == "klmr" else 0.0
    target = float(jacobi) - shift
    members = _cached_family(family, float(mu))
    cs = np.array([float(m.jacobi) for m in members])  # decreasing with |z₀| on this branch
    lo, hi = cs.min() + shift, cs.max() + shift
    if not (cs.min() <= target <= cs.max()):
        raise ValueError(
            f"jacobi={jacobi} ({convention} convention) is outside the range of the L2 {family} "
            f"halo family continued here, [{lo:.6f}, {hi:.6f}] (|z0| from "
            f"{_FAMILY_GRID_KM[0]:.0f} to {_FAMILY_GRID_KM[-1]:.0f} km); request a value inside it"
        )
    i = int(np.clip(np.searchsorted(-cs, -target) - 1, 0, len(cs) - 2))
    w = (target - cs[i]) / (cs[i + 1] - cs[i])
    s = (1 - w) * np.asarray(members[i].state0) + w * np.asarray(members[i + 1].state0)
    t = 0.5 * ((1 - w) * float(members[i].period) + w * float(members[i + 1].period))
    return correct_halo((s, t), fix="jacobi", jacobi=target, family=family, mu=mu)
