"""The fast precision paths against straightforward references.

Block point and observation cofactors (point ranges, the point terms kept between the two calls)
against the generic sparse normal equations with the dense Qcc; rows of the camera-wide unknowns
read from the selected inverse against solves; the scaled selected inverse against the dense one.
"""

import numpy as np
import pytest
import scipy.sparse as sp

from orthoap import AdjustOptions, SimulationSpec, adjust, simulate_block, with_ap_set
from orthoap.solve import linalg
from orthoap.solve.cofactors import DenseCofactors, _full_row_tail, cofactor_matrix, selected_inverse
from orthoap.solve.linalg import inv3
from orthoap.solve.normal_equations import BlockNormalEquations

EXACT = {"step_sigma_tol": 0.0, "ftol": 0.0, "step_tol": 0.0}  # the precision's state is the final one


def _generic(res):
    """The generic sparse normal equations (their own Jacobian) at ``res``'s solution."""
    import orthoap.solve.normal_equations as neq

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(neq, "structured", lambda *a: False)
        ne = neq.build_normal_equations(res.block, res.layout, neq.observation_weights(res.block, res.sigma_ref))
    assert isinstance(ne, neq.SparseNormalEquations)
    return ne


@pytest.mark.parametrize(
    "aps,interior,exterior,form",
    [
        ("none", False, True, "selected"),
        ("ebner12", True, True, "selected"),
        ("ebner12", False, True, "dense"),
        ("ebner12", True, False, "selected"),
    ],
)
def test_block_point_and_observation_cofactors_equal_the_generic_ones(monkeypatch, aps, interior, exterior, form):
    spec = SimulationSpec(strips=3, photos=6, grid="dense", points_per_image=40, side_overlap=0.3)
    blk = with_ap_set(simulate_block(spec).block, aps)
    opt = AdjustOptions(refine_interior=interior, refine_exterior=exterior, cofactors=form, **EXACT)
    res = adjust(blk, opt)
    ne, Q = res.precision.normal, res.cofactors
    assert isinstance(ne, BlockNormalEquations)
    gen = _generic(res)
    dense = DenseCofactors(Q.dense())
    ref_pp = gen.point_cofactors(inv3(gen.V), dense)
    ref_h = gen.observation_cofactors(inv3(gen.V), dense)

    monkeypatch.setattr(linalg.BlockSchur, "range_cost", 97)  # many point ranges (two at a time), cut anywhere
    Vinv = inv3(ne.V)
    qpp = ne.point_cofactors(Vinv, Q)
    kept = ne.observation_cofactors(Vinv, Q)  # from the point terms point_cofactors kept
    again = ne.observation_cofactors(Vinv, Q)  # those were dropped: every point sum again
    scale = np.abs(ref_pp).max()
    np.testing.assert_allclose(qpp, ref_pp, rtol=1e-7, atol=1e-9 * scale)
    np.testing.assert_allclose(kept, ref_h, rtol=1e-8, atol=1e-8)  # entries ≤ 1
    # its ranges are a quarter of point_cofactors' ones: BLAS products of other sizes, other last bits
    np.testing.assert_allclose(again, kept, rtol=1e-11, atol=1e-12)
    free = res.layout.free_point
    want = res.sigma0**2 * qpp * (free[:, :, None] & free[:, None, :])  # other point ranges: other rounding
    np.testing.assert_allclose(res.point_cov, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_point_terms_are_not_used_for_other_cofactors():
    spec = SimulationSpec(strips=3, photos=5, grid="dense", points_per_image=30, side_overlap=0.3)
    res = adjust(with_ap_set(simulate_block(spec).block, "ebner12"), AdjustOptions(cofactors="selected", **EXACT))
    ne, Q = res.precision.normal, res.cofactors
    Vinv = inv3(ne.V)
    ref = ne.observation_cofactors(Vinv, Q)
    ne.point_cofactors(Vinv, Q)
    other = Vinv.copy()  # equal values, another array: the kept terms do not apply
    np.testing.assert_allclose(ne.observation_cofactors(other, Q), ref, rtol=1e-11, atol=1e-13)


def _spd(n_img: int, g: int, seed: int) -> sp.csr_matrix:
    """An SPD matrix shaped like a reduced camera system: 6 × 6 image blocks on a strip graph, g dense rows."""
    rng = np.random.default_rng(seed)
    n = 6 * n_img + g
    a = np.zeros((n, n))
    for i in range(n_img):
        a[6 * i : 6 * i + 6, 6 * i : 6 * i + 6] = rng.normal(size=(6, 6)) / 2
        for j in (i + 1, i + 2, i + 7):
            if j < n_img:
                a[6 * i : 6 * i + 6, 6 * j : 6 * j + 6] = rng.normal(size=(6, 6))
    a[:, 6 * n_img :] = rng.normal(size=(n, g)) * 0.3
    a = a + a.T
    a += np.diag(np.abs(a).sum(axis=1) + 1.0)
    return sp.csr_matrix(np.triu(a))


def test_rows_of_the_camera_wide_unknowns_from_the_selected_inverse_equal_solves():
    n_img, g = 40, 12
    S = _spd(n_img, g, seed=5)
    full = S.toarray() + np.triu(S.toarray(), 1).T
    ref = np.linalg.inv(full)
    q = cofactor_matrix(S, upper=True, method="sparse", form="selected")
    assert q._full_tail >= g  # the dense rows are ordered last
    idx = np.arange(6 * n_img, 6 * n_img + g)
    fast = q.rows(idx)
    np.testing.assert_allclose(fast, ref[idx], rtol=1e-10, atol=1e-13 * np.abs(ref).max())
    q._lazy["tail"] = 0  # no full rows known: solves
    np.testing.assert_allclose(q.rows(idx), fast, rtol=1e-10, atol=1e-14 * np.abs(ref).max())
    np.testing.assert_allclose(q.rows([3, 6 * n_img + 1]), ref[[3, 6 * n_img + 1]], rtol=1e-9, atol=1e-13)


def test_full_row_tail_of_small_patterns():
    def tail(dense_lower):
        L = sp.csc_matrix(np.tril(dense_lower))
        L.sort_indices()
        return _full_row_tail(L.indptr, L.indices)

    arrow = np.eye(5)
    arrow[4, :] = 1.0  # the last row full
    assert tail(arrow) == 1
    arrow[3, :4] = 1.0
    assert tail(arrow) == 2
    arrow[3, 1] = 0.0  # column 1 lacks row 3: only the last row is full
    assert tail(arrow) == 1
    assert tail(np.eye(4)) == 0
    assert tail(np.ones((3, 3))) == 3


def test_scaled_selected_inverse_equals_the_scaled_dense_inverse():
    rng = np.random.default_rng(2)
    S = _spd(12, 3, seed=2).toarray()
    S = S + np.triu(S, 1).T
    L = sp.csc_matrix(np.linalg.cholesky(S))
    L.sort_indices()
    s = rng.uniform(0.5, 2.0, len(S))
    z = selected_inverse(L.indptr, L.indices, L.data, s)
    cols = np.repeat(np.arange(len(S)), np.diff(L.indptr))  # on the pattern of L
    ref = (s[:, None] * np.linalg.inv(S) * s[None, :])[L.indices, cols]
    np.testing.assert_allclose(z, ref, rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("chunk", [8192, 7])
def test_ap_point_cross_cofactors_from_the_blocks_equal_the_sparse_w_product(monkeypatch, chunk):
    """Also with chunks of 7 points (the camera-wide share one BLAS product per chunk)."""
    from orthoap.quality.statistics import ap_indices
    from orthoap.solve import kernels

    monkeypatch.setattr(kernels, "_CROSS_CHUNK", chunk)
    spec = SimulationSpec(strips=3, photos=6, grid="dense", points_per_image=40, side_overlap=0.3)
    res = adjust(with_ap_set(simulate_block(spec).block, "ebner12"), AdjustOptions(cofactors="selected", **EXACT))
    prec = res.precision
    rows = [i for _, _, i in ap_indices(res)]
    fast = prec.point_cross_cofactors(rows)
    qw = (prec.normal.W.T @ prec.Qcc.dense()[rows].T).T.reshape(len(rows), -1, 3)
    ref = -np.einsum("kpa,pab->kpb", qw, prec.Vinv)
    np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    assert prec.point_cross_cofactors(rows[:2]).shape == (2,) + ref.shape[1:]
    # by ranges of points (11: ranges that split the compiled loop's chunks and the two threads' shares)
    parts = list(prec.point_cross_chunks(rows, 11))
    assert [p0 for p0, _, _ in parts] == list(range(0, res.block.n_points, 11))
    np.testing.assert_allclose(np.concatenate([c for _, _, c in parts], axis=1), fast, rtol=1e-12, atol=0)
