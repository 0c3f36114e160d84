"""Control-fit test: do the control coordinates fit the σ the user stated?

For every weighted control coordinate l (ground units) with stated σ_l and adjusted value X̂:

    v = X̂ − l,   v / σ_l,   w = v / σ_v,   σ_v² = σ_l² − σ_ref² q_X̂ = σ_l² r

with q_X̂ the cofactor of X̂ (``point_cov / σ0²``; cofactors are in σ_ref units), r = 1 − p q_X̂ the
redundancy number of the coordinate, and Baarda's w judged two-sided at α0 against the a-priori
variance factor (σ_ref), so that it tests the stated σ, not the re-weighted one. Run it on the
adjustment with the stated weights (the first round of the variance-component estimation).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtri

from ..solve.adjustment import AdjustmentResult

__all__ = ["control_fit", "control_advice", "critical_w", "fit_row", "finite_or_none"]

_AXES = "xyz"


def critical_w(alpha0: float) -> float:
    """Two-sided critical value of Baarda's w at α0."""
    return float(ndtri(1.0 - alpha0 / 2.0))


def _q_control(res: AdjustmentResult, idx: np.ndarray) -> np.ndarray:
    """Cofactor diagonal (n, 3) of the adjusted points ``idx``, in σ_ref units."""
    if res.point_cov is None or not res.sigma0 > 0:
        return np.full((len(idx), 3), np.nan)
    return np.diagonal(res.point_cov[idx], axis1=1, axis2=2) / res.sigma0**2


def finite_or_none(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def fit_row(name: str, v, vs, w, s, ok: bool, message: str | None) -> dict:
    """One row of ``control_fit`` / ``prior_fit``: residual, v/σ, w and σ per axis (3-vectors), the verdict."""
    return {
        "id": name,
        "v": {a: finite_or_none(v[j]) for j, a in enumerate(_AXES)},
        "v_over_sigma": {a: finite_or_none(vs[j]) for j, a in enumerate(_AXES)},
        "w": {a: finite_or_none(w[j]) for j, a in enumerate(_AXES)},
        "sigma": {a: finite_or_none(s[j]) for j, a in enumerate(_AXES)},
        "ok": ok,
        "message": message,
    }


def control_fit(res: AdjustmentResult, alpha0: float = 0.001, sigma_hat: dict | None = None) -> list[dict]:
    """One row per control target: {id, v, v_over_sigma, w, sigma, ok, message} (module docstring).

    ``sigma_hat``: the VCE estimates {"control plan": σ̂, "control height": σ̂} for the message.
    """
    blk = res.block
    cp = blk.control_point
    if not cp.size:
        return []
    v = blk.X[cp] - blk.control_xyz
    s = blk.control_sigma
    weighted = np.isfinite(s) & (s > 0)
    q = _q_control(res, cp)
    var_v = s**2 - res.sigma_ref**2 * q
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(weighted & (var_v > 0), v / np.sqrt(np.where(var_v > 0, var_v, 1.0)), np.nan)
        vs = np.where(weighted, v / np.where(s > 0, s, 1.0), np.nan)
    crit = critical_w(alpha0)
    unit = blk.ground_units
    rows = []
    for k, i in enumerate(cp):
        name = str(blk.point_ids[i])
        bad = np.abs(np.nan_to_num(w[k])) > crit
        ok = not bool(bad.any())
        msg = None
        if not ok:
            parts = []
            if bad[:2].any():
                vp = float(np.hypot(v[k, 0], v[k, 1]))
                sp_ = float(np.max(s[k, :2]))
                est = (sigma_hat or {}).get("control plan")
                hint = f" (VCE estimates {est:.3g} {unit})" if est else ""
                size = f"{vp:.3g} {unit} = {vp / sp_:.3g} σ"
                parts.append(f"plan residual {size}; its stated σ {sp_:.3g} {unit} is too small{hint}")
            if bad[2]:
                vz = float(abs(v[k, 2]))
                sz = float(s[k, 2])
                est = (sigma_hat or {}).get("control height")
                hint = f" (VCE estimates {est:.3g} {unit})" if est else ""
                size = f"{vz:.3g} {unit} = {vz / sz:.3g} σ"
                parts.append(f"height residual {size}; its stated σ {sz:.3g} {unit} is too small{hint}")
            msg = f"{name}: " + "; ".join(parts) + ", or the target is wrong"
        rows.append(fit_row(name, v[k], vs[k], w[k], s[k], ok, msg))
    return rows


def control_advice(rows: list[dict]) -> list[str]:
    """The messages of the targets that do not fit."""
    return [r["message"] for r in rows if not r["ok"] and r["message"]]
