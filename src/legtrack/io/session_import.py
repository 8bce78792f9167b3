"""Assemble a session folder from imported recordings, all or nothing.

``write_imported_session`` takes the IMU recordings (:mod:`legtrack.io.imu_import`), an
optional reference (:mod:`legtrack.io.optical`) and video, and the ``session.toml``
document (a template's keys merged with the command line's), checks the document with
the session reader, writes everything into a temporary folder beside the target, runs
the validator on it, writes ``import_summary.json`` and ``import_summary.md``, and only
then renames the folder into place. A failure at any step leaves no target folder.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tomllib
from pathlib import Path

import numpy as np

from ..errors import InputError, UsageError
from . import toml_write
from .csvio import _read_text, atomic_write_text, check_time_column, read_numeric_csv, write_numeric_csv
from .model import FORMAT, JOINTS, SEGMENTS
from .optical import format_label_map
from .reference import write_reference
from .session_io import parse_session_toml, write_frames_csv, write_imu_csv
from .validate import validate_session

IMU_FILES = {seg: f"imu/{seg}.csv" for seg in SEGMENTS}
#: The vendor's on-board orientation beside each IMU file (optional; not part of the session
#: format: readers of sessions ignore it). Columns ``time_s, qw, qx, qy, qz``: ``q_world_sensor``
#: in NED with the vendor's heading, on the session clock; empty cells where missing.
ONBOARD_FILES = {seg: f"imu/{seg}_onboard.csv" for seg in SEGMENTS}
ONBOARD_COLUMNS = ("time_s", "qw", "qx", "qy", "qz")


def write_onboard_csv(path, time_s, q_world_sensor) -> None:
    """Write an on-board orientation file (:data:`ONBOARD_FILES`), atomically."""
    write_numeric_csv(path, ONBOARD_COLUMNS, np.column_stack([np.asarray(time_s, float),
                                                              np.asarray(q_world_sensor, float)]), empty_nan=True)


def read_onboard(session_dir, segment: str):
    """``(time_s (N,), q_world_sensor (N, 4))`` from ``imu/<segment>_onboard.csv``, or None when absent.

    Raises
    ------
    InputError
        A file that is not ``time_s,qw,qx,qy,qz`` numbers (line and column named), or a
        quaternion far from unit norm.
    """
    path = Path(session_dir) / ONBOARD_FILES[segment]
    if not path.is_file():
        return None
    a = read_numeric_csv(path, ONBOARD_COLUMNS, allow_empty=ONBOARD_COLUMNS[1:])
    t, q = a[:, 0], a[:, 1:5]
    check_time_column(path, t)
    n = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.isfinite(n) & (np.abs(n - 1.0) > 1e-3))
    if bad.size:
        raise InputError(str(path), f"line {bad[0] + 2}", f"quaternion norm {n[bad[0]]:.6g}: expected 1")
    return np.ascontiguousarray(t), np.ascontiguousarray(q)
SUMMARY_JSON = "import_summary.json"
SUMMARY_MD = "import_summary.md"


def read_template(path) -> dict:
    """A template ``session.toml`` (any subset of the keys) as a TOML document."""
    path = Path(path)
    try:
        return tomllib.loads(_read_text(path))
    except tomllib.TOMLDecodeError as e:
        raise InputError(str(path), "", f"not valid TOML ({e})") from None


def merge(base: dict, over: dict) -> dict:
    """Deep merge of two TOML documents; ``over`` wins key by key."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def set_key(doc: dict, dotted: str, value) -> None:
    """``doc["a"]["b"] = value`` for ``"a.b"``, creating tables."""
    node = doc
    parts = dotted.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise UsageError(f"{dotted}: {p} is not a table")
    node[parts[-1]] = value


def parse_set(text: str):
    """``KEY=VALUE`` with a TOML value (``subject.side="left"``, ``camera.fx_px=600``)."""
    if "=" not in text:
        raise UsageError(f"--set: expected KEY=VALUE (a TOML value), got {text!r}")
    k, v = (s.strip() for s in text.split("=", 1))
    try:
        value = tomllib.loads(f"v = {v}")["v"]
    except tomllib.TOMLDecodeError:
        value = v  # a bare word: a string
    return k, value


def complete_doc(doc: dict, name: str, notes: list) -> dict:
    """Fill the keys an import always knows (format, IMU file names) and the documented defaults.

    Appends a note for every default taken (``q_segment_sensor`` identity).
    """
    doc = merge({"format": FORMAT, "name": name}, doc)
    for key in ("imu", "imu.thigh", "imu.shank", "camera", "reference", "world", "subject"):
        node = doc
        for part in key.split("."):
            node = node.get(part, {}) if isinstance(node, dict) else node
        if not isinstance(node, dict):
            raise InputError("session.toml (from the template and the command line)", f"key {key}",
                             f"expected a table, got {node!r}")
    for seg in SEGMENTS:
        imu = doc.setdefault("imu", {}).setdefault(seg, {})
        imu["file"] = IMU_FILES[seg]
        if "q_segment_sensor" not in imu:
            imu["q_segment_sensor"] = [1.0, 0.0, 0.0, 0.0]
            notes.append(f"imu.{seg}.q_segment_sensor not given: identity (sensor axes = segment axes); "
                         f"measure it with `legtrack calibrate mounting` or give it in a template")
    return doc


def _fmt(v, digits=3):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{digits}f}" if isinstance(v, float) else str(v)


def summary_lines(summary: dict) -> list[str]:
    """The human-readable summary (printed and written to ``import_summary.md``)."""
    out = [f"# Import summary: {summary['session']}", ""]
    for seg in SEGMENTS:
        s = summary["imu"][seg]
        sat = s["saturated_samples"]
        out.append(f"- {seg}: {s['file']}" + (f" (device {s['device_id']})" if s.get("device_id") else ""))
        out.append(f"  {s['samples']} samples, {_fmt(s['rate_hz'], 2)} Hz ({s['time_source']}), "
                   f"{_fmt(s['start_s'])}..{_fmt(s['start_s'] + s['duration_s'])} s; "
                   f"gaps {s['gaps']} ({s['lost_samples']} samples lost, longest {_fmt(s['longest_gap_s'])} s), "
                   f"rows dropped (missing values) {s['dropped_rows']}; saturated samples gyr {sat['gyr']}, "
                   f"acc {sat['acc']}; field median "
                   + (f"{s['field_median_uT']:.1f} uT" if s.get("field_median_uT") is not None
                      else "- (no magnetometer)")
                   + (f"; on-board orientation ({s['orientation']}, "
                      f"{s['onboard_frame']['name'] if s.get('onboard_frame') else 'ENU'}) read as an initial guess"
                      if s.get("orientation") else "")
                   + (f"; gyroscope in {s['gyr_unit']['unit']} ({s['gyr_unit']['how']})" if s.get("gyr_unit") else ""))
    r = summary.get("reference")
    if r:
        cov = ", ".join(f"{j} {r['coverage_pct'][j]:.1f}%" for j in JOINTS)
        out.append(f"- reference: {r['file']} ({r['format']}), labels {r['labels']}, {r['samples']} samples, "
                   f"{_fmt(r['rate_hz'], 2)} Hz, {_fmt(r['start_s'])}..{_fmt(r['end_s'])} s on its own clock, "
                   f"unit {r['unit']} converted to m, coverage {cov}, "
                   f"up axis {r.get('vertical_axis', 'from the template')}")
    c = summary.get("camera")
    if c:
        out.append(f"- camera: {c['file']}, " + (f"{c['frames']} frames from {c['frames_file']}" if c.get("frames")
                                                 else f"{c['fps']:g} fps from t0 {c['t0_s']:g} s")
                   + f", clock {c['clock']}")
    for n in summary.get("notes", []):
        out.append(f"- note: {n}")
    v = summary.get("validate", [])
    out.append("- legtrack validate: " + ("valid" if not v else f"{len(v)} problem(s):"))
    out += [f"  - {p}" for p in v]
    return out


def _reference_summary(path, ref, rate_hz, unit, label_map, fmt) -> dict:
    cov = {j: float(100.0 * np.mean(np.isfinite(ref.points_m[:, k]).all(axis=1))) for k, j in enumerate(JOINTS)}
    return {"file": str(path), "format": fmt, "labels": format_label_map(label_map), "samples": int(len(ref.time_s)),
            "rate_hz": float(rate_hz), "start_s": float(ref.time_s[0]), "end_s": float(ref.time_s[-1]),
            "unit": unit, "coverage_pct": cov}


def write_imported_session(out, doc: dict, imus: dict, reference=None, video=None, frame_times_s=None,
                           force: bool = False, notes=(), extra_summary: dict | None = None) -> dict:
    """Write a session folder from imported parts; returns the summary (also written beside).

    Parameters
    ----------
    out : path
        The session folder to create (must not exist unless ``force``).
    doc : dict
        The ``session.toml`` document: every key but the file names the import writes
        (``imu.*.file``, ``reference.file``, ``camera.file``, ``camera.frames``).
    imus : dict
        ``segment -> ImuImport``.
    reference : tuple, optional
        ``(Reference, summary dict)``: written as ``reference.csv`` (reference frame, m).
    video : path, optional
        Copied into the session as ``video<suffix>``.
    frame_times_s : ndarray (F,), optional
        Written as ``frames.csv`` (the camera's clock).
    force : bool
        Replace an existing folder (only once the new one is complete).
    notes : sequence of str
        Defaults taken and other remarks, for the summary.

    Raises
    ------
    InputError
        The document is not a valid ``session.toml`` (every bad key listed).
    UsageError
        ``out`` exists and ``force`` is false.
    """
    out = Path(out)
    if out.exists() and not force:
        raise UsageError(f"{out} exists: choose a new folder or pass --force to replace it")
    doc = json.loads(json.dumps(doc))  # a deep copy
    if reference is not None:
        doc.setdefault("reference", {})["file"] = "reference.csv"
        doc["reference"].setdefault("p_world_reference_m", [0.0, 0.0, 0.0])
    elif "reference" in doc:
        notes = list(notes) + ["the template's [reference] section was dropped: no reference given (--reference)"]
        doc.pop("reference")
    if video is not None:
        cam = doc.setdefault("camera", {})
        cam["file"] = "video" + Path(video).suffix.lower()
        if frame_times_s is not None:
            cam["frames"] = "frames.csv"
        else:
            cam.pop("frames", None)
    elif "camera" in doc:
        notes = list(notes) + ["the template's [camera] section was dropped: no video given (--video)"]
        doc.pop("camera")
    text = toml_write.dumps(doc)
    where = "session.toml (from the template and the command line)"
    cfg = parse_session_toml(text, where)
    if video is not None and not Path(video).is_file():
        raise InputError(str(video), "", "missing video file")
    tmp = out.parent / f".{out.name}.import-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        tmp.mkdir(parents=True)
        for seg in SEGMENTS:
            write_imu_csv(tmp / IMU_FILES[seg], imus[seg].recording)
        summary = {"session": str(out), "imu": {seg: imus[seg].summary for seg in SEGMENTS}}
        for seg in SEGMENTS:
            q0 = imus[seg].q_world_sensor_first
            if q0 is not None:
                summary["imu"][seg]["q_world_sensor_first_guess"] = [float(x) for x in q0]
            if imus[seg].q_world_sensor_onboard is not None:
                write_onboard_csv(tmp / ONBOARD_FILES[seg], imus[seg].recording.time_s,
                                  imus[seg].q_world_sensor_onboard)
                summary["imu"][seg]["onboard_file"] = ONBOARD_FILES[seg]
        if reference is not None:
            ref, rs = reference
            write_reference(tmp / "reference.csv", ref)
            summary["reference"] = rs
        if video is not None:
            dst = tmp / cfg.camera.file
            try:
                os.link(video, dst)
            except OSError:
                shutil.copyfile(video, dst)
            c = {"file": str(video), "clock": doc["camera"].get("clock", "unknown"), "fps": cfg.camera.fps,
                 "t0_s": cfg.camera.t0_s}
            if frame_times_s is not None:
                write_frames_csv(tmp / "frames.csv", frame_times_s)
                c.update(frames=int(len(frame_times_s)), frames_file="frames.csv")
            summary["camera"] = c
        atomic_write_text(tmp / "session.toml", text)
        rep = validate_session(tmp)
        summary["validate"] = [str(p).replace(str(tmp), str(out)) for p in rep.problems]
        summary["notes"] = list(notes)
        summary.update(extra_summary or {})
        atomic_write_text(tmp / SUMMARY_JSON, json.dumps(summary, indent=2, default=float) + "\n")
        atomic_write_text(tmp / SUMMARY_MD, "\n".join(summary_lines(summary)) + "\n")
        old = None
        if out.exists():
            old = out.parent / f".{out.name}.replaced-{os.getpid()}"
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return summary
