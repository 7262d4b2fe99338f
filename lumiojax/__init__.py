"""lumiojax: differentiable, vectorised orbit determination with stellar occultations, in JAX.

Importing lumiojax turns on float64 in JAX (``jax_enable_x64``) before anything else: orbit
determination at the metre level over 10^5 km cannot be done in float32. This is a deliberate
difference from most libraries, which leave global configuration alone.

It also sets ``OPENBLAS_NUM_THREADS=1`` unless the environment already sets it (and only
takes effect if numpy/scipy have not loaded OpenBLAS yet): jaxlib's CPU LAPACK (QR, Cholesky,
triangular solves of the covariance analysis) runs on OpenBLAS, whose threads fight XLA's own
for the cores; on the 2-core development host a 340 x 147 QR took 2.4x longer idle and up to
400x longer with a JAX job beside it (`benchmarks/README.md`).

And it raises XLA:CPU's ``xla_cpu_small_while_loop_byte_threshold`` in ``XLA_FLAGS`` (unless
``XLA_FLAGS`` sets it or ``LUMIOJAX_KEEP_XLA_FLAGS`` is set), so that a diffrax solve compiles
into one kernel instead of dispatching every fused kernel of every Runge-Kutta stage: the
15-day EML2 arc with its state transition matrix runs ~7x faster on CPU, with the same numbers
(`lumiojax._xla_flags`). XLA reads ``XLA_FLAGS`` once, so import lumiojax before the first JAX
computation (it warns otherwise).

Internal units are stated once, in `lumiojax.constants`: km, s (TDB seconds past J2000), kg, rad.
"""

import os as _os

_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from . import _xla_flags  # noqa: E402

_xla_flags.apply()

import jax as _jax  # noqa: E402

_jax.config.update("jax_enable_x64", True)

from . import (
    constants as constants,  # noqa: E402
    time as time,  # noqa: E402
)

__version__ = "0.1.0"


def __getattr__(name):
    # Lazy re-exports keep `import lumiojax` cheap and let modules land independently.
    _lazy = {
        "Ephemeris": ("ephemeris", "Ephemeris"),
        "GravityField": ("gravity", "GravityField"),
        "frames": ("frames", None),
        "forces": ("forces", None),
        "Dynamics": ("dynamics", "Dynamics"),
        "propagate": ("propagation", "propagate"),
        "Trajectory": ("propagation", "Trajectory"),
        "propagate_states": ("propagation", "propagate_states"),
        "state_jacobian": ("propagation", "state_jacobian"),
        "stars": ("stars", None),
        "Catalog": ("stars", "Catalog"),
        "load_catalog": ("stars", "load_catalog"),
        "lumio": ("lumio", None),
        "trajectory": ("trajectory", None),
        "HaloOrbit": ("trajectory.halo", "HaloOrbit"),
        "occultation": ("occultation", None),
        "GroundObserver": ("observers", "GroundObserver"),
        "visibility": ("visibility", None),
        "stations": ("stations", None),
        "measurements": ("measurements", None),
        "estimation": ("estimation", None),
    }
    if name in _lazy:
        import importlib

        mod_name, attr = _lazy[name]
        mod = importlib.import_module(f".{mod_name}", __name__)
        return mod if attr is None else getattr(mod, attr)
    raise AttributeError(f"module 'lumiojax' has no attribute {name!r}")
