"""The scene variety of simulated sessions: ``fixed`` (one scene) or ``wide`` (a scene drawn per seed).

``draw_scene(scenario, realism, seed, finish)`` draws the subject, the motion, the camera, the
markers and the magnetic surroundings of one session from the seed (its own random stream,
so the sensor noise of a seed is the same in both varieties) and returns them as
:class:`~legtrack.simulate.SimParams` field values plus a record of the scene (JSON-able)
for ``truth.npz``. Every range and its source is in ``docs/simulator.md`` ("Scene variety").

A draw is kept only if the standing start is seen as a session checker sees it
(``accept``): every joint and marker in the image with a margin, and each marker within
``MARKER_JOINT_MAX_PX`` of where its joint projects through the written camera pose (the
spec checker's frame-0 test allows 8 px); otherwise the scene is drawn again from the next
sub-stream (``[seed, SCENE_STREAM, attempt]``), so the result is still a function of the seed.
"""
from __future__ import annotations

import numpy as np

from ..errors import UsageError
from .camera_pose import camera_pose, written_camera_pose
from .leg import LegModel
from .params import SimParams
from .render import Camera

VARIETIES = ("fixed", "wide")
SCENE_STREAM = 0x5CE7E
MAX_ATTEMPTS = 400
MARKER_JOINT_MAX_PX = 5.0
EDGE_MARGIN_PX = 25.0
CODECS = {"mp4v": "video.mp4", "MJPG": "video.avi", "FFV1": "video.mkv"}
RESOLUTIONS = ((640, 480), (1280, 720))


def _u(rng, a, b) -> float:
    return float(rng.uniform(a, b))


def _distortion(rng, r_max: float) -> tuple:
    """OpenCV ``(k1, k2, p1, p2, k3)`` whose radial map stays monotonic over the image."""
    r = np.linspace(0.0, 1.05 * r_max, 64)
    while True:
        k1, k2 = _u(rng, -0.30, 0.12), _u(rng, -0.15, 0.15)
        p1, p2 = _u(rng, -0.002, 0.002), _u(rng, -0.002, 0.002)
        if np.all(1 + 3 * k1 * r ** 2 + 5 * k2 * r ** 4 > 0.6):
            return (k1, k2, p1, p2, 0.0)


def _draw(scenario: str, realism: str, rng, base: SimParams) -> tuple[dict, dict]:
    """One candidate scene: ``(SimParams overrides, extra record)``."""
    d, rec = {}, {}
    # ---- subject ----------------------------------------------------------------------------
    d["side"] = "left" if rng.random() < 0.5 else "right"
    d["heading_deg"] = _u(rng, 0.0, 360.0)
    thigh = _u(rng, 0.36, 0.50)
    d["thigh_length_m"] = thigh
    d["shank_length_m"] = float(np.clip(thigh * _u(rng, 0.92, 1.06), 0.34, 0.48))
    d["hip_height_m"] = d["thigh_length_m"] + d["shank_length_m"] + _u(rng, 0.065, 0.085)
    # ---- motion -----------------------------------------------------------------------------
    d["pelvis_3d"] = True
    if scenario == "walk":
        rec["walking_speed_m_s"] = _u(rng, 0.8, 1.6)
        rec["overground"] = bool(rng.random() < 0.4) or base.overground_speed_m_s > 0
        d["hip_adduction_scale"] = _u(rng, 0.7, 1.3)
        d["hip_rotation_scale"] = _u(rng, 0.6, 1.3)
        d["pelvis_list_scale"] = _u(rng, 0.6, 1.6)
        d["pelvis_rotation_scale"] = _u(rng, 0.6, 1.7)
    elif scenario == "run":
        d["run_step_rate_hz"] = _u(rng, 2.4, 3.2)
        d["run_hip_flexion_deg"] = _u(rng, 50.0, 70.0)
        d["run_knee_flexion_deg"] = _u(rng, 90.0, 130.0)
        d["run_bounce_m"] = _u(rng, 0.02, 0.045)
        d["run_hip_adduction_deg"] = _u(rng, 3.0, 7.0)
        d["run_hip_rotation_deg"] = _u(rng, 3.0, 8.0)
        d["run_pelvis_tilt_deg"] = _u(rng, 1.5, 3.0)
        d["run_pelvis_list_deg"] = _u(rng, 2.5, 6.0)
        d["run_pelvis_rotation_deg"] = _u(rng, 3.0, 8.0)
    # ---- camera -----------------------------------------------------------------------------
    W, H = RESOLUTIONS[0] if rng.random() < 0.8 else RESOLUTIONS[1]
    dfov = _u(rng, 55.0, 78.0)                       # diagonal field of view, deg
    fx = 0.5 * np.hypot(W, H) / np.tan(np.radians(dfov) / 2)
    d.update(width_px=W, height_px=H, fx_px=float(fx), fy_px=float(fx * (1 + _u(rng, -0.003, 0.003))),
             cx_px=(W - 1) / 2 + _u(rng, -0.02, 0.02) * W, cy_px=(H - 1) / 2 + _u(rng, -0.02, 0.02) * H)
    d["distortion"] = _distortion(rng, 0.5 * np.hypot(W, H) / fx)
    rec["diagonal_fov_deg"] = dfov
    rec["horizontal_fov_deg"] = float(np.degrees(2 * np.arctan(W / 2 / fx)))
    d["camera_distance_m"] = _u(rng, 1.5, 4.0)
    d["camera_height_m"] = _u(rng, 0.3, 1.2)
    d["camera_yaw_deg"] = _u(rng, -25.0, 25.0)
    aim_h = _u(rng, 0.35, 0.60)
    rec["aim_height_m"] = aim_h
    d["camera_tilt_deg"] = float(-np.degrees(np.arctan2(d["camera_height_m"] - aim_h, d["camera_distance_m"]))
                                 + _u(rng, -2.0, 2.0))
    d["camera_roll_deg"] = _u(rng, -2.0, 2.0)
    codec = rng.choice(["mp4v", "mp4v", "MJPG", "FFV1"])
    d["video_codec"] = str(codec)
    half_width_m = d["camera_distance_m"] * (W / 2) / fx       # half the view at the subject
    if rec.get("overground"):
        # the subject stands in the trailing part of the view and walks across it
        d["camera_look_ahead_m"] = 0.55 * half_width_m
    else:
        d["camera_look_ahead_m"] = _u(rng, -0.15, 0.15)
    rec["view_half_width_m"] = float(half_width_m)
    d["distractor"] = bool(rng.random() < 0.5)
    d["background"] = "textured" if rng.random() < 0.5 else "plain"
    if realism == "lab":
        phi = _u(rng, 0.0, 2 * np.pi)
        mag = _u(rng, 0.5, 2.0)
        d["camera_pose_error_rotvec_deg"] = (mag * np.cos(phi), mag * np.sin(phi), _u(rng, -0.3, 0.3))
        d["camera_range_error_m"] = _u(rng, 0.01, 0.03) * (1.0 if rng.random() < 0.5 else -1.0)
    # ---- markers ----------------------------------------------------------------------------
    d["knee_marker_segment"] = "shank" if rng.random() < 0.5 else "thigh"
    d["marker_offset_hip_m"] = (_u(rng, -0.015, 0.015), _u(rng, -0.015, 0.015), -_u(rng, 0.03, 0.08))
    if d["knee_marker_segment"] == "thigh":          # lateral epicondyle: at or just above the knee
        d["marker_offset_knee_m"] = (_u(rng, 0.0, 0.03), _u(rng, -0.015, 0.015), -_u(rng, 0.03, 0.08))
    else:                                            # fibular head: just below the knee
        d["marker_offset_knee_m"] = (-_u(rng, 0.0, 0.04), _u(rng, -0.01, 0.02), -_u(rng, 0.03, 0.08))
    d["marker_offset_ankle_m"] = (_u(rng, -0.01, 0.01), _u(rng, -0.015, 0.015), -_u(rng, 0.03, 0.06))
    for j in ("hip", "knee", "ankle"):
        d[f"skin_{j}_m"] = getattr(base, f"skin_{j}_m") * _u(rng, 0.5, 2.0)
    # ---- magnetic surroundings --------------------------------------------------------------
    d["mag_disturbance_uT"] = _u(rng, 1.0, 3.0)
    if realism == "lab":
        d["mag_local_uT"] = _u(rng, 15.0, 40.0)
        if rec.get("overground"):
            pos = (_u(rng, 0.8, 2.5), _u(rng, -0.4, 0.4), -0.05)
        else:
            r, a = _u(rng, 0.45, 0.8), _u(rng, 0.0, 2 * np.pi)
            pos = (r * np.cos(a), r * np.sin(a), -0.05)
        d["mag_local_position_m"] = tuple(float(x) for x in pos)
        v = rng.standard_normal(3)
        d["mag_local_direction"] = tuple(float(x) for x in v / np.linalg.norm(v))
    return d, rec


def walking_speed_scale(p: SimParams, speed_m_s: float) -> float:
    """``walk_speed_scale`` that makes the in-place gait's belt speed ``speed_m_s``."""
    model = LegModel("walk", p.replace(walk_speed_scale=1.0, overground_speed_m_s=0.0), {}, np.zeros((3, 3)))
    return float(speed_m_s / model.belt_speed_m_s())


def marker_offsets_nominal(p: SimParams) -> np.ndarray:
    """(3, 3) the written marker offsets (hip, knee, ankle) in their segment frames (left leg mirrored)."""
    offs = np.array([p.marker_offset_hip_m, p.marker_offset_knee_m, p.marker_offset_ankle_m], float)
    if p.side == "left":
        offs[:, 2] *= -1.0
    return offs


def standing_view(scenario: str, p: SimParams) -> dict:
    """How the standing start looks: pixel positions (true and written camera) at t = 0.

    Returns a dict with ``uv_markers_px`` (3, 2) (true camera), ``uv_joints_written_px``
    (3, 2) (the joints through the written pose), ``z_m`` (3,) marker depths, ``target_m``
    (3,) the calibration target (the standing joints' centroid, world) and the written pose.
    """
    model = LegModel(scenario, p, {}, marker_offsets_nominal(p))
    joints, _, _, markers = model.positions(np.zeros(1))[:4]
    q_wc, p_wc = camera_pose(p, model)
    target = joints[0].mean(axis=0)
    q_w, p_w = written_camera_pose(q_wc, p_wc, target, p.camera_pose_error_rotvec_deg, p.camera_range_error_m)
    K = np.array([[p.fx_px, 0, p.cx_px], [0, p.fy_px, p.cy_px], [0, 0, 1.0]])
    cam = Camera(K, p.distortion, q_wc, p_wc, p.width_px, p.height_px)
    cam_w = Camera(K, p.distortion, q_w, p_w, p.width_px, p.height_px)
    uv_m, z_m = cam.project(markers[0])
    uv_j, z_j = cam.project(joints[0])
    return {"uv_markers_px": uv_m, "uv_joints_px": uv_j, "uv_joints_written_px": cam_w.project(joints[0])[0],
            "z_m": np.minimum(z_m, z_j), "target_m": target, "q_world_camera": q_wc, "p_world_camera_m": p_wc,
            "q_world_camera_written": q_w, "p_world_camera_written_m": p_w}


def accept(scenario: str, p: SimParams) -> tuple[bool, dict]:
    """Is the standing start seen as a session checker expects? ``(ok, view)``."""
    v = standing_view(scenario, p)
    uv = np.concatenate([v["uv_markers_px"], v["uv_joints_px"]])
    inside = (np.all(v["z_m"] > 0.5) and np.all(uv[:, 0] >= EDGE_MARGIN_PX) and
              np.all(uv[:, 0] <= p.width_px - 1 - EDGE_MARGIN_PX) and np.all(uv[:, 1] >= EDGE_MARGIN_PX) and
              np.all(uv[:, 1] <= p.height_px - 1 - EDGE_MARGIN_PX))
    gap = np.linalg.norm(v["uv_markers_px"] - v["uv_joints_written_px"], axis=-1)
    v["marker_joint_px"] = gap
    return bool(inside and np.all(gap < MARKER_JOINT_MAX_PX)), v


def draw_scene(scenario: str, realism: str, seed: int, finish) -> tuple[dict, dict]:
    """Draw a wide scene for ``seed``.

    Parameters
    ----------
    scenario, realism : as :func:`~legtrack.simulate.simulate_session`.
    seed : int
    finish : callable
        ``finish(overrides) -> SimParams``: the session's parameters with the drawn fields
        applied (the caller's explicit overrides win over the draw).

    Returns
    -------
    overrides : dict
        SimParams field -> drawn value (walking speed resolved into ``walk_speed_scale`` or
        ``overground_speed_m_s``).
    scene : dict
        The draw's record (JSON-able): the overrides, the derived quantities (fields of
        view, walking speed, camera pose error in deg and m, marker-joint pixel distances)
        and the attempt that was kept.
    """
    base = finish({})
    for attempt in range(MAX_ATTEMPTS):
        rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, SCENE_STREAM, attempt])
        d, rec = _draw(scenario, realism, rng, base)
        if scenario == "walk":
            v = rec["walking_speed_m_s"]
            p_try = finish(d)
            if rec["overground"]:
                d["overground_speed_m_s"] = v          # (an explicit speed wins, in ``finish``)
            elif not rec["overground"]:
                d["walk_speed_scale"] = walking_speed_scale(p_try, v)
        p = finish(d)
        ok, view = accept(scenario, p)
        if ok:
            break
    else:
        raise UsageError(f"no wide scene for seed {seed} passes the standing-view checks in {MAX_ATTEMPTS} draws "
                         "(explicit overrides may exclude every draw)")
    dq = np.asarray(view["q_world_camera_written"]) * np.sign(np.dot(view["q_world_camera_written"],
                                                                      view["q_world_camera"]))
    err_deg = float(np.degrees(2 * np.arccos(np.clip(abs(np.dot(dq, view["q_world_camera"])), -1, 1))))
    scene = {"variety": "wide", "attempt": attempt, **rec,
             "camera_pose_error_deg": err_deg,
             "camera_position_error_m": float(np.linalg.norm(view["p_world_camera_written_m"]
                                                             - view["p_world_camera_m"])),
             "marker_joint_px": [float(x) for x in view["marker_joint_px"]],
             "params": {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}}
    return d, scene
