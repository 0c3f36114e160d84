"""The convex hull of plan positions: literal shapes, and scipy's Qhull as an independent solver."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from orthoap.quality.doming import footprint_radius
from orthoap.quality.hull import convex_hull, hull_area


def test_square_with_points_inside_and_on_its_edges():
    rng = np.random.default_rng(1)
    inner = rng.uniform(0.0, 2.0, (500, 2))
    edges = np.array([[1.0, 0.0], [2.0, 1.0], [1.0, 2.0], [0.0, 1.0], [0.5, 0.0]])
    corners = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    xy = np.vstack([inner, edges, corners, corners])  # the corners twice
    v = xy[convex_hull(xy)]
    assert sorted(map(tuple, v)) == sorted(map(tuple, corners))  # collinear and repeated points left out
    assert hull_area(xy) == pytest.approx(4.0, rel=1e-12)
    x, y = v[:, 0] - v[:, 0].mean(), v[:, 1] - v[:, 1].mean()
    assert np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)) > 0  # counter-clockwise


def test_triangle_area_and_degenerate_sets():
    assert hull_area(np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0], [1.0, 1.0]])) == pytest.approx(6.0)
    line = np.stack([np.linspace(0, 5, 200), 2 * np.linspace(0, 5, 200) + 1], 1)
    assert hull_area(line) == 0.0
    assert hull_area(line[:2]) == 0.0
    assert np.isnan(footprint_radius(line))
    assert np.isnan(footprint_radius(np.array([[0.0, 0.0], [1.0, np.nan], [1.0, 1.0]])))


@pytest.mark.parametrize("shape", ["disc", "rectangle", "blob"])
def test_against_qhull(shape):
    rng = np.random.default_rng(7)
    n = 40000
    if shape == "disc":
        r, t = np.sqrt(rng.uniform(0, 1, n)) * 300.0, rng.uniform(0, 2 * np.pi, n)
        xy = np.stack([r * np.cos(t), r * np.sin(t)], 1) + [5e5, 4e6]  # UTM-sized coordinates
    elif shape == "rectangle":
        xy = rng.uniform([0, 0], [800, 120], (n, 2)) @ np.array([[0.8, 0.6], [-0.6, 0.8]])
    else:
        xy = rng.standard_t(3, (n, 2)) * [50.0, 20.0]
    ref = ConvexHull(xy)
    assert hull_area(xy) == pytest.approx(ref.volume, rel=1e-10)
    assert set(convex_hull(xy)) == set(ref.vertices)
