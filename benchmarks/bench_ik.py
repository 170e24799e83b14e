"""Benchmark: batched IK over 10,000 waypoints on CPU (jaxplan.robot).

    .venv/bin/python benchmarks/bench_ik.py [--n 10000] [--threads 2]

Path: a raster over a 100 x 100 mm sphere cap with analytic
normals (R = 150 mm), default placement (centroid at (600, 0, 200) mm, mean normal up),
shipped KUKA iiwa 14, default 120 mm needle TCP, 10 deg cone. Reports

* ``solve_path`` (seed by random restarts + one batched DLS solve of all
  waypoints from that seed + cone relaxation + warm-start sweeps): wall time,
  fraction converged (0.05 mm, 0.05 deg), iterations;
* a cold batched ``solve_ik`` from one common posture (no seed search);
* ``check_path`` (everything ``jaxplan robot check`` computes).
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import numpy as np
import torch

from jaxplan.robot.arm import load_arm
from jaxplan.robot.check import check_path
from jaxplan.robot.ik import solve_ik, solve_path
from jaxplan.robot.orientation import nozzle_directions
from jaxplan.robot.placement import default_placement, place_path
from jaxplan.robot.tcp import default_tcp
from jaxplan.toolpath import make_toolpath as make_path


def raster(n: int, R: float = 150.0, half: float = 50.0):
    lines = int(round(math.sqrt(n)))
    per = int(math.ceil(n / lines))
    P, N, S = [], [], []
    for j, y in enumerate(np.linspace(-half, half, lines)):
        xs = np.linspace(-half, half, per)
        for x in (xs[::-1] if j % 2 else xs):
            z = math.sqrt(R * R - x * x - y * y)
            P.append([x, y, z - R])
            N.append([x / R, y / R, z / R])
            S.append(j)
    return make_path(np.array(P)[:n], np.array(N)[:n], np.array(S)[:n])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: leave default)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    arm, tcp = load_arm(), default_tcp()
    path = raster(a.n)
    pb = place_path(path, default_placement(path))
    D = nozzle_directions(pb, 10.0)
    print(f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads, N = {len(pb)} waypoints")
    solve_ik(arm, tcp, pb.points[:64], D[:64], np.radians([0, 40, 0, -85, 0, 55, 0]), max_iter=5)  # warm-up
    t = time.perf_counter()
    pik = solve_path(arm, tcp, pb.points, D, math.radians(10), stroke=pb.stroke, normals=pb.normals)
    dt = time.perf_counter() - t
    r = pik.result
    print(f"solve_path: {dt:.2f} s, converged {r.converged.mean():.4f}, max position error "
          f"{r.position_error_mm.max():.4f} mm")
    t = time.perf_counter()
    cold = solve_ik(arm, tcp, pb.points, D, pik.seed, max_iter=100)
    dt2 = time.perf_counter() - t
    print(f"solve_ik (one batch from the seed, {cold.iterations} iterations): {dt2:.2f} s, "
          f"converged {cold.converged.mean():.4f}, {1e3 * dt2 / cold.iterations:.1f} ms/iteration")
    t = time.perf_counter()
    chk = check_path(arm, tcp, pb, cone_deg=10.0)
    dt3 = time.perf_counter() - t
    print(f"check_path: {dt3:.2f} s, reachable {chk.reachable.mean():.4f}, max nozzle angle "
          f"{chk.nozzle_angle_deg.max():.2f} deg, min joint margin {chk.joint_margin_deg.min():.1f} deg")


if __name__ == "__main__":
    main()
