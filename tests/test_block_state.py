"""``Block.with_state``: the adjustment's per-step copy shares the observations and checks the new state."""

import numpy as np
import pytest

from orthoap import SimulationSpec, simulate_block
from orthoap.errors import BlockError


def test_with_state_shares_the_rest_and_checks_the_new_arrays():
    b = simulate_block(SimulationSpec(strips=2, photos=3, grid="dense", points_per_image=10)).block
    X0, X = b.X.copy(), b.X + 1.0
    s = b.with_state(X=X)
    assert s.X is not b.X and np.array_equal(s.X, X) and np.array_equal(b.X, X0)  # the input block unchanged
    assert s.obs_image is b.obs_image and s.obs_xy is b.obs_xy and s.C is b.C
    with pytest.raises(BlockError, match="NaN"):
        b.with_state(C=np.full_like(b.C, np.nan))
    with pytest.raises(BlockError, match="shape"):
        b.with_state(X=b.X[:-1])
    with pytest.raises(BlockError, match="cameras"):
        b.with_state(cameras=[])
    with pytest.raises(TypeError, match="obs_xy"):
        b.with_state(obs_xy=b.obs_xy)
