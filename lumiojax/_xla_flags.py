"""XLA:CPU's small-while-loop threshold, raised when lumiojax is imported.

XLA:CPU runs a compiled program as a sequence of "thunks" (one per fused kernel, copy, loop...),
dispatched one after another by its runtime. A ``while`` loop whose body moves more than
``xla_cpu_small_while_loop_byte_threshold`` bytes per iteration (reads and writes; 1024 by
default in jaxlib 0.10.2, the one measured here) is executed that way: every iteration pays the
dispatch of every kernel in its body. Below the threshold, XLA compiles the whole loop into one
kernel (``SmallWhileLoopHoistingPass``). pyhgf, which applies the same setting, reports the
option read from jaxlib 0.7; older jaxlib is left alone here.

A diffrax solve is a loop over steps holding a loop over Runge-Kutta stages, on a state of a few
dozen numbers: nearly all of its time is dispatch. On the development host the 15-day EML2 arc
with its 6x6 state transition matrix takes 4.9 ms at the default threshold and 0.71 ms with
``1_000_000_000`` (`benchmarks/README.md`, ``bench_propagation.py``), with identical numbers, and
the full-model 152-column Jacobian 1.31 s -> 0.61 s. The paper's study is bound by compilation,
so it gains little (quick setting 132-173 s against 164-179 s in alternating runs, within the
host's noise), with bit-identical tables.

XLA reads ``XLA_FLAGS`` once, when JAX starts its first backend, so this must run before any JAX
computation: `lumiojax/__init__.py` calls `apply()` before it imports JAX. It changes nothing when

- ``LUMIOJAX_KEEP_XLA_FLAGS`` is set (to anything non-empty);
- ``XLA_FLAGS`` already sets ``xla_cpu_small_while_loop_byte_threshold`` (the user's choice wins);
- the installed jaxlib is older than 0.7 (not known to read the option).

A loop that contains a custom call (LAPACK, a host callback such as ``eqx.error_if``) is never
hoisted, whatever the threshold; such loops run as before.
"""

from __future__ import annotations

import os
import sys
import warnings
from importlib.metadata import PackageNotFoundError, version

OPTION = "xla_cpu_small_while_loop_byte_threshold"
THRESHOLD = 1_000_000_000
OPT_OUT = "LUMIOJAX_KEEP_XLA_FLAGS"
_EXTRA = "--xla_backend_extra_options="
FIRST_JAXLIB = (0, 7, 0)


def parse_version(text: str) -> tuple[int, ...]:
    """The leading numeric components of a version string: ``"0.10.2rc1"`` -> ``(0, 10, 2)``."""
    parts = []
    for piece in text.split(".")[:3]:
        digits = ""
        for ch in piece:
            if not ch.isdigit():
                break
            digits += ch
        if not digits:
            break
        parts.append(int(digits))
    return tuple(parts)


def merged_flags(flags: str) -> str | None:
    """`flags` (an ``XLA_FLAGS`` value) with the threshold added, or None to leave it unchanged.

    An existing ``--xla_backend_extra_options=k=v,...`` entry gets ``,OPTION=THRESHOLD``
    appended (a second ``--xla_backend_extra_options`` would replace the user's entries);
    otherwise the option is added as a new flag. None when `flags` already names the option.
    """
    if OPTION in flags:
        return None
    tokens = flags.split()
    for i, tok in enumerate(tokens):
        if tok.startswith(_EXTRA):
            value = tok[len(_EXTRA):]
            tokens[i] = f"{_EXTRA}{value},{OPTION}={THRESHOLD}" if value else \
                f"{_EXTRA}{OPTION}={THRESHOLD}"
            return " ".join(tokens)
    return " ".join([*tokens, f"{_EXTRA}{OPTION}={THRESHOLD}"])


def _backend_started() -> bool:
    # Importing JAX, changing its config or wrapping functions in jax.jit starts no backend;
    # the first computation does, and XLA has read XLA_FLAGS by then.
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # a JAX without this private helper: assume the worst
        return True
    return backends_are_initialized()


def apply() -> str | None:
    """Raise the threshold in ``os.environ["XLA_FLAGS"]``; the new value, or None if unchanged.

    Warns (`RuntimeWarning`) when a JAX CPU backend has already started, since the change then
    takes effect only in new processes.
    """
    if os.environ.get(OPT_OUT):
        return None
    try:
        jaxlib = parse_version(version("jaxlib"))
    except PackageNotFoundError:
        return None
    if jaxlib < FIRST_JAXLIB:
        return None
    new = merged_flags(os.environ.get("XLA_FLAGS", ""))
    if new is None:
        return None
    os.environ["XLA_FLAGS"] = new
    if _backend_started():
        import jax

        if jax.default_backend() == "cpu":
            warnings.warn(
                f"lumiojax raises XLA:CPU's {OPTION} to {THRESHOLD} (propagation ~7x faster on "
                "CPU), but a JAX computation has already run in this process and XLA reads "
                "XLA_FLAGS only once, so it will not take effect here. Import lumiojax before "
                f"the first JAX computation, or start Python with XLA_FLAGS='{_EXTRA}{OPTION}="
                f"{THRESHOLD}' (set {OPT_OUT}=1 to silence this).",
                RuntimeWarning,
                stacklevel=2,
            )
    return new
