"""Arrays handed back by normal equations that are done, for the next ones of the same observation graph.

Every build of the normal equations fills about a dozen arrays the size of the observations or the
points (250 MB at 3200 images). Fresh arrays of that size cost page faults on their first touch, and on
this machine's kernel (transparent huge pages, ``defrag = madvise``) a fault sometimes waits for memory
compaction: a whole 3200-image job spent 4.4-5.9 s of system time, COLMAP's process 1.8 s. So the
normal equations' owner hands their arrays back (``BlockNormalEquations.release``) once nothing reads
them, and the next build of the same structure takes them instead of fresh ones.

Only arrays of at least ``MIN_BYTES`` are kept, and only until the owner of the structure closes the
pool (``Workspace.close``): the analysis after the adjustment must not carry them as dead weight.
"""

from __future__ import annotations

import numpy as np

__all__ = ["ArrayPool", "MIN_BYTES"]

MIN_BYTES = 1 << 20


class ArrayPool:
    """Released arrays by (shape, dtype); ``empty`` / ``zeros`` hand one out or allocate."""

    def __init__(self) -> None:
        self._free: dict[tuple, list[np.ndarray]] = {}

    def empty(self, shape, dtype=float) -> np.ndarray:
        """An array of ``shape`` whose contents are undefined."""
        shape = tuple(int(s) for s in np.atleast_1d(shape))
        dt = np.dtype(dtype)
        free = self._free.get((shape, dt.str))
        if free:
            return free.pop()
        return np.empty(shape, dt)

    def zeros(self, shape, dtype=float) -> np.ndarray:
        a = self.empty(shape, dtype)
        a.fill(0)
        return a

    def give(self, *arrays) -> None:
        """Keep ``arrays`` for re-use (the caller's promise: nothing reads or writes them any more)."""
        for a in arrays:
            if (
                isinstance(a, np.ndarray)
                and a.nbytes >= MIN_BYTES
                and a.base is None
                and a.flags.c_contiguous
                and a.flags.writeable
            ):
                free = self._free.setdefault((a.shape, a.dtype.str), [])
                if not any(f is a for f in free):
                    free.append(a)

    def clear(self) -> None:
        self._free.clear()

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for free in self._free.values() for a in free)
