"""The compiled supernodal Cholesky against dense LAPACK on the same matrices (independent references)."""

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp

from orthoap import linalg
from orthoap.errors import RankDeficientError
from orthoap.solve import supernodal


def _camera_system(n_img: int, g: int, seed: int, extra: float = 0.15) -> np.ndarray:
    """A dense SPD matrix shaped like a reduced camera system: 6 × 6 image blocks on an irregular graph,
    g dense rows."""
    rng = np.random.default_rng(seed)
    n = 6 * n_img + g
    a = np.zeros((n, n))
    for i in range(n_img):
        a[6 * i : 6 * i + 6, 6 * i : 6 * i + 6] = rng.normal(size=(6, 6))  # a full diagonal block, as in S
        nb = [i + 1, i + 9] + list(rng.choice(n_img, size=2)) if rng.random() < extra else [i + 1, i + 9]
        for j in nb:
            if i < j < n_img:
                a[6 * i : 6 * i + 6, 6 * j : 6 * j + 6] = rng.normal(size=(6, 6))
    a[:, 6 * n_img :] = rng.normal(size=(n, g)) * 0.5
    a = np.triu(a, 1)
    a = a + a.T
    a += np.diag(np.abs(a).sum(axis=1) * rng.uniform(1.01, 2.0, n) + 1.0)  # diagonally dominant: SPD
    return a


def _check_factor(a: np.ndarray, rhs_cols: int = 3):
    upper = sp.csr_matrix(np.triu(a))
    sym = supernodal.analyse(upper)
    v, piv = supernodal.factor_values(sym, upper)
    p = sym.perm
    assert sorted(p) == list(range(len(a)))
    ref = np.linalg.cholesky(a[np.ix_(p, p)])  # LAPACK on the same ordering: the same factor
    L = supernodal.lower_csc(sym, v).toarray()
    np.testing.assert_allclose(L, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    assert piv == pytest.approx(np.min(np.diag(ref) ** 2), rel=1e-9)
    rng = np.random.default_rng(7)
    b = rng.normal(size=len(a))
    B = rng.normal(size=(len(a), rhs_cols))
    np.testing.assert_allclose(supernodal.solve_values(sym, v, b), np.linalg.solve(a, b), rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(supernodal.solve_values(sym, v, B), np.linalg.solve(a, B), rtol=1e-8, atol=1e-12)
    return sym


@pytest.mark.parametrize("n_img,g,seed", [(40, 0, 0), (40, 12, 1), (120, 44, 2), (3, 2, 3), (1, 0, 4)])
def test_factor_and_solve_equal_lapack(n_img, g, seed):
    sym = _check_factor(_camera_system(n_img, g, seed), rhs_cols=150 if n_img == 120 else 3)
    if n_img >= 40:
        # the six unknowns of an image are one node, the dense rows come last
        nc = np.diff(sym.sn_start)
        assert np.all(nc[: len(nc) - (g > 0)] % 6 == 0)
        assert set(sym.perm[len(sym.perm) - g :]) == set(range(6 * n_img, 6 * n_img + g))


def test_large_supernodes_cross_the_blocked_chunks():
    """One dense supernode wider than the scalar chunk (its columns solved partly through BLAS)."""
    rng = np.random.default_rng(5)
    m = rng.normal(size=(140, 140))
    a = m @ m.T + 140 * np.eye(140)
    sym = _check_factor(a, rhs_cols=5)
    assert len(sym.sn_start) == 2 and supernodal._CHUNK < 140


def test_scalar_patterns_without_blocks():
    """A random sparse pattern (every node one unknown), a diagonal matrix, a path graph."""
    rng = np.random.default_rng(11)
    n = 90
    m = sp.random(n, n, density=0.04, random_state=12).toarray()
    a = (m + m.T) / 2
    a += np.diag(np.abs(a).sum(axis=1) + rng.uniform(0.5, 1.5, n))
    _check_factor(a)
    _check_factor(np.diag(rng.uniform(1.0, 5.0, 30)))
    path = 4 * np.eye(25) - np.eye(25, k=1) - np.eye(25, k=-1)
    _check_factor(path)


def test_values_below_the_diagonal_and_explicit_zeros_do_not_count():
    a = _camera_system(20, 6, 8)
    full = sp.csr_matrix(a)  # both triangles
    upper = sp.csr_matrix(np.triu(a))
    sym = supernodal.analyse(upper)
    b = np.arange(len(a), dtype=float)
    s_full = supernodal.analyse(full)
    v, _ = supernodal.factor_values(s_full, full)
    np.testing.assert_allclose(supernodal.solve_values(s_full, v, b), np.linalg.solve(a, b), rtol=1e-9)
    # an explicit zero in the stored pattern: the same solution, the pattern kept
    z = upper.copy()
    z.data[z.indices == z.shape[0] - 1] = 0.0  # the last column's stored entries become explicit zeros …
    z.data[z.indptr[-2] :] = 1.0  # … except its diagonal
    dense = z.toarray()
    dense = dense + np.triu(dense, 1).T
    s2 = supernodal.analyse(z)
    assert s2.matches(z) and sym.matches(upper)
    v2, _ = supernodal.factor_values(s2, z)
    np.testing.assert_allclose(supernodal.solve_values(s2, v2, b), np.linalg.solve(dense, b), rtol=1e-9)


def test_an_analysis_serves_every_matrix_of_its_pattern():
    a1, a2 = _camera_system(30, 12, 9), _camera_system(30, 12, 9)
    a2 = a2 * np.outer(np.linspace(1, 3, len(a2)), np.linspace(1, 3, len(a2)))  # other values, same pattern
    u1, u2 = sp.csr_matrix(np.triu(a1)), sp.csr_matrix(np.triu(a2))
    assert np.array_equal(u1.indices, u2.indices)
    sym = supernodal.analyse(u1)
    assert sym.matches(u2)
    v, _ = supernodal.factor_values(sym, u2)
    b = np.ones(len(a2))
    np.testing.assert_allclose(supernodal.solve_values(sym, v, b), np.linalg.solve(a2, b), rtol=1e-9)
    other = sp.csr_matrix(np.triu(_camera_system(30, 12, 10)))
    assert not sym.matches(other)


def test_an_indefinite_matrix_is_refused_naming_the_unknown():
    a = _camera_system(25, 4, 13)
    k = 6 * 7 + 2
    a[k, k] = -1.0  # unknown 44 alone makes it indefinite
    upper = sp.csr_matrix(np.triu(a))
    sym = supernodal.analyse(upper)
    with pytest.raises(supernodal.NotPositiveDefinite) as err:
        supernodal.factor_values(sym, upper)
    # every leading block of the ordering without unknown k is a principal block of a diagonally dominant
    # matrix: the first pivot that fails is k's own
    assert err.value.column == k and err.value.pivot < 0
    with pytest.raises(RankDeficientError):
        linalg.Factor(upper, "supernodal", upper=True)


def test_factor_backend_and_rank_check(monkeypatch):
    monkeypatch.setattr(linalg, "HAVE_CHOLMOD", False)
    assert linalg.choose(5000, "auto") == "supernodal" and linalg.choose(5000, "sparse") == "supernodal"
    assert linalg.choose(100, "auto") == "dense"
    a = _camera_system(30, 12, 14)
    upper = sp.csr_matrix(np.triu(a))
    f = linalg.factor(upper, "sparse", upper=True)
    assert f.method == "supernodal"
    inv = f.inverse()
    np.testing.assert_allclose(inv, np.linalg.inv(a), rtol=1e-8, atol=1e-14)
    L, perm = f.cholesky_csc()
    np.testing.assert_allclose((L @ L.T).toarray(), a[np.ix_(perm, perm)], rtol=1e-10, atol=1e-12)
    # rank check: a dependent unknown is named (SuperLU's pivots), a full-rank matrix gives the factor
    rng = np.random.default_rng(3)
    J = rng.normal(size=(60, 12))
    J[:, 7] = J[:, 2] - 2.0 * J[:, 4]
    names = [f"u{i}" for i in range(12)]
    with pytest.raises(RankDeficientError) as err:
        linalg.rank_check(sp.csr_matrix(np.triu(J.T @ J)), names, 1e-10, method="sparse", upper=True)
    assert len(err.value.parameters) == 1 and err.value.parameters[0] in {"u2", "u4", "u7"}
    names = [f"x{i}" for i in range(len(a))]
    cache = SimpleNamespace(symbolic=None, symbolic_n=-1)
    f, s = linalg.rank_check(upper, names, 1e-10, method="sparse", upper=True, cache=cache)
    assert f.method == "supernodal" and isinstance(cache.symbolic, supernodal.Symbolic)
    b = np.arange(len(a), dtype=float)
    np.testing.assert_allclose(s * f.solve(s * b), np.linalg.solve(a, b), rtol=1e-9)
    sym = cache.symbolic
    linalg.rank_check(upper, names, 1e-10, method="sparse", upper=True, cache=cache)
    assert cache.symbolic is sym  # the same pattern: the analysis is re-used


def test_identical_neighbour_rows_make_one_node():
    a = _camera_system(10, 3, 15)
    p = supernodal._full_pattern(sp.csr_matrix(np.triu(a)))
    node = supernodal._nodes(p)
    assert node[-1] + 1 == 10 + 1  # ten images of six unknowns and one node of the three dense rows
    assert np.array_equal(node[:60], np.repeat(np.arange(10), 6))
