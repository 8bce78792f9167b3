"""A lab's optical reference: marker files (C3D, TRC, Vicon Nexus CSV) and the label map to joints.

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


def read_markers(path) -> tuple[np.ndarray, dict, float, str]:
    """Read a marker file by suffix: ``.c3d``, ``.trc`` or Vicon Nexus ``.csv``.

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
    raise InputError(str(path), "", f"unknown marker file type {suf!r}: expected .c3d, .trc or a Vicon Nexus .csv")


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
