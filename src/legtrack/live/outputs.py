"""Live outputs: ``joints_live.csv`` appended as rows come, and an LSL outlet.

``joints_live.csv`` (:data:`LIVE_COLUMNS`): the joint centres (world NED, m) of
``joints_<mode>.csv``, then hip and knee flexion (deg), the segment orientations
``q_world_thigh``, ``q_world_shank`` and the row's flags (bits of
:data:`legtrack.live.ROW_FLAGS`). Rows are written whole (one ``write`` of complete lines),
flushed and ``fsync``-ed at least every ``flush_s`` seconds: a crash loses at most that
much, and the file is valid up to its last complete line (:func:`read_live_csv` reads it
so, dropping a partial last line).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.csvio import format_rows
from ..io.model import JOINT_COLUMNS, ORIENTATION_COLUMNS

__all__ = ["LIVE_COLUMNS", "LiveCsvWriter", "LslOutlet", "read_live_csv", "LSL_OUT_CHANNELS", "row_values"]

LIVE_COLUMNS = JOINT_COLUMNS + ("hip_flexion_deg", "knee_flexion_deg") + ORIENTATION_COLUMNS[1:] + ("flags",)
#: Channels of the ``--lsl-out`` stream (one sample per row, stamped with the row's time).
LSL_OUT_CHANNELS = LIVE_COLUMNS[1:]


def row_values(rows) -> np.ndarray:
    """``(N, len(LIVE_COLUMNS))`` values of :class:`~legtrack.live.LiveRow` objects."""
    if not rows:
        return np.zeros((0, len(LIVE_COLUMNS)))
    return np.array([np.concatenate([[r.time_s], r.p_world_joints_m.reshape(9), r.angles_deg, r.q_world_thigh,
                                     r.q_world_shank, [r.flags]]) for r in rows])


class LiveCsvWriter:
    """Append rows to ``path`` (created with its header; an existing file is replaced).

    Parameters
    ----------
    path : path
    flush_s : float, longest time between two flushes to disk, s.
    """

    def __init__(self, path, flush_s: float = 1.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w", encoding="utf-8", newline="\n")
        self._f.write(",".join(LIVE_COLUMNS) + "\n")
        self.flush_s = float(flush_s)
        self._last_flush = -np.inf
        self.n_rows = 0
        self.flush()

    def write(self, rows) -> None:
        if not rows:
            return
        self._f.write(format_rows(row_values(rows), int_columns=(len(LIVE_COLUMNS) - 1,)))
        self.n_rows += len(rows)
        if time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()

    def flush(self) -> None:
        self._f.flush()
        os.fsync(self._f.fileno())
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if not self._f.closed:
            self.flush()
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_live_csv(path) -> np.ndarray:
    """``joints_live.csv`` -> ``(N, len(LIVE_COLUMNS))`` array of its complete lines (a partial
    last line, the one a crash may leave, is dropped)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise InputError(str(path), "", f"cannot read the file ({e.strerror})") from None
    lines = text.split("\n")
    if not lines or lines[0] != ",".join(LIVE_COLUMNS):
        raise InputError(str(path), "line 1", f"expected the header {','.join(LIVE_COLUMNS)}")
    body = lines[1:-1]          # the text after the last newline is a partial line (or empty)
    out = np.empty((len(body), len(LIVE_COLUMNS)))
    for k, line in enumerate(body):
        cells = line.split(",")
        if len(cells) != len(LIVE_COLUMNS):
            raise InputError(str(path), f"line {k + 2}", f"expected {len(LIVE_COLUMNS)} values, got {len(cells)}")
        try:
            out[k] = [float(c) for c in cells]
        except ValueError:
            raise InputError(str(path), f"line {k + 2}", "expected numbers") from None
    return out


class LslOutlet:
    """An LSL outlet ``name`` (type ``"Mocap"``, :data:`LSL_OUT_CHANNELS`, float64, irregular
    rate): one sample per row, stamped with the row's time on the LSL clock."""

    def __init__(self, name: str, source_id: str = "legtrack-live"):
        import pylsl
        info = pylsl.StreamInfo(name, "Mocap", len(LSL_OUT_CHANNELS), pylsl.IRREGULAR_RATE, pylsl.cf_double64,
                                source_id)
        chans = info.desc().append_child("channels")
        for c in LSL_OUT_CHANNELS:
            unit = "m" if c.endswith("_m") else "deg" if c.endswith("_deg") else ""
            ch = chans.append_child("channel")
            ch.append_child_value("label", c)
            ch.append_child_value("unit", unit)
        self._pylsl = pylsl
        self.outlet = pylsl.StreamOutlet(info)

    def push(self, rows, to_lsl_s=lambda t: t) -> None:
        """Push rows; ``to_lsl_s(t)`` maps a row time to the LSL clock."""
        for v in row_values(rows):
            self.outlet.push_sample(v[1:].tolist(), to_lsl_s(float(v[0])))

    def close(self) -> None:
        self.outlet = None
