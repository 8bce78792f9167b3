"""Result files of a tracking run (spec, "Results"): ``joints_<mode>.csv``,
``orientations_<mode>.csv`` and (read only) ``fusion_flags_<mode>.csv``.

Joint centres in the world frame (NED, metres), ``nan`` where a mode has no estimate.
Writes are atomic: a reader sees the previous complete file or the new one.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .csvio import _read_text, check_time_column, read_numeric_csv, write_numeric_csv
from .model import JOINT_COLUMNS, ORIENTATION_COLUMNS


def write_joints_csv(path, time_s: np.ndarray, p_world_joints_m: np.ndarray) -> None:
    """Write ``time_s`` (N,) and joint centres ``(N, 3, 3)`` [hip, knee, ankle] x [x, y, z] (m, world)."""
    p = np.asarray(p_world_joints_m, float)
    if p.shape != (len(time_s), 3, 3):
        raise ValueError(f"joints must be (N, 3, 3), got {p.shape}")
    write_numeric_csv(path, JOINT_COLUMNS, np.column_stack([time_s, p.reshape(-1, 9)]))


def read_joints_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``joints_<mode>.csv``; returns ``(time_s (N,), p_world_joints_m (N, 3, 3))``."""
    a = read_numeric_csv(path, JOINT_COLUMNS, allow_empty=JOINT_COLUMNS[1:])
    check_time_column(path, a[:, 0])
    return a[:, 0].copy(), a[:, 1:].reshape(-1, 3, 3).copy()


def write_orientations_csv(path, time_s: np.ndarray, q_world_thigh: np.ndarray, q_world_shank: np.ndarray) -> None:
    """Write ``orientations_<mode>.csv``: ``time_s`` (N,) and two ``(N, 4)`` quaternions segment -> world.

    Columns :data:`~legtrack.io.model.ORIENTATION_COLUMNS`; NaN rows are written as ``nan``.
    """
    t = np.asarray(time_s, float)
    qt, qs = np.asarray(q_world_thigh, float), np.asarray(q_world_shank, float)
    if qt.shape != (len(t), 4) or qs.shape != (len(t), 4):
        raise ValueError(f"quaternions must be (N, 4) for N = {len(t)}, got {qt.shape} and {qs.shape}")
    write_numeric_csv(path, ORIENTATION_COLUMNS, np.column_stack([t, qt, qs]))


def read_orientations_csv(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read ``orientations_<mode>.csv``: ``(time_s (N,), q_world_thigh (N, 4), q_world_shank (N, 4))``.

    Times must be finite and strictly increasing; empty cells and ``nan`` read as NaN.
    """
    a = read_numeric_csv(path, ORIENTATION_COLUMNS, allow_empty=ORIENTATION_COLUMNS[1:])
    check_time_column(path, a[:, 0])
    return a[:, 0].copy(), a[:, 1:5].copy(), a[:, 5:9].copy()


def read_flags_csv(path) -> dict:
    """Read a ``fusion_flags_<mode>.csv`` (``time_s``, ``flags``, one 0/1 column per flag, then
    the fusion mode's per-row columns, docs/session-format.md) whatever its flag columns.

    Returns
    -------
    dict
        column name -> (N,) float64 array, in the file's column order.

    Raises
    ------
    InputError
        Not a flags file (its header does not start with ``time_s,flags``), a bad cell, or
        times that do not increase.
    """
    first = _read_text(Path(path)).split("\n", 1)[0].strip()
    header = [h.strip() for h in first.split(",")]
    if header[:2] != ["time_s", "flags"]:
        raise InputError(str(path), "line 1", f"expected a header starting with time_s,flags, found {first[:80]!r}")
    a = read_numeric_csv(path, header)
    check_time_column(path, a[:, 0])
    return {h: a[:, k].copy() for k, h in enumerate(header)}
