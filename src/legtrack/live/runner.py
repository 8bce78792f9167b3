"""The live loop: sources -> camera tracker and :class:`~legtrack.live.LiveFusion` -> outputs.

:func:`run_live` reads whatever the IMU source and the camera source have delivered,
tracks each camera frame (:class:`~legtrack.camera.CameraTracker`, the tracker of
``legtrack track``), puts the frame on the IMU clock (:mod:`legtrack.clocks`: the offset
``session.toml`` declares, or ``camera_offset_s``), feeds the engine and writes the rows it
returns (``joints_live.csv``, the LSL outlet, the view). A source that delivers nothing for
``stall_s`` is reported on the console and flagged in the rows; while the thigh IMU
stalls, rows predicted from the filter's state are written every ``predict_every_s``
(flag ``predicted``); when it comes back, the console says so and how many samples
arrived too late to be used. The run ends when every source has ended, after
``duration_s`` of stream time, or on Ctrl-C (the files are complete either way), and
writes ``live.json`` (counts, stalls, latencies).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..camera import CameraTracker
from ..clocks import ClockEstimate, synchronise
from ..fusion import FusionGeometry
from ..fusion.chain import hip_camera_frames
from ..io.csvio import atomic_write_text
from ..io.model import Session
from ..pipeline import _camera_params, _fusion_params   # the presets of legtrack track
from ..types import CameraJoints
from .engine import ROW_FLAGS, LiveFusion, live_params
from .outputs import LiveCsvWriter
from .timing import Latency, StepTimes

__all__ = ["LiveOptions", "run_live", "camera_clock", "latency_summary"]


@dataclass(frozen=True)
class LiveOptions:
    """Settings of :func:`run_live`.

    Attributes
    ----------
    mode : ``"fusion"`` (IMUs and camera) or ``"imu"`` (IMUs only: angles, no hip).
    preset : ``"default"`` or ``"paper"`` (the camera and fusion parameters of ``legtrack track``).
    max_lag_s : float
        How late a sample may arrive behind the stream clock and still be used, s. Default
        0.15 s (a 30 fps frame interval, its tracking time and the IMUs' transport).
    stall_s : float
        No data from a source for this long is a stall (console message, row flag), s.
        Default 0.25 s.
    predict_every_s : float
        Interval of the predicted rows written while the thigh IMU stalls, s. Default 0.05 s.
    flush_s : float
        Longest time between two flushes of ``joints_live.csv``, s. Default 1 s.
    duration_s : float or None
        Stop after this much stream time, s (None: when the sources end, or on Ctrl-C).
    camera_offset_s : float or None
        The camera clock's offset (``t_camera = t_imu + offset``), s, for a camera whose
        clock ``session.toml`` does not declare; None: as declared (or unchanged).
    shed_after_s : float
        When the loop falls behind (a machine too slow or too loaded for the streams), IMU
        samples and camera frames older than this when they are read are dropped (counted
        in ``live.json``, said on the console) so that the rows stay this close to real
        time; the filter bridges the gap as any gap. Default 1 s.
    status_every_s : float
        Interval of the console's status line, s (0: none).
    backend : ``"numba"`` (default, the kernel of ``track``) or ``"numpy"`` (the reference
        filter): :class:`~legtrack.live.LiveFusion`'s ``backend``.
    """

    mode: str = "fusion"
    preset: str = "default"
    max_lag_s: float = 0.15
    stall_s: float = 0.25
    predict_every_s: float = 0.05
    flush_s: float = 1.0
    duration_s: float | None = None
    camera_offset_s: float | None = None
    shed_after_s: float = 1.0
    status_every_s: float = 5.0
    backend: str = "numba"


def camera_clock(config, offset_s=None) -> ClockEstimate:
    """The camera clock's mapping to the IMU clock: ``offset_s`` when given, else as
    ``session.toml`` declares it (:func:`legtrack.clocks.synchronise`); a clock that is
    neither cannot be estimated before the data has come: times are used unchanged."""
    if offset_s is not None:
        return ClockEstimate("camera", "declared", float(offset_s), 0.0, confidence=1.0, applied=True,
                             message=f"camera clock: offset {offset_s * 1e3:+.1f} ms (--camera-offset-s, applied)")
    cam = config.camera
    if cam is not None and (cam.clock.clock == "session" or cam.clock.declared):
        return synchronise(Session(Path("."), config, {}), "camera", np.zeros(0), np.zeros((0, 3, 3)))
    return ClockEstimate("camera", "none", message="camera clock: not declared in session.toml and no "
                                                   "--camera-offset-s: frame times used unchanged")


def run_live(config, imu_source, camera_source, clock, out_dir, options: LiveOptions = LiveOptions(),
             lsl_out=None, view=None, console=print, on_rows=None) -> dict:
    """Run live tracking until the sources end (see the module docstring).

    Parameters
    ----------
    config : SessionConfig (``session.toml``: subject, IMU mounting, camera, markers).
    imu_source : an IMU source of :mod:`legtrack.live.sources`.
    camera_source : a camera source, or None (``options.mode == "imu"``).
    clock : :class:`~legtrack.live.sources.Clock`, the sources' clock.
    out_dir : path; ``joints_live.csv`` and ``live.json`` are written there.
    lsl_out : :class:`~legtrack.live.outputs.LslOutlet` or None.
    view : :class:`~legtrack.live.view.LiveView` or None.
    console : callable taking one line of text.
    on_rows : callable ``(rows)``, optional, called with every batch of rows written.

    Returns
    -------
    dict, the content of ``live.json``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    mode = options.mode
    params = live_params(_fusion_params(options.preset), mode)
    geo = FusionGeometry.from_session(Session(Path("."), config, {}))
    engine = LiveFusion(params, geo, config.imus, mode=mode, max_lag_s=options.max_lag_s, backend=options.backend)
    tracker = None
    cam_clock = None
    if mode == "fusion":
        tracker = CameraTracker(config.camera, config.markers, config.subject, _camera_params(options.preset))
        cam_clock = camera_clock(config, options.camera_offset_s)
        console(cam_clock.message)
    timing = StepTimes(("camera_tracking",))
    end_to_end = Latency()
    counts = {"imu_samples": 0, "camera_frames": 0, "rows": 0, "rows_predicted": 0, "rows_superseded": 0,
              "imu_samples_shed": 0, "camera_frames_shed": 0}
    shedding = False
    stalls: list = []
    open_stalls: dict = {}
    last_written = -np.inf
    last_predicted = -np.inf      # stream time of the last predicted row
    last_status = time.monotonic()
    last_frame = None
    t_end = None
    interrupted = False
    writer = LiveCsvWriter(out_dir / "joints_live.csv", options.flush_s)
    if tracker is not None:
        _warm_up(config, options.preset)
    engine.warm_up()

    def emit(rows, now_s):
        nonlocal last_written
        keep = [r for r in rows if r.time_s > last_written]
        counts["rows_superseded"] += len(rows) - len(keep)
        if not keep:
            return
        writer.write(keep)
        last_written = keep[-1].time_s
        counts["rows"] += len(keep)
        if now_s is not None:
            w = clock.now()
            for r in keep:
                end_to_end.add(max(w - r.time_s, 0.0))
        if lsl_out is not None:
            lsl_out.push(keep, _to_lsl(clock))
        if view is not None:
            view.add_rows(keep)
        if on_rows is not None:
            on_rows(keep)

    clock.start()
    if camera_source is not None:
        camera_source.start()
    try:
        while True:
            now = clock.now()
            if t_end is None and options.duration_s is not None and now is not None:
                t_end = now + options.duration_s
            imu_ended_before = imu_source.ended
            cam_ended_before = camera_source is None or camera_source.ended
            busy = False
            # everything that has arrived goes in before the engine runs (a burst must not
            # make its own later samples late)
            shed_before = counts["imu_samples_shed"] + counts["camera_frames_shed"]
            for s, t, g, a, m in imu_source.read():
                busy = True
                if now is not None and now - t > options.shed_after_s:
                    counts["imu_samples_shed"] += 1
                    continue
                engine.push_imu(s, t, g, a, m)
                counts["imu_samples"] += 1
            if camera_source is not None:
                for t_cam, frame in camera_source.read():
                    busy = True
                    if now is not None and now - t_cam > options.shed_after_s:
                        counts["camera_frames_shed"] += 1
                        continue
                    tic = timing.start()
                    res = tracker.process(frame, t_cam)
                    t_s = float(cam_clock.to_session(np.array([t_cam]))[0])
                    engine.push_camera(t_s, res.p_camera_joints_m, res.cov_camera_joints_m2, res.cov_depth_m2)
                    timing.stop("camera_tracking", tic)
                    counts["camera_frames"] += 1
                    last_frame = (frame, res, t_s, counts["camera_frames"] - 1)
            shed = counts["imu_samples_shed"] + counts["camera_frames_shed"] > shed_before
            if shed and not shedding:
                console(f"falling behind (t = {now:.2f} s): dropping data older than {options.shed_after_s:g} s "
                        f"(the machine does not keep up with the streams)")
            elif shedding and not shed and busy:
                console(f"caught up (t = {now:.2f} s); {counts['imu_samples_shed']} IMU samples and "
                        f"{counts['camera_frames_shed']} frames dropped so far")
            shedding = shed or (shedding and not busy)
            if imu_ended_before and not busy:
                engine.end("thigh")
                engine.end("shank")
            if cam_ended_before and not busy:
                engine.end("camera")
            emit(engine.poll(now), now)        # the clock when the sources were read
            if now is not None:
                _report_stalls(engine, now, options, open_stalls, stalls, console)
                if "thigh" in open_stalls and now - last_predicted >= options.predict_every_s:
                    flags = sum(ROW_FLAGS[f"{k}_stalled"] for k in open_stalls)
                    row = engine.predicted_row(now - options.max_lag_s, flags)
                    if row is not None:
                        counts["rows_predicted"] += 1
                        emit([row], now)
                    last_predicted = now
            if view is not None and last_frame is not None:
                frame, res, t_s, i = last_frame
                if not view.show(view.compose(frame, res, t_s, i)):
                    break
                last_frame = None
            if options.status_every_s > 0 and time.monotonic() - last_status >= options.status_every_s:
                last_status = time.monotonic()
                console(_status_line(engine, counts, last_written))
            if imu_ended_before and cam_ended_before and not busy:
                break
            if t_end is not None and now is not None and now >= t_end:
                break
            if not busy and now is not None:
                time.sleep(0.001)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        emit(engine.poll(None) if not interrupted else [], None)
        writer.close()
        for src in (imu_source, camera_source):
            if src is not None:
                src.close()
        if view is not None:
            view.close()
    for name, st in open_stalls.items():
        stalls.append({"source": name, "from_s": st, "to_s": None})
    summary = {"format": "legtrack-live/1", "mode": mode, "preset": options.preset, "options": asdict(options),
               "counts": counts, "late_samples": engine.late_counts, "stalls": stalls,
               "latency": latency_summary(engine.timing, timing, end_to_end),
               "camera_clock": None if cam_clock is None else cam_clock.as_dict(),
               "camera_frames_dropped": int(getattr(camera_source, "dropped", 0) or 0),
               "interrupted": interrupted}
    atomic_write_text(out_dir / "live.json", json.dumps(summary, indent=1) + "\n")
    console(f"{counts['rows']} rows in {out_dir / 'joints_live.csv'}"
            + (f" ({counts['rows_predicted']} predicted during stalls)" if counts["rows_predicted"] else ""))
    return summary


def latency_summary(engine_times: StepTimes, runner_times: StepTimes, end_to_end: Latency) -> dict:
    """Every step's p50/p99 (ms), wall and CPU, the sums per IMU sample and per camera
    frame, and the end-to-end latency.

    ``imu_sample``: a thigh sample's steps (screening, filter update, knee constraint's
    inputs and update, row, hip); ``camera_frame``: tracking (detection, identification, depth) + the filter's
    camera update + the frame's chain hip. The sums of the steps' p99 bound the p99 of the
    whole from above. ``{"wall": {...}, "cpu": {...}, "end_to_end": {...}}``."""
    steps = {"imu_sample": ("push_imu", "imu_update", "knee_inputs", "knee_update", "row", "hip_row"),
             "camera_frame": ("camera_tracking", "camera_update", "hip_camera")}
    out = {}
    for kind in ("wall", "cpu"):
        d = {k: v.summary() for k, v in {**getattr(engine_times, kind), **getattr(runner_times, kind)}.items()}
        for name, keys in steps.items():
            have = [d[k] for k in keys if k in d and d[k]["n"]]
            d[name] = {"steps": list(keys), "n": min((h["n"] for h in have), default=0),
                       "p50_ms": round(sum(h["p50_ms"] for h in have), 4) if have else None,
                       "p99_ms": round(sum(h["p99_ms"] for h in have), 4) if have else None}
        out[kind] = d
    out["end_to_end"] = end_to_end.summary()
    return out


def _warm_up(config, preset) -> None:
    """Load the compiled kernels of the camera tracker and the chain hip before the clock
    starts (a throw-away tracker on a black frame): the first real frame is then on time."""
    cam = config.camera
    CameraTracker(cam, config.markers, config.subject, _camera_params(preset)).process(
        np.zeros((cam.height_px, cam.width_px, 3), np.uint8), 0.0)
    p = np.array([[0.0, 0.0, 2.0], [0.0, 0.4, 2.0], [0.0, 0.8, 2.0]])
    c = np.tile(1e-4 * np.eye(3), (1, 3, 1, 1))
    hip_camera_frames(CameraJoints(np.array([0.0]), p[None], p[None], c, np.zeros((1, 3, 2))),
                      np.asarray(cam.q_world_camera, float), np.asarray(cam.p_world_camera_m, float),
                      np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]), np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]]),
                      np.array([-1.0, 1.0]), np.array([0.4, 0.4]))


def _to_lsl(clock):
    """Row time -> LSL clock: the identity on the LSL clock, else the row's age subtracted
    from the LSL clock now."""
    if clock.lsl:
        return lambda t: t
    import pylsl
    now_stream, now_lsl = clock.now(), pylsl.local_clock()
    if now_stream is None:
        return lambda t: now_lsl
    return lambda t: now_lsl - (now_stream - t)


def _report_stalls(engine, now, options, open_stalls, stalls, console):
    """Console messages when a source stalls and when it comes back."""
    lim = options.stall_s
    behind = engine.stalled(now, lim)
    names = {"thigh": "thigh IMU", "shank": "shank IMU", "camera": "camera"}
    for name in behind:
        if name not in open_stalls:
            open_stalls[name] = now - lim
            what = "predicting the leg" if name == "thigh" else "going on without it"
            console(f"{names[name]}: no data for {lim:.2f} s (t = {now:.2f} s): {what}")
    for name in [n for n in open_stalls if n not in behind]:
        t0 = open_stalls.pop(name)
        late = engine.late_counts[name]
        stalls.append({"source": name, "from_s": round(t0, 4), "to_s": round(now, 4)})
        console(f"{names[name]}: data again after {now - t0:.2f} s (t = {now:.2f} s); "
                f"{late} sample(s) so far arrived too late to use")


def _status_line(engine, counts, t_last):
    return (f"t = {t_last:.2f} s: {counts['rows']} rows, {counts['imu_samples']} IMU samples, "
            f"{counts['camera_frames']} frames, {engine.n_events} filter events")
