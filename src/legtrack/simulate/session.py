"""``simulate_session``: write a complete, realistic session folder with exact ground truth.

The simulation runs in time chunks (``CHUNK_S``), so memory stays flat in the duration:
the IMU and reference samples (100 Hz) are kept, the truth (1 kHz) is streamed into
``truth.npz`` and the video frames are streamed to the encoder. Every random stream is
derived from the seed with ``numpy.random.SeedSequence.spawn`` (one per component), so
the same seed gives byte-identical CSV files and switching the video off does not change
the IMU data.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from ..constants import EARTH_FIELD_NED_UT, GRAVITY_M_S2
from ..errors import UsageError
from ..io.model import (CameraConfig, ClockConfig, ImuConfig, ImuRecording, MarkerPlacement, MarkersConfig, Reference,
                        ReferenceConfig, SessionConfig, Subject, World)
from ..io.session_io import write_session
from ..rotations import matrix_to_quat, quat_conj, quat_from_rotvec, quat_positive, quat_rotate, quat_to_matrix
from .camera_pose import camera_pose, written_camera_pose
from .contact import true_gait_events
from .leg import LegModel, Mounting
from .motion import smoothstep
from .params import REALISMS, SCENARIOS, SimParams, preset
from .render import Camera
from .truth import TruthWriter
from .variety import CODECS, VARIETIES, draw_scene
from .video import _burst_mask, render_frames

CHUNK_S = 10.0
MOUNTINGS = ("nominal", "random")
DEFAULT_DURATION_S = {"walk": 20.0, "run": 25.0, "static": 10.0}
SEGMENTS = ("thigh", "shank")
KNEE_MARKER_SEGMENTS = ("thigh", "shank")


# ------------------------------------------------------------------------------------------
# Magnetic field: earth field + steel-floor disturbance (induced dipoles below the floor)
# ------------------------------------------------------------------------------------------

class MagneticField:
    """``B(p) = B_earth + sum_i dipole_i(p)``; the dipoles lie 0.2-0.5 m below the floor.

    A model of a reinforced-concrete / steel floor: 16 dipoles within 1.5 m of the subject,
    their moments induced by the earth field (parallel to it, random strength and sign).
    The sum is scaled so that the disturbance magnitude at ``probe_m`` (the standing shank
    sensor) is ``disturbance_uT``; if that tilts the field there by more than
    ``MAX_STANDING_DIP_CHANGE_DEG``, it is scaled down to that (the standing start must pass
    the spec's static magnetometer/accelerometer consistency check). Positions in world
    NED metres, the floor at z = 0.
    """

    MAX_STANDING_DIP_CHANGE_DEG = 2.0
    MAX_LOCAL_STANDING_TILT_DEG = 1.0

    def __init__(self, disturbance_uT: float, rng: np.random.Generator, centre_xy, probe_m=None,
                 local_uT: float = 0.0, local_position_m=None, local_direction=None, local_window_s=None):
        self.B0 = EARTH_FIELD_NED_UT.copy()
        n = 16
        xy = np.asarray(centre_xy, float) + rng.uniform(-1.5, 1.5, (n, 2))
        z = rng.uniform(0.2, 0.5, n)
        self.pos = np.column_stack([xy, z])
        strength = rng.uniform(0.3, 1.0, n) * rng.choice([-1.0, 1.0], n, p=[0.3, 0.7])
        self.m = strength[:, None] * (self.B0 / np.linalg.norm(self.B0))[None, :]
        self.scale = 0.0
        if disturbance_uT > 0:
            probe = np.array([centre_xy[0], centre_xy[1], -0.3]) if probe_m is None else np.asarray(probe_m, float)
            d = self._raw(probe[None])[0]
            self.scale = disturbance_uT / np.linalg.norm(d)
            b = self.B0 + self.scale * d
            tilt = np.degrees(np.arccos(np.clip(b @ self.B0 / np.linalg.norm(b) / np.linalg.norm(self.B0), -1, 1)))
            if tilt > self.MAX_STANDING_DIP_CHANGE_DEG:
                self.scale *= self.MAX_STANDING_DIP_CHANGE_DEG / tilt
        # A strong local source (a steel object, a force plate): one permanent dipole, present
        # over local_window_s (brought in and taken away, 1 s smooth ramps). local_uT is its
        # field at the standing probe if it arrives after t = 0; if it is there from the start,
        # its field 0.25 m above it, capped so that the standing start's dip moves <= 1 deg.
        self.local_pos, self.local_m, self.local_window_s, self.local_uT = None, None, None, 0.0
        if local_uT > 0:
            probe = np.array([centre_xy[0], centre_xy[1], -0.3]) if probe_m is None else np.asarray(probe_m, float)
            self.local_pos = np.asarray(local_position_m, float)
            self.local_window_s = (-np.inf, np.inf) if local_window_s is None else tuple(map(float, local_window_s))
            m = np.asarray(local_direction, float)
            m = m / np.linalg.norm(m)
            present_at_start = self.local_window_s[0] <= 0.0
            ref = self.local_pos + np.array([0.0, 0.0, -0.25]) if present_at_start else probe
            self.local_m = m * local_uT / np.linalg.norm(self._dipole(ref, self.local_pos, m))
            if present_at_start:
                b0 = self(probe[None])[0]
                b = b0 + self._dipole(probe, self.local_pos, self.local_m)
                tilt = np.degrees(np.arccos(np.clip(b @ b0 / np.linalg.norm(b) / np.linalg.norm(b0), -1, 1)))
                if tilt > self.MAX_LOCAL_STANDING_TILT_DEG:    # the standing start still passes the dip test
                    self.local_m = self.local_m * self.MAX_LOCAL_STANDING_TILT_DEG / tilt
            self.local_uT = float(np.linalg.norm(self._dipole(ref, self.local_pos, self.local_m)))   # after the cap

    def local_presence(self, t) -> np.ndarray:
        """0..1: how much of the local source is there at times ``t`` (s), smooth 1 s ramps."""
        t = np.asarray(t, float)
        a, b = self.local_window_s
        up = smoothstep(t, a, 1.0)[0] if np.isfinite(a) else np.ones(t.shape)
        down = smoothstep(t, b, 1.0)[0] if np.isfinite(b) else np.zeros(t.shape)
        return up - down

    @staticmethod
    def _dipole(p, pos, m):
        """Field (..., 3) at ``p`` of a dipole of moment ``m`` (field units x m^3) at ``pos``."""
        r = np.asarray(p, float) - pos
        d = np.linalg.norm(r, axis=-1, keepdims=True)
        rh = r / d
        return (3 * np.sum(m * rh, -1, keepdims=True) * rh - m) / d ** 3

    def _raw(self, p):
        p = np.asarray(p, float)
        out = np.zeros(p.shape)
        for pos, m in zip(self.pos, self.m):
            out += self._dipole(p, pos, m)
        return out

    def __call__(self, p, t=None) -> np.ndarray:
        """Field (N, 3) uT at world points ``p`` (N, 3) at session times ``t`` (N,) (the local
        source's presence; ``t`` None: as if it were there)."""
        p = np.asarray(p, float)
        if self.scale == 0.0:
            out = np.broadcast_to(self.B0, p.shape).copy()
        else:
            out = self.B0 + self.scale * self._raw(p)
        if self.local_m is not None:
            w = 1.0 if t is None else self.local_presence(t)[..., None]
            out = out + w * self._dipole(p, self.local_pos, self.local_m)
        return out


# ------------------------------------------------------------------------------------------
# Helpers
# ------------------------------------------------------------------------------------------

def _random_rotation_deg(rng, sigma_deg: float) -> np.ndarray:
    return quat_from_rotvec(np.radians(sigma_deg) * rng.standard_normal(3))


def _clock_config(offset_s: float, drift_ppm: float, declared: bool) -> ClockConfig:
    """``clock = "session"`` when the device clock is the session clock, else ``"unknown"``
    (or ``"own"`` with the true values when they are declared)."""
    if declared:
        return ClockConfig("own", float(offset_s), float(drift_ppm))
    return ClockConfig("session" if offset_s == 0.0 and drift_ppm == 0.0 else "unknown")


def _streams(seed: int) -> list:
    """The simulator's random streams, one per component (the ninth is newer: the first
    eight are the same as before it existed)."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(9)]


def _constants(p: SimParams, rng_const, rng_mount) -> dict:
    """Per-seed constants: true IMU mountings, marker offsets, written lengths, biases, phases."""
    Lt, Ls = p.thigh_length_m, p.shank_length_m
    lat = 1.0 if p.side == "left" else -1.0       # segment z of the lateral skin
    # lateral skin, mid-thigh and upper-middle shank, slightly anterior (all 3 lever-arm components count)
    mount_nominal = {"thigh": np.array([-0.5 * Lt, 0.01, 0.07 * lat]),
                     "shank": np.array([-0.45 * Ls, 0.015, 0.05 * lat])}
    mountings, q_nominal = {}, {}
    for seg in SEGMENTS:
        q_mis = _random_rotation_deg(rng_const, p.misalignment_deg)
        if p.mounting == "random":      # uniform over SO(3): a normalised 4-D Gaussian
            q_mis = quat_positive(rng_mount.standard_normal(4))
            q_mis = q_mis / np.linalg.norm(q_mis)
        pos = mount_nominal[seg] + p.mount_position_error_m * rng_const.standard_normal(3)
        sta_deg = p.sta_thigh_deg if seg == "thigh" else p.sta_shank_deg
        gain = np.radians(sta_deg) * np.array([1.0, 0.45, 0.6]) * rng_const.choice([-1.0, 1.0], 3)
        pos_gain = p.sta_position_m * np.array([0.4, 1.0, 0.3]) * rng_const.choice([-1.0, 1.0], 3)
        mountings[seg] = Mounting(q_mis, pos, gain, pos_gain)
        q_nominal[seg] = np.array([1.0, 0.0, 0.0, 0.0])
    offs_nominal = np.array([p.marker_offset_hip_m, p.marker_offset_knee_m, p.marker_offset_ankle_m], float)
    if p.side == "left":
        offs_nominal[:, 2] *= -1.0
    c = {"mountings": mountings, "q_nominal": q_nominal, "offs_nominal": offs_nominal,
         "joint_segment": ("thigh", p.knee_marker_segment, "shank")}      # segment each marker rides on
    c["offs_true"] = offs_nominal + p.marker_placement_error_m * rng_const.standard_normal((3, 3))
    c["L_written"] = (Lt + rng_const.uniform(-p.length_error_m, p.length_error_m),
                      Ls + rng_const.uniform(-p.length_error_m, p.length_error_m))
    c["sway_phase"] = rng_const.uniform(0, 2 * np.pi, 2)
    c["gyr_bias0"] = {s: p.gyr_bias_rad_s * rng_const.standard_normal(3) for s in SEGMENTS}
    c["acc_bias"] = {s: p.acc_bias_m_s2 * rng_const.standard_normal(3) for s in SEGMENTS}
    # drawn after the older constants, so adding them changed none of those
    c["gyr_scale"] = {s: 1.0 + p.gyr_scale_error * rng_const.standard_normal(3) for s in SEGMENTS}
    c["acc_scale"] = {s: 1.0 + p.acc_scale_error * rng_const.standard_normal(3) for s in SEGMENTS}
    c["var_phase"] = rng_const.uniform(0, 2 * np.pi, 6)
    return c


def _camera_poses(p: SimParams, model: LegModel):
    """``(q_world_camera, p_world_camera_m)`` true, then as written (with the calibration error)."""
    q_wc, p_wc = camera_pose(p, model)
    q_w, p_w = q_wc, p_wc
    if np.any(np.asarray(p.camera_pose_error_rotvec_deg, float) != 0) or p.camera_range_error_m != 0:
        target = model.positions(np.zeros(1))[0][0].mean(axis=0)      # the standing leg's centre
        q_w, p_w = written_camera_pose(q_wc, p_wc, target, p.camera_pose_error_rotvec_deg, p.camera_range_error_m)
    return q_wc, p_wc, q_w, p_w


def standing_view(scenario: str, p: SimParams, seed: int) -> dict:
    """How the session's first instant looks: marker centres through the true camera and
    joint centres through the written pose, pixels (3, 2) each, and their depths (3,).

    The session checker's frame-0 test compares exactly these (the blobs of the first
    frame against the reference joints projected with ``session.toml``'s camera).
    """
    rng = _streams(seed)
    c = _constants(p, rng[0], rng[8])
    model = LegModel(scenario, p, c["mountings"], c["offs_true"], c["sway_phase"], c["var_phase"])
    joints, _, _, markers = model.positions(np.zeros(1))[:4]
    q_wc, p_wc, q_w, p_w = _camera_poses(p, model)
    K = np.array([[p.fx_px, 0.0, p.cx_px], [0.0, p.fy_px, p.cy_px], [0.0, 0.0, 1.0]])
    cam = Camera(K, p.distortion, q_wc, p_wc, p.width_px, p.height_px)
    uv_m, z_m = cam.project(markers[0])
    uv_j, z_j = cam.project(joints[0])
    return {"uv_markers_px": uv_m, "uv_joints_px": uv_j, "z_m": np.minimum(z_m, z_j),
            "uv_joints_written_px": Camera(K, p.distortion, q_w, p_w, p.width_px, p.height_px).project(joints[0])[0],
            "q_world_camera": q_wc, "p_world_camera_m": p_wc, "q_world_camera_written": q_w,
            "p_world_camera_written_m": p_w}


def _reference_pose(p: SimParams, rng):
    """Optical lab frame: z up, x horizontal at ``reference_heading_deg`` from north."""
    a = np.radians(p.reference_heading_deg)
    x = np.array([np.cos(a), np.sin(a), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])   # R_world_reference
    pos = np.array([1.3, -0.8, 0.0]) + rng.uniform(-0.2, 0.2, 3) * [1, 1, 0]
    return quat_positive(matrix_to_quat(R)), pos


def _adc(x, full_scale: float, bits: int) -> np.ndarray:
    """Saturate at +-full_scale, then quantise to 2 * full_scale / 2**bits (bits 0: no quantisation)."""
    x = np.clip(x, -full_scale, full_scale)
    if bits > 0:
        lsb = 2.0 * full_scale / 2.0 ** bits
        x = np.round(x / lsb) * lsb
    return x


def _nonneg(name, v):
    if v < 0:
        raise UsageError(f"simulator parameter {name} must be >= 0, got {v}")


# ------------------------------------------------------------------------------------------
# The simulator
# ------------------------------------------------------------------------------------------

def simulate_session(out_dir, scenario: str = "walk", seed: int = 0, duration_s: float | None = None,
                     realism: str = "clean", render_video: bool = True, reference_format: str = "csv",
                     params: SimParams | None = None, progress: bool = False, frame_callback=None,
                     variety: str = "wide", **overrides) -> Path:
    """Simulate a session folder (``legtrack-session/1``) with its ground truth.

    Parameters
    ----------
    out_dir : path
        Folder to write (created; existing session files are overwritten).
    scenario : ``"walk"`` (stand ``static_s``, then walk in place, real gait data),
        ``"run"`` (stand, then run in place) or ``"static"`` (stand).
    seed : int
        Same seed and arguments -> byte-identical CSV files.
    duration_s : float, optional
        Session length (s); default 20 (walk), 25 (run), 10 (static); a ``wide`` overground
        walk ends (by default) as the subject's hip nears the far edge of the camera's view.
    realism : ``"clean"`` or ``"lab"``: the :class:`SimParams` preset.
    render_video : bool
        Render ``video.mp4`` (and write ``[camera]`` + ``frames.csv``). Without video the
        session is IMU-only on disk; the camera model and per-frame truth stay in
        ``truth.npz`` (use :func:`synthesize_camera_joints`).
    reference_format : ``"csv"`` or ``"c3d"``.
    params : SimParams, optional
        Replaces the preset.
    progress : bool
        Show a tqdm progress bar while rendering.
    frame_callback : callable, optional
        ``frame_callback(index, image)`` with every rendered BGR uint8 frame before it is
        encoded (tests, previews; the codec adds ~0.2 px of centroid noise).
    variety : ``"wide"`` (default) or ``"fixed"``
        ``wide`` draws the scene from the seed (subject, 3-D motion, speed or cadence,
        camera placement and lens, codec, markers, magnetic surroundings and, in ``lab``,
        the camera pose's calibration error; :func:`legtrack.simulate.variety.draw_scene`),
        over the preset (or ``params``); ``overrides`` win over the draw. ``fixed`` is the
        one scene of the preset: same seed -> the same files as always.
    **overrides
        :class:`SimParams` fields replaced by name (e.g. ``distractor=True``).

    Returns
    -------
    Path
        ``out_dir``; the truth is ``out_dir / "truth.npz"`` (:func:`read_truth`).
    """
    if scenario not in SCENARIOS:
        raise UsageError(f"unknown scenario {scenario!r}: expected one of {', '.join(SCENARIOS)}")
    if realism not in REALISMS:
        raise UsageError(f"unknown realism {realism!r}: expected one of {', '.join(REALISMS)}")
    if reference_format not in ("csv", "c3d"):
        raise UsageError(f"unknown reference format {reference_format!r}: expected csv or c3d")
    if variety not in VARIETIES:
        raise UsageError(f"unknown variety {variety!r}: expected one of {', '.join(VARIETIES)}")
    base = (params if params is not None else preset(realism)).replace(**overrides)
    scene = {"variety": "fixed"}
    if variety == "wide":
        def finish(drawn):
            return base.replace(**{k: v for k, v in drawn.items() if k not in overrides})
        drawn, scene = draw_scene(scenario, realism, seed, finish, lambda q: standing_view(scenario, q, seed))
        p = finish(drawn)
    else:
        p = base
    if p.video_codec not in CODECS:
        raise UsageError(f"unknown video_codec {p.video_codec!r}: expected one of {', '.join(CODECS)}")
    if p.knee_marker_segment not in KNEE_MARKER_SEGMENTS:
        raise UsageError(f"knee_marker_segment must be 'thigh' or 'shank', got {p.knee_marker_segment!r}")
    if p.side not in ("right", "left"):
        raise UsageError(f"side must be 'right' or 'left', got {p.side!r}")
    if duration_s is None and variety == "wide" and p.overground_speed_m_s > 0:
        # the walk across the view: from the trailing part of the view until the hip is 0.85 of
        # the way from the view's centre to its far edge (half the ramp is spent getting up to speed)
        cross_m = 0.85 * scene.get("view_half_width_m", 1.0) + p.camera_look_ahead_m
        duration_s = round(p.static_s + 0.5 * p.ramp_s + cross_m / p.overground_speed_m_s, 2)
    duration = float(DEFAULT_DURATION_S[scenario] if duration_s is None else duration_s)
    if not duration > 0:
        raise UsageError(f"duration must be positive, got {duration}")
    loss = np.asarray(p.marker_loss_s, float).reshape(-1, 2) if len(p.marker_loss_s) else np.zeros((0, 2))
    if np.any(loss[:, 1] <= loss[:, 0]):
        raise UsageError(f"marker_loss_s: every interval needs start < end (s), got {loss.tolist()}")
    p = p.replace(marker_loss_s=tuple(map(tuple, loss.tolist())))
    if p.overground_speed_m_s > 0 and scenario != "walk":
        raise UsageError(f"overground_speed_m_s applies to walking, not to scenario {scenario!r}")
    for name in ("overground_speed_m_s", "static_s", "ramp_s", "gyr_noise_rad_s_sqrt_hz", "gyr_bias_rad_s", "acc_noise_m_s2_sqrt_hz",
                 "mag_noise_uT", "pixel_noise_dn", "exposure_s", "reference_noise_m"):
        _nonneg(name, getattr(p, name))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)

    if p.mounting not in MOUNTINGS:
        raise UsageError(f"unknown mounting {p.mounting!r}: expected one of {', '.join(MOUNTINGS)}")
    streams = _streams(seed)
    rng_const, rng_imu_t, rng_imu_s, rng_ref, rng_drop, rng_render, rng_mag, rng_misc, rng_mount = streams

    # ---- per-seed constants ----------------------------------------------------------------
    Lt, Ls = p.thigh_length_m, p.shank_length_m
    c = _constants(p, rng_const, rng_mount)
    mountings, q_nominal, offs_nominal, offs_true = c["mountings"], c["q_nominal"], c["offs_nominal"], c["offs_true"]
    joint_segment, L_written, gyr_bias0, acc_bias = c["joint_segment"], c["L_written"], c["gyr_bias0"], c["acc_bias"]
    gyr_scale, acc_scale = c["gyr_scale"], c["acc_scale"]
    model = LegModel(scenario, p, mountings, offs_true, c["sway_phase"], c["var_phase"])
    probe = model.positions(np.zeros(1))[2]["shank"][0]     # the standing shank sensor
    local = {}
    if p.mag_local_uT > 0:       # placed relative to the standing shank sensor's floor point, heading frame
        foot = np.array([probe[0], probe[1], 0.0])
        local = {"local_uT": p.mag_local_uT, "local_direction": p.mag_local_direction,
                 "local_window_s": p.mag_local_window_s,
                 "local_position_m": foot + quat_rotate(model.q_world_body, np.asarray(p.mag_local_position_m, float))}
    field = MagneticField(p.mag_disturbance_uT, rng_mag, model.p_hip0_world[:2], probe, **local)
    q_wc, p_wc, q_wc_written, p_wc_written = _camera_poses(p, model)
    q_wr, p_wr = _reference_pose(p, rng_misc)

    # Written lever arms: the knee in the (true) sensor frame + a tape-measurement error.
    p_sensor_knee = {}
    for seg in SEGMENTS:
        knee_in_seg = np.array([-Lt, 0.0, 0.0]) if seg == "thigh" else np.zeros(3)
        true = quat_rotate(quat_conj(mountings[seg].q_segment_sensor), knee_in_seg - mountings[seg].p_segment_sensor_m)
        p_sensor_knee[seg] = true + p.mount_position_error_m * rng_const.standard_normal(3)

    # ---- sample times --------------------------------------------------------------------
    imu_t = {}
    for seg in SEGMENTS:
        off = rng_imu_t.uniform(0.0, p.imu_offset_max_s)
        n = int(np.floor((duration - off) * p.imu_rate_hz)) + 1
        t = off + np.arange(n) / p.imu_rate_hz + rng_imu_t.uniform(-p.imu_jitter_s, p.imu_jitter_s, n)
        imu_t[seg] = t[(t >= 0) & (t <= duration)]
    n_truth = int(np.floor(duration * p.truth_rate_hz)) + 1
    truth_t = np.arange(n_truth) / p.truth_rate_hz
    # frame times on the camera's own clock (the identity unless camera_clock_* are set)
    k0 = int(np.ceil(p.camera_clock_offset_s * p.fps - 0.5)) - 1
    n_frames = int(np.floor((duration - 0.5 / p.fps) * p.fps)) + 3
    frame_t = 0.5 / p.fps + (k0 + np.arange(max(n_frames, 0))) / p.fps       # middle of exposure, camera clock
    frame_s = p.camera_session_time_s(frame_t)                                # ... on the session clock
    seen = p.camera_true_time_s(frame_t)                                      # true exposure times within the truth
    frame_t = frame_t[(frame_s >= 0.0) & (frame_s <= duration) & (seen >= 0.0) & (seen <= duration)]
    if p.frame_drop_rate > 0:       # frames the camera never delivered (not in the video nor frames.csv)
        keep = rng_misc.random(len(frame_t)) >= p.frame_drop_rate
        keep[p.camera_session_time_s(frame_t) < p.static_s] = True
        frame_t = frame_t[keep]
    # reference samples: whole periods of its own clock (C3D), kept where they fall in the session
    r0 = int(np.floor(p.reference_clock_offset_s * p.reference_rate_hz)) - 1
    ref_dev = (r0 + np.arange(int(np.floor(duration * p.reference_rate_hz)) + 4)) / p.reference_rate_hz
    ref_t = p.reference_session_time_s(ref_dev)
    inside = (ref_t >= 0.0) & (ref_t <= duration)
    ref_dev, ref_t = ref_dev[inside], ref_t[inside]

    # Gyro bias random walk: knots at 10 Hz over the whole session (small), linear between.
    knot_dt = 0.1
    knots = np.arange(int(np.ceil(duration / knot_dt)) + 2) * knot_dt
    bias_knots = {}
    for seg in SEGMENTS:
        steps = p.gyr_bias_rw_rad_s_sqrt_s * np.sqrt(knot_dt) * rng_imu_s.standard_normal((len(knots), 3))
        steps[0] = 0.0
        bias_knots[seg] = gyr_bias0[seg] + np.cumsum(steps, axis=0)

    def gyr_bias(seg, t):
        return np.stack([np.interp(t, knots, bias_knots[seg][:, k]) for k in range(3)], -1)

    # ---- truth writer ---------------------------------------------------------------------
    tw = TruthWriter(out / ".truth_scratch")
    shapes = {"time_s": (n_truth,), "p_world_joints_m": (n_truth, 3, 3), "q_world_thigh": (n_truth, 4),
              "q_world_shank": (n_truth, 4), "q_world_sensor_thigh": (n_truth, 4),
              "q_world_sensor_shank": (n_truth, 4), "p_world_sensor_thigh_m": (n_truth, 3),
              "p_world_sensor_shank_m": (n_truth, 3), "gyr_bias_thigh_rad_s": (n_truth, 3),
              "gyr_bias_shank_rad_s": (n_truth, 3), "p_world_markers_m": (n_truth, 3, 3),
              "mag_world_thigh_uT": (n_truth, 3), "mag_world_shank_uT": (n_truth, 3)}
    for k, s in shapes.items():
        tw.open(k, s)

    g_world = np.array([0.0, 0.0, GRAVITY_M_S2])
    sigma_gyr = p.gyr_noise_rad_s_sqrt_hz * np.sqrt(p.imu_rate_hz / 2.0)
    sigma_acc = p.acc_noise_m_s2_sqrt_hz * np.sqrt(p.imu_rate_hz / 2.0)
    imu_parts = {s: [] for s in SEGMENTS}
    ref_parts = []
    n_chunks = int(np.ceil(duration / CHUNK_S)) or 1
    for c in range(n_chunks):
        a, b = c * CHUNK_S, (c + 1) * CHUNK_S
        last = c == n_chunks - 1
        sel = (truth_t >= a) & ((truth_t < b) | last)
        idx = np.flatnonzero(sel)
        if idx.size:
            t = truth_t[idx]
            st = model.state(t)
            i0 = int(idx[0])
            tw.write("time_s", i0, t)
            tw.write("p_world_joints_m", i0, st.p_joints)
            tw.write("p_world_markers_m", i0, st.p_markers)
            for seg in SEGMENTS:
                tw.write(f"q_world_{seg}", i0, quat_positive(st.q_world_seg[seg]))
                tw.write(f"q_world_sensor_{seg}", i0, quat_positive(st.q_world_sensor[seg]))
                tw.write(f"p_world_sensor_{seg}_m", i0, st.p_sensor[seg])
                tw.write(f"gyr_bias_{seg}_rad_s", i0, gyr_bias(seg, t))
                tw.write(f"mag_world_{seg}_uT", i0, field(st.p_sensor[seg], t))
        for seg in SEGMENTS:
            ts = imu_t[seg]
            t = ts[(ts >= a) & ((ts < b) | last)]
            if t.size == 0:
                continue
            st = model.state(t)
            acc_w = model.sensor_accel(t)[seg]
            qc = quat_conj(st.q_world_sensor[seg])
            gyr = gyr_scale[seg] * st.omega_sensor[seg] + gyr_bias(seg, t) + \
                sigma_gyr * rng_imu_s.standard_normal((len(t), 3))
            acc = acc_scale[seg] * quat_rotate(qc, acc_w - g_world) + acc_bias[seg] + \
                sigma_acc * rng_imu_s.standard_normal((len(t), 3))
            mag = quat_rotate(qc, field(st.p_sensor[seg], t)) + p.mag_noise_uT * rng_imu_s.standard_normal((len(t), 3))
            gyr = _adc(gyr, p.gyr_range_rad_s, p.adc_bits)
            acc = _adc(acc, p.acc_range_m_s2, p.adc_bits)
            mag = _adc(mag, p.mag_range_uT, p.adc_bits)
            imu_parts[seg].append(np.column_stack([t, gyr, acc, mag]))
        sel_r = (ref_t >= a) & ((ref_t < b) | last)
        t = ref_t[sel_r]
        if t.size:
            joints = model.positions(t)[0]
            ref_parts.append((ref_dev[sel_r], joints, t))

    imu = {}
    for seg in SEGMENTS:
        d = np.concatenate(imu_parts[seg])
        imu[seg] = ImuRecording(d[:, 0], d[:, 1:4], d[:, 4:7], d[:, 7:10])

    # ---- reference ------------------------------------------------------------------------
    rt = np.concatenate([x[0] for x in ref_parts])
    rj = np.concatenate([x[1] for x in ref_parts])
    rt_session = np.concatenate([x[2] for x in ref_parts])
    R_wr = quat_to_matrix(q_wr)
    pts = (rj - p_wr) @ R_wr + p.reference_noise_m * rng_ref.standard_normal(rj.shape)
    for j in range(3):
        gap = _burst_mask(rng_ref, len(rt), p.reference_gap_rate_hz / p.reference_rate_hz,
                          p.reference_gap_mean_s * p.reference_rate_hz)
        gap[rt_session < p.static_s] = False   # the static start stays complete (calibration needs it)
        pts[gap, j] = np.nan
    reference = Reference(rt, pts)

    # ---- camera model and per-frame truth ----------------------------------------------------
    cam_cfg = CameraConfig(file=CODECS[p.video_codec], fps=p.fps, width_px=p.width_px, height_px=p.height_px,
                           fx_px=p.fx_px, fy_px=p.fy_px, cx_px=p.cx_px, cy_px=p.cy_px,
                           distortion=np.array(p.distortion, float), q_world_camera=q_wc, p_world_camera_m=p_wc,
                           frames="frames.csv", t0_s=float(frame_t[0]) if len(frame_t) else 0.0,
                           clock=_clock_config(p.camera_clock_offset_s, p.camera_clock_drift_ppm, p.clock_declared))
    frame_truth = render_frames(out / cam_cfg.file if render_video else None, model, p, cam_cfg, frame_t,
                                rng_render, rng_drop, progress=progress,
                                frame_callback=frame_callback)

    # the camera as written (a calibration's pose; the true one above rendered the video)
    cam_written = dataclasses.replace(cam_cfg, q_world_camera=q_wc_written, p_world_camera_m=p_wc_written)

    # ---- session.toml + files ------------------------------------------------------------------
    markers = MarkersConfig("green", p.marker_side_m,
                            *[MarkerPlacement(joint_segment[j], offs_nominal[j]) for j in range(3)])
    imus = {seg: ImuConfig(seg, f"imu/{seg}.csv", q_nominal[seg], p_sensor_knee[seg], p.acc_range_m_s2,
                           p.gyr_range_rad_s) for seg in SEGMENTS}
    ref_file = "reference.csv" if reference_format == "csv" else "reference.c3d"
    cfg = SessionConfig(
        name=f"sim-{scenario}-{realism}-{seed}", subject=Subject(p.side, float(L_written[0]), float(L_written[1])),
        world=World(GRAVITY_M_S2, EARTH_FIELD_NED_UT.copy()), imus=imus, markers=markers,
        camera=cam_written if render_video else None,
        reference=ReferenceConfig(ref_file, q_wr, p_wr, clock=_clock_config(
            p.reference_clock_offset_s, p.reference_clock_drift_ppm, p.clock_declared)),
        description=(f"legtrack simulator: scenario {scenario}, realism {realism}, seed {seed}, "
                     f"{duration:g} s, standing for the first {p.static_s:g} s. Ground truth in truth.npz."))
    write_session(out, cfg, imu, frame_t if render_video else None, reference)

    # ---- truth constants -----------------------------------------------------------------
    for k, v in frame_truth.items():
        tw.add(k, v)
    cam_json = {f.name: getattr(cam_written, f.name) for f in dataclasses.fields(cam_written)}
    cam_json = {k: (v.tolist() if isinstance(v, np.ndarray) else dataclasses.asdict(v)
                    if dataclasses.is_dataclass(v) else v) for k, v in cam_json.items()}
    params_json = {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(p).items()}
    consts = {"static_s": p.static_s if scenario != "static" else duration, "thigh_length_m": Lt,
              "shank_length_m": Ls, "marker_offsets_m": offs_true, "scenario": scenario, "realism": realism,
              "seed": int(seed), "params_json": json.dumps(params_json, sort_keys=True),
              "camera_json": json.dumps(cam_json, sort_keys=True),
              "camera_clock_offset_s": p.camera_clock_offset_s, "camera_clock_drift_ppm": p.camera_clock_drift_ppm,
              "reference_clock_offset_s": p.reference_clock_offset_s,
              "reference_clock_drift_ppm": p.reference_clock_drift_ppm}
    consts["marker_loss_s"] = loss
    consts["variety"] = variety
    consts["scene_json"] = json.dumps(scene, sort_keys=True)
    consts["q_world_camera_true"], consts["p_world_camera_true_m"] = q_wc, p_wc
    consts["mag_local_uT"] = float(getattr(field, "local_uT", 0.0))
    consts["overground_speed_m_s"] = model.overground_m_s
    consts["initial_contact_s"], consts["toe_off_s"] = true_gait_events(model, duration)
    for seg in SEGMENTS:
        consts[f"q_segment_sensor_{seg}"] = mountings[seg].q_segment_sensor
        consts[f"p_segment_sensor_{seg}_m"] = mountings[seg].p_segment_sensor_m
        consts[f"acc_bias_{seg}_m_s2"] = acc_bias[seg]
        consts[f"gyr_scale_{seg}"] = gyr_scale[seg]
        consts[f"acc_scale_{seg}"] = acc_scale[seg]
    for k, v in consts.items():
        tw.add(k, v)
    tw.close(out / "truth.npz")
    return out
