"""Bundle adjustment benchmark: orthoap against COLMAP's Ceres bundle adjustment (pycolmap).

One synthetic aerial block per size (dense tie points, about 190 observations
per image, 60 % forward / 30 % side overlap, nadir images, frame camera with
c = 15 000 px on a 23 000 px format, 0.5 px noise), the same observations and
start values for every solver. Every solver runs in a fresh process (spawn), so
that the peak resident memory (VmHWM) is its own.

Solvers
- ``colmap_default``: ``create_default_ceres_bundle_adjuster`` at COLMAP's settings
  (DENSE_SCHUR to 50 images, SPARSE_SCHUR to 1000, ITERATIVE_SCHUR above),
  SIMPLE_RADIAL camera with focal length and k refined (COLMAP's default).
- ``colmap_sparse``: the same with SPARSE_SCHUR forced at every size
  (``ceres.max_num_images_direct_sparse_cpu_solver``); the ratio uses the faster
  of the two.
- ``none``, ``ebner12``, ``grun44``: ``orthoap.adjust`` with that AP set
  (exterior orientation, points and the APs refined; c, x0, y0 constant).

Datum: the control points (a grid of tie points every 4 bases along and every
second strip across) are held constant in both: σ = 0 in orthoap,
``BundleAdjustmentConfig.add_constant_point`` in COLMAP.

Convergence: both stop on the relative cost decrease only.
Ceres: ``function_tolerance = ftol`` (|Δcost| ≤ ftol · cost for the trial step),
``gradient_tolerance = parameter_tolerance = 0``; orthoap: ``ftol`` (relative
cost reduction of the accepted step below ftol), ``step_tol = 0``. Both have
``max_iterations``.

Precision output: COLMAP's ``estimate_ba_covariance`` (pose covariances from the
inverse of the Cholesky factor of the reduced camera matrix, point
covariances conditional on the cameras) against orthoap's covariance step
(``orthoap.covariance``: the normal equations at the solution, the rank check,
Qcc of every orientation and AP unknown as a selected inverse on the pattern
of the factor, and the full 3 × 3 marginal covariance of every point), each
timed alone after the adjustment.

Usage: ``python benchmarks/bench_ba.py --images 200,800,3200 --json OUT.json``
(``--images 50`` is a quick smoke run).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PX_MM = 100.0  # 10 µm pixels
FOCAL_PX = 150.0 * PX_MM
FORMAT_PX = 230.0 * PX_MM
SCALE = 31600.0
RELIEF_M = 500.0
COLMAP_SOLVERS = ("colmap_default", "colmap_sparse")
ORTHOAP_SOLVERS = ("none", "ebner12", "grun44")


# ---------------------------------------------------------------- the block


def flight_plan(n_images: int) -> tuple[int, int]:
    """(strips, photos per strip) with photos ≈ 2 · strips and strips · photos ≥ n_images."""
    strips = max(2, int(round(np.sqrt(n_images / 2.0))))
    return strips, max(3, int(np.ceil(n_images / strips)))


def _terrain(rng: np.random.Generator, size: float):
    """A smooth random height field Z(x, y) in [0, RELIEF_M]."""
    k = rng.uniform(0.5, 2.5, (6, 2)) * 2 * np.pi / size
    ph = rng.uniform(0, 2 * np.pi, 6)

    def z(x, y):
        s = sum(np.sin(k[i, 0] * x + k[i, 1] * y + ph[i]) for i in range(6))
        return RELIEF_M * 0.5 * (1.0 + s / 6.0)

    return z


def _visible(C: np.ndarray, X: np.ndarray, strips: int, photos: int, B: float, A: float):
    """(point, image) index pairs of every point inside an image's format (nadir images)."""
    j0 = np.rint(X[:, 0] / B).astype(int)
    s0 = np.rint(X[:, 1] / A).astype(int)
    dj, ds = np.meshgrid(np.arange(-2, 3), np.arange(-1, 2), indexing="ij")
    j = j0[:, None] + dj.ravel()
    s = s0[:, None] + ds.ravel()
    ok = (j >= 0) & (j < photos) & (s >= 0) & (s < strips)
    pt, cand = np.nonzero(ok)
    img = s[pt, cand] * photos + j[pt, cand]
    d = X[pt] - C[img]
    xy = -FOCAL_PX * d[:, :2] / d[:, 2:3]
    inside = np.all(np.abs(xy) <= FORMAT_PX / 2, axis=1)
    return pt[inside], img[inside], xy[inside]


def _control(X: np.ndarray, B: float, A: float) -> np.ndarray:
    """Tie points nearest to a grid of targets every 4 bases along and 2 strips across."""
    lo, hi = X[:, :2].min(axis=0), X[:, :2].max(axis=0)
    tx = np.append(np.arange(lo[0], hi[0], 4 * B), hi[0])
    ty = np.append(np.arange(lo[1], hi[1], 2 * A), hi[1])
    gx, gy = np.meshgrid(tx, ty, indexing="ij")
    picked = [int(np.argmin(np.linalg.norm(X[:, :2] - t, axis=1))) for t in zip(gx.ravel(), gy.ravel())]
    return np.unique(np.array(picked, np.int64))  # a few hundred targets at most: set-up only


def make_block(n_images: int, points_per_image: int = 190, noise_px: float = 0.5, seed: int = 0):
    """A px block (start values perturbed from the truth) and its control point indices."""
    from orthoap.model.ap import ap_set
    from orthoap.model.block import Block
    from orthoap.model.camera import Camera
    from orthoap.model.geometry import triangulate
    from orthoap.model.rotation import exp_so3

    rng = np.random.default_rng(seed)
    strips, photos = flight_plan(n_images)
    G = FORMAT_PX / FOCAL_PX * 0.15 * SCALE  # ground footprint, m
    H = 0.15 * SCALE
    B, A = 0.4 * G, 0.7 * G
    sj, pj = np.meshgrid(np.arange(strips), np.arange(photos), indexing="ij")
    n = strips * photos
    C = np.column_stack([(pj * B).ravel(), (sj * A).ravel(), np.full(n, H + RELIEF_M / 2)]).astype(float)
    x_hi, y_hi = (photos - 1) * B + G / 2, (strips - 1) * A + G / 2
    m = int(points_per_image * (x_hi + G / 2) * (y_hi + G / 2) / G**2)
    xy = np.column_stack([rng.uniform(-G / 2, x_hi, m), rng.uniform(-G / 2, y_hi, m)])
    X = np.column_stack([xy, _terrain(rng, max(x_hi, y_hi))(xy[:, 0], xy[:, 1])])
    pt, img, obs = _visible(C, X, strips, photos, B, A)
    rays = np.bincount(pt, minlength=m)
    keep = rays >= 2
    new = np.cumsum(keep) - 1
    sel = keep[pt]
    pt, img, obs, X = new[pt[sel]], img[sel], obs[sel], X[keep]
    order = np.lexsort((pt, img))  # image-major, as a COLMAP import
    pt, img, obs = pt[order], img[order], obs[order]
    obs = obs + rng.normal(0, noise_px, obs.shape)
    ctl = _control(X, B, A)
    cam = Camera("cam1", FOCAL_PX, 0.0, 0.0, FORMAT_PX, FORMAT_PX, ap_set("none", 0.4 * FORMAT_PX), units="px")
    R0 = exp_so3(rng.normal(0, np.deg2rad(0.3), (n, 3)))
    C0 = C + rng.normal(0, 10.0, C.shape)
    block = Block(
        cameras=[cam],
        image_ids=np.array([f"{s + 1}{q + 1:03d}" for s, q in zip(sj.ravel(), pj.ravel())], dtype=object),
        image_camera=np.zeros(n, np.int64),
        R=R0,
        C=C0,
        point_ids=np.array([f"p{i + 1}" for i in range(len(X))], dtype=object),
        X=X,
        obs_image=img,
        obs_point=pt,
        obs_xy=obs,
        obs_sigma=np.full(obs.shape, noise_px),
        control_point=ctl,
        control_xyz=X[ctl],
        control_sigma=np.zeros((len(ctl), 3)),
        image_units="px",
        ground_units="m",
    )
    Xs = triangulate(block)
    Xs[ctl] = X[ctl]
    return block.replace(X=Xs)


def save_block(block, path: Path) -> None:
    """The arrays of a benchmark block (one camera, no APs) as .npz."""
    np.savez(
        path,
        R=block.R,
        C=block.C,
        X=block.X,
        obs_image=block.obs_image,
        obs_point=block.obs_point,
        obs_xy=block.obs_xy,
        obs_sigma=block.obs_sigma,
        control_point=block.control_point,
        control_xyz=block.control_xyz,
    )


def load_block(path: Path, aps: str = "none"):
    """The block saved by ``save_block``, with AP set ``aps`` (values zero)."""
    from orthoap.model.ap import ap_set
    from orthoap.model.block import Block
    from orthoap.model.camera import Camera

    d = np.load(path)
    n, m = len(d["C"]), len(d["X"])
    cam = Camera("cam1", FOCAL_PX, 0.0, 0.0, FORMAT_PX, FORMAT_PX, ap_set(aps, 0.4 * FORMAT_PX), units="px")
    return Block(
        cameras=[cam],
        image_ids=np.array([f"i{j}" for j in range(n)], dtype=object),
        image_camera=np.zeros(n, np.int64),
        R=d["R"],
        C=d["C"],
        point_ids=np.array([f"p{i}" for i in range(m)], dtype=object),
        X=d["X"],
        obs_image=d["obs_image"],
        obs_point=d["obs_point"],
        obs_xy=d["obs_xy"],
        obs_sigma=d["obs_sigma"],
        control_point=d["control_point"],
        control_xyz=d["control_xyz"],
        control_sigma=np.zeros((len(d["control_point"]), 3)),
        image_units="px",
        ground_units="m",
    )


def with_colmap_meta(block):
    """The block with the ``meta['colmap']`` bookkeeping that ``reconstruction_from_block`` needs.

    One SIMPLE_RADIAL camera (f = c, principal point at the format centre, k = 0)
    and distortion mode "replace", so that pixel u = x + cx, v = cy − y exactly.
    """
    half = FORMAT_PX / 2
    oi = block.obs_image
    order = np.argsort(oi, kind="stable")
    split = np.searchsorted(oi[order], np.arange(block.n_images + 1))
    p2d = np.empty(block.n_obs, np.int64)
    p2d[order] = np.arange(block.n_obs) - split[oi[order]]
    uv = np.column_stack([block.obs_xy[:, 0] + half, half - block.obs_xy[:, 1]])
    keypoints = [uv[order[split[j] : split[j + 1]]] for j in range(block.n_images)]
    meta = {
        "distortion": "replace",
        "cameras": [
            {
                "camera_id": 1,
                "model": "SIMPLE_RADIAL",
                "width": int(FORMAT_PX),
                "height": int(FORMAT_PX),
                "params": [FOCAL_PX, half, half, 0.0],
            }
        ],
        "image_id": np.arange(1, block.n_images + 1, dtype=np.int64),
        "point3D_id": np.arange(1, block.n_points + 1, dtype=np.int64),
        "point2D_idx": p2d,
        "keypoints": keypoints,
    }
    return block.replace(meta=dict(block.meta, colmap=meta))


# ---------------------------------------------------------------- one solver in one process


def _peak_rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _colmap_options(pycolmap, forced_sparse: bool, ftol: float, max_iter: int):
    opts = pycolmap.BundleAdjustmentOptions()
    opts.print_summary = False
    so = opts.ceres.solver_options
    so.function_tolerance = ftol
    so.gradient_tolerance = 0.0
    so.parameter_tolerance = 0.0
    so.max_num_iterations = max_iter
    if forced_sparse:
        opts.ceres.max_num_images_direct_sparse_cpu_solver = 10**6
    return opts


def run_colmap(path: str, solver: str, ftol: float, max_iter: int, covariance: bool) -> dict:
    """COLMAP's Ceres adjustment of the saved block; wall time of adjuster set-up + solve."""
    import cv2  # noqa: F401  (before pycolmap)
    import pycolmap

    from orthoap.adapters.colmap import reconstruction_from_block

    pycolmap.logging.minloglevel = 2
    block = with_colmap_meta(load_block(Path(path)))
    rec = reconstruction_from_block(block, cameras="original")
    ctl = block.control_point + 1
    n_obs, n_img, n_pt, n_ctl = block.n_obs, block.n_images, block.n_points, len(ctl)
    del block
    opts = _colmap_options(pycolmap, solver == "colmap_sparse", ftol, max_iter)
    cfg = pycolmap.BundleAdjustmentConfig()
    for iid in rec.reg_image_ids():
        cfg.add_image(iid)
    for pid in ctl:
        cfg.add_constant_point(int(pid))
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    ba = pycolmap.create_default_ceres_bundle_adjuster(opts, cfg, rec)
    summary = ba.solve()
    wall = time.perf_counter() - t0
    cs = summary.ceres_summary if hasattr(summary, "ceres_summary") else summary
    cost = float(cs.final_cost)
    n_unk = 6 * n_img + 3 * (n_pt - n_ctl) + 2
    out = {
        "solver": solver,
        "wall_s": wall,
        "iterations": int(cs.num_successful_steps + cs.num_unsuccessful_steps),
        "successful_steps": int(cs.num_successful_steps),
        "sigma0_px": float(np.sqrt(2.0 * cost / (2 * n_obs - n_unk))),
        "termination": str(cs.termination_type),
        "linear_solver": str(cs.linear_solver_type_used),
        "rss_before_mb": rss0,
    }
    out["peak_rss_mb"] = _peak_rss_mb()
    if covariance:
        t0 = time.perf_counter()
        cov = pycolmap.estimate_ba_covariance(pycolmap.BACovarianceOptions(), rec, ba)
        out["covariance_s"] = time.perf_counter() - t0
        out["covariance_ok"] = cov is not None
        out["peak_rss_cov_mb"] = _peak_rss_mb()
    return out


def run_orthoap(path: str, aps: str, ftol: float, max_iter: int, covariance: bool) -> dict:
    """orthoap.adjust of the saved block with AP set ``aps``; wall time of adjust (no covariance)."""
    from orthoap import adjustment
    from orthoap.solve.adjustment import AdjustOptions, adjust

    block = load_block(Path(path), aps)
    opt = AdjustOptions(ftol=ftol, step_tol=0.0, max_iterations=max_iter, covariance=False)
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    res = adjust(block, opt)
    wall = time.perf_counter() - t0
    out = {
        "solver": aps,
        "wall_s": wall,
        "iterations": int(res.iterations),
        "sigma0_px": float(res.sigma0),
        "termination": res.message,
        "n_unknowns_reduced": int(res.layout.n),
        "rss_before_mb": rss0,
    }
    out["peak_rss_mb"] = _peak_rss_mb()
    if covariance:
        t0 = time.perf_counter()
        full = adjustment.covariance(res, opt)
        out["covariance_s"] = time.perf_counter() - t0
        out["covariance_form"] = type(full.cofactors).__name__
        out["covariance_ok"] = bool(np.all(np.isfinite(full.cofactors.diagonal()))) and bool(
            np.all(np.isfinite(full.point_cov))
        )
        out["peak_rss_cov_mb"] = _peak_rss_mb()
    return out


def _child(args: tuple, conn) -> None:
    """Entry point of a spawned process: run one solver, send its result (or the error) back."""
    kind, path, solver, ftol, max_iter, covariance = args
    fn = run_colmap if kind == "colmap" else run_orthoap
    try:
        conn.send(fn(path, solver, ftol, max_iter, covariance))
    except Exception as exc:  # reported in the parent
        conn.send({"error": f"{type(exc).__name__}: {exc}"})
    conn.close()


def in_fresh_process(args: tuple) -> dict:
    """Run one solver in a new spawned interpreter and return its result."""
    ctx = mp.get_context("spawn")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(args, send))
    proc.start()
    send.close()
    try:
        out = recv.recv()
    except EOFError:
        out = {"error": "the solver process died"}
    proc.join()
    if "error" in out:
        raise RuntimeError(f"{args[2]}: {out['error']} (exit code {proc.exitcode})")
    return out


# ---------------------------------------------------------------- the benchmark


def best_of(args: tuple, repeat: int) -> dict:
    """The run with the smallest wall time of ``repeat`` fresh-process runs (peak RSS: the largest)."""
    runs = [in_fresh_process(args) for _ in range(repeat)]
    best = min(runs, key=lambda r: r["wall_s"])
    best = dict(best, wall_all_s=[r["wall_s"] for r in runs], peak_rss_mb=max(r["peak_rss_mb"] for r in runs))
    if "covariance_s" in best:
        best["covariance_s"] = min(r.get("covariance_s", np.inf) for r in runs)
    return best


def bench_size(n_images: int, args, workdir: Path) -> dict:
    """Every solver on one block size."""
    t0 = time.perf_counter()
    block = make_block(n_images, args.points_per_image, args.noise_px, args.seed)
    gen_s = time.perf_counter() - t0
    path = workdir / f"block_{n_images}.npz"
    save_block(block, path)
    info = {
        "images": block.n_images,
        "points": block.n_points,
        "observations": block.n_obs,
        "obs_per_image": block.n_obs / block.n_images,
        "control_points": len(block.control_point),
        "generate_s": gen_s,
    }
    del block
    cov = n_images <= args.covariance_max_images
    runs = {}
    for solver in args.solvers:
        kind = "colmap" if solver in COLMAP_SOLVERS else "orthoap"
        runs[solver] = best_of((kind, str(path), solver, args.ftol, args.max_iterations, cov), args.repeat)
        r = runs[solver]
        print(
            f"  {n_images:5d} {solver:15s} {r['wall_s']:8.2f} s  it {r['iterations']:3d}  "
            f"σ0 {r['sigma0_px']:.4f} px  RSS {r['peak_rss_mb']:7.0f} MB"
            + (f"  cov {r['covariance_s']:.2f} s" if "covariance_s" in r else ""),
            flush=True,
        )
    return {"block": info, "runs": runs, "ratios": ratios(runs)}


def ratios(runs: dict) -> dict:
    """orthoap / COLMAP: time against the faster COLMAP run, peak RSS and covariance time against the smaller."""
    col = [runs[s] for s in COLMAP_SOLVERS if s in runs]
    if not col:
        return {}
    fast = min(col, key=lambda r: r["wall_s"])
    out = {"colmap_reference": fast["solver"]}
    for s in ORTHOAP_SOLVERS:
        if s not in runs:
            continue
        r = runs[s]
        out[s] = {
            "time": r["wall_s"] / fast["wall_s"],
            "peak_rss": r["peak_rss_mb"] / min(c["peak_rss_mb"] for c in col),
        }
        cc = [c["covariance_s"] for c in col if "covariance_s" in c]
        if "covariance_s" in r and cc:
            out[s]["covariance_time"] = r["covariance_s"] / min(cc)
    return out


def scaling(results: list[dict]) -> dict:
    """Fitted exponent a of time ∝ n_images^a (least squares in log-log) per solver."""
    out = {}
    if len(results) < 2:
        return out
    for s in COLMAP_SOLVERS + ORTHOAP_SOLVERS:
        pts = [(r["block"]["images"], r["runs"][s]["wall_s"]) for r in results if s in r["runs"]]
        mem = [(r["block"]["images"], r["runs"][s]["peak_rss_mb"]) for r in results if s in r["runs"]]
        if len(pts) >= 2:
            n, t = np.log(np.array(pts)).T
            _, m = np.log(np.array(mem)).T
            out[s] = {"time_exponent": float(np.polyfit(n, t, 1)[0]), "rss_exponent": float(np.polyfit(n, m, 1)[0])}
    return out


def machine() -> dict:
    """Cores, load and library versions (timings depend on them)."""
    import cv2  # noqa: F401
    import pycolmap
    import scipy

    from orthoap.solve.cholmod import BACKEND as cholmod

    return {
        "cpus": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "pycolmap": pycolmap.__version__,
        "cholmod": cholmod,
        "python": sys.version.split()[0],
    }


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", default="200,800,3200", help="comma-separated block sizes")
    ap.add_argument("--json", default=None, help="write the results here")
    ap.add_argument("--solvers", default=",".join(COLMAP_SOLVERS + ORTHOAP_SOLVERS))
    ap.add_argument("--repeat", type=int, default=1, help="runs per solver and size (best wall time kept)")
    ap.add_argument("--points-per-image", type=int, default=190)
    ap.add_argument("--noise-px", type=float, default=0.5)
    ap.add_argument("--ftol", type=float, default=1e-6, help="relative cost-decrease tolerance for all solvers")
    ap.add_argument("--max-iterations", type=int, default=100)
    ap.add_argument("--covariance-max-images", type=int, default=10**9, help="time covariances up to this size")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    a.images = [int(s) for s in a.images.split(",") if s]
    a.solvers = [s for s in a.solvers.split(",") if s]
    bad = [s for s in a.solvers if s not in COLMAP_SOLVERS + ORTHOAP_SOLVERS]
    if bad:
        ap.error(f"unknown solver(s) {bad}")
    return a


def main(argv=None) -> int:
    args = parse(argv)
    out = {"schema_version": 1, "machine": machine(), "settings": {k: v for k, v in vars(args).items()}, "sizes": []}
    print(f"machine: {out['machine']}", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench_ba_") as tmp:
        for n in args.images:
            out["sizes"].append(bench_size(n, args, Path(tmp)))
    out["scaling"] = scaling(out["sizes"])
    out["machine"]["load_average_end"] = list(os.getloadavg())
    print_table(out)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2, default=float))
    return 0


def print_table(out: dict) -> None:
    """The per-size table and the fitted exponents."""
    print("\nimages  solver          wall_s   iter  sigma0_px  peak_MB  ratio_t  ratio_mem  cov_s  ratio_cov")
    for size in out["sizes"]:
        n = size["block"]["images"]
        for s, r in size["runs"].items():
            q = size["ratios"].get(s, {})
            print(
                f"{n:6d}  {s:14s} {r['wall_s']:7.2f} {r['iterations']:6d}  {r['sigma0_px']:9.4f} "
                f"{r['peak_rss_mb']:8.0f}  {q.get('time', float('nan')):7.2f}  {q.get('peak_rss', float('nan')):9.2f}"
                f"  {r.get('covariance_s', float('nan')):5.2f}  {q.get('covariance_time', float('nan')):9.2f}"
            )
    for s, e in out["scaling"].items():
        print(f"scaling {s:14s} time ∝ n^{e['time_exponent']:.2f}, peak RSS ∝ n^{e['rss_exponent']:.2f}")


if __name__ == "__main__":
    sys.exit(main())
