"""Georeferencing by GNSS camera positions: the similarity onto them, they as weighted priors, targets if any."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import cv2  # noqa: F401  (import before pycolmap)
import numpy as np
import pycolmap

from orthoap.errors import AdapterError, DatumError
from orthoap.model.block import Block

from ..colmap.arrays import ModelArrays
from ..gcp import GroundControl
from ..gnss import GnssPriors, LocalPriors, priors_in_frame
from .marks import Triangulation, _image_lookup, triangulate_marks
from .project import GeorefProject
from .record import gnss_record, with_record
from .similarity import _apply, _line_spread, _prior_fit_tol, fit_similarity
from .steps import check_targets_and_frame, is_plan_only, project_of, transformed_block
from .targets import _add_targets

if TYPE_CHECKING:
    from . import GeorefOptions

log = logging.getLogger("orthoap")


def georeference_by_gnss(
    rec: pycolmap.Reconstruction,
    gc: GroundControl | None,
    priors: GnssPriors,
    opt: GeorefOptions,
    source: str,
    arrays: ModelArrays | None = None,
) -> GeorefProject:
    """The GNSS path: similarity onto the camera positions, the positions as weighted priors, targets if any.

    ``arrays``: ``rec``'s keypoints and points as arrays (``colmap.read.read_model``), or None.
    """
    is_check, frame = check_targets_and_frame(gc, opt, priors)
    loc = priors_in_frame(priors, frame, opt.gnss_sigma)
    reg, known, unknown = _match_images(rec, loc)
    src = np.array([rec.images[reg[loc.names[k]]].projection_center() for k in known])
    tgt = loc.xyz[known]
    tri = local = None
    fit_pts = []
    if gc is not None:
        local = frame.to_local(gc.xyz)
        tri = triangulate_marks(rec, gc, opt.mark_tol_px, opt.skip_bad_marks)
        src, tgt, fit_pts = _with_control_targets(src, tgt, gc, tri, is_check, local)
    _check_off_a_line(tgt)
    tol = _prior_fit_tol(opt, loc.sigma[known])
    sim, inl = fit_similarity(src, tgt, False, tol)
    geo, block = transformed_block(rec, sim, opt, source, arrays)
    plan_only = False
    tg = None
    if gc is not None:
        plan_only = is_plan_only(gc, tri, is_check, local)
        tg = _add_targets(block, geo, gc, tri, local, is_check, sim, plan_only, opt)
        block = tg.block
    prior_kw = _priors_of(block, loc)
    fit = _fit_record(loc, known, fit_pts, sim, inl, src, tgt, tol)
    report = gnss_record(
        gc, priors, loc, frame, sim, fit, prior_kw["prior_sigma"], unknown, tri, tg, is_check, plan_only, opt
    )
    log.info(
        "georeferenced with %d GNSS camera positions%s: similarity residual RMS %s m (scale %.4g)",
        len(known),
        f" and {len(fit_pts)} control targets" if fit_pts else "",
        "/".join(f"{v:.3f}" for v in report["sim3_local_from_model"]["rmse_m"] or []),
        sim.scale,
    )
    block = with_record(block, report, "gnss", ground_units="m", **prior_kw)
    return project_of(block, geo, gc, frame, sim, is_check, local, tri, tg, report, priors=loc)


def _match_images(rec: pycolmap.Reconstruction, loc: LocalPriors) -> tuple[dict, np.ndarray, list]:
    """(image name → COLMAP id, rows of the positions the model holds, names it does not hold)."""
    reg = _image_lookup(rec)
    known = [k for k, n in enumerate(loc.names) if n in reg]
    unknown = [n for n in loc.names if n not in reg]
    if not known:
        some = sorted(reg)[:3]
        raise AdapterError(
            f"none of its {len(loc.names)} image name(s) (e.g. {loc.names[0]!r}) is an image of the model "
            f"(e.g. {', '.join(map(repr, some))}); the names must match COLMAP's image names",
            loc.source,
        )
    if unknown:
        log.warning(
            "%s: %d camera position(s) for images the model does not hold, left out (e.g. %s)",
            loc.source,
            len(unknown),
            ", ".join(unknown[:5]),
        )
    return reg, np.array(known, np.int64), unknown


def _with_control_targets(
    src: np.ndarray, tgt: np.ndarray, gc: GroundControl, tri: Triangulation, is_check: np.ndarray, local: np.ndarray
) -> tuple[np.ndarray, np.ndarray, list]:
    """Control targets with heights join the fit: (model points, local points, their names)."""
    fit_t = np.flatnonzero(tri.ok & ~is_check & np.isfinite(local[:, 2]))
    if not fit_t.size:
        return src, tgt, []
    return np.vstack([src, tri.xyz[fit_t]]), np.vstack([tgt, local[fit_t]]), [gc.names[t] for t in fit_t]


def _check_off_a_line(tgt: np.ndarray) -> None:
    """DatumError unless the points of the fit fix the rotation (three or more, not on one line)."""
    lateral, extent = _line_spread(tgt)
    if len(tgt) < 3 or lateral <= 1e-6 * max(extent, 1e-300):
        raise DatumError(
            f"the {len(tgt)} camera position(s) and control target(s) available for the similarity lie on one line "
            "(or are fewer than three): rotation about that line is not fixed; add control targets off the line, "
            "or fly a second strip"
        )


def _priors_of(block: Block, loc: LocalPriors) -> dict:
    """The camera positions as the block's priors, in block image order (``Block`` field → array)."""
    row_of = {n: k for k, n in enumerate(loc.names)}
    img = np.array([i for i, n in enumerate(block.image_ids) if n in row_of], np.int64)
    rows = np.array([row_of[block.image_ids[i]] for i in img], np.int64)
    n_no_prior = block.n_images - img.size
    if n_no_prior:
        log.info("%d registered image(s) have no camera position in %s", n_no_prior, loc.source)
    return dict(
        prior_image=img,
        prior_xyz=loc.xyz[rows],
        prior_sigma=loc.sigma[rows],
        prior_cov=None if loc.cov is None else loc.cov[rows],
    )


def _fit_record(
    loc: LocalPriors,
    known: np.ndarray,
    fit_pts: list,
    sim: pycolmap.Sim3d,
    inl: np.ndarray,
    src: np.ndarray,
    tgt: np.ndarray,
    tol: float,
) -> dict:
    """How the similarity was fitted: onto what, the inliers, the residual RMS per axis (m)."""
    res_sim = tgt - _apply(sim, src)
    n_pri = len(known)
    return {
        "fit": f"robust similarity from COLMAP's projection centres onto {n_pri} GNSS position(s)"
        + (f" and {len(fit_pts)} control target(s)" if fit_pts else ""),
        "fit_targets": fit_pts,
        "inliers": [loc.names[k] for k, ok in zip(known, inl[:n_pri]) if ok]
        + [n for n, ok in zip(fit_pts, inl[n_pri:]) if ok],
        "n_inliers": int(np.sum(inl)),
        "rmse_m": [float(v) for v in np.sqrt(np.mean(res_sim[inl] ** 2, axis=0))] if inl.any() else None,
        "max_error_m": tol,
    }
