"""The command-line contract: simulate → adjust → JSON keys; exit codes."""

import json

from orthoap.cli.entry import main


def test_simulate_adjust_json(tmp_path, capsys):
    out = tmp_path / "blk"
    assert main(["simulate", "--out", str(out), "--inject", "b3=20,b8=20", "--seed", "2"]) == 0
    js = tmp_path / "r.json"
    assert main(["adjust", str(out), "--ap", "ebner12", "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    for key in ("sigma0", "units", "redundancy", "iterations", "ap_set", "ap", "check"):
        assert key in d
    assert d["ap_set"] == "ebner12" and len(d["ap"]) == 12
    assert set(d["ap"][0]) >= {"name", "value", "sigma", "t"}
    assert set(d["check"]["rmse"]) == {"x", "y", "z"} and d["check"]["n"] > 0
    b3 = next(a for a in d["ap"] if a["name"] == "b3")
    assert abs(b3["value"] - 0.020) < 3 * b3["sigma"]
    assert d["units"]["image"] == "mm" and d["units"]["ground"] == "m"


def test_bad_input_exit_code_2(tmp_path, capsys):
    assert main(["adjust", str(tmp_path / "missing"), "--ap", "ebner12"]) == 2
    assert "missing" in capsys.readouterr().err
    assert main(["simulate", "--out", str(tmp_path / "x"), "--inject", "b3:20"]) == 2
    assert main(["adjust", str(tmp_path), "--ap", "ebner99"]) == 2


def test_demo_runs(capsys):
    assert main(["demo", "--simulated"]) == 0
    out = capsys.readouterr().out
    assert "sigma0" in out and "ebner12 --select" in out


def test_the_command_turns_numpys_huge_page_advice_off_unless_set():
    """``process_defaults`` (the command's first step) sets NUMPY_MADVISE_HUGEPAGE=0 before numpy is imported;
    a value in the caller's environment wins."""
    import os
    import subprocess
    import sys

    code = (
        "from orthoap.cli.entry import process_defaults; process_defaults(); import numpy; "
        "print(numpy._core.multiarray._get_madvise_hugepage())"
    )
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    for given, expected in ((None, "False"), ("1", "True")):
        e = dict(env) if given is None else dict(env, NUMPY_MADVISE_HUGEPAGE=given)
        out = subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, check=True)
        assert out.stdout.strip() == expected, (given, out.stdout, out.stderr)
