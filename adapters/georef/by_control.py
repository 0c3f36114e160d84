"""Georeferencing by ground control alone: the steps 1-4 of ``orthoap.adapters.georef`` in order."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import cv2  # noqa: F401  (import before pycolmap)
import numpy as np
import pycolmap

from orthoap.errors import DatumError
from orthoap.model.block import Block

from ..colmap.arrays import ModelArrays
from ..gcp import GroundControl
from .marks import Triangulation, triangulate_marks
from .project import GeorefProject
from .record import control_record, with_record
from .similarity import fit_similarity
from .steps import check_targets_and_frame, is_plan_only, project_of, transformed_block
from .targets import _add_targets, _Targets

if TYPE_CHECKING:
    from . import GeorefOptions

log = logging.getLogger("orthoap")


def georeference_by_control(
    rec: pycolmap.Reconstruction, gc: GroundControl, opt: GeorefOptions, source: str, arrays: ModelArrays | None = None
) -> GeorefProject:
    """Similarity onto the control targets, the targets as weighted control, a height datum when plan-only.

    ``arrays``: ``rec``'s keypoints and points as arrays (``colmap.read.read_model``), or None.
    """
    is_check, frame = check_targets_and_frame(gc, opt)
    local = frame.to_local(gc.xyz)
    tri = triangulate_marks(rec, gc, opt.mark_tol_px, opt.skip_bad_marks)
    plan_only = is_plan_only(gc, tri, is_check, local)
    ctl_fit = _fit_targets(tri, is_check, local, plan_only)
    sim, inl = fit_similarity(tri.xyz[ctl_fit], local[ctl_fit], plan_only, opt.sim3_tol)
    geo, block = transformed_block(rec, sim, opt, source, arrays)
    tg = _add_targets(block, geo, gc, tri, local, is_check, sim, plan_only, opt)
    if tg.n_control == 0:
        raise DatumError("no control target is left in the block; check the marks and --check")
    priors_kw = _height_priors(tg.block, opt) if plan_only else {}
    report = control_record(gc, frame, sim, ctl_fit, inl, tri, tg, is_check, plan_only, opt)
    _log_fit(tg, ctl_fit, sim)
    block = with_record(tg.block, report, "height datum" if plan_only else None, **priors_kw)
    return project_of(block, geo, gc, frame, sim, is_check, local, tri, tg, report)


def _fit_targets(tri: Triangulation, is_check: np.ndarray, local: np.ndarray, plan_only: bool) -> np.ndarray:
    """The control targets the similarity is fitted on: triangulated; with mixed control, those with heights."""
    ctl_fit = np.flatnonzero(tri.ok & ~is_check)
    if not plan_only and np.any(~np.isfinite(local[ctl_fit, 2])):
        ctl_fit = ctl_fit[np.isfinite(local[ctl_fit, 2])]  # mixed control: fit on the targets with heights
    return ctl_fit


def _height_priors(block: Block, opt: GeorefOptions) -> dict:
    """Plan-only control: a height prior on every projection centre (σ_XY = inf) at its georeferenced height."""
    n = block.n_images
    return dict(
        prior_image=np.arange(n, dtype=np.int64),
        prior_xyz=block.C.copy(),
        prior_sigma=np.column_stack([np.full(n, np.inf), np.full(n, np.inf), np.full(n, opt.height_prior_sigma_m)]),
    )


def _log_fit(tg: _Targets, ctl_fit: np.ndarray, sim: pycolmap.Sim3d) -> None:
    res3 = tg.res3
    sim_res = np.sqrt(np.nanmean(res3[ctl_fit, :2] ** 2, axis=0)) if ctl_fit.size else [np.nan, np.nan]
    log.info(
        "georeferenced with %d control targets: similarity residual RMS X %.3f Y %.3f m (scale %.4g)",
        ctl_fit.size,
        sim_res[0],
        sim_res[1],
        sim.scale,
    )
