"""Mutation runner: plant plausible bugs one at a time and see whether the tests notice.

Usage (from the repository root; not collected by pytest)::

    python tests/mutation/mutate.py                      # every mutation, the default tests
    python tests/mutation/mutate.py --only ebner_b2_sign,f_test_without_1_over_m
    python tests/mutation/mutate.py --tests tests/test_ap.py tests/test_adjustment.py
    python tests/mutation/mutate.py --list               # where each mutation lands, nothing run
    python tests/mutation/mutate.py --source worktree    # the working tree instead of HEAD

Each mutation names a *function* (module, qualified name) and an exact source substring inside that
function, and what to put instead. The function is found with ``ast`` in the named module's file; when
the module has moved (or the function moved to another module), every module of the package is
searched for a function of that qualified name whose body holds the substring. So the list keeps
working when files are reorganised, as long as the function names survive; a mutation whose function
or substring is gone is reported as ``stale``, never silently skipped.

The mutations are applied to a private copy of the source tree (``git archive`` of HEAD by default,
or a copy of the working tree), never to the shared working tree; the package is imported from that
copy through PYTHONPATH (checked before anything runs), without byte-code caches. First the tests run
on the unmutated copy (they must pass), then once per mutation with ``pytest -x -q``. The table gives
each mutation, killed / survived, the seconds it took and the first failing test.
Exit code: 0 when every mutation was killed, 1 when one survived, 2 for bad options or a stale
mutation, 3 when the baseline fails or the copy does not import, 130 when interrupted (SIGINT or
SIGTERM: the running tests are stopped and the private copy removed).
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: package-dir is read with a regular expression
    tomllib = None

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "orthoap"
DEFAULT_TESTS = [
    "tests/test_pinned_ap.py",
    "tests/test_pinned_jacobian.py",
    "tests/test_pinned_statistics.py",
    "tests/test_ap.py",
]


@dataclass(frozen=True)
class Mutation:
    id: str
    module: str  # where the function lives now (searched across the package when it has moved)
    function: str  # qualified name: "f" or "Class.method"
    old: str  # exact source text inside that function
    new: str
    why: str = ""


MUTATIONS = [
    # ---- the seven bugs that passed every test before the pinned tests
    Mutation("ebner_b2_sign", "orthoap.model.ap", "_ebner",
             '("b2", (_ONE, _T, 1), (_T, _ONE, 1))', '("b2", (_ONE, _T, -1), (_T, _ONE, -1))',
             "sign of Ebner b2 in Δx and Δy"),
    Mutation("c_chain_term_blocks", "orthoap.model.collinearity", "jacobian_blocks",
             'd_c = d_c + np.einsum("kab,kb->ka", dd, d_c)', "d_c = d_c",
             "AP chain term dropped from ∂/∂c (block-structured Jacobian)"),
    Mutation("c_chain_term_predict", "orthoap.model.collinearity", "predict",
             'd_io[:, :, 0] += np.einsum("kab,kb->ka", dd, d_io[:, :, 0])', "d_io[:, :, 0] += 0.0",
             "AP chain term dropped from ∂/∂c (generic Jacobian)"),
    Mutation("ap_sigma_times_sqrt2", "orthoap.quality.statistics", "ap_table",
             "sigma = float(res.sigma0 * np.sqrt(diag[i]))", "sigma = float(res.sigma0 * np.sqrt(2 * diag[i]))",
             "AP σ × √2"),
    Mutation("f_test_without_1_over_m", "orthoap.quality.statistics", "f_test",
             "/ (m * res.sigma0**2)", "/ (res.sigma0**2)", "group F without its 1/m"),
    Mutation("t_one_sided_p", "orthoap.quality.statistics", "ap_table",
             "2 * special.stdtr(float(dof), -abs(t))", "special.stdtr(float(dof), -abs(t))", "one-sided p of t"),
    Mutation("snoop_T_with_qvv", "orthoap.quality.blunders", "w_test",
             't = np.einsum("ka,kab,kb->k", v, inv, v)', 't = np.einsum("ka,kab,kb->k", v, q, v)',
             "2-D T with Q_vv instead of Q_vv⁻¹"),
    Mutation("ap_correlations_times_0_8", "orthoap.quality.statistics", "ap_correlations",
             "out[i] = best", "out[i] = (0.8 * best[0], best[1])", "AP correlations × 0.8"),
    # ---- AP functions
    Mutation("ebner_b3_constant", "orthoap.model.ap", "_ebner",
             "sq = np.array([4.0 / 3.0, 0.0, -2.0])", "sq = np.array([2.0 / 3.0, 0.0, -2.0])",
             "Ebner b3/b4: -(2t² - 2/3) instead of -(2t² - 4/3)"),
    Mutation("grun_factor_10_7", "orthoap.model.ap", "_grun", "f = 10.0 / 7.0", "f = 2.0",
             "Grün's shared quadratic pair with Ebner's factor 2 instead of 10/7"),
    Mutation("grun_labels_transposed", "orthoap.model.ap", "_grun",
             'table.append((f"a{j + 1}{i + 1}", (_P[i], _P[j], 1), (z, z, 0)))',
             'table.append((f"a{i + 1}{j + 1}", (_P[i], _P[j], 1), (z, z, 0)))',
             "Grün a_ij labels transposed (a_{i+1,j+1} for P_i(x̄) P_j(ȳ))"),
    Mutation("ap_derivative_without_base", "orthoap.model.collinearity", "ap_delta",
             "cols += [dxi.ravel() / ap.base, deta.ravel() / ap.base]",
             "cols += [dxi.ravel(), deta.ravel() / ap.base]",
             "∂Δ/∂ξ without the 1/b of the normalisation"),
    # ---- collinearity Jacobians
    Mutation("kappa_column_sign", "orthoap.model.collinearity", "_rot_part",
             "out[..., 2] = m[..., 0] * py - m[..., 1] * px", "out[..., 2] = m[..., 1] * px - m[..., 0] * py",
             "sign of the third rotation column"),
    Mutation("x0_column_sign", "orthoap.model.collinearity", "jacobian_blocks",
             "jx[:, 0], jx[:, 1] = d_c[:, 0], 1.0", "jx[:, 0], jx[:, 1] = d_c[:, 0], -1.0",
             "sign of ∂x/∂x0 (block-structured Jacobian)"),
    Mutation("projection_z_term_sign", "orthoap.model.collinearity", "_d_ideal",
             "m[:, 0, 2] = -ideal[:, 0] * inv_z", "m[:, 0, 2] = ideal[:, 0] * inv_z",
             "sign of ∂ξ/∂p_z"),
    # ---- statistics
    Mutation("sigma0_over_n_not_r", "orthoap.solve.adjustment", "adjust",
             'sigma0 = float(np.sqrt(cost / red)) if red > 0 else float("nan")',
             'sigma0 = float(np.sqrt(cost / n_obs)) if red > 0 else float("nan")',
             "σ0 with the number of observations instead of the redundancy"),
    Mutation("t_dof_observations", "orthoap.quality.statistics", "ap_table",
             "dof = max(res.redundancy, 1)", "dof = max(res.n_observations, 1)",
             "t-test degrees of freedom: observations instead of redundancy"),
    Mutation("f_dof_swapped", "orthoap.quality.statistics", "f_test",
             "special.fdtrc(float(m), float(max(res.redundancy, 1)), F)",
             "special.fdtrc(float(max(res.redundancy, 1)), float(m), F)",
             "F(m, r) with the degrees of freedom swapped"),
    Mutation("correlation_with_itself", "orthoap.quality.statistics", "ap_correlations",
             "rho[i] = 0.0", "rho[i] = rho[i]", "an AP's largest correlation taken with itself"),
    Mutation("ap_point_correlation_no_sqrt", "orthoap.quality.statistics", "_ap_point_correlations",
             "rho = np.abs(q) / np.sqrt(qbb[n] * qpp)",
             "rho = np.abs(q) / (qbb[n] * qpp)",
             "AP-point correlation divided by the variances, not the σ"),
    Mutation("ts_correction_not_sqrt", "orthoap.quality.statistics", "ts_test",
             'terms["corrected"][axis].append(term * np.sqrt(ratios[c, a]))',
             'terms["corrected"][axis].append(term * ratios[c, a])',
             "TS correction applied as the variance ratio, not its root"),
    Mutation("ground_effect_sign", "orthoap.quality.ap_effect", "ground_shifts",
             "return GroundShifts(qpk, -np.asarray(values, float) / qkk)",
             "return GroundShifts(qpk, np.asarray(values, float) / qkk)",
             "ground effect of an AP with the wrong sign (points with minus without)"),
    # ---- data snooping
    Mutation("w_without_sqrt", "orthoap.quality.blunders", "w_test",
             "v / np.sqrt(np.clip(r, 1e-300, None))", "v / np.clip(r, 1e-300, None)",
             "Baarda w divided by r instead of √r"),
    Mutation("T_offdiagonal_sign", "orthoap.quality.blunders", "w_test",
             "inv[ok, 0, 1] = inv[ok, 1, 0] = -q[ok, 0, 1] / det[ok]",
             "inv[ok, 0, 1] = inv[ok, 1, 0] = q[ok, 0, 1] / det[ok]",
             "2 × 2 inverse with the wrong off-diagonal sign"),
    Mutation("snoop_chi2_one_dof", "orthoap.quality.blunders", "critical_value",
             "special.chdtri(2.0, alpha0)", "special.chdtri(1.0, alpha0)", "critical value of χ²(1) for the 2-D test"),
]  # fmt: skip


# ------------------------------------------------------------------------------------------- the copy


def package_dirs(root: Path) -> dict[str, str]:
    """Import package → folder (relative to the root), from pyproject's [tool.setuptools] package-dir."""
    dirs = {PACKAGE: PACKAGE}
    try:
        text = (root / "pyproject.toml").read_text()
    except OSError:
        return dirs
    if tomllib is not None:
        dirs = tomllib.loads(text).get("tool", {}).get("setuptools", {}).get("package-dir", dirs)
    else:
        hit = re.search(r"^package-dir\s*=\s*\{([^}]*)\}", text, re.M)
        if hit:
            dirs = dict(re.findall(r'"([^"]+)"\s*=\s*"([^"]+)"', hit.group(1)))
    return {k: v for k, v in dirs.items() if k == PACKAGE or k.startswith(PACKAGE + ".")}


def make_copy(source: str, work: Path) -> Path:
    """The source tree in ``work/repo``: ``git archive`` of a commit, or the working tree."""
    repo = work / "repo"
    if source == "worktree":
        ignore = shutil.ignore_patterns("__pycache__", ".pytest_cache", "*.egg-info", ".git", "build", "dist")
        shutil.copytree(ROOT, repo, ignore=ignore, symlinks=True)
        return repo
    tar = work / "src.tar"
    with open(tar, "wb") as fh:
        done = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", source], stdout=fh)
    if done.returncode != 0:
        raise SystemExit(f"mutate.py: error: --source {source}: git archive failed (not a commit?)")
    repo.mkdir()
    with tarfile.open(tar) as t:
        t.extractall(repo, filter="tar")
    tar.unlink()
    return repo


def make_site(repo: Path, work: Path) -> Path:
    """A folder for PYTHONPATH in which the package is the copy's (symbolic links after package-dir)."""
    site = work / "site"
    site.mkdir()
    for pkg, folder in sorted(package_dirs(repo).items(), key=lambda kv: kv[0].count(".")):
        link = site.joinpath(*pkg.split("."))
        if not link.exists():
            link.symlink_to((repo / folder).resolve(), target_is_directory=True)
    return site


def run_env(site: Path) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(site)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    env["PYTHONDONTWRITEBYTECODE"] = "1"  # a restored file of the same size and second must not meet a stale .pyc
    return env


def check_import(repo: Path, env: dict) -> None:
    code = "import importlib, sys\nfor m in sys.argv[1:]:\n    print(importlib.import_module(m).__file__)"
    mods = list(package_dirs(repo))
    done = subprocess.run([sys.executable, "-c", code, *mods], env=env, capture_output=True, text=True, cwd=repo)
    files = done.stdout.split()
    if done.returncode or len(files) != len(mods) or not all(Path(f).resolve().is_relative_to(repo) for f in files):
        sys.stderr.write(done.stdout + done.stderr)
        print(f"mutate.py: error: the copy does not import as {PACKAGE} from {repo}", file=sys.stderr)
        raise SystemExit(3)


# ------------------------------------------------------------------------------------ locating the text


def module_file(repo: Path, module: str) -> Path | None:
    """The file of ``module`` in the copy, after package-dir (None when there is no such file)."""
    dirs = package_dirs(repo)
    best = max((p for p in dirs if module == p or module.startswith(p + ".")), key=len, default=None)
    if best is None:
        return None
    rest = module[len(best) :].lstrip(".").split(".") if module != best else []
    base = repo / dirs[best]
    for cand in (base.joinpath(*rest).with_suffix(".py") if rest else None, base.joinpath(*rest, "__init__.py")):
        if cand is not None and cand.is_file():
            return cand
    return None


def functions(tree: ast.AST):
    """(qualified name, node) of every function and method, nested ones as outer.inner."""
    out = []

    def walk(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                name = prefix + child.name
                if not isinstance(child, ast.ClassDef):
                    out.append((name, child))
                walk(child, name + ".")

    walk(tree, "")
    return out


def locate(repo: Path, m: Mutation) -> tuple[Path, int, int]:
    """(file, start, end) character span of the mutation's ``old`` text inside its function."""
    first = module_file(repo, m.module)
    files = ([first] if first else []) + sorted(
        p for folder in set(package_dirs(repo).values()) for p in (repo / folder).rglob("*.py") if p != first
    )
    seen_function = False
    for path in files:
        text = path.read_text(encoding="utf-8")
        try:
            tree = ast.parse(text)
        except SyntaxError:
            continue
        lines = text.splitlines(keepends=True)
        offsets = [0]
        for ln in lines:
            offsets.append(offsets[-1] + len(ln))
        for name, node in functions(tree):
            if name != m.function:
                continue
            seen_function = True
            start = offsets[(node.decorator_list[0] if node.decorator_list else node).lineno - 1]
            end = offsets[node.end_lineno]
            body = text[start:end]
            n = body.count(m.old)
            if n == 1:
                at = start + body.index(m.old)
                return path, at, at + len(m.old)
            if n > 1:
                raise LookupError(f"{m.id}: {m.old!r} occurs {n} times in {m.function} ({path.name}); make it unique")
    if not seen_function:
        raise LookupError(f"{m.id}: stale: no function {m.function} in {m.module} or anywhere in the package")
    raise LookupError(f"{m.id}: stale: no {m.function} of the package holds {m.old!r}")


# ---------------------------------------------------------------------------------------------- running


def run_tests(repo: Path, env: dict, tests: list[str], timeout: float) -> tuple[bool, str, float]:
    """(passed, first failing test or a note, seconds)."""
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-W", "ignore", *tests]
    t0 = time.perf_counter()
    try:
        done = subprocess.run(cmd, cwd=repo, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"timeout after {timeout:.0f} s", time.perf_counter() - t0
    dt = time.perf_counter() - t0
    if done.returncode == 0:
        return True, "", dt
    out = done.stdout + done.stderr
    hit = re.search(r"^(FAILED|ERROR) (\S+)", out, re.M)
    return False, hit.group(2) if hit else f"pytest exit {done.returncode}", dt


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tests", nargs="+", default=DEFAULT_TESTS, help="test files or node ids (repository paths)")
    p.add_argument("--only", default=None, help="comma-separated mutation ids")
    p.add_argument("--source", default="HEAD", help="a commit (git archive) or 'worktree' (default HEAD)")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds per test run")
    p.add_argument("--list", action="store_true", help="list the mutations and where they land, run nothing")
    p.add_argument("--json", default=None, help="also write the table as JSON here")
    a = p.parse_args(argv)
    chosen = MUTATIONS
    if a.only:
        want = [s.strip() for s in a.only.split(",") if s.strip()]
        unknown = sorted(set(want) - {m.id for m in MUTATIONS})
        if unknown:
            p.error(f"--only: unknown mutation id(s) {unknown}; --list shows them")
        chosen = [m for m in MUTATIONS if m.id in want]
    with tempfile.TemporaryDirectory(prefix="orthoap-mutate-") as tmp:
        work = Path(tmp)
        repo = make_copy(a.source, work)
        missing = [t for t in a.tests if not (repo / t.split("::")[0]).exists()]
        if missing:
            p.error(f"--tests: not in the {a.source} copy: {missing}")
        spans = {}
        for m in chosen:
            try:
                spans[m.id] = locate(repo, m)
            except LookupError as e:
                print(f"mutate.py: error: {e}", file=sys.stderr)
                return 2
        if a.list:
            for m in chosen:
                path, s, _ = spans[m.id]
                line = path.read_text(encoding="utf-8")[:s].count("\n") + 1
                print(f"{m.id:32s} {m.function:22s} {path.relative_to(repo)}:{line}  {m.why}")
            return 0
        env = run_env(make_site(repo, work))
        check_import(repo, env)
        ok, note, dt = run_tests(repo, env, a.tests, a.timeout)
        state = "passed" if ok else "FAILED " + note
        print(f"baseline (no mutation): {state} in {dt:.1f} s; tests: {' '.join(a.tests)}", flush=True)
        if not ok:
            return 3
        rows = []
        print(f"{'mutation':32s} {'function':22s} {'result':9s} {'s':>6s}  first failure")
        for m in chosen:
            path, s, e = spans[m.id]
            original = path.read_text(encoding="utf-8")
            mutated = original[:s] + m.new + original[e:]
            try:
                compile(mutated, str(path), "exec")
                path.write_text(mutated, encoding="utf-8")
                passed, note, dt = run_tests(repo, env, a.tests, a.timeout)
            finally:
                path.write_text(original, encoding="utf-8")
            result = "survived" if passed else "killed"
            rows.append({"id": m.id, "function": m.function, "result": result, "seconds": round(dt, 1), "by": note})
            print(f"{m.id:32s} {m.function:22s} {result:9s} {dt:6.1f}  {note}", flush=True)
    killed = sum(r["result"] == "killed" for r in rows)
    print(f"score: {killed} of {len(rows)} mutations killed")
    survived = [r["id"] for r in rows if r["result"] == "survived"]
    if survived:
        print("survived: " + ", ".join(survived))
    if a.json:
        Path(a.json).write_text(json.dumps({"tests": a.tests, "source": a.source, "rows": rows}, indent=1) + "\n")
    return 1 if survived else 0


def _interrupted(signum, frame):
    raise KeyboardInterrupt


if __name__ == "__main__":
    signal.signal(signal.SIGTERM, _interrupted)  # the running pytest is killed, the copy restored and removed
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        print("mutate.py: interrupted", file=sys.stderr)
        sys.exit(130)
