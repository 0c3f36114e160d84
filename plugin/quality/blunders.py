"""Gross-error detection: redundancy numbers, Baarda's data snooping, robust reweighting.

In the weighted form used by the adjustment (rows scaled by σ_ref/σ, P = I)
the cofactor matrix of the residuals is Q_ṽṽ = I − Ã Q Ãᵀ; its diagonal are
the redundancy numbers rᵢ, computed from the reduced cofactor matrix
(``orthoap.quality.statistics.residual_cofactors``).

The test (Baarda, a-priori σ): per coordinate wᵢ = ṽᵢ / (σ_ref √rᵢ) ~ N(0, 1),
and per image observation (x, y together, the 2 × 2 block of Q_ṽṽ)
T = ṽᵀ Q_ṽṽ⁻¹ ṽ / σ_ref² ~ χ²(2). An observation is flagged when T exceeds
the χ²(2) critical value of α0, so α0 is the false-alarm rate per image
observation (testing x and y separately at α0 each would double it). Flagged
observations are reported, never dropped silently: ``snoop`` re-adjusts
without them only when asked (``reject=True``) and lists every removal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import special

from ..errors import OptionsError
from ..model.block import Block
from ..solve.adjustment import AdjustmentResult, AdjustOptions, adjust
from .statistics import residual_cofactors

__all__ = ["w_test", "snoop", "robust_adjust", "SnoopResult", "remove_observations", "critical_value"]


def w_test(res: AdjustmentResult, q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Baarda's w per coordinate (n_obs, 2) and the 2-D statistic T per observation (n_obs,)."""
    q = residual_cofactors(res) if q is None else q
    v = res.residuals * res.sigma_ref / res.block.obs_sigma / res.sigma_ref  # ṽ / σ_ref
    r = np.diagonal(q, axis1=1, axis2=2)
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(r > 1e-10, v / np.sqrt(np.clip(r, 1e-300, None)), 0.0)
    det = q[:, 0, 0] * q[:, 1, 1] - q[:, 0, 1] ** 2
    ok = det > 1e-12
    inv = np.zeros_like(q)
    inv[ok, 0, 0] = q[ok, 1, 1] / det[ok]
    inv[ok, 1, 1] = q[ok, 0, 0] / det[ok]
    inv[ok, 0, 1] = inv[ok, 1, 0] = -q[ok, 0, 1] / det[ok]
    t = np.einsum("ka,kab,kb->k", v, inv, v)
    # nearly rank-one blocks (e.g. the x-parallax of two-ray points): vᵀ Q_vv⁺ v, the pseudo-inverse's form
    # (uᵀv)² / λ with λ, u the larger eigenvalue and its unit eigenvector. It reads only the determinable
    # combination of the two coordinates: the other one's residual is round-off, which a per-coordinate w
    # divides by a vanishing r
    t = np.where(ok, t, _rank_one_t(q, v))
    return w, t


def _rank_one_t(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(uᵀv)² / λ per 2 × 2 block of q (k, 2, 2): λ its larger eigenvalue, u the unit eigenvector (0 where λ ≤ 0)."""
    a, b, c = q[:, 0, 0], q[:, 0, 1], q[:, 1, 1]
    lam = 0.5 * (a + c) + np.hypot(0.5 * (a - c), b)
    # (λ − c, b) or (b, λ − a): the one with the larger first (second) entry, for a stable direction
    first = a >= c
    ux = np.where(first, lam - c, b)
    uy = np.where(first, b, lam - a)
    norm = np.hypot(ux, uy)
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = (ux * v[:, 0] + uy * v[:, 1]) / norm
        return np.where((lam > 0) & (norm > 0), proj**2 / lam, 0.0)


def critical_value(alpha0: float) -> float:
    """χ²(2) critical value of the per-observation test at α0."""
    if not 0 < alpha0 < 1:
        raise OptionsError(f"alpha0 must be in (0, 1), got {alpha0}")
    return float(special.chdtri(2.0, alpha0))  # chi2(2).isf


def remove_observations(block: Block, drop: np.ndarray) -> Block:
    """The block without the observations ``drop`` (indices); points left with < 2 rays go too."""
    keep = np.ones(block.n_obs, bool)
    keep[np.asarray(drop, dtype=int)] = False
    blk = block.select(observations=keep)
    ctl = np.zeros(blk.n_points, bool)
    ctl[blk.control_point] = True
    lost = (blk.rays_per_point() < 2) & ~ctl
    return blk.select(points=~lost) if lost.any() else blk


@dataclass(frozen=True)
class SnoopResult:
    """Data snooping outcome: the flagged observations and, with reject, the final adjustment."""

    flagged: list[dict]  # image, point, vx, vy (image units), wx, wy, T, round
    result: AdjustmentResult  # final adjustment (without the rejected ones when reject=True)
    rounds: int
    critical_value: float
    alpha0: float
    w: np.ndarray = field(repr=False)
    t: np.ndarray = field(repr=False)


def _rows(res: AdjustmentResult, idx: np.ndarray, w: np.ndarray, t: np.ndarray, rnd: int) -> list[dict]:
    blk = res.block
    return [
        {
            "image": str(blk.image_ids[blk.obs_image[i]]),
            "point": str(blk.point_ids[blk.obs_point[i]]),
            "vx": float(res.residuals[i, 0]),
            "vy": float(res.residuals[i, 1]),
            "wx": float(w[i, 0]),
            "wy": float(w[i, 1]),
            "T": float(t[i]),
            "round": rnd,
        }
        for i in idx
    ]


def _worst_per_neighbourhood(blk: Block, over: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Greedy, largest T first: at most one observation per image and per point in a round.

    A blunder spreads into the other rays of its point and the other points of its image;
    removing only the worst of each neighbourhood keeps its neighbours from being removed with it.
    """
    order = over[np.argsort(-t[over])]
    used_img, used_pt, keep = set(), set(), []
    for i in order:  # over the flagged observations only
        im, pt = int(blk.obs_image[i]), int(blk.obs_point[i])
        if im in used_img or pt in used_pt:
            continue
        used_img.add(im)
        used_pt.add(pt)
        keep.append(i)
    return np.array(keep, dtype=int)


def snoop(
    res: AdjustmentResult,
    alpha0: float = 0.001,
    reject: bool = False,
    options: AdjustOptions | None = None,
    max_rounds: int = 30,
) -> SnoopResult:
    """Baarda data snooping on an adjustment.

    Without ``reject`` every observation whose T exceeds the critical value is
    listed and nothing changes. With ``reject`` the worst observation of each
    image/point neighbourhood is removed, the block re-adjusted, and this repeated
    until no T exceeds it (at most ``max_rounds``); every removal is listed with its round.
    """
    k = critical_value(alpha0)
    w, t = w_test(res)
    if not reject:
        return SnoopResult(_rows(res, np.flatnonzero(t > k), w, t, 0), res, 0, k, alpha0, w, t)
    flagged: list[dict] = []
    rnd = 0
    for rnd in range(1, max_rounds + 1):
        over = np.flatnonzero(t > k)
        if not over.size:
            break
        drop = _worst_per_neighbourhood(res.block, over, t)
        flagged += _rows(res, drop, w, t, rnd)
        res = adjust(remove_observations(res.block, drop), options)
        w, t = w_test(res)
    return SnoopResult(flagged, res, rnd, k, alpha0, w, t)


def robust_adjust(
    block: Block,
    options: AdjustOptions | None = None,
    c: float = 2.5,
    max_rounds: int = 15,
    alpha0: float = 0.001,
) -> tuple[AdjustmentResult, list[dict], np.ndarray]:
    """Iteratively reweighted adjustment (Huber weights on v/σ with tuning constant ``c``).

    Returns the final result (re-weighted σ), the observations whose final
    weight fell below 0.1 or whose |v/σ| (x, y together) exceeds √χ²₂(α0), and the weights.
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
    k = float(np.sqrt(critical_value(alpha0)))
    z = res.residuals / sigma0
    bad = np.flatnonzero((weights < 0.1) | (np.hypot(z[:, 0], z[:, 1]) > k))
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
