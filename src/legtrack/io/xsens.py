"""Xsens MT Manager text exports (``.txt``), read and written.

MT Manager writes one file per device: optional ``//`` comment lines (update rate, device
id, firmware, coordinate system; any number of them), one header line of column names,
then one row per packet. The delimiter is a tab, a comma, a semicolon or a space (as the
header line uses); empty fields and ``NaN`` are missing values. The columns read here:

============================  ==========================================================
``PacketCounter``             16-bit packet counter (wraps at 65536; leading zeros allowed)
``SampleTimeFine``            32-bit sample time in 10 kHz ticks (wraps at 2**32); may be empty
``Acc_X``, ``Acc_Y``, ``Acc_Z``   specific force, m/s^2 (reads +g along "up" at rest)
``Gyr_X``, ``Gyr_Y``, ``Gyr_Z``   rate of turn, rad/s
``Mag_X``, ``Mag_Y``, ``Mag_Z``   magnetic field in MT Manager's normalised units (1 = the
                              local field's magnitude at the magnetic field mapping)
``Quat_q0..q3``, ``Mat[r][c]``,   on-board orientation of the sensor in the export's
``Roll``, ``Pitch``, ``Yaw``      coordinate system (``// Coordinate system:``, ENU by default)
============================  ==========================================================

MT Manager writes the rate of turn in rad/s. An export that says otherwise, in a ``//``
line about the gyroscope (``// Gyr unit: deg/s``, ``// Angular velocity in dps``) or in the
column names (``Gyr_X (deg/s)``, ``Gyr_X[rad/s]``), is read in the unit it states (see
:attr:`XsensExport.gyr_unit`); :mod:`legtrack.io.gyro_units` checks the values either way.

Other columns (UTC time, free acceleration, status words...) are skipped. Nothing here
re-times samples: the time of a packet comes from ``SampleTimeFine`` when every packet has
one, else from the unwrapped ``PacketCounter`` and the update rate, so lost packets are
time gaps.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..rotations import matrix_to_quat, quat_from_axis_angle, quat_mul, quat_positive, quat_to_matrix
from .csvio import _read_text, atomic_write_text

#: Counter and clock ranges of MT Manager exports.
PACKET_COUNTER_WRAP = 1 << 16
SAMPLE_TIME_FINE_WRAP = 1 << 32
SAMPLE_TIME_FINE_HZ = 10_000.0

ACC_COLUMNS = ("Acc_X", "Acc_Y", "Acc_Z")
GYR_COLUMNS = ("Gyr_X", "Gyr_Y", "Gyr_Z")
MAG_COLUMNS = ("Mag_X", "Mag_Y", "Mag_Z")
QUAT_COLUMNS = ("Quat_q0", "Quat_q1", "Quat_q2", "Quat_q3")
MAT_COLUMNS = tuple(f"Mat[{r}][{c}]" for c in (1, 2, 3) for r in (1, 2, 3))   # the order MT Manager writes
EULER_COLUMNS = ("Roll", "Pitch", "Yaw")

#: ``R_ned_frame`` for the coordinate systems MT Manager exports in.
_TO_NED = {"ENU": np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]),
           "NED": np.eye(3),
           "NWU": np.diag([1.0, -1.0, -1.0])}

_DELIMITERS = (("\t", "tab"), (";", "semicolon"), (",", "comma"), (" ", "space"))
#: A unit written after a column name: ``Gyr_X (deg/s)``, ``Gyr_X[rad/s]``.
_COLUMN_UNIT = re.compile(r"^(\w+?)\s*[\(\[]\s*([^\)\]]*?)\s*[\)\]]$")
#: A ``//`` line about the gyroscope, and the unit words it may hold.
_GYR_WORDS = re.compile(r"gyr|angular (?:velocity|rate)|rate of turn|rateofturn", re.I)
_UNIT_WORDS = (("deg/s", re.compile(r"deg(?:rees?)?\s*/\s*s(?:ec)?\b|\bdps\b|°\s*/\s*s|degrees? per second", re.I)),
               ("rad/s", re.compile(r"rad(?:ians?)?\s*/\s*s(?:ec)?\b|radians? per second", re.I)))
_DEVICE_IN_NAME = re.compile(r"_([0-9A-Fa-f]{8})$")


@dataclass(frozen=True)
class XsensExport:
    """One MT Manager export, as read (raw units, no session clock yet).

    Attributes
    ----------
    path : Path
    device_id : str or None
        ``// DeviceId:`` from the header, else the 8 hex digits ending the file name.
    header : dict
        ``//`` lines of the form ``key: value`` (stripped).
    update_rate_hz : float or None
        ``// Update Rate: 100.0Hz`` when present.
    coordinate_system : str
        ``ENU`` (MT Manager's default), ``NED`` or ``NWU``: the frame of the orientation columns.
    delimiter : str
        ``"tab"``, ``"comma"``, ``"semicolon"`` or ``"space"``.
    columns : tuple of str
        The header's column names.
    line : ndarray (N,) int
        File line (1-based) of each row.
    packet_counter : ndarray (N,) int64 or None
        Unwrapped packet counter (first row as written, then counting on past 65535).
    sample_time_fine : ndarray (N,) int64 or None
        Unwrapped ``SampleTimeFine`` ticks (10 kHz), ``None`` unless every row has one.
    acc_m_s2, gyr_rad_s, mag_norm : ndarray (N, 3) or None
        Missing values are NaN; ``None`` when the file has no such columns.
    q_frame_sensor : ndarray (N, 4) or None
        On-board orientation (sensor to ``coordinate_system``), from the quaternion, the
        matrix or the Euler angles (the first present, in that order); NaN where missing.
    orientation_source : str or None
        ``"quaternion"``, ``"matrix"`` or ``"euler"``.
    coordinate_system_stated : bool
        The header names the coordinate system (else ENU is assumed: see
        :func:`onboard_frame_errors_deg` to check it).
    gyr_unit : str or None
        The unit the file states for the gyroscope (``"rad/s"`` or ``"deg/s"``), None when it
        states none (MT Manager's rad/s). ``gyr_rad_s`` is converted to rad/s from it.
    gyr_unit_where : str
        Where it is stated (``"line 4"``), empty when not.
    """

    path: Path
    device_id: str | None
    header: dict
    update_rate_hz: float | None
    coordinate_system: str
    delimiter: str
    columns: tuple
    line: np.ndarray
    packet_counter: np.ndarray | None
    sample_time_fine: np.ndarray | None
    acc_m_s2: np.ndarray | None
    gyr_rad_s: np.ndarray | None
    mag_norm: np.ndarray | None
    q_frame_sensor: np.ndarray | None = None
    orientation_source: str | None = None
    skipped_columns: tuple = field(default=())
    gyr_unit: str | None = None
    gyr_unit_where: str = ""
    coordinate_system_stated: bool = True

    def __len__(self) -> int:
        return int(self.line.shape[0])

    def q_ned_sensor(self) -> np.ndarray | None:
        """The on-board orientation mapped to NED (``(N, 4)``), or ``None``."""
        if self.q_frame_sensor is None:
            return None
        q_ned_frame = matrix_to_quat(_TO_NED[self.coordinate_system])
        return quat_positive(quat_mul(q_ned_frame, self.q_frame_sensor))


def _parse_header(f: str, lines: list[str]):
    header: dict = {}
    i = 0
    while i < len(lines) and lines[i].lstrip().startswith("//"):
        body = lines[i].lstrip()[2:].strip()
        if ":" in body:
            k, v = body.split(":", 1)
            if v.strip():
                header[k.strip()] = v.strip()
        i += 1
    return header, i


def _rate(f: str, header: dict, lineno_of) -> float | None:
    text = header.get("Update Rate")
    if text is None:
        return None
    m = re.fullmatch(r"([0-9]*\.?[0-9]+)\s*(Hz)?", text, re.I)
    if not m or float(m.group(1)) <= 0:
        raise InputError(f, lineno_of("Update Rate"), f"expected an update rate like '100.0Hz', got {text!r}")
    return float(m.group(1))


def _unit_in(text: str) -> str | None:
    found = {u for u, rx in _UNIT_WORDS if rx.search(text)}
    return found.pop() if len(found) == 1 else None


def _declared_gyr_unit(f: str, lines: list, h: int, cols: list) -> tuple:
    """``(unit or None, where, cols with the units dropped from the Gyr names)``.

    Raises
    ------
    InputError
        A unit after a Gyr column that is neither rad/s nor deg/s, the Gyr columns or the
        header lines stating different units.
    """
    found = []
    for k in range(h):
        body = lines[k].lstrip()[2:]
        if _GYR_WORDS.search(body):
            u = _unit_in(body)
            if u:
                found.append((u, f"line {k + 1}"))
    out = list(cols)
    for j, c in enumerate(cols):
        m = _COLUMN_UNIT.match(c)
        if m and m.group(1) in GYR_COLUMNS:
            u = _unit_in(m.group(2))
            if u is None:
                raise InputError(f, f"line {h + 1}, column {c}", f"unit {m.group(2)!r}: expected rad/s or deg/s")
            out[j] = m.group(1)
            found.append((u, f"line {h + 1}, column {c}"))
    units = {u for u, _ in found}
    if len(units) > 1:
        raise InputError(f, found[0][1], "the gyroscope's unit is stated as both rad/s and deg/s ("
                         + ", ".join(f"{u} at {w}" for u, w in found) + ")")
    return (found[0][0], found[0][1], out) if found else (None, "", out)


def _delimiter(line: str):
    for ch, name in _DELIMITERS:
        if ch in line:
            return ch, name
    return " ", "space"


def _number(s: str) -> float:
    s = s.strip()
    if s == "" or s.lower() == "nan":
        return math.nan
    return float(s)


def unwrap_counter(values: np.ndarray, wrap: int) -> np.ndarray:
    """Unwrap a counter that restarts at 0 after ``wrap - 1``: ``(N,)`` int64, first value kept.

    Each step is taken modulo ``wrap`` (so a step from 65535 to 2 is 3); a step of 0 is a
    repeated value and is left as such for the caller to report.
    """
    v = np.asarray(values, np.int64)
    if v.size == 0:
        return v.copy()
    steps = np.mod(np.diff(v), wrap)
    return np.concatenate([v[:1], v[0] + np.cumsum(steps)])


def _euler_to_quat(rpy_deg: np.ndarray) -> np.ndarray:
    """Xsens Euler angles (roll about x, pitch about y, yaw about z; ``R = Rz Ry Rx``), degrees."""
    r = np.radians(rpy_deg)
    qx = quat_from_axis_angle([1.0, 0.0, 0.0], r[:, 0])
    qy = quat_from_axis_angle([0.0, 1.0, 0.0], r[:, 1])
    qz = quat_from_axis_angle([0.0, 0.0, 1.0], r[:, 2])
    return quat_mul(qz, quat_mul(qy, qx))


def _counter(f: str, name: str, v: np.ndarray, wrap: int, lineno: np.ndarray, what: str) -> np.ndarray:
    """A wrapping counter column checked (whole numbers in 0..wrap-1, none repeated) and unwrapped."""
    bad = np.flatnonzero(~np.isfinite(v) | (v != np.round(v)) | (v < 0) | (v >= wrap))
    if bad.size:
        i = bad[0]
        got = "an empty field" if not np.isfinite(v[i]) else f"{v[i]:.9g}"
        raise InputError(f, f"line {lineno[i]}, column {name}", f"expected {what} 0..{wrap - 1}, got {got}")
    u = unwrap_counter(v.astype(np.int64), wrap)
    rep = np.flatnonzero(np.diff(u) == 0)
    if rep.size:
        i = rep[0] + 1
        raise InputError(f, f"line {lineno[i]}, column {name}",
                         f"{int(v[i])} repeated from line {lineno[i - 1]}: expected one row per sample")
    return u


def read_xsens_txt(path) -> XsensExport:
    """Read one MT Manager ``.txt`` export.

    Parameters
    ----------
    path : path

    Returns
    -------
    XsensExport

    Raises
    ------
    InputError
        Not text, no header line, no ``PacketCounter`` column, a row with more values than
        the header, a value that is not a number (with its line and column), a repeated
        packet counter or ``SampleTimeFine``, an unknown coordinate system.
    """
    path = Path(path)
    f = str(path)
    text = _read_text(path).replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    while lines and lines[-1].strip() == "":
        lines.pop()
    header, h = _parse_header(f, lines)

    def where_key(key):
        for k, ln in enumerate(lines[:h]):
            if key in ln:
                return f"line {k + 1}"
        return ""

    rate = _rate(f, header, where_key)
    if h >= len(lines):
        raise InputError(f, "", "no column header: expected a line of column names (PacketCounter, Acc_X, ...) "
                                "after the '//' lines of an MT Manager export")
    ch, dname = _delimiter(lines[h])
    cols = [c.strip() for c in lines[h].split(ch)]
    while cols and cols[-1] == "":
        cols.pop()
    gyr_unit, gyr_where, cols = _declared_gyr_unit(f, lines, h, cols)
    where_h = f"line {h + 1}"
    if "PacketCounter" not in cols:
        raise InputError(f, where_h, "no PacketCounter column: expected an MT Manager export "
                                     f"(found columns {', '.join(cols[:8])}{', ...' if len(cols) > 8 else ''})")
    dup = sorted({c for c in cols if cols.count(c) > 1 and c})
    if dup:
        raise InputError(f, where_h, f"duplicate column(s) {', '.join(dup)}")
    coord = header.get("Coordinate system", "ENU").strip().upper()
    if coord not in _TO_NED:
        raise InputError(f, where_key("Coordinate system"),
                         f"unknown coordinate system {coord!r}: expected ENU, NED or NWU")
    want = {"PacketCounter", "SampleTimeFine", *ACC_COLUMNS, *GYR_COLUMNS, *MAG_COLUMNS, *QUAT_COLUMNS,
            *MAT_COLUMNS, *EULER_COLUMNS}
    use = [j for j, c in enumerate(cols) if c in want]
    body = lines[h + 1:]
    n = len(body)
    if n == 0:
        raise InputError(f, "", "no data rows after the column header")
    data = np.full((n, len(use)), np.nan)
    lineno = np.arange(n) + h + 2
    for i, ln in enumerate(body):
        cells = ln.split(ch)
        if len(cells) > len(cols):
            extra = cells[len(cols):]
            if any(c.strip() for c in extra):
                raise InputError(f, f"line {lineno[i]}",
                                 f"{len(cells)} {dname}-separated values but the header (line {h + 1}) names "
                                 f"{len(cols)} columns")
        for k, j in enumerate(use):
            if j >= len(cells):
                break
            try:
                data[i, k] = _number(cells[j])
            except ValueError:
                raise InputError(f, f"line {lineno[i]}, column {cols[j]}",
                                 f"expected a number, got {cells[j].strip()[:40]!r}") from None
    col = {cols[j]: data[:, k] for k, j in enumerate(use)}
    skipped = tuple(c for c in cols if c and c not in want)

    pc = _counter(f, "PacketCounter", col["PacketCounter"], PACKET_COUNTER_WRAP, lineno, "a packet counter")
    stf = None
    if "SampleTimeFine" in col:
        s = col["SampleTimeFine"]
        fin = np.isfinite(s)
        if fin.all():
            stf = _counter(f, "SampleTimeFine", s, SAMPLE_TIME_FINE_WRAP, lineno, "10 kHz ticks")
        elif fin.any():
            i = int(np.flatnonzero(~fin)[0])
            raise InputError(f, f"line {lineno[i]}, column SampleTimeFine",
                             "empty sample time while other rows have one: expected it in every row or in none")

    def triple(names):
        if not all(c in col for c in names):
            present = [c for c in names if c in col]
            if present:
                raise InputError(f, where_h, f"column(s) {', '.join(c for c in names if c not in col)} missing "
                                             f"beside {', '.join(present)}")
            return None
        return np.column_stack([col[c] for c in names])

    acc, gyr, mag = triple(ACC_COLUMNS), triple(GYR_COLUMNS), triple(MAG_COLUMNS)
    if gyr is not None and gyr_unit == "deg/s":
        gyr = np.radians(gyr)
    q, source = None, None
    if all(c in col for c in QUAT_COLUMNS):
        q, source = np.column_stack([col[c] for c in QUAT_COLUMNS]), "quaternion"
    elif all(c in col for c in MAT_COLUMNS):
        R = np.stack([np.column_stack([col[f"Mat[{r}][{c}]"] for c in (1, 2, 3)]) for r in (1, 2, 3)], axis=1)
        ok = np.isfinite(R).all(axis=(1, 2))
        q = np.full((n, 4), np.nan)
        if ok.any():
            q[ok] = matrix_to_quat(R[ok])
        source = "matrix"
    elif all(c in col for c in EULER_COLUMNS):
        e = np.column_stack([col[c] for c in EULER_COLUMNS])
        ok = np.isfinite(e).all(axis=1)
        q = np.full((n, 4), np.nan)
        if ok.any():
            q[ok] = _euler_to_quat(e[ok])
        source = "euler"
    if q is not None:
        norm = np.linalg.norm(q, axis=1)
        ok = np.isfinite(norm) & (norm > 0.5)
        q = np.where(ok[:, None], q / np.where(ok, norm, 1.0)[:, None], np.nan)
    dev = header.get("DeviceId")
    if dev is None:
        m = _DEVICE_IN_NAME.search(path.stem)
        dev = m.group(1).upper() if m else None
    return XsensExport(path=path, device_id=dev, header=header, update_rate_hz=rate, coordinate_system=coord,
                       delimiter=dname, columns=tuple(cols), line=lineno, packet_counter=pc, sample_time_fine=stf,
                       acc_m_s2=acc, gyr_rad_s=gyr, mag_norm=mag, q_frame_sensor=q, orientation_source=source,
                       skipped_columns=skipped, gyr_unit=gyr_unit, gyr_unit_where=gyr_where,
                       coordinate_system_stated="Coordinate system" in header)


def onboard_frame_errors_deg(export: XsensExport, gravity_m_s2: float = 9.81, tol_m_s2: float = 0.3) -> dict | None:
    """How well the on-board orientation, read in each coordinate system, fits the sensor's own gravity and field.

    For samples where ``| |acc| - g |`` is below ``tol_m_s2`` (about still), the orientation
    mapped to NED predicts "up" and magnetic north in the sensor frame; the accelerometer
    measures up, the magnetometer's part perpendicular to it points north. An export whose
    header does not name its coordinate system (older MT Manager versions wrote NWU, newer
    ones ENU) is thereby read in the right one.

    Returns
    -------
    dict or None
        ``"ENU"/"NED"/"NWU" -> (tilt error, heading error)``, medians in degrees; None without
        orientation, magnetometer or 10 still samples.
    """
    x = export
    if x.q_frame_sensor is None or x.mag_norm is None or x.acc_m_s2 is None:
        return None
    a, m, q = x.acc_m_s2, x.mag_norm, x.q_frame_sensor
    ok = np.isfinite(a).all(1) & np.isfinite(m).all(1) & np.isfinite(q).all(1)
    ok &= np.abs(np.linalg.norm(np.where(ok[:, None], a, 0.0), axis=1) - gravity_m_s2) < tol_m_s2
    if ok.sum() < 10:
        return None
    a, m, q = a[ok], m[ok], q[ok]
    up = a / np.linalg.norm(a, axis=1, keepdims=True)
    mh = m - np.sum(m * up, axis=1, keepdims=True) * up
    mh /= np.maximum(np.linalg.norm(mh, axis=1, keepdims=True), 1e-12)
    out = {}
    for name, R_ned_frame in _TO_NED.items():
        q_ned = quat_mul(matrix_to_quat(R_ned_frame), q)
        R = quat_to_matrix(q_ned)                                # sensor -> NED
        up_pred = R[:, 2, :] * -1.0                              # R^T [0, 0, -1]
        north = R[:, 0, :]                                       # R^T [1, 0, 0]
        nh = north - np.sum(north * up, axis=1, keepdims=True) * up
        nh /= np.maximum(np.linalg.norm(nh, axis=1, keepdims=True), 1e-12)
        tilt = np.degrees(np.arccos(np.clip(np.sum(up_pred * up, axis=1), -1, 1)))
        head = np.degrees(np.arccos(np.clip(np.sum(nh * mh, axis=1), -1, 1)))
        out[name] = (float(np.median(tilt)), float(np.median(head)))
    return out


def write_xsens_txt(path, packet_counter, acc_m_s2, gyr_rad_s, mag_norm=None, sample_time_fine=None,
                    update_rate_hz: float | None = None, device_id: str | None = None,
                    delimiter: str = "\t", extra_header: tuple = (), gyr_unit: str = "rad/s") -> None:
    """Write an export in MT Manager's layout (for tests and the simulator's vendor export).

    Parameters
    ----------
    path : path
    packet_counter : array (N,) int
        Written modulo 65536 with five digits (leading zeros), as MT Manager does.
    acc_m_s2, gyr_rad_s : array (N, 3)
    mag_norm : array (N, 3), optional
        Normalised units (field / local field magnitude).
    sample_time_fine : array (N,) int, optional
        10 kHz ticks, written modulo 2**32; the column is written empty when ``None``.
    update_rate_hz : float, optional
        Written as ``// Update Rate: ...Hz``.
    device_id : str, optional
    delimiter : str
        Tab (default), ``,``, ``;`` or space.
    extra_header : sequence of str
        Further ``//`` lines (without the ``//``).
    gyr_unit : str
        ``"rad/s"`` (MT Manager's) or ``"deg/s"``: the unit the Gyr columns are written in
        (converted from ``gyr_rad_s``; nothing in the file says so unless ``extra_header`` does).

    NaN values are written as empty fields.
    """
    pc = np.mod(np.asarray(packet_counter, np.int64), PACKET_COUNTER_WRAP)
    n = len(pc)
    head = ["// Start Time: Unknown"]
    if update_rate_hz is not None:
        head.append(f"// Update Rate: {update_rate_hz:.1f}Hz")
    head.append("// Filter Profile: human (46.1)")
    if device_id is not None:
        head.append(f"// DeviceId: {device_id}")
    head += [f"// {x}" for x in extra_header]
    cols = ["PacketCounter", "SampleTimeFine", *ACC_COLUMNS, *GYR_COLUMNS]
    gyr = np.asarray(gyr_rad_s, float)
    blocks = [np.asarray(acc_m_s2, float), {"rad/s": gyr, "deg/s": np.degrees(gyr)}[gyr_unit]]
    if mag_norm is not None:
        cols += list(MAG_COLUMNS)
        blocks.append(np.asarray(mag_norm, float))
    vals = np.column_stack(blocks)
    stf = None if sample_time_fine is None else np.mod(np.asarray(sample_time_fine, np.int64), SAMPLE_TIME_FINE_WRAP)
    rows = [delimiter.join(cols)]
    for i in range(n):
        cells = [f"{pc[i]:05d}", "" if stf is None else str(int(stf[i]))]
        cells += ["" if not np.isfinite(x) else f"{x:.6f}" for x in vals[i]]
        rows.append(delimiter.join(cells))
    atomic_write_text(path, "\n".join(head + rows) + "\n")
