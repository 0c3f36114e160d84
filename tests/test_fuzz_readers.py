"""Fuzzed readers: the COLMAP model folder (text and binary), ODM gcp_list.txt and the control CSVs.

Property, for every reader: a damaged file gives an ``OrthoapError`` (nothing
else escapes: no ValueError, IndexError, UnicodeDecodeError, pycolmap
RuntimeError, no hang, no crash of the interpreter), its message names the
file and the line (text) or the object id / byte offset (binary), and the
input files are never modified. Fixed example budgets (``N_*``), no deadline:
the whole file runs in well under a minute on two cores.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from pathlib import Path

import cv2  # noqa: F401  (import before pycolmap, see the pycolmap notes)
import numpy as np
import pycolmap
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from orthoap import OrthoapError
from orthoap.adapters.colmap import read_colmap, read_reconstruction
from orthoap.adapters.gcp import read_gcp_csv, read_gcp_list

N_TEXT_MODEL = N_BINARY_MODEL = N_GCP_LIST = N_CSV = int(os.environ.get("ORTHOAP_FUZZ_EXAMPLES", "150"))

MODEL_FILES = ("cameras", "images", "points3D", "rigs", "frames")
FUZZ = settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _model() -> pycolmap.Reconstruction:
    """Two cameras, five images in a strip, twelve points, some keypoints untriangulated."""
    rng = np.random.default_rng(3)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(
        pycolmap.Camera(model="SIMPLE_RADIAL", width=640, height=480, params=[500, 320, 240, -0.02], camera_id=1)
    )
    rec.add_camera_with_trivial_rig(
        pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[510, 505, 321, 239], camera_id=2)
    )
    X = np.column_stack([rng.uniform(-2, 6, 12), rng.uniform(-2, 2, 12), rng.uniform(9, 11, 12)])
    obs = {}
    for j in range(5):
        C = np.array([j * 1.0, 0.0, 0.0])
        R = np.eye(3)
        cam = rec.cameras[1 + j % 2]
        uv = np.asarray(cam.img_from_cam(X - C), float)
        kp = np.vstack([uv, rng.uniform(0, 480, (3, 2))])  # 3 untriangulated keypoints
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=f"IMG_{j:04d}.jpg", keypoints=kp, camera_id=1 + j % 2, image_id=j + 1),
            pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ C),
        )
        for i in range(len(X)):
            obs.setdefault(i, []).append(pycolmap.TrackElement(j + 1, i))
    for i, x in enumerate(X):
        rec.add_point3D(x, pycolmap.Track(obs[i]), np.array([10, 20, 30], np.uint8))
    return rec


class _Files(dict):
    def __repr__(self) -> str:  # keeps hypothesis' reports short
        return "<model files>"


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """{"bin": {name: bytes}, "txt": {name: bytes}} of one valid model, written by pycolmap."""
    out = _Files()
    rec = _model()
    for ext in ("bin", "txt"):
        d = tmp_path_factory.mktemp(ext)
        (rec.write if ext == "bin" else rec.write_text)(str(d))
        out[ext] = {p.name: p.read_bytes() for p in sorted(d.iterdir())}
        assert read_colmap(d).n_images == 5  # the unfuzzed model reads
    return out


def _digest(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


# A message names the file and a line, an object id or a byte offset.
WHERE = re.compile(r"line \d+|\b(camera|image|point3D|point2D|rig|frame|sensor|record) \d+|\bbyte \d+")


def _check_model_error(exc: OrthoapError, folder: Path) -> None:
    """The file (or, for what only shows in the block built from it, the folder) and the place are named."""
    msg = str(exc)
    assert msg.startswith(str(folder)), f"no model file named: {msg}"
    assert "pycolmap cannot read" not in msg, f"a damage that the checks before pycolmap missed: {msg}"
    assert WHERE.search(msg), f"no line, object id or byte offset: {msg}"


def _read_model(folder: Path) -> None:
    before = _digest(folder)
    try:
        read_colmap(folder)
    except OrthoapError as exc:
        _check_model_error(exc, folder)
    assert _digest(folder) == before, "the reader modified its input"


# ---------------------------------------------------------------- COLMAP text model

model_tokens = st.one_of(
    st.sampled_from(
        [
            "nan",
            "inf",
            "-1",
            "0",
            "1",
            "2",
            "3",
            "7",
            "99",
            "1e308",
            "-5",
            "1.5",
            "#",
            "CAMERA",
            "IMU",
            "PINHOLE",
            "SIMPLE_RADIAL",
            "EQUIRECTANGULAR",
            "4294967296",
            "18446744073709551615",
            "0x10",
            "1_0",
            "é",
            "",
        ]
    ),  # fmt: skip
    st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=6),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(2**65), max_value=2**65).map(str),
)


@settings(FUZZ, max_examples=N_TEXT_MODEL)
@given(
    which=st.sampled_from(MODEL_FILES),
    line=st.integers(min_value=0, max_value=60),
    pos=st.integers(min_value=0, max_value=60),
    new=st.lists(model_tokens, max_size=12).map(" ".join),
    tok=model_tokens,
    mode=st.sampled_from(["token", "token", "replace", "insert", "delete", "truncate", "cut"]),
)
def test_colmap_text_model(models, which, line, pos, new, tok, mode):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        for name, data in models["txt"].items():
            if name == f"{which}.txt":
                rows = data.decode().split("\n")
                i = line % len(rows)
                if mode == "token":
                    t = rows[i].split(" ")
                    t[pos % len(t)] = tok
                    rows[i] = " ".join(t)
                elif mode == "replace":
                    rows[i] = new
                elif mode == "insert":
                    rows.insert(i, new)
                elif mode == "delete":
                    del rows[i]
                elif mode == "truncate":
                    rows = rows[:i]
                else:  # cut the line short
                    rows[i] = rows[i][: pos % (len(rows[i]) + 1)]
                data = "\n".join(rows).encode()
            (folder / name).write_bytes(data)
        _read_model(folder)


def test_colmap_text_model_not_utf8(models, tmp_path):
    for name, data in models["txt"].items():
        (tmp_path / name).write_bytes(data.replace(b"IMG_0002", b"IMG_\xff\xfe02") if name == "images.txt" else data)
    with pytest.raises(OrthoapError, match=r"images.txt, line \d+: not a UTF-8 text file"):
        read_reconstruction(tmp_path)


# ---------------------------------------------------------------- COLMAP binary model


@settings(FUZZ, max_examples=N_BINARY_MODEL)
@given(
    which=st.sampled_from(MODEL_FILES),
    pos=st.integers(min_value=0, max_value=10**6),
    value=st.integers(min_value=0, max_value=255),
    count=st.sampled_from([0, 1, 2, 3, 5, 2**31, 2**32 - 1, 2**40, 2**63, 2**64 - 1]),
    junk=st.binary(min_size=1, max_size=16),
    mode=st.sampled_from(["flip", "byte", "truncate", "insert", "delete", "count", "count", "zero"]),
)
def test_colmap_binary_model(models, which, pos, value, count, junk, mode):
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        for name, data in models["bin"].items():
            if name == f"{which}.bin":
                b = bytearray(data)
                i = pos % len(b)
                if mode == "flip":
                    b[i] ^= 1 << (value % 8)
                elif mode == "byte":
                    b[i] = value
                elif mode == "truncate":
                    b = b[:i]
                elif mode == "insert":
                    b[i:i] = junk
                elif mode == "delete":
                    del b[i : i + len(junk)]
                elif mode == "count":  # a 4- or 8-byte count or id overwritten
                    width = 8 if value % 2 else 4
                    b[i : i + width] = (count % 2 ** (8 * width)).to_bytes(width, "little")
                else:
                    b[i : i + len(junk)] = bytes(len(junk))
                data = bytes(b)
            (folder / name).write_bytes(data)
        _read_model(folder)


@pytest.mark.parametrize("name", ["cameras.bin", "images.bin", "points3D.bin", "frames.bin", "rigs.bin"])
def test_colmap_binary_truncated_everywhere(models, tmp_path, name):
    """Every cut of every file (pycolmap alone loops for ever on some of these, or reads zeros)."""
    data = models["bin"][name]
    for other, b in models["bin"].items():
        (tmp_path / other).write_bytes(b)
    for cut in range(len(data)):
        (tmp_path / name).write_bytes(data[:cut])
        with pytest.raises(OrthoapError) as err:
            read_reconstruction(tmp_path)
        _check_model_error(err.value, tmp_path)


# ---------------------------------------------------------------- gcp_list.txt

GCP_LIST = """+proj=utm +zone=11 +ellps=WGS84 +datum=WGS84 +units=m +no_defs\t
235269.88\t3811198.11\t12.5\t3609.37\t2293.79\tIMG_0037.jpg\tgcp02
235269.88\t3811198.11\t12.5\t589.68\t1026.48\tIMG_0121.jpg\tgcp02
235262.54\t3811203.5\t11.0\t3472.17\t1000.55\tIMG_0052.jpg\tgcp04
235262.54\t3811203.5\t11.0\t1872.17\t900.55\tIMG_0053.jpg\tgcp04  # a comment
# a comment line
235280.10\t3811190.0\t10.0\t100.5\t200.5\tIMG_0053.jpg
"""

gcp_tokens = st.one_of(
    st.sampled_from(
        [
            "nan",
            "inf",
            "-inf",
            "0",
            "0.0",
            "1e308",
            "-1",
            "IMG_0037.jpg",
            "gcp02",
            "gcp04",
            "#",
            "EPSG:32611",
            "EPSG:5703",
            "EPSG:999999",
            "WGS84 UTM 61N",
            "WGS84 UTM 11N",
            "4326",
            "+proj=utm",
            "١٢",
            "1_000",
            "",
        ]
    ),  # fmt: skip
    st.text(alphabet=st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=8),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)
FILE_LEVEL = re.compile(r": (is empty|holds a CRS line but no marks|holds no control points)")


def _check_gcp_error(exc: OrthoapError, paths) -> None:
    msg = str(exc)
    assert any(msg.startswith(f"{p}") for p in paths), f"no control file named: {msg}"
    assert re.search(r"line \d+: ", msg) or FILE_LEVEL.search(msg), f"no line: {msg}"


def _edit_lines(text: str, line: int, pos: int, new: str, tok: str, mode: str, sep: str) -> str:
    rows = text.split("\n")
    i = line % len(rows)
    if mode == "token":
        t = rows[i].split(sep)
        t[pos % len(t)] = tok
        rows[i] = sep.join(t)
    elif mode == "replace":
        rows[i] = new
    elif mode == "insert":
        rows.insert(i, new)
    elif mode == "delete":
        del rows[i]
    elif mode == "truncate":
        rows = rows[:i]
    elif mode == "char":  # a raw character anywhere: quotes, CR, NUL, separators
        s = "\n".join(rows)
        k = pos % (len(s) + 1)
        return s[:k] + tok[:1] + s[k:] if tok else s[:k] + '"' + s[k:]
    else:
        rows.append(rows[i])  # a duplicated line
    return "\n".join(rows)


EDIT_MODES = st.sampled_from(["token", "token", "replace", "insert", "delete", "truncate", "char", "duplicate"])


@settings(FUZZ, max_examples=N_GCP_LIST)
@given(
    line=st.integers(min_value=0, max_value=20),
    pos=st.integers(min_value=0, max_value=400),
    new=st.lists(gcp_tokens, max_size=9).map("\t".join),
    tok=gcp_tokens,
    mode=EDIT_MODES,
    raw=st.one_of(st.none(), st.binary(max_size=40)),
)
def test_gcp_list(line, pos, new, tok, mode, raw):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "gcp_list.txt"
        data = raw if raw is not None else _edit_lines(GCP_LIST, line, pos, new, tok, mode, "\t").encode()
        path.write_bytes(data)
        try:
            gc = read_gcp_list(path)
        except OrthoapError as exc:
            _check_gcp_error(exc, [path])
        else:
            assert gc.n >= 1 and len(gc.mark_point) >= 1 and np.all(np.isfinite(gc.mark_uv))
        assert path.read_bytes() == data


# ---------------------------------------------------------------- CSV control

POINTS_CSV = "name,X,Y,Z,sigma_xy,sigma_z\nA,10.0,20.0,5.0,0.02,0.05\nB,30.0,40.0,,0.5\nC,50.0,60.0,7.0\n"
MARKS_CSV = "image,name,u,v\nI1.jpg,A,1.5,2.5\nI2.jpg,A,3.0,4.0\nI1.jpg,B,5,6\nI2.jpg,C,7,8\n"


@settings(FUZZ, max_examples=N_CSV)
@given(
    which=st.sampled_from(["points", "marks"]),
    line=st.integers(min_value=0, max_value=10),
    pos=st.integers(min_value=0, max_value=200),
    new=st.lists(gcp_tokens, max_size=7).map(",".join),
    tok=gcp_tokens,
    mode=EDIT_MODES,
    sep=st.sampled_from([",", ";"]),
    crs=st.sampled_from([None, None, "EPSG:32632"]),
)
def test_gcp_csv(which, line, pos, new, tok, mode, sep, crs):
    with tempfile.TemporaryDirectory() as d:
        pts, mks = Path(d) / "points.csv", Path(d) / "marks.csv"
        texts = {"points": POINTS_CSV.replace(",", sep), "marks": MARKS_CSV.replace(",", sep)}
        texts[which] = _edit_lines(texts[which], line, pos, new.replace(",", sep), tok, mode, sep)
        pts.write_text(texts["points"], encoding="utf-8")
        mks.write_text(texts["marks"], encoding="utf-8")
        before = (pts.read_bytes(), mks.read_bytes())
        try:
            gc = read_gcp_csv(pts, mks, crs)
        except OrthoapError as exc:
            _check_gcp_error(exc, [pts, mks])
        else:
            assert gc.n >= 1 and np.all(np.isfinite(gc.mark_uv)) and np.all(np.isfinite(gc.xyz[:, :2]))
        assert (pts.read_bytes(), mks.read_bytes()) == before
