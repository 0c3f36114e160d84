"""Frame-measurement format and PATB files: round trips and clear errors."""

import numpy as np
import pytest

from orthoap import AdapterError, SimulationSpec, adjust, simulate_block, with_ap_set
from orthoap.adapters.frame import read_frame_block, read_patb, write_frame_block


@pytest.fixture(scope="module")
def sim():
    return simulate_block(SimulationSpec(strips=2, photos=5, noise_um=3.0, seed=3, inject={"b3": 20.0}))


def test_round_trip(sim, tmp_path):
    blk = sim.block.replace(
        prior_image=np.array([0, 3]), prior_xyz=sim.truth.C[[0, 3]], prior_sigma=np.full((2, 3), 0.05)
    )
    write_frame_block(blk, tmp_path)
    back = read_frame_block(tmp_path)
    assert back.image_ids.tolist() == blk.image_ids.tolist()
    assert back.n_points == blk.n_points and back.n_obs == blk.n_obs
    pid = {p: i for i, p in enumerate(back.point_ids.tolist())}
    remap = np.array([pid[p] for p in blk.point_ids.tolist()])
    order_a = np.lexsort((remap[blk.obs_point], blk.obs_image))
    order_b = np.lexsort((back.obs_point, back.obs_image))
    assert np.array_equal(remap[blk.obs_point[order_a]], back.obs_point[order_b])
    assert np.array_equal(blk.obs_xy[order_a], back.obs_xy[order_b])
    assert np.array_equal(blk.X, back.X[remap])
    assert np.max(np.abs(blk.R - back.R)) < 1e-14 and np.array_equal(blk.C, back.C)
    assert np.array_equal(blk.control_xyz, back.control_xyz)
    assert np.array_equal(blk.control_sigma, back.control_sigma)
    assert np.array_equal(blk.check_xyz, back.check_xyz)
    assert np.array_equal(blk.prior_xyz, back.prior_xyz)
    # the same adjustment either way
    a = adjust(with_ap_set(blk, "ebner12"))
    b = adjust(with_ap_set(back, "ebner12"))
    assert a.sigma0 == pytest.approx(b.sigma0, rel=1e-9)


def test_points_file_optional(sim, tmp_path):
    write_frame_block(sim.block, tmp_path, points=False)
    back = read_frame_block(tmp_path)
    assert back.n_points == sim.block.n_points
    X = back.X[back.point_index(sim.block.point_ids)]
    assert np.max(np.abs(X - sim.block.X)) < 1e-6  # intersected from the same orientation


def _patb(sim, tmp_path):
    write_frame_block(sim.block, tmp_path)
    blk = sim.block
    lines = []
    for i, pid in enumerate(blk.image_ids):
        lines.append(f"{pid}  0 0")
        for k in np.flatnonzero(blk.obs_image == i):
            x, y = blk.obs_xy[k]
            lines.append(f"{blk.point_ids[blk.obs_point[k]]} {float(x)!r} {float(y)!r}")
        lines.append("-99")
    (tmp_path / "photos.im").write_text("\n".join(lines) + "\n")
    con = [
        f"{blk.point_ids[p]} " + " ".join(repr(float(v)) for v in x) for p, x in zip(blk.control_point, blk.control_xyz)
    ]
    (tmp_path / "points.con").write_text("\n".join(con + ["-99"]) + "\n")


def test_patb(sim, tmp_path):
    _patb(sim, tmp_path)
    blk = read_patb(tmp_path / "photos.im", tmp_path / "points.con", tmp_path)
    assert blk.n_obs == sim.block.n_obs
    assert len(blk.control_point) == len(sim.block.control_point)
    res = adjust(with_ap_set(blk, "none"))
    assert res.success


def test_patb_unterminated_photo(sim, tmp_path):
    _patb(sim, tmp_path)
    text = (tmp_path / "photos.im").read_text().rstrip().rsplit("\n", 1)[0]
    (tmp_path / "photos.im").write_text(text + "\n")
    with pytest.raises(AdapterError, match="not ended by -99"):
        read_patb(tmp_path / "photos.im", tmp_path / "points.con", tmp_path)


@pytest.mark.parametrize(
    "file,line,text,match",
    [
        ("image_coords.txt", 3, "1001 P00001 abc 1.0", "expected numbers"),
        ("image_coords.txt", 3, "9999 P00001 1.0 2.0", "not in photos.txt"),
        ("photos.txt", 2, "1001 nocam 0 0 0 0 0 0", "not in cameras.txt"),
        ("control.txt", 2, "P00001 corner 1 2 3", "kind must be one of"),
        ("image_coords.txt", 3, "1001 P00001 nan 2.0", "NaN or inf"),
    ],
)
def test_bad_lines_name_file_and_line(sim, tmp_path, file, line, text, match):
    write_frame_block(sim.block, tmp_path)
    path = tmp_path / file
    rows = path.read_text().splitlines()
    rows[line - 1] = text
    path.write_text("\n".join(rows) + "\n")
    before = path.read_text()
    with pytest.raises(AdapterError, match=match) as err:
        read_frame_block(tmp_path)
    assert f"{file}, line {line}" in str(err.value)
    assert path.read_text() == before  # the input is never modified


def test_select_keeps_arrays_aligned(sim):
    blk = sim.block.replace(
        meta=dict(sim.block.meta, extra={"per_point": ["tag"], "tag": np.arange(sim.block.n_points)})
    )
    keep = np.ones(blk.n_points, bool)
    keep[blk.control_point[0]] = False
    keep[blk.check_point[:3]] = False
    out = blk.select(points=keep)
    assert out.n_points == blk.n_points - 4
    assert len(out.control_point) == len(blk.control_point) - 1 and len(out.check_point) == len(blk.check_point) - 3
    assert np.array_equal(out.meta["extra"]["tag"], np.flatnonzero(keep))
    assert np.array_equal(out.point_ids[out.obs_point], blk.point_ids[blk.obs_point[keep[blk.obs_point]]])
    assert np.array_equal(out.X[out.control_point], out.control_xyz * 0 + blk.X[blk.control_point[1:]])
