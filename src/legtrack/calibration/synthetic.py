"""Small synthetic calibration scenes with known answers (tests, and a dry run of the docs).

:func:`make_static_leg_session` writes a short session folder of a subject standing still:
two static IMUs (gravity + earth field + noise), a video of the three green square markers
seen by a known camera (``cv2.projectPoints`` of the marker corners, anti-aliased polygons,
noise), and a ``session.toml``. Faults can be injected to test :mod:`legtrack.calibration.check`:
a sensor mounted upside down, a wrong ``q_world_camera`` written, a wrong length written,
a magnetic disturbance at one sensor.

:func:`project_world_points` projects world points into a camera (used to make pendulum
and compass lines with known answers).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..constants import EARTH_FIELD_NED_UT, GRAVITY_M_S2
from ..io import write_session
from ..io.model import (CameraConfig, ImuConfig, ImuRecording, MarkerPlacement, MarkersConfig, Reference,
                        ReferenceConfig, SessionConfig, Subject, World)
from ..rotations import matrix_to_quat, quat_conj, quat_from_axis_angle, quat_mul, quat_rotate, quat_to_matrix

__all__ = ["project_world_points", "look_at_q_world_camera", "make_static_leg_session"]


def project_world_points(p_world_m, q_world_camera, p_world_camera_m, K, distortion) -> np.ndarray:
    """Pixels ``(N, 2)`` of world points ``(N, 3)`` (OpenCV projection with distortion)."""
    import cv2
    P = np.atleast_2d(np.asarray(p_world_m, float))
    p_cam = quat_rotate(quat_conj(q_world_camera), P - np.asarray(p_world_camera_m, float))
    uv, _ = cv2.projectPoints(p_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.asarray(K, float),
                              np.asarray(distortion, float))
    return uv.reshape(-1, 2)


def look_at_q_world_camera(forward_world, down_hint_world=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``q_world_camera`` of a camera whose optical axis (z) is ``forward_world`` and whose
    image y axis is as close as possible to ``down_hint_world`` (no roll)."""
    z = np.asarray(forward_world, float)
    z = z / np.linalg.norm(z)
    y = np.asarray(down_hint_world, float)
    y = y - (y @ z) * z
    y = y / np.linalg.norm(y)
    x = np.cross(y, z)
    return matrix_to_quat(np.column_stack([x, y, z]))


def _rz(deg):
    return quat_from_axis_angle([0.0, 0.0, 1.0], np.deg2rad(deg))


def make_static_leg_session(out_dir, *, heading_deg: float = 30.0, hip_flexion_deg: float = 8.0,
                            knee_bend_deg: float = 20.0, thigh_length_m: float = 0.42, shank_length_m: float = 0.43,
                            duration_s: float = 2.5, imu_rate_hz: float = 100.0, fps: float = 10.0,
                            camera_distance_m: float = 2.0, camera_tilt_deg: float = 5.0, noise: bool = True,
                            thigh_upside_down: bool = False, camera_rotation_error_deg: float = 0.0,
                            camera_rotation_error_axis=(1.0, 0.0, 0.0),
                            thigh_length_written_m: float | None = None, shank_mag_heading_error_deg: float = 0.0,
                            reference_heading_deg: float | None = 70.0, reference_calibrated: bool = True,
                            seed: int = 0):
    """Write a static, right-leg session and return ``(path, truth)``.

    Parameters
    ----------
    heading_deg : float
        Compass heading the subject faces (segment y, anterior).
    hip_flexion_deg, knee_bend_deg : float
        Static posture: the thigh's tilt forward and the knee's flexion.
    camera_distance_m : float
        Camera on the subject's right, this far from the knee, looking at it, tilted down
        by ``camera_tilt_deg``.
    noise : bool
        Sensor noise (acc 0.05 m/s^2, gyro 0.005 rad/s, mag 0.5 uT per sample) and image noise.
    thigh_upside_down : bool
        The thigh sensor is really mounted rotated 180 deg about the segment's y axis while
        ``session.toml`` says identity.
    camera_rotation_error_deg : float
        ``q_world_camera`` written rotated by this about ``camera_rotation_error_axis``
        (camera frame; default x: a pitch error; ``(0, 0, 1)``: a roll about the optical axis).
    thigh_length_written_m : float, optional
        Length written into ``session.toml`` instead of the true one.
    shank_mag_heading_error_deg : float
        The field at the shank sensor rotated about the vertical by this (a local disturbance).
    reference_heading_deg : float or None
        Also write ``reference.csv``: the joints in a z-up lab frame whose x axis has this
        compass heading and whose origin is at world ``(1.0, -2.0, 0.9)``. ``None``: no reference.
    reference_calibrated : bool
        Write the true ``q_world_reference`` / ``p_world_reference_m`` (default), or an
        uncalibrated ``[reference]`` (identity, zero) for ``calibrate reference-world`` to fill.

    Returns
    -------
    path : Path
    truth : dict
        ``q_world_thigh``, ``q_world_shank``, ``q_world_camera``, ``p_world_camera_m``,
        ``joints_m`` (3, 3) world, ``K``, ``distortion``, ``R_world_reference``, ``p_world_reference_m``.
    """
    import cv2

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    g = GRAVITY_M_S2
    m_world = EARTH_FIELD_NED_UT.copy()
    # Segment frames at heading 0: x up, y north (anterior), z = x cross y = west (left).
    base = matrix_to_quat(np.column_stack([[0, 0, -1.0], [1.0, 0, 0], np.cross([0, 0, -1.0], [1.0, 0, 0])]))
    q_wt = quat_mul(quat_mul(_rz(heading_deg), base), quat_from_axis_angle([0, 0, 1.0], np.deg2rad(-hip_flexion_deg)))
    q_ws = quat_mul(q_wt, quat_from_axis_angle([0, 0, 1.0], np.deg2rad(knee_bend_deg)))
    hip = np.zeros(3)
    knee = hip + quat_rotate(q_wt, [-thigh_length_m, 0, 0])
    ankle = knee + quat_rotate(q_ws, [-shank_length_m, 0, 0])
    offset = np.array([0.0, 0.0, -0.05])  # lateral on a right leg
    side_m = 0.05
    markers = {"hip": (hip, q_wt), "knee": (knee, q_wt), "ankle": (ankle, q_ws)}
    # Camera on the right (lateral = -z of the thigh), looking at the knee, tilted down.
    lateral = quat_rotate(q_wt, [0, 0, -1.0])
    lateral[2] = 0.0
    lateral /= np.linalg.norm(lateral)
    p_cam = knee + camera_distance_m * lateral + np.array([0, 0, -camera_distance_m * np.tan(np.deg2rad(camera_tilt_deg))])
    q_wc = look_at_q_world_camera(knee - p_cam)
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    dist = np.array([-0.1, 0.02, 0.0, 0.0, 0.0])
    W, H = 640, 480
    n_frames = int(round(duration_s * fps))
    # Video.
    corners = np.array([[1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]], float) * side_m / 2
    path_video = out / "video.mp4"
    writer = cv2.VideoWriter(str(path_video), cv2.VideoWriter_fourcc(*"mp4v"), fps, (W, H), True)
    bg = np.array([105.0, 110.0, 115.0])
    green = np.array([50.0, 190.0, 45.0])
    polys = []
    for name, (joint, q) in markers.items():
        c = joint + quat_rotate(q, offset)
        # Edges sampled densely so that lens distortion bends them as it should.
        s_ = np.linspace(0.0, 1.0, 9)[:-1, None]
        edge = np.vstack([corners[k] + s_ * (corners[(k + 1) % 4] - corners[k]) for k in range(4)])
        polys.append(project_world_points(c + quat_rotate(q, edge), q_wc, p_cam, K, dist))
    base_img = np.tile(bg, (H, W, 1))
    SS = 8  # coverage from an 8x8 supersampled mask per marker
    for uv in polys:
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 2
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 3
        mask = np.zeros(((v1 - v0) * SS, (u1 - u0) * SS), np.uint8)
        # pixel centres are integers: pixel (u, v) covers [u - 0.5, u + 0.5]
        pts = np.round((uv - [u0 - 0.5, v0 - 0.5]) * SS - 0.5).astype(np.int32)
        cv2.fillPoly(mask, [pts], 255)
        cover = mask.reshape(v1 - v0, SS, u1 - u0, SS).mean(axis=(1, 3)) / 255.0
        sub = base_img[v0:v1, u0:u1]
        base_img[v0:v1, u0:u1] = sub * (1 - cover[..., None]) + green * cover[..., None]
    for i in range(n_frames):
        img = base_img + (rng.normal(0, 2.0, base_img.shape) if noise else 0.0)
        writer.write(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    writer.release()
    # IMUs.
    q_seg_sensor_true = {"thigh": quat_from_axis_angle([0, 1.0, 0], np.pi) if thigh_upside_down else
                         np.array([1.0, 0, 0, 0]), "shank": np.array([1.0, 0, 0, 0])}
    n = int(round(duration_s * imu_rate_hz))
    t = np.arange(n) / imu_rate_hz
    imu = {}
    for seg, q_wseg in (("thigh", q_wt), ("shank", q_ws)):
        q_w_sensor = quat_mul(q_wseg, q_seg_sensor_true[seg])
        m = m_world if not (seg == "shank" and shank_mag_heading_error_deg) else \
            quat_rotate(_rz(shank_mag_heading_error_deg), m_world)
        acc = quat_rotate(quat_conj(q_w_sensor), np.array([0, 0, -g]))
        mag = quat_rotate(quat_conj(q_w_sensor), m)
        s = 1.0 if noise else 0.0
        imu[seg] = ImuRecording(t, s * rng.normal(0, 0.005, (n, 3)), acc + s * rng.normal(0, 0.05, (n, 3)),
                                mag + s * rng.normal(0, 0.5, (n, 3)))
    q_written = q_wc if not camera_rotation_error_deg else \
        quat_mul(q_wc, quat_from_axis_angle(camera_rotation_error_axis, np.deg2rad(camera_rotation_error_deg)))
    cam = CameraConfig(file="video.mp4", fps=fps, width_px=W, height_px=H, fx_px=600.0, fy_px=600.0, cx_px=319.5,
                       cy_px=239.5, distortion=dist, q_world_camera=q_written, p_world_camera_m=p_cam)
    place = lambda seg: MarkerPlacement(seg, offset.copy())  # noqa: E731
    mk = MarkersConfig("green", side_m, hip=place("thigh"), knee=place("thigh"), ankle=place("shank"))
    imus = {seg: ImuConfig(seg, f"imu/{seg}.csv", np.array([1.0, 0, 0, 0]),
                           np.array([-0.2, 0.0, 0.06]) if seg == "thigh" else np.array([0.21, 0.0, 0.06]))
            for seg in ("thigh", "shank")}
    subj = Subject("right", thigh_length_written_m or thigh_length_m, shank_length_m)
    reference = ref_cfg = None
    R_wr = p_wr = None
    if reference_heading_deg is not None:
        h = np.deg2rad(reference_heading_deg)
        x_r, z_r = np.array([np.cos(h), np.sin(h), 0.0]), np.array([0.0, 0.0, -1.0])
        R_wr = np.column_stack([x_r, np.cross(z_r, x_r), z_r])
        p_wr = np.array([1.0, -2.0, 0.9])
        joints_ref = (np.array([hip, knee, ankle]) - p_wr) @ R_wr  # R_wr^T (p - p_wr)
        tr_ = np.arange(0.0, duration_s, 0.01)
        reference = Reference(tr_, np.repeat(joints_ref[None], len(tr_), axis=0))
        ref_cfg = ReferenceConfig("reference.csv", matrix_to_quat(R_wr), p_wr.copy()) if reference_calibrated else \
            ReferenceConfig("reference.csv", np.array([1.0, 0, 0, 0]), np.zeros(3))
    cfg = SessionConfig(name="synthetic-static", subject=subj, world=World(g, m_world), imus=imus, markers=mk,
                        camera=cam, reference=ref_cfg,
                        extra={"calibration": {"intrinsics": {"source": "synthetic: the true camera"}}})
    write_session(out, cfg, imu, reference=reference)
    truth = {"q_world_thigh": q_wt, "q_world_shank": q_ws, "q_world_camera": q_wc, "p_world_camera_m": p_cam,
             "joints_m": np.array([hip, knee, ankle]), "K": K, "distortion": dist,
             "R_world_camera": quat_to_matrix(q_wc), "R_world_reference": R_wr, "p_world_reference_m": p_wr}
    return out, truth
