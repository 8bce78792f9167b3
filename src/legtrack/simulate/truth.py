"""Ground truth of a simulated session: ``truth.npz`` inside the session folder.

High-rate arrays (``M`` samples at ``truth_rate_hz``, session clock) and per-frame arrays
(``F`` video frames). Written by streaming (``.npy`` members appended chunk by chunk,
then zipped without compression), so a 60-minute session never holds its truth in memory.
Read with :func:`read_truth`; ``np.load("truth.npz")`` works as well.
"""
from __future__ import annotations

import dataclasses
import json
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.model import CameraConfig, ClockConfig

#: Codes of ``Truth.not_visible_reason``.
VISIBLE, DROPOUT, OCCLUSION, OUT_OF_VIEW, MARKER_LOSS = 0, 1, 2, 3, 4
REASON_NAMES = ("visible", "dropout", "occlusion", "out_of_view", "marker_loss")


@dataclass(frozen=True)
class Truth:
    """Exact ground truth of a simulated session.

    High rate (M samples)
    ---------------------
    time_s : (M,) session clock, s.
    p_world_joints_m : (M, 3, 3) hip, knee, ankle joint centres, world (NED), m.
    q_world_thigh, q_world_shank : (M, 4) segment -> world (segment frames per the spec).
    q_world_sensor_thigh, q_world_sensor_shank : (M, 4) the TRUE sensor frames -> world
        (mounting misalignment and soft-tissue artefact included).
    p_world_sensor_thigh_m, p_world_sensor_shank_m : (M, 3) sensor origins, m.
    gyr_bias_thigh_rad_s, gyr_bias_shank_rad_s : (M, 3) true gyro bias (sensor frame).
    p_world_markers_m : (M, 3, 3) marker centres (hip, knee, ankle) incl. skin motion, m.
    mag_world_thigh_uT, mag_world_shank_uT : (M, 3) the magnetic field at each sensor, world
        frame (earth field + floor disturbance), uT; None in truth files written before them.

    Per frame (F frames)
    --------------------
    frame_time_s : (F,) middle of each frame's exposure, as written in ``frames.csv``.
    frame_true_time_s : (F,) the true middle of exposure (``frame_time_s`` +
        ``camera_time_offset_s``); the per-frame arrays below are at these times.
    uv_px : (F, 3, 2) projected marker centres (distorted, as in the image), px; (u, v) =
        (column, row), origin at the top-left pixel's centre.
    visible : (F, 3) bool: the marker can be detected (in view, not dropped, < 50 % occluded).
    not_visible_reason : (F, 3) int8: 0 visible, 1 dropout, 2 occlusion, 3 out of view,
        4 marker loss (every marker hidden over ``marker_loss_s``).
    visible_fraction : (F, 3) fraction of the marker's area not covered by an occluder.
    p_camera_markers_m : (F, 3, 3) marker centres in the camera frame at mid-exposure, m.
    p_camera_joints_m : (F, 3, 3) joint centres in the camera frame at mid-exposure, m.

    Constants
    ---------
    static_s : standing time at the start, s.
    thigh_length_m, shank_length_m : TRUE lengths (session.toml may differ in ``lab``).
    q_segment_sensor_thigh, q_segment_sensor_shank : (4,) true mountings.
    p_segment_sensor_thigh_m, p_segment_sensor_shank_m : (3,) true sensor positions in
        the segment frame (from the proximal joint), standing (without soft tissue).
    acc_bias_thigh_m_s2, acc_bias_shank_m_s2 : (3,) accelerometer biases.
    gyr_scale_thigh, ..., acc_scale_shank : (3,) per-axis scale factors (1 = exact):
        ``gyr = gyr_scale * omega + bias + noise``, likewise the accelerometer.
    marker_offsets_m : (3, 3) true marker offsets from their joint, segment frame (no skin motion).
    scenario, realism : str; seed : int; params_json : the SimParams used (JSON).
    marker_loss_s : (K, 2) the intervals (start, end), s, over which every marker is hidden.
    overground_speed_m_s : mean walking speed along the heading (0: in place).
    initial_contact_s, toe_off_s : true gait events of the instrumented leg, s (definition:
        :mod:`legtrack.simulate.contact`, docs/simulator.md).
    camera_json : the camera model as written (JSON of the ``[camera]`` keys, also for
        sessions written without video); see :attr:`camera`. Its pose is the written one
        (a calibration's, with its error in ``lab`` wide scenes).
    q_world_camera_true, p_world_camera_true_m : (4,), (3,) the camera's TRUE pose (the video
        was rendered from it); None in truth files written before them (then the written one).
    variety : ``"fixed"`` or ``"wide"``; scene_json : the scene drawn from the seed (JSON,
        :func:`legtrack.simulate.variety.draw_scene`; ``{"variety": "fixed"}`` for fixed);
        see :attr:`scene`.
    mag_local_uT : the strong local magnetic source's field 0.25 m above it (0: none).
    camera_clock_offset_s, camera_clock_drift_ppm, reference_clock_offset_s,
    reference_clock_drift_ppm : float
        The true device clocks (spec, section Clocks): ``t_device = offset + t_session *
        (1 + 1e-6 drift)``; 0 when the device is on the session clock.
    """

    time_s: np.ndarray
    p_world_joints_m: np.ndarray
    q_world_thigh: np.ndarray
    q_world_shank: np.ndarray
    q_world_sensor_thigh: np.ndarray
    q_world_sensor_shank: np.ndarray
    p_world_sensor_thigh_m: np.ndarray
    p_world_sensor_shank_m: np.ndarray
    gyr_bias_thigh_rad_s: np.ndarray
    gyr_bias_shank_rad_s: np.ndarray
    p_world_markers_m: np.ndarray
    frame_time_s: np.ndarray
    uv_px: np.ndarray
    visible: np.ndarray
    not_visible_reason: np.ndarray
    visible_fraction: np.ndarray
    p_camera_markers_m: np.ndarray
    p_camera_joints_m: np.ndarray
    static_s: float
    thigh_length_m: float
    shank_length_m: float
    q_segment_sensor_thigh: np.ndarray
    q_segment_sensor_shank: np.ndarray
    p_segment_sensor_thigh_m: np.ndarray
    p_segment_sensor_shank_m: np.ndarray
    acc_bias_thigh_m_s2: np.ndarray
    acc_bias_shank_m_s2: np.ndarray
    marker_offsets_m: np.ndarray
    scenario: str
    realism: str
    seed: int
    params_json: str
    camera_json: str
    frame_true_time_s: np.ndarray | None = None
    gyr_scale_thigh: np.ndarray | None = None
    gyr_scale_shank: np.ndarray | None = None
    acc_scale_thigh: np.ndarray | None = None
    acc_scale_shank: np.ndarray | None = None
    mag_world_thigh_uT: np.ndarray | None = None
    mag_world_shank_uT: np.ndarray | None = None
    marker_loss_s: np.ndarray | None = None
    overground_speed_m_s: float | None = None
    initial_contact_s: np.ndarray | None = None
    toe_off_s: np.ndarray | None = None
    camera_clock_offset_s: float = 0.0
    camera_clock_drift_ppm: float = 0.0
    reference_clock_offset_s: float = 0.0
    reference_clock_drift_ppm: float = 0.0
    q_world_camera_true: np.ndarray | None = None
    p_world_camera_true_m: np.ndarray | None = None
    variety: str = "fixed"
    scene_json: str = '{"variety": "fixed"}'
    mag_local_uT: float = 0.0

    def __post_init__(self):
        if self.frame_true_time_s is None:   # written before the field existed: no sync error
            object.__setattr__(self, "frame_true_time_s", self.frame_time_s)
        for k in ("gyr_scale_thigh", "gyr_scale_shank", "acc_scale_thigh", "acc_scale_shank"):
            if getattr(self, k) is None:
                object.__setattr__(self, k, np.ones(3))

    # convenient per-segment access ----------------------------------------------------------
    def q_world_sensor(self, segment: str) -> np.ndarray:
        """(M, 4) true sensor orientation of ``segment``'s IMU."""
        return getattr(self, f"q_world_sensor_{segment}")

    def q_world_segment(self, segment: str) -> np.ndarray:
        return getattr(self, f"q_world_{segment}")

    def gyr_bias_rad_s(self, segment: str) -> np.ndarray:
        return getattr(self, f"gyr_bias_{segment}_rad_s")

    @property
    def params(self) -> dict:
        """The simulator parameters as a dict."""
        return json.loads(self.params_json)

    @property
    def scene(self) -> dict:
        """The scene drawn for this session (``{"variety": "fixed"}`` for the fixed scene)."""
        return json.loads(self.scene_json)

    @property
    def camera_true(self):
        """The camera with its TRUE pose (:attr:`camera` has the written one)."""
        cam = self.camera
        if self.q_world_camera_true is None:
            return cam
        return dataclasses.replace(cam, q_world_camera=np.asarray(self.q_world_camera_true, float),
                                   p_world_camera_m=np.asarray(self.p_world_camera_true_m, float))

    @property
    def camera(self):
        """The camera model as a :class:`legtrack.io.CameraConfig`."""
        d = json.loads(self.camera_json)
        d["clock"] = ClockConfig(**d["clock"]) if isinstance(d.get("clock"), dict) else ClockConfig()
        d["distortion"] = np.array(d["distortion"], float)
        d["q_world_camera"] = np.array(d["q_world_camera"], float)
        d["p_world_camera_m"] = np.array(d["p_world_camera_m"], float)
        return CameraConfig(**d)

    def interp(self, name: str, t_s) -> np.ndarray:
        """Linear interpolation of a high-rate array ``name`` at times ``t_s`` (s).

        Quaternions are interpolated component-wise and renormalised (exact enough at 1 kHz).
        """
        a = getattr(self, name)
        t_s = np.asarray(t_s, float)
        flat = a.reshape(len(a), -1)
        out = np.stack([np.interp(t_s, self.time_s, flat[:, k]) for k in range(flat.shape[1])], axis=-1)
        out = out.reshape(t_s.shape + a.shape[1:])
        if name.startswith("q_"):
            out /= np.linalg.norm(out, axis=-1, keepdims=True)
        return out


_SCALARS = {"static_s": float, "thigh_length_m": float, "shank_length_m": float, "seed": int,
            "scenario": str, "realism": str, "params_json": str, "camera_json": str,
            "overground_speed_m_s": float, "camera_clock_offset_s": float, "camera_clock_drift_ppm": float,
            "reference_clock_offset_s": float, "reference_clock_drift_ppm": float, "variety": str,
            "scene_json": str, "mag_local_uT": float}


def read_truth(session_dir) -> Truth:
    """Read ``truth.npz`` of a simulated session folder (or the ``.npz`` path itself)."""
    p = Path(session_dir)
    if p.is_dir():
        p = p / "truth.npz"
    if not p.is_file():
        raise InputError(str(p), "", "no truth.npz: not a simulated session (or written by an older simulator)")
    with np.load(p, allow_pickle=False) as z:
        kw = {}
        for f in dataclasses.fields(Truth):
            if f.name not in z.files:
                if f.default is None or f.name.endswith(("_clock_offset_s", "_clock_drift_ppm")) or \
                        f.name in ("variety", "scene_json", "mag_local_uT"):
                    continue
                raise InputError(str(p), f"array {f.name}", "missing from truth.npz")
            v = z[f.name]
            kw[f.name] = _SCALARS[f.name](v[()]) if f.name in _SCALARS else v
    return Truth(**kw)


class TruthWriter:
    """Stream high-rate truth arrays to disk, then zip them into ``truth.npz``.

    ``open(name, shape, dtype)`` writes a ``.npy`` header for the final shape into a scratch
    file; ``write(name, start, values)`` appends rows (in order: ``start`` must be the number
    of rows written so far); ``add(name, array)`` stores a small array; ``close(path)`` zips
    every member (stored, no compression) and removes the scratch. Nothing is mapped or
    buffered, so memory stays flat for any duration.
    """

    def __init__(self, scratch: Path):
        self.scratch = Path(scratch)
        self.scratch.mkdir(parents=True, exist_ok=True)
        self.files: dict = {}
        self.small: dict = {}

    def open(self, name: str, shape, dtype=np.float64) -> None:
        f = open(self.scratch / f"{name}.npy", "wb")
        np.lib.format.write_array_header_1_0(
            f, {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False,
                "shape": tuple(int(x) for x in shape)})
        self.files[name] = [f, np.dtype(dtype), tuple(shape), 0]

    def write(self, name: str, start: int, values) -> None:
        entry = self.files[name]
        f, dtype, shape, rows = entry
        if start != rows:
            raise ValueError(f"truth array {name}: rows must be written in order ({start} != {rows})")
        v = np.ascontiguousarray(values, dtype=dtype)
        if v.shape[1:] != shape[1:] or rows + len(v) > shape[0]:
            raise ValueError(f"truth array {name}: bad chunk shape {v.shape} for {shape}")
        f.write(v.tobytes())
        entry[3] = rows + len(v)

    def add(self, name: str, value) -> None:
        self.small[name] = np.asarray(value)

    def close(self, path: Path) -> None:
        path = Path(path)
        for name, (f, _, shape, rows) in self.files.items():
            f.close()
            if rows != shape[0]:
                raise ValueError(f"truth array {name}: {rows} rows written, {shape[0]} expected")
        names = list(self.files)
        self.files.clear()
        tmp = path.with_name(f".{path.name}.tmp")
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
            for name in names:
                zf.write(self.scratch / f"{name}.npy", arcname=f"{name}.npy")
            for name, v in self.small.items():
                with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, np.array(v, order="C"), allow_pickle=False)
        tmp.replace(path)
        shutil.rmtree(self.scratch, ignore_errors=True)
