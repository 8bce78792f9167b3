"""The strict linter of a session folder: every problem, not just the first.

:func:`validate_session` reads every file the way the pipeline does, but in collecting
mode, and adds data-quality checks the readers leave to the tracker: NaN or inf samples,
non-increasing or duplicate timestamps, time gaps, unit mistakes (deg/s for rad/s, g for
m/s^2, mm for m), a video whose decoded frame count differs from ``frames.csv``, and a
reference without the points hip, knee and ankle. It returns a
:class:`ValidationReport` with the problems and a summary (rates, durations, coverage).
"""
from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..constants import GRAVITY_M_S2
from ..errors import InputError, Problem
from .csvio import parse_numeric_csv
from .model import FRAMES_COLUMNS, IMU_COLUMNS, JOINT_COLUMNS, JOINTS, SEGMENTS, SessionConfig
from .opensim import params_from_session
from .reference import read_reference
from .session_io import parse_session_toml
from .video import VideoReader


@dataclass(frozen=True)
class ValidateParams:
    """Thresholds of the data-quality checks.

    Attributes
    ----------
    gap_factor : float
        A time step larger than this times the median step is a gap. Default 3.
    gyr_deg_s_limit_rad_s : float
        |gyr| above this (rad/s) for ``gyr_sustained_s`` looks like deg/s. Default 35 rad/s
        (2000 deg/s; a leg segment stays below about 20 rad/s).
    gyr_sustained_s : float
        How long |gyr| must stay above the limit. Default 0.1 s.
    gyr_median_max_rad_s : float
        A median |gyr| over the recording above this (rad/s) looks like deg/s. Default 15 rad/s (a vigorous 12 rad/s swing has a median of 8.5).
    acc_g_band_m_s2 : tuple of float
        A median |acc| inside this band (m/s^2) looks like units of g. Default (0.6, 1.6).
    acc_plausible_g : tuple of float
        The median |acc| must lie within these multiples of gravity. Default (0.5, 2.5).
    range_tolerance : float
        A value beyond this times the sensor's stated range (``acc_range_m_s2``,
        ``gyr_range_rad_s``) is a problem. Default 1.01.
    max_listed : int
        Runs of bad samples listed one by one per file and kind, then a count. Default 10.
    """

    gap_factor: float = 3.0
    gyr_deg_s_limit_rad_s: float = 35.0
    gyr_sustained_s: float = 0.1
    gyr_median_max_rad_s: float = 15.0
    acc_g_band_m_s2: tuple = (0.6, 1.6)
    acc_plausible_g: tuple = (0.5, 2.5)
    range_tolerance: float = 1.01
    max_listed: int = 10


@dataclass
class ValidationReport:
    """What :func:`validate_session` found.

    Attributes
    ----------
    root : Path
        The session folder.
    problems : list of Problem
        Every problem, in file order; empty when the session is valid.
    summary : dict
        ``"subject"``: ``{side, thigh_length_m, shank_length_m}``;
        ``"imu"``: ``segment -> {file, samples, start_s, duration_s, rate_hz, has_mag}``;
        ``"video"``: ``{file, frames, rate_hz, width_px, height_px}`` or absent;
        ``"reference"``: ``{file, samples, rate_hz, coverage_pct, joint_coverage_pct, longest_gap_s}``
        or absent.
    """

    root: Path
    problems: list = field(default_factory=list)
    summary: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary_lines(self) -> list[str]:
        """The summary as short human-readable lines."""
        out = [f"session {self.root}"]
        subj = self.summary.get("subject")
        if subj:
            out.append(f"subject: {subj['side']} leg, thigh {subj['thigh_length_m']:g} m, shank "
                       f"{subj['shank_length_m']:g} m")
        for seg, s in self.summary.get("imu", {}).items():
            out.append(f"imu {seg}: {s['file']}: {s['samples']} samples, {s['duration_s']:.3f} s from "
                       f"{s['start_s']:.3f} s, {s['rate_hz']:.2f} Hz, magnetometer {'yes' if s['has_mag'] else 'no'}")
        v = self.summary.get("video")
        if v is not None:
            size = f", {v['width_px']}x{v['height_px']} px" if v.get("width_px") else ""
            out.append(f"video: {v['file']}: {v['frames']} frames, {v['rate_hz']:.2f} Hz{size}")
        else:
            out.append("video: none (IMU-only session)")
        r = self.summary.get("reference")
        if r is not None:
            per = ", ".join(f"{j} {c:.1f}%" for j, c in r["joint_coverage_pct"].items())
            out.append(f"reference: {r['file']}: {r['samples']} samples, {r['rate_hz']:.2f} Hz, coverage "
                       f"{r['coverage_pct']:.1f}% ({per}), longest gap {r['longest_gap_s']:.3f} s")
        else:
            out.append("reference: none")
        return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive ``(start, end)`` index runs where ``mask`` is true."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


def _lines(a: int, b: int) -> str:
    """Data-row indices (0-based) as file lines (the header is line 1)."""
    return f"line {a + 2}" if a == b else f"lines {a + 2}-{b + 2}"


class _Checker:
    def __init__(self, root: Path, params: ValidateParams):
        self.root, self.params = root, params
        self.problems: list = []
        self.summary: dict = {}

    def add(self, file, where, message):
        self.problems.append(Problem(str(file), where, message))

    def add_runs(self, file, mask, describe):
        """One problem per run of true ``mask`` rows (at most ``max_listed``, then a count)."""
        runs = _runs(mask)
        for a, b in runs[:self.params.max_listed]:
            self.add(file, _lines(a, b), describe(a, b))
        if len(runs) > self.params.max_listed:
            a = runs[self.params.max_listed][0]
            self.add(file, _lines(a, runs[-1][1]), f"... and {len(runs) - self.params.max_listed} more such runs")

    # -- time axes ----------------------------------------------------------------------------------
    def check_time(self, file, t: np.ndarray, what: str = "samples", gaps: bool = True, unreadable=None):
        """Finite, strictly increasing, no gaps; returns the median step (s) or NaN.

        ``unreadable`` (N,) marks cells already reported as unreadable (not reported again).
        """
        bad = ~np.isfinite(t)
        shown = bad if unreadable is None else bad & ~unreadable
        self.add_runs(file, shown, lambda a, b: "column time_s: expected finite times in seconds")
        idx = np.flatnonzero(~bad)
        if idx.size < 2:
            return math.nan
        tt = t[idx]
        d = np.diff(tt)
        for k in np.flatnonzero(d <= 0)[:self.params.max_listed]:
            i, j = idx[k], idx[k + 1]
            kind = "duplicate" if d[k] == 0 else "decreasing"
            self.add(file, f"line {j + 2}, column time_s",
                     f"{kind} timestamp {t[j]:.9g} after {t[i]:.9g} (line {i + 2}): expected strictly increasing time")
        n_bad = int(np.sum(d <= 0))
        if n_bad > self.params.max_listed:
            self.add(file, "column time_s", f"... and {n_bad - self.params.max_listed} more non-increasing timestamps")
        pos = d[d > 0]
        if pos.size == 0:
            return math.nan
        med = float(np.median(pos))
        if gaps:
            big = np.flatnonzero(d > self.params.gap_factor * med)
            for k in big[:self.params.max_listed]:
                i, j = idx[k], idx[k + 1]
                self.add(file, f"lines {i + 2}-{j + 2}, column time_s",
                         f"time gap of {d[k]:.4g} s between {what} ({d[k] / med:.1f} times the median step "
                         f"{med:.4g} s)")
            if big.size > self.params.max_listed:
                self.add(file, "column time_s", f"... and {big.size - self.params.max_listed} more time gaps")
        return med

    # -- IMU ------------------------------------------------------------------------------------------
    def check_imu(self, seg: str, path: Path, gravity: float, ranges: dict | None = None):
        """``ranges``: ``{"gyr": gyr_range_rad_s, "acc": acc_range_m_s2}`` from session.toml (None = unknown)."""
        with np.errstate(over="ignore", invalid="ignore"):  # absurd values (1e308) are reported, not warned
            return self._check_imu(seg, path, gravity, ranges)

    def _check_imu(self, seg, path, gravity, ranges):
        p = self.params
        a, unreadable, found = parse_numeric_csv(path, IMU_COLUMNS, allow_empty=IMU_COLUMNS[1:])
        self.problems.extend(found)
        if a is None:
            return None
        t, gyr, acc, mag = a[:, 0], a[:, 1:4], a[:, 4:7], a[:, 7:10]
        med = self.check_time(path, t, unreadable=unreadable[:, 0])
        for name, block, cols in (("gyr", gyr, IMU_COLUMNS[1:4]), ("acc", acc, IMU_COLUMNS[4:7])):
            nonfin = ~np.isfinite(block) & ~unreadable[:, [IMU_COLUMNS.index(c) for c in cols]]

            def describe(a_, b_, nonfin=nonfin, block=block, cols=cols, name=name):
                which = [c for k, c in enumerate(cols) if nonfin[a_:b_ + 1, k].any()]
                run = block[a_:b_ + 1]
                has_inf, has_nan = bool(np.isinf(run).any()), bool(np.isnan(run).any())
                kind = "NaN or inf" if has_inf and has_nan else "inf" if has_inf else "NaN or empty"
                return (f"{kind} values in {', '.join(which)} ({b_ - a_ + 1} sample{'s' if b_ > a_ else ''}): "
                        f"expected finite {'rad/s' if name == 'gyr' else 'm/s^2'}")
            self.add_runs(path, nonfin.any(axis=1), describe)
        has_mag = bool(np.isfinite(mag).any())
        if has_mag:
            self.add_runs(path, ~np.isfinite(mag).all(axis=1) & ~unreadable[:, 7:10].any(axis=1),
                          lambda a_, b_: f"missing or non-finite magnetometer values ({b_ - a_ + 1} samples) in a "
                                         "file that has a magnetometer: expected finite uT (or all mag cells empty)")
        # A sensor cannot read beyond its saturation limit: wrong units or a wrong range.
        for name, block, cols, unit in (("gyr", gyr, IMU_COLUMNS[1:4], "rad/s"), ("acc", acc, IMU_COLUMNS[4:7], "m/s^2")):
            limit = (ranges or {}).get(name)
            peak = float(np.max(np.abs(block), initial=0.0, where=np.isfinite(block)))
            if limit is not None and peak > p.range_tolerance * limit:
                key = f"imu.{seg}.{'gyr_range_rad_s' if name == 'gyr' else 'acc_range_m_s2'}"
                self.add(path, f"columns {', '.join(cols)}",
                         f"values up to {peak:.4g} {unit} exceed the sensor's range {key} = {limit:g}: wrong units "
                         "or wrong range?")
        # Unit mistakes.
        gn = np.linalg.norm(gyr, axis=1)
        gn = gn[np.isfinite(gn)]
        if gn.size:
            gmed = float(np.median(gn))
            above = np.linalg.norm(gyr, axis=1) > p.gyr_deg_s_limit_rad_s
            longest = max((b - a_ + 1 for a_, b in _runs(above)), default=0)
            sustained = med > 0 and longest * med >= p.gyr_sustained_s
            why = []
            if gmed > p.gyr_median_max_rad_s:
                why.append(f"median |gyr| is {gmed:.3g} rad/s")
            if sustained:
                why.append(f"|gyr| stays above {p.gyr_deg_s_limit_rad_s:g} rad/s for {longest * med:.3g} s")
            if why:
                self.add(path, "columns gyr_x_rad_s, gyr_y_rad_s, gyr_z_rad_s",
                         " and ".join(why) + ": looks like deg/s: convert to rad/s (multiply by pi/180)")
        an = np.linalg.norm(acc, axis=1)
        an = an[np.isfinite(an)]
        if an.size:
            amed = float(np.median(an))
            lo, hi = p.acc_g_band_m_s2
            if lo <= amed <= hi:
                self.add(path, "columns acc_x_m_s2, acc_y_m_s2, acc_z_m_s2",
                         f"median |acc| is {amed:.3g}, near 1 instead of g = {gravity:g} m/s^2: looks like units of g: "
                         f"convert to m/s^2 (multiply by {gravity:g})")
            elif not p.acc_plausible_g[0] * gravity <= amed <= p.acc_plausible_g[1] * gravity:
                self.add(path, "columns acc_x_m_s2, acc_y_m_s2, acc_z_m_s2",
                         f"median |acc| is {amed:.3g} m/s^2, expected about g = {gravity:g} m/s^2 (an accelerometer "
                         "reads gravity at rest; is gravity removed, or are the units not m/s^2?)")
        fin = np.isfinite(t)
        tf = t[fin]
        s = {"file": _rel(path, self.root), "samples": int(len(t)),
             "start_s": float(tf[0]) if tf.size else math.nan,
             "duration_s": float(tf[-1] - tf[0]) if tf.size else math.nan,
             "rate_hz": 1.0 / med if med > 0 else math.nan, "has_mag": has_mag}
        self.summary.setdefault("imu", {})[seg] = s
        return tf

    # -- camera -------------------------------------------------------------------------------------------
    def check_camera(self, video: Path | None, frames: Path | None, fps: float | None, size):
        n_video = None
        w = h = None
        if video is not None:
            if not video.is_file():
                self.add(video, "", "missing file (named by key camera.file in session.toml)")
            else:
                n_video, w, h = _count_video_frames(video)
                if n_video is None:
                    self.add(video, "", "cannot open the video with OpenCV (unknown container or codec?)")
                elif n_video == 0:
                    self.add(video, "", "the video has no decodable frames")
                elif size is not None and None not in size and (w, h) != tuple(size):
                    self.add(video, "frame 0", f"frames are {w}x{h} px but session.toml says camera.width_px x "
                                               f"camera.height_px = {size[0]}x{size[1]}")
        times = None
        rate = fps if fps else math.nan
        if frames is not None:
            if not frames.is_file():
                self.add(frames, "", "missing file (named by key camera.frames in session.toml)")
            else:
                a, unreadable, found = parse_numeric_csv(frames, FRAMES_COLUMNS)
                self.problems.extend(found)
                if a is not None:
                    idx = a[:, 0]
                    wrong = np.flatnonzero((idx != np.arange(len(idx))) & ~unreadable[:, 0])
                    if wrong.size:
                        k = wrong[0]
                        self.add(frames, f"line {k + 2}, column frame",
                                 f"expected frame number {k}, got {idx[k]:g} (frames are numbered 0, 1, 2, ... "
                                 f"in order; {wrong.size} row(s) differ)")
                    med = self.check_time(frames, a[:, 1], what="frames", unreadable=unreadable[:, 1])
                    times = a[:, 1]
                    if med > 0:
                        rate = 1.0 / med
                    if n_video and len(a) != n_video:
                        self.add(frames, "", f"{len(a)} rows but the video {video.name} decodes to {n_video} frames: "
                                             "expected one row per decoded frame")
        if video is not None or frames is not None:
            n = len(times) if times is not None else n_video
            self.summary["video"] = {"file": _rel(video, self.root) if video else "", "frames": n if n else 0,
                                     "rate_hz": rate, "width_px": w, "height_px": h}
        return times

    # -- reference ----------------------------------------------------------------------------------------
    def check_reference(self, path: Path, subject_lengths):
        with np.errstate(over="ignore", invalid="ignore"):
            return self._check_reference(path, subject_lengths)

    def _check_reference(self, path: Path, subject_lengths):
        if not path.is_file():
            self.add(path, "", "missing file (named by key reference.file in session.toml)")
            return None
        suf = path.suffix.lower()
        if suf == ".csv":
            a, unreadable, found = parse_numeric_csv(path, JOINT_COLUMNS, allow_empty=JOINT_COLUMNS[1:])
            self.problems.extend(found)
            if a is None:
                return None
            t, pts, t_bad = a[:, 0], a[:, 1:].reshape(-1, 3, 3), unreadable[:, 0]
        else:
            try:
                ref = read_reference(path)
            except InputError as e:
                self.problems.extend(e.problems)
                return None
            t, pts, t_bad = ref.time_s, ref.points_m, None
        med = self.check_time(path, t, gaps=False, unreadable=t_bad)
        ok = np.isfinite(pts).all(axis=-1)  # (N, 3)
        all_ok = ok.all(axis=1)
        gaps = [b - a_ + 1 for a_, b in _runs(~all_ok)]
        longest = max(gaps, default=0) * (med if med > 0 else 0.0)
        self.summary["reference"] = {
            "file": _rel(path, self.root), "samples": int(len(t)), "rate_hz": 1.0 / med if med > 0 else math.nan,
            "coverage_pct": 100.0 * float(all_ok.mean()) if len(t) else 0.0,
            "joint_coverage_pct": {j: 100.0 * float(ok[:, k].mean()) if len(t) else 0.0 for k, j in enumerate(JOINTS)},
            "longest_gap_s": float(longest)}
        if len(t) and not all_ok.any():
            self.add(path, "", "no sample has all three points hip, knee, ankle")
        # Segment lengths: catches mm read as m.
        if subject_lengths is not None and all_ok.any():
            for k, (seg, length) in enumerate(subject_lengths.items()):
                d = float(np.median(np.linalg.norm(pts[all_ok, k] - pts[all_ok, k + 1], axis=-1)))
                if not length > 0:
                    continue
                ratio = d / length
                pair = f"{JOINTS[k]}-{JOINTS[k + 1]}"
                if 300 < ratio < 3000:
                    self.add(path, f"columns {JOINTS[k]}_*, {JOINTS[k + 1]}_*",
                             f"median {pair} distance is {d:.4g} m, subject.{seg}_length_m is {length:g} m: looks "
                             "like mm: convert to m")
                elif not 0.5 < ratio < 2.0:
                    self.add(path, f"columns {JOINTS[k]}_*, {JOINTS[k + 1]}_*",
                             f"median {pair} distance is {d:.4g} m, far from subject.{seg}_length_m = {length:g} m")
        fin = t[np.isfinite(t)]
        return fin


def _rel(path: Path, root: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return str(path)


def _count_video_frames(path: Path):
    """``(frames, width, height)`` by reading the whole video; ``(None, None, None)`` if unreadable."""
    try:
        reader = VideoReader(path)
    except InputError:
        return None, None, None
    with reader:
        try:
            img = reader.first_frame()
        except InputError:
            return 0, None, None
        h, w = img.shape[:2]
        return 1 + reader.count_frames(), w, h


#: The keys of each table of session.toml (the spec's), for the misspelt-key check.
TABLE_KEYS = {
    "": ("format", "name", "description", "subject", "world", "imu", "camera", "markers", "reference"),
    "subject": ("side", "thigh_length_m", "shank_length_m"),
    "world": ("gravity_m_s2", "magnetic_field_uT"),
    "imu": ("thigh", "shank"),
    "imu.thigh": ("file", "q_segment_sensor", "p_sensor_knee_m", "acc_range_m_s2", "gyr_range_rad_s"),
    "imu.shank": ("file", "q_segment_sensor", "p_sensor_knee_m", "acc_range_m_s2", "gyr_range_rad_s"),
    "camera": ("file", "frames", "fps", "t0_s", "width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px",
               "distortion", "q_world_camera", "p_world_camera_m", "clock", "time_offset_s", "clock_drift_ppm"),
    "markers": ("color", "side_m", "hip", "knee", "ankle"),
    "markers.hip": ("segment", "offset_m"),
    "markers.knee": ("segment", "offset_m"),
    "markers.ankle": ("segment", "offset_m"),
    "reference": ("file", "q_world_reference", "p_world_reference_m", "clock", "time_offset_s", "clock_drift_ppm"),
    "opensim": ("heading_deg",),
}


#: Optional keys: a misspelt one is silently ignored by the reader (a misspelt required key
#: is reported by the reader itself, with the spelling it found).
OPTIONAL_KEYS = frozenset({"name", "description", "camera", "markers", "reference", "acc_range_m_s2",
                           "gyr_range_rad_s", "frames", "t0_s", "distortion", "clock", "time_offset_s",
                           "clock_drift_ppm", "heading_deg"})


def _misspelt_keys(checker: "_Checker", file, doc: dict) -> None:
    """Unknown keys that look like a misspelt optional key (``frame`` for ``frames``) are
    problems: the reader would ignore them. Other unknown keys are allowed (the spec lets
    tools add optional keys)."""
    for table, known in TABLE_KEYS.items():
        node = doc
        for part in table.split(".") if table else ():
            node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            continue
        for key in node:
            if not isinstance(key, str) or key in known:
                continue
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.75)
            if close and close[0] in OPTIONAL_KEYS and close[0] not in node:
                name = f"{table}.{key}" if table else key
                checker.add(file, f"key {name}", f"unknown key: did you mean {close[0]!r}? (it would be ignored)")


def _doc_str(doc, *keys):
    """A string at ``doc[k1][k2]...`` or None (for files named by a session.toml that has errors)."""
    node = doc
    for k in keys:
        if not isinstance(node, dict) or k not in node:
            return None
        node = node[k]
    return node if isinstance(node, str) else None


def _overlap(checker: _Checker, file, what: str, t, imu_span):
    t = None if t is None else np.asarray(t)[np.isfinite(t)]
    if t is None or imu_span is None or len(t) == 0:
        return
    lo, hi = imu_span
    t0, t1 = float(t.min()), float(t.max())
    if t1 < lo or t0 > hi:
        checker.add(file, "column time_s", f"{what} times {t0:.3f}..{t1:.3f} s do not overlap the IMU times "
                                           f"{lo:.3f}..{hi:.3f} s: expected one session clock")


def validate_session(path, params: ValidateParams = ValidateParams()) -> ValidationReport:
    """Check a session folder against the format and for data-quality problems.

    Parameters
    ----------
    path : path
        The session folder.
    params : ValidateParams
        Thresholds of the data-quality checks.

    Returns
    -------
    ValidationReport
        ``problems`` lists every problem found (``file``, ``where``, ``message``), empty
        for a valid session; ``summary`` describes what was read.
    """
    root = Path(path)
    c = _Checker(root, params)
    report = ValidationReport(root, c.problems, c.summary)
    if not root.is_dir():
        c.add(root, "", "session folder not found" if not root.exists() else "not a folder: expected a session folder")
        return report
    toml_path = root / "session.toml"
    if not toml_path.is_file():
        c.add(toml_path, "", "missing file: every session folder needs a session.toml")
        return report
    try:
        text = toml_path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        c.add(toml_path, f"byte {e.start}", "not UTF-8 text (TOML files are UTF-8)")
        return report
    except OSError as e:
        c.add(toml_path, "", f"cannot read the file ({e.strerror})")
        return report
    cfg: SessionConfig | None = parse_session_toml(text, str(toml_path), problems=c.problems)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return report
    _misspelt_keys(c, toml_path, doc)
    try:
        params_from_session(doc, str(toml_path))
    except InputError as e:
        c.problems.extend(e.problems)
    if cfg is not None:
        c.summary["subject"] = {"side": cfg.subject.side, "thigh_length_m": cfg.subject.thigh_length_m,
                                "shank_length_m": cfg.subject.shank_length_m}
    gravity = cfg.world.gravity_m_s2 if cfg else GRAVITY_M_S2
    spans = []
    for seg in SEGMENTS:
        name = cfg.imus[seg].file if cfg else _doc_str(doc, "imu", seg, "file")
        if name is None:
            continue
        p = root / name
        if not p.is_file():
            c.add(p, "", f"missing file (named by key imu.{seg}.file in session.toml)")
            continue
        ranges = {"gyr": cfg.imus[seg].gyr_range_rad_s, "acc": cfg.imus[seg].acc_range_m_s2} if cfg else None
        t = c.check_imu(seg, p, gravity, ranges)
        if t is not None and t.size:
            spans.append((float(np.min(t)), float(np.max(t))))
    imu_span = None
    if len(spans) == 2:
        (a0, a1), (b0, b1) = spans
        if a1 < b0 or b1 < a0:
            c.add(root / "session.toml", "key imu", f"the thigh IMU ({a0:.3f}..{a1:.3f} s) and the shank IMU "
                                                    f"({b0:.3f}..{b1:.3f} s) do not overlap in time")
        imu_span = (min(a0, b0), max(a1, b1))
    if isinstance(doc.get("camera"), dict):
        cam = cfg.camera if cfg else None
        video = cam.file if cam else _doc_str(doc, "camera", "file")
        frames = cam.frames if cam else _doc_str(doc, "camera", "frames")
        size = (cam.width_px, cam.height_px) if cam else None
        times = c.check_camera(root / video if video else None, root / frames if frames else None,
                               cam.fps if cam else None, size)
        if cam is not None and times is not None:
            times = cam.clock.to_session(times)    # a declared own clock: compare on the session clock
        _overlap(c, root / frames if frames else root / "session.toml", "frame", times, imu_span)
    if isinstance(doc.get("reference"), dict):
        ref = cfg.reference.file if cfg else _doc_str(doc, "reference", "file")
        if ref is not None:
            lengths = {"thigh": cfg.subject.thigh_length_m, "shank": cfg.subject.shank_length_m} if cfg else None
            t = c.check_reference(root / ref, lengths)
            if cfg is not None and t is not None:
                t = cfg.reference.clock.to_session(t)
            _overlap(c, root / ref, "reference", t, imu_span)
    return report
