"""Optical reference readers and writers: ``.csv`` (the spec's columns), ``.c3d``, ``.trc``.

All return :class:`~legtrack.io.model.Reference` in metres, in the reference frame.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from .c3d import read_c3d, write_c3d
from .csvio import check_time_column, read_numeric_csv, write_numeric_csv
from .model import JOINT_COLUMNS, JOINTS, Reference
from .trc import read_trc, write_trc


def read_reference(path) -> Reference:
    """Read a reference file, format from the suffix (``.csv``, ``.c3d``, ``.trc``).

    Times must be finite and strictly increasing; points are NaN where lost.

    Raises
    ------
    InputError
        Unknown suffix, or any problem of the file (naming its place).
    """
    path = Path(path)
    suf = path.suffix.lower()
    if suf == ".csv":
        a = read_numeric_csv(path, JOINT_COLUMNS, allow_empty=JOINT_COLUMNS[1:])
        check_time_column(path, a[:, 0])
        return Reference(np.ascontiguousarray(a[:, 0]), np.ascontiguousarray(a[:, 1:].reshape(-1, 3, 3)))
    if suf == ".c3d":
        return read_c3d(path)
    if suf == ".trc":
        return read_trc(path)
    raise InputError(str(path), "", f"unknown reference format {suf!r}: expected .csv, .c3d or .trc")


def write_reference(path, ref: Reference) -> None:
    """Write a reference file, format from the suffix."""
    path = Path(path)
    suf = path.suffix.lower()
    if suf == ".csv":
        data = np.column_stack([ref.time_s, ref.points_m.reshape(-1, 9)])
        write_numeric_csv(path, JOINT_COLUMNS, data, empty_nan=True)
    elif suf == ".c3d":
        write_c3d(path, ref)
    elif suf == ".trc":
        write_trc(path, ref.time_s, ref.points_m, JOINTS)
    else:
        raise InputError(str(path), "", f"unknown reference format {suf!r}: expected .csv, .c3d or .trc")
