"""fmu_controller/polygon.py: membership (even-odd rule) and the weighted-L1 closest boundary point of
convex and non-convex polygons, against brute force."""
from __future__ import annotations

import numpy as np
import pytest

from fmu_controller.polygon import Polygon

#: an L-shaped (non-convex) polygon and a square, both counter-clockwise
L_SHAPE = [(0, 0), (4, 0), (4, 1), (1, 1), (1, 3), (0, 3)]
SQUARE = [(0, 0), (2, 0), (2, 2), (0, 2)]


def reference_contains(V, y):
    """Plain even-odd ray casting over every edge."""
    V = np.asarray(V, float)
    N = np.roll(V, -1, axis=0)
    inside = False
    for (x0, y0), (x1, y1) in zip(V, N):
        if (y0 > y[1]) != (y1 > y[1]) and x0 + (y[1] - y0) * (x1 - x0) / (y1 - y0) > y[0]:
            inside = not inside
    return inside


def dense_boundary(V, k=4001):
    V = np.asarray(V, float)
    t = np.linspace(0.0, 1.0, k)[:, None]
    return np.vstack([a + t * (b - a) for a, b in zip(V, np.roll(V, -1, axis=0))])


@pytest.mark.parametrize("V", [L_SHAPE, SQUARE])
def test_contains_agrees_with_ray_casting_over_every_edge(V):
    rng = np.random.default_rng(7)
    P = Polygon(V)
    for y in rng.uniform(-1.0, 5.0, (3000, 2)):
        assert P.contains(y) == reference_contains(V, y), y
    if V is L_SHAPE:
        assert P.contains((0.5, 2.5)) and not P.contains((2.0, 2.0))      # the L's arm, its notch


@pytest.mark.parametrize("V", [L_SHAPE, SQUARE])
@pytest.mark.parametrize("w", [(1.0, 1.0), (1.0, 0.1), (0.2, 3.0)])
def test_closest_on_boundary_is_the_weighted_l1_minimum(V, w):
    """Against a dense sampling of the boundary: never worse, and within the sampling step."""
    rng = np.random.default_rng(11)
    P, B = Polygon(V), dense_boundary(V)
    for y in rng.uniform(-2.0, 6.0, (200, 2)):
        p = P.closest_on_boundary(y, w)
        best = np.min(np.abs(B - y) @ np.asarray(w))
        got = float(np.abs(p - y) @ np.asarray(w))
        assert got <= best + 1e-12 and got >= best - 4e-3 * max(w)
        assert np.min(np.abs(B - p).sum(axis=1)) < 4e-3                   # p lies on the boundary


def test_the_notch_point_goes_to_the_nearer_arm():
    """(2, 2) lies in the L's notch: its closest boundary point is straight down on the top of the foot
    (1 away), not on the arm's side (also 1 away but in x): the weights decide."""
    P = Polygon(L_SHAPE)
    np.testing.assert_allclose(P.closest_on_boundary((2.0, 2.0), (1.0, 0.1)), (2.0, 1.0))
    np.testing.assert_allclose(P.closest_on_boundary((2.0, 2.0), (0.1, 1.0)), (1.0, 2.0))


def test_duplicate_and_closing_vertices_are_dropped_and_bad_input_named():
    P = Polygon([(0, 0), (0, 0), (2, 0), (2, 2), (0, 2), (0, 0)])
    assert P.vertices.shape == (4, 2)
    with pytest.raises(ValueError, match="at least 3 distinct vertices, got 2"):
        Polygon([(0, 0), (1, 1), (1, 1)])
    with pytest.raises(ValueError, match="finite points in the plane"):
        Polygon([(0, 0), (1, np.nan), (1, 1)])
