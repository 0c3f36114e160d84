"""The one pass over the AP-point cross cofactors (``quality.ap_cross``) against the whole array.

The reference: every AP's Q_kp at once (``point_cross_cofactors``, itself checked against the dense
product in test_cofactor_speed_equivalence and against a dense re-adjustment in test_pinned_statistics),
reduced by the textbook formulas here: δX = −b̂_k Q_kp / Q_kk, its RMS and largest |·| per axis, the
largest |ρ| = |Q_kp| / √(Q_kk Q_pp), and the dome by numpy's least squares (an independent solver).
"""

import numpy as np
import pytest

from orthoap import AdjustOptions, SimulationSpec, adjust, simulate_block, with_ap_set
from orthoap.quality import ap_cross as ap_cross_module
from orthoap.quality.ap_cross import ap_cross, plot_points
from orthoap.quality.ap_effect import ap_effects, tie_points
from orthoap.quality.doming import _tie, dome_geometry, per_ap_dome
from orthoap.quality.statistics import ap_correlations, ap_indices


@pytest.fixture(scope="module")
def res():
    spec = SimulationSpec(strips=3, photos=6, grid="dense", points_per_image=60, side_overlap=0.3, seed=4)
    blk = with_ap_set(simulate_block(spec).block, "ebner12")
    rng = np.random.default_rng(2)
    check = rng.choice(np.flatnonzero(np.isin(np.arange(blk.n_points), blk.control_point, invert=True)), 6, False)
    blk = blk.replace(check_point=np.sort(check), check_xyz=blk.X[np.sort(check)] + rng.normal(0, 0.01, (6, 3)))
    return adjust(blk, AdjustOptions(cofactors="selected"))


def _reference(res):
    blk, prec = res.block, res.precision
    idx = ap_indices(res)
    rows = [i for _, _, i in idx]
    Q = prec.point_cross_cofactors(rows)  # (n, m, 3)
    qkk = prec.Qcc.diagonal()[rows]
    b = np.array([blk.cameras[j].ap_values[blk.cameras[j].ap.names.index(n)] for j, n, _ in idx])
    shift = -b[:, None, None] * Q / qkk[:, None, None]
    qpp = np.diagonal(prec.point_cov, axis1=1, axis2=2) / res.sigma0**2
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.abs(Q) / np.sqrt(qkk[:, None, None] * qpp[None])
    rho[:, qpp <= 0] = 0.0  # constant coordinates
    dt = _tie(blk)
    centre, R = dome_geometry(blk)
    d = blk.X[dt, :2] - centre
    design = np.column_stack([np.sum(d**2, axis=1), d, np.ones(len(d))])
    dome = np.array([np.linalg.lstsq(design, -Q[k][dt, 2] / qkk[k], rcond=None)[0][0] * R**2 for k in range(len(rows))])
    return rows, shift, rho, dome


@pytest.mark.parametrize("points", [None, 7])
def test_reductions_equal_the_whole_array(res, monkeypatch, points):
    if points is not None:  # ranges of 7 points: many chunks, ending inside the plot's and the check points
        monkeypatch.setattr(ap_cross_module, "CHUNK_BYTES", 24 * 12 * points)
    rows, shift, rho, dome = _reference(res)
    got = ap_cross_module._made(res, rows, None)
    blk = res.block
    tie, check = tie_points(blk), blk.check_point
    for k in range(len(rows)):
        for part, pts in (("tie", tie), ("check", check)):
            want = {"rms": np.sqrt(np.mean(shift[k][pts] ** 2, axis=0)), "max": np.abs(shift[k][pts]).max(axis=0)}
            have = got.effects[k] if part == "tie" else got.effects[k]["check"]
            for stat in ("rms", "max"):
                have_xyz = [have[stat][a] for a in "xyz"]
                np.testing.assert_allclose(have_xyz, want[stat], rtol=1e-12, err_msg=f"{k} {part}")
    flat = rho.reshape(len(rows), -1)
    np.testing.assert_allclose(got.corr[0], flat.max(axis=1), rtol=1e-12)
    np.testing.assert_array_equal(got.corr[1] * 3 + got.corr[2], flat.argmax(axis=1))
    np.testing.assert_allclose(got.domes, dome, rtol=1e-9)
    assert np.abs(dome).max() > 0  # the fields fitted are not zero
    np.testing.assert_array_equal(got.plot_points, plot_points(blk))
    np.testing.assert_allclose(got.plot_shifts, shift[:, got.plot_points], rtol=1e-13, atol=0)


def test_the_readers_take_their_figures_from_one_kept_pass(res, monkeypatch):
    rows, shift, rho, dome = _reference(res)
    calls = []
    made = ap_cross_module._made
    monkeypatch.setattr(ap_cross_module, "_made", lambda *a: calls.append(1) or made(*a))
    res.precision._memo.pop("ap_cross", None)
    corr = ap_correlations(res)
    eff = ap_effects(res, ap_indices(res))
    domes = per_ap_dome(res, dome_geometry(res.block))
    assert ap_cross(res, rows) is ap_cross(res, rows, dome_geometry(res.block))
    assert len(calls) == 1  # one pass served the correlations, the effects and the domes
    tie = tie_points(res.block)
    for k, i in enumerate(rows):
        assert corr[i][0] >= rho[k].max() * (1 - 1e-12)  # the largest with any unknown, points included
        assert eff[k]["ground_effect"]["rms"]["z"] == pytest.approx(np.sqrt(np.mean(shift[k][tie, 2] ** 2)), rel=1e-12)
        assert domes[k]["amplitude_per_unit"] == pytest.approx(dome[k], rel=1e-9)
    other = dome_geometry(res.block)[0] + 1.0, dome_geometry(res.block)[1]
    kept = ap_cross(res, rows)
    again = ap_cross(res, rows, other)  # another dome geometry: another pass
    assert again is not kept and np.array_equal(again.geometry[0], other[0]) and len(calls) == 2
