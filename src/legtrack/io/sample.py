"""A small, valid session folder written from scratch: a right leg standing still.

For tests, examples and the documentation of the format; the realistic simulator is
:mod:`legtrack.simulate`. The subject stands upright facing north (NED world), leg
straight: both segment x axes point up, y north (anterior), z = x cross y west (the
subject's left). At rest each accelerometer reads ``+g`` along its x axis and each
magnetometer reads the earth field in the sensor frame; small white noise is added.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..constants import EARTH_FIELD_NED_UT, GRAVITY_M_S2
from ..rotations import matrix_to_quat
from .model import (CameraConfig, ImuConfig, ImuRecording, MarkerPlacement, MarkersConfig, Reference,
                    ReferenceConfig, SessionConfig, Subject, World)
from .session_io import write_session

#: Segment (= sensor) frame of the standing leg in the world: columns are x (up), y (north), z (west).
R_WORLD_SEGMENT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
#: A camera 2.5 m east of the leg looking west: image x = north, image y = down, optical axis = west.
R_WORLD_CAMERA = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
P_WORLD_HIP_M = np.array([0.0, 0.0, -0.95])


def sample_config(camera: bool = False, reference: str | None = "csv", video_name: str = "video.avi",
                  width_px: int = 64, height_px: int = 48, fps: float = 10.0) -> SessionConfig:
    """The :class:`SessionConfig` of :func:`write_sample_session`."""
    imus = {
        "thigh": ImuConfig("thigh", "imu/thigh.csv", np.array([1.0, 0, 0, 0]), np.array([-0.20, 0.0, 0.06]),
                           acc_range_m_s2=156.9, gyr_range_rad_s=34.9),
        "shank": ImuConfig("shank", "imu/shank.csv", np.array([1.0, 0, 0, 0]), np.array([0.21, 0.0, 0.06])),
    }
    markers = MarkersConfig("green", 0.05, *(MarkerPlacement(s, np.zeros(3)) for s in ("thigh", "thigh", "shank")))
    cam = None
    if camera:
        f = 0.9 * width_px
        cam = CameraConfig(file=video_name, fps=fps, width_px=width_px, height_px=height_px, fx_px=f, fy_px=f,
                           cx_px=(width_px - 1) / 2, cy_px=(height_px - 1) / 2, distortion=np.zeros(5),
                           q_world_camera=matrix_to_quat(R_WORLD_CAMERA), p_world_camera_m=np.array([0.0, 2.5, -0.5]),
                           frames="frames.csv", t0_s=0.0)
    ref = None
    if reference:
        ref = ReferenceConfig(f"reference.{reference}", np.array([1.0, 0, 0, 0]), np.zeros(3))
    return SessionConfig(name="sample-standing", subject=Subject("right", 0.42, 0.43),
                         world=World(GRAVITY_M_S2, EARTH_FIELD_NED_UT.copy()), imus=imus, markers=markers, camera=cam,
                         reference=ref, description="A right leg standing still (legtrack.io.sample)")


def sample_joints_m(cfg: SessionConfig) -> np.ndarray:
    """Hip, knee, ankle of the standing leg in the world frame, ``(3, 3)`` metres."""
    x_up = R_WORLD_SEGMENT[:, 0]
    hip = P_WORLD_HIP_M
    knee = hip - cfg.subject.thigh_length_m * x_up
    ankle = knee - cfg.subject.shank_length_m * x_up
    return np.stack([hip, knee, ankle])


def write_sample_session(root, duration_s: float = 2.0, rate_hz: float = 100.0, camera: bool = False,
                         reference: str | None = "csv", seed: int = 0, n_frames: int | None = None) -> Path:
    """Write a valid standing-still session folder and return its path.

    Parameters
    ----------
    root : path
        Folder to create.
    duration_s, rate_hz : float
        IMU recording length (s) and sample rate (Hz); the reference runs at the same rate.
    camera : bool
        Also write a tiny MJPG ``video.avi`` (64 x 48 px, 10 fps, grey frames) and ``frames.csv``.
    reference : {"csv", "c3d", "trc", None}
        Format of the optical reference, or no reference.
    seed : int
        Seed of the sensor noise.
    n_frames : int, optional
        Number of video frames (default ``duration_s * fps``).
    """
    root = Path(root)
    rng = np.random.default_rng(seed)
    cfg = sample_config(camera=camera, reference=reference)
    n = int(round(duration_s * rate_hz))
    t = np.arange(n) / rate_hz
    R_sw = R_WORLD_SEGMENT.T  # world -> sensor (identity mounting)
    f_world = np.array([0.0, 0.0, -cfg.world.gravity_m_s2])  # specific force at rest: minus gravity (NED z down)
    imu = {}
    for seg in ("thigh", "shank"):
        imu[seg] = ImuRecording(
            t.copy(), 0.005 * rng.normal(size=(n, 3)), R_sw @ f_world + 0.02 * rng.normal(size=(n, 3)),
            R_sw @ cfg.world.magnetic_field_uT + 0.3 * rng.normal(size=(n, 3)))
    ref = None
    if reference:
        pts = np.broadcast_to(sample_joints_m(cfg), (n, 3, 3)) + 2e-4 * rng.normal(size=(n, 3, 3))
        ref = Reference(t.copy(), np.ascontiguousarray(pts))
    frame_times = None
    if camera:
        c = cfg.camera
        nf = int(round(duration_s * c.fps)) if n_frames is None else n_frames
        frame_times = c.t0_s + (np.arange(nf) + 0.5) / c.fps
        write_tiny_video(root / c.file, nf, c.width_px, c.height_px, c.fps)
    write_session(root, cfg, imu, frame_times_s=frame_times, reference=ref)
    return root


def write_tiny_video(path, n_frames: int, width_px: int = 64, height_px: int = 48, fps: float = 10.0) -> None:
    """Write ``n_frames`` grey frames as an MJPG ``.avi`` (what OpenCV can always write)."""
    import cv2
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (width_px, height_px))
    if not w.isOpened():
        raise RuntimeError(f"OpenCV cannot write {path}")
    try:
        for i in range(n_frames):
            img = np.full((height_px, width_px, 3), 60 + (i * 7) % 100, np.uint8)
            w.write(img)
    finally:
        w.release()
