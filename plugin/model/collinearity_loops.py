"""The collinearity equations with APs as one compiled loop over observations (``orthoap.compiled``).

The same quantities as ``collinearity.predict`` and ``collinearity.jacobian_blocks`` (the
equations are in ``collinearity``'s docstring), in one pass per observation without
per-observation temporaries: weighted residuals r (k, 2) and, when asked, the weighted rows
A (k, 2, 6) (δC, δθ), B (k, 2, 3) (δX), and the camera-wide rows jx (k, wx) / jy (k, wy).

Each camera's AP values enter as six polynomials in the normalised ideal coordinates
(ξ / b, η / b), coefficients flattened with the ξ power major: Δx, ∂Δx/∂ξ, ∂Δx/∂η, Δy, ∂Δy/∂ξ,
∂Δy/∂η (``camera_polynomials``). The AP basis rows (the Jacobian's AP columns) come from one
camera's coefficient matrices, since the block-structured Jacobian allows APs on one camera only.
"""

from __future__ import annotations

import numpy as np

from ..compiled import each_range, even_ranges, jit, workers

__all__ = ["camera_polynomials", "weighted_residuals", "weighted_rows"]


@jit
def _loop(R, C, X, oi, op, oc, cam, poly, deg, base, obs_xy, w, Cx, Cy, io, eo, jac, o0, o1, r, A, B, jx, jy):
    # Cx, Cy: (column starts, monomial rows, coefficients) of the AP basis, column by column
    mono = np.empty(poly.shape[2])
    xp = np.empty(max(deg.max() + 1, 1) if deg.shape[0] else 1)
    yp = np.empty_like(xp)
    v = np.zeros(6)
    m = np.empty((2, 3))
    ja = 2 * io  # first AP column of the camera-wide rows
    for o in range(o0, o1):
        i, p_, q = oi[o], op[o], oc[o]
        d0, d1, d2 = X[p_, 0] - C[i, 0], X[p_, 1] - C[i, 1], X[p_, 2] - C[i, 2]
        px = R[i, 0, 0] * d0 + R[i, 1, 0] * d1 + R[i, 2, 0] * d2
        py = R[i, 0, 1] * d0 + R[i, 1, 1] * d1 + R[i, 2, 1] * d2
        pz = R[i, 0, 2] * d0 + R[i, 1, 2] * d1 + R[i, 2, 2] * d2
        c = cam[q, 0]
        iz = 1.0 / pz
        xi, eta = -c * px * iz, -c * py * iz
        x, y = xi + cam[q, 1], eta + cam[q, 2]
        dq = deg[q]
        if dq >= 0:
            xp[0] = yp[0] = 1.0
            sx, sy = xi / base[q], eta / base[q]
            for e in range(1, dq + 1):
                xp[e], yp[e] = xp[e - 1] * sx, yp[e - 1] * sy
            for a in range(dq + 1):
                for b in range(dq + 1):
                    mono[a * (dq + 1) + b] = xp[a] * yp[b]
            nm = (dq + 1) * (dq + 1)
            for t in range(6):
                s = 0.0
                for e in range(nm):
                    s += mono[e] * poly[q, t, e]
                v[t] = s
            x += v[0]
            y += v[3]
        w0, w1 = w[o, 0], w[o, 1]
        r[o, 0], r[o, 1] = (x - obs_xy[o, 0]) * w0, (y - obs_xy[o, 1]) * w1
        if not jac:
            continue
        f = -c * iz
        m[0, 0], m[0, 1], m[0, 2] = f, 0.0, -xi * iz
        m[1, 0], m[1, 1], m[1, 2] = 0.0, f, -eta * iz
        dcx, dcy = xi / c, eta / c
        if dq >= 0:  # (I + ∂Δ/∂(ξ, η)) applied to the rows and to ∂(ξ, η)/∂c
            for k in range(3):
                a0, a1 = m[0, k], m[1, k]
                m[0, k] = a0 + v[1] * a0 + v[2] * a1
                m[1, k] = a1 + v[4] * a0 + v[5] * a1
            dcx, dcy = dcx + v[1] * dcx + v[2] * dcy, dcy + v[4] * dcx + v[5] * dcy
        for a in range(2):
            wa = w0 if a == 0 else w1
            for j in range(3):
                bj = m[a, 0] * R[i, j, 0] + m[a, 1] * R[i, j, 1] + m[a, 2] * R[i, j, 2]
                B[o, a, j] = bj * wa
                if eo:
                    A[o, a, j] = -bj * wa
            if eo:
                A[o, a, 3] = (m[a, 1] * pz - m[a, 2] * py) * wa
                A[o, a, 4] = (m[a, 2] * px - m[a, 0] * pz) * wa
                A[o, a, 5] = (m[a, 0] * py - m[a, 1] * px) * wa
        if io:
            jx[o, 0], jx[o, 1] = dcx * w0, w0
            jy[o, 0], jy[o, 1] = dcy * w1, w1
        if dq >= 0:  # the nonzero coefficients only, in the dense sum's order: the same bits
            xs, xr, xv = Cx
            for c_ in range(len(xs) - 1):
                s = 0.0
                for t in range(xs[c_], xs[c_ + 1]):
                    s += mono[xr[t]] * xv[t]
                jx[o, ja + c_] = s * w0
            ys, yr, yv = Cy
            for c_ in range(len(ys) - 1):
                s = 0.0
                for t in range(ys[c_], ys[c_ + 1]):
                    s += mono[yr[t]] * yv[t]
                jy[o, ja + c_] = s * w1


def camera_polynomials(cameras) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per camera: (c, x0, y0) (n, 3), the six AP polynomials (n, 6, D), their degree (−1: no APs), b."""
    nc = len(cameras)
    D = max([(cam.ap.degree + 1) ** 2 for cam in cameras if cam.ap.n] or [1])
    cam = np.array([[c.c, c.x0, c.y0] for c in cameras], float).reshape(nc, 3)
    poly, deg, base = np.zeros((nc, 6, D)), np.full(nc, -1, np.int64), np.ones(nc)
    for q, c in enumerate(cameras):
        ap = c.ap
        if not ap.n:
            continue
        d = ap.degree
        k = np.arange(1, d + 1, dtype=float)
        rows = []
        for coef in (ap.cx, ap.cy):
            a = np.tensordot(c.ap_values, coef, axes=1)  # (d + 1, d + 1): ξ power, η power
            dxi, deta = np.zeros_like(a), np.zeros_like(a)
            dxi[:-1, :] = a[1:, :] * k[:, None]
            deta[:, :-1] = a[:, 1:] * k[None, :]
            rows += [a.ravel(), dxi.ravel() / ap.base, deta.ravel() / ap.base]
        poly[q, :, : (d + 1) ** 2] = np.stack(rows)
        deg[q], base[q] = d, ap.base
    return cam, poly, deg, base


def _run(block, w_obs, jac, eo=False, io=False, Cx=None, Cy=None, wx=0, wy=0, empty=np.empty):
    k = block.n_obs
    cam, poly, deg, base = camera_polynomials(block.cameras)
    r = empty((k, 2))
    A = empty((k, 2, 6)) if jac and eo else np.empty((1, 2, 6))
    B = empty((k, 2, 3)) if jac else np.empty((1, 2, 3))
    jx, jy = (empty((k, wx)), empty((k, wy))) if jac else (np.empty((1, 0)), np.empty((1, 0)))
    Cx, Cy = _columns(Cx), _columns(Cy)
    args = (block.R, block.C, block.X, block.obs_image, block.obs_point, block.obs_camera, cam, poly, deg, base)
    args += (block.obs_xy, np.ascontiguousarray(w_obs, float), Cx, Cy, io, eo, jac)
    each_range(lambda o0, o1: _loop(*args, o0, o1, r, A, B, jx, jy), even_ranges(k, workers()))
    return r, (A if jac and eo else None), B, jx, jy


def _columns(M: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The AP coefficient matrix M (D, w) column by column: (starts (w + 1,), monomial rows, values) of its
    nonzeros, rows ascending within a column (Grün's basis rows are one to nine monomials of 25: 84 products
    per image row instead of 600)."""
    if M is None:
        return np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0)
    M = np.asarray(M, float)
    col, row = np.nonzero(M.T)  # by column of M, then its rows ascending
    starts = np.concatenate([[0], np.cumsum(np.bincount(col, minlength=M.shape[1]))]).astype(np.int64)
    return starts, row.astype(np.int64), np.ascontiguousarray(M[row, col], dtype=float)


def weighted_residuals(block, w_obs: np.ndarray) -> np.ndarray:
    """(predicted − observed) · weight per image coordinate (k, 2), every camera's APs applied."""
    return _run(block, w_obs, False)[0]


def weighted_rows(
    block, w_obs: np.ndarray, eo: bool, io: bool, Cx: np.ndarray | None, Cy: np.ndarray | None, empty=np.empty
):
    """(r, A or None, B, jx, jy): residuals and Jacobian rows, all weighted.

    jx / jy hold, when ``io``, ∂x/∂c and ∂x/∂x0 (∂y/∂c and ∂y/∂y0), then the AP basis rows
    mono · Cx (mono · Cy), Cx (D, wx) the coefficient columns of the APs acting on x. ``empty``:
    what allocates the five outputs (``np.empty``, or an ``ArrayPool``'s).
    """
    wx = 2 * io + (0 if Cx is None else Cx.shape[1])
    wy = 2 * io + (0 if Cy is None else Cy.shape[1])
    return _run(block, w_obs, True, eo, io, Cx, Cy, wx, wy, empty)
