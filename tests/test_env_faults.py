"""Faults of the environment: one line naming the path and the cause, exit code 3, nothing partial left.

The tests run as root (a chmod-ed folder stays writable), so the faults are real devices and kernel
folders (/dev/full, /proc) or injected OSErrors.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

import pytest

from orthoap import EnvironmentFault, OptionsError
from orthoap.atomic import atomic_folder, write_text_atomic
from orthoap.cli.entry import main
from orthoap.memory import check_fits, estimate_peak_bytes, parse_size


@pytest.fixture(scope="module")
def blk(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("envf")
    assert main(["-q", "simulate", "--out", str(tmp / "blk"), "--strips", "2", "--photos", "5", "--seed", "1"]) == 0
    return tmp / "blk"


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err  # one line, no traceback
    return err[0]


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
def test_disk_full_dev_full(blk, capsys):
    assert main(["-q", "adjust", str(blk), "--ap", "ebner12", "--json", "/dev/full"]) == 3
    line = _err_line(capsys)
    assert line.startswith("orthoap adjust: error: /dev/full: cannot write: no space left on the device")
    assert "ENOSPC" in line
    assert stat.S_ISCHR(os.stat("/dev/full").st_mode)  # the device was written in place, not replaced


def test_output_under_proc(blk, capsys):
    target = "/proc/orthoap-no-such-folder/rep"
    assert main(["-q", "adjust", str(blk), "--ap", "none", "--report", target]) == 3
    line = _err_line(capsys)
    assert "/proc/orthoap-no-such-folder" in line and "cannot write" in line
    assert not os.path.exists("/proc/orthoap-no-such-folder")


@pytest.mark.parametrize(
    "code,words",
    [(errno.ENOSPC, "no space left on the device"), (errno.EACCES, "permission denied"),
     (errno.EROFS, "read-only file system"), (errno.EDQUOT, "disk quota exceeded")],
)  # fmt: skip
def test_injected_write_errors_leave_the_old_file(blk, tmp_path, monkeypatch, capsys, code, words):
    out = tmp_path / "r.json"
    out.write_text('{"previous": true}\n')

    def failing_replace(src, dst):
        raise OSError(code, os.strerror(code), str(dst))

    monkeypatch.setattr(os, "replace", failing_replace)
    assert main(["-q", "adjust", str(blk), "--ap", "none", "--json", str(out)]) == 3
    line = _err_line(capsys)
    assert f"{out}: cannot write: {words}" in line
    assert out.read_text() == '{"previous": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]  # no temporary left


def test_injected_full_disk_while_writing(tmp_path, monkeypatch):
    real_fdopen = os.fdopen

    class Full:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.f.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fdopen", lambda fd, mode: Full(real_fdopen(fd, mode)))
    with pytest.raises(EnvironmentFault, match=r"x\.html: cannot write: no space left"):
        write_text_atomic(tmp_path / "x.html", "<html>")
    assert list(tmp_path.iterdir()) == []


def test_model_folder_not_left_half_written(tmp_path, monkeypatch):
    import orthoap.atomic as atomic

    def full(tmp, target):
        raise OSError(errno.ENOSPC, "No space left on device", str(target))

    monkeypatch.setattr(atomic, "_replace_dir", full)
    with pytest.raises(EnvironmentFault, match="no space left"):
        with atomic_folder(tmp_path / "model") as folder:
            (folder / "cameras.bin").write_bytes(b"x" * 100)
    assert list(tmp_path.iterdir()) == []


def test_export_into_proc(tmp_path, capsys):
    from orthoap.adapters.synthetic import synth_project

    s = synth_project(tmp_path, strips=3, photos=5, points_per_image=60)
    code = main(["-q", "export", str(s.model), "--gcp", str(s.gcp), "--ap", "none", "--out", "/proc/orthoap-x"])
    assert code == 3
    assert "/proc/orthoap-x" in _err_line(capsys)


def test_memory_limit_refused(blk, capsys, monkeypatch):
    assert main(["adjust", str(blk), "--ap", "grun44", "--memory-limit", "1M", "-q"]) == 3
    line = _err_line(capsys)
    assert "this block needs about" in line and "more than the memory limit (1.0 MB)" in line
    assert "--max-points" in line and "smaller AP set" in line
    monkeypatch.setenv("ORTHOAP_MEMORY_LIMIT", "2M")
    assert main(["-q", "adjust", str(blk), "--ap", "none"]) == 3
    assert "more than the memory limit (2.0 MB)" in _err_line(capsys)
    monkeypatch.setenv("ORTHOAP_MEMORY_LIMIT", "64G")
    assert main(["-q", "adjust", str(blk), "--ap", "none"]) == 0


def test_memory_available_refused(blk, capsys, monkeypatch):
    import orthoap.memory as memory

    monkeypatch.delenv("ORTHOAP_MEMORY_LIMIT", raising=False)
    monkeypatch.setattr(memory, "available_bytes", lambda: 5 * 1024**2)
    assert main(["-q", "adjust", str(blk), "--ap", "ebner12"]) == 3
    assert "more than the memory available now (5.0 MB)" in _err_line(capsys)


def test_bad_memory_limit_is_bad_input(blk, capsys):
    assert main(["-q", "adjust", str(blk), "--memory-limit", "lots"]) == 2
    assert "--memory-limit expects a positive size" in _err_line(capsys)


def test_memory_estimate_and_sizes():
    assert parse_size("4G") == 4 * 1024**3 and parse_size("800M") == 800 * 1024**2 and parse_size("1000") == 1000
    assert parse_size("1.5GB") == int(1.5 * 1024**3)
    with pytest.raises(OptionsError):
        parse_size("-1G")
    small, big = estimate_peak_bytes(10_000, 3_500, 36, 12), estimate_peak_bytes(176_000, 59_000, 200, 44)
    # measured 34 MB and 812 MB before the compiled loops (memory.py), which add 106 MB once
    assert 30e6 + 106e6 < small < 60e6 + 120e6 and 0.8e9 + 106e6 < big < 1.3e9 + 120e6
    assert check_fits(10_000, 3_500, 36, 12, "1G") == small
    with pytest.raises(EnvironmentFault, match="needs about"):
        check_fits(176_000, 59_000, 200, 44, "500M")


def test_refine_memory_limit(tmp_path):
    import orthoap
    from orthoap.adapters.synthetic import synth_project

    s = synth_project(tmp_path, strips=3, photos=5, points_per_image=60)
    with pytest.raises(EnvironmentFault, match="needs about"):
        orthoap.refine(s.rec, control=str(s.gcp), memory_limit="1M")
