"""Benchmark (issue 34): one wound through ``jaxplan robot export CSV --placement auto --out-dir DIR``.

    .venv/bin/python benchmarks/bench_robot_export.py WOUND.csv SCAN.pcd OUT_DIR [extra export options]

Runs the command in-process with no override flag (exit code as the command's), times
``place_paths`` (the ``--placement auto`` search) and keeps the :class:`~jaxplan.robot.api.Export` the
command builds, so the numbers exist also when it refuses. Prints one JSON line: resampled waypoints,
reachable, joint jumps inside strokes, max joint step inside a stroke (deg), max joint speed / limit at
the requested speed, the tool's minimum clearance to the scan (mm, ``robot.collision.tool_clearance``
with the default tool, the scan placed by the same matrix; the command itself checks it only with
``--cloud``) and the colliding poses, the nominal and the time-optimal print time (s), the feasible
constant speed and its binding limit, place and export wall times (s). ``OUT_DIR.npz`` keeps the joints.
"""

import json
import sys
import time

import numpy as np

import jaxplan.robot.api as api
import jaxplan.robot.place as place_mod
from jaxplan.cli.main import main


def run(csv, scan, out, extra):
    cap = {}
    orig_place, orig_export = place_mod.place_paths, api.export_toolpath

    def timed_place(*a, **k):
        t0 = time.time()
        cap["place"] = orig_place(*a, **k)
        cap["place_s"] = time.time() - t0
        return cap["place"]

    def kept_export(*a, **k):
        t0 = time.time()
        cap["ex"] = orig_export(*a, **k)
        cap["export_s"] = time.time() - t0
        return cap["ex"]

    place_mod.place_paths, api.export_toolpath = timed_place, kept_export
    t0 = time.time()
    try:
        rc = main(["robot", "export", csv, "--placement", "auto", "--out-dir", out] + extra)
    except SystemExit as e:
        rc = e.code
    row = {"csv": csv, "rc": rc, "wall_s": round(time.time() - t0, 1), "place_s": round(cap.get("place_s", float("nan")), 1)}
    ex = cap.get("ex")
    if ex is not None:
        from scipy.spatial import cKDTree

        from jaxplan.io import load_cloud
        from jaxplan.robot.collision import tool_clearance

        chk, c, tm = ex.check, ex.continuity, ex.timing
        M = ex.setup.placement.matrix
        pts = load_cloud(scan).points @ M[:3, :3].T + M[:3, 3]
        cl = tool_clearance(pts, ex.path.points, ex.rotations[:, :, 2], tree=cKDTree(pts))
        same = np.r_[False, np.diff(ex.path.stroke) == 0]
        row.update({"n": len(ex.path), "reach": int(chk.reachable.sum()), "jumps": len(c.jumps),
                    "max_step_in_stroke": round(float(c.steps_deg[same].max(initial=0)), 2),
                    "speed_ratio": round(float(c.velocity_ratio.max()), 3), "too_fast": len(c.too_fast),
                    "min_clearance_mm": round(float(cl.clearance_mm.min()), 3), "collisions": len(cl.collisions()),
                    "print_s_nominal": ex.meta["print_time_s"], "print_s_topp": round(tm.print_time_s, 1),
                    "feasible_mm_s": round(tm.feasible_speed_mm_s, 3), "binding": tm.binding,
                    "slowed": len(tm.too_fast), "limit_check": round(tm.limit_check_ratio, 4),
                    "export_s": round(cap["export_s"], 1), "min_margin_deg": round(float(chk.joint_margin_deg.min()), 2)})
        np.savez(out + ".npz", q=chk.q, stroke=ex.path.stroke, P=ex.path.points, N=chk.path.normals,
                 D=chk.directions, jumps=c.jumps)
    pr = cap.get("place")
    if pr is not None:
        row.update({"place_ok": pr.succeeded, "place_steps": pr.steps, "place_binding": pr.binding})
    print(json.dumps(row), flush=True)


if __name__ == "__main__":
    run(sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:])
