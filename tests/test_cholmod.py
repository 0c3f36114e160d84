"""The optional CHOLMOD backend (``orthoap.solve.cholmod``: cvxopt or scikit-sparse) against dense numpy.

Skipped where neither is installed; ``.ci/run`` installs the ``cholmod`` extra and runs this file again.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from orthoap.errors import RankDeficientError
from orthoap.solve import cholmod, linalg

pytestmark = pytest.mark.skipif(cholmod.BACKEND is None, reason='CHOLMOD not installed (pip install ".[cholmod]")')


def _spd(n: int, seed: int) -> np.ndarray:
    """A sparse SPD matrix with a banded and a random off-diagonal pattern (fill-in for the ordering to reduce)."""
    rng = np.random.default_rng(seed)
    a = np.zeros((n, n))
    for k in (1, 2, 7):
        a += np.diag(rng.normal(size=n - k), k)
    i, j = rng.integers(0, n, 40), rng.integers(0, n, 40)
    a[i, j] += rng.normal(size=40)
    a = a + a.T
    return a + np.diag(np.abs(a).sum(axis=1) + 1.0)


def _lower(a: np.ndarray) -> sp.csc_matrix:
    return sp.csc_matrix(np.tril(a))


def test_factor_reproduces_the_matrix_and_solves():
    a = _spd(90, 0)
    f = cholmod.analyze(_lower(a)).cholesky(_lower(a))
    p = f.P()
    assert sorted(p.tolist()) == list(range(90)) and not np.array_equal(p, np.arange(90))  # a real reordering
    b = np.random.default_rng(1).normal(size=(90, 3))
    np.testing.assert_allclose(f.solve_A(b[:, 0]), np.linalg.solve(a, b[:, 0]), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(f.solve_A(b), np.linalg.solve(a, b), rtol=1e-10, atol=1e-12)
    L = f.L().toarray()
    np.testing.assert_allclose(L @ L.T, a[p][:, p], atol=1e-12 * np.abs(a).max())
    np.testing.assert_allclose(f.D(), np.diag(L) ** 2, rtol=1e-12)
    np.testing.assert_allclose(f.solve_A(b), np.linalg.solve(a, b), rtol=1e-10, atol=1e-12)  # still after L()


def test_not_positive_definite_is_refused():
    a = _spd(30, 2)
    a[5, 5] = -1.0
    with pytest.raises(cholmod.NotPositiveDefinite):
        cholmod.analyze(_lower(a)).cholesky(_lower(a))
    with pytest.raises(RankDeficientError):
        linalg.Factor(sp.csr_matrix(np.triu(a)), "cholmod", upper=True)


def test_rank_check_names_the_dependent_unknown():
    rng = np.random.default_rng(3)
    J = rng.normal(size=(60, 12))
    J[:, 7] = J[:, 2] - 2.0 * J[:, 4]  # column 7 depends on 2 and 4
    n = J.T @ J
    names = [f"u{i}" for i in range(12)]
    with pytest.raises(RankDeficientError) as err:
        linalg.rank_check(sp.csr_matrix(np.triu(n)), names, 1e-10, method="sparse", upper=True)
    assert len(err.value.parameters) == 1 and err.value.parameters[0] in {"u2", "u4", "u7"}, err.value


def test_the_backend_is_chosen_for_sparse_and_auto():
    assert linalg.HAVE_CHOLMOD
    assert linalg.choose(5000, "auto") == "cholmod" and linalg.choose(5000, "sparse") == "cholmod"
    assert linalg.choose(5000, "dense") == "dense"
