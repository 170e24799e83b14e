"""XLA:CPU options the ``jaxplan`` command sets for its process, before JAX starts its backend (no JAX import here).

**One kernel per walk.** XLA:CPU runs a ``while_loop`` op by op on its thread pool: for a
single pass of the walk (:func:`jaxplan.planner.walk_chunk` with ``batched=False``, about 180
small kernels per step) handing each op to a pool thread costs more than the arithmetic
(the thread pool's queues, the thunk executor and the kernel's futex wake-ups; BENCHMARKS.md,
issue 17). XLA:CPU compiles a loop into one kernel, run on the calling thread, when it has
no op it cannot inline (library calls, custom calls, YNNPACK fusions, scatters) and moves
fewer bytes per call than ``xla_cpu_small_while_loop_byte_threshold`` (1 KiB by default in
jaxlib 0.7-0.11): :data:`FLAGS` raises that threshold, and the walk's single pass is written
without such ops (:func:`kernels.quadric.solve_spd`, :func:`kernels.walk.pack`), so it runs as
one kernel. With the option in effect a batch of passes is walked as single passes on a thread per core
(:func:`jaxplan.planner.passes_apart`); a batched (``vmap``) walk, what a GPU and a process without the
option run, keeps the LAPACK solve (``inline`` off), so on a CPU it stays on the thread pool, where its
rows run in parallel (``tests/test_planner.py::test_one_kernel_walk_is_the_op_by_op_walk``).

The option is a backend option, read once per process when JAX starts its CPU backend. A library
does not change its host's process: ``import jaxplan`` leaves ``XLA_FLAGS`` alone, and a program that
imports jaxplan walks op by op unless it starts Python with :data:`FLAGS` in ``XLA_FLAGS`` itself (or
calls :func:`configure` before its first JAX array). The command-line entry (:func:`jaxplan.cli.main.run`, the
``jaxplan`` script and ``python -m jaxplan``) calls :func:`configure` first thing; the experiment workers it
starts (Ray tasks) inherit ``XLA_FLAGS`` from it (:class:`jaxplan.experiments.runner.RayBackend`), and
:func:`in_effect` tells them so. :func:`configure` appends :data:`FLAGS` to ``XLA_FLAGS`` unless

* the user's ``XLA_FLAGS`` already sets ``xla_backend_extra_options`` (theirs is kept),
* ``JAXPLAN_XLA_FLAGS=off``, or
* JAX's backend is already running (an array was made before :func:`configure`): then
  nothing changes and the walk runs op by op, with the same results to float32 rounding.

It changes speed, not arithmetic, for other while loops of the process (a loop compiled into
one kernel may contract a product and a sum into one FMA where the op-by-op loop did not:
float32 results differ in the last bits).
"""

from __future__ import annotations

import os
import sys

#: Appended to ``XLA_FLAGS`` (see the module doc).
FLAGS = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"

#: Whether :func:`configure` put :data:`FLAGS` in effect for this process (or found them set already).
applied = False


def in_effect() -> bool:
    """Whether this process's ``XLA_FLAGS`` carries :data:`FLAGS`: set by :func:`configure`, by the user, or
    inherited from a parent ``jaxplan`` command (an experiment worker). Read by :mod:`jaxplan.planner` when it
    chooses how to walk; the flags act only when they were there when JAX started its backend, which
    :func:`configure` checks and a user who sets them before starting Python ensures."""
    return applied or FLAGS in os.environ.get("XLA_FLAGS", "")


def _backend_started() -> bool:
    bridge = sys.modules.get("jax._src.xla_bridge")
    return bool(bridge is not None and getattr(bridge, "_backends", None))


def configure() -> bool:
    """Append :data:`FLAGS` to ``XLA_FLAGS`` where the module doc allows; returns whether they are in effect."""
    global applied
    flags = os.environ.get("XLA_FLAGS", "")
    if FLAGS in flags:  # set already (by a parent process: experiment workers inherit XLA_FLAGS)
        applied = True
        return True
    if (os.environ.get("JAXPLAN_XLA_FLAGS", "on").strip().lower() in ("off", "0", "no", "false")
            or "xla_backend_extra_options" in flags or _backend_started()):
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {FLAGS}".strip()
    applied = True
    return True
