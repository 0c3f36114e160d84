"""Gross-error detection: redundancy numbers, Baarda's data snooping, robust reweighting.

In the weighted form used by the adjustment (rows scaled by σ_ref/σ, P = I)
the redundancy number of a row is r_i = 1 − ãᵢᵀ Q ãᵢ, with ãᵢ the weighted
Jacobian row over all unknowns. With the points eliminated,

    ãᵢᵀ Q ãᵢ = uᵢᵀ Qcc uᵢ + bᵢᵀ V_p⁻¹ bᵢ,     uᵢ = cᵢ − W_p V_p⁻¹ bᵢ

(cᵢ: camera-side part of the row, bᵢ: its point part), so only the reduced
cofactor matrix is needed. Baarda's w-test: wᵢ = ṽᵢ / (σ_ref √rᵢ) with the
a-priori σ (Baarda); an observation (x, y pair) is flagged when either |w|
exceeds the two-sided normal critical value of α0. Flagged observations are
reported, never dropped silently: ``snoop`` re-adjusts without them only
when asked (``reject=True``), and lists every removal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats as sps

from .adjustment import AdjustmentResult, AdjustOptions, adjust
from .block import Block
from .errors import OptionsError
from .statistics import redundancy_numbers

__all__ = ["redundancy_numbers", "w_test", "snoop", "robust_adjust", "SnoopResult", "remove_observations"]


def w_test(res: AdjustmentResult, r: np.ndarray | None = None) -> np.ndarray:
    """Baarda's w (n_obs, 2) with the a-priori σ."""
    r = redundancy_numbers(res) if r is None else r
    v = res.residuals / res.block.obs_sigma  # standardised by the a-priori σ of each coordinate
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(r > 1e-10, v / np.sqrt(np.clip(r, 1e-300, None)), 0.0)


def critical_value(alpha0: float) -> float:
    if not 0 < alpha0 < 1:
        raise OptionsError(f"alpha0 must be in (0, 1), got {alpha0}")
    return float(sps.norm.isf(alpha0 / 2))


def remove_observations(block: Block, drop: np.ndarray) -> Block:
    """The block without the observations ``drop`` (indices); points left with < 2 rays go too."""
    keep = np.ones(block.n_obs, bool)
    keep[np.asarray(drop, dtype=int)] = False
    blk = block.replace(
        obs_image=block.obs_image[keep],
        obs_point=block.obs_point[keep],
        obs_xy=block.obs_xy[keep],
        obs_sigma=block.obs_sigma[keep],
    )
    rays = blk.rays_per_point()
    ctl = np.zeros(blk.n_points, bool)
    ctl[blk.control_point] = True
    lost = np.flatnonzero((rays < 2) & ~ctl)
    return _drop_points(blk, lost) if lost.size else blk


def _drop_points(block: Block, lost: np.ndarray) -> Block:
    keepp = np.ones(block.n_points, bool)
    keepp[lost] = False
    new_index = np.cumsum(keepp) - 1
    obs_keep = keepp[block.obs_point]
    chk_keep = keepp[block.check_point]
    return block.replace(
        point_ids=block.point_ids[keepp],
        X=block.X[keepp],
        obs_image=block.obs_image[obs_keep],
        obs_point=new_index[block.obs_point[obs_keep]],
        obs_xy=block.obs_xy[obs_keep],
        obs_sigma=block.obs_sigma[obs_keep],
        control_point=new_index[block.control_point],
        check_point=new_index[block.check_point[chk_keep]],
        check_xyz=block.check_xyz[chk_keep],
    )


@dataclass(frozen=True)
class SnoopResult:
    """Data snooping outcome: the flagged observations and, with reject, the final adjustment."""

    flagged: list[dict]  # image, point, vx, vy (image units), wx, wy, round
    result: AdjustmentResult  # final adjustment (without the rejected ones when reject=True)
    rounds: int
    critical_value: float
    alpha0: float
    redundancy_numbers: np.ndarray = field(repr=False)
    w: np.ndarray = field(repr=False)


def _flag_rows(res: AdjustmentResult, w: np.ndarray, k: float, rnd: int, local_max: bool):
    blk = res.block
    wmax = np.max(np.abs(w), axis=1)
    over = np.flatnonzero(wmax > k)
    if local_max and over.size:
        # One per point and round: the largest |w| of its track (a blunder spreads into its neighbours).
        best = np.zeros(blk.n_points)
        np.maximum.at(best, blk.obs_point[over], wmax[over])
        over = over[wmax[over] >= best[blk.obs_point[over]]]
    rows = [
        {
            "image": str(blk.image_ids[blk.obs_image[i]]),
            "point": str(blk.point_ids[blk.obs_point[i]]),
            "vx": float(res.residuals[i, 0]),
            "vy": float(res.residuals[i, 1]),
            "wx": float(w[i, 0]),
            "wy": float(w[i, 1]),
            "round": rnd,
        }
        for i in over
    ]
    return over, rows


def snoop(
    res: AdjustmentResult,
    alpha0: float = 0.001,
    reject: bool = False,
    options: AdjustOptions | None = None,
    max_rounds: int = 20,
) -> SnoopResult:
    """Baarda data snooping on an adjustment.

    Without ``reject`` every observation whose |w| exceeds the critical value
    is listed, nothing changes. With ``reject`` the largest |w| per point is
    removed, the block re-adjusted, and this repeated until no |w| exceeds it
    (at most ``max_rounds``); all removals are listed with their round.
    """
    k = critical_value(alpha0)
    r = redundancy_numbers(res)
    w = w_test(res, r)
    if not reject:
        _, rows = _flag_rows(res, w, k, 0, local_max=False)
        return SnoopResult(rows, res, 0, k, alpha0, r, w)
    flagged: list[dict] = []
    rnd = 0
    for rnd in range(1, max_rounds + 1):
        drop, rows = _flag_rows(res, w, k, rnd, local_max=True)
        if not rows:
            break
        flagged += rows
        blk = remove_observations(res.block, drop)
        res = adjust(blk, options)
        r = redundancy_numbers(res)
        w = w_test(res, r)
    return SnoopResult(flagged, res, rnd, k, alpha0, r, w)


def robust_adjust(
    block: Block,
    options: AdjustOptions | None = None,
    c: float = 2.5,
    max_rounds: int = 15,
    alpha0: float = 0.001,
) -> tuple[AdjustmentResult, list[dict], np.ndarray]:
    """Iteratively reweighted adjustment (Huber weights on v/σ with tuning constant ``c``).

    Returns the final result (re-weighted σ), the observations whose final
    weight fell below 0.1 or whose |v/σ| exceeds the α0 critical value, and the weights.
    """
    if c <= 0:
        raise OptionsError(f"the robust tuning constant must be positive, got {c}")
    sigma0 = block.obs_sigma.copy()
    weights = np.ones(block.n_obs)
    res = adjust(block, options)
    for _ in range(max_rounds):
        z = np.max(np.abs(res.residuals / sigma0), axis=1)
        new = np.minimum(1.0, c / np.maximum(z, 1e-12))
        if np.max(np.abs(new - weights)) < 1e-3:
            weights = new
            break
        weights = new
        res = adjust(res.block.replace(obs_sigma=sigma0 / np.sqrt(weights)[:, None]), options)
    k = critical_value(alpha0)
    z = res.residuals / sigma0
    bad = np.flatnonzero((weights < 0.1) | (np.max(np.abs(z), axis=1) > k))
    blk = res.block
    rows = [
        {
            "image": str(blk.image_ids[blk.obs_image[i]]),
            "point": str(blk.point_ids[blk.obs_point[i]]),
            "vx": float(res.residuals[i, 0]),
            "vy": float(res.residuals[i, 1]),
            "weight": float(weights[i]),
            "normalised": float(np.max(np.abs(z[i]))),
        }
        for i in bad
    ]
    return res, rows, weights
