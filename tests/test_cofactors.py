"""The selected inverse (Takahashi on the pattern of the factor) against the dense inverse."""

import numpy as np
import pytest
import scipy.sparse as sp

from orthoap import AdjustOptions, SimulationSpec, adjust, covariance, linalg, simulate_block, with_ap_set
from orthoap.quality.adaptive import estimate_correlations
from orthoap.quality.statistics import ap_table, f_test, orientation_table, redundancy_numbers, ts_test
from orthoap.solve.cofactors import PatternError, SelectedCofactors, cofactor_matrix, selected_inverse
from orthoap.solve.linalg import inv3
from orthoap.solve.normal_equations import BlockNormalEquations

BACKENDS = ["supernodal"] + (["cholmod"] if linalg.HAVE_CHOLMOD else [])


def _spd(n_img: int, g: int, seed: int) -> sp.csr_matrix:
    """An SPD matrix shaped like a reduced camera system: 6 × 6 image blocks on a strip graph, g dense rows."""
    rng = np.random.default_rng(seed)
    n = 6 * n_img + g
    a = np.zeros((n, n))
    for i in range(n_img):
        a[6 * i : 6 * i + 6, 6 * i : 6 * i + 6] = rng.normal(size=(6, 6)) / 2
        for j in (i + 1, i + 2, i + 7):  # neighbours along and across strips
            if j < n_img:
                b = rng.normal(size=(6, 6))
                a[6 * i : 6 * i + 6, 6 * j : 6 * j + 6] = b
    a[:, 6 * n_img :] = rng.normal(size=(n, g)) * 0.3
    a = a + a.T
    a += np.diag(np.abs(a).sum(axis=1) + 1.0)  # diagonally dominant
    return sp.csr_matrix(np.triu(a))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("g", [0, 12])
def test_selected_inverse_equals_dense_on_the_pattern(monkeypatch, backend, g):
    S = _spd(40, g, seed=g)
    full = S.toarray()
    full = full + np.triu(full, 1).T
    ref = np.linalg.inv(full)
    if backend == "supernodal":
        monkeypatch.setattr(linalg, "HAVE_CHOLMOD", False)
    q = cofactor_matrix(S, upper=True, method="sparse", form="selected")
    assert isinstance(q, SelectedCofactors)
    assert q.factor.method == backend
    # every stored entry, mapped back through the permutation
    cols = np.repeat(np.arange(q.n), np.diff(q.indptr))
    i, j = q.perm[q.indices], q.perm[cols]
    np.testing.assert_allclose(q.data, ref[i, j], rtol=1e-10, atol=1e-13 * np.abs(ref).max())
    # the pattern holds every entry of S
    r, c = np.nonzero(full)
    np.testing.assert_allclose(q.take(r, c), ref[r, c], rtol=1e-10, atol=1e-13 * np.abs(ref).max())
    np.testing.assert_allclose(q.diagonal(), np.diag(ref), rtol=1e-10)
    im = np.arange(40)
    blocks = ref[6 * im[:, None, None] + np.arange(6)[None, :, None], 6 * im[:, None, None] + np.arange(6)]
    np.testing.assert_allclose(q.image_blocks(im, im), blocks, rtol=1e-10, atol=1e-13)
    rows = q.rows([0, q.n - 1])
    np.testing.assert_allclose(rows, ref[[0, q.n - 1]], rtol=1e-9, atol=1e-13)
    y = np.random.default_rng(1).normal(size=q.n)
    np.testing.assert_allclose(q.dot(y), ref @ y, rtol=1e-9, atol=1e-12)


def test_entry_off_the_pattern_is_refused():
    S = _spd(30, 0, seed=3)
    q = cofactor_matrix(S, upper=True, method="sparse", form="selected")
    with pytest.raises(PatternError):
        q.take(np.array([0]), np.array([6 * 29]))  # images 0 and 29 share nothing: not in L's pattern


def test_selected_inverse_of_a_diagonal_and_a_dense_factor():
    """Two extremes: one column per supernode (diagonal) and one supernode (dense lower triangle)."""
    d = np.array([4.0, 9.0, 16.0])
    L = sp.csc_matrix(np.diag(np.sqrt(d)))
    np.testing.assert_allclose(selected_inverse(L.indptr, L.indices, L.data), 1 / d)
    a = np.array([[4.0, 2.0, 0.4], [2.0, 5.0, 1.0], [0.4, 1.0, 3.0]])
    L = sp.csc_matrix(np.linalg.cholesky(a))
    L.sort_indices()
    z = sp.csc_matrix((selected_inverse(L.indptr, L.indices, L.data), L.indices, L.indptr), shape=(3, 3)).toarray()
    np.testing.assert_allclose(z, np.tril(np.linalg.inv(a)), rtol=1e-12, atol=1e-15)


@pytest.fixture(scope="module")
def pair():
    sim = simulate_block(SimulationSpec(strips=3, photos=8, grid="dense", points_per_image=60, side_overlap=0.3))
    blk = with_ap_set(sim.block, "ebner12")
    dense = adjust(blk, AdjustOptions(cofactors="dense"))
    sel = adjust(blk, AdjustOptions(cofactors="selected"))
    return dense, sel


def test_statistics_agree_between_the_two_forms(pair):
    dense, sel = pair
    assert isinstance(sel.cofactors, SelectedCofactors)
    np.testing.assert_allclose(sel.point_cov, dense.point_cov, rtol=1e-8, atol=1e-10 * np.abs(dense.point_cov).max())
    a, b = ap_table(dense), ap_table(sel)
    np.testing.assert_allclose([r["sigma"] for r in b], [r["sigma"] for r in a], rtol=1e-9)
    np.testing.assert_allclose([r["max_corr"] for r in b], [r["max_corr"] for r in a], rtol=1e-7)
    assert [r["max_corr_with"] for r in b] == [r["max_corr_with"] for r in a]
    oa, ob = orientation_table(dense), orientation_table(sel)
    np.testing.assert_allclose(ob["sigma_C"], oa["sigma_C"], rtol=1e-9)
    np.testing.assert_allclose(ob["sigma_opk_arcmin"], oa["sigma_opk_arcmin"], rtol=1e-9)
    assert f_test(sel)["F"] == pytest.approx(f_test(dense)["F"], rel=1e-9)
    np.testing.assert_allclose(redundancy_numbers(sel), redundancy_numbers(dense), rtol=1e-7, atol=1e-8)
    assert ts_test(sel)["all"] == pytest.approx(ts_test(dense)["all"], rel=1e-7)
    ca, cb = estimate_correlations(dense), estimate_correlations(sel)
    assert cb["max_ap_ap"]["value"] == pytest.approx(ca["max_ap_ap"]["value"], rel=1e-7)
    np.testing.assert_allclose(sel.Qcc, dense.Qcc, rtol=1e-8, atol=1e-10 * np.abs(dense.Qcc).max())


def test_covariance_as_a_separate_call_equals_the_one_in_adjust(pair):
    dense, _ = pair
    blk = with_ap_set(
        simulate_block(SimulationSpec(strips=3, photos=8, grid="dense", points_per_image=60, side_overlap=0.3)).block,
        "ebner12",
    )
    opt = AdjustOptions(cofactors="dense", covariance=False)
    bare = adjust(blk, opt)
    assert bare.cofactors is None and bare.point_cov is None  # precision: at most the normal equations, not inverted
    assert bare.sigma0 == pytest.approx(dense.sigma0, rel=1e-12)
    full = covariance(bare, opt)
    np.testing.assert_allclose(full.point_cov, dense.point_cov, rtol=1e-8, atol=1e-10 * np.abs(dense.point_cov).max())
    np.testing.assert_allclose(full.Qcc, dense.Qcc, rtol=1e-8, atol=1e-10 * np.abs(dense.Qcc).max())
    assert [r["sigma"] for r in ap_table(full)] == pytest.approx([r["sigma"] for r in ap_table(dense)], rel=1e-9)


# Iterate until the step is zero at rounding level: the precision's normal equations (of the state one step back,
# REUSE_STEP_SIGMA) are then those of the final state, where the references are built.
EXACT = {"step_sigma_tol": 0.0, "ftol": 0.0, "step_tol": 0.0}


def _generic_residual_cofactors(res):
    """I − a Qxx aᵀ from the generic sparse normal equations (their own Jacobian) at ``res``'s solution."""
    import orthoap.solve.normal_equations as neq

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(neq, "structured", lambda *a: False)
        ne = neq.build_normal_equations(res.block, res.layout, neq.observation_weights(res.block, res.sigma_ref))
    assert isinstance(ne, neq.SparseNormalEquations)
    return np.eye(2) - ne.observation_cofactors(inv3(ne.V), res.cofactors)


@pytest.mark.parametrize(
    "aps,interior,control",
    [("none", False, "perimeter"), ("ebner12", True, "perimeter"), ("grun44", False, "dense")],
)
def test_block_residual_cofactors_equal_the_generic_ones(aps, interior, control):
    """Q_vv from the Qcc blocks each observation touches equals I − A Qxx Aᵀ from the full Qcc."""
    from orthoap.quality.statistics import residual_cofactors

    spec = SimulationSpec(strips=3, photos=6, grid="dense", points_per_image=40, side_overlap=0.3, control=control)
    blk = with_ap_set(simulate_block(spec).block, aps)
    if control == "dense":  # weighted control as well as fixed
        cs = blk.control_sigma.copy()
        cs[1::2][cs[1::2] == 0] = 0.05
        blk = blk.replace(control_sigma=cs)
    res = adjust(blk, AdjustOptions(refine_interior=interior, cofactors="selected", **EXACT))
    assert isinstance(res.precision.normal, BlockNormalEquations)
    fast = residual_cofactors(res)
    ref = _generic_residual_cofactors(res)
    np.testing.assert_allclose(fast, ref, rtol=1e-8, atol=1e-8)  # entries ≤ 1; IO + APs free: cancellation ~1e-9
    r = np.diagonal(fast, axis1=1, axis2=2)
    assert np.all((r > -1e-8) & (r < 1 + 1e-8))  # rounding: some x redundancies are ~1e-9 here


def test_two_cameras_block_residual_cofactors_and_point_covariances():
    """Two cameras with their own AP sets (the generic Jacobian, dense camera rows packed by value)."""
    import dataclasses

    from orthoap.quality.statistics import residual_cofactors

    spec = SimulationSpec(strips=3, photos=6, grid="dense", points_per_image=40, side_overlap=0.3)
    blk = with_ap_set(simulate_block(spec).block, "ebner12")
    cams = [blk.cameras[0], dataclasses.replace(blk.cameras[0], name="cam2")]
    blk = blk.replace(cameras=cams, image_camera=(np.arange(blk.n_images) % 2).astype(np.int64))
    sel = adjust(blk, AdjustOptions(cofactors="selected", refine_interior=True, **EXACT))
    dense = adjust(blk, AdjustOptions(cofactors="dense", refine_interior=True, **EXACT))
    assert len(sel.precision.normal.blocks.cams) == 2
    np.testing.assert_allclose(residual_cofactors(sel), _generic_residual_cofactors(dense), rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(sel.point_cov, dense.point_cov, rtol=1e-7, atol=1e-9 * np.abs(dense.point_cov).max())


def test_precision_one_step_back_equals_the_final_states(monkeypatch):
    """A converged adjustment's precision comes from the normal equations before its last step (one build
    fewer) when that step moved no unknown by more than ``REUSE_STEP_SIGMA`` σ (0.1; a last step above the
    default step_sigma_tol of 0.01, so a real one); it equals the final state's to 1e-5."""
    import orthoap.solve.adjustment as adj
    from orthoap.quality.statistics import residual_cofactors

    spec = SimulationSpec(strips=3, photos=6, grid="dense", points_per_image=40, side_overlap=0.3)
    blk = with_ap_set(simulate_block(spec).block, "ebner12")
    builds = []
    real = adj.build_normal_equations
    monkeypatch.setattr(adj, "build_normal_equations", lambda *a, **k: builds.append(1) or real(*a, **k))
    # Stop on the step of about 0.05 σ, not on a rounding-level one after it (whether that one is accepted
    # is the cost's last bit), and reuse up to there: the two states then differ by a real step.
    assert adj.REUSE_STEP_SIGMA == 0.1
    res = adjust(blk, AdjustOptions(cofactors="selected", step_sigma_tol=0.1))
    assert res.success and 0.01 < res.history[-1]["step_sigma"] <= adj.REUSE_STEP_SIGMA
    assert len(builds) == res.iterations  # one per iteration: none at the final state
    again = covariance(res.__class__(**{**res.__dict__, "precision": None}))  # built at the final state
    np.testing.assert_allclose(res.point_cov, again.point_cov, rtol=1e-5, atol=1e-7 * np.abs(again.point_cov).max())
    np.testing.assert_allclose(residual_cofactors(res), residual_cofactors(again), rtol=1e-5, atol=1e-6)
    assert not np.array_equal(res.point_cov, again.point_cov)  # two states: the comparison is not trivial
