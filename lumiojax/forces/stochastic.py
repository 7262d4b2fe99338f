r"""Piecewise-constant stochastic accelerations in spacecraft body axes, over time batches.

The paper (§3.3, Table 3) models unmodelled dynamics as constant accelerations in the body axes
over 8-hour batches, solved for with an a priori σ of 1e-12 km/s² per component. Batch $k$ covers
$[t_k, t_{k+1})$ for the edges $t_0 < t_1 < \dots < t_{n}$ of an arc:

$$a(t) = R_{body\to ICRF}(t)\; a_k, \qquad
  k = \max\{j : t_j \le t\}\ \text{clamped to}\ [0, n-1].$$

Epochs before the first edge use the first batch and epochs at or after the last edge use the
last batch (clamping rather than zero, so that a propagation that overshoots the arc by a step
does not see a spurious jump). The acceleration is discontinuous at the edges: the propagator
passes them as `jump_ts` (see `StochasticBatches.jump_ts`), and diffrax then never evaluates the
vector field exactly at an edge, so the convention at the edge itself is immaterial there.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._types import Array, ArrayLike, Float, Mat3, Vec3
from ..lumio import BASELINE

__all__ = [
    "BATCH_LENGTH",
    "STOCHASTIC_SIGMA",
    "batch_edges",
    "StochasticBatches",
    "stochastic_acceleration",
]

#: Default batch length [s] (paper §3.3: 8-hour batches; `lumio.BASELINE.stochastic_batch_h`).
BATCH_LENGTH = BASELINE.batch_length_s
#: A priori σ of each stochastic acceleration component [km/s²] (paper, Table 3; `lumio.BASELINE`).
STOCHASTIC_SIGMA = BASELINE.sigma_stochastic_km_s2

# Edges closer than this to the arc end are merged with it, so that an arc whose length is a
# whole number of batches (up to rounding) does not get a sliver of a last batch [s].
_EDGE_MERGE = 1e-6


def batch_edges(t0: float, t1: float, length: float = BATCH_LENGTH) -> np.ndarray:
    r"""Batch edges covering the arc $[t_0, t_1]$: $t_0, t_0 + L, t_0 + 2L, \dots, t_1$.

    The last batch is shorter than $L$ when the arc is not a whole number of batches.

    **Arguments:**

    - `t0`, `t1`: arc start and end [TDB s past J2000], `t1 > t0`.
    - `length`: batch length $L$ [s], > 0 (default 8 h).

    **Returns:**

    A float64 numpy array of the `n + 1` edges of `n` batches, strictly increasing, first `t0`,
    last `t1` (set-up data: static, not traced).
    """
    t0, t1, length = float(t0), float(t1), float(length)
    if not (np.isfinite(t0) and np.isfinite(t1) and np.isfinite(length)):
        raise ValueError(f"t0, t1 and length must be finite, got {t0}, {t1}, {length}")
    if length <= 0.0:
        raise ValueError(f"batch length must be > 0 s, got {length}")
    if t1 <= t0:
        raise ValueError(f"arc end t1 = {t1} must be after its start t0 = {t0} (TDB s)")
    n_full = int(np.floor((t1 - t0) / length))
    inner = t0 + length * np.arange(1, n_full + 1, dtype=float)
    inner = inner[inner < t1 - _EDGE_MERGE]
    return np.concatenate([[t0], inner, [t1]])


def _check_edges(edges) -> np.ndarray:
    e = np.asarray(edges, dtype=float)
    if e.ndim != 1 or e.size < 2:
        raise ValueError(f"batch edges must be a 1-D array of >= 2 epochs, got shape {e.shape}")
    if not np.all(np.isfinite(e)):
        raise ValueError("batch edges must be finite TDB seconds")
    if not np.all(np.diff(e) > 0.0):
        raise ValueError(
            "batch edges must be strictly increasing; build them with batch_edges(t0, t1, length)"
        )
    return e


def stochastic_acceleration(
    t: Float[ArrayLike, ""],
    edges: np.ndarray,
    accels: Float[Array, "batches 3"],
    R_body_to_icrf: Mat3,
) -> Vec3:
    r"""The piecewise-constant stochastic acceleration at epoch `t`, rotated to ICRF.

    $a(t) = R\, a_k$ with $k$ the batch holding $t$ ($[t_k, t_{k+1})$; clamped to the first/last
    batch outside the edges).

    **Arguments:**

    - `t`: epoch [TDB s past J2000] (may be traced).
    - `edges`: the `n + 1` batch edges [TDB s] (`batch_edges`): a numpy array (validated) or a
      traced array (only its shape is checked).
    - `accels`: (n, 3) body-axes accelerations [km/s²], one row per batch.
    - `R_body_to_icrf`: (3, 3) body → ICRF rotation at `t`.

    **Returns:**

    The acceleration [km/s²], ICRF.
    """
    if isinstance(edges, jax.core.Tracer):
        # Traced edges (an arc's batches passed through jit, so arcs share one compilation): the
        # values are checked where they were made (`Dynamics`, `batch_edges`); the shape here.
        if edges.ndim != 1 or edges.shape[0] < 2:
            raise ValueError(
                f"batch edges must be a 1-D array of >= 2 epochs, got shape {edges.shape}"
            )
        e = jnp.asarray(edges, dtype=float)
    else:
        e = jnp.asarray(_check_edges(edges))
    nb = e.shape[0] - 1
    accels = jnp.asarray(accels, dtype=float)
    if accels.shape != (nb, 3):
        raise ValueError(
            f"accels must have shape ({nb}, 3) (one body-axes vector per batch of the {nb + 1} "
            f"edges), got {accels.shape}"
        )
    R = jnp.asarray(R_body_to_icrf, dtype=float)
    if R.shape != (3, 3):
        raise ValueError(
            f"R_body_to_icrf must be one (3, 3) matrix, got shape {R.shape}; use jax.vmap"
        )
    t = jnp.asarray(t, dtype=float)
    if t.shape != ():
        raise ValueError(f"t must be a scalar epoch, got shape {t.shape}; use jax.vmap")
    k = jnp.clip(jnp.searchsorted(e, t, side="right") - 1, 0, nb - 1)
    return R @ accels[k]


class StochasticBatches(eqx.Module):
    """The batch structure of one arc's stochastic accelerations (static set-up data).

    **Arguments:**

    - `edges`: the `n + 1` strictly increasing batch edges [TDB s] (see `batch_edges`).
    - `sigma`: a priori σ per component [km/s²] (default 1e-12, paper Table 3).

    Build from an arc with `StochasticBatches.from_span(t0, t1, length)`.
    """

    _edges: tuple[float, ...] = eqx.field(static=True)
    sigma: float = eqx.field(static=True)

    def __init__(self, edges, sigma: float = STOCHASTIC_SIGMA):
        self._edges = tuple(float(v) for v in _check_edges(edges))
        sigma = float(sigma)
        if not (np.isfinite(sigma) and sigma > 0.0):
            raise ValueError(f"a priori sigma must be finite and > 0 km/s^2, got {sigma}")
        self.sigma = sigma

    @classmethod
    def from_span(
        cls, t0: float, t1: float, length: float = BATCH_LENGTH, sigma: float = STOCHASTIC_SIGMA
    ) -> StochasticBatches:
        """Batches of `length` seconds (last one possibly shorter) covering $[t_0, t_1]$."""
        return cls(batch_edges(t0, t1, length), sigma)

    @property
    def edges(self) -> np.ndarray:
        """The batch edges [TDB s], numpy float64, shape (n + 1,)."""
        return np.asarray(self._edges)

    @property
    def n_batches(self) -> int:
        """The number of batches n."""
        return len(self._edges) - 1

    @property
    def jump_ts(self) -> np.ndarray:
        """The interior edges [TDB s], where the acceleration may jump (diffrax `jump_ts`)."""
        return np.asarray(self._edges[1:-1])

    def zeros(self) -> Float[Array, "batches 3"]:
        """Nominal (zero) accelerations, shape (n, 3) [km/s²]."""
        return jnp.zeros((self.n_batches, 3))

    def acceleration(
        self, t: Float[ArrayLike, ""], accels: Float[Array, "batches 3"], R_body_to_icrf: Mat3
    ) -> Vec3:
        """`stochastic_acceleration(t, self.edges, accels, R_body_to_icrf)` [km/s², ICRF]."""
        return stochastic_acceleration(t, self.edges, accels, R_body_to_icrf)
