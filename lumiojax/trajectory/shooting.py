"""Multiple shooting in the ephemeris force model: from a CR3BP halo to a continuous quasi-halo.

**Seed.** The CR3BP orbit is sampled at each patch epoch $t_k$ at the phase
$\\tau_k = \\phi_0 T + (t_k - t_0)/T^*$ (mod T) and mapped to geocentric ICRF with the real
Earth–Moon geometry at $t_k$ (`rotating_to_inertial`: the pulsating synodic frame).

**Shooting problem.** Unknowns are the patch states $x_0 … x_N$ (epochs fixed, equal segments).
With the flow $\\varphi_k$ of the force model from $t_k$ to $t_{k+1}$ the residuals are the
continuity defects

    $d_k = S(\\varphi_k(x_k) - x_{k+1}),\\quad k = 0 … N-1,$

where $S = \\mathrm{diag}(1, 1, 1, σ, σ, σ)$, σ = 10³ s, puts position [km] and velocity
[km/s] on one scale (1 m ↔ 1 mm/s). The unknowns are scaled the same way. There are 6N equations
for 6(N+1) unknowns: a quasi-halo is not periodic and both ends are left free, so each Gauss–Newton
step is the **minimum-norm** solution of the linearised constraints (`lineax.QR` on the wide
Jacobian), which keeps the solution next to the CR3BP seed. From the distant CR3BP seed the
iteration is damped (`optx.LevenbergMarquardt`); from a close guess plain `optx.GaussNewton`.

**Jacobian.** $\\partial d/\\partial x$ is block bidiagonal, $[\\ldots, S Φ_k S^{-1}, -I, \\ldots]$,
with the segment state transition matrices $Φ_k = \\partial\\varphi_k/\\partial x_k$ from the
variational equations (`lumiojax.propagation.state_transition`: the vector field's Jacobian by
`jax.jacfwd`, integrated with the state), vmapped over segments. A `jax.custom_jvp` on the
defect function states
that structure, so optimistix's linearisation costs one 6-column forward pass per segment rather
than one pass per unknown.
"""

from __future__ import annotations

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from ..dynamics import Dynamics, Params
from ..ephemeris import Ephemeris
from ..propagation import SolverOptions, integrate, state_transition
from .cr3bp import TIME_UNIT
from .halo import HaloOrbit, rotating_to_inertial

__all__ = [
    "VELOCITY_SCALE",
    "seed_patch_states",
    "segment_flow",
    "continuity_defects",
    "ShootingSolution",
    "multiple_shooting",
]

#: Velocity scale σ [s] of the residuals and unknowns: 1 mm/s of velocity weighs like 1 m.
VELOCITY_SCALE = 1e3
_SCALE = np.array([1.0, 1.0, 1.0, VELOCITY_SCALE, VELOCITY_SCALE, VELOCITY_SCALE])


def seed_patch_states(
    halo: HaloOrbit,
    ephemeris: Ephemeris,
    epochs: Float[Array, " n"],
    phase0: float = 0.0,
) -> Float[Array, "n 6"]:
    """Sample a CR3BP halo at patch epochs and map it to geocentric ICRF (the shooting seed).

    The CR3BP time runs at the mean rate 1/T*: the state at $t_k$ is the halo's at nondimensional
    time $\\phi_0 T + (t_k - t_0)/T^*$ (mod T) after its apolune crossing `halo.state0`, mapped with
    the instantaneous Earth–Moon geometry (`rotating_to_inertial`, Earth-centred: r_E = 0).

    **Arguments:**

    - `halo`: the CR3BP orbit (nondimensional, `lumio_halo()` for LUMIO).
    - `ephemeris`: supplies the geocentric Moon state.
    - `epochs`: patch epochs [TDB s], ascending.
    - `phase0`: the halo phase at ``epochs[0]`` as a fraction of the period (0 = apolune).

    **Returns:**

    Geocentric ICRF states (n, 6) [km, km/s].
    """
    epochs = np.asarray(epochs, dtype=np.float64)
    if epochs.ndim != 1 or epochs.size < 2 or not np.all(np.diff(epochs) > 0):
        raise ValueError("epochs must be a 1-D strictly increasing array of >= 2 TDB epochs")
    period = float(halo.period)
    tau = np.mod(phase0 * period + (epochs - epochs[0]) / TIME_UNIT, period)
    order = np.argsort(tau)
    # `HaloOrbit.propagate` wants ascending times from 0; sample sorted and scatter back.
    ts = np.concatenate([[0.0], tau[order]])
    xs_sorted = np.asarray(halo.propagate(jnp.asarray(ts)))[1:]
    xs = np.empty_like(xs_sorted)
    xs[order] = xs_sorted

    @jax.jit
    def to_icrf(x, t):
        moon = ephemeris.state("moon", t, "earth")
        zero = jnp.zeros(3)
        return rotating_to_inertial(x, zero, zero, moon[:3], moon[3:], halo.mu)

    return jax.vmap(to_icrf)(jnp.asarray(xs), jnp.asarray(epochs))


def segment_flow(
    dynamics: Dynamics,
    y0: Float[Array, "6"],
    t0: Float[Array, ""],
    t1: Float[Array, ""],
    params: Params,
    *,
    options: SolverOptions = SolverOptions(),
) -> Float[Array, "6"]:
    """The force-model flow map $\\varphi(t_1; t_0, y_0)$ of one segment (end state only).

    The same solver and step control as `lumiojax.propagation.propagate` (Dopri8, PID, forward-mode
    adjoint), but without dense output, so that hundreds of segments vmap in little memory.

    **Arguments:**

    - `dynamics`, `params`: the vector field and its parameter pytree.
    - `y0`: geocentric ICRF state at `t0` [km, km/s].
    - `t0`, `t1`: segment bounds [TDB s], t1 > t0.
    - `options`: the integrator's `SolverOptions` (``options.max_steps``: the step budget per
      segment).

    **Returns:**

    The state at `t1` [km, km/s]; NaN if the step budget ran out (the shooting then fails loudly).
    """
    sol = integrate(dynamics, y0, t0, t1, params, dfx.SaveAt(t1=True), options, throw=False)
    ok = sol.result == dfx.RESULTS.successful
    return jnp.where(ok, sol.ys[-1], jnp.nan)


def continuity_defects(
    dynamics: Dynamics,
    states: Float[Array, "n 6"],
    epochs: Float[Array, " n"],
    params: Params | None = None,
    *,
    options: SolverOptions = SolverOptions(),
) -> Float[Array, "n-1 6"]:
    """Continuity defects $\\varphi_k(x_k) - x_{k+1}$ [km, km/s] at every patch (vmapped segments).

    **Arguments:**

    - `dynamics`, `params`: the force model (default parameters if None).
    - `states`: patch states (n, 6), geocentric ICRF [km, km/s].
    - `epochs`: patch epochs (n,) [TDB s].
    - `options`: the integrator's `SolverOptions` (as `segment_flow`).

    **Returns:**

    Defects (n-1, 6): position [km] and velocity [km/s] differences at patches 1 … n-1.
    """
    params = dynamics.default_params() if params is None else params
    states = jnp.asarray(states, dtype=float)
    epochs = jnp.asarray(epochs, dtype=float)
    ends = _flows(dynamics, params, states[:-1], epochs[:-1], epochs[1:], options)
    return ends - states[1:]


@eqx.filter_jit
def _flows(dynamics, params, y0s, tas, tbs, options):
    return jax.vmap(lambda y, a, b: segment_flow(dynamics, y, a, b, params, options=options))(
        y0s, tas, tbs
    )


class ShootingSolution(eqx.Module):
    """The result of `multiple_shooting`.

    **Fields:**

    - `states`: corrected patch states (n, 6), geocentric ICRF [km, km/s].
    - `epochs`: patch epochs (n,) [TDB s].
    - `defects`: final continuity defects (n-1, 6) [km, km/s] (re-evaluated after the solve).
    - `num_steps`: Gauss–Newton iterations taken.
    - `result`: the optimistix `RESULTS` of the solve.
    """

    states: Float[Array, "n 6"]
    epochs: Float[Array, " n"]
    defects: Float[Array, "n-1 6"]
    num_steps: Array
    result: optx.RESULTS

    @property
    def max_position_defect_km(self) -> float:
        """Largest position discontinuity over all patches [km]."""
        return float(jnp.max(jnp.linalg.norm(self.defects[:, :3], axis=1)))

    @property
    def max_velocity_defect_kms(self) -> float:
        """Largest velocity discontinuity over all patches [km/s]."""
        return float(jnp.max(jnp.linalg.norm(self.defects[:, 3:], axis=1)))


def _defect_function(dynamics, params, tas, tbs, options):
    # Returns d(z), z = scaled patch states (n, 6), with a custom JVP that applies the
    # block-bidiagonal Jacobian [S Φ_k S⁻¹, -I] built from per-segment STMs.
    scale = jnp.asarray(_SCALE)

    def flow(y, a, b):
        return segment_flow(dynamics, y, a, b, params, options=options)

    def flow_and_stm(y, a, b):
        # Variational equations: the end state and the STM from one solve.
        return state_transition(dynamics, y, a, b, params, options=options, throw=False)

    @jax.custom_jvp
    def defects(z):
        ends = jax.vmap(flow)(z[:-1] / scale, tas, tbs)
        return ends * scale - z[1:]

    @defects.defjvp
    def _defects_jvp(primals, tangents):
        (z,), (dz,) = primals, tangents
        ends, stm = jax.vmap(flow_and_stm)(z[:-1] / scale, tas, tbs)
        stm_scaled = stm * scale[None, :, None] / scale[None, None, :]
        out = ends * scale - z[1:]
        dout = jnp.einsum("kij,kj->ki", stm_scaled, dz[:-1]) - dz[1:]
        return out, dout

    return defects


@eqx.filter_jit
def _solve(dynamics, params, z0, tas, tbs, tol, max_steps, options, method):
    fn = _defect_function(dynamics, params, tas, tbs, options)
    if method == "lm":
        # Far from the solution (seed defects ~10³ km per segment over 18 months) the trust
        # region keeps steps where the linearisation holds.
        solver = optx.LevenbergMarquardt(rtol=0.0, atol=tol, linear_solver=lx.QR())
    else:
        # Close to it, undamped minimum-norm Gauss–Newton steps converge quadratically.
        solver = optx.GaussNewton(rtol=0.0, atol=tol, linear_solver=lx.QR())
    sol = optx.least_squares(
        lambda z, _: fn(z), solver, z0, args=None, max_steps=max_steps, throw=False
    )
    return sol.value, sol.result, sol.stats["num_steps"]


def multiple_shooting(
    dynamics: Dynamics,
    epochs: Float[Array, " n"],
    guess: Float[Array, "n 6"],
    params: Params | None = None,
    *,
    tol_km: float = 1e-5,
    max_steps: int = 25,
    options: SolverOptions = SolverOptions(),
    method: str = "lm",
) -> ShootingSolution:
    """Correct patch states into a trajectory continuous in the force model (Gauss–Newton).

    Solves $\\min \\lVert d(x) \\rVert^2$ (see the module docstring) with `optx.GaussNewton` and a
    minimum-norm `lineax.QR` step; iterations stop when a step changes no scaled unknown by more
    than `tol_km` (km, or 10⁻³ km/s for velocities).

    **Arguments:**

    - `dynamics`, `params`: the force model (default parameters if None).
    - `epochs`: patch epochs (n,) [TDB s], strictly increasing; held fixed.
    - `guess`: initial patch states (n, 6), geocentric ICRF [km, km/s] (e.g. `seed_patch_states`).
    - `tol_km`: step-size convergence tolerance in scaled units [km].
    - `max_steps`: Gauss–Newton iteration limit.
    - `options`: the integrator's `SolverOptions` for every segment (`segment_flow`; its
      `max_steps` is the step budget per segment, not the Gauss–Newton limit above).
    - `method`: ``"lm"`` (`optx.LevenbergMarquardt`, robust from a distant seed) or ``"gn"``
      (`optx.GaussNewton`, minimum-norm steps, fastest from a close guess).

    **Returns:**

    A `ShootingSolution`; check `result` and the defect properties (no exception is raised when
    the iteration limit is reached, so the caller can report the defects it got).
    """
    epochs_np = np.asarray(epochs, dtype=np.float64)
    guess = jnp.asarray(guess, dtype=float)
    if epochs_np.ndim != 1 or epochs_np.size < 2 or not np.all(np.diff(epochs_np) > 0):
        raise ValueError("epochs must be a 1-D strictly increasing array of >= 2 TDB epochs")
    if guess.shape != (epochs_np.size, 6):
        raise ValueError(
            f"guess must hold one (6,) state per epoch, shape ({epochs_np.size}, 6); got "
            f"{guess.shape}"
        )
    if method not in ("lm", "gn"):
        raise ValueError(f"method must be 'lm' or 'gn', got {method!r}")
    if not np.all(np.isfinite(np.asarray(guess))):
        raise ValueError("guess contains non-finite states")
    params = dynamics.default_params() if params is None else params
    tas, tbs = jnp.asarray(epochs_np[:-1]), jnp.asarray(epochs_np[1:])
    scale = jnp.asarray(_SCALE)
    z, result, nsteps = _solve(
        dynamics, params, guess * scale, tas, tbs, tol_km, max_steps, options, method
    )
    states = z / scale
    defects = continuity_defects(dynamics, states, epochs_np, params, options=options)
    return ShootingSolution(states, jnp.asarray(epochs_np), defects, nsteps, result)
