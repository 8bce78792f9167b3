"""Gait events and stance of the instrumented leg from the shank gyroscope.

The sagittal angular rate of the shank (positive: the distal end swings forward) has one
large positive peak per stride, in mid-swing. Around it, the standard shank-gyroscope
detectors (Aminian et al. 2002, Salarian et al. 2004) place the events:

- toe-off: the minimum of the rate in the ``to_window_frac`` x stride before the
  mid-swing peak (the shank rotating backward fastest as the foot leaves the floor);
- initial contact: the zero crossing (positive -> negative) after the mid-swing peak:
  the shank at its most forward inclination, the foot furthest ahead (terminal swing
  ends; without an impact transient this is the instant the heel lands).

The stance of the instrumented leg runs from each initial contact to the next toe-off.
Standing still has no mid-swing peak (the rate stays far below ``swing_peak_min_rad_s``),
so it has no events and no stance propagation: the hip is held there
(:mod:`legtrack.kinematics.hip_gap`).

Strides are initial contact to initial contact; their spatio-temporal parameters
(stride time, stance time and %, cadence) with mean, standard deviation and coefficient
of variation are :func:`gait_parameters`; ``gait_events.csv`` is
:func:`write_gait_events_csv` (docs/session-format.md, "Gait events").
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.csvio import atomic_write_text
from ..rotations import quat_rotate
from ..sigproc import butter2_lowpass, filtfilt, find_peaks


@dataclass(frozen=True)
class GaitEventParams:
    """Parameters of the shank-gyroscope event detector.

    Attributes
    ----------
    lowpass_hz : float
        Zero-phase low-pass (2nd-order Butterworth, run forward and backward) of the
        sagittal rate before detection (Hz). Default 12.
    swing_peak_min_rad_s : float
        A mid-swing peak reaches at least this rate (rad/s). Default 1.5 (86 deg/s;
        standing sway stays below 0.2 rad/s, slow walking peaks above 3).
    swing_peak_prominence_rad_s : float
        ... and stands out from its neighbourhood by this much (rad/s). Default 1.5.
    min_stride_s : float
        Mid-swing peaks closer than this are one peak (s). Default 0.4.
    max_stride_s : float
        Strides longer than this (a pause) are not strides (s). Default 2.5.
    to_window_frac : float
        Toe-off is searched over this fraction of the median stride before the mid-swing
        peak. Default 0.4.
    ic_feature : {"zero_crossing", "minimum"}
        Initial contact at the zero crossing after the mid-swing peak (default; the
        simulator's kinematic contact, docs/gait.md) or at the first local minimum after
        that crossing (the classic detector's feature; on real walking with a foot-strike
        transient it lies 30-60 ms later, closer to the impact).
    """

    lowpass_hz: float = 12.0
    swing_peak_min_rad_s: float = 1.5
    swing_peak_prominence_rad_s: float = 1.5
    min_stride_s: float = 0.4
    max_stride_s: float = 2.5
    to_window_frac: float = 0.4
    ic_feature: str = "zero_crossing"

    def __post_init__(self):
        if self.ic_feature not in ("zero_crossing", "minimum"):
            raise ValueError(f"GaitEventParams.ic_feature must be 'zero_crossing' or 'minimum', got {self.ic_feature!r}")


@dataclass(frozen=True)
class GaitEvents:
    """Initial contacts and toe-offs of one leg (s, session clock), sorted."""

    initial_contact_s: np.ndarray
    toe_off_s: np.ndarray


def sagittal_rate(gyr_rad_s: np.ndarray, q_segment_sensor) -> np.ndarray:
    """Sagittal angular rate of a segment, positive when its distal end swings forward.

    Segment x points proximally, y anteriorly, z = x cross y to the subject's left on
    either leg (docs/session-format.md): the distal end (-x) swings forward (+y) with a
    negative rate about z, on a right leg and on a left leg alike.

    Parameters
    ----------
    gyr_rad_s : ndarray (N, 3)
        Gyroscope, sensor frame, rad/s.
    q_segment_sensor : array (4,)
        Mounting (session.toml).

    Returns
    -------
    ndarray (N,), rad/s
    """
    g = np.asarray(gyr_rad_s, float)
    w = quat_rotate(np.broadcast_to(np.asarray(q_segment_sensor, float), g.shape[:-1] + (4,)), g)[:, 2]
    return -w


def _lowpass(x: np.ndarray, fs_hz: float, fc_hz: float) -> np.ndarray:
    if fc_hz >= 0.45 * fs_hz or len(x) < 16:
        return x
    b, a = butter2_lowpass(fc_hz / (0.5 * fs_hz))
    return filtfilt(b, a, x)


def _vertex(w: np.ndarray, j: int, dt: float) -> float:
    """Offset (s) of the vertex of the parabola through samples j-1, j, j+1 (0 at an edge)."""
    if j <= 0 or j + 1 >= w.shape[0]:
        return 0.0
    y0, y1, y2 = w[j - 1], w[j], w[j + 1]
    den = y0 - 2 * y1 + y2
    return 0.5 * dt * (y0 - y2) / den if den > 0 else 0.0


def detect_gait_events(time_s: np.ndarray, rate_rad_s: np.ndarray,
                       params: GaitEventParams | None = None) -> GaitEvents:
    """Initial contacts and toe-offs from the shank's sagittal rate (module docstring).

    Parameters
    ----------
    time_s : ndarray (N,)
        Increasing sample times, s.
    rate_rad_s : ndarray (N,)
        :func:`sagittal_rate` of the shank gyroscope, rad/s (non-finite samples are
        interpolated over).
    params : GaitEventParams, optional

    Returns
    -------
    GaitEvents
        Events at sub-sample times (linear interpolation of the zero crossing, parabola
        through the minimum).
    """
    p = params or GaitEventParams()
    t = np.asarray(time_s, float)
    w = np.asarray(rate_rad_s, float)
    ok = np.isfinite(w) & np.isfinite(t)
    empty = GaitEvents(np.zeros(0), np.zeros(0))
    if ok.sum() < 16:
        return empty
    t, w = t[ok], w[ok]
    dt = float(np.median(np.diff(t)))
    fs = 1.0 / dt
    tu = t[0] + np.arange(int(round((t[-1] - t[0]) * fs)) + 1) * dt   # uniform grid for the filter
    wu = _lowpass(np.interp(tu, t, w), fs, p.lowpass_hz)
    pk = find_peaks(wu, height=p.swing_peak_min_rad_s, prominence=p.swing_peak_prominence_rad_s,
                    distance=max(1, int(p.min_stride_s * fs)))
    if pk.shape[0] == 0:
        return empty
    stride = float(np.median(np.diff(pk))) * dt if pk.shape[0] > 1 else 1.0
    win = max(2, int(p.to_window_frac * stride * fs))
    ic, to = [], []
    for k, i in enumerate(pk):
        nxt = pk[k + 1] if k + 1 < pk.shape[0] else wu.shape[0] - 1
        neg = np.flatnonzero(wu[i:nxt] <= 0.0)
        if neg.shape[0]:
            j = i + int(neg[0])           # first sample at or below zero
            a, b = wu[j - 1], wu[j]
            if p.ic_feature == "zero_crossing":
                ic.append(tu[j - 1] + dt * (a / (a - b) if a != b else 1.0))
            else:
                while j + 1 < nxt and wu[j + 1] < wu[j]:
                    j += 1
                ic.append(tu[j] + _vertex(wu, j, dt))
        lo = max(0 if k == 0 else pk[k - 1] + 1, i - win)
        if i - lo >= 3:
            j = lo + int(np.argmin(wu[lo:i]))
            if lo < j < i - 1:            # an interior minimum: parabola through it
                to.append(tu[j] + _vertex(wu, j, dt))
    return GaitEvents(np.asarray(ic, float), np.asarray(to, float))


def stance_mask(time_s: np.ndarray, events: GaitEvents, max_stance_s: float = 2.0) -> np.ndarray:
    """(N,) bool: the leg is in stance (from an initial contact to the next toe-off).

    An initial contact without a toe-off within ``max_stance_s`` opens no stance.
    """
    t = np.asarray(time_s, float)
    out = np.zeros(t.shape, bool)
    to = np.asarray(events.toe_off_s, float)
    for a in np.asarray(events.initial_contact_s, float):
        later = to[to > a]
        if later.shape[0] and later[0] - a <= max_stance_s:
            out |= (t >= a) & (t < later[0])
    return out


@dataclass(frozen=True)
class Stride:
    """One stride of the instrumented leg (s): initial contact, its toe-off, next contact."""

    ic_s: float
    to_s: float
    next_ic_s: float

    @property
    def stride_s(self) -> float:
        return self.next_ic_s - self.ic_s

    @property
    def stance_s(self) -> float:
        return self.to_s - self.ic_s


def strides(events: GaitEvents, max_stride_s: float = GaitEventParams.max_stride_s) -> list:
    """Strides: consecutive initial contacts no more than ``max_stride_s`` apart with one
    toe-off between them."""
    ic = np.asarray(events.initial_contact_s, float)
    to = np.asarray(events.toe_off_s, float)
    out = []
    for a, b in zip(ic[:-1], ic[1:]):
        inside = to[(to > a) & (to < b)]
        if b - a <= max_stride_s and inside.shape[0] == 1:
            out.append(Stride(float(a), float(inside[0]), float(b)))
    return out


def gait_parameters(events: GaitEvents, max_stride_s: float = GaitEventParams.max_stride_s) -> dict:
    """Spatio-temporal parameters of the instrumented leg over its strides.

    Returns
    -------
    dict
        ``strides`` (count), ``initial_contacts``, ``toe_offs`` (counts) and, per
        parameter ``stride_time_s``, ``stance_time_s``, ``swing_time_s``,
        ``stance_percent`` (of the stride), ``cadence_steps_min`` (two steps per stride of
        one leg): ``{"mean", "sd", "cv_percent"}`` (None without strides).
    """
    st = strides(events, max_stride_s)
    out: dict = {"strides": len(st), "initial_contacts": int(len(events.initial_contact_s)),
                 "toe_offs": int(len(events.toe_off_s))}
    T = np.array([s.stride_s for s in st])
    S = np.array([s.stance_s for s in st])
    series = {"stride_time_s": T, "stance_time_s": S, "swing_time_s": T - S,
              "stance_percent": 100.0 * S / T if T.size else T, "cadence_steps_min": 120.0 / T if T.size else T}
    for k, v in series.items():
        if v.size == 0:
            out[k] = None
            continue
        m = float(np.mean(v))
        sd = float(np.std(v, ddof=1)) if v.size > 1 else 0.0
        out[k] = {"mean": m, "sd": sd, "cv_percent": 100.0 * sd / m if m else None}
    return out


def write_gait_events_csv(path, events: GaitEvents) -> None:
    """``gait_events.csv``: ``time_s,event,stride`` one row per event, in time order.

    ``event`` is ``initial_contact`` or ``toe_off``; ``stride`` numbers the strides from 0
    (the stride an event opens or lies in), empty for events outside every stride.
    Written atomically.
    """
    st = strides(events)
    rows = [(float(x), "initial_contact") for x in events.initial_contact_s] + \
           [(float(x), "toe_off") for x in events.toe_off_s]
    rows.sort()
    lines = ["time_s,event,stride"]
    for tt, kind in rows:
        k = next((i for i, s in enumerate(st) if s.ic_s - 1e-9 <= tt < s.next_ic_s - 1e-9), None)
        lines.append(f"{tt:.4f},{kind},{'' if k is None else k}")
    atomic_write_text(path, "\n".join(lines) + "\n")


def read_gait_events_csv(path) -> GaitEvents:
    """Read :func:`write_gait_events_csv`'s file back."""
    ic, to = [], []
    for line in Path(path).read_text(encoding="utf-8").splitlines()[1:]:
        if not line.strip():
            continue
        tt, kind = line.split(",")[:2]
        (ic if kind == "initial_contact" else to).append(float(tt))
    return GaitEvents(np.asarray(ic, float), np.asarray(to, float))
