"""Results shared by the passes of one :func:`~legtrack.fusion.run_fusion` call.

A fusion-mode call runs the IMU-only mode inside itself (the chain of the chain depths and
of the camera-pose estimate) and may run a first fusion pass (``camera_depth_prepass``);
these passes compute some things on exactly the same inputs: the split filter of each IMU
and measurement 1's directions from it, the knee constraint's inputs, each segment's initial
orientation, the camera centroids' undistortion. Inside :func:`scope` (``run_fusion`` opens one around
its passes) :func:`reuse` returns what an earlier pass computed from equal inputs instead
of computing it again; outside a scope it always computes. Array inputs are compared by a
digest of their bytes, shape and dtype (SHA-256: no copy of an input is kept), so
a reused result is the one the computation would give. The results themselves are kept until
the outermost scope ends: a scope must not outlive one call.
"""
from __future__ import annotations

import hashlib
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


def _key(a):
    """What an input is compared by: an array's dtype, shape and the digest of its bytes
    (C order); any other item itself (compared by identity or ``==``)."""
    if isinstance(a, np.ndarray):
        # SHA-256 (hardware-accelerated on current CPUs: ~2x the speed of BLAKE2b here)
        h = hashlib.sha256(np.ascontiguousarray(a).view(np.uint8).reshape(-1) if a.size else b"")
        return ("array", a.dtype.str, a.shape, h.digest())
    return a


class ByIdentity:
    """An input compared by the identity of the object it holds (which it keeps alive, so no
    later object can take its ``id`` while the scope keeps the key)."""

    __slots__ = ("obj",)

    def __init__(self, obj):
        self.obj = obj

    def __eq__(self, other) -> bool:
        return isinstance(other, ByIdentity) and other.obj is self.obj

    __hash__ = None


def _same(a, b) -> bool:
    return a is b or a == b


def reuse(kind: str, inputs: tuple, compute):
    """``compute()``, or the result an earlier pass of the scope got for ``kind`` from equal
    ``inputs`` (arrays by the digest of their bytes, shape and dtype, other items by identity
    or ``==``). The result is shared: callers must not modify it."""
    shared = _SHARED.get()
    if shared is None:
        return compute()
    seen = shared.setdefault(kind, [])
    keys = tuple(_key(a) for a in inputs)
    for kept, result in seen:
        if len(kept) == len(keys) and all(_same(a, b) for a, b in zip(kept, keys)):
            return result
    result = compute()
    seen.append((keys, result))
    return result
