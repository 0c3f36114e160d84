"""The result as a JSON-ready dict (statistics first; reports render only from this).

Keys carry their units (``_m``, ``_deg``, ``_arcmin``) or state them in
``units``. ``schema_version`` changes when a key changes meaning.
"""

from __future__ import annotations

import json
import math

import numpy as np

from ..atomic import write_text_atomic
from ..quality.statistics import (
    ap_table,
    check_differences,
    f_test,
    orientation_table,
    point_sigmas,
    ts_test,
    unit_scale_um,
)
from ..solve.adjustment import AdjustmentResult

__all__ = ["SCHEMA_VERSION", "result_to_dict", "write_json", "json_text", "jsonable"]

SCHEMA_VERSION = "1.1"  # 1.1: variance_components, vce, control_fit, cross_validation, ap effects, ts.practical


_PLAIN = frozenset({int, str, bool, type(None)})  # returned as they are


def jsonable(x):
    """numpy types → plain JSON types, non-finite floats → None."""
    t = type(x)  # the exact types first: most of a result is plain floats, strings, dicts and lists
    if t is float:
        return x if math.isfinite(x) else None
    if t in _PLAIN:
        return x
    if t is dict:
        return {k: jsonable(v) for k, v in x.items()}
    if t is list:
        return [jsonable(v) for v in x]
    return _jsonable_other(x)


def _jsonable_other(x):
    """``jsonable`` of everything but the exact plain types: numpy values and arrays, subclasses, tuples."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        if x.dtype.kind in "biu" or (x.dtype.kind == "f" and np.isfinite(x).all()):
            return x.tolist()  # plain ints, bools or finite floats already: no walk over the elements
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return None if not np.isfinite(x) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def result_to_dict(res: AdjustmentResult, alpha: float = 0.05, ts_k: int = 3) -> dict:
    """The statistics of adjustment ``res``, as plain JSON types (NaN → null); ``workflows.analysis`` adds the rest."""
    blk = res.block
    um = unit_scale_um(blk.image_units)
    aps = ap_table(res, alpha)
    chk = check_differences(res)
    ts = ts_test(res, ts_k)
    orientation = orientation_table(res)
    point_sigma = point_sigmas(res)
    ap_sets = sorted({c.ap.name for c in blk.cameras})
    out = {
        "schema_version": SCHEMA_VERSION,
        "status": res.status,
        "message": res.message,
        "success": res.success,
        "units": {
            "image": blk.image_units,
            "ground": blk.ground_units,
            "sigma0": blk.image_units,
            "ap": blk.image_units,
            "angles": "deg",
            "angle_sigma": "arcmin",
        },
        "conventions": {
            "image_axes": "x along the flight, y up (right-handed photo frame), relative to the principal point",
            "flight_axis": blk.meta.get("flight_axis", "x"),
            "rotation": "R = R_phi R_omega R_kappa, image-to-object (orthoap.model.rotation)",
            "residual": "v = adjusted - measured",
            "ap_normalisation": "x_bar = x / b, y_bar = y / b, b the image base of each camera",
        },
        "sigma0": res.sigma0,
        "sigma0_um": res.sigma0 * um if um else None,
        "sigma_ref": res.sigma_ref,
        "redundancy": res.redundancy,
        "n_observations": res.n_observations,
        "n_unknowns": res.n_unknowns,
        "iterations": res.iterations,
        "wall_s": res.wall_s,
        "solver": res.solver,
        "stopping_rule": (
            None
            if res.options is None
            else {
                "step_sigma_tol": res.options.step_sigma_tol,
                "step_tol": res.options.step_tol,
                "ftol": res.options.ftol,
                "max_iterations": res.options.max_iterations,
            }
        ),
        "ap_set": ap_sets[0] if len(ap_sets) == 1 else ap_sets,
        "cameras": [
            {
                "name": c.name,
                "c": c.c,
                "x0": c.x0,
                "y0": c.y0,
                "width": c.width,
                "height": c.height,
                "ap_set": c.ap.name,
                "base": c.ap.base,
            }
            for c in blk.cameras
        ],
        "ap": aps,
        "f_test": [
            dict(camera=blk.cameras[j].name, **f_test(res, camera=j))
            for j in range(len(blk.cameras))
            if blk.cameras[j].ap.n
        ],
        "check": {"n": chk["n"], "rmse": chk["rmse"], "max_abs": chk["max_abs"], "units": blk.ground_units},
        "check_points": [
            {"id": i, "X": known[0], "Y": known[1], "Z": known[2], "dx": diff[0], "dy": diff[1], "dz": diff[2]}
            for i, known, diff in zip(chk["ids"], blk.check_xyz.tolist(), chk["diff"].tolist())
        ],
        "control": {
            "n": int(len(blk.control_point)),
            "rmse": {
                a: float(np.sqrt(np.mean(res.control_residuals[m, i] ** 2)))
                if (m := np.isfinite(blk.control_sigma[:, i]) & (blk.control_sigma[:, i] > 0)).any()
                else None
                for i, a in enumerate("xyz")
            },
        },
        "residuals": {
            "rms_x": float(np.sqrt(np.mean(res.residuals[:, 0] ** 2))),
            "rms_y": float(np.sqrt(np.mean(res.residuals[:, 1] ** 2))),
            "max_abs_normalised": float(np.max(np.abs(res.normalised_residuals))),
        },
        "ts": {k: ts[k] for k in ("convention", "name", "k", "x", "y", "all", "classic_x", "classic_y", "classic_all")}
        | {"max_abs_mean": ts["max_abs_mean"]}
        | {"cell_mean": ts["cell_mean"], "cell_count": ts["cell_count"]},
        "datum": res.datum,
        "images": [
            {
                "id": str(blk.image_ids[i]),
                "X": orientation["C"][i, 0],
                "Y": orientation["C"][i, 1],
                "Z": orientation["C"][i, 2],
                "phi_deg": orientation["opk_deg"][i, 0],
                "omega_deg": orientation["opk_deg"][i, 1],
                "kappa_deg": orientation["opk_deg"][i, 2],
                **(
                    {
                        "sigma_X": orientation["sigma_C"][i, 0],
                        "sigma_Y": orientation["sigma_C"][i, 1],
                        "sigma_Z": orientation["sigma_C"][i, 2],
                        "sigma_phi_arcmin": orientation["sigma_opk_arcmin"][i, 0],
                        "sigma_omega_arcmin": orientation["sigma_opk_arcmin"][i, 1],
                        "sigma_kappa_arcmin": orientation["sigma_opk_arcmin"][i, 2],
                    }
                    if orientation["sigma_C"] is not None
                    else {}
                ),
            }
            for i in range(blk.n_images)
        ],
        "points_sigma_rms": (
            {a: float(np.sqrt(np.mean(point_sigma[:, i] ** 2))) for i, a in enumerate("xyz")}
            if point_sigma is not None
            else None
        ),
        "history": res.history,
    }
    return jsonable(out)


def write_json(obj: dict, path) -> None:
    """Write JSON atomically (temporary file in the same folder, then rename), laid out by ``json_text``."""
    write_text_atomic(path, json_text(obj) + "\n")


_EXPAND_DEPTH = 1  # containers down to this depth get a line per key / element; deeper ones are one line each


def json_text(obj) -> str:
    """``obj`` as JSON text: the top levels indented one key (or list record) per line, every deeper value on
    one line. Every line is then a whole record (an image, an AP, a control point), and the text is encoded
    by the json module's C encoder, which ``indent`` would switch off (a 3 MB result took 0.5 s that way)."""
    encode = json.JSONEncoder(allow_nan=False, separators=(", ", ": ")).encode
    key = json.JSONEncoder().encode

    def layout(x, depth: int) -> str:
        if depth > _EXPAND_DEPTH:
            return encode(x)
        pad, inner = " " * depth, " " * (depth + 1)
        if type(x) is dict and x:
            items = (f"{inner}{key(str(k))}: {layout(v, depth + 1)}" for k, v in x.items())
            return "{\n" + ",\n".join(items) + "\n" + pad + "}"
        if type(x) is list and x and any(type(v) in (dict, list) for v in x):
            return "[\n" + ",\n".join(inner + layout(v, depth + 1) for v in x) + "\n" + pad + "]"
        return encode(x)

    return layout(obj, 0)
