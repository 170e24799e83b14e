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
