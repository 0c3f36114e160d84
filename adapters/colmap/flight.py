"""Flight axis and image base of a block from its projection centres (``flight_geometry``).


Flight axis and image base. ``flight_geometry`` looks at the displacements of
consecutive projection centres (images in name order) in each image's own
frame: the axis that their median direction (doubled-angle mean, so forward
and backward strips agree) runs along is the flight axis, recorded in
``block.meta["flight_axis"]`` ("x" or "y"). The image coordinates are not
swapped: Ebner's and Grün's sets map onto themselves under x ↔ y (spec §1),
so the adjustment is the same either way; reports use the recorded axis to
relabel. The image base b is the median length of those displacements at
"""

from __future__ import annotations

import logging
import re

import numpy as np

from orthoap.model.block import Block

log = logging.getLogger("orthoap")


def _natural_key(s: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def flight_geometry(block: Block) -> dict:
    """Flight axis and image base from consecutive projection centres (images in name order).

    Returns ``axis`` ("x" or "y"), ``base_px`` (median base at image scale),
    ``strength`` (0..1: length of the doubled-angle mean direction; near 0 the
    axis is ambiguous), ``n_pairs`` and ``angle_deg`` (median flight direction in
    image coordinates, modulo 180°).
    """
    n = block.n_images
    c = np.array([cam.c for cam in block.cameras])[block.image_camera]
    fmt = np.array([max(cam.width, cam.height) for cam in block.cameras])[block.image_camera]
    # depth of each image's points (median), camera frame z points back: depth = -p_z
    pz = _camera_z(block)
    depth = np.full(n, np.nan)
    order = np.argsort(block.obs_image, kind="stable")
    split = np.searchsorted(block.obs_image[order], np.arange(n + 1))
    for j in range(n):
        z = -pz[order[split[j] : split[j + 1]]]
        if z.size:
            depth[j] = np.median(z)
    names = [str(s) for s in block.image_ids]
    seq = sorted(range(n), key=lambda i: _natural_key(names[i]))
    a, b = np.array(seq[:-1], int), np.array(seq[1:], int)
    d = np.einsum("kji,kj->ki", block.R[a], block.C[b] - block.C[a])[:, :2]
    img = np.linalg.norm(d, axis=1) * c[a] / depth[a]
    ok = np.isfinite(img) & (img > 0) & (img < fmt[a])
    out = {"axis": "x", "base_px": float("nan"), "strength": 0.0, "n_pairs": int(ok.sum()), "angle_deg": float("nan")}
    if not ok.any():
        out["base_px"] = float(0.4 * np.median(fmt))
        log.warning("no consecutive images overlap; flight axis x and image base 0.4 × format assumed")
        return out
    th = np.arctan2(d[ok, 1], d[ok, 0])
    z = np.mean(np.exp(2j * th))
    ang = 0.5 * np.angle(z)
    out["axis"] = "x" if abs(np.cos(ang)) >= abs(np.sin(ang)) else "y"
    out["strength"] = float(abs(z))
    out["angle_deg"] = float(np.rad2deg(ang))
    base = float(np.median(img[ok]))
    lo, hi = 0.05 * float(np.median(fmt)), float(np.median(fmt))
    if not lo <= base <= hi:
        log.warning("image base %.1f px from the block geometry is implausible; clipped to [%.0f, %.0f]", base, lo, hi)
        base = float(np.clip(base, lo, hi))
    out["base_px"] = base
    return out


def _camera_z(block: Block, chunk: int = 1 << 16) -> np.ndarray:
    """z of every observed point in its image's camera frame (k,), in pieces of ``chunk`` observations: the
    gathered rotations of the whole block were 180 MB of fresh pages at 2.5 million observations."""
    out = np.empty(block.n_obs)
    for c0 in range(0, block.n_obs, chunk):
        oi, op = block.obs_image[c0 : c0 + chunk], block.obs_point[c0 : c0 + chunk]
        out[c0 : c0 + chunk] = np.einsum("kji,kj->ki", block.R[oi], block.X[op] - block.C[oi])[:, 2]
    return out
