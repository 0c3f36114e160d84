"""Solving the reduced (camera) system: dense Cholesky, CHOLMOD or sparse LU, one interface.

The reduced system is symmetric positive definite once the datum is fixed.
``dense`` uses LAPACK Cholesky; ``sparse`` uses CHOLMOD's supernodal Cholesky
(the optional ``cholmod`` extra: cvxopt or scikit-sparse, ``orthoap.solve.cholmod``) when it is installed, otherwise
orthoap's own compiled supernodal Cholesky (``orthoap.solve.supernodal``). ``auto`` picks CHOLMOD
when it is there (it was faster than dense LAPACK at every size measured on
the 2-core machine, see benchmarks/README.md), else dense up to ``DENSE_MAX``
unknowns and the supernodal Cholesky above. SuperLU (symmetric mode, minimum-degree
ordering) names the dependent unknowns of a rank-deficient matrix.

A sparse matrix handed to ``factor`` or ``rank_check`` with ``upper=True``
holds the upper triangle (row ≤ column); entries below the diagonal are
ignored. That is the form ``BlockSchur`` assembles.

The second half of the module is the block-structured Schur complement of
bundle adjustment (``SchurStructure``, ``BlockSchur``): the normal equations
of image observations kept as per-observation 2 × 6 (exterior orientation),
2 × 3 (point) and 2 × g (camera-wide unknowns: interior orientation and APs)
blocks, with the points eliminated in 3 × 3 blocks. The sums over observations,
points and track pairs are the compiled loops of ``kernels``; Python loops run
over cameras (each camera has its own AP set), never over observations.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import RankDeficientError
from ..threads import each_range, even_ranges, spare_threads
from .cholmod import BACKEND as _CHOLMOD_BACKEND
from .cholmod import NotPositiveDefinite
from .cholmod import analyze as _cholmod_analyze
from .pool import ArrayPool

HAVE_CHOLMOD = _CHOLMOD_BACKEND is not None  # optional: scikit-sparse or cvxopt (``orthoap.solve.cholmod``)

__all__ = [
    "Factor",
    "factor",
    "rank_check",
    "choose",
    "DENSE_MAX",
    "HAVE_CHOLMOD",
    "SchurStructure",
    "BlockSchur",
    "schur_structure",
    "segment_sum",
    "spd_inverse",
    "serial_blas",
    "scaled_solve",
    "point_blocks",
    "structured",
    "CameraBlock",
]

DENSE_MAX = 600  # dense LAPACK up to here; above, the supernodal Cholesky (2412 unknowns: 0.008 s against 0.12 s)
DENSE_INVERSE_MAX = 8000  # dense LAPACK inverse up to here (tested to 12 000; crashed at 16 500, see spd_inverse)
_CHUNK = 1 << 15  # rows per chunk of ``segment_sum`` (bounds the temporaries)
_BLAS_SERIAL = 1 << 18  # m·n·k of one BLAS call kept below OpenBLAS's threading threshold (see ``tdot``)
_BLAS_SPLIT = 1 << 22  # multiply-adds of a stacked product worth the second thread (its start: about 0.1 ms)


def _stacked(a: np.ndarray, b: np.ndarray, transpose_a: bool) -> np.ndarray:
    """(aᵀ or a) @ b in pieces along the long axis, each piece one small BLAS call (see ``tdot``); large
    products share their pieces between the kernels' threads (``threads.spare_threads``)."""
    if b.ndim == 1:
        return _stacked(a, b[:, None], transpose_a)[:, 0]
    K = a.shape[0]
    width = a.shape[1] * b.shape[1]
    step = max(16, _BLAS_SERIAL // max(width, 1) - 1)
    p = K // step
    head = p * step
    threads = spare_threads() if p >= 2 and K * width >= _BLAS_SPLIT else 1
    if transpose_a:

        def pieces(i0: int, i1: int) -> np.ndarray:
            sa, sb = a[i0 * step : i1 * step], b[i0 * step : i1 * step]
            return np.matmul(sa.reshape(i1 - i0, step, -1).transpose(0, 2, 1), sb.reshape(i1 - i0, step, -1)).sum(
                axis=0
            )

        out = a[head:].T @ b[head:]
        for part in each_range(pieces, even_ranges(p, threads)) if p else ():
            out = out + part
        return out
    out = np.empty((K, b.shape[1]))

    def rows(i0: int, i1: int) -> None:
        out[i0 * step : i1 * step] = np.matmul(a[i0 * step : i1 * step].reshape(i1 - i0, step, -1), b).reshape(
            (i1 - i0) * step, -1
        )

    if p:
        each_range(rows, even_ranges(p, threads))
    out[head:] = a[head:] @ b
    return out


def tdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """aᵀ b for tall a (K × p), b (K × q or K,), by single-threaded BLAS calls.

    OpenBLAS threads a call once m·n·k passes about 2.6e5; for these tall-skinny
    products its second thread gains nothing and keeps spinning afterwards,
    which cost 20-25 % of the wall time of a whole adjustment here. Stacking
    the product into pieces below the threshold keeps every call serial.
    """
    return _stacked(a, b, True)


def sdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a b for tall a (K × p) and small b (p × q or p,), single-threaded BLAS (see ``tdot``)."""
    return _stacked(a, b, False)


def _full(a, upper: bool):
    """The full symmetric matrix of ``a`` (sparse or dense); ``upper``: only its upper triangle is valid."""
    if not upper:
        return a
    if sp.issparse(a):
        t = sp.triu(a, format="csr")
        return (t + sp.triu(t, 1, format="csr").T).tocsc()
    t = np.triu(a)
    return t + np.triu(t, 1).T


def _upper_csr(a) -> sp.csr_matrix:
    """``a`` as CSR whose entries with row ≤ column hold the matrix (those below are ignored)."""
    return sp.csr_matrix(a) if sp.issparse(a) else sp.csr_matrix(np.triu(np.asarray(a, dtype=float)))


def _dense_upper(a) -> np.ndarray:
    return a.toarray() if sp.issparse(a) else np.array(a, dtype=float)


class Factor:
    """A factorised SPD matrix: ``solve(b)`` and ``inverse()``.

    method: "dense" (LAPACK), "cholmod", "supernodal" (``orthoap.solve.supernodal``) or "superlu".
    ``symbolic``: a CHOLMOD or supernodal analysis of a matrix with the same pattern (re-used).
    """

    def __init__(self, a, method: str, upper: bool = False, symbolic=None):
        self.n = a.shape[0]
        self.method = method
        if method == "supernodal":
            from . import supernodal

            csr = _upper_csr(a)
            self._sym = symbolic if symbolic is not None else supernodal.analyse(csr)
            try:
                self._v, self._min_pivot = supernodal.factor_values(self._sym, csr)
            except supernodal.NotPositiveDefinite as exc:
                raise RankDeficientError(f"reduced normal matrix is not positive definite ({exc})") from exc
        elif method == "dense":
            try:
                self._cho = sla.cho_factor(_dense_upper(a), lower=False, overwrite_a=True, check_finite=False)
            except np.linalg.LinAlgError as exc:
                raise RankDeficientError(f"reduced normal matrix is not positive definite ({exc})") from exc
        elif method == "cholmod":
            lower = _lower_csc(a)
            analysis = symbolic if symbolic is not None else _cholmod_analyze(lower)
            try:
                self._f = analysis.cholesky(lower)
            except NotPositiveDefinite as exc:
                raise RankDeficientError(f"reduced normal matrix is not positive definite ({exc})") from exc
        else:
            self._lu = spla.splu(
                sp.csc_matrix(_full(a, upper)),
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b, dtype=float)
        if self.method == "dense":
            return sla.cho_solve(self._cho, b, check_finite=False)
        if self.method == "cholmod":
            return self._f.solve_A(b)
        if self.method == "supernodal":
            from . import supernodal

            return supernodal.solve_values(self._sym, self._v, b)
        return self._lu.solve(b)

    def min_pivot(self) -> float:
        """The smallest pivot d_j of the factorisation (L D Lᵀ; for a unit-diagonal matrix its conditioning)."""
        if self.method == "dense":
            return float(np.min(np.diag(self._cho[0]) ** 2))
        if self.method == "cholmod":
            return float(np.min(self._f.D()))
        if self.method == "supernodal":
            return self._min_pivot
        return float(np.min(np.abs(self._lu.U.diagonal())))

    def cholesky_csc(self) -> tuple[sp.csc_matrix, np.ndarray] | None:
        """(L, perm) with a[perm][:, perm] = L Lᵀ, L lower CSC with sorted rows; None for the dense backend.

        SuperLU in symmetric mode pivots on the diagonal, so its A = L U is L D Lᵀ (L unit lower):
        the Cholesky factor is L D^½. None if it pivoted off the diagonal (perm_r ≠ perm_c).
        """
        if self.method == "cholmod":
            L = self._f.L().copy()
            perm = self._f.P()
        elif self.method == "supernodal":
            from . import supernodal

            return supernodal.lower_csc(self._sym, self._v), self._sym.perm
        elif self.method == "superlu":
            lu = self._lu
            if not np.array_equal(lu.perm_r, lu.perm_c):
                return None
            d = lu.U.diagonal()
            if np.any(d <= 0):
                return None
            L = lu.L.tocsc()
            L.data *= np.repeat(np.sqrt(d), np.diff(L.indptr))  # L D^½: column j scaled by √d_j, in place
            perm = np.argsort(lu.perm_c)
        else:
            return None
        L.sort_indices()
        return L, perm

    def inverse(self, chunk: int = 256) -> np.ndarray:
        """The full inverse (n × n); sparse backends solve identity columns, two threads at a time."""
        if self.method == "dense":
            c, _ = self._cho
            inv, info = sla.lapack.dpotri(c, lower=0, overwrite_c=False)
            if info:
                raise RankDeficientError(f"reduced normal matrix could not be inverted (LAPACK info {info})")
            return np.triu(inv) + np.triu(inv, 1).T
        out = np.empty((self.n, self.n))

        def columns(s: int) -> None:
            e = min(self.n, s + chunk)
            rhs = np.zeros((self.n, e - s))
            rhs[np.arange(s, e), np.arange(e - s)] = 1.0
            out[:, s:e] = self.solve(rhs)

        with ThreadPoolExecutor(max(1, min(2, os.cpu_count() or 1))) as pool:  # CHOLMOD releases the GIL
            list(pool.map(columns, range(0, self.n, chunk)))
        return out


def scaled_solve(f: Factor, scale: np.ndarray | None, y: np.ndarray) -> np.ndarray:
    """S⁻¹ y from ``f``, a factor of diag(s) S diag(s) (of S itself when ``scale`` is None); y (n,) or (n, k)."""
    if scale is None:
        return f.solve(y)
    s = scale if np.ndim(y) == 1 else scale[:, None]
    return s * f.solve(s * y)


@contextmanager
def serial_blas():
    """BLAS limited to one thread inside the block (OpenBLAS's threads spin and lose on a loaded 2-core machine)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl is a dependency
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def spd_inverse(a, upper: bool = False, method: str = "auto") -> np.ndarray:
    """The full inverse of an SPD matrix.

    Up to ``DENSE_INVERSE_MAX`` unknowns by dense LAPACK (potrf, potri, in
    place, symmetrised blockwise): faster than solving the identity with the
    sparse factor (4812 unknowns: 1.5 s against 2.7 s). Above, the bundled
    OpenBLAS's threaded potrf crashed here (segmentation fault at 16 500
    unknowns on SkylakeX), so the sparse factor solves the identity instead.
    """
    if a.shape[0] > DENSE_INVERSE_MAX:
        return factor(a, method, upper).inverse()
    d = np.asfortranarray(_dense_upper(a))  # LAPACK reads the upper triangle of the column-major copy
    c, info = sla.lapack.dpotrf(d, lower=0, overwrite_a=1, clean=0)
    if info:
        raise RankDeficientError(f"reduced normal matrix is not positive definite (LAPACK info {info})")
    inv, info = sla.lapack.dpotri(c, lower=0, overwrite_c=1)
    if info:
        raise RankDeficientError(f"reduced normal matrix could not be inverted (LAPACK info {info})")
    n = inv.shape[0]
    for j in range(0, n, 512):  # lower := upperᵀ, one column block at a time
        e = min(n, j + 512)
        diag = np.triu(inv[j:e, j:e])
        inv[e:, j:e] = inv[j:e, e:].T
        inv[j:e, j:e] = diag + np.triu(diag, 1).T
    return inv


def choose(n: int, method: str) -> str:
    """The backend for ``method`` ("auto", "dense", "sparse") and ``n`` unknowns."""
    if method == "auto":
        if HAVE_CHOLMOD:
            return "cholmod"
        return "dense" if n <= DENSE_MAX else "supernodal"
    if method == "sparse":
        return "cholmod" if HAVE_CHOLMOD else "supernodal"
    return method


def _lower_csc(a) -> sp.csc_matrix:
    """The matrix whose lower triangle CHOLMOD reads: the transpose of ``a``'s upper-triangle CSR."""
    return sp.csc_matrix(a.T) if sp.issparse(a) else sp.csc_matrix(np.tril(np.asarray(a).T))


def _symbolic(a, kind: str, cache):
    """The CHOLMOD or supernodal analysis of ``a``'s pattern, kept on ``cache`` (any object with a
    ``symbolic`` attribute; a supernodal one is re-used only for the very same pattern)."""
    if kind not in ("cholmod", "supernodal") or cache is None:
        return None
    if kind == "supernodal":
        from . import supernodal

        csr = _upper_csr(a)
        sym = getattr(cache, "symbolic", None)
        if not isinstance(sym, supernodal.Symbolic) or not sym.matches(csr):
            cache.symbolic, cache.symbolic_n = supernodal.analyse(csr), a.shape[0]
        return cache.symbolic
    if getattr(cache, "symbolic", None) is None or cache.symbolic_n != a.shape[0]:
        cache.symbolic = _cholmod_analyze(_lower_csc(a))
        cache.symbolic_n = a.shape[0]
    return cache.symbolic


def factor(a, method: str = "auto", upper: bool = False, cache=None) -> Factor:
    """Factorise the SPD matrix ``a`` with the backend ``choose`` picks (``cache``: re-use its CHOLMOD analysis)."""
    kind = choose(a.shape[0], method)
    return Factor(a, kind, upper, _symbolic(a, kind, cache))


def _scaled(a, s: np.ndarray):
    """diag(s) a diag(s), keeping a sparse matrix's pattern (its explicit zeros included: see ``cofactors``)."""
    if sp.issparse(a):
        c = sp.csr_matrix(a, copy=True)
        rows = np.repeat(np.arange(c.shape[0]), np.diff(c.indptr))
        c.data *= s[rows] * s[c.indices]
        return c
    return a * s[:, None] * s[None, :]


def _rank_deficient(bad, names):
    listed = ", ".join(names[i] for i in bad[:12])
    return RankDeficientError(
        f"the normal equations are singular: {len(bad)} unknown(s) cannot be determined from this block "
        f"(the last of each dependent group: {listed}). Add control, fix these unknowns, or drop these "
        "parameters from the AP set.",
        [names[i] for i in bad],
    )


def _lu_pivots_bad(scaled, tol: float) -> np.ndarray:
    lu = spla.splu(
        sp.csc_matrix(scaled), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
    )
    u = np.abs(lu.U.diagonal())
    orig = np.argsort(lu.perm_c)
    return orig[np.flatnonzero(u < tol)]


def rank_check(a, names: list[str], tol: float, method: str = "auto", upper: bool = False, cache=None):
    """Raise RankDeficientError naming unknowns the (undamped) matrix cannot determine.

    The matrix is scaled to unit diagonal first; a pivot below ``tol`` in a
    pivoted Cholesky (dense), a supernodal Cholesky (CHOLMOD or orthoap's; a failed one
    or one with a pivot below ``tol`` is repeated as a symmetric LU to name the unknowns)
    or a symmetric LU ("superlu") marks a dependent unknown. Returns ``(factor of the scaled matrix, scale)``
    (``a⁻¹ = diag(s) · scaled⁻¹ · diag(s)``) for every backend.
    """
    n = a.shape[0]
    if n == 0:
        return None
    d = np.asarray(a.diagonal()).ravel()
    dead = np.flatnonzero(~(d > 0))
    if dead.size:
        raise RankDeficientError(
            f"{dead.size} unknown(s) have no observation at all: {', '.join(names[i] for i in dead[:10])}",
            [names[i] for i in dead],
        )
    s = 1.0 / np.sqrt(d)
    scaled = _scaled(a, s)
    kind = choose(n, method)
    if kind == "dense":
        _, piv, rank, info = sla.lapack.dpstrf(_dense_upper(scaled), tol=tol, lower=0)
        bad = (piv[rank:] - 1) if rank < n else np.zeros(0, int)
        if len(bad):
            raise _rank_deficient(bad, names)
        return Factor(scaled, "dense", upper), s
    if kind == "cholmod":
        try:
            f = Factor(scaled, "cholmod", upper, _symbolic(scaled, kind, cache))
        except RankDeficientError:
            f = None
        if f is not None:
            piv = f._f.D()
            bad = np.asarray(f._f.P())[np.flatnonzero(piv < tol)]
            if not len(bad):
                return f, s
        bad = _lu_pivots_bad(_full(scaled, upper), tol)
        if not len(bad):  # CHOLMOD failed on round-off only: name the smallest pivot
            raise RankDeficientError("the reduced normal matrix is not positive definite", [])
        raise _rank_deficient(bad, names)
    if kind == "supernodal":
        try:
            f = Factor(scaled, "supernodal", upper, _symbolic(scaled, kind, cache))
        except RankDeficientError:
            f = None
        if f is not None and f.min_pivot() >= tol:
            return f, s
    # SuperLU: the symmetric-mode LU of the scaled matrix names the dependent unknowns and, when there
    # are none, is the factor the caller re-uses (the first step, the covariance)
    try:
        lu_f = Factor(scaled, "superlu", upper)
    except RuntimeError as exc:  # SuperLU stops at an exactly zero pivot
        raise RankDeficientError(f"the reduced normal matrix is exactly singular ({exc})", []) from None
    lu = lu_f._lu
    bad = np.argsort(lu.perm_c)[np.flatnonzero(np.abs(lu.U.diagonal()) < tol)]
    if len(bad):
        raise _rank_deficient(bad, names)
    if kind == "supernodal" and f is None:  # SuperLU's pivots pass where the Cholesky failed: round-off
        raise RankDeficientError("the reduced normal matrix is not positive definite", [])
    return (f if kind == "supernodal" else lu_f), s


# ---------------------------------------------------------------- block-structured Schur complement


def segment_sum(fn, order: np.ndarray, starts: np.ndarray, n_seg: int, chunk: int = _CHUNK) -> np.ndarray:
    """Per-segment sums of ``fn(rows)`` over ``order`` split at ``starts`` (n_seg + 1 boundaries).

    ``fn`` maps an array of row indices to their values (len(rows), ...); it is
    called on chunks of about ``chunk`` rows that end at segment boundaries, so
    the per-row values never exist for all rows at once. Empty segments sum to 0.
    """
    nonempty = np.flatnonzero(starts[1:] > starts[:-1])
    out = None
    s = starts[nonempty]
    for lo, hi in _cuts(s, int(starts[-1]), chunk):
        a, b = int(s[lo]), int(s[hi]) if hi < len(s) else int(starts[-1])
        part = np.add.reduceat(fn(order[a:b]), s[lo:hi] - a, axis=0)
        if out is None:
            out = np.zeros((n_seg,) + part.shape[1:])
        out[nonempty[lo:hi]] = part
    if out is None:
        probe = fn(order[:0])
        out = np.zeros((n_seg,) + probe.shape[1:])
    return out


def _cuts(seg_starts: np.ndarray, end: int, chunk: int):
    """Ranges [lo, hi) of segment numbers whose rows span about ``chunk`` rows each."""
    if len(seg_starts) == 0:
        return []
    marks = np.searchsorted(seg_starts, np.arange(seg_starts[0], end, chunk), side="right") - 1
    marks = np.unique(np.append(np.maximum(marks, 0), len(seg_starts)))
    if marks[0] != 0:
        marks = np.insert(marks, 0, 0)
    return [(int(a), int(b)) for a, b in zip(marks[:-1], marks[1:]) if b > a]


def _groups(key: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(order, starts): a stable sort of ``key`` and the n + 1 boundaries of each value's run."""
    order = np.argsort(key, kind="stable")
    return order, np.searchsorted(key[order], np.arange(n + 1))


@dataclass
class SchurStructure:
    """Index arrays of one observation graph, computed once and reused at every iteration.

    The S pattern is block upper triangular: one 6 × 6 block per pair of images
    (i ≤ i') that see a common point (diagonal blocks always), then ``n_glob``
    dense columns for the camera-wide unknowns, then the upper triangle of the
    n_glob × n_glob block.
    """

    n_img: int
    n_pt: int
    n_glob: int
    eo: bool
    obs_image: np.ndarray
    obs_point: np.ndarray
    img_order: np.ndarray
    img_starts: np.ndarray
    pt_order: np.ndarray
    pt_starts: np.ndarray
    pair_a: np.ndarray  # observation indices of the ordered pairs (same point, image_a ≤ image_b)
    pair_b: np.ndarray
    pair_block_starts: np.ndarray  # nb + 1 boundaries, pairs sorted by block
    block_row: np.ndarray  # (nb,) image of the block row
    block_col: np.ndarray
    diag_block: np.ndarray  # (n_img,) block index of (i, i)
    indptr: np.ndarray
    indices: np.ndarray
    gather: np.ndarray  # S.data = source[gather], source = [blocks, S_eg, S_gg]
    diag_pos: np.ndarray  # positions of the diagonal of S in S.data
    symbolic: object = None  # CHOLMOD or supernodal analysis of the pattern (set by ``factor``)
    symbolic_n: int = -1
    cache: dict = field(default_factory=dict)  # derived index arrays of this graph, filled on first use

    @property
    def n(self) -> int:
        return 6 * self.n_img * self.eo + self.n_glob

    @property
    def pool(self) -> ArrayPool:
        """The arrays released by this graph's finished normal equations (``orthoap.solve.pool``)."""
        if "pool" not in self.cache:
            self.cache["pool"] = ArrayPool()
        return self.cache["pool"]

    def scratch(self, shape: tuple) -> np.ndarray:
        """A scratch array of ``shape`` (contents undefined), re-used between states of this graph: the
        reduced system's V⁻¹ [g_p | W_g] pieces and the redundancy shares' right-hand side."""
        size = int(np.prod(shape))
        buf = self.cache.get("scratch")
        if buf is None or buf.size < size:
            buf = self.cache["scratch"] = np.empty(size)
        return buf[:size].reshape(shape)

    def drop_scratch(self) -> None:
        """Free the scratch array alone (the next call that needs one allocates it afresh)."""
        self.cache.pop("scratch", None)

    def drop_buffers(self) -> None:
        """Free the pool and the scratch array (a later build or call allocates afresh)."""
        self.cache.pop("pool", None)
        self.cache.pop("scratch", None)

    def matches(self, obs_image, obs_point, n_img, n_pt, n_glob, eo) -> bool:
        return (
            self.obs_image is obs_image
            and self.obs_point is obs_point
            and (self.n_img, self.n_pt, self.n_glob, self.eo) == (n_img, n_pt, n_glob, eo)
        )


def _pairs(obs_image: np.ndarray, pt_order: np.ndarray, pt_starts: np.ndarray):
    """Ordered observation pairs (a, b) of each point with image_a ≤ image_b (both orders for equal images)."""
    r = np.diff(pt_starts)
    pa, pb = [], []
    for length in np.unique(r[r > 0]):  # a handful of distinct track lengths
        pts = np.flatnonzero(r == length)
        obs = pt_order[pt_starts[pts][:, None] + np.arange(length)]  # (m_r, length)
        ia, ib = np.nonzero(np.ones((length, length), bool))
        a, b = obs[:, ia].ravel(), obs[:, ib].ravel()
        keep = obs_image[a] <= obs_image[b]
        pa.append(a[keep])
        pb.append(b[keep])
    if not pa:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.concatenate(pa), np.concatenate(pb)


def schur_structure(obs_image, obs_point, n_img: int, n_pt: int, n_glob: int, eo: bool) -> SchurStructure:
    """The block pattern of S and the index maps of one observation graph."""
    img_order, img_starts = _groups(obs_image, n_img)
    pt_order, pt_starts = _groups(obs_point, n_pt)
    if eo:
        pa, pb = _pairs(obs_image, pt_order, pt_starts)
        key = np.concatenate([obs_image[pa] * n_img + obs_image[pb], np.arange(n_img) * (n_img + 1)])
        ukey, inv = np.unique(key, return_inverse=True)
        inv = inv[: len(pa)]
        o = np.argsort(inv, kind="stable")
        pa, pb = pa[o], pb[o]
        nb = len(ukey)
        pair_block_starts = np.searchsorted(inv[o], np.arange(nb + 1))
        block_row, block_col = ukey // n_img, ukey % n_img
        diag_block = np.searchsorted(ukey, np.arange(n_img) * (n_img + 1))
    else:
        pa = pb = np.zeros(0, np.int64)
        nb = 0
        pair_block_starts = np.zeros(1, np.int64)
        block_row = block_col = diag_block = np.zeros(0, np.int64)
    indptr, indices, gather, diag_pos = _pattern(n_img if eo else 0, n_glob, block_row, block_col)
    return SchurStructure(
        n_img, n_pt, n_glob, eo, obs_image, obs_point, img_order, img_starts, pt_order, pt_starts,
        pa, pb, pair_block_starts, block_row, block_col, diag_block, indptr, indices, gather, diag_pos,
    )  # fmt: skip


def _pattern(n_img: int, g: int, block_row, block_col):
    """CSR pattern of the upper-triangular S and the gather map from [blocks (nb,6,6), S_eg (n,6,g), S_gg (g,g)]."""
    nb = len(block_row)
    ne = 6 * n_img
    per_row = np.bincount(block_row, minlength=n_img)  # blocks per block row
    first = np.concatenate([[0], np.cumsum(per_row)])
    row_len_e = np.repeat(6 * per_row + g, 6)  # scalar rows of the EO part
    row_len_g = g - np.arange(g)
    lens = np.concatenate([row_len_e, row_len_g]).astype(np.int64)
    indptr = np.concatenate([[0], np.cumsum(lens)])
    nnz = int(indptr[-1])
    indices = np.empty(nnz, np.int64)
    gather = np.empty(nnz, np.int64)
    if nb:
        # block entries: scalar row 6i+a, block q (k-th in its row), column 6·col+c
        b = np.arange(nb)
        kth = b - first[block_row]
        a, c = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")
        pos = indptr[6 * block_row[:, None, None] + a] + 6 * kth[:, None, None] + c  # (nb, 6, 6)
        indices[pos] = 6 * block_col[:, None, None] + c
        gather[pos] = 36 * b[:, None, None] + 6 * a + c
    if g and n_img:
        i, a, c = np.meshgrid(np.arange(n_img), np.arange(6), np.arange(g), indexing="ij")
        pos = indptr[6 * i + a] + 6 * per_row[i] + c
        indices[pos] = ne + c
        gather[pos] = 36 * nb + (i * 6 + a) * g + c
    if g:
        r, c = np.triu_indices(g)
        pos = indptr[ne + r] + (c - r)
        indices[pos] = ne + c
        gather[pos] = 36 * nb + ne * g + r * g + c
    diag_pos = np.empty(ne + g, np.int64)
    if nb:
        db = np.searchsorted(block_row * n_img + block_col, np.arange(n_img) * (n_img + 1))
        kth_d = db - first[np.arange(n_img)]
        rows = np.arange(ne)
        diag_pos[:ne] = indptr[rows] + 6 * np.repeat(kth_d, 6) + rows % 6
    if g:
        diag_pos[ne:] = indptr[ne + np.arange(g)]
    idx_type = np.int32 if max(nnz, ne + g) < 2**31 - 1 else np.int64
    return indptr.astype(idx_type), indices.astype(idx_type), gather, diag_pos


GLOBAL_DENSE_MAX = 64  # camera-wide unknowns held dense in the block-structured form


def structured(n_glob: int, n_pt: int) -> bool:
    """Whether the block-structured normal equations suit a block with ``n_glob`` camera-wide unknowns."""
    return n_glob <= GLOBAL_DENSE_MAX or 3 * n_pt * n_glob <= 1 << 24


def point_blocks(B: np.ndarray, r: np.ndarray, obs_point: np.ndarray, n_pt: int) -> tuple[np.ndarray, np.ndarray]:
    """V = Σ BᵀB (m, 3, 3) and gp = −Σ Bᵀr (m, 3) per point."""
    order, starts = _groups(obs_point, n_pt)
    V = segment_sum(lambda i: np.einsum("kra,krb->kab", B[i], B[i]), order, starts, n_pt)
    gp = -segment_sum(lambda i: np.einsum("kra,kr->ka", B[i], r[i]), order, starts, n_pt)
    return V, gp


@dataclass
class CameraBlock:
    """The camera-wide unknowns (interior orientation, APs) of one camera's observations, weighted.

    Each image row keeps only the columns it can depend on: Grün's and Ebner's APs act on x or on y
    alone except a few, and x0 / y0 on one row each. ``jx`` (n_j, wx) are the x rows on the camera
    columns ``cx``, ``jy`` (n_j, wy) the y rows on ``cy`` (local: 0..g-1; ``col`` is the camera's first
    column among the camera-wide unknowns).
    """

    obs: np.ndarray  # (n_j,) observation indices
    col: int
    g: int
    jx: np.ndarray
    cx: np.ndarray
    jy: np.ndarray
    cy: np.ndarray

    @classmethod
    def from_dense(cls, obs: np.ndarray, col: int, J: np.ndarray) -> CameraBlock:
        """From a dense (n_j, 2, g) Jacobian: each row keeps the columns that are not all zero."""
        cx = np.flatnonzero(np.any(J[:, 0] != 0, axis=0))
        cy = np.flatnonzero(np.any(J[:, 1] != 0, axis=0))
        return cls(obs, col, J.shape[2], np.ascontiguousarray(J[:, 0, cx]), cx, np.ascontiguousarray(J[:, 1, cy]), cy)

    def dense(self, rows=slice(None)) -> np.ndarray:
        """(n, 2, g) with the zeros filled in, for the observations ``rows`` (indices into ``obs``)."""
        jx, jy = self.jx[rows], self.jy[rows]
        out = np.zeros((len(jx), 2, self.g))
        out[:, 0, self.cx] = jx
        out[:, 1, self.cy] = jy
        return out


def _t(x: np.ndarray) -> np.ndarray:
    """Contiguous transpose of the last two axes (numpy's small batched matmul wants contiguous operands)."""
    return np.ascontiguousarray(np.swapaxes(x, -1, -2))


def inv3(V: np.ndarray) -> np.ndarray:
    """Inverses of symmetric 3 × 3 matrices (m, 3, 3) by cofactors (np.linalg.inv where one is singular).

    Many matrices by the compiled loop (``kernels.inverses3``, the same operations; numpy's thirty
    passes over 720 000 points took 0.2 s), a few by numpy (no compiled code loaded for them).
    """
    if len(V) >= 4096:
        from . import kernels

        out = kernels.inverses3(V)
        return out if out is not None else np.linalg.inv(V)
    return _inv3_numpy(V)


def _inv3_numpy(V: np.ndarray) -> np.ndarray:
    a, b, c = V[:, 0, 0], V[:, 0, 1], V[:, 0, 2]
    d, e, f = V[:, 1, 1], V[:, 1, 2], V[:, 2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    c11, c12, c22 = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * c00 + b * c01 + c * c02
    if not np.all(det > 0):
        return np.linalg.inv(V)
    out = np.empty_like(V)
    inv_det = 1.0 / det
    for (i, j), cof in zip(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), (c00, c01, c02, c11, c12, c22)):
        out[:, i, j] = cof * inv_det
        out[:, j, i] = out[:, i, j]
    return out


class BlockSchur:
    """Weighted normal equations of one state in blocks, and the damped reduced system.

    A (k, 2, 6): exterior orientation, B (k, 2, 3): points (zero for constant
    coordinates), cams: the camera-wide blocks, r (k, 2): weighted residuals.
    Normal blocks: U_ee (n, 6, 6), U_eg (n, 6, g), U_gg (g, g), W_eᵀ (k, 3, 6) =
    BᵀA per observation, W_g (m, 3, g) = Σ BᵀJ_g per point, V (m, 3, 3),
    gradients gc = −Jcᵀr and gp = −Jpᵀr. The sums are the compiled loops of
    ``kernels`` (per point and per image, two threads). Callers may add
    pseudo-observations to U_ee, gc, V and gp before ``reduced``.
    """

    def __init__(self, st: SchurStructure, A, B: np.ndarray, cams: list[CameraBlock], r: np.ndarray):
        self.st, self.cams, self.A, self.B = st, cams, A, B
        self._we = None
        from . import kernels  # numba: imported with the first normal equations, not with the package

        n, m, g, k = (st.n_img if st.eo else 0), st.n_pt, st.n_glob, len(B)
        jx, jy, cam = kernels.camera_table(cams, k, g)
        r = np.ascontiguousarray(r)
        pool = st.pool
        self.V, self.gp, self.Wg = kernels.point_sums(B, r, jx, jy, cam, st.pt_order, st.pt_starts, m, g, pool)
        # U_gg and −J_gᵀr: dense products of each camera block's rows (BLAS; g² per row in a loop is not)
        self.Ugg, gcg = np.zeros((g, g)), np.zeros(g)
        for cb in cams:
            for J, cols, row in ((cb.jx, cb.col + cb.cx, 0), (cb.jy, cb.col + cb.cy, 1)):
                self.Ugg[np.ix_(cols, cols)] += tdot(J, J)
                gcg[cols] -= tdot(J, r[cb.obs, row])
        if n:
            args = (A, B, r, jx, jy, cam, st.img_order, st.img_starts, n, g, pool)
            self.Uee, self.Ueg, gce, self.WeT = kernels.image_sums(*args)
        else:
            self.Uee, self.Ueg, gce = np.zeros((0, 6, 6)), np.zeros((0, 6, g)), np.zeros((0, 6))
            self.WeT = np.zeros((k, 3, 0))
        self.gc = np.concatenate([gce.ravel(), gcg])

    def release(self) -> None:
        """Hand the big arrays to the structure's pool and drop them: the caller promises that nothing reads
        these blocks, nor what was built from them without a copy (Jp, whose data is B), any more."""
        arrays = [self.A, self.B, self.WeT, self.V, self.gp, self.Wg, self.Uee, self.Ueg]
        for cb in self.cams:
            arrays += [cb.jx, cb.jy]
        self.st.pool.give(*arrays)
        self.A = self.B = self.WeT = self.V = self.gp = self.Wg = self.Uee = self.Ueg = self.cams = None

    def jc_dot(self, dc: np.ndarray) -> np.ndarray:
        """Jc dc (2k,) from the blocks: A_o dc_e(image o) + J_g,o dc_g."""
        st = self.st
        n, k = (st.n_img if st.eo else 0), len(self.WeT)
        out = np.zeros((k, 2))
        if n:
            from . import kernels

            kernels.image_rows_dot(self.A, st.obs_image, dc[: 6 * n].reshape(n, 6), out)
        for cb in self.cams:
            dg = dc[6 * n + cb.col : 6 * n + cb.col + cb.g]
            out[cb.obs, 0] += sdot(cb.jx, dg[cb.cx])
            out[cb.obs, 1] += sdot(cb.jy, dg[cb.cy])
        return out.ravel()

    def camera_rows(self, obs: np.ndarray) -> np.ndarray:
        """The camera-wide Jacobian rows (len(obs), 2, g) of the observations ``obs`` (any order)."""
        out = np.zeros((len(obs), 2, self.st.n_glob))
        for cb in self.cams:
            pos = np.minimum(np.searchsorted(cb.obs, obs), max(len(cb.obs) - 1, 0))
            hit = np.flatnonzero(cb.obs[pos] == obs) if len(cb.obs) else np.zeros(0, np.int64)
            out[hit, :, cb.col : cb.col + cb.g] = cb.dense(pos[hit])
        return out

    # ---------------------------------------------------------------- sizes and sparse forms

    @property
    def n(self) -> int:
        return self.st.n

    @property
    def ne(self) -> int:
        return 6 * self.st.n_img if self.st.eo else 0

    def u_sparse(self) -> sp.csr_matrix:
        """U = JcᵀJc as a full symmetric sparse matrix."""
        n, g, ne = (self.st.n_img if self.st.eo else 0), self.st.n_glob, self.ne
        rows, cols, vals = [], [], []
        if n:
            i, a, c = np.arange(n)[:, None, None], np.arange(6)[None, :, None], np.arange(6)[None, None, :]
            rows.append(np.broadcast_to(6 * i + a, (n, 6, 6)).ravel())
            cols.append(np.broadcast_to(6 * i + c, (n, 6, 6)).ravel())
            vals.append(self.Uee.ravel())
            if g:
                re = np.broadcast_to(6 * i + a, (n, 6, g)).ravel()
                cg = np.broadcast_to(ne + np.arange(g)[None, None, :], (n, 6, g)).ravel()
                rows += [re, cg]
                cols += [cg, re]
                vals += [self.Ueg.ravel(), self.Ueg.ravel()]
        if g:
            r, c = np.meshgrid(np.arange(g), np.arange(g), indexing="ij")
            rows.append(ne + r.ravel())
            cols.append(ne + c.ravel())
            vals.append(self.Ugg.ravel())
        if not rows:
            return sp.csr_matrix((self.n, self.n))
        coo = (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols)))
        return sp.csr_matrix(coo, shape=(self.n, self.n))

    def we_sparse(self, it=np.int32) -> sp.csr_matrix:
        """W_e = J_eᵀJp (6n × 3m) as CSR: row 6i + a holds the observations of image i, 3 entries each."""
        if self._we is not None and self._we.indices.dtype == it:
            return self._we
        st = self.st
        key = ("we", np.dtype(it).str)
        if key not in st.cache:  # the pattern and the scatter positions: the same for every state
            k = len(self.WeT)
            o = st.img_order
            cnt = np.bincount(st.obs_image, minlength=st.n_img)
            indptr = np.concatenate([[0], np.cumsum(np.repeat(3 * cnt, 6))]).astype(it)
            seg = np.repeat(np.arange(st.n_img), cnt)  # image of each sorted observation
            j = (np.arange(k) - np.concatenate([[0], np.cumsum(cnt)])[:-1][seg]).astype(it)
            pos = indptr[6 * seg[:, None] + np.arange(6)][:, :, None] + 3 * j[:, None, None] + np.arange(3, dtype=it)
            ie = np.empty(int(indptr[-1]), it)
            ie[pos] = (3 * st.obs_point[o]).astype(it)[:, None, None] + np.arange(3, dtype=it)
            inv = np.empty(len(ie), it)  # de = WeT-data[inv]: a gather in CSR order
            src = o.astype(it)[:, None, None] * 18 + np.arange(6, dtype=it)[:, None] + 6 * np.arange(3, dtype=it)
            inv[pos.ravel()] = src.ravel()  # entry (row 6i + a, column 3p + b) is WeT[o, b, a]
            st.cache[key] = (ie, indptr, inv)
        ie, indptr, inv = st.cache[key]
        de = self.WeT.ravel()[inv]
        self._we = sp.csr_matrix((de, ie, indptr), shape=(6 * st.n_img, 3 * st.n_pt))
        return self._we

    def w_sparse(self) -> sp.csr_matrix:
        """W = JcᵀJp (n × 3m), built directly as CSR (32-bit indices where they fit)."""
        st = self.st
        m, g, ne = st.n_pt, st.n_glob, self.ne
        k = len(self.WeT)
        it = np.int32 if 18 * k + 3 * m * g < 2**31 - 1 and 3 * m < 2**31 - 1 else np.int64
        data, idx, indptr = [np.zeros(0)], [np.zeros(0, it)], np.zeros(1, it)
        if ne:
            we = self.we_sparse(it)
            data, idx, indptr = [we.data], [we.indices], we.indptr
        if g:  # dense rows: every point coordinate
            data.append(np.moveaxis(self.Wg, 2, 0).ravel())
            idx.append(np.tile(np.arange(3 * m, dtype=it), g))
            indptr = np.concatenate([indptr, indptr[-1] + 3 * m * np.arange(1, g + 1, dtype=it)])
        if len(indptr) == 1:
            return sp.csr_matrix((self.n, 3 * m))
        return sp.csr_matrix((np.concatenate(data), np.concatenate(idx), indptr), shape=(self.n, 3 * m))

    # ---------------------------------------------------------------- the reduced system

    def vinv(self, lam: float = 0.0) -> np.ndarray:
        """(V + λ diag V)⁻¹ per point (m, 3, 3)."""
        Vd = self.V.copy()
        if lam > 0:
            Vd[:, [0, 1, 2], [0, 1, 2]] *= 1.0 + lam
        return inv3(Vd)

    def reduced(self, lam: float, Vinv: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        """(S, rhs): S = U + λ diag U − W V_λ⁻¹ Wᵀ as its upper triangle (CSR), rhs = gc − W V_λ⁻¹ gp."""
        from . import kernels

        st = self.st
        n, g, m = (st.n_img if st.eo else 0), st.n_glob, st.n_pt
        blocks = np.zeros((len(st.block_row), 6, 6))
        seg = self.Ueg.copy()
        rhs_e = self.gc[: 6 * n].reshape(n, 6).copy()
        Sgg = self.Ugg.copy()
        rhs_g = self.gc[6 * n :].copy()
        if n:
            blocks[st.diag_block] = self.Uee
            if lam > 0:
                d = np.arange(6)
                blocks[st.diag_block[:, None], d, d] += lam * self.Uee[:, d, d]
            # W_e V⁻¹ W_eᵀ, W_e V⁻¹ gp and W_e V⁻¹ W_g in one pass over the points
            args = (st.pt_order, st.pt_starts, self._track_pairs(), len(blocks), st.obs_image, self.gp, self.Wg, n)
            pairs, we_gp, we_wg = kernels.pair_sums(Vinv, self.WeT, *args)
            blocks -= pairs
            rhs_e -= we_gp
            seg -= we_wg
        if lam > 0 and g:
            Sgg[np.diag_indices(g)] += lam * np.diagonal(self.Ugg)
        # W_gᵀ V⁻¹ [gp | W_g], in pieces of columns of W_g (at most 64 MB each); the pieces go into one buffer
        # kept on the structure (fresh arrays of this size cost page faults each call)
        step = max(1, min(g, (1 << 23) // max(3 * m, 1)))
        for c0 in range(0, g, step):
            c1 = min(g, c0 + step)
            lead = 1 if c0 == 0 else 0  # V⁻¹ gp rides along with the first piece
            Z = st.scratch((m, 3, lead + c1 - c0))
            if lead:
                np.matmul(Vinv, self.gp[:, :, None], out=Z[:, :, :1])
            np.matmul(Vinv, self.Wg[:, :, c0:c1], out=Z[:, :, lead:])
            wz = tdot(self.Wg.reshape(-1, g), Z.reshape(3 * m, -1))  # (g, lead + c)
            if lead:
                rhs_g -= wz[:, 0]
            Sgg[:, c0:c1] -= wz[:, lead:]
        src = np.concatenate([blocks.ravel(), seg.ravel(), Sgg.ravel()])
        S = sp.csr_matrix((src[st.gather], st.indices, st.indptr), shape=(st.n, st.n))
        return S, np.concatenate([rhs_e.ravel(), rhs_g])

    def back(self, dc: np.ndarray, Vinv: np.ndarray, gp: np.ndarray | None = None) -> np.ndarray:
        """Point steps dp (m, 3) = V_λ⁻¹ (gp − Wᵀ dc); ``gp`` the normal equations' own unless given."""
        st = self.st
        t = (self.gp if gp is None else gp).copy()
        n, g = (st.n_img if st.eo else 0), st.n_glob
        if n:
            dce = dc[: 6 * n].reshape(n, 6, 1)
            oi = st.obs_image
            from . import kernels

            t -= kernels.point_we_products(self.WeT, oi, st.pt_order, st.pt_starts, dce)[:, :, 0]
        if g:
            t -= sdot(self.Wg.reshape(-1, g), dc[6 * n :]).reshape(-1, 3)
        return np.matmul(Vinv, t[:, :, None])[:, :, 0]

    # ---------------------------------------------------------------- covariance

    range_cost = 1 << 13  # observations plus track pairs of one point range (``_point_ranges``)

    def _block_cofactors(self, Q) -> np.ndarray:
        """Q[i, j] of every image-pair block (i ≤ j) of S, then their transposes Q[j, i]: (2 nb, 6, 6)."""
        st = self.st
        qb = Q.image_blocks(st.block_row, st.block_col)
        return np.concatenate([qb, _t(qb)])

    def _track_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """The blocks of every ordered pair (o, b) of observations of one point, by point, then o, then b.

        (blk, first): blk[e] the block Q[i_o, i_b] of pair e in ``_block_cofactors`` (a transposed one
        when i_o > i_b); first (n_pt + 1) the first pair of each point (point order: a point of t
        observations has t² pairs, o's run of t pairs lists its point's observations b in point
        order). Kept on the structure.
        """
        st = self.st
        if "track_pairs" not in st.cache:
            k, nb = len(st.obs_point), len(st.block_row)
            t = np.diff(st.pt_starts)
            first = np.concatenate([[0], np.cumsum(t * t)])
            it = np.int32 if max(int(first[-1]), 2 * nb) < 2**31 - 1 else np.int64
            tk = np.repeat(t, t)  # the track length of each observation, point order
            rank = np.arange(k) - np.repeat(st.pt_starts[:-1], t)  # its place in the track
            rank_o, row_o = np.empty(k, it), np.empty(k, it)
            rank_o[st.pt_order] = rank
            row_o[st.pt_order] = np.repeat(first[:-1], t) + rank * tk  # the first pair of its run
            pa, pb = st.pair_a, st.pair_b
            blk = np.repeat(np.arange(nb, dtype=it), np.diff(st.pair_block_starts))
            bl = np.empty(int(first[-1]), it)
            bl[row_o[pa] + rank_o[pb]] = blk
            off = np.flatnonzero(st.obs_image[pa] < st.obs_image[pb])  # (b, o) is listed only as (o, b)
            bl[row_o[pb[off]] + rank_o[pa[off]]] = blk[off] + nb
            if len(pa) + len(off) != len(bl):  # pragma: no cover - the pair list of schur_structure changed
                raise AssertionError("the observation pairs do not cover every ordered pair of a track")
            st.cache["track_pairs"] = (bl, first)
        return st.cache["track_pairs"]

    def _point_ranges(self, first: np.ndarray | None, size: int | None = None) -> list[tuple[int, int]]:
        """Ranges of points whose observations (and track pairs) number about ``size`` (``range_cost``)."""
        st = self.st
        size = self.range_cost if size is None else size
        cost = st.pt_starts if first is None else st.pt_starts + first
        cuts = np.searchsorted(cost, np.arange(size, int(cost[-1]), size))
        bounds = np.unique(np.concatenate([[0], cuts, [st.n_pt]]))
        return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]

    def _camera_rows_of(self, obs: np.ndarray) -> np.ndarray:
        """``camera_rows`` of ``obs``; for one camera with every observation, its rows scattered into place."""
        cb = self.cams[0] if len(self.cams) == 1 else None
        if cb is None or len(cb.obs) != len(self.B) or cb.g != self.st.n_glob or cb.col != 0:
            return self.camera_rows(obs)
        out = np.zeros((len(obs), 2, cb.g))
        out[:, 0, cb.cx] = cb.jx.take(obs, axis=0)  # cb.obs: every index, so rows by observation
        out[:, 1, cb.cy] = cb.jy.take(obs, axis=0)
        return out

    def _cofactor_shared(self, Q, pairs: bool) -> dict:
        """What every point range reads: [Q_ii | Q_ig] per image (n, 6, 6 + g), Q_eg, Q_gg and, for
        ``pairs``, the image-pair blocks (``_block_cofactors``)."""
        st = self.st
        n, g = (st.n_img if st.eo else 0), st.n_glob
        out = {"Qb": None, "Qi": None, "Qeg": None, "Qgg": None}
        Qg = Q.rows(np.arange(6 * n, 6 * n + g)) if g else np.zeros((0, 6 * n))
        if n:
            if pairs:
                out["Qb"] = self._block_cofactors(Q)
                diag = out["Qb"][st.diag_block]
            else:
                diag = Q.image_blocks(np.arange(n), np.arange(n))
            out["Qi"] = np.concatenate([diag, Qg[:, : 6 * n].T.reshape(n, 6, g)], axis=2)
            out["Qeg"] = np.ascontiguousarray(out["Qi"][:, :, 6:])
        if g:
            out["Qgg"] = np.ascontiguousarray(Qg[:, 6 * n :])
        return out

    def _range_basics(self, Vinv: np.ndarray, p0: int, p1: int) -> dict:
        """The observations of the points p0..p1 (point order), each one's local point, Y_g = W_gᵀ V⁻¹ (mc, g, 3)."""
        st = self.st
        lo, hi = int(st.pt_starts[p0]), int(st.pt_starts[p1])
        t = np.diff(st.pt_starts[p0 : p1 + 1])
        out = {"obs": st.pt_order[lo:hi], "loc": np.repeat(np.arange(p1 - p0), t), "t": t, "Yg": None}
        if st.n_glob:
            out["Yg"] = np.matmul(_t(self.Wg[p0:p1]), Vinv[p0:p1])
        return out

    def _range_cofactors(self, Vinv: np.ndarray, sh: dict, p0: int, p1: int, pairs) -> dict:
        """The cofactors of the points p0..p1 and the sums their observations need (point order).

        ``_range_basics`` and: X (c, 6, 3) = Σ_b Q[i_o, i_b] Y_bᵀ over the observations b of o's point
        (Y = V⁻¹ W_e per observation), Qpp (p1 − p0, 3, 3), Cg = Q_gp (g, 3) per point.
        """
        st = self.st
        n, g = (st.n_img if st.eo else 0), st.n_glob
        out = self._range_basics(Vinv, p0, p1)
        obs, loc, Yg = out["obs"], out["loc"], out["Yg"]
        lo, hi = int(st.pt_starts[p0]), int(st.pt_starts[p1])
        pstart = st.pt_starts[p0 : p1 + 1] - lo
        V = Vinv[p0:p1]
        out.update(Qpp=V.copy(), X=None, Cg=None, B=self.B.take(obs, axis=0), A=None)
        if n and hi > lo:
            from . import kernels

            out["A"] = self.A.take(obs, axis=0)  # gathered once for Y and the point terms (W_eᵀ = Bᵀ A)
            YT = np.matmul(np.matmul(V.take(loc, axis=0), _t(out["B"])), out["A"])  # (c, 3, 6)
            # X and Σ_o Y_o X_o per point by a compiled loop over the track pairs: no gathered pair blocks
            out["X"] = kernels.track_sums(sh["Qb"], pairs, st.pt_starts, p0, p1, YT, out["Qpp"])
        if g:
            mc = p1 - p0
            qyT = sdot(_t(Yg).reshape(-1, g), sh["Qgg"]).reshape(mc, 3, g)  # (Q_gg Y_g)ᵀ, Q_gg symmetric
            P = np.zeros((mc, 3, g))  # Σ_o Y_o Q[i_o, g] per point
            if n and hi > lo:
                P = _bsr_dot(YT, st.obs_image[obs], pstart, sh["Qeg"])
            out["Cg"] = -_t(P + qyT)  # Q_gp = −Pᵀ − Q_gg Y_g
            # Q_pp's share P Y_g + (P Y_g)ᵀ + Y_gᵀ Q_gg Y_g = M Y_g + (M Y_g)ᵀ with M = P + ½ (Q_gg Y_g)ᵀ
            tg = np.matmul(P + 0.5 * qyT, Yg)
            out["Qpp"] += tg + _t(tg)
        return out

    def _range_point_terms(self, rc: dict) -> np.ndarray:
        """2 (A Q_ip + G Q_gp) + B Q_pp (c, 2, 3) of the observations of one range, less the share
        −2 A Q_ig Y_g,pᵀ of Q_ip = −X − Q_ig Y_g,pᵀ: what ``_range_observation_cofactors`` reads of the
        point sums (small enough to keep between ``point_cofactors`` and ``observation_cofactors``)."""
        st = self.st
        obs = rc["obs"]
        K = np.zeros((len(obs), 2, 3))
        if rc["X"] is not None:
            K -= np.matmul(rc["A"], rc["X"])
        if st.n_glob:
            K += np.matmul(self._camera_rows_of(obs), rc["Cg"].take(rc["loc"], axis=0))
        K *= 2.0
        K += np.matmul(rc["B"], rc["Qpp"].take(rc["loc"], axis=0))
        return K

    def _range_observation_cofactors(self, sh: dict, rb: dict, terms: np.ndarray) -> np.ndarray:
        """a_o Qxx a_oᵀ (c, 2, 2) of the observations of one range (``_range_basics``, ``_range_point_terms``).

        With a = [A | G | B] and Qxx symmetric, h = sym(L aᵀ), L = [A Q_ii | 2 A Q_ig + G Q_gg |
        2 (A Q_ip + G Q_gp) + B Q_pp], where Q_ip = −X − Q_ig Y_g,pᵀ (image–point) and Q_gp = Cg.
        """
        st = self.st
        n, g = (st.n_img if st.eo else 0), st.n_glob
        obs = rb["obs"]
        e, c = 6 * bool(n), len(obs)
        a = np.empty((c, 2, e + g + 3))  # the design rows on the unknowns they touch
        L = np.empty_like(a)
        a[:, :, e + g :] = self.B.take(obs, axis=0)
        L[:, :, e + g :] = terms
        if n:
            As = self.A.take(obs, axis=0)
            a[:, :, :6] = As
            AQ = np.matmul(As, sh["Qi"].take(st.obs_image[obs], axis=0))  # [A Q_ii | A Q_ig]
            L[:, :, :6] = AQ[:, :, :6]
        if g:
            G = self._camera_rows_of(obs)  # (c, 2, g)
            a[:, :, e : e + g] = G
            LG = sdot(G.reshape(-1, g), sh["Qgg"]).reshape(G.shape)
            if n:
                Z = AQ[:, :, 6:]
                LG += 2.0 * Z
                L[:, :, e + g :] -= 2.0 * np.matmul(Z, rb["Yg"].take(rb["loc"], axis=0))
            L[:, :, e : e + g] = LG
        h = np.matmul(L, _t(a))
        return 0.5 * (h + _t(h))

    def we_times(self, x: np.ndarray) -> np.ndarray:
        """W_e x (6n, c) for x (3m, c) (the compiled per-image sums; no sparse W_e)."""
        from . import kernels

        st = self.st
        z = x.reshape(st.n_pt, 3, -1)
        return kernels.image_we_products(self.WeT, st.obs_point, st.img_order, st.img_starts, z).reshape(-1, z.shape[2])

    def point_cofactors(self, Vinv: np.ndarray, Q) -> np.ndarray:
        """Q_pp = V⁻¹ + V⁻¹ W_pᵀ Qcc W_p V⁻¹ per point (m, 3, 3), from the Qcc blocks the point touches.

        ``Q``: a ``cofactors`` object (image-pair blocks, rows of the camera-wide unknowns). Point by
        point (in ranges): X_o = Σ_b Q[i_o, i_b] Y_bᵀ over the observations of the point, then
        Σ_o Y_o X_o, plus the camera-wide share. The observations' share of these sums that
        ``observation_cofactors`` needs (2 × 3 each) is kept for its call with the same ``Vinv`` and ``Q``.
        """
        self._cov_terms = None
        if Q.n == 0:
            return Vinv.copy()
        st = self.st
        out = np.empty_like(Vinv)
        terms = np.empty((len(self.B), 2, 3))  # point order
        sh = self._cofactor_shared(Q, pairs=True)
        pairs = self._track_pairs() if st.eo and st.n_img else None

        def one(p0: int, p1: int) -> None:
            rc = self._range_cofactors(Vinv, sh, p0, p1, pairs)
            out[p0:p1] = rc["Qpp"]
            terms[st.pt_starts[p0] : st.pt_starts[p1]] = self._range_point_terms(rc)

        _each_range(one, self._point_ranges(None if pairs is None else pairs[1]))
        self._cov_terms = (Vinv, Q, terms)
        return out

    def observation_cofactors(self, Vinv: np.ndarray, Q) -> np.ndarray:
        """a_o Qxx a_oᵀ (k, 2, 2) per observation o (its weighted design rows a_o = [A_o | G_o | B_o]).

        Qxx is the full inverse with the points: Q_pp as in ``point_cofactors``, the cross blocks
        Q_ip = −Σ_b Q[i, i_b] Y_bᵀ − Q_ig Y_g,pᵀ and Q_gp = −Σ_b Q_g,i_b Y_bᵀ − Q_gg Y_g,pᵀ over the
        observations b of the point (Y = V⁻¹ W blocks), so only the Qcc blocks of image pairs that
        share a point and the camera-wide rows are read. After ``point_cofactors`` with the same
        ``Vinv`` and ``Q`` its kept point terms are used (and dropped) instead of the point sums again.
        The redundancy numbers are 1 − diag.
        """
        st = self.st
        kept, self._cov_terms = getattr(self, "_cov_terms", None), None
        kept = kept[2] if kept is not None and kept[0] is Vinv and kept[1] is Q else None
        pairs = self._track_pairs() if kept is None and st.eo and st.n_img else None
        sh = self._cofactor_shared(Q, pairs=pairs is not None)
        h = np.empty((len(self.B), 2, 2))

        def one(p0: int, p1: int) -> None:
            if kept is None:
                rb = self._range_cofactors(Vinv, sh, p0, p1, pairs)
                terms = self._range_point_terms(rb)
            else:
                rb, terms = self._range_basics(Vinv, p0, p1), kept[st.pt_starts[p0] : st.pt_starts[p1]]
            h[rb["obs"]] = self._range_observation_cofactors(sh, rb, terms)

        # a quarter of the ranges' size: an observation's rows on every unknown it touches, and their
        # products, are 0.7 kB per camera-wide unknown (grun44: 90 MB per two ranges of the full size)
        _each_range(one, self._point_ranges(None if pairs is None else pairs[1], self.range_cost // 4))
        return h


def _each_range(fn, ranges: list[tuple[int, int]]) -> None:
    """fn(p0, p1) for every point range, two at a time on a pool owned by this call.

    Each call writes its own rows of the outputs; numpy's and scipy's sparse kernels release the GIL,
    and BLAS is kept serial inside (``serial_blas``), so two ranges share the machine's two cores.
    """
    workers = max(1, min(2, os.cpu_count() or 1))
    if workers == 1 or len(ranges) < 2:
        for p0, p1 in ranges:
            fn(p0, p1)
        return
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(lambda r: fn(*r), ranges))


def _bsr_dot(blocks: np.ndarray, cols: np.ndarray, indptr: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Row sums of blocks_e x[cols_e]: blocks (nnz, r, c), row i's blocks indptr[i]..indptr[i + 1], x (·, c, q).

    scipy's compiled block-sparse product (rows may be empty): no per-block temporaries, unlike a
    batched matmul followed by a segment reduction. Result (len(indptr) − 1, r, q).
    """
    nnz, r, c = blocks.shape
    rows, (n_x, _, q) = len(indptr) - 1, x.shape
    it = np.int32 if max(nnz, n_x) < 2**31 - 1 else np.int64
    M = sp.bsr_matrix((blocks, cols.astype(it, copy=False), indptr.astype(it, copy=False)), shape=(rows * r, n_x * c))
    return (M @ np.ascontiguousarray(x).reshape(n_x * c, q)).reshape(rows, r, q)
