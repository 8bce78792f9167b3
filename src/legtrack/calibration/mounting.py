"""Sensor-to-segment mounting (``q_segment_sensor``) from a standing pose and the walking itself.

Two steps, no camera needed:

1. **Long axes from gravity.** In a still standing window (named, or detected with the
   IMU package's rest detector, :func:`legtrack.imu.rest.rest_gyro_bias`) each
   accelerometer reads the specific force ``+g`` along "up": the direction of the
   segment's long axis ``x`` (which points from the distal to the proximal joint) when the
   segment stands vertical, or tilted by the declared standing angles.
2. **The knee's hinge axis from the gyroscopes.** For a hinge joint the angular rates of
   thigh and shank differ only by a rotation about the joint axis ``j``, so the rate
   components perpendicular to it have equal norms:
   ``|w_thigh x j_thigh| = |w_shank x j_shank|`` (Seel, Raisch & Schauer, "IMU-based joint
   angle measurement for gait analysis", Sensors 14, 2014, eq. 3). ``j_thigh`` and
   ``j_shank`` (unit vectors in each sensor frame, spherical coordinates) are found by
   Gauss-Newton (Levenberg-Marquardt damped) from several starts; the lowest cost wins.

The constraint leaves the signs open (``+-j`` in each frame). They are resolved with one
physical fact: the knee flexes one way only. Integrated from the standing window, the
flexion ``int (w_shank.j_shank - w_thigh.j_thigh) dt`` of the right pair of signs stays
at or above zero while walking; of the other three pairs one gives minus the flexion and
two give plus or minus the sum of the segments' pitch angles, which swing both ways. The
pair whose 2nd percentile is highest wins (the margin to the next one is checked). The segment
``z`` axis is then ``j`` (it points to the subject's left for either leg, so knee flexion
is a positive rotation about it) made perpendicular to "up", ``x`` is "up" (tilted by the
standing pose), and ``y = z x x`` points anterior. The residual error of ``x`` about ``z`` is the standing
pose's segment inclination, which the user may state (``standing_hip_flexion_deg``,
``standing_knee_flexion_deg``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..imu.rest import RestParams, common_rest_window, rest_gyro_bias
from ..rotations import matrix_to_quat, quat_positive, quat_to_matrix

__all__ = ["MountingParams", "HingeAxis", "MountingResult", "OnboardHingeCheck", "calibrate_mounting",
           "find_static_window", "hinge_axis", "onboard_hinge_check", "segment_frame"]


@dataclass(frozen=True)
class MountingParams:
    """Settings of :func:`calibrate_mounting`.

    Attributes
    ----------
    static_min_s : float
        Shortest still window accepted when detecting one, s. Default 1.0 s.
    rest : RestParams
        Rest detector thresholds. Default: a 0.5 s window, gyro sd below 0.03 rad/s
        (above the per-sample noise of an MTx-class gyro at 100 Hz, ~0.012 rad/s), mean
        rate below 0.05 rad/s, accelerometer sd below 0.2 m/s^2, ``| |acc| - g |`` below
        0.5 m/s^2.
    min_rate_rad_s : float
        Samples where both gyroscopes turn slower than this are left out of the hinge
        fit (they hold no information about the axis), rad/s. Default 0.3 rad/s.
    max_samples : int
        The hinge fit uses at most this many samples (evenly thinned). Default 4000.
    starts : int
        Gauss-Newton starts (random unit vectors, fixed seed). Default 8.
    iterations : int
        Gauss-Newton iterations per start. Default 40.
    standing_hip_flexion_deg, standing_knee_flexion_deg : float
        The standing pose's hip and knee flexion, degrees (default 0: thigh vertical,
        knee straight). They set the long axes' inclination about the hinge axis.
    onboard_warn_deg : float
        :func:`onboard_hinge_check`: an axis difference above this is warned about, degrees.
        Default 10 deg.
    """

    static_min_s: float = 1.0
    rest: RestParams = field(default_factory=lambda: RestParams(gyr_std_rad_s=0.03, gyr_mean_rad_s=0.05,
                                                                 acc_std_m_s2=0.2))
    min_rate_rad_s: float = 0.3
    max_samples: int = 4000
    starts: int = 8
    iterations: int = 40
    standing_hip_flexion_deg: float = 0.0
    standing_knee_flexion_deg: float = 0.0
    onboard_warn_deg: float = 10.0

    def __post_init__(self):
        for name in ("static_min_s", "min_rate_rad_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MountingParams.{name} must be > 0, got {getattr(self, name)}")
        if self.starts < 1 or self.iterations < 1 or self.max_samples < 50:
            raise ValueError("MountingParams: starts >= 1, iterations >= 1 and max_samples >= 50 expected")


@dataclass(frozen=True)
class HingeAxis:
    """The knee's hinge axis in both sensor frames (sign-resolved: ``+z`` of the segments).

    Attributes
    ----------
    j_thigh_sensor, j_shank_sensor : ndarray (3,)
        Unit vectors, thigh and shank sensor frames.
    residual_rad_s : float
        RMS of ``|w_thigh x j_thigh| - |w_shank x j_shank|`` over the samples used, rad/s.
    relative_residual : float
        That RMS over the RMS of ``|w_thigh x j_thigh|`` (0 = a perfect hinge).
    n_samples : int
        Samples used.
    starts_agreeing : int
        Starts that ended on the winning axis (within 2 deg, either sign).
    swing_correlation : float
        Correlation of the thigh's and the shank's rates about the axis (for information).
    """

    j_thigh_sensor: np.ndarray
    j_shank_sensor: np.ndarray
    residual_rad_s: float
    relative_residual: float
    n_samples: int
    starts_agreeing: int
    swing_correlation: float = float("nan")


@dataclass(frozen=True)
class MountingResult:
    """What :func:`calibrate_mounting` found.

    Attributes
    ----------
    q_segment_sensor : dict
        ``"thigh"``/``"shank"`` -> (4,) ``[w, x, y, z]``, ``w >= 0``: sensor -> segment.
    hinge : HingeAxis
    static_window_s, walk_window_s : tuple of float
        The windows used (IMU clock, s).
    up_sensor : dict
        Segment -> (3,) unit "up" in the sensor frame over the static window.
    hinge_tilt_deg : dict
        Segment -> how far the hinge axis is from perpendicular to "up" in the standing
        pose, degrees (a horizontal knee axis gives 0; the axis is made perpendicular to "up").
    knee_flexion_deg : tuple of float
        2nd and 98th percentiles of the knee flexion integrated from the standing pose over
        the walking window (the common sign makes it positive).
    quality : float
        0..1: ``min(1 - relative_residual / 0.5, 1 - max(hinge_tilt_deg) / 30, flexion
        range / 30 deg)``, clipped; 0.6 or more is good.
    quality_label : str
        ``"good"`` (>= 0.6), ``"fair"`` (>= 0.3) or ``"poor"``.
    warnings : list of str
    """

    q_segment_sensor: dict
    hinge: HingeAxis
    static_window_s: tuple
    walk_window_s: tuple
    up_sensor: dict
    hinge_tilt_deg: dict
    knee_flexion_deg: tuple
    quality: float
    quality_label: str
    warnings: list = field(default_factory=list)

    def record(self) -> dict:
        """The ``[calibration.mounting]`` record written into ``session.toml``."""
        r = lambda v, n=6: [round(float(x), n) for x in v]  # noqa: E731
        return {"static_s": r(self.static_window_s, 3), "walk_s": r(self.walk_window_s, 3),
                "hinge_axis_thigh_sensor": r(self.hinge.j_thigh_sensor),
                "hinge_axis_shank_sensor": r(self.hinge.j_shank_sensor),
                "hinge_residual_rad_s": round(float(self.hinge.residual_rad_s), 5),
                "hinge_relative_residual": round(float(self.hinge.relative_residual), 4),
                "hinge_tilt_deg": r([self.hinge_tilt_deg["thigh"], self.hinge_tilt_deg["shank"]], 2),
                "knee_flexion_deg": r(self.knee_flexion_deg, 1),
                "quality": round(float(self.quality), 3), "quality_label": self.quality_label}


# ---------------------------------------------------------------------------------------------
# Static window
# ---------------------------------------------------------------------------------------------

def find_static_window(thigh, shank, gravity_m_s2: float = 9.81, params: MountingParams | None = None) -> tuple:
    """The longest window where both IMUs are still (rest detector), ``(t0_s, t1_s)``.

    Parameters
    ----------
    thigh, shank : legtrack.io.ImuRecording
    gravity_m_s2 : float
    params : MountingParams

    Raises
    ------
    ValueError
        No common still window of ``params.static_min_s`` or more.
    """
    p = params or MountingParams()
    return common_rest_window(thigh, shank, gravity_m_s2, p.rest, p.static_min_s)


def _window(rec, t0: float, t1: float):
    sel = (rec.time_s >= t0) & (rec.time_s <= t1) & np.all(np.isfinite(rec.gyr_rad_s), 1) & \
        np.all(np.isfinite(rec.acc_m_s2), 1)
    return sel


# ---------------------------------------------------------------------------------------------
# Hinge axis (Seel et al. 2014)
# ---------------------------------------------------------------------------------------------

def _sph(a: np.ndarray) -> np.ndarray:
    """(phi, theta) -> unit vector and its two partial derivatives, (3,), (3,), (3,)."""
    ph, th = a
    j = np.array([np.cos(ph) * np.cos(th), np.cos(ph) * np.sin(th), np.sin(ph)])
    dph = np.array([-np.sin(ph) * np.cos(th), -np.sin(ph) * np.sin(th), np.cos(ph)])
    dth = np.array([-np.cos(ph) * np.sin(th), np.cos(ph) * np.cos(th), 0.0])
    return j, dph, dth


def _to_sph(j: np.ndarray) -> np.ndarray:
    j = j / np.linalg.norm(j)
    return np.array([np.arcsin(np.clip(j[2], -1, 1)), np.arctan2(j[1], j[0])])


def _residual(x, g1, g2):
    """Residuals ``|g1 x j1| - |g2 x j2|`` (n,) and their Jacobian (n, 4) over ``x = (phi1, theta1, phi2, theta2)``."""
    j1, d1p, d1t = _sph(x[:2])
    j2, d2p, d2t = _sph(x[2:])
    c1, c2 = np.cross(g1, j1), np.cross(g2, j2)
    n1 = np.maximum(np.linalg.norm(c1, axis=1), 1e-12)
    n2 = np.maximum(np.linalg.norm(c2, axis=1), 1e-12)
    e = n1 - n2
    dj1 = np.cross(c1, g1) / n1[:, None]        # d|g x j| / dj = (g x j) x g / |g x j|
    dj2 = np.cross(c2, g2) / n2[:, None]
    J = np.column_stack([dj1 @ d1p, dj1 @ d1t, -(dj2 @ d2p), -(dj2 @ d2t)])
    return e, J


def _gauss_newton(x, g1, g2, iterations: int):
    lam = 1e-3
    e, J = _residual(x, g1, g2)
    cost = float(e @ e)
    for _ in range(iterations):
        H, gr = J.T @ J, J.T @ e
        step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), -gr)
        xn = x + step
        en, Jn = _residual(xn, g1, g2)
        cn = float(en @ en)
        if cn < cost:
            x, e, J, lam = xn, en, Jn, max(lam / 3, 1e-9)
            if cost - cn < 1e-12 * max(cost, 1e-12):
                cost = cn
                break
            cost = cn
        else:
            lam *= 10
            if lam > 1e8:
                break
    return x, cost


def hinge_axis(gyr_thigh_rad_s, gyr_shank_rad_s, params: MountingParams | None = None) -> HingeAxis:
    """The hinge axis in both sensor frames from simultaneous gyroscope samples (signs unresolved).

    Parameters
    ----------
    gyr_thigh_rad_s, gyr_shank_rad_s : array_like (N, 3)
        Bias-corrected angular rates at the same instants, each in its sensor frame.
    params : MountingParams

    Returns
    -------
    HingeAxis
        ``swing_correlation`` NaN: the signs are resolved by :func:`calibrate_mounting`.
    """
    p = params or MountingParams()
    g1 = np.asarray(gyr_thigh_rad_s, float)
    g2 = np.asarray(gyr_shank_rad_s, float)
    ok = np.all(np.isfinite(g1), 1) & np.all(np.isfinite(g2), 1) & \
        (np.maximum(np.linalg.norm(g1, axis=1), np.linalg.norm(g2, axis=1)) > p.min_rate_rad_s)
    g1, g2 = g1[ok], g2[ok]
    if g1.shape[0] < 50:
        raise ValueError(f"only {g1.shape[0]} samples with motion: the hinge axis needs walking "
                         f"(rates above {p.min_rate_rad_s:g} rad/s)")
    if g1.shape[0] > p.max_samples:
        idx = np.linspace(0, g1.shape[0] - 1, p.max_samples).round().astype(int)
        g1, g2 = g1[idx], g2[idx]
    rng = np.random.default_rng(20140701)
    sols = []
    for _ in range(p.starts):
        x0 = np.concatenate([_to_sph(rng.standard_normal(3)), _to_sph(rng.standard_normal(3))])
        x, cost = _gauss_newton(x0, g1, g2, p.iterations)
        sols.append((cost, _sph(x[:2])[0], _sph(x[2:])[0]))
    sols.sort(key=lambda s: s[0])
    cost, j1, j2 = sols[0]
    agree = sum(1 for _, a, b in sols if abs(a @ j1) > np.cos(np.radians(2)) and abs(b @ j2) > np.cos(np.radians(2)))
    rms = np.sqrt(cost / g1.shape[0])
    ref = np.sqrt(np.mean(np.linalg.norm(np.cross(g1, j1), axis=1) ** 2))
    return HingeAxis(j1, j2, float(rms), float(rms / max(ref, 1e-12)), int(g1.shape[0]), int(agree))


def segment_frame(up_sensor, z_sensor, inclination_rad: float = 0.0) -> np.ndarray:
    """``q_segment_sensor`` from "up" and the segment ``z`` axis, both in the sensor frame.

    ``inclination_rad`` is the standing segment's rotation about ``z`` from vertical
    (positive: its proximal end tilted anterior); "up" is then ``(cos, -sin, 0)`` in the
    segment frame. "Up" is kept as measured and ``z_sensor`` made perpendicular to it:
    gravity fixes the long axis' direction, the hinge only the rotation about it (an error
    of the hinge axis then turns the segment about its long axis, which moves no joint).
    """
    u = np.asarray(up_sensor, float)
    u = u / np.linalg.norm(u)
    z = np.asarray(z_sensor, float)
    z = z - (z @ u) * u
    z = z / np.linalg.norm(z)
    B = np.column_stack([u, np.cross(z, u), z])       # sensor-frame vectors
    c, s = np.cos(inclination_rad), np.sin(inclination_rad)
    A = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # the same vectors in the segment frame
    return quat_positive(matrix_to_quat(A @ B.T))


# ---------------------------------------------------------------------------------------------
# The whole calibration
# ---------------------------------------------------------------------------------------------

def calibrate_mounting(thigh, shank, gravity_m_s2: float = 9.81, static_window_s=None, walk_window_s=None,
                       params: MountingParams | None = None) -> MountingResult:
    """Both IMUs' ``q_segment_sensor`` from a standing window and walking (module docstring).

    Parameters
    ----------
    thigh, shank : legtrack.io.ImuRecording
        The session's IMU recordings (session clock).
    gravity_m_s2 : float
    static_window_s : (t0, t1) or None
        Still standing window, s; ``None``: the longest common rest (:func:`find_static_window`).
    walk_window_s : (t0, t1) or None
        Walking window, s; ``None``: everything after the static window (or before it when
        nothing follows).
    params : MountingParams

    Returns
    -------
    MountingResult

    Raises
    ------
    ValueError
        A window without samples, no still window, too little motion.
    """
    p = params or MountingParams()
    warn: list = []
    if static_window_s is None:
        static_window_s = find_static_window(thigh, shank, gravity_m_s2, p)
    s0, s1 = (float(v) for v in static_window_s)
    up, bias = {}, {}
    for seg, rec in (("thigh", thigh), ("shank", shank)):
        sel = _window(rec, s0, s1)
        if sel.sum() < 5:
            raise ValueError(f"the static window {s0:g}..{s1:g} s holds {int(sel.sum())} {seg} samples")
        a = rec.acc_m_s2[sel].mean(axis=0)
        gstd = float(np.max(rec.gyr_rad_s[sel].std(axis=0)))
        if gstd > 5 * p.rest.gyr_std_rad_s or abs(np.linalg.norm(a) - gravity_m_s2) > 2 * p.rest.acc_norm_tol_m_s2:
            warn.append(f"{seg}: the static window {s0:g}..{s1:g} s is not still (gyro sd {gstd:.3f} rad/s, "
                        f"|acc| {np.linalg.norm(a):.2f} m/s^2)")
        up[seg] = a / np.linalg.norm(a)
        bias[seg] = rec.gyr_rad_s[sel].mean(axis=0)
    t = thigh.time_s
    if walk_window_s is None:
        after = t > s1 + 0.5
        walk_window_s = (float(t[after][0]), float(t[-1])) if after.sum() > 100 else (float(t[0]), s0)
    w0, w1 = (float(v) for v in walk_window_s)
    sel = _window(thigh, w0, w1) & (t >= shank.time_s[0]) & (t <= shank.time_s[-1])
    if sel.sum() < 100:
        raise ValueError(f"the walking window {w0:g}..{w1:g} s holds {int(sel.sum())} samples")

    def shank_at(tt):
        return np.column_stack([np.interp(tt, shank.time_s, shank.gyr_rad_s[:, k]) for k in range(3)])

    g1 = thigh.gyr_rad_s[sel] - bias["thigh"]
    g2 = shank_at(t[sel]) - bias["shank"]
    h = hinge_axis(g1, g2, p)
    j1, j2 = h.j_thigh_sensor, h.j_shank_sensor
    # signs: the knee flexes one way only. Integrated from the standing window, the flexion
    # int (w_shank.j_shank - w_thigh.j_thigh) dt of the right pair of signs stays >= 0 while
    # walking; the other three pairs give -flexion or +-(thigh + shank pitch), two-sided.
    lo, hi = min(s0, w0), max(s1, w1)
    span = (t >= lo) & (t <= hi) & np.all(np.isfinite(thigh.gyr_rad_s), 1)
    ts = t[span]
    a_th = (thigh.gyr_rad_s[span] - bias["thigh"]) @ j1
    a_sh = (shank_at(ts) - bias["shank"]) @ j2
    still = (ts >= s0) & (ts <= s1)
    walking = (ts >= w0) & (ts <= w1)
    cands = []
    for s_th, s_sh in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        rate = s_sh * a_sh - s_th * a_th
        theta = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(ts))])
        theta = np.degrees(theta - (np.median(theta[still]) if np.any(still) else 0.0))
        cands.append((float(np.percentile(theta[walking], 2)), s_th, s_sh, theta))
    cands.sort(key=lambda c: -c[0])
    _, s_th, s_sh, theta = cands[0]
    margin = cands[0][0] - cands[1][0]
    j1, j2 = s_th * j1, s_sh * j2
    corr = float(np.corrcoef(g1 @ j1, g2 @ j2)[0, 1])
    flex = (float(np.percentile(theta[walking], 2)), float(np.percentile(theta[walking], 98)))
    if margin < 10 or flex[1] - flex[0] < 20:
        warn.append(f"the knee flexes only {flex[1] - flex[0]:.0f} deg while walking (sign margin "
                    f"{margin:.0f} deg): the axis' sign is uncertain")
    hinge = HingeAxis(j1, j2, h.residual_rad_s, h.relative_residual, h.n_samples, h.starts_agreeing, corr)
    hip = np.radians(p.standing_hip_flexion_deg)
    incl = {"thigh": -hip, "shank": -hip + np.radians(p.standing_knee_flexion_deg)}
    q, tilt = {}, {}
    for seg, j in (("thigh", j1), ("shank", j2)):
        tilt[seg] = float(np.degrees(abs(np.arcsin(np.clip(up[seg] @ j, -1, 1)))))
        q[seg] = segment_frame(up[seg], j, incl[seg])
    quality = float(np.clip(min(1 - h.relative_residual / 0.5, 1 - max(tilt.values()) / 30.0,
                                (flex[1] - flex[0]) / 30.0), 0.0, 1.0))
    label = "good" if quality >= 0.6 else "fair" if quality >= 0.3 else "poor"
    if h.relative_residual > 0.25:
        warn.append(f"the hinge model fits poorly (relative residual {h.relative_residual:.2f}): is the "
                    f"window walking, are both IMUs on the same leg?")
    if max(tilt.values()) > 15:
        warn.append(f"the hinge axis is {max(tilt.values()):.0f} deg off horizontal in the standing pose: "
                    f"is the static window really standing?")
    return MountingResult(q, hinge, (s0, s1), (w0, w1), up, tilt, flex, quality, label, warn)


# ---------------------------------------------------------------------------------------------
# A check from the vendor's on-board orientation
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class OnboardHingeCheck:
    """The knee's hinge axis seen by the sensors' on-board orientations, against the calibration.

    The on-board filters (e.g. Xsens') give each sensor's orientation in a common world frame
    (heading from each sensor's own magnetometer). Across a hinge, the relative rotation
    ``R_thighsensor_shanksensor(t)`` maps one fixed vector to another: the axis in the shank
    sensor to the axis in the thigh sensor. Both are the top singular vectors of
    ``sum_t R(t)`` (they maximise ``sum_t j_thigh . R(t) j_shank``).

    Attributes
    ----------
    j_thigh_sensor, j_shank_sensor : (3,) unit, the axis from the on-board orientations,
        signs matched to the calibration's.
    axis_difference_deg : dict
        ``"thigh"``/``"shank"`` -> angle between it and the calibration's hinge axis, degrees.
    off_axis_deg : (float, float)
        Median and 95th percentile over the walking window of the angle between
        ``R(t) j_shank`` and ``j_thigh``, degrees: how far the on-board orientations are
        from a hinge at all (their relative heading error, a knee that is not a hinge, or
        sensors not across one knee).
    knee_off_hinge_deg : (float, float)
        Median and 95th percentile of the knee's rotation off the segments' z axis, with the
        calibrated ``q_segment_sensor`` applied to the on-board orientations, degrees.
    rotation_range_deg : float
        2nd to 98th percentile of the relative rotation about the on-board axis, degrees (a
        walking knee: about 60; a few degrees: the two sensors hardly move relative to each
        other, and the axis means nothing).
    samples : int
    """

    j_thigh_sensor: np.ndarray
    j_shank_sensor: np.ndarray
    axis_difference_deg: dict
    off_axis_deg: tuple
    knee_off_hinge_deg: tuple
    rotation_range_deg: float
    samples: int

    def record(self) -> dict:
        """Keys added to the ``[calibration.mounting]`` record."""
        r = lambda v, n=2: [round(float(x), n) for x in v]  # noqa: E731
        return {"onboard_axis_difference_deg": r([self.axis_difference_deg["thigh"],
                                                  self.axis_difference_deg["shank"]]),
                "onboard_off_axis_deg": r(self.off_axis_deg), "onboard_knee_off_hinge_deg": r(self.knee_off_hinge_deg),
                "onboard_rotation_range_deg": round(float(self.rotation_range_deg), 1)}


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between rows of unit vectors, degrees."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def onboard_hinge_check(time_thigh_s, q_world_thigh_sensor, time_shank_s, q_world_shank_sensor,
                        result: MountingResult) -> OnboardHingeCheck:
    """The hinge axis from the on-board orientations, compared with a calibration (class docstring).

    Parameters
    ----------
    time_thigh_s, time_shank_s : (N,), (M,) session clock, s.
    q_world_thigh_sensor, q_world_shank_sensor : (N, 4), (M, 4) on-board orientations, sensor
        to a common world frame (NaN = missing).
    result : MountingResult
        The calibration to check (its walking window and hinge axes are used).

    Returns
    -------
    OnboardHingeCheck

    Raises
    ------
    ValueError
        Fewer than 100 samples of both orientations in the walking window.
    """
    t1 = np.asarray(time_thigh_s, float)
    t2 = np.asarray(time_shank_s, float)
    q1 = np.asarray(q_world_thigh_sensor, float)
    q2 = np.asarray(q_world_shank_sensor, float)
    w0, w1 = result.walk_window_s
    k = np.clip(np.searchsorted(t2, t1), 1, max(len(t2) - 1, 1))
    k = np.where(np.abs(t2[k - 1] - t1) <= np.abs(t2[k] - t1), k - 1, k)      # the nearest shank sample
    step = float(np.median(np.diff(t1))) if len(t1) > 1 else 1.0
    sel = (t1 >= w0) & (t1 <= w1) & (np.abs(t2[k] - t1) <= 0.5 * step) & np.isfinite(q1).all(1) & \
        np.isfinite(q2[k]).all(1)
    if sel.sum() < 100:
        raise ValueError(f"the on-board orientations have {int(sel.sum())} common samples in the walking window "
                         f"{w0:g}..{w1:g} s: expected 100 or more")
    R1 = quat_to_matrix(q1[sel])
    R2 = quat_to_matrix(q2[k[sel]])
    R = np.einsum("nji,njk->nik", R1, R2)                  # R_thighsensor_shanksensor = R1^T R2
    U, _, Vt = np.linalg.svd(R.sum(axis=0))
    jt, js = U[:, 0], Vt[0]
    h = result.hinge
    if jt @ h.j_thigh_sensor + js @ h.j_shank_sensor < 0:
        jt, js = -jt, -js
    diff = {"thigh": float(_angle_deg(jt, h.j_thigh_sensor)), "shank": float(_angle_deg(js, h.j_shank_sensor))}
    off = _angle_deg(np.einsum("nij,j->ni", R, js), jt[None, :])
    Q1 = quat_to_matrix(result.q_segment_sensor["thigh"])
    Q2 = quat_to_matrix(result.q_segment_sensor["shank"])
    R_seg = np.einsum("ij,njk,lk->nil", Q1, R, Q2)          # R_thigh_shank = Q1 R Q2^T
    z = np.array([0.0, 0.0, 1.0])
    knee_off = _angle_deg(R_seg @ z, z[None, :])
    # the rotation about the axis: a vector perpendicular to it in the shank sensor, seen in the thigh sensor
    e = np.cross(js, [1.0, 0.0, 0.0] if abs(js[0]) < 0.9 else [0.0, 1.0, 0.0])
    v = np.einsum("nij,j->ni", R, e / np.linalg.norm(e))
    v -= np.outer(v @ jt, jt)
    ang = np.unwrap(np.arctan2(np.cross(v[0], v) @ jt, v @ v[0]))
    rot_range = float(np.degrees(np.percentile(ang, 98) - np.percentile(ang, 2)))
    pct = lambda v: (float(np.median(v)), float(np.percentile(v, 95)))  # noqa: E731
    return OnboardHingeCheck(jt, js, diff, pct(off), pct(knee_off), rot_range, int(sel.sum()))
