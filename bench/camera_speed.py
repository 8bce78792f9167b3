"""Speed of the camera stage, decode excluded: ``python bench/camera_speed.py [SESSION] [--frames N]``.

Decodes up to N frames of the session's video into memory first (or renders synthetic
640x480 frames without a session), then times, on one thread (``cv2.setNumThreads(1)``,
numba is single-threaded here):

- ``detect``: :meth:`MarkerDetector.detect` alone (whole-frame part + per-blob kernel);
- ``track``: :meth:`CameraTracker.process` (detection, identification, depth filter, joints);
- ``track_main_thread``: the same with each frame's :meth:`MarkerDetector.half_frame` computed
  beforehand, as ``track_camera`` has the video reader's thread compute it beside the
  decoding: what is left on the tracking thread.

Prints frames per second for each, from the wall clock and from the process's CPU time
(the latter is what one core delivers when the machine is shared).
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def _frames_from_session(path, n):
    from legtrack.io import read_session
    from legtrack.camera.track import iter_video_frames
    s = read_session(path, load_reference=False)
    frames, times = [], []
    for i, f in iter_video_frames(s, len(s.frame_times_s) if s.frame_times_s is not None else None):
        if i >= n:
            break
        frames.append(f)
        times.append(float(s.frame_times_s[i]) if s.frame_times_s is not None else i / s.config.camera.fps)
    return s, frames, times


def _synthetic(n):
    from legtrack.camera.synth import render
    rng = np.random.default_rng(0)
    frames = []
    for k in range(min(n, 20)):
        sq = [(320 + rng.uniform(-5, 5), 150 + 115 * j + rng.uniform(-5, 5), 13.5, 0.2) for j in range(3)]
        frames.append(render(squares=sq, seed=k, blur_sigma_px=0.8, noise_dn=2.0))
    return [frames[i % len(frames)] for i in range(n)]


def measure(frames, detector, tracker=None, times=None, repeat: int = 2) -> dict:
    """Frames per second of detection (and of the whole tracker when given), best of ``repeat``."""
    out = {}
    detector.detect(frames[0])  # compile / warm up
    best, best_cpu = np.inf, np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for f in frames:
            detector.detect(f)
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    out["detect_fps"] = len(frames) / best
    out["detect_fps_cpu_time"] = len(frames) / best_cpu
    if tracker is not None:
        t0, c0 = time.perf_counter(), time.process_time()
        for f, t in zip(frames, times):
            tracker.process(f, t)
        out["track_fps"] = len(frames) / (time.perf_counter() - t0)
        out["track_fps_cpu_time"] = len(frames) / (time.process_time() - c0)
    return out


def main(argv=None) -> int:
    import cv2
    ap = argparse.ArgumentParser(prog="bench/camera_speed.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("session", nargs="?", help="a session folder (default: synthetic frames)")
    ap.add_argument("--frames", type=int, default=240)
    a = ap.parse_args(argv)
    cv2.setNumThreads(1)
    from legtrack.camera.detect import DetectParams, MarkerDetector
    from legtrack.camera.track import CameraTracker
    if a.session:
        s, frames, times = _frames_from_session(a.session, a.frames)
        det = MarkerDetector(DetectParams(color=s.config.markers.color))
        tr = CameraTracker(s.config.camera, s.config.markers, s.config.subject)
        res = measure(frames, det, tr, times)
        halves = [det.half_frame(f) for f in frames]
        tr = CameraTracker(s.config.camera, s.config.markers, s.config.subject)
        t0, c0 = time.perf_counter(), time.process_time()
        for f, t, h in zip(frames, times, halves):
            tr.process(f, t, h)
        res["track_main_thread_fps"] = len(frames) / (time.perf_counter() - t0)
        res["track_main_thread_fps_cpu_time"] = len(frames) / (time.process_time() - c0)
    else:
        frames = _synthetic(a.frames)
        res = measure(frames, MarkerDetector())
    h, w = frames[0].shape[:2]
    import os
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{len(frames)} frames {w}x{h}, one thread, decode excluded, load average {load:.1f}")
    for k, v in res.items():
        print(f"{k}: {v:.0f} frames/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
