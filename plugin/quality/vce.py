"""Variance-component estimation: the σ of each observation group estimated from the block (Förstner 1979).

Groups (each with a common scale of its a-priori σ):

- ``tie points``: image coordinates of the points that are neither control nor check targets;
- ``control marks``: image coordinates of the control and check targets;
- ``control plan`` and ``control height``: the weighted control coordinates X, Y and Z;
- ``camera priors``: the projection-centre priors (GNSS), when they are observations. The height
  pseudo-priors that hold the datum of plan-only control (``block.meta["datum_priors"]``) are not
  observations and keep their σ.

Per group i with a-priori σ_i (one common factor over the group), weights P_i = σ_ref² / σ_i²,
residuals v_i and redundancy share r_i = tr((Q_vv P)_ii):

    σ̂_i² = σ_i² · Σ (v_i / σ_i)² / r_i,      σ(σ̂_i) ≈ σ̂_i / √(2 r_i)

The groups are re-weighted with σ_i ← σ̂_i and the block re-adjusted (from the previous solution:
on the first round's linearisation, ``vce_linear``, or one Gauss-Newton step, ``_one_step_round``,
where that is linear enough) until every σ̂_i / σ_i is
settled, or ``max_rounds`` rounds. Settled: within ``tolerance`` of 1, or
within ``precision`` × σ(σ̂_i)/σ̂_i = precision / √(2 r_i) of 1, whichever is larger: a group of ten
targets (r ≈ 15) knows its σ̂ only to 18 %, so iterating its factor to 1 % would buy nothing but
rounds (each a re-adjustment), while the tie points (r ≈ 10⁵) settle at the 1 %. A group whose
redundancy share is below ``min_redundancy`` is not estimated: it keeps its σ and says so.
Units: image groups in image units, control and priors in ground units.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from functools import partial

import numpy as np

from ..model.block import Block
from ..solve.adjustment import AdjustmentResult, AdjustOptions, adjust, covariance, gauss_newton_step
from ..solve.linalg import inv3, scaled_solve
from ..solve.normal_equations import (
    NormalEquations,
    Workspace,
    build_normal_equations,
    observation_weights,
    weighted_cost,
)
from ..solve.precision import Precision
from .statistics import redundancy_numbers
from .vce_linear import ReweightingModel, reweighting_model
from .vce_options import VCEOptions

__all__ = [
    "VCEOptions",
    "VarianceComponents",
    "datum_priors",
    "group_masks",
    "group_estimates",
    "estimate_variance_components",
]

log = logging.getLogger("orthoap")

IMAGE_GROUPS = ("tie points", "control marks")
CONTROL_GROUPS = ("control plan", "control height")
PRIOR_GROUP = "camera priors"


@dataclass(frozen=True)
class VarianceComponents:
    """The result: the final adjustment (with the estimated weights), one row per group, the rounds."""

    result: AdjustmentResult
    first: AdjustmentResult  # the adjustment with the stated σ (the control-fit test judges those); when it is not
    # the final one and the block has no priors: no normal equations and Qcc, point_cov of the control points only
    groups: list  # [{group, n, sigma_apriori, sigma_hat, sigma_of_sigma_hat, redundancy, unit, estimated}]
    rounds: list  # per round: {round, iterations, factors: {group: σ̂/σ}}
    converged: bool


def _target_points(block: Block) -> np.ndarray:
    is_target = np.zeros(block.n_points, bool)
    is_target[block.control_point] = True
    is_target[block.check_point] = True
    return is_target


def datum_priors(block: Block) -> bool:
    """Whether the block's priors only hold the datum (plan-only control's heights, a free COLMAP block).

    ``block.meta["datum_priors"]`` or ``meta["prior_kind"]`` ("gnss" is measured) say so where an adapter
    set them; else plan-only georeferencing and free COLMAP blocks (``meta["datum_note"]``) count as datum
    priors.
    """
    said = block.meta.get("datum_priors")
    if said is not None:
        return bool(said)
    kind = block.meta.get("prior_kind")  # "gnss" (measured), "height datum" / "datum" (pseudo-observations)
    if kind is not None:
        return kind != "gnss"
    return bool((block.meta.get("georef") or {}).get("plan_only")) or "datum_note" in block.meta


def group_masks(block: Block) -> dict:
    """The members of every group present: image groups (n_obs,) bool, control (n_ctl, 3) bool, priors (n_pri,)."""
    out = {}
    on_target = _target_points(block)[block.obs_point]
    out["tie points"] = ~on_target
    out["control marks"] = on_target
    s = block.control_sigma
    weighted = np.isfinite(s) & (s > 0)
    plan = np.zeros_like(weighted)
    plan[:, :2] = weighted[:, :2]
    height = np.zeros_like(weighted)
    height[:, 2] = weighted[:, 2]
    out["control plan"] = plan
    out["control height"] = height
    if block.prior_image.size and not datum_priors(block):
        ps = block.prior_sigma
        out[PRIOR_GROUP] = (np.isfinite(ps) & (ps > 0)).any(axis=1)
    return {k: v for k, v in out.items() if np.any(v)}


def _control_redundancy(res: AdjustmentResult) -> np.ndarray:
    """r = 1 − p q_X̂ per control coordinate (n_ctl, 3); 0 where the coordinate is not weighted."""
    blk = res.block
    if not blk.control_point.size or res.point_cov is None or not res.sigma0 > 0:
        return np.zeros((len(blk.control_point), 3))
    q = np.diagonal(res.point_cov[blk.control_point], axis1=1, axis2=2) / res.sigma0**2
    s = blk.control_sigma
    p = np.where(np.isfinite(s) & (s > 0), (res.sigma_ref / np.where(s > 0, s, 1.0)) ** 2, 0.0)
    return np.where(p > 0, 1.0 - p * q, 0.0)


def prior_cofactors(res: AdjustmentResult) -> np.ndarray:
    """Q_ĈĈ (n_prior, 3, 3): the cofactor blocks of the projection centres that carry priors."""
    blk = res.block
    pi = blk.prior_image
    if not pi.size or res.cofactors is None or res.layout.eo_offset < 0:
        return np.zeros((len(pi), 3, 3))
    return res.cofactors.image_blocks(pi, pi, res.layout.eo_offset)[:, :3, :3]


def _prior_weights(block: Block, sigma_ref: float) -> np.ndarray:
    """P (n_prior, 3, 3) = σ_ref² Σ⁻¹ (full covariance where the block has one, else the σ per axis)."""
    cov = getattr(block, "prior_cov", None)
    if cov is not None and len(cov) == len(block.prior_image):
        return sigma_ref**2 * np.linalg.inv(cov)
    s = block.prior_sigma
    p = np.where(np.isfinite(s) & (s > 0), (sigma_ref / np.where(s > 0, s, 1.0)) ** 2, 0.0)
    return p[:, :, None] * np.eye(3)


def _prior_redundancy(res: AdjustmentResult) -> np.ndarray:
    """tr(I − P Q_ĈĈ) per prior (over its weighted axes)."""
    blk = res.block
    if not blk.prior_image.size:
        return np.zeros(0)
    P = _prior_weights(blk, res.sigma_ref)
    weighted = np.einsum("naa->na", P) > 0
    return np.sum(weighted, axis=1) - np.einsum("nab,nba->n", P, prior_cofactors(res))


def _prior_quadratic(block: Block, sigma_ref: float) -> np.ndarray:
    """vᵀ P v / σ_ref² per prior: the squared residual in units of its a-priori σ."""
    d = block.C[block.prior_image] - block.prior_xyz
    return np.einsum("na,nab,nb->n", d, _prior_weights(block, sigma_ref), d) / sigma_ref**2


def group_estimates(res: AdjustmentResult, masks: dict, r_obs: np.ndarray | None = None) -> dict:
    """Per group: (Σ (v/σ)², redundancy share r_i, n) of this adjustment (module docstring)."""
    blk = res.block
    r_obs = redundancy_numbers(res) if r_obs is None else r_obs
    out = {}
    nv = res.residuals / blk.obs_sigma
    for g in IMAGE_GROUPS:
        if g in masks:
            m = masks[g]
            out[g] = (float(np.sum(nv[m] ** 2)), float(np.sum(r_obs[m])), int(2 * m.sum()))
    if any(g in masks for g in CONTROL_GROUPS):
        rc = _control_redundancy(res)
        vc = (blk.X[blk.control_point] - blk.control_xyz) / np.where(blk.control_sigma > 0, blk.control_sigma, 1.0)
        for g in CONTROL_GROUPS:
            if g in masks:
                m = masks[g]
                out[g] = (float(np.sum(vc[m] ** 2)), float(np.sum(rc[m])), int(m.sum()))
    if PRIOR_GROUP in masks:
        m = masks[PRIOR_GROUP]
        out[PRIOR_GROUP] = (
            float(np.sum(_prior_quadratic(blk, res.sigma_ref)[m])),
            float(np.sum(_prior_redundancy(res)[m])),
            int(np.sum(np.isfinite(blk.prior_sigma[m]) & (blk.prior_sigma[m] > 0))),
        )
    return out


def light_group_estimates(
    res: AdjustmentResult, masks: dict, normal: NormalEquations | None, Vinv: np.ndarray, qdot
) -> tuple[dict | None, np.ndarray | None]:
    """``group_estimates`` without the redundancy numbers of every observation (None where it does not apply),
    and the cofactors Q_pp (n_ctl, 3, 3) of the control points.

    The small groups' redundancy shares (the control marks, the control coordinates) come from
    their cofactors (``NormalEquations.light_cofactors``, one multi-column solve); the tie points' share is
    the rest of the total redundancy (Σ r = r exactly for a block of full rank). Only without priors (their
    shares need every image's cofactors: ``group_estimates`` then). ``normal``: the normal equations
    at the solution, ``Vinv`` their V⁻¹, ``qdot(Z)`` = Qcc Z.
    """
    model, qpp = _light_model(res, masks, normal, Vinv, qdot)
    return (None, None) if model is None else (_in_order(model.estimates(res.block), masks), qpp)


def _light_model(res: AdjustmentResult, masks: dict, normal: NormalEquations | None, Vinv: np.ndarray, qdot):
    """(``vce_linear.reweighting_model`` at ``res``, Q_pp), or (None, None) where the light estimates do not apply."""
    if normal is None or res.block.prior_image.size or "tie points" not in masks:
        return None, None
    return reweighting_model(res, masks, normal, Vinv, qdot)


def _in_order(est: dict, masks: dict) -> dict:
    return {g: est[g] for g in masks if g in est}


def _with_control_covariance(res: AdjustmentResult, qpp: np.ndarray) -> AdjustmentResult:
    """``res`` without normal equations and Qcc, its point_cov only for the control points (NaN elsewhere).

    What the control-fit test reads of the first round; ``qpp``: the control points' cofactors
    (``light_group_estimates``), scaled and masked as ``AdjustmentResult.point_cov``.
    """
    blk, cp = res.block, res.block.control_point
    free = res.layout.free_point[cp]
    q = qpp * res.sigma0**2
    q[~free.any(axis=1)] = 0.0
    q *= free[:, :, None] & free[:, None, :]
    pc = np.full((blk.n_points, 3, 3), np.nan)
    pc[cp] = q
    return replace(res, precision=Precision(res.layout, res.sigma0, point_cov=pc, point_ids=blk.point_ids))


def _rescale(block: Block, masks: dict, factors: dict) -> Block:
    """The block with every group's σ multiplied by its factor."""
    changes = {}
    if any(g in factors for g in IMAGE_GROUPS):
        s = block.obs_sigma.copy()
        for g in IMAGE_GROUPS:
            if g in factors:
                s[masks[g]] *= factors[g]
        changes["obs_sigma"] = s
    if any(g in factors for g in CONTROL_GROUPS):
        s = block.control_sigma.copy()
        for g in CONTROL_GROUPS:
            if g in factors:
                s[masks[g]] *= factors[g]
        changes["control_sigma"] = s
    if PRIOR_GROUP in factors:
        m = masks[PRIOR_GROUP]
        f = factors[PRIOR_GROUP]
        s = block.prior_sigma.copy()
        s[m] *= f
        changes["prior_sigma"] = s
        cov = getattr(block, "prior_cov", None)
        if cov is not None and len(cov) == len(block.prior_image):
            cov = cov.copy()
            cov[m] *= f * f
            changes["prior_cov"] = cov
    return block.replace(**changes) if changes else block


def _unit(block: Block, group: str) -> str:
    return block.image_units if group in IMAGE_GROUPS else block.ground_units


def _median_sigma(block: Block, masks: dict, group: str) -> float:
    m = masks[group]
    if group in IMAGE_GROUPS:
        return float(np.median(block.obs_sigma[m]))
    if group in CONTROL_GROUPS:
        return float(np.median(block.control_sigma[m]))
    s = block.prior_sigma[m]
    return float(np.median(s[np.isfinite(s) & (s > 0)]))


def _round_estimates(res: AdjustmentResult, masks: dict, aopt: AdjustOptions, ws: Workspace):
    """(res, the group estimates of one round, the control points' cofactors or None, the re-weighting
    model or None), light (``vce_linear``) where it applies, else from the full covariance (then in ``res``).

    Without covariance in ``res`` the normal equations at the solution are built and the reduced
    matrix factorised (no inverse); ``res`` comes back with them (``covariance`` re-uses them).
    ``ws``: the rounds' workspace (the observation graph's structure, the same in every round).
    """
    if res.block.prior_image.size:
        res = covariance(res, aopt)
        return res, group_estimates(res, masks), None, None
    prec = res.precision
    normal = prec.normal if prec is not None else None  # one step back (REUSE_STEP_SIGMA)
    # its V⁻¹, and its undamped factor if the last step had it
    Vinv, checked = (prec.Vinv, prec.checked) if normal is not None else (None, None)
    if normal is None:
        normal = build_normal_equations(res.block, res.layout, observation_weights(res.block, res.sigma_ref), ws)
        ws.last = None  # only the structure is shared between rounds
    if Vinv is None:
        Vinv = inv3(normal.V)
    res = replace(
        res,
        precision=Precision(res.layout, res.sigma0, normal, Vinv=Vinv, point_ids=res.block.point_ids, checked=checked),
    )
    if not res.layout.n:
        res = covariance(res, aopt)
        return res, group_estimates(res, masks), None, None
    if checked is not None:  # the factor of diag(s) S diag(s)
        qdot = partial(scaled_solve, *checked[1])
    else:
        S, _ = normal.reduced(0.0, Vinv)
        qdot = normal.factor(S, aopt.solver).solve
    model, qpp = _light_model(res, masks, normal, Vinv, qdot)
    if model is None:
        res = covariance(res, aopt)
        return res, group_estimates(res, masks), None, None
    return res, _in_order(model.estimates(res.block), masks), qpp, model


def _factors(opt: VCEOptions, est: dict) -> dict:
    """σ̂/σ of every group that is estimated (redundancy share ≥ min_redundancy)."""
    return {g: float(np.sqrt(q / r)) for g, (q, r, _) in est.items() if r >= opt.min_redundancy and q > 0}


def _settled(opt: VCEOptions, est: dict) -> bool:
    return all(opt.settled(f, est[g][1]) for g, f in _factors(opt, est).items())


def _one_step_round(current: Block, masks: dict, aopt: AdjustOptions, ws: Workspace):
    """(res, estimates, Q_pp of the control points) of a round that takes one Gauss-Newton step, or None.

    A re-weighting round starts at the previous solution, where the re-weighted problem is nearly
    linear: one undamped step, with the redundancy shares from the normal equations it was computed
    from (the design matrix of the state one step back: the same to first order), the residuals
    after it. None (a full re-adjustment instead) where the step is refused, where the cost fell by
    more than 10 % off the linear model's prediction (the problem is not linear over the step), and
    with camera priors (their shares need every image's cofactors).
    """
    if current.prior_image.size:
        return None
    step = gauss_newton_step(current, replace(aopt, covariance=False), ws)
    if step is None or step.solve is None or abs(step.gain - 1.0) > 0.1:
        return None
    res = step.result
    est, qpp = light_group_estimates(res, masks, step.normal, step.Vinv, step.solve)
    step.normal.release()  # read by nothing else: its arrays serve the next round's build
    return None if est is None else (res, est, qpp)


def _linear_over(model: ReweightingModel, current: Block) -> bool:
    """Whether the block is linear over the re-weighted step from the model's state: the cost at the step's
    end within 10 % of the reduction the linear model predicts (the rule of ``_one_step_round``)."""
    before, predicted = model.costs(current)
    end = model.start(current)
    true, _ = weighted_cost(end, observation_weights(end, 1.0))
    if not np.isfinite(true) or before - predicted <= 0:
        return bool(np.isfinite(true) and true <= before * (1 + 1e-9))
    return abs((before - true) / (before - predicted) - 1.0) <= 0.1


def _leave(model: ReweightingModel, current: Block) -> Block:
    """``current`` moved to the linear model's solution at its weights; the model's normal equations go to
    the pool (nothing reads them after this)."""
    out = model.start(current)
    model.normal.release()
    model.release()
    return out


def estimate_variance_components(
    block: Block, adjust_options: AdjustOptions | None = None, options: VCEOptions | None = None
) -> VarianceComponents:
    """Iterated VCE (module docstring). The first adjustment uses the stated σ; each round warm-starts.

    Rounds after the first re-weight. Without camera priors they are solved on the first round's
    linearisation in the space of the light rows (``vce_linear``: no rebuild), where the block is linear
    over the first re-weighted step; else each takes one Gauss-Newton step from the previous solution
    (``_one_step_round``) where the problem is linear over it, else it is a full re-adjustment. Once
    the factors settle after a linearised or one-step round, a full adjustment at the same weights (from
    the linear model's solution) ends the estimation; its own estimates must be settled too: the result
    is always a converged adjustment, with covariance.
    """
    aopt = replace(adjust_options or AdjustOptions(), covariance=True)
    opt = options or VCEOptions()
    opt.check()
    masks = group_masks(block)
    sigma0 = {g: _median_sigma(block, masks, g) for g in masks}
    rounds = []
    first = None
    converged = False
    ws = Workspace()
    current = block
    one_step = None  # the previous round's (res, est, qpp) when it was a one-step round
    model = None  # the re-weighting model of the last full round while the rounds are linearised (vce_linear)
    polish = False  # the factors settled after a one-step or linearised round: this round is expected to be the last
    for k in range(1, opt.max_rounds + 1):
        final = k == opt.max_rounds
        linear = model is not None and not final
        full = not linear and (one_step is None or final)  # a converged (or stopped) adjustment
        if linear:  # the round-1 solution's linear model at this round's weights: no rebuild
            est = _in_order(model.estimates(current), masks)
        elif not full:
            res, est, qpp = one_step
        elif polish or final:  # expected to be the last round: its covariance straight away
            res, qpp = adjust(current, aopt, ws), None
            est = group_estimates(res, masks)
        else:
            # the covariance of the whole block only for the round that turns out to be the last
            res = adjust(current, replace(aopt, covariance=False), ws)
            res, est, qpp, model = _round_estimates(res, masks, aopt, ws)
        settled = _settled(opt, est)
        if full and (settled or final) and res.cofactors is None:
            res = covariance(res, aopt)
            est = group_estimates(res, masks)  # every observation's redundancy number (the analysis re-uses them)
        if first is None:  # the control-fit test reads the first round's control-point covariances
            first = res if res.cofactors is not None or qpp is None else _with_control_covariance(res, qpp)
        factors = _factors(opt, est)
        row = {"round": k, "iterations": 0 if linear else res.iterations, "success": linear or res.success}
        rounds.append(row | {"factors": dict(factors)} | ({"linearised": True} if linear else {}))
        log.info(
            "variance components, round %d (%s): %s",
            k,
            "linearised at the last solution" if linear else f"{res.iterations} iterations",
            ", ".join(f"{g} σ̂/σ {f:.3g}" for g, f in factors.items()),
        )
        settled = _settled(opt, est)
        if full and (settled or final):
            converged = settled
            break
        one_step, polish = None, settled
        if settled:  # settled after a one-step or linearised round: a full adjustment at these weights (next round)
            if model is not None:  # its normal equations go to the pool; the round's factor (S, L) goes too
                current, res = _leave(model, current), replace(res, precision=None)
            else:
                current = res.block
            model = None
            continue
        # re-weight; the input's σ stay with ``first``
        state = (
            current
            if linear
            else res.block.replace(obs_xy=block.obs_xy, control_xyz=block.control_xyz, prior_xyz=block.prior_xyz)
        )
        current = _rescale(state, masks, factors)
        if model is not None and not linear and not _linear_over(model, current):
            model.release()  # far from linear: one-step rounds or re-adjustments, as without the model
            model = None
        if model is not None:  # the state stays the model's; the step is taken when the rounds leave it
            if k + 1 == opt.max_rounds:
                current, model, res = _leave(model, current), None, replace(res, precision=None)
            continue
        res = replace(res, precision=None)  # this round's normal equations go before the next round's are built
        if k + 1 < opt.max_rounds:
            one_step = _one_step_round(current, masks, aopt, ws)
    groups = []
    for g in masks:
        q, r, n = est[g]
        f = factors.get(g)  # the final round's
        s_now = _median_sigma(res.block, masks, g)
        s_hat = s_now * f if f is not None else None
        groups.append(
            {
                "group": g,
                "n": n,
                "unit": _unit(block, g),
                "sigma_apriori": sigma0[g],
                "sigma_hat": s_hat,
                "sigma_of_sigma_hat": s_hat / np.sqrt(2.0 * r) if s_hat is not None else None,
                "redundancy": r,
                "estimated": f is not None,
                "note": None if f is not None else f"not estimated: redundancy share {r:.3g} < {opt.min_redundancy}",
            }
        )
    ws.close()  # the pool of released arrays: the analysis after the rounds does not carry it
    return VarianceComponents(res, first, groups, rounds, converged)
