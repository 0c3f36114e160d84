"""The self-calibration analysis: adjustment + gross errors + AP selection → an ``Analysis`` and its JSON dict.

Order of work: robust reweighting or data snooping with rejection first (with
the full AP set, so blunders do not steer the selection), then AP selection,
then the statistics of the final adjustment. ``run_analysis`` returns the
``Analysis`` (``orthoap.workflows.analysis_record``); everything a report shows is in its
``to_dict()`` (the HTML report reads nothing else). ``analyse`` returns that
dict and the final adjustment.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..model.block import Block
from ..quality.ap_cross import ap_cross
from ..quality.ap_effect import ap_effects, block_gsd
from ..quality.blunders import robust_adjust, snoop
from ..quality.control_fit import control_fit
from ..quality.cross_validation import cross_validate
from ..quality.selection import select_aps
from ..quality.statistics import ap_indices, f_test, redundancy_numbers
from ..quality.vce import estimate_variance_components
from ..report.results import result_to_dict
from ..solve.adjustment import AdjustmentResult, adjust
from .analysis_options import AnalysisOptions
from .analysis_record import Analysis, Sections

__all__ = ["AnalysisOptions", "Analysis", "analyse", "run_analysis", "per_image_table", "plot_data", "qa_check"]


def per_image_table(res: AdjustmentResult, r: np.ndarray | None) -> list[dict]:
    """σ0 (from the image's residuals and redundancy numbers) and residual RMS per image."""
    blk = res.block
    n = blk.n_images
    wv = res.residuals * res.sigma_ref / blk.obs_sigma
    cnt = np.bincount(blk.obs_image, minlength=n)
    ss = np.bincount(blk.obs_image, weights=(wv**2).sum(axis=1), minlength=n)
    rx = np.bincount(blk.obs_image, weights=res.residuals[:, 0] ** 2, minlength=n)
    ry = np.bincount(blk.obs_image, weights=res.residuals[:, 1] ** 2, minlength=n)
    red = np.bincount(blk.obs_image, weights=r.sum(axis=1), minlength=n) if r is not None else None
    rows = []
    for i in range(n):
        c = max(cnt[i], 1)
        s0 = float(np.sqrt(ss[i] / red[i])) if red is not None and red[i] > 0 else None
        rows.append(
            {
                "image": str(blk.image_ids[i]),
                "n_obs": int(cnt[i]),
                "sigma0": s0,
                "rms_x": float(np.sqrt(rx[i] / c)),
                "rms_y": float(np.sqrt(ry[i] / c)),
                "redundancy": float(red[i]) if red is not None else None,
            }
        )
    return rows


def plot_data(res: AdjustmentResult, bins: int = 10, grid: int = 11) -> dict:
    """Binned residual field over the format, the AP distortion field per camera, check-point positions."""
    blk = res.block
    fields = []
    for j, cam in enumerate(blk.cameras):
        sel = blk.obs_camera == j
        x = blk.obs_xy[sel, 0] - cam.x0
        y = blk.obs_xy[sel, 1] - cam.y0
        u = np.clip(((x / cam.width) + 0.5) * bins, 0, bins - 1e-9).astype(int)
        v = np.clip(((y / cam.height) + 0.5) * bins, 0, bins - 1e-9).astype(int)
        cell = u * bins + v
        cnt = np.bincount(cell, minlength=bins * bins)
        mx = np.bincount(cell, weights=res.residuals[sel, 0], minlength=bins * bins) / np.maximum(cnt, 1)
        my = np.bincount(cell, weights=res.residuals[sel, 1], minlength=bins * bins) / np.maximum(cnt, 1)
        cu, cv = np.meshgrid(np.arange(bins), np.arange(bins), indexing="ij")
        gx, gy = np.meshgrid(np.linspace(-0.5, 0.5, grid) * cam.width, np.linspace(-0.5, 0.5, grid) * cam.height)
        dx, dy = cam.ap.delta(gx.ravel(), gy.ravel(), cam.ap_values)
        fields.append(
            {
                "camera": cam.name,
                "width": cam.width,
                "height": cam.height,
                "residual_bins": {
                    "x": ((cu.ravel() + 0.5) / bins - 0.5) * cam.width,
                    "y": ((cv.ravel() + 0.5) / bins - 0.5) * cam.height,
                    "vx": mx,
                    "vy": my,
                    "n": cnt,
                },
                "distortion": {"x": gx.ravel(), "y": gy.ravel(), "dx": dx, "dy": dy, "ap_set": cam.ap.name},
            }
        )
    return {"cameras": fields, "check_xyz": blk.check_xyz, "control_xyz": blk.control_xyz}


def is_colmap_block(block: Block) -> bool:
    return "colmap" in block.meta


def _min_ground(res: AdjustmentResult, opt: AnalysisOptions) -> tuple[float | None, float]:
    gsd = block_gsd(res)
    if opt.min_ground_effect is not None:
        return opt.min_ground_effect, gsd
    if res.block.image_units == "px" and np.isfinite(gsd):
        return opt.ground_effect_gsd * gsd, gsd
    return None, gsd


def ts_practical(ts: dict, sigma0: float, fraction: float) -> dict:
    """The practical size beside TS: the largest sub-area mean residual, in image units and in σ0, and the verdict."""
    big = ts.get("max_abs_mean")
    rel = big / sigma0 if big is not None and np.isfinite(big) and sigma0 > 0 else None
    t = ts.get("all")
    if t is None or not np.isfinite(t):
        verdict = "not tested"
    elif t <= 1.0:
        verdict = "no systematic error detected"
    elif rel is not None and rel < fraction:
        verdict = "significant but negligible"
    else:
        verdict = "systematic error remains"
    return {"max_mean": big, "max_mean_over_sigma0": rel, "negligible_below_sigma0": fraction, "verdict": verdict}


def snoop_summary(w: np.ndarray, t: np.ndarray, alpha0: float, n_flagged: int) -> dict:
    """Counts, chance expectation, |w| quantiles and a histogram of w (the normalised residuals)."""
    aw = np.abs(w).ravel()
    edges = np.arange(-6.0, 6.01, 0.25)
    counts, _ = np.histogram(np.clip(w.ravel(), -5.999, 5.999), bins=edges)
    return {
        "n_flagged": int(n_flagged),
        "n_tests": int(t.size),
        "alpha0": alpha0,
        "n_expected": float(alpha0 * t.size),
        "w_quantiles": {q: float(np.percentile(aw, float(q))) if aw.size else None for q in ("50", "90", "99", "99.9")}
        | {"max": float(aw.max()) if aw.size else None},
        "histogram": {"edges": edges, "counts": counts, "clipped_at": 6.0, "of": "Baarda w per coordinate"},
    }


def _ap_effect_rows(rows: list[dict], res: AdjustmentResult, min_ground: float | None) -> dict | None:
    """Adds image_effect / ground_effect / relevant to the AP ``rows``; returns the Z-effect map of the largest."""
    indices = ap_indices(res)
    effects = ap_effects(res, indices) if res.cofactors is not None else []
    by_key = {(e["camera"], e["name"]): e for e in effects}
    for row in rows:
        e = by_key.get((row["camera"], row["name"]))
        if e is None:
            continue
        row["image_effect"] = e["image_effect"]
        row["ground_effect"] = e["ground_effect"]
        g = max((v for v in e["ground_effect"]["rms"].values() if v is not None), default=None)
        row["relevant"] = None if min_ground is None or g is None else bool(g >= min_ground)
    if not effects:
        return None
    blk = res.block

    def size(e):
        return max((v for v in e["ground_effect"]["rms"].values() if v is not None), default=0.0)

    k = max(range(len(effects)), key=lambda i: size(effects[i]))
    big = effects[k]
    kept = ap_cross(res, [i for _, _, i in indices])  # the pass ap_effects made: its shifts at the plot's points
    idx, shift = kept.plot_points, kept.plot_shifts[k]
    return {
        "camera": big["camera"],
        "name": big["name"],
        "x": blk.X[idx, 0],
        "y": blk.X[idx, 1],
        "dx": shift[:, 0],
        "dy": shift[:, 1],
        "dz": shift[:, 2],
        "units": blk.ground_units,
        "meaning": "points adjusted without this AP minus with it (first order)",
    }


def _weighted_adjustment(block: Block, opt: AnalysisOptions):
    """(adjustment, adjustment with the stated σ, VarianceComponents or None): VCE when on, else one adjustment."""
    vce_on = is_colmap_block(block) if opt.vce is None else bool(opt.vce)
    if not vce_on:
        res = adjust(block, opt.adjust)
        return res, res, None
    components = estimate_variance_components(block, opt.adjust, opt.vce_options)
    return components.result, components.first, components


def _gross_errors(block: Block, res: AdjustmentResult, opt: AnalysisOptions) -> tuple[AdjustmentResult, dict]:
    """Robust reweighting (of ``block``) or data snooping with rejection (of ``res``) when asked for.

    Returns the adjustment and the ``blunders`` section.
    """
    blunders: dict = {"method": None, "alpha0": opt.alpha0, "flagged": []}
    if opt.robust:
        res, rows, _ = robust_adjust(block, opt.adjust, alpha0=opt.alpha0)
        blunders.update(method="robust (Huber, c = 2.5, on v/sigma)", flagged=rows)
    elif opt.reject:
        snooped = snoop(res, opt.alpha0, reject=True, options=opt.adjust)
        res = snooped.result
        blunders.update(
            method="Baarda data snooping with rejection (largest |w| per point and round)",
            critical_value=snooped.critical_value,
            rounds=snooped.rounds,
            flagged=snooped.flagged,
            rejected=len(snooped.flagged),
        )
    return res, blunders


def _list_outliers(res: AdjustmentResult, opt: AnalysisOptions, blunders: dict) -> None:
    """Data snooping without rejection: the w-test outliers of the final adjustment into ``blunders``."""
    snooped = snoop(res, opt.alpha0, reject=False)
    blunders.update(method="Baarda data snooping (w-test, listed only)", critical_value=snooped.critical_value)
    blunders["flagged"] = snooped.flagged
    blunders["summary"] = snoop_summary(snooped.w, snooped.t, opt.alpha0, len(snooped.flagged))


def _statistics(res: AdjustmentResult, opt: AnalysisOptions, min_ground: float | None) -> tuple[dict, dict | None]:
    """``result_to_dict`` with the group F-tests, the AP rows' flags and effects, ``ts.practical``; the effect map."""
    group_tests = [dict(label="group", **f_test(res, list(g))) for g in opt.f_groups]
    stats = result_to_dict(res, alpha=opt.alpha, ts_k=opt.ts_k)
    stats["f_test"] += group_tests
    for row in stats["ap"]:
        row["highly_correlated"] = bool(row["max_corr"] is not None and row["max_corr"] > opt.max_corr)
    effect_map = _ap_effect_rows(stats["ap"], res, min_ground)
    stats["ts"]["practical"] = ts_practical(stats["ts"], res.sigma0, opt.ts_negligible)
    return stats, effect_map


def _vce_sections(components, opt: AnalysisOptions) -> tuple[list | None, dict]:
    """(``variance_components``, ``vce``) sections."""
    if components is None:
        off = "frame block with stated σ" if opt.vce is None else "off"
        return None, {"rounds": [], "converged": None, "off": off}
    rounds = {"rounds": components.rounds, "converged": components.converged, "max_rounds": opt.vce_options.max_rounds}
    return components.groups, rounds


def run_analysis(block: Block, options: AnalysisOptions | None = None) -> Analysis:
    """Run the analysis (module docstring); ``Analysis.to_dict()`` is its JSON."""
    from ..report.gnss_report import gnss_report

    opt = options or AnalysisOptions()
    opt.check()
    res, stated, components = _weighted_adjustment(block, opt)
    if components is not None:
        block = res.block  # re-weighted, at the solution
    res, blunders = _gross_errors(block, res, opt)
    min_ground, gsd = _min_ground(res, opt)
    selection = None
    if opt.select and any(c.ap.n for c in res.block.cameras):
        sel = select_aps(res.block, opt.adjust, opt.alpha, opt.max_corr, opt.progress, min_ground_effect=min_ground)
        res = sel.result
        selection = {"kept": sel.kept, "dropped": sel.dropped, "trace": sel.trace, "kept_reasons": sel.kept_reasons}
    redundancy = redundancy_numbers(res) if res.cofactors is not None else None
    if opt.snoop and not opt.reject and not opt.robust:
        _list_outliers(res, opt, blunders)
    stats, effect_map = _statistics(res, opt, min_ground)
    per_image = per_image_table(res, redundancy)
    plots = plot_data(res)
    if effect_map is not None:
        plots["ground_effect"] = effect_map
    variance_components, vce = _vce_sections(components, opt)
    sigma_hat = {g["group"]: g["sigma_hat"] for g in (variance_components or []) if g["sigma_hat"] is not None}
    fit = control_fit(stated, opt.alpha0, sigma_hat)
    loo = cross_validate(res, opt.cross_validate, replace(opt.adjust, covariance=False)) if opt.cross_validate else None
    thresholds = {
        "alpha": opt.alpha,
        "max_corr": opt.max_corr,
        "alpha0": opt.alpha0,
        "ts_k": opt.ts_k,
        "min_ground_effect": min_ground,
        "ts_negligible": opt.ts_negligible,
    }
    sections = Sections(
        statistics=stats,
        selection=selection,
        blunders=blunders,
        per_image=per_image,
        redundancy_numbers=None
        if redundancy is None
        else {"min": float(redundancy.min()), "mean": float(redundancy.mean()), "sum": float(redundancy.sum())},
        plots=plots,
        variance_components=variance_components,
        vce=vce,
        control_fit=fit,
        cross_validation=loo,
        gsd=gsd,
        thresholds=thresholds,
        priors_and_doming=gnss_report(res, stated, opt.alpha0, opt.doming, opt.adjust),
    )
    return Analysis(res, sections, opt)


def analyse(block: Block, options: AnalysisOptions | None = None) -> tuple[dict, AdjustmentResult]:
    """Run the analysis; returns (JSON-ready dict, final adjustment): ``run_analysis``'s ``to_dict()`` and result."""
    analysis = run_analysis(block, options)
    return analysis.to_dict(), analysis.result


def qa_check(d: dict, max_ts: float | None, max_sigma0: float | None, max_check_rmse: float | None) -> dict:
    """The QA record {thresholds, failed, passed} of result ``d`` (not modified); σ0 in image units, RMSE ground."""
    fails = []
    if not d.get("success", False):
        fails.append(f"adjustment did not converge: {d.get('message')}")
    if max_ts is not None and (d["ts"]["all"] is None or d["ts"]["all"] > max_ts):
        fails.append(f"TS(all) {d['ts']['all']} > {max_ts}")
    if max_sigma0 is not None and d["sigma0"] > max_sigma0:
        fails.append(f"sigma0 {d['sigma0']:.6g} {d['units']['sigma0']} > {max_sigma0}")
    if max_check_rmse is not None and d["check"]["n"]:
        worst = max(v for v in d["check"]["rmse"].values() if v is not None)
        if worst > max_check_rmse:
            fails.append(f"check-point RMSE {worst:.4g} {d['units']['ground']} > {max_check_rmse}")
    return {
        "thresholds": {"max_ts": max_ts, "max_sigma0": max_sigma0, "max_check_rmse": max_check_rmse},
        "failed": fails,
        "passed": not fails,
    }
