"""``legtrack calibrate mounting SESSION``: ``q_segment_sensor`` of both IMUs from standing and walking.

See :mod:`legtrack.calibration.mounting` for the method and ``docs/calibration.md`` for the
procedure. Writes ``[imu.<segment>] q_segment_sensor`` and a record under
``[calibration.mounting]`` through :func:`legtrack.io.write_session_config`.
"""
from __future__ import annotations

import sys


def register(sub) -> None:
    m = sub.add_parser("mounting", help="q_segment_sensor of both IMUs from a standing pose and walking",
                       description="Each segment's long axis from gravity in a still standing window, the knee's "
                                   "hinge axis in both sensor frames from the gyroscopes while walking (Seel et al. "
                                   "2014), sign-resolved; writes q_segment_sensor of both IMUs, the hinge axis, the "
                                   "residual and a quality figure into session.toml. No camera needed.")
    m.add_argument("session", metavar="SESSION")
    m.add_argument("--static", metavar="T0:T1", help="still standing window, s (default: the longest window where "
                                                     "both IMUs rest)")
    m.add_argument("--walk", metavar="T0:T1", help="walking window, s (default: everything after the static window)")
    m.add_argument("--standing-hip-deg", type=float, default=None, metavar="DEG",
                   help="hip flexion in the standing pose, degrees (default: from the camera-only joints in the "
                        "static window when the session has a camera, else 0: thigh vertical)")
    m.add_argument("--standing-knee-deg", type=float, default=None, metavar="DEG",
                   help="knee flexion in the standing pose, degrees (default: from the camera-only joints in the "
                        "static window when the session has a camera, else 0: knee straight)")
    m.add_argument("--dry-run", action="store_true", help="print what was found, write nothing")
    m.add_argument("--force", action="store_true",
                   help="write the result even when its quality is poor (default: a poor fit is refused, nothing "
                        "written, exit 2)")
    m.set_defaults(func=run_mounting)


def _window(text: str | None, option: str):
    from ..errors import UsageError
    if text is None:
        return None
    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise UsageError(f"{option}: expected T0:T1 in seconds, got {text!r}") from None
    if not b > a:
        raise UsageError(f"{option}: the window must end after it starts, got {text!r}")
    return a, b


def standing_angles_deg(time_s, p_world_joints_m, static_window_s, margin_s: float = 0.5):
    """Median hip and knee flexion (deg) of camera joints in the standing window.

    Parameters
    ----------
    time_s : (F,) frame times, s (camera clock as written).
    p_world_joints_m : (F, 3, 3) hip, knee, ankle, world frame, m (NaN = missing).
    static_window_s : (2,) IMU clock, s. The camera clock is not yet known (offsets up to
        ``margin_s``), so the window is shrunk by ``margin_s`` at each end (by a third of its
        length at most).
    margin_s : float
        s, default 0.5.

    Returns
    -------
    (hip_flexion_deg, knee_flexion_deg, frames) : float, float, int
        NaN and 0 frames when no frame there shows the whole leg.
    """
    import numpy as np

    from ..kinematics.angles import angles_from_joints
    t = np.asarray(time_s, float)
    t0, t1 = (float(x) for x in static_window_s)
    m = min(margin_s, (t1 - t0) / 3.0)
    ang = angles_from_joints(np.asarray(p_world_joints_m, float))
    sel = (t >= t0 + m) & (t <= t1 - m) & np.all(np.isfinite(ang), axis=1)
    if not sel.any():
        return float("nan"), float("nan"), 0
    hip, knee = np.median(ang[sel], axis=0)
    return float(hip), float(knee), int(sel.sum())


def _standing_pose(args, session, static):
    """Standing hip / knee flexion (deg) and where they came from: given, camera, or assumed 0."""
    if args.standing_hip_deg is not None or args.standing_knee_deg is not None:
        return (args.standing_hip_deg or 0.0, args.standing_knee_deg or 0.0, "declared (--standing-hip-deg, "
                "--standing-knee-deg)")
    cam = session.config.camera
    if cam is not None and session.config.markers is not None and session.video_path is not None \
            and session.video_path.is_file():
        from ..camera import track_camera
        tr = track_camera(session)
        hip, knee, n = standing_angles_deg(tr.frame_times_s, tr.p_world_joints_m, static)
        if n > 0:
            return hip, knee, f"camera-only joints, median of {n} frames in the static window"
    return 0.0, 0.0, "assumed straight (no camera in the static window; give --standing-hip-deg, --standing-knee-deg)"


def _onboard_check(session_dir, res, params):
    """``(OnboardHingeCheck, warnings)`` when the session has both on-board orientation files, else None.

    Prints what it found.
    """
    from pathlib import Path

    from ..calibration.mounting import onboard_hinge_check
    from ..errors import InputError
    from ..io.session_import import ONBOARD_FILES, read_onboard
    th, sh = read_onboard(session_dir, "thigh"), read_onboard(session_dir, "shank")
    if th is None or sh is None:
        return None
    try:
        c = onboard_hinge_check(th[0], th[1], sh[0], sh[1], res)
    except ValueError as e:
        raise InputError(str(Path(session_dir) / ONBOARD_FILES["thigh"]), "", str(e)) from None
    print(f"on-board orientation check ({c.samples} samples): hinge axis from the on-board orientations "
          f"{c.axis_difference_deg['thigh']:.1f} deg (thigh sensor) and {c.axis_difference_deg['shank']:.1f} deg "
          f"(shank sensor) from the calibration's; relative rotation about it {c.rotation_range_deg:.0f} deg (2-98%), "
          f"off it by {c.off_axis_deg[0]:.1f} deg median ({c.off_axis_deg[1]:.1f} deg 95%); knee rotation off the segments' z axis with this mounting "
          f"{c.knee_off_hinge_deg[0]:.1f} deg median ({c.knee_off_hinge_deg[1]:.1f} deg 95%)")
    warn = []
    worst = max(c.axis_difference_deg.values())
    if worst > params.onboard_warn_deg:
        warn.append(f"the on-board orientations put the knee's axis {worst:.0f} deg from the calibration's: a "
                    f"wrong walking window, sensors not across one knee, or a poor on-board heading "
                    f"(off a hinge by {c.off_axis_deg[0]:.1f} deg median)")
    return c, warn


def run_mounting(args) -> int:
    from dataclasses import replace
    from datetime import datetime, timezone
    from pathlib import Path

    from ..calibration.mounting import MountingParams, calibrate_mounting
    from ..errors import InputError
    from ..io import read_session, write_session_config
    from .calibrate import _with_record
    static = _window(args.static, "--static")
    walk = _window(args.walk, "--walk")
    session = read_session(args.session, load_reference=False)
    cfg = session.config
    where = "--static/--walk" if (static or walk) else "imu/*.csv"
    try:
        res = calibrate_mounting(session.imu["thigh"], session.imu["shank"], cfg.world.gravity_m_s2, static, walk,
                                 MountingParams())
        hip_deg, knee_deg, pose_source = _standing_pose(args, session, res.static_window_s)
        params = MountingParams(standing_hip_flexion_deg=hip_deg, standing_knee_flexion_deg=knee_deg)
        if hip_deg != 0.0 or knee_deg != 0.0:
            res = calibrate_mounting(session.imu["thigh"], session.imu["shank"], cfg.world.gravity_m_s2,
                                     res.static_window_s, walk, params)
    except ValueError as e:
        raise InputError(str(Path(args.session) / "session.toml"), where, str(e)) from None
    h = res.hinge
    fmt = lambda v: ", ".join(f"{x:.4f}" for x in v)  # noqa: E731
    print(f"static window {res.static_window_s[0]:.2f}..{res.static_window_s[1]:.2f} s, walking "
          f"{res.walk_window_s[0]:.2f}..{res.walk_window_s[1]:.2f} s")
    print(f"standing pose: hip flexion {hip_deg:.1f} deg, knee flexion {knee_deg:.1f} deg ({pose_source})")
    print(f"hinge axis: thigh sensor [{fmt(h.j_thigh_sensor)}], shank sensor [{fmt(h.j_shank_sensor)}]; residual "
          f"{h.residual_rad_s:.3f} rad/s ({100 * h.relative_residual:.1f}% of the rate), {h.starts_agreeing} of "
          f"{params.starts} starts agree")
    print(f"hinge axis off horizontal when standing: thigh {res.hinge_tilt_deg['thigh']:.1f} deg, shank "
          f"{res.hinge_tilt_deg['shank']:.1f} deg; knee flexion while walking {res.knee_flexion_deg[0]:.0f}.."
          f"{res.knee_flexion_deg[1]:.0f} deg")
    for seg in ("thigh", "shank"):
        print(f"[imu.{seg}] q_segment_sensor = [{fmt(res.q_segment_sensor[seg])}]")
    print(f"quality {res.quality:.2f} ({res.quality_label})")
    onboard = _onboard_check(args.session, res, params)
    warnings = list(res.warnings) + (onboard[1] if onboard else [])
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    if args.dry_run:
        if res.quality_label == "poor":
            print("warning: poor mounting calibration: check the windows (--static, --walk)", file=sys.stderr)
        print("(dry run: nothing written)")
        return 0
    if res.quality_label == "poor":
        if not args.force:
            raise InputError(str(Path(args.session) / "session.toml"), "calibration.mounting",
                             f"mounting calibration quality {res.quality:.2f} (poor; 'fair' needs >= 0.30): not "
                             f"written; check the still and walking windows (--static, --walk), or give --force "
                             f"to write it anyway")
        print(f"warning: poor mounting calibration (quality {res.quality:.2f}) written because of --force",
              file=sys.stderr)
    imus = {seg: replace(ic, q_segment_sensor=res.q_segment_sensor[seg]) for seg, ic in cfg.imus.items()}
    record = res.record()
    record["standing_hip_deg"] = round(float(hip_deg), 2)
    record["standing_knee_deg"] = round(float(knee_deg), 2)
    record["standing_pose_source"] = pose_source
    if onboard:
        record.update(onboard[0].record())
    record["date"] = datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    write_session_config(args.session, _with_record(replace(cfg, imus=imus), "mounting", record))
    print(f"written to {Path(args.session) / 'session.toml'}")
    return 0
