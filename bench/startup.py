"""`legtrack track` as a process: where its start-up goes, and the floor under the 30x target.

Each figure is a child process run several times, the variants alternated (A B A B ...), so
that the machine's load from other jobs falls on all of them alike; CPU seconds (user +
system of the child, ``resource.getrusage``) and wall seconds, medians:

- ``python -c pass``: the interpreter alone;
- ``import numpy, cv2``, ``import numpy, cv2, numba, scipy``: the libraries;
- ``import legtrack.pipeline``: everything ``legtrack track`` imports before it reads a file;
- the same and the first call of one kernel from numba's cache: numba's start-up (its
  registries and its BLAS check, which imports ``scipy.linalg``), paid once by any process at
  the first kernel it loads;
- decoding every frame of the session's video (``legtrack.io.video.VideoReader``), one FFmpeg
  thread and two: interpreter, imports and decode, the floor of any tracker that reads every
  frame of this video;
- ``legtrack track SESSION --modes imu,camera,fusion`` for each ``--src`` given (e.g. the
  sources before and after a change), with the numba cache of each already filled
  (``legtrack warmup``: compilation is not a figure).

The 30x target on a session of duration D allows D / 30 s of wall time for the whole process.

Usage: ``python bench/startup.py SESSION [--src NAME=SRC_DIR ...] [--repeats N] [--json OUT]``
(``SRC_DIR`` a ``src`` folder holding ``legtrack``; its numba cache: ``NUMBA_CACHE_DIR`` of the
environment, else one folder per source under the system's temporary folder).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_child(argv, env) -> tuple[float, float]:
    """Run ``argv``; its (CPU s: user + system, wall s). Raises on a non-zero exit."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(argv, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode:
        raise RuntimeError(f"{' '.join(map(str, argv))}: exit {p.returncode}: {p.stderr[-2000:]}")
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), wall


def decode_code(video: Path, threads: int) -> str:
    return ("from legtrack.io.video import VideoReader\n"
            f"with VideoReader({str(video)!r}, decode_threads={threads}) as v:\n"
            "    n = sum(1 for _ in v.frames())\n"
            "print(n)\n")


def first_kernel_code(session: Path) -> str:
    """Imports, then the first call of one cached kernel (the camera's half-frame threshold, as
    the reader thread makes it on the first frame): numba's own start-up, which happens at the
    first kernel a process loads from the cache, not at ``import numba``."""
    return ("import numpy as np\n"
            "from legtrack.camera import CameraTracker\n"
            "from legtrack.io import read_session_config\n"
            f"cfg = read_session_config({str(session)!r})\n"
            "tr = CameraTracker(cfg.camera, cfg.markers, cfg.subject)\n"
            "tr.detector.half_frame(np.zeros((cfg.camera.height_px, cfg.camera.width_px, 3), np.uint8))\n")


#: A child that runs ``legtrack track`` in-process with numba's cache loads timed (CPU of the
#: loading thread): how many kernels load and what each costs.
CACHE_LOADS = """
import sys, time
from collections import defaultdict
from numba.core import caching
loads = defaultdict(float)
orig = caching.Cache.load_overload
def timed(self, sig, target_context):
    t0 = time.thread_time()
    try:
        return orig(self, sig, target_context)
    finally:
        f = self._py_func
        loads[f"{f.__module__}.{f.__qualname__}"] += time.thread_time() - t0
caching.Cache.load_overload = timed
from legtrack.cli.main import main
c0 = time.process_time()
main(sys.argv[1:])
total = time.process_time() - c0
print(f"{len(loads)} {sum(loads.values()):.3f} {total:.3f}")
for k, v in sorted(loads.items(), key=lambda kv: -kv[1])[:8]:
    print(f"{v:.3f} {k}")
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("session", type=Path, help="a session folder with video (e.g. bench/stages.py's textured walk)")
    ap.add_argument("--src", action="append", default=[], metavar="NAME=SRC_DIR",
                    help="a legtrack source folder to time `legtrack track` with (repeatable; default: this one)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT / "src"))
    from legtrack.io import read_session
    s = read_session(args.session, load_reference=False)
    video = args.session / s.config.camera.file
    frames = len(s.frame_times_s)
    duration_s = float(s.imu["thigh"].time_s[-1] - s.imu["thigh"].time_s[0])
    srcs = dict(a.split("=", 1) for a in args.src) or {"this": str(ROOT / "src")}
    py = sys.executable
    base_env = {**os.environ, "MPLBACKEND": "Agg"}

    def env_for(src):
        e = {**base_env, "PYTHONPATH": src}
        if "NUMBA_CACHE_DIR" not in os.environ:
            # (a stable name: Python's own str hash differs from process to process)
            tag = hashlib.sha256(str(Path(src).resolve()).encode()).hexdigest()[:12]
            e["NUMBA_CACHE_DIR"] = str(Path(tempfile.gettempdir()) / f"legtrack-startup-{tag}")
        return e

    out_root = Path(tempfile.mkdtemp(prefix="legtrack-startup-"))
    for name, src in srcs.items():       # the kernels of each source compiled before any figure
        run_child([py, "-m", "legtrack.cli.main", "warmup", "--scope", "track", "--quiet"], env_for(src))
    first = env_for(next(iter(srcs.values())))
    variants = {
        "python -c pass": ([py, "-c", "pass"], base_env),
        "import numpy, cv2": ([py, "-c", "import numpy, cv2"], base_env),
        "import numpy, cv2, numba, scipy": ([py, "-c", "import numpy, cv2, numba, scipy"], base_env),
        "import legtrack.pipeline": ([py, "-c", "import legtrack.pipeline"], first),
        "import legtrack.pipeline, first cached kernel": ([py, "-c", first_kernel_code(args.session)], first),
        f"decode {frames} frames, 1 thread (process)": ([py, "-c", decode_code(video, 1)], first),
        f"decode {frames} frames, 2 threads (process)": ([py, "-c", decode_code(video, 2)], first),
    }
    for name, src in srcs.items():
        variants[f"legtrack track ({name})"] = (
            [py, "-m", "legtrack.cli.main", "track", str(args.session), "--out", str(out_root / name),
             "--modes", "imu,camera,fusion", "--quiet"], env_for(src))
    name0, src0 = next(iter(srcs.items()))
    p = subprocess.run([py, "-c", CACHE_LOADS, "track", str(args.session), "--out", str(out_root / "loads"),
                        "--modes", "imu,camera,fusion", "--quiet"], env=env_for(src0), capture_output=True, text=True)
    if p.returncode == 0:
        lines = p.stdout.strip().splitlines()
        i = next(k for k, line in enumerate(lines) if len(line.split()) == 3 and line.split()[0].isdigit())
        n, load_s, total_s = lines[i].split()
        print(f"numba cache ({name0}): {n} kernels loaded by `legtrack track`, {float(load_s):.2f} s CPU of its "
              f"{float(total_s):.2f} s in-process CPU; the largest: "
              + ", ".join(f"{line.split()[1]} {float(line.split()[0]):.2f} s" for line in lines[i + 1:]) + "\n")
    times = {k: [] for k in variants}
    for _ in range(args.repeats):
        for k, (cmd, env) in variants.items():
            times[k].append(run_child(cmd, env))
    load = os.getloadavg()[0]
    rows = {}
    print(f"session {args.session}: {duration_s:.1f} s, {frames} frames; 30x allows {duration_s / 30:.2f} s; "
          f"load average {load:.1f} at the end, {args.repeats} runs each, alternated, medians\n")
    print("| process | CPU s | wall s | x real time (wall) |\n|---|---|---|---|")
    for k, v in times.items():
        cpu, wall = statistics.median(c for c, _ in v), statistics.median(w for _, w in v)
        rows[k] = {"cpu_s": cpu, "wall_s": wall, "runs": v}
        print(f"| {k} | {cpu:.2f} | {wall:.2f} | {duration_s / wall:.1f} |")
    if args.json:
        args.json.write_text(json.dumps({"session": str(args.session), "duration_s": duration_s, "frames": frames,
                                         "load_average": load, "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
