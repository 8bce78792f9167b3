"""Latency of ``legtrack live``: per IMU sample, per camera frame, sample to row, and a long stream.

1. **Real time** (:func:`legtrack.live.runner.run_live`, exactly as ``legtrack live`` runs):
   a simulated walk with its 640x480 video, the IMU files and the video replayed at real
   speed. Per IMU sample: ``push_imu`` + ``poll`` (screening, the filter's events, the row
   and its hip); per camera frame: tracking (detection + identification + depth) +
   ``push_camera`` + ``poll``; end to end: the stream clock when the row is written minus
   the row's sample time (it includes the wait for the next samples and the next camera
   frame that the batch filter's look-ahead needs, see docs/live.md).
2. **Long stream**: a walk without video (camera joints synthesised from the truth at
   30 Hz) streamed through :class:`~legtrack.live.LiveFusion` as fast as possible: the
   per-sample time and the process's resident memory per minute of stream, first minute
   against last (windows of a quarter of the stream below 4 minutes). ``--minutes`` sets the
   length (default 10; ``make bench`` runs 1, the budget of the whole bench being 10 minutes).
3. The live (filtered) joints against the offline smoothed ones of ``legtrack track`` on the
   real-time session: how much the smoother changes.

Run alone: ``.venv/bin/python bench/latency.py [--quick] [--minutes M]``.
"""
from __future__ import annotations

import dataclasses
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402
from common import fmt, md_table, new_section  # noqa: E402

TITLE = "7. Live tracking: latency of `legtrack live`"
#: Minutes of the long stream (``--minutes``); ``run_all.py`` passes ``LONG_MINUTES_MAKE_BENCH``.
LONG_MINUTES = 10.0
LONG_MINUTES_MAKE_BENCH = 1.0


def _rss_mib() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def realtime(session_dir: Path, workdir: Path, speed: float = 1.0, backend: str = "numba") -> dict:
    from legtrack.io import read_session
    from legtrack.live.runner import LiveOptions, run_live
    from legtrack.live.sources import Clock, SessionImuReplay, VideoFileSource
    s = read_session(session_dir)
    clock = Clock(speed=speed)
    imu = SessionImuReplay(s, clock)
    clock.t0_s = imu.t_first_s
    cam = VideoFileSource(s.video_path, clock, s.frame_times_s, size_wh=(s.config.camera.width_px,
                                                                          s.config.camera.height_px))
    rows = []
    t0 = time.perf_counter()
    summary = run_live(s.config, imu, cam, clock, workdir / f"live_rt_{backend}",
                       LiveOptions(status_every_s=0.0, backend=backend),
                       console=lambda line: None, on_rows=rows.extend)
    summary["wall_s"] = time.perf_counter() - t0
    summary["stream_s"] = float(s.imu["thigh"].time_s[-1] - s.imu["thigh"].time_s[0])
    return summary


def smoother_difference(session_dir: Path) -> dict:
    """The live joints (= ``run_fusion`` with :func:`legtrack.live.live_params`, the rows of
    tests/test_live.py) against ``legtrack track``'s fusion joints (hip smoothed, joints
    refined, gaps bridged), cm: RMS and largest per joint, over the whole session and
    after the first 2 s (the causal hip's start-up)."""
    from legtrack.camera import track_camera
    from legtrack.fusion import run_fusion
    from legtrack.io import read_session
    from legtrack.kinematics.hip_gap import bridge_fusion
    from legtrack.live import live_params
    from legtrack.pipeline import _fusion_params
    s = read_session(session_dir)
    cam = track_camera(s).to_camera_joints()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        live = run_fusion(s, cam, mode="fusion", params=live_params(_fusion_params("default"), "fusion"))
        res = run_fusion(s, cam, mode="fusion", params=_fusion_params("default"))
        res.p_world_joints_m = bridge_fusion(s, res)["p_world_joints_m"]
    d = np.linalg.norm(live.p_world_joints_m - res.p_world_joints_m, axis=-1)       # (N, 3)
    out = {}
    for key, m in (("all", np.all(np.isfinite(d), axis=1)),
                   ("after_2s", np.all(np.isfinite(d), axis=1) & (live.time_s >= live.time_s[0] + 2.0))):
        out[key] = {"rms_cm": (100 * np.sqrt(np.mean(d[m] ** 2, axis=0))).tolist(),
                    "max_cm": (100 * np.max(d[m], axis=0)).tolist(), "rows": int(m.sum())}
    return out


def long_stream(workdir: Path, minutes: float, backend: str = "numba") -> dict:
    """A walk of ``minutes`` streamed through the engine (``backend``); per-minute medians and
    RSS, the per-sample time (push + poll) over the whole stream and the engine's steps."""
    from legtrack.fusion import FusionGeometry
    from legtrack.io import read_session
    from legtrack.live import LiveFusion, live_params
    from legtrack.pipeline import _fusion_params
    from legtrack.simulate import read_truth, synthesize_camera_joints
    from legtrack.live.timing import Latency
    dur = 60.0 * minutes
    sd = common.simulate(workdir, "walk", dur, False, seed=7, static_s=2.0)
    s, truth = read_session(sd), read_truth(sd)
    cam = synthesize_camera_joints(truth, sigma_px=0.5, sigma_depth_m=0.02, seed=0)
    c = truth.camera
    geo = dataclasses.replace(FusionGeometry.from_session(s), q_world_camera=c.q_world_camera,
                              p_world_camera_m=c.p_world_camera_m)
    eng = LiveFusion(live_params(_fusion_params("default"), "fusion"), geo, s.config.imus, backend=backend)
    eng.warm_up()
    ev = []
    for k, seg in enumerate(("thigh", "shank")):
        t = s.imu[seg].time_s
        ev.append(np.stack([t, np.full(t.shape, k), np.arange(t.shape[0])], 1))
    ev.append(np.stack([cam.time_s, np.full(cam.time_s.shape, 2), np.arange(cam.time_s.shape[0])], 1))
    ev = np.concatenate(ev)
    ev = ev[np.lexsort((ev[:, 1], ev[:, 0]))]
    per_min = []
    win_s = 60.0 if minutes >= 4 else 15.0 * minutes
    lat, lat_all, cpu_all = Latency(), Latency(), Latency()
    minute, n_rows = 0, 0
    t0 = float(ev[0, 0])
    wall0 = time.perf_counter()
    for t, k, i in ev:
        k, i = int(k), int(i)
        if t - t0 >= win_s * (minute + 1):
            per_min.append({"minute": round(win_s * (minute + 1) / 60.0, 3), "p50_ms": lat.summary()["p50_ms"], "p99_ms": lat.summary()["p99_ms"],
                            "rss_mib": round(_rss_mib(), 1), "rows": n_rows})
            lat = Latency()
            minute += 1
        tic, ctic = time.perf_counter(), time.thread_time()
        if k < 2:
            r = s.imu[("thigh", "shank")[k]]
            eng.push_imu(k, r.time_s[i], r.gyr_rad_s[i], r.acc_m_s2[i], r.mag_uT[i])
        else:
            eng.push_camera(cam.time_s[i], cam.p_camera_joints_m[i], cam.cov_camera_joints_m2[i],
                            None if cam.cov_depth_m2 is None else cam.cov_depth_m2[i])
        n_rows += len(eng.poll())
        if k < 2:
            d = time.perf_counter() - tic
            lat.add(d)
            lat_all.add(d)
            cpu_all.add(max(time.thread_time() - ctic, 0.0))
    eng.end()
    n_rows += len(eng.poll())
    per_min.append({"minute": round(win_s * (minute + 1) / 60.0, 3), "p50_ms": lat.summary()["p50_ms"],
                    "p99_ms": lat.summary()["p99_ms"], "rss_mib": round(_rss_mib(), 1), "rows": n_rows})
    return {"minutes": minutes, "per_minute": per_min, "all": lat_all.summary(), "all_cpu": cpu_all.summary(),
            "rows": n_rows, "steps_cpu": {k: v.summary() for k, v in eng.timing.cpu.items()},
            "steps_wall": {k: v.summary() for k, v in eng.timing.wall.items()},
            "expected_rows": int(s.imu["thigh"].time_s.shape[0]), "wall_s": time.perf_counter() - wall0,
            "buffers": {"thigh": len(eng.seg[0].t), "shank": len(eng.seg[1].t), "rows": len(eng.rows),
                        "camera": len(eng.cam_pending)}}


def run(quick: bool, workdir: Path, minutes: float | None = None, checkpoint=lambda section: None) -> dict:
    """The section; ``checkpoint(section)`` is called after each part (a partial section
    survives a time-out). ``quick``: a 2 s walk replayed at 4x real speed, no smoother
    comparison, a 3 s long stream (smoke sizes, not figures)."""
    section = new_section("latency", TITLE)
    figs = section["figures"]
    checkpoint(section)          # a time-out from here on leaves a partial section, not an error
    rt_s = 2.0 if quick else 20.0
    minutes = (0.05 if quick else LONG_MINUTES) if minutes is None else minutes
    sd = common.simulate(workdir, "walk", rt_s, True, seed=11, static_s=0.5 if quick else 1.5)
    speed = 4.0 if quick else 1.0
    # the NumPy reference filter first (before), then the numba kernel (after, the default), same session
    rt_np = common.guarded(section, "real-time run, numpy", lambda: realtime(sd, workdir, speed, "numpy"))
    rt = common.guarded(section, "real-time run", lambda: realtime(sd, workdir, speed, "numba"))
    md = []
    if rt is not None:
        wall, cpu, e2e = rt["latency"]["wall"], rt["latency"]["cpu"], rt["latency"]["end_to_end"]
        for key, label in (("imu_sample", "per IMU sample (sum of its steps)"),
                           ("camera_frame", "per 640x480 camera frame (sum of its steps)")):
            for q in ("p50", "p99"):
                figs[f"{key}_{q}_ms"] = common.figure(wall[key][f"{q}_ms"], "ms", f"{label}, {q}, wall time")
                figs[f"{key}_cpu_{q}_ms"] = common.figure(cpu[key][f"{q}_ms"], "ms", f"{label}, {q}, CPU time")
        for q in ("p50", "p99"):
            figs[f"end_to_end_{q}_ms"] = common.figure(e2e[f"{q}_ms"], "ms", f"sample time to row written, {q}")
        section["targets"].append(common.target("live: p99 per IMU sample <= 1 ms (wall)", wall["imu_sample"]["p99_ms"],
                                                1.0, "ms", higher_is_better=False))
        section["targets"].append(common.target("live: p99 per IMU sample <= 1 ms (CPU)", cpu["imu_sample"]["p99_ms"],
                                                1.0, "ms", higher_is_better=False))
        section["targets"].append(common.target("live: p99 per 640x480 frame <= 15 ms (wall)",
                                                wall["camera_frame"]["p99_ms"], 15.0, "ms", higher_is_better=False))
        labels = {"push_imu": "IMU sample: screening", "imu_update": "IMU sample: filter update",
                  "knee_inputs": "thigh sample: knee constraint's inputs",
                  "knee_update": "thigh sample: knee constraint's update",
                  "row": "thigh sample: row (orientations, hip input)",
                  "hip_row": "thigh sample: causal hip, joints, angles", "imu_sample": "**per IMU sample (sum)**",
                  "camera_tracking": "frame: detection + identification + depth",
                  "camera_update": "frame: filter update", "hip_camera": "frame: chain hip",
                  "camera_frame": "**per camera frame (sum)**"}
        load = os.getloadavg()[0]
        c = rt["counts"]
        md += [f"Real time: a {rt['stream_s']:.0f} s simulated walk with its 640x480 video replayed at "
               f"{'4x ' if quick else ''}real speed through `run_live` ({rt['wall_s']:.1f} s wall, {c['rows']} rows, "
               f"{c['camera_frames']} frames tracked, {c['imu_samples_shed']} IMU samples and "
               f"{rt['camera_frames_dropped'] + c['camera_frames_shed']} frames dropped because the loop fell behind, "
               f"{sum(rt['late_samples'].values())} samples late; 1-minute load average {load:.1f} on "
               f"{os.cpu_count()} cores). Wall time is what the loop lived through, CPU time the step's own cost "
               "(`time.thread_time`); the sums bound the p99 of the whole from above.", "",
               md_table(["step", "n", "wall p50 ms", "wall p99 ms", "CPU p50 ms", "CPU p99 ms"],
                        [[labels[k], wall[k]["n"], wall[k]["p50_ms"], wall[k]["p99_ms"], cpu[k]["p50_ms"],
                          cpu[k]["p99_ms"]] for k in labels]), "",
               f"Sample time to row written: p50 {e2e['p50_ms']} ms, p99 {e2e['p99_ms']} ms ({e2e['n']} rows).", ""]
        if rt_np is not None:
            cnp = rt_np["latency"]["cpu"]
            for q in ("p50", "p99"):
                figs[f"imu_sample_cpu_{q}_ms_numpy"] = common.figure(cnp["imu_sample"][f"{q}_ms"], "ms",
                                                                     f"per IMU sample, {q}, CPU time, numpy backend")
            md += ["The same session through the NumPy reference filter (`backend=\"numpy\"`) just before, CPU "
                   "time per step, ms (numpy -> numba):", "",
                   md_table(["step", "CPU p50 numpy", "CPU p50 numba", "CPU p99 numpy", "CPU p99 numba"],
                            [[labels[k], cnp[k]["p50_ms"], cpu[k]["p50_ms"], cnp[k]["p99_ms"], cpu[k]["p99_ms"]]
                             for k in labels]), ""]
        checkpoint(section)
        sm = None if quick else common.guarded(section, "smoother difference", lambda: smoother_difference(sd))
        if sm is not None:
            for j, name in enumerate(("hip", "knee", "ankle")):
                figs[f"smoother_rms_cm_{name}"] = common.figure(sm["after_2s"]["rms_cm"][j], "cm",
                                                                f"live (filtered) vs track (smoothed) {name}, RMS after 2 s")
            md += ["Live joints (causal hip, no joint refinement; equal to `run_fusion` with `live_params`) against "
                   "`legtrack track`'s fusion joints (hip smoothed, joints refined, gaps bridged), same session, cm:", "",
                   md_table(["rows", "n", "RMS hip / knee / ankle", "largest hip / knee / ankle"],
                            [[k, v["rows"], " / ".join(f"{x:.2f}" for x in v["rms_cm"]),
                              " / ".join(f"{x:.2f}" for x in v["max_cm"])] for k, v in sm.items()]), ""]
    section["markdown"] = "\n".join(md)
    checkpoint(section)
    lg = common.guarded(section, f"{minutes:g}-minute stream", lambda: long_stream(workdir, minutes))
    if lg is not None:
        pm = lg["per_minute"]
        first, last = pm[0], pm[-1]
        figs["long_minutes"] = common.figure(lg["minutes"], "min", "long stream length")
        for q in ("p50", "p99"):
            figs[f"long_imu_sample_cpu_{q}_ms"] = common.figure(lg["all_cpu"][f"{q}_ms"], "ms",
                                                                f"long stream, per IMU sample (push + poll), {q}, CPU")
        figs["long_p50_ratio_last_first"] = common.figure(last["p50_ms"] / first["p50_ms"], "x",
                                                          "per-sample p50, last window / first")
        figs["long_rss_growth_mib"] = common.figure(last["rss_mib"] - first["rss_mib"], "MiB",
                                                    "resident memory, last window - first")
        md += [f"Long stream: {lg['minutes']:g} minutes of walking (camera joints synthesised at 30 Hz, no video) "
               f"through `LiveFusion` as fast as possible ({lg['wall_s']:.0f} s wall; {lg['rows']} of "
               f"{lg['expected_rows']} rows; buffers at the end: {lg['buffers']}). Per IMU sample over the whole "
               f"stream (push + poll per sample): wall p50 {lg['all']['p50_ms']} ms, p99 {lg['all']['p99_ms']} ms; CPU "
               f"p50 {lg['all_cpu']['p50_ms']} ms, p99 {lg['all_cpu']['p99_ms']} ms.", "",
               md_table(["window ending at (min)", "p50 ms", "p99 ms", "RSS MiB", "rows so far"],
                        [[m["minute"], m["p50_ms"], m["p99_ms"], m["rss_mib"], m["rows"]] for m in pm]), "",
               f"Last window / first: p50 x{last['p50_ms'] / first['p50_ms']:.2f}, memory "
               f"{last['rss_mib'] - first['rss_mib']:+.1f} MiB.", "",
               "The engine's steps over the long stream, CPU time (`LiveFusion.timing`), ms:", "",
               md_table(["step", "n", "p50", "p99", "mean"],
                        [[k, v["n"], v["p50_ms"], v["p99_ms"], v["mean_ms"]] for k, v in lg["steps_cpu"].items()]),
               ""]
    section["markdown"] = "\n".join(md)
    return section


def main() -> int:
    import argparse
    import json
    p = argparse.ArgumentParser(description=TITLE)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--json", type=Path)
    p.add_argument("--workdir", type=Path)
    p.add_argument("--minutes", type=float, default=None, help=f"long-stream length (default {LONG_MINUTES:g})")
    a = p.parse_args()
    common.pin_threads()
    import tempfile
    wd = a.workdir or Path(tempfile.mkdtemp(prefix="legtrack_bench_"))
    wd.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def save(sec, done=False):
        if a.json:
            out = dict(sec, elapsed_s=time.perf_counter() - t0)
            if not done:        # what a time-out leaves behind
                out = dict(out, status="partial", missing=list(sec["missing"]) + ["the run did not finish"])
            a.json.write_text(json.dumps(out, indent=1, default=common._json_default))

    sec = run(a.quick, wd, a.minutes, checkpoint=save)
    sec["elapsed_s"] = time.perf_counter() - t0
    save(sec, done=True)
    print(common.render_section(sec))
    return 0


if __name__ == "__main__":
    os.environ.setdefault("MPLBACKEND", "Agg")
    raise SystemExit(main())
