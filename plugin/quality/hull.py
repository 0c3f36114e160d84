"""The convex hull of plan positions and its area, without a geometry library.

Points strictly inside the polygon of the extreme points in 64 directions cannot be hull vertices
(Akl and Toussaint's filter, vectorised); Andrew's monotone chain runs on the few that are left.
"""

from __future__ import annotations

import numpy as np

__all__ = ["convex_hull", "hull_area"]

_DIRECTIONS = 64
_CHUNK = 16384  # points per (directions × points) product: 8 MB


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _candidates(xy: np.ndarray) -> np.ndarray:
    """Indices of the points not strictly inside the polygon of the extreme points (a superset of the
    hull's vertices). In chunks of ``_CHUNK`` points: the (directions × points) products stay small."""
    n = len(xy)
    t = np.arange(_DIRECTIONS) * (2 * np.pi / _DIRECTIONS)
    d = np.stack([np.cos(t), np.sin(t)], 1)  # (D, 2)
    xyT = np.ascontiguousarray(xy.T)  # (2, n): products come out (directions, points), reduced along points
    best, ext = np.full(_DIRECTIONS, -np.inf), np.zeros(_DIRECTIONS, np.int64)
    for c0 in range(0, n, _CHUNK):
        p = d @ xyT[:, c0 : c0 + _CHUNK]
        j = np.argmax(p, axis=1)
        v = p[np.arange(_DIRECTIONS), j]
        up = v > best
        best[up], ext[up] = v[up], j[up] + c0
    poly = xy[np.unique(ext)]  # the extreme point in each direction
    order = np.argsort(np.arctan2(poly[:, 1] - poly[:, 1].mean(), poly[:, 0] - poly[:, 0].mean()))
    poly = poly[order]
    if len(poly) < 3:
        return np.arange(n)
    e = np.roll(poly, -1, axis=0) - poly  # counter-clockwise edges: the inside is on their left
    normal = np.stack([-e[:, 1], e[:, 0]], 1)  # (P, 2)
    # kept within a rounding margin of an edge: a vertex must never test as strictly inside
    margin = 1e-9 * np.abs(normal).sum(axis=1) * float(np.max(np.abs(xy)))
    level = np.einsum("pi,pi->p", poly, normal) + margin
    keep = [
        c0 + np.flatnonzero(~(normal @ xyT[:, c0 : c0 + _CHUNK] > level[:, None]).all(axis=0))
        for c0 in range(0, n, _CHUNK)
    ]
    return np.concatenate(keep)


def convex_hull(xy: np.ndarray) -> np.ndarray:
    """Indices of the hull's vertices of plan positions (n, 2), counter-clockwise, collinear points left out."""
    xy = np.asarray(xy, float)
    xy = xy - xy.mean(axis=0) if len(xy) else xy  # centred: UTM-sized coordinates keep their digits
    cand = _candidates(xy) if len(xy) > 64 else np.arange(len(xy))
    cand = cand[np.lexsort((xy[cand, 1], xy[cand, 0]))]
    pts = xy[cand]

    def chain(seq) -> list[int]:
        out: list[int] = []
        for j in seq:
            while len(out) >= 2 and _cross(pts[out[-2]], pts[out[-1]], pts[j]) <= 0.0:
                out.pop()
            out.append(j)
        return out

    lower, upper = chain(range(len(pts))), chain(range(len(pts) - 1, -1, -1))
    hull = lower[:-1] + upper[:-1]
    return cand[hull] if len(hull) >= 3 else cand[hull[:2]]


def hull_area(xy: np.ndarray) -> float:
    """Area of the convex hull of plan positions (n, 2) (square ground units); 0 when they are collinear
    (to 1e-12 of the square of their extent: rounding leaves such sets a sliver of area)."""
    xy = np.asarray(xy, float)
    if len(xy) < 3:
        return 0.0
    v = xy[convex_hull(xy)]
    if len(v) < 3:
        return 0.0
    v = v - v.mean(axis=0)
    area = 0.5 * abs(np.dot(v[:, 0], np.roll(v[:, 1], -1)) - np.dot(v[:, 1], np.roll(v[:, 0], -1)))
    span = float(np.max(np.ptp(xy, axis=0)))
    return float(area) if area > 1e-12 * span**2 else 0.0
