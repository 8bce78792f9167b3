"""Typed, frozen data model of a session folder (``legtrack-session/1``).

These classes mirror ``shared/spec/session-format.md`` one to one; see
``docs/session-format.md``. Arrays are float64, time first. Quaternions are
``[w, x, y, z]``, ``q_a_b`` maps frame ``b`` to frame ``a``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..constants import EARTH_FIELD_NED_UT, GRAVITY_M_S2
from ..rotations import quat_to_matrix

FORMAT = "legtrack-session/1"
SEGMENTS = ("thigh", "shank")
JOINTS = ("hip", "knee", "ankle")
IMU_COLUMNS = ("time_s", "gyr_x_rad_s", "gyr_y_rad_s", "gyr_z_rad_s",
               "acc_x_m_s2", "acc_y_m_s2", "acc_z_m_s2", "mag_x_uT", "mag_y_uT", "mag_z_uT")
JOINT_COLUMNS = ("time_s",) + tuple(f"{j}_{a}_m" for j in JOINTS for a in "xyz")
FRAMES_COLUMNS = ("frame", "time_s")
#: ``orientations_<mode>.csv``: ``q_world_thigh`` then ``q_world_shank``, ``[w, x, y, z]``.
ORIENTATION_COLUMNS = ("time_s",) + tuple(f"{s}_q{c}" for s in SEGMENTS for c in "wxyz")
MARKER_COLORS = ("green", "red", "blue")
#: ``clock`` of ``[camera]`` and ``[reference]`` (spec, section Clocks).
CLOCKS = ("session", "own", "unknown")


@dataclass(frozen=True)
class ClockConfig:
    """How a device's times relate to the session (IMU) clock (spec, section Clocks).

    Attributes
    ----------
    clock : str or None
        ``"session"`` (already on the session clock), ``"own"`` (the device's own clock) or
        ``"unknown"``; ``None`` when the key is absent (treated as ``"unknown"``).
    time_offset_s : float or None
        With ``clock = "own"``: the device time at session time 0, s.
    clock_drift_ppm : float or None
        With ``clock = "own"``: how much faster the device clock runs, parts per million.

    Session time = ``(t_device - time_offset_s) / (1 + 1e-6 * clock_drift_ppm)``.
    """

    clock: str | None = None
    time_offset_s: float | None = None
    clock_drift_ppm: float | None = None

    @property
    def declared(self) -> bool:
        """True when the times need no estimate: on the session clock, or offset and drift given."""
        return self.clock == "session" or (self.clock == "own" and self.time_offset_s is not None
                                           and self.clock_drift_ppm is not None)

    def to_session(self, t_device_s) -> np.ndarray:
        """Device times -> session times with the declared offset and drift (unchanged without them)."""
        t = np.asarray(t_device_s, float)
        if self.clock != "own" or self.time_offset_s is None:
            return t
        return (t - self.time_offset_s) / (1.0 + 1e-6 * (self.clock_drift_ppm or 0.0))


@dataclass(frozen=True)
class Subject:
    """The instrumented leg. ``side`` is ``"right"`` or ``"left"``; lengths in metres."""

    side: str = "right"
    thigh_length_m: float = 0.42
    shank_length_m: float = 0.43

    def length_m(self, segment: str) -> float:
        return self.thigh_length_m if segment == "thigh" else self.shank_length_m


@dataclass(frozen=True)
class World:
    """The world (NED) frame's physics: gravity (m/s^2) and the earth field (uT, NED)."""

    gravity_m_s2: float = GRAVITY_M_S2
    magnetic_field_uT: np.ndarray = field(default_factory=EARTH_FIELD_NED_UT.copy)


@dataclass(frozen=True)
class ImuConfig:
    """One IMU's entry in ``session.toml`` (``[imu.<segment>]``).

    Attributes
    ----------
    segment : str
        ``"thigh"`` or ``"shank"``.
    file : str
        CSV path relative to the session folder.
    q_segment_sensor : ndarray (4,)
        Nominal mounting: maps sensor-frame vectors to the segment frame.
    p_sensor_knee_m : ndarray (3,)
        Knee joint centre in the sensor frame (the paper's lever arm ``r``), metres.
    acc_range_m_s2, gyr_range_rad_s : float or None
        Saturation limits (+-), when known.
    """

    segment: str
    file: str
    q_segment_sensor: np.ndarray
    p_sensor_knee_m: np.ndarray
    acc_range_m_s2: float | None = None
    gyr_range_rad_s: float | None = None


@dataclass(frozen=True)
class ImuRecording:
    """Samples of one IMU, time first.

    Attributes
    ----------
    time_s : ndarray (N,)
        Session clock, strictly increasing.
    gyr_rad_s : ndarray (N, 3)
        Angular velocity of the sensor w.r.t. the world, in the sensor frame.
    acc_m_s2 : ndarray (N, 3)
        Specific force in the sensor frame (reads about +g along "up" at rest).
    mag_uT : ndarray (N, 3)
        Magnetic field in the sensor frame; all NaN for a sensor without magnetometer.
    """

    time_s: np.ndarray
    gyr_rad_s: np.ndarray
    acc_m_s2: np.ndarray
    mag_uT: np.ndarray

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def has_mag(self) -> bool:
        return bool(np.any(np.isfinite(self.mag_uT)))

    def slice(self, sl) -> "ImuRecording":
        return ImuRecording(self.time_s[sl], self.gyr_rad_s[sl], self.acc_m_s2[sl], self.mag_uT[sl])


@dataclass(frozen=True)
class CameraConfig:
    """The ``[camera]`` section: intrinsics (pixels), timing and pose in the world.

    ``q_world_camera`` maps camera-frame vectors (OpenCV: x right, y down, z forward) to
    NED; ``p_world_camera_m`` is the optical centre in the world frame. ``clock``: the
    keys ``clock``, ``time_offset_s``, ``clock_drift_ppm`` (:class:`ClockConfig`).
    """

    file: str
    fps: float
    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: np.ndarray
    q_world_camera: np.ndarray
    p_world_camera_m: np.ndarray
    frames: str | None = None
    t0_s: float = 0.0
    clock: ClockConfig = field(default_factory=ClockConfig)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class MarkerPlacement:
    """One marker: the segment it rides on and its centre's offset from its own joint (m, segment frame)."""

    segment: str
    offset_m: np.ndarray


@dataclass(frozen=True)
class MarkersConfig:
    """The ``[markers]`` section: colour, square edge (m), and the three placements."""

    color: str
    side_m: float
    hip: MarkerPlacement
    knee: MarkerPlacement
    ankle: MarkerPlacement

    def placement(self, joint: str) -> MarkerPlacement:
        return getattr(self, joint)


@dataclass(frozen=True)
class ReferenceConfig:
    """The ``[reference]`` section: file, the pose of the reference frame in the world, its clock."""

    file: str
    q_world_reference: np.ndarray
    p_world_reference_m: np.ndarray
    clock: ClockConfig = field(default_factory=ClockConfig)

    def to_world(self, points_m) -> np.ndarray:
        """Reference-frame points mapped into the world frame, metres (any shape ``(..., 3)``).

        The paper's equation (27), ``q_V_S = q_V_N * q_N_S`` (V the optical reference, N the
        earth frame, here the world): every sensor is referred to the world, so a reference
        point maps as ``p_world = R(q_world_reference) p_reference + p_world_reference_m``.
        """
        R = quat_to_matrix(self.q_world_reference)
        return np.asarray(points_m, float) @ R.T + np.asarray(self.p_world_reference_m, float)


@dataclass(frozen=True)
class Reference:
    """Optical reference joint centres, in the reference frame.

    Attributes
    ----------
    time_s : ndarray (N,)
    points_m : ndarray (N, 3, 3)
        ``points_m[i, j]`` is joint ``JOINTS[j]`` (hip, knee, ankle) at sample ``i``, metres;
        NaN where the optical system lost the point.
    """

    time_s: np.ndarray
    points_m: np.ndarray

    def to_world(self, cfg: ReferenceConfig) -> np.ndarray:
        """Points mapped into the world frame, ``(N, 3, 3)`` metres (:meth:`ReferenceConfig.to_world`)."""
        return cfg.to_world(self.points_m)


@dataclass(frozen=True)
class SessionConfig:
    """Everything in ``session.toml``. Optional sections are ``None`` when absent.

    ``extra`` keeps keys this version does not know (the spec allows optional keys), so a
    read-write round trip loses nothing.
    """

    name: str
    subject: Subject
    world: World
    imus: dict  # segment -> ImuConfig
    markers: MarkersConfig | None = None
    camera: CameraConfig | None = None
    reference: ReferenceConfig | None = None
    description: str = ""
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Session:
    """A session folder read into memory (the video stays on disk: it is streamed).

    Attributes
    ----------
    root : Path
        The session folder.
    config : SessionConfig
    imu : dict
        ``segment -> ImuRecording`` for ``"thigh"`` and ``"shank"``.
    frame_times_s : ndarray (F,) or None
        Time of each video frame (``frames.csv``, or ``t0_s + i / fps`` once the frame count
        is known; ``None`` when there is no camera or the count is unknown).
    reference : Reference or None
    """

    root: Path
    config: SessionConfig
    imu: dict
    frame_times_s: np.ndarray | None = None
    reference: Reference | None = None

    @property
    def video_path(self) -> Path | None:
        if self.config.camera is None:
            return None
        return self.root / self.config.camera.file
