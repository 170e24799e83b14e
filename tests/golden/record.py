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
ABS_FLOOR = {"J_d": 1e-7}


def compare(arrays: dict, meta: dict, gold_arrays, gold_meta: dict, atol_mm: float = 1e-3,
            rtol: float = 1e-3, only=None) -> list[str]:
    """The differences between a run and the record, as lines (empty: the same within noise).

    ``only``: a predicate on case keys (the cases that were run); the others are not compared.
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
        for col in ("points", "pass", "stroke"):
            name = f"{key}/{col}"
            if name not in gold_arrays:
                continue
            a, g = arrays.get(name), gold_arrays[name]
            if a is None or a.shape != g.shape:
                bad.append(f"{name}: shape {None if a is None else a.shape} != {g.shape}")
            elif col == "points" and np.abs(a - g).max() > atol_mm:
                bad.append(f"{name}: max |diff| {np.abs(a - g).max():.3g} mm")
            elif col != "points" and not np.array_equal(a, g):
                bad.append(f"{name}: differs at {int(np.sum(a != g))} waypoints")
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
