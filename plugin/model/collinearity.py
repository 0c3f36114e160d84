"""Collinearity with APs: predicted image coordinates and analytic Jacobians.

Per observation (image j, point i, camera of image j):

    p = R_jᵀ (X_i - C_j)                      camera frame
    ξ = -c p_x / p_z,  η = -c p_y / p_z       ideal, relative to the PP
    x = x0 + ξ + Δx(ξ, η),  y = y0 + η + Δy(ξ, η)

Unknown increments: δC (3), δθ (3, right-multiplied rotation vector:
R ← R · exp([δθ]×), so ∂p/∂δθ = [p]×), δX (3), δc, δx0, δy0, δb (APs).
``predict`` and ``weighted_jacobian`` are vectorised over observations (the only
loop is over cameras, each has its own AP set); ``jacobian_blocks`` and the cost
of a trial step use the compiled loop of ``collinearity_loops``. ``weighted_jacobian`` lays the weighted camera-side
Jacobian out as a CSR matrix whose data array also serves as the per-observation
blocks of the normal equations (no second copy).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..solve.linalg import CameraBlock, sdot
from .block import Block

__all__ = [
    "Prediction",
    "predict",
    "ap_terms",
    "weighted_jacobian",
    "point_jacobian_csr",
    "jacobian_blocks",
    "same_state",
]


@dataclass
class Prediction:
    """Predicted coordinates (n_obs, 2) and, when asked for, the Jacobian blocks."""

    xy: np.ndarray
    p_cam: np.ndarray
    ideal: np.ndarray
    d_eo: np.ndarray | None = None  # (n_obs, 2, 6): δC then δθ
    d_point: np.ndarray | None = None  # (n_obs, 2, 3)
    d_io: np.ndarray | None = None  # (n_obs, 2, 3): c, x0, y0
    d_ap: list | None = None  # per camera: (obs indices, (n_cam_obs, 2, n_ap))


def _powers(t: np.ndarray, d: int) -> np.ndarray:
    """t**0 .. t**d as (N, d + 1), by repeated products."""
    out = np.empty((len(t), d + 1))
    out[:, 0] = 1.0
    for e in range(1, d + 1):
        out[:, e] = out[:, e - 1] * t
    return out


def _tall(M: np.ndarray, C: np.ndarray) -> np.ndarray:
    """M (N × D) @ C (D × q) with single-threaded BLAS calls (``linalg.sdot``)."""
    return sdot(M, C)


def _monomials(ap, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    d = ap.degree
    xp = _powers(x / ap.base, d)
    yp = _powers(y / ap.base, d)
    return (xp[:, :, None] * yp[:, None, :]).reshape(len(x), -1)


def ap_delta(ap, values: np.ndarray, mono: np.ndarray, jacobian: bool):
    """Δ (N, 2) and, with ``jacobian``, ∂Δ/∂(x, y) (N, 2, 2) from the monomials (same values as ``APSet``)."""
    d = ap.degree
    k = np.arange(1, d + 1, dtype=float)
    cols = []
    for coef in (ap.cx, ap.cy):
        a = np.tensordot(values, coef, axes=1)
        cols.append(a.ravel())
        if jacobian:
            dxi = np.zeros_like(a)
            dxi[:-1, :] = a[1:, :] * k[:, None]
            deta = np.zeros_like(a)
            deta[:, :-1] = a[:, 1:] * k[None, :]
            cols += [dxi.ravel() / ap.base, deta.ravel() / ap.base]
    v = _tall(mono, np.stack(cols, axis=1))
    if not jacobian:
        return np.ascontiguousarray(v), None
    dd = np.empty((len(mono), 2, 2))
    dd[:, 0, 0], dd[:, 0, 1], dd[:, 1, 0], dd[:, 1, 1] = v[:, 1], v[:, 2], v[:, 4], v[:, 5]
    return np.column_stack([v[:, 0], v[:, 3]]), dd


def ap_columns(ap, mono: np.ndarray) -> np.ndarray:
    """Basis columns (N, 2, n): ∂Δx/∂b_k in row 0, ∂Δy/∂b_k in row 1."""
    n = ap.n
    C2 = np.concatenate([ap.cx.reshape(n, -1), ap.cy.reshape(n, -1)]).T  # (D, 2n)
    return _tall(mono, C2).reshape(len(mono), 2, n)


def ap_terms(ap, values: np.ndarray, x: np.ndarray, y: np.ndarray, jacobian: bool = True):
    """(jx, jy, Δ, ∂Δ/∂(x, y)) of an AP set at ideal coordinates x, y (same values as ``APSet`` gives)."""
    mono = _monomials(ap, x, y)
    delta, dd = ap_delta(ap, values, mono, jacobian)
    cols = ap_columns(ap, mono)
    return cols[:, 0], cols[:, 1], delta, dd


def _project(block: Block):
    """(R_iᵀ per observation, p, c per observation, 1/p_z, f = -c/p_z, ideal, xy without APs)."""
    oi, op = block.obs_image, block.obs_point
    cams = block.cameras
    cam_of_obs = block.obs_camera
    rk = block.R[oi]
    p = np.einsum("kji,kj->ki", rk, block.X[op] - block.C[oi])  # the original expression (same rounding)
    RT = np.swapaxes(rk, 1, 2)
    c = np.array([cam.c for cam in cams])[cam_of_obs]
    inv_z = 1.0 / p[:, 2]
    f = -c * inv_z
    ideal = -c[:, None] * p[:, :2] * inv_z[:, None]
    xy = ideal + np.array([[cam.x0, cam.y0] for cam in cams]).reshape(-1, 2)[cam_of_obs]
    return RT, p, c, inv_z, f, ideal, xy


def _cam_rows(block: Block, j: int):
    """Observation rows of camera j (a slice when the block has one camera)."""
    return np.flatnonzero(block.obs_camera == j) if len(block.cameras) > 1 else slice(None)


def _d_ideal(f, inv_z, ideal, dd) -> np.ndarray:
    """∂(measured)/∂p (k, 2, 3) = (I + ∂Δ/∂(ξ, η)) · f [[1, 0, -p_x/p_z], [0, 1, -p_y/p_z]]."""
    m = np.zeros((len(f), 2, 3))
    m[:, 0, 0] = f
    m[:, 1, 1] = f
    m[:, 0, 2] = -ideal[:, 0] * inv_z
    m[:, 1, 2] = -ideal[:, 1] * inv_z
    if dd is not None:
        m += np.matmul(dd, m)
    return m


def _rot_part(m: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """out = m · [p]× row by row (row × p), the rotation columns of the EO Jacobian."""
    px, py, pz = p[:, None, 0], p[:, None, 1], p[:, None, 2]
    out[..., 0] = m[..., 1] * pz - m[..., 2] * py
    out[..., 1] = m[..., 2] * px - m[..., 0] * pz
    out[..., 2] = m[..., 0] * py - m[..., 1] * px


def predict(block: Block, jacobian: bool = False) -> Prediction:
    """Project every observation of the block; optionally with the Jacobian blocks."""
    RT, p, c, inv_z, f, ideal, xy = _project(block)
    k = block.n_obs
    dd = None
    d_ap = [] if jacobian else None
    for j, cam in enumerate(block.cameras):
        if cam.ap.n == 0:
            if jacobian:
                d_ap.append((np.zeros(0, np.int64), np.zeros((0, 2, 0))))
            continue
        idx = _cam_rows(block, j)
        mono = _monomials(cam.ap, ideal[idx, 0], ideal[idx, 1])
        delta, ddj = ap_delta(cam.ap, cam.ap_values, mono, jacobian)
        xy[idx] += delta
        if jacobian:
            if dd is None:
                dd = np.zeros((k, 2, 2))
            dd[idx] = ddj
            d_ap.append((np.arange(k)[idx], ap_columns(cam.ap, mono)))
    pred = Prediction(xy=xy, p_cam=p, ideal=ideal)
    if not jacobian:
        return pred
    m = _d_ideal(f, inv_z, ideal, dd)
    d_point = np.matmul(m, RT)
    d_eo = np.empty((k, 2, 6))
    d_eo[:, :, :3] = -d_point
    _rot_part(m, p, d_eo[:, :, 3:])
    d_io = np.zeros((k, 2, 3))
    d_io[:, :, 0] = ideal / c[:, None]
    if dd is not None:
        d_io[:, :, 0] += np.einsum("kab,kb->ka", dd, d_io[:, :, 0])
    d_io[:, 0, 1] = 1.0
    d_io[:, 1, 2] = 1.0
    pred.d_eo, pred.d_point, pred.d_io, pred.d_ap = d_eo, d_point, d_io, d_ap
    return pred


def _camera_columns(block: Block, io_offset, ap_offset, ne: int):
    """Per camera: (first camera-wide column, refine IO?, n APs refined), or None when it has none."""
    out = []
    for j, cam in enumerate(block.cameras):
        io = io_offset[j] >= 0
        n_ap = cam.ap.n if ap_offset[j] >= 0 else 0
        if not io and not n_ap:
            out.append(None)
            continue
        first = io_offset[j] if io else ap_offset[j]
        out.append((int(first) - ne, bool(io), int(n_ap)))
    return out


def weighted_jacobian(pred: Prediction, block: Block, eo: bool, io_offset, ap_offset, w_obs: np.ndarray, n_cols: int):
    """The weighted camera-side Jacobian Jc (CSR, 2 rows per observation) and its blocks.

    Returns (Jc, A, cams): A (k, 2, 6) the exterior-orientation block (or None),
    cams the ``CameraBlock`` of every camera with camera-wide unknowns. When all
    observations carry the same number of camera-wide unknowns, A and the
    camera blocks are views into Jc.data.
    """
    k = block.n_obs
    ne = 6 * block.n_images if eo else 0
    cols = _camera_columns(block, io_offset, ap_offset, ne)
    cam_of_obs = block.obs_camera
    g_cam = np.array([0 if c is None else 3 * c[1] + c[2] for c in cols], np.int64)
    g_obs = g_cam[cam_of_obs]
    e6 = 6 if eo else 0
    d_ap = {j: dap for j, (idx, dap) in enumerate(pred.d_ap) if dap.size}
    uniform = bool(np.all(g_obs == g_obs[0])) if k else True
    L = e6 + (int(g_obs[0]) if k else 0)
    idx_t = np.int32 if max(2 * k * L, n_cols) < 2**31 - 1 else np.int64
    if uniform:
        data = np.empty((k, 2, L))
        indices = np.empty((k, 2, L), idx_t)
        indptr = np.arange(0, 2 * k * L + 1, L, dtype=idx_t) if L else np.zeros(2 * k + 1, idx_t)
    else:
        row_len = np.repeat(e6 + g_obs, 2)
        indptr = np.concatenate([[0], np.cumsum(row_len)]).astype(idx_t)
        data = np.empty(int(indptr[-1]))
        indices = np.empty(int(indptr[-1]), idx_t)
    A = None
    if eo:
        if uniform:
            A = data[:, :, :6]
            np.multiply(pred.d_eo, w_obs[:, :, None], out=A)
            indices[:, :, :6] = 6 * block.obs_image[:, None, None] + np.arange(6)
        else:
            A = pred.d_eo * w_obs[:, :, None]
            pos = indptr[:-1].reshape(k, 2)[:, :, None] + np.arange(6)
            data[pos] = A
            indices[pos] = 6 * block.obs_image[:, None, None] + np.arange(6)
    cams = []
    for j, c in enumerate(cols):
        if c is None:
            continue
        first, io, n_ap = c
        obs = np.flatnonzero(cam_of_obs == j) if len(cols) > 1 else np.arange(k)
        if obs.size == 0:
            continue
        g = 3 * io + n_ap
        parts = ([pred.d_io[obs]] if io else []) + ([d_ap[j]] if n_ap else [])
        J = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=2)
        J = J * w_obs[obs][:, :, None]
        col_idx = ne + first + np.arange(g)
        if uniform:
            sl = slice(e6, e6 + g)
            if len(obs) == k:
                data[:, :, sl] = J
                indices[:, :, sl] = col_idx
                J = data[:, :, sl]
            else:
                data[obs, :, sl] = J
                indices[obs, :, sl] = col_idx
        else:
            pos = indptr[:-1].reshape(k, 2)[obs][:, :, None] + e6 + np.arange(g)
            data[pos] = J
            indices[pos] = col_idx
        cams.append(CameraBlock.from_dense(obs, first, J))
    Jc = sp.csr_matrix((data.ravel(), indices.ravel(), indptr), shape=(2 * k, n_cols))
    return Jc, A, cams


def point_jacobian_csr(B: np.ndarray, obs_point: np.ndarray, n_points: int) -> sp.csr_matrix:
    """The weighted point Jacobian Jp (2 rows per observation, 3 columns per point) from B (k, 2, 3)."""
    k = len(B)
    idx_t = np.int32 if 3 * n_points < 2**31 - 1 else np.int64
    indices = np.broadcast_to((3 * obs_point)[:, None, None] + np.arange(3), (k, 2, 3)).astype(idx_t).ravel()
    indptr = np.arange(0, 6 * k + 1, 3, dtype=idx_t)
    return sp.csr_matrix((B.ravel(), indices, indptr), shape=(2 * k, 3 * n_points))


def _uniform_columns(block: Block, io_offset, ap_offset, ne: int):
    """(first column, IO refined, n APs) shared by every observation, or None when cameras differ."""
    cols = _camera_columns(block, io_offset, ap_offset, ne)
    used = {cols[j] for j in np.unique(block.image_camera)} if block.n_images else set()
    if len(used) != 1:
        return None
    col = used.pop()
    return (0, False, 0) if col is None else col


def jacobian_blocks(
    block: Block, eo: bool, io_offset, ap_offset, w_obs: np.ndarray, n_cols: int, cache: dict, empty=np.empty
):
    """Weighted residuals and Jacobian blocks of the block-structured normal equations (one compiled pass, no CSR).

    Returns (r, Jc, A, cams, B) as ``weighted_jacobian`` plus r (k, 2) and B (k, 2, 3); Jc is a
    function that builds the CSR matrix on first use (the iterations need only the blocks; the
    camera blocks keep each image row's nonzero columns only, see ``CameraBlock``);
    None when the cameras' unknown columns differ (use ``predict`` + ``weighted_jacobian``).
    ``empty`` allocates the per-observation arrays (``weighted_rows``).
    """
    ne = 6 * block.n_images if eo else 0
    col = _uniform_columns(block, io_offset, ap_offset, ne)
    if col is None or (len(block.cameras) > 1 and col[2]):
        return None
    first, io, n_ap = col
    k, e6, g = block.n_obs, (6 if eo else 0), 3 * io + n_ap
    oi = block.obs_image
    # Camera-wide columns each image row depends on (local to the camera): c and x0 / y0, then the APs
    # whose Δx / Δy is not identically zero.
    ap_cam = next((cam.ap for cam in block.cameras if cam.ap.n), None) if n_ap else None
    apx = np.flatnonzero(np.any(ap_cam.cx != 0, axis=(1, 2))) if n_ap else np.zeros(0, np.int64)
    apy = np.flatnonzero(np.any(ap_cam.cy != 0, axis=(1, 2))) if n_ap else np.zeros(0, np.int64)
    cx = np.concatenate([[0, 1] if io else [], 3 * io + apx]).astype(np.int64)
    cy = np.concatenate([[0, 2] if io else [], 3 * io + apy]).astype(np.int64)
    Cx = ap_cam.cx.reshape(ap_cam.n, -1)[apx].T if n_ap else None
    Cy = ap_cam.cy.reshape(ap_cam.n, -1)[apy].T if n_ap else None
    from .collinearity_loops import weighted_rows  # numba: imported with the first Jacobian

    r, A, B, jx, jy = weighted_rows(block, w_obs, eo, bool(io), Cx, Cy, empty)

    def build() -> sp.csr_matrix:
        """Jc as CSR: row 2o the x row (EO columns, then ``cx``), row 2o + 1 the y row."""
        lx, ly = e6 + len(cx), e6 + len(cy)
        idx_t = np.int32 if max(k * (lx + ly), n_cols) < 2**31 - 1 else np.int64
        eo_cols = [6 * oi[:, None] + np.arange(6)] if eo else []
        vals = ([A[:, 0]] if eo else []) + [jx] + ([A[:, 1]] if eo else []) + [jy]
        cols = eo_cols + [np.broadcast_to(ne + first + cx, (k, len(cx)))]
        cols += eo_cols + [np.broadcast_to(ne + first + cy, (k, len(cy)))]
        indptr = np.concatenate([[0], np.cumsum(np.tile([lx, ly], k))]).astype(idx_t)
        data = np.concatenate(vals, axis=1).ravel()
        indices = np.concatenate(cols, axis=1).astype(idx_t).ravel()
        return sp.csr_matrix((data, indices, indptr), shape=(2 * k, n_cols))

    cb = [CameraBlock(np.arange(k), first, g, jx, cx, jy, cy)] if g else []
    return r, build, A, cb, B


def point_jacobian_cached(B: np.ndarray, obs_point: np.ndarray, n_points: int, cache: dict) -> sp.csr_matrix:
    """``point_jacobian_csr`` with its index arrays kept in ``cache``."""
    k = len(B)
    key = ("jp", k, n_points)
    if key not in cache:
        cache[key] = point_jacobian_csr(np.zeros((k, 2, 3)), obs_point, n_points)
    t = cache[key]
    return sp.csr_matrix((B.ravel(), t.indices, t.indptr), shape=t.shape)


def same_state(a: Block, b: Block) -> bool:
    """Whether two states of one block have the same orientations, points and camera parameters."""
    if a is b:
        return True
    same = all(np.array_equal(getattr(a, f), getattr(b, f)) for f in ("C", "R", "X"))
    return same and all(
        (ca.c, ca.x0, ca.y0) == (cb.c, cb.x0, cb.y0) and np.array_equal(ca.ap_values, cb.ap_values)
        for ca, cb in zip(a.cameras, b.cameras)
    )
