"""The scene variety of simulated sessions: ``fixed`` (one scene) or ``wide`` (a scene drawn per seed).

``draw_scene(scenario, realism, seed, finish, view)`` draws the subject, the motion, the
camera, the markers and the magnetic surroundings of one session from the seed (streams of
its own, ``[seed, SCENE_STREAM, ...]``, so the sensors' random streams are those of the fixed
scene) and returns them as :class:`~legtrack.simulate.SimParams` field values plus a record
of the scene (JSON-able) for ``truth.npz``. Every range and its source is in
``docs/simulator.md`` ("Scene variety").

A scene is kept only if its standing start looks as a session checker expects: every joint
and marker in the image with a margin, and each marker within ``MARKER_JOINT_MAX_PX`` of
where its joint projects through the written camera pose (the spec checker's frame-0 test
allows 8 px). Otherwise the markers, then the camera, are drawn again from the next
sub-stream, so the scene is still a function of the seed.
"""
from __future__ import annotations

import numpy as np

from ..errors import UsageError
from ..rotations import quat_conj, quat_mul
from .leg import LegModel, Mounting
from .params import SimParams

VARIETIES = ("fixed", "wide")
SCENE_STREAM = 0x5CE7E
MAX_ATTEMPTS = 200
MARKER_ATTEMPTS = 20
MARKER_JOINT_MAX_PX = 7.0
RUN_SHANK_MEDIAN_MAX_G = 3.1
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


def _draw_subject(scenario: str, realism: str, rng, base: SimParams) -> tuple[dict, dict]:
    """Subject, motion and magnetic surroundings: ``(SimParams overrides, record)``."""
    d, rec = {}, {}
    d["side"] = "left" if rng.random() < 0.5 else "right"
    d["heading_deg"] = _u(rng, 0.0, 360.0)
    thigh = _u(rng, 0.36, 0.50)
    d["thigh_length_m"] = thigh
    d["shank_length_m"] = float(np.clip(thigh * _u(rng, 0.92, 1.06), 0.34, 0.48))
    d["hip_height_m"] = d["thigh_length_m"] + d["shank_length_m"] + _u(rng, 0.065, 0.085)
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
    d["mag_disturbance_uT"] = _u(rng, 1.0, 3.0)
    if realism == "lab":
        if rec.get("overground"):          # on the walkway, ahead: met on the way
            d["mag_local_uT"] = _u(rng, 15.0, 40.0)
            pos = (_u(rng, 0.8, 2.5), _u(rng, -0.4, 0.4), -0.05)
        else:                              # brought beside the leg for a while, then taken away
            d["mag_local_uT"] = _u(rng, 8.0, 25.0)
            r, a = _u(rng, 0.25, 0.45), _u(rng, 0.0, 2 * np.pi)
            pos = (r * np.cos(a), r * np.sin(a), -0.3)
            t_on = base.static_s + _u(rng, 1.0, 4.0)
            d["mag_local_window_s"] = (t_on, t_on + _u(rng, 3.0, 8.0))
        d["mag_local_position_m"] = tuple(float(x) for x in pos)
        v = rng.standard_normal(3)
        d["mag_local_direction"] = tuple(float(x) for x in v / np.linalg.norm(v))
    for j in ("hip", "knee", "ankle"):
        d[f"skin_{j}_m"] = getattr(base, f"skin_{j}_m") * _u(rng, 0.5, 2.0)
    return d, rec


def _draw_camera(realism: str, rng, overground: bool) -> tuple[dict, dict]:
    """Camera placement, lens, codec, background: ``(SimParams overrides, record)``."""
    d, rec = {}, {}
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
    d["video_codec"] = str(rng.choice(["mp4v", "mp4v", "MJPG", "FFV1"]))
    half_width_m = d["camera_distance_m"] * (W / 2) / fx       # half the view at the subject
    rec["view_half_width_m"] = float(half_width_m)
    # overground: the subject stands in the trailing part of the view and walks across it
    d["camera_look_ahead_m"] = 0.55 * half_width_m if overground else _u(rng, -0.15, 0.15)
    d["distractor"] = bool(rng.random() < 0.5)
    d["background"] = "textured" if rng.random() < 0.5 else "plain"
    if realism == "lab":
        phi = _u(rng, 0.0, 2 * np.pi)
        mag = _u(rng, 0.5, 2.0)
        d["camera_pose_error_rotvec_deg"] = (mag * np.cos(phi), mag * np.sin(phi), _u(rng, -0.3, 0.3))
        d["camera_range_error_m"] = _u(rng, 0.01, 0.03) * (1.0 if rng.random() < 0.5 else -1.0)
    return d, rec


def _draw_markers(rng) -> dict:
    """Marker placement: which segment carries the knee marker, the three offsets."""
    d = {"knee_marker_segment": "shank" if rng.random() < 0.5 else "thigh"}
    # lateral distance from the joint centre 3-8 cm (ankle 3-6), within +-1 cm along the segment
    d["marker_offset_hip_m"] = (_u(rng, -0.01, 0.01), _u(rng, -0.01, 0.01), -_u(rng, 0.03, 0.08))
    d["marker_offset_knee_m"] = (_u(rng, -0.01, 0.01), _u(rng, -0.01, 0.01), -_u(rng, 0.03, 0.08))
    d["marker_offset_ankle_m"] = (_u(rng, -0.01, 0.01), _u(rng, -0.01, 0.01), -_u(rng, 0.03, 0.06))
    return d


def shank_median_g(p: SimParams) -> float:
    """Median |specific force| (g) of the shank sensor (nominal mounting) over two strides at
    full amplitude, for a running or walking scene."""
    lat = 1.0 if p.side == "left" else -1.0
    m = Mounting(np.array([1.0, 0.0, 0.0, 0.0]), np.array([-0.45 * p.shank_length_m, 0.015, 0.05 * lat]),
                 np.zeros(3), np.zeros(3))
    model = LegModel("run", p.replace(stride_time_cv=0.0, stride_amp_cv=0.0), {"shank": m}, np.zeros((3, 3)))
    t = p.static_s + p.ramp_s + np.arange(0.0, 2 * model.period_s, 0.005)
    a = model.sensor_accel(t)["shank"] - np.array([0.0, 0.0, 9.81])
    return float(np.median(np.linalg.norm(a, axis=1)) / 9.81)


def walking_speed_scale(p: SimParams, speed_m_s: float) -> float:
    """``walk_speed_scale`` that makes the in-place gait's belt speed ``speed_m_s``."""
    model = LegModel("walk", p.replace(walk_speed_scale=1.0, overground_speed_m_s=0.0), {}, np.zeros((3, 3)))
    return float(speed_m_s / model.belt_speed_m_s())


def _standing_ok(view: dict, width_px: int, height_px: int) -> tuple[bool, np.ndarray]:
    """Every joint and marker in the image with a margin; markers near their joints' written projections."""
    uv = np.concatenate([view["uv_markers_px"], view["uv_joints_px"]])
    inside = (np.all(view["z_m"] > 0.5) and np.all(uv[:, 0] >= EDGE_MARGIN_PX) and
              np.all(uv[:, 0] <= width_px - 1 - EDGE_MARGIN_PX) and np.all(uv[:, 1] >= EDGE_MARGIN_PX) and
              np.all(uv[:, 1] <= height_px - 1 - EDGE_MARGIN_PX))
    gap = np.linalg.norm(view["uv_markers_px"] - view["uv_joints_written_px"], axis=-1)
    return bool(inside), gap


def draw_scene(scenario: str, realism: str, seed: int, finish, view) -> tuple[dict, dict]:
    """Draw a wide scene for ``seed``.

    The subject and the motion are drawn once; then the camera, and for each camera up to
    ``MARKER_ATTEMPTS`` marker placements, until the standing start passes the checks
    (:func:`_standing_ok`); a camera that shows no placement within the limits is drawn
    again (at most ``MAX_ATTEMPTS`` cameras).

    Parameters
    ----------
    scenario, realism : as :func:`~legtrack.simulate.simulate_session`.
    seed : int
    finish : callable
        ``finish(overrides) -> SimParams``: the session's parameters with the drawn fields
        applied (the caller's explicit overrides win over the draw).
    view : callable
        ``view(params) -> dict`` the standing start as the checker sees it
        (:func:`legtrack.simulate.session.standing_view`).

    Returns
    -------
    overrides : dict
        SimParams field -> drawn value (walking speed resolved into ``walk_speed_scale`` or
        ``overground_speed_m_s``).
    scene : dict
        The draw's record (JSON-able): the overrides, the derived quantities (fields of
        view, walking speed, camera pose error in deg and m, marker-joint pixel distances)
        and the attempts that were needed.
    """
    base = finish({})
    key = int(seed) & 0xFFFFFFFFFFFF
    for subject_attempt in range(MAX_ATTEMPTS):
        d, rec = _draw_subject(scenario, realism, np.random.default_rng([key, SCENE_STREAM, 0, subject_attempt]
                                                                        if subject_attempt else [key, SCENE_STREAM, 0]),
                               base)
        # running: no more vigorous than the fixed run (median shank specific force at full
        # amplitude 3.15 g), so legtrack validate's plausibility bound (a recording's median
        # |acc| <= 2.5 g) holds for the same session lengths (the default 25 s: 2.4-2.5 g)
        if scenario != "run" or shank_median_g(finish(d)) <= RUN_SHANK_MEDIAN_MAX_G:
            break
    rec["subject_attempt"] = subject_attempt
    if scenario == "walk":
        if rec["overground"]:
            d["overground_speed_m_s"] = rec["walking_speed_m_s"]   # (an explicit speed wins, in ``finish``)
        else:
            d["walk_speed_scale"] = walking_speed_scale(finish(d), rec["walking_speed_m_s"])
    for cam_attempt in range(MAX_ATTEMPTS):
        dc, rc = _draw_camera(realism, np.random.default_rng([key, SCENE_STREAM, 1, cam_attempt]),
                              bool(rec.get("overground")))
        for mk_attempt in range(MARKER_ATTEMPTS):
            dm = _draw_markers(np.random.default_rng([key, SCENE_STREAM, 2, cam_attempt, mk_attempt]))
            p = finish({**d, **dc, **dm})
            v = view(p)
            inside, gap = _standing_ok(v, p.width_px, p.height_px)
            if not inside:
                break                       # the camera does not show the standing leg: another camera
            if np.all(gap < MARKER_JOINT_MAX_PX):
                break
        if inside and np.all(gap < MARKER_JOINT_MAX_PX):
            break
    else:
        raise UsageError(f"no wide scene for seed {seed} passes the standing-view checks in {MAX_ATTEMPTS} cameras "
                         "(explicit overrides may exclude every draw)")
    d = {**d, **dc, **dm}
    dq = quat_mul(quat_conj(np.asarray(v["q_world_camera"], float)), np.asarray(v["q_world_camera_written"], float))
    err_deg = float(np.degrees(2.0 * np.arctan2(np.linalg.norm(dq[1:]), abs(dq[0]))))
    scene = {"variety": "wide", "camera_attempt": cam_attempt, "marker_attempt": mk_attempt, **rec, **rc,
             "camera_pose_error_deg": err_deg,
             "camera_position_error_m": float(np.linalg.norm(np.asarray(v["p_world_camera_written_m"])
                                                             - np.asarray(v["p_world_camera_m"]))),
             "marker_joint_px": [float(x) for x in gap],
             "params": {k: (list(x) if isinstance(x, tuple) else x) for k, x in d.items()}}
    return d, scene
