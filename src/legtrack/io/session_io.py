"""Read and write session folders (``legtrack-session/1``).

``read_session(path)`` parses ``session.toml`` once into :class:`SessionConfig` and
loads the IMU files, ``frames.csv`` and the reference. Every problem raises
:class:`~legtrack.errors.InputError` naming the file, the key or line, and what was
expected. Data-quality checks (NaN samples, gaps, unit mistakes) live in
:mod:`legtrack.io.validate`; reading here refuses only what cannot be read.
"""
from __future__ import annotations

import difflib
import math
import tomllib
from pathlib import Path

import numpy as np

from ..errors import InputError, Problem
from ..rotations import quat_positive
from . import toml_write
from .csvio import atomic_write_text, check_time_column, read_numeric_csv, write_numeric_csv
from .model import (CLOCKS, FORMAT, FRAMES_COLUMNS, IMU_COLUMNS, JOINTS, MARKER_COLORS, SEGMENTS, CameraConfig,
                    ClockConfig, ImuConfig, ImuRecording, MarkerPlacement, MarkersConfig, ReferenceConfig, Session,
                    SessionConfig, Subject, World)
from .reference import read_reference, write_reference

_MISSING = object()


#: Every key name the format defines (a missing key is never "misspelt" as one of these).
SPEC_KEYS = frozenset("""format name description subject side thigh_length_m shank_length_m world gravity_m_s2
magnetic_field_uT imu thigh shank file q_segment_sensor p_sensor_knee_m acc_range_m_s2 gyr_range_rad_s camera frames
fps t0_s width_px height_px fx_px fy_px cx_px cy_px distortion q_world_camera p_world_camera_m markers color side_m hip
knee ankle segment offset_m reference q_world_reference p_world_reference_m clock time_offset_s
clock_drift_ppm""".split())

_FALLBACK = {float: math.nan, int: None, str: None, dict: {}}


class _Toml:
    """Typed access to a parsed TOML document with errors that name the key.

    With ``problems`` (a list) nothing is raised: each problem is appended and a
    placeholder (NaN, None, a NaN vector) returned, so one pass reports every bad key
    and no placeholder causes a second report.
    """

    def __init__(self, doc: dict, file: str, problems: list | None = None):
        self.doc, self.file, self.problems = doc, file, problems

    def fail(self, where: str, message: str):
        """Report a problem: raise it, or record it in collecting mode."""
        if self.problems is None:
            raise InputError(self.file, where, message)
        self.problems.append(Problem(self.file, where, message))

    def get(self, key: str, kind, default=_MISSING, length: int | None = None):
        node = self.doc
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                if default is not _MISSING:
                    return default
                hint = ""
                if isinstance(node, dict):
                    others = [k for k in node if isinstance(k, str) and k not in SPEC_KEYS]
                    close = difflib.get_close_matches(part, others, n=1, cutoff=0.7)
                    if close:
                        hint = f" (found {close[0]!r}: misspelt?)"
                elif node is not None:
                    hint = f" ({key.rsplit('.', 1)[0]} is not a table)"
                self.fail(f"key {key}", "missing required key" + hint)
                return self._fallback(kind, length)
            node = node[part]
        try:
            return self._convert(key, node, kind, length)
        except InputError as e:
            if self.problems is None:
                raise
            self.problems.extend(e.problems)
            return self._fallback(kind, length)

    @staticmethod
    def _fallback(kind, length):
        if kind == "vector":
            return np.full(length, np.nan) if length else None
        return _FALLBACK[kind]

    def _convert(self, key, v, kind, length):
        where = f"key {key}"

        def number(x) -> float:
            try:
                return float(x)
            except OverflowError:  # a TOML integer beyond the float range
                return math.inf

        if kind is float:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InputError(self.file, where, f"expected a number, got {v!r}")
            x = number(v)
            if not math.isfinite(x):
                raise InputError(self.file, where, f"expected a finite number, got {str(v)[:40]}")
            return x
        if kind is int:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(number(v)) \
                    or number(v) != int(v):
                raise InputError(self.file, where, f"expected a whole number, got {str(v)[:40]}")
            return int(v)
        if kind is str:
            if not isinstance(v, str):
                raise InputError(self.file, where, f"expected a string, got {v!r}")
            return v
        if kind == "vector":
            if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
                raise InputError(self.file, where, f"expected a list of {length or 'some'} numbers, got {v!r}")
            if length is not None and len(v) != length:
                raise InputError(self.file, where, f"expected {length} numbers, got {len(v)}")
            a = np.array([number(x) for x in v], dtype=float)
            if not np.all(np.isfinite(a)):
                raise InputError(self.file, where, f"expected finite numbers, got {str(v)[:80]}")
            return a
        if kind is dict:
            if not isinstance(v, dict):
                raise InputError(self.file, where, f"expected a table, got {v!r}")
            return v
        raise TypeError(kind)

    def quaternion(self, key: str) -> np.ndarray:
        q = self.get(key, "vector", length=4)
        with np.errstate(over="ignore"):
            n = float(np.linalg.norm(q))
        if abs(n - 1.0) > 1e-3:
            self.fail(f"key {key}", f"expected a unit quaternion [w, x, y, z], norm is {n:.6f}")
        return q / n if n > 0 else q

    def clock(self, table: str) -> ClockConfig:
        """``clock``, ``time_offset_s``, ``clock_drift_ppm`` of ``[camera]`` or ``[reference]``."""
        clock = self.get(f"{table}.clock", str, None)
        if clock is not None and clock not in CLOCKS:
            self.fail(f"key {table}.clock", f"expected one of {', '.join(CLOCKS)}, got {clock!r}")
        off = self.get(f"{table}.time_offset_s", float, None)
        drift = self.get(f"{table}.clock_drift_ppm", float, None)
        if drift is not None and not abs(drift) < 1e5:
            self.fail(f"key {table}.clock_drift_ppm", f"expected a drift in ppm within +-1e5, got {drift!r}")
        if (off is not None or drift is not None) and clock != "own":
            self.fail(f"key {table}.{'time_offset_s' if off is not None else 'clock_drift_ppm'}",
                      f"only meaningful with {table}.clock = \"own\" (found clock = {clock!r})")
        return ClockConfig(clock, off, drift)


def parse_session_toml(text: str, file: str = "session.toml", problems: list | None = None) -> SessionConfig:
    """Parse the text of ``session.toml`` into a :class:`SessionConfig`.

    Every key is checked; all problems found are raised together as one
    :class:`~legtrack.errors.InputError` (``.problems`` lists them). With ``problems`` (a
    list) they are appended there instead and ``None`` is returned if there were any.
    """
    collect = problems is not None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        p = Problem(file, "", f"not valid TOML ({e})")
        if not collect:
            raise InputError.from_problems([p]) from None
        problems.append(p)
        return None
    found: list = []
    t = _Toml(doc, file, found)
    fmt = t.get("format", str)
    if fmt is not None and fmt != FORMAT:
        t.fail("key format", f"unknown format {fmt!r}, expected {FORMAT!r}")
    side = t.get("subject.side", str)
    if side is not None and side not in ("right", "left"):
        t.fail("key subject.side", f"expected 'right' or 'left', got {side!r}")
    subject = Subject(side, t.get("subject.thigh_length_m", float), t.get("subject.shank_length_m", float))
    for seg in SEGMENTS:
        if subject.length_m(seg) <= 0:
            t.fail(f"key subject.{seg}_length_m", "expected a positive length in metres")
    world = World(t.get("world.gravity_m_s2", float), t.get("world.magnetic_field_uT", "vector", length=3))
    if world.gravity_m_s2 <= 0:
        t.fail("key world.gravity_m_s2", f"expected a positive gravity in m/s^2, got {world.gravity_m_s2!r}")
    imus = {}
    for seg in SEGMENTS:
        k = f"imu.{seg}"
        acc_r = t.get(f"{k}.acc_range_m_s2", float, None)
        gyr_r = t.get(f"{k}.gyr_range_rad_s", float, None)
        for name, r in (("acc_range_m_s2", acc_r), ("gyr_range_rad_s", gyr_r)):
            if r is not None and r <= 0:
                t.fail(f"key {k}.{name}", f"expected a positive range, got {r!r}")
        imus[seg] = ImuConfig(seg, t.get(f"{k}.file", str), t.quaternion(f"{k}.q_segment_sensor"),
                              t.get(f"{k}.p_sensor_knee_m", "vector", length=3), acc_r, gyr_r)
    markers = None
    if "markers" in doc:
        color = t.get("markers.color", str)
        if color is not None and color not in MARKER_COLORS:
            t.fail("key markers.color", f"expected one of {', '.join(MARKER_COLORS)}, got {color!r}")
        places = {}
        for j in JOINTS:
            seg = t.get(f"markers.{j}.segment", str)
            if seg is not None and seg not in SEGMENTS:
                t.fail(f"key markers.{j}.segment", f"expected 'thigh' or 'shank', got {seg!r}")
            places[j] = MarkerPlacement(seg, t.get(f"markers.{j}.offset_m", "vector", length=3))
        side_m = t.get("markers.side_m", float)
        if side_m <= 0:
            t.fail("key markers.side_m", "expected a positive edge length in metres")
        markers = MarkersConfig(color, side_m, **places)
    camera = None
    if "camera" in doc:
        c = "camera"
        frames = t.get(f"{c}.frames", str, None)
        camera = CameraConfig(
            file=t.get(f"{c}.file", str), fps=t.get(f"{c}.fps", float),
            width_px=t.get(f"{c}.width_px", int), height_px=t.get(f"{c}.height_px", int),
            fx_px=t.get(f"{c}.fx_px", float), fy_px=t.get(f"{c}.fy_px", float),
            cx_px=t.get(f"{c}.cx_px", float), cy_px=t.get(f"{c}.cy_px", float),
            distortion=t.get(f"{c}.distortion", "vector", np.zeros(5)),
            q_world_camera=t.quaternion(f"{c}.q_world_camera"),
            p_world_camera_m=t.get(f"{c}.p_world_camera_m", "vector", length=3),
            frames=frames, t0_s=t.get(f"{c}.t0_s", float, 0.0), clock=t.clock(c))
        if camera.fps <= 0:
            t.fail("key camera.fps", "expected a positive frame rate")
        for name in ("width_px", "height_px", "fx_px", "fy_px"):
            v = getattr(camera, name)
            if v is not None and v <= 0:
                t.fail(f"key camera.{name}", f"expected a positive number of pixels, got {v!r}")
        if camera.distortion is not None and len(camera.distortion) not in (4, 5, 8, 12, 14):
            t.fail("key camera.distortion",
                   f"expected 4, 5, 8, 12 or 14 OpenCV coefficients, got {len(camera.distortion)}")
        if markers is None:
            t.fail("key markers", "a session with a [camera] needs a [markers] section")
    reference = None
    if "reference" in doc:
        reference = ReferenceConfig(t.get("reference.file", str), t.quaternion("reference.q_world_reference"),
                                    t.get("reference.p_world_reference_m", "vector", length=3),
                                    clock=t.clock("reference"))
    name = t.get("name", str, "")
    description = t.get("description", str, "")
    files = {f"imu.{seg}.file": imus[seg].file for seg in SEGMENTS}
    if camera is not None:
        files.update({"camera.file": camera.file, "camera.frames": camera.frames})
    if reference is not None:
        files["reference.file"] = reference.file
    for key, value in files.items():
        if value is not None and (value.strip() == "" or "\x00" in value):
            t.fail(f"key {key}", f"expected a file name relative to the session folder, got {value!r}")
    if found:
        if collect:
            problems.extend(found)
            return None
        raise InputError.from_problems(found)
    known = {"format", "name", "description", "subject", "world", "imu", "camera", "markers", "reference"}
    extra = {k: v for k, v in doc.items() if k not in known}
    return SessionConfig(name=name, subject=subject, world=world, imus=imus, markers=markers,
                         camera=camera, reference=reference, description=description, extra=extra)


def read_session_config(root: str | Path) -> SessionConfig:
    """Read only ``session.toml`` of a session folder."""
    root = Path(root)
    path = root / "session.toml"
    if not root.is_dir():
        raise InputError(str(root), "", "session folder not found")
    if not path.is_file():
        raise InputError(str(path), "", "missing file: every session folder needs a session.toml")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputError(str(path), f"byte {e.start}", "not UTF-8 text (TOML files are UTF-8)") from None
    except OSError as e:
        raise InputError(str(path), "", f"cannot read the file ({e.strerror})") from None
    return parse_session_toml(text, str(path))


def read_imu_csv(path: str | Path) -> ImuRecording:
    """Read one IMU file (columns :data:`IMU_COLUMNS`); empty ``mag_*`` cells become NaN.

    Time must be strictly increasing; NaN in gyro or accelerometer cells is kept (the
    validator and the tracker decide what to do with it).
    """
    a = read_numeric_csv(path, IMU_COLUMNS, allow_empty=IMU_COLUMNS[1:])
    t = a[:, 0]
    check_time_column(path, t)
    return ImuRecording(np.ascontiguousarray(t), np.ascontiguousarray(a[:, 1:4]),
                        np.ascontiguousarray(a[:, 4:7]), np.ascontiguousarray(a[:, 7:10]))


def write_imu_csv(path: str | Path, rec: ImuRecording) -> None:
    """Write one IMU file; a magnetometer that is all NaN is written as empty cells."""
    data = np.column_stack([rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT])
    write_numeric_csv(path, IMU_COLUMNS, data, empty_nan=not rec.has_mag)


def read_frames_csv(path: str | Path) -> np.ndarray:
    """Read ``frames.csv``; returns the frame times (s). Frames must be 0, 1, 2, ... in order."""
    a = read_numeric_csv(path, FRAMES_COLUMNS)
    idx = a[:, 0]
    bad = np.flatnonzero(idx != np.arange(len(idx)))
    if bad.size:
        raise InputError(str(path), f"line {bad[0] + 2}, column frame",
                         f"expected frame number {bad[0]}, got {idx[bad[0]]:g}")
    t = a[:, 1]
    check_time_column(path, t)
    return np.ascontiguousarray(t)


def write_frames_csv(path: str | Path, times_s: np.ndarray) -> None:
    times_s = np.asarray(times_s, float)
    write_numeric_csv(path, FRAMES_COLUMNS, np.column_stack([np.arange(len(times_s)), times_s]),
                      int_columns=(0,))


def read_session(root: str | Path, load_reference: bool = True) -> Session:
    """Read a whole session folder.

    Parameters
    ----------
    root : path
        The session folder.
    load_reference : bool
        Read the reference file too (when ``[reference]`` is present).

    Raises
    ------
    InputError
        A missing or unreadable file or key, with its place.
    """
    root = Path(root)
    cfg = read_session_config(root)
    imu = {}
    for seg, ic in cfg.imus.items():
        p = root / ic.file
        if not p.is_file():
            raise InputError(str(p), "", f"missing file (named by key imu.{seg}.file in session.toml)")
        imu[seg] = read_imu_csv(p)
    frame_times = None
    if cfg.camera is not None and cfg.camera.frames is not None:
        p = root / cfg.camera.frames
        if not p.is_file():
            raise InputError(str(p), "", "missing file (named by key camera.frames in session.toml)")
        frame_times = read_frames_csv(p)
    reference = None
    if load_reference and cfg.reference is not None:
        p = root / cfg.reference.file
        if not p.is_file():
            raise InputError(str(p), "", "missing file (named by key reference.file in session.toml)")
        reference = read_reference(p)
    return Session(root=root, config=cfg, imu=imu, frame_times_s=frame_times, reference=reference)


def config_to_dict(cfg: SessionConfig) -> dict:
    """The TOML document of a :class:`SessionConfig` (quaternions written with ``w >= 0``)."""

    def q(v):
        return [float(x) for x in quat_positive(v)]

    def v(x):
        return [float(y) for y in x]

    def clock(c: ClockConfig) -> dict:
        d = {} if c.clock is None else {"clock": c.clock}
        if c.time_offset_s is not None:
            d["time_offset_s"] = float(c.time_offset_s)
        if c.clock_drift_ppm is not None:
            d["clock_drift_ppm"] = float(c.clock_drift_ppm)
        return d

    doc: dict = {"format": FORMAT, "name": cfg.name}
    if cfg.description:
        doc["description"] = cfg.description
    doc["subject"] = {"side": cfg.subject.side, "thigh_length_m": float(cfg.subject.thigh_length_m),
                      "shank_length_m": float(cfg.subject.shank_length_m)}
    doc["world"] = {"gravity_m_s2": float(cfg.world.gravity_m_s2), "magnetic_field_uT": v(cfg.world.magnetic_field_uT)}
    doc["imu"] = {}
    for seg in SEGMENTS:
        ic = cfg.imus[seg]
        d = {"file": ic.file, "q_segment_sensor": q(ic.q_segment_sensor), "p_sensor_knee_m": v(ic.p_sensor_knee_m)}
        if ic.acc_range_m_s2 is not None:
            d["acc_range_m_s2"] = float(ic.acc_range_m_s2)
        if ic.gyr_range_rad_s is not None:
            d["gyr_range_rad_s"] = float(ic.gyr_range_rad_s)
        doc["imu"][seg] = d
    if cfg.camera is not None:
        c = cfg.camera
        d = {"file": c.file}
        if c.frames is not None:
            d["frames"] = c.frames
        d.update({"fps": float(c.fps), "t0_s": float(c.t0_s), "width_px": int(c.width_px),
                  "height_px": int(c.height_px), "fx_px": float(c.fx_px), "fy_px": float(c.fy_px),
                  "cx_px": float(c.cx_px), "cy_px": float(c.cy_px), "distortion": v(c.distortion),
                  "q_world_camera": q(c.q_world_camera), "p_world_camera_m": v(c.p_world_camera_m)})
        d.update(clock(c.clock))
        doc["camera"] = d
    if cfg.markers is not None:
        m = cfg.markers
        doc["markers"] = {"color": m.color, "side_m": float(m.side_m)}
        for j in JOINTS:
            p = m.placement(j)
            doc["markers"][j] = {"segment": p.segment, "offset_m": v(p.offset_m)}
    if cfg.reference is not None:
        r = cfg.reference
        doc["reference"] = {"file": r.file, "q_world_reference": q(r.q_world_reference),
                            "p_world_reference_m": v(r.p_world_reference_m), **clock(r.clock)}
    doc.update(cfg.extra)
    return doc


#: The format's own top-level tables: a key inside them that the format does not define is the user's.
_SPEC_TABLES = frozenset({"subject", "world", "imu", "camera", "markers", "reference"})


def _deleted_key(path: tuple) -> bool:
    """Whether a key of an edited ``session.toml`` that the configuration no longer holds goes.

    Top-level keys go (the configuration holds every top-level key, unknown ones in
    ``extra``), and so does anything under a table of ``extra``; inside the format's own
    tables only the format's keys go (an unknown key there is the user's and stays).
    """
    return len(path) == 1 or path[0] not in _SPEC_TABLES or path[-1] in SPEC_KEYS


def write_session_config(root: str | Path, cfg: SessionConfig, edit: bool = True) -> None:
    """Write ``session.toml`` atomically.

    With ``edit`` and an existing file, the file is edited in place
    (:func:`legtrack.io.toml_write.edit`): the user's comments, key order and keys this
    format does not know are kept, only changed values are rewritten, and keys the
    configuration no longer holds are removed (:func:`_deleted_key`). Otherwise a new file is written.
    Nothing is written that :func:`parse_session_toml` could not read back.
    """
    path = Path(root) / "session.toml"
    doc = config_to_dict(cfg)
    if edit and path.is_file():
        try:
            old = path.read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(str(path), "", f"cannot read the file to edit it ({e})") from None
        try:
            text = toml_write.edit(old, doc, delete=_deleted_key)
        except Exception as e:  # noqa: BLE001 - tomlkit's parse errors have no common base class
            raise InputError(str(path), "", f"not valid TOML, cannot edit it ({e})") from None
    else:
        text = toml_write.dumps(doc)
    parse_session_toml(text, str(path))  # never write what we could not read back
    atomic_write_text(path, text)


def write_session(root: str | Path, cfg: SessionConfig, imu: dict, frame_times_s=None, reference=None) -> Path:
    """Write a session folder (not the video: the simulator streams it separately).

    Parameters
    ----------
    root : path
        Folder to create or fill.
    cfg : SessionConfig
    imu : dict
        ``segment -> ImuRecording``.
    frame_times_s : ndarray (F,), optional
        Written to ``cfg.camera.frames`` when both are given.
    reference : Reference, optional
        Written to ``cfg.reference.file`` (format from its suffix).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for seg in SEGMENTS:
        p = root / cfg.imus[seg].file
        p.parent.mkdir(parents=True, exist_ok=True)
        write_imu_csv(p, imu[seg])
    if frame_times_s is not None and cfg.camera is not None and cfg.camera.frames is not None:
        write_frames_csv(root / cfg.camera.frames, frame_times_s)
    if reference is not None and cfg.reference is not None:
        write_reference(root / cfg.reference.file, reference)
    write_session_config(root, cfg, edit=False)
    return root
