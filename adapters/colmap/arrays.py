"""A model's keypoints and 3D points as flat arrays (``ModelArrays``): what a block needs of a Reconstruction.

pycolmap hands out one Python object per keypoint and per point, about a
microsecond each: on a block of 800 images (160 000 keypoints, 46 000 points)
reading them one by one cost more than half a second. The model checks
(``validate.check_model``) parse the same files into arrays anyway, so a model
read from a folder comes with its arrays (``read.read_model``), and a
georeferenced copy gets them by applying the similarity to the points
(``ModelArrays.transformed``). An in-memory Reconstruction without files falls
back to the objects (``arrays_from_reconstruction``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2  # noqa: F401  (import before pycolmap: the other order crashed cv2.imwrite on PNG)
import numpy as np
import pycolmap

from orthoap.errors import AdapterError

from .checks import _Parsed

__all__ = ["ModelArrays", "arrays_from_parsed", "arrays_from_reconstruction", "sim_times_points", "id_positions"]


def id_positions(ids: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Position of each ``query`` id in the ascending, unique ``ids``; -1 where it is not there.

    COLMAP's ids are nearly dense: a table over their range answers in one gather (a binary search
    per query cost 17 ms for the 160 000 observations of 800 images); sparse ids are searched.
    """
    ids, query = np.asarray(ids), np.asarray(query)
    out = np.full(len(query), -1, np.int64)
    if not len(ids) or not len(query):
        return out
    lo, hi = int(ids[0]), int(ids[-1])
    if hi - lo <= 4 * len(ids) + 1024:
        table = np.full(hi - lo + 1, -1, np.int64)
        table[(ids - lo).astype(np.int64)] = np.arange(len(ids))
        inside = (query >= lo) & (query <= hi)
        out[inside] = table[(query[inside] - lo).astype(np.int64)]
        return out
    pos = np.minimum(np.searchsorted(ids, query), len(ids) - 1)
    found = ids[pos] == query
    out[found] = pos[found]
    return out


@dataclass(frozen=True)
class ModelArrays:
    """Keypoints of images and the 3D points of one model, as arrays.

    image_ids : (n,) int64 image ids, ascending
    kp_start : (n + 1,) int64 offsets: image j's keypoints are rows kp_start[j]:kp_start[j + 1]
    kp_xy : (K, 2) float keypoint pixels (COLMAP's), image by image in keypoint order
    kp_point : (K,) uint64 point3D id of each keypoint (``pycolmap.INVALID_POINT3D_ID``: none)
    point_ids : (m,) int64 point3D ids, ascending
    xyz : (m, 3) float point coordinates
    rgb : (m, 3) uint8 point colours
    """

    image_ids: np.ndarray
    kp_start: np.ndarray
    kp_xy: np.ndarray
    kp_point: np.ndarray
    point_ids: np.ndarray
    xyz: np.ndarray
    rgb: np.ndarray

    def keypoint_rows(self, image_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows into kp_*, their start offsets (len(image_ids) + 1,)) of the images ``image_ids``, in that order."""
        ids = np.asarray(image_ids, np.int64)
        pos = np.searchsorted(self.image_ids, ids)
        found = pos < len(self.image_ids)
        found[found] = self.image_ids[pos[found]] == ids[found]
        if not found.all():
            raise AdapterError(f"image {int(ids[~found][0])} of the reconstruction is not in the model's files")
        lo, hi = self.kp_start[pos], self.kp_start[pos + 1]
        counts = hi - lo
        start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        rows = np.repeat(lo - start[:-1], counts) + np.arange(int(start[-1]), dtype=np.int64)
        return rows, start

    def transformed(self, sim: pycolmap.Sim3d) -> ModelArrays:
        """The arrays of the model after ``Reconstruction.transform(sim)``: the points moved, the keypoints kept."""
        return replace(self, xyz=sim_times_points(sim, self.xyz))


def sim_times_points(sim: pycolmap.Sim3d, X: np.ndarray) -> np.ndarray:
    """``sim * x`` for every row of X (n, 3), in the operation order of COLMAP's Sim3d and Eigen's quaternion.

    COLMAP computes s (q x) + t, and Eigen rotates by q as x + w uv + v × uv with uv = 2 (v × x), v the
    quaternion's vector part; the same sequence here gives the coordinates ``Reconstruction.transform``
    gives (``sim.matrix() @ x`` would differ in the last bits).
    """
    X = np.asarray(X, float).reshape(-1, 3)
    q = np.asarray(sim.rotation.quat, float)  # x, y, z, w
    v, w = q[:3], q[3]
    uv = np.cross(v, X)
    uv = uv + uv
    return sim.scale * (X + w * uv + np.cross(v, uv)) + np.asarray(sim.translation, float)


def arrays_from_parsed(m: _Parsed) -> ModelArrays:
    """The arrays of a model parsed by the checks (``parse_binary`` / ``parse_text``), images and points by id."""
    img_ids = np.array(sorted(m.images), np.int64)
    counts = np.array([len(m.xy[i][0]) for i in img_ids.tolist()], np.int64)
    start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    xs = [m.xy[i][0] for i in img_ids.tolist()]
    ys = [m.xy[i][1] for i in img_ids.tolist()]
    kp_xy = np.column_stack([np.concatenate(xs), np.concatenate(ys)]).astype(float) if xs else np.zeros((0, 2))
    ids = [m.images[i][3] for i in img_ids.tolist()]
    kp_point = np.concatenate(ids).astype(np.uint64, copy=False) if ids else np.zeros(0, np.uint64)
    order = np.argsort(m.p_ids, kind="stable")
    return ModelArrays(
        image_ids=img_ids,
        kp_start=start,
        kp_xy=kp_xy,
        kp_point=kp_point,
        point_ids=m.p_ids[order].astype(np.int64),
        xyz=np.asarray(m.p_xyz, float).reshape(-1, 3)[order],
        rgb=np.asarray(m.p_rgb, np.uint8).reshape(-1, 3)[order],
    )


def arrays_from_reconstruction(rec: pycolmap.Reconstruction) -> ModelArrays:
    """The arrays of the registered images and all points of ``rec``, read object by object (no files needed)."""
    img_ids = np.array(sorted(rec.reg_image_ids()), np.int64)
    xy, p3 = [], []
    for i in img_ids.tolist():
        pts = rec.images[i].points2D
        xy.append(np.array([p.xy for p in pts], float).reshape(-1, 2))
        p3.append(np.array([p.point3D_id for p in pts], np.uint64))
    counts = np.array([len(a) for a in xy], np.int64)
    items = [(pid, p.xyz, p.color) for pid, p in rec.points3D.items()]
    pids = np.array([t[0] for t in items], np.int64)
    order = np.argsort(pids, kind="stable")
    return ModelArrays(
        image_ids=img_ids,
        kp_start=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        kp_xy=np.concatenate(xy) if xy else np.zeros((0, 2)),
        kp_point=np.concatenate(p3) if p3 else np.zeros(0, np.uint64),
        point_ids=pids[order],
        xyz=np.array([t[1] for t in items], float).reshape(-1, 3)[order],
        rgb=np.array([t[2] for t in items], np.uint8).reshape(-1, 3)[order],
    )
