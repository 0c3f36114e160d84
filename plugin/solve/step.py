"""Applying a Gauss-Newton step to the block's state, with the block-wide similarity part taken exactly.

The unknowns update linearly (points, projection centres) or by a rotation
increment in the camera frame (R ← R exp([δθ]×)). When the step holds a
large rotation of the whole block, for example when weighted control asks
the block to turn by a few degrees, the linear point update is wrong to
second order (a rotation by θ applied linearly also scales by √(1 + θ²)),
while the cameras turn exactly. The cost along such a step then grows like
the fourth power of the step length, the damped loop rejects it, and
Levenberg-Marquardt crawls (COPR at the default control σ: 50 iterations).

So the step is split: the 7-parameter similarity that best explains the
displacements of the points and centres to first order (δX ≈ t + ω × (X − X̄)
+ ds (X − X̄), least squares) is applied exactly (X̄ + (1 + ds) Q (X − X̄) + t,
with Q = exp([ω]×), and R ← Q R), and the rest of the step linearly on top.
To first order this is the same step, so the converged solution is the same;
it only stops the parametrisation from fighting a rigid motion.
"""

from __future__ import annotations

import numpy as np

from ..model.rotation import exp_so3, skew

__all__ = ["similarity_of_displacements", "apply_pose_step"]


def similarity_of_displacements(P: np.ndarray, dP: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """(t, ω, ds, centroid) of the linearised similarity closest to the displacements ``dP`` of ``P`` (n, 3)."""
    c = P.mean(axis=0)
    Q = P - c
    n = len(P)
    # rows: δP_i = t + ω × q_i + ds q_i = t − [q_i]× ω + ds q_i; their normal equations from sums over i
    qq = np.einsum("ia,ib->ab", Q, Q)
    s1, q2 = Q.sum(axis=0), float(np.trace(qq))
    N = np.zeros((7, 7))
    N[:3, :3] = n * np.eye(3)
    N[:3, 3:6] = -skew(s1[None])[0]  # Σ −[q]×: zero for centred q, up to rounding
    N[:3, 6] = s1
    N[3:6, 3:6] = q2 * np.eye(3) - qq  # Σ [q]×ᵀ[q]×
    N[6, 6] = q2  # ω and ds: Σ [q]×ᵀ q = 0
    N = np.triu(N) + np.triu(N, 1).T
    b = np.concatenate([dP.sum(axis=0), np.cross(Q, dP).sum(axis=0), [np.einsum("ia,ia->", Q, dP)]])
    scale = np.sqrt(np.maximum(np.diag(N), 1e-300))
    x = np.linalg.lstsq(N / np.outer(scale, scale), b / scale, rcond=1e-12)[0] / scale
    return x[:3], x[3:6], float(x[6]), c


def apply_pose_step(
    C: np.ndarray, R: np.ndarray, X: np.ndarray, dC: np.ndarray, dtheta: np.ndarray, dX: np.ndarray, moving: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(C, R, X) after the step, the block-wide similarity part exact (module docstring).

    ``dtheta``: rotation increments in the camera frames (radians); ``moving``: (n_pt,) bool, the points
    whose three coordinates are all free (the similarity is fitted to them and to the centres).
    """
    P = np.vstack([C, X[moving]])
    dP = np.vstack([dC, dX[moving]])
    t, w, ds, c = similarity_of_displacements(P, dP)
    Qr = exp_so3(w[None])[0]

    def exact(Y, dY):
        # Y plus its increment (a zero step leaves Y bit for bit: the loop's cost test compares to the last bit)
        q = Y - c
        lin = t + np.cross(w, q) + ds * q
        return Y + ((1.0 + ds) * q @ (Qr - np.eye(3)).T + ds * q + t + (dY - lin))

    C_new = exact(C, dC)
    X_new = X + dX
    X_new[moving] = exact(X[moving], dX[moving])
    # camera-frame increment of the block rotation: Rᵀ ω; the rest of δθ on top
    w_cam = np.einsum("nji,j->ni", R, w)
    R_new = np.einsum("ab,nbc->nac", Qr, R) @ exp_so3(dtheta - w_cam)
    return C_new, R_new, X_new
