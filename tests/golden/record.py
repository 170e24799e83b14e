"""Record (or compare against) the golden outputs that a refactor must keep (lengths in mm).

The cases: the demo's mapping (zigzag, square spiral, knot on the semi-ellipsoid, conformal and
projection), the demo's murine-back wound fill (width 0.5 mm) and both real scans of
``../shared/data/wounds`` (width 0.5 mm). Per case the waypoints (float32), their pass/stroke
columns and the headline metrics are stored in ``golden.npz`` / ``golden.json``.

    python tests/golden/record.py            # (re)record, run on the code to be kept
    python tests/golden/record.py --check    # compare the current code against the record
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[1].parent / "shared" / "data" / "wounds"
if not DATA.is_dir():
    DATA = Path("/work/shared/data/wounds")

#: the murine-back case: :func:`jaxplan.murine.murine_back`'s settings and the fill's width (mm). The murine tests
#: of tests/test_wound.py plan this same model, so that the suite compiles its kernel shapes once (the compile
#: cache is shared by the test workers)
MURINE = dict(density=6.0, noise=0.02, seed=0)
WIDTH = 0.5

MAP_KEYS = ("n_waypoints", "J_d", "J_a", "J", "max_angle_dev_rad")
WOUND_KEYS = ("area_mm2", "coverage", "gap_area_mm2", "overfill_area_mm2", "n_waypoints", "n_passes",
              "n_strokes", "point_space", "line_space")


def _mapping_cases():
    from jaxplan import patterns, planner, surfaces

    cloud = surfaces.semi_ellipsoid()
    stp = planner.auto_stp(cloud.density())
    index = planner.SurfaceIndex.build(cloud, stp)
    pats = {"zigzag": patterns.zigzag(1.5, 11.0, 11.0), "spiral": patterns.square_spiral(1.5, 3),
            "knot": patterns.knot(10.0)}
    for name, uv in pats.items():
        for method in ("conformal", "projection"):
            path = planner.map_path(index, uv, stp=stp, method=method)
            yield f"map/{name}/{method}", path.points, None, None, {k: path.metrics.get(k) for k in MAP_KEYS}


def _wound_cases(scans_too: bool = True):
    from jaxplan import wound as W
    from jaxplan.io import load_cloud
    from jaxplan.murine import murine_back

    cloud, _ = murine_back(**MURINE)
    scans = [("murine", cloud)]
    for name in ("arm-phantom-2-wounds", "skin-phantom-6-wounds"):
        if scans_too and (DATA / f"{name}.pcd").exists():
            scans.append((name, load_cloud(DATA / f"{name}.pcd")))
    for tag, c in scans:
        for plan in W.plan_wound(c, width=WIDTH, progress=False):
            k = plan.wound.index
            yield (f"wound/{tag}/{k}", plan.points, plan.pass_id, plan.stroke,
                   {key: plan.metrics.get(key) for key in WOUND_KEYS})


def collect(scans_too: bool = True) -> tuple[dict, dict]:
    """Run every case (``scans_too=False``: without the two real scans); returns (arrays, metrics)."""
    arrays, meta = {}, {}
    for cases in (_mapping_cases(), _wound_cases(scans_too)):
        for key, pts, pas, stroke, metrics in cases:
            arrays[key + "/points"] = np.asarray(pts, np.float32)
            if pas is not None:
                arrays[key + "/pass"] = np.asarray(pas, np.int32)
                arrays[key + "/stroke"] = np.asarray(stroke, np.int32)
            meta[key] = {k: (None if v is None else float(v)) for k, v in metrics.items()}
    return arrays, meta


#: Absolute tolerances of metrics that are float32 roundings where the path is right: a conformal path's J_d
#: (mean |chord / stp - 1|) is ~6e-8, float32's epsilon, and moves by 10 % with any change of summation order.
#: A fill's gap and overfill areas are counted on a raster of ``width / 6`` cells (:mod:`jaxplan.coverage`): a
#: path moved by a rounding flips a cell at a filament's edge (on an AMD EPYC the murine fill's gap area is
#: one cell, 0.007 mm², off the record made on an Intel Xeon: XLA:CPU's code and the BLAS kernels follow the
#: instruction set), so they may differ by four cells.
ABS_FLOOR = {"J_d": 1e-7, "gap_area_mm2": 4 * (WIDTH / 6) ** 2, "overfill_area_mm2": 4 * (WIDTH / 6) ** 2}
#: Where a rounding flips one of a fill's discrete choices (a perimeter vertex that the simplification keeps
#: or drops at its tolerance: on that CPU one murine perimeter has a waypoint more, 1.4 µm off the recorded
#: path, and drops one that lies 0.0101 mm off its own), the fill is the same when it has the same strokes and
#: passes in the same order, at most ``FILL_COUNT`` (or 0.2 %) waypoints more or fewer, and every waypoint lies
#: within ``ON_PATH_MM`` of the other path, stroke by stroke, both ways: twice the simplification's tolerance
#: (``FillConfig.inside_tol`` x width = 0.01 mm in the plane; a dropped vertex lies that far from its chord).
FILL_COUNT, ON_PATH_MM = 2, 2 * 0.02 * WIDTH


def _to_polyline(p: np.ndarray, q: np.ndarray) -> float:
    """The largest distance (mm) of a point of ``p (N, 3)`` to the polyline ``q (M, 3)``."""
    p, q = np.asarray(p, np.float64), np.asarray(q, np.float64)
    if len(q) == 1:
        return float(np.linalg.norm(p - q[0], axis=1).max())
    a, ab = q[:-1], np.diff(q, axis=0)
    worst = 0.0
    for i in range(0, len(p), 256):  # (256 points x all chords at a time)
        rel = p[i:i + 256, None, :] - a[None]
        t = np.clip(np.einsum("pkj,kj->pk", rel, ab) / np.maximum(np.sum(ab * ab, axis=1), 1e-30), 0.0, 1.0)
        worst = max(worst, float(np.linalg.norm(rel - t[..., None] * ab[None], axis=2).min(axis=1).max()))
    return worst


def _runs(*cols) -> list:
    """The run-length sequence of the label tuples of ``cols`` (the pieces of a fill, in order)."""
    lab = np.stack(cols, axis=1)
    cut = np.r_[True, np.any(lab[1:] != lab[:-1], axis=1)]
    return [tuple(r) for r in lab[cut]]


def _fill_differs(key, arrays, gold_arrays, atol_mm) -> list[str]:
    """What keeps a fill from being the recorded one (see :data:`ON_PATH_MM`), as lines."""
    a, g = arrays.get(f"{key}/points"), gold_arrays[f"{key}/points"]
    if a is None:
        return [f"{key}/points: missing"]
    cols = {c: (arrays.get(f"{key}/{c}"), gold_arrays[f"{key}/{c}"]) for c in ("pass", "stroke")}
    if (a.shape == g.shape and np.abs(a - g).max() <= atol_mm
            and all(x is not None and np.array_equal(x, y) for x, y in cols.values())):
        return []
    (pa, pg), (sa, sg) = cols["pass"], cols["stroke"]
    if pa is None or sa is None or _runs(sa, pa) != _runs(sg, pg):
        return [f"{key}: other strokes or passes than the record"]
    if abs(len(a) - len(g)) > max(FILL_COUNT, 2e-3 * len(g)):
        return [f"{key}/points: {len(a)} waypoints, the record {len(g)}"]
    off = max(max(_to_polyline(a[sa == s], g[sg == s]), _to_polyline(g[sg == s], a[sa == s])) for s in np.unique(sg))
    return [f"{key}/points: {off:.3g} mm off the recorded path"] if off > ON_PATH_MM else []


def compare(arrays: dict, meta: dict, gold_arrays, gold_meta: dict, atol_mm: float = 1e-3,
            rtol: float = 1e-3, only=None) -> list[str]:
    """The differences between a run and the record, as lines (empty: the same within noise).

    A mapping's waypoints must be the recorded ones within ``atol_mm``; a fill's (cases with strokes) may also
    differ as :data:`ON_PATH_MM` allows. ``only``: a predicate on case keys (the cases that were run); the
    others are not compared.
    """
    bad = []
    for key in sorted(k for k in set(gold_meta) | set(meta) if only is None or only(k)):
        if key not in meta or key not in gold_meta:
            bad.append(f"{key}: case {'missing' if key not in meta else 'new'}")
            continue
        for k, g in gold_meta[key].items():
            v = meta[key].get(k)
            if (g is None) != (v is None) or (g is not None and abs(v - g) > rtol * abs(g) + ABS_FLOOR.get(k, 1e-9)):
                bad.append(f"{key}: {k} {v} != {g}")
        if f"{key}/stroke" in gold_arrays:
            bad += _fill_differs(key, arrays, gold_arrays, atol_mm)
            continue
        a, g = arrays.get(f"{key}/points"), gold_arrays[f"{key}/points"]
        if a is None or a.shape != g.shape:
            bad.append(f"{key}/points: shape {None if a is None else a.shape} != {g.shape}")
        elif np.abs(a - g).max() > atol_mm:
            bad.append(f"{key}/points: max |diff| {np.abs(a - g).max():.3g} mm")
    return bad


def main(argv) -> int:
    arrays, meta = collect()
    if "--check" in argv:
        gold = np.load(HERE / "golden.npz")
        bad = compare(arrays, meta, gold, json.loads((HERE / "golden.json").read_text()))
        print("\n".join(bad) if bad else f"golden: {len(meta)} cases the same")
        return 1 if bad else 0
    np.savez_compressed(HERE / "golden.npz", **arrays)
    (HERE / "golden.json").write_text(json.dumps(meta, indent=1, sort_keys=True) + "\n")
    print(f"recorded {len(meta)} cases, {sum(a.size for a in arrays.values())} values")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
