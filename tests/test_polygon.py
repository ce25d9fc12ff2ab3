"""fmu_controller/polygon.py: membership (even-odd rule) and the weighted-L1 closest boundary point of
convex and non-convex polygons, against brute force."""
from __future__ import annotations

import numpy as np
import pytest

from fmu_controller.polygon import Polygon

#: an L-shaped (non-convex) polygon and a square, both counter-clockwise
L_SHAPE = [(0, 0), (4, 0), (4, 1), (1, 1), (1, 3), (0, 3)]
SQUARE = [(0, 0), (2, 0), (2, 2), (0, 2)]
#: a non-convex star of 40 vertices around (1.5, 1.5), with equal x of several vertices (ties in the search)
STAR = [(1.5 + r * np.cos(a), 1.5 + r * np.sin(a))
        for a, r in zip(np.linspace(0, 2 * np.pi, 40, endpoint=False), [2.0, 0.8] * 20)]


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


def candidate_projection(V, Y, w):
    """Reference: every candidate of every row as arrays (vertices, vertical-line crossings, horizontal-line
    crossings, in that order), the first of smallest cost."""
    V, Y, w = np.asarray(V, float), np.asarray(Y, float), np.asarray(w, float)
    W = np.roll(V, -1, axis=0) - V
    invW = np.full_like(W, np.nan)
    invW[np.abs(W) > 1e-12] = 1.0 / W[np.abs(W) > 1e-12]
    out = []
    for y in Y:
        s = (y - V) * invW
        cand = np.vstack([V, V + s[:, :1] * W, V + s[:, 1:] * W])
        cost = np.abs(cand[:, 0] - y[0]) * w[0] + np.abs(cand[:, 1] - y[1]) * w[1]
        ok = np.r_[np.ones(len(V), bool), (s[:, 0] >= 0) & (s[:, 0] <= 1), (s[:, 1] >= 0) & (s[:, 1] <= 1)]
        cost[~ok] = np.inf
        out.append(cand[np.argmin(cost)])
    return np.array(out)


@pytest.mark.parametrize("V", [L_SHAPE, SQUARE, STAR, [(0.3, -1.0), (2.7, 0.2), (1.9, 2.4), (-0.8, 1.1)]])
@pytest.mark.parametrize("w", [(1.0, 1.0), (1.0, 0.1)])
def test_closest_on_boundary_is_the_first_cheapest_candidate_bit_for_bit(V, w):
    """The same candidates, costs and first minimum as the array formulation, to the last bit: random
    points, the vertices, the edges' midpoints, points level with a vertex and the centre of the vertices
    (ties and end points)."""
    rng = np.random.default_rng(3)
    A = np.asarray(V, float)
    Y = np.vstack([rng.uniform(-2.0, 5.0, (300, 2)), A, (A + np.roll(A, -1, axis=0)) / 2,
                   np.c_[A[:, 0], rng.uniform(-2.0, 5.0, len(A))], np.c_[rng.uniform(-2.0, 5.0, len(A)), A[:, 1]],
                   A.mean(axis=0)])
    P = Polygon(V)
    got = np.array([P.closest_on_boundary(y, w) for y in Y])
    np.testing.assert_array_equal(got, candidate_projection(V, Y, w))


#: a thin parallelogram like the admissible steady outputs of our model (CA50 CAD, IMEP kPa); a diamond whose
#: edges lie along the level lines of the cost with equal weights (every point of an edge of equal cost)
THIN = [(-2.85, -126.8), (8.05, -125.2), (2.2, 158.3), (-8.7, 156.7)]
DIAMOND = [(1.0, 0.0), (2.0, 1.0), (1.0, 2.0), (0.0, 1.0)]
TALL_DIAMOND = [(0.1, 0.3), (1.1, 10.3), (0.1, 20.3), (-0.9, 10.3)]    # the same for the weights (1, 0.1)


@pytest.mark.parametrize("V", [SQUARE, THIN, [(0.3, -1.0), (2.7, 0.2), (1.9, 2.4), (-0.8, 1.1)], THIN[::-1],
                               DIAMOND, TALL_DIAMOND])
@pytest.mark.parametrize("w", [(1.0, 1.0), (1.0, 0.1), (0.05, 1.0)])
def test_closest_point_along_a_walk_of_nearby_points_is_the_first_cheapest_candidate(V, w):
    """A convex polygon reuses its last answer's vertex or edge where it is provably optimal: along random
    walks of nearby points outside (as a cycle's targets are), one starting on each side, across the regions
    of every vertex and edge, along the lines through the vertices and facing edges of equal cost (ties),
    each answer is the array formulation's to the last bit."""
    rng = np.random.default_rng(9)
    A = np.asarray(V, float)
    size = A.max(axis=0) - A.min(axis=0)
    P = Polygon(V)
    assert P.convex and not Polygon(L_SHAPE).convex and not Polygon(STAR).convex
    Y = []
    for start in ([0.0, 1.5], [1.5, 0.0], [0.0, -1.5], [-1.5, 0.0]):   # a walk on each side
        Y.append(A.mean(axis=0) + size * start)
        for step in rng.normal(0.0, 0.02, (750, 2)) * size:
            y = Y[-1] + step
            far = (np.abs(y - A.mean(axis=0)) > 2.0 * size).any()
            Y.append(A.mean(axis=0) + size * rng.uniform(-2.0, 2.0, 2) if far else y)
    Y = np.vstack([Y, np.c_[np.repeat(A[:, 0], 20), rng.uniform(-3, 3, 20 * len(A)) * size[1]],
                   np.c_[rng.uniform(-3, 3, 20 * len(A)) * size[0], np.repeat(A[:, 1], 20)]])
    Y = Y[[not Polygon(V).contains(y) for y in Y]]
    got = np.array([P.closest_point(float(a), float(b), *w) for a, b in Y])
    np.testing.assert_array_equal(got, candidate_projection(V, Y, w))
