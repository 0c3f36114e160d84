"""Steps both georeferencing paths share: check split and frame, plan-only control, transformed block, project."""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2  # noqa: F401  (import before pycolmap)
import numpy as np
import pycolmap

from orthoap.errors import OptionsError
from orthoap.model.block import Block

from ..colmap import block_from_reconstruction
from ..colmap.arrays import ModelArrays
from ..gcp import GroundControl, LocalFrame, split_check
from ..gnss import GnssPriors, LocalPriors, gnss_frame
from .marks import Triangulation
from .project import GeorefProject
from .targets import _control_frame, _Targets
from .thin import thin_points

if TYPE_CHECKING:
    from . import GeorefOptions


def check_targets_and_frame(
    gc: GroundControl | None, opt: GeorefOptions, priors: GnssPriors | None = None
) -> tuple[np.ndarray, LocalFrame]:
    """(check mask over the targets, local ENU frame): at the control's centroid, else at the GNSS positions'."""
    if gc is not None:
        return split_check(gc, list(opt.check_names) or None, opt.check_fraction, opt.check_seed), _control_frame(gc)
    for name in ("check_names", "check_fraction"):
        if getattr(opt, name):
            raise OptionsError("--check and --check-fraction need ground control (--gcp)")
    return np.zeros(0, bool), gnss_frame(priors)


def is_plan_only(gc: GroundControl, tri: Triangulation, is_check: np.ndarray, local: np.ndarray) -> bool:
    """Plan-only control: no measured height among the triangulated control targets (or none declared)."""
    ctl_fit = np.flatnonzero(tri.ok & ~is_check)
    return bool(gc.plan_only or not np.isfinite(local[ctl_fit, 2]).any()) if ctl_fit.size else gc.plan_only


def transformed_block(
    rec: pycolmap.Reconstruction,
    sim: pycolmap.Sim3d,
    opt: GeorefOptions,
    source: str,
    arrays: ModelArrays | None = None,
) -> tuple[pycolmap.Reconstruction, Block]:
    """(a transformed copy of ``rec``, its block in the local frame, thinned): the input is never modified.

    ``arrays``: ``rec``'s keypoints and points (``colmap.read.read_model``), moved by ``sim`` for the block.
    """
    geo = pycolmap.Reconstruction(rec)
    geo.transform(sim)
    moved = None if arrays is None else arrays.transformed(sim)
    block = block_from_reconstruction(geo, opt.distortion, opt.tie_sigma_px, opt.base_px, source, moved)
    return geo, thin_points(block, opt.max_points)


def project_of(
    block: Block,
    geo: pycolmap.Reconstruction,
    gc: GroundControl | None,
    frame: LocalFrame,
    sim: pycolmap.Sim3d,
    is_check: np.ndarray,
    local: np.ndarray | None,
    tri: Triangulation | None,
    tg: _Targets | None,
    report: dict,
    priors: LocalPriors | None = None,
) -> GeorefProject:
    """The ``GeorefProject``; without control (GNSS alone) its target arrays are empty."""
    return GeorefProject(
        block=block,
        reconstruction=geo,
        control=gc,
        frame=frame,
        sim3=sim,
        target_point=tg.target_point if tg is not None else np.zeros(0, np.int64),
        is_check=is_check,
        target_local=local if gc is not None else np.zeros((0, 3)),
        mark_used=tri.mark_used if tri is not None else np.zeros(0, bool),
        report=report,
        priors=priors,
    )
