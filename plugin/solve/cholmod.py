"""CHOLMOD's supernodal Cholesky, from scikit-sparse or from cvxopt, behind one small factor interface.

Both are optional (``pip install "orthoap[cholmod]"`` installs cvxopt, whose wheels carry SuiteSparse;
cvxopt is GPL-3, which is why it is an extra and not a dependency of the MIT-licensed package).
``analyze(lower)`` returns a factor object with what ``orthoap.solve.linalg`` asks of CHOLMOD:

- ``cholesky(lower)``: a new numeric factor of a matrix with this pattern (P A Pᵀ = L Lᵀ);
- ``solve_A(b)``: A⁻¹ b for a vector or a matrix of columns;
- ``D()``: the pivots L_jj² in factor order; ``P()``: the permutation (A[P][:, P] = L Lᵀ);
- ``L()``: L as a scipy CSC matrix.

``lower``: the lower triangle of the SPD matrix as scipy CSC. ``NotPositiveDefinite`` is raised when
the numeric factorisation stops at a non-positive pivot. ``BACKEND`` names the library found, or None.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["BACKEND", "NotPositiveDefinite", "analyze"]


class NotPositiveDefinite(Exception):
    """CHOLMOD met a non-positive pivot."""


try:
    from sksparse.cholmod import CholmodNotPositiveDefiniteError as _SkNotPD
    from sksparse.cholmod import analyze as _sk_analyze

    BACKEND: str | None = "scikit-sparse"
except ImportError:  # pragma: no cover - depends on the machine
    try:
        from cvxopt import cholmod as _cvx
        from cvxopt import matrix as _cvx_matrix
        from cvxopt import spmatrix as _cvx_spmatrix

        BACKEND = "cvxopt"
    except ImportError:
        BACKEND = None


class _SkFactor:
    """scikit-sparse's factor, its analysis re-used for every numeric factorisation."""

    def __init__(self, symbolic, numeric=None):
        self._symbolic, self._f = symbolic, numeric

    def cholesky(self, lower: sp.csc_matrix) -> _SkFactor:
        f = self._symbolic.copy()
        try:
            f.cholesky_inplace(lower)
        except _SkNotPD as exc:
            raise NotPositiveDefinite(str(exc)) from exc
        return _SkFactor(self._symbolic, f)

    def solve_A(self, b: np.ndarray) -> np.ndarray:
        return self._f.solve_A(b)

    def D(self) -> np.ndarray:
        return np.asarray(self._f.D())

    def P(self) -> np.ndarray:
        return np.asarray(self._f.P(), np.int64)

    def L(self) -> sp.csc_matrix:
        return self._f.L().tocsc()


def _cvx_sparse(lower: sp.csc_matrix):
    c = sp.csc_matrix(lower)
    cols = np.repeat(np.arange(c.shape[1]), np.diff(c.indptr))
    return _cvx_spmatrix(c.data, c.indices.astype(np.int64), cols, c.shape)


class _CvxFactor:
    """cvxopt's CHOLMOD (supernodal L Lᵀ, AMD ordering). Its analysis is cheap next to the numeric factor
    (3200-image block: 0.06 s against 0.14 s) and cvxopt cannot copy one, so each factor analyses anew.
    cvxopt's ``getfactor`` leaves the factor it reads unusable for solves, so ``L()`` reads a second one.
    """

    def __init__(self, n: int, A=None, F=None):
        self.n, self._A, self._F = n, A, F
        self._d = self._p = self._L = None

    @staticmethod
    def _numeric(A):
        F = _cvx.symbolic(A, uplo="L")
        try:
            _cvx.numeric(A, F)
        except ArithmeticError as exc:
            raise NotPositiveDefinite(f"CHOLMOD stopped at column {exc.args[0] if exc.args else '?'}") from exc
        return F

    def cholesky(self, lower: sp.csc_matrix) -> _CvxFactor:
        A = _cvx_sparse(lower)
        out = _CvxFactor(self.n, A, self._numeric(A))
        out._d = np.asarray(_cvx.diag(out._F)).ravel() ** 2
        x = _cvx_matrix(np.arange(self.n, dtype=float))
        _cvx.solve(out._F, x, sys=8)  # (P x)_k = x_{q(k)} for x = 0, 1, …: q, with P A Pᵀ = L Lᵀ for P = I[argsort q]
        out._p = np.argsort(np.rint(np.asarray(x).ravel()).astype(np.int64))
        return out

    def solve_A(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=float)
        B = _cvx_matrix(b.reshape(self.n, -1))
        _cvx.solve(self._F, B)
        x = np.asarray(B)
        return x.ravel() if b.ndim == 1 else x

    def D(self) -> np.ndarray:
        return self._d

    def P(self) -> np.ndarray:
        return self._p

    def L(self) -> sp.csc_matrix:
        if self._L is None:
            colptr, rowind, values = _cvx.getfactor(self._numeric(self._A)).CCS
            self._L = sp.csc_matrix(
                (np.asarray(values).ravel(), np.asarray(rowind).ravel(), np.asarray(colptr).ravel()),
                shape=(self.n, self.n),
            )
        return self._L


def analyze(lower: sp.csc_matrix):
    """The analysis of the pattern of ``lower`` (its ``cholesky(lower)`` factorises a matrix of that pattern)."""
    if BACKEND == "scikit-sparse":
        return _SkFactor(_sk_analyze(lower, mode="supernodal"))
    if BACKEND == "cvxopt":
        return _CvxFactor(lower.shape[0])
    raise ImportError('CHOLMOD is not installed: pip install "orthoap[cholmod]"')
