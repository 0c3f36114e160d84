"""A COLMAP model as a block: georeferenced from control / GNSS files, or free, its datum held by priors.

``georeference_model``: read the model, the ground control (ODM gcp_list.txt,
or a points CSV with a marks CSV) and / or GNSS camera positions, and
georeference (``orthoap.adapters.georef``). ``free_colmap_block``: a model
without control stays in COLMAP's frame, its datum held by priors on every
projection centre at COLMAP's position (``centre_priors``). Heavy modules are
imported inside the functions.
"""

from __future__ import annotations

import logging

__all__ = ["georeference_model", "free_colmap_block", "centre_priors", "default_centre_sigma"]

log = logging.getLogger("orthoap")


def georeference_model(model, gcp=None, marks=None, gnss=None, crs=None, options=None):
    """The ``GeorefProject`` of COLMAP model folder ``model`` with ground control ``gcp`` and / or GNSS ``gnss``.

    ``crs`` is the CRS of CSV control (``marks`` given, or no ``gnss``) and of GNSS positions that need one;
    with a gcp_list.txt and ``gnss`` it belongs to the positions only.
    """
    from orthoap.adapters.colmap import read_model
    from orthoap.adapters.gcp import read_ground_control
    from orthoap.adapters.georef import GeorefOptions, georeference
    from orthoap.adapters.gnss import read_gnss

    rec, arrays = read_model(model)
    control = None
    if gcp:
        control = read_ground_control(gcp, marks, crs if (marks or not gnss) else None)
    priors = read_gnss(gnss, crs) if gnss else None
    return georeference(rec, control, options or GeorefOptions(), source=str(model), priors=priors, arrays=arrays)


def default_centre_sigma(block) -> float:
    """1 % of the median distance between consecutive projection centres (0.01 when there is none)."""
    import numpy as np

    base = np.linalg.norm(np.diff(block.C, axis=0), axis=1)
    return 0.01 * float(np.median(base)) if base.size and np.median(base) > 0 else 0.01


def centre_priors(block, sigma: float | None = None):
    """The block with its datum held by priors on every projection centre at its position (σ in model units)."""
    import numpy as np

    from ..errors import OptionsError

    sigma = default_centre_sigma(block) if sigma is None else sigma
    if not sigma > 0:
        raise OptionsError(f"--pc-sigma must be positive, got {sigma}")
    n = block.n_images
    log.info("no ground control: datum from priors on the %d COLMAP projection centres (σ %.3g model units)", n, sigma)
    meta = dict(
        block.meta,
        datum_note=f"free COLMAP block: projection-centre priors at COLMAP's positions, σ {sigma:.3g}",
        prior_kind="datum",
    )
    return block.replace(
        prior_image=np.arange(n, dtype=np.int64),
        prior_xyz=block.C.copy(),
        prior_sigma=np.full((n, 3), sigma),
        meta=meta,
    )


def free_colmap_block(
    model,
    distortion: str | None = None,
    tie_sigma_px: float | None = None,
    base: float | None = None,
    max_points: int | None = None,
    pc_sigma: float | None = None,
):
    """The block of COLMAP model folder ``model`` in COLMAP's frame, held by projection-centre priors.

    ``distortion`` and ``tie_sigma_px`` default to ``GeorefOptions``'; ``max_points`` thins the tie points;
    ``pc_sigma``: the priors' σ (model units, default ``default_centre_sigma``).
    """
    from orthoap.adapters.colmap import read_colmap
    from orthoap.adapters.georef import GeorefOptions, thin_points

    defaults = GeorefOptions()
    distortion = defaults.distortion if distortion is None else distortion
    tie_sigma_px = defaults.tie_sigma_px if tie_sigma_px is None else tie_sigma_px
    block = thin_points(read_colmap(model, distortion, tie_sigma_px, base), max_points)
    return centre_priors(block, pc_sigma)
