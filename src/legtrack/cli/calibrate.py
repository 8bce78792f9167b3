"""``legtrack calibrate {intrinsics,camera-world,reference-world,check,mounting} ...``.

Each subcommand measures one part of the set-up and writes it into ``session.toml``
(atomically, through :func:`legtrack.io.write_session_config`), keeping a short record of
how it was measured under ``[calibration.<step>]``. See ``docs/calibration.md``.
"""
from __future__ import annotations

import sys
from datetime import datetime, timezone

_BOARD_HELP = "inner corners COLSxROWS, e.g. 9x6 for a board of 10x7 squares"


def register(subparsers) -> None:
    p = subparsers.add_parser("calibrate", help="camera intrinsics, camera/reference-to-world rotations, check, IMU mounting",
                              description="Calibrate the set-up and write the results into session.toml.")
    sub = p.add_subparsers(dest="calibrate_step", metavar="STEP")
    p.set_defaults(func=_no_step, _parser=p)

    a = sub.add_parser("intrinsics", help="camera intrinsics from a checkerboard video",
                       description="Find a printed checkerboard in a video, pick views that cover the image and "
                                   "tilts, calibrate (OpenCV), report the RMS reprojection error and write "
                                   "fx_px, fy_px, cx_px, cy_px, distortion, width_px, height_px into [camera].")
    a.add_argument("video", metavar="VIDEO", help="video of the board moved around in front of the camera")
    a.add_argument("--board", default="9x6", metavar="COLSxROWS", help=_BOARD_HELP + " (default 9x6)")
    a.add_argument("--square-m", type=float, default=0.025, metavar="M", help="square edge, metres (default 0.025)")
    a.add_argument("--session", metavar="DIR", help="session folder whose [camera] section is updated")
    a.add_argument("--max-views", type=int, default=30, metavar="N", help="views used (default 30)")
    a.add_argument("--min-views", type=int, default=8, metavar="N", help="fewest distinct views accepted (default 8)")
    a.add_argument("--free-k3", action="store_true", help="also estimate k3 (default: k3 fixed at 0)")
    a.add_argument("--out", metavar="FILE", help="also write the intrinsics to this TOML file")
    a.set_defaults(func=run_intrinsics)

    c = sub.add_parser("camera-world", help="q_world_camera (and position) from pendulum/compass lines or an IMU",
                       description="Camera orientation in the world (NED) from gravity and magnetic north seen in "
                                   "the camera frame: pendulum and compass lines marked in an image (pixels), or an "
                                   "IMU held rigidly on the camera for a few static seconds. Optionally the camera "
                                   "position from a point at a measured distance.")
    c.add_argument("session", metavar="SESSION", help="session folder (its [camera] intrinsics are used)")
    c.add_argument("--pendulum", action="append", default=[], metavar="U1,V1,U2,V2",
                   help="a pendulum line in the image, suspension point first (repeat: at least two positions); "
                        "more u,v pairs along the line are allowed")
    c.add_argument("--compass", action="append", default=[], metavar="U1,V1,U2,V2",
                   help="a line along a level compass needle, south end first, north end second (repeatable)")
    c.add_argument("--lines", metavar="FILE", help="TOML with pendulum = [[u1,v1,u2,v2], ...], compass = [...], "
                                                   "optional hip_px = [u, v]")
    c.add_argument("--floor-board", metavar="IMAGE", help="image (or video: its first frame) of the checkerboard "
                                                           "lying level on the floor, its long axis along a compass "
                                                           "needle")
    c.add_argument("--north-pixel", metavar="U,V", help="with --floor-board: a pixel on the board's north half")
    c.add_argument("--board", default="9x6", metavar="COLSxROWS", help="with --floor-board: " + _BOARD_HELP)
    c.add_argument("--square-m", type=float, default=0.025, metavar="M", help="with --floor-board: square edge (m)")
    c.add_argument("--imu", metavar="FILE", help="IMU CSV (session IMU format) recorded rigidly on the camera")
    c.add_argument("--q-camera-imu", metavar="W,X,Y,Z", help="mounting of that IMU: maps IMU axes to camera axes")
    c.add_argument("--static-s", type=float, default=2.0, metavar="S", help="static seconds averaged (default 2)")
    c.add_argument("--start-s", type=float, default=None, metavar="S", help="start of the static interval "
                                                                             "(default: first sample)")
    c.add_argument("--hip-distance-m", type=float, metavar="D",
                   help="measured distance from the camera's optical centre to the hip marker's centre")
    c.add_argument("--hip-pixel", metavar="U,V", help="the hip marker's pixel in the first frame "
                                                      "(default: detected)")
    c.add_argument("--hip-world-m", default="0,0,0", metavar="X,Y,Z",
                   help="world position of the hip joint centre at that moment (default 0,0,0: the world "
                        "origin); the marker offset is removed with the thigh IMU's static orientation")
    c.add_argument("--position", metavar="X,Y,Z", help="camera optical centre in the world, metres")
    c.add_argument("--overlay", metavar="PNG", help="draw the result on the first frame (or the floor-board image): "
                                                    "plumb lines as the new rotation predicts them, world axes, and "
                                                    "the marked lines, to check by eye")
    c.set_defaults(func=run_camera_world)

    r = sub.add_parser("reference-world", help="q_world_reference from the reference's vertical axis and heading",
                       description="Orientation of the optical reference's lab frame in the world (NED) from its "
                                   "vertical axis and the compass heading of one of its horizontal axes "
                                   "(the paper's eq. 27 composes the rest).")
    r.add_argument("session", metavar="SESSION")
    r.add_argument("--vertical-axis", default="z", metavar="AXIS",
                   help="the reference axis pointing up: x, y, z, or -x, -y, -z (default z)")
    hg = r.add_mutually_exclusive_group(required=True)
    hg.add_argument("--heading-deg", type=float, metavar="H",
                    help="compass heading of the heading axis, degrees clockwise from magnetic north")
    hg.add_argument("--heading-from-imus", action="store_true",
                    help="instead, from the knee axis seen by the reference and by the IMUs (magnetometers) over "
                         "the first static seconds; the knee must be bent 12 deg or more")
    r.add_argument("--static-s", type=float, default=2.0, metavar="S",
                   help="with --heading-from-imus: static seconds used (default 2)")
    r.add_argument("--heading-axis", default=None, metavar="AXIS",
                   help="the horizontal axis whose heading was measured (default: first non-vertical of x, y, z)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--position", metavar="X,Y,Z", help="p_world_reference_m: the reference origin in the world")
    g.add_argument("--origin-hip", action="store_true",
                   help="place the reference so that its first hip sample is at --hip-world-m")
    r.add_argument("--hip-world-m", default="0,0,0", metavar="X,Y,Z",
                   help="with --origin-hip: world position of the hip at the first reference sample (default 0,0,0)")
    r.set_defaults(func=run_reference_world)

    k = sub.add_parser("check", help="consistency of IMUs, camera and session.toml over the first static seconds",
                       description="Use the first static seconds of a session to compare gravity in each IMU with "
                                   "the camera's view of the leg, segment lengths seen by the camera with "
                                   "session.toml, and the IMUs' magnetic heading with the camera's. Exits 1 when "
                                   "something is inconsistent beyond the documented thresholds.")
    k.add_argument("session", metavar="SESSION")
    k.add_argument("--static-s", type=float, default=2.0, metavar="S", help="static seconds used (default 2)")
    k.add_argument("--json", metavar="FILE", help="also write the report as JSON")
    k.set_defaults(func=run_check)

    from .calibrate_mounting import register as register_mounting
    register_mounting(sub)


def _no_step(args) -> int:
    args._parser.print_help()
    return 2


# ---------------------------------------------------------------------------- parsing helpers

def _floats(text: str, n: int | None, option: str, min_n: int | None = None):
    from ..errors import UsageError
    try:
        vals = [float(x) for x in str(text).replace(" ", "").split(",") if x != ""]
    except ValueError:
        raise UsageError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if n is not None and len(vals) != n:
        raise UsageError(f"{option}: expected {n} comma-separated numbers, got {len(vals)} in {text!r}")
    if min_n is not None and (len(vals) < min_n or len(vals) % 2):
        raise UsageError(f"{option}: expected pixel pairs u1,v1,u2,v2[,u3,v3...], got {len(vals)} numbers in {text!r}")
    import math
    if not all(math.isfinite(v) for v in vals):
        raise UsageError(f"{option}: expected finite numbers, got {text!r}")
    return vals


def _board(text: str):
    from ..errors import UsageError
    try:
        cols, rows = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--board: expected COLSxROWS ({_BOARD_HELP}), got {text!r}") from None
    return cols, rows


def _stamp() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _with_record(cfg, step: str, record: dict):
    """A config with ``[calibration.<step>]`` set to ``record`` (other steps kept)."""
    from dataclasses import replace
    extra = dict(cfg.extra)
    cal = dict(extra.get("calibration", {})) if isinstance(extra.get("calibration"), dict) else {}
    cal[step] = record
    extra["calibration"] = cal
    return replace(cfg, extra=extra)


def _require_camera(cfg, root):
    from ..errors import InputError
    if cfg.camera is None:
        raise InputError(f"{root}/session.toml", "key camera",
                         "no [camera] section: add one (file, fps, width_px, ...; see docs/calibration.md) first")
    return cfg.camera


# ---------------------------------------------------------------------------- intrinsics

def run_intrinsics(args) -> int:
    from dataclasses import replace
    from pathlib import Path

    import numpy as np

    from ..calibration.intrinsics import IntrinsicsParams, calibrate_intrinsics
    from ..errors import InputError, UsageError
    from ..io import read_session_config, write_session_config
    cols, rows = _board(args.board)
    try:
        params = IntrinsicsParams(cols=cols, rows=rows, square_m=args.square_m, max_views=args.max_views,
                                  min_views=args.min_views, fix_k3=not args.free_k3)
    except ValueError as e:
        raise UsageError(f"--board/--square-m: {e}") from None
    if args.max_views < args.min_views:
        raise UsageError(f"--max-views ({args.max_views}) must be at least --min-views ({args.min_views})")
    cfg = None
    if args.session:
        cfg = read_session_config(args.session)  # fail before the long part
        _require_camera(cfg, args.session)
    res = calibrate_intrinsics(args.video, params)
    d = ", ".join(f"{x:.5g}" for x in res.distortion)
    print(f"board found in {res.n_frames_found} of {res.n_frames_read} frames examined, {res.n_distinct} distinct "
          f"views, {len(res.frames_used)} used (tilts {res.tilt_deg.min():.0f}-{res.tilt_deg.max():.0f} deg)")
    print(f"RMS reprojection error {res.rms_px:.3f} px (worst view {res.per_view_rms_px.max():.3f} px); corners "
          f"cover {res.coverage * 100:.0f}% of an 8x6 grid over the image")
    print(f"fx_px = {res.fx_px:.2f} (+-{res.std_f_px:.2f}), fy_px = {res.fy_px:.2f}, cx_px = {res.cx_px:.2f}, "
          f"cy_px = {res.cy_px:.2f}, distortion = [{d}]  ({res.width_px}x{res.height_px})")
    if res.coverage < 0.6:
        print(f"warning: the board's corners reach only {res.coverage * 100:.0f}% of the image: move the board "
              f"into the image corners too (distortion is largest there)", file=sys.stderr)
    if res.rms_px > 1.0:
        print(f"warning: RMS reprojection error {res.rms_px:.2f} px is high (expect < 0.5 px): blurred frames, a "
              f"board that is not flat, or the wrong --board?", file=sys.stderr)
    record = {"video": str(args.video), "board": f"{cols}x{rows}", "square_m": float(args.square_m),
              "rms_px": float(res.rms_px), "views": int(len(res.frames_used)), "coverage": float(res.coverage),
              "date": _stamp()}
    if args.out:
        from ..io import toml_write
        doc = {"camera": {"width_px": res.width_px, "height_px": res.height_px, "fx_px": res.fx_px,
                          "fy_px": res.fy_px, "cx_px": res.cx_px, "cy_px": res.cy_px,
                          "distortion": [float(x) for x in res.distortion]},
               "calibration": {"intrinsics": record}}
        toml_write.write_toml(Path(args.out), doc)
        print(f"intrinsics written to {args.out}")
    if cfg is not None:
        cam = cfg.camera
        video = Path(args.session) / cam.file
        if video.is_file():
            from ..io.video import video_info
            info = video_info(video)
            w, h = info.width_px, info.height_px
            if (w, h) != (0, 0) and (w, h) != (res.width_px, res.height_px):
                raise InputError(str(args.video), "", f"the calibration video is {res.width_px}x{res.height_px} but "
                                                      f"the session video {video} is {w}x{h}: calibrate at the "
                                                      f"recording resolution")
        cam = replace(cam, width_px=res.width_px, height_px=res.height_px, fx_px=res.fx_px, fy_px=res.fy_px,
                      cx_px=res.cx_px, cy_px=res.cy_px, distortion=np.asarray(res.distortion, float))
        cfg = _with_record(replace(cfg, camera=cam), "intrinsics", record)
        write_session_config(args.session, cfg)
        print(f"[camera] intrinsics written to {Path(args.session) / 'session.toml'}")
    elif not args.out:
        print("(nothing written: give --session DIR or --out FILE)", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------- camera-world

def _read_lines_toml(path):
    import tomllib
    from pathlib import Path

    from ..errors import InputError
    p = Path(path)
    if not p.is_file():
        raise InputError(str(p), "", "file not found")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(str(p), "", f"not valid TOML ({e})") from None

    def lines(key):
        v = doc.get(key, [])
        if v and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            v = [v]
        out = []
        for i, x in enumerate(v):
            if not isinstance(x, list) or len(x) < 4 or len(x) % 2 or \
                    not all(isinstance(y, (int, float)) and not isinstance(y, bool) for y in x):
                raise InputError(str(p), f"key {key}[{i}]", f"expected [u1, v1, u2, v2] (pixels), got {x!r}")
            out.append([float(y) for y in x])
        return out

    hip = doc.get("hip_px")
    if hip is not None and (not isinstance(hip, list) or len(hip) != 2):
        raise InputError(str(p), "key hip_px", f"expected [u, v] (pixels), got {hip!r}")
    return lines("pendulum"), lines("compass"), (None if hip is None else [float(x) for x in hip])


def _write_overlay(out, image_path, cam, lines) -> None:
    """Predicted plumb lines (cyan), world axes 2.5 m ahead (north red, east green, down blue) and the
    marked lines (yellow) drawn on an image, to check a camera rotation by eye."""
    import cv2
    import numpy as np

    from ..errors import InputError
    from ..rotations import quat_conj, quat_rotate
    img = _read_grey_image(image_path, colour=True)
    R_cw = quat_conj(cam.q_world_camera)

    def project_world_offsets(p0_cam, offsets_world):
        pc = p0_cam + quat_rotate(R_cw, offsets_world)
        pc = pc[pc[:, 2] > 0.05]
        if len(pc) < 2:
            return None
        uv, _ = cv2.projectPoints(pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K,
                                  np.asarray(cam.distortion, float))
        return np.round(uv.reshape(-1, 2) * 16).astype(np.int32)

    depth = 2.5
    s_ = np.linspace(-1.0, 1.0, 21)[:, None]
    for fu in np.linspace(0.1, 0.9, 7):
        x = (fu * cam.width_px - cam.cx_px) / cam.fx_px
        y = (0.5 * cam.height_px - cam.cy_px) / cam.fy_px
        pts = project_world_offsets(np.array([x, y, 1.0]) * depth, s_ * np.array([0.0, 0.0, 1.0]))
        if pts is not None:
            cv2.polylines(img, [pts], False, (255, 255, 0), 1, cv2.LINE_AA, 4)
    centre = np.array([0.0, 0.0, depth])
    for axis, colour in (([1.0, 0, 0], (0, 0, 255)), ([0, 1.0, 0], (0, 200, 0)), ([0, 0, 1.0], (255, 0, 0))):
        pts = project_world_offsets(centre, np.linspace(0, 0.4, 9)[:, None] * np.array(axis))
        if pts is not None:
            cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA, 4)
    for line in lines:
        uv = np.round(np.asarray(line, float).reshape(-1, 2) * 16).astype(np.int32)
        cv2.polylines(img, [uv], False, (0, 255, 255), 1, cv2.LINE_AA, 4)
    if not cv2.imwrite(str(out), img):
        raise InputError(str(out), "", "cannot write the overlay image (use a .png or .jpg name)")


def _read_grey_image(path, colour: bool = False):
    """A grey (or BGR) image from an image file, or the first frame of a video."""
    import cv2
    from pathlib import Path

    from ..errors import InputError
    p = Path(path)
    if not p.is_file():
        raise InputError(str(p), "", "file not found")
    img = cv2.imread(str(p), cv2.IMREAD_COLOR if colour else cv2.IMREAD_GRAYSCALE)
    if img is None:
        from ..io.video import VideoReader
        try:
            with VideoReader(p) as video:
                frame = video.first_frame()
        except InputError:
            raise InputError(str(p), "", "neither an image nor a video OpenCV can read") from None
        img = frame if colour else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
    return img


def _camera_pose_text(q_world_camera) -> str:
    import numpy as np

    from ..calibration.frames import heading_deg_of
    from ..rotations import quat_rotate
    z = quat_rotate(q_world_camera, [0.0, 0.0, 1.0])
    x = quat_rotate(q_world_camera, [1.0, 0.0, 0.0])
    pitch = np.degrees(np.arcsin(np.clip(-z[2], -1, 1)))
    roll = np.degrees(np.arcsin(np.clip(x[2], -1, 1)))
    return (f"optical axis heading {heading_deg_of(z):.1f} deg, {abs(pitch):.1f} deg "
            f"{'up' if pitch > 0 else 'down'}; image x axis {abs(roll):.1f} deg "
            f"{'below' if roll > 0 else 'above'} the horizon")


def run_camera_world(args) -> int:
    from dataclasses import replace
    from pathlib import Path

    import numpy as np

    from ..calibration import frames as F
    from ..errors import UsageError
    from ..io import read_imu_csv, read_session_config, write_session_config
    from ..rotations import quat_conj, quat_mul, quat_normalize
    cfg = read_session_config(args.session)
    cam = _require_camera(cfg, args.session)
    K, dist = cam.K, cam.distortion
    if "intrinsics" not in (cfg.extra.get("calibration") or {}):
        print("warning: no [calibration.intrinsics] record: the [camera] intrinsics were not measured by "
              "`legtrack calibrate intrinsics` (placeholders give wrong directions)", file=sys.stderr)
    pend = [_floats(s, None, "--pendulum", min_n=4) for s in args.pendulum]
    comp = [_floats(s, None, "--compass", min_n=4) for s in args.compass]
    hip_px = _floats(args.hip_pixel, 2, "--hip-pixel") if args.hip_pixel else None
    if args.lines:
        p2, c2, h2 = _read_lines_toml(args.lines)
        pend, comp = pend + p2, comp + c2
        hip_px = hip_px if hip_px is not None else h2
    use_lines = bool(pend or comp)
    if sum([use_lines, bool(args.imu), bool(args.floor_board)]) > 1:
        raise UsageError("give one of: image lines (--pendulum/--compass/--lines), --floor-board, --imu")
    record: dict = {"date": _stamp()}
    if args.floor_board:
        if not args.north_pixel:
            raise UsageError("--floor-board needs --north-pixel U,V (a pixel on the board's north half)")
        north_px = _floats(args.north_pixel, 2, "--north-pixel")
        cols, rows = _board(args.board)
        if args.square_m <= 0:
            raise UsageError("--square-m must be positive")
        grey = _read_grey_image(args.floor_board)
        import cv2
        found, corners = cv2.findChessboardCorners(grey, (cols, rows), cv2.CALIB_CB_ADAPTIVE_THRESH |
                                                   cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            from ..errors import InputError
            raise InputError(args.floor_board, "", f"the {cols}x{rows} board (inner corners) was not found: is it "
                                                   f"fully in view, large enough (squares of 10 px or more)?")
        corners = cv2.cornerSubPix(grey, corners, (5, 5), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3))
        try:
            fb = F.q_world_camera_from_floor_board(corners, cols, rows, args.square_m, K, dist, north_px)
        except ValueError as e:
            raise UsageError(f"--floor-board: {e}") from None
        q = fb.q_world_camera
        print(f"floor board found: pose RMS {fb.rms_px:.3f} px, board plane {fb.distance_m:.3f} m below the camera")
        record.update(method="floor-board", image=str(args.floor_board), board=f"{cols}x{rows}",
                      square_m=float(args.square_m), north_px=[float(x) for x in north_px], rms_px=fb.rms_px)
    elif use_lines:
        if not pend:
            raise UsageError("--compass needs the gravity direction too: give at least two --pendulum lines")
        if not comp:
            raise UsageError("--pendulum gives gravity only: give at least one --compass line for the heading")
        try:
            res = F.q_world_camera_from_lines(pend, comp, K, dist)
        except ValueError as e:
            raise UsageError(str(e)) from None
        q = res.q_world_camera
        print(f"gravity from {len(pend)} pendulum lines (planes miss it by at most "
              f"{res.pendulum_residual_deg.max():.2f} deg), north from {len(comp)} compass line(s)"
              + (f" (spread {res.compass_spread_deg:.2f} deg)" if len(comp) > 1 else ""))
        record.update(method="lines", pendulum=[float(x) for x in np.concatenate(pend)],
                      compass=[float(x) for x in np.concatenate(comp)],
                      pendulum_residual_deg=float(res.pendulum_residual_deg.max()))
        if res.pendulum_residual_deg.max() > 1.0:
            print(f"warning: the pendulum lines do not meet in one vanishing point (up to "
                  f"{res.pendulum_residual_deg.max():.1f} deg): re-mark the endpoints", file=sys.stderr)
    elif args.imu:
        if not args.q_camera_imu:
            raise UsageError("--imu needs --q-camera-imu W,X,Y,Z (the IMU's mounting on the camera)")
        q_camera_imu = np.array(_floats(args.q_camera_imu, 4, "--q-camera-imu"))
        if abs(np.linalg.norm(q_camera_imu) - 1.0) > 1e-3:
            raise UsageError(f"--q-camera-imu: expected a unit quaternion, norm is {np.linalg.norm(q_camera_imu):.4f}")
        rec = read_imu_csv(args.imu)
        try:
            st = F.static_imu(rec, args.static_s, args.start_s)
            q_world_imu = F.q_world_sensor_from_static(st.acc_m_s2, st.mag_uT, cfg.world.magnetic_field_uT)
        except ValueError as e:
            raise UsageError(f"--imu {args.imu}: {e}") from None
        g = np.linalg.norm(st.acc_m_s2)
        print(f"IMU static over {st.t0_s:.2f}-{st.t1_s:.2f} s ({st.n_samples} samples): |acc| {g:.3f} m/s^2, "
              f"gyro std {st.gyr_std_rad_s:.4f} rad/s")
        if st.gyr_std_rad_s > 0.05 or abs(g - cfg.world.gravity_m_s2) > 0.5:
            print("warning: the IMU does not look static in that interval (use --start-s/--static-s)",
                  file=sys.stderr)
        q = quat_normalize(quat_mul(q_world_imu, quat_conj(q_camera_imu)))
        record.update(method="imu", imu=str(args.imu), q_camera_imu=[float(x) for x in q_camera_imu],
                      static_s=float(args.static_s))
    else:
        raise UsageError("give the camera's view of gravity and north: --pendulum (x2) and --compass, --lines FILE, "
                         "--floor-board IMAGE --north-pixel U,V, or --imu FILE --q-camera-imu W,X,Y,Z")
    p = cam.p_world_camera_m
    if args.position and args.hip_distance_m is not None:
        raise UsageError("give either --position or --hip-distance-m, not both")
    if args.position:
        p = np.array(_floats(args.position, 3, "--position"))
        record["position"] = "given"
    elif args.hip_distance_m is not None:
        if hip_px is None:
            from ..calibration.check import detect_hip_pixel
            hip_px = detect_hip_pixel(Path(args.session), cfg, q)
            print(f"hip marker detected at pixel ({hip_px[0]:.1f}, {hip_px[1]:.1f}) in the first frame")
        hip_w = np.array(_floats(args.hip_world_m, 3, "--hip-world-m"))
        marker_w = hip_w + _hip_marker_offset_world(Path(args.session), cfg, args.static_s)
        try:
            p = F.camera_position_from_point(hip_px, args.hip_distance_m, K, dist, q, marker_w)
        except ValueError as e:
            raise UsageError(f"--hip-distance-m: {e}") from None
        record.update(position="hip", hip_px=[float(x) for x in hip_px], hip_distance_m=float(args.hip_distance_m),
                      hip_world_m=[float(x) for x in hip_w])
    cam = replace(cam, q_world_camera=q, p_world_camera_m=np.asarray(p, float))
    if args.overlay:
        _write_overlay(args.overlay, Path(args.session) / cam.file if not args.floor_board else Path(args.floor_board),
                       cam, pend + comp)
        print(f"overlay written to {args.overlay}")
    cfg = _with_record(replace(cfg, camera=cam), "camera_world", record)
    write_session_config(args.session, cfg)
    print(f"q_world_camera = [{', '.join(f'{x:.6f}' for x in q)}]: {_camera_pose_text(q)}")
    print(f"p_world_camera_m = [{', '.join(f'{x:.4f}' for x in p)}]"
          + ("" if ("position" in record) else " (unchanged)"))
    print(f"written to {Path(args.session) / 'session.toml'}")
    return 0


def _hip_marker_offset_world(root, cfg, static_s: float):
    """World offset of the hip marker from the hip joint centre (``markers.hip.offset_m`` rotated by the
    thigh's orientation from its IMU's first static seconds); zero when the offset is zero."""
    import numpy as np

    from ..calibration import frames as F
    from ..io import read_imu_csv
    from ..rotations import quat_conj, quat_mul, quat_rotate
    if cfg.markers is None or not np.any(cfg.markers.hip.offset_m):
        return np.zeros(3)
    pl = cfg.markers.hip
    ic = cfg.imus[pl.segment]
    try:
        rec = read_imu_csv(root / ic.file)
        st = F.static_imu(rec, static_s)
        q_ws = F.q_world_sensor_from_static(st.acc_m_s2, st.mag_uT, cfg.world.magnetic_field_uT)
    except (ValueError, OSError) as e:
        print(f"warning: hip marker offset ignored (no static {pl.segment} IMU orientation: {e}); the position "
              f"refers to the marker centre", file=sys.stderr)
        return np.zeros(3)
    off = quat_rotate(quat_mul(q_ws, quat_conj(ic.q_segment_sensor)), pl.offset_m)
    print(f"hip marker offset {np.round(pl.offset_m, 3).tolist()} m ({pl.segment} frame) -> world "
          f"[{', '.join(f'{x:.3f}' for x in off)}] m, from the {pl.segment} IMU's first {static_s:g} s")
    return off


# ---------------------------------------------------------------------------- reference-world

def run_reference_world(args) -> int:
    from dataclasses import replace
    from pathlib import Path

    import numpy as np

    from ..calibration.frames import q_world_reference_from_heading
    from ..errors import InputError, UsageError
    from ..io import read_reference, read_session_config, write_session_config
    from ..rotations import quat_rotate
    cfg = read_session_config(args.session)
    if cfg.reference is None:
        raise InputError(f"{args.session}/session.toml", "key reference",
                         "no [reference] section: add one with file = \"reference.csv\" (or .c3d/.trc) first")
    ref = cfg.reference
    record = {"date": _stamp(), "vertical_axis": args.vertical_axis}
    if args.heading_from_imus:
        heading = _heading_from_imus(args, cfg)
        record["heading_from_imus"] = True
    else:
        heading = args.heading_deg
    try:
        q = q_world_reference_from_heading(args.vertical_axis, heading, args.heading_axis)
    except ValueError as e:
        raise UsageError(str(e)) from None
    p = ref.p_world_reference_m
    record["heading_deg"] = float(heading)
    if args.heading_axis:
        record["heading_axis"] = args.heading_axis
    if args.position:
        p = np.array(_floats(args.position, 3, "--position"))
        record["position"] = "given"
    elif args.origin_hip:
        path = Path(args.session) / ref.file
        data = read_reference(path)
        ok = np.flatnonzero(np.all(np.isfinite(data.points_m[:, 0]), axis=1))
        if ok.size == 0:
            raise InputError(str(path), "", "no sample with a hip position: cannot use --origin-hip")
        hip_ref = data.points_m[ok[0], 0]
        hip_w = np.array(_floats(args.hip_world_m, 3, "--hip-world-m"))
        p = hip_w - quat_rotate(q, hip_ref)
        record.update(position="hip", hip_time_s=float(data.time_s[ok[0]]), hip_world_m=[float(x) for x in hip_w])
    cfg = _with_record(replace(cfg, reference=replace(ref, q_world_reference=q, p_world_reference_m=np.asarray(p, float))),
                       "reference_world", record)
    write_session_config(args.session, cfg)
    print(f"q_world_reference = [{', '.join(f'{x:.6f}' for x in q)}] (vertical {args.vertical_axis} up, heading "
          f"{heading:.6g} deg)")
    print(f"p_world_reference_m = [{', '.join(f'{x:.4f}' for x in p)}]" + ("" if "position" in record else " (unchanged)"))
    print(f"written to {Path(args.session) / 'session.toml'}")
    return 0


def _heading_from_imus(args, cfg) -> float:
    """``--heading-from-imus``: the reference's heading from the knee axis (see
    :func:`legtrack.calibration.frames.reference_heading_from_imus`)."""
    from pathlib import Path

    import numpy as np

    from ..calibration import frames as F
    from ..errors import InputError, UsageError
    from ..io import read_imu_csv, read_reference
    from ..rotations import quat_conj, quat_mul
    root = Path(args.session)
    q_seg, t0 = {}, None
    recs = {seg: read_imu_csv(root / ic.file) for seg, ic in cfg.imus.items()}
    t0 = max(float(r.time_s[0]) for r in recs.values())
    for seg, rec in recs.items():
        try:
            st = F.static_imu(rec, args.static_s, t0)
            q_ws = F.q_world_sensor_from_static(st.acc_m_s2, st.mag_uT, cfg.world.magnetic_field_uT)
        except ValueError as e:
            raise UsageError(f"--heading-from-imus: {seg} IMU: {e}") from None
        q_seg[seg] = quat_mul(q_ws, quat_conj(cfg.imus[seg].q_segment_sensor))
    path = root / cfg.reference.file
    data = read_reference(path)
    sel = (data.time_s >= t0) & (data.time_s <= t0 + args.static_s)
    pts = data.points_m[sel]
    pts = pts[np.all(np.isfinite(pts), axis=(1, 2))]
    if len(pts) == 0:
        raise InputError(str(path), "", f"no complete hip/knee/ankle sample in the static interval "
                                        f"[{t0:g}, {t0 + args.static_s:g}] s")
    try:
        h, spread = F.reference_heading_from_imus(np.median(pts, axis=0), q_seg["thigh"], q_seg["shank"],
                                                  args.vertical_axis, args.heading_axis)
    except ValueError as e:
        raise UsageError(f"--heading-from-imus: {e}") from None
    print(f"heading {h:.2f} deg from the knee axis (the IMUs' knee-axis headings differ by {spread:.1f} deg)")
    if spread > 10.0:
        print("warning: the two IMUs disagree on the knee axis heading: magnetic disturbance? measure --heading-deg "
              "with a compass instead", file=sys.stderr)
    return h


# ---------------------------------------------------------------------------- check

def run_check(args) -> int:
    import json
    from pathlib import Path

    from ..calibration.check import CheckParams, check_session, format_report
    from ..io import read_session
    session = read_session(args.session)
    rep = check_session(session, CheckParams(static_s=args.static_s))
    print(format_report(rep))
    if args.json:
        Path(args.json).write_text(json.dumps(rep.to_dict(), indent=2) + "\n", encoding="utf-8")
    return 0 if rep.ok else 1
