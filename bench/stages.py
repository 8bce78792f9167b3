"""Speed of each stage of the pipeline, and of the whole pipeline.

1. Video decoding, frames/s: ``legtrack.io.video.VideoReader`` reading every frame of a simulated
   session's video.
2. Marker detection + identification, frames/s: ``legtrack.camera.CameraTracker.process``
   on frames decoded into memory first (decoding excluded).
3. Gradient-descent orientation (paper eqs 7-11), IMU samples/s, both IMUs of a session.
4. Hybrid-EKF fusion, IMU samples/s: ``legtrack.fusion.run_fusion`` with camera updates
   at 30 Hz, the camera measurements synthesised from the simulator's truth (no video).
5. End to end: ``legtrack.pipeline.track`` on a 60 s session including video decoding;
   the real-time factor is session duration / wall time.
6. On a 34 s lab walk in front of a textured wall (``--background textured``, a cluttered
   lab drawn per seed: real walls are not plain): decode alone with one and two FFmpeg
   threads (the physical ceiling), the camera stage including decoding
   (``track_camera``: windowed tracking, decoding on a reader thread) beside the
   whole-frame search of every frame, and ``legtrack track`` (all three modes) run as a
   process, x real time.

Run alone: ``.venv/bin/python bench/stages.py [--quick]``.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
from common import fmt, guarded, md_table, new_section, spread, target  # noqa: E402

import numpy as np  # noqa: E402

FUSION_TARGET_SPS = 200_000.0
DETECTION_TARGET_FPS = 400.0
E2E_TARGET_RTF = 20.0
CAMERA_STAGE_TARGET_FPS = 600.0
TRACK_PROCESS_TARGET_RTF = 30.0


def _sizes(quick: bool) -> dict:
    if quick:
        return {"video_s": 2.0, "frames": 20, "fusion_s": 2.0, "e2e_s": 2.0, "repeats": 3}
    return {"video_s": 60.0, "frames": 300, "fusion_s": 60.0, "e2e_s": 60.0, "repeats": 5}


def _video_path(session_dir: Path) -> Path:
    from legtrack.io.session_io import read_session_config
    cfg = read_session_config(session_dir)
    return session_dir / cfg.camera.file


def _decode_all(path: Path, keep: int = 0, start: int = 0, threads: int | None = None) -> tuple[int, list]:
    """Read every frame; keep frames ``start .. start + keep - 1`` in memory. Returns (count, kept).

    ``threads``: FFmpeg decoding threads (None: OpenCV's default)."""
    from legtrack.io.video import VideoReader
    n, kept = 0, []
    with VideoReader(path, decode_threads=threads) as video:
        for i, frame in video.frames():
            if start <= i < start + keep:
                kept.append(frame)
            n += 1
    return n, kept


def bench_decode(section: dict, session_dir: Path, sz: dict) -> None:
    from legtrack.io.video import video_info
    path = _video_path(session_dir)
    n, _ = _decode_all(path)
    tm = common.time_call(lambda: _decode_all(path), repeats=sz["repeats"], warmup=0)
    fps = n / tm["median_s"]
    info = video_info(path)
    section["figures"]["decode_fps"] = common.figure(fps, "frames/s", "video decode (legtrack.io.video)", tm,
                                                     frames=n, size=f"{info.width_px}x{info.height_px}",
                                                     codec=info.codec)


def _tracker(session_dir: Path):
    """A factory of fresh ``CameraTracker`` for the session (default parameters)."""
    from legtrack.camera import CameraTracker
    from legtrack.io.session_io import read_session_config
    cfg = read_session_config(session_dir)
    return lambda: CameraTracker(cfg.camera, cfg.markers, cfg.subject)


def bench_detection(section: dict, session_dir: Path, sz: dict) -> None:
    from legtrack.io import read_session
    path = _video_path(session_dir)
    all_times = read_session(session_dir, load_reference=False).frame_times_s
    # a contiguous block from the moving part (after the standing start) when the video has one
    start = int(np.searchsorted(all_times, 5.0)) if all_times[-1] > 5.0 + sz["frames"] / 30.0 else 0
    _, frames = _decode_all(path, keep=sz["frames"], start=start)
    times = all_times[start:start + len(frames)]
    make = _tracker(session_dir)

    def run():
        tr = make()
        for f, t in zip(frames, times):
            tr.process(f, float(t))

    tm = common.time_call(run, repeats=sz["repeats"], warmup=1)
    fps = len(frames) / tm["median_s"]
    section["figures"]["detection_fps"] = common.figure(
        fps, "frames/s", "marker detection + identification (CameraTracker.process, frames in memory)", tm,
        frames=len(frames), from_s=round(float(times[0]), 2))
    section["targets"].append(target(f"detection >= {DETECTION_TARGET_FPS:g} frames/s", fps,
                                     DETECTION_TARGET_FPS, "frames/s"))


def bench_gd(section: dict, session_dir: Path, sz: dict) -> None:
    from legtrack.imu.gradient_descent import gradient_descent_orientation
    from legtrack.io import read_session
    s = read_session(session_dir, load_reference=False)
    field = s.config.world.magnetic_field_uT
    recs = [s.imu[seg] for seg in ("thigh", "shank")]
    n = sum(len(r) for r in recs)

    def run():
        for r in recs:
            gradient_descent_orientation(r.time_s, r.gyr_rad_s, r.acc_m_s2, r.mag_uT, field)

    tm = common.time_call(run, repeats=sz["repeats"], warmup=1)
    section["figures"]["gd_sps"] = common.figure(n / tm["median_s"], "samples/s",
                                                 "gradient-descent orientation (both IMUs)", tm, samples=n)


def fusion_inputs(session_dir: Path):
    """``(session, CameraJoints)``: the session with its camera (from ``truth.npz`` when it
    was simulated without video) and camera measurements synthesised from the truth at the
    frame times (no rendering, no detection)."""
    import dataclasses
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    session = read_session(session_dir, load_reference=False)
    truth = read_truth(session_dir)
    if session.config.camera is None:  # written without video: the camera model is in the truth
        session = dataclasses.replace(session, config=dataclasses.replace(session.config, camera=truth.camera),
                                      frame_times_s=np.asarray(truth.frame_time_s, float))
    joints = synthesize_camera_joints(truth, session.config.camera, session.frame_times_s)
    return session, joints


def capture_fusion_problem(session, camera, params=None):
    """Run ``run_fusion`` once (numba) and capture the event list its driver builds.

    ``legtrack.fusion.batch._run_events`` is wrapped for one call, its arguments bound by
    name. Returns ``(problem, ours_x)``: ``problem`` holds the events and inputs in the
    form of :func:`filterpy_ekf.run_events`, and ``driver_args`` (to rerun our kernel or
    our NumPy reference on exactly the same input with :func:`rerun_driver`); ``ours_x``
    is the state after each thigh sample from the numba kernel.
    """
    import inspect
    from legtrack.fusion import batch, run_fusion
    captured = {}
    original = batch._run_events
    sig = inspect.signature(original)

    def spy(*a, **kw):
        out = original(*a, **kw)
        if "args" not in captured:
            captured["args"] = dict(sig.bind(*a, **kw).arguments)
            captured["x"] = out["x"].copy()
        return out

    batch._run_events = spy
    try:
        run_fusion(session, camera, "fusion", params)
    finally:
        batch._run_events = original
    a = captured["args"]
    ev, imu, cam = a["ev"], a["imu"], a["cam"]
    nseg = a["nseg"]
    nmax = max(g.shape[0] for g, _, _ in imu)
    pad = [np.full((nseg, nmax, 3), np.nan) for _ in range(3)]
    for s, arrays in enumerate(imu):
        for k in range(3):
            pad[k][s, :arrays[k].shape[0]] = arrays[k]
    imu_t = np.full((nseg, nmax), np.inf)
    if "imu_t" in a:
        for s in range(nseg):
            imu_t[s, :len(a["imu_t"][s])] = a["imu_t"][s]
    problem = {"ev_t": ev.t, "ev_type": ev.type, "ev_idx": ev.idx, "ev_row": ev.row,
               "imu_t": imu_t, "imu_n": np.array([g.shape[0] for g, _, _ in imu]),
               "imu_gyr": pad[0], "imu_acc": pad[1], "imu_mag": pad[2], "knee_f": a["knee_f"],
               "knee_dw": a["knee_dw"], "cam_kind": cam[0], "cam_z": cam[1], "cam_R": cam[2],
               "params": a["params"], "geometry": a["geometry"], "x0": a["x0"].copy(), "P0": a["P0"].copy(),
               "t0": a["t0"], "n_rows": a.get("n_out") or imu[0][0].shape[0], "driver_args": a}
    return problem, captured["x"]


def rerun_driver(problem, backend: str):
    """Our driver's ``_run_events`` on the captured input, with ``backend`` numba or numpy."""
    from legtrack.fusion import batch
    return batch._run_events(**{**problem["driver_args"], "backend": backend})


def bench_fusion(section: dict, session_dir: Path, sz: dict) -> None:
    from legtrack.fusion import run_fusion
    session, joints = fusion_inputs(session_dir)
    n = len(session.imu["thigh"])
    problem, _ = capture_fusion_problem(session, joints)
    fns = {"run_fusion": lambda: run_fusion(session, joints, "fusion", None),
           "kernel": lambda: rerun_driver(problem, "numba")}
    tms = common.time_interleaved(fns, repeats=sz["repeats"], warmup=1)
    tm = tms["run_fusion"]
    sps = n / tm["median_s"]
    section["figures"]["fusion_sps"] = common.figure(
        sps, "IMU samples/s", "hybrid EKF fusion (run_fusion, camera at 30 Hz)", tm, samples=n,
        camera_frames=int(len(joints.time_s)), duration_s=round(float(session.imu["thigh"].time_s[-1]), 2))
    section["figures"]["fusion_kernel_sps"] = common.figure(
        n / tms["kernel"]["median_s"], "IMU samples/s", "of which the numba kernel alone (same events)",
        tms["kernel"], samples=n, events=int(len(problem["ev_t"])))
    section["targets"].append(target(f"EKF fusion >= {FUSION_TARGET_SPS:,.0f} IMU samples/s (one core)", sps,
                                     FUSION_TARGET_SPS, "samples/s"))


def bench_e2e(section: dict, session_dir: Path, workdir: Path, sz: dict) -> None:
    from legtrack.pipeline import track
    from legtrack.io import read_session
    s = read_session(session_dir, load_reference=False)
    duration = float(s.imu["thigh"].time_s[-1] - s.imu["thigh"].time_s[0])
    state = {"k": 0, "run": None}

    def run():
        state["k"] += 1
        state["run"] = track(session_dir, workdir / f"e2e_out_{state['k']}", modes=("imu", "camera", "fusion"),
                             preset="default", progress=False)

    full = sz["repeats"] >= 5
    tm = common.time_call(run, repeats=3 if full else 1, warmup=1 if full else 0)
    rtf = duration / tm["median_s"]
    parts = {k: round(float(v), 3) for k, v in (state["run"] or {}).get("timings_s", {}).items()}
    section["figures"]["e2e_rtf"] = common.figure(
        rtf, "x real time", "end-to-end track (imu, camera, fusion; includes video decoding)", tm,
        duration_s=round(duration, 2), last_run_timings_s=parts)
    section["targets"].append(target(f"end-to-end >= {E2E_TARGET_RTF:g}x real time (including video decoding)",
                                     rtf, E2E_TARGET_RTF, "x"))
    if parts:
        section["notes"].append("where the end-to-end time goes (last run, `run.json` timings_s): "
                                + ", ".join(f"{k} {v:.2f} s" for k, v in parts.items()))


def bench_camera_stage(section: dict, session_dir: Path, workdir: Path, sz: dict) -> None:
    """Decode ceiling (1 and 2 threads), camera stage with decoding, ``legtrack track`` as a process."""
    import os
    import subprocess
    from legtrack.camera import track_camera
    from legtrack.camera.track import CameraParams
    from legtrack.cli.warmup import warm
    from legtrack.io import read_session
    warm()  # the process runs below find the kernels compiled (the first-run cost is not a figure)
    path = _video_path(session_dir)
    s = read_session(session_dir, load_reference=False)
    n = len(s.frame_times_s)
    duration = float(s.imu["thigh"].time_s[-1] - s.imu["thigh"].time_s[0])
    reps = 3 if sz["repeats"] >= 5 else 1
    dec = common.time_interleaved({k: (lambda k=k: _decode_all(path, threads=k)) for k in (1, 2)},
                                  repeats=reps, warmup=0)
    for k in (1, 2):
        section["figures"][f"textured/decode_{k}thread_fps"] = common.figure(
            n / dec[k]["median_s"], "frames/s", f"textured walk: decode alone, {k} FFmpeg thread{'s' * (k > 1)}",
            dec[k], frames=n)
    tm = common.time_call(lambda: track_camera(s), repeats=reps, warmup=1)
    fps = n / tm["median_s"]
    section["figures"]["textured/camera_stage_fps"] = common.figure(
        fps, "frames/s", "textured walk: camera stage with decoding (track_camera: windows, reader thread)", tm,
        frames=n)
    section["targets"].append(target(f"camera stage >= {CAMERA_STAGE_TARGET_FPS:g} frames/s including decoding "
                                     "(textured background)", fps, CAMERA_STAGE_TARGET_FPS, "frames/s"))
    tw = common.time_call(lambda: track_camera(s, CameraParams(search_window=False)), repeats=1, warmup=0)
    section["figures"]["textured/camera_stage_whole_frame_fps"] = common.figure(
        n / tw["median_s"], "frames/s", "textured walk: same, whole-frame search in every frame", tw, frames=n)
    state = {"k": 0, "timings": None}

    def track_process():
        state["k"] += 1
        out = workdir / f"track_process_{state['k']}"
        env = {**os.environ, "PYTHONPATH": str(common.ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
        subprocess.run([sys.executable, "-m", "legtrack.cli.main", "track", str(session_dir), "--out", str(out),
                        "--modes", "imu,camera,fusion", "--quiet"], check=True, env=env, capture_output=True)
        import json
        state["timings"] = json.loads((out / "run.json").read_text()).get("timings_s")

    tp = common.time_call(track_process, repeats=reps, warmup=1 if reps > 1 else 0)
    rtf = duration / tp["median_s"]
    section["figures"]["textured/track_process_rtf"] = common.figure(
        rtf, "x real time", "textured walk: `legtrack track` (imu, camera, fusion) as a process", tp,
        duration_s=round(duration, 2))
    section["targets"].append(target(f"`legtrack track` as a process >= {TRACK_PROCESS_TARGET_RTF:g}x real time "
                                     "(textured walk)", rtf, TRACK_PROCESS_TARGET_RTF, "x"))
    if state["timings"]:
        section["notes"].append("textured walk, `legtrack track` process, stages of the last run (run.json): "
                                + ", ".join(f"{k} {float(v):.2f} s" for k, v in state["timings"].items()))


def run(quick: bool, workdir: Path) -> dict:
    section = new_section("stages", "1. Stages")
    sz = _sizes(quick)
    t0 = time.perf_counter()
    video = guarded(section, "simulated session with video (legtrack.simulate)",
                    lambda: common.simulate(workdir, "walk", sz["video_s"], render_video=True))
    if video is not None:
        section["notes"].append(f"simulating the {sz['video_s']:g} s session with video took "
                                f"{time.perf_counter() - t0:.1f} s (not part of any figure)")
    if video is not None:
        guarded(section, "video decode", lambda: bench_decode(section, video, sz))
        guarded(section, "marker detection + identification (legtrack.camera.CameraTracker)",
                lambda: bench_detection(section, video, sz))
        guarded(section, "gradient-descent orientation (legtrack.imu.gradient_descent)",
                lambda: bench_gd(section, video, sz))
    nov = guarded(section, "simulated session without video",
                  lambda: common.simulate(workdir, "walk", sz["fusion_s"], render_video=False))
    if nov is not None:
        guarded(section, "EKF fusion (legtrack.fusion.run_fusion + simulate.synthesize_camera_joints)",
                lambda: bench_fusion(section, nov, sz))
    if video is not None:
        e2e = video if sz["e2e_s"] == sz["video_s"] else guarded(
            section, "e2e session", lambda: common.simulate(workdir, "walk", sz["e2e_s"], render_video=True))
        if e2e is not None:
            guarded(section, "end-to-end track (legtrack.pipeline.track)", lambda: bench_e2e(section, e2e, workdir, sz))
    textured = guarded(section, "34 s lab walk, textured background (legtrack.simulate)",
                       lambda: common.simulate(workdir, "walk", 2.0 if quick else 34.0, render_video=True, seed=7,
                                               realism="lab", background="textured"))
    if textured is not None:
        guarded(section, "camera stage on a textured background", lambda: bench_camera_stage(
            section, textured, workdir, sz))
    if "fusion_sps" not in section["figures"]:
        section["targets"].append(target(f"EKF fusion >= {FUSION_TARGET_SPS:,.0f} IMU samples/s (one core)",
                                         None, FUSION_TARGET_SPS, "samples/s"))
    if "detection_fps" not in section["figures"]:
        section["targets"].append(target(f"detection >= {DETECTION_TARGET_FPS:g} frames/s", None,
                                         DETECTION_TARGET_FPS, "frames/s"))
    if "e2e_rtf" not in section["figures"]:
        section["targets"].append(target(f"end-to-end >= {E2E_TARGET_RTF:g}x real time (including video decoding)",
                                         None, E2E_TARGET_RTF, "x"))
    rows = []
    for key, fig in section["figures"].items():
        tm = fig.get("timing")
        extra = ", ".join(f"{k}={v}" for k, v in fig.items() if k not in ("value", "unit", "label", "timing", "last_run_timings_s"))
        rows.append([fig["label"], f"{fmt(fig['value'])} {fig['unit']}",
                     (f"{tm['median_s']:.4f} s x{tm['repeats']}" + (f" (x{tm['number']} calls each)"
                                                                   if tm.get("number", 1) > 1 else "")) if tm else "-",
                     spread(tm) if tm else "-", extra])
    section["markdown"] = md_table(["stage", "median", "median time per call x repeats", "spread", "size"], rows)
    return section


if __name__ == "__main__":
    raise SystemExit(common.script_main(run, "1. Stages"))
