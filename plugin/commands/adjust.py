"""orthoap adjust: adjust a block with an AP set and write the statistics as JSON."""

from __future__ import annotations

import argparse

from orthoap.adjustment import AdjustOptions, adjust
from orthoap.block import with_ap_set
from orthoap.results import result_to_dict, write_json

from .inputs import add_input_arguments, load_input

NAME = "adjust"
HELP = "self-calibrating bundle block adjustment of a block (frame-measurement folder or model)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_input_arguments(p)
    p.add_argument("--ap", default="none", help="AP set: none, ebner12, grun44")
    p.add_argument("--base", type=float, default=None, help="image base b in image units (default: the camera's)")
    p.add_argument("--interior", action="store_true", help="also refine c, x0, y0 per camera")
    p.add_argument("--max-iterations", type=int, default=AdjustOptions().max_iterations)
    p.add_argument("--solver", choices=["auto", "dense", "sparse"], default="auto")
    p.add_argument("--alpha", type=float, default=0.05, help="significance level of the AP t-tests")
    p.add_argument("--json", default=None, help="write the result as JSON here")


def summary_lines(d: dict) -> list[str]:
    u = d["units"]
    s0 = f"{d['sigma0_um']:.2f} µm" if d.get("sigma0_um") is not None else f"{d['sigma0']:.4g} {u['sigma0']}"
    lines = [
        f"{d['message']} after {d['iterations']} iterations",
        f"AP set {d['ap_set']}: sigma0 {s0}, redundancy {d['redundancy']}",
    ]
    r = d["check"]["rmse"]
    if d["check"]["n"]:
        lines.append(
            f"check points ({d['check']['n']}): RMSE X {r['x']:.4f}  Y {r['y']:.4f}  Z {r['z']:.4f} {u['ground']}"
        )
    sig = [a["name"] for a in d["ap"] if a["significant"]]
    if d["ap"]:
        lines.append(f"significant APs (alpha {d.get('alpha', 0.05)}): {', '.join(sig) or 'none'}")
    ts = d["ts"]
    lines.append(f"TS test: x {ts['x']:.2f}  y {ts['y']:.2f}  all {ts['all']:.2f} (> 1: systematic error)")
    return lines


def run(a: argparse.Namespace) -> int:
    block = with_ap_set(load_input(a), a.ap, a.base)
    res = adjust(block, AdjustOptions(refine_interior=a.interior, max_iterations=a.max_iterations, solver=a.solver))
    d = result_to_dict(res, alpha=a.alpha, extra={"alpha": a.alpha, "input": str(a.input)})
    if a.json:
        write_json(d, a.json)
    print("\n".join(summary_lines(d)))
    return 0 if res.success else 1
