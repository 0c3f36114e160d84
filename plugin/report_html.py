"""The self-contained HTML report, rendered only from the analysis JSON dict.

Plots are matplotlib PNGs embedded as data URIs, so the page needs no
server and no other file. Nothing here computes a statistic: every number
shown is read from the dict (``orthoap.analysis.analyse``).
"""

from __future__ import annotations

import base64
import html
import io
import os

import numpy as np

from .atomic import write_text_atomic

__all__ = ["render_html", "write_report"]

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em;max-width:1200px;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.5em}
td,th{border:1px solid #bbb;padding:2px 8px;text-align:right;font-size:90%}
th{background:#eee}
td.l,th.l{text-align:left}
.bad{color:#b00;font-weight:bold}
.ok{color:#070}
img{max-width:100%;border:1px solid #ddd;margin:4px}
.figs{display:flex;flex-wrap:wrap}
small{color:#666}
"""

_ONLOAD = """
<script>
window.addEventListener('load', function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++; }
  document.body.setAttribute('data-images-loaded', ok + '/' + imgs.length);
});
</script>
"""


def _e(x) -> str:
    return html.escape(str(x))


def _f(x, fmt="{:.4g}") -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, (int, float)):
        return fmt.format(x)
    return _e(x)


def _table(header: list[str], rows: list[list], left: int = 1) -> str:
    h = "".join(f'<th class="{"l" if i < left else ""}">{_e(c)}</th>' for i, c in enumerate(header))
    body = []
    for r in rows:
        cells = []
        for i, c in enumerate(r):
            cls = "l" if i < left else ""
            if isinstance(c, tuple):  # (text, css class)
                cells.append(f'<td class="{cls} {c[1]}">{c[0]}</td>')
            else:
                cells.append(f'<td class="{cls}">{c}</td>')
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{h}</tr>{''.join(body)}</table>"


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return '<img alt="plot" src="data:image/png;base64,' + base64.b64encode(buf.getvalue()).decode() + '">'


def _figure(w=5.0, h=4.0):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    return fig, fig.add_subplot(111)


def _arr(v):
    return np.array([np.nan if x is None else x for x in v], dtype=float)


def _quiver(ax, x, y, u, v, title, unit_label):
    x, y, u, v = map(_arr, (x, y, u, v))
    ok = np.isfinite(u) & np.isfinite(v)
    mag = np.hypot(u[ok], v[ok])
    ref = float(np.max(mag)) if mag.size and np.max(mag) > 0 else 1.0
    span = max(np.ptp(x) if x.size else 1.0, np.ptp(y) if y.size else 1.0, 1e-12)
    n = max(int(np.sqrt(max(ok.sum(), 1))), 1)
    scale = ref / (0.8 * span / n)  # the longest arrow spans most of a cell
    q = ax.quiver(x[ok], y[ok], u[ok], v[ok], angles="xy", scale_units="xy", scale=scale, color="C3", width=0.004)
    ax.quiverkey(q, 0.75, -0.16, ref, f"{ref:.3g} {unit_label}", labelpos="E", coordinates="axes")
    ax.set_title(title, fontsize=10, loc="left")
    ax.set_aspect("equal")


def _camera_plots(d: dict) -> str:
    units = d["units"]["image"]
    out = []
    for cam in d.get("plots", {}).get("cameras", []):
        w, h = cam["width"], cam["height"]
        rb = cam["residual_bins"]
        fig, ax = _figure()
        n = _arr(rb["n"])
        mask = n > 0
        _quiver(ax, _arr(rb["x"])[mask], _arr(rb["y"])[mask], _arr(rb["vx"])[mask], _arr(rb["vy"])[mask],
                f"{cam['camera']}: mean residuals, whole format", units)  # fmt: skip
        ax.set_xlim(-w / 2, w / 2)
        ax.set_ylim(-h / 2, h / 2)
        ax.set_xlabel(f"x ({units}, flight axis: {d['conventions']['flight_axis']})")
        ax.set_ylabel(f"y ({units}, up)")
        out.append(_png(fig))
        dist = cam["distortion"]
        if dist["ap_set"] != "none" and any(v for v in dist["dx"]):
            fig, ax = _figure()
            _quiver(ax, dist["x"], dist["y"], dist["dx"], dist["dy"], f"{cam['camera']}: AP distortion Δ(x, y)", units)
            ax.set_xlabel(f"x ({units})")
            ax.set_ylabel(f"y ({units})")
            out.append(_png(fig))
    return "".join(out)


def _ts_plot(d: dict) -> str:
    ts = d["ts"]
    k = ts["k"]
    cm = ts.get("cell_mean")
    if not cm:
        return ""
    cm = np.array([[np.nan if v is None else v for v in row] for row in cm])
    c = (np.arange(k) + 0.5) / k - 0.5
    cx, cy = np.meshgrid(c, c, indexing="ij")
    fig, ax = _figure(4.2, 4.0)
    _quiver(
        ax, cx.ravel(), cy.ravel(), cm[:, 0], cm[:, 1], f"TS grid {k}×{k}: sub-area mean residuals", d["units"]["image"]
    )
    for g in np.linspace(-0.5, 0.5, k + 1):
        ax.axvline(g, color="#ccc", lw=0.8)
        ax.axhline(g, color="#ccc", lw=0.8)
    ax.set_xlim(-0.5, 0.5)
    ax.set_ylim(-0.5, 0.5)
    ax.set_xlabel("x / format width")
    ax.set_ylabel("y / format height")
    return _png(fig)


def _check_plots(d: dict) -> str:
    cp = d.get("check_points") or []
    if not cp:
        return ""
    X = _arr([p["X"] for p in cp])
    Y = _arr([p["Y"] for p in cp])
    g = d["units"]["ground"]
    fig, ax = _figure()
    _quiver(ax, X, Y, [p["dx"] for p in cp], [p["dy"] for p in cp], "check points: plan error (adjusted − known)", g)
    ax.set_xlabel(f"X ({g})")
    ax.set_ylabel(f"Y ({g})")
    a = _png(fig)
    fig, ax = _figure()
    dz = _arr([p["dz"] for p in cp])
    lim = float(np.nanmax(np.abs(dz))) if np.isfinite(dz).any() else 1.0
    sc = ax.scatter(X, Y, c=dz, cmap="RdBu_r", vmin=-lim, vmax=lim, s=25, edgecolors="k", linewidths=0.3)
    fig.colorbar(sc, ax=ax, label=f"dZ ({g})")
    ax.set_title("check points: height error", fontsize=10, loc="left")
    ax.set_aspect("equal")
    ax.set_xlabel(f"X ({g})")
    ax.set_ylabel(f"Y ({g})")
    return a + _png(fig)


def _trace_plot(sel: dict) -> str:
    tr = sel["trace"]
    fig, ax = _figure(5.0, 3.0)
    steps = [t["step"] for t in tr]
    ax.plot(steps, [t["ts_all"] for t in tr], "o-", label="TS(all)")
    ax.set_xlabel("selection step (APs dropped)")
    ax.set_ylabel("TS(all)")
    ax2 = ax.twinx()
    ax2.plot(steps, [t["sigma0"] for t in tr], "s--", color="C1", label="σ0")
    ax2.set_ylabel("σ0")
    ax.set_title("AP selection trace", fontsize=10, loc="left")
    return _png(fig)


def render_html(d: dict, title: str = "orthoap self-calibration report") -> str:
    """The report page for an analysis dict (see ``orthoap.analysis.analyse``)."""
    u = d["units"]
    um = d.get("sigma0_um")
    s0 = f"{um:.3g} µm" if um is not None else f"{d['sigma0']:.4g} {u['sigma0']}"
    ts = d["ts"]
    chk = d["check"]
    parts = [f"<h1>{_e(title)}</h1>"]
    parts.append(
        f"<p>{_e(d['message'])} after {d['iterations']} iterations. AP set <b>{_e(d['ap_set'])}</b>. "
        f"Image units {_e(u['image'])}, ground units {_e(u['ground'])}; image x is the flight axis "
        f"'{_e(d['conventions']['flight_axis'])}', y up; residual v = adjusted − measured.</p>"
    )
    qa = d.get("qa")
    if qa:
        status = '<span class="ok">passed</span>' if qa["passed"] else '<span class="bad">FAILED</span>'
        parts.append(f"<p>QA thresholds {_e(qa['thresholds'])}: {status} {_e('; '.join(qa['failed']))}</p>")
    rm = chk["rmse"]

    def three(a, b, c, fmt="{:.2f}"):
        return f"{_f(a, fmt)} / {_f(b, fmt)} / {_f(c, fmt)}"

    summary = [
        ["σ0", s0],
        ["a-priori σ (σ_ref)", _f(d["sigma_ref"])],
        ["redundancy", d["redundancy"]],
        ["observations / unknowns", f"{d['n_observations']} / {d['n_unknowns']}"],
        [
            f"check points: n, RMSE X / Y / Z ({u['ground']})",
            f"{chk['n']}: " + three(rm["x"], rm["y"], rm["z"], "{:.4g}"),
        ],
        ["TS x / y / all", three(ts["x"], ts["y"], ts["all"])],
        [
            "TS classic (spec §5 as written) x / y / all",
            three(ts.get("classic_x"), ts.get("classic_y"), ts.get("classic_all")),
        ],
        ["largest sub-area mean residual", f"{_f(ts['max_abs_mean'])} {u['image']}"],
        ["wall time", f"{d['wall_s']:.2f} s"],
    ]
    parts.append("<h2>Summary</h2>" + _table(["", "value"], summary))
    parts.append(f"<p><small>TS convention: {_e(ts['convention'])}</small></p>")
    if d["ap"]:
        thr = d.get("thresholds", {}).get("max_corr", 0.85)
        scale, ap_unit = (1000.0, "µm") if u["ap"] == "mm" else (1.0, u["ap"])
        rows = []
        for a in d["ap"]:
            corr_cls = "bad" if a["max_corr"] is not None and a["max_corr"] > thr else ""
            rows.append(
                [
                    _e(a["camera"]),
                    _e(a["name"]),
                    _f(None if a["value"] is None else a["value"] * scale),
                    _f(None if a["sigma"] is None else a["sigma"] * scale),
                    _f(a["t"], "{:.2f}"),
                    _f(a["p"], "{:.3g}"),
                    (_f(a["significant"]), "ok" if a["significant"] else ""),
                    (_f(a["max_corr"], "{:.3f}"), corr_cls),
                    _e(a["max_corr_with"]),
                ]
            )
        parts.append(
            f"<h2>Additional parameters ({_e(ap_unit)})</h2>"
            + _table(["camera", "AP", "value", "σ", "t", "p", "significant", "max |ρ|", "with"], rows, left=2)
        )
        frows = [
            [_e(f.get("label", "all")), _e(",".join(f["names"])), f["m"], _f(f["F"]), _f(f["p"], "{:.3g}")]
            for f in d["f_test"]
        ]
        parts.append("<h3>F-tests</h3>" + _table(["test", "APs", "m", "F", "p"], frows, left=2))
    parts.append("<h2>Residuals</h2><div class='figs'>" + _ts_plot(d) + _camera_plots(d) + "</div>")
    parts.append("<h2>Check points</h2><div class='figs'>" + _check_plots(d) + "</div>")
    sel = d.get("selection")
    if sel:
        rows = [
            [t["step"], _e(t["dropped"] or "–"), _e(t["reason"] or "start"), _f(t["sigma0"]), t["n_ap"],
             _f(t["check_rmse"]["x"]), _f(t["check_rmse"]["y"]), _f(t["check_rmse"]["z"]), _f(t["ts_all"], "{:.2f}")]
            for t in sel["trace"]
        ]  # fmt: skip
        kept = "; ".join(f"{k}: {', '.join(v) or 'none'}" for k, v in sel["kept"].items())
        parts.append(
            "<h2>AP selection</h2>"
            + f"<p>kept: {_e(kept)}</p>"
            + _table(["step", "dropped", "reason", "σ0", "APs", "RMSE X", "RMSE Y", "RMSE Z", "TS"], rows, left=3)
            + _trace_plot(sel)
        )
    bl = d.get("blunders") or {}
    if bl.get("method"):
        rows = [
            [_e(b["image"]), _e(b["point"]), _f(b["vx"]), _f(b["vy"]),
             _f(b.get("wx", b.get("normalised")), "{:.2f}"), _f(b.get("wy", b.get("weight")), "{:.2f}")]
            for b in bl["flagged"][:500]
        ]  # fmt: skip
        parts.append(
            f"<h2>Gross errors</h2><p>{_e(bl['method'])}, α0 = {_e(bl['alpha0'])}: {len(bl['flagged'])} flagged"
            + (" (first 500 shown)" if len(bl["flagged"]) > 500 else "")
            + "</p>"
            + _table(["image", "point", "vx", "vy", "wx | |v/σ|", "wy | weight"], rows, left=2)
        )
    pim = d.get("per_image") or []
    if pim:
        rows = [[_e(p["image"]), p["n_obs"], _f(p["sigma0"]), _f(p["rms_x"]), _f(p["rms_y"])] for p in pim]
        parts.append("<h2>Per image</h2>" + _table(["image", "points", "σ0", "RMS vx", "RMS vy"], rows))
    body = "\n".join(parts)
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{_e(title)}</title>"
        f"<style>{_CSS}</style></head><body>{body}{_ONLOAD}</body></html>"
    )


def write_report(d: dict, folder, name: str = "report") -> tuple[str, str]:
    """Write ``name.json`` and ``name.html`` into ``folder``, each atomically; returns both paths."""
    from .results import write_json

    jpath = os.path.join(folder, f"{name}.json")
    hpath = os.path.join(folder, f"{name}.html")
    page = render_html(d)  # rendered before anything is written
    write_json(d, jpath)
    write_text_atomic(hpath, page)
    return jpath, hpath
