"""Static consistency check of a session's frames, mountings and lengths.

Over the first ``static_s`` seconds (the subject stands still, upright), compare what each
sensor says about the leg with what the others and ``session.toml`` say:

``static``
    Each IMU is still: gyroscope spread below ``max_gyro_std_rad_s`` and ``|acc|`` within
    ``acc_norm_tol_m_s2`` of ``world.gravity_m_s2``.
``magnetic``
    Each IMU's field: the angle between field and gravity (the dip) within ``dip_tol_deg``
    of the world field's, and ``|mag|`` within ``mag_norm_tol_frac`` of ``|magnetic_field_uT|``.
``inclination``
    Each segment's long axis (x, distal -> proximal) against the vertical: from the IMU's
    gravity alone (accelerometer + ``q_segment_sensor``) and from the camera (markers back-
    projected with ``q_world_camera``, depth from the markers' apparent size); they must agree
    within ``inclination_tol_deg``.
``image``
    Each segment's axis from the IMU's full orientation (accelerometer + magnetometer),
    projected into the image at the distal marker, against the line between the segment's
    two markers, within ``image_angle_tol_deg``. Needs no depth: catches a camera rolled
    about its optical axis and sensor mountings the inclination alone cannot.
``length``
    Hip-knee and knee-ankle distances seen by the camera against ``subject.*_length_m``,
    within ``length_tol_frac``.
``heading``
    The knee's hinge axis (segment z) heading from each IMU (magnetometer, Wahba) against
    the other IMU (``imu_heading_tol_deg``), and against the normal of the hip-knee-ankle
    plane seen by the camera (``camera_heading_tol_deg``, only when the knee is bent by at
    least ``min_knee_bend_deg`` so that the plane is defined).

``reference.*``, ``position.hip``
    With an optical reference: its segment lengths, inclinations and knee-axis heading
    against ``session.toml`` and the IMUs (checks ``q_world_reference``), and its hip
    against the camera's (checks that camera and reference share the world origin).

Each failed item names the likely cause (sensor upside down, wrong camera rotation, wrong
lengths, magnetic disturbance). The thresholds are documented in ``docs/calibration.md``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..camera.depth import area_depth_m
from ..camera.detect import DetectParams, MarkerDetector
from ..camera.geometry import area_scale, project, undistort_normalized
from ..errors import InputError
from ..io.video import VideoReader, read_first_frame
from ..rotations import quat_conj, quat_mul, quat_rotate
from .frames import DOWN_WORLD, heading_deg_of, q_world_sensor_from_static, static_imu

__all__ = ["CheckParams", "CheckItem", "CheckReport", "check_session", "format_report", "detect_markers_3d",
           "detect_hip_pixel"]

UP_WORLD = -DOWN_WORLD


@dataclass(frozen=True)
class CheckParams:
    """Thresholds of :func:`check_session` (see the module docstring).

    Attributes
    ----------
    static_s : float
        Static interval at the start of the session, seconds. Default 2.
    max_frames : int
        Video frames of that interval used (evenly spread). Default 10.
    max_gyro_std_rad_s : float
        Default 0.05 rad/s.
    acc_norm_tol_m_s2 : float
        Default 0.5 m/s^2.
    dip_tol_deg : float
        Default 8 deg.
    mag_norm_tol_frac : float
        Default 0.25.
    inclination_tol_deg : float
        Default 15 deg: the camera's depth from marker size is the weak part (a few percent
        of the distance, i.e. several degrees of tilt towards or away from the camera).
    image_angle_tol_deg : float
        Default 8 deg: the segment axis in the image, IMU (full orientation) against the
        marker line; needs no depth (unreported sensor misalignment and soft tissue add a
        few degrees: up to 4.4 deg on simulated ``lab`` sessions).
    length_tol_frac : float
        Default 0.15.
    imu_heading_tol_deg : float
        Default 15 deg.
    camera_heading_tol_deg : float
        Default 45 deg: coarse, the camera sees the leg's plane nearly face-on and its normal
        depends on depth differences of a few centimetres.
    min_knee_bend_deg : float
        Default 12 deg.
    reference_length_tol_frac, reference_inclination_tol_deg, reference_heading_tol_deg : float
        The same comparisons against the optical reference's joint centres (accurate, so
        tighter): defaults 0.05, 8 deg (IMU misalignment: up to 5 deg on simulated ``lab``
        sessions), 15 deg.
    position_tol_m : float
        Hip seen by the camera against the reference's hip, world frame. Default 0.15 m.
    """

    static_s: float = 2.0
    max_frames: int = 10
    max_gyro_std_rad_s: float = 0.05
    acc_norm_tol_m_s2: float = 0.5
    dip_tol_deg: float = 8.0
    mag_norm_tol_frac: float = 0.25
    inclination_tol_deg: float = 15.0
    image_angle_tol_deg: float = 8.0
    length_tol_frac: float = 0.15
    imu_heading_tol_deg: float = 15.0
    camera_heading_tol_deg: float = 45.0
    min_knee_bend_deg: float = 12.0
    reference_length_tol_frac: float = 0.05
    reference_inclination_tol_deg: float = 8.0
    reference_heading_tol_deg: float = 15.0
    position_tol_m: float = 0.15


@dataclass
class CheckItem:
    """One comparison: ``status`` is ``"ok"``, ``"fail"`` or ``"skipped"``."""

    name: str
    status: str
    message: str
    value: float = float("nan")
    threshold: float = float("nan")
    cause: str = ""


@dataclass
class CheckReport:
    """All items, plus the numbers behind them (``details``)."""

    items: list = field(default_factory=list)
    details: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return all(i.status != "fail" for i in self.items)

    def item(self, name: str) -> CheckItem:
        for i in self.items:
            if i.name == name:
                return i
        raise KeyError(name)

    def to_dict(self) -> dict:
        def clean(v):
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple, np.ndarray)):
                return [clean(x) for x in np.asarray(v).tolist()] if isinstance(v, np.ndarray) else [clean(x) for x in v]
            if isinstance(v, (float, np.floating)):
                return None if not np.isfinite(v) else float(v)
            return v
        return {"ok": self.ok, "items": [clean(asdict(i)) for i in self.items], "details": clean(self.details)}


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    c = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _wrap_deg(x: float) -> float:
    return float((x + 180.0) % 360.0 - 180.0)


# ----------------------------------------------------------------------------- camera side

def _blobs(frame, color: str):
    """Centroids ``(n, 2)``, areas ``(n,)`` and second moments ``(n, 2, 2)`` of marker-coloured
    blobs, from :class:`legtrack.camera.detect.MarkerDetector`."""
    b = MarkerDetector(DetectParams(color=color)).detect(frame)
    return (np.column_stack([b.u_px, b.v_px]).reshape(-1, 2), np.asarray(b.area_px, float).reshape(-1),
            np.asarray(b.cov_px2, float).reshape(-1, 2, 2))


def detect_markers_3d(frame, cam, markers_cfg):
    """The three largest marker blobs of one frame, in the world frame, ordered hip, knee, ankle.

    Depth comes from each blob's apparent size with the camera package's area model
    (:func:`legtrack.camera.depth.area_depth_m`, ``Z = sqrt(A |n . r| / a)``): the marker
    faces the camera along its ray, tilted by ``t`` about one of its axes, so
    ``|n . r| = cos t |r|`` with the foreshortening ``cos t = sqrt(lambda_min / lambda_max)``
    of the blob's second moments, and ``a`` is the pixel area in normalised-image units
    (:func:`legtrack.camera.geometry.area_scale`, lens distortion included). The markers are
    then ordered by height in the world (the subject is upright): highest is the hip.

    Returns
    -------
    p_world_m : ndarray (3, 3) or None
        Marker centres (hip, knee, ankle), world frame; ``None`` with fewer than three blobs.
    uv_px : ndarray (3, 2) or None
    """
    uv, area, cov = _blobs(frame, markers_cfg.color)
    if len(uv) < 3:
        return None, None
    keep = np.argsort(-area)[:3]
    uv, area, cov = uv[keep], area[keep], cov[keep]
    lam = np.linalg.eigvalsh(cov)
    # Foreshortening of a square tilted about one of its axes: minor/major = cos(tilt); blur
    # (pixel box, 4:2:0 chroma) adds about 0.4 px^2 of variance to both axes.
    blur = 0.4
    cos_tilt = np.sqrt(np.clip((lam[:, 0] - blur) / np.maximum(lam[:, 1] - blur, 1e-9), 0.05, 1.0))
    rays = np.column_stack([undistort_normalized(uv, cam), np.ones(len(uv))])  # r = (x', y', 1)
    z = area_depth_m(np.maximum(area, 1e-9) * area_scale(uv, cam), markers_cfg.side_m ** 2,
                     cos_tilt * np.linalg.norm(rays, axis=1))
    p_cam = rays * z[:, None]
    p_world = quat_rotate(cam.q_world_camera, p_cam) + np.asarray(cam.p_world_camera_m, float)
    order = np.argsort(p_world @ DOWN_WORLD)  # smallest "down" = highest first
    return p_world[order], uv[order]


def _frame_times(session, n_frames_hint: int | None = None):
    cam = session.config.camera
    if session.frame_times_s is not None:
        return session.frame_times_s
    n = n_frames_hint or 100000
    return cam.t0_s + np.arange(n) / cam.fps


def _read_static_frames(session, t0: float, t1: float, max_frames: int):
    """Frames (BGR) whose times fall in ``[t0, t1]``, at most ``max_frames`` spread evenly."""
    try:
        reader = VideoReader(session.video_path)
    except InputError:
        return []
    with reader:
        times = _frame_times(session, reader.info.frame_count)
        idx = np.flatnonzero((times >= t0) & (times <= t1))
        if idx.size == 0:
            return []
        want = idx[np.unique(np.linspace(0, idx.size - 1, min(max_frames, idx.size)).round().astype(int))]
        try:
            return [fr for _, fr in reader.frames(want)]
        except InputError:
            return []


def detect_hip_pixel(root, cfg, q_world_camera) -> list:
    """The hip marker's pixel in the first frame of a session's video (highest of the three markers)."""
    cam = replace(cfg.camera, q_world_camera=np.asarray(q_world_camera, float))
    path = root / cam.file
    try:
        frame = read_first_frame(path)
    except InputError:
        raise InputError(str(path), "frame 0",
                         "cannot read the first frame to find the hip marker (give --hip-pixel)") from None
    if cfg.markers is None:
        raise InputError(f"{root}/session.toml", "key markers", "no [markers] section (give --hip-pixel)")
    _, uv = detect_markers_3d(frame, cam, cfg.markers)
    if uv is None:
        raise InputError(str(path), "frame 0", "fewer than three markers found in the first frame (give --hip-pixel)")
    return [float(uv[0, 0]), float(uv[0, 1])]


# ----------------------------------------------------------------------------- the check

def check_session(session, params: CheckParams = CheckParams()) -> CheckReport:
    """Compare IMUs, camera and ``session.toml`` over the first static seconds.

    Parameters
    ----------
    session : legtrack.io.Session
    params : CheckParams

    Returns
    -------
    CheckReport
        ``report.ok`` is False when any item failed.
    """
    cfg = session.config
    rep = CheckReport()
    g = cfg.world.gravity_m_s2
    m_world = np.asarray(cfg.world.magnetic_field_uT, float)
    dip_world = _angle_deg(m_world, DOWN_WORLD)
    t_start = max(float(rec.time_s[0]) for rec in session.imu.values())
    t_end = t_start + params.static_s
    imu = {}
    for seg, rec in session.imu.items():
        ic = cfg.imus[seg]
        try:
            st = static_imu(rec, params.static_s, t_start)
        except ValueError as e:
            rep.items.append(CheckItem(f"static.{seg}", "fail", f"{seg} IMU: {e}", cause="no static data"))
            continue
        acc_n = float(np.linalg.norm(st.acc_m_s2))
        still = st.gyr_std_rad_s <= params.max_gyro_std_rad_s and abs(acc_n - g) <= params.acc_norm_tol_m_s2
        rep.items.append(CheckItem(
            f"static.{seg}", "ok" if still else "fail",
            f"{seg} IMU over {st.t0_s:.2f}-{st.t1_s:.2f} s: gyro std {st.gyr_std_rad_s:.3f} rad/s, |acc| {acc_n:.2f} m/s^2",
            st.gyr_std_rad_s, params.max_gyro_std_rad_s,
            "" if still else "the leg moves during the first seconds (the check needs the subject standing still), "
                             "or the accelerometer is not in m/s^2"))
        down_seg = quat_rotate(ic.q_segment_sensor, st.down_sensor)
        incl_imu = _angle_deg(-down_seg, [1.0, 0.0, 0.0])  # angle between segment x and up
        d = {"acc_m_s2": st.acc_m_s2, "mag_uT": st.mag_uT, "inclination_deg": incl_imu, "down_segment": down_seg}
        if np.all(np.isfinite(st.mag_uT)):
            dip = _angle_deg(st.mag_uT, st.down_sensor)
            ratio = float(np.linalg.norm(st.mag_uT) / np.linalg.norm(m_world))
            ok = abs(dip - dip_world) <= params.dip_tol_deg and abs(ratio - 1.0) <= params.mag_norm_tol_frac
            rep.items.append(CheckItem(
                f"magnetic.{seg}", "ok" if ok else "fail",
                f"{seg} IMU field: dip {dip:.1f} deg (world {dip_world:.1f}), |mag| {ratio:.2f} x world",
                abs(dip - dip_world), params.dip_tol_deg,
                "" if ok else "magnetic disturbance near the sensor (iron, electronics), or world.magnetic_field_uT "
                              "does not describe this place"))
            d.update(dip_deg=dip, mag_ratio=ratio)
            try:
                q_ws = q_world_sensor_from_static(st.acc_m_s2, st.mag_uT, m_world)
            except ValueError:
                q_ws = None  # field along gravity: no heading (the magnetic item has failed already)
            if q_ws is not None:
                q_wseg = quat_mul(q_ws, quat_conj(ic.q_segment_sensor))
                d.update(q_world_segment=q_wseg, z_heading_deg=heading_deg_of(quat_rotate(q_wseg, [0.0, 0.0, 1.0])))
        else:
            rep.items.append(CheckItem(f"magnetic.{seg}", "skipped", f"{seg} IMU has no magnetometer"))
        imu[seg] = d
    rep.details["imu"] = imu

    # Heading agreement between the two IMUs (knee hinge axis = segment z for both).
    if all("z_heading_deg" in imu.get(s, {}) for s in ("thigh", "shank")):
        dz = abs(_wrap_deg(imu["thigh"]["z_heading_deg"] - imu["shank"]["z_heading_deg"]))
        ok = dz <= params.imu_heading_tol_deg
        rep.items.append(CheckItem(
            "heading.imus", "ok" if ok else "fail",
            f"knee axis heading: thigh IMU {imu['thigh']['z_heading_deg']:.1f} deg, shank IMU "
            f"{imu['shank']['z_heading_deg']:.1f} deg (differ by {dz:.1f})", dz, params.imu_heading_tol_deg,
            "" if ok else "magnetic disturbance at one sensor, a sensor mounted upside down, or a "
                          "q_segment_sensor heading (rotation about the segment's long axis) is wrong"))

    J_ref = _check_reference(session, imu, rep, params, t_start, t_end)

    cam = cfg.camera
    if cam is None or session.video_path is None or not session.video_path.is_file():
        rep.items.append(CheckItem("camera", "skipped", "no camera video: camera comparisons skipped"))
        return rep
    frames = _read_static_frames(session, t_start, t_end, params.max_frames)
    P, UV = [], []
    for fr in frames:
        p, uv = detect_markers_3d(fr, cam, cfg.markers)
        if p is not None:
            P.append(p)
            UV.append(uv)
    if not P:
        rep.items.append(CheckItem("camera", "fail",
                                   f"three markers not found in any of {len(frames)} frames of the static interval",
                                   cause="markers hidden, wrong markers.color, or the video does not start static"))
        return rep
    n_with = len(P)
    P = np.median(np.array(P), axis=0)  # (3 markers, 3)
    UV = np.median(np.array(UV), axis=0)  # (3 markers, 2)
    # Joint centres: remove the marker offsets with the IMU's segment orientation where available.
    J = P.copy()
    for j, name in enumerate(("hip", "knee", "ankle")):
        pl = cfg.markers.placement(name)
        q = imu.get(pl.segment, {}).get("q_world_segment")
        if q is not None and np.any(pl.offset_m):
            J[j] = P[j] - quat_rotate(q, pl.offset_m)
    seg_vec = {"thigh": J[0] - J[1], "shank": J[1] - J[2]}
    rep.details["camera"] = {"frames_read": len(frames), "frames_with_markers": n_with, "p_world_joints_m": J}

    # Inclination: IMU gravity vs camera.
    diffs = {}
    for seg, v in seg_vec.items():
        incl_cam = _angle_deg(v, UP_WORLD)
        if seg not in imu:
            continue
        diffs[seg] = imu[seg]["inclination_deg"] - incl_cam
        rep.details["camera"][f"{seg}_inclination_deg"] = incl_cam
    # In the image: the IMU's segment axis (full orientation) projected at the distal marker, against
    # the line between the two markers. Depth-free, so tighter than the inclination.
    img = {}
    for seg, (jp, jd) in (("thigh", (0, 1)), ("shank", (1, 2))):
        q = imu.get(seg, {}).get("q_world_segment")
        if q is None:
            continue
        x_cam = quat_rotate(quat_conj(cam.q_world_camera), quat_rotate(q, [1.0, 0.0, 0.0]))
        p_d = quat_rotate(quat_conj(cam.q_world_camera), P[jd] - cam.p_world_camera_m)
        uv_pred = project(np.array([p_d, p_d + 0.1 * x_cam]), cam)
        pred, meas = uv_pred[1] - uv_pred[0], UV[jp] - UV[jd]
        img[seg] = float(np.degrees(np.arctan2(pred[0] * meas[1] - pred[1] * meas[0], pred @ meas)))
    rep.details["camera"]["image_angle_deg"] = img

    def same_offset(d: dict, tol: float) -> bool:
        return len(d) == 2 and all(abs(x) > tol for x in d.values()) and \
            abs(_wrap_deg(d["thigh"] - d["shank"])) <= tol

    for seg, dd in diffs.items():
        ok = abs(dd) <= params.inclination_tol_deg
        if ok:
            cause = ""
        elif imu[seg]["inclination_deg"] > 120.0:
            cause = (f"the {seg} sensor is mounted upside down (or its q_segment_sensor is wrong): its gravity says "
                     f"the segment points down")
        elif same_offset(diffs, params.inclination_tol_deg):
            cause = "camera rotation (q_world_camera) wrong: both segments disagree with the IMUs by the same amount"
        else:
            cause = f"the {seg} sensor's mounting (q_segment_sensor) is wrong, or a marker is mis-identified"
        rep.items.append(CheckItem(
            f"inclination.{seg}", "ok" if ok else "fail",
            f"{seg} tilt from vertical: IMU {imu[seg]['inclination_deg']:.1f} deg, camera "
            f"{imu[seg]['inclination_deg'] - dd:.1f} deg", abs(dd), params.inclination_tol_deg, cause))
    for seg, da in img.items():
        ok = abs(da) <= params.image_angle_tol_deg
        if ok:
            cause = ""
        elif abs(da) > 120.0:
            cause = f"the {seg} sensor is mounted upside down (or its q_segment_sensor is wrong)"
        elif same_offset(img, params.image_angle_tol_deg):
            cause = ("camera rotation (q_world_camera) wrong, about the optical axis: both segments are rotated by the "
                     "same angle in the image")
        else:
            cause = (f"the {seg} sensor's mounting (q_segment_sensor) is wrong, a magnetic disturbance at it, "
                     f"or a marker is mis-identified")
        rep.items.append(CheckItem(
            f"image.{seg}", "ok" if ok else "fail",
            f"{seg} axis in the image: the IMU's direction is {da:+.1f} deg from the camera's marker line",
            abs(da), params.image_angle_tol_deg, cause))

    # Lengths.
    ratios = {seg: float(np.linalg.norm(v) / cfg.subject.length_m(seg)) for seg, v in seg_vec.items()}
    same_scale = abs(ratios["thigh"] - ratios["shank"]) <= params.length_tol_frac
    for seg, r in ratios.items():
        ok = abs(r - 1.0) <= params.length_tol_frac
        cause = "" if ok else (
            "camera scale wrong: fx_px/fy_px or markers.side_m (both segments off by the same factor)"
            if same_scale else f"subject.{seg}_length_m in session.toml is wrong (or a marker is mis-identified)")
        rep.items.append(CheckItem(
            f"length.{seg}", "ok" if ok else "fail",
            f"{seg} length seen by the camera {np.linalg.norm(seg_vec[seg]):.3f} m, session.toml "
            f"{cfg.subject.length_m(seg):.3f} m ({(r - 1) * 100:+.0f}%)", abs(r - 1.0), params.length_tol_frac, cause))

    # Heading: hip-knee-ankle plane normal (knee hinge axis) vs the IMUs' segment z.
    a, b = seg_vec["thigh"], seg_vec["shank"]
    bend = _angle_deg(a, b)
    rep.details["camera"]["knee_bend_deg"] = bend
    heads = [imu[s]["z_heading_deg"] for s in ("thigh", "shank") if "z_heading_deg" in imu.get(s, {})]
    bend_imu = float("nan")
    if len(heads) == 2:
        bend_imu = _angle_deg(quat_rotate(imu["thigh"]["q_world_segment"], [1.0, 0, 0]),
                              quat_rotate(imu["shank"]["q_world_segment"], [1.0, 0, 0]))
    rep.details["imu_knee_bend_deg"] = bend_imu
    if not heads:
        rep.items.append(CheckItem("heading.camera", "skipped", "no IMU heading (no magnetometer)"))
    elif not np.isfinite(bend_imu) or min(bend, bend_imu) < params.min_knee_bend_deg:
        rep.items.append(CheckItem("heading.camera", "skipped",
                                   f"knee bent {min(bend, bend_imu):.1f} deg < {params.min_knee_bend_deg:g} (camera "
                                   f"{bend:.1f}, IMUs {bend_imu:.1f}): the hip-knee-ankle plane is undefined, camera "
                                   f"heading not checkable"))
    else:
        # Thigh frame: x up the thigh, y anterior, z = x cross y (left). A flexed knee puts the ankle
        # behind the knee, so the shank's x = cos(b) x_t + sin(b) y_t and thigh_x cross shank_x = sin(b) z:
        # the plane normal is the segments' z axis, sign included.
        n = np.cross(a, b)
        h_cam = heading_deg_of(n)
        h_imu = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(heads))))))
        dh = abs(_wrap_deg(h_cam - h_imu))
        ok = dh <= params.camera_heading_tol_deg
        rep.items.append(CheckItem(
            "heading.camera", "ok" if ok else "fail",
            f"knee axis heading: camera {h_cam:.1f} deg, IMUs {h_imu:.1f} deg (differ by {dh:.1f})",
            dh, params.camera_heading_tol_deg,
            "" if ok else "camera heading (q_world_camera about the vertical) wrong, or a magnetic disturbance "
                          "common to both sensors"))
    if J_ref is not None:
        d = float(np.linalg.norm(J[0] - J_ref[0]))
        ok = d <= params.position_tol_m
        rep.items.append(CheckItem(
            "position.hip", "ok" if ok else "fail",
            f"hip seen by the camera is {d:.3f} m from the reference's hip (world frame)", d, params.position_tol_m,
            "" if ok else "p_world_camera_m or p_world_reference_m wrong (they must share the world origin), or "
                          "the camera's depth scale (fx_px, markers.side_m)"))
    return rep


def _check_reference(session, imu: dict, rep: CheckReport, params: CheckParams, t0: float, t1: float):
    """Reference items: lengths, inclinations and knee-axis heading against ``session.toml`` and the IMUs.

    Returns the median reference joints in the world frame ``(3, 3)``, or None.
    """
    cfg = session.config
    ref = session.reference
    if ref is None or cfg.reference is None:
        return None
    sel = (ref.time_s >= t0) & (ref.time_s <= t1)
    pts = ref.points_m[sel]
    pts = pts[np.all(np.isfinite(pts), axis=(1, 2))]
    if len(pts) == 0:
        rep.items.append(CheckItem("reference", "skipped", "no complete reference sample in the static interval"))
        return None
    Jw = cfg.reference.to_world(np.median(pts, axis=0))
    seg_vec = {"thigh": Jw[0] - Jw[1], "shank": Jw[1] - Jw[2]}
    rep.details["reference"] = {"p_world_joints_m": Jw, "samples": int(len(pts))}
    diffs = {}
    for seg, v in seg_vec.items():
        L = float(np.linalg.norm(v))
        r = L / cfg.subject.length_m(seg)
        ok = abs(r - 1.0) <= params.reference_length_tol_frac
        rep.items.append(CheckItem(
            f"reference.length.{seg}", "ok" if ok else "fail",
            f"{seg} length in the reference {L:.3f} m, session.toml {cfg.subject.length_m(seg):.3f} m "
            f"({(r - 1) * 100:+.1f}%)", abs(r - 1.0), params.reference_length_tol_frac,
            "" if ok else f"subject.{seg}_length_m wrong, or the reference's units/joint labels"))
        if seg in imu:
            diffs[seg] = imu[seg]["inclination_deg"] - _angle_deg(v, UP_WORLD)
    both = len(diffs) == 2 and all(abs(x) > params.reference_inclination_tol_deg for x in diffs.values())
    for seg, dd in diffs.items():
        ok = abs(dd) <= params.reference_inclination_tol_deg
        if ok:
            cause = ""
        elif imu[seg]["inclination_deg"] > 120.0:
            cause = f"the {seg} sensor is mounted upside down (or its q_segment_sensor is wrong)"
        elif both:
            cause = "q_world_reference wrong (the reference's vertical axis?): both segments disagree with the IMUs"
        else:
            cause = f"the {seg} sensor's mounting (q_segment_sensor) is wrong"
        rep.items.append(CheckItem(
            f"reference.inclination.{seg}", "ok" if ok else "fail",
            f"{seg} tilt from vertical: IMU {imu[seg]['inclination_deg']:.1f} deg, reference "
            f"{imu[seg]['inclination_deg'] - dd:.1f} deg", abs(dd), params.reference_inclination_tol_deg, cause))
    heads = [imu[s]["z_heading_deg"] for s in ("thigh", "shank") if "z_heading_deg" in imu.get(s, {})]
    bend = _angle_deg(seg_vec["thigh"], seg_vec["shank"])
    if heads and bend >= params.min_knee_bend_deg:
        h_ref = heading_deg_of(np.cross(seg_vec["thigh"], seg_vec["shank"]))
        h_imu = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(heads))))))
        dh = abs(_wrap_deg(h_ref - h_imu))
        ok = dh <= params.reference_heading_tol_deg
        rep.items.append(CheckItem(
            "reference.heading", "ok" if ok else "fail",
            f"knee axis heading: reference {h_ref:.1f} deg, IMUs {h_imu:.1f} deg (differ by {dh:.1f})", dh,
            params.reference_heading_tol_deg,
            "" if ok else "q_world_reference heading wrong (--heading-deg, --heading-axis), or a magnetic "
                          "disturbance common to both sensors"))
    else:
        rep.items.append(CheckItem("reference.heading", "skipped",
                                   f"knee bent {bend:.1f} deg < {params.min_knee_bend_deg:g} in the reference "
                                   f"(or no IMU heading): heading not checkable"))
    return Jw


def format_report(rep: CheckReport) -> str:
    """Human-readable lines: one per item, causes indented under failures, then a verdict."""
    lines = []
    for it in rep.items:
        tag = {"ok": "ok  ", "fail": "FAIL", "skipped": "skip"}[it.status]
        lines.append(f"[{tag}] {it.name}: {it.message}")
        if it.status == "fail" and it.cause:
            lines.append(f"       likely cause: {it.cause}")
    n_fail = sum(i.status == "fail" for i in rep.items)
    lines.append("consistent" if n_fail == 0 else f"INCONSISTENT: {n_fail} check(s) failed")
    return "\n".join(lines)
