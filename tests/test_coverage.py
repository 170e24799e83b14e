"""Wound regions and simulated coverage against analytic values (mm, mm²)."""

import math

import numpy as np
import pytest

from jaxplan.coverage import coverage
from jaxplan.errors import JaxplanError
from jaxplan.fill.region import WoundRegion
from jaxplan.metrics import pass_spacing


def jittered_disc(R=5.0, pitch=0.25, seed=0, margin=0.0):
    """Scanner-like (jittered grid) samples of a flat disc of radius R (+ margin), and the wound mask."""
    rng = np.random.default_rng(seed)
    g = np.arange(-R - margin, R + margin, pitch) + pitch / 2
    X, Y = np.meshgrid(g, g)
    xy = np.c_[X.ravel(), Y.ravel()] + rng.uniform(-0.5, 0.5, (X.size, 2)) * pitch
    r = np.hypot(*xy.T)
    return np.c_[xy, np.zeros(len(xy))], r < R


def band_in_disc(R, h):
    """Area of {|y| <= h} inside a disc of radius R."""
    return 2 * (R * R * math.asin(h / R) + h * math.sqrt(R * R - h * h))


@pytest.fixture(scope="module")
def disc():
    pts, inside = jittered_disc()
    return WoundRegion.build(pts[inside], np.tile([0, 0, 1.0], (inside.sum(), 1)), pitch=0.25)


def test_disc_area(disc):
    assert disc.area() == pytest.approx(math.pi * 25.0, rel=0.01)


def test_height_map_normals_match_a_sphere():
    R = 10.0
    rng = np.random.default_rng(1)
    xy = rng.uniform(-5, 5, (6000, 2))
    xy = xy[np.hypot(*xy.T) < 5]
    z = np.sqrt(R * R - np.sum(xy**2, axis=1))
    pts = np.c_[xy, z]
    reg = WoundRegion.build(pts, pts / R)
    uv = rng.uniform(-3, 3, (200, 2))
    n_true = (reg.lift(uv)) / R  # the sphere is centred at the origin
    frame = np.stack([reg.e1, reg.e2, reg.n0])
    n = reg.normal_uv(uv)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.degrees(np.arccos(np.clip(np.sum(n * (n_true @ frame.T), axis=1), -1, 1))).max() < 2.0


def test_murine_wound_areas_match_truth():
    from jaxplan.murine import murine_back

    cloud, info = murine_back(density=3.0, seed=2)
    lab = cloud.fields["label"]
    for w in info["wounds"]:
        m = lab == w["label"]
        reg = WoundRegion.build(cloud.points[m], cloud.normals[m], support=cloud.points[~m],
                                support_normals=cloud.normals[~m])
        assert reg.area() == pytest.approx(w["area_mm2"], rel=0.02)  # surface, not projected, area


def test_straight_stroke_coverage_is_analytic(disc):
    w = 0.6
    e1 = disc.e1
    stroke = disc.origin + np.outer(np.linspace(-7, 7, 30), e1)
    cov = coverage(disc, [stroke], w, cell=w / 24)  # fine raster: sampling noise << 1 %
    covered = band_in_disc(5.0, w / 2)
    assert cov["covered_area_mm2"] == pytest.approx(covered, rel=0.02)
    assert cov["gap_area_mm2"] == pytest.approx(math.pi * 25 - covered, rel=0.02)
    # the stroke runs 2 mm beyond the disc on both sides: overfill = 2 x (2 mm x w + half disc cap)
    assert cov["overfill_area_mm2"] == pytest.approx(2 * (2.0 * w + math.pi * (w / 2) ** 2 / 2), rel=0.15)
    assert cov["coverage"] == pytest.approx(cov["covered_area_mm2"] / cov["area_mm2"])


def test_full_tiling_covers_everything(disc):
    w = 0.5
    strokes = [disc.origin + np.outer(np.linspace(-6, 6, 60), disc.e1) + v * disc.e2
               for v in np.arange(-5.5, 5.6, 0.45)]
    cov = coverage(disc, strokes, w)
    assert cov["coverage"] > 0.999 and cov["gap_area_mm2"] < 0.05


@pytest.mark.parametrize("phase", [0.0, 0.25, 0.5, 0.75])
def test_hairline_gaps_are_measured_by_their_area(disc, phase):
    """Passes spaced a hair (10 µm) over the width leave slivers of area 10 µm x chord.

    The spacing is a whole number of raster cells, so every sliver falls at the
    same place in its row of cells. A raster sampled at its cell centres then
    counts all slivers as whole rows (85 µm wide, 8x the truth) or none of
    them, depending on the phase; the jittered samples measure their area.
    """
    w, gap = 0.5, 0.01
    cell = (w + gap) / 6
    vs = phase * cell + (w + gap) * np.arange(-11, 12)
    strokes = [disc.origin + np.outer(np.linspace(-6, 6, 60), disc.e1) + v * disc.e2 for v in vs]
    mids = (vs[:-1] + vs[1:]) / 2
    chords = 2 * np.sqrt(np.clip(25.0 - mids**2, 0, None))
    # the band beyond the outermost passes is covered by neither (|v| > 5.5 + w/2 is outside)
    cov = coverage(disc, strokes, w, cell=cell)
    assert cov["gap_area_mm2"] == pytest.approx(gap * chords.sum(), rel=0.35)


def test_pass_spacing_of_parallel_lines():
    lines = [np.c_[np.linspace(0, 10, 11), np.full(11, 0.7 * k), np.zeros(11)] for k in range(5)]
    s = pass_spacing(lines)
    assert s["mean"] == pytest.approx(0.7, abs=1e-6) and s["cv"] < 1e-6


def test_pass_spacing_ignores_the_jump_between_pieces_of_a_pass():
    # pass 1 is cut in two by a hole (x in 4..6): the jump across it is not a spacing
    a = np.c_[np.linspace(0, 10, 41), np.zeros(41), np.zeros(41)]
    left = np.c_[np.linspace(0, 4, 17), np.full(17, 0.5), np.zeros(17)]
    right = np.c_[np.linspace(6, 10, 17), np.full(17, 0.5), np.zeros(17)]
    c = np.c_[np.linspace(0, 10, 41), np.full(41, 1.0), np.zeros(41)]
    s = pass_spacing([a, [left, right], c], ends=False)  # a wound fill's rule
    assert s["mean"] == pytest.approx(0.5, abs=1e-6) and s["max"] == pytest.approx(0.5, abs=1e-6)
    # as one polyline the chord across the hole reads as passes 0.5 mm apart there, and the far
    # side of pass 2 over the hole measures its distance to the chord: no failure, but no pieces either
    assert pass_spacing([a, np.r_[left, right], c], ends=False)["n"] > s["n"]
    # a mapped zigzag keeps the ends: pass 0's waypoints over the hole measure their distance to the
    # pieces' ends (up to sqrt(1 + 0.5^2) mm at x = 5)
    whole = pass_spacing([a, [left, right], c], ends=True)
    assert whole["max"] == pytest.approx(np.hypot(1.0, 0.5), abs=1e-6) and whole["n"] > s["n"]


def test_pass_spacing_of_passes_of_different_sizes_is_each_pairs_own():
    # all pairs are measured in one padded array program: a pair with few chords must not see the padding
    # (zero chords at the origin, right beside these points) nor another pair's chords
    rng = np.random.default_rng(3)
    passes = [np.c_[np.linspace(-1, 1, 3), np.full(3, 0.01), np.zeros(3)],
              [np.array([[0.0, 0.6, 0.0]]), np.c_[np.linspace(2, 9, 15), np.full(15, 0.6), np.zeros(15)]],
              np.c_[np.linspace(-3, 9, 25), np.full(25, 1.5), 0.1 * rng.normal(size=25)],
              np.c_[np.linspace(0, 1, 2), np.full(2, 1.9), np.zeros(2)]]

    def seg_dist(p, a, b):
        t = 0.0 if np.allclose(a, b) else float(np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0, 1))
        return float(np.linalg.norm(p - (a + t * (b - a))))

    truth = []
    for a, b in zip(passes[:-1], passes[1:]):
        src = np.concatenate(a if isinstance(a, list) else [a])
        pieces = b if isinstance(b, list) else [b]
        chords = [(q[i], q[min(i + 1, len(q) - 1)]) for q in pieces for i in range(max(len(q) - 1, 1))]
        truth.append([min(seg_dist(p, c0, c1) for c0, c1 in chords) for p in src])
    s = pass_spacing(passes)
    flat = np.concatenate(truth)
    assert s["n"] == len(flat) and s["min"] == pytest.approx(flat.min(), abs=1e-12)
    assert s["max"] == pytest.approx(flat.max(), abs=1e-12) and s["mean"] == pytest.approx(flat.mean(), abs=1e-12)
    assert s["per_pair_mean"] == pytest.approx([np.mean(t) for t in truth], abs=1e-12)


def test_pass_spacings_of_many_lists_in_blocks_are_each_lists_own(monkeypatch):
    # many zigzags' passes at once, in blocks of a few pairs (a tiny block size): each list's statistics are
    # the ones it gets alone, and each equals its analytic spacing
    from jaxplan import metrics

    lists = [[np.c_[np.linspace(0, 5, 6 + k), np.full(6 + k, s * i), np.zeros(6 + k)] for i in range(3 + k % 3)]
             for k, s in enumerate((0.5, 0.7, 1.1, 0.9, 0.6))]
    alone = [pass_spacing(x) for x in lists]
    monkeypatch.setattr(metrics, "SPACING_BLOCK", 40)
    together = metrics.pass_spacings(lists)
    assert together == alone
    assert [t["mean"] for t in together] == pytest.approx([0.5, 0.7, 1.1, 0.9, 0.6], abs=1e-12)


def test_bad_inputs(disc):
    with pytest.raises(JaxplanError):
        coverage(disc, [], 0.0)
    with pytest.raises(JaxplanError):
        WoundRegion.build(np.zeros((3, 3)))
