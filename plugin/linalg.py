"""Solving the reduced (camera) system: dense Cholesky or sparse LU, one interface.

The reduced system is symmetric positive definite once the datum is fixed.
``dense`` uses LAPACK Cholesky; ``sparse`` uses SuperLU in symmetric mode on
a minimum-degree ordering. ``auto`` picks dense up to ``DENSE_MAX`` unknowns,
where dense was measured to be faster on this kind of machine.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import RankDeficientError

__all__ = ["Factor", "factor", "rank_check", "DENSE_MAX"]

DENSE_MAX = 2500


class Factor:
    """A factorised SPD matrix: ``solve(b)`` and ``inverse()``."""

    def __init__(self, a, method: str):
        self.n = a.shape[0]
        self.method = method
        if method == "dense":
            dense = a.toarray() if sp.issparse(a) else np.asarray(a)
            try:
                self._cho = sla.cho_factor(dense, lower=False, check_finite=False)
            except np.linalg.LinAlgError as exc:
                raise RankDeficientError(f"reduced normal matrix is not positive definite ({exc})") from exc
        else:
            self._lu = spla.splu(
                sp.csc_matrix(a),
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )

    def solve(self, b: np.ndarray) -> np.ndarray:
        if self.method == "dense":
            return sla.cho_solve(self._cho, b, check_finite=False)
        return self._lu.solve(np.asarray(b, dtype=float))

    def inverse(self) -> np.ndarray:
        return self.solve(np.eye(self.n))


def choose(n: int, method: str) -> str:
    if method == "auto":
        return "dense" if n <= DENSE_MAX else "sparse"
    return method


def factor(a, method: str = "auto") -> Factor:
    return Factor(a, choose(a.shape[0], method))


def rank_check(a, names: list[str], tol: float, method: str = "auto") -> None:
    """Raise RankDeficientError naming unknowns the (undamped) matrix cannot determine.

    The matrix is scaled to unit diagonal first; a pivot below ``tol`` in a
    pivoted Cholesky (dense) or a symmetric LU (sparse) marks a dependent unknown.
    """
    n = a.shape[0]
    if n == 0:
        return
    d = np.asarray(a.diagonal()).ravel()
    dead = np.flatnonzero(~(d > 0))
    if dead.size:
        raise RankDeficientError(
            f"{dead.size} unknown(s) have no observation at all: {', '.join(names[i] for i in dead[:10])}",
            [names[i] for i in dead],
        )
    s = 1.0 / np.sqrt(d)
    if choose(n, method) == "dense":
        dense = a.toarray() if sp.issparse(a) else np.asarray(a)
        scaled = dense * s[:, None] * s[None, :]
        _, piv, rank, info = sla.lapack.dpstrf(scaled, tol=tol, lower=0)
        bad = (piv[rank:] - 1) if rank < n else np.zeros(0, int)
    else:
        dm = sp.diags(s)
        lu = spla.splu(
            sp.csc_matrix(dm @ a @ dm),
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options={"SymmetricMode": True},
        )
        u = np.abs(lu.U.diagonal())
        orig = np.argsort(lu.perm_c)
        bad = orig[np.flatnonzero(u < tol)]
    if len(bad):
        listed = ", ".join(names[i] for i in bad[:12])
        raise RankDeficientError(
            f"the normal equations are singular: {len(bad)} unknown(s) cannot be determined from this block "
            f"(the last of each dependent group: {listed}). Add control, fix these unknowns, or drop these "
            "parameters from the AP set.",
            [names[i] for i in bad],
        )
