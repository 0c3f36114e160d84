"""The cofactor matrix Qcc = S⁻¹ of the reduced unknowns (orientations, IO, APs), held dense or as a selected inverse.

``DenseCofactors`` holds the full n × n matrix. ``SelectedCofactors`` holds S⁻¹
only on the pattern of S's Cholesky factor L (Takahashi's recursion, per
supernode): that pattern contains every entry of S, so every 6 × 6 block of an
image, every image pair that shares a point and every camera-wide (IO/AP) row
that S couples. That is all the precision output needs (σ of every
orientation, AP and point, AP correlations); full rows and products Qcc·y come
from solves with the factor. Cost: about one factorisation (19 212 unknowns,
3200 images: 1.8 s for the recursion, where the dense inverse took 77-92 s),
memory nnz(L) instead of n² (5.3 million entries against 369 million).

Both answer the same questions: ``diagonal()``, ``image_blocks(ia, ib)``,
``rows(idx)``, ``dot(y)``; ``dense()`` builds the full matrix (expensive for
the selected form, kept for small blocks and tests).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla

from .linalg import DENSE_INVERSE_MAX, Factor, factor, scaled_solve, serial_blas, spd_inverse

__all__ = ["Cofactors", "DenseCofactors", "SelectedCofactors", "cofactor_matrix", "selected_inverse", "SELECTED_MIN"]

SELECTED_MIN = 2000  # "auto": the selected inverse above this many reduced unknowns, or with a sparse factor
_D6 = np.arange(6)


class PatternError(ValueError):
    """The factor's pattern is not closed (an entry Takahashi's recursion needs is missing)."""


@dataclass
class DenseCofactors:
    """Qcc held as a full n × n array."""

    q: np.ndarray

    @property
    def n(self) -> int:
        return self.q.shape[0]

    def diagonal(self) -> np.ndarray:
        return np.diagonal(self.q).copy()

    def image_blocks(self, ia: np.ndarray, ib: np.ndarray, offset: int = 0) -> np.ndarray:
        """The 6 × 6 blocks Q[image ia, image ib] (k, 6, 6); image i's unknowns are offset + 6 i + 0..5."""
        ra = offset + 6 * np.asarray(ia)[:, None, None] + _D6[None, :, None]
        rb = offset + 6 * np.asarray(ib)[:, None, None] + _D6[None, None, :]
        return self.q[ra, rb]

    def rows(self, idx) -> np.ndarray:
        return self.q[np.asarray(idx, dtype=np.int64)]

    def dot(self, y: np.ndarray) -> np.ndarray:
        return self.q @ y

    def dense(self) -> np.ndarray:
        return self.q


@dataclass
class SelectedCofactors:
    """Qcc on the pattern of the Cholesky factor L of S[perm][:, perm] = L Lᵀ, plus the factor for solves.

    ``data`` is aligned with L's CSC arrays (``indptr``, ``indices``, lower triangle, rows sorted);
    ``perm[k]`` is the original index of permuted unknown k.
    """

    factor: Factor
    perm: np.ndarray
    indptr: np.ndarray
    indices: np.ndarray
    data: np.ndarray
    scale: np.ndarray | None = None  # the factor is of diag(s) S diag(s): S⁻¹ y = s ∘ solve(s ∘ y)
    _iperm: np.ndarray = field(init=False, repr=False)
    _lazy: dict = field(init=False, repr=False, default_factory=dict)  # index maps built on first use

    def __post_init__(self):
        n = len(self.perm)
        self._iperm = np.empty(n, np.int64)
        self._iperm[self.perm] = np.arange(n)

    @property
    def _snodes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(keys, key0, base): the supernodes' row lists as sorted keys supernode · n + row (far fewer
        than L's entries); per column j, its supernode's key offset and base, the place of row r being
        base[j] + searchsorted(keys, key0[j] + r) (column j lists its supernode's rows from j on)."""
        if "snodes" not in self._lazy:
            n, indptr = self.n, self.indptr
            start, end = _supernodes(indptr, self.indices, n)
            lens = (indptr[start + 1] - indptr[start]).astype(np.int64)
            ptr = np.concatenate([[0], np.cumsum(lens)])
            first_col = np.repeat(indptr[start] - ptr[:-1], lens) + np.arange(ptr[-1])
            keys = np.repeat(np.arange(len(start), dtype=np.int64) * n, lens) + self.indices[first_col]
            owner = np.repeat(np.arange(len(start)), end - start)
            cols = np.arange(n)
            base = indptr[:-1] - (cols - start[owner]) - ptr[owner]
            self._lazy["snodes"] = (keys, owner * n, base)
        return self._lazy["snodes"]

    @property
    def _full_tail(self) -> int:
        """t: the last t permuted unknowns have full rows in L, each column's last entries (0 if none).

        The camera-wide unknowns couple every image, so the ordering puts them last with full rows:
        their rows of Q are read straight from ``data`` (``rows``) instead of solving.
        """
        if "tail" not in self._lazy:
            self._lazy["tail"] = _full_row_tail(self.indptr, self.indices)
        return self._lazy["tail"]

    @property
    def n(self) -> int:
        return len(self.perm)

    def diagonal(self) -> np.ndarray:
        out = np.empty(self.n)
        out[self.perm] = self.data[self.indptr[:-1]]  # the diagonal is the first entry of each column
        return out

    def take(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Entries Q[i, j] (broadcast arrays of original indices); each must lie on the pattern of S.

        Entry (hi, lo) of the lower factor: column lo lists its supernode's rows from lo on, so its
        place follows from hi's rank in the supernode's row list (``_snodes``).
        """
        pi, pj = self._iperm[np.asarray(i)], self._iperm[np.asarray(j)]
        lo, hi = np.minimum(pi, pj), np.maximum(pi, pj)
        keys, key0, base = self._snodes
        pos = base[lo] + np.searchsorted(keys, key0[lo] + hi)
        inside = pos < self.indptr[lo + 1]
        pos = np.minimum(pos, len(self.indices) - 1)
        if not (inside.all() and np.array_equal(self.indices[pos], hi)):
            raise PatternError("a requested cofactor is not on the pattern of the factor; use rows() or dot()")
        return self.data[pos]

    def image_blocks(self, ia: np.ndarray, ib: np.ndarray, offset: int = 0) -> np.ndarray:
        """The 6 × 6 blocks Q[image ia, image ib] (k, 6, 6) for images that S couples (same image, shared point)."""
        ia, ib = np.asarray(ia, np.int64), np.asarray(ib, np.int64)
        if ia.size == 0:
            return np.zeros((0, 6, 6))
        base = int(max(ia.max(), ib.max())) + 1
        pair, inv = np.unique(ia * base + ib, return_inverse=True)
        ua, ub = np.divmod(pair, base)
        ra = offset + 6 * ua[:, None, None] + _D6[None, :, None]
        rb = offset + 6 * ub[:, None, None] + _D6[None, None, :]
        return self.take(ra, rb)[inv.ravel()]

    def rows(self, idx) -> np.ndarray:
        """Full rows Q[idx, :] (len(idx), n): from the selected inverse for rows it holds whole, else by solves."""
        idx = np.asarray(idx, dtype=np.int64)
        n, t = self.n, self._full_tail
        pi = self._iperm[idx]
        if len(idx) and t and pi.min() >= n - t:
            pj = self._iperm[None, :]
            lo, hi = np.minimum(pi[:, None], pj), np.maximum(pi[:, None], pj)
            return self.data[self.indptr[lo + 1] - (n - hi)]  # row hi is among column lo's last t entries
        e = np.zeros((self.n, len(idx)))
        e[idx, np.arange(len(idx))] = 1.0
        return self.dot(e).T

    def dot(self, y: np.ndarray) -> np.ndarray:
        return scaled_solve(self.factor, self.scale, y)

    def dense(self) -> np.ndarray:
        return _rescaled(self.factor.inverse(), self.scale)


Cofactors = DenseCofactors | SelectedCofactors


def _rescaled(q: np.ndarray, scale: np.ndarray | None) -> np.ndarray:
    """diag(s) q diag(s): the inverse of S from the inverse of the scaled matrix (q itself without a scale)."""
    return q if scale is None else scale[:, None] * q * scale[None, :]


def _full_row_tail(indptr: np.ndarray, indices: np.ndarray) -> int:
    """The largest t with rows n − t … n − 1 the last entries of every column (those columns < n − t: all t)."""
    n = len(indptr) - 1
    cnt = np.diff(indptr)
    tri = cnt == n - np.arange(n)  # columns j holding rows j … n − 1
    t = int(np.argmin(tri[::-1])) if not tri.all() else n
    ends = indptr[1 : n - t + 1]
    for q in range(1, t + 1):  # rows n − q of every earlier column, from the last entry back
        ok = (cnt[: n - t] >= q) & (indices[np.maximum(ends - q, 0)] == n - q)
        if not ok.all():
            return q - 1
    return t


def _supernodes(indptr: np.ndarray, indices: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Fundamental supernodes (start, end) of a lower CSC factor: j+1 joins j if pattern(j) = {j} ∪ pattern(j+1)."""
    cnt = np.diff(indptr)
    nxt = np.where(cnt > 1, indices[np.minimum(indptr[:-1] + 1, max(len(indices) - 1, 0))], -1)
    join = (nxt[:-1] == np.arange(1, n)) & (cnt[:-1] == cnt[1:] + 1)
    starts = np.flatnonzero(np.concatenate([[True], ~join]))
    return starts, np.append(starts[1:], n)


def _trapezoid(c: int, r: int) -> np.ndarray:
    """Where a supernode's entries lie in its transposed panel (c, c + r): column j of L holds rows j, j + 1, …"""
    return np.arange(c + r)[None, :] >= np.arange(c)[:, None]


def _gather_zrr(zrr, R, owner, starts, panels, prow) -> None:
    """Z_RR's lower triangle (rows and columns R) from the finished panels of the supernodes that own R."""
    r = len(R)
    own = owner[R]
    cut = np.flatnonzero(np.diff(own)) + 1
    for p0, p1 in zip(np.concatenate([[0], cut]), np.append(cut, r)):
        a = own[p0]
        loc = np.searchsorted(prow[a], R[p0:])
        if not np.array_equal(prow[a].take(loc, mode="clip"), R[p0:]):
            raise PatternError("the factor's pattern is not closed")
        c0 = R[p0] - starts[a]
        if R[p1 - 1] - R[p0] == p1 - 1 - p0:  # the columns are a range of the owner's
            zrr[p0:, p0:p1] = panels[a].take(loc, axis=0)[:, c0 : c0 + p1 - p0]
        else:
            zrr[p0:, p0:p1] = panels[a][np.ix_(loc, R[p0:p1] - starts[a])]


def selected_inverse(
    indptr: np.ndarray, indices: np.ndarray, data: np.ndarray, scale: np.ndarray | None = None
) -> np.ndarray:
    """Z = (L Lᵀ)⁻¹ on the pattern of the lower CSC factor L (rows sorted, diagonal first), aligned with ``data``.

    ``scale`` (n,): return diag(s) Z diag(s) instead (the inverse of the unscaled matrix of a factor of
    diag(s) S diag(s)), scaled supernode by supernode.

    Per supernode (columns C, rows R below it), from the last one back:
    G = L_RC L_CC⁻¹, Z_RC = −Z_RR G, Z_CC = L_CC⁻ᵀ L_CC⁻¹ − Gᵀ Z_RC, where Z_RR was
    finished earlier (R lies in later supernodes; the pattern of L is closed). Z_RR is gathered
    as its lower triangle only (``dsymm`` reads that), each panel kept row-major for the gathers.
    """
    n = len(indptr) - 1
    if n == 0:
        return np.zeros(0)
    cnt = np.diff(indptr)
    if np.any(cnt < 1) or not np.array_equal(indices[indptr[:-1]], np.arange(n)):
        raise PatternError("factor has no diagonal entry in some column")
    starts, ends = _supernodes(indptr, indices, n)
    owner = np.repeat(np.arange(len(starts)), ends - starts)
    panels: list = [None] * len(starts)  # Z of each finished supernode: (c + r, c), rows its row list
    prow: list = [None] * len(starts)
    out = np.empty_like(data)
    for k in range(len(starts) - 1, -1, -1):
        s, e = int(starts[k]), int(ends[k])
        c = e - s
        rows = indices[indptr[s] : indptr[s + 1]]
        R = rows[c:]
        r = len(R)
        mask = _trapezoid(c, r)
        lt = np.zeros((c, c + r))  # the supernode's columns of L as rows
        lt[mask] = data[indptr[s] : indptr[e]]
        linv, info = sla.lapack.dtrtri(lt[:, :c].T, lower=1)
        if info:
            raise PatternError(f"singular diagonal block in the factor (LAPACK info {info})")
        z = np.empty((c + r, c))
        z[:c] = linv.T @ linv  # dtrtri leaves the upper triangle of its zero input alone
        if r:
            G = sla.blas.dtrmm(1.0, linv, lt[:, c:].T, side=1, lower=1)  # L_RC L_CC⁻¹ (r, c)
            zrr = np.empty((r, r))
            _gather_zrr(zrr, R, owner, starts, panels, prow)
            z[c:] = sla.blas.dsymm(-1.0, zrr.T, G, side=0, lower=0)  # −Z_RR G; zrr.T's upper = zrr's lower
            z[:c] -= G.T @ z[c:]
        panels[k], prow[k] = z, rows
        if scale is not None:
            z = z * scale[rows][:, None]
            z *= scale[s:e]
        out[indptr[s] : indptr[e]] = z.T[mask]
    return out


def cofactor_matrix(S, upper: bool = False, method: str = "auto", form: str = "auto", checked=None) -> Cofactors:
    """Qcc = S⁻¹ of the SPD reduced matrix ``S`` (sparse or dense; ``upper``: only its upper triangle is valid).

    form: "dense" (full matrix), "selected" (selected inverse), "auto" (selected above ``SELECTED_MIN`` unknowns
    or when ``checked`` holds a sparse factor; dense LAPACK otherwise).
    method: the factorisation backend for the selected form ("auto", "sparse": CHOLMOD if installed, else
    orthoap's supernodal Cholesky).
    checked: ``linalg.rank_check``'s (factor of diag(s) S diag(s), s), re-used instead of a new factorisation.
    """
    n = S.shape[0]
    f, scale = checked if checked is not None else (None, None)
    if form == "auto":  # the selected inverse when a sparse factor is at hand or the system is large
        form = "selected" if n > SELECTED_MIN or (f is not None and f.method != "dense") else "dense"

    if n == 0:
        return DenseCofactors(np.zeros((0, 0)))
    if form == "dense":
        if f is not None and (f.method == "dense" or n <= DENSE_INVERSE_MAX // 4):
            return DenseCofactors(_rescaled(f.inverse(), scale))
        return DenseCofactors(spd_inverse(S, upper=upper, method=method if n > DENSE_INVERSE_MAX else "dense"))
    if f is None or f.method == "dense":
        f, scale = factor(S, "sparse" if method in ("auto", "dense") else method, upper), None
    lower = f.cholesky_csc()
    if lower is None:  # pragma: no cover - a SuperLU factor that pivoted off the diagonal
        return DenseCofactors(_rescaled(f.inverse(), scale))
    L, perm = lower
    with serial_blas():
        try:
            z = selected_inverse(L.indptr, L.indices, L.data, None if scale is None else scale[perm])
        except PatternError:  # pragma: no cover - a backend whose factor pattern is not closed
            return DenseCofactors(_rescaled(f.inverse(), scale))
    return SelectedCofactors(f, perm, L.indptr, L.indices, z, scale)
