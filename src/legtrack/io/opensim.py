"""OpenSim-ready result files: OpenSim's lab frame, ``.mot`` coordinates, OpenSense ``.sto``.

OpenSim's lab (ground) frame
----------------------------
x forward (the subject's anterior direction), y up, z to the subject's right. Our world
is North-East-Down with an arbitrary heading, so the lab frame is fixed by one
horizontal unit vector, ``forward_world`` (see :mod:`legtrack.kinematics.opensim` for
where it comes from)::

    R_lab_world = [forward_world; up_world; forward_world x up_world]   (rows)
    p_lab = R_lab_world @ p_world        (same origin: no translation)

with ``up_world = [0, 0, -1]``. :class:`LabFrame` holds it and states it in one line for
file headers and ``run.json``.

Coordinates (``angles_<mode>.mot``)
-----------------------------------
``hip_flexion_r`` and ``knee_angle_r`` (``_l`` for a left leg), degrees, the signs of
the OpenSim model named by ``model``:

- ``"gait2392"`` (and gait2354, the model of OpenSim's gait examples and of
  ``shared/data/gait``): ``hip_flexion`` positive in flexion, ``knee_angle`` **negative**
  in flexion (range -120 to 10 deg);
- ``"rajagopal2015"`` (and its derivatives): ``hip_flexion`` positive in flexion,
  ``knee_angle`` **positive** in flexion (range about 0 to 120 deg).

Orientations (``orientations_<mode>.sto``)
------------------------------------------
A quaternion table as OpenSense's ``IMUInverseKinematicsTool`` reads it
(``DataType=Quaternion``, cells ``w,x,y,z``), columns ``femur_r_imu``, ``tibia_r_imu``
(``_l`` for a left leg). Each is a virtual IMU whose axes are the OpenSim body's axes
(x anterior, y proximal along the long axis, z right: OpenSim's default, standing pose
has it equal to the lab frame), expressed in the lab frame: ``q_lab_body =
q_lab_world * q_world_segment * q_segment_body``. With OpenSense use
``sensor_to_opensim_rotations = 0 0 0`` (the table is already in OpenSim's ground frame).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..rotations import matrix_to_quat, quat_mul, quat_positive
from .csvio import _read_text, atomic_write_text, format_table

#: Up in the world (NED) frame.
UP_WORLD = np.array([0.0, 0.0, -1.0])

#: Sign of ``knee_angle`` for a flexed knee, per OpenSim model family.
KNEE_FLEXION_SIGN = {"gait2392": -1.0, "rajagopal2015": 1.0}

#: ``R_segment_body``: OpenSim body axes (x anterior, y proximal, z right) in our segment
#: frame (x proximal, y anterior, z left), as columns.
R_SEGMENT_BODY = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
Q_SEGMENT_BODY = matrix_to_quat(R_SEGMENT_BODY)

_UNITS_M = {"mm": 1e-3, "m": 1.0}


@dataclass(frozen=True)
class OpenSimParams:
    """What the OpenSim-ready files look like.

    Attributes
    ----------
    trc_units : {"mm", "m"}
        Units of ``joints_<mode>.trc``. Default ``"mm"`` (what OpenSim's examples use).
    c3d_units : {"mm", "m"}
        ``POINT:UNITS`` of ``joints_<mode>.c3d``. Default ``"mm"`` (the C3D custom).
    model : {"gait2392", "rajagopal2015"}
        Whose ``knee_angle`` sign the ``.mot`` uses. Default ``"gait2392"``.
    heading_deg : float or None
        The subject's forward direction, degrees from north towards east. Default None:
        derived from the data (:mod:`legtrack.kinematics.opensim`). Set by the key
        ``opensim.heading_deg`` of ``session.toml``.
    """

    trc_units: str = "mm"
    c3d_units: str = "mm"
    model: str = "gait2392"
    heading_deg: float | None = None

    def __post_init__(self):
        for name in ("trc_units", "c3d_units"):
            if getattr(self, name) not in _UNITS_M:
                raise ValueError(f"{name} must be 'mm' or 'm', got {getattr(self, name)!r}")
        if self.model not in KNEE_FLEXION_SIGN:
            raise ValueError(f"model must be one of {', '.join(KNEE_FLEXION_SIGN)}, got {self.model!r}")
        if self.heading_deg is not None and not math.isfinite(self.heading_deg):
            raise ValueError(f"heading_deg must be finite, got {self.heading_deg!r}")


def params_from_session(extra: dict, file: str, base: OpenSimParams = OpenSimParams()) -> OpenSimParams:
    """``base`` with the ``[opensim]`` table of ``session.toml`` applied (``heading_deg``).

    Raises
    ------
    InputError
        ``[opensim]`` is not a table, or ``heading_deg`` is not a finite number.
    """
    from dataclasses import replace
    t = (extra or {}).get("opensim")
    if t is None:
        return base
    if not isinstance(t, dict):
        raise InputError(file, "key opensim", f"expected a table, got {t!r}")
    h = t.get("heading_deg")
    if h is None:
        return base
    if isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(float(h)):
        raise InputError(file, "key opensim.heading_deg",
                         f"expected the subject's forward direction in degrees from north towards east, got {h!r}")
    return replace(base, heading_deg=float(h))


@dataclass(frozen=True)
class LabFrame:
    """OpenSim's lab frame in our world: ``forward_world`` (3,) horizontal unit vector.

    ``source`` says where the forward direction came from (written to headers and run.json).
    """

    forward_world: np.ndarray
    source: str = ""
    R_lab_world: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        f = np.asarray(self.forward_world, float).copy()
        f[2] = 0.0
        n = float(np.linalg.norm(f))
        if not math.isfinite(n) or n < 1e-9:
            raise ValueError(f"forward_world must have a horizontal part, got {self.forward_world!r}")
        f /= n
        object.__setattr__(self, "forward_world", f)
        object.__setattr__(self, "R_lab_world", np.vstack([f, UP_WORLD, np.cross(f, UP_WORLD)]))

    @classmethod
    def from_heading_deg(cls, heading_deg: float, source: str = "") -> "LabFrame":
        """Forward at ``heading_deg`` from north towards east."""
        a = math.radians(heading_deg)
        return cls(np.array([math.cos(a), math.sin(a), 0.0]), source)

    @property
    def heading_deg(self) -> float:
        """Forward direction, degrees from north towards east, in (-180, 180]."""
        return math.degrees(math.atan2(self.forward_world[1], self.forward_world[0]))

    @property
    def q_lab_world(self) -> np.ndarray:
        return quat_positive(matrix_to_quat(self.R_lab_world))

    def points(self, p_world_m: np.ndarray) -> np.ndarray:
        """World points ``(..., 3)`` in the lab frame (NaN stays NaN)."""
        return np.asarray(p_world_m, float) @ self.R_lab_world.T

    def body_quaternions(self, q_world_segment: np.ndarray) -> np.ndarray:
        """``q_lab_body`` ``(N, 4)`` of the OpenSim body of a segment from ``q_world_segment`` ``(N, 4)``."""
        q = np.asarray(q_world_segment, float)
        out = quat_positive(quat_mul(quat_mul(self.q_lab_world, q), Q_SEGMENT_BODY))
        out[~np.all(np.isfinite(q), axis=-1)] = np.nan
        return out

    def describe(self) -> str:
        """One line: the frame and the rotation from the world (rows of ``R_lab_world``)."""
        rows = "; ".join(" ".join(f"{x:.6f}" for x in r) for r in self.R_lab_world)
        return (f"frame: OpenSim lab (x forward, y up, z right); p_lab = R_lab_world @ p_world (world NED), "
                f"R_lab_world = [{rows}]; forward = {self.heading_deg:.2f} deg from north towards east"
                + (f" ({self.source})" if self.source else ""))

    def to_dict(self) -> dict:
        return {"axes": "x forward, y up, z right", "world": "NED",
                "R_lab_world": [[float(x) for x in r] for r in self.R_lab_world],
                "q_lab_world": [float(x) for x in self.q_lab_world],
                "heading_deg": float(self.heading_deg), "source": self.source}


def side_suffix(side: str) -> str:
    """``"r"`` or ``"l"`` for ``"right"`` / ``"left"``."""
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    return side[0]


def coordinate_names(side: str) -> tuple:
    """OpenSim coordinate names of hip and knee flexion: ``("hip_flexion_r", "knee_angle_r")``."""
    s = side_suffix(side)
    return f"hip_flexion_{s}", f"knee_angle_{s}"


def imu_names(side: str) -> tuple:
    """OpenSense IMU names of thigh and shank: ``("femur_r_imu", "tibia_r_imu")``."""
    s = side_suffix(side)
    return f"femur_{s}_imu", f"tibia_{s}_imu"


def coordinates_deg(angles_deg: np.ndarray, side: str, model: str = "gait2392") -> dict:
    """Our ``[hip_flexion_deg, knee_flexion_deg]`` ``(N, 2)`` as OpenSim coordinates (deg) by name."""
    a = np.asarray(angles_deg, float)
    hip, knee = coordinate_names(side)
    return {hip: a[:, 0].copy(), knee: KNEE_FLEXION_SIGN[model] * a[:, 1]}


def _header_lines(comments) -> list:
    lines = []
    for c in comments:
        c = str(c)
        if "\n" in c or "\r" in c or "=" in c.split(":", 1)[0] or c.strip() == "endheader":
            raise ValueError(f"a header comment must be one line with no '=' before a colon: {c!r}")
        lines.append(c)
    return lines


#: A cell of the storage files (NaN and infinities are written as ``NaN``).
_FMT = "%.10g"


def _check_time(t: np.ndarray) -> None:
    if t.ndim != 1 or len(t) < 1 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError("time_s must be finite and strictly increasing")


def write_mot(path, time_s, columns: dict, in_degrees: bool = True, comments=()) -> None:
    """Write an OpenSim storage file (``.mot``/``.sto`` version 1) of scalar columns.

    Parameters
    ----------
    path : path
    time_s : array (N,)
        Seconds, strictly increasing.
    columns : dict
        ``name -> (N,)`` values; NaN is written as ``NaN``.
    in_degrees : bool
        ``inDegrees=yes`` (angles in degrees) or ``no``.
    comments : sequence of str
        Header lines written before ``endheader`` (OpenSim keeps them as text).
    """
    path = Path(path)
    t = np.asarray(time_s, float)
    _check_time(t)
    names = [str(n) for n in columns]
    vals = [np.asarray(columns[n], float) for n in columns]
    if any(v.shape != t.shape for v in vals) or any(not n or any(c in n for c in "\t\n ") for n in names):
        raise ValueError("every column must be (N,) with a name without blanks")
    head = [path.name, "version=1", f"nRows={len(t)}", f"nColumns={len(names) + 1}",
            f"inDegrees={'yes' if in_degrees else 'no'}"] + _header_lines(comments) + ["endheader",
                                                                                     "\t".join(["time"] + names)]
    body = format_table(np.column_stack([t] + vals), _FMT, "\t", "NaN")
    atomic_write_text(path, "\n".join(head + body) + "\n")


def write_quaternion_sto(path, time_s, quaternions: dict, comments=()) -> None:
    """Write an OpenSense orientation table (``DataType=Quaternion``, ``version=3``).

    Parameters
    ----------
    path : path
    time_s : array (N,)
        Seconds, strictly increasing; ``DataRate`` is ``1 / median(diff(time_s))``.
    quaternions : dict
        ``sensor name -> (N, 4)`` unit quaternions ``[w, x, y, z]``; a NaN row is written
        as ``NaN,NaN,NaN,NaN``.
    comments : sequence of str
        Header lines before ``endheader``.
    """
    path = Path(path)
    t = np.asarray(time_s, float)
    _check_time(t)
    names = [str(n) for n in quaternions]
    qs = [np.asarray(quaternions[n], float) for n in names]
    if any(q.shape != (len(t), 4) for q in qs):
        raise ValueError(f"every quaternion column must be (N, 4) for N = {len(t)}")
    rate = 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    head = [f"DataRate={rate:.6f}", "DataType=Quaternion", "version=3", "OpenSimVersion=4.5"] + \
        _header_lines(comments) + ["endheader", "\t".join(["time"] + names)]
    seps = ["\t"] + [",", ",", ",", "\t"] * len(qs)
    body = format_table(np.column_stack([t] + qs), _FMT, seps[:4 * len(qs)], "NaN")
    atomic_write_text(path, "\n".join(head + body) + "\n")


def _read_storage(path) -> tuple[dict, list, list, int]:
    """Header ``key=value`` pairs, the header's other lines, the column names, and the data lines' start."""
    path = Path(path)
    f = str(path)
    lines = _read_text(path).replace("\r\n", "\n").split("\n")
    try:
        end = next(i for i, s in enumerate(lines) if s.strip() == "endheader")
    except StopIteration:
        raise InputError(f, "", "not an OpenSim storage file: no 'endheader' line") from None
    meta, other = {}, []
    for s in lines[:end]:
        if "=" in s:
            k, v = s.split("=", 1)
            meta[k.strip()] = v.strip()
        else:
            other.append(s)
    if end + 1 >= len(lines):
        raise InputError(f, f"line {end + 2}", "expected the column names after 'endheader'")
    names = lines[end + 1].rstrip("\n").split("\t")
    if names[0] != "time":
        raise InputError(f, f"line {end + 2}", f"expected the first column to be 'time', got {names[0]!r}")
    return meta, other, names, end + 2


def _data_rows(path, lines_from: int, ncol: int):
    f = str(path)
    lines = _read_text(Path(path)).replace("\r\n", "\n").split("\n")[lines_from:]
    rows = []
    for i, s in enumerate(lines):
        if not s.strip():
            continue
        cells = s.split("\t")
        if len(cells) != ncol:
            raise InputError(f, f"line {lines_from + i + 1}", f"expected {ncol} tab-separated values, found {len(cells)}")
        rows.append((lines_from + i + 1, cells))
    if not rows:
        raise InputError(f, "", "no data rows")
    return rows


def read_mot(path) -> tuple[np.ndarray, dict, dict]:
    """Read an OpenSim storage file of scalar columns (``.mot``, ``.sto`` version 1).

    Returns
    -------
    time_s : ndarray (N,)
    columns : dict
        ``name -> (N,)`` values as written (degrees when ``inDegrees=yes``).
    header : dict
        The header's ``key=value`` pairs, and ``"comments"``: its other lines.
    """
    meta, other, names, start = _read_storage(path)
    rows = _data_rows(path, start, len(names))
    out = np.empty((len(rows), len(names)))
    for r, (lineno, cells) in enumerate(rows):
        for j, c in enumerate(cells):
            try:
                out[r, j] = float(c)
            except ValueError:
                raise InputError(str(path), f"line {lineno}, column {names[j]}",
                                 f"expected a number, got {c[:40]!r}") from None
    meta["comments"] = other
    return out[:, 0].copy(), {n: out[:, j + 1].copy() for j, n in enumerate(names[1:])}, meta


def read_quaternion_sto(path) -> tuple[np.ndarray, dict, dict]:
    """Read an OpenSense quaternion table; returns ``(time_s (N,), {name: (N, 4)}, header)``."""
    meta, other, names, start = _read_storage(path)
    if meta.get("DataType") != "Quaternion":
        raise InputError(str(path), "header", f"expected DataType=Quaternion, got {meta.get('DataType')!r}")
    rows = _data_rows(path, start, len(names))
    t = np.empty(len(rows))
    q = np.empty((len(names) - 1, len(rows), 4))
    for r, (lineno, cells) in enumerate(rows):
        try:
            t[r] = float(cells[0])
            for j, c in enumerate(cells[1:]):
                parts = c.split(",")
                if len(parts) != 4:
                    raise ValueError
                q[j, r] = [float(x) for x in parts]
        except ValueError:
            raise InputError(str(path), f"line {lineno}", "expected a time and 'w,x,y,z' quaternions") from None
    meta["comments"] = other
    return t, {n: q[j] for j, n in enumerate(names[1:])}, meta
