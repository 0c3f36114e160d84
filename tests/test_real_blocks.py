"""Real-block machinery on simulated drone blocks with known truth: VCE, control fit, LOO, AP ground effect,
the stopping rule and the exact similarity part of a step.

References: the simulation's true σ (VCE), explicit re-adjustments (LOO, ground effect), a run with a 100×
tighter stopping rule (stopping), exact rotations (step).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from orthoap.adapters.colmap import read_reconstruction
from orthoap.adapters.gcp import read_ground_control
from orthoap.adapters.georef import GeorefOptions, georeference
from orthoap.adapters.synthetic import DroneSpec, drone_project
from orthoap.model.rotation import exp_so3, matrix_from_opk
from orthoap.quality.adaptive import with_ap_set
from orthoap.quality.ap_effect import ground_shifts
from orthoap.quality.control_fit import control_fit
from orthoap.quality.cross_validation import cross_validate
from orthoap.quality.statistics import ap_indices
from orthoap.quality.vce import estimate_variance_components
from orthoap.solve.adjustment import AdjustOptions, adjust
from orthoap.solve.step import apply_pose_step, similarity_of_displacements
from orthoap.workflows.analysis import AnalysisOptions, analyse

TRUE_TIE, TRUE_MARK = 0.8, 0.4  # px
CTL_XY, CTL_Z = 0.02, 0.05  # m: the errors put on the control coordinates


def _project(tmp: Path, seed: int = 0, **kw):
    spec = DroneSpec(strips=3, photos=8, noise_px=TRUE_TIE, mark_noise_px=TRUE_MARK, n_targets=10, seed=seed, **kw)
    p = drone_project(tmp / f"s{seed}", spec)
    return p, read_reconstruction(p.model), read_ground_control(p.gcp)


def _block(p, rec, gc, noisy_control: bool = True, **georef):
    b = georeference(rec, gc, GeorefOptions(check_names=tuple(p.check), **georef)).block
    if noisy_control:  # targets surveyed with 2 cm in plan, 5 cm in height (the file holds the truth)
        rng = np.random.default_rng(99)
        err = rng.normal(0.0, [CTL_XY, CTL_XY, CTL_Z], b.control_xyz.shape)
        b = b.replace(control_xyz=b.control_xyz + err)
    return b


@pytest.fixture(scope="module")
def drone(tmp_path_factory):
    p, rec, gc = _project(tmp_path_factory.mktemp("drone"))
    return p, rec, gc, _block(p, rec, gc)


def test_vce_recovers_tie_and_mark_sigma(tmp_path):
    ratios = {"tie points": [], "control marks": []}
    for seed in range(5):
        p, rec, gc = _project(tmp_path, seed)
        vc = estimate_variance_components(_block(p, rec, gc, noisy_control=False))
        assert vc.converged
        got = {g["group"]: g for g in vc.groups}
        for group, truth in (("tie points", TRUE_TIE), ("control marks", TRUE_MARK)):
            g = got[group]
            assert g["sigma_apriori"] == (0.5 if group == "tie points" else 1.0)
            assert abs(g["sigma_hat"] - truth) <= 3.0 * g["sigma_of_sigma_hat"], (seed, g)
            ratios[group].append(g["sigma_hat"] / truth)
    for group, r in ratios.items():
        assert abs(np.mean(r) - 1.0) <= 0.10, (group, r)


def test_control_fit_names_a_wrong_target(drone):
    _, _, _, b = drone
    b = b.replace(control_sigma=np.tile([CTL_XY, CTL_XY, CTL_Z], (len(b.control_point), 1)))
    xyz = b.control_xyz.copy()
    xyz[1, 0] += 0.6  # a 0.6 m error in X of the second control target
    res = adjust(b.replace(control_xyz=xyz))
    rows = control_fit(res, alpha0=0.001)
    # data snooping: the wrong target has the largest |w| (its error also leans on the others)
    worst = max(rows, key=lambda r: max(abs(v) for v in r["w"].values() if v is not None))
    assert worst["id"] == str(b.point_ids[b.control_point[1]]) and not worst["ok"]
    row = rows[1]
    assert row["v"]["x"] < -0.1  # v = adjusted − given: the block stays put, the given X is too large
    assert row["w"]["x"] < -3.29 and abs(row["v_over_sigma"]["x"] - row["v"]["x"] / CTL_XY) < 1e-9
    # w = v / σ_v with σ_v² = σ_l² − σ_X̂² (a-priori variance factor): |w| ≥ |v / σ_l|
    assert abs(row["w"]["x"]) >= abs(row["v_over_sigma"]["x"])
    assert "too small" in row["message"] and "or the target is wrong" in row["message"]


def test_loo_fast_equals_re_adjustments(drone):
    _, _, _, b = drone
    b = b.replace(control_sigma=np.tile([CTL_XY, CTL_XY, CTL_Z], (len(b.control_point), 1)))
    res = adjust(b)
    fast = cross_validate(res, "fast")
    exact = cross_validate(res, "exact")
    assert fast["n"] == exact["n"] == len(b.control_point)
    for f, e in zip(fast["targets"], exact["targets"]):
        assert f["method"] == "fast" and e["method"] == "exact"
        for a in ("dx", "dy", "dz"):
            assert abs(f[a] - e[a]) <= 0.02 * max(abs(e[a]), 0.01) + 1e-4, (f, e)
    # and a target left out by hand
    k = 2
    from orthoap.quality.cross_validation import leave_out_block

    out = adjust(leave_out_block(b, k)).block
    d = out.X[out.check_point[-1]] - out.check_xyz[-1]
    assert np.allclose(d, [exact["targets"][k][a] for a in ("dx", "dy", "dz")], atol=1e-9)


def test_ground_effect_equals_the_difference_of_two_adjustments(tmp_path):
    # b3 of 1 px moves this block's centres by 1.1 m when left out: far from first order; 0.15 px is not
    p, rec, gc = _project(tmp_path, 3, inject={"b3": 0.15, "b8": -0.8})
    b = with_ap_set(_block(p, rec, gc, noisy_control=False), "ebner12")
    res = adjust(b)
    idx = {name: i for _, name, i in ap_indices(res)}
    cam = res.block.cameras[0]
    for name in ("b3", "b8", "b1"):
        val = cam.ap_values[cam.ap.names.index(name)]
        shift = ground_shifts(res, [idx[name]], np.array([val]))[0]
        keep = [n for n in cam.ap.names if n != name]
        less = cam.with_ap(cam.ap.subset(keep), cam.ap_values[cam.ap.index(keep)])
        without = adjust(res.block.replace(cameras=[less]))
        diff = without.block.X - res.block.X
        scale = np.sqrt(np.mean(diff**2))
        assert scale > 0
        assert np.sqrt(np.mean((shift - diff) ** 2)) <= 0.05 * scale + 1e-6, name  # first order: 0.5-3.3 % here


def test_default_stopping_rule_is_within_a_tenth_of_sigma(drone):
    _, _, _, b = drone
    for blk in (b, with_ap_set(b, "ebner12")):
        loose = adjust(blk)
        tight = adjust(blk, AdjustOptions(step_sigma_tol=1e-4, ftol=1e-13))
        assert loose.success and tight.success
        sc = tight.sigma0 * np.sqrt(tight.cofactors.diagonal())
        lay = tight.layout
        eo = lambda r: np.column_stack([r.block.C, np.zeros((r.block.n_images, 3))])  # noqa: E731
        dC = (loose.block.C - tight.block.C).ravel()
        sC = sc[: 6 * blk.n_images].reshape(-1, 6)[:, :3].ravel()
        assert np.all(np.abs(dC) <= 0.1 * sC), np.max(np.abs(dC) / sC)
        # rotations: the relative rotation's vector, camera frame
        dR = np.einsum("nji,njk->nik", tight.block.R, loose.block.R)
        ang = np.stack([dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], 1) / 2
        sR = sc[: 6 * blk.n_images].reshape(-1, 6)[:, 3:]
        assert np.all(np.abs(ang) <= 0.1 * sR)
        sp = np.sqrt(np.diagonal(tight.point_cov, axis1=1, axis2=2))
        free = sp > 0
        dX = np.abs(loose.block.X - tight.block.X)
        assert np.all(dX[free] <= 0.1 * sp[free]), np.max(dX[free] / sp[free])
        if lay.ap_offset[0] >= 0:
            o = lay.ap_offset[0]
            n = blk.cameras[0].ap.n
            dap = np.abs(loose.block.cameras[0].ap_values - tight.block.cameras[0].ap_values)
            assert np.all(dap <= 0.1 * sc[o : o + n])
        del eo


def test_similarity_of_displacements_recovers_a_similarity():
    rng = np.random.default_rng(1)
    P = rng.normal(0, 50, (40, 3))
    t, w, ds = np.array([0.3, -0.2, 0.1]), np.array([1e-3, -2e-3, 5e-4]), 2e-4
    c = P.mean(axis=0)
    dP = t + np.cross(w, P - c) + ds * (P - c)
    t2, w2, ds2, c2 = similarity_of_displacements(P, dP)
    assert np.allclose(t2, t, atol=1e-12) and np.allclose(w2, w, atol=1e-14) and abs(ds2 - ds) < 1e-14
    assert np.allclose(c2, c)


def test_pose_step_turns_a_block_exactly():
    """A block-wide rotation given as a linear step (δX = ω × X, δθ = Rᵀω) lands on the exact rotation."""
    rng = np.random.default_rng(2)
    C = np.column_stack([rng.uniform(0, 100, 6), rng.uniform(0, 60, 6), np.full(6, 80.0)])
    R = matrix_from_opk(rng.normal(0, 0.02, 6), rng.normal(0, 0.02, 6), rng.normal(0, 0.5, 6))
    X = np.column_stack([rng.uniform(0, 100, 50), rng.uniform(0, 60, 50), rng.normal(0, 2, 50)])
    w = np.array([0.0, 0.0, np.radians(3.0)])  # 3° about the vertical, as COPR's first step asks
    c = np.vstack([C, X]).mean(axis=0)
    dC, dX = np.cross(w, C - c), np.cross(w, X - c)
    dth = np.einsum("nji,j->ni", R, w)
    C2, R2, X2 = apply_pose_step(C, R, X, dC, dth, dX, np.ones(len(X), bool))
    Q = exp_so3(w[None])[0]
    assert np.allclose(X2, c + (X - c) @ Q.T, atol=1e-9)
    assert np.allclose(C2, c + (C - c) @ Q.T, atol=1e-9)
    assert np.allclose(R2, np.einsum("ab,nbc->nac", Q, R), atol=1e-12)
    # the linear update would have scaled the block by √(1 + θ²): 1.4e-3 here
    lin = X + dX
    assert abs(np.linalg.norm(lin[0] - lin[1]) / np.linalg.norm(X[0] - X[1]) - 1) > 1e-4
    # a zero step leaves the state bit for bit
    C3, R3, X3 = apply_pose_step(C, R, X, 0 * dC, 0 * dth, 0 * dX, np.ones(len(X), bool))
    assert np.array_equal(C3, C) and np.array_equal(X3, X) and np.array_equal(R3, R)


def test_drone_defaults_vce_loo_and_selection(tmp_path):
    """Default VCE gives a LOO RMS within 1.1× of the true weights; with true weights selection keeps b3, b8."""
    p, rec, gc = _project(tmp_path, 5, inject={"b3": 1.2, "b8": -1.0}, points_per_image=400)
    b = _block(p, rec, gc)  # stated: ties 0.5 px, marks 1 px, control 5 cm (truth 0.8, 0.4, 2 / 5 cm)

    def loo3(opt, blk):
        d, _ = analyse(with_ap_set(blk, "ebner12"), opt)
        if "cross_validation" not in d:
            return None, d
        r = d["cross_validation"]["rmse"]
        return float(np.sqrt(r["x"] ** 2 + r["y"] ** 2 + r["z"] ** 2)), d

    default, dd = loo3(AnalysisOptions(cross_validate="fast"), b)
    assert dd["vce"]["converged"] and dd["variance_components"]
    obs = b.obs_sigma.copy()
    on_target = np.isin(b.obs_point, np.r_[b.control_point, b.check_point])
    obs[~on_target], obs[on_target] = TRUE_TIE, TRUE_MARK
    true_b = b.replace(obs_sigma=obs, control_sigma=np.tile([CTL_XY, CTL_XY, CTL_Z], (len(b.control_point), 1)))
    truth, _ = loo3(AnalysisOptions(vce=False, cross_validate="fast"), true_b)
    assert default <= 1.1 * truth, (default, truth)
    _, dt = loo3(AnalysisOptions(vce=False, select=True), true_b)
    kept = dt["selection"]["kept"][b.cameras[0].name]
    assert sorted(kept) == ["b3", "b8"], dt["selection"]["dropped"]
    reasons = {r["name"]: r["reason"] for r in dt["selection"]["kept_reasons"]}
    assert all("relevant on the ground" in r for r in reasons.values())
    assert len(dt["selection"]["dropped"]) == 10 and all(x["reason"] for x in dt["selection"]["dropped"])


def _full_round_vce(block, rounds: int = 12) -> dict:
    """The reference: every round a full re-adjustment with every observation's redundancy numbers."""
    from orthoap.quality.vce import VCEOptions, _rescale, group_estimates, group_masks

    opt = VCEOptions()
    masks = group_masks(block)
    current = block
    for _ in range(rounds):
        res = adjust(current)
        est = group_estimates(res, masks)
        f = {g: np.sqrt(q / r) for g, (q, r, _) in est.items() if r >= opt.min_redundancy and q > 0}
        if all(abs(v - 1.0) < 1e-4 for v in f.values()):
            break
        current = _rescale(res.block, masks, f).replace(obs_xy=block.obs_xy, control_xyz=block.control_xyz)
    assert all(abs(v - 1.0) < 1e-4 for v in f.values()), f
    s = {
        "tie points": res.block.obs_sigma[masks["tie points"]],
        "control marks": res.block.obs_sigma[masks["control marks"]],
    }
    s.update({g: res.block.control_sigma[masks[g]] for g in ("control plan", "control height") if g in masks})
    return {g: float(np.median(v)) for g, v in s.items()}


def test_linearised_rounds_reach_the_fixed_point_of_full_rounds(drone):
    """Re-weighting rounds on one linearisation end where full re-adjustments end: σ̂ within a tenth of σ(σ̂)."""
    *_, block = drone
    vc = estimate_variance_components(block)
    assert vc.converged and vc.result.success and vc.result.cofactors is not None
    assert any(r.get("linearised") for r in vc.rounds[1:-1]), vc.rounds  # linearised rounds were taken
    ref = _full_round_vce(block)
    for g in vc.groups:
        if g["estimated"]:
            assert abs(g["sigma_hat"] - ref[g["group"]]) <= 0.1 * g["sigma_of_sigma_hat"], (g, ref)


def test_gauss_newton_step_equals_a_re_adjustment_from_a_solution(drone):
    """Re-weighted at a solution, one undamped step lands where the full adjustment does (within 0.05 σ)."""
    from orthoap.solve.adjustment import gauss_newton_step

    *_, block = drone
    res = adjust(block)
    marks = np.isin(block.obs_point, np.concatenate([block.control_point, block.check_point]))
    s = block.obs_sigma.copy()
    s[marks] *= 0.4
    start = res.block.replace(obs_sigma=s, obs_xy=block.obs_xy)
    full = adjust(start)
    step = gauss_newton_step(start)
    assert step is not None and abs(step.gain - 1.0) < 0.01, None if step is None else step.gain
    sig = np.sqrt(np.einsum("pii->pi", full.point_cov))
    free = sig > 0
    moved = np.abs(full.block.X - res.block.X)[free] / sig[free]
    assert moved.max() > 0.1  # the re-weighting moves the points: the comparison below is not trivial
    assert np.max(np.abs(step.result.block.X - full.block.X)[free] / sig[free]) < 0.05
    assert step.result.sigma0 == pytest.approx(full.sigma0, rel=1e-4)


def test_reweighting_model_equals_a_gauss_newton_step(drone):
    """The light rows' linear model at a solution, re-weighted (tie scale 1.6 here), against one undamped
    Gauss-Newton step at the same weights with its own normal equations: the same redundancy shares, the
    same Σ (v/σ)² to the step's nonlinearity, and the same state to 1e-4 σ of the points."""
    from dataclasses import replace

    from orthoap.quality import vce as V
    from orthoap.solve.adjustment import AdjustOptions, gauss_newton_step
    from orthoap.solve.normal_equations import Workspace

    *_, block = drone
    masks = V.group_masks(block)
    aopt = AdjustOptions()
    ws = Workspace()
    res = adjust(block, replace(aopt, covariance=False, step_sigma_tol=0.0, ftol=0.0, step_tol=0.0), ws)
    res, est, _, model = V._round_estimates(res, masks, aopt, ws)
    assert model is not None
    f = V._factors(V.VCEOptions(), est)
    assert abs(f["tie points"] - 1.0) > 0.3 and abs(f["control plan"] - 1.0) > 0.3  # a real re-weighting
    current = V._rescale(res.block.replace(obs_xy=block.obs_xy, control_xyz=block.control_xyz), masks, f)
    lin = model.estimates(current)
    step = gauss_newton_step(current, replace(aopt, covariance=False))
    ref, _ = V.light_group_estimates(step.result, masks, step.normal, step.Vinv, step.solve)
    assert set(lin) == set(ref)
    for g in ref:
        assert lin[g][2] == ref[g][2]
        assert lin[g][1] == pytest.approx(ref[g][1], rel=1e-8), g
        assert lin[g][0] == pytest.approx(ref[g][0], rel=1e-3), g
        assert abs(lin[g][0] - est[g][0]) > 10 * abs(lin[g][0] - ref[g][0]), g  # the re-weighting moved it
    assert V._linear_over(model, current)
    start = model.start(current)
    full = adjust(current, replace(aopt, step_sigma_tol=0.0, ftol=0.0, step_tol=0.0))
    sig = np.sqrt(np.einsum("pii->pi", full.point_cov))
    free = sig > 0
    moved = np.abs(res.block.X - full.block.X)[free] / sig[free]
    assert moved.max() > 0.3  # the step is not trivial
    assert np.max(np.abs(start.X - step.result.block.X)[free] / sig[free]) < 1e-4
    assert np.allclose(start.C, step.result.block.C, atol=1e-4 * np.abs(full.block.C - res.block.C).max())


def test_a_linear_model_that_mispredicts_is_left(drone):
    """The linearity rule refuses a model whose predicted cost the true cost at its step's end does not meet."""
    from dataclasses import replace

    from orthoap.quality import vce as V
    from orthoap.solve.adjustment import AdjustOptions
    from orthoap.solve.normal_equations import Workspace

    *_, block = drone
    masks = V.group_masks(block)
    ws = Workspace()
    res = adjust(block, replace(AdjustOptions(), covariance=False), ws)
    res, est, _, model = V._round_estimates(res, masks, AdjustOptions(), ws)
    current = V._rescale(
        res.block.replace(obs_xy=block.obs_xy, control_xyz=block.control_xyz), masks, V._factors(V.VCEOptions(), est)
    )
    assert V._linear_over(model, current)
    model.v = 3.0 * model.v  # the light rows' residuals as the model knows them, wrong: predicts a 9× larger gain
    assert not V._linear_over(model, current)


def test_linearised_rounds_of_the_generic_normal_equations(drone, monkeypatch):
    """The generic sparse normal equations (many camera-wide unknowns) take the same linearised rounds to the
    same estimates as the block-structured ones."""
    import orthoap.solve.normal_equations as neq

    *_, block = drone
    ref = estimate_variance_components(block)
    monkeypatch.setattr(neq, "structured", lambda *a: False)
    got = estimate_variance_components(block)
    assert [r.get("linearised", False) for r in got.rounds] == [r.get("linearised", False) for r in ref.rounds]
    assert any(r.get("linearised") for r in got.rounds)
    for a, b in zip(got.groups, ref.groups):
        assert a["group"] == b["group"] and a["estimated"] == b["estimated"]
        if a["estimated"]:
            assert a["sigma_hat"] == pytest.approx(b["sigma_hat"], rel=1e-6), a["group"]


def test_rounds_fall_back_to_one_step_rounds_when_not_linear(drone, monkeypatch):
    """Where the first linearised round finds the block not linear over it, the rounds are one Gauss-Newton
    step each, as without the model, and end at the same estimates (within a tenth of σ(σ̂))."""
    from orthoap.quality import vce as V

    *_, block = drone
    ref = estimate_variance_components(block)
    monkeypatch.setattr(V, "_linear_over", lambda model, current: False)
    got = estimate_variance_components(block)
    assert got.converged and got.result.cofactors is not None
    assert not any(r.get("linearised") for r in got.rounds)
    assert any(r["iterations"] == 1 for r in got.rounds[1:-1]), got.rounds  # one-step rounds instead
    for a, b in zip(got.groups, ref.groups):
        if a["estimated"]:
            assert abs(a["sigma_hat"] - b["sigma_hat"]) <= 0.1 * b["sigma_of_sigma_hat"], (a, b)
