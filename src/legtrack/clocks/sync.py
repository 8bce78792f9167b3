"""Offset and drift of a device clock (camera, optical reference) against the IMU (session) clock.

The signal both sides see is each segment's angular rate about the knee's hinge axis
(the segment ``z`` axis, which points to the subject's left):

- from the gyroscope: ``w_sensor . z_sensor``, ``z_sensor`` the segment's ``z`` in the
  sensor frame (``q_segment_sensor`` of ``session.toml``);
- from the device's joint centres (camera frame or reference frame): the segment's unit
  long axis ``x`` (hip - knee for the thigh, knee - ankle for the shank) and its central
  difference give ``(x cross dx/dt) . z``, where ``z`` is the hinge axis in the device
  frame, the direction of ``x_thigh cross x_shank`` in the frames where the knee is
  flexed (it points along ``+z`` when the knee flexes, whichever the leg), interpolated
  in time between them and made perpendicular to each segment's ``x`` (the axis turns in
  the device's frame with the hip's ab/adduction and rotation, as it does with the
  gyroscope's segment).

Device sample ``k`` at device time ``t_k`` shows the motion at session time ``t_k - L``:
the lag ``L`` is found by correlating the device samples with the gyroscope signal
interpolated at ``t_k - L``: first over the whole recording and ``+-max_offset_s`` (the
standing start and the ramp make the peak unique; the stride's period would not), then in
overlapping windows near that lag, each peak refined by parabolic interpolation. In the
windows the device's rates (central differences of its directions over the neighbouring
samples, then smoothed) are compared with the IMUs' hinge angle (the integrated rate)
sampled at those same neighbouring device times minus the lag and put through the same
difference and smoothing, so that both sides pass through one operator
(``SyncParams.window_signal = "matched"``). With
the spec's clock model ``t_session = (t_device - time_offset_s) / (1 + 1e-6 drift_ppm)``
the lag is linear in device time, ``L = (time_offset_s + e t_device) / (1 + e)``,
``e = 1e-6 drift_ppm``; a robust (Huber, then 3-sigma trimmed) straight-line fit of the
window lags gives offset and drift with their standard errors.

The confidence (0..1) is the product of the windows' median peak correlation, the
fraction of windows that agree with the line, and how distinct the whole-recording peak
``r0`` is from the best one more than 0.15 s away, ``r2``: ``(r0 - r2) / (1 - r2)``, full
at 0.3 or more (walking is periodic: the next stride always correlates well).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..io.model import ClockConfig
from ..rotations import quat_conj, quat_rotate

__all__ = ["SyncParams", "ClockEstimate", "ClockWarning", "imu_hinge_rates", "imu_hinge_angles", "device_hinge_rates",
           "device_hinge_rate_samples", "estimate_clock", "synchronise", "warn_if_low", "with_reference_clock"]

DEVICES = ("camera", "reference")


@dataclass(frozen=True)
class SyncParams:
    """Settings of the clock estimate.

    Attributes
    ----------
    max_offset_s : float
        Largest offset searched over the whole recording, s. Default 1.0 s (the lag search
        must stay below a stride, ~1.1 s, minus the true offset where the recording has no
        standing start).
    coarse_step_s : float
        Lag step of the whole-recording search, s. Default 0.005 s.
    window_s, window_step_s : float
        Window length and spacing of the per-window lags, s. Defaults 4 s and 1 s.
    window_search_s : float
        Per-window search half-range around the whole-recording lag, s. Default 0.06 s.
    lag_step_s : float
        Per-window lag step before parabolic refinement, s. Default 0.002 s.
    min_flexion_deg : float
        Frames with the knee flexed at least this much define the hinge axis in the device
        frame, degrees. Default 15.
    min_window_correlation : float
        Windows whose peak correlation is below this are left out. Default 0.5.
    min_confidence : float
        An estimate is applied when its confidence reaches this (0..1). Default 0.5.
    min_drift_span_s : float
        The drift is fitted only when the windows span at least this long, s (else it is
        taken as 0). Default 8 s.
    smooth_samples : float
        Both signals are low-passed by the same Gaussian (zero phase: no lag) of this
        standard deviation in device samples, which takes out most of the noise that the
        differentiation of the device's directions adds; 0 = off. Default 0.8.
    min_drift_significance : float
        The fitted drift is applied only when it is at least this many standard errors
        from 0; else the times are converted with the offset alone (the mean lag: drift 0)
        and the fitted drift is reported with its standard error. Default 2 (a drift the
        data cannot tell from 0 at 95 % is not applied). 0 = always applied.
    weight_windows : bool
        Weight each window's lag in the line fit by its expected inverse variance,
        ``n r / (1 - r^2) x`` the peak's curvature (``n`` samples, ``r`` peak correlation):
        a window of standing or of blurred motion counts less. Default True.
    window_signal : str
        What the per-window lags correlate the device's rates with: ``"rate"``, the IMUs'
        rates (both sides smoothed alike), or ``"matched"`` (default), the IMUs' integrated
        angle sampled at the device's own neighbouring sample times (minus the lag),
        differenced and smoothed exactly as the device's rates are. A central difference over
        two frames on one side and none on the other moves each window's peak by a fraction of
        a millisecond, differently in each window; with the same operator on both sides the
        drift's standard error halves on simulated lab sessions (bench/sync_mount.py). The
        whole-recording search always uses the rates. (The segments' angles themselves,
        correlated with the IMUs' integrated angles after a per-window detrend, were tried
        and gave a larger standard error than the rates.)
    axis_smooth_s : float
        For the camera: the hinge axis in its frame (from the two segments' directions, per
        frame) is low-passed by a zero-phase Gaussian of this standard deviation, s, before
        the rates are taken about it; its per-frame estimate carries the depth noise of both
        segments. Default 0.5 s (0 = off). On simulated sessions the camera's drift standard
        error went from 8.4 to 5.0 ppm (`clean`) and 7.9 to 5.5 (`lab`); the price is a
        bias of the offset of about 0.5 ms (the axis also turns within a stride, with the
        hip's ab/adduction and rotation, and the low-pass takes that out).
    reference_axis_smooth_s : float
        The same for the optical reference. Default 0 (off): its joint centres are precise,
        the low-pass left its drift's standard error as it was and biased its offset by
        0.3 ms at 0.1 s, 0.7 ms at 0.5 s.
    """

    max_offset_s: float = 1.0
    coarse_step_s: float = 0.005
    window_s: float = 4.0
    window_step_s: float = 1.0
    window_search_s: float = 0.06
    lag_step_s: float = 0.002
    min_flexion_deg: float = 15.0
    min_window_correlation: float = 0.5
    min_confidence: float = 0.5
    min_drift_span_s: float = 8.0
    smooth_samples: float = 0.8
    min_drift_significance: float = 2.0
    weight_windows: bool = True
    window_signal: str = "matched"
    axis_smooth_s: float = 0.5
    reference_axis_smooth_s: float = 0.0

    def __post_init__(self):
        if self.window_signal not in ("rate", "matched"):
            raise ValueError(f"SyncParams.window_signal must be rate or matched, got {self.window_signal!r}")
        for name in ("axis_smooth_s", "reference_axis_smooth_s", "smooth_samples"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"SyncParams.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("max_offset_s", "coarse_step_s", "window_s", "window_step_s", "window_search_s", "lag_step_s",
                     "min_drift_span_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SyncParams.{name} must be > 0, got {getattr(self, name)}")



@dataclass(frozen=True)
class ClockEstimate:
    """How a device's clock maps to the session clock, and how it was found.

    Attributes
    ----------
    device : str
        ``"camera"`` or ``"reference"``.
    source : str
        ``"session"`` (declared on the session clock: times unchanged), ``"declared"``
        (``clock = "own"`` with offset and drift given), ``"estimated"`` (from the data) or
        ``"none"`` (no estimate possible: times unchanged).
    offset_s, drift_ppm : float
        The clock model (spec, section Clocks); NaN when nothing was estimated.
    offset_sd_s, drift_sd_ppm : float
        Standard errors of the estimate (NaN when declared); ``drift_sd_ppm`` is that of the
        fitted drift ``drift_fit_ppm``.
    drift_fit_ppm : float
        The drift fitted to the window lags (NaN when not fitted). ``drift_ppm`` is the
        drift applied: the fitted one when it is significant
        (``SyncParams.min_drift_significance``), else 0.
    drift_applied : bool
        ``drift_ppm`` is the fitted drift (False: the drift was not significant or not
        fitted, and the offset is the recording's mean lag).
    confidence : float
        0..1 (module docstring); 1 for a declared clock.
    applied : bool
        The device's times were converted with this model.
    peak_correlation : float
        Median peak correlation of the windows used.
    n_windows, n_inliers : int
    window_time_s, window_lag_s, window_correlation : ndarray (W,)
        Per-window centre (device clock), lag and peak correlation.
    message : str
        One line for the user.
    """

    device: str
    source: str
    offset_s: float = float("nan")
    drift_ppm: float = float("nan")
    offset_sd_s: float = float("nan")
    drift_sd_ppm: float = float("nan")
    confidence: float = 0.0
    applied: bool = False
    peak_correlation: float = float("nan")
    n_windows: int = 0
    n_inliers: int = 0
    window_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    window_lag_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    window_correlation: np.ndarray = field(default_factory=lambda: np.zeros(0))
    message: str = ""
    drift_fit_ppm: float = float("nan")
    drift_applied: bool = False

    def to_session(self, t_device_s) -> np.ndarray:
        """Device times -> session times (unchanged unless :attr:`applied`)."""
        t = np.asarray(t_device_s, float)
        if not self.applied:
            return t.copy()
        return (t - self.offset_s) / (1.0 + 1e-6 * self.drift_ppm)

    def as_dict(self) -> dict:
        """JSON-ready summary (``run.json``, ``evaluation.json``)."""
        def f(x, n):
            x = float(x)
            return round(x, n) if np.isfinite(x) else None
        return {"source": self.source, "applied": bool(self.applied), "offset_s": f(self.offset_s, 6),
                "drift_ppm": f(self.drift_ppm, 2), "offset_sd_s": f(self.offset_sd_s, 6),
                "drift_sd_ppm": f(self.drift_sd_ppm, 2), "drift_fit_ppm": f(self.drift_fit_ppm, 2),
                "drift_applied": bool(self.drift_applied), "confidence": f(self.confidence, 3),
                "peak_correlation": f(self.peak_correlation, 3), "windows": int(self.n_windows),
                "windows_agreeing": int(self.n_inliers), "message": self.message}


# ---------------------------------------------------------------------------------------------
# Signals
# ---------------------------------------------------------------------------------------------

def imu_hinge_rates(session) -> list:
    """Each IMU's rate about its segment ``z`` (rad/s): ``[(time_s (N,), rate (N,)), ...]`` thigh, shank.

    The gyroscope bias is taken out as the median rate of the first second.
    """
    out = []
    for seg in ("thigh", "shank"):
        rec = session.imu[seg]
        z_sensor = quat_rotate(quat_conj(session.config.imus[seg].q_segment_sensor), np.array([0.0, 0.0, 1.0]))
        r = rec.gyr_rad_s @ z_sensor
        ok = np.isfinite(r) & np.isfinite(rec.time_s)
        t, r = rec.time_s[ok], r[ok]
        first = t <= t[0] + 1.0 if t.size else np.zeros(0, bool)
        out.append((t, r - (np.median(r[first]) if first.any() else 0.0)))
    return out


def device_hinge_rates(time_s, p_joints_m, min_flexion_deg: float = 15.0, axis_smooth_s: float = 0.0):
    """Segment rates about the hinge axis from joint centres in a device's own frame.

    Parameters
    ----------
    time_s : (F,) device clock, s.
    p_joints_m : (F, 3, 3) hip, knee, ankle in any fixed frame of the device, m (NaN = missing).
    min_flexion_deg : float
    axis_smooth_s : float
        Gaussian low-pass of the hinge axis over time, s (``SyncParams.axis_smooth_s``); 0 = off.

    Returns
    -------
    signals : list of (time_s (M,), rate_rad_s (M,)) for thigh and shank, or None when the
        knee never flexes enough to show the axis.
    """
    full = device_hinge_rate_samples(time_s, p_joints_m, min_flexion_deg, axis_smooth_s)
    return None if full is None else [(t, r) for t, r, _, _ in full]


def device_hinge_rate_samples(time_s, p_joints_m, min_flexion_deg: float = 15.0, axis_smooth_s: float = 0.0):
    """:func:`device_hinge_rates` with the times of the two samples each rate is differenced from.

    Parameters
    ----------
    time_s : (F,) device clock, s.
    p_joints_m : (F, 3, 3) hip, knee, ankle in any fixed frame of the device, m (NaN = missing).
    min_flexion_deg : float

    Returns
    -------
    signals : list of (time_s (M,), rate_rad_s (M,), t_before_s (M,), t_after_s (M,)) for thigh
        and shank: each rate is a central difference between the samples at ``t_before_s`` and
        ``t_after_s``; None when the knee never flexes enough to show the axis.
    """
    t = np.asarray(time_s, float)
    p = np.asarray(p_joints_m, float)
    x = {"thigh": p[:, 0] - p[:, 1], "shank": p[:, 1] - p[:, 2]}
    for k in x:
        n = np.linalg.norm(x[k], axis=1, keepdims=True)
        x[k] = x[k] / np.where(n > 0, n, np.nan)
    c = np.cross(x["thigh"], x["shank"])
    s = np.linalg.norm(c, axis=1)
    use = np.isfinite(s) & (s > np.sin(np.radians(min_flexion_deg)))
    if use.sum() < 10:
        return None
    # the hinge axis turns in the device frame (hip ab/adduction and rotation): per frame from
    # the flexed knee, interpolated between (held before the first and after the last)
    z = c[use] / s[use, None]
    z_t = np.column_stack([np.interp(t, t[use], z[:, k]) for k in range(3)])
    if axis_smooth_s > 0 and t.size > 3:
        from scipy.ndimage import gaussian_filter1d
        z_t = gaussian_filter1d(z_t, axis_smooth_s / float(np.median(np.diff(t))), axis=0, mode="nearest")
        z_t /= np.linalg.norm(z_t, axis=1, keepdims=True)
    dt_typ = np.median(np.diff(t)) if t.size > 1 else 0.0
    out = []
    for seg in ("thigh", "shank"):
        u = x[seg]
        if t.size < 3:
            out.append((np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0)))
            continue
        zs = z_t - np.sum(z_t * u, axis=1, keepdims=True) * u      # the segment z: perpendicular to its x
        zs = zs / np.linalg.norm(zs, axis=1, keepdims=True)
        dt = t[2:] - t[:-2]
        du = (u[2:] - u[:-2]) / dt[:, None]
        r = np.sum(np.cross(u[1:-1], du) * zs[1:-1], axis=1)
        ok = np.isfinite(r) & (dt < 2.5 * dt_typ)
        out.append((t[1:-1][ok], r[ok], t[:-2][ok], t[2:][ok]))
    return out


def imu_hinge_angles(imu_signals) -> list:
    """The rates of :func:`imu_hinge_rates` integrated (trapezoid from 0), rad: ``[(time_s, angle), ...]``."""
    out = []
    for t, r in imu_signals:
        a = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(t))]) if t.size else r.copy()
        out.append((t, a))
    return out


# ---------------------------------------------------------------------------------------------
# The estimate
# ---------------------------------------------------------------------------------------------

def _smooth(signals, sigma_s: float):
    from scipy.ndimage import gaussian_filter1d
    out = []
    for t, r in signals:
        if r.size > 3 and sigma_s > 0:
            r = gaussian_filter1d(r, sigma_s / float(np.median(np.diff(t))), mode="nearest")
        out.append((t, r))
    return out


def _prepare(device_signals, imu_signals, smooth_samples: float):
    """Both sides low-passed by the same zero-phase Gaussian (``smooth_samples`` device
    samples), then standardised."""
    if smooth_samples > 0:
        dts = [np.median(np.diff(t)) for t, _ in device_signals if t.size > 1]
        sigma_s = smooth_samples * (float(np.median(dts)) if dts else 0.0)
        device_signals, imu_signals = _smooth(device_signals, sigma_s), _smooth(imu_signals, sigma_s)
    return _standardise(device_signals), _standardise(imu_signals)


def _standardise(signals):
    out = []
    for t, r in signals:
        sd = np.std(r) if r.size else 0.0
        out.append((t, (r - np.mean(r)) / sd if sd > 0 else r * 0.0))
    return out


def _corr_at(lags, dev, imu, t_lo=-np.inf, t_hi=np.inf):
    """Pearson correlation of the stacked device samples (within ``[t_lo, t_hi)``) with the
    IMU signals at ``t - lag``, for each lag; and the sample count."""
    parts = [(td[(td >= t_lo) & (td < t_hi)], rd[(td >= t_lo) & (td < t_hi)], ti, ri)
             for (td, rd), (ti, ri) in zip(dev, imu)]
    a = np.concatenate([p[1] for p in parts])
    n = a.size
    if n < 20:
        return np.full(len(lags), np.nan), n
    a = a - a.mean()
    na = np.linalg.norm(a)
    out = np.empty(len(lags))
    for i, L in enumerate(lags):
        b = np.concatenate([np.interp(td - L, ti, ri, left=np.nan, right=np.nan) for td, _, ti, ri in parts])
        ok = np.isfinite(b)
        if ok.sum() < 0.8 * n:
            out[i] = np.nan
            continue
        aa, bb = a[ok] - a[ok].mean(), b[ok] - b[ok].mean()
        den = np.linalg.norm(aa) * np.linalg.norm(bb)
        out[i] = aa @ bb / den if den > 0 and na > 0 else np.nan
    return out, n


def _corr_matched(lags, dev_full, imu_angles, sigma_samples: float, t_lo, t_hi):
    """Correlation of the device's rates in ``[t_lo, t_hi)`` with the IMUs' angles put through the device's
    operator (``SyncParams.window_signal = "matched"``) at each lag; and the sample count.

    ``dev_full``: (t, rate, t_before, t_after) per segment, the device's rates smoothed by a
    Gaussian of ``sigma_samples`` samples; ``imu_angles``: (t, angle) per segment.
    """
    from scipy.ndimage import gaussian_filter1d
    m = int(np.ceil(4 * sigma_samples)) + 1
    parts = []
    for (td, rd, tb, ta), (ti, ai) in zip(dev_full, imu_angles):
        idx = np.flatnonzero((td >= t_lo) & (td < t_hi))
        if idx.size < 5:
            continue
        ext = np.arange(max(idx[0] - m, 0), min(idx[-1] + m + 1, td.size))
        inner = np.isin(ext, idx)
        a = rd[idx]
        sd = np.std(a)
        if not sd > 0:
            continue
        parts.append(((a - a.mean()) / sd, tb[ext], ta[ext], inner, ti, ai, sd))
    n = sum(p[0].size for p in parts)
    if n < 20:
        return np.full(len(lags), np.nan), n
    a = np.concatenate([p[0] for p in parts])
    out = np.empty(len(lags))
    for i, L in enumerate(lags):
        bs = []
        for _, tb, ta, inner, ti, ai, sd in parts:
            ab = np.interp(tb - L, ti, ai, left=np.nan, right=np.nan)
            aa = np.interp(ta - L, ti, ai, left=np.nan, right=np.nan)
            b = (aa - ab) / (ta - tb)
            if sigma_samples > 0 and np.all(np.isfinite(b)):
                b = gaussian_filter1d(b, sigma_samples, mode="nearest")
            b = b[inner]
            bs.append((b - np.nanmean(b)) / sd if np.any(np.isfinite(b)) else b)
        b = np.concatenate(bs)
        ok = np.isfinite(b)
        if ok.sum() < 0.8 * n:
            out[i] = np.nan
            continue
        aa, bb = a[ok], b[ok]
        den = np.linalg.norm(aa) * np.linalg.norm(bb)
        out[i] = aa @ bb / den if den > 0 else np.nan
    return out, n


def _parabolic(lags, r):
    """Sub-step peak of ``r(lags)`` by a parabola through the maximum and its neighbours.

    Returns ``lag, peak, curvature`` (``-d2r/dL2`` at the peak, 1/s^2; 0 when undefined).
    """
    i = int(np.nanargmax(r))
    if 0 < i < len(r) - 1 and np.all(np.isfinite(r[i - 1:i + 2])):
        y0, y1, y2 = r[i - 1], r[i], r[i + 1]
        den = y0 - 2 * y1 + y2
        d = 0.5 * (y0 - y2) / den if den < 0 else 0.0
        step = lags[1] - lags[0]
        return (float(lags[i] + np.clip(d, -1, 1) * step), float(y1 - 0.25 * (y0 - y2) * d),
                float(max(-den, 0.0) / step ** 2))
    return float(lags[i]), float(r[i]), 0.0


def _robust_line(x, y, fit_slope: bool, weights=None):
    """Huber IRLS line ``y = c + s x`` then a least-squares fit on the 3-sigma inliers.

    ``weights`` (optional, > 0): each point's relative inverse variance (the fit is made
    on the whitened points; residuals are judged whitened).

    Returns ``c, s, sd_c, sd_s, inliers``.
    """
    w0 = np.ones(len(x)) if weights is None else np.asarray(weights, float) / np.mean(weights)
    xm = float(np.sum(w0 * x) / np.sum(w0))
    X = np.column_stack([np.ones_like(x), x - xm]) if fit_slope else np.ones((len(x), 1))
    X, y = X * np.sqrt(w0)[:, None], y * np.sqrt(w0)
    w = np.ones(len(x))
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    for _ in range(20):
        res = y - X @ beta
        sig = max(1.4826 * np.median(np.abs(res - np.median(res))), 2e-4)
        u = np.abs(res) / (1.345 * sig)
        w = np.where(u <= 1, 1.0, 1.0 / np.maximum(u, 1e-12))
        sw = np.sqrt(w)
        beta = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[0]
    res = y - X @ beta
    sig = max(1.4826 * np.median(np.abs(res - np.median(res))), 2e-4)
    inl = np.abs(res) <= 3 * sig
    if inl.sum() >= X.shape[1] + 1:
        beta, *_ = np.linalg.lstsq(X[inl], y[inl], rcond=None)
    res = y[inl] - X[inl] @ beta
    dof = max(int(inl.sum()) - X.shape[1], 1)
    s2 = float(res @ res) / dof
    cov = s2 * np.linalg.pinv(X[inl].T @ X[inl])
    if fit_slope:
        c = beta[0] - beta[1] * xm
        var_c = cov[0, 0] + xm ** 2 * cov[1, 1]
        return float(c), float(beta[1]), float(np.sqrt(var_c)), float(np.sqrt(cov[1, 1])), inl
    return float(beta[0]), 0.0, float(np.sqrt(cov[0, 0])), 0.0, inl


def estimate_clock(imu_signals, device_signals, device: str = "camera", params: SyncParams | None = None,
                   device_full=None) -> ClockEstimate:
    """Offset and drift of a device clock from the hinge-axis rates (module docstring).

    Parameters
    ----------
    imu_signals : list of (time_s, rate_rad_s), thigh and shank (:func:`imu_hinge_rates`).
    device_signals : the same from the device (:func:`device_hinge_rates`), device clock.
    device : ``"camera"`` or ``"reference"`` (for the message).
    params : SyncParams
    device_full : list of (time_s, rate, t_before_s, t_after_s), optional
        :func:`device_hinge_rate_samples`, for ``params.window_signal = "matched"`` (without
        it the windows use the rates).

    Returns
    -------
    ClockEstimate
        ``source = "estimated"``; ``applied`` when the confidence reaches
        ``params.min_confidence``.
    """
    p = params or SyncParams()
    dev, imu = _prepare(device_signals, imu_signals, p.smooth_samples)
    lags = np.arange(-p.max_offset_s, p.max_offset_s + 0.5 * p.coarse_step_s, p.coarse_step_s)
    r, n = _corr_at(lags, dev, imu)
    if n < 20 or not np.any(np.isfinite(r)):
        return ClockEstimate(device, "none", message=f"{device} clock: too few samples to estimate it "
                                                     f"({n} with a rate)")
    r = np.where(np.isfinite(r), r, -np.inf)
    i0 = int(np.argmax(r))
    L0 = float(lags[i0])
    far = np.abs(lags - L0) > 0.15
    second = float(np.max(r[far])) if np.any(far & np.isfinite(r)) else -1.0
    distinct = float((r[i0] - second) / max(1.0 - second, 1e-6))   # share of the mismatch that separates them
    t_all = np.concatenate([d[0] for d in dev])
    t_lo, t_hi = float(t_all.min()), float(t_all.max())
    if t_hi - t_lo <= p.window_s:
        centres = np.array([0.5 * (t_lo + t_hi)])
        half = 0.5 * (t_hi - t_lo) + 1e-9
    else:
        centres = np.arange(t_lo + 0.5 * p.window_s, t_hi - 0.5 * p.window_s + 1e-9, p.window_step_s)
        half = 0.5 * p.window_s
    wl = np.arange(L0 - p.window_search_s, L0 + p.window_search_s + 0.5 * p.lag_step_s, p.lag_step_s)
    matched = p.window_signal == "matched" and device_full is not None
    if matched:
        dts = [np.median(np.diff(d[0])) for d in device_full if d[0].size > 1]
        dev_dt = float(np.median(dts)) if dts else 0.0
        sig_n = p.smooth_samples if dev_dt > 0 else 0.0
        from scipy.ndimage import gaussian_filter1d
        dfull = [(td, gaussian_filter1d(rd, sig_n, mode="nearest") if sig_n > 0 and rd.size > 3 else rd, tb, ta)
                 for td, rd, tb, ta in device_full]
        imu_ang = imu_hinge_angles(imu_signals)
    wt, wlag, wr, wv = [], [], [], []
    for c in centres:
        if matched:
            rw, nw = _corr_matched(wl, dfull, imu_ang, sig_n, c - half, c + half)
        else:
            rw, nw = _corr_at(wl, dev, imu, c - half, c + half)
        if nw < 20 or not np.any(np.isfinite(rw)):
            continue
        rw = np.where(np.isfinite(rw), rw, -np.inf)
        lag, peak, curv = _parabolic(wl, rw)
        if not np.isfinite(peak) or peak < p.min_window_correlation:
            continue
        if abs(lag - L0) >= p.window_search_s - p.lag_step_s:   # the peak is at the edge: not a peak
            continue
        wt.append(c)
        wlag.append(lag)
        wr.append(peak)
        # the lag's inverse variance for a correlation peak: samples x sharpness / mismatch
        wv.append(nw * curv * peak / max(1.0 - peak ** 2, 1e-4))
    wt, wlag, wr, wv = np.array(wt), np.array(wlag), np.array(wr), np.array(wv)
    weights = np.maximum(wv, 1e-3 * np.max(wv)) if p.weight_windows and wv.size and np.max(wv) > 0 else None
    if wt.size == 0:
        return ClockEstimate(device, "none", confidence=0.0, peak_correlation=float(r[i0]), n_windows=len(centres),
                             message=f"{device} clock: no window correlates with the IMUs (best whole-recording "
                                     f"correlation {r[i0]:.2f} at lag {L0 * 1e3:.0f} ms): times left unchanged")
    fit_slope = wt.size >= 3 and (wt.max() - wt.min()) >= p.min_drift_span_s
    # overlapping windows share their samples: their lags' errors are correlated over about
    # window_s / window_step_s neighbours, which the least-squares errors do not see
    overlap = np.sqrt(max(1.0, p.window_s / p.window_step_s))
    c, s, sd_c, sd_s, inl = _robust_line(wt, wlag, fit_slope, weights)
    sd_c, sd_s = sd_c * overlap, sd_s * overlap
    e_fit = s / (1.0 - s) if fit_slope else float("nan")
    drift_applied = fit_slope and abs(s) >= p.min_drift_significance * sd_s
    if fit_slope and not drift_applied:        # not significant: the offset alone (the mean lag)
        c, _, sd_c, _, inl = _robust_line(wt, wlag, False, weights)
        sd_c *= overlap
    e = e_fit if drift_applied else 0.0
    offset = c * (1.0 + e)
    conf = float(np.clip(np.median(wr[inl]), 0, 1) * inl.mean() * min(1.0, max(distinct, 0.0) / 0.3))
    applied = conf >= p.min_confidence
    span = float(wt.max() - wt.min())
    if not fit_slope:
        drift_txt = f"drift not estimated (windows span {span:.0f} s < {p.min_drift_span_s:g} s): taken as 0"
    elif drift_applied:
        drift_txt = f"drift {e_fit * 1e6:+.1f} +- {sd_s * 1e6:.1f} ppm"
    else:
        drift_txt = (f"drift {e_fit * 1e6:+.1f} +- {sd_s * 1e6:.1f} ppm, not significant over {span:.0f} s "
                     f"(< {p.min_drift_significance:g} standard errors): taken as 0")
    msg = (f"{device} clock: offset {offset * 1e3:+.1f} +- {sd_c * 1e3:.1f} ms, {drift_txt}; confidence "
           f"{conf:.2f} ({int(inl.sum())} of {len(wt)} windows agree, median peak correlation "
           f"{np.median(wr[inl]):.2f}); " + ("applied" if applied else "NOT applied (low confidence)"))
    return ClockEstimate(device, "estimated", offset, e * 1e6, sd_c, sd_s * 1e6 if fit_slope else float("nan"),
                         conf, applied, float(np.median(wr[inl])), int(len(wt)), int(inl.sum()), wt, wlag, wr, msg,
                         e_fit * 1e6, bool(drift_applied))


def synchronise(session, device: str, time_s, p_joints_m, params: SyncParams | None = None) -> ClockEstimate:
    """The clock of ``session``'s camera or reference, as declared or estimated.

    Parameters
    ----------
    session : legtrack.io.Session
    device : ``"camera"`` or ``"reference"``
    time_s : (F,) the device's sample times as written (its own clock).
    p_joints_m : (F, 3, 3) its joint centres in its own fixed frame (camera frame for the
        camera, the reference frame for the reference), m.
    params : SyncParams

    Returns
    -------
    ClockEstimate
        ``clock = "session"``: ``source = "session"``, not applied. ``clock = "own"`` with
        ``time_offset_s`` and ``clock_drift_ppm``: ``"declared"``, applied. Otherwise
        estimated (:func:`estimate_clock`) from the IMUs' and the device's hinge-axis rates.
    """
    if device not in DEVICES:
        raise ValueError(f"device must be one of {', '.join(DEVICES)}, got {device!r}")
    cfg = session.config.camera if device == "camera" else session.config.reference
    clk = cfg.clock if cfg is not None else ClockConfig()
    if clk.clock == "session":
        return ClockEstimate(device, "session", 0.0, 0.0, confidence=1.0,
                             message=f"{device} clock: declared on the session clock (times unchanged)")
    if clk.declared:
        return ClockEstimate(device, "declared", float(clk.time_offset_s), float(clk.clock_drift_ppm),
                             confidence=1.0, applied=True, drift_fit_ppm=float(clk.clock_drift_ppm),
                             drift_applied=True,
                             message=f"{device} clock: declared offset {clk.time_offset_s * 1e3:+.1f} ms, drift "
                                     f"{clk.clock_drift_ppm:+.1f} ppm (applied)")
    p = params or SyncParams()
    smooth = p.axis_smooth_s if device == "camera" else p.reference_axis_smooth_s
    dev = device_hinge_rates(time_s, p_joints_m, p.min_flexion_deg, smooth)
    if dev is None:
        return ClockEstimate(device, "none", message=f"{device} clock: the knee never flexes {p.min_flexion_deg:g} "
                                                     f"deg in the {device} data: cannot estimate the clock; times "
                                                     f"left unchanged")
    full = device_hinge_rate_samples(time_s, p_joints_m, p.min_flexion_deg, smooth) \
        if p.window_signal == "matched" \
        else None
    return estimate_clock(imu_hinge_rates(session), dev, device, p, full)


class ClockWarning(UserWarning):
    """A device clock that could not be estimated with confidence."""


def warn_if_low(est: ClockEstimate) -> None:
    """Issue a :class:`ClockWarning` for an estimate that was not applied (or could not be made)."""
    import warnings
    if est.source in ("estimated", "none") and not est.applied:
        warnings.warn(est.message, ClockWarning, stacklevel=2)


def with_reference_clock(session, est: ClockEstimate):
    """``session`` with its reference's times on the session clock (unchanged unless applied)."""
    from dataclasses import replace
    if session.reference is None or not est.applied:
        return session
    return replace(session, reference=replace(session.reference, time_s=est.to_session(session.reference.time_s)))
