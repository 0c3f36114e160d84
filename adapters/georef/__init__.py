"""Georeferencing a COLMAP model with ground control: triangulate the targets, fit a similarity, build the block.

Here: ``georeference`` (its options, ``GeorefOptions``, live in the light
``orthoap.adapters.options`` so the command line's help imports no pycolmap), which checks its inputs and takes
one of two paths, ``by_control`` or ``by_gnss``, each a sequence of named
steps. The other modules: ``marks`` (steps 0-1), ``similarity`` (step 2),
``steps`` (steps both paths share: check split, frame, step 3, the
project), ``targets`` (step 4), ``record`` (the georeferencing record in
``block.meta["georef"]``), ``project`` (``GeorefProject``), ``thin``
(``thin_points``), ``crs_results`` (``json_extra``).

Steps (``georeference``):

0. Bad marks are refused. A mark on an image that the model does not hold
   (not registered), or outside its image (COLMAP pixels, origin at the
   upper-left corner of the upper-left pixel: a mark must have 0 ≤ u < width
   and 0 ≤ v < height), is an input error: ``AdapterError`` (exit code 2 in
   the CLI) naming the marks file, the line, the target, the image and the
   fix. Such a line is a typo or a mark meant for another model, and leaving
   it out silently would weaken the control without anyone noticing. With
   ``skip_bad_marks`` (``--skip-bad-marks``) they are left out with a warning
   each, and the report lists them (``marks[].left_out``). A mark that is
   merely far from its triangulated target (step 1) is not bad input but a
   possible gross error: it is flagged and left out, never refused.
1. Every target with at least two marks on registered images is triangulated
   from its marks with COLMAP's poses and camera model
   (``pycolmap.estimate_triangulation``, LO-RANSAC on the reprojection error,
   threshold ``mark_tol_px``). A mark farther than that from the robust point
   is flagged and left out of the block; the flag is reported per mark, never
   silent.
2. The similarity local_from_model is estimated from the control targets
   (not the check targets) with ``pycolmap.estimate_sim3d_robust``
   (threshold ``sim3_max_error_m``), and its residuals are reported per point.
   Plan-only control (no measured heights): the targets are assumed to lie
   level, at Z = 0 of the local frame, for this fit only (pycolmap's estimator
   needs a Z: it returns None when every Z is 0, so a constant offset); the block's tilt
   and height then rest on that assumption.
3. The model is transformed (``Reconstruction.transform`` on a copy: the
   input is never modified) and read into a block in the local ENU frame
   (metres), the targets added as points with their marks as observations.
4. Control and check points: control targets become weighted control (σ per
   point from the file, else ``gcp_sigma_xy`` / ``gcp_sigma_z``; plan targets
   σ_Z = inf); check targets get their known coordinates. With plan-only
   control the datum lacks heights: every projection centre gets a height
   prior (σ_X = σ_Y = inf, σ_Z = ``height_prior_sigma_m``) at its
   georeferenced height, i.e. the height datum comes from the similarity-
   transformed COLMAP model. Plan check points carry that height too, so
   their Z difference is not an accuracy figure (``meta["check_axes"]`` = "xy").
"""

from __future__ import annotations

import cv2  # noqa: F401  (import before pycolmap)
import pycolmap

from orthoap.errors import AdapterError, OptionsError

from ..colmap.arrays import ModelArrays
from ..gcp import GroundControl
from ..gnss import GnssPriors
from ..options import GeorefOptions
from .by_control import georeference_by_control
from .by_gnss import georeference_by_gnss
from .crs_results import json_extra
from .marks import Triangulation, bad_marks, triangulate_marks
from .project import GeorefProject
from .similarity import fit_similarity
from .thin import thin_points

__all__ = [
    "GeorefOptions",
    "GeorefProject",
    "bad_marks",
    "triangulate_marks",
    "fit_similarity",
    "georeference",
    "thin_points",
    "json_extra",
    "Triangulation",
]


def georeference(
    rec: pycolmap.Reconstruction,
    gc: GroundControl | None,
    options: GeorefOptions | None = None,
    source: str = "",
    priors: GnssPriors | None = None,
    arrays: ModelArrays | None = None,
) -> GeorefProject:
    """Georeference ``rec`` with ``gc`` and / or GNSS positions ``priors``; build the block (package docstring).

    ``arrays``: ``rec``'s keypoints and points as arrays, as ``orthoap.adapters.colmap.read_model`` returns them
    with a model read from its folder (they save reading them object by object); None reads them from ``rec``.
    """
    opt = options or GeorefOptions()
    opt.check()
    if gc is None and priors is None:
        raise OptionsError("georeferencing needs ground control (--gcp) or camera positions (--gnss)")
    if gc is not None and gc.n == 0:
        raise AdapterError("holds no ground control", gc.source)
    if priors is not None:
        return georeference_by_gnss(rec, gc, priors, opt, source, arrays)
    return georeference_by_control(rec, gc, opt, source, arrays)
