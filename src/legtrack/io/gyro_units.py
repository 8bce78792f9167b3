"""Is a gyroscope recorded in rad/s or in deg/s? The recording's own evidence.

A file's gyroscope columns are in rad/s (MT Manager's unit) unless a header says otherwise,
but exports converted by hand, other Xsens tools and other vendors write deg/s. The two
differ by a factor 180/pi = 57.3, so the recording itself tells which one it is, from
what else it holds:

- **the on-board orientation** (quaternion, matrix or Euler columns): its rate of change
  in the sensor frame, ``w = log(q_k^-1 q_k+1) / dt``, is the angular rate in rad/s;
- **the accelerometer**: at low frequency it reads gravity, whose direction ``u = a/|a|``
  in the sensor frame turns with the sensor, ``du/dt = -w x u``. Both sides are
  low-passed; the ratio ``rho = rms(du/dt) / rms(gyr x u)`` is about 1 when the values are
  rad/s (0.5..2 in walking, where the body's own accelerations also turn ``u``) and about
  pi/180 = 0.017 when they are deg/s read as rad/s;
- **the magnitude**: above 35 rad/s (2000 deg/s, the largest range of MEMS gyroscopes) a
  value cannot be rad/s.

The orientation check compares the rms residual of ``w_orientation - k gyr`` for ``k`` of
each unit: the unit whose residual is ``ratio`` times smaller, by at least
``min_rotation_rad_s``, is the answer. The accelerometer check needs ``rms(gyr x u)`` of at
least ``min_rotation_rad_s`` and ``rho`` above ``rad_rho_min`` (rad/s) or below
``deg_rho_max`` (deg/s). A recording with too little rotation in it (standing still)
leaves the unit undecided.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..rotations import quat_conj, quat_mul, quat_to_rotvec
from ..sigproc import butter2_lowpass, filtfilt

UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0}


@dataclass(frozen=True)
class GyroUnitParams:
    """How the unit is decided.

    Attributes
    ----------
    lowpass_hz : float
        Cut-off of the low-pass (2nd-order Butterworth, forward-backward) applied to the
        accelerometer and the gyroscope before the gravity-direction check, Hz. Default 2 Hz
        (walking's body accelerations are mostly above it; its rotations are not).
    min_rotation_rad_s : float
        The losing unit's residual must be at least this, rad/s (less: too little rotation
        to tell). Default 0.1 rad/s.
    ratio : float
        ... and at least this many times the winning unit's. Default 3.
    max_rad_s : float
        A 99.9th percentile of |gyr| above this cannot be rad/s, rad/s. Default 35 rad/s
        (2000 deg/s).
    max_step_factor : float
        Sample pairs further apart than this many nominal steps (lost packets) are not used
        for the orientation check. Default 1.5.
    rad_rho_min : float
        Accelerometer check: ``rho`` at or above this says rad/s. Default 0.25 (walking
        measured 0.5..2).
    deg_rho_max : float
        Accelerometer check: ``rho`` at or below this says deg/s. Default 0.07 (four times
        pi/180; walking in deg/s measured 0.018..0.025).
    """

    lowpass_hz: float = 2.0
    min_rotation_rad_s: float = 0.1
    ratio: float = 3.0
    max_rad_s: float = 35.0
    max_step_factor: float = 1.5
    rad_rho_min: float = 0.25
    deg_rho_max: float = 0.07

    def __post_init__(self):
        if not self.deg_rho_max < self.rad_rho_min:
            raise ValueError(f"GyroUnitParams: deg_rho_max {self.deg_rho_max} must be below rad_rho_min "
                             f"{self.rad_rho_min}")
        for k in ("lowpass_hz", "min_rotation_rad_s", "ratio", "max_rad_s", "max_step_factor", "rad_rho_min",
                  "deg_rho_max"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"GyroUnitParams.{k} must be positive, got {v}")
        if self.ratio <= 1.0:
            raise ValueError(f"GyroUnitParams.ratio must exceed 1, got {self.ratio}")


@dataclass(frozen=True)
class GyroUnitCheck:
    """What the recording says about its gyroscope's unit.

    Attributes
    ----------
    unit : str or None
        ``"rad/s"``, ``"deg/s"``, or None (undecided, or the checks disagree: see ``conflict``).
    source : str
        The check that decided: ``"orientation"``, ``"accelerometer"``, ``"magnitude"``; ``""``
        when undecided.
    figures : dict
        ``"orientation" -> {"rad/s": rms, "deg/s": rms}`` (residuals, rad/s) and
        ``"accelerometer" -> {"observed", "gyro", "rho"}``, for the checks that could run.
    conflict : bool
        Two checks decided differently.
    detail : str
        One line for a person: the decisive figures.
    """

    unit: str | None
    source: str
    figures: dict = field(default_factory=dict)
    conflict: bool = False
    detail: str = ""


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(x * x, axis=1)))) if len(x) else math.nan


def _decide(res: dict, p: GyroUnitParams):
    """The unit a pair of residuals points to, or None."""
    r_rad, r_deg = res["rad/s"], res["deg/s"]
    if not (math.isfinite(r_rad) and math.isfinite(r_deg)):
        return None
    best, other = ("rad/s", "deg/s") if r_rad <= r_deg else ("deg/s", "rad/s")
    if res[other] >= p.min_rotation_rad_s and res[other] >= p.ratio * res[best]:
        return best
    return None


def orientation_residuals(time_s, gyr, q_frame_sensor, params: GyroUnitParams | None = None) -> dict | None:
    """rms of ``w_orientation - k gyr`` for ``k`` of each unit, rad/s (None: too few pairs).

    Parameters
    ----------
    time_s : (N,) s.
    gyr : (N, 3) gyroscope as written, unit unknown.
    q_frame_sensor : (N, 4) on-board orientation, sensor to its frame (w, x, y, z), NaN = missing.
    """
    p = params or GyroUnitParams()
    t = np.asarray(time_s, float)
    g = np.asarray(gyr, float)
    q = np.asarray(q_frame_sensor, float)
    if len(t) < 3:
        return None
    dt = np.diff(t)
    step = float(np.median(dt))
    ok = np.isfinite(q[:-1]).all(1) & np.isfinite(q[1:]).all(1) & np.isfinite(g[:-1]).all(1) & \
        np.isfinite(g[1:]).all(1) & (dt > 0) & (dt <= p.max_step_factor * step)
    if ok.sum() < 10:
        return None
    dq = quat_mul(quat_conj(q[:-1][ok]), q[1:][ok])
    w = quat_to_rotvec(dq) / dt[ok][:, None]
    gm = 0.5 * (g[:-1][ok] + g[1:][ok])
    return {u: _rms(w - k * gm) for u, k in UNITS.items()}


def accelerometer_rotation(time_s, gyr, acc, params: GyroUnitParams | None = None) -> dict | None:
    """How fast gravity's direction turns in the sensor frame, seen by the accelerometer and by the gyroscope.

    Parameters
    ----------
    time_s : (N,) s (about evenly spaced: the low-pass is applied per sample).
    gyr : (N, 3) gyroscope as written, unit unknown.
    acc : (N, 3) specific force, any unit (only its direction is used).

    Returns
    -------
    dict or None
        ``{"observed": rms(du/dt), "gyro": rms(gyr x u), "rho": observed / gyro}`` (the first
        two in rad/s, the gyroscope read as rad/s), low-passed; None when too short.
    """
    p = params or GyroUnitParams()
    t = np.asarray(time_s, float)
    ok = np.isfinite(gyr).all(1) & np.isfinite(acc).all(1)
    t, g, a = t[ok], np.asarray(gyr, float)[ok], np.asarray(acc, float)[ok]
    if len(t) < 30:
        return None
    fs = 1.0 / float(np.median(np.diff(t)))
    wn = p.lowpass_hz / (0.5 * fs)
    if not 0 < wn < 1:
        return None
    b, a_coef = butter2_lowpass(wn)
    af = filtfilt(b, a_coef, a, axis=0)
    gf = filtfilt(b, a_coef, g, axis=0)
    n = np.linalg.norm(af, axis=1)
    good = n > 1e-9
    if good.sum() < 30:
        return None
    u = af[good] / n[good, None]
    tt = t[good]
    du = np.gradient(u, tt, axis=0)
    edge = max(1, int(round(fs / p.lowpass_hz)))      # the filter's start-up at both ends
    sl = slice(edge, len(tt) - edge)
    if sl.stop - sl.start < 10:
        return None
    obs, gyro = _rms(du[sl]), _rms(np.cross(gf[good], u)[sl])
    return {"observed": obs, "gyro": gyro, "rho": obs / gyro if gyro > 0 else math.inf}


def check_gyro_unit(time_s, gyr, acc=None, q_frame_sensor=None,
                    params: GyroUnitParams | None = None) -> GyroUnitCheck:
    """Which unit the gyroscope columns are in, from the orientation, the accelerometer, the magnitude.

    Parameters
    ----------
    time_s : (N,) s.
    gyr : (N, 3) as written.
    acc : (N, 3), optional, any unit.
    q_frame_sensor : (N, 4), optional: the on-board orientation (sensor to its frame).

    Returns
    -------
    GyroUnitCheck
    """
    p = params or GyroUnitParams()
    figures: dict = {}
    votes: dict = {}
    text = []
    if q_frame_sensor is not None:
        r = orientation_residuals(time_s, gyr, q_frame_sensor, p)
        if r is not None:
            figures["orientation"] = r
            votes["orientation"] = _decide(r, p)
            text.append(f"on-board orientation: rate residual {r['rad/s']:.3g} rad/s read as rad/s, "
                        f"{r['deg/s']:.3g} read as deg/s")
    if acc is not None:
        r = accelerometer_rotation(time_s, gyr, acc, p)
        if r is not None:
            figures["accelerometer"] = r
            unit = None
            if r["gyro"] >= p.min_rotation_rad_s:
                unit = "rad/s" if r["rho"] >= p.rad_rho_min else "deg/s" if r["rho"] <= p.deg_rho_max else None
            votes["accelerometer"] = unit
            text.append(f"accelerometer: gravity's direction turns at {r['observed']:.3g} rad/s rms, the gyroscope "
                        f"read as rad/s says {r['gyro']:.3g} (ratio {r['rho']:.3g}; 1 = rad/s, 0.017 = deg/s)")
    decided = {k: u for k, u in votes.items() if u is not None}
    fmt = "; ".join(text)
    if len(set(decided.values())) > 1:
        return GyroUnitCheck(None, "", figures, True, f"the checks disagree: {fmt}")
    if decided:
        src = next(iter(decided))
        return GyroUnitCheck(decided[src], src, figures, False, fmt)
    g = np.asarray(gyr, float)
    fin = np.isfinite(g).all(1)
    if fin.any():
        peak = float(np.percentile(np.linalg.norm(g[fin], axis=1), 99.9))
        if peak > p.max_rad_s:
            return GyroUnitCheck("deg/s", "magnitude", figures, False,
                                 f"|gyr| reaches {peak:.4g} (99.9th percentile), beyond the {p.max_rad_s:g} rad/s "
                                 f"a gyroscope can read" + (f"; {fmt}" if fmt else ""))
    return GyroUnitCheck(None, "", figures, False, "too little rotation to tell" + (f" ({fmt})" if fmt else ""))
