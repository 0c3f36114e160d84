import numpy as np
import pytest

from orthoap import Camera, ap_set


def test_round_trip_measured_ideal():
    for name in ("ebner12", "grun44"):
        s = ap_set(name, 92.0)
        rng = np.random.default_rng(0)
        cam = Camera("c", 150.0, 0.01, -0.02, 230.0, 230.0, s, rng.normal(0, 0.05, s.n))
        ideal = rng.uniform(-115, 115, (500, 2))
        meas = cam.measured_from_ideal(ideal)
        assert np.max(np.abs(meas - ideal)) > 1e-3  # the distortion is not negligible
        back = cam.ideal_from_measured(meas)
        assert np.max(np.abs(back - ideal)) < 1e-10 * 230.0


def test_projection_signs():
    """A point ahead and to +X of a nadir camera images at +x; +b1 adds +x̄·b1 (spec sign convention)."""
    s = ap_set("ebner12", 92.0)
    vals = np.zeros(12)
    vals[0] = 0.02
    cam = Camera("c", 150.0, 0.0, 0.0, 230.0, 230.0, s, vals)
    xy = cam.project(np.array([[100.0, 0.0, -1000.0]]))
    assert xy[0, 0] == pytest.approx(15.0 + 0.02 * 15.0 / 92.0, abs=1e-12)
    assert xy[0, 1] == pytest.approx(0.0, abs=1e-12)
