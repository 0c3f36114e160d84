"""Compiled loops of the block-structured normal equations (numba, no GIL, cached on disk).

Each kernel runs over a range of images, points or image-pair blocks and adds into arrays its
caller owns; ``each_range`` runs the ranges on two threads. A kernel that writes per-point
sums loops over points (their observations through ``pt_order``), one that writes per-image
sums over images, so two threads never write the same row.

Conventions as in ``linalg.BlockSchur``: A (k, 2, 6) the weighted exterior-orientation rows,
B (k, 2, 3) the point rows, r (k, 2) the weighted residuals; the camera-wide rows come packed
by ``camera_table``. Sums are over both image rows.

Compiled and cached as ``orthoap.compiled`` describes.
"""

from __future__ import annotations

import numpy as np

from ..compiled import balanced_ranges, each_range, even_ranges, jit, workers

__all__ = [
    "camera_table",
    "image_sums",
    "point_sums",
    "pair_sums",
    "image_rows_dot",
    "inverses3",
    "image_we_products",
    "point_we_products",
    "owner_sums",
    "point_variance_terms",
    "point_cross_terms",
    "track_sums",
]


@jit
def _segment_sums(D, r, jx, jy, cam, order, starts, s0, s1, N, gd, Wd):
    """For the segments s0..s1 (images with D = A, or points with D = B): N += DᵀD, gd −= Dᵀr, Wd += DᵀJ_g."""
    ocb, orow, cxt, wx, cyt, wy = cam
    d = D.shape[2]
    for s in range(s0, s1):
        for e in range(starts[s], starts[s + 1]):
            o = order[e]
            q, j = ocb[o], orow[o]
            for row in range(2):
                rr = r[o, row]
                for a in range(d):
                    Da = D[o, row, a]
                    for b in range(a, d):
                        N[s, a, b] += Da * D[o, row, b]
                    gd[s, a] -= Da * rr
                if q < 0:
                    continue
                if row == 0:
                    w, J, cols = wx[q], jx, cxt[q]
                else:
                    w, J, cols = wy[q], jy, cyt[q]
                for c in range(w):
                    jc = J[j, c]
                    col = cols[c]
                    for a in range(d):
                        Wd[s, a, col] += D[o, row, a] * jc
        for a in range(d):
            for b in range(a):
                N[s, a, b] = N[s, b, a]


@jit
def _observation_wet(A, B, o0, o1, WeT):
    for o in range(o0, o1):
        for a in range(3):
            for b in range(6):
                WeT[o, a, b] = B[o, 0, a] * A[o, 0, b] + B[o, 1, a] * A[o, 1, b]


@jit
def _point_pair_sums(Vinv, WeT, order, starts, bl, first, nb, tmax, p0, p1, blocks, oi, gp, Wg, rhs, seg):
    Y = np.empty((tmax, 3, 6))
    g = Wg.shape[2]
    for p in range(p0, p1):
        s0, t = starts[p], starts[p + 1] - starts[p]
        for r in range(t):
            o = order[s0 + r]
            for s in range(3):
                v0, v1, v2 = Vinv[p, s, 0], Vinv[p, s, 1], Vinv[p, s, 2]
                for u in range(6):
                    Y[r, s, u] = v0 * WeT[o, 0, u] + v1 * WeT[o, 1, u] + v2 * WeT[o, 2, u]
            # the image's share of W_e V⁻¹ [gp | W_g]: Y_oᵀ [gp_p | W_g,p], while the point's rows are at hand
            i = oi[o]
            for u in range(6):
                y0, y1, y2 = Y[r, 0, u], Y[r, 1, u], Y[r, 2, u]
                rhs[i, u] += y0 * gp[p, 0] + y1 * gp[p, 1] + y2 * gp[p, 2]
                for j in range(g):
                    seg[i, u, j] += y0 * Wg[p, 0, j] + y1 * Wg[p, 1, j] + y2 * Wg[p, 2, j]
        f = first[p]
        for r in range(t):
            for c in range(t):
                q = bl[f + r * t + c]
                if q >= nb:  # the transposed block: its pair is listed the other way round
                    continue
                ob = order[s0 + c]
                for u in range(6):
                    y0, y1, y2 = Y[r, 0, u], Y[r, 1, u], Y[r, 2, u]
                    for v in range(6):
                        blocks[q, u, v] += y0 * WeT[ob, 0, v] + y1 * WeT[ob, 1, v] + y2 * WeT[ob, 2, v]


@jit
def _track_sums(Qb, bl, first, starts, p0, p1, YT, X, Qpp):
    lo = starts[p0]
    for p in range(p0, p1):
        s0, t, f = starts[p] - lo, starts[p + 1] - starts[p], first[p]
        for r in range(t):
            for c in range(t):
                q = bl[f + r * t + c]
                for u in range(6):
                    for j in range(3):
                        acc = 0.0
                        for v in range(6):
                            acc += Qb[q, u, v] * YT[s0 + c, j, v]
                        X[s0 + r, u, j] += acc
        for r in range(t):
            for a in range(3):
                for j in range(3):
                    acc = 0.0
                    for u in range(6):
                        acc += YT[s0 + r, a, u] * X[s0 + r, u, j]
                    Qpp[p - p0, a, j] += acc


def track_sums(Qb, track_pairs, pt_starts, p0: int, p1: int, YT: np.ndarray, Qpp: np.ndarray) -> np.ndarray:
    """For the points p0..p1 (observations in point order, local rows of YT (c, 3, 6) = (V⁻¹ W_eᵀ)ᵀ per
    observation): X_o = Σ_b Q[i_o, i_b] Y_bᵀ over the observations b of o's point (c, 6, 3), returned, and
    Qpp (p1 − p0, 3, 3) += Σ_o Y_o X_o in place. ``Qb``: the image-pair blocks and their transposes
    (``BlockSchur._block_cofactors``), ``track_pairs`` their index per observation pair
    (``BlockSchur._track_pairs``). One thread: the caller runs ranges on threads."""
    bl, first = track_pairs
    X = np.zeros((len(YT), 6, 3))
    _track_sums(Qb, bl, first, pt_starts, p0, p1, np.ascontiguousarray(YT), X, Qpp)
    return X


@jit
def _inverses3(V, p0, p1, out):
    ok = True
    for p in range(p0, p1):
        a, b, c = V[p, 0, 0], V[p, 0, 1], V[p, 0, 2]
        d, e, f = V[p, 1, 1], V[p, 1, 2], V[p, 2, 2]
        c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
        c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
        det = a * c00 + b * c01 + c * c02
        if not det > 0:
            ok = False
            continue
        inv_det = 1.0 / det
        out[p, 0, 0] = c00 * inv_det
        out[p, 0, 1] = out[p, 1, 0] = c01 * inv_det
        out[p, 0, 2] = out[p, 2, 0] = c02 * inv_det
        out[p, 1, 1] = c11 * inv_det
        out[p, 1, 2] = out[p, 2, 1] = c12 * inv_det
        out[p, 2, 2] = c22 * inv_det
    return ok


@jit
def _image_rows_dot(A, oi, dce, o0, o1, out):
    for o in range(o0, o1):
        i = oi[o]
        for a in range(2):
            s = 0.0
            for b in range(6):
                s += A[o, a, b] * dce[i, b]
            out[o, a] += s


@jit
def _image_we_products(WeT, op, order, starts, i0, i1, Z, out):
    c = Z.shape[2]
    for i in range(i0, i1):
        for e in range(starts[i], starts[i + 1]):
            o = order[e]
            p = op[o]
            for a in range(6):
                w0, w1, w2 = WeT[o, 0, a], WeT[o, 1, a], WeT[o, 2, a]
                for j in range(c):
                    out[i, a, j] += w0 * Z[p, 0, j] + w1 * Z[p, 1, j] + w2 * Z[p, 2, j]


@jit
def _point_we_products(WeT, oi, order, starts, p0, p1, Y, out):
    c = Y.shape[2]
    for p in range(p0, p1):
        for e in range(starts[p], starts[p + 1]):
            o = order[e]
            i = oi[o]
            for a in range(3):
                for j in range(c):
                    s = 0.0
                    for b in range(6):
                        s += WeT[o, a, b] * Y[i, b, j]
                    out[p, a, j] += s


def camera_table(cams, k: int, g: int):
    """The camera-wide rows of ``linalg.CameraBlock`` s packed for the kernels.

    Returns (jx (R, wx), jy (R, wy), cam): the blocks' rows stacked (zero-padded to the widest),
    and cam = (block of each observation, −1 for none; its row in jx / jy; per block the
    columns of its x rows among the g camera-wide unknowns, ascending, and their number; the
    same for the y rows).
    """
    ocb, orow = np.full(k, -1, np.int64), np.zeros(k, np.int64)
    nq = len(cams)
    wx, wy = np.array([len(c.cx) for c in cams], np.int64), np.array([len(c.cy) for c in cams], np.int64)
    cxt = np.zeros((max(nq, 1), max(wx, default=0)), np.int64)
    cyt = np.zeros((max(nq, 1), max(wy, default=0)), np.int64)
    for q, c in enumerate(cams):
        cxt[q, : wx[q]], cyt[q, : wy[q]] = c.col + c.cx, c.col + c.cy
        if np.any(np.diff(c.cx) <= 0) or np.any(np.diff(c.cy) <= 0):  # pragma: no cover - CameraBlock's order
            raise AssertionError("the camera columns of a row must ascend")
    if nq == 1 and len(cams[0].obs) == k:  # one camera block over every observation: no copy
        ocb[:], orow[:] = 0, np.arange(k)
        jx, jy = cams[0].jx, cams[0].jy
    else:
        first = np.concatenate([[0], np.cumsum([len(c.obs) for c in cams])]).astype(np.int64)
        jx, jy = np.zeros((int(first[-1]), cxt.shape[1])), np.zeros((int(first[-1]), cyt.shape[1]))
        for q, c in enumerate(cams):
            ocb[c.obs], orow[c.obs] = q, first[q] + np.arange(len(c.obs))
            jx[first[q] : first[q + 1], : wx[q]], jy[first[q] : first[q + 1], : wy[q]] = c.jx, c.jy
    return np.ascontiguousarray(jx), np.ascontiguousarray(jy), (ocb, orow, cxt, wx, cyt, wy)


def image_sums(A, B, r, jx, jy, cam, order, starts, n: int, g: int, pool=None):
    """U_ee (n, 6, 6), U_eg (n, 6, g) and −J_eᵀr (n, 6) per image, W_eᵀ = BᵀA (k, 3, 6) per observation.

    ``pool``: an ``ArrayPool`` to take the outputs from (else fresh arrays)."""
    zeros, empty = (pool.zeros, pool.empty) if pool is not None else (np.zeros, np.empty)
    Uee, Ueg, gce, WeT = zeros((n, 6, 6)), zeros((n, 6, g)), zeros((n, 6)), empty((len(B), 3, 6))
    each_range(
        lambda i0, i1: _segment_sums(A, r, jx, jy, cam, order, starts, i0, i1, Uee, gce, Ueg),
        balanced_ranges(starts, workers()),
    )
    each_range(lambda o0, o1: _observation_wet(A, B, o0, o1, WeT), even_ranges(len(B), workers()))
    return Uee, Ueg, gce, WeT


def point_sums(B, r, jx, jy, cam, order, starts, m: int, g: int, pool=None):
    """V (m, 3, 3), −J_pᵀr (m, 3) and W_g (m, 3, g) per point (``pool`` as for ``image_sums``)."""
    zeros = pool.zeros if pool is not None else np.zeros
    V, gp, Wg = zeros((m, 3, 3)), zeros((m, 3)), zeros((m, 3, g))
    each_range(
        lambda p0, p1: _segment_sums(B, r, jx, jy, cam, order, starts, p0, p1, V, gp, Wg),
        balanced_ranges(starts, workers()),
    )
    return V, gp, Wg


def pair_sums(Vinv, WeT, pt_order, pt_starts, track_pairs, n_blocks: int, obs_image, gp, Wg, n_img: int):
    """The point-sharing terms of the reduced system, point by point: (blocks, rhs, seg).

    blocks (nb, 6, 6): Σ over the point-sharing observation pairs (a, b) of each image-pair block of
    W_e,a V⁻¹ W_e,bᵀ; rhs (n, 6) and seg (n, 6, g): W_e V⁻¹ gp and W_e V⁻¹ W_g per image. V⁻¹ W_eᵀ of
    a point's observations once, then every pair of its track and its [gp | W_g] rows (read once per
    point, in order). ``track_pairs`` = (block of each ordered pair, first pair of each point),
    ``BlockSchur._track_pairs``. Each thread sums into its own arrays.
    """
    bl, first = track_pairs
    tmax = int(np.max(np.diff(pt_starts), initial=1))
    g = Wg.shape[2]

    def one(p0: int, p1: int):
        out = (np.zeros((n_blocks, 6, 6)), np.zeros((n_img, 6)), np.zeros((n_img, 6, g)))
        _point_pair_sums(Vinv, WeT, pt_order, pt_starts, bl, first, n_blocks, tmax, p0, p1, out[0], obs_image, gp, Wg,
                         out[1], out[2])  # fmt: skip
        return out

    parts = each_range(one, balanced_ranges(first, workers()))
    if len(parts) == 1:
        return parts[0]
    return tuple(sum(part[j] for part in parts) for j in range(3))


def inverses3(V: np.ndarray) -> np.ndarray | None:
    """Inverses of symmetric 3 × 3 matrices (m, 3, 3) by cofactors (upper triangle read), two threads;
    None when a determinant is not positive. The operations of ``linalg.inv3``'s formulas, in their order."""
    V = np.ascontiguousarray(V, dtype=float)
    out = np.empty_like(V)
    ok = each_range(lambda p0, p1: _inverses3(V, p0, p1, out), even_ranges(len(V), workers()))
    return out if all(ok) else None


def image_rows_dot(A, obs_image, dce: np.ndarray, out: np.ndarray) -> np.ndarray:
    """out (k, 2) += A_o dce[image of o] per observation (A (k, 2, 6), dce (n, 6)), in place; returns out.

    numpy's batched matmul of the (2, 6) rows took 0.5 s per call at 2.5 million observations.
    """
    dce = np.ascontiguousarray(dce, dtype=float)
    each_range(lambda o0, o1: _image_rows_dot(A, obs_image, dce, o0, o1, out), even_ranges(len(A), workers()))
    return out


def image_we_products(WeT, obs_point, img_order, img_starts, Z: np.ndarray) -> np.ndarray:
    """W_e Z (n, 6, c) for Z (m, 3, c): per image, the sum over its observations of W_e,o Z[point of o]."""
    out = np.zeros((len(img_starts) - 1, 6, Z.shape[2]))
    Z = np.ascontiguousarray(Z)
    each_range(
        lambda i0, i1: _image_we_products(WeT, obs_point, img_order, img_starts, i0, i1, Z, out),
        balanced_ranges(img_starts, workers()),
    )
    return out


def point_we_products(WeT, obs_image, pt_order, pt_starts, Y: np.ndarray) -> np.ndarray:
    """W_eᵀ Y (m, 3, c) for Y (n, 6, c): per point, the sum over its observations of W_e,oᵀ Y[image of o]."""
    out = np.zeros((len(pt_starts) - 1, 3, Y.shape[2]))
    Y = np.ascontiguousarray(Y)
    each_range(
        lambda p0, p1: _point_we_products(WeT, obs_image, pt_order, pt_starts, p0, p1, Y, out),
        balanced_ranges(pt_starts, workers()),
    )
    return out


@jit
def _owner_sums(J, f, owner, col, out):
    w = J.shape[1]
    for r in range(J.shape[0]):
        o, c, fr = owner[r], col[r], f[r]
        for i in range(w):
            out[w * o + i, c] += J[r, i] * fr


def owner_sums(J: np.ndarray, f: np.ndarray, owner, col: np.ndarray, n_owner: int, n_col: int) -> np.ndarray:
    """(w · n_owner, n_col), Fortran order: at row w · owner + i, column c, Σ J[r, i] f[r] over the rows r with
    that owner and column, in row order (J (R, w); ``owner`` an array or one owner for every row)."""
    out = np.zeros((J.shape[1] * n_owner, n_col), order="F")
    owner = np.broadcast_to(np.asarray(owner, dtype=np.int64), (len(J),))
    _owner_sums(np.ascontiguousarray(J), np.ascontiguousarray(f, dtype=float), owner, np.asarray(col, np.int64), out)
    return out


@jit
def _point_variance_terms(B, d, cols, c0, c1, Vinv, WeT, Wg, order, starts, oi, ne, p0, p1, y, qp):
    nc = c1 - c0
    g = Wg.shape[2]
    p = np.zeros((3, nc))
    vp = np.zeros((3, nc))
    for pt in range(p0, p1):
        p[:] = 0.0
        for e in range(starts[pt], starts[pt + 1]):
            o = order[e]
            for a in range(2):
                c = cols[a, o]
                if c0 <= c < c1:
                    for j in range(3):
                        p[j, c - c0] += B[o, a, j] * d[o, a]
        for j in range(3):
            for c in range(nc):
                vp[j, c] = Vinv[pt, j, 0] * p[0, c] + Vinv[pt, j, 1] * p[1, c] + Vinv[pt, j, 2] * p[2, c]
        for c in range(nc):
            qp[c] += p[0, c] * vp[0, c] + p[1, c] * vp[1, c] + p[2, c] * vp[2, c]
        if ne:
            for e in range(starts[pt], starts[pt + 1]):
                o = order[e]
                r0 = 6 * oi[o]
                for b in range(6):
                    for c in range(nc):
                        y[r0 + b, c] -= WeT[o, 0, b] * vp[0, c] + WeT[o, 1, b] * vp[1, c] + WeT[o, 2, b] * vp[2, c]
        for q in range(g):
            for c in range(nc):
                y[ne + q, c] -= Wg[pt, 0, q] * vp[0, c] + Wg[pt, 1, q] * vp[1, c] + Wg[pt, 2, q] * vp[2, c]


def point_variance_terms(B, d, cols, c0: int, c1: int, Vinv, WeT, Wg, pt_order, pt_starts, obs_image, y) -> np.ndarray:
    """For the columns c0:c1 of Z (d[o, a] in row 2o + a, column cols[a, o]): p = Jpᵀ Z per point, y −= W V⁻¹ p
    in place (y (6n + g, c1 − c0): J_cᵀ Z), and pᵀ V⁻¹ p per column (returned), with no (3m, c) array.

    Two threads over ranges of points; points of both write the same images' rows of y, so the second
    range sums into its own y, added at the end."""
    ne = y.shape[0] - Wg.shape[2]
    d, cols = np.ascontiguousarray(d), np.ascontiguousarray(cols, dtype=np.int64)

    def run(p0: int, p1: int):
        mine = y if p0 == 0 else np.zeros_like(y)
        qp = np.zeros(c1 - c0)
        _point_variance_terms(B, d, cols, c0, c1, Vinv, WeT, Wg, pt_order, pt_starts, obs_image, ne, p0, p1, mine, qp)
        return mine, qp

    parts = each_range(run, balanced_ranges(pt_starts, workers()))
    for mine, _ in parts[1:]:
        y += mine
    return sum((qp for _, qp in parts[1:]), parts[0][1])


@jit
def _point_cross_terms(Vinv, WeT, oi, order, starts, q, ne, p0, p1, t, out, base):
    k = q.shape[0]
    for p in range(p0, p1):
        tp = t[p - p0]  # (3, k): W_g,p q_gᵀ from BLAS, the images' share added here
        if ne:
            for e in range(starts[p], starts[p + 1]):
                o = order[e]
                c0 = 6 * oi[o]
                for a in range(3):
                    for j in range(k):
                        s = 0.0
                        for b in range(6):
                            s += WeT[o, a, b] * q[j, c0 + b]
                        tp[a, j] += s
        for j in range(k):
            for a in range(3):
                out[j, p - base, a] = -(Vinv[p, a, 0] * tp[0, j] + Vinv[p, a, 1] * tp[1, j] + Vinv[p, a, 2] * tp[2, j])


_CROSS_CHUNK = 8192  # points per BLAS product W_g q_gᵀ: (3 · 8192, k) per thread, 8.6 MB for grun44


def point_cross_terms(
    Vinv, WeT, Wg, obs_image, pt_order, pt_starts, q: np.ndarray, ne: int, points: tuple[int, int] | None = None
) -> np.ndarray:
    """−V⁻¹ (q W)ᵀ per point, (len(q), m, 3), for rows q (·, n) over the reduced unknowns (ne of them the
    images'): the cross cofactors Q_kp = −(Qcc W V⁻¹)_kp when q holds rows of Qcc; per point, two threads.
    ``points`` (p0, p1): those points only, (len(q), p1 − p0, 3).

    The camera-wide share W_g,p q_gᵀ is one serial BLAS product per chunk of points (a dense (3c × g)(g × k)
    product: grun44's 47 × 44 per point), the images' share and V⁻¹ a compiled loop over the chunk."""
    from .linalg import sdot

    q = np.ascontiguousarray(q, dtype=float)
    k, g = len(q), Wg.shape[2]
    p0, p1 = (0, len(pt_starts) - 1) if points is None else points
    out = np.empty((k, p1 - p0, 3))
    qg = np.ascontiguousarray(q[:, ne:].T)  # (g, k)

    def run(r0: int, r1: int) -> None:
        for c0 in range(r0, r1, _CROSS_CHUNK):
            c1 = min(r1, c0 + _CROSS_CHUNK)
            if g:
                t = sdot(Wg[c0:c1].reshape(-1, g), qg).reshape(c1 - c0, 3, k)
            else:
                t = np.zeros((c1 - c0, 3, k))
            _point_cross_terms(Vinv, WeT, obs_image, pt_order, pt_starts, q, ne, c0, c1, t, out, p0)

    ranges = balanced_ranges(pt_starts[p0 : p1 + 1] - pt_starts[p0], workers())
    each_range(run, [(p0 + a, p0 + b) for a, b in ranges])
    return out
