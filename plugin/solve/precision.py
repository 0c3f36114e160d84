"""The precision of an adjustment: σ and covariances of its unknowns, asked for by name or point id.

Like COLMAP's covariance estimator, a separate object answers the questions:
``sigma(name)``, ``covariance(names)``, ``point_covariance(ids)``, and, for the
statistics, the cofactors of the residuals and of AP-point pairs. It keeps the
normal equations at the solution (``orthoap.solve.normal_equations``) and the
cofactor matrix Qcc of the reduced unknowns (``orthoap.solve.cofactors``: dense, or a
selected inverse on large blocks). Units: covariances σ0² Q in the unknowns'
units (ground units² for points; image units, radians for the layout's names).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import OptionsError
from .adjust_options import AdjustOptions
from .cofactors import Cofactors, DenseCofactors, cofactor_matrix
from .layout import Layout
from .linalg import inv3
from .normal_equations import BlockNormalEquations, NormalEquations, checked_rank

__all__ = ["Precision", "estimate_precision"]


@dataclass(frozen=True, eq=False)
class Precision:
    """σ and covariances of one adjustment's unknowns (module docstring).

    normal : the normal equations at the solution, or None when only point covariances were kept
    Qcc : the cofactors of the reduced unknowns (``layout``), or None when not inverted (yet)
    point_cov : (n_pt, 3, 3) σ0² Q_pp of every object point (ground units²; zero for constant
        coordinates; NaN for points whose covariance was not computed), or None
    Vinv : (n_pt, 3, 3) V⁻¹ of the normal equations at the solution, or None
    checked : (S, (factor, scale)) of the rank check of ``normal``'s undamped reduced matrix, when the
        adjustment factorised it (``estimate_precision`` and the VCE's first round re-use it), or None
    """

    layout: Layout
    sigma0: float
    normal: NormalEquations | None = None
    Qcc: Cofactors | None = None
    point_cov: np.ndarray | None = None
    Vinv: np.ndarray | None = None
    point_ids: np.ndarray | None = None
    checked: tuple | None = field(default=None, repr=False)
    _memo: dict = field(default_factory=dict, repr=False)  # residual cofactors, the AP-point reductions (``kept``)

    @property
    def complete(self) -> bool:
        """Normal equations, Qcc and point covariances are all there (every statistic can be answered)."""
        return self.normal is not None and self.Qcc is not None and self.point_cov is not None

    def _need_qcc(self) -> Cofactors:
        if self.Qcc is None:
            raise OptionsError("no cofactors: run the adjustment with covariance=True, or call covariance()")
        return self.Qcc

    def sigma(self, name: str) -> float:
        """σ of the reduced unknown ``name`` (``layout.names``, e.g. ``"cam:b3"``, ``"12:Xs"``)."""
        i = self.layout.names.index(name)
        return float(self.sigma0 * np.sqrt(self._need_qcc().diagonal()[i]))

    def covariance(self, names: list[str]) -> np.ndarray:
        """σ0² Q of the reduced unknowns ``names`` (len × len)."""
        idx = [self.layout.names.index(n) for n in names]
        return self.sigma0**2 * self._need_qcc().rows(idx)[:, idx]

    def point_covariance(self, ids) -> np.ndarray:
        """σ0² Q_pp (len(ids), 3, 3) of the object points with these ids (ground units²)."""
        if self.point_cov is None or self.point_ids is None:
            raise OptionsError("no point covariances: run the adjustment with covariance=True")
        pos = {int(p): k for k, p in enumerate(self.point_ids)}
        try:
            return self.point_cov[[pos[int(i)] for i in np.atleast_1d(ids)]]
        except KeyError as exc:
            raise OptionsError(f"no object point with id {exc.args[0]}") from None

    def observation_cofactors(self) -> np.ndarray:
        """a_o Qxx a_oᵀ (k, 2, 2) of every image observation o (weighted design rows; P = I)."""
        if self.normal is None or self.Qcc is None:
            raise OptionsError("residual cofactors need an adjustment run with covariance=True")
        if "aqa" not in self._memo:
            h = self.normal.observation_cofactors(self.Vinv, self.Qcc)
            h.setflags(write=False)
            self._memo["aqa"] = h
        return self._memo["aqa"]

    def residual_cofactors(self) -> np.ndarray:
        """Q_ṽṽ = I − a Qxx aᵀ (k, 2, 2) of the weighted image residuals; its diagonal: the redundancy numbers."""
        if "qvv" not in self._memo:
            q = np.eye(2) - self.observation_cofactors()
            q.setflags(write=False)
            self._memo["qvv"] = q
        return self._memo["qvv"]

    def point_cross_cofactors(self, rows: list[int]) -> np.ndarray:
        """Q_kp = −(Qcc W V⁻¹)_kp (len(rows), n_pt, 3): cofactors of the reduced unknowns ``rows`` with the points.

        Made afresh on each call: for every AP at once it is as large as the points' coordinates
        (``point_cross_chunks`` gives it a range of points at a time).
        """
        parts = [c for _, _, c in self.point_cross_chunks(rows, max(1, len(self.Vinv)))]
        return np.concatenate(parts, axis=1) if parts else np.zeros((len(rows), 0, 3))

    def point_cross_chunks(self, rows: list[int], points: int) -> Iterator[tuple[int, int, np.ndarray]]:
        """(p0, p1, Q_kp of the points p0..p1 (len(rows), p1 − p0, 3)) for ranges of ``points`` points, in order."""
        q = self._need_qcc().rows([int(r) for r in rows])  # (k, n): rows of the symmetric Qcc
        m = len(self.Vinv)
        if isinstance(self.normal, BlockNormalEquations):  # per point by a compiled loop: no sparse W
            from . import kernels

            bs = self.normal.blocks
            st = bs.st
            ne = 6 * st.n_img if st.eo else 0
            args = (self.Vinv, bs.WeT, bs.Wg, st.obs_image, st.pt_order, st.pt_starts, q, ne)
            for p0 in range(0, m, points):
                p1 = min(m, p0 + points)
                yield p0, p1, kernels.point_cross_terms(*args, points=(p0, p1))
            return
        qw = np.ascontiguousarray((self.normal.W.T @ q.T).reshape(m, 3, len(q)))
        out = np.ascontiguousarray(-np.matmul(self.Vinv, qw).transpose(2, 0, 1))  # V⁻¹ (q W)ᵀ per point
        for p0 in range(0, m, points):
            yield p0, min(m, p0 + points), out[:, p0 : p0 + points]

    def kept(self, name: str, same: Callable[[Any], bool], make: Callable[[], Any]) -> Any:
        """A value derived from this precision, kept under ``name``: the kept one while ``same(kept)``, else
        ``make()``."""
        value = self._memo.get(name)
        if value is None or not same(value):
            value = make()
            self._memo[name] = value
        return value


def estimate_precision(
    normal: NormalEquations, layout: Layout, opt: AdjustOptions, sigma0: float, point_ids=None, checked=None
) -> Precision:
    """Qcc of the reduced unknowns and σ0²-scaled 3 × 3 covariance of every point, at the solution.

    Qcc by ``cofactors.cofactor_matrix`` after the rank check: dense LAPACK, or the selected inverse on
    the pattern of the sparse factor for large systems (``AdjustOptions.cofactors``). ``checked``: the
    (S, factor-and-scale) of the rank check of these normal equations when the caller has it.
    """
    Qcc = DenseCofactors(np.zeros((0, 0)))
    if layout.n:
        S, checked = checked if checked is not None else checked_rank(normal, layout, opt.rank_tol, opt.solver)[:2]
        Qcc = cofactor_matrix(S, upper=normal.upper, method=opt.solver, form=opt.cofactors, checked=checked)
    Vinv = inv3(normal.V)
    point_cov = normal.point_cofactors(Vinv, Qcc) * sigma0**2
    free = layout.free_point
    point_cov[~free.any(axis=1)] = 0.0
    point_cov *= free[:, :, None] & free[:, None, :]
    return Precision(layout, sigma0, normal, Qcc, point_cov, Vinv, point_ids)
