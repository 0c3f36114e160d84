"""COLMAP models ↔ orthoap blocks, through pycolmap: import, export, undistortion, COLMAP's own adjustment.

One job a module: ``frames`` (axes, pixels ↔ image coordinates, distortion
modes), ``checks`` / ``parse_binary`` / ``parse_text`` / ``validate`` (the model
files checked before pycolmap reads them), ``arrays`` (the keypoints and points
as arrays, from that check's parse), ``read`` (model folder → validated
Reconstruction and its arrays → block), ``convert`` (Reconstruction ↔ ``Block``), ``flight``
(flight axis, image base), ``cameras`` (COLMAP cameras of a block), ``fit``
(a COLMAP model fitted to the AP field), ``write`` (models written
atomically), ``undistort`` (PINHOLE images), ``native`` (COLMAP's own bundle
adjustment, for ``orthoap compare``). The names below are the public API;
import them from here.
"""

from __future__ import annotations

import cv2  # noqa: F401  (import before pycolmap: the other order crashed cv2.imwrite on PNG)

from ..options import DEFAULT_DISTORTION, DISTORTION_MODES
from .arrays import ModelArrays
from .cameras import init_camera, source_cameras
from .convert import block_from_reconstruction, export_point_ids, reconstruction_from_block
from .fit import fit_colmap_camera
from .flight import flight_geometry
from .frames import D, frame_from_pixels, pixels_from_frame
from .read import is_colmap_model, read_colmap, read_model, read_reconstruction
from .undistort import refuse_missing_images, undistort_images, undistortion_maps
from .validate import check_model
from .write import write_reconstruction

__all__ = [
    "DISTORTION_MODES",
    "DEFAULT_DISTORTION",
    "is_colmap_model",
    "check_model",
    "read_reconstruction",
    "read_model",
    "ModelArrays",
    "read_colmap",
    "block_from_reconstruction",
    "flight_geometry",
    "frame_from_pixels",
    "pixels_from_frame",
    "reconstruction_from_block",
    "export_point_ids",
    "fit_colmap_camera",
    "init_camera",
    "source_cameras",
    "write_reconstruction",
    "undistortion_maps",
    "undistort_images",
    "refuse_missing_images",
    "D",
]
