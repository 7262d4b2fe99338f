r"""One arc's consider σ as a pure, differentiable function of its noise settings, and sweeps.

`ArcSensitivity` is built once from an arc's `Jacobians` (nothing is re-propagated), its
`ParameterSet` and the row noise sigmas; calling it with an occultation timing noise and a
Moon-shape sigma returns the arc-averaged consider σ_R, σ_T, σ_N. So `jax.vmap` over the call is
a sensitivity sweep (`sweep_arc`) and `jax.grad` through it is a trade-study gradient.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Float

from .. import checks
from ..compiled import prechecked, stage
from ..frames import check_rtn_states, rtn_matrix
from ..parallel import sharded_map
from .batch import batch_covariance, limb_timing_sigma
from .jacobians import WITH_OCCULTATIONS, Jacobians
from .linalg import assemble_covariance, inv_spd_cholesky, solve_upper_transposed
from .mapping import arc_average, columns_for
from .parameters import ParameterSet

__all__ = ["ArcSensitivity", "sweep_arc", "METHODS"]


#: Blocks of epochs that the whitened path maps with their own trailing columns.
_MAP_BLOCKS = 8

#: `ArcSensitivity`'s paths to the consider covariance (the first is the default).
METHODS = ("whitened", "sqrt", "gram", "qr")


class ArcSensitivity(eqx.Module):
    r"""One arc's consider σ as a pure, differentiable function of its noise settings.

    Built from stored `Jacobians` (nothing is re-propagated); calling it forms the consider
    covariance of the solve-for parameters, maps it on the grid and averages the RTN position
    sigmas over the arc:

    $$ \bar\sigma = \frac{1}{t_1 - t_0}\int \sigma_{R,T,N}(t)\,dt, \qquad
       \sigma_i^2(t) = \phi_i P_c \phi_i^T + \sum_{k\in\text{GM}} s_k^2
       \big(2(\phi_i S)_k\,\phi_{c,ik} + \phi_{c,ik}^2\big), $$

    with $\phi_i = (M(t)\,\Phi_s(t))_i$ the RTN-rotated position rows of the state partials
    ($M$ = `frames.rtn_matrix` of the reference state), $P_c = P + S P_{cc} S^T$, and only the
    consider parameters that move the trajectory (the GMs) carrying state partials
    $\phi_c$. The rotated rows are formed once, in the constructor; a call evaluates only
    the position variances (no 6 × 6 covariance per epoch).

    **Three paths to $P_c$, $S$** (`batch` module maths; columns scaled by their a priori
    sigmas, $\tilde H = W^{1/2} H D$, so the scaled a priori information is $I$). Only the
    occultation rows' sigmas depend on the call (timing noise, and the limb model's
    $\sigma_{shape}/|\dot E|$; the one-radius model changes the radius column's a priori
    sigma instead, applied as a rescaling of that column), so the radiometric rows are
    reduced once, in the constructor, and a call adds the occultation rows $\tilde H_o$ with
    weights $w_i = m_i/\sigma_i^2$:

    - ``method="whitened"`` (default): the constructor factors the radiometric rows with a
      prior row for every solve-for parameter, $[\tilde H_r; I\;0] \to [R_w\;Z_w]$, and
      carries the occultation rows and the mapping rows into the basis $\tilde x = R_w x$ in
      which that information is the identity: $\bar A_o = \tilde H_{o,s} R_w^{-1}$,
      $\Psi(t) = \phi_s(t) D_s R_w^{-1}$. A call forms $N = I + \bar A_o^T W_o \bar A_o$
      (plus $(1/f^2 - 1)\,r r^T$, $r = R_w^{-T} e_k$, when the one-radius model's sigma is $f$
      times the stored one), $G = Z_w + \bar A_o^T W_o \tilde H_{o,c}$, one Cholesky
      factor of $N$, $K = N^{-1}G$ and $M = N^{-1} + K K^T$; the position variances are
      $\mathrm{diag}(\Psi M \Psi^T)$ plus the mapped consider terms with $\phi S d_c = -\Psi K$.
      Nothing of size $n_s + m_o$ is factored per call, and $N$ is only as ill-conditioned as
      the occultations' information relative to the radiometric one. The solve-for columns
      are ordered latest stochastic batch first, so that $\Psi(t)$ is exactly zero in the
      columns of the batches after $t$ ($R_w^{-1}$ is upper triangular); the map of each of
      8 blocks of epochs uses only its trailing columns (on a 15-day cycle ~40 % of the
      products). Agrees with the QR path to ~1e-12 on the test arc, 3e-10 on cycle 14.
    - ``method="sqrt"`` (square-root information update): the constructor keeps the
      first $n_s$ rows $[R_r\;Z_r]$ of the QR factor of $\begin{bmatrix}\tilde H_r\\
      I_s\;0\end{bmatrix}$; a call takes the QR of the small stack
      $\begin{bmatrix}R_r & Z_r\\ W_o^{1/2}\tilde H_{o,s} & W_o^{1/2}\tilde H_{o,c}\end{bmatrix}$
      ($n_s + m_o$ rows), whose first $n_s$ rows $[R\;Z]$ are those of the QR of all rows
      (the remaining rows of the radiometric factor are zero in the solve-for columns, so no
      Householder reflection of the solve-for columns touches them): $\tilde P = R^{-1}R^{-T}$,
      $\tilde S = -R^{-1}Z$. As accurate as the full QR (condition number $\mathrm{cond}(R) =
      \sqrt{\mathrm{cond}(\tilde N)}$), at $O((n_s + m_o) n_s n)$ per call.
    - ``method="gram"`` (normal equations): the constructor keeps the radiometric information
      $\tilde\Lambda_r = \tilde H_r^T\tilde H_r$ (solve × solve and solve × consider blocks); a
      call forms $\tilde N = \tilde\Lambda_r + \tilde H_o^T\mathrm{diag}(w)\tilde H_o + I$ and
      one Cholesky (`linalg.inv_spd_cholesky`): $\tilde P = \tilde N_{ss}^{-1}$,
      $\tilde S = -\tilde P\tilde N_{sc}$, at $O(m_o n_s n + n_s^2 n_c + n_s^3)$. It squares
      the condition number: its rounding error is set by the condition number of $\tilde N$
      after diagonal equilibration (Cholesky is invariant to diagonal scaling), ~3e5 on the
      test arc (agreement with QR ~1e-10) but ~4e10 on science cycle 14 (20×20 fields, 168
      occultations; agreement ~3e-7), so it is not the default.
    - ``method="qr"``: `batch_covariance` (QR of the whole whitened $\tilde H$, all $m$ rows,
      $O(m n^2)$) per call. Used whatever `method` says when a `row_weight` is given (every
      row's sigma then changes: gradient studies of pass lengths and exclusion angles).

    The occultation timing noise, the Moon-shape sigma and a per-row weight $w_i \in (0, 1]$
    (the row's sigma becomes $\sigma_i/\sqrt{w_i}$, a smooth way to switch rows on and off for
    gradient studies) are arguments, so `jax.vmap` gives sweeps and `jax.grad` gives trade-study
    gradients. The stored arrays are fields (pytree leaves), so under `jax.jit` they are
    arguments, not constants folded into the program.

    **Arguments (constructor):**

    - `jac`: the arc's `Jacobians` (e.g. a `study.ArcJacobians`).
    - `parameters`: its `ParameterSet` (roles and a priori sigmas; e.g. `lumio_table3`, or
      `study.arc_parameters`); parameters absent from `jac.names` are ignored.
    - `sigma_obs`: (m,) noise sigmas of the rows [km, km/s, s] (`Jacobians.row_sigmas`); the
      occultation rows' entries are replaced by the call's timing noise.
    - `scenario`: ``"radiometric"`` or ``"radiometric+occultations"`` (default).
    - `method`: ``"whitened"`` (default), ``"sqrt"``, ``"gram"`` or ``"qr"`` (above).
    - `grid_stride`: use every k-th epoch of the mapping grid (the last epoch always kept) and
      average on that sub-grid (trapezoidal rule); 1 (default) is exact, 6 on the 10-min grid
      is hourly, for cheaper sweeps.

    **Call:** ``(occultation_sigma_s, shape_sigma_km, row_weight=None)`` → (3,) arc-averaged
    consider σ_R, σ_T, σ_N [km]. Uses the per-event limb model for the shape sigma when the
    arc's parameter set does (``shape_model="limb"``), else the a priori sigma of the one radius
    per arc.
    """

    # -- QR path (and row weights) -------------------------------------------------------------
    H: Array
    sigma_obs: Array
    dEdt: Array
    mask: Array
    occultation: Array
    apriori: Array
    # -- sqrt / gram paths: the radiometric rows reduced once, and the occultation rows ------
    info_ss: Array  # (ns, ns) D_s H_rᵀ W_r H_r D_s ("gram")
    info_sc: Array  # (ns, nc) D_s H_rᵀ W_r H_r D_c ("gram")
    root_s: Array  # (ns, ns) R_r: triangular factor of [W_r^½ H_r D; prior rows] ("sqrt")
    root_c: Array  # (ns, nc) Z_r: its consider columns ("sqrt")
    occ_s: Array  # (mo, ns) occultation rows times D_s (unwhitened)
    occ_c: Array  # (mo, nc) occultation rows times D_c
    occ_mask: Array  # (mo,) 1 for a real row of this scenario
    occ_rate: Array  # (mo,) |dE/dt| [km/s] (1 on masked rows)
    d_s: Array  # (ns,) a priori sigmas of the solve-for columns
    d_c: Array  # (nc,) a priori sigmas of the consider columns
    # -- whitened path: everything in the basis that makes the radiometric information I -----
    wh_occ: Array  # (mo, ns) Ã_o = (occultation rows × D_s) R_w⁻¹
    wh_root_c: Array  # (ns, nc) Z_w: consider columns of the factor with every prior row
    wh_radius: Array  # (ns,) R_w⁻ᵀ e_k of a solve-for radius (one-radius model), else zeros
    wh_phi: Array  # (grid, 3, ns) Ψ = φ_s D_s R_w⁻¹
    wh_blocks: tuple = eqx.field(static=True)  # (first epoch, end epoch, first non-zero column)
    # -- mapping --------------------------------------------------------------------------------
    phi_s: Array  # (grid, 3, ns) RTN position rows of Φ_s
    phi_c: Array  # (grid, 3, nmc) RTN position rows of Φ of the mapped consider columns
    ts: Array
    solve_idx: tuple = eqx.field(static=True)
    consider_idx: tuple = eqx.field(static=True)
    mapped_consider: tuple = eqx.field(static=True)
    radius_col: int | None = eqx.field(static=True)
    radius_pos: int | None = eqx.field(static=True)
    limb: bool = eqx.field(static=True)
    method: str = eqx.field(static=True)
    grid_stride: int = eqx.field(static=True)

    def __init__(self, jac: Jacobians, parameters: ParameterSet, sigma_obs,
                 scenario: str = WITH_OCCULTATIONS, *, method: str = "whitened",
                 grid_stride: int = 1):
        j = jac
        scen = j.scenarios()
        sigma_obs = np.asarray(sigma_obs, dtype=float)
        if sigma_obs.shape != np.shape(j.kind):
            raise ValueError(f"sigma_obs has shape {sigma_obs.shape}; expected "
                             f"{np.shape(j.kind)} (one noise sigma per row of the Jacobians)")
        if scenario not in scen:
            raise ValueError(f"scenario {scenario!r}: use one of {sorted(scen)}")
        if method not in METHODS:
            raise ValueError(f"method={method!r}: use 'whitened' (occultation rows in the basis "
                             "where the stored radiometric information is the identity, "
                             "default), 'sqrt' (square-root information update of the stored "
                             "radiometric factor), 'gram' (normal equations on the stored "
                             "radiometric information) or 'qr' (batch_covariance)")
        if (isinstance(grid_stride, bool) or not isinstance(grid_stride, (int, np.integer))
                or grid_stride < 1):
            raise ValueError(f"grid_stride must be a positive integer (map every k-th grid "
                             f"epoch; 1 = the whole grid), got {grid_stride!r}")
        ps = parameters.select(j.names, unknown="ignore")
        si, ci = ps.solve_idx, ps.consider_idx
        # Consider parameters that no row and no state partial sees (a station with no pass of
        # this arc, its media) change no covariance but make the QR factor singular, whose
        # derivative rule then gives NaN gradients: leave them out (exact).
        rows = np.asarray(scen[scenario], dtype=bool)
        H = np.asarray(j.H, dtype=float)
        bad = np.flatnonzero(np.any(~np.isfinite(H[rows]), axis=1))
        if bad.size:
            raise ValueError(f"H has NaN or infinite entries in {bad.size} unmasked rows (first: "
                             f"row {int(np.flatnonzero(rows)[bad[0]])}); a partial failed there: "
                             "check the observable at that epoch, or mask the row out")
        seen = np.any(H[rows] != 0, axis=0)
        phi_all = np.asarray(columns_for(jnp.asarray(j.phi), j.phi_names, ps.names_of(ci)))
        seen_c = seen[np.asarray(ci, dtype=int)] | np.any(phi_all != 0, axis=(0, 1))
        si = np.asarray(si, dtype=int)
        ci = np.asarray(ci, dtype=int)[seen_c]
        phi_c = phi_all[:, :, seen_c]
        phi_s = np.asarray(columns_for(jnp.asarray(j.phi), j.phi_names, ps.names_of(si)))
        self.H = jnp.asarray(H)
        self.sigma_obs = jnp.asarray(sigma_obs)
        self.dEdt = jnp.asarray(j.dEdt)
        self.mask = jnp.asarray(rows, dtype=float)
        occ = np.asarray(j.occultation)
        self.occultation = jnp.asarray(occ)
        apriori = np.asarray(ps.sigma, dtype=float)
        self.apriori = jnp.asarray(apriori)
        self.solve_idx = tuple(int(i) for i in si)
        self.consider_idx = tuple(int(i) for i in ci)
        self.radius_col = ps.names.index("moon_radius") if "moon_radius" in ps.names else None
        self.limb = ps.limb_sigma is not None
        self.method, self.grid_stride = method, int(grid_stride)

        # -- Gram path: the rows whose sigma no call changes, reduced to their information ----
        cols = np.concatenate([si, ci])
        d = apriori[cols]  # positive and finite: `ParameterSet` checks its active sigmas
        radio = rows & ~occ
        sig_r = sigma_obs[radio]
        if np.any(~(np.isfinite(sig_r) & (sig_r > 0))):
            raise ValueError("noise sigma must be positive and finite for every unmasked "
                             "radiometric row; give the standard deviation in the row's units")
        ns = si.size
        A = H[np.ix_(radio, cols)] * (d / sig_r[:, None])  # whitened, column-scaled rows
        # Only the solve-for rows of the information are ever needed (Ñ_ss and Ñ_sc).
        info = A[:, :ns].T @ A
        self.info_ss = jnp.asarray(0.5 * (info[:, :ns] + info[:, :ns].T))
        self.info_sc = jnp.asarray(info[:, ns:])
        m_o = occ & rows
        # Padded event rows copy a real one, but zero them anyway: they weigh nothing.
        Ho = np.where(m_o[occ][:, None], H[np.ix_(occ, cols)] * d, 0.0)
        self.occ_s, self.occ_c = jnp.asarray(Ho[:, :ns]), jnp.asarray(Ho[:, ns:])
        self.occ_mask = jnp.asarray(m_o[occ], dtype=float)
        rate = np.where(m_o[occ], np.abs(np.asarray(j.dEdt, dtype=float)[occ]), 1.0)
        if self.limb and np.any(~(rate > 0)):
            raise ValueError("dE/dt is zero or not finite at an occultation row (a grazing "
                             "event); mask it out")
        self.occ_rate = jnp.asarray(rate)
        self.d_s, self.d_c = jnp.asarray(d[:ns]), jnp.asarray(d[ns:])
        # Position of the radius column among (solve, consider): its a priori sigma is the
        # call's shape sigma in the one-radius model.
        where = np.flatnonzero(cols == self.radius_col) if self.radius_col is not None else []
        self.radius_pos = int(where[0]) if len(where) and not self.limb else None
        # Square-root form of the same information: the first ns rows of the QR factor of
        # [Ã_r; prior rows], so that a call only stacks the occultation rows under it. A
        # solve-for radius's prior row is left out here: a call adds it with its own sigma.
        prior = np.eye(ns, cols.size)
        if self.radius_pos is not None and self.radius_pos < ns:
            prior = np.delete(prior, self.radius_pos, axis=0)
        root = np.linalg.qr(np.concatenate([A, prior]), mode="r")[:ns]
        if root.shape[0] < ns:  # fewer rows than columns: pad the factor with zero rows
            root = np.concatenate([root, np.zeros((ns - root.shape[0], cols.size))])
        self.root_s, self.root_c = jnp.asarray(root[:, :ns]), jnp.asarray(root[:, ns:])

        # -- mapping: RTN position rows of Φ on the (sub-)grid, formed once -------------------
        n_grid = phi_s.shape[0]
        g = np.arange(0, n_grid, self.grid_stride)
        if g[-1] != n_grid - 1:
            g = np.append(g, n_grid - 1)  # keep the arc's end point
        ref = np.asarray(j.grid_states, dtype=float)[g]
        check_rtn_states(ref)  # the check `_rtn_frames` leaves out
        M = np.asarray(_rtn_frames(jnp.asarray(ref)))
        # Only consider parameters the dynamics sees (the GMs) have state partials; the others
        # (stars, stations, media, EOP) reach the state through the sensitivity alone, so their
        # zero columns are dropped from the mapping (exact, and most of its cost).
        self.mapped_consider = tuple(
            int(k) for k in np.flatnonzero(np.any(phi_c != 0, axis=(0, 1)))
        )
        self.phi_s = jnp.asarray(M @ phi_s[g, :3])
        self.phi_c = jnp.asarray(M @ phi_c[g, :3][:, :, list(self.mapped_consider)])
        self.ts = jnp.asarray(np.asarray(j.grid_ts, dtype=float)[g])

        # -- whitened path: the basis x̃ = R_w x in which the radiometric + a priori information
        # is the identity. [R_w Z_w] is the factor of [Ã_r; every prior row] (a solve-for
        # radius at its stored sigma: a call changes that prior by a rank-one term). The
        # solve-for columns are ordered by the epoch from which they move the state, latest
        # first (never: first); R_w⁻¹ being upper triangular, Ψ(t) = φ_s(t) D_s R_w⁻¹ is then
        # exactly zero in the leading columns of the stochastic batches that start after t,
        # and each block of epochs is mapped with its trailing columns only.
        rows_s = np.asarray(self.phi_s) * d[:ns]  # (grid, 3, ns)
        moves = np.any(rows_s != 0, axis=1)
        first = np.where(moves.any(axis=0), np.argmax(moves, axis=0), moves.shape[0])
        perm = np.argsort(-first, kind="stable")
        Ap = np.concatenate([A[:, :ns][:, perm], A[:, ns:]], axis=1)
        root_w = np.linalg.qr(np.concatenate([Ap, np.eye(ns, cols.size)]), mode="r")[:ns]
        R_w = root_w[:, :ns]
        if not np.all(np.abs(np.diagonal(R_w)) > 0):
            raise ValueError("the radiometric + a priori information of the solve-for "
                             "parameters is singular; check the a priori sigmas")
        self.wh_root_c = jnp.asarray(root_w[:, ns:])
        # Ã_o = H_o R_w⁻¹ by one triangular solve (R_wᵀ Ã_oᵀ = H_oᵀ); the same for Ψ.
        self.wh_occ = jnp.asarray(solve_upper_transposed(R_w, Ho[:, :ns][:, perm].T).T)
        e_k = np.zeros(ns)
        if self.radius_pos is not None and self.radius_pos < ns:
            e_k[int(np.flatnonzero(perm == self.radius_pos)[0])] = 1.0
            e_k = solve_upper_transposed(R_w, e_k)
        self.wh_radius = jnp.asarray(e_k)
        n_map = rows_s.shape[0]
        psi = solve_upper_transposed(R_w, rows_s.reshape(-1, ns)[:, perm].T).T.reshape(n_map, 3, ns)
        self.wh_phi = jnp.asarray(psi)
        moved = np.any(psi != 0, axis=1)
        lead = np.where(moved.any(axis=1), np.argmax(moved, axis=1), ns)  # zero columns
        blocks = []
        for e in np.array_split(np.arange(n_map), min(_MAP_BLOCKS, n_map)):
            c0 = int(lead[e].min())
            if blocks and blocks[-1][2] == c0:
                blocks[-1] = (blocks[-1][0], int(e[-1]) + 1, c0)
            else:
                blocks.append((int(e[0]), int(e[-1]) + 1, c0))
        self.wh_blocks = tuple(blocks)

    def __call__(self, occultation_sigma_s, shape_sigma_km, row_weight=None):
        if row_weight is None and self.method == "whitened":
            return self._whitened(occultation_sigma_s, shape_sigma_km)
        if row_weight is None and self.method == "sqrt":
            Pc, S, dc = self._sqrt(occultation_sigma_s, shape_sigma_km)
        elif row_weight is None and self.method == "gram":
            Pc, S, dc = self._gram(occultation_sigma_s, shape_sigma_km)
        else:
            Pc, S, dc = self._qr(occultation_sigma_s, shape_sigma_km, row_weight)
        return self._average(Pc, S, dc)

    def _qr(self, occultation_sigma_s, shape_sigma_km, row_weight):
        sigma = jnp.where(self.occultation, occultation_sigma_s, self.sigma_obs)
        apriori = self.apriori
        if self.limb:
            sigma = limb_timing_sigma(sigma, self.dEdt, shape_sigma_km, self.occultation)
        elif self.radius_col is not None:
            apriori = apriori.at[self.radius_col].set(shape_sigma_km)
        if row_weight is not None:
            # Tiny floor: a weight that underflows to 0 leaves a finite (huge) sigma, no NaN.
            sigma = sigma / jnp.sqrt(jnp.maximum(row_weight, 1e-300))
        cov = batch_covariance(self.H, sigma, self.mask, np.asarray(self.solve_idx, dtype=int),
                               np.asarray(self.consider_idx, dtype=int), apriori,
                               condition=False)
        return cov.consider_covariance, cov.sensitivity, cov.consider_sigma

    def _weights(self, occultation_sigma_s, shape_sigma_km):
        """√w of the occultation rows and the column factors f (radius model; else None)."""
        sig_t = jnp.asarray(occultation_sigma_s, dtype=float)
        sig_t = checks.error_if(
            sig_t, jnp.any(self.occ_mask > 0) & ~(jnp.isfinite(sig_t) & (sig_t > 0)),
            "occultation timing sigma must be positive and finite [s]")
        sigma = jnp.broadcast_to(sig_t, self.occ_mask.shape)
        d_s, d_c = self.d_s, self.d_c
        f = None
        if self.limb:
            sigma = limb_timing_sigma(sigma, self.occ_rate, shape_sigma_km, self.occ_mask > 0)
        elif self.radius_pos is not None:
            s = jnp.asarray(shape_sigma_km, dtype=float)
            s = checks.error_if(s, ~(jnp.isfinite(s) & (s > 0)),
                             "Moon-shape (radius) sigma must be positive and finite [km]")
            f = jnp.ones(d_s.size + d_c.size).at[self.radius_pos].set(
                s / jnp.concatenate([d_s, d_c])[self.radius_pos])
        # √w directly (not √(1/σ²)): its derivative stays finite on the zero-weight rows.
        on = self.occ_mask > 0
        return jnp.where(on, 1.0 / jnp.where(on, sigma, 1.0), 0.0), f

    def _scaled(self, occultation_sigma_s, shape_sigma_km):
        """Ñ_ss (with the identity), Ñ_sc and the a priori sigmas (d_s, d_c) of one call."""
        rw, f = self._weights(occultation_sigma_s, shape_sigma_km)
        d_s, d_c = self.d_s, self.d_c
        Ws = self.occ_s * (rw**2)[:, None]
        Nss = self.info_ss + Ws.T @ self.occ_s
        Nsc = self.info_sc + Ws.T @ self.occ_c
        if f is not None:
            # The radius column's a priori sigma: rescale its row and column of the information.
            fs, fc = f[: d_s.size], f[d_s.size:]
            Nss = Nss * fs[:, None] * fs[None, :]
            Nsc = Nsc * fs[:, None] * fc[None, :]
            d_s, d_c = d_s * fs, d_c * fc
        return Nss + jnp.eye(d_s.size), Nsc, d_s, d_c

    def _sqrt(self, occultation_sigma_s, shape_sigma_km):
        # Square-root information update: the QR factor of [R_r Z_r; W_o^½ Ã_o (; radius prior)]
        # has the same first ns rows as the QR of all rows (the other rows of the factor of
        # the radiometric rows are zero in the solve-for columns, so no reflection touches them).
        rw, f = self._weights(occultation_sigma_s, shape_sigma_km)
        d_s, d_c = self.d_s, self.d_c
        ns = d_s.size
        Xs = jnp.concatenate([self.root_s, self.occ_s * rw[:, None]])
        Xc = jnp.concatenate([self.root_c, self.occ_c * rw[:, None]])
        if f is not None:
            fs, fc = f[:ns], f[ns:]
            Xs, Xc = Xs * fs[None, :], Xc * fc[None, :]
            d_s, d_c = d_s * fs, d_c * fc
            if self.radius_pos < ns:
                # The radius prior row, in the call's scaling (the a priori is its own sigma).
                Xs = jnp.concatenate([Xs, jnp.eye(1, ns, self.radius_pos)])
                Xc = jnp.concatenate([Xc, jnp.zeros((1, d_c.size))])
        Q, R = jnp.linalg.qr(Xs)
        Rinv = jsl.solve_triangular(R, jnp.eye(ns), lower=False)
        Pt = Rinv @ Rinv.T
        _, Pc, S = assemble_covariance(Pt, -Rinv @ (Q.T @ Xc), d_s, d_c)
        return Pc, S, d_c

    def _whitened(self, occultation_sigma_s, shape_sigma_km):
        # In the basis x̃ = R_w x (x column-scaled) the radiometric + a priori information is I,
        # so the information of one call is N = I + Ã_oᵀ W Ã_o (+ the radius prior's change),
        # the consider cross term G = Z_w + Ã_oᵀ W B_o, and the consider covariance of x̃ is
        # M = N⁻¹ + (N⁻¹G)(N⁻¹G)ᵀ; its map is diag(Ψ M Ψᵀ) with the stored Ψ = φ_s D_s R_w⁻¹.
        rw, f = self._weights(occultation_sigma_s, shape_sigma_km)
        ns, d_c = self.d_s.size, self.d_c
        Aw = self.wh_occ * rw[:, None]
        N = jnp.eye(ns) + Aw.T @ Aw
        G = self.wh_root_c + Aw.T @ (self.occ_c * rw[:, None])
        if f is not None:
            fk = f[self.radius_pos]
            if self.radius_pos < ns:
                # Prior information of the scaled radius: 1 stored, 1/f² asked.
                N = N + (1.0 / fk**2 - 1.0) * jnp.outer(self.wh_radius, self.wh_radius)
            else:
                # A consider radius: its column scales with its sigma.
                G = G * f[ns:][None, :]
                d_c = d_c * f[ns:]
        C = jnp.linalg.cholesky(N)
        Ci = jsl.solve_triangular(C, jnp.eye(ns), lower=True)
        Ninv = Ci.T @ Ci
        K = Ninv @ G
        Mx = Ninv + K @ K.T
        g = self.wh_phi.shape[0]
        parts = []
        for e0, e1, c0 in self.wh_blocks:  # the exactly-zero leading columns left out
            psi = self.wh_phi[e0:e1, :, c0:].reshape(-1, ns - c0)
            parts.append(jnp.sum((psi @ Mx[c0:, c0:]) * psi, axis=-1))
        var = jnp.concatenate(parts).reshape(g, 3)
        mc = np.asarray(self.mapped_consider, dtype=int)
        if mc.size:
            # φ S d_c = −Ψ K on the mapped consider columns (S unscaled, d_c their sigmas).
            CS = -jnp.einsum("gin,nk->gik", self.wh_phi, K[:, mc])
            var = var + jnp.einsum("gik,k->gi", 2.0 * CS * self.phi_c,
                                   d_c[mc]) + jnp.einsum("gik,k->gi", self.phi_c**2, d_c[mc]**2)
        return arc_average(jnp.sqrt(jnp.maximum(var, 0.0)), self.ts)

    def _gram(self, occultation_sigma_s, shape_sigma_km):
        Nss, Nsc, d_s, d_c = self._scaled(occultation_sigma_s, shape_sigma_km)
        Pt = inv_spd_cholesky(Nss)
        Pt = 0.5 * (Pt + Pt.T)
        _, Pc, S = assemble_covariance(Pt, -Pt @ Nsc, d_s, d_c)
        return Pc, S, d_c

    def scaled_information(self, occultation_sigma_s, shape_sigma_km) -> Float[Array, "ns ns"]:
        r"""The column-scaled information matrix $\tilde N_{ss}$ of one setting.

        $\tilde N_{ss} = D_s H_s^T W H_s D_s + I$ (as the ``"gram"`` path forms it), whose
        Cholesky factor is $R^T$ of the ``"sqrt"`` path (the ``"whitened"`` path factors
        $R_w^{-T}\tilde N_{ss}R_w^{-1}$);
        e.g. ``jnp.linalg.cond(model.scaled_information(1.0, 0.1))`` for its condition
        number. Arguments as the call (no row weights); dimensionless.
        """
        return self._scaled(occultation_sigma_s, shape_sigma_km)[0]

    def _average(self, Pc, S, dc):
        # Position variances only: diag(φ P_c φᵀ) as one product, plus the mapped consider
        # columns' cross and own terms.
        mc = np.asarray(self.mapped_consider, dtype=int)
        g, _, ns = self.phi_s.shape
        phi = self.phi_s.reshape(-1, ns)
        var = jnp.sum((phi @ Pc) * phi, axis=-1).reshape(g, 3)
        if mc.size:
            s2 = dc[mc] ** 2
            C = jnp.einsum("gin,nk->gik", self.phi_s, S[:, mc])
            var = var + jnp.einsum("gik,k->gi", (2.0 * C + self.phi_c) * self.phi_c, s2)
        return arc_average(jnp.sqrt(jnp.maximum(var, 0.0)), self.ts)


@jax.jit
@prechecked
def _rtn_frames(states):
    # `frames.rtn_matrix` of every (grid, 6) state in one program (one per grid size, not one
    # per operation); the states are checked on the host (`frames.check_rtn_states`).
    return jax.vmap(rtn_matrix)(states[:, :3], states[:, 3:])


@stage("estimation.sweep")
@prechecked
def _sweep(model, sig_t, sig_s):
    # Traced without its checks of the sigmas (`compiled.prechecked`): `sweep_arc` checks the
    # configurations on the host, and the model's rates when it was built.
    # One chunk of configurations: the model's arrays are arguments (shared by the chunk). On
    # XLA:CPU the configurations run one after another inside the compiled program (lax.map):
    # vmapped, the batched LAPACK calls (QR, triangular solves) of cycle-sized problems were
    # pathologically slow on the 2-core host (a batch of 8 did not finish in 4 min; one
    # configuration takes ~10 ms). Accelerators vmap them.
    if jax.default_backend() == "cpu":
        return jax.lax.map(lambda x: model(*x), (sig_t, sig_s))
    return jax.vmap(model, in_axes=(0, 0))(sig_t, sig_s)


#: Bytes of intermediates one `sweep_arc` chunk may hold (sets its default chunk size).
_SWEEP_CHUNK_BYTES = 1 << 28


def _chunk_size(model: ArcSensitivity) -> int:
    # The largest per-configuration intermediates: φ P_c on the grid and the information (Gram
    # path), or the whitened H and its QR (QR path); a chunk of configurations holds them all.
    g, _, ns = model.phi_s.shape
    n = ns + model.d_c.size
    per = 3 * g * ns + 4 * ns * n + model.occ_s.shape[0] * n
    if model.method == "qr":
        per += 3 * (model.H.shape[0] + ns) * n
    return int(max(1, min(1024, _SWEEP_CHUNK_BYTES // (8 * per))))


def sweep_arc(j: Jacobians | ArcSensitivity, occultation_sigma_s, shape_sigma_km, *,
              parameters: ParameterSet | None = None, sigma_obs=None, shard=True,
              method: str | None = None, grid_stride: int | None = None,
              batch_size: int | None = None) -> np.ndarray:
    """Arc-averaged consider σ_R/T/N [km] of the +occultations scenario over a sweep.

    Both sigma arguments are 1-D arrays of equal length (one configuration each; broadcast a
    scalar with `numpy.full`); the sweep is a `jax.vmap` of `ArcSensitivity` over the stored
    Jacobians, nothing is re-propagated. Configurations run in chunks of `batch_size` (one
    compiled program; the last chunk padded) so that memory stays bounded. With `shard`
    (default) and more than one visible device, each chunk is split over all of them with
    `jax.sharding` (the Jacobians replicated); the result does not depend on the device count.

    **Arguments:**

    - `j`: an `ArcSensitivity`, or the arc's `Jacobians` with its `parameters` and row
      `sigma_obs` (as `ArcSensitivity` takes them; its `method` and `grid_stride` are then
      passed on, and must not be given with a built `ArcSensitivity`).
    - `occultation_sigma_s` [s], `shape_sigma_km` [km]: (k,) the configurations.
    - `shard`: split chunks over the visible devices (``True``), over the given devices
      (a sequence, e.g. ``jax.local_devices()``), or not (``False``); as
      `lumiojax.parallel.sharded_map`.
    - `method`, `grid_stride`: passed to `ArcSensitivity` (defaults ``"whitened"``, 1).
    - `batch_size`: configurations per compiled call (default: from a 256 MiB budget of
      intermediates).

    **Returns:**

    (k, 3) arc-averaged position sigmas [km] for the k configurations.
    """
    sig_t = np.asarray(occultation_sigma_s, dtype=float).ravel()
    sig_s = np.asarray(shape_sigma_km, dtype=float).ravel()
    if sig_t.shape != sig_s.shape:
        raise ValueError(f"occultation_sigma_s ({sig_t.size}) and shape_sigma_km ({sig_s.size}) "
                         "must have one value per configuration")
    for name, v in (("occultation_sigma_s", sig_t), ("shape_sigma_km", sig_s)):
        if not np.all(np.isfinite(v) & (v > 0)):
            raise ValueError(f"every {name} must be positive and finite, got {v}")
    if isinstance(j, ArcSensitivity):
        if parameters is not None or sigma_obs is not None:
            raise ValueError("sweep_arc got a built ArcSensitivity: its parameters and noise "
                             "sigmas are fixed; give Jacobians to set them")
        if method is not None or grid_stride is not None:
            raise ValueError("sweep_arc got a built ArcSensitivity: its method and grid_stride "
                             "are fixed; build it with the ones you want instead")
        model = j
    else:
        if parameters is None or sigma_obs is None:
            raise ValueError("sweep_arc needs parameters= (a ParameterSet) and sigma_obs= (one "
                             "noise sigma per row) with Jacobians; or give an ArcSensitivity")
        model = ArcSensitivity(j, parameters, sigma_obs, method=method or METHODS[0],
                               grid_stride=1 if grid_stride is None else grid_stride)
    n = sig_t.size
    if batch_size is None:
        batch_size = _chunk_size(model)
    elif isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) \
            or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")
    if n == 0:
        return np.zeros((0, 3))
    size = min(int(batch_size), n)
    out = []
    for a in range(0, n, size):
        # Equal chunks (the last padded by repeating its final entry): one compilation.
        idx = np.minimum(np.arange(a, a + size), n - 1)
        res = sharded_map(lambda x, y: _sweep(model, x, y), sig_t[idx], sig_s[idx], shard=shard)
        out.append(np.asarray(res)[: min(size, n - a)])
    return np.concatenate(out)

