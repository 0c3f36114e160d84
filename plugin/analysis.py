"""The self-calibration analysis: adjustment + gross errors + AP selection → one JSON-ready dict.

Order of work: robust reweighting or data snooping with rejection first (with
the full AP set, so blunders do not steer the selection), then AP selection,
then the statistics of the final adjustment. Everything a report shows is in
the returned dict (the HTML report reads nothing else).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .adjustment import AdjustmentResult, AdjustOptions, adjust
from .block import Block
from .blunders import robust_adjust, snoop
from .errors import OptionsError
from .results import jsonable, result_to_dict
from .selection import select_aps
from .statistics import f_test, redundancy_numbers

__all__ = ["AnalysisOptions", "analyse", "per_image_table", "plot_data", "qa_check"]


@dataclass(frozen=True)
class AnalysisOptions:
    """What to analyse. Thresholds are echoed into the JSON (``thresholds``)."""

    adjust: AdjustOptions = field(default_factory=AdjustOptions)
    alpha: float = 0.05  # AP t/F tests
    max_corr: float = 0.85  # |ρ| flag and selection threshold
    select: bool = False
    snoop: bool = False  # list w-test outliers of the final adjustment
    reject: bool = False  # iterative data snooping with removal, then re-adjust
    robust: bool = False  # Huber reweighting
    alpha0: float = 0.001  # w-test
    ts_k: int = 3
    f_groups: tuple = ()  # extra F-tests: tuples of AP names (first camera)
    progress: bool = False

    def check(self) -> None:
        self.adjust.check()
        if not 0 < self.alpha < 1 or not 0 < self.alpha0 < 1:
            raise OptionsError("alpha and alpha0 must lie in (0, 1)")
        if not 0 < self.max_corr <= 1:
            raise OptionsError("max_corr must lie in (0, 1]")
        if self.robust and self.reject:
            raise OptionsError("choose either robust reweighting or rejection by data snooping, not both")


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


def analyse(block: Block, options: AnalysisOptions | None = None) -> tuple[dict, AdjustmentResult]:
    """Run the analysis; returns (JSON-ready dict, final adjustment)."""
    opt = options or AnalysisOptions()
    opt.check()
    blunders: dict = {"method": None, "alpha0": opt.alpha0, "flagged": []}
    if opt.robust:
        res, rows, _ = robust_adjust(block, opt.adjust, alpha0=opt.alpha0)
        blunders.update(method="robust (Huber, c = 2.5, on v/sigma)", flagged=rows)
    else:
        res = adjust(block, opt.adjust)
        if opt.reject:
            sn = snoop(res, opt.alpha0, reject=True, options=opt.adjust)
            res = sn.result
            blunders.update(
                method="Baarda data snooping with rejection (largest |w| per point and round)",
                critical_value=sn.critical_value,
                rounds=sn.rounds,
                flagged=sn.flagged,
                rejected=len(sn.flagged),
            )
    selection = None
    if opt.select and any(c.ap.n for c in res.block.cameras):
        sel = select_aps(res.block, opt.adjust, opt.alpha, opt.max_corr, opt.progress)
        res = sel.result
        selection = {"kept": sel.kept, "dropped": sel.dropped, "trace": sel.trace}
    r = redundancy_numbers(res) if res.cofactors is not None else None
    if opt.snoop and not opt.reject and not opt.robust:
        sn = snoop(res, opt.alpha0, reject=False)
        blunders.update(method="Baarda data snooping (w-test, listed only)", critical_value=sn.critical_value)
        blunders["flagged"] = sn.flagged
    extra_f = [dict(label="group", **f_test(res, list(g))) for g in opt.f_groups]
    d = result_to_dict(res, alpha=opt.alpha, ts_k=opt.ts_k)
    d["f_test"] += extra_f
    for row in d["ap"]:
        row["highly_correlated"] = bool(row["max_corr"] is not None and row["max_corr"] > opt.max_corr)
    d["selection"] = selection
    d["blunders"] = blunders
    d["per_image"] = per_image_table(res, r)
    if r is not None:
        d["redundancy_numbers"] = {"min": float(r.min()), "mean": float(r.mean()), "sum": float(r.sum())}
    d["plots"] = plot_data(res)
    d["thresholds"] = {"alpha": opt.alpha, "max_corr": opt.max_corr, "alpha0": opt.alpha0, "ts_k": opt.ts_k}
    return jsonable(d), res


def qa_check(d: dict, max_ts: float | None, max_sigma0: float | None, max_check_rmse: float | None) -> list[str]:
    """The QA thresholds that fail (empty when all hold). σ0 in image units, RMSE in ground units."""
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
    d["qa"] = {
        "thresholds": {"max_ts": max_ts, "max_sigma0": max_sigma0, "max_check_rmse": max_check_rmse},
        "failed": fails,
        "passed": not fails,
    }
    return fails
