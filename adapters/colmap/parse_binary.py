"""Parser of a binary COLMAP model (cameras, rigs, frames, images, points3D .bin), every read bounds-checked."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from .checks import _INVALID_ID, _SENSOR_NAMES, _camera_models, _check_camera, _check_image, _check_pose, _err, _Parsed


class _Bin:
    """A cursor over a binary model file; every read is bounds-checked."""

    def __init__(self, path: Path):
        self.path = str(path)
        try:
            self.data = path.read_bytes()
        except OSError as exc:
            raise _err(f"cannot be read ({exc.strerror})", self.path) from exc
        self.off = 0
        self.ctx = "the header"

    def need(self, n: int) -> None:
        if n < 0 or self.off + n > len(self.data):
            raise _err(
                f"ends inside {self.ctx} (byte {self.off} of {len(self.data)}); the file is truncated or corrupt",
                self.path,
            )

    def unpack(self, fmt: str):
        fmt = "<" + fmt
        size = struct.calcsize(fmt)  # struct's own cache of compiled formats: no Struct built per record
        self.need(size)
        out = struct.unpack_from(fmt, self.data, self.off)
        self.off += size
        return out

    def count(self, what: str, min_size: int) -> int:
        (n,) = self.unpack("Q")
        left = len(self.data) - self.off
        if n * min_size > left:
            raise _err(
                f"claims {n} {what} at byte {self.off - 8}, but only {left} bytes follow; the file is truncated or "
                "corrupt",
                self.path,
            )
        return n

    def cstring(self) -> bytes:
        end = self.data.find(b"\0", self.off)
        if end < 0:
            self.off = len(self.data)
            self.need(1)
        out = self.data[self.off : end]
        self.off = end + 1
        return out

    def done(self) -> None:
        if self.off != len(self.data):
            raise _err(
                f"{len(self.data) - self.off} bytes follow the last record (byte {self.off}); the file is corrupt",
                self.path,
            )


def _valid_id(v: int, what: str, path: str) -> None:
    if v == _INVALID_ID:
        raise _err(f"{what} {v}: the id is COLMAP's 'invalid' marker; the file is corrupt", path)


def _sensor_type(t: int, path: str, what: str, line=None) -> int:
    if t not in _SENSOR_NAMES:
        raise _err(f"{what}: unknown sensor type {t}", path, line)
    return t


def _parse_binary(folder: Path, with_rigs: bool) -> _Parsed:
    names = {k: f"{k}.bin" for k in ("cameras", "images", "points3D", "rigs", "frames")}
    m = _Parsed(files=names)
    by_id = {v: k for k, (v, _, _) in _camera_models().items()}
    f = _Bin(folder / "cameras.bin")
    for k in range(f.count("cameras", 24)):
        f.ctx = f"camera record {k + 1}"
        cid, mid, w, h = f.unpack("IiQQ")
        _valid_id(cid, "camera", f.path)
        if mid not in by_id:
            raise _err(f"camera {cid}: unknown camera model id {mid} (byte {f.off - 20})", f.path)
        n_par = _camera_models()[by_id[mid]][1]
        params = f.unpack(f"{n_par}d")
        if cid in m.cameras:
            raise _err(f"camera {cid} is listed twice", f.path)
        _check_camera(cid, by_id[mid], w, h, params, f.path, None)
        m.cameras[cid] = (None, by_id[mid])
    f.done()
    if with_rigs:
        m.rigs, m.frames = {}, {}
        f = _Bin(folder / "rigs.bin")
        for k in range(f.count("rigs", 8)):
            f.ctx = f"rig record {k + 1}"
            rid, n_sens = f.unpack("II")
            _valid_id(rid, "rig", f.path)
            if rid in m.rigs:
                raise _err(f"rig {rid} is listed twice", f.path)
            sensors = []
            for j in range(n_sens):
                t, sid = f.unpack("iI")
                _valid_id(sid, f"rig {rid}: sensor", f.path)
                sensors.append((_sensor_type(t, f.path, f"rig {rid}"), sid))
                if j > 0:
                    (has_pose,) = f.unpack("B")
                    if has_pose not in (0, 1):
                        raise _err(f"rig {rid}: sensor pose flag must be 0 or 1, got {has_pose}", f.path)
                    if has_pose:
                        v = f.unpack("7d")
                        _check_pose(v[:4], v[4:], f.path, None, f"rig {rid}, sensor {sid}")
            m.rigs[rid] = (None, sensors)
        f.done()
        f = _Bin(folder / "frames.bin")
        for k in range(f.count("frames", 68)):
            f.ctx = f"frame record {k + 1}"
            fid, rid, *pose = f.unpack("II7d")
            _valid_id(fid, "frame", f.path)
            (n_data,) = f.unpack("I")
            f.need(16 * n_data)
            data = []
            for _ in range(n_data):
                t, sid, did = f.unpack("iIQ")
                _valid_id(sid, f"frame {fid}: sensor", f.path)
                data.append((_sensor_type(t, f.path, f"frame {fid}"), sid, did))
            if fid in m.frames:
                raise _err(f"frame {fid} is listed twice", f.path)
            _check_pose(pose[:4], pose[4:], f.path, None, f"frame {fid}")
            m.frames[fid] = (None, rid, data)
        f.done()
    f = _Bin(folder / "images.bin")
    dt = np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<u8")])
    for k in range(f.count("images", 73)):
        f.ctx = f"image record {k + 1}"
        iid, *pose = f.unpack("I7d")
        (cid,) = f.unpack("I")
        _valid_id(iid, "image", f.path)
        raw = f.cstring()
        n = f.count(f"points2D of image {iid}", 24)
        pts = np.frombuffer(f.data, dtype=dt, count=n, offset=f.off)
        f.off += 24 * n
        try:
            name = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise _err(f"image {iid}: the name is not UTF-8 ({raw[:40]!r})", f.path) from None
        _check_image(m, iid, cid, name, pose, pts["x"], pts["y"], f.path, None)
        m.images[iid] = (None, cid, name, pts["id"].astype(np.uint64))
        m.xy[iid] = (pts["x"], pts["y"])
    f.done()
    _parse_points(_Bin(folder / "points3D.bin"), m)
    return m


# One points3D.bin record head: id, X Y Z, R G B, error, track length (then the track, 8 bytes an element).
_POINT_HEAD = np.dtype([("id", "<u8"), ("xyz", "<f8", (3,)), ("rgb", "u1", (3,)), ("error", "<f8"), ("n", "<u8")])
_RECORDS_PER_PIECE = 1 << 16


def _point_heads(f: _Bin, n_pts: int) -> np.ndarray:
    """Byte offsets (n_pts,) of the point records: one pass over the track lengths, every record bounds-checked."""
    data, off, size = f.data, f.off, len(f.data)
    hs = _POINT_HEAD.itemsize
    length = struct.Struct("<Q").unpack_from
    starts = [0] * n_pts
    for k in range(n_pts):
        if off + hs > size:
            f.off, f.ctx = off, f"point record {k + 1}"
            f.need(hs)
        (n,) = length(data, off + hs - 8)
        if n > (size - off - hs) // 8:
            (pid,) = length(data, off)
            raise _err(
                f"point3D {pid}: claims a track of {n} at byte {off + hs - 8}, but only {size - off - hs} bytes "
                "follow; the file is truncated or corrupt",
                f.path,
            )
        starts[k] = off
        off += hs + 8 * n
    f.off = off
    return np.array(starts, np.int64)


def _parse_points(f: _Bin, m: _Parsed) -> None:
    """Ids, coordinates, colours and tracks of points3D.bin into ``m``."""
    hs = _POINT_HEAD.itemsize
    starts = _point_heads(f, f.count("points", hs))
    f.done()
    end = np.append(starts[1:], f.off)
    lengths = (end - starts - hs) // 8
    # The records are heads and tracks in turn: a byte mask splits them into two contiguous arrays, in
    # pieces of records (the mask of the whole file was 51 MB of fresh pages at 12 800 images).
    data = np.frombuffer(f.data, np.uint8)
    n = len(starts)
    heads = np.empty(n, _POINT_HEAD)
    tr = np.empty((int(lengths.sum()), 2), np.int64)  # (image_id, point2D_idx) per element
    t0 = 0
    for c0 in range(0, n, _RECORDS_PER_PIECE):
        c1 = min(n, c0 + _RECORDS_PER_PIECE)
        body = data[int(starts[c0]) : int(end[c1 - 1])]
        seg = np.column_stack([np.full(c1 - c0, hs), 8 * lengths[c0:c1]]).ravel()
        is_track = np.repeat(np.tile([False, True], c1 - c0), seg)
        heads[c0:c1] = body[~is_track].view(_POINT_HEAD)
        t = body[is_track].view("<u4").reshape(-1, 2)
        tr[t0 : t0 + len(t)] = t
        t0 += len(t)
    ids = heads["id"].astype(np.uint64)
    xyz = heads["xyz"].astype(float).reshape(-1, 3)
    bad = np.flatnonzero(~np.isfinite(xyz).all(axis=1))
    if bad.size:
        raise _err(f"point3D {ids[bad[0]]}: NaN or inf in the coordinates", f.path)
    m.p_ids, m.p_lines, m.p_len, m.p_track = ids, None, lengths, tr
    m.p_xyz, m.p_rgb = xyz, heads["rgb"].astype(np.uint8).reshape(-1, 3)
