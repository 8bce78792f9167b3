"""A lab's optical reference: marker files (C3D, TRC, Vicon Nexus CSV, Qualisys TSV) and the label map to joints.

A lab's file names its own markers (``RHJC``, ``RKNE``, ``RKNM``...). A *label map* says
which of them is each joint centre, or which two (or more) markers a joint centre is the
mean of::

    hip=RHJC,knee=RKNE+RKNM,ankle=RANK+RMED

Readers return ``(time_s (N,), {label: (N, 3) metres}, rate_hz, unit)`` in the lab's own
frame (the reference frame; Vicon and Qualisys are z up, OpenSim files y up: the
orientation in the world is ``q_world_reference`` in ``session.toml``).

Vicon Nexus CSV export (the "Trajectories" section, one of several sections separated by
blank lines)::

    Trajectories
    100                                   <- frame rate, Hz
    ,,Subject:RHJC,,,Subject:RKNE,,,...   <- one label over each X column
    Frame,Sub Frame,X,Y,Z,X,Y,Z,...
    ,,mm,mm,mm,mm,mm,mm,...               <- units
    1,0,123.4,-56.7,890.1,...             <- empty cells: the point was not seen

Frame ``k`` is at ``(k - 1) / rate`` seconds on the optical system's clock.

Qualisys Track Manager (QTM) 3D TSV export (tab-separated, positions in mm)::

    NO_OF_FRAMES      2000                <- header lines: KEY<TAB>value(s)
    NO_OF_CAMERAS     8
    NO_OF_MARKERS     3
    FREQUENCY         100                 <- frame rate, Hz
    NO_OF_ANALOG      0
    ANALOG_FREQUENCY  0
    DESCRIPTION       --
    TIME_STAMP        2024-03-01, 10:12:44.123   1234.5
    DATA_INCLUDED     3D
    EVENT             heel strike  57  0.560     <- zero or more
    MARKER_NAMES      RHJC  RKNE  RKNM
    TRAJECTORY_TYPES  Measured  Measured  Gap-filled   <- newer QTM
    Frame  Time  RHJC X  RHJC Y  RHJC Z  ...  <- column row: newer QTM, "include header"
    1      0.000 123.456 -56.789 890.123 ...

Without the column row the data start right after the header lines, with or without the
Frame and Time columns (older QTM versions). A lost marker is written as ``0.000`` in all
three coordinates (QTM's gap code), ``null`` or an empty cell: each reads as NaN.
Frame ``k`` is at ``(k - 1) / FREQUENCY`` seconds (row ``k`` when there is no Frame column).
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ..errors import InputError
from .csvio import _read_text, atomic_write_text
from . import c3d
from .model import JOINTS, Reference
from .trc import parse_marker_row, read_trc_points

UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
_LABEL = re.compile(r"^[A-Za-z0-9_.:\-]+$")


def parse_label_map(text: str) -> dict:
    """``"hip=RHJC,knee=RKNE+RKNM,ankle=RAJC"`` -> ``{"hip": ("RHJC",), "knee": ("RKNE", "RKNM"), ...}``.

    Raises
    ------
    ValueError
        A joint missing or named twice, an unknown joint, an empty label.
    """
    out: dict = {}
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            raise ValueError(f"expected joint=LABEL (or joint=LABEL1+LABEL2), got {part!r}")
        joint, labels = (s.strip() for s in part.split("=", 1))
        if joint not in JOINTS:
            raise ValueError(f"unknown joint {joint!r}: expected hip, knee, ankle")
        if joint in out:
            raise ValueError(f"joint {joint} named twice")
        names = tuple(s.strip() for s in labels.split("+"))
        if not names or any(not n or not _LABEL.match(n) for n in names):
            raise ValueError(f"{joint}: expected marker labels joined by '+', got {labels!r}")
        out[joint] = names
    missing = [j for j in JOINTS if j not in out]
    if missing:
        raise ValueError(f"no label for {', '.join(missing)}: expected hip=..,knee=..,ankle=..")
    return out


def format_label_map(label_map: dict) -> str:
    """The text form of a label map (inverse of :func:`parse_label_map`)."""
    return ",".join(f"{j}={'+'.join(label_map[j])}" for j in JOINTS)


def _strip_subject(label: str) -> str:
    return label.rsplit(":", 1)[-1].strip()


def read_nexus_csv(path) -> tuple[np.ndarray, dict, float, str]:
    """Read the "Trajectories" section of a Vicon Nexus CSV export.

    Returns
    -------
    time_s : ndarray (N,)
        ``(frame - 1) / rate`` (plus ``sub_frame / rate`` if sub-frames are non-zero).
    points_m : dict
        ``label -> (N, 3)`` metres (subject prefix dropped), NaN where empty.
    rate_hz : float
    unit : str
        The unit the file states (``mm``, ``cm`` or ``m``).

    Raises
    ------
    InputError
        No Trajectories section, a bad rate, labels or unit row, a row that is not numbers
        (line and column named), frames not increasing.
    """
    path = Path(path)
    f = str(path)
    lines = _read_text(path).replace("\r\n", "\n").replace("\r", "\n").split("\n")
    start = next((i for i, ln in enumerate(lines) if ln.strip().strip(",").strip() == "Trajectories"), None)
    if start is None:
        raise InputError(f, "", "no 'Trajectories' section: expected a Vicon Nexus CSV export "
                                "(File > Export > CSV with Trajectories ticked)")
    if start + 4 >= len(lines):
        raise InputError(f, f"line {start + 1}", "the Trajectories section ends before its four header lines "
                                                 "(rate, labels, Frame/Sub Frame/X/Y/Z, units)")
    rate_cell = lines[start + 1].split(",")[0].strip()
    try:
        rate = float(rate_cell)
    except ValueError:
        rate = math.nan
    if not math.isfinite(rate) or rate <= 0:
        raise InputError(f, f"line {start + 2}", f"expected the frame rate in Hz, got {rate_cell!r}")
    labels_row = [c.strip() for c in lines[start + 2].split(",")]
    head = [c.strip() for c in lines[start + 3].split(",")]
    units_row = [c.strip() for c in lines[start + 4].split(",")]
    if len(head) < 2 or head[0] != "Frame" or head[1] != "Sub Frame":
        raise InputError(f, f"line {start + 4}", "expected the row 'Frame,Sub Frame,X,Y,Z,...'")
    names = []
    for j in range(2, len(head), 3):
        if head[j:j + 3] != ["X", "Y", "Z"]:
            if all(h == "" for h in head[j:]):
                break
            raise InputError(f, f"line {start + 4}, column {j + 1}", f"expected X,Y,Z, got {','.join(head[j:j + 3])}")
        lab = labels_row[j] if j < len(labels_row) else ""
        if not lab:
            raise InputError(f, f"line {start + 3}, column {j + 1}", "expected a marker label above each X column")
        names.append(_strip_subject(lab))
    if not names:
        raise InputError(f, f"line {start + 4}", "no X,Y,Z columns: the Trajectories section holds no markers")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f, f"line {start + 3}", f"duplicate marker label(s) {', '.join(dup)}")
    used = {units_row[j] for j in range(2, 2 + 3 * len(names)) if j < len(units_row)}
    if len(used) != 1 or next(iter(used)) not in UNITS_M:
        raise InputError(f, f"line {start + 5}", f"expected one unit (mm, cm or m) under every X,Y,Z, got "
                                                 f"{', '.join(sorted(used)) or 'none'}")
    unit = next(iter(used))
    body = []
    for i in range(start + 5, len(lines)):
        if lines[i].strip().strip(",") == "":
            break
        body.append((i + 1, lines[i]))
    if not body:
        raise InputError(f, f"line {start + 6}", "no data rows in the Trajectories section")
    ncol = 2 + 3 * len(names)
    data = np.full((len(body), ncol), np.nan)
    for r, (lineno, ln) in enumerate(body):
        cells = ln.split(",")
        if len(cells) < 2:
            raise InputError(f, f"line {lineno}", "expected Frame,Sub Frame,X,Y,Z,...")
        parse_marker_row(f, lineno, cells[:ncol], head[:2], names, data[r])
    frame = data[:, 0]
    t = (frame - 1.0 + data[:, 1]) / rate
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise InputError(f, f"line {body[bad[0]][0]}, column Frame", "expected a finite frame number")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = bad[0] + 1
        raise InputError(f, f"line {body[i][0]}, column Frame",
                         f"frame {frame[i]:g} after {frame[i - 1]:g}: expected increasing frames")
    scale = UNITS_M[unit]
    pts = {}
    for k, n in enumerate(names):
        p = data[:, 2 + 3 * k:5 + 3 * k] * scale
        p[~np.isfinite(p).all(axis=1)] = np.nan
        pts[n] = np.ascontiguousarray(p)
    return np.ascontiguousarray(t), pts, rate, unit


def write_nexus_csv(path, time_s, points_m: dict, subject: str = "Subject", rate_hz: float | None = None,
                    digits: int = 5) -> None:
    """Write markers as a Vicon Nexus CSV export (Trajectories section, mm, empty where NaN).

    ``time_s`` must be evenly spaced from 0 (frame ``k`` at ``(k - 1) / rate``).
    """
    t = np.asarray(time_s, float)
    rate = float(rate_hz) if rate_hz else 1.0 / float(np.median(np.diff(t)))
    frames = np.round(t * rate).astype(int) + 1
    names = list(points_m)
    rows = ["Trajectories", f"{rate:g}",
            ",," + ",".join(f"{subject}:{n},," for n in names).rstrip(","),
            "Frame,Sub Frame," + ",".join("X,Y,Z" for _ in names),
            ",," + ",".join("mm,mm,mm" for _ in names)]
    block = np.concatenate([np.asarray(points_m[n], float) for n in names], axis=1) * 1e3
    for i in range(len(t)):
        vals = ["" if not np.isfinite(x) else f"{x:.{digits}f}" for x in block[i]]
        rows.append(f"{frames[i]},0," + ",".join(vals))
    # Nexus writes a Devices section before the Trajectories when there are analog devices.
    atomic_write_text(path, "\n".join(rows) + "\n")


_QTM_KEY = re.compile(r"^[A-Z][A-Z0-9_]*$")


def _tsv_cells(line: str) -> list:
    """A TSV line's cells, stripped, one trailing empty cell (a trailing tab) dropped."""
    cells = [c.strip() for c in line.split("\t")]
    if len(cells) > 1 and cells[-1] == "":
        cells.pop()
    return cells


def read_qualisys_tsv(path) -> tuple[np.ndarray, dict, float, str]:
    """Read a Qualisys Track Manager 3D TSV export (layout in the module docstring).

    Returns
    -------
    time_s : ndarray (N,)
        ``(frame - 1) / FREQUENCY``, or ``row / FREQUENCY`` when the file has no Frame column.
    points_m : dict
        ``label -> (N, 3)`` metres, NaN where the marker was lost (QTM's ``0, 0, 0``,
        ``null`` or an empty cell).
    rate_hz : float
        ``FREQUENCY``.
    unit : str
        ``"mm"`` (QTM's 3D export is always in millimetres).

    Raises
    ------
    InputError
        No ``MARKER_NAMES`` or ``FREQUENCY`` line, a non-3D export, ``NO_OF_MARKERS`` or
        ``NO_OF_FRAMES`` disagreeing with the names or the rows, duplicate names, a column row
        without a marker's ``X``/``Y``/``Z``, a row of the wrong width or with a cell that is
        not a number, frames not increasing, a Time that is not ``(Frame - 1) / FREQUENCY``;
        each naming the line (and column) and what was expected.
    """
    path = Path(path)
    f = str(path)
    lines = _read_text(path).replace("\r\n", "\n").replace("\r", "\n").split("\n")
    while lines and lines[-1].strip() == "":
        lines.pop()
    meta: dict = {}
    i = 0
    while i < len(lines):
        cells = _tsv_cells(lines[i])
        if not _QTM_KEY.match(cells[0]):
            break
        if cells[0] != "EVENT":
            if cells[0] in meta:
                raise InputError(f, f"line {i + 1}", f"{cells[0]} given twice (first on line {meta[cells[0]][0]})")
            meta[cells[0]] = (i + 1, cells[1:])
        i += 1
    if "MARKER_NAMES" not in meta:
        raise InputError(f, f"line {i + 1}" if i else "line 1", f"no MARKER_NAMES line in the {i} header line(s) "
                         f"before it: expected a Qualisys QTM 3D TSV export (header lines NO_OF_FRAMES, FREQUENCY, "
                         f"MARKER_NAMES, ...)")
    if "FREQUENCY" not in meta:
        raise InputError(f, "", "no FREQUENCY line: expected FREQUENCY<TAB>frame rate in Hz in the header")
    ln, vals = meta["FREQUENCY"]
    try:
        rate = float(vals[0]) if vals else math.nan
    except ValueError:
        rate = math.nan
    if not math.isfinite(rate) or rate <= 0:
        raise InputError(f, f"line {ln}", f"FREQUENCY: expected the frame rate in Hz, got {' '.join(vals)[:40]!r}")
    if "DATA_INCLUDED" in meta:
        ln, vals = meta["DATA_INCLUDED"]
        if vals != ["3D"]:
            raise InputError(f, f"line {ln}", f"DATA_INCLUDED {' '.join(vals)[:20]!r}: expected 3D (export the "
                                              f"3D data, File > Export > To TSV, 3D data)")
    ln_names, names = meta["MARKER_NAMES"]
    if not names or any(n == "" for n in names):
        raise InputError(f, f"line {ln_names}", "MARKER_NAMES: expected one non-empty name per marker")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f, f"line {ln_names}", f"duplicate marker name(s) {', '.join(dup)}")
    if "NO_OF_MARKERS" in meta:
        ln, vals = meta["NO_OF_MARKERS"]
        if vals != [str(len(names))]:
            raise InputError(f, f"line {ln}", f"NO_OF_MARKERS {' '.join(vals)[:20]!r}: expected {len(names)}, the "
                                              f"number of MARKER_NAMES (line {ln_names})")
    m = len(names)
    lead: list = []
    if i < len(lines) and _tsv_cells(lines[i])[0] == "Frame":
        head = _tsv_cells(lines[i])
        lead = ["Frame"] + (["Time"] if len(head) > 1 and head[1] == "Time" else [])
        pos = {c: j for j, c in enumerate(head)}
        cols = list(range(len(lead)))
        for n in names:
            for ax in "XYZ":
                if f"{n} {ax}" not in pos:
                    raise InputError(f, f"line {i + 1}", f"no column '{n} {ax}': expected Frame, Time, then "
                                                         f"'<marker> X', '<marker> Y', '<marker> Z' per marker")
                cols.append(pos[f"{n} {ax}"])
        width = len(head)
        i += 1
    else:
        first = [c.strip() for c in lines[i].split("\t")] if i < len(lines) else []
        if len(first) in (3 * m + 1, 3 * m + 3) and first[-1] == "":
            first.pop()                        # a trailing tab
        if len(first) == 3 * m + 2:
            lead = ["Frame", "Time"]
        elif len(first) != 3 * m:
            if not first:
                raise InputError(f, f"line {i + 1}", "no data rows after the header")
            raise InputError(f, f"line {i + 1}", f"{len(first)} columns: expected {3 * m} (X, Y, Z of the "
                                                 f"{m} MARKER_NAMES) or {3 * m + 2} (Frame, Time first)")
        width = len(first)
        cols = list(range(width))
    body = lines[i:]
    if not body:
        raise InputError(f, f"line {i + 1}", "no data rows after the header")
    if "NO_OF_FRAMES" in meta:
        ln, vals = meta["NO_OF_FRAMES"]
        if vals != [str(len(body))]:
            raise InputError(f, f"line {ln}", f"NO_OF_FRAMES {' '.join(vals)[:20]!r}, but {len(body)} data rows "
                                              f"follow (lines {i + 1}..{len(lines)}): is the export cut short?")
    data = np.full((len(body), len(cols)), np.nan)
    for r, line in enumerate(body):
        lineno = i + 1 + r
        cells = [c.strip() for c in line.split("\t")]
        if len(cells) == width + 1 and cells[-1] == "":
            cells.pop()                        # a trailing tab
        if len(cells) != width:
            n = len(cells) - (len(cells) > 1 and cells[-1] == "")
            raise InputError(f, f"line {lineno}", f"{n} columns: expected {width}")
        row = ["" if cells[c].lower() == "null" else cells[c] for c in cols]
        parse_marker_row(f, lineno, row, lead, names, data[r])
    if lead:
        frame = data[:, 0]
        if not np.all(frame == np.round(frame)):
            r = int(np.flatnonzero(frame != np.round(frame))[0])
            raise InputError(f, f"line {i + 1 + r}, column Frame", f"expected a whole frame number, got {frame[r]:g}")
        t = (frame - 1.0) / rate
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            r = int(bad[0]) + 1
            raise InputError(f, f"line {i + 1 + r}, column Frame",
                             f"frame {frame[r]:g} after {frame[r - 1]:g}: expected increasing frames")
        if len(lead) == 2:
            off = np.abs(data[:, 1] - t)
            bad = np.flatnonzero(~(off <= 0.5 / rate + 6e-4))
            if bad.size:
                r = int(bad[0])
                raise InputError(f, f"line {i + 1 + r}, column Time", f"Time {data[r, 1]:g} s at Frame {frame[r]:g}: "
                                                                      f"expected (Frame - 1) / FREQUENCY = {t[r]:.5f} s")
    else:
        t = np.arange(len(body)) / rate
    pts = {}
    for k, n in enumerate(names):
        p = data[:, len(lead) + 3 * k:len(lead) + 3 * k + 3] * 1e-3
        p[~np.isfinite(p).all(axis=1) | (p == 0.0).all(axis=1)] = np.nan
        pts[n] = np.ascontiguousarray(p)
    return np.ascontiguousarray(t), pts, rate, "mm"


def write_qualisys_tsv(path, time_s, points_m: dict, rate_hz: float | None = None, column_row: bool = True,
                       frame_time: bool = True, gap: str = "zero", digits: int = 3) -> None:
    """Write markers as a Qualisys QTM 3D TSV export (mm), the inverse of :func:`read_qualisys_tsv`.

    Parameters
    ----------
    time_s : (N,) s, evenly spaced at ``rate_hz``, starting at a whole frame (frame ``k`` at
        ``(k - 1) / rate``; from 0 when ``frame_time`` is False).
    points_m : dict ``label -> (N, 3)`` m, NaN = lost.
    rate_hz : float, default ``1 / median(diff(time_s))``.
    column_row : bool
        Write the ``Frame Time <marker> X ...`` row (newer QTM) and ``TRAJECTORY_TYPES``.
    frame_time : bool
        Write the Frame and Time columns (always True with ``column_row``).
    gap : str
        How a lost marker is written: ``"zero"`` (``0.000`` x3, QTM's code), ``"null"`` or ``"empty"``.
    digits : int
        Decimals of the mm values.
    """
    t = np.asarray(time_s, float)
    rate = float(rate_hz) if rate_hz else 1.0 / float(np.median(np.diff(t)))
    frames = np.round(t * rate).astype(int) + 1
    names = list(points_m)
    frame_time = frame_time or column_row
    gap_cell = {"zero": f"{0:.{digits}f}", "null": "null", "empty": ""}[gap]
    rows = [f"NO_OF_FRAMES\t{len(t)}", "NO_OF_CAMERAS\t8", f"NO_OF_MARKERS\t{len(names)}", f"FREQUENCY\t{rate:g}",
            "NO_OF_ANALOG\t0", "ANALOG_FREQUENCY\t0", "DESCRIPTION\t--",
            "TIME_STAMP\t2024-01-01, 12:00:00.000\t0.00000000", "DATA_INCLUDED\t3D",
            "MARKER_NAMES\t" + "\t".join(names)]
    if column_row:
        rows.append("TRAJECTORY_TYPES\t" + "\t".join("Measured" for _ in names))
        rows.append("Frame\tTime\t" + "\t".join(f"{n} {ax}" for n in names for ax in "XYZ"))
    block = np.concatenate([np.asarray(points_m[n], float) for n in names], axis=1) * 1e3
    for r in range(len(t)):
        vals = []
        for k in range(len(names)):
            xyz = block[r, 3 * k:3 * k + 3]
            vals += [gap_cell] * 3 if not np.isfinite(xyz).all() else [f"{x:.{digits}f}" for x in xyz]
        lead = [str(frames[r]), f"{(frames[r] - 1) / rate:.5f}"] if frame_time else []
        rows.append("\t".join(lead + vals))
    atomic_write_text(path, "\n".join(rows) + "\n")


def read_markers(path) -> tuple[np.ndarray, dict, float, str]:
    """Read a marker file by suffix: ``.c3d``, ``.trc``, Vicon Nexus ``.csv`` or Qualisys ``.tsv``.

    Returns ``(time_s, {label: (N, 3) m}, rate_hz, unit_stated)``.
    """
    path = Path(path)
    suf = path.suffix.lower()
    if suf == ".c3d":
        t, pts, rate = c3d.read_c3d_points(path)
        return t, pts, rate, "C3D POINT:UNITS"
    if suf == ".trc":
        t, pts, rate = read_trc_points(path)
        return t, {_strip_subject(k): v for k, v in pts.items()}, rate, "TRC Units"
    if suf == ".csv":
        return read_nexus_csv(path)
    if suf == ".tsv":
        return read_qualisys_tsv(path)
    raise InputError(str(path), "", f"unknown marker file type {suf!r}: expected .c3d, .trc, a Vicon Nexus .csv "
                                    f"or a Qualisys .tsv")


def joints_from_markers(path, time_s, points_m: dict, label_map: dict) -> Reference:
    """Joint centres from markers: each joint the mean of its labels (NaN if any is missing).

    Raises
    ------
    InputError
        A label of the map that the file does not hold (the labels it holds are listed).
    """
    missing = sorted({n for names in label_map.values() for n in names if n not in points_m})
    if missing:
        have = ", ".join(list(points_m)[:20]) + (", ..." if len(points_m) > 20 else "")
        raise InputError(str(path), "labels", f"no marker {', '.join(missing)} in the file (it holds {have})")
    joints = np.stack([np.mean([points_m[n] for n in label_map[j]], axis=0) for j in JOINTS], axis=1)
    return Reference(np.ascontiguousarray(np.asarray(time_s, float)), np.ascontiguousarray(joints))
