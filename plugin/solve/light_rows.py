"""The cofactors of a few design rows, and the step that a change of their weights makes.

The "light rows" L are the image-coordinate rows of a few observations (2 each, x then y, weighted
as in the normal equations) and the coordinate rows of a few points (3 each, unit rows, unweighted).
With N⁻¹ in block form, Qcc = S⁻¹, Y_p = W_p V_p⁻¹ per point, a row ℓ = (a_c, b on point p) reduces
to the camera-side column u = a_cᵀ − Y_p bᵀ (a point-coordinate row e to −Y_p e), and

    H = L N⁻¹ Lᵀ = Zᵀ Qcc Z + [rows on one point p] ℓ_i V_p⁻¹ ℓ_jᵀ,

Z the reduced columns (N, k). One multi-column solve (QZ = Qcc Z) gives H whole. A weight change on
the light rows alone then needs nothing but H (``orthoap.quality.vce_linear``); the step it makes
is δ = −N⁻¹ Lᵀ y for a k-vector y: dc = −QZ y, and the points back-substituted (``light_step``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LightCofactors", "light_rows", "local_cofactors", "light_step"]


@dataclass(frozen=True)
class LightCofactors:
    """H = L N⁻¹ Lᵀ (k, k) of the light rows, with what their step needs.

    Rows: 2 per observation asked (x, y), then 3 per point asked (X, Y, Z). ``QZ`` (N, k): Qcc times
    the rows' reduced camera-side columns; ``point`` (k,): each row's point; ``ell`` (k, 3): each
    row's point-side part (b for an image row, the unit vector for a coordinate row); ``n_obs``: the
    observations asked.
    """

    H: np.ndarray
    QZ: np.ndarray
    point: np.ndarray
    ell: np.ndarray
    n_obs: int

    def few(self) -> tuple[np.ndarray, np.ndarray]:
        """(h (n_obs, 2): the diagonal of the observation rows, Q_pp (n_pts, 3, 3): the points' blocks)."""
        k2 = 2 * self.n_obs
        h = np.diagonal(self.H)[:k2].reshape(self.n_obs, 2).copy()
        c = (len(self.H) - k2) // 3
        Q = self.H[k2:, k2:].reshape(c, 3, c, 3)
        return h, Q[np.arange(c), :, np.arange(c), :].copy()


def light_rows(b: np.ndarray, obs_point: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point (k,), ell (k, 3)) of the light rows: b (o, 2, 3) of the observations on obs_point (o,), then pts."""
    point = np.concatenate([np.repeat(obs_point, 2), np.repeat(pts, 3)]).astype(np.int64)
    ell = np.concatenate([b.reshape(-1, 3), np.tile(np.eye(3), (len(pts), 1))])
    return point, ell


def local_cofactors(point: np.ndarray, ell: np.ndarray, Vinv: np.ndarray) -> np.ndarray:
    """The point-local part of H: ℓ_i V_p⁻¹ ℓ_jᵀ for rows i, j on the same point p, else 0 (k, k)."""
    k = len(point)
    out = np.zeros((k, k))
    order = np.argsort(point, kind="stable")
    cuts = np.flatnonzero(np.diff(point[order])) + 1
    for rows in np.split(order, cuts):  # one group per point asked: a few dozen targets
        if rows.size:
            e = ell[rows]
            out[np.ix_(rows, rows)] = e @ Vinv[point[rows[0]]] @ e.T
    return out


def light_step(lc: LightCofactors, y: np.ndarray, back, Vinv: np.ndarray, n_points: int):
    """(dc, dp (m, 3)): the step δ = −N⁻¹ Lᵀ y; ``back(dc, Vinv, gp)`` the normal equations' back-substitution."""
    dc = -(lc.QZ @ y)
    gp = np.zeros((n_points, 3))
    np.add.at(gp, lc.point, -lc.ell * y[:, None])
    return dc, back(dc, Vinv, gp)
