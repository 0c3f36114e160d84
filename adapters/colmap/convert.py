"""pycolmap Reconstruction ↔ orthoap ``Block`` (image units px, model units), COLMAP ids kept for the way back.


The block keeps what export needs in ``block.meta["colmap"]``: source
camera models and parameters, COLMAP image and point ids, each observation's
point2D index and every image's full keypoint list (untriangulated ones too),
"""

from __future__ import annotations

import logging

import cv2  # noqa: F401  (import before pycolmap: the other order crashed cv2.imwrite on PNG)
import numpy as np
import pycolmap

from orthoap.errors import AdapterError, OptionsError
from orthoap.model.ap import ap_set
from orthoap.model.block import Block
from orthoap.model.camera import Camera

from ..options import DEFAULT_DISTORTION, DISTORTION_MODES
from .arrays import ModelArrays, arrays_from_reconstruction, id_positions
from .cameras import _corrected_pixels, _pinhole_for, source_cameras
from .flight import flight_geometry
from .frames import (
    _cam_from_world,
    _intrinsics,
    _pose_arrays,
    frame_from_pixels,
    pixels_from_frame,
)

log = logging.getLogger("orthoap")

# Observations per piece of the undistortion. Whole-block temporaries (2.5 million rays at 12 800 images)
# were fresh pages each, and their faults cost 1.7 s of system time; pieces of this size re-use memory.
_CHUNK = 1 << 18


def block_from_reconstruction(
    rec: pycolmap.Reconstruction,
    distortion: str = DEFAULT_DISTORTION,
    sigma_px: float = 0.5,
    base: float | None = None,
    source: str = "",
    arrays: ModelArrays | None = None,
) -> Block:
    """A block (image units px, model units) holding every registered image, point and observation.

    ``sigma_px``: a-priori σ of the tie-point coordinates. ``base``: image base b
    in px (default: from the block geometry, ``flight_geometry``). ``arrays``: the
    keypoints and points of ``rec`` as arrays (``read.read_model``, ``ModelArrays.transformed``),
    which saves reading them object by object from pycolmap.
    """
    if distortion not in DISTORTION_MODES:
        raise OptionsError(f"distortion must be one of {DISTORTION_MODES}, got {distortion!r}")
    if not sigma_px > 0:
        raise OptionsError(f"the tie-point σ must be positive, got {sigma_px}")
    img_ids = np.array(sorted(rec.reg_image_ids()), np.int64)
    images = [rec.images[i] for i in img_ids.tolist()]
    cam_ids = sorted({im.camera_id for im in images})
    cam_index = {c: k for k, c in enumerate(cam_ids)}
    arrays = arrays_from_reconstruction(rec) if arrays is None else arrays
    rows, kp_start = arrays.keypoint_rows(img_ids)
    _check_arrays_match(rec, images, arrays, kp_start, source)
    pids, X, rgb = arrays.point_ids, arrays.xyz.copy(), arrays.rgb
    uv_all, p3_all = arrays.kp_xy[rows], arrays.kp_point[rows]
    keypoints = np.split(uv_all, kp_start[1:-1]) if len(images) else []
    has = np.flatnonzero(p3_all != np.uint64(pycolmap.INVALID_POINT3D_ID))
    oi = np.repeat(np.arange(len(images), dtype=np.int64), np.diff(kp_start))[has]
    o2 = has - kp_start[oi]  # point2D index of each observation in its image
    op3 = p3_all[has].astype(np.int64)
    image_cam = np.array([cam_index[im.camera_id] for im in images], np.int64)
    xy = _observed_frame_xy(rec, images, cam_ids, image_cam, oi, o2, uv_all[has], distortion, source)
    opi = id_positions(pids, op3)
    if np.any(opi < 0):
        raise AdapterError("an image observes a 3D point the model does not hold (corrupt model)", source or None)
    R, C = _pose_arrays(images)
    cameras = []
    for cid in cam_ids:
        cam = rec.cameras[cid]
        fx, fy, _, _ = _intrinsics(cam)
        s = 1.0 if distortion == "remove" else fx / fy
        cameras.append(
            Camera(
                f"camera{cid}", fx, 0.0, 0.0, float(cam.width), float(cam.height) * s, ap_set("none", 1.0), units="px"
            )
        )
    meta_cams = [
        {
            "camera_id": int(c),
            "model": rec.cameras[c].model.name,
            "width": int(rec.cameras[c].width),
            "height": int(rec.cameras[c].height),
            "params": [float(v) for v in rec.cameras[c].params],
        }
        for c in cam_ids
    ]
    block = Block(
        cameras=cameras,
        image_ids=np.array([im.name for im in images], dtype=object),
        image_camera=image_cam,
        R=R,
        C=C,
        point_ids=np.array(["p" + s for s in map(str, pids.tolist())], dtype=object),
        X=X,
        obs_image=oi,
        obs_point=opi.astype(np.int64),
        obs_xy=xy,
        obs_sigma=np.full((len(oi), 2), float(sigma_px)),
        image_units="px",
        ground_units="model",
        meta={
            "source": source,
            "colmap": {
                "distortion": distortion,
                "cameras": meta_cams,
                "image_id": img_ids,
                "point3D_id": pids,
                "point2D_idx": o2,
                "keypoints": keypoints,
                "point_rgb": rgb,
                # kept aligned with the block's points / observations by Block.select
                "per_point": ["point3D_id", "point_rgb"],
                "per_obs": ["point2D_idx"],
            },
        },
    )
    geo = flight_geometry(block)
    b = float(base) if base is not None else geo["base_px"]
    if not (np.isfinite(b) and b > 0):
        raise OptionsError(f"image base b must be positive, got {b}")
    cams = [cam.with_ap(ap_set("none", b)) for cam in block.cameras]
    meta = dict(block.meta, flight_axis=geo["axis"], flight=geo, image_base_px=b)
    return block.replace(cameras=cams, meta=meta)


def _check_arrays_match(rec, images: list, arrays: ModelArrays, kp_start: np.ndarray, source: str) -> None:
    """The arrays describe ``rec``: as many points, and as many keypoints in every registered image."""
    counts = np.array([im.num_points2D() for im in images], np.int64)
    if len(arrays.point_ids) != rec.num_points3D() or not np.array_equal(counts, np.diff(kp_start)):
        raise AdapterError(
            "the model's files and the reconstruction pycolmap read differ (corrupt model)", source or None
        )


def _observed_frame_xy(rec, images, cam_ids, image_cam, oi, o2, uv, distortion: str, source: str) -> np.ndarray:
    """orthoap image coordinates (k, 2) of the observations' pixels ``uv``, camera by camera (``frame_from_pixels``).

    Raises ``AdapterError`` naming the first observation (image order) that a camera cannot map.
    """
    xy = np.empty((len(uv), 2))
    obs_cam = image_cam[oi]
    for k, cid in enumerate(cam_ids):
        sel = np.flatnonzero(obs_cam == k)
        for c0 in range(0, len(sel), _CHUNK):  # pieces: the undistortion's temporaries re-use their memory
            part = sel[c0 : c0 + _CHUNK]
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # checked just below
                xy[part] = frame_from_pixels(rec.cameras[cid], uv[part], distortion)
    bad = np.flatnonzero(~np.isfinite(xy).all(axis=1))
    if bad.size:
        r = int(bad[0])
        im = images[oi[r]]
        cam = rec.cameras[im.camera_id]
        pu, pv = uv[r]
        raise AdapterError(
            f"image {im.image_id} ({im.name}): point2D {int(o2[r])} at ({pu:.6g}, {pv:.6g}) px cannot be "
            f"mapped through camera {im.camera_id} ({cam.model.name}, parameters "
            f"{', '.join(f'{v:.6g}' for v in cam.params)}); the camera model is corrupt or unusable",
            source or None,
        )
    return xy


def export_point_ids(block: Block) -> np.ndarray:
    """COLMAP point3D id of every block point in ``reconstruction_from_block``: the imported id, or new ones."""
    pid = np.asarray(block.meta["colmap"]["point3D_id"], np.int64).copy()
    extra = np.flatnonzero(pid < 0)
    pid[extra] = (pid.max(initial=0) + 1) + np.arange(extra.size)
    return pid


def reconstruction_from_block(block: Block, cameras: str | list = "original", points=True) -> pycolmap.Reconstruction:
    """A pycolmap Reconstruction of the block's current poses, points and observations.

    ``cameras``:
    - ``"original"``: the imported COLMAP cameras; observations mapped back to
      raw pixels through the import mapping (the block's APs are not applied).
      COLMAP → block → COLMAP with this is the identity.
    - ``"pinhole"``: PINHOLE cameras (f = c, PP = cx + x0, cy - y0); every
      keypoint corrected for COLMAP's distortion (remove mode) and the APs.
    - a list of pycolmap cameras (one per block camera): written as given, with
      the raw keypoints (e.g. a fitted OPENCV model).
    Observations that are not COLMAP keypoints (ground control marks) are
    appended to their image's keypoints; their points get new ids. Every
    point stores its mean reprojection error (px) with the written camera.
    """
    meta = block.meta.get("colmap")
    if meta is None:
        raise OptionsError("the block carries no COLMAP bookkeeping (meta['colmap']); import it with read_colmap")
    distortion = meta["distortion"]
    src = source_cameras(block)
    if isinstance(cameras, str):
        if cameras not in ("original", "pinhole"):
            raise OptionsError(f"cameras must be 'original', 'pinhole' or a list of cameras, got {cameras!r}")
        mode = cameras
        out_cams = (
            src if mode == "original" else [_pinhole_for(c, s, distortion)[0] for c, s in zip(block.cameras, src)]
        )
    else:
        mode = "given"
        out_cams = list(cameras)
        if len(out_cams) != len(block.cameras):
            raise OptionsError(f"{len(out_cams)} cameras given for {len(block.cameras)} block cameras")
    if mode == "original" and any(np.any(c.ap_values != 0) for c in block.cameras):
        log.warning("cameras='original' ignores the block's AP values; use 'pinhole' or a fitted model")
    rec = pycolmap.Reconstruction()
    for cam in out_cams:
        rec.add_camera_with_trivial_rig(cam)
    img_ids = np.asarray(meta["image_id"], np.int64)
    pid = np.asarray(meta["point3D_id"], np.int64)
    p2d = np.asarray(meta["point2D_idx"], np.int64)
    n_pt, n_obs = block.n_points, block.n_obs
    if len(img_ids) != block.n_images or len(p2d) != n_obs or len(pid) != n_pt:
        raise OptionsError("meta['colmap'] does not match the block's images, points or observations")
    # Observations that are not keypoints of the source: append them to their image.
    new_pid = export_point_ids(block)
    obs_idx = p2d.copy()
    order = np.argsort(block.obs_image, kind="stable")
    split = np.searchsorted(block.obs_image[order], np.arange(block.n_images + 1))
    for j in range(block.n_images):
        k = int(block.image_camera[j])
        s_cam = src[k]
        kp_raw = np.asarray(meta["keypoints"][j], float).reshape(-1, 2)
        rows = order[split[j] : split[j + 1]]
        known = rows[p2d[rows] >= 0]
        added = rows[p2d[rows] < 0]
        if mode == "original":
            kp = kp_raw.copy()
            if known.size:
                kp[p2d[known]] = pixels_from_frame(s_cam, block.obs_xy[known], distortion)
            raw_added = pixels_from_frame(s_cam, block.obs_xy[added], distortion)
            kp = np.vstack([kp, raw_added])
        else:
            raw_added = pixels_from_frame(s_cam, block.obs_xy[added], distortion)
            kp = np.vstack([kp_raw, raw_added])
            if mode == "pinhole":
                kp = _corrected_pixels(block, k, kp, s_cam, distortion)
        obs_idx[added] = len(kp_raw) + np.arange(added.size)
        im = pycolmap.Image(
            name=str(block.image_ids[j]), keypoints=kp, camera_id=int(s_cam.camera_id), image_id=int(img_ids[j])
        )
        rec.add_image_with_trivial_frame(im, _cam_from_world(block.R[j], block.C[j]))
    if points:
        rgb = np.asarray(meta.get("point_rgb", np.zeros((0, 3))), np.uint8)
        rgb = np.vstack([rgb, np.full((n_pt - len(rgb), 3), 255, np.uint8)]) if len(rgb) < n_pt else rgb
        porder = np.argsort(block.obs_point, kind="stable")
        psplit = np.searchsorted(block.obs_point[porder], np.arange(n_pt + 1))
        TE = pycolmap.TrackElement
        for i in range(n_pt):
            rows = porder[psplit[i] : psplit[i + 1]]
            if rows.size == 0:
                continue
            track = pycolmap.Track([TE(int(img_ids[block.obs_image[r]]), int(obs_idx[r])) for r in rows])
            rec.add_point3D_with_id(int(new_pid[i]), pycolmap.Point3D(xyz=block.X[i], track=track, color=rgb[i]))
        rec.update_point_3d_errors()  # stored per point; COLMAP's tools report these
    return rec
