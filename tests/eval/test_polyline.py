"""The closed-loop simulator's polyline helpers: batched interpolation and segment distances."""

from __future__ import annotations

import numpy as np
import pytest

from maple.eval.polyline import Segments, interp_rows, points_dist


def padded_rows(rng: np.random.Generator, n: int, p: int):
    """Rows of non-decreasing knots with repeated knots (zero-length pieces), padded by
    repeating their last knot and value, and their unpadded lengths."""
    steps = rng.exponential(1.0, (n, p)) * (rng.random((n, p)) > 0.3)
    xp = np.cumsum(steps, 1) - rng.random((n, 1)) * 3
    fp = rng.normal(0, 10, (n, p))
    lens = rng.integers(1, p + 1, n)
    for i in range(n):
        xp[i, lens[i]:], fp[i, lens[i]:] = xp[i, lens[i] - 1], fp[i, lens[i] - 1]
    return xp, fp, lens


@pytest.mark.parametrize("where", ["anywhere", "knots", "last", "inside"])
def test_interp_rows_is_np_interp_value_for_value(where):
    rng = np.random.default_rng(["anywhere", "knots", "last", "inside"].index(where))
    for _ in range(200):
        n, p = int(rng.integers(1, 20)), int(rng.integers(1, 40))
        xp, fp, lens = padded_rows(rng, n, p)
        if where == "anywhere":
            x = rng.uniform(xp.min() - 1, xp.max() + 1, n)
        elif where == "knots":
            x = xp[np.arange(n), rng.integers(0, p, n)]
        elif where == "last":
            x = xp[:, -1].copy()
        else:
            x = xp[:, 0] + rng.random(n) * (xp[:, -1] - xp[:, 0])
        got = interp_rows(x, xp, fp)
        ref = [np.interp(x[i], xp[i, :lens[i]], fp[i, :lens[i]]) for i in range(n)]
        np.testing.assert_array_equal(got, ref)
        # several values per knot: each column as on its own
        both = interp_rows(x, xp, np.stack([fp, -2 * fp], -1))
        np.testing.assert_array_equal(both, np.stack([ref, interp_rows(x, xp, -2 * fp)], -1))


def test_interp_rows_ends_and_a_single_knot():
    xp = np.array([[0.0, 1.0, 1.0, 3.0], [2.0, 2.0, 2.0, 2.0]])
    fp = np.array([[5.0, 7.0, 9.0, 1.0], [4.0, 4.0, 4.0, 4.0]])
    np.testing.assert_array_equal(interp_rows(np.array([-1.0, 1.0]), xp, fp), [5.0, 4.0])
    np.testing.assert_array_equal(interp_rows(np.array([1.0, 3.0]), xp, fp), [9.0, 4.0])
    np.testing.assert_array_equal(interp_rows(np.array([2.0, 2.0]), xp, fp), [5.0, 4.0])
    np.testing.assert_array_equal(interp_rows(np.array([9.0, 0.0]), xp, fp), [1.0, 4.0])


def test_segments_of_several_polylines_give_the_nearest_distance():
    rng = np.random.default_rng(3)
    lines = [np.cumsum(rng.normal(0, 3, (int(rng.integers(2, 12)), 2)), 0) for _ in range(5)]
    pts = rng.normal(0, 10, (40, 2))
    segs = Segments.of(lines)
    want = np.min([points_dist(pts, line) for line in lines], axis=0)
    np.testing.assert_array_equal(segs.dist(pts), want)
    # one query point at a time, as the simulator asks, equals the batched answer
    np.testing.assert_array_equal([segs.dist(p[None])[0] for p in pts], want)
    assert np.isinf(Segments.of([]).dist(pts[:2])).all()
    # a point on a segment is at distance 0, one 2 m beside a straight line at 2
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    np.testing.assert_allclose(points_dist(np.array([[3.0, 0.0], [4.0, 2.0]]), line), [0, 2])
