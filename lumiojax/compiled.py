"""Compiled stages that promise one compilation, and a count of their traces.

A stage is a module-level `equinox.filter_jit` whose every argument that changes from call to
call (epochs, states, padded rows) is an array, so that calls with equal shapes reuse one
compiled program. `stage` wraps the function in `equinox.debug.assert_max_traces` (counting
only: a user calling it with new shapes recompiles, as JAX would) and registers it by name;
`trace_counts()` reads the counts, so a test can assert that a whole study traced each stage
once (``eqx.debug.get_num_traces``).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx

__all__ = ["stage", "trace_counts"]

_STAGES: dict[str, Callable] = {}


def stage(name: str) -> Callable[[Callable], Callable]:
    """Decorator: `equinox.filter_jit` of `fn` with its traces counted under `name`."""

    def wrap(fn: Callable) -> Callable:
        if name in _STAGES:
            raise ValueError(f"a compiled stage named {name!r} is already registered")
        counted = eqx.debug.assert_max_traces(fn, max_traces=None)
        _STAGES[name] = counted
        return eqx.filter_jit(counted)

    return wrap


def trace_counts() -> dict[str, int]:
    """How many times each registered stage has been traced in this process (stage name →
    count)."""
    return {k: int(eqx.debug.get_num_traces(f)) for k, f in _STAGES.items()}
