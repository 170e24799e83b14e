"""Waypoints per second on whatever JAX device is present (issue 17, target 4): 1, 16, 256 and
4,096 passes in one call (``bench_throughput.measure``: ``map_path`` with host stages, and the
batched walk alone). On this 2-core CPU the default stops at 256 (4,096 passes take minutes);
on a GPU (``pip install -e .[gpu]``) run ``--batches 1,16,256,4096``.

    python benchmarks/bench_device.py [--batches 1,16,256] [--json out.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_throughput  # noqa: E402
import jax  # noqa: E402

if __name__ == "__main__":
    print("device:", jax.devices()[0], flush=True)
    bench_throughput.main(default="1,16,256,4096" if jax.default_backend() == "gpu" else "1,16,256")
