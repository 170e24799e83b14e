"""Benchmark the JAX conformal planner against the scipy per-step reference and direct projection.

    .venv/bin/python benchmarks/bench_planner.py            # full run (several minutes)
    .venv/bin/python benchmarks/bench_planner.py --quick    # one surface, one pattern, no scale check

Writes a markdown section to benchmarks/planner.md and raw numbers to
benchmarks/results/planner.json. Everything is timed side by side in one
process; quote ratios (the machine is shared and noisy). Units: mm, s, rad.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import resource
import statistics
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import jax
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import jaxplan  # noqa: E402
from jaxplan import metrics, patterns, planner, surfaces  # noqa: E402
from jaxplan.kernels import quadric as qd  # noqa: E402
from jaxplan.kernels import solver
from jaxplan.kernels import step as step_kernel

import reference  # noqa: E402

SURFACES = ["semi-ellipsoid", "cosine", "origami"]
PATTERNS = {
    "zigzag": lambda: patterns.zigzag(1.5, 10, 10),
    "square_spiral": lambda: patterns.square_spiral(1.5, 3),
    "knot": lambda: patterns.knot(10.0),
}


def log(*a):
    print(time.strftime("%H:%M:%S"), *a, flush=True)


def median_time(fn, reps):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), ts


def walk_inputs(index, uv, stp):
    """The planner.walk arguments map_path builds (so the walk can be timed alone)."""
    pts2, steps, turns = patterns.resample(uv, stp)
    p3, n3, ok = planner.project_vertical(index, pts2)
    first = int(np.argmax(ok))
    d3 = np.c_[np.diff(pts2, axis=0), np.zeros(len(pts2) - 1)]
    tl = turns[first:-1].copy()
    tl[0] = 0.0
    nxt = slice(first + 1, None)
    restart = (p3[nxt][None], n3[nxt][None], d3[first:][None], ok[nxt][None])
    return (p3[first][None], d3[first][None], tl[None], steps[first:][None], n3[first][None], restart)


def sub_path(path, last_src):
    """The part of ``path`` in its first segment with planar index <= last_src, with metrics (no cloud)."""
    keep = (path.segment == 0) & (path.source <= last_src)
    p = planner.Path(points=path.points[keep], normals=path.normals[keep], segment=path.segment[keep],
                     source=path.source[keep], planar=path.planar, steps=path.steps, turns=path.turns,
                     method=path.method, stp=path.stp)
    return p.with_metrics(**metrics.path_metrics(p, None))


KEYS = ["J_d", "J_a", "J", "max_angle_dev_rad", "max_corner_angle_dev_rad", "min_corner_angle_deg",
        "mean_corner_angle_deg", "n_waypoints", "n_segments", "n_corners"]


def pick(m):
    return {k: m.get(k) for k in KEYS}


# ------------------------------------------------------------------ per case
def run_case(name, cloud, index, stp, pname, uv, reps):
    out = {"surface": name, "pattern": pname, "stp": stp, "n_points": int(cloud.n)}
    pts2, _, _ = patterns.resample(uv, stp)
    out["n_planar"] = len(pts2)
    # JAX: cold first call (caches cleared -> compile), then warm median
    jax.clear_caches()
    t = time.perf_counter()
    jaxplan.map_path(index, uv, method="conformal")
    out["jax_first_call_s"] = time.perf_counter() - t
    args = walk_inputs(index, uv, stp)
    planner.walk(index, *args[:5], restart=args[5])
    ts, tw = [], []
    for _ in range(reps):  # interleaved, so both see the same machine load
        ts.append(median_time(lambda: jaxplan.map_path(index, uv, method="conformal"), 1)[0])
        tw.append(median_time(lambda: planner.walk(index, *args[:5], restart=args[5]), 1)[0])
    med = statistics.median(ts)
    out["jax_path_s"] = med
    out["jax_path_all_s"] = ts
    out["jax_walk_s"] = statistics.median(tw)
    out["jax_project_s"] = median_time(lambda: planner.project_vertical(index, pts2), reps)[0]
    jp = jaxplan.map_path(index, uv, method="conformal")
    out["jax"] = pick(jp.metrics)
    # projection
    pp = jaxplan.map_path(index, uv, method="projection")
    out["projection_path_s"] = median_time(lambda: jaxplan.map_path(index, uv, method="projection"), reps)[0]
    out["projection"] = pick(pp.metrics)
    # reference (roi_fit compiled first, outside the timing)
    reference.reference_map(index, uv, stp, max_steps=1)
    log(f"  {name}/{pname}: JAX {med * 1e3:.1f} ms/path (first call {out['jax_first_call_s']:.1f} s); reference ...")
    ref = reference.reference_map(index, uv, stp)
    rp = reference.as_path(ref, cloud)
    nw = len(ref["points"])
    out["ref_path_s"] = ref["time_s"]
    out["ref_solver_s"] = ref["solver_time_s"]
    out["ref_waypoint_ms"] = 1e3 * ref["time_s"] / max(nw - 1, 1)
    out["ref_stopped_at"] = ref["stopped"]
    it = ref["n_iter"]
    out["ref_iter"] = {"mean": float(it.mean()), "median": float(np.median(it)), "max": int(it.max()),
                       "n_maxiter": int((it >= reference.OPTIONS["maxiter"]).sum()),
                       "status_counts": {str(k): int(v) for k, v in zip(*np.unique(ref["status"], return_counts=True))},
                       "max_step_objective": float(ref["objective"].max()),
                       "max_constraint": float(ref["constraint"].max())}
    out["reference"] = pick(rp.metrics)
    # J check on the common waypoint range (the reference stops at the first failed ROI,
    # the JAX walk may split there)
    last = min(int(ref["source"][-1]), int(jp.source[jp.segment == 0].max()))
    jc = sub_path(jp, last).metrics
    rc = sub_path(rp, last).metrics
    out["common_last_planar"] = last
    out["J_jax_common"], out["J_ref_common"] = jc["J"], rc["J"]
    out["J_check"] = bool(jc["J"] <= 1.01 * rc["J"] + 1e-6)
    n = min(len(jp.points), nw)
    same = (jp.segment[:n] == 0) & (jp.source[:n] == ref["source"][:n])
    out["max_waypoint_diff_mm"] = float(np.linalg.norm(jp.points[:n][same] - ref["points"][:n][same], axis=1).max())
    out["speedup_path"] = out["ref_path_s"] / out["jax_path_s"]
    out["speedup_walk"] = out["ref_path_s"] / out["jax_walk_s"]
    log(f"  {name}/{pname}: ref {out['ref_path_s']:.1f} s ({out['ref_waypoint_ms']:.0f} ms/waypoint, "
        f"{out['ref_iter']['mean']:.0f} it/step), speed-up {out['speedup_path']:.0f}x; "
        f"J jax {jc['J']:.3g} ref {rc['J']:.3g} {'PASS' if out['J_check'] else 'MISS'}")
    return out


# ------------------------------------------------------------------ profile of one step
def profile_step(index, uv, stp, reps=200):
    """Time the parts of kernels.step.step under jax.jit (vmapped over one batch of 64 steps' states)."""
    import jax.numpy as jnp

    jp = jaxplan.map_path(index, uv)
    pts = jnp.asarray(jp.points[:-1] - index.origin, jnp.float32)
    nrm = jnp.asarray(jp.normals[:-1], jnp.float32)
    dirs = jnp.asarray(np.diff(jp.points, axis=0), jnp.float32)
    prev = jnp.asarray(np.r_[jp.points[:1] - 1.0, jp.points[:-2]] - index.origin, jnp.float32)
    k = min(64, len(pts))
    pts, nrm, dirs, prev = pts[:k], nrm[:k], dirs[:k], prev[:k]
    turn = jnp.full(k, 0.2, jnp.float32)
    s = jnp.full(k, stp, jnp.float32)
    hp = jnp.ones(k, bool)
    g, cap = index.grid, index.cap
    from jaxplan.kernels import neighbors

    f_gather = jax.jit(jax.vmap(lambda p, d: neighbors.gather(g, p + 0.75 * stp * d / jnp.linalg.norm(d), cap)))
    f_roi = jax.jit(jax.vmap(lambda p, d, n, t, st: step_kernel.roi_fit(g, cap, p, d, n, t, st)))
    roi = f_roi(pts, dirs, nrm, turn, s)
    prev_loc = jax.vmap(lambda pv, p, r, st: ((pv - p) @ r.T) / st)(prev, pts, roi.rot, s)
    f_solve = jax.jit(jax.vmap(solver.solve_heading))
    f_fit = jax.jit(jax.vmap(qd.fit))
    f_step = jax.jit(jax.vmap(lambda p, d, n, pv, h, t, st: step_kernel.step(g, cap, p, d, n, pv, h, t, st)[:4]))
    res = {}
    for key, fn in [("gather", lambda: f_gather(pts, dirs)), ("roi_fit", lambda: f_roi(pts, dirs, nrm, turn, s)),
                    ("quadric_fit", lambda: f_fit(roi.local, roi.weight)),
                    ("solve_heading", lambda: f_solve(roi.quad, prev_loc, turn, hp)),
                    ("step", lambda: f_step(pts, dirs, nrm, prev, hp, turn, s))]:
        jax.block_until_ready(fn())
        t, _ = median_time(lambda: jax.block_until_ready(fn()), 20)
        res[key + "_us_per_step"] = 1e6 * t / k
    res["slots_per_step"] = int(g.slots.shape[0])  # packed (kernels.neighbors.gather); 27 * cap before
    res["batch"] = k
    return res


# ------------------------------------------------------------------ scale check (own process for peak RSS)
def scale_worker(n_points, density):
    out = {"n_points_target": n_points, "density": density}
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    size = math.sqrt(n_points / density)
    t = time.perf_counter()
    cloud = surfaces.plane(size=size, tilt_deg=20.0, density=density, noise=0.02)
    out["generate_s"] = time.perf_counter() - t
    out["n_points"] = int(cloud.n)
    out["size_mm"] = size
    t = time.perf_counter()
    d = cloud.density()
    out["density_estimate_s"] = time.perf_counter() - t
    stp = planner.auto_stp(d)
    out["stp"] = stp
    t = time.perf_counter()
    index = jaxplan.SurfaceIndex.build(cloud, stp)
    out["index_build_s"] = time.perf_counter() - t
    out["cap"] = index.cap
    uv = patterns.zigzag(1.5, 10, 10)
    t = time.perf_counter()
    jaxplan.map_path(index, uv)
    out["first_map_s"] = time.perf_counter() - t  # includes compile + open3d NNS build over 5M points
    out["map_s"] = median_time(lambda: jaxplan.map_path(index, uv), 5)[0]
    args = walk_inputs(index, uv, stp)
    planner.walk(index, *args[:5], restart=args[5])
    out["walk_s"] = median_time(lambda: planner.walk(index, *args[:5], restart=args[5]), 5)[0]
    p = jaxplan.map_path(index, uv)
    out["n_steps"] = int(args[3].shape[1])
    out["walk_ms_per_step"] = 1e3 * out["walk_s"] / out["n_steps"]
    out["J"] = p.metrics["J"]
    out["max_corner_angle_dev_rad"] = p.metrics.get("max_corner_angle_dev_rad")
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out["peak_rss_before_mb"] = rss0 / 1024.0
    # same density, small cloud, same process: per-step time for comparison
    small = surfaces.plane(size=20.0, tilt_deg=20.0, density=density, noise=0.02, seed=1)
    sidx = jaxplan.SurfaceIndex.build(small, stp)
    sargs = walk_inputs(sidx, uv, stp)
    planner.walk(sidx, *sargs[:5], restart=sargs[5])
    out["small_n_points"] = int(small.n)
    out["small_cap"] = sidx.cap
    out["small_walk_s"] = median_time(lambda: planner.walk(sidx, *sargs[:5], restart=sargs[5]), 5)[0]
    out["small_walk_ms_per_step"] = 1e3 * out["small_walk_s"] / int(sargs[3].shape[1])
    out["per_step_ratio_big_small"] = out["walk_ms_per_step"] / out["small_walk_ms_per_step"]
    return out


def run_scale(n_points, density):
    log(f"scale check: {n_points:,} points in a subprocess ...")
    try:
        r = subprocess.run([sys.executable, __file__, "--scale-worker", str(n_points), "--scale-density", str(density)],
                           capture_output=True, text=True, timeout=1800)
    except subprocess.TimeoutExpired:
        return {"n_points_target": n_points, "error": "timed out after 1800 s"}
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("SCALE_JSON ")]
    if r.returncode != 0 or not lines:
        return {"n_points_target": n_points, "error": f"exit {r.returncode}: {r.stderr[-2000:]}"}
    return json.loads(lines[-1][len("SCALE_JSON "):])


# ------------------------------------------------------------------ batch
def run_batch(index, uv, reps):
    b = 16
    jaxplan.map_path(index, [uv] * b)
    t_batch = median_time(lambda: jaxplan.map_path(index, [uv] * b), reps)[0]
    jaxplan.map_path(index, uv)
    t_loop = median_time(lambda: [jaxplan.map_path(index, uv) for _ in range(b)], max(2, reps // 2))[0]
    return {"passes": b, "batch_s": t_batch, "loop_s": t_loop, "throughput_ratio": t_loop / t_batch}


# ------------------------------------------------------------------ report
def fmt(x, spec=".3g"):
    if x is None:
        return "–"
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return format(x, spec)


def markdown(res, cmd):
    L = []
    L.append("## Conformal planner benchmark: JAX vs scipy reference vs projection\n")
    L.append(f"- command: `{cmd}`")
    L.append(f"- machine: 2-core CPU (shared, noisy: compare ratios), {platform.processor() or platform.machine()}")
    L.append(f"- date: {res['date']}")
    L.append(f"- jax {res['jax_version']}, scipy {res['scipy_version']}, numpy {np.__version__}, backend {res['backend']}")
    L.append(f"- stp from Eq. 5 (`planner.auto_stp(cloud.density())`); reference: `benchmarks/reference.py` "
             f"(trust-constr, options {reference.OPTIONS}, epigraph form, first step against the start direction)")
    L.append("- JAX per path = median of warm `map_path` calls (end to end: projection of the start, walk, metrics); "
             "walk = `planner.walk` only; first call = cold call after `jax.clear_caches()` (compile)\n")
    L.append("### Accuracy (J over the whole mapped path; check on the common waypoint range)\n")
    L.append("| surface | pattern | stp mm | waypoints | J_d jax | J_a jax | J jax | J ref | J proj | max angle dev jax / ref / proj (rad) "
             "| max corner dev jax / ref (rad) | min corner angle proj (deg) | max |Δwaypoint| jax-ref mm | J_jax ≤ 1.01 J_ref |")
    L.append("|" + "---|" * 14)
    for c in res["cases"]:
        j, r, p = c["jax"], c["reference"], c["projection"]
        L.append(f"| {c['surface']} | {c['pattern']} | {c['stp']:.3f} | {j['n_waypoints']}/{c['n_planar']} (ref {r['n_waypoints']}) "
                 f"| {fmt(j['J_d'])} | {fmt(j['J_a'])} | {fmt(j['J'])} | {fmt(r['J'])} | {fmt(p['J'])} "
                 f"| {fmt(j['max_angle_dev_rad'])} / {fmt(r['max_angle_dev_rad'])} / {fmt(p['max_angle_dev_rad'])} "
                 f"| {fmt(j['max_corner_angle_dev_rad'])} / {fmt(r['max_corner_angle_dev_rad'])} "
                 f"| {fmt(p['min_corner_angle_deg'], '.1f')} | {fmt(c['max_waypoint_diff_mm'])} "
                 f"| {'PASS' if c['J_check'] else 'MISS'} ({fmt(c['J_jax_common'])} vs {fmt(c['J_ref_common'])}) |")
    L.append("\n### Speed\n")
    L.append("| surface | pattern | JAX first call s | JAX ms/path | JAX walk ms | projection ms/path | ref s/path | ref ms/waypoint "
             "| ref it/step mean (max, #maxiter) | speed-up ref/JAX path | ref/JAX walk |")
    L.append("|" + "---|" * 11)
    for c in res["cases"]:
        it = c["ref_iter"]
        L.append(f"| {c['surface']} | {c['pattern']} | {c['jax_first_call_s']:.2f} | {1e3 * c['jax_path_s']:.1f} "
                 f"| {1e3 * c['jax_walk_s']:.1f} | {1e3 * c['projection_path_s']:.1f} | {c['ref_path_s']:.2f} "
                 f"| {c['ref_waypoint_ms']:.1f} | {it['mean']:.0f} ({it['max']}, {it['n_maxiter']}) "
                 f"| {c['speedup_path']:.0f}x | {c['speedup_walk']:.0f}x |")
    t = res["targets"]
    L.append("\n### Targets\n")
    for k, v in t.items():
        L.append(f"- {k}: **{v['verdict']}** — {v['detail']}")
    if "batch" in res:
        b = res["batch"]
        L.append(f"\n### Batch\n\n{b['passes']} zigzag passes on {b['surface']}: one batched `map_path(cloud, [uv]*{b['passes']})` "
                 f"{b['batch_s']:.3f} s vs loop {b['loop_s']:.3f} s → throughput ratio **{b['throughput_ratio']:.1f}x**")
    if "profile" in res:
        p = res["profile"]
        L.append(f"\n### Step profile ({p['surface']}, jit + vmap over {p['batch']} steps, {p['slots_per_step']} gathered slots/step)\n")
        L.append("| part | µs/step |\n|---|---|")
        for k in ["gather", "quadric_fit", "roi_fit", "solve_heading", "step"]:
            L.append(f"| {k} | {p[k + '_us_per_step']:.1f} |")
        if "breakdown" in p:
            bd = p["breakdown"]
            L.append(f"\nmap_path breakdown (zigzag, {p['surface']}): walk {1e3 * bd['walk_s']:.1f} ms, "
                     f"project start/restarts {1e3 * bd['project_s']:.1f} ms, total {1e3 * bd['map_path_s']:.1f} ms "
                     f"(rest: resample + metrics incl. distance-to-surface)")
    if "scale" in res:
        s = res["scale"]
        L.append("\n### Scale check\n")
        if "error" in s:
            L.append(f"{s['n_points_target']:,} points: FAILED — {s['error']}")
        else:
            L.append(f"- cloud: tilted noisy plane, {s['n_points']:,} points, {s['size_mm']:.0f} mm square, density {s['density']}/mm², "
                     f"stp {s['stp']:.3f} mm, cap {s['cap']}")
            L.append(f"- generate {s['generate_s']:.1f} s, density estimate {s['density_estimate_s']:.1f} s, "
                     f"**SurfaceIndex.build {s['index_build_s']:.1f} s**")
            L.append(f"- zigzag: first map_path {s['first_map_s']:.1f} s (compile + open3d NNS over all points), "
                     f"warm map_path {1e3 * s['map_s']:.0f} ms, walk {1e3 * s['walk_s']:.0f} ms "
                     f"= {s['walk_ms_per_step']:.2f} ms/step vs {s['small_walk_ms_per_step']:.2f} ms/step on a "
                     f"{s['small_n_points']:,}-point cloud of the same density (ratio {s['per_step_ratio_big_small']:.2f}); J {s['J']:.3g}")
            L.append(f"- peak RSS {s['peak_rss_mb']:.0f} MB (process after imports: {s['peak_rss_before_mb']:.0f} MB)")
    return "\n".join(L) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="one surface, one pattern, no scale check")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--scale-points", type=int, default=5_000_000)
    ap.add_argument("--scale-density", type=float, default=20.0)
    ap.add_argument("--no-scale", action="store_true")
    ap.add_argument("--scale-worker", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--md", default=str(HERE / "planner.md"))
    ap.add_argument("--json", default=str(HERE / "results" / "planner.json"))
    a = ap.parse_args()
    if a.scale_worker is not None:
        print("SCALE_JSON " + json.dumps(scale_worker(a.scale_worker, a.scale_density)), flush=True)
        return
    import scipy

    cmd = "python benchmarks/bench_planner.py" + (" --quick" if a.quick else "")
    res = {"date": datetime.now(timezone.utc).strftime("%a %b %d %H:%M:%S UTC %Y"), "jax_version": jax.__version__,
           "scipy_version": scipy.__version__, "backend": jax.default_backend(), "machine": "2-core CPU",
           "command": cmd, "reference_options": reference.OPTIONS, "cases": []}
    surfs = SURFACES[:1] if a.quick else SURFACES
    pats = ["zigzag"] if a.quick else list(PATTERNS)
    clouds = {}
    for name in surfs:
        cloud = surfaces.make_surface(name)
        stp = planner.auto_stp(cloud.density())
        t = time.perf_counter()
        index = jaxplan.SurfaceIndex.build(cloud, stp)
        tb = time.perf_counter() - t
        clouds[name] = (cloud, index, stp)
        log(f"{name}: {cloud.n} points, stp {stp:.4f} mm, index {tb * 1e3:.0f} ms, cap {index.cap}")
        for pname in pats:
            c = run_case(name, cloud, index, stp, pname, PATTERNS[pname](), a.reps)
            c["index_build_s"] = tb
            res["cases"].append(c)
    cloud, index, stp = clouds[surfs[0]]
    uv = PATTERNS["zigzag"]()
    log("batch: 16 zigzag passes ...")
    res["batch"] = dict(run_batch(index, uv, a.reps), surface=surfs[0])
    log(f"  batch ratio {res['batch']['throughput_ratio']:.1f}x")
    log("profile of kernels.step.step ...")
    prof = profile_step(index, uv, stp)
    args = walk_inputs(index, uv, stp)
    pts2 = patterns.resample(uv, stp)[0]
    prof["breakdown"] = {"walk_s": median_time(lambda: planner.walk(index, *args[:5], restart=args[5]), a.reps)[0],
                         "project_s": median_time(lambda: planner.project_vertical(index, pts2), a.reps)[0],
                         "map_path_s": median_time(lambda: jaxplan.map_path(index, uv), a.reps)[0]}
    prof["surface"] = surfs[0]
    res["profile"] = prof
    if not (a.quick or a.no_scale):
        res["scale"] = run_scale(a.scale_points, a.scale_density)
        log(f"  scale: {json.dumps(res['scale'])[:400]}")
    # targets
    cases = res["cases"]
    worst_corner = max((c["jax"]["max_corner_angle_dev_rad"] or 0.0) for c in cases)
    min_speed = min(c["speedup_path"] for c in cases)
    res["targets"] = {
        "corners within 0.01 rad of 90° (JAX conformal)": {
            "verdict": "PASS" if worst_corner <= 0.01 else "MISS", "detail": f"worst {worst_corner:.3g} rad"},
        "speed-up reference/JAX per path ≥ 100x": {
            "verdict": "PASS" if min_speed >= 100 else "MISS",
            "detail": "min {:.0f}x, max {:.0f}x (end-to-end map_path); walk only: min {:.0f}x".format(
                min_speed, max(c["speedup_path"] for c in cases), min(c["speedup_walk"] for c in cases))},
        "J_jax ≤ 1.01·J_ref + 1e-6": {
            "verdict": "PASS" if all(c["J_check"] for c in cases) else "MISS",
            "detail": f"{sum(c['J_check'] for c in cases)}/{len(cases)} cases"},
    }
    if "scale" in res and "error" not in res["scale"]:
        r = res["scale"]["per_step_ratio_big_small"]
        res["targets"]["5M-point cloud: per-step time ≈ small cloud"] = {
            "verdict": "PASS" if r < 2.0 else "MISS", "detail": f"per-step ratio {r:.2f}"}
    md = markdown(res, cmd)
    print(md)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1, default=float))
    mdp = Path(a.md)
    mdp.write_text("# Planner benchmarks\n\n" + md)
    log(f"wrote {a.md} and {a.json}")


if __name__ == "__main__":
    main()
