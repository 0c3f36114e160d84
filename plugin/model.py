"""Collinearity with APs: predicted image coordinates and analytic Jacobians.

Per observation (image j, point i, camera of image j):

    p = R_jᵀ (X_i - C_j)                      camera frame
    ξ = -c p_x / p_z,  η = -c p_y / p_z       ideal, relative to the PP
    x = x0 + ξ + Δx(ξ, η),  y = y0 + η + Δy(ξ, η)

Unknown increments: δC (3), δθ (3, right-multiplied rotation vector:
R ← R · exp([δθ]×), so ∂p/∂δθ = [p]×), δX (3), δc, δx0, δy0, δb (APs).
All arrays are vectorised over observations; the only loop is over cameras.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .block import Block
from .rotation import skew

__all__ = ["Prediction", "predict"]


@dataclass
class Prediction:
    """Predicted coordinates (n_obs, 2) and, when asked for, the Jacobian blocks."""

    xy: np.ndarray
    p_cam: np.ndarray
    ideal: np.ndarray
    d_eo: np.ndarray | None = None  # (n_obs, 2, 6): δC then δθ
    d_point: np.ndarray | None = None  # (n_obs, 2, 3)
    d_io: np.ndarray | None = None  # (n_obs, 2, 3): c, x0, y0
    d_ap: list | None = None  # per camera: (obs indices, (n_cam_obs, 2, n_ap))


def predict(block: Block, jacobian: bool = False) -> Prediction:
    """Project every observation of the block; optionally with the Jacobian blocks."""
    oi, op = block.obs_image, block.obs_point
    cam_of_obs = block.obs_camera
    rk = block.R[oi]
    p = np.einsum("kji,kj->ki", rk, block.X[op] - block.C[oi])
    c = np.array([cam.c for cam in block.cameras])[cam_of_obs]
    pp = np.array([[cam.x0, cam.y0] for cam in block.cameras]).reshape(-1, 2)[cam_of_obs]
    inv_z = 1.0 / p[:, 2]
    ideal = -c[:, None] * p[:, :2] * inv_z[:, None]
    xy = pp + ideal
    k = len(oi)
    dmat = np.broadcast_to(np.eye(2), (k, 2, 2)).copy() if jacobian else None
    d_ap = [] if jacobian else None
    for j, cam in enumerate(block.cameras):
        if cam.ap.n == 0:
            if jacobian:
                d_ap.append((np.zeros(0, np.int64), np.zeros((0, 2, 0))))
            continue
        idx = np.flatnonzero(cam_of_obs == j)
        jx, jy = cam.ap.columns(ideal[idx, 0], ideal[idx, 1])
        xy[idx, 0] += jx @ cam.ap_values
        xy[idx, 1] += jy @ cam.ap_values
        if jacobian:
            dmat[idx] += cam.ap.delta_jacobian(ideal[idx, 0], ideal[idx, 1], cam.ap_values)
            d_ap.append((idx, np.stack([jx, jy], axis=1)))
    pred = Prediction(xy=xy, p_cam=p, ideal=ideal)
    if not jacobian:
        return pred
    # ∂(ξ, η)/∂p
    dip = np.zeros((k, 2, 3))
    f = -c * inv_z
    dip[:, 0, 0] = f
    dip[:, 1, 1] = f
    dip[:, 0, 2] = -f * p[:, 0] * inv_z
    dip[:, 1, 2] = -f * p[:, 1] * inv_z
    m = dmat @ dip
    d_point = m @ rk.transpose(0, 2, 1)
    d_eo = np.concatenate([-d_point, m @ skew(p)], axis=2)
    d_io = np.zeros((k, 2, 3))
    d_io[:, :, 0] = np.einsum("kab,kb->ka", dmat, ideal / c[:, None])
    d_io[:, 0, 1] = 1.0
    d_io[:, 1, 2] = 1.0
    pred.d_eo, pred.d_point, pred.d_io, pred.d_ap = d_eo, d_point, d_io, d_ap
    return pred
