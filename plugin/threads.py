"""The kernels' threads: how many, the ranges they take, and the runner (numpy and numba release the GIL).

No numba here: ``linalg`` splits its BLAS products over these threads without loading the compiler.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

__all__ = ["workers", "balanced_ranges", "even_ranges", "each_range", "spare_threads"]


def workers() -> int:
    """Threads for the kernels: the cores this process may use, at most two (the machine measured), and
    at most ``OMP_NUM_THREADS`` when that is set (Dask's worker processes set it to 1: one core each)."""
    try:
        n = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        n = os.cpu_count() or 1
    omp = os.environ.get("OMP_NUM_THREADS", "")
    if omp.isdigit() and int(omp) > 0:
        n = min(n, int(omp))
    return max(1, min(2, n))


def balanced_ranges(starts: np.ndarray, parts: int) -> list[tuple[int, int]]:
    """``parts`` contiguous ranges of the segments 0..len(starts) − 2, of about equal total length."""
    n = len(starts) - 1
    if parts <= 1 or n < 2:
        return [(0, n)]
    cuts = np.searchsorted(starts, starts[-1] * np.arange(1, parts) / parts)
    bounds = np.unique(np.clip(np.concatenate([[0], cuts, [n]]), 0, n))
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def even_ranges(n: int, parts: int) -> list[tuple[int, int]]:
    """``parts`` contiguous ranges of 0..n of about equal length."""
    step = max(1, -(-n // max(parts, 1)))
    return [(a, min(n, a + step)) for a in range(0, n, step)] or [(0, 0)]


def each_range(fn, ranges: list[tuple[int, int]]) -> list:
    """[fn(a, b) for each range], on a thread each when there are several (the kernels release the GIL)."""
    if len(ranges) < 2:
        return [fn(a, b) for a, b in ranges]
    with ThreadPoolExecutor(len(ranges)) as pool:
        return list(pool.map(lambda ab: fn(*ab), ranges))


def spare_threads() -> int:
    """``workers()`` on the main thread, else 1: work already on a thread of ``each_range`` (or of a caller's
    pool, such as a Dask worker's) is not split again."""
    return workers() if threading.current_thread() is threading.main_thread() else 1
