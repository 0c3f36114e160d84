"""Statistics of an adjustment: AP tests, correlations, orientation σ, check points, TS test.

Every function reads an ``AdjustmentResult`` and returns plain arrays or
dicts; reports only format what these return.

Conventions: σ0 and AP values in image units; t = b̂ / (σ0 √Q_bb) against
Student's t with the redundancy as degrees of freedom (two-sided p);
F = b̂ᵀ Q_bb⁻¹ b̂ / (m σ0²) against F(m, r). Angles φ, ω, κ in degrees and
their σ in arc minutes (rotation convention of ``orthoap.rotation``).
"""

from __future__ import annotations

import numpy as np
from scipy import stats as sps

from .adjustment import AdjustmentResult
from .errors import OptionsError
from .rotation import exp_so3, opk_from_matrix

__all__ = [
    "ap_table",
    "ap_correlations",
    "f_test",
    "orientation_table",
    "check_differences",
    "point_sigmas",
    "ts_test",
    "unit_scale_um",
]


def unit_scale_um(units: str) -> float | None:
    """Micrometres per image unit (None for pixels)."""
    return {"mm": 1000.0, "um": 1.0, "µm": 1.0}.get(units)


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


def ap_correlations(res: AdjustmentResult) -> dict[int, tuple[float, str]]:
    """For each AP's reduced index: the largest |ρ| with any other reduced unknown and its partner."""
    out = {}
    if res.Qcc is None:
        return out
    q = res.Qcc
    d = np.sqrt(np.diag(q))
    for _, _, i in _ap_indices(res):
        rho = q[i] / (d[i] * d)
        rho[i] = 0.0
        k = int(np.argmax(np.abs(rho)))
        out[i] = (float(abs(rho[k])), res.layout.names[k])
    return out


def ap_table(res: AdjustmentResult, alpha: float = 0.05) -> list[dict]:
    """One row per AP: camera, name, value, sigma, t, p, significant, max_corr, max_corr_with."""
    if not 0 < alpha < 1:
        raise OptionsError(f"alpha must be in (0, 1), got {alpha}")
    rows = []
    corr = ap_correlations(res)
    dof = max(res.redundancy, 1)
    for j, name, i in _ap_indices(res):
        cam = res.block.cameras[j]
        value = float(cam.ap_values[cam.ap.names.index(name)])
        sigma = float(res.sigma0 * np.sqrt(res.Qcc[i, i])) if res.Qcc is not None else float("nan")
        t = value / sigma if sigma > 0 else float("nan")
        p = float(2 * sps.t.sf(abs(t), dof)) if np.isfinite(t) else float("nan")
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
    if sl is None or res.Qcc is None:
        return {"names": [], "m": 0, "F": float("nan"), "p": float("nan")}
    names = list(cam.ap.names) if names is None else list(names)
    idx = sl.start + cam.ap.index(names)
    b = cam.ap_values[cam.ap.index(names)]
    q = res.Qcc[np.ix_(idx, idx)]
    m = len(idx)
    F = float(b @ np.linalg.solve(q, b) / (m * res.sigma0**2))
    p = float(sps.f.sf(F, m, max(res.redundancy, 1)))
    return {"names": names, "m": m, "F": F, "p": p}


def orientation_table(res: AdjustmentResult) -> dict:
    """Exterior orientation with σ: C (n, 3) ground units, opk_deg (n, 3), sigma_C, sigma_opk_arcmin."""
    blk = res.block
    opk = opk_from_matrix(blk.R)
    out = {"C": blk.C, "opk_deg": np.rad2deg(opk), "sigma_C": None, "sigma_opk_arcmin": None}
    if res.Qcc is None or res.layout.eo_offset < 0:
        return out
    n = blk.n_images
    idx = res.layout.eo_offset + 6 * np.arange(n)[:, None] + np.arange(6)
    cov = res.sigma0**2 * res.Qcc[idx[:, :, None], idx[:, None, :]]  # (n, 6, 6)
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
    n = len(d)
    rmse = np.sqrt(np.mean(d**2, axis=0)) if n else np.full(3, np.nan)
    return {
        "ids": blk.point_ids[blk.check_point].tolist(),
        "diff": d,
        "n": n,
        "rmse": {"x": float(rmse[0]), "y": float(rmse[1]), "z": float(rmse[2])},
        "max_abs": {a: float(np.max(np.abs(d[:, i]))) if n else float("nan") for i, a in enumerate("xyz")},
    }


def ts_test(res: AdjustmentResult, k: int = 3) -> dict:
    """The TS test of the image residuals (spec §5) over k × k sub-areas, all images pooled.

    TS = (1/K) Σ_i |A_i| √n_i / s_i with A_i the mean residual in sub-area i,
    n_i the number of residuals there and s_i their empirical standard
    deviation (ddof = 1). Without systematic error each term is about
    |N(0, 1)|, so TS ≈ 0.8; TS > 1 flags systematic error. Sub-areas with fewer
    than 2 residuals are left out. Residuals v = adjusted − measured.
    """
    if k < 1:
        raise OptionsError(f"the number of sub-areas per side must be ≥ 1, got {k}")
    blk = res.block
    cams = blk.cameras
    ci = blk.obs_camera
    w = np.array([c.width for c in cams])[ci]
    h = np.array([c.height for c in cams])[ci]
    x0 = np.array([c.x0 for c in cams])[ci]
    y0 = np.array([c.y0 for c in cams])[ci]
    # Sub-areas over the format, measured from the format centre (the PP offset is ignored).
    u = np.clip(((blk.obs_xy[:, 0] - x0) / w + 0.5) * k, 0, k - 1e-9).astype(int)
    vv = np.clip(((blk.obs_xy[:, 1] - y0) / h + 0.5) * k, 0, k - 1e-9).astype(int)
    cell = u * k + vv
    terms = {"x": [], "y": []}
    means = np.full((k * k, 2), np.nan)
    counts = np.bincount(cell, minlength=k * k)
    for a, axis in enumerate("xy"):
        r = res.residuals[:, a]
        s1 = np.bincount(cell, weights=r, minlength=k * k)
        s2 = np.bincount(cell, weights=r * r, minlength=k * k)
        ok = counts >= 2
        mean = np.where(ok, s1 / np.maximum(counts, 1), np.nan)
        var = np.where(ok, (s2 - counts * mean**2) / np.maximum(counts - 1, 1), np.nan)
        sd = np.sqrt(np.clip(var, 0, None))
        good = ok & (sd > 0)
        terms[axis] = np.abs(mean[good]) * np.sqrt(counts[good]) / sd[good]
        means[:, a] = mean
    tsx = float(np.mean(terms["x"])) if len(terms["x"]) else float("nan")
    tsy = float(np.mean(terms["y"])) if len(terms["y"]) else float("nan")
    both = np.concatenate([terms["x"], terms["y"]])
    return {
        "convention": (
            f"TS = (1/K) sum_i |A_i| sqrt(n_i) / s_i over K = {k}x{k} sub-areas of the format, all images "
            "pooled, residual v = adjusted - measured, s_i with ddof=1; no systematic error: TS ~ 0.8"
        ),
        "k": k,
        "x": tsx,
        "y": tsy,
        "all": float(np.mean(both)) if both.size else float("nan"),
        "max_abs_mean": float(np.nanmax(np.abs(means))) if np.isfinite(means).any() else float("nan"),
        "cell_mean": means,  # (k*k, 2), cell index = column (x) * k + row (y), from -x/-y corner
        "cell_count": counts,
    }
