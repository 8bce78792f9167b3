"""numba decorators of the kernels' inner functions (private).

numba compiles every jitted function with two wrappers besides its own code: the CPython
wrapper (unboxing each argument from Python objects, boxing the result: for a helper with many
array arguments, as much code as a small kernel) and a C-ABI wrapper. A helper that only other
kernels call needs neither: a kernel calls the helper's own code, and the compiled kernel
(cached) contains its callees. :func:`inner` compiles without the two (9 % less compiled code,
a few per cent of the warm-up's compile CPU: docs/benchmarks.md, "The compile"), the code of
the function itself unchanged; calling such a helper from Python raises ``TypeError`` (numba
would jump to the missing wrapper), and :func:`from_python` gives the tests and benchmarks a
Python-callable form of it (a compiled trampoline, not cached: numba does not cache closures).
"""
from __future__ import annotations

import functools

from numba import njit
from numba.core import config
from numba.core.registry import CPUDispatcher


class _InnerDispatcher(CPUDispatcher):
    """A dispatcher compiled without the CPython and C wrappers: callable from kernels only."""

    def __call__(self, *args, **kwargs):
        raise TypeError(f"{self.py_func.__module__}.{self.py_func.__qualname__} is compiled for other kernels "
                        "only (no Python wrapper): call legtrack._jit.from_python(f)(...) instead")


def inner(**options):
    """``njit(cache=True, **options)`` without the Python and C wrappers (module doc).

    Parameters
    ----------
    **options
        numba target options (``fastmath``, ``error_model``, ``nogil``...), as for ``njit``.

    Returns
    -------
    callable
        The decorator.
    """
    targetoptions = {"nopython": True, "boundscheck": None, **options,
                     "no_cpython_wrapper": True, "no_cfunc_wrapper": True}

    def decorate(fn):
        if config.DISABLE_JIT:
            return fn
        disp = _InnerDispatcher(py_func=fn, locals={}, targetoptions=targetoptions)
        disp.enable_caching()
        return disp

    return decorate


@functools.lru_cache(maxsize=None)
def from_python(fn):
    """A Python-callable form of a kernel function: ``fn`` itself when it has its Python wrapper
    (or numba is disabled), else a compiled trampoline calling it with the same arguments
    (arrays by reference: in-place outputs are written as by a kernel)."""
    if not isinstance(fn, _InnerDispatcher):
        return fn

    def call(*args):
        return fn(*args)

    return njit(call)
