"""Latency statistics in constant memory: a log-spaced histogram of durations.

:class:`Latency` keeps counts in 400 bins from 1 us to 100 s (about 3 % wide), so the
quantiles of a stream of any length are read to that resolution while the memory stays
fixed (a ten-minute stream has ~120 000 IMU samples).
"""
from __future__ import annotations

import time
from bisect import bisect_right

import numpy as np

__all__ = ["Latency", "StepTimes"]

_LO_S, _HI_S, _NBINS = 1e-6, 1e2, 400
_EDGES = np.geomspace(_LO_S, _HI_S, _NBINS + 1)
_EDGES_LIST = _EDGES.tolist()     # bisect on a list: the per-sample cost of timing a step stays ~1 us


class Latency:
    """Durations (s) in a fixed histogram; :meth:`quantile` and :meth:`summary` in ms."""

    def __init__(self):
        self.counts = np.zeros(_NBINS + 2, np.int64)   # under, bins, over
        self.n = 0
        self.total_s = 0.0
        self.max_s = 0.0

    def add(self, d_s: float) -> None:
        k = bisect_right(_EDGES_LIST, d_s)       # = np.searchsorted(_EDGES, d_s, side="right")
        self.counts[k] += 1
        self.n += 1
        self.total_s += d_s
        if d_s > self.max_s:
            self.max_s = d_s

    def quantile(self, q: float) -> float:
        """The ``q`` quantile (0..1), s: the geometric centre of its bin (NaN when empty)."""
        if self.n == 0:
            return float("nan")
        c = np.cumsum(self.counts)
        k = int(np.searchsorted(c, q * self.n, side="left"))
        if k == 0:
            return _LO_S
        if k > _NBINS:
            return self.max_s
        return float(np.sqrt(_EDGES[k - 1] * _EDGES[k]))

    def summary(self) -> dict:
        """``{"n", "p50_ms", "p99_ms", "mean_ms", "max_ms"}``."""
        f = lambda s: round(1e3 * s, 4) if np.isfinite(s) else None   # noqa: E731
        return {"n": int(self.n), "p50_ms": f(self.quantile(0.5)), "p99_ms": f(self.quantile(0.99)),
                "mean_ms": f(self.total_s / self.n) if self.n else None, "max_ms": f(self.max_s)}


class StepTimes:
    """Wall time (``time.perf_counter``) and this thread's CPU time (``time.thread_time``)
    of named steps, each in a :class:`Latency`.

    The wall time is what the loop lives through (on a shared machine it includes the time
    the process waited for a core); the CPU time is the step's own cost.
    """

    def __init__(self, names=()):
        self.wall = {k: Latency() for k in names}
        self.cpu = {k: Latency() for k in names}

    @staticmethod
    def start():
        return time.perf_counter(), time.thread_time()

    def stop(self, name: str, token) -> None:
        w, c = token
        if name not in self.wall:
            self.wall[name], self.cpu[name] = Latency(), Latency()
        self.wall[name].add(time.perf_counter() - w)
        self.cpu[name].add(max(time.thread_time() - c, 0.0))
