"""C3D optical reference files (points ``hip``, ``knee``, ``ankle``), read and written with ezc3d.

Units follow ``POINT:UNITS`` (``mm``, ``cm`` or ``m``) and are converted to metres on
reading. Point labels may carry a subject prefix (``Subject:hip``, as Vicon Nexus writes). A point whose residual is negative (the C3D "invalid" flag) is NaN. Sample
``i`` is at ``(first_frame + i) / POINT:RATE`` seconds, ``first_frame`` counted from 0
(the header's 1-based first frame minus one).

ezc3d can crash the interpreter on some corrupt files, so :func:`read_c3d` first checks
the file's structure in Python (header, parameter records, data size) and reports any
inconsistency as an :class:`~legtrack.errors.InputError` before ezc3d sees the file.
"""
from __future__ import annotations

import contextlib
import math
import os
import struct
from pathlib import Path

import numpy as np

from ..errors import InputError
from .model import JOINTS, Reference

#: Unit strings accepted in ``POINT:UNITS`` and their size in metres.
UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}

_PROCESSORS = {84: "<", 85: "<", 86: ">"}  # Intel, DEC (16-bit words little-endian), MIPS (big-endian)


def _scale_is_float(raw4: bytes, proc: int) -> bool:
    """The sign of the header's scale factor: negative means float data (all processor formats)."""
    sign_byte = {84: raw4[3], 85: raw4[1], 86: raw4[0]}[proc]
    return bool(sign_byte & 0x80)


def check_c3d_structure(path, raw: bytes | None = None) -> dict:
    """Check a C3D file's structure without ezc3d; returns the header fields it read.

    Raises
    ------
    InputError
        Naming the header word, parameter record or data block that is inconsistent.
    """
    path = Path(path)
    f = str(path)
    if raw is None:
        try:
            raw = path.read_bytes()
        except OSError as ex:
            raise InputError(f, "", f"cannot read the file ({ex.strerror})") from None
    n = len(raw)
    if n < 512:
        raise InputError(f, "header", f"not a C3D file: {n} bytes, the header alone is 512")
    pblock, key = raw[0], raw[1]
    if key != 0x50:
        raise InputError(f, "header, byte 2", f"not a C3D file: expected the key 0x50, got 0x{key:02x}")
    if pblock < 2 or (pblock - 1) * 512 + 4 > n:
        raise InputError(f, "header, byte 1", f"parameter section at block {pblock} lies outside the {n}-byte file")
    p0 = (pblock - 1) * 512
    nblocks, proc = raw[p0 + 2], raw[p0 + 3]
    if proc not in _PROCESSORS:
        raise InputError(f, "parameter section, byte 4", f"unknown processor type {proc} (expected 84, 85 or 86)")
    e = _PROCESSORS[proc]
    npoints, nanalog, first, last = struct.unpack(e + "4H", raw[2:10])
    data_start = struct.unpack(e + "H", raw[16:18])[0]
    is_float = _scale_is_float(raw[12:16], proc)
    pend = p0 + 512 * max(nblocks, 1)
    if pend > n:
        raise InputError(f, "parameter section, byte 3", f"{nblocks} parameter blocks run past the end of the file")
    # Walk the parameter records: each must lie inside the parameter section.
    i = p0 + 4
    nrec = 0
    groups: set = set()
    while i + 2 <= pend:
        nchar = abs(struct.unpack("b", raw[i:i + 1])[0])
        if nchar == 0:
            break
        gid = struct.unpack("b", raw[i + 1:i + 2])[0]
        where = f"parameter record {nrec + 1} (byte {i})"
        j = i + 2 + nchar
        if j + 2 > pend:
            raise InputError(f, where, "the record's name runs past the parameter section")
        name = raw[i + 2:j]
        if not all(32 <= c < 127 for c in name):
            raise InputError(f, where, "the record's name is not printable text")
        offset = struct.unpack(e + "h", raw[j:j + 2])[0]
        if offset < 0 or (offset != 0 and (j + offset <= i or j + offset > pend)):
            raise InputError(f, where, f"invalid offset {offset} to the next parameter record")
        end = j + offset if offset else pend
        k = j + 2
        if gid > 0:  # a parameter: type, dimensions, data
            if k + 2 > end:
                raise InputError(f, where, "the parameter's type runs past its record")
            ptype, ndim = struct.unpack("bb", raw[k:k + 2])
            if ptype not in (-1, 1, 2, 4) or not 0 <= ndim <= 7:
                raise InputError(f, where, f"invalid parameter type {ptype} or dimension count {ndim}")
            if ptype == -1 and ndim == 0:
                raise InputError(f, where, f"the character parameter {name.decode()} has no dimensions")
            dims = raw[k + 2:k + 2 + ndim]
            k += 2 + ndim + abs(ptype) * math.prod(dims)
        elif gid == 0:
            raise InputError(f, where, "invalid group id 0")
        # Both kinds end with a description: a length byte and that many characters.
        if k + 1 > end:
            raise InputError(f, where, f"the record {name.decode()} runs past its end")
        desc = struct.unpack("b", raw[k:k + 1])[0]
        if desc < 0 or k + 1 + desc > end:
            raise InputError(f, where, f"the description of {name.decode()} runs past its record")
        if gid < 0:
            if -gid in groups:
                raise InputError(f, where, f"group id {-gid} defined twice")
            groups.add(-gid)
        if offset == 0:
            break
        i = j + offset
        nrec += 1
    nframes = last - first + 1 if last >= first else 0
    frame_bytes = (4 * npoints + nanalog) * (4 if is_float else 2)
    if data_start < 2:
        raise InputError(f, "header, word 9", f"invalid data start block {data_start}")
    need = (data_start - 1) * 512 + nframes * frame_bytes
    if need > n:
        raise InputError(f, "data section", f"truncated: {nframes} frames of {npoints} points need {need} bytes, "
                                            f"the file has {n}")
    return {"points": npoints, "first_frame": first, "last_frame": last, "float": is_float}


@contextlib.contextmanager
def _memory_budget(file_bytes: int):
    """Limit the address space while ezc3d reads (Linux): a corrupt parameter can ask it to
    allocate gigabytes; under the limit that fails as ``std::bad_alloc`` (a RuntimeError).

    The budget is what the process uses now plus 1 GiB plus 64 times the file size.
    Elsewhere (no ``resource`` module or no ``/proc``) this does nothing.
    """
    try:
        import resource
        with open("/proc/self/statm") as fh:
            vm_bytes = int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError):
        yield
        return
    budget = vm_bytes + (1 << 30) + 64 * file_bytes
    if hard != resource.RLIM_INFINITY:
        budget = min(budget, hard)
    if soft != resource.RLIM_INFINITY and soft < budget:
        yield
        return
    resource.setrlimit(resource.RLIMIT_AS, (budget, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _param(c, group: str, name: str):
    try:
        return c["parameters"][group][name]["value"]
    except KeyError:
        return None


def read_c3d_points(path) -> tuple[np.ndarray, dict, float]:
    """Read every point of a C3D file, in metres.

    Returns
    -------
    time_s : ndarray (N,)
        From ``POINT:RATE`` and the first frame.
    points_m : dict
        ``label -> (N, 3)`` metres in the file's (reference) frame, NaN where the residual
        is negative; labels without the subject prefix (``Subject:RKNE`` -> ``RKNE``).
    rate_hz : float

    Raises
    ------
    InputError
        Missing or corrupt file, unknown units, no rate.
    """
    path = Path(path)
    f = str(path)
    if not path.is_file():
        raise InputError(f, "", "missing file")
    check_c3d_structure(path)
    import ezc3d
    try:
        with _memory_budget(path.stat().st_size):
            c = ezc3d.c3d(f, extract_forceplat_data=False)
    except (RuntimeError, OSError, ValueError, IndexError, MemoryError) as ex:
        raise InputError(f, "", f"not a readable C3D file ({ex})") from None
    labels = _param(c, "POINT", "LABELS")
    labels = [str(s).strip() for s in (labels or [])]
    # Vicon Nexus writes "Subject:hip"; the subject prefix is dropped.
    labels = [s.rsplit(":", 1)[-1] for s in labels]
    units = _param(c, "POINT", "UNITS")
    unit = str(units[0]).strip() if units is not None and len(units) else ""
    if unit not in UNITS_M:
        raise InputError(f, "parameter POINT:UNITS",
                         (f"unknown units {unit!r}" if unit else "missing or empty") +
                         f": expected one of {', '.join(UNITS_M)}")
    rate = _param(c, "POINT", "RATE")
    rate = float(np.asarray(rate, float).ravel()[0]) if rate is not None and np.size(rate) else 0.0
    if not math.isfinite(rate) or rate <= 0:
        rate = float(c["header"]["points"]["frame_rate"])
    if not math.isfinite(rate) or rate <= 0:
        raise InputError(f, "parameter POINT:RATE", f"expected a positive frame rate, got {rate!r}")
    pts = np.asarray(c["data"]["points"], float)  # (4, P, N)
    if pts.ndim != 3 or pts.shape[0] < 3 or len(labels) > pts.shape[1]:
        raise InputError(f, "header, word 2", f"the file holds {pts.shape[1] if pts.ndim == 3 else 0} points but "
                                              f"POINT:LABELS names {len(labels)}")
    xyz = np.transpose(pts[:3, :len(labels), :], (2, 1, 0)) * UNITS_M[unit]  # (N, P, 3)
    res = c["data"].get("meta_points", {}).get("residuals")
    if res is not None and np.size(res):
        r = np.asarray(res, float)
        if r.ndim == 3 and r.shape[1] >= len(labels) and r.shape[2] == xyz.shape[0]:
            xyz[r[0][:len(labels)].T < 0] = np.nan
    xyz[~np.isfinite(xyz).all(axis=-1)] = np.nan
    first = int(c["header"]["points"]["first_frame"])
    time_s = (first + np.arange(xyz.shape[0])) / rate
    points = {}
    for k, name in enumerate(labels):
        points.setdefault(name, np.ascontiguousarray(xyz[:, k]))
    return np.ascontiguousarray(time_s), points, rate


def read_c3d(path) -> Reference:
    """Read the points ``hip``, ``knee``, ``ankle`` of a C3D file, in metres.

    Parameters
    ----------
    path : path
        A ``.c3d`` file.

    Returns
    -------
    Reference
        ``time_s (N,)`` from ``POINT:RATE`` and the first frame; ``points_m (N, 3, 3)`` in the
        file's (reference) frame, NaN where the residual is negative.

    Raises
    ------
    InputError
        Missing or corrupt file, missing points, unknown units, no rate.
    """
    time_s, points, _ = read_c3d_points(path)
    missing = [j for j in JOINTS if j not in points]
    if missing:
        raise InputError(str(path), "parameter POINT:LABELS",
                         f"missing point(s) {', '.join(missing)}: expected points named hip, knee, ankle "
                         f"(found {', '.join(points) if points else 'none'})")
    return Reference(time_s, np.ascontiguousarray(np.stack([points[j] for j in JOINTS], axis=1)))


def write_c3d(path, ref: Reference, units: str = "mm", parameters: dict | None = None) -> None:
    """Write a reference as a C3D file with points ``hip``, ``knee``, ``ankle``.

    Parameters
    ----------
    path : path
    ref : Reference
        Samples must be evenly spaced; the first time must be a whole number of sample
        periods (C3D stores a rate and a first frame, not times).
    units : str
        ``"mm"``, ``"cm"`` or ``"m"``: the unit written in ``POINT:UNITS``.
    parameters : dict, optional
        Extra parameters, ``{(group, name): value}`` (str, or a list of numbers), for
        example what frame the points are in.

    NaN points are written with residual -1 (invalid).
    """
    if units not in UNITS_M:
        raise ValueError(f"units must be one of {', '.join(UNITS_M)}, got {units!r}")
    t = np.asarray(ref.time_s, float)
    p = np.asarray(ref.points_m, float)
    if p.shape != (len(t), 3, 3) or len(t) < 2:
        raise ValueError(f"need at least 2 samples of (N, 3, 3) points, got {p.shape}")
    dt = np.diff(t)
    period = float(np.median(dt))
    if period <= 0 or np.max(np.abs(dt - period)) > 1e-6 * max(period, 1e-9) + 1e-9:
        raise ValueError("C3D needs evenly spaced samples")
    rate = 1.0 / period
    first = t[0] * rate
    if abs(first - round(first)) > 1e-4 or round(first) < 0:
        raise ValueError(f"C3D's first frame must be a whole non-negative number of periods, got {first}")
    import ezc3d
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(JOINTS)
    c.add_parameter("POINT", "UNITS", units)
    for (group, name), value in (parameters or {}).items():
        c.add_parameter(group, name, value)
    data = np.ones((4, 3, len(t)))
    bad = ~np.isfinite(p).all(axis=-1)  # (N, 3)
    q = np.where(bad[..., None], 0.0, p) / UNITS_M[units]
    data[:3] = np.transpose(q, (2, 1, 0))
    c["data"]["points"] = data
    c["data"]["meta_points"]["residuals"] = np.where(bad.T, -1.0, 0.0)[None]
    c["header"]["points"]["first_frame"] = int(round(first))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.c3d")
    c.write(str(tmp))
    tmp.replace(path)
