"""Run-time input checks that an integration can switch off inside its vector field.

The ephemeris, the Earth-orientation tables and the harmonic series check every epoch and
position they are given (`eqx.error_if`). Inside a propagation those checks are made once, on
the arc's bounds, by `lumiojax.propagation`: every stage of every step lies inside ``[t0, t1]``.
Repeated in the vector field they cost more than the point-mass model itself, because each is
a host callback that XLA may neither fuse nor deduplicate (the variational equations evaluate
the field three times per stage). `unchecked()` turns them off while the vector field is
traced; a position at a body's centre still ends as the solve's non-finite-state error.
"""

from __future__ import annotations

import contextlib
import contextvars

import equinox as eqx

__all__ = ["error_if", "unchecked"]

_ENABLED = contextvars.ContextVar("lumiojax_runtime_checks", default=True)


def error_if(x, pred, msg: str):
    """`eqx.error_if(x, pred, msg)`, or `x` unchanged while tracing under `unchecked()`."""
    return eqx.error_if(x, pred, msg) if _ENABLED.get() else x


@contextlib.contextmanager
def unchecked():
    """Trace without the per-call checks of `error_if` (the caller has checked the inputs)."""
    token = _ENABLED.set(False)
    try:
        yield
    finally:
        _ENABLED.reset(token)
