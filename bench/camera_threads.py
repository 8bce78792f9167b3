"""Where the camera stage's CPU goes, thread by thread, and its speed beside decoding alone.

``python bench/camera_threads.py SESSION [--rounds N] [--src SRC] [--against OTHER/src]``

For each round, in a child process per tree (trees alternating, round after round):

- ``track_frames`` (the camera stage's forward pass: decoding on the reader thread, tracking
  on the calling thread) in windowed mode and with the whole frame searched in every frame,
  after one untimed run; then ``finish_track``. Each thread's CPU comes from the scheduler's
  own count (``/proc/self/task/*/schedstat``, read every 20 ms and at the end), per frame:
  the tracking thread, the reader thread (and of it the ``prepare`` step, the whole-frame
  part of the detection, timed with ``time.thread_time``), and the other threads by name
  (FFmpeg's decoding threads, OpenCV's pool);
- decoding alone (``VideoReader``) with one and with two FFmpeg threads: the physical ceiling.

Prints each round and then the medians per tree. Wall-clock figures follow the machine's load;
the CPU figures are what the stage needs (on two free cores, frames/s <= 2000 / total ms).
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path


def _snap() -> dict:
    """CPU seconds of each thread of this process (the scheduler's runtime, ns resolution)."""
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/schedstat") as f:
                out[int(tid)] = int(f.read().split()[0]) / 1e9
        except OSError:
            pass
    return out


def _thread_name(tid: int) -> str:
    try:
        with open(f"/proc/self/task/{tid}/comm") as f:
            return f.read().strip()
    except OSError:
        return "?"


def stage(session, window: bool) -> dict:
    """One forward pass and its finish, per-thread CPU (ms a frame) and frames/s."""
    from legtrack.camera import track as T
    from legtrack.camera.track import CameraParams
    reader: dict = {}
    orig = T.iter_video_frames

    def iter_frames(s, expected=None, read_ahead=0, prepare=None, decode_threads=None):
        def timed(frame):
            reader["tid"] = threading.get_native_id()
            c0 = time.thread_time()
            out = prepare(frame)
            reader["prepare_s"] = reader.get("prepare_s", 0.0) + time.thread_time() - c0
            return out
        return orig(s, expected, read_ahead, timed if prepare is not None else None, decode_threads)

    seen, names = {}, {}
    stop = threading.Event()

    def poll():  # threads end before the pass returns: sample their runtime as they go
        while not stop.is_set():
            for k, v in _snap().items():
                seen[k] = v
                if names.get(k, "python") == "python":  # FFmpeg names its threads once started
                    names[k] = _thread_name(k)
            time.sleep(0.02)

    before = _snap()
    th = threading.Thread(target=poll, daemon=True)
    th.start()
    T.iter_video_frames = iter_frames
    params = CameraParams(search_window=window)
    try:
        t0 = time.perf_counter()
        cols, tr = T.track_frames(session, params)
        t1 = time.perf_counter()
        for k, v in _snap().items():
            seen[k] = v
    finally:
        T.iter_video_frames = orig
        stop.set()
        th.join()
    T.finish_track(cols, tr, params)
    t2 = time.perf_counter()
    n = len(cols["t"])
    ms = {"tracking": 0.0, "reader": 0.0}
    for k, v in seen.items():
        if k == th.native_id:
            continue
        d = 1e3 * (v - before.get(k, 0.0)) / n
        if k == os.getpid():
            ms["tracking"] += d
        elif k == reader.get("tid"):
            ms["reader"] += d
        else:
            name = names.get(k, "?")
            # FFmpeg's decoding threads (av:mpeg4:df0, ...) by codec; the unnamed ones are OpenCV's
            # pool (and any other library's)
            key = "FFmpeg threads" if name.startswith("av:") else f"other threads ({name})"
            ms[key] = ms.get(key, 0.0) + d
    ms["total"] = sum(ms.values())
    ms["reader: prepare"] = 1e3 * reader.get("prepare_s", 0.0) / n
    return {"frames": n, "forward_fps": n / (t1 - t0), "stage_fps": n / (t2 - t0),
            "windowed_frames": tr.n_window_frames, "cpu_ms": ms}


def decode(path, threads: int) -> dict:
    from legtrack.io.video import VideoReader
    c0, t0 = os.times(), time.perf_counter()
    n = 0
    with VideoReader(path, decode_threads=threads) as v:
        for _ in v.frames():
            n += 1
    t1, c1 = time.perf_counter(), os.times()
    return {"fps": n / (t1 - t0), "cpu_ms": 1e3 * (c1.user + c1.system - c0.user - c0.system) / n}


def child(session_dir: str) -> dict:
    from legtrack.io import read_session
    s = read_session(Path(session_dir), load_reference=False)
    stage(s, True)  # untimed: kernels loaded, caches warm
    out = {"window": stage(s, True), "whole": stage(s, False)}
    for k in (1, 2):
        out[f"decode_{k}"] = decode(s.video_path, k)
    out["load"] = os.getloadavg()[0]
    return out


def _run_child(src: str, session_dir: str) -> dict:
    env = {**os.environ, "PYTHONPATH": src}
    env.setdefault("NUMBA_CACHE_DIR", str(Path(src).resolve().parent / ".numba_cache"))
    res = subprocess.run([sys.executable, __file__, session_dir, "--child"], env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0].startswith("-"):
        print(__doc__)
        return 2
    session_dir = argv[0]
    if "--child" in argv:
        print(json.dumps(child(session_dir)))
        return 0
    rounds = int(argv[argv.index("--rounds") + 1]) if "--rounds" in argv else 3
    here = str(Path(__file__).resolve().parents[1] / "src")
    src = argv[argv.index("--src") + 1] if "--src" in argv else here
    against = argv[argv.index("--against") + 1] if "--against" in argv else None
    trees = [src] + ([against] if against else [])
    runs = {t: [] for t in trees}
    for r in range(rounds):
        for t in trees:
            res = _run_child(t, session_dir)
            runs[t].append(res)
            w, f = res["window"], res["whole"]
            print(f"round {r + 1} {t}: windowed {w['stage_fps']:.0f} frames/s, whole frame {f['stage_fps']:.0f}, "
                  f"decode 1/2 threads {res['decode_1']['fps']:.0f}/{res['decode_2']['fps']:.0f}; CPU ms a frame "
                  f"(windowed): " + ", ".join(f"{k} {v:.2f}" for k, v in w["cpu_ms"].items())
                  + f"; load {res['load']:.1f}", flush=True)
    print(f"\nmedians of {rounds} rounds")
    for t in trees:
        rr = runs[t]
        med = lambda get: statistics.median(get(x) for x in rr)  # noqa: E731
        keys = sorted({k for x in rr for k in x["window"]["cpu_ms"]})
        print(f"{t}: windowed {med(lambda x: x['window']['stage_fps']):.0f} frames/s (forward pass "
              f"{med(lambda x: x['window']['forward_fps']):.0f}), whole frame "
              f"{med(lambda x: x['whole']['stage_fps']):.0f}; decode alone "
              f"{med(lambda x: x['decode_1']['fps']):.0f} (1 thread, "
              f"{med(lambda x: x['decode_1']['cpu_ms']):.2f} ms CPU a frame), "
              f"{med(lambda x: x['decode_2']['fps']):.0f} (2 threads, {med(lambda x: x['decode_2']['cpu_ms']):.2f} ms)")
        for mode in ("window", "whole"):
            print(f"  {mode} CPU ms a frame: " + ", ".join(
                f"{k} {med(lambda x: x[mode]['cpu_ms'].get(k, 0.0)):.2f}" for k in keys))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
