"""The normal equations of one state: one interface, two implementations.

``NormalEquations`` is what the adjustment loop and the precision output ask of
the normal equations N = [[U, W], [Wᵀ, V]] (U over the reduced unknowns of
``orthoap.solve.layout``, V the 3 × 3 point blocks, W the coupling) and their
gradients gc = −Jcᵀr, gp = −Jpᵀr, all in the weighted form (P = I, rows
scaled by σ_ref / σ):

- ``BlockNormalEquations``: the block-structured form (``linalg.BlockSchur``):
  per-image 6 × 6 blocks, the camera-wide (IO/AP) unknowns dense. W and Jc are
  built only when first asked for.
- ``SparseNormalEquations``: generic sparse products, for blocks with very many
  camera-wide unknowns (``linalg.structured`` says which).

Both answer ``vinv(λ)``, ``reduced(λ, V⁻¹)`` (S = U + λ diag U − W V_λ⁻¹ Wᵀ and its
right-hand side), ``back``, ``factor``, ``rank_check``, ``point_cofactors``,
``observation_cofactors`` and ``light_cofactors``; ``damped_step`` and
``checked_first_step`` are written once over that interface.
``build_normal_equations`` makes the right one for a block, with control and
camera-position priors added as pseudo-observations.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from ..model.block import Block
from ..model.collinearity import (
    jacobian_blocks,
    point_jacobian_cached,
    point_jacobian_csr,
    predict,
    same_state,
    weighted_jacobian,
)
from .layout import Layout
from .light_rows import LightCofactors, light_rows, local_cofactors
from .linalg import (
    BlockSchur,
    Factor,
    SchurStructure,
    factor,
    point_blocks,
    rank_check,
    scaled_solve,
    schur_structure,
    structured,
)

__all__ = [
    "Weights",
    "observation_weights",
    "weighted_cost",
    "NormalEquations",
    "BlockNormalEquations",
    "SparseNormalEquations",
    "Workspace",
    "build_normal_equations",
    "damped_step",
    "noted_step",
    "undamped_reduced",
    "checked_rank",
    "checked_first_step",
    "name_rank_defect",
]

_D3 = np.arange(3)


# ---------------------------------------------------------------- weights and cost


@dataclass(frozen=True)
class Weights:
    """Square roots of the weights, σ_ref / σ, of every observation group (0 where σ is 0 or infinite).

    obs (k, 2): image coordinates; control (n_ctl, 3): control coordinates; prior (n_pri, 3):
    camera-position priors with a diagonal σ; prior_whitening (n_pri, 3, 3) or None: T with
    Tᵀ T = σ_ref² Σ⁻¹ for priors with a full covariance Σ (then used instead of ``prior``).
    """

    sigma_ref: float
    obs: np.ndarray
    control: np.ndarray
    prior: np.ndarray
    prior_whitening: np.ndarray | None


def _root_weight(sigma: np.ndarray, sigma_ref: float) -> np.ndarray:
    ok = np.isfinite(sigma) & (sigma > 0)
    return np.where(ok, sigma_ref / np.where(sigma > 0, sigma, 1.0), 0.0)


def observation_weights(block: Block, sigma_ref: float) -> Weights:
    """The ``Weights`` of ``block`` for the reference σ ``sigma_ref`` (image units)."""
    whitening = None
    if block.prior_cov is not None and block.prior_image.size:
        # T = σ_ref L⁻¹ with Σ = L Lᵀ (Cholesky), so T d is the whitened prior residual
        whitening = sigma_ref * np.linalg.inv(np.linalg.cholesky(block.prior_cov))
    return Weights(
        sigma_ref,
        sigma_ref / block.obs_sigma,
        _root_weight(block.control_sigma, sigma_ref),
        _root_weight(block.prior_sigma, sigma_ref),
        whitening,
    )


def _prior_residuals(block: Block, w: Weights) -> np.ndarray:
    dp = block.C[block.prior_image] - block.prior_xyz
    return dp * w.prior if w.prior_whitening is None else np.einsum("nab,nb->na", w.prior_whitening, dp)


def weighted_cost(block: Block, w: Weights) -> tuple[float, np.ndarray]:
    """(vᵀPv of every observation group, the weighted image residuals (k, 2)) at ``block``'s state."""
    from ..model.collinearity_loops import weighted_residuals  # numba: imported with the first cost

    r = weighted_residuals(block, w.obs)
    cost = float(np.sum(r * r))
    if block.control_point.size:
        rc = (block.X[block.control_point] - block.control_xyz) * w.control
        cost += float(np.sum(rc * rc))
    if block.prior_image.size:
        rp = _prior_residuals(block, w)
        cost += float(np.sum(rp * rp))
    return cost, r


# ---------------------------------------------------------------- the interface


class NormalEquations(Protocol):
    """What the loop and the precision output ask of the normal equations of one state."""

    cost: float  # vᵀPv at this state
    V: np.ndarray  # (m, 3, 3) point blocks (pseudo-observations included)
    gc: np.ndarray  # (n,) −Jcᵀr of the reduced unknowns
    gp: np.ndarray  # (m, 3) −Jpᵀr of the points
    Jp: sp.csr_matrix  # weighted point Jacobian (2 rows per observation)
    upper: bool  # ``reduced`` gives S as its upper triangle
    last_step: tuple | None  # the last step tried at this state (``damped_step``)

    @property
    def n(self) -> int: ...
    @property
    def W(self) -> sp.csr_matrix: ...
    @property
    def Jc(self) -> sp.csr_matrix: ...
    def jc_dot(self, dc: np.ndarray) -> np.ndarray: ...
    def vinv(self, lam: float = 0.0) -> np.ndarray: ...
    def reduced(self, lam: float, Vinv: np.ndarray) -> tuple[sp.spmatrix, np.ndarray]: ...
    def back(self, dc: np.ndarray, Vinv: np.ndarray, gp: np.ndarray | None = None) -> np.ndarray: ...
    def factor(self, S, method: str) -> Factor: ...
    def rank_check(self, S, names: list[str], tol: float, method: str): ...
    def point_cofactors(self, Vinv: np.ndarray, Q) -> np.ndarray: ...
    def observation_cofactors(self, Vinv: np.ndarray, Q) -> np.ndarray: ...
    def light_cofactors(self, Vinv: np.ndarray, qdot, obs: np.ndarray, pts: np.ndarray) -> LightCofactors: ...
    def release(self) -> None: ...


# ---------------------------------------------------------------- block-structured


@dataclass(eq=False)
class BlockNormalEquations:
    """Block-structured normal equations (``linalg.BlockSchur``); U, W and Jc as CSR on first use."""

    blocks: BlockSchur
    Jp: sp.csr_matrix
    cost: float
    jc_source: object  # Jc as CSR, or a zero-argument function that builds it
    last_step: tuple | None = None
    upper: bool = True
    _U: sp.csr_matrix | None = None
    _W: sp.csr_matrix | None = None

    @property
    def n(self) -> int:
        return self.blocks.n

    @property
    def V(self) -> np.ndarray:
        return self.blocks.V

    @property
    def gc(self) -> np.ndarray:
        return self.blocks.gc

    @property
    def gp(self) -> np.ndarray:
        return self.blocks.gp

    @property
    def structure(self) -> SchurStructure:
        return self.blocks.st

    @property
    def U(self) -> sp.csr_matrix:
        if self._U is None:
            self._U = self.blocks.u_sparse()
        return self._U

    @property
    def W(self) -> sp.csr_matrix:
        if self._W is None:
            self._W = self.blocks.w_sparse()
        return self._W

    @property
    def Jc(self) -> sp.csr_matrix:
        if callable(self.jc_source):
            self.jc_source = self.jc_source()
        return self.jc_source

    def jc_dot(self, dc: np.ndarray) -> np.ndarray:
        return self.blocks.jc_dot(dc)

    def vinv(self, lam: float = 0.0) -> np.ndarray:
        return self.blocks.vinv(lam)

    def reduced(self, lam: float, Vinv: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
        return self.blocks.reduced(lam, Vinv)

    def back(self, dc: np.ndarray, Vinv: np.ndarray, gp: np.ndarray | None = None) -> np.ndarray:
        return self.blocks.back(dc, Vinv, gp)

    def factor(self, S, method: str) -> Factor:
        return factor(S, method, upper=True, cache=self.blocks.st)

    def rank_check(self, S, names: list[str], tol: float, method: str):
        return rank_check(S, names, tol, method, upper=True, cache=self.blocks.st)

    def point_cofactors(self, Vinv: np.ndarray, Q) -> np.ndarray:
        return self.blocks.point_cofactors(Vinv, Q)

    def observation_cofactors(self, Vinv: np.ndarray, Q) -> np.ndarray:
        return self.blocks.observation_cofactors(Vinv, Q)

    def light_cofactors(self, Vinv: np.ndarray, qdot, obs: np.ndarray, pts: np.ndarray) -> LightCofactors:
        """H = L N⁻¹ Lᵀ of the rows of ``obs`` and the coordinates of ``pts`` (``orthoap.solve.light_rows``)
        from one solve ``qdot`` (qdot(Z) = Qcc Z).

        Point by point over the points of ``obs`` and ``pts``: Y_p = W_p V_p⁻¹ lives on the rows of the
        point's images and the camera-wide rows only, and so does u = a_c − Y_p bᵀ of each of its
        observations; the one dense array is Z (N, 2 len(obs) + 3 len(pts)), the solve's right-hand side (in the
        structure's scratch buffer), and H takes each point's columns from its rows alone.
        """
        bs = self.blocks
        st = bs.st
        n_img = st.n_img if st.eo else 0
        g, N, ne = st.n_glob, st.n, 6 * (st.n_img if st.eo else 0)
        op = st.obs_point
        obs, pts = np.asarray(obs, np.int64), np.asarray(pts, np.int64)
        need = np.unique(np.concatenate([op[obs], pts]))
        obs_by_point = np.argsort(op[obs], kind="stable")
        obs_first = np.searchsorted(op[obs][obs_by_point], need)
        obs_last = np.searchsorted(op[obs][obs_by_point], need, side="right")
        pt_pos = {int(p): j for j, p in enumerate(pts)}
        cam_rows = bs.camera_rows(obs) if g else None  # (o, 2, g)
        k2 = 2 * len(obs)
        Z = st.scratch((N, k2 + 3 * len(pts)))  # 369 MB at 12 800 images: not fresh in every round
        Z.fill(0.0)
        parts = []
        for q, p in enumerate(need):
            po = st.pt_order[st.pt_starts[p] : st.pt_starts[p + 1]]  # the point's observations
            blocks, inv = np.unique(st.obs_image[po], return_inverse=True) if n_img else (np.zeros(0, np.int64), None)
            rows = np.concatenate([(6 * blocks[:, None] + np.arange(6)).ravel(), ne + np.arange(g)])
            Y = np.zeros((len(rows), 3))
            if n_img:  # W_e,o V_p⁻¹ of each observation, added per image
                np.add.at(
                    Y,
                    (6 * inv[:, None] + np.arange(6)).ravel(),
                    (np.swapaxes(bs.WeT[po], 1, 2) @ Vinv[p]).reshape(-1, 3),
                )
            if g:
                Y[len(rows) - g :] = bs.Wg[p].T @ Vinv[p]
            j = obs_by_point[obs_first[q] : obs_last[q]]  # the positions in ``obs`` of the point's observations
            U = -np.einsum("lc,jac->jla", Y, bs.B[obs[j]])  # (J, L, 2)
            if n_img:
                loc = 6 * np.searchsorted(blocks, st.obs_image[obs[j]])
                U[np.arange(len(j))[:, None], loc[:, None] + np.arange(6)] += np.swapaxes(bs.A[obs[j]], 1, 2)
            if g:
                U[:, len(rows) - g :] += np.swapaxes(cam_rows[j], 1, 2)
            cols = (2 * j[:, None] + np.arange(2)).ravel()
            c = pt_pos.get(int(p))
            if c is not None:  # a coordinate row e reduces to −Y_p e
                cols = np.concatenate([cols, k2 + 3 * c + np.arange(3)])
                Zp = np.concatenate([np.swapaxes(U, 0, 1).reshape(len(rows), -1), -Y], axis=1)
            else:
                Zp = np.swapaxes(U, 0, 1).reshape(len(rows), -1)
            Z[np.ix_(rows, cols)] = Zp
            parts.append((rows, cols, Zp))
        QZ = qdot(Z).reshape(Z.shape) if N and Z.shape[1] else Z.copy()
        point, ell = light_rows(bs.B[obs], op[obs], pts)
        H = local_cofactors(point, ell, Vinv)
        for rows, cols, Zp in parts:
            H[:, cols] += QZ[rows].T @ Zp
        return LightCofactors(0.5 * (H + H.T), QZ, point, ell, len(obs))

    def release(self) -> None:
        """Drop the arrays, the big ones into the structure's pool (``BlockSchur.release``): only for normal
        equations that nothing reads any more."""
        if self.blocks is not None:
            self.blocks.release()
        self.blocks = self.Jp = self.jc_source = self._U = self._W = self.last_step = None


# ---------------------------------------------------------------- generic sparse


def _block_inv_sparse(vinv: np.ndarray) -> sp.csr_matrix:
    m = len(vinv)
    return sp.bsr_matrix((vinv, np.arange(m), np.arange(m + 1)), shape=(3 * m, 3 * m)).tocsr()


@dataclass(eq=False)
class SparseNormalEquations:
    """Normal equations from generic sparse products U = JcᵀJc, W = JcᵀJp (any number of camera-wide unknowns)."""

    U: sp.csr_matrix
    W: sp.csr_matrix
    V: np.ndarray
    gc: np.ndarray
    gp: np.ndarray
    Jc: sp.csr_matrix
    Jp: sp.csr_matrix
    B: np.ndarray  # (k, 2, 3) weighted point blocks of the observations (zero for constant coordinates)
    obs_point: np.ndarray
    cost: float
    last_step: tuple | None = None
    upper: bool = False

    @property
    def n(self) -> int:
        return self.U.shape[0]

    def jc_dot(self, dc: np.ndarray) -> np.ndarray:
        return self.Jc @ dc

    def vinv(self, lam: float = 0.0) -> np.ndarray:
        Vd = self.V.copy()
        if lam > 0:
            Vd[:, _D3, _D3] *= 1.0 + lam
        return np.linalg.inv(Vd)

    def reduced(self, lam: float, Vinv: np.ndarray) -> tuple[sp.csc_matrix, np.ndarray]:
        U = self.U + sp.diags(lam * self.U.diagonal()) if lam > 0 else self.U
        S = (U - self.W @ _block_inv_sparse(Vinv) @ self.W.T).tocsc()
        return S, self.gc - self.W @ np.einsum("pab,pb->pa", Vinv, self.gp).ravel()

    def back(self, dc: np.ndarray, Vinv: np.ndarray, gp: np.ndarray | None = None) -> np.ndarray:
        gp = self.gp if gp is None else gp
        return np.einsum("pab,pb->pa", Vinv, gp - (self.W.T @ dc).reshape(-1, 3))

    def factor(self, S, method: str) -> Factor:
        return factor(S, method)

    def rank_check(self, S, names: list[str], tol: float, method: str):
        return rank_check(S, names, tol, method)

    def point_cofactors(self, Vinv: np.ndarray, Q, chunk: int = 2000) -> np.ndarray:
        """Q_pp = V⁻¹ + V⁻¹ Wᵀ Qcc W V⁻¹ per point (m, 3, 3), chunked over points."""
        m = len(Vinv)
        out = Vinv.copy()
        if Q.n == 0:
            return out
        G = (_block_inv_sparse(Vinv) @ self.W.T).tocsr()  # (3m, n)
        for s in range(0, m, chunk):
            e = min(m, s + chunk)
            g = G[3 * s : 3 * e]
            h = np.asarray(Q.dot(g.T.toarray())).T  # (3c, n)
            gd = g.toarray()
            out[s:e] += np.einsum("pac,pbc->pab", h.reshape(e - s, 3, -1), gd.reshape(e - s, 3, -1))
        return out

    def observation_cofactors(self, Vinv: np.ndarray, Q, chunk: int = 4000) -> np.ndarray:
        """a_o Qxx a_oᵀ (k, 2, 2) per observation, from the full Qcc and sparse products (O(k · n) time)."""
        JpV = (self.Jp @ _block_inv_sparse(Vinv)).tocsr()
        k = self.Jp.shape[0] // 2
        # bᵀ V⁻¹ b for the row pairs (x, x), (y, y), (x, y) of each observation
        bx, by = self.Jp[0::2], self.Jp[1::2]
        vx, vy = JpV[0::2], JpV[1::2]
        h = np.zeros((k, 3))
        h[:, 0] = np.asarray(vx.multiply(bx).sum(axis=1)).ravel()
        h[:, 1] = np.asarray(vy.multiply(by).sum(axis=1)).ravel()
        h[:, 2] = np.asarray(vx.multiply(by).sum(axis=1)).ravel()
        if Q.n:
            Qd = Q.dense()
            Ut = (self.Jc - JpV @ self.W.T).tocsr()
            step = 2 * (chunk // 2)
            for s in range(0, Ut.shape[0], step):
                u = Ut[s : s + step]
                if not u.nnz:
                    continue
                uq = np.asarray(u @ Qd)
                ud = u.toarray()
                o = s // 2
                c = u.shape[0] // 2
                h[o : o + c, 0] += np.sum(uq[0::2] * ud[0::2], axis=1)
                h[o : o + c, 1] += np.sum(uq[1::2] * ud[1::2], axis=1)
                h[o : o + c, 2] += np.sum(uq[0::2] * ud[1::2], axis=1)
        out = np.empty((k, 2, 2))
        out[:, 0, 0], out[:, 1, 1] = h[:, 0], h[:, 1]
        out[:, 0, 1] = out[:, 1, 0] = h[:, 2]
        return out

    def light_cofactors(self, Vinv: np.ndarray, qdot, obs: np.ndarray, pts: np.ndarray) -> LightCofactors:
        """H = L N⁻¹ Lᵀ of the rows of ``obs`` and the coordinates of ``pts`` from one solve ``qdot``, with
        dense reduced columns Z = [a_cᵀ − Y_p bᵀ | −Y_p] (``orthoap.solve.light_rows``)."""
        op = self.obs_point
        obs, pts = np.asarray(obs, np.int64), np.asarray(pts, np.int64)
        need = np.unique(np.concatenate([op[obs], pts]))
        cols = (3 * need[:, None] + _D3).ravel()
        Wn = self.W[:, cols].toarray().reshape(self.n, len(need), 3)  # (N, p, 3)
        Y = np.matmul(np.swapaxes(Wn, 0, 1), Vinv[need])  # W_p V_p⁻¹ (p, N, 3)
        rows = np.stack([2 * obs, 2 * obs + 1], axis=1).ravel()
        ac = np.swapaxes(self.Jc[rows].toarray().reshape(len(obs), 2, self.n), 1, 2)  # (o, N, 2)
        po, pp = np.searchsorted(need, op[obs]), np.searchsorted(need, pts)
        b = self.B[obs]
        U = ac - np.matmul(Y[po], np.swapaxes(b, 1, 2))  # u = a_c − Y_p bᵀ (o, N, 2)
        Z = np.concatenate([np.swapaxes(U, 0, 1).reshape(self.n, -1), -np.swapaxes(Y[pp], 0, 1).reshape(self.n, -1)], 1)
        QZ = qdot(Z).reshape(Z.shape) if self.n and Z.shape[1] else Z.copy()
        point, ell = light_rows(b, op[obs], pts)
        H = local_cofactors(point, ell, Vinv) + Z.T @ QZ
        return LightCofactors(0.5 * (H + H.T), QZ, point, ell, len(obs))

    def release(self) -> None:
        self.U = self.W = self.V = self.gc = self.gp = self.Jc = self.Jp = self.B = self.last_step = None


# ---------------------------------------------------------------- building


@dataclass
class Workspace:
    """What the iterations of one ``adjust`` call share; owned by that call, never by the module.

    ``structure``: the observation graph's Schur structure (patterns, scatter positions; the same for
    every state of one block). ``last``: the last normal equations and the state they belong to, so a
    zero step does not rebuild them.
    """

    structure: SchurStructure | None = None
    last: tuple | None = None

    def structure_for(self, block: Block, n_glob: int, eo: bool) -> SchurStructure:
        st = self.structure
        key = (block.n_images, block.n_points, n_glob, eo)
        if (
            st is None
            or (st.n_img, st.n_pt, st.n_glob, st.eo) != key
            or not (
                (st.obs_image is block.obs_image and st.obs_point is block.obs_point)
                or (np.array_equal(st.obs_image, block.obs_image) and np.array_equal(st.obs_point, block.obs_point))
            )
        ):
            st = self.structure = schur_structure(block.obs_image, block.obs_point, *key)
        return st

    def recall(self, block: Block) -> NormalEquations | None:
        """The last normal equations when ``block`` is in the same state."""
        if self.last is None:
            return None
        ne, state = self.last
        return ne if state.obs_xy is block.obs_xy and same_state(state, block) else None

    def release(self) -> None:
        """Empty the last normal equations' big arrays: the loop that owns them builds the next ones."""
        if self.last is not None:
            self.last[0].release()
            self.last = None

    def drop_scratch(self) -> None:
        """Free the structure's scratch buffer while no build or light-rows call needs it (the covariance)."""
        if self.structure is not None:
            self.structure.drop_scratch()

    def close(self) -> None:
        """Empty the structure's pool of released arrays (``orthoap.solve.pool``) and its scratch buffer: no
        more builds follow (a later call allocates afresh)."""
        if self.structure is not None:
            self.structure.drop_buffers()


def build_normal_equations(
    block: Block, layout: Layout, w: Weights, workspace: Workspace | None = None
) -> NormalEquations:
    """Weighted normal equations at ``block``'s state, control and camera-position priors included.

    Block-structured unless the block has very many camera-wide unknowns (``linalg.structured``).
    ``workspace``: the calling adjustment's (structure re-used, the last state remembered).
    """
    ws = workspace if workspace is not None else Workspace()
    prev = ws.recall(block)
    if prev is not None:
        return prev  # the state did not change (a zero step): the same normal equations
    eo = layout.has_exterior
    free = layout.free_point
    op, m = block.obs_point, block.n_points
    n_glob = layout.n - 6 * block.n_images * eo
    st = ws.structure_for(block, n_glob, eo) if structured(n_glob, m) else None
    blocks = None
    if st is not None:
        args = (block, eo, layout.io_offset, layout.ap_offset, w.obs, layout.n, st.cache, st.pool.empty)
        blocks = jacobian_blocks(*args)
    if blocks is not None:
        r, Jc, A, cams, B = blocks
        B *= free[op][:, None, :]
        Jp = point_jacobian_cached(B, op, m, st.cache)
    else:
        pred = predict(block, jacobian=True)
        r = (pred.xy - block.obs_xy) * w.obs
        Jc, A, cams = weighted_jacobian(pred, block, eo, layout.io_offset, layout.ap_offset, w.obs, layout.n)
        B = pred.d_point
        B *= w.obs[:, :, None] * free[op][:, None, :]
        del pred
        Jp = point_jacobian_csr(B, op, m)
    if st is not None:  # the block-structured form, from either Jacobian
        bs = BlockSchur(st, A, B, cams, r)
        V, gc, gp = bs.V, bs.gc, bs.gp
    else:
        bs = None
        U, W, gc = (Jc.T @ Jc).tocsr(), (Jc.T @ Jp).tocsr(), -(Jc.T @ r.ravel())
        V, gp = point_blocks(B, r, op, m)
    cost = float(np.sum(r * r))
    if st is not None and blocks is not None:
        st.pool.give(r)  # the sums hold what they need of the residuals
    if block.control_point.size:
        cp = block.control_point
        wc2 = (w.control * free[cp]) ** 2
        dc = block.X[cp] - block.control_xyz
        V[cp[:, None], _D3, _D3] += wc2
        gp[cp] -= wc2 * dc
        cost += float(np.sum((dc * w.control) ** 2))
    if block.prior_image.size and eo:
        pi = block.prior_image
        dpri = block.C[pi] - block.prior_xyz
        idx = (layout.eo_offset + 6 * pi[:, None] + _D3).ravel()
        # P = Tᵀ T per prior (3 × 3; diagonal without a full covariance) into the images' (Xs, Ys, Zs) block
        t_pri = w.prior_whitening
        P = np.einsum("nca,ncb->nab", t_pri, t_pri) if t_pri is not None else w.prior[:, :, None] ** 2 * np.eye(3)
        if bs is not None:
            bs.Uee[pi, :3, :3] += P
        else:
            rows = np.repeat(idx.reshape(-1, 3), 3, axis=1).ravel()
            cols = np.tile(idx.reshape(-1, 3), (1, 3)).ravel()
            U = U + sp.csr_matrix((P.ravel(), (rows, cols)), shape=U.shape)
        gc[idx] -= np.einsum("nab,nb->na", P, dpri).ravel()
        rp = _prior_residuals(block, w)
        cost += float(np.sum(rp * rp))
    # Constant coordinates: unit diagonal so that their step is zero.
    fixed = ~free
    V[:, _D3, _D3] += fixed
    gp[fixed] = 0.0
    if bs is not None:
        ne: NormalEquations = BlockNormalEquations(bs, Jp, cost, Jc)
    else:
        ne = SparseNormalEquations(U, W, V, gc, gp, Jc, Jp, B, op, cost)
    ws.last = (ne, block)
    return ne


# ---------------------------------------------------------------- steps, written once over the interface

_NOISE = 1e-10  # relative noise of a cost evaluation


def damped_step(ne: NormalEquations, lam: float, method: str) -> tuple[np.ndarray, np.ndarray]:
    """One damped Gauss-Newton step (δc, δp) by the Schur complement on points.

    At the minimum the caller's cost test compares numbers that differ by less than the rounding
    noise of the cost; raising the damping then costs one factorisation per try. So: a step whose
    predicted cost reduction δᵀg (a lower bound for any damping) is at the rounding level of the
    cost is returned as zero, and when a step with a predicted reduction below the noise of the
    cost evaluation (1e-10 relative) was just rejected, the retries are that step halved (no new
    factorisation; each is a fresh draw of the rounding noise), twice, then zero.
    """
    last = ne.last_step
    if last is not None and lam > last[0] and last[1] <= _NOISE * ne.cost:
        _, pred0, dc0, dp0, tries = last
        ne.last_step = (lam, pred0, dc0, dp0, tries + 1)
        scale = 0.5 ** (tries + 1) if tries < 2 else 0.0
        return dc0 * scale, dp0 * scale
    Vinv = ne.vinv(lam)
    dc, dp = np.zeros(0), np.einsum("pab,pb->pa", Vinv, ne.gp)
    if ne.n:
        S, rhs = ne.reduced(lam, Vinv)
        dc = ne.factor(S, method).solve(rhs)
        dp = ne.back(dc, Vinv)
    return noted_step(ne, lam, dc, dp)


def noted_step(ne: NormalEquations, lam: float, dc: np.ndarray, dp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The step (δc, δp) at damping ``lam`` as ``damped_step`` returns it: zero where its predicted cost
    reduction is at the rounding level of the cost, and noted on ``ne`` for the retries after a rejection."""
    pred = float(dc @ ne.gc) + float(np.sum(dp * ne.gp))
    if pred <= 4 * np.finfo(float).eps * ne.cost:  # the rounding level of a pairwise sum of squares
        dc, dp = np.zeros_like(dc), np.zeros_like(dp)
    ne.last_step = (lam, pred, dc, dp, 0)
    return dc, dp


def undamped_reduced(ne: NormalEquations) -> tuple[sp.spmatrix, np.ndarray, np.ndarray]:
    """(S, rhs, V⁻¹) of the undamped reduced system."""
    Vinv = ne.vinv(0.0)
    S, rhs = ne.reduced(0.0, Vinv)
    return S, rhs, Vinv


def checked_rank(ne: NormalEquations, layout: Layout, tol: float, method: str):
    """Rank check of the undamped reduced matrix: (S, rank_check's factor-and-scale or None, rhs, V⁻¹).

    Raises ``RankDeficientError`` naming the unknowns the block cannot determine.
    """
    S, rhs, Vinv = undamped_reduced(ne)
    return S, ne.rank_check(S, layout.names, tol, method), rhs, Vinv


def checked_first_step(ne: NormalEquations, layout: Layout, tol: float, method: str):
    """Rank check of the undamped reduced matrix: (the undamped step (δc, δp) from its factor or None,
    (S, rank_check's factor-and-scale) or None).

    The step is None also when the rank check keeps no factor, or when nearly dependent unknowns (a
    scaled pivot below 1e-4) call for the loop's damped step instead of the Gauss-Newton one. The
    second item is what ``estimate_precision`` re-uses for these normal equations.
    """
    if not layout.n:
        return None, None
    S, checked, rhs, Vinv = checked_rank(ne, layout, tol, method)
    if checked is None:
        return None, None
    f, s = checked  # f factors diag(s) S diag(s), unit diagonal
    if f.min_pivot() < 1e-4:
        return None, (S, checked)
    dc = scaled_solve(f, s, rhs)
    return (dc, ne.back(dc, Vinv)), (S, checked)


def name_rank_defect(ne: NormalEquations, layout: Layout, tol: float, method: str) -> None:
    """Re-raise a failed factorisation as ``RankDeficientError`` naming the unknowns, when the check can."""
    if layout.n:
        checked_rank(ne, layout, tol, method)
