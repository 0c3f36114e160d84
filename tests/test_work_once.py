"""Work done once (issue 14): the light variance-component estimates, the control points' covariances
and the one-pass TS ratios equal the full computations they replace; the special functions give
scipy.stats's p-values.

References: ``vce.group_estimates`` (every observation's redundancy number), ``AdjustmentResult.point_cov``
(the covariance of the whole block) and a per-sub-area z-vector loop (the former ``_mean_variance_ratio``).
"""

from __future__ import annotations

import numpy as np
import pytest

from orthoap.adapters.colmap import read_reconstruction
from orthoap.adapters.gcp import read_ground_control
from orthoap.adapters.georef import GeorefOptions, georeference
from orthoap.adapters.synthetic import DroneSpec, drone_project
from orthoap.quality.adaptive import with_ap_set
from orthoap.quality.statistics import _mean_variance_ratios, _sub_areas, redundancy_numbers
from orthoap.quality.vce import (
    _with_control_covariance,
    estimate_variance_components,
    group_estimates,
    group_masks,
    light_group_estimates,
)
from orthoap.solve.adjustment import AdjustOptions, adjust


@pytest.fixture(scope="module")
def adjusted(tmp_path_factory):
    p = drone_project(tmp_path_factory.mktemp("once"), DroneSpec(strips=3, photos=8, n_targets=10, seed=3))
    gc = read_ground_control(p.gcp)
    blk = georeference(read_reconstruction(p.model), gc, GeorefOptions(check_names=tuple(p.check))).block
    blk = with_ap_set(blk, "ebner12")
    # to a zero step: the precision (from the state one step back, REUSE_STEP_SIGMA) is then the final state's,
    # where the generic normal equations below are built
    return blk, adjust(blk, AdjustOptions(step_sigma_tol=0.0, ftol=0.0, step_tol=0.0))


def test_light_estimates_equal_the_full_ones(adjusted):
    blk, res = adjusted
    masks = group_masks(blk)
    assert {"tie points", "control marks", "control plan", "control height"} <= set(masks)
    full = group_estimates(res, masks)
    light, qpp = light_group_estimates(res, masks, res.precision.normal, res.precision.Vinv, res.cofactors.dot)
    assert list(light) == list(full)
    for g in full:
        np.testing.assert_allclose(light[g], full[g], rtol=1e-11, atol=1e-11, err_msg=g)
    cp = blk.control_point
    np.testing.assert_allclose(qpp * res.sigma0**2, res.point_cov[cp], rtol=1e-10, atol=1e-14)


def test_light_estimates_of_the_generic_normal_equations(adjusted, monkeypatch):
    """The generic sparse form's few_cofactors (dense design rows) gives the block form's figures."""
    import orthoap.solve.normal_equations as neq
    from orthoap.solve.linalg import inv3

    blk, res = adjusted
    masks = group_masks(blk)
    full = group_estimates(res, masks)
    monkeypatch.setattr(neq, "structured", lambda *a: False)
    generic = neq.build_normal_equations(res.block, res.layout, neq.observation_weights(res.block, res.sigma_ref))
    assert isinstance(generic, neq.SparseNormalEquations)
    light, qpp = light_group_estimates(res, masks, generic, inv3(generic.V), res.cofactors.dot)
    for g in full:
        np.testing.assert_allclose(light[g], full[g], rtol=1e-9, atol=1e-9, err_msg=g)
    np.testing.assert_allclose(qpp * res.sigma0**2, res.point_cov[blk.control_point], rtol=1e-8, atol=1e-14)


def test_control_covariance_only_result(adjusted):
    blk, res = adjusted
    masks = group_masks(blk)
    _, qpp = light_group_estimates(res, masks, res.precision.normal, res.precision.Vinv, res.cofactors.dot)
    slim = _with_control_covariance(res, qpp)
    cp = blk.control_point
    assert slim.precision.normal is None and slim.cofactors is None
    np.testing.assert_allclose(slim.point_cov[cp], res.point_cov[cp], rtol=1e-10, atol=1e-14)
    others = np.setdiff1d(np.arange(blk.n_points), cp)
    assert np.all(np.isnan(slim.point_cov[others]))


def test_vce_rounds_keep_their_figures(adjusted):
    blk, _ = adjusted
    vc = estimate_variance_components(blk)
    assert vc.result.cofactors is not None and vc.result.point_cov is not None  # the last round: full
    r = redundancy_numbers(vc.result)
    tie = next(g for g in vc.groups if g["group"] == "tie points")
    assert tie["redundancy"] == pytest.approx(float(np.sum(r[group_masks(blk)["tie points"]])), rel=1e-12)


def _ratio_loop(res, cell, n_cells, r):
    """The former per-sub-area computation: one z vector and one solve per sub-area and axis."""
    ne, blk = res.precision.normal, res.block
    out = np.full((n_cells, 2), np.nan)
    for c in range(n_cells):
        sel = np.flatnonzero(cell == c)
        for axis in range(2):
            d = blk.obs_sigma[sel, axis] / res.sigma_ref
            z = np.zeros(2 * blk.n_obs)
            z[2 * sel + axis] = d
            p = ne.Jp.T @ z
            vp = np.einsum("pab,pb->pa", res.precision.Vinv, p.reshape(-1, 3)).ravel()
            y = ne.Jc.T @ z - ne.W @ vp
            q = z @ z - y @ res.cofactors.dot(y) - p @ vp
            out[c, axis] = np.sum(r[sel, axis] * d**2) / q if q > 0 else np.nan
    return out


def test_ts_ratios_in_one_pass_equal_the_loop(adjusted):
    _, res = adjusted
    r = redundancy_numbers(res)
    cell = _sub_areas(res, 3)
    np.testing.assert_allclose(_mean_variance_ratios(res, cell, 9, r), _ratio_loop(res, cell, 9, r), rtol=1e-10)


def test_special_functions_give_the_stats_p_values():
    from scipy import special, stats

    for t, dof in ((0.3, 1000), (2.5, 172988), (5.0, 37), (0.0, 10)):
        assert 2 * special.stdtr(float(dof), -abs(t)) == 2 * stats.t.sf(abs(t), dof)
    for F, m, r in ((0.5, 12, 172988), (3.0, 44, 1000), (0.0, 3, 5)):
        assert special.fdtrc(float(m), float(r), F) == stats.f.sf(F, m, r)
    for alpha in (0.001, 0.05):
        assert special.chdtri(2.0, alpha) == stats.chi2.isf(alpha, 2)


def test_first_round_is_slim_when_not_last(adjusted):
    blk, _ = adjusted
    vc = estimate_variance_components(blk)
    if len(vc.rounds) > 1:
        assert vc.first.precision.normal is None and vc.first.cofactors is None
        cp = blk.control_point
        assert np.all(np.isfinite(vc.first.point_cov[cp]))


def _two_forms(monkeypatch, cameras):
    """A small block's block-structured and generic normal equations (several cameras: camera-wide columns)."""
    from dataclasses import replace

    import orthoap.solve.normal_equations as neq
    from orthoap import SimulationSpec, simulate_block
    from orthoap.solve.adjustment import _prepare

    sim = simulate_block(SimulationSpec(strips=2, photos=5, grid="dense", points_per_image=25, tilt_deg=2.0, seed=4))
    b = with_ap_set(sim.block, "ebner12")
    rng = np.random.default_rng(4)
    cams = [
        replace(b.cameras[0], name=f"cam{j}", ap_values=rng.normal(0, 0.03, b.cameras[0].ap.n)) for j in range(cameras)
    ]
    b = b.replace(cameras=cams, image_camera=np.arange(b.n_images) % cameras)
    blk, lay, sref, w = _prepare(b, AdjustOptions())
    block_ne = neq.build_normal_equations(blk, lay, w)
    assert isinstance(block_ne, neq.BlockNormalEquations)
    monkeypatch.setattr(neq, "structured", lambda *a: False)
    generic = neq.build_normal_equations(blk, lay, w)
    return blk, lay, block_ne, generic


@pytest.mark.parametrize("cameras", [1, 2])
def test_light_cofactors_of_the_blocks_equal_the_dense_form(monkeypatch, cameras):
    """H = Zᵀ M Z + the point-local terms holds for any symmetric M in place of Qcc: the block form (point by
    point, on each point's rows) against the generic form's dense design rows, H whole (cross terms too)."""
    from orthoap.solve.linalg import inv3

    blk, lay, block_ne, generic = _two_forms(monkeypatch, cameras)
    rng = np.random.default_rng(4)
    Vinv = inv3(block_ne.V)
    M = rng.normal(size=(lay.n, lay.n))
    M = M @ M.T / lay.n

    def qdot(z):
        return M @ z

    pts = np.array([3, 17, 40, blk.n_points - 1])
    obs = np.flatnonzero(np.isin(blk.obs_point, pts[:3]))[::2]  # some observations of three of them
    lc = block_ne.light_cofactors(Vinv, qdot, obs, pts)
    ref = generic.light_cofactors(inv3(generic.V), qdot, obs, pts)
    assert lc.H.shape == (2 * len(obs) + 3 * len(pts),) * 2
    np.testing.assert_allclose(lc.H, ref.H, rtol=1e-10, atol=1e-12 * np.abs(ref.H).max())
    np.testing.assert_allclose(lc.QZ, ref.QZ, rtol=1e-10, atol=1e-12 * np.abs(ref.QZ).max())
    h, Qpp = lc.few()
    bb = block_ne.blocks.B[obs]
    bvb = np.einsum("oac,oac->oa", np.matmul(bb, Vinv[blk.obs_point[obs]]), bb)
    assert np.abs(h - bvb).max() > 1e-6 * np.abs(h).max()  # the camera-side term is not negligible here
    k2 = 2 * len(obs)
    assert np.abs(lc.H[:k2, k2:]).max() > 1e-6 * np.abs(lc.H).max()  # nor are the cross terms


def test_light_cofactors_equal_the_dense_inverse(monkeypatch):
    """H = L N⁻¹ Lᵀ against the textbook: N assembled dense from U, W, V and inverted whole; the step of
    −Lᵀ y against N⁻¹ applied to the same right-hand side."""
    import scipy.sparse as sp

    from orthoap.solve.light_rows import light_step
    from orthoap.solve.linalg import inv3

    blk, lay, block_ne, generic = _two_forms(monkeypatch, 1)
    m = blk.n_points
    V = sp.block_diag(list(generic.V)).toarray()
    W = generic.W.toarray()
    N = np.block([[generic.U.toarray(), W], [W.T, V]])
    Ninv = np.linalg.inv(N)
    n = lay.n
    Qcc = Ninv[:n, :n]
    pts = np.array([5, 22, m - 2])
    obs = np.flatnonzero(np.isin(blk.obs_point, pts))
    rows = np.stack([2 * obs, 2 * obs + 1], axis=1).ravel()
    L = np.vstack(
        [
            np.hstack([generic.Jc[rows].toarray(), generic.Jp[rows].toarray()]),
            np.hstack([np.zeros((3 * len(pts), n)), np.eye(3 * m)[(3 * pts[:, None] + np.arange(3)).ravel()]]),
        ]
    )
    lc = block_ne.light_cofactors(inv3(block_ne.V), lambda z: Qcc @ z, obs, pts)
    ref = L @ Ninv @ L.T
    np.testing.assert_allclose(lc.H, ref, rtol=1e-7, atol=1e-9 * np.abs(ref).max())
    y = np.random.default_rng(1).normal(size=len(ref))
    x = Ninv @ (-L.T @ y)
    gen = generic.light_cofactors(inv3(generic.V), lambda z: Qcc @ z, obs, pts)
    for cof, ne in ((lc, block_ne), (gen, generic)):
        dc, dp = light_step(cof, y, ne.back, inv3(ne.V), m)
        np.testing.assert_allclose(np.concatenate([dc, dp.ravel()]), x, rtol=1e-7, atol=1e-9 * np.abs(x).max())


def test_later_steps_keep_the_undamped_factor(adjusted):
    """After a step at low damping the loop takes the Gauss-Newton step, and keeps its factor of the undamped
    reduced matrix for the precision: S⁻¹ from it against S assembled dense from the normal equations the
    precision holds, and inverted whole."""
    from orthoap.solve.normal_equations import undamped_reduced

    blk, _ = adjusted
    res = adjust(blk, AdjustOptions(covariance=False))
    assert res.iterations >= 2
    prec = res.precision
    assert prec.checked is not None and prec.normal is not None
    f, s = prec.checked[1]
    S = undamped_reduced(prec.normal)[0].toarray()
    S = np.triu(S) + np.triu(S, 1).T if prec.normal.upper else S
    b = np.random.default_rng(4).normal(size=(len(S), 3))
    want = np.linalg.solve(S, b)
    np.testing.assert_allclose(s[:, None] * f.solve(s[:, None] * b), want, rtol=1e-8, atol=1e-10 * np.abs(want).max())


def test_vce_first_round_factorises_once_less_with_the_same_figures(adjusted, monkeypatch):
    """The first VCE round re-uses the adjustment's last undamped factor: one factorisation fewer than
    when it factorises the reduced matrix itself, and the same factors and σ̂ to 1e-9."""
    from dataclasses import replace

    import orthoap.quality.vce as vce
    import orthoap.solve.linalg as linalg

    blk, _ = adjusted
    count = {"n": 0}
    real_init = linalg.Factor.__init__

    def counting(self, *a, **k):
        count["n"] += 1
        real_init(self, *a, **k)

    monkeypatch.setattr(linalg.Factor, "__init__", counting)
    kept = estimate_variance_components(blk)
    n_kept = count["n"]
    real_adjust = vce.adjust

    def without_factor(*a, **k):
        res = real_adjust(*a, **k)
        if res.precision is not None and res.precision.checked is not None:
            res = replace(res, precision=replace(res.precision, checked=None))
        return res

    monkeypatch.setattr(vce, "adjust", without_factor)
    count["n"] = 0
    again = estimate_variance_components(blk)
    assert n_kept == count["n"] - 1
    assert len(kept.rounds) == len(again.rounds)
    for a, b in zip(kept.rounds, again.rounds):
        assert a["factors"] == pytest.approx(b["factors"], rel=1e-9)
    for a, b in zip(kept.groups, again.groups):
        assert a["group"] == b["group"] and (a["sigma_hat"] is None) == (b["sigma_hat"] is None)
        if a["sigma_hat"] is not None:  # groups with too small a redundancy share are not estimated
            assert a["sigma_hat"] == pytest.approx(b["sigma_hat"], rel=1e-9)
