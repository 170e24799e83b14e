"""Planar patterns and their discretisation: exact geometry (mm, radians)."""

import math

import numpy as np
import pytest

from jaxplan.errors import JaxplanError
from jaxplan.patterns import (
    centered,
    knot,
    load_polyline_csv,
    pass_runs,
    resample,
    square_spiral,
    turn_angles,
    zigzag,
)

HALF_PI = math.pi / 2


def _seg_lengths(uv):
    return np.linalg.norm(np.diff(uv, axis=0), axis=1)


def _proper_crossings(uv):
    """Count transverse crossings between non-adjacent segments (interiors only)."""
    segs = list(zip(uv[:-1], uv[1:]))
    n, count = len(segs), 0
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # adjacent through the closing vertex
            (p, p2), (q, q2) = segs[i], segs[j]
            r, s = p2 - p, q2 - q
            den = r[0] * s[1] - r[1] * s[0]
            if abs(den) < 1e-12:
                continue
            t = ((q - p)[0] * s[1] - (q - p)[1] * s[0]) / den
            u = ((q - p)[0] * r[1] - (q - p)[1] * r[0]) / den
            if 1e-9 < t < 1 - 1e-9 and 1e-9 < u < 1 - 1e-9:
                count += 1
    return count


# ------------------------------------------------------------------ zigzag
@pytest.mark.parametrize("angle", [0.0, 30.0, 90.0, -135.0])
def test_zigzag_passes_connectors_spacing_exact(angle):
    spacing, length, width = 0.7, 12.0, 4.2  # 4.2 / 0.7 = 6.000000000000001 -> 7 passes
    uv = zigzag(spacing, length, width, angle_deg=angle, center=(3.0, -2.0))
    assert uv.shape == (14, 2) and uv.dtype == np.float64
    seg = _seg_lengths(uv)
    np.testing.assert_allclose(seg[0::2], length, rtol=0, atol=1e-12)  # passes
    np.testing.assert_allclose(seg[1::2], spacing, rtol=0, atol=1e-12)  # connectors
    # passes are parallel to the pass direction, and adjacent ones are `spacing` apart
    d = np.array([math.cos(math.radians(angle)), math.sin(math.radians(angle))])
    normal = np.array([-d[1], d[0]])
    dirs = np.diff(uv, axis=0)[0::2] / length
    np.testing.assert_allclose(np.abs(dirs @ d), 1.0, atol=1e-12)
    offsets = uv[0::2] @ normal
    np.testing.assert_allclose(np.diff(offsets), spacing, atol=1e-12)  # stacked to the left
    # bounding box centred on `center`
    np.testing.assert_allclose(0.5 * (uv.min(0) + uv.max(0)), [3.0, -2.0], atol=1e-12)
    # right-angle corners: + + - - + + ...
    t = turn_angles(uv)
    assert t[0] == 0 and t[-1] == 0
    expected = np.array([1, 1, -1, -1] * 4)[: len(uv) - 2] * HALF_PI
    np.testing.assert_allclose(t[1:-1], expected, atol=1e-12)


def test_zigzag_pass_count_is_robust_to_float_division():
    # 0.3 / 0.1 = 2.9999999999999996 in floating point: still 4 passes
    assert len(zigzag(0.1, 1.0, 0.3)) == 8
    assert len(zigzag(1.0, 5.0, 2.5)) == 6  # floor(2.5) + 1 = 3 passes
    assert len(zigzag(1.0, 5.0, 0.0)) == 2  # a single pass
    np.testing.assert_array_equal(zigzag(1.0, 4.0, 0.0), [[-2.0, 0.0], [2.0, 0.0]])


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(spacing=0, length=1, width=1),
        dict(spacing=-1, length=1, width=1),
        dict(spacing=1, length=float("nan"), width=1),
        dict(spacing=1, length=1, width=-1),
        dict(spacing=1, length=1, width=float("inf")),
        dict(spacing=1, length=1, width=1, angle_deg=float("nan")),
        dict(spacing=1, length=1, width=1, center=(0, 1, 2)),
        dict(spacing=1e-9, length=1, width=100),
        dict(spacing="a", length=1, width=1),
    ],
)
def test_zigzag_bad_input(kwargs):
    with pytest.raises(JaxplanError):
        zigzag(**kwargs)


# ------------------------------------------------------------------ spiral
def test_square_spiral_arms_grow_by_pitch_with_left_right_angles():
    pitch, turns = 1.5, 3
    uv = square_spiral(pitch, turns, center=(1.0, 2.0))
    assert uv.shape == (4 * turns + 1, 2)
    np.testing.assert_array_equal(uv[0], [1.0, 2.0])
    seg = _seg_lengths(uv)
    np.testing.assert_allclose(seg, (np.arange(4 * turns) // 2 + 1) * pitch, atol=1e-12)
    t = turn_angles(uv)
    np.testing.assert_allclose(t[1:-1], HALF_PI, atol=1e-12)
    # each arm is `pitch` outside the parallel arm one full turn earlier
    d = np.diff(uv, axis=0)
    for k in range(4, 4 * turns):
        mid_k, mid_prev = uv[k] + d[k] / 2, uv[k - 4] + d[k - 4] / 2
        normal = np.array([d[k][1], -d[k][0]]) / np.linalg.norm(d[k])  # outward (right side)
        assert (mid_k - mid_prev) @ normal == pytest.approx(pitch, abs=1e-12)


@pytest.mark.parametrize("pitch,turns", [(0, 2), (1, 0), (1, 2.5), (1, "x"), (float("nan"), 1), (1, True)])
def test_square_spiral_bad_input(pitch, turns):
    with pytest.raises(JaxplanError):
        square_spiral(pitch, turns)


# ------------------------------------------------------------------ knot
def test_knot_closed_rectilinear_self_crossing_in_box():
    uv = knot(size=14.0, center=(5.0, -1.0))
    np.testing.assert_array_equal(uv[0], uv[-1])
    t = turn_angles(uv)
    assert t[0] == 0.0
    np.testing.assert_allclose(np.abs(t[1:]), HALF_PI, atol=1e-12)  # every turn incl. the closing one
    assert t[1:].sum() == pytest.approx(-2 * math.pi)  # a simple closed traversal's total turning
    d = np.diff(uv, axis=0)
    assert np.all((d[:, 0] == 0) ^ (d[:, 1] == 0))  # axis-aligned segments only
    np.testing.assert_allclose(uv.max(0) - uv.min(0), [14.0, 14.0], atol=1e-12)
    np.testing.assert_allclose(0.5 * (uv.max(0) + uv.min(0)), [5.0, -1.0], atol=1e-12)
    assert _proper_crossings(uv) == 16  # interlaced 4 x 4 weave
    # no two segments overlap along a line (no retracing)
    segs = list(zip(uv[:-1], uv[1:]))
    for i, (a, b) in enumerate(segs):
        for c, e in segs[i + 1:]:
            if a[0] == b[0] == c[0] == e[0]:
                lo1, hi1 = sorted([a[1], b[1]])
                lo2, hi2 = sorted([c[1], e[1]])
                assert min(hi1, hi2) - max(lo1, lo2) <= 0
            if a[1] == b[1] == c[1] == e[1]:
                lo1, hi1 = sorted([a[0], b[0]])
                lo2, hi2 = sorted([c[0], e[0]])
                assert min(hi1, hi2) - max(lo1, lo2) <= 0


def test_knot_bad_size():
    for size in (0, -1, float("inf")):
        with pytest.raises(JaxplanError):
            knot(size)


# ------------------------------------------------------------------ resample
@pytest.mark.parametrize("stp", [0.3, 0.25, 1.0, 0.07])
def test_resample_keeps_corners_and_bounds_steps(stp):
    uv = zigzag(1.0, 10.0, 3.0, angle_deg=17.0)
    pts, steps, turns = resample(uv, stp)
    assert pts.shape == (len(steps) + 1, 2) and turns.shape == (len(pts),)
    # every original corner appears bit-exactly, in order
    idx = [int(np.flatnonzero(np.all(pts == c, axis=1))[0]) for c in uv]
    assert idx == sorted(idx) and idx[0] == 0 and idx[-1] == len(pts) - 1
    assert np.all(steps <= stp * (1 + 1e-9))
    assert steps.sum() == pytest.approx(_seg_lengths(uv).sum(), rel=1e-12)
    # each segment of length L got ceil(L / stp) equal sub-steps
    for (a, b), L in zip(zip(idx[:-1], idx[1:]), _seg_lengths(uv)):
        assert b - a == math.ceil(L / stp - 1e-9)
        np.testing.assert_allclose(steps[a:b], L / (b - a), rtol=1e-9)
    np.testing.assert_allclose(np.abs(turns[idx[1:-1]]), HALF_PI, atol=1e-12)
    mask = np.ones(len(pts), bool)
    mask[idx] = False
    assert np.all(turns[mask] == 0.0)
    np.testing.assert_allclose(turns, turn_angles(pts), atol=1e-9)  # same convention


def test_resample_exact_spacing_is_identity_and_idempotent():
    uv = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 0.5]])
    pts, steps, turns = resample(uv, 0.5)
    np.testing.assert_array_equal(pts, uv)
    np.testing.assert_allclose(steps, 0.5)
    np.testing.assert_allclose(turns, [0, 0, HALF_PI, 0], atol=1e-15)
    dense, _, _ = resample(zigzag(0.3, 2.1, 0.9), 0.3)
    again, _, _ = resample(dense, 0.3)
    np.testing.assert_array_equal(again, dense)


def test_resample_segment_split_count():
    pts, steps, _ = resample([[0.0, 0.0], [1.0, 0.0]], 0.3)  # ceil(3.33) = 4 steps of 0.25
    np.testing.assert_allclose(pts[:, 0], [0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(steps, 0.25)


def test_resample_drops_consecutive_duplicates():
    uv = [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]]
    pts, steps, turns = resample(uv, 1.0)
    np.testing.assert_array_equal(pts, [[0, 0], [1, 0], [1, 1]])
    assert np.all(steps > 0)
    assert turns[1] == pytest.approx(HALF_PI)


def test_resample_closed_knot_turn_at_last_index():
    uv = knot(7.0)
    pts, steps, turns = resample(uv, 0.5)
    np.testing.assert_array_equal(pts[0], pts[-1])
    assert turns[0] == 0.0
    assert abs(turns[-1]) == pytest.approx(HALF_PI)
    assert np.count_nonzero(turns) == len(uv) - 1  # 20 corners, each a right angle
    np.testing.assert_allclose(np.abs(turns[turns != 0]), HALF_PI, atol=1e-12)


def test_turns_signs_left_positive():
    left = [[0, 0], [1, 0], [1, 1]]  # +x then +y: counter-clockwise
    right = [[0, 0], [1, 0], [1, -1]]
    assert turn_angles(left)[1] == pytest.approx(HALF_PI)
    assert turn_angles(right)[1] == pytest.approx(-HALF_PI)
    np.testing.assert_allclose(turn_angles([[0, 0], [1, 0], [2, 0]]), 0.0)
    assert turn_angles([[0, 0], [1, 0], [2, 1]])[1] == pytest.approx(math.pi / 4)


@pytest.mark.parametrize("stp", [0.0, -0.1, float("nan"), float("inf"), 100.0, 1e-7, "a"])
def test_resample_bad_step(stp):
    with pytest.raises(JaxplanError):
        resample([[0.0, 0.0], [10.0, 0.0]], stp)  # 100 > length; 1e-7 -> 1e8 waypoints


@pytest.mark.parametrize(
    "uv",
    [[[0.0, 0.0]], [[1.0, 1.0], [1.0, 1.0]], [[0.0, 0.0], [np.nan, 1.0]], [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], "ab"],
)
def test_resample_bad_polyline(uv):
    with pytest.raises(JaxplanError):
        resample(uv, 0.1)


# ------------------------------------------------------------------ pass_runs / centered
def test_pass_runs_on_corner_and_resampled_zigzag():
    uv = zigzag(0.5, 8.0, 2.0)
    assert pass_runs(uv) == [(0, 1), (2, 3), (4, 5), (6, 7), (8, 9)]
    pts, _, _ = resample(uv, 0.4)
    runs = pass_runs(pts)
    assert len(runs) == 5
    for s, e in runs:
        assert np.linalg.norm(pts[e] - pts[s]) == pytest.approx(8.0)
        assert e - s == 20
    # consecutive passes are one connector (ceil(0.5/0.4) = 2 steps) apart
    assert all(runs[k + 1][0] - runs[k][1] == 2 for k in range(4))


def test_centered():
    uv = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 2.0]])
    out = centered(uv, (10.0, 10.0))
    np.testing.assert_allclose(0.5 * (out.min(0) + out.max(0)), [10.0, 10.0])
    np.testing.assert_allclose(np.diff(out, axis=0), np.diff(uv, axis=0))
    with pytest.raises(JaxplanError):
        centered(uv, (1.0, np.nan))


# ------------------------------------------------------------------ csv
def test_load_polyline_csv_formats(tmp_path):
    a = tmp_path / "a.csv"
    a.write_text("u,v\n0,0\n1.5,0\n# a comment\n\n1.5,2\n")
    np.testing.assert_array_equal(load_polyline_csv(a), [[0, 0], [1.5, 0], [1.5, 2]])
    b = tmp_path / "b.txt"
    b.write_text("0 0\n1.5\t0\n1.5   2\n")
    np.testing.assert_array_equal(load_polyline_csv(b), [[0, 0], [1.5, 0], [1.5, 2]])


@pytest.mark.parametrize(
    "text",
    ["u,v\n0,0\n", "0,0\n0,0\n0,0\n", "0,0\n1,nan\n", "0,0\n1,inf\n", "0,0\n1,2,3\n", "0,0\n1,x\n", "u,v\n"],
)
def test_load_polyline_csv_errors(tmp_path, text):
    f = tmp_path / "p.csv"
    f.write_text(text)
    with pytest.raises(JaxplanError):
        load_polyline_csv(f)


def test_load_polyline_csv_unreadable(tmp_path):
    with pytest.raises(JaxplanError, match="cannot read"):
        load_polyline_csv(tmp_path / "missing.csv")
    with pytest.raises(JaxplanError, match="cannot read"):
        load_polyline_csv(tmp_path)  # a directory
    f = tmp_path / "bin.csv"
    f.write_bytes(b"\xff\xfe\x00\x81\x82")
    with pytest.raises(JaxplanError):
        load_polyline_csv(f)
