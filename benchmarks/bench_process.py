"""Whole-process benchmark: ``orthoap adjust`` against COLMAP's bundle adjustment, each a separate process.

One simulated drone block per size (``orthoap.adapters.synthetic.drone_project``):
a COLMAP binary model and a ``gcp_list.txt`` with 16 targets, 60 % forward /
30 % side overlap (about 3.5 rays per tie point), about 190 tie observations
per image, 0.5 px noise, no systematic image error and a SIMPLE_RADIAL camera
with k = 0 (so that orthoap's image coordinates are COLMAP's pixels and the
two costs are one objective). Every run is a fresh process, timed by wall
clock, with its peak resident memory from ``os.wait4`` (ru_maxrss).

Rows
- ``orthoap <set>``: ``orthoap adjust MODEL --gcp gcp_list.txt --ap <set> --json OUT``
  at the defaults (variance components, AP ground effects, control fit, TS),
  with the stopping rule set to COLMAP's: ``--ftol 1e-6 --step-sigma-tol 0``;
  ``+report`` rows add ``--report DIR``.
- ``<set>/cholmod``: the same with ``--cholmod-site DIR`` (a folder holding cvxopt or scikit-sparse, for
  example ``pip install --target DIR cvxopt``) first on PYTHONPATH, so that the factorisations are CHOLMOD's
  (the ``cholmod`` extra; not installed by ``pip install .``).
- ``colmap sparse`` / ``colmap default``: ``benchmarks/colmap_ba.py`` (read the
  model with pycolmap, ``create_default_bundle_adjuster`` at COLMAP's settings,
  gauge by two cameras, write the adjusted model), SPARSE_SCHUR forced or
  COLMAP's own choice (ITERATIVE_SCHUR above 1000 images);
  ``function_tolerance = 1e-6``.

One objective: the tie cost ½ Σ ‖v‖² (px²) over the model's tie observations.
COLMAP: recomputed from its written model (pycolmap's projection with the
refined camera; equal to Ceres's final cost). orthoap: from the JSON, the tie
group's σ̂² · r (Σ v² of the final adjustment's tie residuals, px). orthoap's
minimum also fits the control (16 targets, their marks), COLMAP's is free;
the two agree within 0.1 % when both converged.

Usage::

    python benchmarks/bench_process.py --images 800,3200 --repeat 3 --json OUT.json
    python benchmarks/bench_process.py --images 12800 --repeat 1 --rows ebner12,grun44,colmap_sparse
    python benchmarks/bench_process.py --images 100 --repeat 1            # smoke run

Models are cached in ``--workdir`` (default: a ``bench_process`` folder in the
temporary directory), keyed by their spec.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROWS = ("ebner12", "grun44", "ebner12+report", "grun44+report", "ebner12/cholmod", "grun44/cholmod")
ROWS += ("colmap_sparse", "colmap_default")
FTOL = 1e-6


# ---------------------------------------------------------------- the models


def flight_plan(n_images: int) -> tuple[int, int]:
    """(strips, photos per strip) with photos = 2 · strips and strips · photos ≈ n_images."""
    strips = max(2, int(round(np.sqrt(n_images / 2.0))))
    return strips, max(3, int(round(n_images / strips)))


def spec_for(n_images: int, points_per_image: int, noise_px: float, seed: int):
    from orthoap.adapters.synthetic import DroneSpec

    strips, photos = flight_plan(n_images)
    return DroneSpec(
        strips=strips,
        photos=photos,
        forward_overlap=0.6,
        side_overlap=0.3,
        points_per_image=points_per_image,
        distortion=(0.0,),
        noise_px=noise_px,
        prior_sigma_px=noise_px,
        n_targets=16,
        n_control=16,
        relief_m=5.0,
        seed=seed,
    )


def _tiled_observe(original):
    """``synthetic._observe`` run per plan tile of the points on the images near the tile only.

    The generator tests every point against every image (O(points · images): an hour at 12 800
    images). Here the points are cut into plan tiles of one footprint and each tile is tested
    against the images whose projection centre lies within the tile's half diagonal plus the
    footprint's half diagonal (× 1.5: nadir images, tilts of a few degrees). The observations are
    the same; ``drone_project`` sorts them (image-major, then point) before it draws the noise, so
    the model is the same as without tiles (checked at 800 images in ``--check-generator``). Small
    calls (the targets, whose marks keep the generator's order) go to the original.
    """

    def observe(P, C, R, spec, ap_cam, cam, margin: float = 5.0):
        if len(P) < 5000:
            return original(P, C, R, spec, ap_cam, cam, margin)
        H = float(np.median(C[:, 2]) - np.median(P[:, 2]))
        fp = np.array([spec.width, spec.height]) * H / spec.focal_px
        reach = 1.5 * 0.5 * float(np.hypot(*fp))
        tile = fp.min()
        key = np.floor((P[:, :2] - P[:, :2].min(axis=0)) / tile).astype(np.int64)
        tid = key[:, 0] * (key[:, 1].max() + 1) + key[:, 1]
        order = np.argsort(tid, kind="stable")
        starts = np.flatnonzero(np.diff(np.concatenate([[-1], tid[order], [-2]])))
        pm, pi, uv = [], [], []
        for a, b in zip(starts[:-1], starts[1:]):
            rows = order[a:b]
            centre = P[rows, :2].mean(axis=0)
            half = float(np.max(np.linalg.norm(P[rows, :2] - centre, axis=1)))
            near = np.flatnonzero(np.linalg.norm(C[:, :2] - centre, axis=1) <= reach + half)
            if not near.size:
                continue
            try:
                m, n, u = original(P[rows], C[near], R[near], spec, ap_cam, cam, margin)
            except ValueError:  # no observation in this tile (the AP monomials refuse empty input)
                continue
            pm.append(rows[m])
            pi.append(near[n])
            uv.append(u)
        pm, pi, uv = np.concatenate(pm), np.concatenate(pi), np.concatenate(uv).reshape(-1, 2)
        o = np.lexsort((pi, pm))  # the generator's order: point, then image
        return pm[o], pi[o], uv[o]

    return observe


def make_model(n_images: int, workdir: Path, points_per_image: int, noise_px: float, seed: int) -> dict:
    """The model folder, gcp file and counts of one size (generated once, then read from ``workdir``)."""
    strips, photos = flight_plan(n_images)
    key = f"drone_{strips}x{photos}_p{points_per_image}_n{noise_px:g}_s{seed}"
    out = workdir / key
    info_path = out / "info.json"
    if info_path.exists():
        return json.loads(info_path.read_text())
    from unittest import mock

    from orthoap.adapters import synthetic

    t0 = time.perf_counter()
    with mock.patch.object(synthetic, "_observe", _tiled_observe(synthetic._observe)):
        prj = synthetic.drone_project(out, spec_for(n_images, points_per_image, noise_px, seed))
    info = {
        "key": key,
        "model": str(prj.model),
        "gcp": str(prj.gcp),
        "images": len(prj.image_names),
        "points": len(prj.X),
        "observations": int(prj.n_obs),
        "obs_per_image": prj.n_obs / len(prj.image_names),
        "targets": len(prj.target_names),
        "marks": int(prj.n_marks),
        "generate_s": time.perf_counter() - t0,
    }
    info_path.write_text(json.dumps(info, indent=1))
    return info


# ---------------------------------------------------------------- one process


def run_process(argv: list[str], log: Path, timeout: float | None = None, env: dict | None = None) -> dict:
    """Run ``argv``; its wall time (s), peak RSS (MB, ``os.wait4``'s ru_maxrss), exit code and output."""
    with open(log, "w") as err, open(log.with_suffix(".out"), "w") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=env)
        deadline = None if timeout is None else t0 + timeout
        while True:
            pid, status, ru = os.wait4(proc.pid, os.WNOHANG if deadline else 0)
            if pid:
                break
            if time.perf_counter() > deadline:
                proc.kill()
                pid, status, ru = os.wait4(proc.pid, 0)
                break
            time.sleep(0.05)
        wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    timed_out = deadline is not None and time.perf_counter() > deadline
    return {
        "wall_s": wall,
        "peak_rss_mb": ru.ru_maxrss / 1024.0,
        "exit_code": proc.returncode,
        "timed_out": timed_out,
        "stdout": log.with_suffix(".out").read_text(),
        "stderr_tail": log.read_text()[-2000:],
    }


def orthoap_argv(info: dict, aps: str, out: Path, report: bool) -> list[str]:
    exe = [sys.executable, "-m", "orthoap"]
    argv = exe + ["adjust", info["model"], "--gcp", info["gcp"], "--ap", aps, "--json", str(out / "result.json")]
    argv += ["--ftol", str(FTOL), "--step-sigma-tol", "0"]
    return argv + (["--report", str(out / "report")] if report else [])


def colmap_argv(info: dict, solver: str, out: Path) -> list[str]:
    out.mkdir(parents=True, exist_ok=True)
    script = str(HERE / "colmap_ba.py")
    return [sys.executable, script, info["model"], str(out), "--solver", solver, "--ftol", str(FTOL)]


def orthoap_figures(path: Path) -> dict:
    """Tie cost ½ Σ v² (px²) of the final adjustment, σ0, iterations and VCE rounds from the JSON."""
    d = json.loads(path.read_text())
    tie = next(g for g in d["variance_components"] or [] if g["group"] == "tie points")
    rounds = d["vce"]["rounds"]
    return {
        "tie_cost": 0.5 * tie["sigma_hat"] ** 2 * tie["redundancy"],
        "sigma0_px": d["sigma0"],
        "iterations": int(sum(r["iterations"] for r in rounds)) if rounds else int(d["iterations"]),
        "vce_rounds": len(rounds),
        "success": bool(d["success"]),
        "ts_all": d["ts"]["all"],
    }


def colmap_tie_cost(model: Path) -> float:
    """½ Σ ‖reprojection error‖² (px²) of every observation of a 3-D point in a COLMAP model."""
    import cv2  # noqa: F401  (before pycolmap)
    import pycolmap

    rec = pycolmap.Reconstruction(str(model))
    xyz_of = {pid: p.xyz for pid, p in rec.points3D.items()}
    total = 0.0
    for img in rec.images.values():
        pts = [p for p in img.points2D if p.has_point3D()]
        if not pts:
            continue
        uv = np.array([p.xy for p in pts])
        X = np.array([xyz_of[p.point3D_id] for p in pts])
        M = img.cam_from_world().matrix()
        Xc = X @ M[:, :3].T + M[:, 3]
        proj = np.asarray(rec.cameras[img.camera_id].img_from_cam(Xc))
        total += float(np.sum((proj - uv) ** 2))
    return 0.5 * total


# ---------------------------------------------------------------- the benchmark


def run_row(
    info: dict, row: str, repeat: int, workdir: Path, timeout: float | None, cholmod_site: str | None = None
) -> dict:
    """Best of ``repeat`` fresh processes of one row (wall: the smallest; peak RSS: the largest).

    ``<set>/cholmod`` rows run with ``cholmod_site`` (a folder holding cvxopt or scikit-sparse) first on PYTHONPATH.
    """
    env = None
    if row.endswith("/cholmod"):
        if not cholmod_site:
            raise SystemExit(f"row {row} needs --cholmod-site")
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [cholmod_site, os.environ.get("PYTHONPATH")])))
    runs = []
    load = os.getloadavg()[0]
    for k in range(repeat):
        out = workdir / "runs" / f"{info['key']}_{row.replace('/', '_')}_{k}"
        out.mkdir(parents=True, exist_ok=True)
        if row.startswith("colmap"):
            argv = colmap_argv(info, row.split("_", 1)[1], out / "model")
        else:
            aps, _, extra = row.split("/")[0].partition("+")
            argv = orthoap_argv(info, aps, out, extra == "report")
        r = run_process(argv, out / "stderr.log", timeout, env)
        r["argv"] = argv
        r["out"] = str(out)
        runs.append(r)
        ok = r["exit_code"] == 0 and not r["timed_out"]
        print(
            f"  {info['images']:6d} {row:16s} run {k + 1}: {r['wall_s']:8.2f} s  {r['peak_rss_mb']:7.0f} MB"
            + ("" if ok else f"  exit {r['exit_code']}{' (timeout)' if r['timed_out'] else ''}"),
            flush=True,
        )
        if not ok:
            break
    best = min(runs, key=lambda r: r["wall_s"])
    res = {
        "row": row,
        "wall_s": best["wall_s"],
        "wall_all_s": [r["wall_s"] for r in runs],
        "peak_rss_mb": max(r["peak_rss_mb"] for r in runs),
        "exit_code": best["exit_code"],
        "timed_out": best["timed_out"],
        "argv": best["argv"],
        "load_average": load,
    }
    if best["exit_code"] != 0 or best["timed_out"]:
        res["stderr_tail"] = best["stderr_tail"]
        return res
    out = Path(best["out"])
    if row.startswith("colmap"):
        summary = json.loads(best["stdout"].strip().splitlines()[-1])
        res.update(
            iterations=summary["iterations"],
            ceres_final_cost=summary["final_cost"],
            tie_cost=colmap_tie_cost(out / "model"),
            linear_solver=summary["linear_solver"],
            termination=summary["termination"],
            phases_s=summary["phases_s"],
        )
    else:
        res.update(orthoap_figures(out / "result.json"))
    return res


def ratios(runs: dict) -> None:
    """t, RSS and tie cost of every row against ``colmap_sparse`` (in place)."""
    ref = runs.get("colmap_sparse")
    if not ref or "tie_cost" not in ref:
        return
    for r in runs.values():
        r["t_ratio"] = r["wall_s"] / ref["wall_s"]
        r["rss_ratio"] = r["peak_rss_mb"] / ref["peak_rss_mb"]
        if "tie_cost" in r:
            r["cost_vs_colmap"] = r["tie_cost"] / ref["tie_cost"] - 1.0


def machine() -> dict:
    import importlib.util

    import scipy

    return {
        "cpus": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "cholmod": next((m for m in ("sksparse", "cvxopt") if importlib.util.find_spec(m) is not None), None),
        "python": sys.version.split()[0],
        "time": time.strftime("%Y-%m-%d %H:%M"),
    }


def help_time(repeat: int = 5) -> float:
    """Best wall time of ``orthoap --help`` (s)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "orthoap", "--help"], capture_output=True, check=True)
        best = min(best, time.perf_counter() - t0)
    return best


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--images", default="800,3200", help="comma-separated block sizes")
    default_rows = ",".join(r for r in ROWS if not r.endswith("/cholmod"))
    p.add_argument("--rows", default=default_rows, help=f"any of {','.join(ROWS)}")
    p.add_argument("--repeat", type=int, default=3, help="fresh processes per row (best wall time kept)")
    p.add_argument("--colmap-default-max-images", type=int, default=3200, help="run colmap_default up to this size")
    p.add_argument("--report-max-images", type=int, default=3200, help="run the +report rows up to this size")
    p.add_argument("--report-repeat", type=int, default=1, help="fresh processes per +report row")
    p.add_argument("--timeout", type=float, default=None, help="give up a run after this many seconds")
    p.add_argument("--points-per-image", type=int, default=200, help="tie points per footprint (≈ obs per image)")
    p.add_argument("--noise-px", type=float, default=0.5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workdir", default=str(Path(tempfile.gettempdir()) / "bench_process"))
    p.add_argument("--json", default=None, help="write the results here")
    p.add_argument(
        "--cholmod-site", default=None, help="cvxopt / scikit-sparse folder (<set>/cholmod rows)"
    )
    p.add_argument("--merge", default=None, help="print the tables of these result JSONs (comma-separated) only")
    a = p.parse_args(argv)
    a.images = [int(s) for s in a.images.split(",") if s]
    a.rows = [s for s in a.rows.split(",") if s]
    bad = [s for s in a.rows if s not in ROWS]
    if bad:
        p.error(f"unknown row(s) {bad}")
    return a


def scaling(sizes: list[dict]) -> dict:
    """Exponent a of wall time ∝ images^a per row (least squares in log-log over the sizes that have it)."""
    out = {}
    rows = {name for size in sizes for name in size["runs"]}
    for name in sorted(rows):
        pts = [
            (size["block"]["images"], size["runs"][name]["wall_s"])
            for size in sizes
            if name in size["runs"] and size["runs"][name]["exit_code"] == 0
        ]
        if len({n for n, _ in pts}) >= 2:
            x, y = np.log(np.array(pts, float)).T
            out[name] = float(np.polyfit(x, y, 1)[0])
    return out


def main(argv=None) -> int:
    a = parse(argv)
    if a.merge:
        merged = [json.loads(Path(p).read_text()) for p in a.merge.split(",") if p]
        out = {"sizes": sorted((s for m in merged for s in m["sizes"]), key=lambda s: s["block"]["images"])}
        print(table(out))
        print("\n".join(f"scaling {k}: wall ∝ n^{v:.2f}" for k, v in scaling(out["sizes"]).items()))
        return 0
    work = Path(a.workdir)
    work.mkdir(parents=True, exist_ok=True)
    out = {"machine": machine(), "settings": {k: v for k, v in vars(a).items()}, "sizes": []}
    out["help_s"] = help_time()
    print(f"machine: {out['machine']}\northoap --help: {out['help_s']:.3f} s", flush=True)
    for n in a.images:
        info = make_model(n, work, a.points_per_image, a.noise_px, a.seed)
        print(f"block {info['key']}: {info['images']} images, {info['observations']} observations", flush=True)
        runs = {}
        for row in a.rows:
            if row == "colmap_default" and n > a.colmap_default_max_images:
                continue
            if row.endswith("+report") and n > a.report_max_images:
                continue
            repeat = a.report_repeat if row.endswith("+report") else a.repeat
            runs[row] = run_row(info, row, repeat, work, a.timeout, a.cholmod_site)
        ratios(runs)
        out["sizes"].append({"block": info, "load_average": list(os.getloadavg()), "runs": runs})
    out["machine"]["load_average_end"] = list(os.getloadavg())
    print()
    out["scaling"] = scaling(out["sizes"])
    print(table(out))
    print("\n".join(f"scaling {k}: wall ∝ n^{v:.2f}" for k, v in out["scaling"].items()))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


def _f(v, fmt: str) -> str:
    return "" if v is None else format(v, fmt)


def table(out: dict) -> str:
    """The results as a Markdown table."""
    lines = [
        "| images | observations | row | wall s | runs s | peak RSS MB | iterations | tie cost ½Σv² px² "
        "| cost − COLMAP | t / COLMAP | RSS / COLMAP | load |",
        "|---:|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for size in out["sizes"]:
        b = size["block"]
        for name, r in size["runs"].items():
            it = r.get("iterations")
            if "vce_rounds" in r:
                it = f"{it} ({r['vce_rounds']} rounds)"
            cost = r.get("cost_vs_colmap")
            fail = "" if r["exit_code"] == 0 and not r["timed_out"] else " (failed)"
            lines.append(
                f"| {b['images']} | {b['observations']} | {name}{fail} | {r['wall_s']:.2f} | "
                f"{', '.join(f'{w:.1f}' for w in r['wall_all_s'])} | {r['peak_rss_mb']:.0f} | {_f(it, '')} | "
                f"{_f(r.get('tie_cost'), '.1f')} | {'' if cost is None else f'{100 * cost:+.3f} %'} | "
                f"{_f(r.get('t_ratio'), '.2f')} | {_f(r.get('rss_ratio'), '.2f')} | {r['load_average']:.2f} |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
