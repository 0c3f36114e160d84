"""The compiled loops (``orthoap.solve.kernels``, ``orthoap.model.collinearity_loops``) against dense references.

The normal equations, the reduced system and the back substitution of ``linalg.BlockSchur`` are
compared with dense products of the design matrix of the generic path (``predict(jacobian=True)``
and ``weighted_jacobian``, plain numpy, no compiled code): U = JcᵀJc, W = JcᵀJp, V = JpᵀJp,
g = −Jᵀr, S = U + λ diag U − W (V + λ diag V)⁻¹ Wᵀ. The residual loop is compared with ``predict``
and the threaded runs with single-threaded ones.
"""

from dataclasses import replace

import numpy as np
import pytest

from orthoap import AdjustOptions, SimulationSpec, compiled, simulate_block, with_ap_set
from orthoap.model.collinearity import point_jacobian_csr, predict, weighted_jacobian
from orthoap.model.collinearity_loops import weighted_residuals
from orthoap.solve import kernels, linalg
from orthoap.solve.adjustment import _prepare


def _block(ap: str, cameras: int, seed: int = 3):
    sim = simulate_block(SimulationSpec(strips=2, photos=5, grid="dense", points_per_image=25, tilt_deg=2.0, seed=seed))
    b = with_ap_set(sim.block, ap)
    rng = np.random.default_rng(seed)
    cams = [
        replace(b.cameras[0], name=f"cam{j}", c=b.cameras[0].c + 0.2 * j, x0=0.01, y0=-0.02,
                ap_values=rng.normal(0.0, 0.03, b.cameras[0].ap.n))
        for j in range(cameras)
    ]  # fmt: skip
    X = b.X + rng.normal(0.0, 0.5, b.X.shape)  # away from the solution: residuals well above zero
    return b.replace(cameras=cams, image_camera=np.arange(b.n_images) % cameras, X=X)


def _generic(block, options: AdjustOptions, eo: bool = True):
    """(structure, A, B, cams, r, dense Jc, dense Jp) by the numpy path."""
    b, lay, _, w = _prepare(block, options)
    pred = predict(b, jacobian=True)
    r = (pred.xy - b.obs_xy) * w.obs
    Jc, A, cams = weighted_jacobian(pred, b, eo, lay.io_offset, lay.ap_offset, w.obs, lay.n)
    B = pred.d_point * w.obs[:, :, None]
    Jp = point_jacobian_csr(B, b.obs_point, b.n_points)
    n_glob = lay.n - 6 * b.n_images * eo
    st = linalg.schur_structure(b.obs_image, b.obs_point, b.n_images, b.n_points, n_glob, eo)
    return st, A, B, cams, r, Jc.toarray(), Jp.toarray()


CASES = {
    "ebner12, one camera, c x0 y0": ("ebner12", 1, AdjustOptions(refine_interior=True)),
    "grun44, one camera": ("grun44", 1, AdjustOptions()),
    "no APs, c x0 y0": ("none", 1, AdjustOptions(refine_interior=True)),
    "ebner12, two cameras (packed rows)": ("ebner12", 2, AdjustOptions()),
    "no camera-wide unknowns": ("none", 1, AdjustOptions()),
}


@pytest.fixture(params=list(CASES), scope="module")
def case(request):
    ap, ncam, opt = CASES[request.param]
    st, A, B, cams, r, Jc, Jp = _generic(_block(ap, ncam), opt)
    return linalg.BlockSchur(st, A, B, cams, r), Jc, Jp, r.ravel()


def _close(a, b, rtol=1e-11):
    assert np.shape(a) == np.shape(b)
    scale = max(np.abs(b).max(initial=0.0), 1e-300)
    np.testing.assert_allclose(a, b, rtol=0, atol=rtol * scale)


def test_normal_blocks_equal_the_dense_products(case):
    bs, Jc, Jp, r = case
    n, m, g = bs.st.n_img, bs.st.n_pt, bs.st.n_glob
    U, W, V = Jc.T @ Jc, Jc.T @ Jp, Jp.T @ Jp
    ne = 6 * n
    _close(bs.Uee, np.stack([U[6 * i : 6 * i + 6, 6 * i : 6 * i + 6] for i in range(n)]))
    _close(bs.Ueg, U[:ne, ne:].reshape(n, 6, g))
    if g:
        _close(bs.Ugg, U[ne:, ne:])
    _close(bs.V, np.stack([V[3 * p : 3 * p + 3, 3 * p : 3 * p + 3] for p in range(m)]))
    _close(bs.w_sparse().toarray(), W)
    _close(bs.u_sparse().toarray(), U)
    _close(bs.gc, -Jc.T @ r)
    _close(bs.gp.ravel(), -Jp.T @ r)
    assert np.abs(bs.Ueg).max() > 0 if g else True  # the camera-wide part is not trivially zero


@pytest.mark.parametrize("lam", [0.0, 0.3])
def test_reduced_system_and_back_substitution_equal_the_dense_ones(case, lam):
    bs, Jc, Jp, r = case
    U, W, V = Jc.T @ Jc, Jc.T @ Jp, Jp.T @ Jp
    Ul = U + lam * np.diag(np.diag(U))
    Vl = V + lam * np.diag(np.diag(V))
    Vi = np.linalg.inv(Vl)
    gc, gp = -Jc.T @ r, -Jp.T @ r
    S_ref = Ul - W @ Vi @ W.T
    S, rhs = bs.reduced(lam, bs.vinv(lam))
    S = S.toarray()
    _close(np.triu(S), np.triu(S_ref), 1e-10)
    _close(rhs, gc - W @ Vi @ gp, 1e-10)
    dc = np.random.default_rng(1).normal(size=len(gc))
    _close(bs.back(dc, bs.vinv(lam)).ravel(), Vi @ (gp - W.T @ dc), 1e-10)


def test_design_matrix_product_equals_the_dense_one(case):
    """``jc_dot`` (the compiled image rows plus the camera-wide rows) is the dense Jc times a vector."""
    bs, Jc, Jp, r = case
    dc = np.random.default_rng(2).normal(size=Jc.shape[1])
    _close(bs.jc_dot(dc), Jc @ dc, 1e-12)


def test_compiled_inverses_equal_the_numpy_ones_bit_for_bit():
    """``kernels.inverses3`` repeats ``inv3``'s cofactor formulas: the same bits, and V⁻¹ V = I; a matrix that
    is not positive definite sends the whole set to ``np.linalg.inv``."""
    rng = np.random.default_rng(4)
    M = rng.normal(size=(5000, 3, 3))
    V = M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(3)
    fast = kernels.inverses3(V)
    assert np.array_equal(fast, linalg._inv3_numpy(V))
    np.testing.assert_allclose(fast @ V, np.broadcast_to(np.eye(3), V.shape), atol=1e-8)
    assert np.array_equal(linalg.inv3(V), fast)
    V[17] = np.diag([1.0, -1.0, 1.0])
    assert kernels.inverses3(V) is None
    np.testing.assert_allclose(linalg.inv3(V), np.linalg.inv(V), rtol=1e-12, atol=1e-12)


def test_residual_loop_equals_predict():
    for ap, ncam in (("grun44", 1), ("ebner12", 2), ("none", 1)):
        b, _, _, w = _prepare(_block(ap, ncam), AdjustOptions())
        ref = (predict(b).xy - b.obs_xy) * w.obs
        _close(weighted_residuals(b, w.obs), ref, 1e-13)
        assert np.abs(ref).max() > 1e-3


def test_threads_give_the_single_thread_result(monkeypatch):
    st, A, B, cams, r, _, _ = _generic(_block("ebner12", 1), AdjustOptions(refine_interior=True))
    two = linalg.BlockSchur(st, A, B, cams, r)
    S2, rhs2 = two.reduced(0.1, two.vinv(0.1))
    monkeypatch.setattr(kernels, "workers", lambda: 1)
    one = linalg.BlockSchur(st, A, B, cams, r)
    S1, rhs1 = one.reduced(0.1, one.vinv(0.1))
    for f in ("Uee", "Ueg", "Ugg", "V", "gp", "Wg", "gc", "WeT"):
        _close(getattr(two, f), getattr(one, f), 1e-14)
    _close(S2.toarray(), S1.toarray(), 1e-14)
    _close(rhs2, rhs1, 1e-14)


def test_threads_follow_omp_num_threads(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert compiled.workers() == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "")
    assert 1 <= compiled.workers() <= 2


def test_balanced_ranges_cover_every_segment_once():
    starts = np.concatenate([[0], np.cumsum(np.random.default_rng(2).integers(0, 9, 101))])
    for parts in (1, 2, 3, 7):
        rr = compiled.balanced_ranges(starts, parts)
        assert rr[0][0] == 0 and rr[-1][1] == 101 and all(a[1] == b[0] for a, b in zip(rr, rr[1:]))
        assert len(rr) <= parts and all(a < b for a, b in rr)
    assert compiled.even_ranges(10, 3) == [(0, 4), (4, 8), (8, 10)]
    assert compiled.each_range(lambda a, b: b - a, [(0, 3), (3, 5)]) == [3, 2]
