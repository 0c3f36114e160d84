"""Doming diagnosis: the quasi-parabolic height deformation ("dome" or "bowl") of a block.

The surface. In the block's ground frame, with r the horizontal distance from the centroid of the
projection centres (cx, cy),

    dz(x, y) = a · r² + t_x · (x − cx) + t_y · (y − cy) + z0,

fitted by least squares to height errors or height differences. The amplitude is a · R² with
R = √(footprint area / π), the radius of the circle of the block's area (the area of the convex
hull of the tie points in plan): the height of the dome at the edge of a round block of that area
over its centre, ground units. Its σ is R² σ(a), with σ(a) from the fit's own residuals (errors
taken as independent, which they are not quite for tie points: a lower bound there). Positive: a
dome (the edge higher than the centre once the tilts are removed), negative: a bowl.

Three sources:

- ``check_points``: the surface fitted to the height errors of the check points (adjusted −
  known), when there are at least ``MIN_CHECK`` (6) with heights.
- ``dome_between``: the surface fitted to the tie-point height differences of two adjustments of
  the same block, without APs minus with them: the dome the APs remove (``--doming``: it costs a
  second adjustment).
- ``per_ap``: the predicted dome of each AP from its analytic ground effect on this block (seed
  paper eq. 15, ``orthoap.quality.ap_effect.ground_shifts``): δX of the tie points without AP k minus with
  it, to first order, for b_k = 1 image unit (``amplitude_per_unit``, ground units per image unit)
  and for the estimated b̂_k (``amplitude``). It says which image error pattern drives the bowl and
  how much dome one unit of that AP makes here.
"""

from __future__ import annotations

import numpy as np

from ..solve.adjustment import AdjustmentResult, AdjustOptions, adjust
from .hull import hull_area

__all__ = [
    "MIN_CHECK",
    "footprint_radius",
    "dome_geometry",
    "fit_dome",
    "fit_domes",
    "check_point_dome",
    "dome_between",
    "per_ap_dome",
    "second_adjustment",
    "doming",
]

MIN_CHECK = 6


def _tie(blk) -> np.ndarray:
    tie = np.ones(blk.n_points, bool)
    tie[blk.control_point] = False
    tie[blk.check_point] = False
    return tie if tie.any() else np.ones(blk.n_points, bool)


def footprint_radius(xy: np.ndarray) -> float:
    """R = √(area / π) of the convex hull of plan positions (n, 2); NaN for fewer than three points, or
    collinear or non-finite ones."""
    xy = np.asarray(xy, float)
    if len(xy) < 3 or not np.isfinite(xy).all():
        return float("nan")
    area = hull_area(xy)
    return float(np.sqrt(area / np.pi)) if area > 0 else float("nan")


def dome_geometry(blk) -> tuple[np.ndarray, float]:
    """(centre (2,) = centroid of the projection centres in plan, R from the tie points' footprint)."""
    centre = blk.C[:, :2].mean(axis=0)
    return centre, footprint_radius(blk.X[_tie(blk), :2])


def fit_dome(xy: np.ndarray, dz: np.ndarray, centre: np.ndarray, R: float) -> dict:
    """Least-squares fit of a r² + tilts + offset to dz at xy; {amplitude, sigma, a, tilt, offset, n, rms}."""
    return fit_domes(xy, [dz], centre, R)[0]


def fit_domes(xy: np.ndarray, dzs: list, centre: np.ndarray, R: float) -> list[dict]:
    """``fit_dome`` of each height field in ``dzs`` at the same xy: one design, and one least-squares solve for
    every run of fields that share their valid points (columns of one right-hand side)."""
    xy = np.asarray(xy, float)
    ok_xy = np.isfinite(xy).all(axis=1)
    fields = [np.asarray(dz, float) for dz in dzs]
    masks = [np.isfinite(dz) & ok_xy for dz in fields]
    out: list[dict] = []
    i = 0
    while i < len(fields):
        j = i + 1
        while j < len(fields) and j - i < _FIT_COLUMNS and np.array_equal(masks[j], masks[i]):
            j += 1
        ok = masks[i]
        design = _dome_design(xy[ok], centre, R)
        out += _fit_columns(np.column_stack([f[ok] for f in fields[i:j]]), design, R)
        i = j
    return out


_FIT_COLUMNS = 8  # height fields per solve: bounds the (points × fields) temporaries


def _dome_design(xy: np.ndarray, centre: np.ndarray, R: float) -> tuple | None:
    """(A, scaled A, scale, (scaled AᵀA)⁻¹) of the dome surface at xy; None with fewer than 5 points or no R."""
    n = len(xy)
    if n < 5 or not np.isfinite(R):
        return None
    d = xy - centre
    A = np.column_stack([np.sum(d**2, axis=1), d[:, 0], d[:, 1], np.ones(n)])
    scale = np.array([1.0 / R**2, 1.0 / R, 1.0 / R, 1.0])  # conditioning: unknowns per R
    As = A * scale
    return A, As, scale, np.linalg.inv(As.T @ As)


def _fit_columns(dz: np.ndarray, design: tuple | None, R: float) -> list[dict]:
    """The fit of each column of dz (n, K) on ``design``."""
    n, K = dz.shape
    if design is None:
        return [{"amplitude": None, "sigma": None, "n": int(n)} for _ in range(K)]
    A, As, scale, N_inv = design
    coef_s = N_inv @ (As.T @ dz)  # the conditioned normal equations: As has unit-order columns (≤ 4 of them)
    coef = coef_s * scale[:, None]
    resid = dz - A @ coef
    ss = np.einsum("ik,ik->k", resid, resid)
    sig_a = np.sqrt(ss / (n - 4) * N_inv[0, 0]) * scale[0]
    rms = np.sqrt(ss / n)
    return [
        {
            "amplitude": float(coef[0, k] * R**2),
            "sigma": float(sig_a[k] * R**2),
            "n": int(n),
            "a": float(coef[0, k]),
            "tilt": {"x": float(coef[1, k]), "y": float(coef[2, k])},
            "offset": float(coef[3, k]),
            "rms": float(rms[k]),
        }
        for k in range(K)
    ]


def check_point_dome(
    res: AdjustmentResult, min_points: int = MIN_CHECK, geometry: tuple[np.ndarray, float] | None = None
) -> dict | None:
    """The surface fitted to the check points' height errors (adjusted − known); None with fewer than ``min_points``.

    ``geometry``: the block's ``dome_geometry`` when the caller has it.
    """
    blk = res.block
    if blk.meta.get("check_axes") == "xy":
        return None
    dz = blk.X[blk.check_point, 2] - blk.check_xyz[:, 2]
    good = np.isfinite(dz)
    if good.sum() < min_points:
        return None
    centre, R = dome_geometry(blk) if geometry is None else geometry
    f = fit_dome(blk.X[blk.check_point[good], :2], dz[good], centre, R)
    return {"amplitude": f["amplitude"], "sigma": f["sigma"], "n": f["n"], "rms_z": float(np.sqrt(np.mean(dz**2)))}


def dome_between(without: AdjustmentResult, with_aps: AdjustmentResult, source: str) -> dict:
    """The dome the APs remove: tie-point heights of ``without`` minus those of ``with_aps`` (same block)."""
    a, b = without.block, with_aps.block
    if a.n_points != b.n_points or not np.array_equal(a.point_ids, b.point_ids):
        raise ValueError("dome_between needs two adjustments of the same points")
    tie = _tie(a)
    centre, R = dome_geometry(a)
    f = fit_dome(a.X[tie, :2], a.X[tie, 2] - b.X[tie, 2], centre, R)
    return {
        "amplitude": f["amplitude"],
        "sigma": f["sigma"],
        "centre": [float(v) for v in centre],
        "R": float(R),
        "source": source,
        "n": f["n"],
    }


def per_ap_dome(res: AdjustmentResult, geometry: tuple[np.ndarray, float] | None = None) -> list[dict]:
    """Predicted dome per AP (module docstring); [] without APs or covariance.

    ``geometry``: the block's ``dome_geometry`` when the caller has it.
    """
    blk = res.block
    lay = res.layout
    idx = [
        (j, name, int(lay.ap_offset[j]) + k)
        for j, cam in enumerate(blk.cameras)
        if cam.ap.n and lay.ap_offset[j] >= 0
        for k, name in enumerate(cam.ap.names)
    ]
    if not idx or res.precision is None or res.precision.normal is None or res.cofactors is None:
        return []
    from .ap_cross import ap_cross

    domes = ap_cross(res, [i for _, _, i in idx], geometry).domes  # per unit b_k
    out = []
    for (j, name, _), a in zip(idx, domes):
        cam = blk.cameras[j]
        value = float(cam.ap_values[cam.ap.names.index(name)])
        per = float(a) if np.isfinite(a) else None
        out.append(
            {
                "camera": cam.name,
                "name": name,
                "amplitude_per_unit": per,
                "amplitude": None if per is None else per * value,
                "value": value,
            }
        )
    return out


def second_adjustment(
    res: AdjustmentResult, options: AdjustOptions | None = None, ap: str = "grun44"
) -> tuple[AdjustmentResult, AdjustmentResult, str]:
    """(without APs, with APs, source) for ``dome_between``: the block re-adjusted the other way.

    ``res`` with APs: the second run has none. Without: the second run has AP set ``ap`` on every camera.
    """
    from dataclasses import replace

    from .adaptive import with_ap_set

    opt = replace(options or AdjustOptions(), covariance=False)
    has = any(c.ap.n for c in res.block.cameras)
    if has:
        other = adjust(with_ap_set(res.block, "none"), opt)
        names = ", ".join(sorted({c.ap.name for c in res.block.cameras if c.ap.n}))
        return other, res, f"tie-point heights without APs minus with this adjustment's APs ({names})"
    other = adjust(with_ap_set(res.block, ap), opt)
    return res, other, f"tie-point heights of this adjustment (no APs) minus with {ap} (all its APs)"


def doming(res: AdjustmentResult, between: dict | None = None) -> dict:
    """The JSON ``doming`` section: geometry, check points, per AP, and ``between`` (``dome_between``) if given."""
    geometry = dome_geometry(res.block)
    centre, R = geometry
    out = {
        "amplitude": None,
        "sigma": None,
        "centre": [float(v) for v in centre],
        "R": float(R) if np.isfinite(R) else None,
        "source": "not computed: --doming runs the second adjustment it needs",
        "check_points": check_point_dome(res, geometry=geometry),
        "per_ap": per_ap_dome(res, geometry),
        "units": res.block.ground_units,
        "surface": "dz = a r² + tilts + offset, r from the centroid of the projection centres; amplitude = a R², "
        "R = √(footprint area / π) (convex hull of the tie points); positive: dome, negative: bowl",
    }
    if between is not None:
        out.update({k: between[k] for k in ("amplitude", "sigma", "source")})
    return out
