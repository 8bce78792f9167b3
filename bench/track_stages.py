"""Where a `legtrack track` process's time goes, by stage, and what a warmed camera stage costs.

Runs what ``legtrack track SESSION --out OUT --modes imu,camera,fusion --quiet`` runs, in this
process and in the same order as ``legtrack.cli.main.main`` (parser, warm-up check, the
pipeline's imports, ``track``), with timers around the stages: CPU of the whole process
(``time.process_time``: every thread, the reader thread and FFmpeg's included), CPU of the
calling thread (``time.thread_time``) and wall seconds, the first call of each apart from the
rest. numba's cache loads are timed per kernel (CPU of the loading thread) and reported both
on their own and inside the stage that triggered them. Then, with ``--again N``, the camera
stage (``track_camera`` with the default preset) is run N more times in the same, now warm,
process: the difference between the first and the later runs is what a fresh process pays
that the in-process benchmarks (``bench/stages.py``, ``bench/camera_threads.py``) do not.

Usage (the sources on ``PYTHONPATH``, the kernels cached: ``legtrack warmup --scope track``)::

    PYTHONPATH=src python bench/track_stages.py SESSION OUT [--again 2] [--json FILE]

The results folder ``OUT`` is what ``legtrack track`` writes (the timers change no output).
"""
from __future__ import annotations

import time

T_WALL0 = time.perf_counter()
CPU0 = time.process_time()   # the interpreter's start-up and site imports, before this line

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
from collections import defaultdict  # noqa: E402

#: name -> list of (process CPU s, thread CPU s, wall s), one per call
RECORD: dict = defaultdict(list)
#: kernel -> CPU s of loading it from numba's cache; and the stage open when it loaded
LOADS: dict = defaultdict(float)
LOAD_STAGE: dict = {}
OPEN: list = []
#: seconds from the start of each track_frames to its first frame on the tracking thread
FIRST_FRAME_S: list = []


def _clock():
    """Process CPU, thread CPU, wall, system CPU (s) and minor page faults of the process."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return time.process_time(), time.thread_time(), time.perf_counter(), r.ru_stime, r.ru_minflt


class timed:
    """Context manager and decorator factory: accumulate the three clocks under ``name``."""

    def __init__(self, name):
        self.name = name

    def __enter__(self):
        OPEN.append(self.name)
        self.c0 = _clock()
        return self

    def __exit__(self, *exc):
        c1 = _clock()
        OPEN.pop()
        RECORD[self.name].append(tuple(b - a for a, b in zip(self.c0, c1)))


def wrap(obj, attr, name=None):
    """Replace ``obj.attr`` (a function or method) by a timed one."""
    import functools
    f = getattr(obj, attr)
    name = name or f"{getattr(obj, '__name__', obj)}.{attr}"

    @functools.wraps(f)
    def g(*a, **kw):
        # the thread-time of a call on another thread than the main one is not the stage's
        with timed(name):
            return f(*a, **kw)

    setattr(obj, attr, g)


def _patch_numba_loads():
    from numba.core import caching
    orig = caching.Cache.load_overload

    def load(self, sig, target_context):
        t0 = time.thread_time()
        try:
            return orig(self, sig, target_context)
        finally:
            f = self._py_func
            key = f"{f.__module__}.{f.__qualname__}"
            LOADS[key] += time.thread_time() - t0
            LOAD_STAGE.setdefault(key, OPEN[-1] if OPEN else "?")

    caching.Cache.load_overload = load


def _patch_stages():
    import legtrack.camera.track as ct
    import legtrack.fusion.batch as fb
    import legtrack.pipeline as pl
    from legtrack.fusion.results import FusionResult
    import legtrack.kinematics.opensim as ko
    for name in ("read_session", "session_hash", "synchronise", "track_camera", "run_fusion", "bridge_fusion",
                 "write_gap_files", "_write_mode_common", "write_opensim_outputs", "atomic_write_text",
                 "angles_from_orientations", "angles_from_joints"):
        wrap(pl, name, f"pipeline.{name}")
    for name in ("track_frames", "finish_track", "_smooth_columns", "_offline_tilt", "_refilter",
                 "smooth_depth_log", "joint_covariances"):
        wrap(ct, name, f"camera.{name}")
    wrap(ct.CameraTracker, "_process", "camera.CameraTracker._process")
    # when the first frame reaches the tracking thread (the reader thread's first frame and its
    # half frame, numba's start-up included), seconds after track_frames starts
    frames, process = ct.track_frames, ct.CameraTracker._process
    first: dict = {}

    def track_frames(*a, **kw):
        first.clear()
        first["t0"] = time.perf_counter()
        return frames(*a, **kw)

    def _process(self, *a, **kw):
        if "t0" in first and "seen" not in first:
            first["seen"] = True
            FIRST_FRAME_S.append(time.perf_counter() - first["t0"])
        return process(self, *a, **kw)

    ct.track_frames, ct.CameraTracker._process = track_frames, _process
    wrap(ct.CameraTracker, "__init__", "camera.CameraTracker.__init__")
    wrap(ct.CameraTrack, "write", "camera.CameraTrack.write")
    wrap(FusionResult, "write", "fusion.FusionResult.write")
    wrap(fb, "_run_events", "fusion._run_events")


def _patch_detail():
    """The writers, each file's fsync, numpy's compressed archives and the garbage collector."""
    import gc
    import numpy as np
    import legtrack.io.csvio as csvio
    import legtrack.io.opensim as io_osim
    import legtrack.kinematics.opensim as ko
    wrap(csvio, "format_rows", "io.format_rows")
    wrap(os, "fsync", "os.fsync")
    wrap(np, "savez_compressed", "np.savez_compressed")
    for name in ("write_mot", "write_quaternion_sto", "write_c3d", "write_trc", "lab_frame_for_run",
                 "resample_no_gaps", "interp_gapped"):
        if hasattr(ko, name):
            wrap(ko, name, f"opensim.{name}")
    if hasattr(io_osim, "_fmt"):
        wrap(io_osim, "_fmt", "opensim._fmt")
    gc_t = {}

    def cb(phase, info):
        if phase == "start":
            gc_t["t0"] = _clock()
        elif "t0" in gc_t:
            RECORD[f"gc gen{info['generation']}"].append(tuple(b - a for a, b in zip(gc_t.pop("t0"), _clock())))

    gc.callbacks.append(cb)


def _row(name, calls):
    p, t, w, sy, fl = ([c[i] for c in calls] for i in range(5))
    return {"calls": len(calls), "cpu_s": sum(p), "thread_s": sum(t), "wall_s": sum(w), "sys_s": sum(sy),
            "minflt": sum(fl), "first_cpu_s": p[0], "first_thread_s": t[0], "first_wall_s": w[0]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("session")
    ap.add_argument("out")
    ap.add_argument("--again", type=int, default=0, help="warm runs of the camera stage afterwards")
    ap.add_argument("--json")
    ap.add_argument("--detail", action="store_true", help="also time the writers, fsync, npz and gc (slower)")
    args = ap.parse_args(argv)
    with timed("import numba"):
        import numba  # noqa: F401  - before the patch of its cache loads
    _patch_numba_loads()
    with timed("build_parser (cli modules)"):
        from legtrack.cli.main import build_parser
        parser = build_parser()
    targv = ["track", args.session, "--out", args.out, "--modes", "imu,camera,fusion", "--quiet"]
    targs = parser.parse_args(targv)
    with timed("ensure_warm"):
        from legtrack.cli.warmup import ensure_warm
        ensure_warm("track")
    with timed("import legtrack.pipeline"):
        import legtrack.pipeline  # noqa: F401
    _patch_stages()
    if args.detail:
        _patch_detail()
    with timed("track (cli.track.run)"):
        targs.func(targs)
    cpu_track_end = time.process_time()
    wall_track_end = time.perf_counter()
    cold = {k: list(v) for k, v in RECORD.items()}
    warm = []
    if args.again:
        from legtrack.camera import CameraParams, track_camera
        from legtrack.io import read_session
        s = read_session(args.session)
        for _ in range(args.again):
            c0 = _clock()
            track_camera(s, CameraParams())
            warm.append(tuple(b - a for a, b in zip(c0, _clock())))
    first_frame = list(FIRST_FRAME_S)
    rows = {k: _row(k, v) for k, v in cold.items()}
    warm_rows = {k: _row(k, v[len(cold.get(k, [])):]) for k, v in RECORD.items()
                 if len(v) > len(cold.get(k, []))}
    res = {"start_cpu_s": CPU0, "process_cpu_s": cpu_track_end, "process_wall_s": wall_track_end - T_WALL0,
           "stages": rows, "numba_loads_s": dict(LOADS), "numba_load_stage": LOAD_STAGE,
           "warm_camera": warm, "warm_stages": warm_rows, "first_frame_s": first_frame, "load": os.getloadavg()}
    print(f"interpreter start: {CPU0:.2f} s CPU; the track process to its end: {cpu_track_end:.2f} s CPU, "
          f"{wall_track_end - T_WALL0:.2f} s wall (without the interpreter's start before this script's first line)")
    print("| stage | calls | process CPU s | thread CPU s | wall s | first call: process CPU / wall s |")
    print("|---|---|---|---|---|---|")
    for k, r in rows.items():
        print(f"| {k} | {r['calls']} | {r['cpu_s']:.3f} | {r['thread_s']:.3f} | {r['wall_s']:.3f} | "
              f"{r['first_cpu_s']:.3f} / {r['first_wall_s']:.3f} |")
    print(f"numba cache loads: {len(LOADS)} kernels, {sum(LOADS.values()):.3f} s CPU")
    by_stage = defaultdict(float)
    for k, v in LOADS.items():
        by_stage[LOAD_STAGE[k]] += v
    for st, v in sorted(by_stage.items(), key=lambda kv: -kv[1]):
        print(f"  in {st}: {v:.3f} s")
    for k, v in sorted(LOADS.items(), key=lambda kv: -kv[1])[:10]:
        print(f"  {v:.3f} {k} ({LOAD_STAGE[k]})")
    cam = rows.get("pipeline.track_camera")
    if cam:
        print(f"camera stage in the track: {cam['cpu_s']:.3f} s process CPU ({cam['sys_s']:.3f} system, "
              f"{cam['minflt']} minor page faults), {cam['wall_s']:.3f} s wall")
    for i, (p, t, w, sy, fl) in enumerate(warm):
        print(f"warm track_camera {i + 1}: {p:.3f} s process CPU ({sy:.3f} system, {fl} minor page faults), "
              f"{t:.3f} s thread CPU, {w:.3f} s wall")
    print("first frame on the tracking thread, s after track_frames started: "
          + ", ".join(f"{v:.3f}" for v in FIRST_FRAME_S))
    if warm_rows:
        print("warm runs, all together:")
        for k, r in warm_rows.items():
            print(f"  {k}: {r['calls']} calls, {r['cpu_s']:.3f} s process CPU, {r['thread_s']:.3f} s thread CPU, "
                  f"{r['wall_s']:.3f} s wall")
    print(f"load average {res['load'][0]:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
