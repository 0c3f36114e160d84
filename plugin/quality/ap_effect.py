"""What each estimated AP does: its image effect over the format and its effect on the ground of this block.

Image effect of AP k with estimate b̂_k: Δ_k(x, y) = b̂_k (fx_k, fy_k)(x/b, y/b) on a 21 × 21 grid
over the format (relative to the principal point); max and RMS of |Δ_k|, in image units and in σ0.

Ground effect (Li Deren's analytic method, eq. 15 of the orthogonal-AP study, applied to the user's
own block): the adjustment without AP k absorbs the image error e_k = A_k b̂_k into the other
unknowns by δx = (A₋ₖᵀ P A₋ₖ)⁻¹ A₋ₖᵀ P A_k b̂_k. With Q = N⁻¹ of the full system this is
δx = −Q₋ₖ,ₖ b̂_k / Q_kk (the partitioned inverse), so one column of Q per AP serves: the reduced part
by one solve with the factor, the points by back-substitution, Q_pk = −V⁻¹ Wᵀ Q_ck per point.
δX (points without AP k minus points with it, to first order) is reported as RMS and max |·| per
axis over the tie points and over the check points, in ground units. The datum is the block's own
(control, priors).

A practical threshold on the ground effect is half the block's ground sample distance (``block_gsd``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..solve.adjustment import AdjustmentResult
from .ap_cross import ap_cross

__all__ = [
    "image_effect",
    "GroundShifts",
    "ground_shifts",
    "ap_values",
    "ap_effects",
    "block_gsd",
    "tie_points",
    "FRAME_PIXEL_MM",
]

FRAME_PIXEL_MM = 0.010  # nominal pixel of a frame-measurement block in mm (scanned film), for its GSD

_GRID = 21


def image_effect(cam, name: str, value: float, sigma0: float) -> dict:
    """{max, rms, rms_over_sigma0} of |Δ| over the format for AP ``name`` at ``value`` (image units)."""
    x, y = np.meshgrid(np.linspace(-0.5, 0.5, _GRID) * cam.width, np.linspace(-0.5, 0.5, _GRID) * cam.height)
    vals = np.zeros(cam.ap.n)
    vals[cam.ap.names.index(name)] = value
    dx, dy = cam.ap.delta(x.ravel(), y.ravel(), vals)
    mag = np.hypot(dx, dy)
    rms = float(np.sqrt(np.mean(mag**2)))
    return {"max": float(mag.max()), "rms": rms, "rms_over_sigma0": rms / sigma0 if sigma0 > 0 else None}


@dataclass(frozen=True)
class GroundShifts:
    """δX per AP, each made when it is read: item k (n_pt, 3) is the points without AP k minus with it.

    ``cross`` (n_rows, n_pt, 3): the cofactors Q_kp (made for this object: the figures of the
    analysis come from ``ap_cross`` instead, which never holds them whole); ``scale`` (n_rows,):
    −b̂_k / Q_kk. One AP's array at a time: all of grun44's are 160 MB at 3200 images.
    """

    cross: np.ndarray
    scale: np.ndarray

    def __len__(self) -> int:
        return len(self.scale)

    def __getitem__(self, k: int) -> np.ndarray:
        return self.cross[k] * self.scale[k]

    def at(self, k: int, points, axis=slice(None)) -> np.ndarray:
        """Item k at ``points`` (a mask or indices) and ``axis`` only: (len, 3) or (len,) without the whole array."""
        return self.cross[k][points, axis] * self.scale[k]

    def __iter__(self):
        return (self[k] for k in range(len(self)))


def ground_shifts(res: AdjustmentResult, rows: list[int], values: np.ndarray) -> GroundShifts:
    """δX per AP (``GroundShifts``, len(rows) × (n_pt, 3)): the points without each AP (reduced indices ``rows``)
    minus with it; zero without the precision."""
    prec = res.precision
    if prec is None or prec.normal is None or prec.Qcc is None or not rows:
        return GroundShifts(np.zeros((len(rows), res.block.n_points, 3)), np.zeros(len(rows)))
    qkk = prec.Qcc.diagonal()[rows]
    qpk = prec.point_cross_cofactors(rows)
    return GroundShifts(qpk, -np.asarray(values, float) / qkk)


def block_gsd(res: AdjustmentResult) -> float:
    """Median ground sample distance of the block, ground units per pixel.

    Per observation: the distance of the point from the projection centre along the optical axis over
    c (pixels per image unit: 1 for px blocks, 1 / FRAME_PIXEL_MM for mm blocks).
    """
    blk = res.block
    if not blk.n_obs:
        return float("nan")
    rng = np.random.default_rng(0)
    take = rng.choice(blk.n_obs, size=min(blk.n_obs, 20000), replace=False)
    oi, op = blk.obs_image[take], blk.obs_point[take]
    depth = np.abs(np.einsum("nij,ni->nj", blk.R[oi], blk.X[op] - blk.C[oi])[:, 2])
    c = np.array([cam.c for cam in blk.cameras])[blk.image_camera[oi]]
    units = {"px": 1.0, "mm": FRAME_PIXEL_MM, "um": FRAME_PIXEL_MM * 1000.0}
    pix = units.get(blk.image_units, 1.0)
    return float(np.median(depth / c * pix))


def tie_points(blk) -> np.ndarray:
    """(n_pt,) bool: the points that are neither control nor check targets (all non-control ones if none)."""
    tie = np.ones(blk.n_points, bool)
    tie[blk.control_point] = False
    not_check = np.ones(blk.n_points, bool)
    not_check[blk.check_point] = False
    if (tie & not_check).any():
        tie[blk.check_point] = False
    return tie


def _stats_of(shift: np.ndarray, points=slice(None)) -> dict:
    """``{rms, max}`` per axis of one AP's shifts (n_pt, 3) over ``points`` (a mask or indices)."""
    rows = np.ascontiguousarray(shift[points].T)  # (3, n): each axis reduced as one contiguous row
    if not rows.shape[1]:
        return {"rms": {a: None for a in "xyz"}, "max": {a: None for a in "xyz"}}
    rms = np.sqrt(np.mean(rows**2, axis=1)).tolist()
    mx = np.max(np.abs(rows), axis=1).tolist()
    return {"rms": dict(zip("xyz", rms)), "max": dict(zip("xyz", mx))}


def _stats_per_ap(shifts, points) -> list[dict]:
    """``_stats_of`` of each AP's shifts (n_ap × (n_pt, 3)), one AP at a time."""
    return [_stats_of(s, points) for s in shifts]


def ap_values(blk, indices: list[tuple[int, str, int]]) -> np.ndarray:
    """The estimates b̂ of the APs (camera, name, reduced index) ``indices``."""
    return np.array([blk.cameras[j].ap_values[blk.cameras[j].ap.names.index(n)] for j, n, _ in indices])


def ap_effects(res: AdjustmentResult, indices: list[tuple[int, str, int]]) -> list[dict]:
    """Per AP (camera, name, reduced index): image effect, ground effect on tie and check points.

    The shifts themselves: ``ground_shifts(res, rows, ap_values(...))[k]``; their statistics here come from
    ``ap_cross``, which reads the cofactors a few APs at a time.
    """
    blk = res.block
    if not indices:
        return []
    rows = [i for _, _, i in indices]
    values = ap_values(blk, indices)
    ground = ap_cross(res, rows).effects  # all zero without the cofactors
    out = []
    for k, (j, name, _) in enumerate(indices):
        out.append(
            {
                "camera": blk.cameras[j].name,
                "name": name,
                "image_effect": image_effect(blk.cameras[j], name, float(values[k]), res.sigma0),
                "ground_effect": ground[k],
            }
        )
    return out
