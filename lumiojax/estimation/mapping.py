r"""Covariance mapping to a time grid, the Earth-centred RTN frame, and `covariance_analysis`.

With $\Phi_s(t) = \partial x(t)/\partial p_s$ and $\Phi_c(t) = \partial x(t)/\partial c$
(state partials on a grid, e.g. every 10 min, from `lumiojax.propagation.state_jacobian`), the
error of the reconstructed state is $\Phi_s(\hat x - x) - \Phi_c(c - \bar c)$, so

$$P_x(t) = \Phi_s P_c \Phi_s^T + \Phi_s S P_{cc}\Phi_c^T + \Phi_c P_{cc} S^T\Phi_s^T
          + \Phi_c P_{cc}\Phi_c^T$$

(consider), and $\Phi_s P \Phi_s^T$ (formal). Consider parameters that do not enter the
dynamics (stars, stations, media) have $\Phi_c = 0$ and act only through $S$; those that do
(GMs) also move the trajectory directly. $P_x(t)$ is rotated to RTN with
$M(t)$ = `lumiojax.frames.rtn_matrix` of the Earth-centred reference state, applied to both
position and velocity: $P_{RTN} = \mathrm{diag}(M, M)\,P_x\,\mathrm{diag}(M, M)^T$ (velocity
errors are resolved along the RTN axes, not differentiated in the rotating frame). The *arc
average* is the time average of the 1σ curves, $\bar\sigma = \frac{1}{T}\int\sigma(t)\,dt$
(trapezoidal rule on the grid), the paper's "average uncertainty" (its Table 4).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import checks
from .._types import Array, ArrayLike, Float
from ..compiled import prechecked, stage
from ..frames import check_rtn_states, rtn_matrix
from .batch import batch_covariance, check_rows, limb_timing_sigma
from .jacobians import Jacobians
from .parameters import ParameterSet

__all__ = [
    "map_covariance",
    "rtn_covariance",
    "rtn_sigma",
    "arc_average",
    "columns_for",
    "CovarianceResult",
    "covariance_analysis",
    "RTN_LABELS",
    "CONSIDER_GROUPS",
    "consider_group",
    "ConsiderBudget",
    "consider_budget",
]

#: Column labels of `rtn_sigma` output.
RTN_LABELS = ("R", "T", "N", "vR", "vT", "vN")


def map_covariance(
    phi_s: Float[Array, "grid 6 ns"],
    P: Float[Array, "ns ns"],
    phi_c: Float[Array, "grid 6 nc"] | None = None,
    S: Float[Array, "ns nc"] | None = None,
    consider_sigma: Float[ArrayLike, " nc"] | None = None,
) -> Float[Array, "grid 6 6"]:
    r"""State covariance on the grid, $P_x(t)$ (module formula).

    **Arguments:**

    - `phi_s`: (grid, 6, ns) state partials w.r.t. the solve-for parameters.
    - `P`: (ns, ns) the solve-for covariance to map (formal $P$, or consider $P_c$).
    - `phi_c`, `S`, `consider_sigma`: (grid, 6, nc), (ns, nc), (nc,) state partials w.r.t. the
      consider parameters, the sensitivity and the consider sigmas; give all three (with
      ``P = P_c``) for the consider mapping, or none for ``Φ P Φᵀ``.

    **Returns:**

    (grid, 6, 6) covariances [km², km²/s, km²/s²] in the frame of `phi_s`'s rows.
    """
    phi_s = jnp.asarray(phi_s, dtype=float)
    if phi_s.ndim != 3 or phi_s.shape[1] != 6:
        raise ValueError(f"phi_s must have shape (grid, 6, ns), got {phi_s.shape}")
    ns = phi_s.shape[2]
    if P.shape != (ns, ns):
        raise ValueError(f"P has shape {P.shape}; expected ({ns}, {ns}) to match phi_s")
    Px = jnp.einsum("gin,nm,gjm->gij", phi_s, P, phi_s)
    given = [x is not None for x in (phi_c, S, consider_sigma)]
    if any(given) and not all(given):
        raise ValueError("give phi_c, S and consider_sigma together (or none of them)")
    if all(given):
        phi_c = jnp.asarray(phi_c, dtype=float)
        s2 = jnp.asarray(consider_sigma, dtype=float) ** 2
        nc = s2.shape[0]
        if phi_c.shape != phi_s.shape[:2] + (nc,) or S.shape != (ns, nc):
            raise ValueError(
                f"phi_c {phi_c.shape} and S {S.shape} must be (grid, 6, {nc}) and ({ns}, {nc})"
            )
        # Φ_s S P_cc Φ_cᵀ + transpose + Φ_c P_cc Φ_cᵀ, with C = Φ_s S for the cross term.
        C = jnp.einsum("gin,nk->gik", phi_s, S)
        X = jnp.einsum("gik,k,gjk->gij", C, s2, phi_c)
        Px = Px + X + jnp.swapaxes(X, 1, 2) + jnp.einsum("gik,k,gjk->gij", phi_c, s2, phi_c)
    return Px


def rtn_covariance(
    P_x: Float[Array, "grid 6 6"], r: Float[Array, "grid 3"], v: Float[Array, "grid 3"]
) -> Float[Array, "grid 6 6"]:
    r"""Rotate state covariances to the RTN frame of the reference states (r, v).

    $P_{RTN} = \mathrm{diag}(M, M)\,P_x\,\mathrm{diag}(M, M)^T$, $M$ = `rtn_matrix(r, v)`.

    **Arguments:**

    - `P_x`: (grid, 6, 6) covariances in the inertial frame of `r`, `v`.
    - `r`, `v`: (grid, 3) reference position [km] and velocity [km/s], Earth-centred for the
      paper's RTN.

    **Returns:**

    (grid, 6, 6) covariances with rows/columns (R, T, N, vR, vT, vN).
    """
    r = jnp.asarray(r, dtype=float)
    v = jnp.asarray(v, dtype=float)
    if r.shape != (P_x.shape[0], 3) or v.shape != r.shape:
        raise ValueError(f"r {r.shape} and v {v.shape} must be ({P_x.shape[0]}, 3)")
    M = jax.vmap(rtn_matrix)(r, v)
    Z = jnp.zeros_like(M)
    T = jnp.concatenate(
        [jnp.concatenate([M, Z], axis=2), jnp.concatenate([Z, M], axis=2)], axis=1
    )
    return jnp.einsum("gia,gab,gjb->gij", T, P_x, T)


def rtn_sigma(P_rtn: Float[Array, "... 6 6"]) -> Float[Array, "... 6"]:
    """1σ per RTN axis (position R, T, N [km], velocity vR, vT, vN [km/s]): √diag."""
    d = jnp.diagonal(P_rtn, axis1=-2, axis2=-1)
    return jnp.sqrt(jnp.maximum(d, 0.0))


#: The error of `arc_average` for a grid that is not strictly increasing.
BAD_GRID = "arc_average needs at least two strictly increasing epochs"


def _check_grid(ts: np.ndarray) -> None:
    """`BAD_GRID` raised on the host unless `ts` holds two or more increasing epochs."""
    if ts.size < 2 or np.any(np.diff(ts) <= 0):
        raise checks.InputError(BAD_GRID)


def arc_average(
    sigma: Float[Array, "... grid k"], ts: Float[ArrayLike, " grid"] | None = None
) -> Float[Array, "... k"]:
    r"""Time average of 1σ curves over the arc: $\frac{1}{T}\int\sigma\,dt$ (trapezoidal).

    **Arguments:**

    - `sigma`: (…, grid, k) 1σ values on the grid.
    - `ts`: (grid,) epochs [s]; if omitted, the grid is taken as uniform and the plain mean of
      the grid values is returned.

    **Returns:**

    (…, k) averages.
    """
    # Concrete arrays (tables, reports) in numpy on the host, the bad grid raised there: no
    # program compiled for each grid size. Traced ones in jnp, the check inside the program.
    xp = jnp if any(isinstance(a, jax.core.Tracer) for a in (sigma, ts)) else np
    sigma = xp.asarray(sigma, dtype=float)
    if ts is None:
        return sigma.mean(axis=-2)
    ts = xp.asarray(ts, dtype=float)
    if ts.shape != sigma.shape[-2:-1]:
        raise ValueError(f"ts has shape {ts.shape}; expected ({sigma.shape[-2]},)")
    if xp is np:
        _check_grid(ts)
    else:
        ts = checks.error_if(ts, jnp.any(jnp.diff(ts) <= 0) | (ts.size < 2), BAD_GRID)
    half, zero = 0.5 * xp.diff(ts), xp.zeros(1)
    w = (xp.concatenate([half, zero]) + xp.concatenate([zero, half])) / (ts[-1] - ts[0])
    return xp.einsum("g,...gk->...k", w, sigma)


def columns_for(phi: Float[Array, "grid 6 p"], phi_names: Sequence[str],
                names: Sequence[str]) -> Float[Array, "grid 6 n"]:
    """Columns of `phi` re-ordered to `names`; a name absent from `phi_names` gets a zero column
    (a parameter that does not enter the dynamics: a star, a station, a media bias)."""
    # Concrete arrays (the host set-up of every study stage) are gathered by numpy: the same
    # numbers, and no program compiled for each arc's column count (a cold quick study paid
    # 21 of them per cycle).
    xp = jnp if isinstance(phi, jax.core.Tracer) else np
    phi = xp.asarray(phi, dtype=float)
    if phi.ndim != 3 or phi.shape[1] != 6 or phi.shape[2] != len(phi_names):
        raise ValueError(
            f"phi has shape {phi.shape}; expected (grid, 6, {len(phi_names)}) for its names"
        )
    pos = {n: j for j, n in enumerate(phi_names)}
    idx = np.array([pos.get(n, len(phi_names)) for n in names], dtype=int)
    ext = xp.concatenate([phi, xp.zeros(phi.shape[:2] + (1,))], axis=2)
    return ext[:, :, idx]


class CovarianceResult(eqx.Module):
    """Labelled output of `covariance_analysis` (internal units: km, km/s, …).

    Leading axis of every array: the scenario, in the order of `scenarios`.

    **Fields:**

    - `scenarios`: scenario names; `names`, `consider_names`: solve-for / consider labels.
    - `covariance`, `consider_covariance`: (k, ns, ns); `sensitivity`: (k, ns, nc).
    - `condition_number`: (k,) of the column-scaled information matrix.
    - `ts`: (grid,) epochs [TDB s].
    - `sigma_rtn`: (k, grid, 6) consider 1σ (R, T, N [km], vR, vT, vN [km/s]) — the headline,
      which includes the consider parameters as the paper's covariance analysis does;
      `formal_sigma_rtn`: the same from the formal covariance.
    - `covariance_rtn`: (k, grid, 6, 6) consider state covariance in RTN.
    - `average`, `formal_average`: (k, 6) arc averages of the curves.
    """

    scenarios: tuple[str, ...] = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)
    consider_names: tuple[str, ...] = eqx.field(static=True)
    covariance: Float[Array, "k ns ns"]
    consider_covariance: Float[Array, "k ns ns"]
    sensitivity: Float[Array, "k ns nc"]
    condition_number: Float[Array, " k"]
    ts: Float[Array, " grid"]
    sigma_rtn: Float[Array, "k grid 6"]
    formal_sigma_rtn: Float[Array, "k grid 6"]
    covariance_rtn: Float[Array, "k grid 6 6"]
    average: Float[Array, "k 6"]
    formal_average: Float[Array, "k 6"]

    def scenario(self, name: str) -> dict:
        """The arrays of one scenario as a dict (keys as the fields)."""
        if name not in self.scenarios:
            raise ValueError(f"unknown scenario {name!r}; have {self.scenarios}")
        k = self.scenarios.index(name)
        keys = ("covariance", "consider_covariance", "sensitivity", "condition_number",
                "sigma_rtn", "formal_sigma_rtn", "covariance_rtn", "average", "formal_average")
        return {key: getattr(self, key)[k] for key in keys}

    def parameter_sigma(self, name: str, scenario: str, consider: bool = True):
        """1σ of one solve-for parameter (by name) in one scenario."""
        if name not in self.names:
            raise ValueError(f"{name!r} is not a solve-for parameter here")
        k, j = self.scenarios.index(scenario), self.names.index(name)
        P = self.consider_covariance if consider else self.covariance
        return jnp.sqrt(P[k, j, j])


# Module-level and jitted once per shape and column split: big arrays go in as arguments (XLA
# would constant-fold closure constants), the column indices as static tuples, so the same arc
# analysed under several settings (noise sigmas, media variants) reuses one compilation.
@stage("estimation.covariance_analysis")
@prechecked
def _analysis(masks, H, sigma_obs, apriori, phi_s, phi_c, ref, ts, si, ci, mc, method):
    # Traced without its input checks (`compiled.prechecked`): `covariance_analysis` makes
    # them on the host, so the program holds no host callback (JAX's persistent cache).
    si, ci, mc = (np.asarray(x, dtype=int) for x in (si, ci, mc))

    def one(mask):
        cov = batch_covariance(H, sigma_obs, mask, si, ci, apriori, method=method)
        Pf = rtn_covariance(map_covariance(phi_s, cov.covariance), ref[:, :3], ref[:, 3:])
        Pc = rtn_covariance(
            map_covariance(phi_s, cov.consider_covariance, phi_c, cov.sensitivity[:, mc],
                           cov.consider_sigma[mc]),
            ref[:, :3], ref[:, 3:],
        )
        sf, sc = rtn_sigma(Pf), rtn_sigma(Pc)
        return (cov.covariance, cov.consider_covariance, cov.sensitivity, cov.condition_number,
                sc, sf, Pc, arc_average(sc, ts), arc_average(sf, ts))

    return jax.vmap(one)(masks)


def covariance_analysis(
    H: Float[Array, "m n"] | Jacobians,
    names: Sequence[str] | ParameterSet,
    params: ParameterSet | Float[ArrayLike, " m"],
    sigma_obs: Float[ArrayLike, " m"] | Mapping[str, ArrayLike] | None = None,
    scenarios: Mapping[str, ArrayLike] | None = None,
    phi: Float[Array, "grid 6 p"] | None = None,
    phi_names: Sequence[str] | None = None,
    ts: Float[ArrayLike, " grid"] | None = None,
    ref_states: Float[ArrayLike, "grid 6"] | None = None,
    *,
    dEdt: Float[ArrayLike, " m"] | None = None,
    occultation: ArrayLike | None = None,
    method: str = "qr",
    unknown: str = "error",
) -> CovarianceResult:
    r"""One arc's covariance analysis for several scenarios from one set of Jacobians.

    Two call forms: ``covariance_analysis(jac, params, sigma_obs[, scenarios])`` with a
    `jacobians.Jacobians` container (names, Φ, grid, dE/dt and occultation rows come from it;
    scenarios default to `Jacobians.scenarios()`), or the arrays one by one (below).

    The scenarios differ only by their row masks (e.g. ``{"radiometric": is_radio,
    "radiometric+occultations": is_radio | is_occ}``), so the Jacobians are computed once.
    Steps: `ParameterSet.select` aligns the parameters to `names`; with the per-event limb model
    (`params.limb_sigma` set) occultation rows get the extra timing noise of
    `limb_timing_sigma`; `batch_covariance` per scenario (vmapped over the masks); then
    `map_covariance` (formal and consider), `rtn_covariance`, `rtn_sigma`, `arc_average`.

    **Arguments:**

    - `H`: (m, n) Jacobian of the stacked observables; `names`: its (n,) column names.
    - `params`: the `ParameterSet` (e.g. `lumio_table3(...)`).
    - `sigma_obs`: (m,) noise sigmas in the rows' units.
    - `scenarios`: scenario name → (m,) row mask.
    - `phi`: (grid, 6, p) state partials $\partial x(t)/\partial p$ on the grid [geocentric
      ICRF], with column names `phi_names` (parameters of `names` absent there get zero).
    - `ts`: (grid,) grid epochs [TDB s]; `ref_states`: (grid, 6) Earth-centred reference states.
    - `dEdt`, `occultation`: (m,) $dE/dt$ [km/s] and occultation-row flags, needed when
      `params.limb_sigma` is set and the scenarios include occultation rows.
    - `method`: ``"qr"`` or ``"normal"`` (see `batch_covariance`).
    - `unknown`: passed to `ParameterSet.select`.

    **Returns:**

    A `CovarianceResult`.
    """
    if isinstance(H, Jacobians):
        jac = H
        extra = (phi, phi_names, ts, ref_states, dEdt, occultation)
        if any(a is not None for a in extra) or not isinstance(names, ParameterSet):
            raise TypeError("covariance_analysis(jac, params, sigma_obs[, scenarios]): with a "
                            "Jacobians container give only the ParameterSet, the row sigmas and "
                            "optionally the scenarios (the rest comes from the container)")
        params, sigma_obs, scenarios = names, params, sigma_obs
        scenarios = jac.scenarios() if scenarios is None else scenarios
        H, names, phi, phi_names = jac.H, jac.names, jac.phi, jac.phi_names
        ts, ref_states, dEdt, occultation = jac.grid_ts, jac.grid_states, jac.dEdt, jac.occultation
    elif any(a is None for a in (sigma_obs, scenarios, phi, phi_names, ts, ref_states)):
        raise TypeError("covariance_analysis(H, names, params, sigma_obs, scenarios, phi, "
                        "phi_names, ts, ref_states): every array is needed (or pass a Jacobians "
                        "container: covariance_analysis(jac, params, sigma_obs))")
    names = list(names)
    ps = params.select(names, unknown=unknown)
    si, ci = ps.solve_idx, ps.consider_idx
    H = jnp.asarray(H, dtype=float)
    sigma_obs = jnp.asarray(sigma_obs, dtype=float)
    if H.shape != (sigma_obs.shape[0], len(names)):
        raise ValueError(
            f"H has shape {H.shape}; expected ({sigma_obs.shape[0]}, {len(names)}) from "
            "sigma_obs and names"
        )
    if not scenarios:
        raise ValueError("give at least one scenario (name → row mask)")
    if ps.limb_sigma is not None and occultation is not None:
        if dEdt is None:
            raise ValueError(
                "the parameter set uses the per-event limb model (limb_sigma set), so dEdt "
                "[km/s] is needed for the occultation rows; or use shape_model='radius'"
            )
        sigma_obs = limb_timing_sigma(sigma_obs, dEdt, ps.limb_sigma, occultation)
    labels = tuple(scenarios)
    masks = jnp.stack([jnp.asarray(scenarios[k]).astype(float) for k in labels])
    if masks.shape[1:] != sigma_obs.shape:
        raise ValueError(f"scenario masks have shape {masks.shape[1:]}; expected {sigma_obs.shape}")
    ts = jnp.asarray(ts, dtype=float)
    ref = jnp.asarray(ref_states, dtype=float)
    if ref.shape != (ts.shape[0], 6):
        raise ValueError(f"ref_states has shape {ref.shape}; expected ({ts.shape[0]}, 6)")
    phi_s = jnp.asarray(columns_for(phi, phi_names, ps.names_of(si)))
    phi_c = np.asarray(columns_for(phi, phi_names, ps.names_of(ci)))
    # Consider parameters without state partials (stars, stations, media, EOP) reach the state
    # through the sensitivity alone: mapping only the others is exact and much cheaper.
    mc = np.flatnonzero(np.any(phi_c != 0, axis=(0, 1)))
    phi_c = jnp.asarray(phi_c[:, :, mc])
    if phi_s.shape[0] != ts.shape[0]:
        raise ValueError(f"phi has {phi_s.shape[0]} epochs; ts has {ts.shape[0]}")
    apriori = jnp.asarray(ps.sigma)
    # The checks `_analysis` leaves out (`compiled.prechecked`), here on the host: rows on in
    # any scenario, the solve-for and consider columns, the grid.
    check_rows(H, sigma_obs, np.any(np.asarray(masks) > 0, axis=0), apriori,
               np.concatenate([np.asarray(si, dtype=int), np.asarray(ci, dtype=int)]))
    _check_grid(np.asarray(ts))
    check_rtn_states(ref)

    out = _analysis(masks, H, sigma_obs, apriori, phi_s, phi_c, ref, ts,
                    tuple(int(i) for i in si), tuple(int(i) for i in ci),
                    tuple(int(i) for i in mc), method)
    return CovarianceResult(labels, ps.names_of(si), ps.names_of(ci), out[0], out[1], out[2],
                            out[3], ts, out[4], out[5], out[6], out[7], out[8])


# -- consider budget ------------------------------------------------------------------------------
#: Consider-parameter groups of the budget, by name prefix (the `estimation.parameters` scheme).
CONSIDER_GROUPS = (
    ("GMs", ("gm.",)),
    ("stars", ("star.",)),
    ("stations", ("station.",)),
    ("troposphere", ("trop_dry.", "trop_wet.")),
    ("ionosphere", ("iono_day.", "iono_night.")),
    ("EOP", ("eop.",)),
    ("Moon shape", ("moon_radius",)),
)


def consider_group(name: str) -> str:
    """The budget group of a consider parameter's name (`CONSIDER_GROUPS`; else ``"other"``)."""
    for group, prefixes in CONSIDER_GROUPS:
        if name.startswith(prefixes):
            return group
    return "other"


class ConsiderBudget(eqx.Module):
    r"""Each consider group's part of the consider σ_RTN (`consider_budget`).

    With independent consider parameters ($P_{cc}$ diagonal) the consider position covariance
    splits exactly into the formal part and one term per group $g$,

    $$P_x(t) = \Phi_s P \Phi_s^T + \sum_g (\Phi_s S_g + \Phi_{c,g})\,P_{cc,g}\,
      (\Phi_s S_g + \Phi_{c,g})^T,$$

    so per RTN axis $\sigma_c^2(t) = \sigma_f^2(t) + \sum_g \sigma_g^2(t)$.

    **Fields** (leading axis: scenario; internal units, km):

    - `scenarios`, `groups`: labels; `ts` (grid,) [TDB s].
    - `formal_var` (k, grid, 3) and `group_var` (k, G, grid, 3): $\sigma_f^2$, $\sigma_g^2$ for
      R, T, N [km²]; `consider_sigma` (k, grid, 3): $\sigma_c$.
    - `share` (k, G + 1, 3): the arc-averaged consider σ divided among the formal part (first
      row) and the groups, $\overline{\sigma_c\,\sigma_g^2/\sigma_c^2}$: the rows add up to
      the arc average of $\sigma_c$ exactly.
    - `rss` (k, G + 1, 3): the arc average of $\sigma_g(t)$ itself (formal first): what each
      group alone adds in quadrature.
    """

    scenarios: tuple[str, ...] = eqx.field(static=True)
    groups: tuple[str, ...] = eqx.field(static=True)
    ts: Float[Array, " grid"]
    formal_var: Float[Array, "k grid 3"]
    group_var: Float[Array, "k G grid 3"]
    consider_sigma: Float[Array, "k grid 3"]
    share: Float[Array, "k G1 3"]
    rss: Float[Array, "k G1 3"]

    def rows(self, scale: float = 1e3) -> list[dict]:
        """The arc-averaged budget as table rows: ``scenario, group, R, T, N`` (the share, times
        `scale`, default metres) and ``R_rss, T_rss, N_rss``; groups ``formal``, each consider
        group, and ``total`` (the arc-averaged consider σ)."""
        out = []
        share, rss = np.asarray(self.share) * scale, np.asarray(self.rss) * scale
        total = np.asarray(arc_average(self.consider_sigma, self.ts)) * scale
        for k, sc in enumerate(self.scenarios):
            for g, name in enumerate(("formal",) + self.groups):
                out.append({"scenario": sc, "group": name,
                            **{f"{a}": float(share[k, g, i]) for i, a in enumerate("RTN")},
                            **{f"{a}_rss": float(rss[k, g, i]) for i, a in enumerate("RTN")}})
            out.append({"scenario": sc, "group": "total",
                        **{f"{a}": float(total[k, i]) for i, a in enumerate("RTN")},
                        **{f"{a}_rss": float(total[k, i]) for i, a in enumerate("RTN")}})
        return out


@stage("estimation.consider_budget")
@prechecked
def _budget(P, S, phi_s, phi_c, G, ref, ts):
    # The whole budget in one program (its shapes change from arc to arc: one compilation per
    # arc, not one per operation). Traced without checks (`compiled.prechecked`): the grid
    # and the RTN frames are checked on the host by `consider_budget`.
    M = jax.vmap(rtn_matrix)(ref[:, :3], ref[:, 3:])
    phi_s = M @ phi_s[:, :3]  # (grid, 3, ns)
    phi_c = M @ phi_c[:, :3]  # (grid, 3, nc)

    # Per scenario: formal position variances and each group's (grid, 3) variances.
    def one(P, S):
        formal = jnp.einsum("gin,nm,gim->gi", phi_s, P, phi_s)
        A = jnp.einsum("gin,nk->gik", phi_s, S) + phi_c  # (grid, 3, nc)
        return formal, jnp.einsum("gik,hk->hgi", A * A, G)  # (G, grid, 3)

    formal, var = jax.vmap(one)(P, S)
    total = formal + var.sum(axis=1)
    sig = jnp.sqrt(jnp.maximum(total, 0.0))
    safe = jnp.where(total > 0, total, 1.0)
    parts = jnp.concatenate([formal[:, None], var], axis=1)  # (k, G+1, grid, 3)
    share = arc_average(jnp.where(total[:, None] > 0, sig[:, None] * parts / safe[:, None], 0.0),
                        ts)
    rss = arc_average(jnp.sqrt(jnp.maximum(parts, 0.0)), ts)
    return formal, var, sig, share, rss


def consider_budget(
    result: CovarianceResult,
    params: ParameterSet,
    phi: Float[Array, "grid 6 p"],
    phi_names: Sequence[str],
    ref_states: Float[ArrayLike, "grid 6"],
) -> ConsiderBudget:
    r"""Split the consider σ_RTN of a `covariance_analysis` result by consider-parameter group.

    **Arguments:**

    - `result`: the `CovarianceResult` (its solve-for `covariance` and `sensitivity`).
    - `params`: the `ParameterSet` it was computed with (for the consider sigmas).
    - `phi`, `phi_names`, `ref_states`: as given to `covariance_analysis`.

    **Returns:**

    A `ConsiderBudget`; groups are `CONSIDER_GROUPS` present among the consider parameters (in
    that order), then ``"other"`` if any name fits none. Its formal and group variances add up
    to the consider variance of `result` (to round-off; tested).
    """
    pos = {n: j for j, n in enumerate(params.names)}
    missing = [n for n in result.consider_names if n not in pos]
    if missing:
        raise ValueError(f"consider parameters {missing[:3]} are not in `params`; pass the "
                         "ParameterSet the result was computed with")
    s2 = np.asarray(params.sigma, dtype=float)[[pos[n] for n in result.consider_names]] ** 2
    labels = [consider_group(n) for n in result.consider_names]
    order = [g for g, _ in CONSIDER_GROUPS] + ["other"]
    groups = tuple(g for g in order if g in labels)
    G = np.zeros((len(groups), len(labels)))
    for j, g in enumerate(labels):
        G[groups.index(g), j] = s2[j]
    ref = np.asarray(ref_states, dtype=float)
    ts = np.asarray(result.ts, dtype=float)
    if ref.shape != (ts.size, 6):
        raise ValueError(f"ref_states has shape {ref.shape}; expected ({ts.size}, 6) for the "
                         "result's grid")
    # The checks `_budget` leaves out, on the host.
    _check_grid(ts)
    check_rtn_states(ref)
    formal, var, sig, share, rss = _budget(
        result.covariance, result.sensitivity,
        jnp.asarray(columns_for(phi, phi_names, result.names)),
        jnp.asarray(columns_for(phi, phi_names, result.consider_names)), jnp.asarray(G),
        jnp.asarray(ref), jnp.asarray(ts))
    return ConsiderBudget(result.scenarios, groups, result.ts, formal, var, sig, share, rss)
