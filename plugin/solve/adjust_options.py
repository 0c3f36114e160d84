"""What ``adjust`` refines and when it stops (a light module: no numpy, so ``--help`` stays fast)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import OptionsError

__all__ = ["AdjustOptions", "TERMINATION_MESSAGES"]

TERMINATION_MESSAGES = {
    -1: "stopped: no damped step reduced the cost",
    0: "stopped: the maximum number of iterations was reached",
    1: "converged: the last step changed no prediction by more than step_tol · σ_ref",
    2: "converged: the relative cost reduction fell below ftol",
    3: "converged: the last step moved no unknown by more than step_sigma_tol of its standard deviation",
}


@dataclass(frozen=True)
class AdjustOptions:
    """What to refine and when to stop.

    refine_exterior, refine_points, refine_interior (c, x0, y0), refine_ap:
        unknown groups. APs are unknowns only for cameras whose set is not empty.
    max_iterations : int
        Reaching it is "not converged" (status 0).
    step_sigma_tol : float
        Converged when √(δᵀNδ) / σ0 ≤ step_sigma_tol for the accepted step δ (N the normal matrix,
        σ0 the current a-posteriori σ). Since |δ_i| / σ_i ≤ √(δᵀNδ) / σ0 for every unknown i
        (Cauchy-Schwarz with σ_i² = σ0² Q_ii), the last step then moved no unknown by more than
        this fraction of its standard deviation: a rule that is relative and free of units and of
        the block's size (the default rule; 0.01).
    step_tol : float
        Converged when max |J δ| ≤ step_tol · σ_ref (the step moves no image
        prediction by more than that fraction of the observation σ).
    ftol : float
        Converged when the relative cost reduction (cost_before − cost_after) / cost_before of an
        accepted step is below it (Ceres's function tolerance; 1e-6 there, 1e-9 here, because the
        step rule above is the one that speaks for the unknowns).
    initial_damping : float
        Marquardt λ (relative to the diagonal) at the start.
    solver : "auto" | "dense" | "sparse"
        The reduced system's factorisation: dense LAPACK, or sparse (CHOLMOD when the ``cholmod`` extra
        is installed, else orthoap's supernodal Cholesky); "auto" is dense up to 600 unknowns.
    rank_tol : float
        Pivot threshold of the rank check on the unit-diagonal reduced matrix.
    covariance : bool
        Compute Qxx of the reduced unknowns and the 3 × 3 covariance of every point.
    cofactors : "auto" | "dense" | "selected"
        How Qcc is held: the full matrix, or the selected inverse on the pattern of the sparse
        factor (every σ and every block the statistics need; see ``orthoap.solve.cofactors``).
        "auto": selected above ``cofactors.SELECTED_MIN`` reduced unknowns.
    """

    refine_exterior: bool = True
    refine_points: bool = True
    refine_interior: bool = False
    refine_ap: bool = True
    max_iterations: int = 50
    step_sigma_tol: float = 0.01
    step_tol: float = 1e-8
    ftol: float = 1e-9
    initial_damping: float = 1e-6
    solver: str = "auto"
    rank_tol: float = 1e-10
    covariance: bool = True
    cofactors: str = "auto"

    def check(self) -> None:
        if not isinstance(self.max_iterations, int) or self.max_iterations < 1:
            raise OptionsError(f"max_iterations must be a positive integer, got {self.max_iterations!r}")
        for key in ("step_sigma_tol", "step_tol", "ftol", "initial_damping", "rank_tol"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise OptionsError(f"{key} must be finite and ≥ 0, got {v!r}")
        if self.solver not in ("auto", "dense", "sparse"):
            raise OptionsError(f"solver must be 'auto', 'dense' or 'sparse', got {self.solver!r}")
        if self.cofactors not in ("auto", "dense", "selected"):
            raise OptionsError(f"cofactors must be 'auto', 'dense' or 'selected', got {self.cofactors!r}")
