"""Self-calibrating bundle block adjustment: one checked entry point, ``adjust``.

Gauss-Newton with Levenberg-Marquardt damping on the collinearity equations
with APs (``orthoap.model.collinearity``). Object points are eliminated per point in 3 × 3
blocks (Schur complement); the reduced system holds exterior orientation
(δC, δθ per image), interior orientation (c, x0, y0 per camera, optional) and
the APs per camera, and is solved dense or sparse (``orthoap.solve.normal_equations``,
``orthoap.solve.linalg``). This module is the Levenberg-Marquardt loop and its result;
the precision of the result is ``orthoap.solve.precision``.

Weights: p = σ_ref² / σ², with σ_ref the median a-priori σ of the image
observations, so σ0 = sqrt(vᵀPv / r) is in image units and should be close
to σ_ref when the a-priori model holds. Cofactors Q are (AᵀPA)⁻¹ in these
units; covariances are σ0² Q.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from ..errors import OptionsError, RankDeficientError
from ..model.block import Block
from ..model.collinearity import predict
from ..model.rotation import exp_so3
from .adjust_options import TERMINATION_MESSAGES, AdjustOptions
from .datum import check_datum, describe_datum
from .layout import Layout, make_layout
from .linalg import choose, inv3
from .normal_equations import (
    Weights,
    Workspace,
    build_normal_equations,
    checked_first_step,
    damped_step,
    name_rank_defect,
    noted_step,
    observation_weights,
    weighted_cost,
)
from .precision import Precision, estimate_precision
from .step import apply_pose_step

__all__ = [
    "AdjustOptions",
    "AdjustmentResult",
    "GaussNewtonStep",
    "Layout",
    "adjust",
    "covariance",
    "gauss_newton_step",
    "linearise",
    "stepped",
    "TERMINATION_MESSAGES",
]

log = logging.getLogger("orthoap")

# The precision of a converged adjustment is computed from the normal equations of the state before the
# last step when that step moved no unknown by more than this fraction of its σ (Cauchy-Schwarz bound,
# ``AdjustOptions.step_sigma_tol``): the design matrix changes by O(δ), far below the precision of any σ,
# and one build and factorisation of the normal equations is saved. The residuals and σ0 are the final ones.
# Measured: after a last step of 0.05 σ the cofactors agree with the final state's to 1e-5 relative, where
# a σ estimated from r redundant observations is itself uncertain by 1/√(2r) (7e-4 at r = 10⁶). The bound
# was 0.01 until a 12 800-image block stopped (ftol) on a step of 0.0103 σ and built and factorised its
# normal equations once more for nothing (8.4 s of 109 s).
REUSE_STEP_SIGMA = 0.1


def _apply(block: Block, lay: Layout, dc: np.ndarray, dp: np.ndarray, exact_similarity: bool = True) -> Block:
    """The state after the step; the block-wide similarity part applied exactly (``orthoap.solve.step``)."""
    dX = dp * lay.free_point
    changes = {"X": block.X + dX}
    if lay.eo_offset >= 0:
        eo = dc[lay.eo_offset : lay.eo_offset + 6 * block.n_images].reshape(-1, 6)
        if exact_similarity and block.n_images >= 2:
            moving = lay.free_point.all(axis=1)
            changes["C"], changes["R"], changes["X"] = apply_pose_step(
                block.C, block.R, block.X, eo[:, :3], eo[:, 3:], dX, moving
            )
        else:
            changes["C"] = block.C + eo[:, :3]
            changes["R"] = block.R @ exp_so3(eo[:, 3:])
    cams = list(block.cameras)
    for j, cam in enumerate(cams):
        new = {}
        if lay.io_offset[j] >= 0:
            o = lay.io_offset[j]
            new.update(c=cam.c + dc[o], x0=cam.x0 + dc[o + 1], y0=cam.y0 + dc[o + 2])
        if lay.ap_offset[j] >= 0:
            o = lay.ap_offset[j]
            new["ap_values"] = cam.ap_values + dc[o : o + cam.ap.n]
        if new:
            cams[j] = replace(cam, **new)
    changes["cameras"] = cams
    return block.with_state(**changes)


@dataclass(frozen=True)
class AdjustmentResult:
    """Outcome of ``adjust``. Units: image units for σ0 and residuals, ground units for points.

    status / message / success : termination (``TERMINATION_MESSAGES``; success = status > 0)
    block : the adjusted block (the input is not modified)
    sigma0 : a-posteriori σ of unit weight, image units (compare with sigma_ref)
    residuals : (n_obs, 2) v = adjusted − measured, image units
    normalised_residuals : (n_obs, 2) v / σ_a-priori
    control_residuals : (n_control, 3) adjusted − given, ground units
    precision : σ and covariances by name or id (``orthoap.solve.precision.Precision``); without
        covariance None or only the normal equations (not inverted: what ``covariance`` starts from);
        ``cofactors`` (Qcc of the reduced unknowns) and ``point_cov`` ((n_pt, 3, 3) σ0² Q of every object
        point, ground units²) are its fields, read through
    options : the options the adjustment ran with; solver : the backend that solved the reduced
        system ("dense", "supernodal" (orthoap's) or "cholmod")
    """

    block: Block
    status: int
    message: str
    success: bool
    iterations: int
    sigma0: float
    sigma_ref: float
    redundancy: int
    n_observations: int
    n_unknowns: int
    residuals: np.ndarray
    normalised_residuals: np.ndarray
    control_residuals: np.ndarray
    layout: Layout
    precision: Precision | None = field(default=None, repr=False, compare=False)
    history: list = field(default_factory=list)
    datum: dict = field(default_factory=dict)
    wall_s: float = 0.0
    solver: str = "auto"
    options: AdjustOptions | None = None

    @property
    def cofactors(self):
        """Qcc of the reduced unknowns (``orthoap.solve.cofactors``), or None."""
        return None if self.precision is None else self.precision.Qcc

    @property
    def point_cov(self) -> np.ndarray | None:
        return None if self.precision is None else self.precision.point_cov

    @property
    def Qcc(self) -> np.ndarray | None:
        """Qcc in full (built on first use for the selected form: expensive on large blocks)."""
        return None if self.cofactors is None else self.cofactors.dense()

    @property
    def cov_cc(self) -> np.ndarray | None:
        return None if self.cofactors is None else self.sigma0**2 * self.cofactors.dense()


def covariance(res: AdjustmentResult, options: AdjustOptions | None = None) -> AdjustmentResult:
    """``res`` with the precision output added: Qcc (``cofactors``), every point's 3 × 3 covariance.

    The separate call after ``adjust(..., AdjustOptions(covariance=False))``; it builds the normal
    equations at the solution when the adjustment did not keep them. ``options``: the ones ``adjust``
    ran with (their ``solver``, ``rank_tol`` and ``cofactors`` are used; the layout is ``res.layout``).
    """
    opt = options or AdjustOptions()
    opt.check()
    ne = res.precision.normal if res.precision is not None else None
    checked = res.precision.checked if ne is not None else None
    if ne is None:
        ne = build_normal_equations(res.block, res.layout, observation_weights(res.block, res.sigma_ref))
    prec = estimate_precision(ne, res.layout, opt, res.sigma0, res.block.point_ids, checked)
    return replace(res, precision=prec)


def _observation_count(block: Block, lay: Layout, w: Weights) -> int:
    """Image coordinates, weighted control coordinates and (with EO refined) weighted prior coordinates."""
    n = 2 * block.n_obs + int(np.count_nonzero(w.control))
    return n + int(np.count_nonzero(w.prior)) * lay.has_exterior


def _unknown_count(lay: Layout) -> int:
    """Reduced unknowns and free point coordinates."""
    return lay.n + int(lay.free_point.sum())


def _stop_status(opt: AdjustOptions, max_move: float, sigma_ref: float, step_sigma: float, damped: bool, rel: float):
    """The termination status after an accepted step (``TERMINATION_MESSAGES``; 0: go on)."""
    if max_move <= opt.step_tol * sigma_ref:
        return 1
    if step_sigma <= opt.step_sigma_tol and not damped:
        return 3
    if rel < opt.ftol:
        return 2
    return 0


def adjust(block: Block, options: AdjustOptions | None = None, workspace: Workspace | None = None) -> AdjustmentResult:
    """Adjust ``block``; refuse (DatumError / RankDeficientError) when it is not determinable.

    The Levenberg-Marquardt loop: the normal equations (``orthoap.solve.normal_equations``) give each damped
    step, the cost decides whether it is taken, and the precision (``orthoap.solve.precision``) is estimated
    at the solution. ``workspace``: a caller's, to re-use the observation graph's structure over calls on
    blocks with the same observations (its last normal equations are not re-used: they may be another
    weighting's).
    """
    t0 = time.perf_counter()
    opt = options or AdjustOptions()
    block, layout, sigma_ref, w = _prepare(block, opt)
    ws = workspace if workspace is not None else Workspace()
    ws.last = None  # not released: they may belong to the caller's earlier result
    normal = build_normal_equations(block, layout, w, ws)
    # The rank check runs on the undamped reduced matrix of the start values (and again for the
    # covariance); the first trial step is the undamped one from its factorisation.
    first, checked = checked_first_step(normal, layout, opt.rank_tol, opt.solver)  # checked: of ``normal``
    n_obs, n_unk = _observation_count(block, layout, w), _unknown_count(layout)
    red = n_obs - n_unk
    cost = normal.cost
    lam = opt.initial_damping
    status, it = 0, 0
    history = []
    state, r_state = block, None
    gauss_newton = first is not None  # later steps undamped while they may be (see below)
    for it in range(1, opt.max_iterations + 1):
        accepted = False
        while lam <= 1e12:
            try:
                if first is not None:
                    (dc, dp), first = first, None
                elif lam < opt.initial_damping and checked is None and gauss_newton:
                    # the last step was taken at low damping: the Gauss-Newton step, from the undamped factor
                    # that the precision (or the VCE's first round) then re-uses instead of factorising again.
                    # Where that factor is refused or nearly singular, damped steps from here on, as before:
                    # the rank check of the solution names what the block cannot determine.
                    try:
                        gn, checked = checked_first_step(normal, layout, opt.rank_tol, opt.solver)
                    except RankDeficientError:
                        gn = checked = None
                    gauss_newton = gn is not None
                    dc, dp = noted_step(normal, 0.0, *gn) if gn is not None else damped_step(normal, lam, opt.solver)
                else:
                    dc, dp = damped_step(normal, lam, opt.solver)
            except RankDeficientError:
                name_rank_defect(normal, layout, opt.rank_tol, opt.solver)
                raise
            trial = _apply(state, layout, dc, dp)
            new_cost, r_trial = weighted_cost(trial, w)
            if np.isfinite(new_cost) and new_cost <= cost:
                accepted = True
                break
            lam = max(lam, 1e-9) * 10.0
        if not accepted:
            status = -1
            break
        jd = normal.jc_dot(dc) + normal.Jp @ (dp * layout.free_point).ravel()
        max_move = float(np.max(np.abs(jd), initial=0.0))
        # δᵀg ≥ δᵀNδ for any damping (g = Nδ undamped): an upper bound of the step's squared length in σ
        step_n = max(float(dc @ normal.gc) + float(np.sum(dp * normal.gp)), 0.0)
        rel = (cost - new_cost) / max(cost, 1e-300)
        damped = lam > 1e-4  # a strongly damped step is short by construction: it proves nothing
        state, cost, r_state = trial, new_cost, r_trial
        lam = max(lam / 10.0, 1e-12)
        s0 = float(np.sqrt(cost / red)) if red > 0 else float("nan")
        step_sigma = float(np.sqrt(step_n) / s0) if s0 > 0 else 0.0
        history.append(
            {
                "iteration": it,
                "sigma0": s0,
                "cost": cost,
                "damping": lam,
                "max_move": max_move / sigma_ref,
                "step_sigma": step_sigma,
                "relative_cost_change": rel,
            }
        )
        log.info(
            "iteration %d: sigma0 %.4g %s, step %.3g σ of the unknowns, largest effect on an observation %.3g σ",
            it,
            s0,
            block.image_units,
            step_sigma,
            max_move / sigma_ref,
        )
        status = _stop_status(opt, max_move, sigma_ref, step_sigma, damped, rel)
        if status and step_sigma <= REUSE_STEP_SIGMA:
            break  # the precision from the normal equations one step back (REUSE_STEP_SIGMA)
        if status and not opt.covariance:
            normal = None  # converged: the normal equations at the solution are left to ``covariance``
            ws.release()  # those of the state before: into the pool, for the caller's next build
            break
        same = ws.recall(state)
        if same is None:
            ws.release()  # the previous normal equations are this loop's alone: free them before the next
            checked = None  # and their factor (S and L), which the new ones replace
            same = build_normal_equations(state, layout, w, ws)
        if same is not normal:
            normal, checked = same, None
        if status:
            break
    sigma0 = float(np.sqrt(cost / red)) if red > 0 else float("nan")
    precision = None
    if opt.covariance:
        # the reduced system's scratch (64 MB) is idle while the cofactors, the job's peak, are computed
        ws.drop_scratch()
        precision = estimate_precision(normal, layout, opt, sigma0, state.point_ids, checked)
    elif normal is not None:  # not inverted: of the last state (not converged) or one step back (REUSE_STEP_SIGMA)
        precision = Precision(layout, sigma0, normal, Vinv=inv3(normal.V), point_ids=state.point_ids, checked=checked)
    v = r_state / w.obs if r_state is not None else None
    if workspace is None:
        ws.close()
    return _result(block, state, opt, layout, status, it, sigma0, sigma_ref, n_obs, n_unk, precision, history, t0, v)


def stepped(block: Block, layout: Layout, dc: np.ndarray, dp: np.ndarray) -> Block:
    """The state after the step (dc over ``layout``'s unknowns, dp (m, 3) the points), applied as an iteration
    applies it."""
    return _apply(block, layout, dc, dp)


def _prepare(block: Block, opt: AdjustOptions) -> tuple[Block, Layout, float, Weights]:
    """The checked block (constant control at its given values), its layout, σ_ref and weights."""
    if not isinstance(block, Block):
        raise OptionsError(f"adjust() takes a Block, got {type(block).__name__}")
    opt.check()
    block.check()
    if block.n_obs == 0:
        raise OptionsError("the block has no image observations")
    check_datum(block, opt.refine_exterior, opt.refine_points)
    layout = make_layout(block, opt)
    if block.control_point.size:
        # Constant (σ = 0) control coordinates start, and stay, at their given values.
        X0 = block.X.copy()
        fix = block.control_sigma == 0
        X0[block.control_point] = np.where(fix, block.control_xyz, X0[block.control_point])
        block = block.replace(X=X0)
    sigma_ref = float(np.median(block.obs_sigma))
    return block, layout, sigma_ref, observation_weights(block, sigma_ref)


def _result(block, state, opt, layout, status, it, sigma0, sigma_ref, n_obs, n_unk, precision, history, t0, v=None):
    """The ``AdjustmentResult`` of ``state`` (the adjusted ``block``); ``v``: its residuals when known."""
    v = predict(state).xy - block.obs_xy if v is None else v
    ctl = state.X[block.control_point] - block.control_xyz if block.control_point.size else np.zeros((0, 3))
    return AdjustmentResult(
        block=state,
        status=status,
        message=TERMINATION_MESSAGES[status],
        success=status > 0,
        iterations=it,
        sigma0=sigma0,
        sigma_ref=sigma_ref,
        redundancy=int(n_obs - n_unk),
        n_observations=int(n_obs),
        n_unknowns=int(n_unk),
        residuals=v,
        normalised_residuals=v / block.obs_sigma,
        control_residuals=ctl,
        layout=layout,
        precision=precision,
        history=history,
        datum=describe_datum(block),
        wall_s=time.perf_counter() - t0,
        solver=choose(layout.n, opt.solver),
        options=opt,
    )


@dataclass(frozen=True)
class GaussNewtonStep:
    """One undamped Gauss-Newton step from a state, and what it was computed from.

    result : the state after the step (status 0: one iteration, not a converged adjustment); its
        ``precision`` is None
    normal : the normal equations of the state the step started from; Vinv their V⁻¹ (undamped)
    solve : Z ↦ S⁻¹ Z with the undamped reduced matrix S of ``normal`` (None without reduced unknowns)
    gain : the actual cost reduction over the linear model's δᵀg (1 where the problem is linear
        over the step)
    """

    result: AdjustmentResult
    normal: object
    Vinv: np.ndarray
    solve: object
    gain: float


def gauss_newton_step(
    block: Block, options: AdjustOptions | None = None, workspace: Workspace | None = None
) -> GaussNewtonStep | None:
    """One undamped step from ``block``'s state (a warm start, for example a re-weighted solution).

    None when the step does not reduce the cost or the reduced matrix cannot be factorised: the
    caller then runs ``adjust``. No rank check: the caller has adjusted a block of the same
    observations with positive weights, whose normal matrix has the same null space. ``workspace``: as
    for ``adjust``.
    """
    t0 = time.perf_counter()
    opt = options or AdjustOptions()
    block, layout, sigma_ref, w = _prepare(block, opt)
    ws = workspace if workspace is not None else Workspace()
    ws.last = None
    normal = build_normal_equations(block, layout, w, ws)
    ws.last = None
    Vinv = normal.vinv(0.0)
    solve = None
    dc = np.zeros(0)
    try:
        if layout.n:
            S, rhs = normal.reduced(0.0, Vinv)
            solve = normal.factor(S, opt.solver).solve
            dc = solve(rhs)
    except RankDeficientError:
        return None
    dp = normal.back(dc, Vinv) if layout.n else np.einsum("pab,pb->pa", Vinv, normal.gp)
    trial = _apply(block, layout, dc, dp)
    new_cost, r_trial = weighted_cost(trial, w)
    pred = float(dc @ normal.gc) + float(np.sum(dp * normal.gp))
    if not (np.isfinite(new_cost) and new_cost <= normal.cost):
        return None
    gain = (normal.cost - new_cost) / pred if pred > 0 else 1.0
    n_obs, n_unk = _observation_count(block, layout, w), _unknown_count(layout)
    red = n_obs - n_unk
    sigma0 = float(np.sqrt(new_cost / red)) if red > 0 else float("nan")
    rel = (normal.cost - new_cost) / max(normal.cost, 1e-300)
    history = [{"iteration": 1, "sigma0": sigma0, "cost": new_cost, "damping": 0.0, "relative_cost_change": rel}]
    res = _result(block, trial, opt, layout, 0, 1, sigma0, sigma_ref, n_obs, n_unk, None, history, t0, r_trial / w.obs)
    return GaussNewtonStep(res, normal, Vinv, solve, float(gain))


@dataclass(frozen=True)
class Linearisation:
    """The weighted design matrix at a state: A = [Jc | Jp] (rows: 2 per observation, x then y).

    Jc columns follow ``layout.names``; Jp columns are the point coordinates
    (3 per point, X Y Z), zero for constant coordinates. Rows are weighted by
    σ_ref / σ, so P = I in this form. ``residual`` is the weighted
    (predicted − measured) vector. Control and prior pseudo-observations are
    not included (the study's blocks hold control fixed).
    """

    Jc: sp.csr_matrix
    Jp: sp.csr_matrix
    residual: np.ndarray
    layout: Layout
    sigma_ref: float


def linearise(block: Block, options: AdjustOptions | None = None) -> Linearisation:
    """The weighted design matrix of ``block`` at its current state (for analytic studies)."""
    opt = options or AdjustOptions()
    layout = make_layout(block, opt)
    sigma_ref = float(np.median(block.obs_sigma))
    w = observation_weights(block, sigma_ref)
    normal = build_normal_equations(block, layout, w)
    r = ((predict(block).xy - block.obs_xy) * w.obs).ravel()
    return Linearisation(normal.Jc, normal.Jp, r, layout, sigma_ref)
