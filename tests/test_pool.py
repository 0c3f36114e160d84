"""The pool of released arrays (``orthoap.solve.pool``): normal equations built from re-used arrays equal
fresh ones bit for bit, only released arrays are re-used, and the owners empty the pool when done."""

from __future__ import annotations

import numpy as np
import pytest

from orthoap import SimulationSpec, simulate_block, with_ap_set
from orthoap.quality.vce import estimate_variance_components
from orthoap.solve.adjustment import AdjustOptions, _prepare, adjust
from orthoap.solve.normal_equations import Workspace, build_normal_equations
from orthoap.solve.pool import MIN_BYTES, ArrayPool

FIELDS = ("A", "B", "WeT", "V", "gp", "Wg", "Uee", "Ueg", "gc", "Ugg")


def test_pool_hands_back_what_it_was_given_and_nothing_else():
    pool = ArrayPool()
    a = np.ones((MIN_BYTES // 8 + 1,))
    pool.give(a, a, a[1:], np.ones(10))  # twice the same, a view, a small array
    assert pool.nbytes == a.nbytes
    assert pool.zeros(a.shape) is a and not a.any()
    fresh = pool.empty(a.shape)
    assert fresh is not a
    pool.give(a)
    pool.clear()
    assert pool.nbytes == 0


@pytest.fixture(scope="module")
def block():
    spec = SimulationSpec(strips=4, photos=10, grid="dense", points_per_image=400, seed=5)
    return with_ap_set(simulate_block(spec).block, "ebner12")


def test_normal_equations_from_released_arrays_equal_fresh_ones(block):
    """As the iterations of ``adjust`` do: release the last normal equations, build the next (here at the same
    state, so that a fresh build is the reference). A pooled array that kept old sums would fail."""
    res = adjust(block, AdjustOptions(max_iterations=2))
    b, lay, _, w = _prepare(res.block, AdjustOptions())
    ws = Workspace()
    build_normal_equations(b, lay, w, ws)
    ws.release()
    pool = ws.structure.pool
    assert pool.nbytes > 0
    kept = {id(a) for free in pool._free.values() for a in free}
    reused = build_normal_equations(b.replace(X=b.X.copy()), lay, w, ws).blocks
    assert id(reused.A) in kept and id(reused.WeT) in kept and id(reused.Wg) in kept  # Wg: a sum, zeroed again
    fresh = build_normal_equations(b, lay, w, Workspace()).blocks
    for f in FIELDS:
        assert np.array_equal(getattr(reused, f), getattr(fresh, f)), f
    assert np.abs(fresh.V).max() > 0 and np.abs(fresh.Wg).max() > 0


def test_released_normal_equations_cannot_be_read(block):
    b, lay, _, w = _prepare(block, AdjustOptions())
    ws = Workspace()
    ne = build_normal_equations(b, lay, w, ws)
    ne.release()
    with pytest.raises(AttributeError):
        ne.reduced(0.0, None)
    assert ws.structure.pool.nbytes > 0
    ws.close()
    assert "pool" not in ws.structure.cache


def test_owners_empty_the_pool(block):
    res = adjust(block, AdjustOptions())  # its own workspace: closed at the end
    assert "pool" not in res.precision.normal.blocks.st.cache
    vc = estimate_variance_components(block)
    st = vc.result.precision.normal.blocks.st
    assert "pool" not in st.cache or st.pool.nbytes == 0
    assert "scratch" not in st.cache  # the reduced system's and the redundancy shares' scratch buffer
