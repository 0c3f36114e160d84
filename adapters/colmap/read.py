"""Reading a COLMAP model folder: is it one, the validated pycolmap Reconstruction, the block (typed errors)."""

from __future__ import annotations

from pathlib import Path

import cv2  # noqa: F401  (import before pycolmap: the other order crashed cv2.imwrite on PNG)
import pycolmap

from orthoap.errors import AdapterError
from orthoap.model.block import Block

from ..options import DEFAULT_DISTORTION
from .arrays import ModelArrays, arrays_from_parsed
from .checks import _FILES
from .convert import block_from_reconstruction
from .validate import checked_model


def is_colmap_model(folder) -> bool:
    """True when ``folder`` holds cameras, images and points3D (.bin or .txt)."""
    p = Path(folder)
    return p.is_dir() and all(((p / f"{n}.bin").is_file() or (p / f"{n}.txt").is_file()) for n in _FILES)


def read_reconstruction(folder) -> pycolmap.Reconstruction:
    """Read a COLMAP model folder (binary preferred, else text) with a typed error.

    The files are checked in Python first (``check_model``): pycolmap would
    hang on some truncated binaries, read others as zeros, and name only its
    own source line. Every ``AdapterError`` names the file and the line, or
    the object id / byte offset.
    """
    return read_model(folder)[0]


def read_model(folder) -> tuple[pycolmap.Reconstruction, ModelArrays]:
    """``read_reconstruction`` and the model's keypoints and points as arrays, from the files' check."""
    p = Path(folder)
    if not p.is_dir():
        raise AdapterError("is not a folder; give the COLMAP model folder (with cameras.bin, images.bin, ...)", str(p))
    missing = [n for n in _FILES if not ((p / f"{n}.bin").is_file() or (p / f"{n}.txt").is_file())]
    if missing:
        raise AdapterError(
            f"is not a COLMAP model: {', '.join(missing)} (.bin or .txt) missing; point to the sparse/N folder",
            str(p),
        )
    _, parsed = checked_model(p)
    try:
        rec = pycolmap.Reconstruction(str(p))
    except Exception as exc:  # pycolmap raises plain RuntimeError / ValueError
        raise AdapterError(f"pycolmap cannot read this model ({exc})", str(p)) from exc
    if rec.num_reg_images() == 0:
        raise AdapterError("the model has no registered image", str(p))
    return rec, arrays_from_parsed(parsed)


def read_colmap(
    folder, distortion: str = DEFAULT_DISTORTION, sigma_px: float = 0.5, base: float | None = None
) -> Block:
    """``block_from_reconstruction(read_reconstruction(folder), ...)``."""
    rec, arrays = read_model(folder)
    return block_from_reconstruction(rec, distortion, sigma_px, base, str(folder), arrays)
