"""Where numba's compile time goes, per warm-up unit: numba's passes, LLVM, per function.

The warm-up's units (``legtrack.cli.warmup.UNITS``; the track scope's by default) one after
the other in this process, on the warm-up's 2 s simulated running session, in a fresh
``NUMBA_CACHE_DIR`` (a temporary folder). Every ``numba:compile``, ``numba:run_pass`` and
``numba:llvm_lock`` event is timed in CPU time of the compiling thread, exclusive of the
events nested in it: per unit the seconds of type inference (``nopython_type_inference``),
lowering to LLVM IR (``native_lowering``), LLVM (``llvm``: optimisation and machine code) and
the other passes, and per function. Prints one line per unit; ``OUT`` (JSON) gets the
per-function figures. Figures of docs/benchmarks.md ("First run": "The compile").

Usage: ``python bench/compile_passes.py OUT [UNIT ...]``
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time
import warnings
from collections import defaultdict
from pathlib import Path


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out_path, units = Path(argv[0]), argv[1:]
    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="legtrack-compile-passes-")
    os.environ["LEGTRACK_NO_WARMUP"] = "1"
    warnings.simplefilter("ignore")
    from numba.core import event

    stack, fn_stack = [], []
    excl = defaultdict(float)           # (function, part) -> CPU s

    class Timer(event.Listener):
        def __init__(self, kind):
            self.kind = kind

        def on_start(self, ev):
            if self.kind == "numba:run_pass":
                part = ev.data["name"].split(" [")[0]
            elif self.kind == "numba:compile":
                f = ev.data["dispatcher"].py_func
                fn_stack.append(f"{f.__module__}.{f.__qualname__}")
                part = "compile"
            else:
                part = "llvm"
            stack.append([part, time.thread_time(), 0.0])

        def on_end(self, ev):
            part, t0, nested = stack.pop()
            dt = time.thread_time() - t0
            excl[(fn_stack[-1] if fn_stack else "?", part)] += dt - nested
            if stack:
                stack[-1][2] += dt
            if part == "compile":
                fn_stack.pop()

    for kind in ("numba:run_pass", "numba:compile", "numba:llvm_lock"):
        event.register(kind, Timer(kind))
    from legtrack.cli.warmup import run_unit, units_of
    from legtrack.simulate import simulate_session
    tmp = Path(tempfile.mkdtemp(prefix="legtrack-compile-passes-"))
    session = simulate_session(tmp / "session", scenario="run", seed=0, duration_s=2.0, realism="lab", static_s=1.0,
                               render_video=True, variety="fixed")
    result = {}
    for unit in units or units_of("track"):
        before = dict(excl)
        run_unit(unit, session)
        new = {k: v - before.get(k, 0.0) for k, v in excl.items() if v - before.get(k, 0.0) > 1e-6}
        parts, fns = defaultdict(float), defaultdict(float)
        for (f, part), v in new.items():
            parts[part] += v
            fns[f] += v
        parts = dict(sorted(parts.items(), key=lambda kv: -kv[1]))
        result[unit] = {"parts": parts, "functions": dict(sorted(fns.items(), key=lambda kv: -kv[1])),
                        "detail": {f"{f} | {part}": v for (f, part), v in new.items()}}
        print(f"{unit}: compile {sum(parts.values()):.1f} s CPU: "
              + ", ".join(f"{k} {v:.1f}" for k, v in list(parts.items())[:5]), flush=True)
    out_path.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
