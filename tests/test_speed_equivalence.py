"""The faster paths outside the solver give the same numbers as the slower ones they replace.

- A COLMAP model read from its folder brings its keypoints and points as arrays from the file check
  (``read_model``); the block built from them equals the block read object by object from pycolmap,
  bit for bit, for binary and text models, and after a similarity (``ModelArrays.transformed`` against
  ``Reconstruction.transform``).
- scipy.special gives scipy.stats' quantiles and tail probabilities over a grid of arguments (the
  package imports no scipy.stats).
"""

from __future__ import annotations

from pathlib import Path

import cv2  # noqa: F401  (import before pycolmap, see the pycolmap notes)
import numpy as np
import pycolmap
import pytest

from orthoap.adapters.colmap import block_from_reconstruction, read_model, write_reconstruction
from orthoap.adapters.colmap.arrays import arrays_from_reconstruction, sim_times_points
from orthoap.adapters.synthetic import synth_project

COPR = Path(__file__).resolve().parents[1] / "plugin" / "data" / "copr" / "sparse"

BLOCK_ARRAYS = ("image_ids", "image_camera", "R", "C", "point_ids", "X")
BLOCK_ARRAYS += ("obs_image", "obs_point", "obs_xy", "obs_sigma")


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """{"bin": folder, "txt": folder} of one small simulated model, and COPR's shipped model."""
    s = synth_project(tmp_path_factory.mktemp("speed"), strips=2, photos=5, points_per_image=40)
    txt = write_reconstruction(s.rec, tmp_path_factory.mktemp("speed_txt") / "txt", text=True)
    return {"bin": s.model, "txt": txt, "copr": COPR}


def _sim() -> pycolmap.Sim3d:
    q = np.array([0.1, -0.2, 0.3, 0.9])
    return pycolmap.Sim3d(2.7, pycolmap.Rotation3d(q / np.linalg.norm(q)), np.array([10.5, -3.25, 7.0]))


def _assert_same_block(a, b) -> None:
    for name in BLOCK_ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert [c.ap.base for c in a.cameras] == [c.ap.base for c in b.cameras]
    ma, mb = a.meta["colmap"], b.meta["colmap"]
    for key in ("image_id", "point3D_id", "point2D_idx", "point_rgb"):
        assert ma[key].dtype == mb[key].dtype and np.array_equal(ma[key], mb[key]), key
    assert len(ma["keypoints"]) == len(mb["keypoints"])
    assert all(np.array_equal(p, q) for p, q in zip(ma["keypoints"], mb["keypoints"]))
    assert ma["cameras"] == mb["cameras"]
    np.testing.assert_equal(a.meta["flight"], b.meta["flight"])  # NaN where no images overlap


@pytest.mark.parametrize("kind", ["bin", "txt", "copr"])
def test_file_arrays_equal_the_reconstruction_objects(models, kind):
    rec, arrays = read_model(models[kind])
    slow = arrays_from_reconstruction(rec)
    rows, start = arrays.keypoint_rows(slow.image_ids)
    assert np.array_equal(start, slow.kp_start)
    assert np.array_equal(arrays.kp_xy[rows], slow.kp_xy) and np.array_equal(arrays.kp_point[rows], slow.kp_point)
    for name in ("point_ids", "xyz", "rgb"):
        assert np.array_equal(getattr(arrays, name), getattr(slow, name)), name


@pytest.mark.parametrize("kind", ["bin", "txt", "copr"])
@pytest.mark.parametrize("distortion", ["remove", "replace"])
def test_block_from_arrays_equals_block_from_objects(models, kind, distortion):
    rec, arrays = read_model(models[kind])
    _assert_same_block(
        block_from_reconstruction(rec, distortion, arrays=arrays), block_from_reconstruction(rec, distortion)
    )


def test_moved_arrays_equal_the_transformed_reconstruction(models):
    rec, arrays = read_model(models["bin"])
    sim = _sim()
    geo = pycolmap.Reconstruction(rec)
    geo.transform(sim)
    moved = arrays.transformed(sim)
    # Eigen's operation order, reproduced: the same bits as pycolmap's transform
    assert np.array_equal(moved.xyz, arrays_from_reconstruction(geo).xyz)
    assert np.array_equal(sim_times_points(sim, arrays.xyz[:5]), np.array([sim * x for x in arrays.xyz[:5]]))
    _assert_same_block(block_from_reconstruction(geo, arrays=moved), block_from_reconstruction(geo))


def test_model_without_points_reads(tmp_path):
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(
        pycolmap.Camera(model="SIMPLE_RADIAL", width=64, height=48, params=[60.0, 32.0, 24.0, -0.2], camera_id=1)
    )
    for j in range(3):
        im = pycolmap.Image(name=f"{j}.png", keypoints=np.array([[10.0, 10.0 + j]]), camera_id=1, image_id=j + 1)
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d(pycolmap.Rotation3d(), np.array([-j, 0.0, 0.0])))
    folder = write_reconstruction(rec, tmp_path / "m")
    back, arrays = read_model(folder)
    assert arrays.xyz.shape == (0, 3) and arrays.kp_xy.shape == (3, 2)
    _assert_same_block(
        block_from_reconstruction(back, base=20.0, arrays=arrays), block_from_reconstruction(back, base=20.0)
    )


# ---------------------------------------------------------------- scipy.special instead of scipy.stats


def test_special_functions_give_the_stats_values_over_a_grid():
    from scipy import special, stats

    dofs = np.array([1.0, 2.0, 3.0, 7.0, 37.0, 1000.0, 172988.0])
    t = np.concatenate([np.linspace(0.0, 8.0, 41), [12.0, 30.0]])
    for dof in dofs:  # two-sided p of a t-test (statistics.ap_table)
        np.testing.assert_allclose(2 * special.stdtr(dof, -np.abs(t)), 2 * stats.t.sf(t, dof), rtol=1e-12, atol=0)
    F = np.concatenate([np.linspace(0.0, 6.0, 31), [10.0, 50.0]])
    for m in (1.0, 3.0, 12.0, 44.0):
        for r in (5.0, 1000.0, 172988.0):  # F-test p (statistics.f_test)
            np.testing.assert_allclose(special.fdtrc(m, r, F), stats.f.sf(F, m, r), rtol=1e-12, atol=1e-300)
    alpha = np.array([1e-6, 1e-4, 0.001, 0.01, 0.05, 0.1, 0.5])
    for k in (1.0, 2.0, 3.0):  # critical values of the w-tests (quality.blunders)
        np.testing.assert_allclose(special.chdtri(k, alpha), stats.chi2.isf(alpha, k), rtol=1e-12)
    p = np.array([1e-9, 1e-4, 0.0005, 0.025, 0.5, 0.975, 0.9995])  # normal quantiles (quality.control_fit)
    np.testing.assert_allclose(special.ndtri(p), stats.norm.ppf(p), rtol=1e-12)


def test_the_package_imports_no_scipy_stats():
    import subprocess
    import sys

    code = (
        "import sys, orthoap.report.results, orthoap.report.gnss_report, orthoap.quality.blunders, "
        "orthoap.quality.control_fit, orthoap.quality.selection, orthoap.workflows.analysis; "
        "print('scipy.stats' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


# ---------------------------------------------------------------- TS test: Jᵀ Z from the Jacobian blocks


@pytest.fixture(scope="module")
def adjusted_blocks(tmp_path_factory):
    """Adjustments of one simulated block: one camera, and two cameras (images alternating)."""
    from dataclasses import replace

    from orthoap.adapters.gcp import read_ground_control
    from orthoap.adapters.georef import GeorefOptions, georeference
    from orthoap.adapters.synthetic import DroneSpec, drone_project
    from orthoap.quality.adaptive import with_ap_set
    from orthoap.solve.adjustment import AdjustOptions, adjust

    p = drone_project(tmp_path_factory.mktemp("ts"), DroneSpec(strips=3, photos=8, n_targets=10, seed=3))
    rec, arrays = read_model(p.model)
    opt = GeorefOptions(check_names=tuple(p.check))
    blk = with_ap_set(georeference(rec, read_ground_control(p.gcp), opt, arrays=arrays).block, "ebner12")
    cam = blk.cameras[0]
    two = blk.replace(
        cameras=[cam, replace(cam, name="camera2")], image_camera=np.arange(blk.n_images, dtype=np.int64) % 2
    )
    return [adjust(b, AdjustOptions()) for b in (blk, two)]


def _sparse_jt_z(ne, d, cols, c0, c1):
    """The sparse products the block sums replace: Jcᵀ Z and Jpᵀ Z with Jc built."""
    import scipy.sparse as sp

    k = len(d)
    rows = np.stack([2 * np.arange(k), 2 * np.arange(k) + 1])
    sel = (cols >= c0) & (cols < c1)
    Z = sp.csc_matrix((d.T[sel], (rows[sel], cols[sel] - c0)), shape=(2 * k, c1 - c0))
    return (ne.Jc.T @ Z).toarray(), (ne.Jp.T @ Z).toarray()


def _ratios_with_sparse_products(res, cell, n_cells, r):
    """``_mean_variance_ratios`` as it was: Z sparse, Jcᵀ Z and Jpᵀ Z by sparse products."""
    import scipy.sparse as sp

    prec, blk = res.precision, res.block
    ne, Vinv = prec.normal, prec.Vinv
    k, m = blk.n_obs, len(Vinv)
    d = blk.obs_sigma / res.sigma_ref
    n_col = 2 * n_cells
    obs = np.arange(k)
    rows = np.concatenate([2 * obs, 2 * obs + 1])
    cols = np.concatenate([cell, n_cells + cell])
    Z = sp.csc_matrix((np.concatenate([d[:, 0], d[:, 1]]), (rows, cols)), shape=(2 * k, n_col))
    zz = np.bincount(cols, weights=np.concatenate([d[:, 0], d[:, 1]]) ** 2, minlength=n_col)
    num = np.bincount(cols, weights=np.concatenate([r[:, 0] * d[:, 0] ** 2, r[:, 1] * d[:, 1] ** 2]), minlength=n_col)
    p = (ne.Jp.T @ Z).toarray()
    vp = np.matmul(Vinv, p.reshape(m, 3, -1)).reshape(3 * m, -1)
    y = (ne.Jc.T @ Z).toarray() - ne.W @ vp
    qy = prec.Qcc.dot(y).reshape(y.shape)
    q = zz - np.sum(y * qy, axis=0) - np.sum(p * vp, axis=0)
    return np.where(q > 0, num / np.where(q > 0, q, 1.0), np.nan).reshape(2, n_cells).T


@pytest.mark.parametrize("which", [0, 1], ids=["one camera", "two cameras"])
def test_block_sums_equal_the_sparse_products(adjusted_blocks, which):
    from orthoap.quality.statistics import _jacobian_t_groups, _sub_areas

    res = adjusted_blocks[which]
    ne = res.precision.normal
    assert len(ne.blocks.cams) == which + 1
    cell = _sub_areas(res, 3)
    cols = np.stack([cell, 9 + cell])
    d = res.block.obs_sigma / res.sigma_ref
    for c0, c1 in ((0, 18), (0, 5), (5, 12), (12, 18), (3, 4)):
        y, p = _jacobian_t_groups(ne.blocks, d, cols, c0, c1)
        y0, p0 = _sparse_jt_z(ne, d, cols, c0, c1)
        assert np.array_equal(y, y0) and np.array_equal(p, p0), (c0, c1)


@pytest.mark.parametrize("which", [0, 1], ids=["one camera", "two cameras"])
def test_ts_ratios_equal_the_sparse_form(adjusted_blocks, which):
    from orthoap.quality.statistics import _mean_variance_ratios, _sub_areas, redundancy_numbers

    res = adjusted_blocks[which]
    r = redundancy_numbers(res)
    for k in (1, 3, 5):
        cell = _sub_areas(res, k)
        new, old = _mean_variance_ratios(res, cell, k * k, r), _ratios_with_sparse_products(res, cell, k * k, r)
        # the same sums, but W vp from W_e (the compiled per-image sums) and W_g, not the sparse W, rounds
        # in another order: the ratios, q = zᵀz − yᵀQy − pᵀV⁻¹p with cancellation, agree to about 1e-11
        # (1.2e-11 measured on the two-camera block)
        np.testing.assert_allclose(new, old, rtol=1e-10, atol=0)


# ---------------------------------------------------------------- doming: one design for every AP's fit


def _fit_dome_alone(xy, dz, centre, R):
    """``fit_dome`` as it was, every fit on its own design."""
    ok = np.isfinite(dz) & np.isfinite(xy).all(axis=1)
    xy, dz = xy[ok], dz[ok]
    n = len(dz)
    out = {"amplitude": None, "sigma": None, "n": int(n)}
    if n < 5 or not np.isfinite(R):
        return out
    d = xy - centre
    A = np.column_stack([np.sum(d**2, axis=1), d[:, 0], d[:, 1], np.ones(n)])
    scale = np.array([1.0 / R**2, 1.0 / R, 1.0 / R, 1.0])
    As = A * scale
    coef = np.linalg.lstsq(As, dz, rcond=None)[0] * scale
    resid = dz - A @ coef
    sig_a = np.sqrt(float(resid @ resid) / (n - 4) * np.linalg.inv(As.T @ As)[0, 0]) * scale[0]
    out.update(
        amplitude=float(coef[0] * R**2),
        sigma=float(sig_a * R**2),
        a=float(coef[0]),
        tilt={"x": float(coef[1]), "y": float(coef[2])},
        offset=float(coef[3]),
        rms=float(np.sqrt(np.mean(resid**2))),
    )
    return out


def test_fit_domes_equal_the_fits_one_by_one():
    from orthoap.quality.doming import fit_domes

    rng = np.random.default_rng(5)
    xy = rng.uniform(-100, 100, (500, 2))
    centre, R = np.array([3.0, -2.0]), 90.0
    dzs = [1e-4 * np.sum((xy - centre) ** 2, axis=1) * s + rng.normal(0, 0.01, 500) for s in (1.0, -0.5, 2.0)]
    dzs[1][7] = np.nan  # its own design
    dzs.append(np.full(500, np.nan))  # no point left
    dzs += [dzs[0] * s for s in np.linspace(-3.0, 3.0, 11)]  # more fields than one solve takes
    got, want = fit_domes(xy, dzs, centre, R), [_fit_dome_alone(xy, dz, centre, R) for dz in dzs]
    assert [sorted(g) for g in got] == [sorted(w) for w in want] and [g["n"] for g in got] == [w["n"] for w in want]
    for g, w in zip(got, want):
        if w["amplitude"] is None:
            assert g["amplitude"] is None and g["sigma"] is None
            continue
        for key in ("amplitude", "sigma", "a", "offset", "rms"):
            assert g[key] == pytest.approx(w[key], rel=1e-9, abs=1e-15), key
        assert g["tilt"] == pytest.approx(w["tilt"], rel=1e-9, abs=1e-15)


# ---------------------------------------------------------------- jsonable: exact plain types first


def _jsonable_as_it_was(x):
    if isinstance(x, dict):
        return {k: _jsonable_as_it_was(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable_as_it_was(v) for v in x]
    if isinstance(x, np.ndarray):
        if x.dtype.kind in "biu" or (x.dtype.kind == "f" and np.isfinite(x).all()):
            return x.tolist()
        return _jsonable_as_it_was(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def test_jsonable_gives_what_it_gave():
    import json

    from orthoap.report.results import jsonable

    class Sub(float):
        pass

    values = [np.float32(1.5), np.float64(np.nan), np.inf, -np.inf, float("nan"), 2.5, Sub(3.5), np.int64(3), 3, True]
    values += [np.bool_(False), None, "s", (1, 2.0, np.nan), np.array([1.0, np.nan]), np.array([[1, 2]])]
    values += [np.array(["a", 1.0], dtype=object), np.array(2.0), np.array([np.inf], np.float32), {"a": [{"b": ()}]}]
    nested = {"values": values, "rows": [{"x": v, 3: [v, v]} for v in values]}
    new, old = jsonable(nested), _jsonable_as_it_was(nested)
    assert json.dumps(new) == json.dumps(old)
    assert [type(v) for v in new["values"]] == [type(v) for v in old["values"]]


# ---------------------------------------------------------------- AP effects: tie points by mask, stats at once


def test_tie_points_as_they_were():
    from types import SimpleNamespace

    from orthoap.quality.ap_effect import tie_points

    def as_it_was(blk):
        tie = np.ones(blk.n_points, bool)
        tie[blk.control_point] = False
        if tie[np.setdiff1d(np.arange(blk.n_points), blk.check_point)].any():
            tie[blk.check_point] = False
        return tie

    cases = [(6, [0, 1], [2, 3]), (4, [0, 1], [2, 3]), (3, [], [0, 1, 2]), (5, [4], []), (0, [], [])]
    for n, control, check in cases:
        blk = SimpleNamespace(n_points=n, control_point=np.array(control, int), check_point=np.array(check, int))
        assert np.array_equal(tie_points(blk), as_it_was(blk)), (n, control, check)


def test_shift_stats_per_ap_equal_the_stats_one_by_one():
    from orthoap.quality.ap_effect import _stats_per_ap

    rng = np.random.default_rng(2)
    shifts = rng.normal(0, 1e-3, (4, 1001, 3))
    sel = rng.random(1001) < 0.7
    for k, got in enumerate(_stats_per_ap(shifts, sel)):
        d = shifts[k][sel]
        assert got["rms"] == {a: float(np.sqrt(np.mean(d[:, j] ** 2))) for j, a in enumerate("xyz")}
        assert got["max"] == {a: float(np.max(np.abs(d[:, j]))) for j, a in enumerate("xyz")}
    assert _stats_per_ap(shifts, np.zeros(0, int)) == [{"rms": dict.fromkeys("xyz"), "max": dict.fromkeys("xyz")}] * 4


# ---------------------------------------------------------------- CRS: pyproj transformers made once


def test_local_frame_keeps_its_transformers():
    from dataclasses import replace

    from pyproj import CRS, Transformer

    from orthoap.adapters.gcp import LocalFrame

    crs = CRS.from_epsg(32632)
    frame = LocalFrame.at(crs, np.array([500100.0, 5200200.0, 410.0]))
    xyz = np.array([[500000.0, 5200000.0, 400.0], [500250.5, 5200125.25, np.nan]])
    enu = frame.to_local(xyz)
    fwd = Transformer.from_crs(crs.to_3d(), CRS("EPSG:4978"), always_xy=True)
    src = np.where(np.isfinite(xyz), xyz, frame.origin)
    ecef = np.column_stack(fwd.transform(src[:, 0], src[:, 1], src[:, 2]))
    expect = (ecef - frame.origin_ecef) @ frame.enu_from_ecef.T
    expect[1, 2] = np.nan
    assert np.array_equal(enu, expect, equal_nan=True)
    back = frame.to_crs(np.nan_to_num(enu))
    assert np.array_equal(back, frame.to_crs(np.nan_to_num(enu)))  # the cached inverse: the same again
    moved = replace(frame, crs=CRS.from_epsg(32633))
    assert moved._transformers == {}  # not shared with a frame of another CRS


# ---------------------------------------------------------------- id lookups by table


@pytest.mark.parametrize("spread", [1, 3, 10**9])
def test_id_positions_equal_a_binary_search(spread):
    from orthoap.adapters.colmap.arrays import id_positions

    rng = np.random.default_rng(spread)
    ids = np.unique(rng.integers(1, 500 * spread, 400)).astype(np.int64)
    query = np.concatenate([rng.choice(ids, 300), [0, ids[-1] + 1, -5, 2**62], ids[:3] + 1])
    pos = np.minimum(np.searchsorted(ids, query), len(ids) - 1)
    expect = np.where(ids[pos] == query, pos, -1)
    assert np.array_equal(id_positions(ids, query), expect)
    big = np.array([2**64 - 1, 2**63, ids[4]], np.uint64)  # COLMAP's 'no point' marker among uint64 ids
    assert id_positions(ids.astype(np.uint64), big).tolist() == [-1, -1, 4]
    assert id_positions(ids[:0], query).tolist() == [-1] * len(query)


@pytest.mark.parametrize("spread", [1, 10**12])
def test_first_duplicate_equals_sorting(spread):
    from orthoap.adapters.colmap.validate import _first_duplicate

    rng = np.random.default_rng(7)
    for _ in range(20):
        v = rng.integers(0, 50, rng.integers(0, 40)).astype(np.uint64) * np.uint64(spread)
        srt = np.sort(v)
        dup = np.flatnonzero(srt[1:] == srt[:-1])
        assert _first_duplicate(v) == (int(srt[dup[0]]) if dup.size else None)


# ---------------------------------------------------------------- GNSS priors: the mean residuals' σ in one solve


def test_prior_summary_sigmas_in_one_solve_equal_one_solve_each(tmp_path):
    from orthoap.adapters.georef import georeference
    from orthoap.adapters.gnss import read_gnss
    from orthoap.adapters.synthetic import DroneSpec, drone_project
    from orthoap.quality.prior_fit import _mean_sigmas, _prior_cov, prior_summary
    from orthoap.solve.adjustment import adjust

    spec = DroneSpec(strips=3, photos=8, gsd_m=0.025, gnss_sigma_xy_m=0.03, gnss_sigma_z_m=0.05, n_targets=4, seed=4)
    p = drone_project(tmp_path, spec)
    rec, arrays = read_model(p.model)
    res = adjust(georeference(rec, None, priors=read_gnss(p.geo), arrays=arrays).block)
    blk = res.block
    with np.errstate(invalid="ignore"):
        qll = np.nan_to_num(_prior_cov(blk) / res.sigma_ref**2, nan=0.0, posinf=0.0)
    rng = np.random.default_rng(0)
    combos = [(np.arange(k, len(blk.prior_image), 3), None) for k in range(3)] + [(np.arange(0), None)]
    combos = [(rows, rng.normal(size=(rows.size, 3))) for rows, _ in combos]

    def one(rows, a):  # the former _mean_sigma: one solve per combination
        if not rows.size:
            return float("nan")
        q_ll = float(np.einsum("na,nab,nb->", a, qll[rows], a))
        y = np.zeros(res.cofactors.n)
        y[(res.layout.eo_offset + 6 * blk.prior_image[rows][:, None] + np.arange(3)).ravel()] = a.ravel()
        q = q_ll - float(y @ res.cofactors.dot(y))
        return 0.0 if q <= 1e-9 * q_ll else float(res.sigma0 * np.sqrt(q))

    got = _mean_sigmas(res, qll, combos)
    np.testing.assert_allclose(got, [one(r, a) for r, a in combos], rtol=1e-12)
    summary = prior_summary(res)
    assert summary["by_strip"] and all(r["sigma"] is not None for r in summary["by_strip"])


# ---------------------------------------------------------------- undistortion: one buffer of rays


@pytest.mark.parametrize(
    "model, params",
    [
        ("SIMPLE_RADIAL", [2500.0, 1500.0, 1000.0, -0.05]),
        ("OPENCV", [2500.0, 2490.0, 1500.0, 1000.0, -0.05, 0.01, 1e-4, -2e-4]),
        ("FULL_OPENCV", [2500.0, 2490.0, 1500.0, 1000.0, -0.05, 0.01, 1e-4, -2e-4, 1e-3, 0.0, 0.0, 0.0]),
        ("PINHOLE", [2500.0, 2490.0, 1500.0, 1000.0]),
    ],
)
def test_undistortion_as_it_was(model, params):
    from orthoap.adapters.colmap.frames import _undistort_precise

    cam = pycolmap.Camera(model=model, width=3000, height=2000, params=params, camera_id=1)
    uv = np.vstack([np.random.default_rng(1).uniform(0, [3000, 2000], (500, 2)), [[1500.0, 1000.0], [0.0, 0.0]]])

    def as_it_was(uv, steps=2):
        n = np.asarray(cam.cam_from_img(uv), float)
        if not np.asarray(cam.extra_params_idxs()).size:
            return n
        h = 1e-7

        def img(nn):
            return np.asarray(cam.img_from_cam(np.column_stack([nn, np.ones(len(nn))]), check_cheirality=False))

        for _ in range(steps):
            f0 = img(n)
            r = f0 - uv
            jx = (img(n + [h, 0.0]) - f0) / h
            jy = (img(n + [0.0, h]) - f0) / h
            det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
            dn0 = (jy[:, 1] * r[:, 0] - jy[:, 0] * r[:, 1]) / det
            dn1 = (-jx[:, 1] * r[:, 0] + jx[:, 0] * r[:, 1]) / det
            n = n - np.column_stack([dn0, dn1])
        return n

    got, ref = _undistort_precise(cam, uv), as_it_was(uv)
    # the Newton polish stops once the rays reproject to within POLISHED_PX: the same rays to rounding, and
    # every ray reprojects onto its pixel (the independent check)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13)
    back = np.asarray(cam.img_from_cam(np.column_stack([got, np.ones(len(got))]), check_cheirality=False))
    assert np.max(np.abs(back - uv)) <= 1e-9


@pytest.mark.parametrize("which", [0, 1], ids=["one camera", "two cameras"])
def test_w_times_equals_the_sparse_w(adjusted_blocks, which):
    from orthoap.quality.statistics import _w_times

    ne = adjusted_blocks[which].precision.normal
    vp = np.random.default_rng(3).normal(size=(ne.W.shape[1], 7))
    np.testing.assert_allclose(_w_times(ne, vp), ne.W @ vp, rtol=1e-13, atol=1e-13 * np.abs(ne.W @ vp).max())


def test_json_text_is_the_json_of_the_result_one_record_a_line():
    import json

    from orthoap.report.results import json_text

    obj = {
        "sigma0": 0.5,
        "units": {"image": "px", "ground": "m"},
        "images": [{"name": "a", "xyz": [1.0, 2.0, 3.5]}, {"name": "b\n", "xyz": [4.0, 5.0, 6.0]}],
        "plots": {"x": [0.1, 0.2], "deep": {"k": [{"v": 1}]}},
        "empty": {},
        "none": [],
        "n": None,
    }
    text = json_text(obj)
    assert json.loads(text) == obj
    lines = text.splitlines()
    assert '  {"name": "a", "xyz": [1.0, 2.0, 3.5]},' in lines  # one image a line
    assert '  "deep": {"k": [{"v": 1}]}' in lines  # below the top two levels: one line
    assert lines[0] == "{" and lines[-1] == "}"
    with pytest.raises(ValueError):
        json_text({"bad": float("nan")})
