"""Event scheduling of the batch filter: one time-ordered list of everything that happens.

Each IMU sample, the knee constraint at the thigh sample times, each camera frame and the
output rows that no sample writes become one event (:class:`Events`); at equal times the
order is thigh, shank, knee, camera, output (the event types ``EV_*`` of
:mod:`legtrack.fusion.layout`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


__all__ = ["Events", "schedule_events"]


@dataclass
class Events:
    """``E`` events in time order: ``t`` (E,) s, ``type`` (E,) ``EV_*``, ``idx`` (E,) the
    sample / frame index within its source, ``row`` (E,) the output row the event writes
    after it (-1: none)."""

    t: np.ndarray
    type: np.ndarray
    idx: np.ndarray
    row: np.ndarray


def schedule_events(times: list, extra: list, t_rows=None) -> Events:
    """The events of the IMU samples ``times`` (per segment sample times, event type = the
    segment index) and of ``extra``, a list of ``(type, times)``.

    ``t_rows`` (sorted): the output times (default the first segment's samples); an event
    at exactly such a time writes that output row (after every event at that time).
    """
    ts, ty, ix = [], [], []
    for s, t in enumerate(times):
        ts.append(t)
        ty.append(np.full(t.shape[0], s, np.int64))
        ix.append(np.arange(t.shape[0], dtype=np.int64))
    for typ, t in extra:
        ts.append(t)
        ty.append(np.full(t.shape[0], typ, np.int64))
        ix.append(np.arange(t.shape[0], dtype=np.int64))
    t = np.concatenate(ts)
    ty = np.concatenate(ty)
    ix = np.concatenate(ix)
    order = np.lexsort((ty, t))
    t, ty, ix = t[order], ty[order], ix[order]
    t0 = times[0] if t_rows is None else np.asarray(t_rows, float)
    j = np.searchsorted(t0, t)
    jc = np.clip(j, 0, max(t0.shape[0] - 1, 0))
    row = np.where(t0[jc] == t, jc, -1).astype(np.int64) if t0.shape[0] else np.full(t.shape[0], -1, np.int64)
    return Events(np.ascontiguousarray(t, float), ty, ix, row)
