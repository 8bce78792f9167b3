"""IMU recordings from vendor files: Xsens MT Manager exports and generic CSV with a mapping.

Both paths end in :class:`~legtrack.io.model.ImuRecording` (SI units, the sensor's own
axes, the session clock) plus a summary of what was read (rate, duration, gaps,
saturations, field magnitude), for ``legtrack import``.

The session clock is the IMUs' clock: time 0 is the earliest first sample of the files
imported together, and every file's times keep their spacing as recorded (lost packets
are gaps, never re-timed samples).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from .csvio import _read_text
from .model import ImuRecording
from .gyro_units import UNITS as GYR_UNITS, check_gyro_unit
from .xsens import PACKET_COUNTER_WRAP, SAMPLE_TIME_FINE_HZ, SAMPLE_TIME_FINE_WRAP, onboard_frame_errors_deg

#: Default local field for ``--field-ut`` (uT): |[20, 0, 44]|, a central-European field (the
#: simulator's). Look yours up with a World Magnetic Model calculator (NOAA:
#: https://www.ngdc.noaa.gov/geomag/calculators/magcalc.shtml, BGS:
#: https://geomag.bgs.ac.uk/data_service/models_compass/wmm_calc.html): "total intensity" F.
DEFAULT_FIELD_UT = float(np.hypot(20.0, 44.0))
#: Default inclination (dip) of that field, degrees below the horizontal.
DEFAULT_DIP_DEG = float(np.degrees(np.arctan2(44.0, 20.0)))
STANDARD_GRAVITY_M_S2 = 9.80665

ACC_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "g": STANDARD_GRAVITY_M_S2}
MAG_UNITS = {"uT": 1.0, "nT": 1e-3, "mT": 1e3, "gauss": 100.0, "mG": 0.1, "normalised": None, "normalized": None}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}

#: A step longer than this times the nominal one is counted as a gap in the summary.
GAP_FACTOR = 1.5


@dataclass(frozen=True)
class ImuImport:
    """One imported IMU: the recording and what was read.

    Attributes
    ----------
    recording : ImuRecording
        Session clock, SI units, sensor axes.
    summary : dict
        ``file``, ``device_id``, ``samples``, ``rate_hz``, ``duration_s``, ``start_s``,
        ``gaps``, ``lost_samples``, ``longest_gap_s``, ``dropped_rows``, ``saturated_samples``,
        ``field_median_uT`` (or None), ``orientation`` (source of the on-board orientation or None).
    q_world_sensor_first : ndarray (4,) or None
        The vendor's on-board orientation at the first sample, mapped to NED: an initial
        guess only (its heading is the vendor's, not necessarily magnetic north).
    q_world_sensor_onboard : ndarray (N, 4) or None
        The on-board orientation at every sample of ``recording`` (NED, the vendor's heading;
        NaN where missing), written beside the session as ``imu/<segment>_onboard.csv`` for
        ``legtrack calibrate mounting``'s check.
    """

    recording: ImuRecording
    summary: dict
    q_world_sensor_first: np.ndarray | None = None
    q_world_sensor_onboard: np.ndarray | None = None


def field_vector_uT(field_uT: float = DEFAULT_FIELD_UT, dip_deg: float = DEFAULT_DIP_DEG) -> np.ndarray:
    """The earth field in the NED world from its total intensity (uT) and inclination (deg)."""
    d = math.radians(dip_deg)
    return np.array([field_uT * math.cos(d), 0.0, field_uT * math.sin(d)])


def _align_to(first: int, values: np.ndarray, wrap: int) -> np.ndarray:
    """Shift an unwrapped counter by whole wraps so that its first value is within half a wrap of ``first``."""
    k = np.round((first - int(values[0])) / wrap)
    return values + int(k) * wrap


def _gap_stats(t: np.ndarray, nominal_s: float) -> dict:
    d = np.diff(t)
    big = d > GAP_FACTOR * nominal_s
    lost = int(np.sum(np.round(d[big] / nominal_s) - 1)) if big.any() else 0
    return {"gaps": int(big.sum()), "lost_samples": lost, "longest_gap_s": float(d[big].max()) if big.any() else 0.0}


def saturated_samples(x: np.ndarray, range_: float | None = None, min_run: int = 3) -> int:
    """Samples at the sensor's limit: ``|x| >= 0.999 * range_`` when the range is known, else
    runs of ``min_run`` or more identical values at a channel's extreme (a clipped signal)."""
    x = np.asarray(x, float)
    if range_ is not None:
        return int(np.any(np.abs(x) >= 0.999 * range_, axis=1).sum())
    hit = np.zeros(len(x), bool)
    for k in range(x.shape[1]):
        c = x[:, k]
        fin = np.isfinite(c)
        if fin.sum() < min_run:
            continue
        for ext in (np.nanmax(c), np.nanmin(c)):
            at = fin & (c == ext)
            if at.sum() >= min_run:
                # only count runs (consecutive samples) of min_run or more
                edges = np.diff(np.concatenate([[0], at.astype(int), [0]]))
                for a, b in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)):
                    if b - a >= min_run:
                        hit[a:b] = True
    return int(hit.sum())


def _summary(file, device_id, t, gyr, acc, mag, nominal_s, dropped, orientation, ranges) -> dict:
    s = {"file": str(file), "device_id": device_id, "samples": int(len(t)),
         "rate_hz": float(1.0 / np.median(np.diff(t))) if len(t) > 1 else math.nan,
         "start_s": float(t[0]), "duration_s": float(t[-1] - t[0]), "dropped_rows": int(dropped)}
    s.update(_gap_stats(t, nominal_s))
    s["saturated_samples"] = {"gyr": saturated_samples(gyr, ranges.get("gyr")),
                              "acc": saturated_samples(acc, ranges.get("acc"))}
    fin = np.isfinite(mag).all(axis=1)
    s["field_median_uT"] = float(np.median(np.linalg.norm(mag[fin], axis=1))) if fin.any() else None
    s["orientation"] = orientation
    return s


def _onboard_frame(x):
    """``(export read in its coordinate system, summary dict)``: the header's, else the one the sensor's own
    gravity and field fit (:func:`legtrack.io.xsens.onboard_frame_errors_deg`), else ENU."""
    from dataclasses import replace
    if x.q_frame_sensor is None:
        return x, None
    if x.coordinate_system_stated:
        return x, {"name": x.coordinate_system, "how": "stated in the header"}
    err = onboard_frame_errors_deg(x)
    if err is None:
        return x, {"name": x.coordinate_system, "how": "MT Manager's default (not named in the header; no still "
                                                        "samples with a magnetometer to check it)"}
    worst = {k: max(v) for k, v in err.items()}
    best = min(worst, key=worst.get)
    others = min(v for k, v in worst.items() if k != best)
    fig = ", ".join(f"{k} {v[0]:.1f}/{v[1]:.1f}" for k, v in err.items())
    info = {"errors_deg": {k: [round(a, 2), round(b, 2)] for k, (a, b) in err.items()}}
    if worst[best] < 15.0 and others > 45.0:
        info.update(name=best, how=f"not named in the header; the one whose up and north fit the sensor's "
                                   f"gravity and field (tilt/heading error, deg: {fig})")
        return replace(x, coordinate_system=best), info
    info.update(name=x.coordinate_system, how=f"MT Manager's default (not named in the header; the sensor's "
                                              f"gravity and field do not single one out: {fig})")
    return x, info


def _xsens_gyro_unit(x, t: np.ndarray, gyr: np.ndarray, acc: np.ndarray, choice: str, params) -> tuple:
    """``(gyr rad/s, summary dict)`` for one export: the unit stated, given, or detected (module docstring)."""
    f = str(x.path)
    raw = np.degrees(gyr) if x.gyr_unit == "deg/s" else gyr           # the values as written
    q = x.q_frame_sensor
    chk = check_gyro_unit(t, raw, acc, q, params)
    info = {"check": chk.unit, "check_source": chk.source, "check_detail": chk.detail}
    src_name = {"orientation": "the on-board orientation", "accelerometer": "the accelerometer",
                "magnitude": "the values' magnitude"}.get(chk.source, "")
    if choice != "auto":
        unit, how = choice, "given (--gyr-unit)"
    elif chk.conflict:
        raise InputError(f, "columns Gyr_X..Z", f"cannot tell whether the gyroscope is in rad/s or deg/s, "
                                                f"{chk.detail}: give --gyr-unit rad/s or deg/s")
    elif x.gyr_unit is not None:
        if chk.unit is not None and chk.unit != x.gyr_unit:
            raise InputError(f, x.gyr_unit_where, f"the gyroscope is stated in {x.gyr_unit} but its values are "
                                                  f"{chk.unit} ({chk.detail}): give --gyr-unit to say which")
        unit = x.gyr_unit
        how = f"stated at {x.gyr_unit_where}" + (f", agreeing with {src_name}" if chk.unit else "")
    elif chk.unit == "deg/s":
        unit, how = "deg/s", f"detected from {src_name}, converted to rad/s"
    elif chk.unit == "rad/s":
        unit, how = "rad/s", f"MT Manager's unit, agreeing with {src_name}"
    else:
        unit, how = "rad/s", "MT Manager's unit; not checked: too little rotation in the recording"
    info.update(unit=unit, how=how)
    return raw * GYR_UNITS[unit], info


def imus_from_xsens(exports: dict, field_uT: float = DEFAULT_FIELD_UT, rate_hz: float | None = None,
                    ranges: dict | None = None, gyr_unit: str = "auto", gyro_params=None) -> dict:
    """Turn MT Manager exports (one per segment) into recordings on one session clock.

    Parameters
    ----------
    exports : dict
        ``segment -> XsensExport`` (:func:`legtrack.io.xsens.read_xsens_txt`).
    field_uT : float
        Magnitude of the local earth field, uT: the normalised magnetometer is multiplied by it.
    rate_hz : float, optional
        Update rate, for files without ``SampleTimeFine``; overrides ``// Update Rate``.
    ranges : dict, optional
        ``segment -> {"gyr": rad/s, "acc": m/s^2}`` saturation limits (None = unknown).
    gyr_unit : str
        ``"auto"`` (default): the unit the file states, else rad/s (MT Manager's) unless
        :func:`legtrack.io.gyro_units.check_gyro_unit` finds deg/s, which is then converted;
        ``"rad/s"`` or ``"deg/s"``: the values' unit, whatever the file says.
    gyro_params : GyroUnitParams, optional
        For the check.

    Returns
    -------
    dict
        ``segment -> ImuImport``; each summary's ``gyr_unit`` says which unit was read and how
        it was known.

    Notes
    -----
    Times come from ``SampleTimeFine`` (10 kHz ticks, unwrapped at 2**32) when every file
    has it in every row, else from ``PacketCounter`` (unwrapped at 65536) over the update
    rate. Xsens Awinda stations stamp all sensors of a recording on one clock, so the
    files share one origin: the earliest first sample is time 0. Rows where an
    accelerometer or gyroscope value is missing (empty, NaN) are dropped: their times
    become gaps. Missing magnetometer values stay NaN.

    Raises
    ------
    InputError
        A file without gyroscope or accelerometer columns, without an update rate when
        one is needed, or without a single complete row; a gyroscope unit stated in the file
        that its values contradict, or checks that disagree (``gyr_unit="auto"`` only).
    """
    if gyr_unit not in ("auto", "rad/s", "deg/s"):
        raise ValueError(f"gyr_unit must be auto, rad/s or deg/s, got {gyr_unit!r}")
    ranges = ranges or {}
    if not math.isfinite(field_uT) or field_uT <= 0:
        raise ValueError(f"field_uT must be positive, got {field_uT}")
    for seg, x in exports.items():
        need = [("gyroscope", x.gyr_rad_s, "Gyr_X, Gyr_Y, Gyr_Z", "'Rate of turn'"),
                ("accelerometer", x.acc_m_s2, "Acc_X, Acc_Y, Acc_Z", "'Acceleration'")]
        for what, arr, cols, mt in need:
            if arr is None:
                extra = f" (it holds orientation only: {x.orientation_source})" if x.orientation_source and \
                    x.acc_m_s2 is None and x.gyr_rad_s is None else ""
                raise InputError(str(x.path), f"line {x.line[0] - 1}",
                                 f"no {what} columns ({cols}){extra}: legtrack needs both accelerometer and "
                                 f"gyroscope; export with {mt} ticked in MT Manager")
    use_stf = all(x.sample_time_fine is not None for x in exports.values())
    segs = list(exports)
    ticks, tick_hz, nominal = {}, {}, {}
    if use_stf:
        first = None
        for seg in segs:
            v = exports[seg].sample_time_fine
            v = v if first is None else _align_to(first, v, SAMPLE_TIME_FINE_WRAP)
            first = int(v[0]) if first is None else first
            ticks[seg], tick_hz[seg] = v, SAMPLE_TIME_FINE_HZ
            r = rate_hz or exports[seg].update_rate_hz
            if r:
                nominal[seg] = 1.0 / r
            else:   # no stated rate: the median sample step
                nominal[seg] = float(np.median(np.diff(v))) / SAMPLE_TIME_FINE_HZ if len(v) > 1 else 1.0
    else:
        first = None
        for seg in segs:
            x = exports[seg]
            r = rate_hz or x.update_rate_hz
            if not r:
                raise InputError(str(x.path), "", "no SampleTimeFine values and no '// Update Rate:' line: the "
                                                  "sample times are unknown; give the rate (--rate-hz)")
            v = x.packet_counter
            v = v if first is None else _align_to(first, v, PACKET_COUNTER_WRAP)
            first = int(v[0]) if first is None else first
            ticks[seg], tick_hz[seg], nominal[seg] = v, float(r), 1.0 / float(r)
    t0 = min(ticks[s][0] / tick_hz[s] for s in segs)
    out = {}
    for seg in segs:
        x = exports[seg]
        t = ticks[seg] / tick_hz[seg] - t0
        gyr, acc = x.gyr_rad_s, x.acc_m_s2
        mag = x.mag_norm * field_uT if x.mag_norm is not None else np.full_like(acc, np.nan)
        ok = np.isfinite(gyr).all(axis=1) & np.isfinite(acc).all(axis=1)
        if not ok.any():
            raise InputError(str(x.path), "", "no row with all of Acc_X..Z and Gyr_X..Z: nothing to import")
        gyr, unit_info = _xsens_gyro_unit(x, t, gyr, acc, gyr_unit, gyro_params)
        rec = ImuRecording(np.ascontiguousarray(t[ok]), np.ascontiguousarray(gyr[ok]),
                           np.ascontiguousarray(acc[ok]), np.ascontiguousarray(mag[ok]))
        q0, q_on = None, None
        x, frame_info = _onboard_frame(x)
        qn = x.q_ned_sensor()
        if qn is not None:
            fin = np.flatnonzero(np.isfinite(qn).all(axis=1) & ok)
            q0 = qn[fin[0]] if fin.size else None
            q_on = np.ascontiguousarray(qn[ok]) if fin.size else None
        s = _summary(x.path, x.device_id, rec.time_s, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT, nominal[seg],
                     int((~ok).sum()), x.orientation_source, ranges.get(seg, {}))
        s["time_source"] = "SampleTimeFine" if use_stf else f"PacketCounter at {1.0 / nominal[seg]:g} Hz"
        s["gyr_unit"] = unit_info
        if frame_info is not None:
            s["onboard_frame"] = frame_info
        s["delimiter"] = x.delimiter
        if x.mag_norm is not None:
            fin = np.isfinite(x.mag_norm).all(axis=1)
            s["field_median_normalised"] = float(np.median(np.linalg.norm(x.mag_norm[fin], axis=1))) \
                if fin.any() else None
        out[seg] = ImuImport(rec, s, q0, q_on)
    return out


# ------------------------------------------------------------------------------------------
# Generic CSV with a TOML mapping
# ------------------------------------------------------------------------------------------

_AXIS = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class ChannelMap:
    """One sensor quantity: its three file columns (0-based) and the factor to SI."""

    columns: tuple
    unit: str
    scale: float | None   # None: normalised magnetometer (times the field magnitude)


@dataclass(frozen=True)
class CsvMapping:
    """A parsed mapping file (see :func:`read_csv_mapping` for the keys and their defaults).

    Attributes
    ----------
    path : Path
    delimiter : str or None
        None: from the first header line (comma, semicolon or tab).
    header_lines : int
        Lines before the first data row. Default 1.
    time_column : int or None
        0-based; None with ``rate_hz``.
    time_scale_s : float
        Seconds per time-column unit.
    rate_hz : float or None
        Fixed rate (sample ``i`` at ``i / rate_hz``) when there is no time column.
    sensors : dict
        ``segment -> {"gyr": ChannelMap, "acc": ChannelMap, "mag": ChannelMap or None,
        "R_ours_file": (3, 3)}``.
    """

    path: Path
    delimiter: str | None
    header_lines: int
    time_column: int | None
    time_scale_s: float
    rate_hz: float | None
    sensors: dict = field(default_factory=dict)


def axes_matrix(axes, file: str = "", where: str = "") -> np.ndarray:
    """``R_ours_file`` from ``axes``: ``axes[i]`` is the file's axis (``"x"``, ``"-y"``...) along our axis ``i``.

    Raises
    ------
    InputError
        Not three signed axes, an axis used twice, or a left-handed result.
    """
    if not isinstance(axes, (list, tuple)) or len(axes) != 3:
        raise InputError(file, where, f"expected three signed axes like [\"x\", \"-y\", \"z\"], got {axes!r}")
    R = np.zeros((3, 3))
    for i, a in enumerate(axes):
        s = str(a).strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        s = s.lstrip("+-")
        if s not in _AXIS:
            raise InputError(file, where, f"expected an axis x, y or z with an optional sign, got {a!r}")
        R[i, _AXIS[s]] = sign
    if not np.allclose(np.abs(R).sum(axis=0), 1.0):
        raise InputError(file, where, f"each file axis must appear once, got {list(axes)}")
    if np.linalg.det(R) < 0:
        raise InputError(file, where, f"{list(axes)} is a reflection (left-handed): flip the sign of one axis")
    return R


def _column(spec, names: list | None, file: str, where: str) -> int:
    if isinstance(spec, bool):
        raise InputError(file, where, f"expected a column number (1-based) or name, got {spec!r}")
    if isinstance(spec, int):
        if spec < 1:
            raise InputError(file, where, f"column numbers start at 1, got {spec}")
        return spec - 1
    if isinstance(spec, str):
        if names is None or spec not in names:
            raise InputError(file, where, f"no column named {spec!r} in the header" +
                             ("" if names is None else f" (found {', '.join(names[:10])})"))
        return names.index(spec)
    raise InputError(file, where, f"expected a column number (1-based) or name, got {spec!r}")


def read_csv_mapping(path, header_names: list | None = None) -> CsvMapping:
    """Read a mapping file (TOML) for generic IMU CSV files.

    Keys (``examples/apdm_format7.toml`` is a complete example)::

        delimiter = ","                # optional: from the header line (",", ";", tab)
        header_lines = 1               # lines before the data (default 1)
        [time]
        column = "time"                # 1-based number, or a name from the header line
        unit = "s"                     # s | ms | us | ns
        # rate_hz = 100.0              # instead of a time column
        [sensor]                       # both files; [thigh] / [shank] replace keys per segment
        gyr = { columns = [2, 3, 4], unit = "rad/s" }    # rad/s | deg/s
        acc = { columns = [5, 6, 7], unit = "m/s^2" }    # m/s^2 | g (9.80665 m/s^2)
        mag = { columns = [8, 9, 10], unit = "uT" }      # uT | nT | mT | gauss | mG | normalised
        axes = ["x", "y", "z"]         # the file's axis along our x, y, z (e.g. ["-y", "x", "z"])

    Column names are looked up in ``header_names`` (the file's single header line).

    Raises
    ------
    InputError
        Naming the mapping file, the key and what was expected.
    """
    path = Path(path)
    f = str(path)
    try:
        doc = tomllib.loads(_read_text(path))
    except tomllib.TOMLDecodeError as e:
        raise InputError(f, "", f"not valid TOML ({e})") from None
    known = {"delimiter", "header_lines", "time", "sensor", "thigh", "shank"}
    for k in doc:
        if k not in known:
            raise InputError(f, f"key {k}", f"unknown key: expected one of {', '.join(sorted(known))}")
    delim = doc.get("delimiter")
    if delim is not None and delim not in (",", ";", "\t", " "):
        raise InputError(f, "key delimiter", f"expected \",\", \";\", \"\\t\" or \" \", got {delim!r}")
    hl = doc.get("header_lines", 1)
    if not isinstance(hl, int) or isinstance(hl, bool) or hl < 0:
        raise InputError(f, "key header_lines", f"expected a whole number >= 0, got {hl!r}")
    tm = doc.get("time")
    if not isinstance(tm, dict):
        raise InputError(f, "key time", "missing table [time]: give column (and unit) or rate_hz")
    if ("column" in tm) == ("rate_hz" in tm):
        raise InputError(f, "key time", "expected exactly one of time.column or time.rate_hz")
    tcol, tscale, rate = None, 1.0, None
    if "column" in tm:
        tcol = _column(tm["column"], header_names, f, "key time.column")
        unit = tm.get("unit", "s")
        if unit not in TIME_UNITS:
            raise InputError(f, "key time.unit", f"expected one of {', '.join(TIME_UNITS)}, got {unit!r}")
        tscale = TIME_UNITS[unit]
    else:
        rate = tm["rate_hz"]
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not rate > 0:
            raise InputError(f, "key time.rate_hz", f"expected a positive rate in Hz, got {rate!r}")
        rate = float(rate)
    base = doc.get("sensor", {})
    if not isinstance(base, dict):
        raise InputError(f, "key sensor", "expected a table")
    sensors = {}
    for seg in ("thigh", "shank"):
        over = doc.get(seg, {})
        if not isinstance(over, dict):
            raise InputError(f, f"key {seg}", "expected a table")
        spec = {**base, **over}
        for k in spec:
            if k not in ("gyr", "acc", "mag", "axes"):
                raise InputError(f, f"key {seg if k in over else 'sensor'}.{k}",
                                 "unknown key: expected gyr, acc, mag or axes")
        ch = {}
        for q, units, required in (("gyr", GYR_UNITS, True), ("acc", ACC_UNITS, True), ("mag", MAG_UNITS, False)):
            src = seg if q in over else "sensor"
            if q not in spec:
                if required:
                    raise InputError(f, f"key {seg}.{q}", f"missing: give {q} = {{ columns = [x, y, z], unit = ... }} "
                                                          f"in [sensor] or [{seg}]")
                ch[q] = None
                continue
            c = spec[q]
            if not isinstance(c, dict) or "columns" not in c or "unit" not in c:
                raise InputError(f, f"key {src}.{q}", "expected { columns = [three columns], unit = \"...\" }")
            cols = c["columns"]
            if not isinstance(cols, list) or len(cols) != 3:
                raise InputError(f, f"key {src}.{q}.columns", f"expected three columns (x, y, z), got {cols!r}")
            idx = tuple(_column(x, header_names, f, f"key {src}.{q}.columns") for x in cols)
            if c["unit"] not in units:
                raise InputError(f, f"key {src}.{q}.unit", f"expected one of {', '.join(units)}, got {c['unit']!r}")
            ch[q] = ChannelMap(idx, c["unit"], units[c["unit"]])
        R = axes_matrix(spec.get("axes", ["x", "y", "z"]), f, f"key {seg if 'axes' in over else 'sensor'}.axes")
        sensors[seg] = {**ch, "R_ours_file": R}
    return CsvMapping(path, delim, hl, tcol, tscale, rate, sensors)


def _header_names(path: Path, delimiter: str | None):
    text = _read_text(path)
    first = text.split("\n", 1)[0].rstrip("\r")
    d = delimiter or next((c for c in (",", ";", "\t") if c in first), ",")
    return [c.strip() for c in first.split(d)], d


def read_mapped_csv(path, mapping_path, segment: str, field_uT: float = DEFAULT_FIELD_UT) -> tuple:
    """Read one sensor of a generic CSV file through a mapping file.

    Parameters
    ----------
    path : path
        The data file.
    mapping_path : path
        The mapping (:func:`read_csv_mapping`).
    segment : ``"thigh"`` or ``"shank"``
        Which sensor of the mapping.
    field_uT : float
        Local field magnitude for a ``normalised`` magnetometer.

    Returns
    -------
    time_raw_s : ndarray (N,)
        Times on the file's clock, seconds (not yet on the session clock).
    gyr_rad_s, acc_m_s2, mag_uT : ndarray (N, 3)
        In our sensor axes (``axes`` applied); ``mag_uT`` NaN without a magnetometer.
    dropped : int
        Rows dropped for a missing gyroscope or accelerometer value.

    Raises
    ------
    InputError
        A row with too few values, a cell that is not a number (line and column named),
        times not strictly increasing.
    """
    path = Path(path)
    f = str(path)
    try:
        layout = tomllib.loads(_read_text(Path(mapping_path)))
    except tomllib.TOMLDecodeError as e:
        raise InputError(str(mapping_path), "", f"not valid TOML ({e})") from None
    delim = layout.get("delimiter") if layout.get("delimiter") in (",", ";", "\t", " ") else None
    names, d = _header_names(path, delim)
    m = read_csv_mapping(mapping_path, names if layout.get("header_lines", 1) == 1 else None)
    s = m.sensors[segment]
    lines = _read_text(path).replace("\r\n", "\n").replace("\r", "\n").split("\n")
    while lines and lines[-1].strip() == "":
        lines.pop()
    body = lines[m.header_lines:]
    if not body:
        raise InputError(f, "", f"no data rows after the {m.header_lines} header line(s) the mapping names")
    want = [m.time_column] if m.time_column is not None else []
    chans = [q for q in ("gyr", "acc", "mag") if s[q] is not None]
    for q in chans:
        want += list(s[q].columns)
    need = max(want) + 1
    label = {m.time_column: "time"} if m.time_column is not None else {}
    for q in chans:
        for a, c in zip("xyz", s[q].columns):
            label[c] = f"{q} {a} (column {c + 1})"
    vals = np.full((len(body), len(want)), np.nan)
    for i, ln in enumerate(body):
        lineno = m.header_lines + i + 1
        cells = ln.split(d)
        if len(cells) < need:
            raise InputError(f, f"line {lineno}", f"expected at least {need} values separated by {d!r}, "
                                                  f"found {len(cells)}")
        for k, c in enumerate(want):
            try:
                vals[i, k] = _num(cells[c])
            except ValueError:
                raise InputError(f, f"line {lineno}, column {c + 1}",
                                 f"{label.get(c, '')}: expected a number, got {cells[c].strip()[:40]!r}") from None
    k = 0
    if m.time_column is not None:
        t = vals[:, 0] * m.time_scale_s
        k = 1
        bad = np.flatnonzero(~np.isfinite(t))
        if bad.size:
            raise InputError(f, f"line {m.header_lines + bad[0] + 1}, column {m.time_column + 1}",
                             "expected a finite time")
        dt = np.diff(t)
        bad = np.flatnonzero(dt <= 0)
        if bad.size:
            i = bad[0] + 1
            raise InputError(f, f"line {m.header_lines + i + 1}, column {m.time_column + 1}",
                             f"time {t[i]:.9g} s after {t[i - 1]:.9g} s: expected strictly increasing time")
    else:
        t = np.arange(len(body)) / m.rate_hz
    out = {}
    for q in ("gyr", "acc", "mag"):
        if s[q] is None:
            out[q] = np.full((len(body), 3), np.nan)
            continue
        raw = vals[:, k:k + 3]
        k += 3
        scale = field_uT if s[q].scale is None else s[q].scale
        out[q] = (raw * scale) @ s["R_ours_file"].T
    ok = np.isfinite(out["gyr"]).all(axis=1) & np.isfinite(out["acc"]).all(axis=1)
    if not ok.any():
        raise InputError(f, "", "no row with every gyroscope and accelerometer value: nothing to import")
    return t[ok], out["gyr"][ok], out["acc"][ok], out["mag"][ok], int((~ok).sum())


def _num(s: str) -> float:
    s = s.strip()
    if s == "" or s.lower() == "nan":
        return math.nan
    return float(s)


def imus_from_csv(files: dict, mapping_path, field_uT: float = DEFAULT_FIELD_UT, ranges: dict | None = None) -> dict:
    """Generic CSV files (one per segment, possibly the same file) on one session clock.

    The files' times are taken as one clock (time 0 at the earliest first sample). Returns
    ``segment -> ImuImport``; see :func:`read_mapped_csv` for the errors.
    """
    ranges = ranges or {}
    raw = {seg: read_mapped_csv(p, mapping_path, seg, field_uT) for seg, p in files.items()}
    t0 = min(r[0][0] for r in raw.values())
    out = {}
    layout = tomllib.loads(_read_text(Path(mapping_path)))     # valid: read_mapped_csv has read it
    for seg, (t, gyr, acc, mag, dropped) in raw.items():
        tt = t - t0
        key = seg if "gyr" in layout.get(seg, {}) else "sensor"
        unit = layout[key]["gyr"]["unit"]
        chk = check_gyro_unit(tt, gyr / GYR_UNITS[unit], acc)       # the values as written
        if chk.conflict or (chk.unit is not None and chk.unit != unit):
            raise InputError(str(mapping_path), f"key {key}.gyr.unit",
                             f"{unit}, but the gyroscope of {files[seg]} ({seg}) reads as "
                             f"{chk.unit or 'neither'}: {chk.detail}")
        rec = ImuRecording(np.ascontiguousarray(tt), np.ascontiguousarray(gyr), np.ascontiguousarray(acc),
                           np.ascontiguousarray(mag))
        nominal = float(np.median(np.diff(tt))) if len(tt) > 1 else 1.0
        s = _summary(files[seg], None, tt, gyr, acc, mag, nominal, dropped, None, ranges.get(seg, {}))
        s["time_source"] = f"mapping {Path(mapping_path).name}"
        s["gyr_unit"] = {"unit": unit, "how": f"mapping key {key}.gyr.unit" + (
            f", agreeing with the {chk.source}" if chk.unit else ""), "check": chk.unit, "check_source": chk.source,
            "check_detail": chk.detail}
        out[seg] = ImuImport(rec, s, None)
    return out


__all__ = ["DEFAULT_FIELD_UT", "DEFAULT_DIP_DEG", "ImuImport", "CsvMapping", "ChannelMap", "field_vector_uT",
           "imus_from_xsens", "imus_from_csv", "read_csv_mapping", "read_mapped_csv", "axes_matrix",
           "saturated_samples"]
