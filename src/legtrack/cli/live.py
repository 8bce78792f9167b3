"""``legtrack live SESSION_CONFIG --imu SOURCE [--camera SOURCE] --out DIR [--lsl-out NAME] [--view]``."""
from __future__ import annotations

import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "live", help="live tracking: a webcam and two IMU streams in, joints_live.csv (and LSL) out as they happen",
        description="Track the leg live: IMU samples from Lab Streaming Layer (or a session folder replayed at "
                    "real speed) and camera frames from a webcam (or a video file replayed at its frame rate) "
                    "are fused as they arrive; joints_live.csv is appended and flushed, live.json written at the "
                    "end. Stop with Ctrl-C. docs/live.md.")
    p.add_argument("config", metavar="SESSION_CONFIG",
                   help="session folder or its session.toml: subject, IMU mounting, camera intrinsics and pose, "
                        "markers (the data files need not exist)")
    p.add_argument("--imu", required=True, metavar="SOURCE",
                   help="lsl:NAME (one LSL stream with both IMUs, 18 channels), lsl:THIGH,SHANK (one stream "
                        "each, 9 channels), or a session folder replayed at real speed")
    p.add_argument("--camera", default=None, metavar="SOURCE",
                   help="an OpenCV device index (0), a video file replayed at its frame rate, or a stream URL; "
                        "omit for IMU-only (angles, no hip)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (joints_live.csv, live.json)")
    p.add_argument("--lsl-out", default=None, metavar="NAME",
                   help="also publish the rows as an LSL stream of this name (type Mocap)")
    p.add_argument("--view", action="store_true",
                   help="show the camera image with the markers and the fused leg, and a flexion plot")
    p.add_argument("--preset", default="default", metavar="NAME", help="default or paper (as legtrack track)")
    p.add_argument("--speed", default="1", metavar="FACTOR",
                   help="replay speed of a session folder / video file (1 = real time; 'max' = as fast as "
                        "possible, every source waited for: the rows then equal the offline filter's)")
    p.add_argument("--max-lag-s", type=float, default=0.15, metavar="S",
                   help="how late a sample may arrive and still be used (default 0.15 s)")
    p.add_argument("--stall-s", type=float, default=0.25, metavar="S",
                   help="no data for this long is reported as a stall (default 0.25 s)")
    p.add_argument("--shed-after-s", type=float, default=1.0, metavar="S",
                   help="when the machine falls behind, drop data older than this (default 1 s)")
    p.add_argument("--duration-s", type=float, default=None, metavar="S", help="stop after this long")
    p.add_argument("--camera-offset-s", type=float, default=None, metavar="S",
                   help="camera clock offset t_camera = t_imu + S, when session.toml does not declare it")
    p.add_argument("--backend", choices=("numba", "numpy"), default="numba",
                   help="the filter: numba (the kernel of track, default) or numpy (the reference)")
    p.add_argument("--quiet", action="store_true", help="no status lines (stalls are still reported)")
    p.set_defaults(func=run)


def run(args) -> int:
    import os
    from pathlib import Path

    import numpy as np

    from ..errors import UsageError
    from ..io.session_io import read_session_config
    from ..live.runner import LiveOptions, run_live
    from ..live.sources import Clock, SessionImuReplay, lsl_available, open_camera_source, open_imu_source
    from ..pipeline import check_preset

    check_preset(args.preset)
    root = Path(args.config)
    if root.suffix == ".toml":
        root = root.parent
    config = read_session_config(root)
    mode = "fusion" if args.camera is not None else "imu"
    if mode == "fusion" and (config.camera is None or config.markers is None):
        raise UsageError(f"{root / 'session.toml'}: --camera needs the [camera] and [markers] sections")
    try:
        speed = np.inf if args.speed == "max" else float(args.speed)
    except ValueError:
        raise UsageError(f"--speed: expected a number or 'max', got {args.speed!r}") from None
    if not speed > 0:
        raise UsageError(f"--speed must be > 0, got {args.speed}")
    for name in ("max_lag_s", "stall_s", "shed_after_s"):
        if not getattr(args, name) > 0:
            raise UsageError(f"--{name.replace('_', '-')} must be > 0")
    if args.view and sys.platform.startswith("linux") and \
            not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UsageError("--view needs a display (no DISPLAY or WAYLAND_DISPLAY is set): run without --view")
    is_lsl = args.imu.startswith("lsl:")
    clock = Clock(speed=speed, lsl=is_lsl)
    lsl_out = None
    if args.lsl_out:
        ok, why = lsl_available()
        if not ok:
            raise UsageError(f"--lsl-out: {why} (install the live extra: pip install 'legtrack[live]')")
        from ..live.outputs import LslOutlet
        lsl_out = LslOutlet(args.lsl_out)
    imu = open_imu_source(args.imu, clock)
    frame_times = None
    if isinstance(imu, SessionImuReplay):
        clock.t0_s = imu.t_first_s
        if mode == "fusion":
            from ..io import read_session
            frame_times = read_session(args.imu, load_reference=False).frame_times_s
    camera = None
    if mode == "fusion":
        camera = open_camera_source(args.camera, clock, config.camera, session_root=args.imu if not is_lsl else None,
                                    frame_times_s=frame_times)
    view = None
    if args.view:
        from ..live.view import LiveView
        view = LiveView(config.camera) if config.camera is not None else None
    options = LiveOptions(mode=mode, preset=args.preset, max_lag_s=args.max_lag_s, stall_s=args.stall_s,
                          duration_s=args.duration_s, camera_offset_s=args.camera_offset_s,
                          shed_after_s=args.shed_after_s, backend=args.backend,
                          status_every_s=0.0 if args.quiet else 5.0)
    summary = run_live(config, imu, camera, clock, args.out, options, lsl_out=lsl_out, view=view,
                       console=lambda line: print(line, file=sys.stderr, flush=True))
    lat, e2e = summary["latency"]["wall"], summary["latency"]["end_to_end"]
    print(f"per IMU sample p50 {lat['imu_sample']['p50_ms']} ms, p99 {lat['imu_sample']['p99_ms']} ms; "
          f"per camera frame p50 {lat['camera_frame']['p50_ms']} ms, p99 {lat['camera_frame']['p99_ms']} ms; "
          f"sample to row p50 {e2e['p50_ms']} ms (live.json: every step, wall and CPU time)")
    return 0
