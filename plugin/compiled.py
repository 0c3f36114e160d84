"""Compiled loops: numba's decorator as orthoap uses it (the two-thread range runner is ``orthoap.threads``).

Kernels are compiled without the GIL on their first call (a few seconds) and the machine code is
cached next to their module, or in numba's user cache when the package folder is read-only; later
processes load it. A kernel runs over a range of segments (images, points, observations) and adds
into arrays its caller owns, so ``each_range`` can give each thread its own rows.
"""

from __future__ import annotations

from numba import njit

from .threads import balanced_ranges, each_range, even_ranges, workers

__all__ = ["jit", "workers", "balanced_ranges", "even_ranges", "each_range"]


def jit(fn):
    """``fn`` compiled without the GIL and cached on disk."""
    try:
        return njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # pragma: no cover - no writable cache location at all: compile in memory
        return njit(nogil=True)(fn)
