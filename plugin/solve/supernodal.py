"""A supernodal Cholesky factorisation L Lᵀ = P A Pᵀ of a sparse SPD matrix, in compiled loops.

The default sparse backend when CHOLMOD is not installed (SuperLU's LU ignores the symmetry and
solves many right-hand sides one column at a time). Made for the reduced camera system of bundle
adjustment: 6 × 6 image blocks and a few dense rows (the camera-wide unknowns).

``analyse`` (once per pattern):

1. rows with identical patterns that follow one another are merged into one node (the six
   unknowns of an image, the dense camera-wide rows): the quotient graph;
2. nodes joined to more than half of the others (dense rows) are ordered last; the rest by
   SuperLU's multiple minimum degree on the quotient graph (MMD on Aᵀ + A), then in postorder of
   the elimination tree;
3. the column structures of L on the quotient graph (row subtrees), and supernodes: chains of
   nodes whose structures nest (the node's structure is its parent plus the parent's structure).

``factor_values`` (each matrix of that pattern): every supernode is a dense row-major panel (its
columns, then the rows below them), factorised left-looking inside the panel; its Schur update
B Bᵀ of the rows below is one BLAS product, scattered into the later panels it reaches.
``solve_values`` runs the forward and back substitutions panel by panel (BLAS-3 for many columns).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..compiled import jit

_CHUNK = 48  # columns of a panel handled by scalar loops; between chunks, BLAS products

__all__ = ["Symbolic", "analyse", "factor_values", "solve_values", "NotPositiveDefinite"]


class NotPositiveDefinite(ValueError):
    """A pivot was not positive: ``column`` is the unknown (in the matrix's own numbering)."""

    def __init__(self, column: int, pivot: float):
        super().__init__(f"pivot {pivot:.3g} of unknown {column} is not positive")
        self.column, self.pivot = column, pivot


@dataclass(frozen=True)
class Symbolic:
    """The ordering, the supernodes and the panel layout of one pattern."""

    n: int
    perm: np.ndarray  # new → old: row and column i of P A Pᵀ are perm[i] of A
    sn_start: np.ndarray  # (ns + 1,) first column of each supernode (new numbering)
    row_ptr: np.ndarray  # (ns + 1,) into rows
    rows: np.ndarray  # each supernode's rows: its own columns, then the rows below, ascending
    panel_ptr: np.ndarray  # (ns + 1,) into the values: panel s is (rows, columns) row-major
    owner: np.ndarray  # (n,) the supernode of each column
    dst: np.ndarray  # (nnz,) where each stored entry of the analysed CSR goes in the values (−1: ignored)
    indptr: np.ndarray  # the analysed pattern (upper-triangle CSR), to recognise it
    indices: np.ndarray

    @property
    def nnz_l(self) -> int:
        """Entries of L, zeros inside the supernodes included."""
        nr, nc = np.diff(self.row_ptr), np.diff(self.sn_start)
        return int(np.sum(nr * nc - nc * (nc - 1) // 2))

    def matches(self, a: sp.csr_matrix) -> bool:
        return (
            a.shape[0] == self.n
            and len(a.indices) == len(self.indices)
            and np.array_equal(a.indptr, self.indptr)
            and np.array_equal(a.indices, self.indices)
        )


def _full_pattern(a: sp.csr_matrix) -> sp.csr_matrix:
    """The symmetric pattern of the upper-triangle entries of ``a`` (diagonal included), sorted."""
    n = a.shape[0]
    coo = a.tocoo()
    keep = coo.row <= coo.col
    r, c = coo.row[keep], coo.col[keep]
    rr = np.concatenate([r, c, np.arange(n)])
    cc = np.concatenate([c, r, np.arange(n)])
    p = sp.csr_matrix((np.ones(len(rr), np.int8), (rr, cc)), shape=(n, n))
    p.sum_duplicates()
    p.sort_indices()
    return p


def _nodes(p: sp.csr_matrix) -> np.ndarray:
    """The node of each row: consecutive rows with the same pattern share one."""
    n = p.shape[0]
    if n == 0:
        return np.zeros(0, np.int64)
    w = np.random.default_rng(12345).random(n)  # a fixed random weight per column: a hash of each row's pattern
    cnt = np.diff(p.indptr)
    h = np.add.reduceat(w[p.indices], p.indptr[:-1]) if p.nnz else np.zeros(n)
    same = np.zeros(n, bool)
    same[1:] = (cnt[1:] == cnt[:-1]) & (h[1:] == h[:-1])
    # a false merge (hash collision) would only add zeros to the structure: never a wrong factor
    return np.cumsum(~same) - 1


def _quotient(p: sp.csr_matrix, node: np.ndarray, nq: int) -> sp.csr_matrix:
    coo = p.tocoo()
    q = sp.csr_matrix((np.ones(coo.nnz, np.int8), (node[coo.row], node[coo.col])), shape=(nq, nq))
    q.sum_duplicates()
    q.sort_indices()
    q.data[:] = 1
    return q


def _mmd(q: sp.csr_matrix) -> np.ndarray:
    """A minimum-degree order (new → old) of the symmetric pattern ``q``, from SuperLU's MMD."""
    nq = q.shape[0]
    if nq <= 2:
        return np.arange(nq)
    deg = np.diff(q.indptr).astype(float)
    m = sp.csc_matrix((-np.ones(q.nnz) / (deg.max() + 1.0), q.indices, q.indptr), shape=(nq, nq))
    m = m + sp.diags(np.full(nq, 2.0))  # strictly diagonally dominant: the LU pivots on the diagonal
    lu = spla.splu(m.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
    return np.argsort(lu.perm_c)


@jit
def _etree(indptr, indices, n):
    """Parent of each column of the Cholesky factor of the symmetric pattern (CSR, any order), −1 at roots."""
    parent = np.full(n, -1, np.int64)
    anc = np.full(n, -1, np.int64)
    for j in range(n):
        for e in range(indptr[j], indptr[j + 1]):
            r = indices[e]
            if r >= j:
                continue
            while anc[r] != -1 and anc[r] != j:
                t = anc[r]
                anc[r] = j
                r = t
            if anc[r] == -1:
                anc[r] = j
                parent[r] = j
    return parent


@jit
def _postorder(parent, n):
    """new → old: the children of a node before it, subtrees contiguous."""
    head = np.full(n, -1, np.int64)
    nxt = np.full(n, -1, np.int64)
    for j in range(n - 1, -1, -1):  # children lists in ascending order
        p = parent[j]
        if p >= 0:
            nxt[j] = head[p]
            head[p] = j
    post = np.empty(n, np.int64)
    stack = np.empty(n, np.int64)
    k = 0
    for root in range(n):
        if parent[root] != -1:
            continue
        top = 0
        stack[0] = root
        while top >= 0:
            j = stack[top]
            c = head[j]
            if c == -1:
                top -= 1
                post[k] = j
                k += 1
            else:
                head[j] = nxt[c]
                top += 1
                stack[top] = c
    return post


@jit
def _structure(indptr, indices, parent, n):
    """(ptr, rows): the rows below the diagonal of each column of L, ascending (row subtrees, two passes)."""
    mark = np.full(n, -1, np.int64)
    cnt = np.zeros(n, np.int64)
    for i in range(n):
        mark[i] = i
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            while j < i and mark[j] != i:
                cnt[j] += 1
                mark[j] = i
                j = parent[j]
    ptr = np.zeros(n + 1, np.int64)
    for j in range(n):
        ptr[j + 1] = ptr[j] + cnt[j]
    rows = np.empty(ptr[n], np.int64)
    fill = ptr[:-1].copy()
    mark[:] = -1
    for i in range(n):  # rows in ascending order: each column's list comes out sorted
        mark[i] = i
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            while j < i and mark[j] != i:
                rows[fill[j]] = i
                fill[j] += 1
                mark[j] = i
                j = parent[j]
    return ptr, rows


@jit
def _scalar_rows(sn_nodes, qptr, qrows, nstart):
    """Each supernode's scalar rows (its columns, then the scalar rows of its last node's structure)."""
    ns = len(sn_nodes) - 1
    cnt = np.zeros(ns + 1, np.int64)
    for s in range(ns):
        a, b = sn_nodes[s], sn_nodes[s + 1]
        c = nstart[b] - nstart[a]
        for e in range(qptr[b - 1], qptr[b]):
            q = qrows[e]
            c += nstart[q + 1] - nstart[q]
        cnt[s + 1] = cnt[s] + c
    rows = np.empty(cnt[ns], np.int64)
    for s in range(ns):
        a, b = sn_nodes[s], sn_nodes[s + 1]
        k = cnt[s]
        for r in range(nstart[a], nstart[b]):
            rows[k] = r
            k += 1
        for e in range(qptr[b - 1], qptr[b]):
            q = qrows[e]
            for r in range(nstart[q], nstart[q + 1]):
                rows[k] = r
                k += 1
    return cnt, rows


@jit
def _destinations(indptr, indices, iperm, owner, sn_start, row_ptr, rows, panel_ptr):
    """Where each upper-triangle entry (row ≤ column) of the CSR lands in the panels; −1 below the diagonal."""
    n = len(indptr) - 1
    dst = np.full(len(indices), -1, np.int64)
    for i in range(n):
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            if j < i:
                continue
            a, b = iperm[i], iperm[j]
            r, c = (a, b) if a >= b else (b, a)
            s = owner[c]
            lo, hi = row_ptr[s], row_ptr[s + 1]
            while lo < hi:  # binary search of r in the supernode's sorted rows
                mid = (lo + hi) // 2
                if rows[mid] < r:
                    lo = mid + 1
                else:
                    hi = mid
            nc = sn_start[s + 1] - sn_start[s]
            dst[e] = panel_ptr[s] + (lo - row_ptr[s]) * nc + (c - sn_start[s])
    return dst


def analyse(a: sp.csr_matrix) -> Symbolic:
    """The symbolic factorisation of the upper-triangle CSR ``a`` (entries below the diagonal ignored)."""
    a = sp.csr_matrix(a)
    n = a.shape[0]
    p = _full_pattern(a)
    node = _nodes(p)
    nq = int(node[-1]) + 1 if n else 0
    q = _quotient(p, node, nq)
    deg = np.diff(q.indptr) - 1
    dense = deg > max(16, nq // 2) if nq > 32 else np.zeros(nq, bool)
    sparse_nodes = np.flatnonzero(~dense)
    sub = q[sparse_nodes][:, sparse_nodes]
    order = np.concatenate([sparse_nodes[_mmd(sub)], np.flatnonzero(dense)])  # new → old, nodes
    qo = q[order][:, order].tocsr()
    qo.sort_indices()
    parent = _etree(qo.indptr, qo.indices, nq)
    post = _postorder(parent, nq)
    ipost = np.empty(nq, np.int64)
    ipost[post] = np.arange(nq)
    parent = np.where(parent[post] >= 0, ipost[parent[post]], -1)  # the same tree, relabelled in postorder
    order = order[post]
    qo = q[order][:, order].tocsr()
    qo.sort_indices()
    qptr, qrows = _structure(qo.indptr, qo.indices, parent, nq)
    # scalar numbering: the nodes in their new order, each node's rows in their original order
    size = np.bincount(node, minlength=nq)
    nstart = np.concatenate([[0], np.cumsum(size[order])])
    first = np.concatenate([[0], np.cumsum(size)])  # a node's rows are consecutive (``_nodes``)
    perm = np.repeat(first[order] - nstart[:-1], size[order]) + np.arange(n)
    # supernodes: node j continues j − 1's when j is its parent and the structures nest
    cnt = np.diff(qptr)
    joins = np.zeros(nq, bool)
    if nq > 1:
        joins[1:] = (parent[:-1] == np.arange(1, nq)) & (cnt[:-1] == cnt[1:] + 1)
    sn_nodes = np.flatnonzero(~joins)
    sn_nodes = np.concatenate([sn_nodes, [nq]]).astype(np.int64)
    sn_start = nstart[sn_nodes]
    row_ptr, rows = _scalar_rows(sn_nodes, qptr, qrows, nstart)
    nr, nc = np.diff(row_ptr), np.diff(sn_start)
    panel_ptr = np.concatenate([[0], np.cumsum(nr * nc)])
    owner = np.repeat(np.arange(len(nc)), nc)
    iperm = np.empty(n, np.int64)
    iperm[perm] = np.arange(n)
    indptr, indices = a.indptr.astype(np.int64), a.indices.astype(np.int64)
    dst = _destinations(indptr, indices, iperm, owner, sn_start, row_ptr, rows, panel_ptr)
    return Symbolic(n, perm, sn_start, row_ptr, rows, panel_ptr, owner, dst, a.indptr.copy(), a.indices.copy())


@jit
def _assemble(data, dst, total):
    v = np.zeros(total)
    for e in range(len(data)):
        if dst[e] >= 0:
            v[dst[e]] += data[e]
    return v


@jit
def _panel(v, sn_start, row_ptr, panel_ptr, s):
    """(first column, columns, first row entry, rows, the row-major panel view) of supernode s."""
    c0 = sn_start[s]
    nc = sn_start[s + 1] - c0
    r0 = row_ptr[s]
    nr = row_ptr[s + 1] - r0
    return c0, nc, r0, nr, v[panel_ptr[s] : panel_ptr[s + 1]].reshape((nr, nc))


@jit
def _factor(v, sn_start, row_ptr, rows, panel_ptr, owner):
    """In place: the panels become L. Returns (the first failing column or −1, its pivot or the smallest)."""
    ns = len(sn_start) - 1
    pos = np.empty(len(owner), np.int64)
    smallest = np.inf
    for s in range(ns):
        c0, nc, r0, nr, P = _panel(v, sn_start, row_ptr, panel_ptr, s)
        for j0 in range(0, nc, _CHUNK):  # blocked left-looking inside the panel
            j1 = min(nc, j0 + _CHUNK)
            if j0 > 0:  # columns j0..j1 from all columns before them: one BLAS product
                P[j0:, j0:j1] -= np.dot(np.ascontiguousarray(P[j0:, :j0]), np.ascontiguousarray(P[j0:j1, :j0]).T)
            for j in range(j0, j1):
                d = P[j, j]
                for k in range(j0, j):
                    d -= P[j, k] * P[j, k]
                if not d > 0.0:
                    return c0 + j, d
                if d < smallest:
                    smallest = d
                lj = math.sqrt(d)
                P[j, j] = lj
                for i in range(j + 1, nr):
                    t = P[i, j]
                    for k in range(j0, j):
                        t -= P[i, k] * P[j, k]
                    P[i, j] = t / lj
        nb = nr - nc
        if nb == 0:
            continue
        B = np.ascontiguousarray(P[nc:, :])
        C = np.dot(B, B.T)  # the Schur update of the rows below, scattered into their supernodes
        R = rows[r0 + nc : r0 + nr]
        j = 0
        while j < nb:
            t = owner[R[j]]
            je = j
            while je < nb and owner[R[je]] == t:
                je += 1
            tr0 = row_ptr[t]
            tc0 = sn_start[t]
            tnc = sn_start[t + 1] - tc0
            T = v[panel_ptr[t] : panel_ptr[t + 1]].reshape((row_ptr[t + 1] - tr0, tnc))
            k = 0
            for i in range(j, nb):  # R[j:] is a subset of the target's sorted rows
                while rows[tr0 + k] != R[i]:
                    k += 1
                pos[i] = k
            for jj in range(j, je):
                lc = R[jj] - tc0
                for i in range(jj, nb):
                    T[pos[i], lc] -= C[i, jj]
            j = je
    return -1, smallest


@jit
def _solve(v, sn_start, row_ptr, rows, panel_ptr, perm, y):
    """In place: y := A⁻¹ y for y (n, k) in A's numbering (row i of P A Pᵀ is y[perm[i]])."""
    ns = len(sn_start) - 1
    k = y.shape[1]
    for s in range(ns):  # forward: L z = P y
        c0, nc, r0, nr, P = _panel(v, sn_start, row_ptr, panel_ptr, s)
        yc = np.empty((nc, k))
        for j in range(nc):
            yc[j] = y[perm[c0 + j]]
        for j0 in range(0, nc, _CHUNK):
            j1 = min(nc, j0 + _CHUNK)
            for j in range(j0, j1):
                for c in range(k):
                    t = yc[j, c]
                    for q in range(j0, j):
                        t -= P[j, q] * yc[q, c]
                    yc[j, c] = t / P[j, j]
            if j1 < nc:
                lo = np.ascontiguousarray(P[j1:nc, j0:j1])
                yc[j1:nc] -= np.dot(lo, np.ascontiguousarray(yc[j0:j1]))
        for j in range(nc):
            y[perm[c0 + j]] = yc[j]
        if nr > nc:
            upd = np.dot(np.ascontiguousarray(P[nc:, :]), yc)
            for i in range(nr - nc):
                r = perm[rows[r0 + nc + i]]
                for c in range(k):
                    y[r, c] -= upd[i, c]
    for s in range(ns - 1, -1, -1):  # back: Lᵀ x = z
        c0, nc, r0, nr, P = _panel(v, sn_start, row_ptr, panel_ptr, s)
        yc = np.empty((nc, k))
        for j in range(nc):
            yc[j] = y[perm[c0 + j]]
        if nr > nc:
            yr = np.empty((nr - nc, k))
            for i in range(nr - nc):
                yr[i] = y[perm[rows[r0 + nc + i]]]
            yc -= np.dot(np.ascontiguousarray(P[nc:, :].T), yr)
        for j1 in range(nc, 0, -_CHUNK):
            j0 = max(0, j1 - _CHUNK)
            if j1 < nc:
                yc[j0:j1] -= np.dot(np.ascontiguousarray(P[j1:nc, j0:j1].T), np.ascontiguousarray(yc[j1:nc]))
            for j in range(j1 - 1, j0 - 1, -1):
                for c in range(k):
                    t = yc[j, c]
                    for q in range(j + 1, j1):
                        t -= P[q, j] * yc[q, c]
                    yc[j, c] = t / P[j, j]
        for j in range(nc):
            y[perm[c0 + j]] = yc[j]


def factor_values(sym: Symbolic, a: sp.csr_matrix) -> tuple[np.ndarray, float]:
    """(the panels of L, the smallest pivot d_j = L_jj²) of ``a`` (the analysed pattern, upper triangle valid).

    Raises ``NotPositiveDefinite`` naming the first unknown (``a``'s numbering) whose pivot is not positive.
    """
    v = _assemble(np.asarray(a.data, dtype=float), sym.dst, int(sym.panel_ptr[-1]))
    col, piv = _factor(v, sym.sn_start, sym.row_ptr, sym.rows, sym.panel_ptr, sym.owner)
    if col >= 0:
        raise NotPositiveDefinite(int(sym.perm[col]), float(piv))
    return v, float(piv)


def solve_values(sym: Symbolic, v: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A⁻¹ b for the factor panels ``v`` (b: (n,) or (n, k))."""
    b = np.asarray(b, dtype=float)
    y = np.array(b.reshape(sym.n, -1), order="C")  # the one copy: solved in place
    _solve(v, sym.sn_start, sym.row_ptr, sym.rows, sym.panel_ptr, sym.perm, y)
    return y.reshape(b.shape)


@jit
def _lower_entries(v, sn_start, row_ptr, rows, panel_ptr, indptr, indices, data):
    for s in range(len(sn_start) - 1):
        c0, nc, r0, nr, P = _panel(v, sn_start, row_ptr, panel_ptr, s)
        for c in range(nc):
            e = indptr[c0 + c]
            for t in range(c, nr):
                indices[e] = rows[r0 + t]
                data[e] = P[t, c]
                e += 1


def lower_csc(sym: Symbolic, v: np.ndarray) -> sp.csc_matrix:
    """L as a CSC matrix with sorted rows (new numbering: P A Pᵀ = L Lᵀ)."""
    nc = np.diff(sym.sn_start)
    nr = np.diff(sym.row_ptr)
    col_len = np.repeat(nr, nc) - (np.arange(sym.n) - np.repeat(sym.sn_start[:-1], nc))
    indptr = np.concatenate([[0], np.cumsum(col_len)])
    indices, data = np.empty(indptr[-1], np.int64), np.empty(indptr[-1])
    _lower_entries(v, sym.sn_start, sym.row_ptr, sym.rows, sym.panel_ptr, indptr, indices, data)
    return sp.csc_matrix((data, indices, indptr), shape=(sym.n, sym.n))
