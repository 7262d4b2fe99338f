"""Figures of the reference trajectory (matplotlib `Figure` objects): no science here.

`plot_orbit_rotating` draws the orbit in the Earth–Moon rotating frame (Moon-centred, x from the
Earth to the Moon, z along the Moon's orbital angular momentum, real instantaneous geometry);
`plot_phase_angle` draws the Sun phase angle with the science cycles shaded. Both draw on their own
`Figure` (no pyplot state, no `matplotlib.use`: the session's backend is left alone) and return it.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from .constants import DAY

__all__ = ["plot_orbit_rotating", "plot_phase_angle"]


def _rotating_km(ref, ephemeris):
    # Moon-centred rotating coordinates [km]: ξ from the pulsating synodic map, rescaled by the
    # instantaneous Earth–Moon distance ℓ, with the origin moved from the barycentre to the Moon.
    from .ephemeris import Ephemeris
    from .trajectory.cr3bp import MU
    from .trajectory.halo import inertial_to_rotating

    eph = Ephemeris.default() if ephemeris is None else ephemeris

    @jax.jit
    @jax.vmap
    def one(t, y):
        m = eph.state("moon", t, "earth")
        z = jnp.zeros(3)
        xi = inertial_to_rotating(y, z, z, m[:3], m[3:], MU)
        return (xi[:3] - jnp.array([1.0 - MU, 0.0, 0.0])) * jnp.linalg.norm(m[:3])

    return np.asarray(one(ref.epochs, ref.states))


def plot_orbit_rotating(ref, path: str | os.PathLike | None = None, *, ephemeris=None):
    """The orbit in the Earth–Moon rotating frame, three projections (x–y, x–z, y–z) [10³ km].

    **Arguments:**

    - `ref`: a `ReferenceTrajectory` (or anything with ``epochs`` [TDB s] and geocentric ICRF
      ``states``).
    - `path`: if given, the figure is saved there (PNG by suffix).
    - `ephemeris`: for the Earth–Moon geometry (default `Ephemeris.default()`).

    **Returns:**

    The matplotlib `Figure`.
    """
    from .trajectory.cr3bp import LENGTH_UNIT, MU, l2_point

    xyz = _rotating_km(ref, ephemeris) / 1e3
    xl2 = (float(l2_point(MU)) - (1.0 - MU)) * LENGTH_UNIT / 1e3
    fig = Figure(figsize=(15, 5), constrained_layout=True)
    axes = fig.subplots(1, 3)
    for ax, (i, j) in zip(axes, ((0, 1), (0, 2), (1, 2))):
        ax.plot(xyz[:, i], xyz[:, j], lw=0.4, color="tab:blue")
        ax.plot(0, 0, "o", color="0.4", ms=6, label="Moon")
        l2 = np.array([xl2, 0.0, 0.0])
        ax.plot(l2[i], l2[j], "x", color="k", label="EML2 (mean)")
        ax.set_xlabel("xyz"[i] + " [10³ km]")
        ax.set_ylabel("xyz"[j] + " [10³ km]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    fig.suptitle("Reference trajectory, Earth–Moon rotating frame (Moon-centred)")
    if path is not None:
        fig.savefig(path, dpi=150)
    return fig


def plot_phase_angle(ref, path: str | os.PathLike | None = None):
    """Sun phase angle (Sun–Moon–spacecraft) versus time, with the science cycles shaded.

    **Arguments:**

    - `ref`: a `ReferenceTrajectory` (``epochs``, ``phase_angle`` [rad], ``cycles``).
    - `path`: if given, the figure is saved there.

    **Returns:**

    The matplotlib `Figure`.
    """
    t0 = float(ref.epochs[0])
    days = (np.asarray(ref.epochs) - t0) / DAY
    fig = Figure(figsize=(14, 4.5), constrained_layout=True)
    ax = fig.subplots()
    ax.plot(days, np.rad2deg(np.asarray(ref.phase_angle)), lw=0.8, color="k")
    ax.axhline(90.0, color="tab:red", lw=0.8, ls="--")
    for c in ref.cycles:
        a, b = (c.start - t0) / DAY, (c.end - t0) / DAY
        ax.axvspan(a, b, color="tab:orange" if c.short else "tab:blue", alpha=0.2, lw=0)
        ax.text(0.5 * (a + b), 182, str(c.number), ha="center", va="bottom", fontsize=7)
    from .time import utc_iso

    ax.set_xlabel(f"days since {utc_iso(t0, 0)} UTC")
    ax.set_ylabel("Sun phase angle [deg]")
    ax.set_ylim(0, 195)
    ax.set_xlim(days[0], days[-1])
    ax.set_title("Science cycles (phase angle > 90°; short pieces in orange)")
    ax.grid(alpha=0.3)
    if path is not None:
        fig.savefig(path, dpi=150)
    return fig
