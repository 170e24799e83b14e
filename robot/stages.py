"""Seconds of the robot export's stages, for ``report.json``'s ``check_time_s``."""

from __future__ import annotations

import time


class Laps:
    """A stopwatch: each call returns the seconds since the previous call (or since it was made)."""

    def __init__(self):
        self.start = self.last = time.perf_counter()

    def __call__(self) -> float:
        now = time.perf_counter()
        dt, self.last = now - self.last, now
        return dt

    def total(self) -> float:
        """Seconds since the stopwatch was made."""
        return time.perf_counter() - self.start


def stage_times(t_resample, t_tilt, t_rounds, t_travel, t_coll, t_timing, total) -> dict:
    """``report.json``'s ``check_time_s`` (seconds of :func:`~jaxplan.robot.api.export_toolpath`'s stages): ``collision`` (the clearing
    tilt and the final clearance check together) and ``travel_ik`` as before, and the breakdown: ``resample``
    (resampled and placed), ``tilt`` (the clearing tilt), ``ik`` (the first round's path IK, the stand-off and the
    cones with it), ``refine_rounds`` (each refined round's), ``travel_ik``, ``clearance`` (the final check),
    ``timing`` (toppra and the feeds), ``other`` (the rest: the report's metadata) and ``total``."""
    parts = {"resample": t_resample, "tilt": t_tilt, "ik": t_rounds[0] - t_tilt, "refine_rounds": sum(t_rounds[1:]),
             "travel_ik": t_travel, "clearance": t_coll, "timing": t_timing}
    out = {"collision": round(t_tilt + t_coll, 3), **{k: round(v, 3) for k, v in parts.items()}}
    out["refine_rounds"] = [round(v, 3) for v in t_rounds[1:]]
    out["other"] = round(max(total - sum(parts.values()), 0.0), 3)
    out["total"] = round(total, 3)
    return out
