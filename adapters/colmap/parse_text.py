"""Parser of a text COLMAP model (cameras, rigs, frames, images, points3D .txt), C++-stream tokenising."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .checks import (
    _BLANKS,
    _INVALID_ID,
    _INVALID_P3D,
    _NUM_CHARS,
    _SENSOR_TYPES,
    _check_camera,
    _check_image,
    _check_pose,
    _err,
    _Parsed,
)


def _text_rows(path: Path):
    """(line number, tokens) of the data lines (C++-stream tokenising: ASCII blanks only)."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise _err(f"cannot be read ({exc.strerror})", str(path)) from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _err(f"not a UTF-8 text file ({exc.reason})", str(path), raw[: exc.start].count(b"\n") + 1) from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    return lines


def _tokens(line: str) -> list[str]:
    s = line.strip(" \t\r\v\f")
    return _BLANKS.split(s) if s else []


def _int(tok: str, path, line, what, lo=0, hi=_INVALID_ID - 1) -> int:
    if not (tok.isascii() and re.fullmatch(r"[+-]?\d+", tok)):
        raise _err(f"{what}: expected an integer, got {tok!r}", path, line)
    v = int(tok)
    if not lo <= v <= hi:
        raise _err(f"{what}: {v} is out of range {lo}..{hi}", path, line)
    return v


def _float(tok: str, path, line, what) -> float:
    try:
        if not tok.isascii() or "_" in tok:
            raise ValueError
        return float(tok)
    except ValueError:
        raise _err(f"{what}: expected a number, got {tok!r}", path, line) from None


def _data_rows(path: Path):
    for n, line in enumerate(_text_rows(path), start=1):
        tok = _tokens(line)
        if tok and not tok[0].startswith("#"):
            yield n, tok


def _parse_text(folder: Path, with_rigs: bool) -> _Parsed:
    names = {k: f"{k}.txt" for k in ("cameras", "images", "points3D", "rigs", "frames")}
    m = _Parsed(files=names)
    p = str(folder / "cameras.txt")
    for n, tok in _data_rows(folder / "cameras.txt"):
        if len(tok) < 4:
            raise _err(f"expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]', got {len(tok)} fields", p, n)
        cid = _int(tok[0], p, n, "CAMERA_ID")
        w = _int(tok[2], p, n, f"camera {cid}: WIDTH", 0, 2**63 - 1)
        h = _int(tok[3], p, n, f"camera {cid}: HEIGHT", 0, 2**63 - 1)
        params = [_float(t, p, n, f"camera {cid}: parameter") for t in tok[4:]]
        if cid in m.cameras:
            raise _err(f"camera {cid} is listed twice (first on line {m.cameras[cid][0]})", p, n)
        _check_camera(cid, tok[1], w, h, params, p, n)
        m.cameras[cid] = (n, tok[1])
    if with_rigs:
        m.rigs, m.frames = {}, {}
        p = str(folder / "rigs.txt")
        for n, tok in _data_rows(folder / "rigs.txt"):
            rid = _int(tok[0], p, n, "RIG_ID")
            n_sens = _int(tok[1], p, n, f"rig {rid}: NUM_SENSORS") if len(tok) > 1 else 0
            fields = _err(
                f"rig {rid}: expected 'RIG_ID NUM_SENSORS REF_SENSOR_TYPE REF_SENSOR_ID SENSORS[]' with {n_sens} "
                f"sensors, got {len(tok)} fields",
                p,
                n,
            )
            k, sensors = 2, []
            for j in range(n_sens):
                if k + 2 + (j > 0) > len(tok):
                    raise fields
                t = _SENSOR_TYPES.get(tok[k])
                if t is None:
                    raise _err(f"rig {rid}: unknown sensor type {tok[k]!r} (CAMERA or IMU)", p, n)
                sid = _int(tok[k + 1], p, n, f"rig {rid}: sensor id")
                sensors.append((t, sid))
                k += 2
                if j == 0:
                    continue
                flag = tok[k]
                k += 1
                if flag not in ("0", "1"):
                    raise _err(f"rig {rid}: sensor pose flag must be 0 or 1, got {flag!r}", p, n)
                if flag == "1":
                    if k + 7 > len(tok):
                        raise fields
                    v = [_float(x, p, n, f"rig {rid}: sensor pose") for x in tok[k : k + 7]]
                    _check_pose(v[:4], v[4:], p, n, f"rig {rid}, sensor {sid}")
                    k += 7
            if len(tok) < 2 or k != len(tok):
                raise fields
            if rid in m.rigs:
                raise _err(f"rig {rid} is listed twice (first on line {m.rigs[rid][0]})", p, n)
            m.rigs[rid] = (n, sensors)
        p = str(folder / "frames.txt")
        for n, tok in _data_rows(folder / "frames.txt"):
            if len(tok) < 10:
                raise _err(
                    f"expected 'FRAME_ID RIG_ID QW QX QY QZ TX TY TZ NUM_DATA_IDS DATA_IDS[]', got {len(tok)} fields",
                    p,
                    n,
                )
            fid = _int(tok[0], p, n, "FRAME_ID")
            rid = _int(tok[1], p, n, f"frame {fid}: RIG_ID")
            pose = [_float(x, p, n, f"frame {fid}: pose") for x in tok[2:9]]
            n_data = _int(tok[9], p, n, f"frame {fid}: NUM_DATA_IDS")
            if len(tok) != 10 + 3 * n_data:
                raise _err(f"frame {fid}: {n_data} data ids need {10 + 3 * n_data} fields, got {len(tok)}", p, n)
            data = []
            for j in range(n_data):
                t = _SENSOR_TYPES.get(tok[10 + 3 * j])
                if t is None:
                    raise _err(f"frame {fid}: unknown sensor type {tok[10 + 3 * j]!r} (CAMERA or IMU)", p, n)
                sid = _int(tok[11 + 3 * j], p, n, f"frame {fid}: sensor id")
                did = _int(tok[12 + 3 * j], p, n, f"frame {fid}: data id", 0, 2**64 - 1)
                data.append((t, sid, did))
            if fid in m.frames:
                raise _err(f"frame {fid} is listed twice (first on line {m.frames[fid][0]})", p, n)
            _check_pose(pose[:4], pose[4:], p, n, f"frame {fid}")
            m.frames[fid] = (n, rid, data)
    p = str(folder / "images.txt")
    lines = _text_rows(folder / "images.txt")
    i = 0
    while i < len(lines):
        n, tok = i + 1, _tokens(lines[i])
        i += 1
        if not tok or tok[0].startswith("#"):
            continue
        if len(tok) != 10:
            raise _err(f"expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {len(tok)} fields", p, n)
        iid = _int(tok[0], p, n, "IMAGE_ID")
        pose = [_float(x, p, n, f"image {iid}: pose") for x in tok[1:8]]
        cid = _int(tok[8], p, n, f"image {iid}: CAMERA_ID")
        if i >= len(lines):
            raise _err(f"image {iid}: the POINTS2D line (X Y POINT3D_ID ...) that must follow is missing", p, n)
        n2, line2 = i + 1, lines[i]
        i += 1
        x, y, ids = _points2d(line2, p, n2, iid)
        _check_image(m, iid, cid, tok[9], pose, x, y, p, n)
        m.images[iid] = (n, cid, tok[9], ids)
        m.xy[iid] = (x, y)
    p = str(folder / "points3D.txt")
    seen = {}
    ids, lines, tracks, coords, colours = [], [], [], [], []
    for n, tok in _data_rows(folder / "points3D.txt"):
        if len(tok) < 8 or len(tok) % 2:
            raise _err(
                f"expected 'POINT3D_ID X Y Z R G B ERROR TRACK[] (IMAGE_ID POINT2D_IDX pairs)', got {len(tok)} fields",
                p,
                n,
            )
        pid = _int(tok[0], p, n, "POINT3D_ID", 0, 2**63 - 1)
        xyz = [_float(t, p, n, f"point3D {pid}: X Y Z") for t in tok[1:4]]
        if not np.all(np.isfinite(xyz)):
            raise _err(f"point3D {pid}: NaN or inf in the coordinates", p, n)
        rgb = [_int(t, p, n, f"point3D {pid}: colour", 0, 255) for t in tok[4:7]]
        if not np.isfinite(_float(tok[7], p, n, f"point3D {pid}: ERROR")):
            raise _err(f"point3D {pid}: ERROR must be a finite number (COLMAP writes -1 when unknown)", p, n)
        track = [_int(t, p, n, f"point3D {pid}: track") for t in tok[8:]]
        if pid in seen:
            raise _err(f"point3D {pid} is listed twice (first on line {seen[pid]})", p, n)
        seen[pid] = n
        ids.append(pid)
        lines.append(n)
        tracks.append(track)
        coords.append(xyz)
        colours.append(rgb)
    m.p_ids, m.p_lines = np.array(ids, np.uint64), lines
    m.p_xyz, m.p_rgb = np.array(coords, float).reshape(-1, 3), np.array(colours, np.uint8).reshape(-1, 3)
    m.p_len = np.array([len(t) // 2 for t in tracks], np.int64)
    m.p_track = np.array([v for t in tracks for v in t], np.int64).reshape(-1, 2)
    return m


def _points2d(line: str, path, n, iid):
    tok = _tokens(line)
    if len(tok) % 3:
        raise _err(f"image {iid}: POINTS2D must be (X Y POINT3D_ID) triples, got {len(tok)} fields", path, n)
    try:
        if not _NUM_CHARS.fullmatch(line):
            raise ValueError
        xy = np.array(tok[0::3] + tok[1::3], dtype=float).reshape(2, -1)
        ids = np.array(tok[2::3], dtype=np.int64)
    except (ValueError, OverflowError):  # find the bad field
        what = f"image {iid}: point2D"
        xy = np.array(
            [[_float(t, path, n, f"{what} {k}") for k, t in enumerate(tok[c::3])] for c in (0, 1)], float
        ).reshape(2, -1)
        ids = np.array(
            [_int(t, path, n, f"{what} {k}: POINT3D_ID", -1, 2**63 - 1) for k, t in enumerate(tok[2::3])], np.int64
        )
    if np.any(ids < -1):
        k = int(np.flatnonzero(ids < -1)[0])
        raise _err(f"image {iid}: POINT3D_ID of point2D {k} must be -1 or a point id, got {ids[k]}", path, n)
    out = ids.astype(np.uint64)
    out[ids == -1] = np.uint64(_INVALID_P3D)
    return xy[0], xy[1], out
