"""numba's compile time per kernel for the warm-up's track scope, in one process.

A fresh ``NUMBA_CACHE_DIR`` (a temporary folder), a 2 s simulated running session (video
included, as ``legtrack warmup``) tracked in every mode with both presets; every
"numba:compile" event is timed in CPU time of the compiling thread (``time.thread_time``,
less sensitive to other jobs than wall time), exclusive of the compiles nested in it (a
callee is counted where it was compiled first) and inclusive. Prints every compiled
function, the kernels with more than one signature, and the per-kernel table of
docs/benchmarks.md ("First run").

With ``--units``: the warm-up's units (``legtrack.cli.warmup.UNITS``) one after the other on
the same session, each unit's compile CPU seconds and the kernels it compiled, then the
session tracked with both presets (which should compile nothing more): the figures of
``UNIT_COST_S``, the input of the warm-up's assignment.

Usage: ``python bench/compile_profile.py [--units] [--json OUT]``
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import tempfile
import time
import warnings
from collections import defaultdict
from pathlib import Path

#: Table rows: the kernels (with their callees) a first run compiles.
GROUPS = {
    "fusion EKF (`fusion._kernel._run`)": ["legtrack.fusion._kernel._run"],
    "blob measurement (`camera.detect._measure_blob`, `_block_means_4`)":
        ["legtrack.camera.detect._measure_blob", "legtrack.camera.detect._block_means_4"],
    "depth solve (`camera.depth._solve_kernel`)": ["legtrack.camera.depth._solve_kernel"],
    "identification (`camera.identify._assign_kernel`)": ["legtrack.camera.identify._assign_kernel"],
    "split filter (`imu.split._split_kernel`)": ["legtrack.imu.split._split_kernel"],
    "hip kernels (`fusion._hip_kernel`)": [f"legtrack.fusion._hip_kernel.{k}" for k in
                                           ("_smooth", "_gls_hips", "_refine_deltas", "_interp_rows", "_slerp_rows")],
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, help="write the per-function times here")
    ap.add_argument("--units", action="store_true", help="the warm-up's units, each on its own, then both presets")
    args = ap.parse_args(argv)
    os.environ["NUMBA_CACHE_DIR"] = tempfile.mkdtemp(prefix="legtrack-compile-profile-")
    os.environ["LEGTRACK_NO_WARMUP"] = "1"
    warnings.simplefilter("ignore")
    from numba.core import event
    from numba.core.registry import CPUDispatcher

    stack, excl, incl = [], defaultdict(float), defaultdict(float)

    class Timer(event.Listener):
        def on_start(self, ev):
            stack.append([ev.data["dispatcher"], time.thread_time(), 0.0])

        def on_end(self, ev):
            disp, t0, nested = stack.pop()
            dt = time.thread_time() - t0
            name = f"{disp.py_func.__module__}.{disp.py_func.__qualname__}"
            incl[name] += dt
            excl[name] += dt - nested
            if stack:
                stack[-1][2] += dt

    event.register("numba:compile", Timer())
    from legtrack.pipeline import track
    from legtrack.simulate import simulate_session
    tmp = Path(tempfile.mkdtemp(prefix="legtrack-compile-profile-"))
    session = simulate_session(tmp / "session", scenario="run", seed=0, duration_s=2.0, realism="lab", static_s=1.0,
                               render_video=True, variety="fixed")
    if args.units:
        return _units(session, tmp, excl, incl, track)
    for preset in ("default", "paper"):
        track(session, tmp / f"results_{preset}", modes=("imu", "camera", "fusion"), preset=preset, progress=False)
    total = sum(excl.values())
    for k, v in sorted(excl.items(), key=lambda kv: -kv[1]):
        print(f"{v:7.2f} s excl {incl[k]:7.2f} s incl  {k}")
    for o in gc.get_objects():
        if isinstance(o, CPUDispatcher) and len(o.signatures) > 1:
            print(f"more than one signature: {o.py_func.__module__}.{o.py_func.__qualname__}: {o.signatures}")
    print(f"\ncompiled in {total:.1f} s of CPU\n\n| kernel (with its callees) | CPU s (share) |\n|---|---|")
    for g, ks in GROUPS.items():
        v = sum(incl.get(k, 0.0) for k in ks)
        print(f"| {g} | {v:.1f} ({100 * v / total:.0f} %) |")
    if args.json:
        args.json.write_text(json.dumps({"excl": excl, "incl": incl}, indent=1) + "\n")
    return 0


def _units(session, tmp, excl, incl, track) -> int:
    """The ``--units`` table: per unit its compile CPU (the sum of the exclusive times of what
    it compiled) and its largest kernels (callees included); then what tracking with both
    presets still compiles (nothing, when the units cover the commands)."""
    from legtrack.cli.warmup import UNIT_COST_S, UNITS, run_unit

    print("| unit | compile CPU s | largest kernels (CPU s, callees included) | `UNIT_COST_S` |\n|---|---|---|---|")
    for name in list(UNITS) + ["tracking, both presets"]:
        before_excl, before_incl = dict(excl), dict(incl)
        if name in UNITS:
            run_unit(name, session)
        else:
            for preset in ("default", "paper"):
                track(session, tmp / f"results_{preset}", modes=("imu", "camera", "fusion"), preset=preset,
                      progress=False)
        total = sum(v - before_excl.get(k, 0.0) for k, v in excl.items())
        new = {k: v - before_incl.get(k, 0.0) for k, v in incl.items() if v - before_incl.get(k, 0.0) > 0.05}
        shown = ", ".join(f"`{k.replace('legtrack.', '')}` {v:.1f}" for k, v in sorted(new.items(), key=lambda kv: -kv[1])[:4])
        print(f"| {name} | {total:.1f} | {shown or '-'} | {UNIT_COST_S.get(name, '-')} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
