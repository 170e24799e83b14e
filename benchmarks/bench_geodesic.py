"""Conformal vs geodesic walk vs potpourri3d's GeodesicTracer, against exact geodesic polygons (issue 15).

    .venv/bin/python benchmarks/bench_geodesic.py

Surfaces: the cosine surface and the semi-ellipsoid at 80 points/mm², a square spiral
(pitch 1.5 mm, 3 turns), stp 0.5 and 0.25 mm. The exact polygon is integrated by
``tests/geodesic_reference.py`` (solve_ivp on the graph's geodesic equations) from the
same start and heading, turning by the planar angle about the normal at each corner.
potpourri3d traces each straight run on a Delaunay (xy) mesh of the same cloud, from the
face holding the previous run's end, its heading the last traced segment turned by the
planar angle about the face normal; its waypoints are the trace resampled every stp of arc.
Reported (mm, rad, s): max relative chord error to stp, max corner deviation (3-D chord
angle vs planar angle), max and final distance to the exact polygon's waypoints, time per
path (warm: compile excluded for the JAX walks; the mesh build excluded for potpourri3d).
Writes benchmarks/geodesic.md.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

import potpourri3d as pp3d  # noqa: E402
from scipy.spatial import Delaunay, cKDTree  # noqa: E402

import jaxplan  # noqa: E402
from jaxplan import patterns, surfaces  # noqa: E402

from geodesic_reference import cosine_graph, ellipsoid_graph, geodesic_polygon  # noqa: E402


def _angles(points, planar_turns, source, segment):
    """Max |3-D angle at each corner waypoint - planar angle| (rad), within segments."""
    dev = []
    for k in range(1, len(points) - 1):
        t = planar_turns[source[k]]
        if abs(t) < 1e-6 or segment[k - 1] != segment[k + 1]:
            continue
        a, b = points[k - 1] - points[k], points[k + 1] - points[k]
        ang = np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))
        dev.append(abs(ang - (np.pi - abs(t))))
    return max(dev) if dev else 0.0


class MeshTracer:
    """potpourri3d's GeodesicTracer on a Delaunay mesh of a graph-like cloud."""

    total_resumes = 0

    def __init__(self, cloud):
        self.V = np.ascontiguousarray(cloud.points, np.float64)
        self.F = np.ascontiguousarray(Delaunay(self.V[:, :2]).simplices, np.int64)
        self.tracer = pp3d.GeodesicTracer(self.V, self.F)
        tri = self.V[self.F]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n *= np.sign(n[:, 2:3])
        self.fn = n / np.linalg.norm(n, axis=1, keepdims=True)
        self.tree = cKDTree(tri.mean(axis=1))
        self.resumes = 0

    def locate(self, p):
        """(face, barycentric) of the face holding ``p`` (xy containment among nearby faces)."""
        _, cand = self.tree.query(p, k=16)
        best = None
        for f in cand:
            a, b, c = self.V[self.F[f]]
            m = np.array([b[:2] - a[:2], c[:2] - a[:2]]).T
            l1, l2 = np.linalg.solve(m, p[:2] - a[:2])
            bary = np.array([1 - l1 - l2, l1, l2])
            score = -bary.min()
            if best is None or score < best[0]:
                best = (score, f, np.clip(bary, 0, 1) / np.clip(bary, 0, 1).sum())
        return best[1], best[2]

    def trace(self, face, bary, heading, length):
        """One geodesic of ``length`` mm; where the tracer stops short (it can at a vertex), it
        resumes from where it stopped, along its last segment (counted in the report)."""
        pts = [self.tracer.trace_geodesic_from_face(int(face), bary, heading / np.linalg.norm(heading) * length)]
        for _ in range(8):
            done = float(np.sum([np.linalg.norm(np.diff(t, axis=0), axis=1).sum() for t in pts]))
            if done >= length - 1e-9:
                break
            self.resumes += 1
            MeshTracer.total_resumes += 1
            t = pts[-1]
            seg = np.linalg.norm(np.diff(t, axis=0), axis=1)
            tail = np.flatnonzero(seg > 1e-9)
            h = t[tail[-1] + 1] - t[tail[-1]] if len(tail) else heading
            f, b = self.locate(t[-1])
            n = self.fn[f]
            h = h - (h @ n) * n
            pts.append(self.tracer.trace_geodesic_from_face(int(f), b, h / np.linalg.norm(h) * (length - done))[1:])
        return np.concatenate(pts)

    def path(self, start, d0, planar, steps, turns, stp):
        face, bary = self.locate(start)
        heading = d0
        out = [start]
        j = 0
        while j < len(steps):
            k = j + 1
            while k < len(steps) and abs(turns[k]) < 1e-9:
                k += 1
            if j > 0:
                n = self.fn[face]
                t = heading - (heading @ n) * n
                t /= np.linalg.norm(t)
                heading = np.cos(turns[j]) * t + np.sin(turns[j]) * np.cross(n, t)
            length = float(np.sum(steps[j:k]))
            trace = self.trace(face, bary, heading, length)
            seg = np.linalg.norm(np.diff(trace, axis=0), axis=1)
            s = np.r_[0.0, np.cumsum(seg)]
            want = np.cumsum(steps[j:k])
            out.extend(np.array([np.interp(want, s, trace[:, i]) for i in range(3)]).T)
            last = trace[-1]
            tail = np.flatnonzero(seg > 1e-9)
            heading = trace[tail[-1] + 1] - trace[tail[-1]]
            face, bary = self.locate(last)
            j = k
        return np.array(out)


def main():
    rows = []
    uv = patterns.square_spiral(1.5, 3)
    for name, cloud, graph in (("cosine", surfaces.cosine_surface(density=80.0, seed=0), cosine_graph()),
                               ("semi-ellipsoid", surfaces.semi_ellipsoid(density=80.0, seed=0), ellipsoid_graph())):
        mesh = MeshTracer(cloud)
        for stp in (0.5, 0.25):
            for method in ("conformal", "geodesic", "potpourri3d"):
                if method == "potpourri3d":
                    planar, steps, turns = patterns.resample(uv, stp)
                    p0 = jaxplan.project_vertical(cloud, planar[:1])[0][0]
                    d0 = np.r_[planar[1] - planar[0], 0.0]
                    t0 = time.perf_counter()
                    pts = mesh.path(p0, d0, planar, steps, turns, stp)
                    dt = time.perf_counter() - t0
                    src = np.arange(len(pts))
                    segs, segment = 1, np.zeros(len(pts), int)
                else:
                    jaxplan.map_path(cloud, uv, stp=stp, method=method)  # compile
                    t0 = time.perf_counter()
                    p = jaxplan.map_path(cloud, uv, stp=stp, method=method)
                    dt = time.perf_counter() - t0
                    pts, planar, steps, turns, src, segs = p.points, p.planar, p.steps, p.turns, p.source, p.n_segments
                    segment = p.segment
                ref = geodesic_polygon(graph, planar, steps, turns)
                dev = np.linalg.norm(pts - ref[src], axis=1)
                chords = np.linalg.norm(np.diff(pts, axis=0), axis=1)
                same = np.diff(segment) == 0
                step_err = np.max(np.abs(chords / steps[src[:-1]] - 1)[same])
                rows.append((name, stp, method, segs, step_err, _angles(pts, turns, src, segment), dev.max(), dev[-1], dt))
                print(*rows[-1], flush=True)
    lines = ["| surface | stp (mm) | method | segments | max step error (rel) | max corner dev (rad) | "
             "max dist. to exact polygon (mm) | final dist. (mm) | time / path (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]:.1e} | {r[5]:.4f} | {r[6]:.4f} | {r[7]:.4f} | "
                     f"{r[8]:.3f} |")
    lines.append(f"\npotpourri3d traces resumed after stopping short: {MeshTracer.total_resumes}")
    (HERE / "geodesic.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
