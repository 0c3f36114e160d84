"""The variance components' re-weighting rounds on one linearisation, in the space of the light rows.

From one round to the next only the weights change. The tie points' factor scales their weights
alike; divided out of every weight, it moves no unknown. What is left changes the weights of the
light rows alone: the image coordinates of the control marks (2 per observation) and the control
coordinates (3 per control point), a few hundred rows. With their cofactors at the round's solution,
H̃ = D L N⁻¹ Lᵀ D (``orthoap.solve.light_rows``; D the rows' root weights, so H̃ is the hat matrix of
those rows), the re-weighted linear model is solved exactly (Sherman-Morrison-Woodbury) without
building or factorising the normal equations again. With s the rows' new weights over the old (the
tie points' scale t² divided out), E = diag(s − 1) and ṽ = v / σ their normalised residuals:

    Q̃' = (I + H̃E)⁻¹ H̃                        the rows' cofactors under the new weights
    ṽ' = (I + H̃E)⁻¹ ṽ                         their residuals after the re-weighted step
    r_i = 1 − s_i Q̃'_ii                       their redundancy numbers
    Ω' = Ω_tie + Σ s ṽ² − (Eṽ)ᵀ Q̃' (Eṽ)      the block's Σ (v/σ)², tie scale
    Ω'_tie = Ω' − Σ s ṽ'²,  r_tie = r − Σ r_i  the tie points: the rest

(the gradient at the solution is zero, so the tie rows' share of it balances the light rows').
Each group's Σ (v/σ)² in its current σ is the above over t². The step to the re-weighted solution
is δ = −N⁻¹ Lᵀ D y with y = σ_ref (I + EH̃)⁻¹ E ṽ: one product with the columns the cofactors were
solved for, and the points back-substituted (``light_step``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.block import Block
from ..solve.adjustment import AdjustmentResult, stepped
from ..solve.light_rows import LightCofactors, light_step
from ..solve.normal_equations import NormalEquations

__all__ = ["ReweightingModel", "reweighting_model"]


@dataclass(eq=False)
class ReweightingModel:
    """The light rows' linear model at one solution (module docstring); owned by the VCE that made it.

    H (k, k) the rows' hat matrix, v (k,) their residuals over σ, sigma (k,) their σ, group (k,) the index
    of each row's group in ``names`` (−1: not weighted), tie = (Σ (v/σ)² of the tie points, one tie
    observation, its σ), redundancy: the block's r.
    """

    res: AdjustmentResult
    light: LightCofactors
    normal: NormalEquations | None
    Vinv: np.ndarray | None
    root: np.ndarray  # (k,) D: 1 for the image rows (weighted in N), σ_ref / σ for the control rows
    H: np.ndarray
    v: np.ndarray
    sigma: np.ndarray
    group: np.ndarray
    names: tuple
    counts: dict
    tie_q: float
    tie_obs: int
    tie_sigma: float
    marks: np.ndarray

    def _sigma_of(self, block: Block) -> np.ndarray:
        return np.concatenate([block.obs_sigma[self.marks].ravel(), block.control_sigma.ravel()])

    def _weights(self, block: Block) -> tuple[np.ndarray, float]:
        """(s (k,): each light row's new weight over its weight in the model, tie scale divided out; t)."""
        t = float(block.obs_sigma[self.tie_obs, 0] / self.tie_sigma)
        on = self.group >= 0
        s = np.ones(len(self.v))
        s[on] = (t * self.sigma[on] / self._sigma_of(block)[on]) ** 2
        return s, t

    def _solved(self, s: np.ndarray):
        e = s - 1.0
        M = np.eye(len(s)) + self.H * e[None, :]  # I + H̃E
        Q = np.linalg.solve(M, self.H)
        v_new = np.linalg.solve(M, self.v)
        return e, Q, v_new

    def estimates(self, block: Block) -> dict:
        """Per group (Σ (v/σ)² in ``block``'s σ, redundancy share, n) of the re-weighted linear model."""
        s, t = self._weights(block)
        e, Q, v_new = self._solved(s)
        on = self.group >= 0
        r_rows = np.where(on, 1.0 - s * np.diagonal(Q), 0.0)
        q_rows = np.where(on, s * v_new**2, 0.0)
        ev = e * self.v
        omega = self.tie_q + float(np.sum(np.where(on, s * self.v**2, 0.0))) - float(ev @ Q @ ev)
        out = {}
        for j, g in enumerate(self.names):
            m = self.group == j
            out[g] = (float(np.sum(q_rows[m])) / t**2, float(np.sum(r_rows[m])), self.counts[g])
        out["tie points"] = (
            (omega - float(np.sum(q_rows))) / t**2,
            float(self.res.redundancy) - float(np.sum(r_rows)),
            self.counts["tie points"],
        )
        return out

    def costs(self, block: Block) -> tuple[float, float]:
        """(Σ (v/σ)² at the model's state, the linear model's Σ (v/σ)² after the re-weighted step), in
        ``block``'s σ."""
        s, t = self._weights(block)
        on = self.group >= 0
        before = (self.tie_q + float(np.sum(np.where(on, s * self.v**2, 0.0)))) / t**2
        return before, sum(q for q, _, _ in self.estimates(block).values())

    def start(self, block: Block) -> Block:
        """``block`` (the model's state, re-weighted) moved to the re-weighted linear model's solution."""
        s, _ = self._weights(block)
        e, _, _ = self._solved(s)
        M = np.eye(len(s)) + e[:, None] * self.H  # I + EH̃
        y = self.res.sigma_ref * np.linalg.solve(M, e * self.v)
        dc, dp = light_step(self.light, self.root * y, self.normal.back, self.Vinv, block.n_points)
        return stepped(block, self.res.layout, dc, dp)

    def release(self) -> None:
        """Drop the normal equations and the solved columns (the next round builds its own)."""
        self.normal = self.Vinv = self.light = None


def reweighting_model(
    res: AdjustmentResult, masks: dict, normal: NormalEquations, Vinv: np.ndarray, qdot
) -> tuple[ReweightingModel, np.ndarray]:
    """(the model at ``res``, Q_pp (n_ctl, 3, 3): the control points' cofactors), from one solve ``qdot``.

    ``normal``: the normal equations ``res``'s precision comes from (``res.precision.normal``), ``Vinv``
    their V⁻¹, qdot(Z) = Qcc Z. No camera priors (the rows would be every image's).
    """
    blk = res.block
    marks = np.flatnonzero(masks["control marks"]) if "control marks" in masks else np.zeros(0, np.int64)
    cp = blk.control_point
    lc = normal.light_cofactors(Vinv, qdot, marks, cp)
    s_obs = blk.obs_sigma[marks].ravel()
    s_ctl = blk.control_sigma.ravel()
    w_ctl = np.isfinite(s_ctl) & (s_ctl > 0)
    safe = np.where(w_ctl, s_ctl, 1.0)
    root = np.concatenate([np.ones(len(s_obs)), np.where(w_ctl, res.sigma_ref / safe, 0.0)])
    H = root[:, None] * lc.H * root[None, :]
    v_ctl = np.where(w_ctl, (blk.X[cp] - blk.control_xyz).ravel() / safe, 0.0)
    v = np.concatenate([res.residuals[marks].ravel() / s_obs, v_ctl])
    names = tuple(g for g in ("control marks", "control plan", "control height") if g in masks)
    group = np.full(len(v), -1)
    if "control marks" in names:
        group[: len(s_obs)] = names.index("control marks")
    axis = np.tile(np.arange(3), len(cp))
    for g, on_axis in (("control plan", axis < 2), ("control height", axis == 2)):
        if g in names:
            group[len(s_obs) :][on_axis & masks[g].ravel() & w_ctl] = names.index(g)
    tie = masks["tie points"]
    counts = {"tie points": int(2 * tie.sum())}
    for g in names:
        counts[g] = int(2 * masks[g].sum()) if g == "control marks" else int(masks[g].sum())
    i0 = int(np.argmax(tie))
    model = ReweightingModel(
        res=res,
        light=lc,
        normal=normal,
        Vinv=Vinv,
        root=root,
        H=H,
        v=v,
        sigma=np.concatenate([s_obs, s_ctl]),
        group=group,
        names=names,
        counts=counts,
        tie_q=float(np.sum((res.residuals[tie] / blk.obs_sigma[tie]) ** 2)),
        tie_obs=i0,
        tie_sigma=float(blk.obs_sigma[i0, 0]),
        marks=marks,
    )
    return model, lc.few()[1]
