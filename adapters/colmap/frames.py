"""COLMAP ↔ orthoap camera frames and image coordinates: the axis flip D, the distortion modes, pixels ↔ frame.

Frames. COLMAP's camera frame has x right, y down, z forward; orthoap's has x
right, y up, z back out of the lens, so p_orthoap = D p_colmap with
D = diag(1, -1, -1). The image-to-object rotation is R = R_world_from_cam · D
and C is the projection centre. Pixels (u right, v down) map to image
coordinates relative to the principal point (cx, cy) as

    x = u - cx,   y = -(v - cy)                    (spec §1; units "px")

with the principal distance c = fx. Two ways to treat the imported camera's
own distortion (``distortion=``):

``"remove"`` (default)
    Every observation is undistorted with pycolmap's camera model first
    (``Camera.cam_from_img``, polished by Newton steps to machine precision),
    giving ideal coordinates x = fx · x_n, y = -fx · y_n of the normalised
    ray (x_n, y_n) = (X/Z, Y/Z). The APs then model what COLMAP's model left.
    fx ≠ fy (PINHOLE, OPENCV ...) needs no special care: the normalised ray
    absorbs it.
``"replace"``
    The raw pixels are used (x = u - cx, y = -(v - cy) · fx / fy, so that both
    axes are in units of fx) and the APs replace COLMAP's distortion model.

The default is the one with the better check-point RMS on the test data
(see the report of ``orthoap compare``): removing COLMAP's radial model keeps
"""

from __future__ import annotations

import cv2  # noqa: F401  (import before pycolmap: the other order crashed cv2.imwrite on PNG)
import numpy as np
import pycolmap

from orthoap.errors import OptionsError

from ..options import DISTORTION_MODES

D = np.diag([1.0, -1.0, -1.0])  # p_orthoap = D p_colmap
POLISHED_PX = 1e-10  # reprojection error (px) below which an undistorted ray needs no Newton step


def _intrinsics(cam: pycolmap.Camera) -> tuple[float, float, float, float]:
    p = np.asarray(cam.params, float)
    fi = list(cam.focal_length_idxs())
    fx = float(p[fi[0]])
    fy = float(p[fi[1]]) if len(fi) > 1 else fx
    cx, cy = (float(p[i]) for i in cam.principal_point_idxs())
    return fx, fy, cx, cy


def _undistort_precise(cam: pycolmap.Camera, uv: np.ndarray, steps: int = 2) -> np.ndarray:
    """Normalised rays (x_n, y_n) of pixels: pycolmap's undistortion, then Newton steps on img_from_cam."""
    uv = np.asarray(uv, float).reshape(-1, 2)
    if uv.size == 0:
        return np.zeros((0, 2))
    n = np.asarray(cam.cam_from_img(uv), float)
    if not np.asarray(cam.extra_params_idxs()).size:
        return n
    h = 1e-7
    rays = np.ones((len(uv), 3))  # one buffer of rays (x, y, 1) for every projection below

    def img(x, y):
        rays[:, 0], rays[:, 1] = x, y
        return np.asarray(cam.img_from_cam(rays, check_cheirality=False))

    for _ in range(steps):
        nx, ny = n[:, 0], n[:, 1]
        f0 = img(nx, ny)
        r = f0 - uv
        if np.max(np.abs(r)) <= POLISHED_PX:  # already at machine precision: no Jacobian to form
            break
        jx = (img(nx + h, ny + 0.0) - f0) / h
        jy = (img(nx + 0.0, ny + h) - f0) / h
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        dn0 = (jy[:, 1] * r[:, 0] - jy[:, 0] * r[:, 1]) / det
        dn1 = (-jx[:, 1] * r[:, 0] + jx[:, 0] * r[:, 1]) / det
        n = n - np.column_stack([dn0, dn1])
    return n


def frame_from_pixels(cam: pycolmap.Camera, uv: np.ndarray, distortion: str) -> np.ndarray:
    """orthoap image coordinates (relative to the PP, y up, px) of COLMAP pixels (N, 2)."""
    fx, fy, cx, cy = _intrinsics(cam)
    uv = np.asarray(uv, float).reshape(-1, 2)
    if distortion == "remove":
        n = _undistort_precise(cam, uv)
        return np.column_stack([fx * n[:, 0], -fx * n[:, 1]])
    if distortion == "replace":
        return np.column_stack([uv[:, 0] - cx, -(uv[:, 1] - cy) * (fx / fy)])
    raise OptionsError(f"distortion must be one of {DISTORTION_MODES}, got {distortion!r}")


def pixels_from_frame(cam: pycolmap.Camera, xy: np.ndarray, distortion: str) -> np.ndarray:
    """Inverse of ``frame_from_pixels``."""
    fx, fy, cx, cy = _intrinsics(cam)
    xy = np.asarray(xy, float).reshape(-1, 2)
    if distortion == "remove":
        if xy.size == 0:
            return np.zeros((0, 2))
        rays = np.column_stack([xy[:, 0] / fx, -xy[:, 1] / fx, np.ones(len(xy))])
        return np.asarray(cam.img_from_cam(rays, check_cheirality=False), float)
    if distortion == "replace":
        return np.column_stack([xy[:, 0] + cx, cy - xy[:, 1] * (fy / fx)])
    raise OptionsError(f"distortion must be one of {DISTORTION_MODES}, got {distortion!r}")


def _pose_arrays(images) -> tuple[np.ndarray, np.ndarray]:
    """(R image-to-object (n, 3, 3), C (n, 3)) from COLMAP images."""
    rcw = np.array([im.cam_from_world().rotation.matrix() for im in images])
    t = np.array([im.cam_from_world().translation for im in images])
    C = -np.einsum("nji,nj->ni", rcw, t)
    R = np.transpose(rcw, (0, 2, 1)) @ D
    return R, C


def _cam_from_world(R: np.ndarray, C: np.ndarray) -> pycolmap.Rigid3d:
    rcw = D @ R.T
    return pycolmap.Rigid3d(pycolmap.Rotation3d(rcw), -rcw @ C)
