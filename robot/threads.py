"""Torch on one intra-op thread for the robot's small tensors."""

from __future__ import annotations


class one_thread:
    """Context manager (and decorator) running torch on one intra-op thread, restoring the count after.

    The robot's tensors are small (a few hundred to a few thousand 3x3 and 5x7 products): torch's
    thread pool costs more than it gains, and on a loaded machine far more (the TCP pose and Jacobian
    of 240 postures, :mod:`jaxplan.robot.kin`: hundreds of times slower on two busy threads than on
    one). The results are the same."""

    def __enter__(self):
        import torch  # here: the modules that use the decorator import torch only when they run

        self._n = torch.get_num_threads()
        torch.set_num_threads(1)
        return self

    def __exit__(self, *exc):
        import torch

        torch.set_num_threads(self._n)
        return False

    def __call__(self, fn):
        import functools

        @functools.wraps(fn)
        def wrapped(*a, **k):
            with one_thread():
                return fn(*a, **k)
        return wrapped
