"""The similarity local_from_model: pycolmap's robust fit, applied to points, its tolerances and a line check (m)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2  # noqa: F401  (import before pycolmap)
import numpy as np
import pycolmap

from orthoap.errors import DatumError

if TYPE_CHECKING:
    from . import GeorefOptions


_PLAN_FIT_OFFSET_M = 100.0


def fit_similarity(
    src: np.ndarray, tgt: np.ndarray, plan_only: bool, max_error: float
) -> tuple[pycolmap.Sim3d, np.ndarray]:
    """tgt_from_src by pycolmap's robust estimator; (sim3, inlier mask). Plan-only: targets level at Z = 0."""
    src = np.asarray(src, float)
    tgt = np.asarray(tgt, float).copy()
    if len(src) < 3:
        raise DatumError(
            f"{len(src)} triangulated control target(s): a similarity needs at least 3; add marks or control"
        )
    off = 0.0
    if plan_only:
        off = _PLAN_FIT_OFFSET_M
        tgt[:, 2] = off
    opts = pycolmap.RANSACOptions()
    opts.max_error = float(max_error)
    opts.random_seed = 0
    out = pycolmap.estimate_sim3d_robust(src, tgt, opts)
    if out is None:
        sim = pycolmap.estimate_sim3d(src, tgt)
        inl = np.ones(len(src), bool)
    else:
        sim, inl = out["tgt_from_src"], np.asarray(out["inlier_mask"], bool)
    if sim is None:
        raise DatumError("the control targets do not determine a similarity (collinear or coincident)")
    if off:
        m = sim.matrix().copy()
        m[2, 3] -= off
        sim = pycolmap.Sim3d(m)
    return sim, inl


def _apply(sim: pycolmap.Sim3d, xyz: np.ndarray) -> np.ndarray:
    m = sim.matrix()
    return np.asarray(xyz, float) @ m[:, :3].T + m[:, 3]


def _prior_fit_tol(opt: GeorefOptions, sigma: np.ndarray) -> float:
    """RANSAC threshold (m) of the similarity onto the GNSS positions."""
    if opt.sim3_max_error_m is not None:
        return opt.sim3_max_error_m
    s = sigma[np.isfinite(sigma) & (sigma > 0)]
    return max(10.0 * float(np.median(s)), 0.5) if s.size else 1.0


def _line_spread(xyz: np.ndarray) -> tuple[float, float]:
    """(RMS distance from the best-fit line, extent along it) of 3-D positions."""
    c = xyz - xyz.mean(axis=0)
    _, s, vt = np.linalg.svd(c, full_matrices=False)  # not the n × n U of every position
    n = max(len(xyz), 1)
    return float(np.sqrt(np.sum(s[1:] ** 2) / n)), float(np.ptp(c @ vt[0]))
