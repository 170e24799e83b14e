"""Behaviour kept across refactors: the demo's mapping and the murine-back fill against the record
made before the pipeline refactor (tests/golden; the real scans are compared by
``python tests/golden/record.py --check``, since tests/test_wound_scans.py plans them already)."""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent / "golden"))
import record  # noqa: E402


def test_demo_mapping_and_murine_fill_unchanged():
    arrays, meta = record.collect(scans_too=False)
    gold = np.load(record.HERE / "golden.npz")
    gold_meta = json.loads((record.HERE / "golden.json").read_text())
    assert len(meta) == 10  # 6 mappings + 4 murine wounds
    bad = record.compare(arrays, meta, gold, gold_meta, only=lambda k: k in meta)
    assert not bad, "\n".join(bad)


def test_the_comparison_tells_a_moved_fill_from_a_rounding():
    """The record against itself is the same; a fill moved by 0.03 mm, one with waypoints dropped, passes
    renumbered or a gap area grown by 0.05 mm² is not; one perimeter vertex more on the recorded path is."""
    gold = dict(np.load(record.HERE / "golden.npz"))
    meta = json.loads((record.HERE / "golden.json").read_text())
    key = "wound/murine/4"
    one = lambda k: k == key  # noqa: E731
    assert record.compare(gold, meta, gold, meta) == []

    def changed(**cols):
        out = dict(gold)
        out.update({f"{key}/{c}": v for c, v in cols.items()})
        return record.compare(out, meta, gold, meta, only=one)

    pts, pas, st = (gold[f"{key}/{c}"] for c in ("points", "pass", "stroke"))
    moved = pts.copy()
    moved[500:520, 2] += 0.03
    assert changed(points=moved) == [f"{key}/points: 0.03 mm off the recorded path"]
    drop = [300, 600, 900]
    assert changed(points=np.delete(pts, drop, 0), **{"pass": np.delete(pas, drop), "stroke": np.delete(st, drop)})
    assert changed(**{"pass": np.where(pas == 3, 4, pas)})
    grown = json.loads(json.dumps(meta))
    grown[key]["gap_area_mm2"] += 0.05
    assert record.compare(gold, grown, gold, meta, only=one)
    # a waypoint inserted mid-chord of the perimeter (stroke 0): the same fill
    i = int(np.flatnonzero(st == st[0])[3])
    mid = 0.5 * (pts[i] + pts[i + 1])
    assert changed(points=np.insert(pts, i + 1, mid, 0), **{"pass": np.insert(pas, i + 1, pas[i]),
                                                              "stroke": np.insert(st, i + 1, st[i])}) == []
