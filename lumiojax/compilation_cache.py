"""JAX's persistent compilation cache for lumiojax: where it lives, how to turn it on and off.

A compiled program written to the cache is read back by the next process instead of being
compiled again (JAX's ``jax_compilation_cache_dir``). The ``lumiojax`` command turns it on by
default; in a script or notebook call `enable()` before the first computation. JAX writes no
entry for a program that holds a host callback (an `eqx.error_if` check): the occultation
search's stages are traced without them (`lumiojax.checks.unchecked`, the inputs checked on the
host first), so they are cached; stages that still check their inputs inside the compiled
program are compiled again in every process.

**Where.** `default_cache_dir()`: ``$LUMIOJAX_CACHE_DIR`` when set, else the platform's user
cache folder: ``$XDG_CACHE_HOME/lumiojax/jax`` (``~/.cache/lumiojax/jax`` when XDG_CACHE_HOME is
unset) on Linux, ``~/Library/Caches/lumiojax/jax`` on macOS,
``%LOCALAPPDATA%\\lumiojax\\Cache\\jax`` on Windows. Deleting the folder is always safe.

**Off.** ``LUMIOJAX_NO_CACHE=1`` in the environment, or ``lumiojax study --no-cache``.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

__all__ = ["default_cache_dir", "enable", "ENV_DIR", "ENV_OFF", "MIN_COMPILE_TIME_S"]

#: Environment variable naming the cache folder.
ENV_DIR = "LUMIOJAX_CACHE_DIR"
#: Environment variable that turns the cache off when set to anything but "" or "0".
ENV_OFF = "LUMIOJAX_NO_CACHE"
#: Programs that compile faster than this are not written (JAX's default is 1 s; lumiojax's
#: occultation stages compile in 0.4-2.2 s each).
MIN_COMPILE_TIME_S = 0.2


def default_cache_dir() -> Path:
    """The cache folder: ``$LUMIOJAX_CACHE_DIR``, else the platform's user cache folder."""
    env = os.environ.get(ENV_DIR, "")
    if env:
        return Path(env).expanduser()
    home = Path.home()
    if sys.platform == "darwin":
        return home / "Library" / "Caches" / "lumiojax" / "jax"
    if os.name == "nt":
        base = os.environ.get("LOCALAPPDATA") or str(home / "AppData" / "Local")
        return Path(base) / "lumiojax" / "Cache" / "jax"
    base = os.environ.get("XDG_CACHE_HOME") or str(home / ".cache")
    return Path(base) / "lumiojax" / "jax"


def _off() -> bool:
    return os.environ.get(ENV_OFF, "") not in ("", "0")


def enable(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in `path` (default: `default_cache_dir()`).

    Call it before the first computation of the process (JAX sets its cache up once). Does
    nothing and returns None when ``LUMIOJAX_NO_CACHE`` is set.

    **Arguments:**

    - `path`: the cache folder; created when missing.

    **Returns:**

    The folder in use, or None when the cache is turned off.

    **Raises:**

    `ValueError` when the folder cannot be created or written, naming it and the ways out.
    """
    if _off():
        return None
    import jax

    folder = Path(path).expanduser() if path is not None else default_cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise ValueError(
            f"cannot use {folder} as the compilation cache ({err.strerror or err}); set "
            f"{ENV_DIR} to a writable folder, or {ENV_OFF}=1 (or --no-cache) to turn it off"
        ) from None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder
