"""``check_model``: a COLMAP model folder checked in Python before pycolmap reads it (references across files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from orthoap.errors import AdapterError

from .arrays import id_positions
from .checks import _FILES, _INVALID_P3D, _SENSOR_NAMES, _err, _Parsed
from .parse_binary import _parse_binary
from .parse_text import _parse_text


def _check_references(m: _Parsed, folder: Path) -> None:
    f = {k: str(folder / v) for k, v in m.files.items()}
    legacy = m.rigs is None or (not m.rigs and not m.frames)
    image_frame = {}
    if not legacy:
        for rid, (n, sensors) in m.rigs.items():
            if len(set(sensors)) != len(sensors):
                raise _err(f"rig {rid}: a sensor is listed twice", f["rigs"], n)
            for t, sid in sensors:
                if t == 0 and sid not in m.cameras:
                    raise _err(f"rig {rid}: camera {sid} is not in {m.files['cameras']}", f["rigs"], n)
        for fid, (n, rid, data) in m.frames.items():
            if rid not in m.rigs:
                raise _err(f"frame {fid}: rig {rid} is not in {m.files['rigs']}", f["frames"], n)
            sensors = set(m.rigs[rid][1])
            for t, sid, did in data:
                if (t, sid) not in sensors:
                    raise _err(f"frame {fid}: sensor {_SENSOR_NAMES[t]} {sid} is not in rig {rid}", f["frames"], n)
                if t != 0:
                    continue
                if did not in m.images:
                    raise _err(f"frame {fid}: image {did} is not in {m.files['images']}", f["frames"], n)
                if did in image_frame:
                    raise _err(f"frame {fid}: image {did} is in frame {image_frame[did][0]} too", f["frames"], n)
                image_frame[did] = (fid, sid)
    names = {}
    for iid, (n, cid, name, _) in m.images.items():
        if name in names:
            raise _err(f"image {iid}: the name {name!r} is taken by image {names[name]}", f["images"], n)
        names[name] = iid
        if legacy:
            continue
        if iid not in image_frame:
            raise _err(f"image {iid} is in no frame of {m.files['frames']}", f["images"], n)
        if image_frame[iid][1] != cid:
            raise _err(
                f"image {iid}: camera {cid}, but frame {image_frame[iid][0]} has it from camera {image_frame[iid][1]}",
                f["images"],
                n,
            )
    # tracks ↔ observations
    img_ids = np.array(sorted(m.images), np.int64)
    sizes = np.array([len(m.images[i][3]) for i in img_ids], np.int64)
    start = np.concatenate([[0], np.cumsum(sizes)])
    obs = np.concatenate([m.images[i][3] for i in img_ids]) if len(img_ids) else np.zeros(0, np.uint64)
    pids, tr = m.p_ids, m.p_track

    def line(k):
        return None if m.p_lines is None else m.p_lines[k]

    if np.any(pids == np.uint64(_INVALID_P3D)):
        k = int(np.flatnonzero(pids == np.uint64(_INVALID_P3D))[0])
        raise _err(f"point3D {_INVALID_P3D}: the id is COLMAP's 'no point' marker", f["points3D"], line(k))
    twice = _first_duplicate(pids)
    if twice is not None:
        raise _err(f"point3D {twice} is listed twice", f["points3D"])
    owner = np.repeat(np.arange(len(pids)), m.p_len)
    j = id_positions(img_ids, tr[:, 0])
    j_ok = j >= 0
    j = np.maximum(j, 0)
    if not np.all(j_ok):
        r = int(np.flatnonzero(~j_ok)[0])
        raise _err(
            f"point3D {int(pids[owner[r]])}: image {tr[r, 0]} of its track is not in {m.files['images']}",
            f["points3D"],
            line(owner[r]),
        )
    in_range = tr[:, 1] < sizes[j] if len(tr) else np.zeros(0, bool)
    if not np.all(in_range):
        r = int(np.flatnonzero(~in_range)[0])
        raise _err(
            f"point3D {int(pids[owner[r]])}: image {tr[r, 0]} has {sizes[j[r]]} points2D, the track names "
            f"point2D {tr[r, 1]}",
            f["points3D"],
            line(owner[r]),
        )
    flat = start[j] + tr[:, 1]
    same = obs[flat] == pids[owner] if len(tr) else np.zeros(0, bool)
    if not np.all(same):
        r = int(np.flatnonzero(~same)[0])
        seen = int(obs[flat[r]])
        seen = "no point" if seen == _INVALID_P3D else f"point3D {seen}"
        raise _err(
            f"point3D {int(pids[owner[r]])}: its track has image {tr[r, 0]}, point2D {tr[r, 1]}, but that "
            f"observation belongs to {seen} in {m.files['images']}",
            f["points3D"],
            line(owner[r]),
        )
    twice = _first_duplicate(flat)
    if twice is not None:
        r = int(np.flatnonzero(flat == twice)[0])
        raise _err(
            f"point3D {int(pids[owner[r]])}: image {tr[r, 0]}, point2D {tr[r, 1]} is in its track twice",
            f["points3D"],
            line(owner[r]),
        )
    has = obs != np.uint64(_INVALID_P3D)
    if int(has.sum()) != len(flat):  # observations that no track lists
        listed = np.zeros(len(obs), bool)
        listed[flat] = True
        r = int(np.flatnonzero(has & ~listed)[0])
        k = int(np.searchsorted(start, r, side="right") - 1)
        iid = int(img_ids[k])
        pid = int(obs[r])
        why = "is not in" if not np.any(pids == np.uint64(pid)) else "does not list this observation in its track in"
        raise _err(
            f"image {iid}: point2D {r - start[k]} observes point3D {pid}, which {why} {m.files['points3D']}",
            f["images"],
            m.images[iid][0],
        )


def _first_duplicate(v: np.ndarray) -> int | None:
    """The smallest value that ``v`` (non-negative integers) holds more than once, or None."""
    if len(v) < 2:
        return None
    lo, hi = int(v.min()), int(v.max())
    if hi - lo <= 4 * len(v) + 1024:  # counts over the range (COLMAP's ids are nearly dense)
        many = np.flatnonzero(np.bincount((v - lo).astype(np.int64), minlength=hi - lo + 1) > 1)
        return lo + int(many[0]) if many.size else None
    srt = np.sort(v)
    dup = np.flatnonzero(srt[1:] == srt[:-1])
    return int(srt[dup[0]]) if dup.size else None


def check_model(folder) -> str:
    """Check a COLMAP model folder before pycolmap reads it; returns its format, "bin" or "txt".

    Raises ``AdapterError`` naming the file and the line (text) or the object
    id / byte (binary) of the first problem found. pycolmap's own choice of
    format is followed: binary when cameras, images and points3D .bin all
    exist, else text; rigs and frames are optional but go together.
    """
    return checked_model(folder)[0]


def checked_model(folder) -> tuple[str, _Parsed]:
    """``check_model``'s (format, what the parser read): the keypoints and points serve the block too."""
    p = Path(folder)
    for ext in ("bin", "txt"):
        if all((p / f"{n}.{ext}").is_file() for n in _FILES):
            break
    else:
        have = sorted(q.name for q in p.iterdir() if q.suffix in (".bin", ".txt")) if p.is_dir() else []
        raise AdapterError(
            f"holds {', '.join(have) or 'no model files'}: cameras, images and points3D must all be .bin or all "
            ".txt; point to the sparse/N folder",
            str(p),
        )
    rig, frame = (p / f"rigs.{ext}").is_file(), (p / f"frames.{ext}").is_file()
    if rig != frame:
        have, miss = ("rigs", "frames") if rig else ("frames", "rigs")
        raise AdapterError(f"holds {have}.{ext} but not {miss}.{ext}; COLMAP writes both, or neither", str(p))
    m = _parse_binary(p, rig) if ext == "bin" else _parse_text(p, rig)
    _check_references(m, p)
    return ext, m
