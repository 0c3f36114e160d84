"""Prior-fit test: do the GNSS camera positions fit their stated σ, and do they share a systematic error?

For every projection-centre prior C_gnss (ground units) with covariance Σ and adjusted centre Ĉ:

    v = Ĉ − C_gnss,   v / σ (σ² the diagonal of Σ),   w = v / σ_v per axis,

with Q_vv = Q_ll − Q_ĈĈ, Q_ll = Σ / σ_ref² (the prior's cofactor, P = σ_ref² Σ⁻¹) and Q_ĈĈ the 3 × 3
position block of the cofactors of the reduced unknowns (``res.cofactors``, ``res.layout``);
σ_v = σ_ref √diag(Q_vv). Baarda's w is judged two-sided at α0 against the a-priori variance factor
(as ``control_fit`` does): a prior is ``ok`` when no axis exceeds the critical value. Outlying
positions are named, largest |w| first.

Systematic errors. The mean residual per axis, v̄ = aᵀv with a = 1/n on that axis of every prior,
has σ(v̄) = σ0 √(aᵀ Q_vv a), computed with the full correlations: aᵀ Q_ll a from Σ and aᵀ Q_ĈĈ a by
one solve with the cofactors (``Cofactors.dot``). A constant offset between the GNSS frame and the
targets (another vertical datum, a wrong antenna height) shows as a significant v̄ when the targets
hold the block; with priors alone the datum absorbs it (σ(v̄) = 0 is reported then). The mean
residual along the flight direction per strip, with its σ and t = mean / σ, shows a time offset
between camera and GNSS: the positions then lie a constant distance ahead of (or behind) the
cameras, the same sign along each strip's own direction (``mean_along``), so alternating signs
along the block's fixed strip axis in a serpentine flight (``mean_axis``, the first strip's
direction).

Strips (``detect_strips``): images in natural name order (digit runs compared as numbers: the
capture order of camera file names); the legs between consecutive projection centres in plan; a
strip is a run of at least ``min_legs`` (2) consecutive legs whose heading stays within
``max_turn_deg`` (20°) of the run's first leg and whose length is at most 3 × the median leg
length. The images spanned by a run form the strip; images on no run (turns, isolated images) are
in none. The flight direction of a strip is the unit mean of its legs (plan, ground frame).
"""

from __future__ import annotations

import re

import numpy as np

from ..solve.adjustment import AdjustmentResult
from .control_fit import critical_w, finite_or_none, fit_row

__all__ = ["prior_fit", "prior_summary", "detect_strips", "prior_residual_cofactors"]

_AXES = "xyz"


def _natural_key(s: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def _prior_cov(blk) -> np.ndarray:
    """Σ (n, 3, 3) of every prior: the full covariance, else diag(σ²) (inf where an axis is free)."""
    if blk.prior_cov is not None:
        return blk.prior_cov
    return np.einsum("na,ab->nab", blk.prior_sigma**2, np.eye(3))


def prior_residual_cofactors(res: AdjustmentResult) -> np.ndarray:
    """Q_vv (n_prior, 3, 3) = Σ / σ_ref² − Q_ĈĈ of the prior residuals (σ_ref units); NaN without cofactors."""
    blk = res.block
    pi = blk.prior_image
    if not pi.size or res.cofactors is None or res.layout.eo_offset < 0:
        return np.full((len(pi), 3, 3), np.nan)
    qcc = res.cofactors.image_blocks(pi, pi, res.layout.eo_offset)[:, :3, :3]
    with np.errstate(invalid="ignore"):
        return _prior_cov(blk) / res.sigma_ref**2 - qcc


def prior_fit(res: AdjustmentResult, alpha0: float = 0.001) -> list[dict]:
    """One row per prior: {id, v, v_over_sigma, w, sigma, ok, message} (module docstring), ground units."""
    blk = res.block
    pi = blk.prior_image
    if not pi.size:
        return []
    v = blk.C[pi] - blk.prior_xyz
    s = blk.prior_sigma
    weighted = np.isfinite(s) & (s > 0)
    qvv = prior_residual_cofactors(res)
    var_v = res.sigma_ref**2 * np.diagonal(qvv, axis1=1, axis2=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        ok_var = weighted & (var_v > 1e-12 * np.where(weighted, s, 1.0) ** 2)
        w = np.where(ok_var, v / np.sqrt(np.where(ok_var, var_v, 1.0)), np.nan)
        vs = np.where(weighted, v / np.where(weighted, s, 1.0), np.nan)
    crit = critical_w(alpha0)
    unit = blk.ground_units
    bad_all = np.abs(np.nan_to_num(w)) > crit
    rows = []
    # plain floats row by row (tolist): fit_row's per-value conversions then cost no numpy scalars
    for k, (i, vk, vsk, wk, sk) in enumerate(zip(pi, v.tolist(), vs.tolist(), w.tolist(), s.tolist())):
        name = str(blk.image_ids[i])
        bad = bad_all[k]
        ok = not bool(bad.any())
        msg = None
        if not ok:
            parts = [f"{a} residual {v[k, j]:+.3g} {unit} (w {w[k, j]:+.3g})" for j, a in enumerate(_AXES) if bad[j]]
            msg = (
                f"{name}: GNSS position does not fit: " + ", ".join(parts) + f" beyond ±{crit:.3g} at α0 {alpha0:g}; "
                "a GNSS blunder (float fix, multipath) or a σ too small"
            )
        rows.append(fit_row(name, vk, vsk, wk, sk, ok, msg))
    return rows


def detect_strips(names, C: np.ndarray, max_turn_deg: float = 20.0, min_legs: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Strip index of every image (-1: none) and the unit flight direction (n_strip, 3) (module docstring)."""
    n = len(names)
    strip = np.full(n, -1, np.int64)
    if n < min_legs + 1:
        return strip, np.zeros((0, 3))
    order = np.array(sorted(range(n), key=lambda i: _natural_key(str(names[i]))), np.int64)
    legs = np.diff(C[order, :2], axis=0)
    length = np.linalg.norm(legs, axis=1)
    heading = np.arctan2(legs[:, 1], legs[:, 0])
    med = float(np.median(length[length > 0])) if np.any(length > 0) else 0.0
    usable = (length > 0) & (length <= 3.0 * med)
    tol = np.deg2rad(max_turn_deg)
    runs, start = [], None
    for k in range(len(legs)):
        if not usable[k]:
            if start is not None:
                runs.append((start, k))
            start = None
            continue
        if start is None:
            start = k
            continue
        turn = abs(np.angle(np.exp(1j * (heading[k] - heading[start]))))
        if turn > tol:
            runs.append((start, k))
            start = k
    if start is not None:
        runs.append((start, len(legs)))
    dirs = []
    for a, b in runs:  # legs a .. b-1 span images order[a .. b]
        if b - a < min_legs:
            continue
        imgs = order[a : b + 1]
        free = imgs[strip[imgs] < 0]
        strip[free] = len(dirs)
        d = legs[a:b].sum(axis=0)
        dirs.append(np.r_[d / np.linalg.norm(d), 0.0])
    return strip, np.array(dirs, float).reshape(-1, 3)


def _mean_sigmas(res: AdjustmentResult, qll: np.ndarray, combos: list) -> list[float]:
    """σ0 √(aᵀ Q_vv a) of every combination Σ_k a_k · v_{rows[k]} in ``combos`` ((rows, a (len(rows), 3)) pairs).

    Qcc is applied to all of them in one multi-column solve.
    """
    blk = res.block
    if res.cofactors is None or res.layout.eo_offset < 0:
        return [float("nan")] * len(combos)
    use = [k for k, (rows, _) in enumerate(combos) if rows.size]
    Y = np.zeros((res.cofactors.n, len(use)))
    for c, k in enumerate(use):
        rows, a = combos[k]
        idx = res.layout.eo_offset + 6 * blk.prior_image[rows][:, None] + np.arange(3)
        Y[idx.ravel(), c] = a.ravel()
    QY = res.cofactors.dot(Y).reshape(Y.shape) if use else Y
    out = [float("nan")] * len(combos)
    for c, k in enumerate(use):
        rows, a = combos[k]
        q_ll = float(np.einsum("na,nab,nb->", a, qll[rows], a))
        q = q_ll - float(Y[:, c] @ QY[:, c])
        if not np.isfinite(res.sigma0):
            out[k] = float("nan")
        elif q <= 1e-9 * q_ll:
            out[k] = 0.0  # the datum absorbs this combination (e.g. the mean offset of priors that alone hold it)
        else:
            out[k] = float(res.sigma0 * np.sqrt(q))
    return out


def prior_summary(res: AdjustmentResult, fit: list[dict] | None = None, alpha0: float = 0.001) -> dict:
    """{mean, sigma_mean, t, by_strip, outliers, strips_rule} of the prior residuals (module docstring)."""
    blk = res.block
    pi = blk.prior_image
    if not pi.size:
        return {}
    fit = prior_fit(res, alpha0) if fit is None else fit
    v = blk.C[pi] - blk.prior_xyz
    s = blk.prior_sigma
    with np.errstate(invalid="ignore"):
        qll = _prior_cov(blk) / res.sigma_ref**2
    qll = np.where(np.isfinite(qll), qll, 0.0)
    axis_combos = {}  # the mean residual per axis: (rows, a)
    for j, ax in enumerate(_AXES):
        rows = np.flatnonzero(np.isfinite(s[:, j]) & (s[:, j] > 0))
        if rows.size:
            a = np.zeros((rows.size, 3))
            a[:, j] = 1.0 / rows.size
            axis_combos[ax] = (rows, a)
    strip, dirs = detect_strips(blk.image_ids[pi], blk.C[pi])
    plan_ok = np.isfinite(s[:, :2]).all(axis=1) & (s[:, :2] > 0).all(axis=1)
    axis = dirs[0] if len(dirs) else np.zeros(3)
    strip_rows = [(k, rows) for k in range(len(dirs)) if (rows := np.flatnonzero((strip == k) & plan_ok)).size]
    strip_combos = [
        (rows, np.repeat(d[None] / rows.size, rows.size, axis=0)) for k, rows in strip_rows for d in (dirs[k], axis)
    ]
    sigmas = _mean_sigmas(res, qll, list(axis_combos.values()) + strip_combos)
    mean, sig = {}, {}
    for ax in _AXES:
        if ax not in axis_combos:
            mean[ax] = sig[ax] = None
            continue
        rows, _ = axis_combos[ax]
        mean[ax] = float(np.mean(v[rows, _AXES.index(ax)]))
        sig[ax] = finite_or_none(sigmas[list(axis_combos).index(ax)])
    strip_sigmas = iter(sigmas[len(axis_combos) :])
    by_strip = []
    for k, rows in strip_rows:
        row = {
            "strip": int(k),
            "n": int(rows.size),
            "first": str(blk.image_ids[pi[rows[0]]]),
            "direction_deg": float(np.degrees(np.arctan2(dirs[k][1], dirs[k][0]))),
        }
        for key, d in (("along", dirs[k]), ("axis", axis)):
            a = np.repeat(d[None] / rows.size, rows.size, axis=0)
            m = float(np.sum(a * v[rows]))
            sg = next(strip_sigmas)
            row[f"mean_{key}"] = m
            row["sigma" if key == "along" else "sigma_axis"] = finite_or_none(sg)
            row["t" if key == "along" else "t_axis"] = finite_or_none(m / sg) if sg > 0 else None
        by_strip.append(row)
    out = [r for r in fit if not r["ok"]]
    out.sort(key=lambda r: -max(abs(x) for x in r["w"].values() if x is not None))
    return {
        "mean": mean,
        "sigma_mean": sig,
        "t": {ax: (mean[ax] / sig[ax] if mean[ax] is not None and sig[ax] else None) for ax in _AXES},
        "block_axis_deg": float(np.degrees(np.arctan2(axis[1], axis[0]))) if len(dirs) else None,
        "by_strip": by_strip,
        "outliers": [r["id"] for r in out],
        "alpha0": alpha0,
        "conventions": {
            "v": "adjusted projection centre − GNSS position, ground units, local frame (X east, Y north, Z up)",
            "sigma_mean": "σ0 √(aᵀ Q_vv a): the σ of the mean residual with the correlations of the adjustment "
            "(0: the datum absorbs it, as the mean offset of priors that alone hold the block)",
            "mean_along": "mean residual along the strip's own flight direction, with sigma and t: a time offset "
            "gives the same sign in every strip",
            "mean_axis": "mean residual along the block's strip axis (the first strip's direction, block_axis_deg), "
            "with sigma_axis and t_axis: a time offset alternates in sign between serpentine strips",
            "strips": "images in name order; runs of ≥ 2 legs whose heading stays within 20° of the run's first leg",
            "outliers": "priors failing Baarda's w at alpha0, largest |w| first; one blunder smears into its "
            "neighbours, so judge the first, remove or down-weight it, and re-run",
        },
    }
