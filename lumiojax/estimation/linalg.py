"""Linear algebra shared inside `lumiojax.estimation` (one module, public names).

The covariance paths of `batch`, `mapping` and `sensitivity` all work on whitened, column-scaled
blocks $\tilde H = W^{1/2} H D$ ($D$ the a priori sigmas), whose scaled a priori information is
the identity. These are the pieces they share: the inverse of the scaled information by one
Cholesky factorisation, the scaled covariance by QR or normal equations, the condition number
from a triangular factor, the way back from scaled to physical units (`assemble_covariance`),
and a triangular solve with the transposed factor.
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

__all__ = ["cond_from_r", "inv_spd_cholesky", "chol_inv", "scaled_covariance",
           "assemble_covariance", "solve_upper_transposed"]


def cond_from_r(R):
    s = jnp.linalg.svd(R, compute_uv=False)
    return (s[0] / s[-1]) ** 2


def inv_spd_cholesky(N):
    # Inverse of the scaled information matrix (eigenvalues >= 1) by one Cholesky factorisation
    # and a multi-right-hand-side triangular solve; batches cleanly under vmap (sweeps).
    c = jsl.cho_factor(N, lower=True)
    return jsl.cho_solve(c, jnp.eye(N.shape[0], dtype=N.dtype))


def scaled_covariance(A, B, method: str, condition: bool):
    """Scaled P̃ (ns, ns), S̃ (ns, nc) and cond(Ñ) from whitened, column-scaled blocks."""
    ns = A.shape[1]
    eye = jnp.eye(ns, dtype=A.dtype)
    if method == "qr":
        stacked = jnp.concatenate(
            [jnp.concatenate([A, B], axis=1),
             jnp.concatenate([eye, jnp.zeros((ns, B.shape[1]), A.dtype)], axis=1)],
            axis=0,
        )
        Rfull = jnp.linalg.qr(stacked, mode="r")
        R, Z = Rfull[:ns, :ns], Rfull[:ns, ns:]
        Rinv = jsl.solve_triangular(R, eye, lower=False)
        Pt = Rinv @ Rinv.T
        St = -Rinv @ Z
        cond = cond_from_r(R) if condition else jnp.nan
    elif method == "normal":
        N = A.T @ A + eye
        Pt = inv_spd_cholesky(N)
        Pt = 0.5 * (Pt + Pt.T)
        St = -Pt @ (A.T @ B)
        if condition:
            ev = jnp.linalg.eigvalsh(N)
            cond = ev[-1] / ev[0]
        else:
            cond = jnp.nan
    else:
        raise ValueError(f"method={method!r}: use 'qr' or 'normal'")
    return Pt, St, jnp.asarray(cond)


def assemble_covariance(Pt, St, ds, dc):
    r"""Scaled $\tilde P$, $\tilde S$ back to physical units: $P = D_s\tilde P D_s$,
    $S = D_s\tilde S D_c^{-1}$ and the consider covariance $P_c = P + S P_{cc} S^T$ (with
    $P_{cc} = D_c^2$).

    **Returns:** ``(P, P_c, S)``.
    """
    P = Pt * ds[:, None] * ds[None, :]
    S = St * ds[:, None] / dc[None, :]
    Ssc = St * ds[:, None]  # S D_c: its outer product is S P_cc Sᵀ
    Pc = P + Ssc @ Ssc.T
    return P, Pc, S


def chol_inv(N):
    """`inv_spd_cholesky`, and an empty matrix for an empty block (no global parameters)."""
    if N.shape[0] == 0:
        return N
    return inv_spd_cholesky(N)


def solve_upper_transposed(R, b) -> np.ndarray:
    """X with Rᵀ X = b for an upper-triangular R (host set-up, float64, numpy out).

    LAPACK's triangular solve through SciPy (a dependency of JAX), not a jitted one: its
    inputs are host arrays whose shapes differ from arc to arc, and each shape would compile
    a program of its own (fifteen of them, 3 s of XLA, in a cold quick study)."""
    import scipy.linalg

    return scipy.linalg.solve_triangular(np.asarray(R, dtype=float), np.asarray(b, dtype=float),
                                         trans="T", lower=False, check_finite=True)
