"""orthoap adjust: adjust a block with an AP set, analyse it, write JSON / HTML, check QA thresholds."""

from __future__ import annotations

import argparse
import logging

from orthoap.errors import OptionsError
from orthoap.quality.vce_options import VCEOptions
from orthoap.solve.adjust_options import AdjustOptions
from orthoap.workflows.analysis_options import AnalysisOptions
from orthoap.workflows.option_defaults import field_defaults

from .inputs import add_input_arguments, is_colmap_input, load_input

NAME = "adjust"
HELP = "self-calibrating bundle block adjustment of a block (frame-measurement folder or model), with its analysis"

log = logging.getLogger("orthoap")


def add_arguments(p: argparse.ArgumentParser) -> None:
    ad, an = AdjustOptions(), field_defaults(AnalysisOptions)
    add_input_arguments(p)
    p.add_argument("--ap", default="none", help="AP set: none, ebner12, grun44, <set>-adaptive, <set>-decorrelated")
    p.add_argument("--base", type=float, default=None, help="image base b in image units (default: the camera's)")
    p.add_argument("--interior", action="store_true", help="also refine c, x0, y0 per camera")
    p.add_argument("--max-iterations", type=int, default=ad.max_iterations)
    p.add_argument("--solver", choices=["auto", "dense", "sparse"], default=ad.solver)
    g = p.add_argument_group("analysis")
    g.add_argument("--alpha", type=float, default=an["alpha"], help="significance level of the AP t- and F-tests")
    g.add_argument(
        "--max-corr", type=float, default=an["max_corr"], help="|rho| above which an AP is flagged as correlated"
    )
    g.add_argument("--f-test", action="append", default=[], help="extra group F-test, e.g. b3,b8 (repeatable)")
    g.add_argument("--ts-k", type=int, default=an["ts_k"], help="sub-areas per side of the TS test")
    g.add_argument("--select", action="store_true", help="backward AP selection (significance and correlation)")
    g.add_argument("--snoop", action="store_true", help="list observations failing Baarda's w-test")
    g.add_argument("--reject", action="store_true", help="data snooping with rejection, then re-adjust")
    g.add_argument("--robust", action="store_true", help="iteratively reweighted (Huber) adjustment")
    g.add_argument("--alpha0", type=float, default=an["alpha0"], help="significance level of the w-test")
    _real_block_arguments(p)
    o = p.add_argument_group("output and QA")
    o.add_argument("--json", default=None, help="write the result as JSON here")
    o.add_argument("--report", default=None, help="write report.json and report.html into this folder")
    o.add_argument("--max-ts", type=float, default=None, help="QA: fail (exit 1) when TS(all) exceeds this")
    o.add_argument("--max-sigma0", type=float, default=None, help="QA: fail when sigma0 (image units) exceeds this")
    o.add_argument("--max-check-rmse", type=float, default=None, help="QA: fail when a check RMSE (ground) exceeds it")


def _real_block_arguments(p: argparse.ArgumentParser) -> None:
    """Stopping rule, variance components, AP relevance and cross-validation (defaults from the options)."""
    ad, an, vce = AdjustOptions(), field_defaults(AnalysisOptions), field_defaults(VCEOptions)
    s = p.add_argument_group("stopping rule (converged when any holds)")
    s.add_argument(
        "--step-sigma-tol",
        type=float,
        default=ad.step_sigma_tol,
        help=f"the last step moved no unknown by more than this fraction of its σ (default {ad.step_sigma_tol})",
    )
    s.add_argument(
        "--ftol",
        type=float,
        default=ad.ftol,
        help=f"relative cost reduction of the last step below this (default {ad.ftol:g})",
    )
    v = p.add_argument_group("weights: variance-component estimation")
    v.add_argument(
        "--vce",
        dest="vce",
        action="store_true",
        default=None,
        help="estimate the σ of the observation groups (default: on for COLMAP models, off for frame blocks)",
    )
    v.add_argument("--no-vce", dest="vce", action="store_false", help="keep the stated σ")
    v.add_argument(
        "--vce-max-rounds",
        type=int,
        default=vce["max_rounds"],
        help=f"re-weighting rounds at most ({vce['max_rounds']})",
    )
    r = p.add_argument_group("practical significance")
    r.add_argument(
        "--min-ground-effect",
        type=float,
        default=None,
        help="--select keeps an AP only if its ground effect (largest RMS component, ground units) is at least "
        f"this (default for COLMAP models: {an['ground_effect_gsd']} x the median ground sample distance)",
    )
    r.add_argument(
        "--ts-negligible",
        type=float,
        default=an["ts_negligible"],
        help=f"TS significant but negligible below this largest sub-area mean, in σ0 ({an['ts_negligible']})",
    )
    r.add_argument(
        "--doming",
        action="store_true",
        help="also fit the dome the APs remove: the tie-point height differences to the same block adjusted "
        "without the APs (or with grun44 when it has none); a second adjustment",
    )
    r.add_argument(
        "--cross-validate",
        nargs="?",
        const="fast",
        default=None,
        choices=["fast", "exact"],
        help="leave-one-out over the control targets: fast (first-order update, default) or exact re-adjustments",
    )


def summary_lines(result: dict) -> list[str]:
    """The lines ``orthoap adjust`` prints of its result dict."""
    from orthoap.report.advice import ts_verdict

    u = result["units"]
    s0 = (
        f"{result['sigma0_um']:.2f} µm"
        if result.get("sigma0_um") is not None
        else f"{result['sigma0']:.4g} {u['sigma0']}"
    )
    lines = [
        f"{result['message']} after {result['iterations']} iterations",
        f"AP set {result['ap_set']}: sigma0 {s0}, redundancy {result['redundancy']}",
    ]
    r = result["check"]["rmse"]
    if result["check"]["n"]:
        n = result["check"]["n"]
        z = "-" if r["z"] is None else f"{r['z']:.4f}"
        lines.append(f"check points ({n}): RMSE X {r['x']:.4f}  Y {r['y']:.4f}  Z {z} {u['ground']}")
    if result["ap"]:
        sig = [a["name"] for a in result["ap"] if a["significant"]]
        alpha = result.get("thresholds", {}).get("alpha", 0.05)
        lines.append(f"significant APs (alpha {alpha}): {', '.join(sig) or 'none'}")
        corr = [
            f"{a['name']}~{a['max_corr_with']} ({a['max_corr']:.2f})"
            for a in result["ap"]
            if a.get("highly_correlated")
        ]
        if corr:
            lines.append("highly correlated: " + ", ".join(corr))
    if result.get("selection"):
        kept = "; ".join(f"{k}: {', '.join(v) or 'none'}" for k, v in result["selection"]["kept"].items())
        lines.append(f"selection kept {kept} after {len(result['selection']['dropped'])} drops")
    bl = result.get("blunders") or {}
    if bl.get("method"):
        lines.append(f"gross errors ({bl['method']}): {len(bl['flagged'])} flagged")
    for c in result.get("control_fit") or []:
        if c.get("ok") is False:
            lines.append(f"control target does not fit: {c.get('message') or c['id']}")
    ts = result["ts"]
    xyz = "  ".join(f"{k} {'-' if ts.get(k) is None else format(ts[k], '.2f')}" for k in ("x", "y", "all"))
    lines.append(f"TS test: {xyz}: {ts_verdict(result)}")
    return lines


def options_from_args(a: argparse.Namespace) -> AnalysisOptions:
    from orthoap.quality.vce import VCEOptions

    groups = tuple(tuple(n.strip() for n in g.split(",") if n.strip()) for g in a.f_test)
    return AnalysisOptions(
        adjust=AdjustOptions(
            refine_interior=a.interior,
            max_iterations=a.max_iterations,
            solver=a.solver,
            step_sigma_tol=a.step_sigma_tol,
            ftol=a.ftol,
        ),
        vce=a.vce,
        vce_options=VCEOptions(max_rounds=a.vce_max_rounds),
        min_ground_effect=a.min_ground_effect,
        ts_negligible=a.ts_negligible,
        cross_validate=a.cross_validate,
        doming=a.doming,
        alpha=a.alpha,
        max_corr=a.max_corr,
        select=a.select,
        snoop=a.snoop,
        reject=a.reject,
        robust=a.robust,
        alpha0=a.alpha0,
        ts_k=a.ts_k,
        f_groups=groups,
        progress=a.select,
    )


def run(a: argparse.Namespace) -> int:
    import dataclasses

    from orthoap.progress import terminal_progress
    from orthoap.report.results import write_json
    from orthoap.workflows.pipeline import QAThresholds, analyse_block

    if a.ts_k < 1:
        raise OptionsError("--ts-k must be at least 1")
    options = options_from_args(a)
    thresholds = QAThresholds(a.max_ts, a.max_sigma0, a.max_check_rmse)
    block = load_input(a)
    if a.max_check_rmse is not None and block.check_point.size == 0:  # a threshold that could never be checked
        how = "give --check NAMES or --check-fraction" if is_colmap_input(a) else "list them in the folder's check.txt"
        raise OptionsError(f"--max-check-rmse needs check points: {how}")
    with terminal_progress("selecting APs", unit="dropped", enabled=bool(options.progress)) as progress:
        options = dataclasses.replace(options, progress=progress if options.progress else False)
        analysis = analyse_block(
            block, a.ap, a.base, options, thresholds, str(a.input), getattr(a, "memory_limit", None)
        )
    result = analysis.to_dict()
    if a.json:
        write_json(result, a.json)
    if a.report:
        from orthoap.report.report_html import write_report  # the HTML kit only when a page is asked for

        _, page = write_report(result, a.report)
        log.info("report written to %s", page)
    print("\n".join(summary_lines(result)))
    for failed in analysis.qa_failed:
        print(f"QA failed: {failed}")
    return 1 if analysis.qa_failed else 0
