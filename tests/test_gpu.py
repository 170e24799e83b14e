"""CPU and GPU give the same paths (issue 17): skipped where JAX sees no GPU (install the ``gpu`` extra)."""

import jax
import numpy as np
import pytest

from jaxplan import patterns, planner, surfaces

try:
    GPUS = jax.devices("gpu")
except RuntimeError:
    GPUS = []

pytestmark = pytest.mark.skipif(not GPUS, reason="no GPU visible to JAX")


def _walk_on(device, index, args):
    with jax.default_device(device):
        grid = jax.device_put(index.grid, device)
        moved = planner.SurfaceIndex(cloud=index.cloud, grid=grid, cap=index.cap, origin=index.origin,
                                     cell=index.cell, up=index.up)
        res = planner.walk(moved, *args[:5], restart=args[5])
    return res


def test_cpu_and_gpu_walks_agree_within_1e5_mm():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_planner

    cloud = surfaces.semi_ellipsoid()
    # Eq. 5's step: float32 roundings that differ between compilations move waypoints by ~5e-6 mm
    # here, by up to 3e-4 mm at stp 0.5 (where many steps sit near the ROI levels' thresholds)
    stp = planner.auto_stp(cloud.density())
    index = planner.as_index(cloud, stp, planner.roi_length(planner.SurfaceQuery.of(cloud).density))
    for uv in (patterns.zigzag(1.5, 11.0, 11.0), patterns.square_spiral(1.5, 3)):
        args = bench_planner.walk_inputs(index, uv, stp)
        cpu = _walk_on(jax.devices("cpu")[0], index, args)
        gpu = _walk_on(GPUS[0], index, args)
        assert cpu.valid.sum() > 20  # the walk really ran
        np.testing.assert_array_equal(cpu.valid, gpu.valid)
        np.testing.assert_array_equal(cpu.segment, gpu.segment)
        assert np.abs(cpu.points[cpu.valid] - gpu.points[gpu.valid]).max() <= 1e-5
