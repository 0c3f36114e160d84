"""The block: images, object points, observations, control, check points, priors.

Everything is held in numpy arrays indexed by position; ids (names) are kept
beside them for files and reports. Units: image coordinates and their σ in the
cameras' units (mm or px), object coordinates and their σ in ground units
(metres), in a local Cartesian frame (Z up). Rotations follow
``orthoap.model.rotation``: R is image-to-object, C the projection centre.

Control: per controlled point three σ (X, Y, Z). σ = inf means "not
controlled in that axis" (plan points have σ_Z = inf, height points σ_X = σ_Y
= inf), σ = 0 means fixed, any other value a weighted pseudo-observation.
Check points carry known coordinates that the adjustment never sees; they are
compared with the adjusted points afterwards.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import BlockError
from .camera import Camera

__all__ = ["Block", "CONTROL_KINDS", "control_sigma", "with_classical_ap_set"]

CONTROL_KINDS = ("full", "plan", "height")


def control_sigma(kind: str, sigma_xy: float, sigma_z: float) -> np.ndarray:
    """σ triple for a control kind ("full", "plan", "height")."""
    if kind == "full":
        return np.array([sigma_xy, sigma_xy, sigma_z], float)
    if kind == "plan":
        return np.array([sigma_xy, sigma_xy, np.inf])
    if kind == "height":
        return np.array([np.inf, np.inf, sigma_z])
    raise BlockError(f"unknown control kind {kind!r}; use one of {CONTROL_KINDS}")


def _f(a, shape_tail, name):
    a = np.asarray(a, dtype=float)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        raise BlockError(f"{name} must have shape (n, {', '.join(map(str, shape_tail))}), got {a.shape}")
    return a


def _i(a, name):
    a = np.asarray(a)
    if a.ndim != 1 or (a.size and not np.issubdtype(a.dtype, np.integer)):
        raise BlockError(f"{name} must be a 1-D integer index array")
    return a.astype(np.int64, copy=False)


@dataclass(frozen=True)
class Block:
    """A photogrammetric block. See the module docstring for units and conventions."""

    cameras: list[Camera]
    image_ids: np.ndarray  # (n_img,) str
    image_camera: np.ndarray  # (n_img,) int index into cameras
    R: np.ndarray  # (n_img, 3, 3) image-to-object rotation
    C: np.ndarray  # (n_img, 3) projection centres
    point_ids: np.ndarray  # (n_pt,) str
    X: np.ndarray  # (n_pt, 3) object points
    obs_image: np.ndarray  # (n_obs,) int
    obs_point: np.ndarray  # (n_obs,) int
    obs_xy: np.ndarray  # (n_obs, 2) measured image coordinates
    obs_sigma: np.ndarray  # (n_obs, 2) a-priori σ of x and y
    control_point: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    control_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    control_sigma: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    check_point: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    check_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    prior_image: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    prior_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    prior_sigma: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    image_units: str = "mm"
    ground_units: str = "m"
    meta: dict = field(default_factory=dict)
    # Optional full 3 × 3 covariance of each prior (ground units², local frame); None: the diagonal prior_sigma².
    # When given it is what the adjustment weights with, and prior_sigma holds the square roots of its diagonal.
    prior_cov: np.ndarray | None = None

    def __post_init__(self):
        s = object.__setattr__
        s(self, "image_ids", np.asarray(self.image_ids, dtype=object))
        s(self, "point_ids", np.asarray(self.point_ids, dtype=object))
        s(self, "image_camera", _i(self.image_camera, "image_camera"))
        s(self, "R", np.asarray(self.R, dtype=float))
        s(self, "C", _f(self.C, (3,), "C"))
        s(self, "X", _f(self.X, (3,), "X"))
        s(self, "obs_image", _i(self.obs_image, "obs_image"))
        s(self, "obs_point", _i(self.obs_point, "obs_point"))
        s(self, "obs_xy", _f(self.obs_xy, (2,), "obs_xy"))
        sig = np.asarray(self.obs_sigma, dtype=float)
        if sig.ndim == 1:
            sig = np.repeat(sig[:, None], 2, axis=1)
        s(self, "obs_sigma", _f(sig, (2,), "obs_sigma"))
        for name in ("control_point", "check_point", "prior_image"):
            s(self, name, _i(getattr(self, name), name))
        for name in ("control_xyz", "control_sigma", "check_xyz", "prior_xyz", "prior_sigma"):
            s(self, name, _f(getattr(self, name), (3,), name))
        if self.prior_cov is not None:
            cov = np.asarray(self.prior_cov, dtype=float)
            s(self, "prior_cov", None if cov.size == 0 and len(self.prior_image) == 0 else cov)
        s(self, "cameras", list(self.cameras))
        self.check()

    def with_state(self, **state) -> Block:
        """A copy with a new state (any of C, R, X, cameras); the new arrays' shapes and finiteness are
        checked, everything else is shared with this block (the adjustment's per-step update)."""
        out = copy.copy(self)
        for name, value in state.items():
            if name == "cameras":
                value = list(value)
                if len(value) != len(self.cameras):
                    raise BlockError(f"{len(value)} cameras given for a block of {len(self.cameras)}")
            elif name in ("C", "R", "X"):
                value = np.asarray(value, dtype=float)
                if value.shape != getattr(self, name).shape:
                    raise BlockError(f"{name} has shape {value.shape}, the block's is {getattr(self, name).shape}")
                if not np.all(np.isfinite(value)):
                    raise BlockError(f"{name} holds NaN or inf")
            else:
                raise TypeError(f"with_state takes C, R, X and cameras, not {name!r}")
            object.__setattr__(out, name, value)
        return out

    # sizes
    @property
    def n_images(self) -> int:
        return len(self.image_ids)

    @property
    def n_points(self) -> int:
        return len(self.point_ids)

    @property
    def n_obs(self) -> int:
        return len(self.obs_image)

    @property
    def obs_camera(self) -> np.ndarray:
        return self.image_camera[self.obs_image]

    def check(self) -> None:
        """Raise BlockError naming the first inconsistency found."""
        n, m, k = self.n_images, self.n_points, self.n_obs
        if self.R.shape != (n, 3, 3) or self.C.shape != (n, 3) or self.image_camera.shape != (n,):
            raise BlockError(f"image arrays disagree: {n} ids, R {self.R.shape}, C {self.C.shape}")
        if self.X.shape != (m, 3):
            raise BlockError(f"{m} point ids but X has shape {self.X.shape}")
        for name in ("obs_point", "obs_xy", "obs_sigma"):
            if len(getattr(self, name)) != k:
                raise BlockError(f"{name} has {len(getattr(self, name))} rows, obs_image has {k}")
        if len(set(self.image_ids.tolist())) != n:
            raise BlockError("duplicate image ids")
        if len(set(self.point_ids.tolist())) != m:
            raise BlockError("duplicate point ids")
        if n and (self.image_camera.min() < 0 or self.image_camera.max() >= len(self.cameras)):
            raise BlockError("image_camera refers to a camera that does not exist")
        if k and (self.obs_image.min() < 0 or self.obs_image.max() >= n):
            raise BlockError("an observation refers to an image that does not exist")
        if k and (self.obs_point.min() < 0 or self.obs_point.max() >= m):
            raise BlockError("an observation refers to a point that does not exist")
        for name in ("R", "C", "X", "obs_xy", "control_xyz", "check_xyz", "prior_xyz"):
            a = getattr(self, name)
            if a.size and not np.all(np.isfinite(a)):
                bad = np.argwhere(~np.isfinite(a.reshape(len(a), -1)).all(axis=1)).ravel()[:5]
                raise BlockError(f"{name} holds NaN or inf (rows {bad.tolist()})")
        if np.any(~(self.obs_sigma > 0)) or np.any(~np.isfinite(self.obs_sigma)):
            raise BlockError("every observation σ must be positive and finite")
        for pname, xyz, sig, top in (
            ("control", self.control_point, self.control_sigma, m),
            ("check", self.check_point, None, m),
            ("prior", self.prior_image, self.prior_sigma, n),
        ):
            if xyz.size and (xyz.min() < 0 or xyz.max() >= top):
                raise BlockError(f"a {pname} entry refers to an object that does not exist")
            if len(np.unique(xyz)) != len(xyz):
                raise BlockError(f"a {pname} entry is given twice")
            if sig is not None and (np.any(np.isnan(sig)) or np.any(sig < 0)):
                raise BlockError(f"{pname} σ must be ≥ 0 (0 = fixed, inf = free)")
        if len(self.control_xyz) != len(self.control_point) or len(self.control_sigma) != len(self.control_point):
            raise BlockError("control arrays disagree in length")
        if len(self.check_xyz) != len(self.check_point):
            raise BlockError("check arrays disagree in length")
        if np.intersect1d(self.check_point, self.control_point).size:
            bad = self.point_ids[np.intersect1d(self.check_point, self.control_point)][:5].tolist()
            raise BlockError(f"points {bad} are both control and check points")
        if len(self.prior_xyz) != len(self.prior_image) or len(self.prior_sigma) != len(self.prior_image):
            raise BlockError("prior arrays disagree in length")
        if self.prior_cov is not None:
            cov = self.prior_cov
            if cov.shape != (len(self.prior_image), 3, 3):
                raise BlockError(f"prior_cov must have shape ({len(self.prior_image)}, 3, 3), got {cov.shape}")
            asym = np.abs(cov - np.swapaxes(cov, 1, 2)).max(axis=(1, 2), initial=0.0)
            bad = ~np.isfinite(cov).all(axis=(1, 2)) | ~(asym <= 1e-9 * np.abs(cov).max(axis=(1, 2), initial=0.0))
            if not bad.any():
                bad = np.linalg.eigvalsh(cov)[:, 0] <= 0
            if bad.any():
                rows = np.flatnonzero(bad)[:5].tolist()
                raise BlockError(f"prior_cov must be finite, symmetric and positive definite (rows {rows})")

    def replace(self, **changes) -> Block:
        return replace(self, **changes)

    def select(self, points: np.ndarray | None = None, observations: np.ndarray | None = None) -> Block:
        """The block with only the given points and observations (boolean masks).

        Observations of dropped points go too, and so do their control and check
        entries. Adapter sections of ``meta`` that list their per-point and
        per-observation arrays (``meta[section]["per_point"]``, ``["per_obs"]``:
        lists of keys) are cut the same way, so they stay aligned with the block.
        """
        keep_p = np.ones(self.n_points, bool) if points is None else np.asarray(points, bool)
        keep_o = np.ones(self.n_obs, bool) if observations is None else np.asarray(observations, bool).copy()
        if keep_p.shape != (self.n_points,) or keep_o.shape != (self.n_obs,):
            raise BlockError("select() takes boolean masks over the points and the observations")
        keep_o &= keep_p[self.obs_point]
        new_index = np.cumsum(keep_p) - 1
        ctl = keep_p[self.control_point]
        chk = keep_p[self.check_point]
        meta = dict(self.meta)
        for key, section in self.meta.items():
            if isinstance(section, dict) and ("per_point" in section or "per_obs" in section):
                section = dict(section)
                for names, mask in ((section.get("per_point", ()), keep_p), (section.get("per_obs", ()), keep_o)):
                    for name in names:
                        section[name] = np.asarray(section[name])[mask]
                meta[key] = section
        return self.replace(
            point_ids=self.point_ids[keep_p],
            X=self.X[keep_p],
            obs_image=self.obs_image[keep_o],
            obs_point=new_index[self.obs_point[keep_o]],
            obs_xy=self.obs_xy[keep_o],
            obs_sigma=self.obs_sigma[keep_o],
            control_point=new_index[self.control_point[ctl]],
            control_xyz=self.control_xyz[ctl],
            control_sigma=self.control_sigma[ctl],
            check_point=new_index[self.check_point[chk]],
            check_xyz=self.check_xyz[chk],
            meta=meta,
        )

    def rays_per_point(self) -> np.ndarray:
        return np.bincount(self.obs_point, minlength=self.n_points)

    def point_index(self, ids) -> np.ndarray:
        lookup = {p: i for i, p in enumerate(self.point_ids.tolist())}
        return np.array([lookup[p] for p in ids], dtype=np.int64)


def with_classical_ap_set(block: Block, name: str, base: float | None = None) -> Block:
    """The block with every camera given the classical AP set ``name`` ("none", "ebner12", "grun44"; values zero).

    ``base`` (image units) overrides the image base each camera already carries. Every AP set name,
    the adaptive and decorrelated ones as well: ``orthoap.with_ap_set`` (``quality.adaptive``).
    """
    from .ap import ap_set

    cams = [cam.with_ap(ap_set(name, cam.ap.base if base is None else base)) for cam in block.cameras]
    return block.replace(cameras=cams)
