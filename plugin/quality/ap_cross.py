"""One pass over the cofactors of the APs with the object points, reduced to what is reported.

Q_kp = −(Qcc W V⁻¹)_kp, (n_pt, 3) for each AP k, is as large as the points' coordinates: grun44's 44
APs take 183 MB at 3200 images. Four things read it, and each needs far less:

- each AP's largest correlation with a point coordinate (``statistics.ap_correlations``);
- its ground effect, the statistics of δX = −b̂_k Q_kp / Q_kk over the tie and the check points
  (``ap_effect.ap_effects``; first order, ground units);
- the shifts the report plots for a sample of tie points (``workflows.analysis``);
- the dome one unit of b_k makes (``doming.per_ap_dome``, a fit to −Q_kp,z / Q_kk at the tie points).

``ap_cross`` computes Q_kp for every AP over a range of points at a time (at most ``CHUNK_BYTES`` of
it), accumulates the reductions (running maxima, sums of squares, the dome fit's Asᵀ dz) and keeps
only them, once per precision and set of APs. Each reading of W_g serves every AP, and the figures
agree with the readers' own formulas on the whole array to rounding (sums in another order).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..solve.adjustment import AdjustmentResult

__all__ = ["PLOT_POINTS", "CHUNK_BYTES", "APCross", "available", "ap_cross", "plot_points"]

PLOT_POINTS = 3000  # tie points the ground-shift plot draws, at most
CHUNK_BYTES = 4 << 20  # Q_kp of this many bytes at once (at least one point's)


@dataclass(frozen=True)
class APCross:
    """The reductions of Q_kp for the APs ``rows`` (reduced indices), in that order.

    corr : (|ρ| max, its point, its axis 0-2) per AP, or None without point precision (σ0 ≤ 0, no points,
        incomplete point covariances)
    effects : per AP, ``{"rms", "max", "check": {"rms", "max"}}`` of δX over the tie and check points
    plot_points : (s,) the tie points of the plot; plot_shifts (n, s, 3): δX there per AP
    domes : (n,) per AP, the amplitude a R² of the dome fitted to −Q_kp,z / Q_kk at the doming's tie points
        (ground units per image unit; NaN without a fit: fewer than 5 points, no R)
    geometry : (centre, R) the dome fits used
    """

    rows: tuple[int, ...]
    corr: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    effects: list[dict]
    plot_points: np.ndarray
    plot_shifts: np.ndarray
    domes: np.ndarray
    geometry: tuple[np.ndarray, float]


def available(res: AdjustmentResult) -> bool:
    """Whether ``res`` kept what Q_kp is computed from (its normal equations and Qcc)."""
    prec = res.precision
    return prec is not None and prec.normal is not None and prec.Qcc is not None


def plot_points(blk) -> np.ndarray:
    """The tie points the ground-shift plot draws: all of them, or ``PLOT_POINTS`` drawn with seed 0."""
    from .ap_effect import tie_points

    idx = np.flatnonzero(tie_points(blk))
    if idx.size > PLOT_POINTS:
        idx = np.sort(np.random.default_rng(0).choice(idx, PLOT_POINTS, replace=False))
    return idx


def ap_cross(res: AdjustmentResult, rows: list[int], geometry: tuple | None = None) -> APCross:
    """The ``APCross`` of the APs ``rows`` (reduced indices); ``geometry``: the dome's (centre, R), else the
    block's ``dome_geometry``. Kept by the precision for the next reader of the same APs. Without what Q_kp
    is computed from (``available``): every shift zero, no correlations, no domes."""
    rows = tuple(int(r) for r in rows)
    if not available(res):
        return _without_cofactors(res, rows)

    def same(kept: APCross) -> bool:
        if kept.rows != rows:
            return False
        if geometry is None:
            return True
        c, R = geometry
        return np.array_equal(np.asarray(c, float), kept.geometry[0]) and float(R) == kept.geometry[1]

    return res.precision.kept("ap_cross", same, lambda: _made(res, list(rows), geometry))


def _without_cofactors(res: AdjustmentResult, rows: tuple[int, ...]) -> APCross:
    from .ap_effect import tie_points

    blk, n = res.block, len(rows)
    zero = np.zeros(3)
    tie, check = int(tie_points(blk).sum()), len(np.unique(blk.check_point))
    effects = [{**_axis_stats(zero, zero, tie), "check": _axis_stats(zero, zero, check)} for _ in rows]
    shown = plot_points(blk)
    return APCross(rows, None, effects, shown, np.zeros((n, len(shown), 3)), np.full(n, np.nan), (np.zeros(2), np.nan))


def _made(res: AdjustmentResult, rows: list[int], geometry) -> APCross:
    from .ap_effect import ap_values, tie_points
    from .doming import _dome_design, _tie, dome_geometry
    from .statistics import ap_indices

    blk, prec = res.block, res.precision
    n, m = len(rows), blk.n_points
    by_row = {i: (j, name, i) for j, name, i in ap_indices(res)}
    qkk = prec.Qcc.diagonal()[rows]
    effect_scale = (-ap_values(blk, [by_row[i] for i in rows]) / qkk)[:, None, None]
    unit_scale = (-np.ones(n) / qkk)[:, None]
    centre, R = dome_geometry(blk) if geometry is None else geometry
    centre, R = np.asarray(centre, float), float(R)
    sets = {"tie": tie_points(blk), "check": np.zeros(m, bool)}
    sets["check"][blk.check_point] = True
    sums = {k: np.zeros((n, 3)) for k in sets}
    peaks = {k: np.zeros((n, 3)) for k in sets}
    counts = {k: int(v.sum()) for k, v in sets.items()}
    shown = plot_points(blk)
    plot_shifts = np.empty((n, len(shown), 3))
    dtie = _tie(blk)
    dxy = blk.X[:, :2]
    ok = dtie & np.isfinite(dxy).all(axis=1)
    design = _dome_design(dxy[ok], centre, R)
    ok_rank = np.cumsum(ok) - 1  # a dome point's row in the design
    dome_rhs = np.zeros((4, n))  # Asᵀ dz of the conditioned dome fit, summed over the chunks
    with_corr = prec.complete and res.sigma0 > 0 and m > 0
    if with_corr:
        qpp = np.diagonal(prec.point_cov, axis1=1, axis2=2) / res.sigma0**2
        with np.errstate(divide="ignore"):
            inv_q = np.where(qpp > 0, 1.0 / np.sqrt(np.where(qpp > 0, qpp, 1.0)), 0.0)  # 0: constant coordinates
    best, where = np.full(n, -1.0), np.zeros(n, np.int64)
    inv_k = 1.0 / np.sqrt(qkk)[:, None]
    per = max(1, CHUNK_BYTES // max(1, 24 * n))
    for p0, p1, q in prec.point_cross_chunks(rows, per):  # q (n, p1 − p0, 3)
        if with_corr:
            rho = (np.abs(q) * inv_q[p0:p1]).reshape(n, -1) * inv_k
            j = np.argmax(rho, axis=1)
            v = rho[np.arange(n), j]
            up = v > best  # strictly: the first of equal maxima, as one argmax over all points
            best[up], where[up] = v[up], j[up] + 3 * p0
        for key, mask in sets.items():
            sel = mask[p0:p1]
            if sel.any():
                x = q[:, sel] * effect_scale
                sums[key] += np.einsum("kpa,kpa->ka", x, x)
                np.maximum(peaks[key], np.abs(x).max(axis=1), out=peaks[key])
        inside = (shown >= p0) & (shown < p1)
        plot_shifts[:, inside] = q[:, shown[inside] - p0] * effect_scale
        sel = ok[p0:p1]
        if design is not None and sel.any():
            dz = q[:, sel, 2] * unit_scale  # (n, dome points in the chunk)
            dome_rhs += design[1][ok_rank[p0:p1][sel]].T @ dz.T
    effects = [
        {
            **_axis_stats(sums["tie"][k], peaks["tie"][k], counts["tie"]),
            "check": _axis_stats(sums["check"][k], peaks["check"][k], counts["check"]),
        }
        for k in range(n)
    ]
    domes = np.full(n, np.nan)
    if design is not None:
        _, _, scale, N_inv = design
        domes = (N_inv @ dome_rhs)[0] * scale[0] * R**2
    corr = (np.maximum(best, 0.0), where // 3, where % 3) if with_corr else None
    return APCross(tuple(rows), corr, effects, shown, plot_shifts, domes, (centre, R))


def _axis_stats(sumsq: np.ndarray, peak: np.ndarray, count: int) -> dict:
    """``{rms, max}`` per axis from Σ x² and max |x| over ``count`` points (None for no points)."""
    if not count:
        return {"rms": {a: None for a in "xyz"}, "max": {a: None for a in "xyz"}}
    return {"rms": dict(zip("xyz", np.sqrt(sumsq / count).tolist())), "max": dict(zip("xyz", peak.tolist()))}
