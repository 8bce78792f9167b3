"""Results shared by the passes of one :func:`~legtrack.fusion.run_fusion` call.

A fusion-mode call runs the IMU-only mode inside itself (the chain of the chain depths and
of the camera-pose estimate) and may run a first fusion pass (``camera_depth_prepass``);
these passes compute some things on exactly the same inputs: the split filter of each IMU,
the camera centroids' undistortion. Inside :func:`scope` (``run_fusion`` opens one around
its passes) :func:`reuse` returns what an earlier pass computed from equal inputs instead
of computing it again; outside a scope it always computes. Inputs are compared by value
(a copy of them is kept), so a reused result is the one the computation would give.
Everything is dropped when the outermost scope ends.
"""
from __future__ import annotations

from contextlib import contextmanager
from contextvars import ContextVar

import numpy as np

__all__ = ["scope", "reuse"]

_SHARED: ContextVar = ContextVar("legtrack_fusion_shared", default=None)


@contextmanager
def scope():
    """Open a sharing scope (nested scopes share the outermost one's results)."""
    if _SHARED.get() is not None:
        yield
        return
    token = _SHARED.set({})
    try:
        yield
    finally:
        _SHARED.reset(token)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc")
    return a is b or a == b


def _kept(a):
    return np.array(a, copy=True) if isinstance(a, np.ndarray) else a


def reuse(kind: str, inputs: tuple, compute):
    """``compute()``, or the result an earlier pass of the scope got for ``kind`` from equal
    ``inputs`` (arrays compared by value, other items by identity or ``==``). The result
    is shared: callers must not modify it."""
    shared = _SHARED.get()
    if shared is None:
        return compute()
    seen = shared.setdefault(kind, [])
    for kept, result in seen:
        if len(kept) == len(inputs) and all(_same(a, b) for a, b in zip(kept, inputs)):
            return result
    result = compute()
    seen.append((tuple(_kept(a) for a in inputs), result))
    return result
