"""Value checks shared by the binary and text model parsers, and what they collect (``_Parsed``).

pycolmap trusts the files it reads: a truncated images.bin makes it loop for
ever (the name reader never sees its NUL), a truncated cameras.bin is read as
zeros, and its messages name a C++ source line, not the input. So every model
is checked here first, in Python, for structure (exact record sizes, counts
bounded by the file size), values (finite, unit quaternions, positive sizes
and focal lengths) and references (rig → camera, frame → rig, image → camera
and frame, track ↔ image observation). Each error names the file and the
line (text) or the object id / byte offset (binary).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import cache

import cv2  # noqa: F401  (import before pycolmap: the other order crashed cv2.imwrite on PNG)
import numpy as np
import pycolmap

from orthoap.errors import AdapterError

_FILES = ("cameras", "images", "points3D")  # a model's three files, .bin or .txt
_INVALID_P3D = (1 << 64) - 1
_INVALID_ID = (1 << 32) - 1  # camera, image, rig, frame, sensor ids and point2D indices
_SENSOR_TYPES = {"CAMERA": 0, "IMU": 1}
_SENSOR_NAMES = {v: k for k, v in _SENSOR_TYPES.items()}
_QUAT_TOL = 1e-3
_BLANKS = re.compile(r"[ \t\r\v\f]+")  # what C++ stream extraction (C locale) skips
_NUM_CHARS = re.compile(r"[0-9eE+\-. \t\r\v\f]*")


@cache
def _camera_models() -> dict:
    """name → (model id, number of parameters, focal-length indices); from pycolmap itself."""
    out = {}
    for name, mid in pycolmap.CameraModelId.__members__.items():
        if int(mid) < 0:
            continue
        cam = pycolmap.Camera.create_from_model_name(1, name, 1.0, 1, 1)
        out[name] = (int(mid), len(cam.params), list(cam.focal_length_idxs()))
    return out


@dataclass
class _Parsed:
    """What the checks need from one model, whatever its format."""

    files: dict  # kind -> file name shown in messages
    cameras: dict = field(default_factory=dict)  # id -> (line, model)
    rigs: dict | None = None  # id -> (line, {(type, id)})
    frames: dict | None = None  # id -> (line, rig_id, [(type, sensor_id, data_id)])
    images: dict = field(default_factory=dict)  # id -> (line, camera_id, name, point3D ids (n,) uint64)
    xy: dict = field(default_factory=dict)  # image id -> (x (n,), y (n,)) keypoint pixels
    p_ids: np.ndarray = None  # (n,) uint64 point3D ids in file order
    p_lines: list | None = None  # text: line of each point
    p_len: np.ndarray = None  # (n,) track lengths
    p_track: np.ndarray = None  # (sum of lengths, 2) int64 (image_id, point2D_idx), point by point
    p_xyz: np.ndarray = None  # (n, 3) float coordinates in file order
    p_rgb: np.ndarray = None  # (n, 3) uint8 colours in file order


def _err(msg: str, path: str, line: int | None = None) -> AdapterError:
    return AdapterError(msg, path, line)


def _clearly_fine(v: tuple) -> bool:
    """A finite pose whose quaternion norm is well inside the tolerance (the common case, without numpy)."""
    if not all(math.isfinite(x) for x in v):
        return False
    s = max(abs(x) for x in v[:4])
    return s > 0 and abs(s * math.sqrt(sum((x / s) ** 2 for x in v[:4])) - 1.0) < 0.5 * _QUAT_TOL


def _check_pose(q, t, path: str, line: int | None, what: str) -> None:
    if _clearly_fine((*q, *t)):  # any rounding difference to the numpy test below is far from the tolerance
        return
    v = np.asarray(list(q) + list(t), float)
    if not np.all(np.isfinite(v)):
        raise _err(f"{what}: NaN or inf in the pose", path, line)
    s = float(np.max(np.abs(v[:4])))
    norm = s * float(np.sqrt(np.sum((v[:4] / s) ** 2))) if s > 0 else 0.0  # scaled: no overflow
    if abs(norm - 1.0) > _QUAT_TOL:
        raise _err(f"{what}: the rotation quaternion has norm {norm:.6g}, not 1", path, line)


def _check_camera(cid: int, model, width: int, height: int, params, path: str, line: int | None) -> None:
    models = _camera_models()
    what = f"camera {cid}"
    if model not in models:
        raise _err(f"{what}: unknown camera model {model!r}; known: {', '.join(models)}", path, line)
    _, n_par, focal = models[model]
    if len(params) != n_par:
        raise _err(f"{what}: model {model} has {n_par} parameters, got {len(params)}", path, line)
    if not (1 <= width < 2**31 and 1 <= height < 2**31):
        raise _err(f"{what}: width and height must be positive pixel counts, got {width} × {height}", path, line)
    p = np.asarray(params, float)
    if not np.all(np.isfinite(p)):
        raise _err(f"{what}: NaN or inf in the parameters", path, line)
    if not focal:
        raise _err(f"{what}: model {model} has no focal length; orthoap needs a perspective camera", path, line)
    if not np.all(p[focal] > 0):
        raise _err(f"{what}: the focal length must be positive, got {p[focal].tolist()}", path, line)


def _check_image(m: _Parsed, iid, cid, name, pose, x, y, path, line) -> None:
    what = f"image {iid}"
    if iid in m.images:
        raise _err(f"{what} is listed twice", path, line)
    if cid not in m.cameras:
        raise _err(f"{what}: camera {cid} is not in {m.files['cameras']}", path, line)
    if not name:
        raise _err(f"{what} has no name", path, line)
    _check_pose(pose[:4], pose[4:], path, line, what)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        k = int(np.flatnonzero(~(np.isfinite(x) & np.isfinite(y)))[0])
        raise _err(f"{what}: NaN or inf in point2D {k}", path, line)
