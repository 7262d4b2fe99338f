"""Padded static shapes: powers of two and the size floors of the occultation search.

A jitted stage compiles once per input shape, and a new shape costs 0.5–6 s of compilation per
stage; padding its arrays up to a power of two (never below a floor) lets arcs of different
lengths and event counts reuse one compiled program, for milliseconds of extra work. The
floors of `lumiojax.occultation.find_events` are stated here, each with what it pads and why;
`next_pow2` and `pad_pow2` do the rounding.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "next_pow2",
    "pad_pow2",
    "MIN_SCAN",
    "MIN_COARSE",
    "MIN_CANDIDATES",
    "MAX_FINE_PER_INTERVAL",
    "MIN_CAPACITY",
    "VISIBILITY_FLOOR",
    "TRACKING_QUANTUM",
    "EVENT_QUANTUM",
    "round_up",
    "pad_index",
]

# Floors of the padded shapes (powers of two) of the occultation search's stages: the speed
# scan's epochs, the coarse grid's epochs, the fine samples of the flat geometry and the event
# slots of the refinement. Arcs of different lengths and counts then reuse one compiled program
# per stage (a new shape costs 0.5–6 s of compilation per stage; the padding costs milliseconds).

#: Epochs of the relative-speed scan that sets the Lipschitz bound (one per 30 min of arc):
#: padded by repeating t1, which adds nothing to a maximum (1024 epochs hold a 21-day arc).
MIN_SCAN = 1024
#: Epochs of the coarse screening grid (vmapped over time for every star): padded by repeating
#: t1, whose zero-width intervals are cut off again before the flags are read.
MIN_COARSE = 128
#: Candidate (star, coarse interval) pairs per call of the subdivision stage (the last call
#: padded by repeating its first candidate, whose duplicate brackets are dropped): one compiled
#: subdivision for every arc, whatever its candidate count.
MIN_CANDIDATES = 256
#: Largest power-of-two fine-sample count of one coarse interval: the buckets that group the
#: candidates into static shapes stop here (the fine step of a longer interval is then coarser
#: than asked; `Events.step` reports the smallest step used).
MAX_FINE_PER_INTERVAL = 1 << 14
#: Event slots of the refinement (`find_events`' default `capacity`: the number found, rounded up
#: to a power of two, at least this), so that arcs with different counts share one compiled
#: refinement.
MIN_CAPACITY = 512


def next_pow2(n: int, lo: int = 16) -> int:
    """The smallest power of two ≥ `n` (1 for n ≤ 1), or `lo` where that is larger (host ints)."""
    return max(lo, 1 << max(0, int(n) - 1).bit_length())


def pad_pow2(a, lo: int, fill) -> np.ndarray:
    """1-D `a` padded with `fill` to `next_pow2(a.size, lo)` entries."""
    a = np.asarray(a)
    return np.r_[a, np.full(next_pow2(a.size, lo) - a.size, fill, dtype=a.dtype)]


# -- The study's padded shapes (`lumiojax.study`) --------------------------------------------------

#: Events of one arc's camera-rule stage (`study.plan_arc`'s visibility): padded to a power of two,
#: at least this (repeating the first event), so that arcs share the compilation (~1.2 s for each
#: new shape; 512 events take milliseconds).
VISIBILITY_FLOOR = 512
#: Radiometric rows per observable (range rows = Doppler rows) of `study.ArcPadding`: the largest
#: count of the study's arcs rounded up to a multiple of this, so a few more arcs fit one shape.
TRACKING_QUANTUM = 64
#: Occultation rows of `study.ArcPadding`: rounded up to a multiple of this (0 without events).
EVENT_QUANTUM = 32


def round_up(n: int, q: int) -> int:
    """`n` rounded up to a multiple of `q`, at least `q` (host ints)."""
    return max(q, -(-int(n) // q) * q)


def pad_index(n: int, size: int) -> np.ndarray:
    """Indices 0..n-1 then index 0 repeated up to `size`: padding rows copy a real one (and are
    masked), so they evaluate like real rows and weigh nothing."""
    return np.concatenate([np.arange(n), np.zeros(size - n, dtype=int)]).astype(int)
