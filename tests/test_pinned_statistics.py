"""Pinned statistics: AP σ, t and its two-sided p, group F (with its 1/m), correlations, redundancy numbers
and Baarda's data snooping, against a dense textbook computation on a small simulated block.

The reference is written out here: the design matrix A (unweighted, from ``linearise``'s Jc and Jp, whose
columns ``test_pinned_jacobian`` pins against finite differences), P = diag(σ_ref²/σ²), N = AᵀPA,
Qxx = N⁻¹ in full (points included), Q_vv = P⁻¹ − A Qxx Aᵀ. Distribution tails come from the regularised
incomplete beta function (Student's t and Fisher's F) and the closed form of χ²(2), not from the
distribution objects the code under test uses. The block has varied a-priori σ, injected AP errors and two
planted blunders (so that some T lie far above the critical value and most below).
"""

import numpy as np
import pytest
from scipy.special import betainc

from orthoap import AdjustOptions, SimulationSpec, adjust, simulate_block, with_ap_set
from orthoap.quality.blunders import critical_value, snoop, w_test
from orthoap.quality.statistics import ap_correlations, ap_table, f_test, point_sigmas, redundancy_numbers
from orthoap.solve.adjustment import linearise

ALPHA0 = 0.001
BLUNDERS = {7: (0, 0.025), 40: (1, -0.030)}  # observation: (axis, error in mm)


def two_sided_p_t(t, dof):
    """P(|T| > |t|) for Student's t with ``dof`` degrees of freedom: I_{dof/(dof+t²)}(dof/2, 1/2)."""
    return float(betainc(dof / 2.0, 0.5, dof / (dof + t * t)))


def f_sf(F, m, dof):
    """P(F(m, dof) > F) = I_{dof/(dof + m F)}(dof/2, m/2)."""
    return float(betainc(dof / 2.0, m / 2.0, dof / (dof + m * F)))


def build_block(seed=21):
    spec = SimulationSpec(
        strips=2, photos=4, grid="dense", points_per_image=30, noise_um=3.0, tilt_deg=1.0, seed=seed,
        inject={"b3": 15.0, "b8": -12.0, "b11": 8.0},
    )  # fmt: skip
    b = with_ap_set(simulate_block(spec).block, "ebner12")
    rng = np.random.default_rng(seed)
    sig = b.obs_sigma * rng.uniform(0.8, 1.5, (b.n_obs, 2))  # a-priori σ per coordinate, mm
    xy = b.obs_xy.copy()
    for i, (axis, err) in BLUNDERS.items():
        xy[i, axis] += err
    return b.replace(obs_sigma=sig, obs_xy=xy)


class Dense:
    """The textbook computation at the adjusted state of ``res``."""

    def __init__(self, res):
        blk = res.block
        lin = linearise(blk, AdjustOptions())
        w = (lin.sigma_ref / blk.obs_sigma).ravel()
        A = np.hstack([lin.Jc.toarray(), lin.Jp.toarray()]) / w[:, None]  # unweighted: ∂(x, y)/∂unknowns
        free = lin.layout.free_point.ravel()
        pt_names = [f"{pid}:{a}" for pid in blk.point_ids for a in "XYZ"]
        keep = np.concatenate([np.ones(lin.Jc.shape[1], bool), free])
        self.names = np.array(list(lin.layout.names) + pt_names, dtype=object)[keep]
        A = A[:, keep]
        self.A = A
        self.P = np.diag(w**2)  # σ_ref² / σ²
        self.sigma_ref = lin.sigma_ref
        self.v = lin.residual / w  # adjusted - measured, mm
        np.testing.assert_allclose(self.v, res.residuals.ravel(), rtol=0, atol=1e-12)
        N = A.T @ self.P @ A
        self.Q = np.linalg.inv(N)
        self.r = A.shape[0] - A.shape[1]
        self.sigma0 = float(np.sqrt(self.v @ self.P @ self.v / self.r))
        self.Qvv = np.linalg.inv(self.P) - A @ self.Q @ A.T
        self.n_c = lin.Jc.shape[1]
        # at the least-squares solution AᵀPv = 0 (else the cofactor formulas do not apply)
        g = A.T @ self.P @ self.v
        assert np.max(np.abs(g)) < 1e-8 * np.max(np.abs(A.T @ self.P @ np.abs(self.v)))
        self.free = free


@pytest.fixture(scope="module", params=["dense", "selected"])
def case(request):
    res = adjust(build_block(), AdjustOptions(cofactors=request.param, step_tol=1e-12))
    assert res.success
    return res, Dense(res)


def ap_index(res):
    return {n.split(":", 1)[1]: k for k, n in enumerate(res.layout.names) if n.startswith("cam1:")}


def test_redundancy_and_sigma0(case):
    res, ref = case
    assert res.redundancy == ref.r
    assert res.sigma0 == pytest.approx(ref.sigma0, rel=1e-9)
    # redundancy numbers r_i = (Q_vv P)_ii, summing to the redundancy
    r_ref = np.diag(ref.Qvv @ ref.P).reshape(-1, 2)
    np.testing.assert_allclose(redundancy_numbers(res), r_ref, rtol=1e-7, atol=1e-9)
    assert r_ref.sum() == pytest.approx(ref.r, rel=1e-9)


def test_ap_sigma_t_and_two_sided_p(case):
    res, ref = case
    idx = ap_index(res)
    vals = dict(zip(res.block.cameras[0].ap.names, res.block.cameras[0].ap_values))
    rows = {row["name"]: row for row in ap_table(res, alpha=0.05)}
    assert set(rows) == set(idx)
    ps = []
    for name, k in idx.items():
        sigma = ref.sigma0 * np.sqrt(ref.Q[k, k])
        t = vals[name] / sigma
        p = two_sided_p_t(t, ref.r)
        row = rows[name]
        assert row["value"] == pytest.approx(vals[name], rel=1e-12)
        assert row["sigma"] == pytest.approx(sigma, rel=1e-7), name
        assert row["t"] == pytest.approx(t, rel=1e-7), name
        assert row["p"] == pytest.approx(p, rel=1e-6, abs=1e-300), name
        assert row["significant"] == (p < 0.05), name
        ps.append(p)
    assert min(ps) < 1e-6 and max(ps) > 0.05  # both significant and insignificant APs are compared


@pytest.mark.parametrize("group", [None, ["b3", "b8"], ["b5", "b6", "b7"], ["b10"]])
def test_group_f_test(case, group):
    res, ref = case
    idx = ap_index(res)
    names = list(res.block.cameras[0].ap.names) if group is None else group
    k = np.array([idx[n] for n in names])
    vals = dict(zip(res.block.cameras[0].ap.names, res.block.cameras[0].ap_values))
    b = np.array([vals[n] for n in names])
    m = len(names)
    F = float(b @ np.linalg.solve(ref.Q[np.ix_(k, k)], b) / (m * ref.sigma0**2))
    got = f_test(res, group)
    assert got["m"] == m and list(got["names"]) == names
    assert got["F"] == pytest.approx(F, rel=1e-7)
    assert got["p"] == pytest.approx(f_sf(F, m, ref.r), rel=1e-6, abs=1e-300)
    if m == 1:  # F of one parameter is t²
        t = b[0] / (ref.sigma0 * np.sqrt(ref.Q[k[0], k[0]]))
        assert got["F"] == pytest.approx(t * t, rel=1e-7)


def test_ap_correlations_with_every_unknown(case):
    res, ref = case
    d = np.sqrt(np.diag(ref.Q))
    got = ap_correlations(res)
    assert len(got) == 12
    for name, k in ap_index(res).items():
        rho = np.abs(ref.Q[k] / (d[k] * d))
        rho[k] = 0.0
        j = int(np.argmax(rho))
        value, partner = got[k]
        assert value == pytest.approx(rho[j], rel=1e-6), name
        second = np.partition(rho, -2)[-2]
        if rho[j] - second > 1e-6:  # a clear largest partner: it must be named
            assert partner == ref.names[j], (name, partner, ref.names[j])
    # the largest AP correlations here are with other unknowns, not only below 0.5: a scale error shows
    assert max(v for v, _ in got.values()) > 0.5


def test_point_sigmas(case):
    res, ref = case
    s = point_sigmas(res).ravel()
    k = ref.n_c + np.cumsum(ref.free) - 1
    expect = np.where(ref.free, ref.sigma0 * np.sqrt(np.diag(ref.Q)[np.where(ref.free, k, 0)]), 0.0)
    np.testing.assert_allclose(s, expect, rtol=1e-7, atol=1e-12)


def test_baarda_w_and_two_dimensional_t(case):
    res, ref = case
    n = res.block.n_obs
    v = ref.v.reshape(n, 2)
    qvv = ref.Qvv
    w_ref = v.ravel() / (ref.sigma_ref * np.sqrt(np.diag(qvv)))
    # T = vᵀ Q_vv⁻¹ v / σ_ref² per observation; a point on two rays leaves its observations' blocks of rank 1
    # (only the y-parallax is redundant), and there the textbook form is the Moore-Penrose inverse Q_vv⁺
    T_ref = np.empty(n)
    singular = np.zeros(n, bool)
    for i in range(n):
        blk = qvv[2 * i : 2 * i + 2, 2 * i : 2 * i + 2]
        ev = np.linalg.eigvalsh(blk)
        singular[i] = ev[0] < 1e-9 * ev[1]
        inv = np.linalg.pinv(blk, rcond=1e-9, hermitian=True) if singular[i] else np.linalg.inv(blk)
        T_ref[i] = v[i] @ inv @ v[i] / ref.sigma_ref**2
    assert 0 < singular.sum() < n // 2
    w, T = w_test(res)
    np.testing.assert_allclose(w.ravel(), w_ref, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(T, T_ref, rtol=1e-6, atol=1e-8)
    # χ²(2) critical value in closed form: P(χ²₂ > k) = exp(-k/2)
    k = -2.0 * np.log(ALPHA0)
    assert critical_value(ALPHA0) == pytest.approx(k, rel=1e-12)
    flagged = {(row["image"], row["point"]) for row in snoop(res, ALPHA0).flagged}
    blk = res.block
    expect = {
        (str(blk.image_ids[blk.obs_image[i]]), str(blk.point_ids[blk.obs_point[i]])) for i in np.flatnonzero(T_ref > k)
    }
    assert flagged == expect
    # the planted blunders are among them, and most observations are not
    planted = {(str(blk.image_ids[blk.obs_image[i]]), str(blk.point_ids[blk.obs_point[i]])) for i in BLUNDERS}
    assert planted <= expect and len(expect) < n // 10
    # T is not trivially large: its mean over the clean observations is near E[χ²₂] = 2 (σ0 ≈ σ_ref)
    clean = np.setdiff1d(np.arange(n), list(BLUNDERS))
    assert 0.8 < np.mean(T_ref[clean]) < 3.0


def test_ts_test_against_dense(case):
    """TS over 3 × 3 sub-areas of the format (all images pooled), classic and corrected.

    classic term per sub-area and axis: |mean v| √n / s (s with ddof = 1); corrected: times
    √(tr Q_vv,g / 1ᵀ Q_vv,g 1), Q_vv,g the block of the sub-area's residuals (the variance their sum would
    have if they were independent over the variance it has). TS: the mean of the terms.
    """
    from orthoap.quality.statistics import ts_test

    res, ref = case
    blk = res.block
    cam = blk.cameras[0]
    n = blk.n_obs
    v = ref.v.reshape(n, 2)
    # sub-area of the measured point: thirds of the 230 mm format along x and y
    col = np.clip(np.floor((blk.obs_xy[:, 0] - cam.x0 + 115.0) / (230.0 / 3)), 0, 2).astype(int)
    row = np.clip(np.floor((blk.obs_xy[:, 1] - cam.y0 + 115.0) / (230.0 / 3)), 0, 2).astype(int)
    terms = {"x": ([], []), "y": ([], [])}
    for a, axis in enumerate("xy"):
        for c in range(3):
            for r in range(3):
                sel = np.flatnonzero((col == c) & (row == r))
                if len(sel) < 2:
                    continue
                e = v[sel, a]
                term = abs(e.mean()) * np.sqrt(len(sel)) / e.std(ddof=1)
                rows = 2 * sel + a
                qg = ref.Qvv[np.ix_(rows, rows)]
                terms[axis][0].append(term)
                terms[axis][1].append(term * np.sqrt(np.trace(qg) / qg.sum()))
    got = ts_test(res, 3)
    for axis in "xy":
        assert got[f"classic_{axis}"] == pytest.approx(np.mean(terms[axis][0]), rel=1e-9)
        assert got[axis] == pytest.approx(np.mean(terms[axis][1]), rel=1e-6)
    assert got["all"] == pytest.approx(np.mean(terms["x"][1] + terms["y"][1]), rel=1e-6)
    # the correction is not negligible here (else the comparison could not tell it from the classic TS)
    assert abs(got["all"] / got["classic_all"] - 1) > 0.02


def test_ground_effect_of_each_ap(case):
    """δx = (A₋ₖᵀPA₋ₖ)⁻¹ A₋ₖᵀP A_k b̂_k (the block re-adjusted without AP k absorbs its image error); the
    object-point part is the AP's ground effect, points without the AP minus points with it (m)."""
    from orthoap.quality.ap_effect import ground_shifts

    res, ref = case
    idx = ap_index(res)
    vals = dict(zip(res.block.cameras[0].ap.names, res.block.cameras[0].ap_values))
    names = list(idx)
    got = ground_shifts(res, [idx[n] for n in names], np.array([vals[n] for n in names]))
    A, P = ref.A, ref.P
    free = ref.free
    for row, name in enumerate(names):
        k = idx[name]
        rest = np.delete(np.arange(A.shape[1]), k)
        Ar = A[:, rest]
        dx = np.linalg.solve(Ar.T @ P @ Ar, Ar.T @ P @ A[:, k] * vals[name])
        pts = np.zeros(free.size)
        pts[free] = dx[ref.n_c - 1 :]  # the reduced unknowns lost one column (k) before the points
        scale = np.max(np.abs(pts))
        np.testing.assert_allclose(got[row].ravel(), pts, rtol=0, atol=1e-6 * scale + 1e-12, err_msg=name)
    assert max(np.abs(g).max() for g in got) > 1e-3  # m: the effects compared are not all negligible


def test_rank_one_t_is_the_pseudo_inverse_form_with_an_off_range_residual():
    """Rank-one residual cofactor blocks whose direction is nearly an axis, and residuals with a round-off
    component off that direction: T must stay vᵀ Q_vv⁺ v (numpy's pinv), which a per-coordinate w² is not."""
    from orthoap.quality.blunders import _rank_one_t

    rng = np.random.default_rng(3)
    k = 50
    ang = rng.choice([0.0, np.pi / 2], k) + rng.uniform(-1e-4, 1e-4, k)  # near the x or the y axis
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    lam = rng.uniform(0.05, 0.9, k)
    q = lam[:, None, None] * u[:, :, None] * u[:, None, :]
    perp = np.stack([-u[:, 1], u[:, 0]], axis=1)
    v = rng.normal(size=k)[:, None] * u + 1e-9 * perp  # off the range by round-off
    want = np.array([v[i] @ np.linalg.pinv(q[i], rcond=1e-9, hermitian=True) @ v[i] for i in range(k)])
    np.testing.assert_allclose(_rank_one_t(q, v), want, rtol=1e-9)
    r = np.diagonal(q, axis1=1, axis2=2)
    w2 = np.max(v**2 / r, axis=1)  # the per-coordinate form: far off where the small diagonal is round-off
    assert np.max(np.abs(w2 / want - 1)) > 1e-3
