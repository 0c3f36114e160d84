"""Bad input: every kind tried here gives a clear message and the documented exit code.

Each row of CASES is a test, and docs/robustness.md is this table as run:
``python tests/test_robustness.py`` rewrites it, and a test checks it is current.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import sys
from pathlib import Path

import pytest

from orthoap import SimulationSpec, simulate_block
from orthoap.adapters.frame import write_frame_block
from orthoap.cli import main

DOC = Path(__file__).resolve().parent.parent / "docs" / "robustness.md"


def _block(tmp: Path, **spec) -> Path:
    folder = tmp / "blk"
    sim = simulate_block(SimulationSpec(**{"strips": 2, "photos": 5, "noise_um": 3.0, "seed": 1, **spec}))
    write_frame_block(sim.block, folder)
    return folder


def _edit(path: Path, line: int, text: str | None) -> None:
    rows = path.read_text().splitlines()
    if text is None:
        del rows[line - 1]
    else:
        rows[line - 1] = text
    path.write_text("\n".join(rows) + "\n")


def _first_data_line(path: Path) -> tuple[int, list[str]]:
    for n, row in enumerate(path.read_text().splitlines(), start=1):
        if row.strip() and not row.startswith("#"):
            return n, row.split()
    raise AssertionError(path)


def _replace_field(folder: Path, name: str, index: int, value: str) -> None:
    n, tok = _first_data_line(folder / name)
    tok[index] = value
    _edit(folder / name, n, " ".join(tok))


def _adjust(folder: Path, *extra: str) -> list[str]:
    return ["adjust", str(folder), "--ap", "ebner12", *extra]


def c_missing_folder(t):
    return ["adjust", str(t / "nowhere")]


def c_no_manifest(t):
    f = _block(t)
    (f / "block.txt").unlink()
    return _adjust(f)


def c_bad_version(t):
    f = _block(t)
    _edit(f / "block.txt", 2, "format orthoap-frame 7")
    return _adjust(f)


def c_unknown_key(t):
    f = _block(t)
    (f / "block.txt").write_text((f / "block.txt").read_text() + "pixel_size 0.004\n")
    return _adjust(f)


def c_bad_units(t):
    f = _block(t)
    _edit(f / "block.txt", 3, "image_units inch")
    return _adjust(f)


def c_no_cameras(t):
    f = _block(t)
    (f / "cameras.txt").unlink()
    return _adjust(f)


def c_negative_focal(t):
    f = _block(t)
    _replace_field(f, "cameras.txt", 1, "-150")
    return _adjust(f)


def c_unknown_ap_in_camera(t):
    f = _block(t)
    _replace_field(f, "cameras.txt", 7, "brown5")
    return _adjust(f)


def c_photo_fields(t):
    f = _block(t)
    n, tok = _first_data_line(f / "photos.txt")
    _edit(f / "photos.txt", n, " ".join(tok[:5]))
    return _adjust(f)


def c_photo_unknown_camera(t):
    f = _block(t)
    _replace_field(f, "photos.txt", 1, "cam9")
    return _adjust(f)


def c_duplicate_photo(t):
    f = _block(t)
    p = f / "photos.txt"
    n, tok = _first_data_line(p)
    p.write_text(p.read_text() + " ".join(tok) + "\n")
    return _adjust(f)


def c_nan_orientation(t):
    f = _block(t)
    _replace_field(f, "photos.txt", 4, "nan")
    return _adjust(f)


def c_inf_image_coordinate(t):
    f = _block(t)
    _replace_field(f, "image_coords.txt", 2, "inf")
    return _adjust(f)


def c_text_coordinate(t):
    f = _block(t)
    _replace_field(f, "image_coords.txt", 3, "12,5")
    return _adjust(f)


def c_coordinate_unknown_photo(t):
    f = _block(t)
    _replace_field(f, "image_coords.txt", 0, "9999")
    return _adjust(f)


def c_point_twice_in_photo(t):
    f = _block(t)
    p = f / "image_coords.txt"
    n, tok = _first_data_line(p)
    p.write_text(p.read_text() + " ".join(tok) + "\n")
    return _adjust(f)


def c_negative_sigma(t):
    f = _block(t)
    _replace_field(f, "image_coords.txt", 4, "-0.003")
    return _adjust(f)


def c_bad_control_kind(t):
    f = _block(t)
    _replace_field(f, "control.txt", 1, "corner")
    return _adjust(f)


def c_control_not_measured(t):
    f = _block(t)
    p = f / "control.txt"
    p.write_text(p.read_text() + "GHOST full 1 2 3 0 0\n")
    return _adjust(f)


def c_duplicate_control(t):
    f = _block(t)
    p = f / "control.txt"
    n, tok = _first_data_line(p)
    p.write_text(p.read_text() + " ".join(tok) + "\n")
    return _adjust(f)


def c_negative_control_sigma(t):
    f = _block(t)
    _replace_field(f, "control.txt", 5, "-1")
    return _adjust(f)


def c_control_is_check(t):
    f = _block(t)
    n, tok = _first_data_line(f / "control.txt")
    p = f / "check.txt"
    p.write_text(p.read_text() + f"{tok[0]} {tok[2]} {tok[3]} {tok[4]}\n")
    return _adjust(f)


def c_zero_prior_sigma(t):
    f = _block(t)
    n, tok = _first_data_line(f / "photos.txt")
    (f / "priors.txt").write_text(f"{tok[0]} {tok[2]} {tok[3]} {tok[4]} 0 0 0\n")
    return _adjust(f)


def c_single_ray_point(t):
    f = _block(t)
    p = f / "image_coords.txt"
    n, tok = _first_data_line(p)
    p.write_text(p.read_text() + f"{tok[0]} LONELY 1.0 2.0 0.003 0.003\n")
    return _adjust(f)


def c_image_too_few_points(t):
    f = _block(t)
    p = f / "image_coords.txt"
    n, tok = _first_data_line(f / "photos.txt")
    p.write_text(p.read_text() + "NEW1 P00001 1.0 2.0\n")
    (f / "photos.txt").write_text((f / "photos.txt").read_text() + "NEW1 " + " ".join(tok[1:]) + "\n")
    return _adjust(f)


def c_too_little_control(t):
    f = _block(t)
    rows = [r for r in (f / "control.txt").read_text().splitlines() if r.startswith("#")]
    first = _first_data_line(f / "control.txt")[1]
    (f / "control.txt").write_text("\n".join(rows + [" ".join(first)]) + "\n")
    return _adjust(f)


def c_control_on_a_line(t):
    f = _block(t)
    rows = (f / "control.txt").read_text().splitlines()
    data = [r.split() for r in rows if r.strip() and not r.startswith("#")]
    x_chain = next(float(r[2]) for r in data if r[1] == "height")  # a height chain across the strips
    keep = [" ".join(r) for r in data if abs(float(r[2]) - x_chain) < 1.0]
    (f / "control.txt").write_text("\n".join(keep) + "\n")
    return _adjust(f)


def c_undeterminable_parameters(t):
    f = _block(t, relief_m=0.0, noise_um=0.0)
    return ["adjust", str(f), "--ap", "none", "--interior"]


def c_not_utf8(t):
    f = _block(t)
    (f / "check.txt").write_bytes(b"P00001 \xff\xfe 1 2\n")
    return _adjust(f)


def c_unknown_ap_set(t):
    return ["adjust", str(_block(t)), "--ap", "ebner13"]


def c_bad_inject(t):
    return ["simulate", "--out", str(t / "s"), "--inject", "b3:20"]


def c_unknown_inject_name(t):
    return ["simulate", "--out", str(t / "s"), "--inject", "b13=20"]


def c_bad_iterations(t):
    return _adjust(_block(t), "--max-iterations", "0")


def c_bad_alpha(t):
    return _adjust(_block(t), "--alpha", "1.5")


def c_report_not_json(t):
    (t / "r.json").write_text("{oops")
    return ["report", str(t / "r.json"), "--out", str(t / "rep")]


def c_report_wrong_schema(t):
    (t / "r.json").write_text(json.dumps({"schema_version": "1.0", "sigma0": "small"}))
    return ["report", str(t / "r.json"), "--out", str(t / "rep")]


def c_unknown_command(t):
    return ["adjustify", str(t)]


def c_not_converged(t):
    return _adjust(_block(t), "--max-iterations", "1", "--json", str(t / "out.json"))


# (builder, what was tried, exit code, a regular expression the message must match)
CASES = [
    (c_missing_folder, "input folder does not exist", 2, r"nowhere: is neither a frame-measurement folder"),
    (c_no_manifest, "block.txt missing", 2, r"is neither a frame-measurement folder"),
    (c_bad_version, "unsupported format version", 2, r"block.txt, line 2: unsupported format"),
    (c_unknown_key, "unknown key in block.txt", 2, r"unknown key 'pixel_size'"),
    (c_bad_units, "unknown image units", 2, r"image_units must be mm, um or px"),
    (c_no_cameras, "cameras.txt missing", 2, r"cameras.txt: cannot be read"),
    (c_negative_focal, "negative principal distance", 2, r"cameras.txt, line \d+: camera 'cam1': .*positive"),
    (c_unknown_ap_in_camera, "unknown AP set in cameras.txt", 2, r"cameras.txt, line \d+: unknown AP set 'brown5'"),
    (c_photo_fields, "photo line with too few fields", 2, r"photos.txt, line \d+: expected 'photo_id camera_id"),
    (c_photo_unknown_camera, "photo of an unknown camera", 2, r"photos.txt, line \d+: photo \S+: camera 'cam9'"),
    (c_duplicate_photo, "duplicate photo id", 2, r"photos.txt, line \d+: photo '\S+' is listed twice"),
    (c_nan_orientation, "NaN in the orientation", 2, r"photos.txt, line \d+: photo: NaN or inf"),
    (c_inf_image_coordinate, "inf image coordinate", 2, r"image_coords.txt, line \d+: .*NaN or inf"),
    (c_text_coordinate, "non-numeric image coordinate", 2, r"image_coords.txt, line \d+: .*expected numbers"),
    (c_coordinate_unknown_photo, "coordinates of an unknown photo", 2, r"photo '9999' is not in photos.txt"),
    (c_point_twice_in_photo, "point measured twice in a photo", 2, r"is measured twice in photo"),
    (c_negative_sigma, "negative image σ", 2, r"image_coords.txt, line \d+: σ of image coordinates must be positive"),
    (c_bad_control_kind, "unknown control kind", 2, r"control.txt, line \d+: kind must be one of"),
    (c_control_not_measured, "control point measured in no image", 2, r"point 'GHOST' is not measured in any image"),
    (c_duplicate_control, "duplicate control point", 2, r"control.txt, line \d+: point '\S+' is listed twice"),
    (c_negative_control_sigma, "negative control σ", 2, r"control.txt, line \d+: control σ must be ≥ 0"),
    (c_control_is_check, "point both control and check", 2, r"both control and check points"),
    (c_zero_prior_sigma, "GNSS prior with σ = 0", 2, r"priors.txt, line 1: prior σ must be positive"),
    (c_single_ray_point, "point seen in one image only", 2, r"seen in fewer than two images .*LONELY"),
    (c_image_too_few_points, "image with too few points", 2, r"fewer than 3 measured points .*NEW1 \(1\)"),
    (c_too_little_control, "too few control points for the datum", 2, r"datum not defined: .*where at least"),
    (c_control_on_a_line, "all control on one line", 2, r"datum not defined: .*on one line"),
    (c_undeterminable_parameters, "unknowns the block cannot determine", 2, r"3 unknown\(s\) cannot be determined"),
    (c_not_utf8, "file not UTF-8", 2, r"check.txt: not a UTF-8 text file"),
    (c_unknown_ap_set, "unknown --ap", 2, r"unknown AP set 'ebner13'"),
    (c_bad_inject, "malformed --inject", 2, r"--inject expects NAME=MICRONS"),
    (c_unknown_inject_name, "unknown AP in --inject", 2, r"has no parameter\(s\) \['b13'\]"),
    (c_bad_iterations, "--max-iterations 0", 2, r"max_iterations must be a positive integer"),
    (c_bad_alpha, "--alpha outside (0, 1)", 2, r"alpha and alpha0 must lie in \(0, 1\)"),
    (c_report_not_json, "report of a file that is not JSON", 2, r"r.json, line 1: is not JSON"),
    (c_report_wrong_schema, "report of JSON of another schema", 2, r"does not follow the orthoap result schema"),
    (c_unknown_command, "unknown sub-command", 2, r"invalid choice: 'adjustify'"),
    (c_not_converged, "iteration limit reached", 1, r"QA failed: adjustment did not converge"),
]


def run_case(builder, tmp: Path) -> tuple[int, str]:
    argv = builder(tmp)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["-q", *argv])
    text = (err.getvalue() + out.getvalue()).replace(str(tmp), "<tmp>")
    lines = [ln for ln in text.splitlines() if "error" in ln or "QA failed" in ln] or text.splitlines()[-1:]
    return code, (lines[-1] if lines else "")


@pytest.mark.parametrize("builder,what,code,pattern", CASES, ids=[c[0].__name__[2:] for c in CASES])
def test_bad_input(builder, what, code, pattern, tmp_path):
    got, message = run_case(builder, tmp_path)
    assert got == code, message
    assert re.search(pattern, message), message


def test_at_least_30_kinds():
    assert len(CASES) >= 30


def test_not_converged_json_says_so(tmp_path):
    run_case(c_not_converged, tmp_path)
    d = json.loads((tmp_path / "out.json").read_text())
    assert d["success"] is False and d["status"] == 0 and "maximum number of iterations" in d["message"]


def test_input_never_modified(tmp_path):
    folder = _block(tmp_path)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    assert main(["-q", "adjust", str(folder), "--ap", "ebner12", "--report", str(tmp_path / "rep")]) == 0
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before


def render_table(tmp_root: Path) -> str:
    rows = ["# What orthoap does with bad input", "",
            "Generated by `python tests/test_robustness.py` from the cases of `tests/test_robustness.py`;",
            "each row is a test. Exit codes: 0 success, 1 QA failed or not converged, 2 bad input, 130 interrupted.",
            "", "| # | input tried | exit code | message |", "|---|---|---|---|"]  # fmt: skip
    for i, (builder, what, _, _) in enumerate(CASES, start=1):
        tmp = tmp_root / f"case{i}"
        tmp.mkdir(parents=True)
        code, message = run_case(builder, tmp)
        rows.append(f"| {i} | {what} | {code} | `{message.replace('|', '/')}` |")
    return "\n".join(rows) + "\n"


def test_doc_table_is_current():
    """docs/robustness.md lists every case, with its exit code and a message the case accepts.

    (The exact text may differ between machines, e.g. which unknown of a dependent
    group a pivoted factorisation names; regenerate with ``python tests/test_robustness.py``.)
    """
    assert DOC.exists(), "run: python tests/test_robustness.py"
    rows = [r for r in DOC.read_text(encoding="utf-8").splitlines() if re.match(r"^\| \d+ \|", r)]
    assert len(rows) == len(CASES), "regenerate: python tests/test_robustness.py"
    for row, (_, what, code, pattern) in zip(rows, CASES):
        _, doc_what, doc_code, doc_msg = (c.strip() for c in row.strip().strip("|").split(" | ", 3))
        assert doc_what == what and int(doc_code) == code, row
        assert re.search(pattern, doc_msg.strip("` |")), row


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        DOC.parent.mkdir(exist_ok=True)
        DOC.write_text(render_table(Path(d)), encoding="utf-8")
    print(f"wrote {DOC}", file=sys.stderr)
