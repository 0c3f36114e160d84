"""Ground control for COLMAP projects: ODM ``gcp_list.txt`` and CSV readers, CRS handling.

Formats read (parsers take a path or an open text file, like OpenSfM's ``io``):

``gcp_list.txt`` (OpenDroneMap)
    First line: the coordinate reference system, as an EPSG code (``EPSG:32611``
    or ``32611``), a PROJ string (``+proj=utm +zone=11 ...``) or ODM's
    ``WGS84 UTM 16N`` form. Then one mark per line, tab- or blank-separated::

        geo_x geo_y geo_z im_x im_y image_name [gcp_name [extras ...]]

    ``im_x, im_y`` are pixel coordinates (COLMAP's u right, v down) of the
    target in ``image_name``. Lines with the same name (or, without names, the
    same geo coordinates) are one target. ``#`` starts a comment. For a
    geographic CRS geo_x is the longitude and geo_y the latitude (ODM's order).

CSV (comma- or semicolon-separated, an optional header line)
    Points: ``name, X, Y, Z[, sigma_xy[, sigma_z]]``; an empty Z (or ``nan``)
    makes a plan point; missing σ take the caller's default. A single ``sigma``
    column is used for all three axes.
    Marks: ``image, name, u, v`` in COLMAP pixels.

Plan-only control. When every Z of a ``gcp_list.txt`` is exactly 0.0 the
heights were not measured (ODM writes 0 for "unknown"): the targets are
returned as plan points (Z = NaN, ``plan_only`` = True) and a warning says so.
A height of exactly 0 on only some lines is taken at face value.

The local frame. The adjustment runs in a topocentric ENU frame (metres, Z
up) at the control centroid: CRS → ECEF (EPSG:4978) → ENU with pyproj, and
back. Heights of the CRS are taken as ellipsoidal heights unless the CRS is a
compound one with a vertical datum PROJ can convert. Without a CRS (a local
CSV) the coordinates are used as they are, shifted to their centroid.
"""

from __future__ import annotations

import csv
import io
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from orthoap.errors import AdapterError, OptionsError

__all__ = [
    "GroundControl",
    "LocalFrame",
    "parse_crs",
    "read_gcp_list",
    "read_gcp_csv",
    "read_ground_control",
    "split_check",
]

log = logging.getLogger("orthoap")

_UTM = re.compile(r"^\s*WGS\s*84\s+UTM\s+(\d{1,2})\s*([NS])\s*$", re.IGNORECASE)


@dataclass(frozen=True)
class GroundControl:
    """Ground control targets and their image marks.

    Attributes
    ----------
    names : list of str           target names, in row order
    xyz : ndarray (n, 3)          coordinates in ``crs`` (Z NaN: not measured)
    sigma : ndarray (n, 3)        a-priori σ per axis in ground units (NaN: use the default)
    mark_image : ndarray (m,)     image name of each mark
    mark_point : ndarray (m,)     index into ``names``
    mark_uv : ndarray (m, 2)      pixel position (u right, v down)
    mark_line : ndarray (m,)      source line of each mark (for messages)
    crs : pyproj.CRS or None      None: local Cartesian coordinates
    plan_only : bool              every height was missing (all Z = 0 in gcp_list.txt)
    source : str                  file the control came from
    mark_source : str             file the marks came from (the marks CSV; "" = ``source``)
    """

    names: list[str]
    xyz: np.ndarray
    sigma: np.ndarray
    mark_image: np.ndarray
    mark_point: np.ndarray
    mark_uv: np.ndarray
    mark_line: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    crs: object = None
    plan_only: bool = False
    source: str = ""
    mark_source: str = ""

    @property
    def n(self) -> int:
        return len(self.names)

    def index(self, names) -> np.ndarray:
        lookup = {n: i for i, n in enumerate(self.names)}
        bad = [n for n in names if n not in lookup]
        if bad:
            raise OptionsError(
                f"no ground control point(s) named {bad} in {self.source}; known: {', '.join(self.names)}"
            )
        return np.array([lookup[n] for n in names], dtype=np.int64)

    def marks_per_point(self) -> np.ndarray:
        return np.bincount(self.mark_point, minlength=self.n)

    @property
    def marks_file(self) -> str:
        """The file that holds the marks (and whose line numbers ``mark_line`` gives)."""
        return self.mark_source or self.source


# ---------------------------------------------------------------- CRS


def parse_crs(text: str, path: str | None = None, line: int | None = None):
    """A pyproj CRS from an EPSG code, a PROJ/WKT string or ODM's ``WGS84 UTM 16N``."""
    return _parse_crs_to_wgs84(text, path, line)[0]


def _parse_crs_to_wgs84(text: str, path: str | None = None, line: int | None = None):
    """(``parse_crs``, its transformer to WGS84 or None for ODM's UTM names): the coordinate check re-uses it."""
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    s = text.strip()
    m = _UTM.match(s)
    if m:
        zone = int(m.group(1))
        if not 1 <= zone <= 60:
            raise AdapterError(f"UTM zone {zone} is out of range 1..60", path, line)
        return CRS.from_epsg((32600 if m.group(2).upper() == "N" else 32700) + zone), None
    if s.isascii() and s.isdigit():
        s = f"EPSG:{s}"
    try:
        crs = CRS.from_user_input(s)
    except CRSError as exc:
        raise AdapterError(
            f"{s!r} is not a coordinate reference system pyproj knows ({exc}); give an EPSG code "
            "(EPSG:32611), a PROJ string (+proj=utm +zone=11 +datum=WGS84) or 'WGS84 UTM 11N'",
            path,
            line,
        ) from None
    return crs, _to_wgs84(crs, s, path, line)


def _to_wgs84(crs, text: str, path: str | None = None, line: int | None = None):
    """The transformer CRS (3D) → WGS84 (EPSG:4979); an ``AdapterError`` if there is none."""
    from pyproj import CRS, Transformer
    from pyproj.exceptions import ProjError

    why = None
    if not (crs.is_geographic or crs.is_projected or crs.is_geocentric):
        why = "it has no horizontal coordinates"
    else:
        try:
            Transformer.from_crs(crs.to_3d(), CRS("EPSG:4978"), always_xy=True)  # as LocalFrame needs it
            return Transformer.from_crs(crs.to_3d(), CRS("EPSG:4979"), always_xy=True)
        except (ProjError, ValueError, TypeError) as exc:
            why = str(exc)
    raise AdapterError(
        f"{text!r} ({crs.name}) cannot be converted to WGS84 ({why}); ground control needs a horizontal "
        "Earth CRS: give a projected or geographic EPSG code (EPSG:32611) or a PROJ string",
        path,
        line,
    )


def _check_coordinates(crs, xyz, lines, path: str, to_wgs84=None) -> None:
    """Every control point must map to WGS84 (inside the CRS's domain): else name the line.

    ``to_wgs84``: the CRS's transformer to WGS84 when the caller has it (``_parse_crs_to_wgs84``).
    """
    if crs is None or not len(xyz):
        return
    xyz = np.asarray(xyz, float)
    z = np.nan_to_num(xyz[:, 2])
    tf = _to_wgs84(crs, crs.to_string(), path) if to_wgs84 is None else to_wgs84
    lon, lat, h = tf.transform(xyz[:, 0], xyz[:, 1], z)
    ok = np.isfinite(lon) & np.isfinite(lat) & np.isfinite(h) & (np.abs(np.nan_to_num(lat, nan=99.0)) <= 90.0)
    bad = np.flatnonzero(~ok)
    if bad.size:
        k = int(bad[0])
        order = " (a geographic CRS takes longitude, then latitude)" if crs.is_geographic else ""
        raise AdapterError(
            f"coordinates ({xyz[k, 0]:.10g}, {xyz[k, 1]:.10g}) are outside the domain of {crs.name}{order}",
            path,
            int(lines[k]),
        )


@dataclass(frozen=True)
class LocalFrame:
    """Topocentric ENU frame at ``origin`` (CRS coordinates), or a shifted local frame without CRS.

    ``to_local`` maps CRS coordinates (n, 3) to ENU metres; ``to_crs`` maps back.
    Plan points (Z NaN) are mapped at the origin's height and keep Z = NaN.
    """

    crs: object
    origin: np.ndarray  # (3,) CRS coordinates of the ENU origin
    origin_ecef: np.ndarray = field(default_factory=lambda: np.zeros(3))
    enu_from_ecef: np.ndarray = field(default_factory=lambda: np.eye(3))
    origin_lon_lat_h: tuple = (float("nan"), float("nan"), float("nan"))
    # the pyproj transformers to and from ECEF, made on first use (about 10 ms each)
    _transformers: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @classmethod
    def at(cls, crs, origin) -> LocalFrame:
        origin = np.asarray(origin, dtype=float).copy()
        if not np.isfinite(origin[2]):
            origin[2] = 0.0
        if crs is None:
            return cls(None, origin)
        from pyproj import CRS, Transformer

        geo = Transformer.from_crs(crs.to_3d(), CRS("EPSG:4979"), always_xy=True)
        lon, lat, h = geo.transform(*origin)
        to_ecef = Transformer.from_crs(crs.to_3d(), CRS("EPSG:4978"), always_xy=True)
        ecef = np.array(to_ecef.transform(*origin))
        lo, la = np.deg2rad(lon), np.deg2rad(lat)
        r = np.array(
            [
                [-np.sin(lo), np.cos(lo), 0.0],
                [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
                [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)],
            ]
        )
        frame = cls(crs, origin, ecef, r, (float(lon), float(lat), float(h)))
        frame._transformers[False] = to_ecef
        return frame

    def _transformer(self, inverse: bool):
        tf = self._transformers.get(inverse)
        if tf is None:
            from pyproj import CRS, Transformer

            a, b = self.crs.to_3d(), CRS("EPSG:4978")
            tf = Transformer.from_crs(b, a, always_xy=True) if inverse else Transformer.from_crs(a, b, always_xy=True)
            self._transformers[inverse] = tf
        return tf

    def to_local(self, xyz) -> np.ndarray:
        xyz = np.atleast_2d(np.asarray(xyz, dtype=float))
        plan = ~np.isfinite(xyz[:, 2])
        src = xyz.copy()
        src[plan, 2] = self.origin[2]
        if self.crs is None:
            out = src - self.origin
        else:
            e = np.column_stack(self._transformer(False).transform(src[:, 0], src[:, 1], src[:, 2]))
            out = (e - self.origin_ecef) @ self.enu_from_ecef.T
        out[plan, 2] = np.nan
        return out

    def to_crs(self, enu) -> np.ndarray:
        enu = np.atleast_2d(np.asarray(enu, dtype=float))
        if self.crs is None:
            return enu + self.origin
        e = enu @ self.enu_from_ecef + self.origin_ecef
        return np.column_stack(self._transformer(True).transform(e[:, 0], e[:, 1], e[:, 2]))

    def describe(self) -> dict:
        return {
            "kind": "local (no CRS)" if self.crs is None else "topocentric ENU at the control centroid",
            "crs": None if self.crs is None else self.crs.to_string(),
            "origin_crs": self.origin.tolist(),
            "origin_lon_lat_h": list(self.origin_lon_lat_h),
            "axes": "X east, Y north, Z up (metres)",
        }


# ---------------------------------------------------------------- readers


def _text(src) -> tuple[str, str]:
    """(text, name) of a path or an open text file."""
    if hasattr(src, "read"):
        return src.read(), getattr(src, "name", "<stream>")
    path = Path(src)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise AdapterError(f"cannot be read ({exc.strerror})", str(path)) from exc
    try:
        return raw.decode("utf-8-sig"), str(path)
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise AdapterError(f"not a UTF-8 text file ({exc.reason})", str(path), line) from None


_LINE_END = re.compile(r"\r\n|\r|\n")


def _lines(text: str) -> list[str]:
    """Lines as editors count them (\\n, \\r\\n or \\r; not the other Unicode breaks of ``splitlines``)."""
    rows = _LINE_END.split(text)
    return rows[:-1] if rows and rows[-1] == "" else rows


def _odm_lines(text: str) -> tuple[tuple[int, str] | None, list[tuple[int, list[str]]]]:
    """(header, data) of a file in ODM's text layout (``#`` starts a comment, blank lines are skipped).

    ``header``: (line, text) of the first line, the CRS (None when there is none); ``data``: (line, blank-separated
    fields) of every later line.
    """
    header, data = None, []
    for n, raw in enumerate(_lines(text), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if header is None:
            header = (n, line)
            continue
        data.append((n, line.split()))
    return header, data


def _num(tok: str, path: str, line: int, what: str) -> float:
    try:
        if not tok.isascii() or "_" in tok:  # float() would take "١٢" and "1_000"
            raise ValueError
        v = float(tok)
    except ValueError:
        raise AdapterError(f"{what}: expected a number, got {tok!r}", path, line) from None
    return v


def _assemble(names, pts, sig, marks, crs, plan_only, path, mark_path="") -> GroundControl:
    index = {n: i for i, n in enumerate(names)}
    mi = np.array([m[0] for m in marks], dtype=object)
    mp = np.array([index[m[1]] for m in marks], dtype=np.int64)
    muv = np.array([m[2] for m in marks], dtype=float).reshape(-1, 2)
    ml = np.array([m[3] for m in marks], dtype=np.int64)
    return GroundControl(
        names=list(names),
        xyz=np.array(pts, dtype=float).reshape(-1, 3),
        sigma=np.array(sig, dtype=float).reshape(-1, 3),
        mark_image=mi,
        mark_point=mp,
        mark_uv=muv,
        mark_line=ml,
        crs=crs,
        plan_only=plan_only,
        source=path,
        mark_source=mark_path if mark_path != path else "",
    )


def _check_marks(marks, path: str) -> None:
    """One mark per target and image: a second one is a copy or a mistake."""
    seen = {}
    for image, name, _, n in marks:
        key = (name, image)
        if key in seen:
            raise AdapterError(
                f"target {name!r} is marked twice on image {image} (first on line {seen[key]}); keep one of the lines",
                path,
                n,
            )
        seen[key] = n


def read_gcp_list(src) -> GroundControl:
    """Read an ODM ``gcp_list.txt`` (see the module docstring)."""
    text, path = _text(src)
    header, data = _odm_lines(text)
    rows = []
    for n, tok in data:
        if len(tok) < 6:
            raise AdapterError(
                f"expected 'geo_x geo_y geo_z im_x im_y image_name [gcp_name]', got {len(tok)} fields", path, n
            )
        vals = [_num(t, path, n, f"column {k + 1}") for k, t in enumerate(tok[:5])]
        if not np.all(np.isfinite(vals)):
            raise AdapterError("NaN or inf is not allowed", path, n)
        rows.append((n, vals, tok[5], tok[6] if len(tok) > 6 else None))
    if header is None:
        raise AdapterError("is empty; the first line must name the CRS (e.g. EPSG:32611)", path)
    crs, to_wgs84 = _parse_crs_to_wgs84(header[1], path, header[0])
    if not rows:
        raise AdapterError("holds a CRS line but no marks", path)
    z = np.array([r[1][2] for r in rows])
    plan_only = bool(np.all(z == 0.0))
    if plan_only:
        log.warning(
            "%s: every Z is 0.0, so the heights were not measured; the targets are used as plan "
            "(X, Y) control and plan check points only",
            path,
        )
    names: list[str] = []
    pts: dict[str, tuple] = {}
    marks = []
    by_coord: dict[tuple, str] = {}
    for n, vals, image, name in rows:
        xyz = (vals[0], vals[1], np.nan if plan_only else vals[2])
        if name is None:
            key = tuple(vals[:3])
            name = by_coord.setdefault(key, f"gcp{len(by_coord) + 1:02d}")
        if name in pts:
            old = pts[name]
            same = np.allclose(np.nan_to_num(old[0]), np.nan_to_num(xyz), rtol=0, atol=1e-6)
            if not same:
                raise AdapterError(
                    f"target {name!r} has coordinates {xyz[:3]} here but {old[0]} on line {old[1]}; "
                    "one target must have one set of coordinates",
                    path,
                    n,
                )
        else:
            pts[name] = (xyz, n)
            names.append(name)
        marks.append((image, name, (vals[3], vals[4]), n))
    _check_marks(marks, path)
    _check_coordinates(crs, [pts[k][0] for k in names], [pts[k][1] for k in names], path, to_wgs84)
    return _assemble(names, [pts[k][0] for k in names], np.full((len(names), 3), np.nan), marks, crs, plan_only, path)


def _csv_rows(text: str, path: str):
    """(line, stripped fields) of the data rows; ``line`` is where the row starts."""
    sample = text[:2048]
    delim = ";" if sample.count(";") > sample.count(",") else ","
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delim, strict=True)
    n = 1
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            raise AdapterError(f"not valid CSV ({exc})", path, reader.line_num or n) from None
        row = [c.strip() for c in row]
        start, n = n, reader.line_num + 1
        if not row or not any(row) or row[0].startswith("#"):
            continue
        yield start, row


def _is_header(row, numeric_cols) -> bool:
    """A header has a non-number in every numeric column (a data row with one typo is not a header)."""
    for k in numeric_cols:
        if k >= len(row) or not row[k]:
            return False
        try:
            float(row[k])
            return False
        except ValueError:
            pass
    return True


def _named_csv_rows(text: str, path: str, layout: str, unnamed: str, twice: str, seen: dict):
    """(line, name, fields) of the rows of a CSV ``layout`` of 4 to 6 fields, the name first; a header is skipped.

    ``seen`` (name → line) is filled as the rows come. ``unnamed``: the message for a row without a name;
    ``twice``: for a name met again (a format string of ``name`` and ``first``, the line it was first on).
    """
    for k, (n, row) in enumerate(_csv_rows(text, path)):
        if k == 0 and _is_header(row, (1, 2)):
            continue
        if not 4 <= len(row) <= 6:
            raise AdapterError(f"expected '{layout}', got {len(row)} fields", path, n)
        name = row[0]
        if not name:
            raise AdapterError(unnamed, path, n)
        if name in seen:
            raise AdapterError(twice.format(name=name, first=seen[name]), path, n)
        seen[name] = n
        yield n, name, row


def read_gcp_csv(points, marks, crs=None) -> GroundControl:
    """Read CSV control: points ``name, X, Y, Z[, sigma_xy[, sigma_z]]`` and marks ``image, name, u, v``.

    ``crs``: a pyproj CRS, a string for ``parse_crs``, or None for local Cartesian coordinates.
    """
    if isinstance(crs, str):
        crs = parse_crs(crs)
    text, path = _text(points)
    names, pts, sig = [], [], []
    seen = {}
    rows = _named_csv_rows(
        text,
        path,
        "name, X, Y, Z[, sigma_xy[, sigma_z]]",
        "a point needs a name in the first column",
        "point {name!r} is listed twice (first on line {first})",
        seen,
    )
    for n, name, row in rows:
        x = _num(row[1], path, n, "X")
        y = _num(row[2], path, n, "Y")
        z = np.nan if row[3] == "" else _num(row[3], path, n, "Z")
        if not (np.isfinite(x) and np.isfinite(y)):
            raise AdapterError(f"point {name!r}: X and Y must be finite", path, n)
        if np.isinf(z):
            raise AdapterError(f"point {name!r}: Z must be finite (leave it empty for a plan point)", path, n)
        s = [np.nan, np.nan, np.nan]
        if len(row) >= 5 and row[4]:
            s[0] = s[1] = s[2] = _num(row[4], path, n, "sigma")
        if len(row) == 6 and row[5]:
            s[2] = _num(row[5], path, n, "sigma_z")
        if any(v < 0 for v in s if np.isfinite(v)):
            raise AdapterError(f"point {name!r}: σ must be ≥ 0", path, n)
        names.append(name)
        pts.append((x, y, z))
        sig.append(s)
    if not names:
        raise AdapterError("holds no control points", path)
    _check_coordinates(crs, pts, [seen[k] for k in names], path)
    mtext, mpath = _text(marks)
    mk = []
    for k, (n, row) in enumerate(_csv_rows(mtext, mpath)):
        if k == 0 and _is_header(row, (2, 3)):
            continue
        if len(row) != 4:
            raise AdapterError(f"expected 'image, name, u, v', got {len(row)} fields", mpath, n)
        if not row[0]:
            raise AdapterError("a mark needs the image name in the first column", mpath, n)
        if row[1] not in seen:
            raise AdapterError(f"mark of unknown point {row[1]!r}; it is not in {path}", mpath, n)
        u, v = _num(row[2], mpath, n, "u"), _num(row[3], mpath, n, "v")
        if not (np.isfinite(u) and np.isfinite(v)):
            raise AdapterError(f"mark of {row[1]!r}: u and v must be finite pixel coordinates", mpath, n)
        mk.append((row[0], row[1], (u, v), n))
    _check_marks(mk, mpath)
    plan_only = bool(np.all(~np.isfinite(np.array(pts)[:, 2])))
    return _assemble(names, pts, sig, mk, crs, plan_only, path, mpath)


def read_ground_control(path, marks=None, crs=None) -> GroundControl:
    """``gcp_list.txt`` unless ``marks`` (a CSV of marks) is given, then the CSV pair."""
    if marks is not None:
        return read_gcp_csv(path, marks, crs)
    if crs is not None:
        raise OptionsError("--crs applies to CSV control only; a gcp_list.txt names its CRS on its first line")
    if str(path).lower().endswith(".csv"):
        raise OptionsError(f"{path} looks like CSV points: give the marks CSV too (--gcp-marks FILE)")
    return read_gcp_list(path)


def split_check(gc: GroundControl, names=None, fraction: float | None = None, seed: int = 0) -> np.ndarray:
    """Boolean mask (n,) of the targets used as check points.

    ``names``: explicit list; ``fraction``: that share of the targets, drawn with
    a seeded generator (at least one, and at least three targets left as control).
    """
    mask = np.zeros(gc.n, bool)
    if names:
        mask[gc.index(list(names))] = True
    elif fraction:
        if not 0.0 < fraction < 1.0:
            raise OptionsError(f"--check-fraction must be in (0, 1), got {fraction}")
        k = int(min(max(1, round(fraction * gc.n)), max(gc.n - 3, 0)))
        if k < 1:
            raise OptionsError(f"{gc.n} targets are too few to set some aside as check points")
        mask[np.random.default_rng(seed).permutation(gc.n)[:k]] = True
    return mask
