"""Geometry kernels against shapely and plain loops (maple.geometry)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from shapely import affinity
from shapely.geometry import LineString, Point, Polygon, box

from maple import geometry as g

F64 = torch.float64
AREA_EPS = 1e-12  # shapely reference: overlap means intersection area above this (m^2)
HYP = settings(max_examples=120, deadline=None)


# ------------------------------------------------------------------------------------------
# Shapely references


def shapely_box(cx: float, cy: float, yaw: float, length: float, width: float) -> Polygon:
    """An oriented box built by shapely itself (independent of box_corners)."""
    b = box(cx - length / 2, cy - width / 2, cx + length / 2, cy + width / 2)
    return affinity.rotate(b, yaw, origin=(cx, cy), use_radians=True)


def shapely_overlap(a: tuple, b: tuple) -> bool:
    return shapely_box(*a).intersection(shapely_box(*b)).area > AREA_EPS


def overlap_t(a: tuple, b: tuple, **kw) -> bool:
    """boxes_overlap on two (cx, cy, yaw, length, width) tuples, float64."""
    ta, tb = torch.tensor(a, dtype=F64), torch.tensor(b, dtype=F64)
    return bool(g.boxes_overlap(ta[:2], ta[2], ta[3], ta[4], tb[:2], tb[2], tb[3], tb[4], **kw))


def separation_t(a: tuple, b: tuple) -> float:
    ta, tb = torch.tensor(a, dtype=F64), torch.tensor(b, dtype=F64)
    return float(g.box_separation(ta[:2], ta[2], ta[3], ta[4], tb[:2], tb[2], tb[3], tb[4]))


def random_boxes(rng: np.random.Generator, n: int, spread: float = 8.0) -> np.ndarray:
    """(n, 5) boxes [cx, cy, yaw, length, width]: cars, trucks, pedestrians, thin slivers."""
    kind = rng.integers(0, 4, n)
    length = np.choose(kind, [rng.uniform(4, 5, n), rng.uniform(8, 12, n),
                              rng.uniform(0.4, 0.8, n), rng.uniform(0.5, 6, n)])
    width = np.choose(kind, [rng.uniform(1.8, 2.1, n), rng.uniform(2.4, 2.6, n),
                             rng.uniform(0.4, 0.8, n), np.full(n, 1e-3)])
    yaw = rng.uniform(-math.pi, math.pi, n)
    snap = rng.random(n) < 0.3  # axis-aligned or nearly so (tiny rotations)
    yaw[snap] = rng.choice([0.0, math.pi / 2, 1e-7, -1e-7], snap.sum())
    xy = rng.uniform(-spread, spread, (n, 2))
    return np.column_stack([xy, yaw, length, width])


def reference_ttc(a: tuple, b: tuple, horizon: float = 3.0, dt: float = 0.1) -> float:
    """Plain loop over projected steps, shapely per step; boxes (cx, cy, yaw, speed, l, w)."""
    for k in range(int(round(horizon / dt)) + 1):
        t = k * dt
        pa = (a[0] + a[3] * t * math.cos(a[2]), a[1] + a[3] * t * math.sin(a[2]), a[2], a[4], a[5])
        pb = (b[0] + b[3] * t * math.cos(b[2]), b[1] + b[3] * t * math.sin(b[2]), b[2], b[4], b[5])
        if shapely_overlap(pa, pb):
            return t
    return math.inf


# ------------------------------------------------------------------------------------------
# Box corners


def test_box_corners_ccw_and_match_shapely():
    corners = g.box_corners(torch.tensor([3.0, -1.0], dtype=F64), torch.tensor(0.7, dtype=F64),
                            torch.tensor(4.5, dtype=F64), torch.tensor(2.0, dtype=F64))
    assert corners.shape == (4, 2)
    poly = Polygon(corners.numpy())
    assert poly.exterior.is_ccw
    assert poly.area == pytest.approx(9.0)
    assert poly.symmetric_difference(shapely_box(3.0, -1.0, 0.7, 4.5, 2.0)).area < 1e-12
    # First corner is rear-right: behind and to the right of the centre.
    local = g.to_frame(corners, torch.tensor([3.0, -1.0], dtype=F64), torch.tensor(0.7, dtype=F64))
    np.testing.assert_allclose(local.numpy(), [[-2.25, -1], [2.25, -1], [2.25, 1], [-2.25, 1]],
                               atol=1e-12)


def test_box_corners_broadcast_and_grad():
    center = torch.zeros(3, 5, 2, dtype=F64, requires_grad=True)
    yaw = torch.rand(5, dtype=F64, requires_grad=True)
    corners = g.box_corners(center, yaw, 4.0, torch.tensor(2.0, dtype=F64))
    assert corners.shape == (3, 5, 4, 2)
    assert torch.autograd.gradcheck(
        lambda c, y: g.box_corners(c, y, 4.0, 2.0), (center[0, :2].detach().requires_grad_(),
                                                     yaw[:2].detach().requires_grad_()))


# ------------------------------------------------------------------------------------------
# Overlap


def test_overlap_random_matches_shapely():
    rng = np.random.default_rng(0)
    a, b = random_boxes(rng, 1500), random_boxes(rng, 1500)
    for offset in (0.0, 1e4):
        ta = torch.tensor(a, dtype=F64)
        tb = torch.tensor(b, dtype=F64)
        ta[:, :2] += offset
        tb[:, :2] += offset
        ours = g.boxes_overlap(ta[:, :2], ta[:, 2], ta[:, 3], ta[:, 4],
                               tb[:, :2], tb[:, 2], tb[:, 3], tb[:, 4]).numpy()
        ref = np.array([shapely_overlap(tuple(x), tuple(y)) for x, y in zip(a, b, strict=True)])
        assert ref.sum() > 100  # the sample has plenty of overlaps
        np.testing.assert_array_equal(ours, ref)


box_strategy = st.tuples(
    st.floats(-6, 6), st.floats(-6, 6), st.floats(-math.pi, math.pi),
    st.floats(1e-3, 10), st.floats(1e-3, 4),
)


@HYP
@given(box_strategy, box_strategy, st.sampled_from([0.0, 1e4]))
def test_overlap_property_matches_shapely(a, b, offset):
    sep = separation_t(a, b)
    assume(abs(sep) > 1e-7)  # exact touching is tested below against the convention
    ref = shapely_overlap(a, b)
    shifted = lambda x: (x[0] + offset, x[1] - offset, *x[2:])  # noqa: E731
    assert overlap_t(shifted(a), shifted(b)) == ref
    assert overlap_t(b, a) == ref  # symmetric
    assert (sep < 0) == ref


ADVERSARIAL = {
    # name: (box a, box b, expected overlap); boxes are (cx, cy, yaw, length, width)
    "identical": ((1.0, 2.0, 0.3, 4.5, 2.0), (1.0, 2.0, 0.3, 4.5, 2.0), True),
    "contained": ((0.0, 0.0, 0.4, 10.0, 3.0), (0.5, 0.2, -1.0, 1.0, 0.5), True),
    "contained_thin": ((0.0, 0.0, 0.0, 4.0, 2.0), (0.0, 0.0, 0.2, 3.0, 1e-3), True),
    "thin_crossing": ((0.0, 0.0, 0.0, 4.0, 1e-3), (0.0, 0.0, math.pi / 2, 4.0, 1e-3), True),
    "thin_parallel_apart": ((0.0, 0.0, 0.0, 4.0, 1e-3), (0.0, 2e-3, 0.0, 4.0, 1e-3), False),
    "thin_parallel_overlap": ((0.0, 0.0, 0.0, 4.0, 1e-3), (0.0, 5e-4, 0.0, 4.0, 1e-3), True),
    "tiny_rotation_protrudes": ((0.0, 0.0, 0.0, 4.0, 2.0), (4.0, 0.0, 1e-7, 4.0, 2.0), True),
    "tiny_rotation_apart": ((0.0, 0.0, 0.0, 4.0, 2.0), (4.0 + 1e-6, 0.0, 1e-7, 4.0, 2.0), False),
    "far_apart": ((0.0, 0.0, 0.0, 4.5, 2.0), (1e3, -1e3, 1.0, 4.5, 2.0), False),
    "large_coords_overlap": ((1e4, 1e4, 0.5, 4.5, 2.0), (1e4 + 4.0, 1e4 + 2.0, 0.5, 4.5, 2.0),
                             True),
    "large_coords_apart": ((1e4, -1e4, 0.0, 4.5, 2.0), (1e4 + 4.6, -1e4, 0.0, 4.5, 2.0), False),
    "cross_shape": ((0.0, 0.0, 0.0, 10.0, 1.0), (0.0, 0.0, math.pi / 2, 10.0, 1.0), True),
    "corner_cut": ((0.0, 0.0, 0.0, 2.0, 2.0), (2.0, 0.0, math.pi / 4, 1.5, 1.5), True),
    "diamond_near_corner": ((0.0, 0.0, 0.0, 2.0, 2.0), (2.5, 2.5, math.pi / 4, 2.0, 2.0), False),
}


@pytest.mark.parametrize("name", sorted(ADVERSARIAL))
def test_overlap_adversarial_matches_shapely(name):
    a, b, expected = ADVERSARIAL[name]
    assert shapely_overlap(a, b) == expected
    assert overlap_t(a, b) == expected
    assert overlap_t(b, a) == expected


TOUCHING = {
    "edge_to_edge": ((0.0, 0.0, 0.0, 4.0, 2.0), (4.0, 0.0, 0.0, 4.0, 2.0)),
    "side_by_side": ((0.0, 0.0, 0.0, 4.5, 2.0), (1.0, 2.0, 0.0, 4.5, 2.0)),
    "corner_to_corner": ((0.0, 0.0, 0.0, 2.0, 2.0), (2.0, 2.0, 0.0, 2.0, 2.0)),
    "rotated_bumper_to_bumper": ((0.0, 0.0, 0.6, 4.5, 2.0),
                                 (4.5 * math.cos(0.6), 4.5 * math.sin(0.6), 0.6, 4.5, 2.0)),
    "diamond_tip_on_edge": ((0.0, 0.0, 0.0, 2.0, 2.0), (1.0 + math.sqrt(2), 0.3, math.pi / 4,
                                                        2.0, 2.0)),
    "large_coords": ((1e4, 1e4, 0.0, 4.0, 2.0), (1e4 + 4.0, 1e4, 0.0, 4.0, 2.0)),
    "thin_touching": ((0.0, 0.0, 0.0, 4.0, 1e-3), (0.0, 1e-3, 0.0, 4.0, 1e-3)),
}


@pytest.mark.parametrize("name", sorted(TOUCHING))
def test_touching_boxes_do_not_overlap(name):
    """Convention: touching is not overlap (shapely intersects, but with zero area)."""
    a, b = TOUCHING[name]
    pa, pb = shapely_box(*a), shapely_box(*b)
    assert pa.intersection(pb).area < 1e-9
    assert pa.distance(pb) < 1e-9
    assert not overlap_t(a, b)
    assert not overlap_t(b, a)
    assert abs(separation_t(a, b)) < 1e-9
    # A negative tolerance makes contact count.
    assert overlap_t(a, b, tol=-1e-6)


def test_separation_is_penetration_depth_and_gap():
    a = (0.0, 0.0, 0.0, 4.0, 2.0)
    assert separation_t(a, (3.5, 0.0, 0.0, 4.0, 2.0)) == pytest.approx(-0.5)
    assert separation_t(a, (5.0, 0.0, 0.0, 4.0, 2.0)) == pytest.approx(1.0)
    assert separation_t(a, (0.0, 0.0, 0.0, 4.0, 2.0)) == pytest.approx(-2.0)


def test_pairwise_overlap_matches_loop_and_masks():
    rng = np.random.default_rng(1)
    boxes = torch.tensor(random_boxes(rng, 2 * 3 * 9, spread=6.0), dtype=F64).reshape(2, 3, 9, 5)
    valid = torch.tensor(rng.random((2, 3, 9)) > 0.2)
    out = g.pairwise_overlap(boxes[..., :2], boxes[..., 2], boxes[..., 3], boxes[..., 4], valid)
    assert out.shape == (2, 3, 9, 9) and out.dtype == torch.bool
    assert torch.equal(out, out.transpose(-1, -2))
    assert not out.diagonal(dim1=-2, dim2=-1).any()
    assert out.any()
    for s in range(2):
        for t in range(3):
            one = g.pairwise_overlap(boxes[s, t, :, :2], boxes[s, t, :, 2], boxes[s, t, :, 3],
                                     boxes[s, t, :, 4], valid[s, t])
            assert torch.equal(one, out[s, t])
            for i in range(9):
                for j in range(9):
                    ref = (i != j and bool(valid[s, t, i] and valid[s, t, j])
                           and shapely_overlap(tuple(boxes[s, t, i].tolist()),
                                               tuple(boxes[s, t, j].tolist())))
                    assert bool(out[s, t, i, j]) == ref


def test_float32_matches_float64():
    rng = np.random.default_rng(2)
    a, b = random_boxes(rng, 3000, spread=30.0), random_boxes(rng, 3000, spread=30.0)
    a[:, :2] += 40.0
    b[:, :2] += 40.0
    args64 = [torch.tensor(x) for x in (a[:, :2], a[:, 2], a[:, 3], a[:, 4],
                                        b[:, :2], b[:, 2], b[:, 3], b[:, 4])]
    args32 = [x.float() for x in args64]
    out32 = g.boxes_overlap(*args32)
    assert out32.dtype == torch.bool
    sep = g.box_separation(*args64)
    clear = sep.abs() > 1e-3
    assert clear.float().mean() > 0.95
    assert torch.equal(out32[clear], g.boxes_overlap(*args64)[clear])
    assert g.box_separation(*args32).dtype == torch.float32


# ------------------------------------------------------------------------------------------
# Time to collision

CAR = (4.5, 2.0)


def ttc_of(boxes: list[tuple], **kw) -> torch.Tensor:
    """time_to_collision for boxes (cx, cy, yaw, speed, length, width), float64."""
    x = torch.tensor(boxes, dtype=F64)
    return g.time_to_collision(x[:, :2], x[:, 2], x[:, 3], x[:, 4], x[:, 5], **kw)


@pytest.mark.parametrize("method", ["intervals", "steps"])
def test_ttc_hand_built(method):
    head_on = [(0.0, 0.0, 0.0, 10.0, *CAR), (24.0, 0.0, math.pi, 10.0, *CAR)]
    # bumper gap 19.5 m closing at 20 m/s: contact at 0.975 s, first overlapping step 1.0 s
    assert ttc_of(head_on, method=method)[0, 1] == pytest.approx(1.0)
    parallel = [(0.0, 0.0, 0.0, 10.0, *CAR), (3.0, 3.5, 0.0, 10.0, *CAR)]
    assert math.isinf(ttc_of(parallel, method=method)[0, 1])
    now = [(0.0, 0.0, 0.0, 10.0, *CAR), (3.0, 0.5, 0.3, 0.0, *CAR)]
    assert ttc_of(now, method=method)[0, 1] == 0.0
    # rear-end: 12.5 m bumper gap, closing at 10 m/s -> contact 1.25 s -> step 1.3 s
    rear_end = [(0.0, 0.0, 0.0, 15.0, *CAR), (17.0, 0.0, 0.0, 5.0, *CAR)]
    assert ttc_of(rear_end, method=method)[0, 1] == pytest.approx(1.3)
    # beyond the horizon: contact at 3.25 s
    late = [(0.0, 0.0, 0.0, 15.0, *CAR), (37.0, 0.0, 0.0, 5.0, *CAR)]
    assert math.isinf(ttc_of(late, method=method)[0, 1])
    # reversing (negative speed) into a parked car behind: gap 3.55 m at 5 m/s -> 0.71 -> 0.8
    reverse = [(0.0, 0.0, 0.0, -5.0, *CAR), (-8.05, 0.0, 0.0, 0.0, *CAR)]
    assert ttc_of(reverse, method=method)[0, 1] == pytest.approx(0.8)
    # crossing paths at a junction: b passes in front of a before a arrives -> no collision
    passes = [(0.0, -20.0, math.pi / 2, 10.0, *CAR), (-20.0, 0.0, 0.0, 20.0, *CAR)]
    assert math.isinf(ttc_of(passes, method=method)[0, 1])


def test_ttc_matches_shapely_loop():
    rng = np.random.default_rng(3)
    n = 7
    for _ in range(4):
        boxes = random_boxes(rng, n, spread=20.0)
        speed = rng.uniform(-2.0, 15.0, n)
        agents = [(b[0], b[1], b[2], s, b[3], b[4]) for b, s in zip(boxes, speed, strict=True)]
        ours = ttc_of(agents)
        for i in range(n):
            for j in range(n):
                ref = math.inf if i == j else reference_ttc(agents[i], agents[j])
                assert float(ours[i, j]) == pytest.approx(ref), (i, j)


def random_traffic(rng: np.random.Generator, shape: tuple, spread: float = 25.0):
    boxes = torch.tensor(random_boxes(rng, int(np.prod(shape)), spread), dtype=F64)
    boxes = boxes.reshape(*shape, 5)
    speed = torch.tensor(rng.uniform(0.0, 20.0, shape), dtype=F64)
    return boxes[..., :2], boxes[..., 2], speed, boxes[..., 3], boxes[..., 4]


def test_ttc_methods_agree_and_batch():
    rng = np.random.default_rng(4)
    center, yaw, speed, length, width = random_traffic(rng, (3, 4, 12))
    valid = torch.tensor(rng.random((3, 4, 12)) > 0.15)
    fast = g.time_to_collision(center, yaw, speed, length, width, valid)
    steps = g.time_to_collision(center, yaw, speed, length, width, valid, method="steps")
    assert fast.shape == (3, 4, 12, 12)
    assert torch.equal(fast, steps)
    assert torch.isfinite(fast).sum() > 20 and (fast == 0).sum() > 0
    assert torch.equal(fast, fast.transpose(-1, -2))
    assert torch.isinf(fast.diagonal(dim1=-2, dim2=-1)).all()
    bad = ~(valid[..., :, None] & valid[..., None, :])
    assert torch.isinf(fast[bad]).all()
    one = g.time_to_collision(center[1, 2], yaw[1, 2], speed[1, 2], length[1, 2], width[1, 2],
                              valid[1, 2])
    assert torch.equal(one, fast[1, 2])
    m = g.min_ttc(center, yaw, speed, length, width, valid)
    assert torch.equal(m, fast.amin(-1))
    # (K, N, N) at once
    times = torch.arange(31, dtype=F64) * 0.1
    proj = g.projected_overlap(center, yaw, speed, length, width, valid, times=times)
    assert proj.shape == (3, 4, 31, 12, 12)
    assert torch.equal(proj[..., 0, :, :], g.pairwise_overlap(center, yaw, length, width, valid))


def test_ttc_continuous_brackets_discrete():
    rng = np.random.default_rng(5)
    center, yaw, speed, length, width = random_traffic(rng, (2, 15))
    disc = g.time_to_collision(center, yaw, speed, length, width)
    cont = g.time_to_collision(center, yaw, speed, length, width, dt=None)
    fin = torch.isfinite(disc)
    assert fin.sum() > 10
    assert (cont[fin] <= disc[fin]).all()
    assert (cont[fin] > disc[fin] - 0.1 - 1e-12).all()
    # every discrete hit is a continuous one (not conversely: a brief overlap between steps)
    assert torch.isfinite(cont[fin]).all()


def test_ttc_continuous_gradient():
    x = torch.tensor([24.0, 0.0], dtype=F64, requires_grad=True)
    ttc = g.boxes_ttc(torch.zeros(2, dtype=F64), 0.0, 10.0, 4.5, 2.0,
                      x, math.pi, 10.0, 4.5, 2.0, dt=None)
    assert float(ttc.detach()) == pytest.approx(0.975)
    ttc.backward()
    assert x.grad[0] == pytest.approx(1 / 20)  # dTTC/dgap = 1 / closing speed


def test_ttc_float32():
    rng = np.random.default_rng(6)
    args = random_traffic(rng, (4, 10))
    ttc64 = g.time_to_collision(*args)
    ttc32 = g.time_to_collision(*[a.float() for a in args])
    assert ttc32.dtype == torch.float32
    # equal except where a pair is within rounding of touching at a step: allow a few flips
    same = (ttc64.float() == ttc32) | ((ttc64.float() - ttc32).abs() < 0.1 + 1e-6)
    assert same.all()
    assert (ttc64.float() == ttc32).float().mean() > 0.98


# ------------------------------------------------------------------------------------------
# Polylines


def random_polyline(rng: np.random.Generator, p: int) -> np.ndarray:
    steps = rng.normal(0, 3.0, (p - 1, 2)) + [2.0, 0.0]
    pts = np.concatenate([[[0.0, 0.0]], np.cumsum(steps, axis=0)])
    if p > 4:  # degenerate zero-length segments
        pts[2] = pts[1]
        pts[-1] = pts[-2]
    return pts


def test_projection_matches_shapely():
    rng = np.random.default_rng(7)
    for _ in range(5):
        line = random_polyline(rng, 12)
        pts = rng.uniform(line.min(0) - 5, line.max(0) + 5, (300, 2))
        proj = g.project_to_polyline(torch.tensor(pts), torch.tensor(line))
        ls = LineString(line)
        arc = np.array([ls.project(Point(p)) for p in pts])
        dist = np.array([ls.distance(Point(p)) for p in pts])
        np.testing.assert_allclose(proj.distance.numpy(), dist, atol=1e-9)
        np.testing.assert_allclose(proj.arc_length.numpy(), arc, atol=1e-9)
        np.testing.assert_allclose(proj.lateral.abs().numpy(), dist, atol=1e-9)
        seg = proj.segment.numpy()
        d = line[seg + 1] - line[seg]
        assert (np.linalg.norm(d, axis=1) > 0).all()  # degenerate segments never chosen
        np.testing.assert_allclose(proj.heading.numpy(), np.arctan2(d[:, 1], d[:, 0]))


def test_projection_sign_heading_and_ends():
    line = torch.tensor([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]], dtype=F64)
    pts = torch.tensor([[5.0, 1.0], [5.0, -2.0], [12.0, 5.0], [8.0, 5.0], [-3.0, 4.0],
                        [10.0, 13.0], [11.0, -1.0]], dtype=F64)
    p = g.project_to_polyline(pts, line)
    np.testing.assert_allclose(p.lateral.numpy(), [1, -2, -2, 2, 5, 3, -math.sqrt(2)])
    np.testing.assert_allclose(p.arc_length.numpy(), [5, 5, 15, 15, 0, 20, 10])
    np.testing.assert_allclose(p.heading.numpy(), [0, 0, math.pi / 2, math.pi / 2, 0,
                                                   math.pi / 2, 0])
    assert p.segment.tolist() == [0, 0, 1, 1, 0, 1, 0]


def test_projection_masks_broadcast_and_degenerate():
    rng = np.random.default_rng(8)
    lines = torch.tensor(np.stack([random_polyline(rng, 10) for _ in range(3)]))
    n_valid = [10, 6, 3]
    valid = torch.arange(10)[None, :] < torch.tensor(n_valid)[:, None]
    lines_padded = torch.where(valid[..., None], lines, torch.full_like(lines, 1e3))
    pts = torch.tensor(rng.normal(5, 5, (3, 20, 2)))
    batched = g.project_to_polyline(pts, lines_padded[:, None], valid[:, None])
    assert batched.arc_length.shape == (3, 20)
    for i, n in enumerate(n_valid):
        one = g.project_to_polyline(pts[i], lines[i, :n])
        for field in g.PolylineProjection._fields:
            torch.testing.assert_close(getattr(batched, field)[i], getattr(one, field))
    # all points equal, a single point, and fewer than two valid points
    same = torch.tensor([[1.0, 1.0]] * 4, dtype=F64)
    p = g.project_to_polyline(torch.tensor([4.0, 5.0], dtype=F64), same)
    assert float(p.distance) == pytest.approx(5.0) and float(p.arc_length) == 0.0
    p = g.project_to_polyline(torch.tensor([4.0, 5.0], dtype=F64), same[:1])
    assert float(p.distance) == pytest.approx(5.0)
    p = g.project_to_polyline(torch.tensor([4.0, 5.0], dtype=F64), lines[0],
                              torch.arange(10) < 1)
    assert int(p.segment) == -1 and math.isinf(float(p.distance))


def test_projection_gradient_finite_on_the_line():
    line = torch.tensor([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]], dtype=F64, requires_grad=True)
    pts = torch.tensor([[5.0, 0.0], [10.0, 0.0], [3.0, 1.0]], dtype=F64, requires_grad=True)
    p = g.project_to_polyline(pts, line)
    (p.arc_length.sum() + p.lateral.sum() + p.distance.sum()).backward()
    assert torch.isfinite(pts.grad).all() and torch.isfinite(line.grad).all()
    assert pts.grad[2].tolist() == pytest.approx([1.0, 2.0])  # d(arc)/dx + d(lat, dist)/dy


def test_route_progress_and_increments():
    route = torch.tensor([[0.0, 0.0], [50.0, 0.0], [50.0, 50.0]], dtype=F64)
    t = torch.arange(8, dtype=F64)
    pos = torch.stack([torch.stack([10 * t, 0.5 * torch.ones_like(t)], -1),
                       torch.stack([t * 0 + 49.0, 5 * t], -1)])  # (2, 8, 2)
    prog = g.route_progress(pos, route)
    assert prog.shape == (2, 8)
    # past the corner the nearest point is on the second segment, 0.5 m up it
    np.testing.assert_allclose(prog[0].numpy(), [0, 10, 20, 30, 40, 50.5, 50.5, 50.5])
    np.testing.assert_allclose(prog[1, 1:].numpy(), 50 + 5 * t[1:].numpy())
    inc = g.progress_increments(prog)
    assert inc.shape == (2, 7)
    np.testing.assert_allclose(inc[0, :4].numpy(), 10.0)
    valid = torch.ones(2, 8, dtype=torch.bool)
    valid[0, 3] = False
    inc_m = g.progress_increments(prog, valid)
    assert inc_m[0, 2] == 0 and inc_m[0, 3] == 0 and inc_m[0, 4] == inc[0, 4]
    lengths = g.polyline_lengths(route)
    assert lengths.tolist() == [0.0, 50.0, 100.0]


# ------------------------------------------------------------------------------------------
# Polygons


def star_polygon(rng: np.random.Generator, p: int, center=(0.0, 0.0)) -> np.ndarray:
    """A random concave (star-shaped) polygon, (p, 2), counter-clockwise."""
    ang = np.sort(rng.uniform(0, 2 * math.pi, p))
    rad = rng.uniform(2.0, 10.0, p)
    return np.column_stack([center[0] + rad * np.cos(ang), center[1] + rad * np.sin(ang)])


def shapely_inside(points: np.ndarray, poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference containment and whether each point is clear of the boundary."""
    pg = Polygon(poly)
    pts = shapely.points(points)
    return shapely.contains(pg, pts), shapely.distance(pg.exterior, pts) > 1e-9


def test_point_in_polygon_matches_shapely():
    rng = np.random.default_rng(9)
    for _ in range(6):
        poly = star_polygon(rng, int(rng.integers(3, 15)))
        pts = rng.uniform(-11, 11, (500, 2))
        pts[:20] = poly[rng.integers(0, len(poly), 20)] * 0.999  # just inside near vertices
        ref, clear = shapely_inside(pts, poly)
        ours = g.point_in_polygon(torch.tensor(pts), torch.tensor(poly)).numpy()
        assert ref.any() and (~ref).any()
        np.testing.assert_array_equal(ours[clear], ref[clear])
    # large coordinates and float32
    poly = star_polygon(rng, 9, center=(1e4, -1e4))
    pts = rng.uniform(-11, 11, (300, 2)) + [1e4, -1e4]
    ref, clear = shapely_inside(pts, poly)
    ours = g.point_in_polygon(torch.tensor(pts), torch.tensor(poly)).numpy()
    np.testing.assert_array_equal(ours[clear], ref[clear])


def test_point_in_polygon_batched_with_mask():
    rng = np.random.default_rng(10)
    polys = [star_polygon(rng, n) for n in (5, 9, 12)]
    verts, mask = g.pad_polygons(polys, dtype=F64)
    assert verts.shape == (3, 12, 2) and mask.sum().item() == 26
    pts = torch.tensor(rng.uniform(-11, 11, (3, 200, 2)))
    batched = g.point_in_polygon(pts, verts[:, None], mask[:, None])
    assert batched.shape == (3, 200)
    for i, poly in enumerate(polys):
        assert torch.equal(batched[i], g.point_in_polygon(pts[i], torch.tensor(poly)))
    # a masked-out vertex in the middle is skipped
    holey = torch.tensor(np.insert(polys[0], 2, [[100.0, 100.0]], axis=0))
    hmask = torch.ones(6, dtype=torch.bool)
    hmask[2] = False
    assert torch.equal(g.point_in_polygon(pts[0], holey, hmask),
                       g.point_in_polygon(pts[0], torch.tensor(polys[0])))
    # float32 and concave example with a known answer
    u = torch.tensor([[0, 0], [3, 0], [3, 3], [2, 3], [2, 1], [1, 1], [1, 3], [0, 3]],
                     dtype=torch.float32)
    q = torch.tensor([[0.5, 2.0], [1.5, 2.0], [2.5, 2.0], [1.5, 0.5], [-1.0, 0.5]])
    assert g.point_in_polygon(q, u).tolist() == [True, False, True, True, False]


def test_points_in_any_polygon():
    rng = np.random.default_rng(11)
    polys = [star_polygon(rng, 8, (0, 0)), star_polygon(rng, 6, (8, 3)), star_polygon(rng, 4)]
    pts = rng.uniform(-12, 20, (40, 25, 2))
    flat = pts.reshape(-1, 2)
    ref = np.zeros(len(flat), bool)
    clear = np.ones(len(flat), bool)
    for poly in polys:
        r, c = shapely_inside(flat, poly)
        ref |= r
        clear &= c
    ours = g.points_in_any_polygon(torch.tensor(pts), polys)
    assert ours.shape == (40, 25)
    np.testing.assert_array_equal(ours.numpy().reshape(-1)[clear], ref[clear])
    padded = g.pad_polygons(polys, dtype=F64)
    assert torch.equal(g.points_in_any_polygon(torch.tensor(pts), padded), ours)
    assert not g.points_in_any_polygon(torch.tensor(pts), []).any()


# ------------------------------------------------------------------------------------------
# Angles and frames


@HYP
@given(st.floats(-1e3, 1e3))
def test_wrap_angle_range_and_identity(a):
    w = float(g.wrap_angle(torch.tensor(a, dtype=F64)))
    assert -math.pi < w <= math.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


def test_wrap_angle_boundaries_and_heading_error():
    w = g.wrap_angle(torch.tensor([math.pi, -math.pi, 3 * math.pi, -1e-20, 0.0], dtype=F64))
    assert w.tolist() == pytest.approx([math.pi, math.pi, math.pi, -1e-20, 0.0])
    assert g.wrap_angle(torch.tensor([-math.pi], dtype=torch.float32)).item() > 0
    e = g.heading_error(torch.tensor([3.0, -3.0]), torch.tensor([-3.0, 3.0]))
    np.testing.assert_allclose(e.numpy(), [6 - 2 * math.pi, 2 * math.pi - 6], rtol=1e-6)


def test_frames_round_trip_and_orientation():
    rng = np.random.default_rng(12)
    pts = torch.tensor(rng.normal(0, 20, (4, 6, 2)))
    origin = torch.tensor(rng.normal(0, 20, (4, 2)))
    yaw = torch.tensor(rng.uniform(-3, 3, 4))
    local = g.to_frame(pts, origin[:, None], yaw[:, None])
    torch.testing.assert_close(g.from_frame(local, origin[:, None], yaw[:, None]), pts)
    torch.testing.assert_close(local.norm(dim=-1), (pts - origin[:, None]).norm(dim=-1))
    # a point ahead-left of an agent heading north is at +x, +y in its frame
    q = g.to_frame(torch.tensor([-1.0, 12.0]), torch.tensor([0.0, 2.0]), math.pi / 2)
    np.testing.assert_allclose(q.numpy(), [10.0, 1.0], atol=1e-6)
    r = g.rotate(torch.tensor([1.0, 0.0], dtype=F64), torch.tensor(math.pi / 2, dtype=F64))
    np.testing.assert_allclose(r.numpy(), [0.0, 1.0], atol=1e-12)


def test_numpy_inputs_accepted():
    c = np.array([[0.0, 0.0], [3.0, 0.0]])
    out = g.pairwise_overlap(c, np.zeros(2), np.full(2, 4.5), np.full(2, 2.0))
    assert out.tolist() == [[False, True], [True, False]]
    assert g.box_corners(c, np.zeros(2), 4.5, 2.0).dtype == F64


def test_numpy_wrap_angle_is_the_torch_one_bit_for_bit():
    """maple.geometry.planar.wrap_angle (numpy) and the torch kernel agree."""
    import math

    import numpy as np
    import torch

    from maple.geometry import wrap_angle as wrap_t
    from maple.geometry.planar import wrap_angle as wrap_np

    a = np.concatenate([np.random.default_rng(0).uniform(-50, 50, 2000),
                        [math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, -1e-17, 1e-17]])
    w = wrap_np(a)
    assert np.array_equal(w, wrap_t(torch.from_numpy(a)).numpy())
    assert (w > -math.pi).all() and (w <= math.pi).all()
    assert w[-7] == math.pi and w[-6] == math.pi  # (-pi, pi]: -pi maps to pi
