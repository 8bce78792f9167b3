"""OpenSim TRC marker files (tab-separated), read and written.

Layout (lines 1-5 are the header, data from line 6 or after one blank line)::

    PathFileType  4  (X/Y/Z)  name.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    100  100  500  3  mm  100  1  500
    Frame#  Time  hip  <tab>  <tab>  knee  ...
            X1  Y1  Z1  X2  Y2  Z2 ...

Units are ``mm``, ``cm`` or ``m`` and are converted to metres on reading; an empty or
``nan`` cell is a lost point (NaN).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import InputError
from .csvio import _read_text, atomic_write_text, check_time_column, format_table
from .model import JOINTS, Reference

UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
_HEADER_KEYS = ("DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units")


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.rstrip("\n").split("\t")]


def parse_marker_row(f: str, lineno: int, cells, lead, names, out_row: np.ndarray) -> None:
    """One row of a marker table into ``out_row``: the ``lead`` columns (frame, time: required),
    then X, Y, Z of each marker in ``names`` (an empty cell is a lost point, left NaN).

    Raises
    ------
    InputError
        An empty leading cell or a cell that is not a number, naming the line and the column.
    """
    for j, cell in enumerate(cells):
        s = cell.strip()
        if s == "":
            if j < len(lead):
                raise InputError(f, f"line {lineno}, column {lead[j]}", "empty cell: expected a number")
            continue
        try:
            out_row[j] = float(s)
        except ValueError:
            k = j - len(lead)
            col = lead[j] if k < 0 else f"{names[k // 3]} {'XYZ'[k % 3]}"
            raise InputError(f, f"line {lineno}, column {col}", f"expected a number, got {s[:40]!r}") from None


def read_trc_points(path) -> tuple[np.ndarray, dict, float]:
    """Read every marker of a TRC file.

    Returns
    -------
    time_s : ndarray (N,)
    points_m : dict
        ``name -> (N, 3)`` metres, NaN where missing.
    rate_hz : float
        ``DataRate`` from the header.
    """
    path = Path(path)
    f = str(path)
    lines = _read_text(path).replace("\r\n", "\n").replace("\r", "\n").split("\n")
    while lines and lines[-1].strip() == "":
        lines.pop()
    if len(lines) < 5:
        raise InputError(f, "", f"not a TRC file: {len(lines)} line(s), the header alone has 5")
    if not lines[0].startswith("PathFileType"):
        raise InputError(f, "line 1", "not a TRC file: expected it to start with 'PathFileType'")
    keys, vals = _cells(lines[1]), _cells(lines[2])
    if "\t" not in lines[1]:
        raise InputError(f, "line 2", "the header is not tab-separated (TRC files use tabs)")
    missing = [k for k in _HEADER_KEYS if k not in keys]
    if missing:
        raise InputError(f, "line 2", f"missing header field(s) {', '.join(missing)}")
    if len(vals) < len(keys):
        raise InputError(f, "line 3", f"expected {len(keys)} values under the header fields, found {len(vals)}")
    head = dict(zip(keys, vals))
    unit = head["Units"]
    if unit not in UNITS_M:
        raise InputError(f, "line 3, field Units", f"unknown units {unit!r}: expected one of {', '.join(UNITS_M)}")
    scale = UNITS_M[unit]
    try:
        rate = float(head["DataRate"])
        nmarkers = int(head["NumMarkers"])
        nframes = int(head["NumFrames"])
    except ValueError:
        raise InputError(f, "line 3", "expected numbers for DataRate, NumFrames and NumMarkers, got "
                                      f"{head['DataRate']!r}, {head['NumFrames']!r}, {head['NumMarkers']!r}") from None
    if not math.isfinite(rate) or rate <= 0:
        raise InputError(f, "line 3, field DataRate", f"expected a positive rate in Hz, got {head['DataRate']!r}")
    names_row = _cells(lines[3])
    if len(names_row) < 2 or names_row[0] != "Frame#" or names_row[1] != "Time":
        raise InputError(f, "line 4", "expected the marker-name row to start with 'Frame#<tab>Time'")
    names = [c for c in names_row[2:] if c]
    if len(names) != nmarkers:
        raise InputError(f, "line 4", f"the header says NumMarkers = {nmarkers} but {len(names)} names follow")
    if len(set(names)) != len(names):
        raise InputError(f, "line 4", "duplicate marker names")
    start = 5
    if start < len(lines) and lines[start].strip() == "":
        start += 1
    body = lines[start:]
    ncol = 2 + 3 * nmarkers
    out = np.full((len(body), ncol), np.nan)
    for i, line in enumerate(body):
        lineno = start + i + 1
        cells = _cells(line)
        while len(cells) > ncol and cells[-1] == "":
            cells.pop()
        if len(cells) > ncol or len(cells) < 2:
            raise InputError(f, f"line {lineno}", f"expected {ncol} tab-separated values, found {len(cells)}")
        parse_marker_row(f, lineno, cells, names_row[:2], names, out[i])
        if not math.isfinite(out[i, 1]):
            raise InputError(f, f"line {lineno}, column Time", f"expected a finite time, got {cells[1]!r}")
    if len(body) == 0:
        raise InputError(f, "", "no data rows")
    if nframes != len(body):
        raise InputError(f, "line 3, field NumFrames", f"the header says {nframes} frames, the file has {len(body)}")
    check_time_column(path, out[:, 1], line_of=lambda i: start + i + 1, column="Time")
    pts = {n: out[:, 2 + 3 * k: 5 + 3 * k] * scale for k, n in enumerate(names)}
    for p in pts.values():
        p[~np.isfinite(p).all(axis=1)] = np.nan
    return np.ascontiguousarray(out[:, 1]), pts, rate


def read_trc(path) -> Reference:
    """Read the points ``hip``, ``knee``, ``ankle`` of a TRC file as a :class:`Reference` (metres).

    Raises
    ------
    InputError
        Malformed header or rows, unknown units, or a missing point.
    """
    t, pts, _ = read_trc_points(path)
    missing = [j for j in JOINTS if j not in pts]
    if missing:
        raise InputError(str(path), "line 4", f"missing point(s) {', '.join(missing)}: expected markers named "
                                              f"hip, knee, ankle (found {', '.join(pts) or 'none'})")
    return Reference(t, np.ascontiguousarray(np.stack([pts[j] for j in JOINTS], axis=1)))


def write_trc(path, time_s, points_m, names=JOINTS, units: str = "m", missing: str = "", comment: str = "") -> None:
    """Write a TRC file.

    Parameters
    ----------
    path : path
    time_s : array (N,)
        Seconds, N >= 2, strictly increasing; ``DataRate`` is written as ``1 / median(diff(time_s))``.
    points_m : array (N, J, 3)
        Metres (converted to ``units``); NaN is written as empty cells.
    names : sequence of J str
    units : str
        ``"mm"``, ``"cm"`` or ``"m"``.
    missing : str
        What a NaN coordinate is written as: ``""`` (an empty cell) or ``"NaN"`` (what
        OpenSim's reader needs when the last marker of a row is missing).
    comment : str
        One line of free text appended to line 1 after a tab (readers ignore it).
    """
    if units not in UNITS_M:
        raise ValueError(f"units must be one of {', '.join(UNITS_M)}, got {units!r}")
    t = np.asarray(time_s, float)
    p = np.asarray(points_m, float)
    names = [str(n) for n in names]
    if p.ndim != 3 or p.shape != (len(t), len(names), 3):
        raise ValueError(f"points_m must be (N, {len(names)}, 3) for N = {len(t)}, got {p.shape}")
    if any(not n or "\t" in n for n in names):
        raise ValueError("marker names must be non-empty and contain no tabs")
    if "\t" in comment or "\n" in comment or "\r" in comment:
        raise ValueError("the TRC comment must be one line without tabs")
    if missing not in ("", "NaN"):
        raise ValueError(f"missing must be '' or 'NaN', got {missing!r}")
    if len(t) < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("a TRC file needs at least two samples at strictly increasing times (for DataRate)")
    rate = 1.0 / float(np.median(np.diff(t)))
    path = Path(path)
    n, m = len(t), len(names)
    rows = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}" + (f"\t{comment}" if comment else ""),
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate:.9g}\t{rate:.9g}\t{n}\t{m}\t{units}\t{rate:.9g}\t1\t{n}",
        "Frame#\tTime\t" + "\t".join(f"{nm}\t\t" for nm in names).rstrip("\t"),
        "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(m)),
        "",
    ]
    q = (p / UNITS_M[units]).reshape(n, 3 * m)
    # the frame number, the time and the coordinates (a non-finite coordinate as `missing`)
    body = format_table(np.column_stack([np.arange(1, n + 1), t, q]), ["%d", "%.9g"] + ["%.9g"] * (3 * m), "\t",
                        [None, None] + [missing] * (3 * m))
    rows += body if m else [r + "\t" for r in body]
    atomic_write_text(path, "\n".join(rows) + "\n")
