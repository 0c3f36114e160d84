"""AP sets: orthogonality on the standard grids, largest effects, symmetry, derivatives."""

import numpy as np
import pytest

from orthoap import OptionsError, ap_set, standard_grid

F, H, BASE = 150.0, 4740.0, 92.0


def eo_columns(x, y, f=F, h=H):
    """The six linearised orientation columns of spec §1, stacked (dx; dy): (2N, 6)."""
    z = np.zeros_like(x)
    dx = np.column_stack([-f / h + z, z, -x / h, -f * (1 + x**2 / f**2), -x * y / f, y])
    dy = np.column_stack([z, -f / h + z, -y / h, -x * y / f, -f * (1 + y**2 / f**2), -x])
    return np.vstack([dx, dy])


@pytest.mark.parametrize("name,n", [("ebner12", 12), ("grun44", 44)])
def test_orthogonal_on_standard_grid(name, n):
    s = ap_set(name, BASE)
    assert s.n == n and len(set(s.names)) == n
    x, y = standard_grid(name, BASE)
    jx, jy = s.columns(x, y)
    cols = np.hstack([eo_columns(x, y), np.vstack([jx, jy])])
    g = cols.T @ cols
    d = np.sqrt(np.outer(np.diag(g), np.diag(g)))
    off = np.abs(g) - np.diag(np.diag(np.abs(g)))
    # every AP against every AP and every orientation column (the EO columns among themselves are not orthogonal)
    ap_rows = off[6:, :]
    assert np.all(ap_rows <= 1e-12 * d[6:, :])


def test_orthogonality_fails_off_grid():
    """The claim is specific to the grid: random points break it (the check can fail)."""
    s = ap_set("ebner12", BASE)
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-BASE, BASE, (2, 40))
    jx, jy = s.columns(x, y)
    a = np.vstack([jx, jy])
    g = a.T @ a
    rho = g / np.sqrt(np.outer(np.diag(g), np.diag(g)))
    assert np.max(np.abs(rho - np.eye(s.n))) > 0.05


def test_ebner_largest_effects():
    s = ap_set("ebner12", BASE)
    x, y = standard_grid("ebner12", BASE)
    jx, jy = s.columns(x, y)
    largest = 20.0 * np.maximum(np.abs(jx).max(axis=0), np.abs(jy).max(axis=0))
    expect = [20, 20, 26.667, 26.667] + [13.333] * 6 + [17.778, 17.778]
    assert largest == pytest.approx(expect, abs=1e-3)


def test_grun_table_entries():
    s = ap_set("grun44", BASE)
    x = np.array([0.3, -0.7, 0.9]) * BASE
    y = np.array([-0.2, 0.5, 1.0]) * BASE
    xn, yn = x / BASE, y / BASE
    jx, jy = s.columns(x, y)
    col = {n: i for i, n in enumerate(s.names)}
    p2 = lambda t: t**2 - 0.5  # noqa: E731
    p3 = lambda t: t * (t**2 - 17 / 20)  # noqa: E731
    np.testing.assert_allclose(jy[:, col["a22"]], -(10 / 7) * p2(yn), rtol=1e-14)
    np.testing.assert_allclose(jx[:, col["b22"]], -(10 / 7) * p2(xn), rtol=1e-14)
    np.testing.assert_allclose(jx[:, col["a14"]], p3(xn), rtol=1e-14)  # i = 3, j = 0: a_{1,4}
    np.testing.assert_allclose(jy[:, col["b32"]], xn * p2(yn), rtol=1e-14)  # i = 1, j = 2: b_{3,2}
    assert np.all(jy[:, col["a14"]] == 0) and np.all(jx[:, col["b32"]] == 0)


def test_ebner_axis_swap_maps_set_onto_itself():
    """Swapping x and y (and Δx, Δy) maps b1 → -b1, b3 ↔ b4, b5 ↔ b6, b7 ↔ b9, b8 ↔ b10, b11 ↔ b12 (spec §1)."""
    s = ap_set("ebner12", BASE)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-BASE, BASE, (2, 30))
    jx, jy = s.columns(x, y)
    sx, sy = s.columns(y, x)  # swapped coordinates
    pairs = {
        "b1": ("b1", -1),
        "b2": ("b2", 1),
        "b3": ("b4", 1),
        "b5": ("b6", 1),
        "b7": ("b9", 1),
        "b8": ("b10", 1),
        "b11": ("b12", 1),
    }
    col = {n: i for i, n in enumerate(s.names)}
    for a, (b, sign) in pairs.items():
        np.testing.assert_allclose(sy[:, col[b]], sign * jx[:, col[a]], atol=1e-12)
        np.testing.assert_allclose(sx[:, col[b]], sign * jy[:, col[a]], atol=1e-12)


def test_grun_axis_swap_maps_a_onto_b():
    s = ap_set("grun44", BASE)
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-BASE, BASE, (2, 30))
    jx, jy = s.columns(x, y)
    sx, sy = s.columns(y, x)
    col = {n: i for i, n in enumerate(s.names)}
    for n in s.names[6:]:
        if n.startswith("a"):
            m = "b" + n[2] + n[1]
            np.testing.assert_allclose(sy[:, col[m]], jx[:, col[n]], atol=1e-12)


@pytest.mark.parametrize("name", ["ebner12", "grun44"])
def test_delta_and_jacobian_against_finite_differences(name):
    s = ap_set(name, BASE)
    rng = np.random.default_rng(3)
    p = rng.normal(0, 0.02, s.n)
    x, y = rng.uniform(-115, 115, (2, 50))
    dx, dy = s.delta(x, y, p)
    jx, jy = s.columns(x, y)
    np.testing.assert_allclose(dx, jx @ p)
    jac = s.delta_jacobian(x, y, p)
    h = 1e-5
    for k, (ex, ey) in enumerate(((h, 0), (0, h))):
        fx, fy = s.delta(x + ex, y + ey, p)
        bx, by = s.delta(x - ex, y - ey, p)
        np.testing.assert_allclose(jac[:, 0, k], (fx - bx) / (2 * h), atol=1e-9)
        np.testing.assert_allclose(jac[:, 1, k], (fy - by) / (2 * h), atol=1e-9)


def test_bad_names_and_base():
    with pytest.raises(OptionsError, match="unknown AP set"):
        ap_set("ebner13", BASE)
    with pytest.raises(OptionsError, match="positive"):
        ap_set("ebner12", 0.0)
    with pytest.raises(OptionsError, match="no parameter"):
        ap_set("ebner12", BASE).index(["b13"])
