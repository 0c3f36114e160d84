"""Statistics of an adjustment: AP tests, correlations, orientation σ, check points, TS test.

Every function reads an ``AdjustmentResult`` and returns plain arrays or
dicts; reports only format what these return.

Conventions: σ0 and AP values in image units; t = b̂ / (σ0 √Q_bb) against
Student's t with the redundancy as degrees of freedom (two-sided p);
F = b̂ᵀ Q_bb⁻¹ b̂ / (m σ0²) against F(m, r). Angles φ, ω, κ in degrees and
their σ in arc minutes (rotation convention of ``orthoap.model.rotation``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy import special

from ..errors import OptionsError
from ..model.rotation import exp_so3, opk_from_matrix
from ..solve.adjustment import AdjustmentResult
from .ap_cross import ap_cross

__all__ = [
    "ap_table",
    "ap_correlations",
    "f_test",
    "orientation_table",
    "check_differences",
    "point_sigmas",
    "ts_test",
    "redundancy_numbers",
    "residual_cofactors",
    "unit_scale_um",
]


def unit_scale_um(units: str) -> float | None:
    """Micrometres per image unit (None for pixels)."""
    return {"mm": 1000.0, "um": 1.0, "µm": 1.0}.get(units)


def ap_indices(res: AdjustmentResult) -> list[tuple[int, str, int]]:
    """(camera index, parameter name, reduced index) of every AP unknown."""
    return _ap_indices(res)


def _ap_indices(res: AdjustmentResult):
    """(camera index, parameter name, reduced index) of every AP unknown."""
    out = []
    for j, cam in enumerate(res.block.cameras):
        sl = res.layout.ap_slice(j, cam.ap.n)
        if sl is None:
            continue
        for k, name in enumerate(cam.ap.names):
            out.append((j, name, sl.start + k))
    return out


def _ap_point_correlations(res: AdjustmentResult, rows: list[int]):
    """The largest |ρ| between each AP of ``rows`` and a free point coordinate: (|ρ| (n_rows,), its point
    (n_rows,), its axis 0-2 (n_rows,)), or None (no point coordinates: None too).

    Q_bp = −(Qcc W V⁻¹)_bp, the off-diagonal block of the inverse with the points eliminated, read a few
    APs at a time by ``ap_cross``.
    """
    prec = res.precision
    if prec is None or not prec.complete or not rows or res.sigma0 <= 0 or not res.block.n_points:
        return None
    return ap_cross(res, rows).corr


def ap_correlations(res: AdjustmentResult) -> dict[int, tuple[float, str]]:
    """For each AP's reduced index: the largest |ρ| with any other unknown (orientation, interior
    orientation, other APs, object points) and that partner's name (points as ``id:X``)."""
    out = {}
    if res.cofactors is None:
        return out
    d = np.sqrt(res.cofactors.diagonal())
    idx = [i for _, _, i in _ap_indices(res)]
    if not idx:
        return out
    q = res.cofactors.rows(idx)
    rho_pts = _ap_point_correlations(res, idx)
    for n, i in enumerate(idx):
        rho = q[n] / (d[i] * d)
        rho[i] = 0.0
        k = int(np.argmax(np.abs(rho)))
        best = (float(abs(rho[k])), res.layout.names[k])
        if rho_pts is not None:
            r_max, p, a = rho_pts[0][n], int(rho_pts[1][n]), int(rho_pts[2][n])
            if r_max > best[0]:
                best = (float(r_max), f"{res.block.point_ids[p]}:{'XYZ'[a]}")
        out[i] = best
    return out


def ap_table(res: AdjustmentResult, alpha: float = 0.05) -> list[dict]:
    """One row per AP: camera, name, value, sigma, t, p, significant, max_corr, max_corr_with."""
    if not 0 < alpha < 1:
        raise OptionsError(f"alpha must be in (0, 1), got {alpha}")
    rows = []
    corr = ap_correlations(res)
    dof = max(res.redundancy, 1)
    diag = res.cofactors.diagonal() if res.cofactors is not None else None
    for j, name, i in _ap_indices(res):
        cam = res.block.cameras[j]
        value = float(cam.ap_values[cam.ap.names.index(name)])
        sigma = float(res.sigma0 * np.sqrt(diag[i])) if diag is not None else float("nan")
        t = value / sigma if sigma > 0 else float("nan")
        p = float(2 * special.stdtr(float(dof), -abs(t))) if np.isfinite(t) else float("nan")  # t.sf
        mc, partner = corr.get(i, (float("nan"), ""))
        rows.append(
            {
                "camera": cam.name,
                "name": name,
                "value": value,
                "sigma": sigma,
                "t": float(t),
                "p": p,
                "significant": bool(p < alpha),
                "max_corr": mc,
                "max_corr_with": partner,
            }
        )
    return rows


def f_test(res: AdjustmentResult, names: list[str] | None = None, camera: int = 0) -> dict:
    """Group F-test of the named APs of one camera (all of them by default)."""
    cam = res.block.cameras[camera]
    sl = res.layout.ap_slice(camera, cam.ap.n)
    if sl is None or res.cofactors is None:
        return {"names": [], "m": 0, "F": float("nan"), "p": float("nan")}
    names = list(cam.ap.names) if names is None else list(names)
    idx = sl.start + cam.ap.index(names)
    b = cam.ap_values[cam.ap.index(names)]
    q = res.cofactors.rows(idx)[:, idx]
    m = len(idx)
    F = float(b @ np.linalg.solve(q, b) / (m * res.sigma0**2))
    p = float(special.fdtrc(float(m), float(max(res.redundancy, 1)), F))  # F(m, r).sf
    return {"names": names, "m": m, "F": F, "p": p}


def orientation_table(res: AdjustmentResult) -> dict:
    """Exterior orientation with σ: C (n, 3) ground units, opk_deg (n, 3), sigma_C, sigma_opk_arcmin."""
    blk = res.block
    opk = opk_from_matrix(blk.R)
    out = {"C": blk.C, "opk_deg": np.rad2deg(opk), "sigma_C": None, "sigma_opk_arcmin": None}
    if res.cofactors is None or res.layout.eo_offset < 0:
        return out
    n = blk.n_images
    im = np.arange(n)
    cov = res.sigma0**2 * res.cofactors.image_blocks(im, im, res.layout.eo_offset)  # (n, 6, 6)
    # φ, ω, κ as functions of the right-multiplied rotation increment: numerical Jacobian.
    eps = 1e-7
    jac = np.zeros((n, 3, 3))
    for a in range(3):
        dw = np.zeros((n, 3))
        dw[:, a] = eps
        d = opk_from_matrix(blk.R @ exp_so3(dw)) - opk
        jac[:, :, a] = (d + np.pi) % (2 * np.pi) - np.pi
    jac /= eps
    cov_opk = jac @ cov[:, 3:, 3:] @ jac.transpose(0, 2, 1)
    out["sigma_C"] = np.sqrt(np.clip(np.diagonal(cov[:, :3, :3], axis1=1, axis2=2), 0, None))
    out["sigma_opk_arcmin"] = np.rad2deg(np.sqrt(np.clip(np.diagonal(cov_opk, axis1=1, axis2=2), 0, None))) * 60
    return out


def point_sigmas(res: AdjustmentResult) -> np.ndarray | None:
    """σ_X, σ_Y, σ_Z of every object point (n_pt, 3), ground units."""
    if res.point_cov is None:
        return None
    return np.sqrt(np.clip(np.diagonal(res.point_cov, axis1=1, axis2=2), 0, None))


def check_differences(res: AdjustmentResult) -> dict:
    """Adjusted − known coordinates of the check points; RMS per axis (ground units)."""
    blk = res.block
    d = blk.X[blk.check_point] - blk.check_xyz
    if blk.meta.get("check_axes") == "xy":  # plan check points: their Z was never measured
        d[:, 2] = np.nan
    n = len(d)
    rmse = np.sqrt(np.mean(d**2, axis=0)) if n else np.full(3, np.nan)
    return {
        "ids": blk.point_ids[blk.check_point].tolist(),
        "diff": d,
        "n": n,
        "rmse": {"x": float(rmse[0]), "y": float(rmse[1]), "z": float(rmse[2])},
        "max_abs": {a: float(np.max(np.abs(d[:, i]))) if n else float("nan") for i, a in enumerate("xyz")},
    }


def residual_cofactors(res: AdjustmentResult) -> np.ndarray:
    """Cofactor blocks Q_ṽṽ (n_obs, 2, 2) of the weighted image residuals (x, y of one observation).

    Q_ṽṽ = I − Ã Q Ãᵀ in the weighted form (P = I); its diagonal are the redundancy numbers.
    Computed once per result (``Precision.residual_cofactors``): the analysis asks three times.
    """
    prec = res.precision
    if prec is None or prec.normal is None or prec.Qcc is None:
        raise OptionsError("residual cofactors need an adjustment run with covariance=True")
    return prec.residual_cofactors()


def redundancy_numbers(res: AdjustmentResult) -> np.ndarray:
    """Redundancy numbers r (n_obs, 2) of the image coordinates (Σ r = redundancy minus control rows)."""
    return np.diagonal(residual_cofactors(res), axis1=1, axis2=2).copy()


def _sub_areas(res: AdjustmentResult, k: int) -> np.ndarray:
    """Sub-area index of every observation: column (along x) * k + row (along y), from the -x/-y corner."""
    blk = res.block
    ci = blk.obs_camera
    w = np.array([c.width for c in blk.cameras])[ci]
    h = np.array([c.height for c in blk.cameras])[ci]
    x0 = np.array([c.x0 for c in blk.cameras])[ci]
    y0 = np.array([c.y0 for c in blk.cameras])[ci]
    u = np.clip(((blk.obs_xy[:, 0] - x0) / w + 0.5) * k, 0, k - 1e-9).astype(int)
    v = np.clip(((blk.obs_xy[:, 1] - y0) / h + 0.5) * k, 0, k - 1e-9).astype(int)
    return u * k + v


def _jacobian_t_groups(bs, d: np.ndarray, cols: np.ndarray, c0: int, c1: int, points: bool = True):
    """(Jcᵀ Z, Jpᵀ Z) for the columns c0:c1 of Z from the Jacobian blocks (``solve.linalg.BlockSchur``);
    only Jcᵀ Z with ``points=False``.

    Z (2k, n_col) has d[o, a] in row 2o + a, column cols[a, o]: one entry a row, so Jᵀ Z sums Jacobian
    rows per unknown's owner (point, image, camera) and column, without the sparse Jc (building it
    costs more than the sums); each sum runs over the rows in order, as the sparse product's does.
    Jc's columns as in ``BlockSchur.jc_dot``: 6 per image, then the camera-wide unknowns. Both in
    Fortran order, as scipy's dense form of a CSC product (the sparse path).
    """
    from ..solve import kernels  # numba: loaded with the first normal equations, not with the package

    st = bs.st
    k = len(st.obs_image)
    n, m, g = (st.n_img if st.eo else 0), st.n_pt, st.n_glob
    nc = c1 - c0
    flat = ((cols >= c0) & (cols < c1)).T.ravel()  # the rows 2o + a of Z in these columns
    rows = slice(None) if flat.all() else np.flatnonzero(flat)
    col = cols.T.ravel()[rows] - c0
    dd = d.reshape(2 * k)[rows]
    y = np.zeros((6 * n + g, nc), order="F")
    if n:
        y[: 6 * n] = kernels.owner_sums(bs.A.reshape(2 * k, 6)[rows], dd, np.repeat(st.obs_image, 2)[rows], col, n, nc)
    for a in (0, 1):
        obs = np.flatnonzero((cols[a] >= c0) & (cols[a] < c1))
        col_a, d_a = cols[a, obs] - c0, d[obs, a, None]
        for cb in bs.cams:
            J, local = (cb.jx, cb.cx) if a == 0 else (cb.jy, cb.cy)
            own, hit = _camera_rows(cb.obs, obs, k)
            y[6 * n + cb.col + local] += kernels.owner_sums(J[own], d_a[hit, 0], 0, col_a[hit], 1, nc)
    if not points:
        return y
    return y, kernels.owner_sums(bs.B.reshape(2 * k, 3)[rows], dd, np.repeat(st.obs_point, 2)[rows], col, m, nc)


def _camera_rows(cam_obs: np.ndarray, obs: np.ndarray, k: int):
    """(rows of the camera's blocks, positions in ``obs``) of the observations ``obs`` the camera holds.

    ``cam_obs`` ascending, as ``CameraBlock.obs``; slices when the camera holds all k observations.
    """
    if len(cam_obs) == k:
        return (slice(None), slice(None)) if len(obs) == k else (obs, slice(None))
    if not len(cam_obs):
        return obs[:0], obs[:0]
    own = np.searchsorted(cam_obs, obs)
    hit = np.flatnonzero(cam_obs[np.minimum(own, len(cam_obs) - 1)] == obs)
    return own[hit], hit


def _jacobian_t_z(ne, d: np.ndarray, cols: np.ndarray, c0: int, c1: int) -> tuple[np.ndarray, np.ndarray]:
    """(Jcᵀ Z, Jpᵀ Z) (dense) for the columns c0:c1 of Z: d[o, a] in row 2o + a, column cols[a, o]."""
    bs = getattr(ne, "blocks", None)
    if bs is not None:
        return _jacobian_t_groups(bs, d, cols, c0, c1)
    k = len(d)
    rows = np.stack([2 * np.arange(k), 2 * np.arange(k) + 1])
    sel = (cols >= c0) & (cols < c1)
    Z = sp.csc_matrix((d.T[sel], (rows[sel], cols[sel] - c0)), shape=(2 * k, c1 - c0))
    return (ne.Jc.T @ Z).toarray(), (ne.Jp.T @ Z).toarray()


def _w_times(ne, vp: np.ndarray) -> np.ndarray:
    """W vp (n, c) for vp (3m, c): from the blocks where the normal equations have them (W_e by the solver's
    compiled per-image sums, W_g dense), not from the sparse W, which nothing else of an analysis builds."""
    bs = getattr(ne, "blocks", None)
    if bs is None:
        return ne.W @ vp
    st = bs.st
    n, g = (st.n_img if st.eo else 0), st.n_glob
    out = np.empty((6 * n + g, vp.shape[1]))
    if n:
        out[: 6 * n] = bs.we_times(vp)
    if g:
        out[6 * n :] = bs.Wg.reshape(-1, g).T @ vp
    return out


def _block_variance_terms(bs, Vinv: np.ndarray, d: np.ndarray, cols: np.ndarray, c0: int, c1: int):
    """(y = Jcᵀz − W V⁻¹ p (n, c), pᵀ V⁻¹ p (c,)) for the columns c0:c1 from the Jacobian blocks, the point
    terms by the compiled per-point loop (``kernels.point_variance_terms``)."""
    from ..solve import kernels

    st = bs.st
    y = _jacobian_t_groups(bs, d, cols, c0, c1, points=False)  # Jcᵀ Z, Fortran order
    args = (bs.B, d, cols, c0, c1, Vinv, bs.WeT, bs.Wg, st.pt_order, st.pt_starts, st.obs_image, y)
    return y, kernels.point_variance_terms(*args)  # y −= W V⁻¹ p in place


def _mean_variance_ratios(res: AdjustmentResult, cell: np.ndarray, n_cells: int, r: np.ndarray) -> np.ndarray:
    """Σ rᵢ dᵢ² / (d_gᵀ Q_ṽṽ d_g) of every sub-area g and axis (n_cells, 2) (1 for uncorrelated residuals).

    d: σᵢ/σ_ref, so zᵀ Q_ṽṽ z is the variance factor of the sum of the raw residuals of the group;
    zᵀ Q_ṽṽ z = zᵀz − yᵀ Qcc y − pᵀ V⁻¹ p with p = Jpᵀz, y = Jcᵀz − W V⁻¹ p. All groups at once:
    the z of the groups are the columns of one matrix Z, Qcc y one multi-column solve. The block
    form sums p, V⁻¹ p, pᵀ V⁻¹ p and W V⁻¹ p point by point (``kernels.point_variance_terms``); the
    generic form works in pieces of columns on large blocks, to bound the dense Jpᵀ Z.
    """
    prec, blk = res.precision, res.block
    ne, Vinv = prec.normal, prec.Vinv
    m = len(Vinv)
    d = blk.obs_sigma / res.sigma_ref  # (k, 2)
    n_col = 2 * n_cells
    cols = np.stack([cell, n_cells + cell])  # (2, k) column of each observation's x and y: axis * n_cells + cell
    zz = np.bincount(cols.ravel(), weights=d.T.ravel() ** 2, minlength=n_col)
    num = np.bincount(cols.ravel(), weights=(r * d**2).T.ravel(), minlength=n_col)
    q = np.empty(n_col)
    bs = getattr(ne, "blocks", None)
    # the block form holds no (3m, c) array: all columns at once; else pieces of Jpᵀ Z of at most 128 MB
    step = n_col if bs is not None else max(1, min(n_col, (1 << 24) // max(3 * m, 1)))
    for c0 in range(0, n_col, step):
        c1 = min(n_col, c0 + step)
        if bs is not None:
            y, pvp = _block_variance_terms(bs, Vinv, d, cols, c0, c1)
        else:
            y, p = _jacobian_t_z(ne, d, cols, c0, c1)  # Jcᵀ Z (n, c), Jpᵀ Z (3m, c), Fortran order
            vp = np.matmul(Vinv, p.reshape(m, 3, -1)).reshape(3 * m, -1)
            y -= _w_times(ne, vp)
            pvp = np.sum(p * vp, axis=0)
        qy = prec.Qcc.dot(y).reshape(y.shape)
        q[c0:c1] = zz[c0:c1] - np.sum(y * qy, axis=0) - pvp
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(q > 0, num / np.where(q > 0, q, 1.0), np.nan)
    return out.reshape(2, n_cells).T


def ts_test(res: AdjustmentResult, k: int = 3, convention: str = "corrected", r: np.ndarray | None = None) -> dict:
    """The TS test of the image residuals (spec §5) over k × k sub-areas of the format, all images pooled.

    classic (spec §5 as written): TS = (1/K) Σ_i |A_i| √n_i / s_i, A_i the mean residual in sub-area i,
    n_i their number, s_i their empirical standard deviation (ddof = 1).

    corrected (default): each term is multiplied by √(Σ r_j / (1ᵀ Q_vv 1)) over the residuals of the
    sub-area, the ratio of the variance their mean would have if they were independent to the variance
    it has in this adjustment (residuals are correlated through the shared orientation and points,
    which depresses the classic TS below 0.8: about 0.67-0.70 on the simulated blocks). With the
    correction each term is ≈ |N(0, 1)| without systematic error, so TS ≈ 0.8; TS > 1 flags
    systematic error. Both values are returned (``classic_*``).
    """
    if k < 1:
        raise OptionsError(f"the number of sub-areas per side must be ≥ 1, got {k}")
    if convention not in ("corrected", "classic"):
        raise OptionsError(f"TS convention must be 'corrected' or 'classic', got {convention!r}")
    can_correct = res.precision is not None and res.precision.normal is not None and res.cofactors is not None
    if convention == "corrected" and not can_correct:
        convention = "classic"
    if convention == "corrected" and r is None:
        r = redundancy_numbers(res)
    cell = _sub_areas(res, k)
    counts = np.bincount(cell, minlength=k * k)
    ratios = _mean_variance_ratios(res, cell, k * k, r) if convention == "corrected" else None
    means = np.full((k * k, 2), np.nan)
    terms = {"classic": {"x": [], "y": []}, "corrected": {"x": [], "y": []}}
    for a, axis in enumerate("xy"):
        vals = res.residuals[:, a]
        s1 = np.bincount(cell, weights=vals, minlength=k * k)
        s2 = np.bincount(cell, weights=vals * vals, minlength=k * k)
        ok = counts >= 2
        mean = np.where(ok, s1 / np.maximum(counts, 1), np.nan)
        var = np.where(ok, (s2 - counts * np.where(ok, mean, 0) ** 2) / np.maximum(counts - 1, 1), np.nan)
        sd = np.sqrt(np.clip(var, 0, None))
        means[:, a] = mean
        for c in np.flatnonzero(ok & (sd > 0)):
            term = abs(mean[c]) * np.sqrt(counts[c]) / sd[c]
            terms["classic"][axis].append(term)
            if convention == "corrected":
                terms["corrected"][axis].append(term * np.sqrt(ratios[c, a]))

    def _m(v):
        return float(np.mean(v)) if len(v) else float("nan")

    use = terms[convention]
    cls = terms["classic"]
    text = {
        "classic": "TS = (1/K) sum_i |A_i| sqrt(n_i) / s_i (spec 5 as written)",
        "corrected": (
            "TS = (1/K) sum_i |A_i| sqrt(n_i) / s_i * sqrt(sum_i r / 1'Qvv 1) (corrected for correlated residuals)"
        ),
    }[convention]
    return {
        "convention": (
            f"{convention}: {text}; K = {k}x{k} sub-areas of the format, all images pooled, v = adjusted - "
            "measured, s_i with ddof = 1; no systematic error: TS ~ 0.8, TS > 1 flags it"
        ),
        "name": convention,
        "k": k,
        "x": _m(use["x"]),
        "y": _m(use["y"]),
        "all": _m(use["x"] + use["y"]),
        "classic_x": _m(cls["x"]),
        "classic_y": _m(cls["y"]),
        "classic_all": _m(cls["x"] + cls["y"]),
        "max_abs_mean": float(np.nanmax(np.abs(means))) if np.isfinite(means).any() else float("nan"),
        "cell_mean": means,  # (k*k, 2), cell = column (x) * k + row (y), from the -x/-y corner
        "cell_count": counts,
    }
