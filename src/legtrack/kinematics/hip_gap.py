"""The hip (and with it the knee and ankle) through camera gaps.

The fusion takes the hip from the camera; without accepted camera frames for seconds its
hip wanders. This module replaces the joint estimates inside every camera gap of at
least ``min_gap_s``, from what the IMUs still tell, and marks each row with how it was
made (:data:`HIP_METHODS`):

- **before the gap** (the last ``pre_window_s`` with the camera): the hip's mean
  velocity ``v_pre`` (least-squares line through the fused hip) and mean position;
- **overground** (``|v_pre|`` horizontal >= ``inplace_speed_m_s``): with whole strides
  with the camera before the gap (at least ``calibration_strides``), the hip advances
  along the walking direction by the camera's mean stride length over them once per
  stride of the instrumented leg (:func:`cadence_speed`: the speed follows the cadence of
  the initial contacts, the subject's stops and pauses; ``stride_length_from_camera``).
  The stride length is the camera hip's path over the strides after the last heading
  change (:func:`_straight_strides`), and must agree with ``|v_pre|`` times their mean
  stride time (``stride_check``). Without them, or out of those bounds, stance
  propagation.
  While the instrumented leg is in stance (:mod:`legtrack.kinematics.stance`) its ankle
  is nearly still, so the hip moves by minus the change of the hip -> ankle vector
  ``R_world_thigh [-L_thigh, 0, 0] + R_world_shank [-L_shank, 0, 0]`` (an inverted
  pendulum over the stance foot; horizontal part). Between stances (the other leg
  carries the body) the hip keeps the mean speed of the last stance (``|v_pre|`` before
  the first one), bounded by ``max_speed_m_s``. With ``stride_length_from_camera`` off,
  the stance step is calibrated once per gap against the camera: scaled by ``|v_pre|`` over the speed the stance kinematics
  gave over the same strides before the gap (within 0.7-1.3; it absorbs length and
  mounting errors and the foot's roll), whole strides with the camera all along
  (at least ``calibration_strides``; without them the step is not scaled). Only the part along the walking
  direction counts (the sway over one leg's stance is undone over the other's, which has
  no IMU): the direction is ``v_pre``'s, turned with the thigh's horizontal anterior
  axis (averaged over two strides) once that has turned by more than ``turn_deg[0]``
  since before the gap (so turns are followed, the IMU's slow heading drift is not). The
  height is held at its mean before the gap (level ground);
- **in place** (slower than ``inplace_speed_m_s``, standing, or no stance detected):
  held: the mean position before the gap plus the residual velocity decaying with
  ``hold_tau_s`` (at most ``v_pre hold_tau_s`` away);
- **back to the camera**: offline runs have the camera at both ends of a gap, so the
  propagation's closure error at the far anchor (the fused hip ``settle_s`` after the
  markers return, when the filter has settled; the last row with the camera when the
  markers are lost again sooner, so that each gap's rows end where the next gap's
  begin) is spread linearly over the gap. That is
  the fixed-interval (forward-backward) smoother of a position error that grows as a
  random walk between two exact anchors, and it meets the camera without a jump; the
  rows between the return and the far anchor are marked ``blend``. The start of the gap
  moves from the last camera hip to the propagation over ``start_blend_s``
  (exponentially). A propagation that misses the far anchor by more than
  ``closure_max_m + closure_max_fraction * distance`` is rejected for the straight line
  between the two camera hips (``linear``: the plainer estimate, flagged as such). A gap
  that runs to the end of the recording has no far anchor: the propagation is used as it
  is (causal).

Knee and ankle are moved with the hip (the same shift per row), so the fused chain
(orientations, lever arms) is kept.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..rotations import quat_rotate
from .stance import detect_gait_events, gait_parameters, sagittal_rate, stance_mask, write_gait_events_csv

#: Per row: how the joints were made (``hip_method`` column, docs/session-format.md).
CAMERA, STANCE, HELD, BLEND, LINEAR = 0, 1, 2, 3, 4
HIP_METHODS = ("camera", "stance", "held", "blend", "linear")


@dataclass(frozen=True)
class HipGapParams:
    """Parameters of :func:`bridge_camera_gaps` (module docstring).

    Attributes
    ----------
    min_gap_s : float
        Camera gaps shorter than this are left to the fusion (s). Default 0.3.
    camera_support_s : float
        A row has the camera when an accepted frame lies within this time of it (s).
        Default 0.1 (three frame periods at 30 fps).
    pre_window_s : float
        Window before the gap for the mean velocity, position and stride-locked
        oscillation (s). Default 3.0 (two to three strides).
    inplace_speed_m_s : float
        Below this mean horizontal speed the hip is held (m/s). Default 0.25.
    hold_tau_s : float
        Decay time of the residual velocity while held (s). Default 0.3.
    max_speed_m_s : float
        Bound on the propagated horizontal speed between stances (m/s). Default 2.5.
    start_blend_s : float
        Time constant of the move from the last camera hip to the propagation (s). Default 0.2.
    settle_s : float
        The far anchor is this long after the markers return (s). Default 0.5.
    calibrate_step : bool
        Scale the stance step to the camera's speed before the gap (module docstring).
        Default True.
    calibration_window_s : float
        ... over the whole strides of at most this long before the gap with the camera
        all along (s). Default 8.0.
    calibration_strides : int
        ... when there are at least this many of them; with fewer (the subject leaves the
        view within a stride of starting to walk) the step is not scaled: a speed measured
        over part of a stride, or over a standing start, is no calibration. Default 1 (2
        leaves the slowest walkers of bench/gait_hip.py uncalibrated: drift 1.23 -> 2.07 %).
    turn_deg : (float, float)
        Overground, the walking direction follows the thigh's heading change since before
        the gap not at all below the first value, in full above the second, linearly in
        between (deg). Default (6.0, 20.0): the fused heading drifts by a few degrees over
        10 s without the camera under magnetic disturbance; a turn is larger.
    closure_max_m, closure_max_fraction : float
        A propagation that misses the camera hip at the far anchor by more than
        ``closure_max_m + closure_max_fraction * d`` horizontally (m; ``d`` the horizontal
        distance between the camera hips at the two anchors) is rejected: the gap gets
        the straight line between the two camera hips (``hip_method`` ``linear``). Defaults
        0.3 m and 0.15: the stance propagation stays within 5 % of the distance walked,
        the held hip within a few cm.
    camera_disagree_m : float
        :func:`camera_disagreement`: a row with the camera whose fused hip is farther than
        this from the camera's own hip is flagged (m). Default 0.3 (the camera hip's
        depth error is 5-25 cm RMS on the wide scenes, the fused hip's 2-15 cm).
    stride_length_from_camera : bool
        Overground with a calibration (``calibration_strides`` whole strides with the
        camera before the gap): the hip advances along the walking direction by the
        camera's mean stride length over those strides once per stride of the instrumented
        leg (:func:`cadence_speed`: the speed follows the cadence of the initial contacts),
        instead of by the scaled stance pendulum, whose step follows the leg's swing
        amplitude (docs/gait.md, "Overground drift, term by term"). Default True.
    max_stride_s : float
        :func:`cadence_speed`: a stride longer than this holds a pause (s); the camera's
        stride length is taken over the strides after the last one. Default 2.5 (as
        :class:`~legtrack.kinematics.stance.GaitEventParams`).
    stride_check : (float, float)
        The camera's stride length (the path of the strides after the last heading change
        before the gap, over their number) over ``|v_pre|`` times their mean stride time
        must lie within these bounds; outside them the stance pendulum is used. Default
        (0.7, 1.3), as the pendulum's calibration.
    max_cadence_speed_m_s : float
        Bound on the speed of :func:`cadence_speed` (m/s; ``max_speed_m_s`` bounds the
        pendulum's). Default 7.0 (fast running; it guards against a spurious short stride).

    Raises
    ------
    ValueError
        A time, speed or bound that is not positive (or NaN), or a bad pair.
    """

    min_gap_s: float = 0.3
    camera_support_s: float = 0.1
    pre_window_s: float = 3.0
    inplace_speed_m_s: float = 0.25
    hold_tau_s: float = 0.3
    max_speed_m_s: float = 2.5
    start_blend_s: float = 0.2
    settle_s: float = 0.5
    calibrate_step: bool = True
    calibration_window_s: float = 8.0
    calibration_strides: int = 1
    turn_deg: tuple = (6.0, 20.0)
    closure_max_m: float = 0.3
    closure_max_fraction: float = 0.15
    camera_disagree_m: float = 0.3
    stride_length_from_camera: bool = True
    max_stride_s: float = 2.5
    stride_check: tuple = (0.7, 1.3)
    max_cadence_speed_m_s: float = 7.0

    def __post_init__(self):
        for name in ("min_gap_s", "camera_support_s", "pre_window_s", "hold_tau_s", "max_speed_m_s", "start_blend_s",
                     "calibration_window_s", "max_stride_s", "max_cadence_speed_m_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"HipGapParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("inplace_speed_m_s", "settle_s", "closure_max_m", "closure_max_fraction", "camera_disagree_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"HipGapParams.{name} must be >= 0, got {getattr(self, name)}")
        if not (isinstance(self.calibration_strides, (int, np.integer)) and not isinstance(self.calibration_strides, bool)
                and self.calibration_strides >= 1):
            raise ValueError(f"HipGapParams.calibration_strides must be an integer >= 1, got {self.calibration_strides!r}")
        for name in ("turn_deg", "stride_check"):
            v = tuple(getattr(self, name))
            if len(v) != 2 or not 0 <= v[0] < v[1]:
                raise ValueError(f"HipGapParams.{name} must be (low, high) with 0 <= low < high, got {v!r}")
            object.__setattr__(self, name, (float(v[0]), float(v[1])))


def camera_support(time_s: np.ndarray, frame_times_ok_s: np.ndarray, within_s: float) -> np.ndarray:
    """(N,) bool: an accepted camera frame lies within ``within_s`` of each row time."""
    t = np.asarray(time_s, float)
    f = np.sort(np.asarray(frame_times_ok_s, float))
    f = f[np.isfinite(f)]
    if f.shape[0] == 0:
        return np.zeros(t.shape, bool)
    k = np.clip(np.searchsorted(f, t), 1, f.shape[0] - 1) if f.shape[0] > 1 else np.zeros(t.shape, int)
    d = np.minimum(np.abs(t - f[k - 1 if f.shape[0] > 1 else 0]), np.abs(t - f[k]))
    return d <= within_s


def _runs(mask: np.ndarray) -> list:
    """``[(start, stop), ...]`` of the True runs of ``mask`` (stop exclusive)."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]]).astype(np.int8)
    e = np.diff(m)
    return list(zip(np.flatnonzero(e == 1), np.flatnonzero(e == -1)))


def hip_ankle_vector(q_world_thigh, q_world_shank, length_m) -> np.ndarray:
    """(N, 3) hip -> ankle in the world frame, m: ``R_th [-L_th, 0, 0] + R_sh [-L_sh, 0, 0]``."""
    lt, ls = float(length_m[0]), float(length_m[1])
    return (quat_rotate(np.asarray(q_world_thigh, float), np.array([-lt, 0.0, 0.0]))
            + quat_rotate(np.asarray(q_world_shank, float), np.array([-ls, 0.0, 0.0])))


def gait_phase(time_s, initial_contact_s, max_stride_s: float = 2.5) -> np.ndarray:
    """(N,) stride phase in [0, 1) between consecutive initial contacts; NaN outside strides."""
    t = np.asarray(time_s, float)
    ic = np.sort(np.asarray(initial_contact_s, float))
    out = np.full(t.shape, np.nan)
    if ic.shape[0] < 2:
        return out
    k = np.searchsorted(ic, t, side="right") - 1
    inside = (k >= 0) & (k < ic.shape[0] - 1)
    kk = k[inside]
    T = ic[kk + 1] - ic[kk]
    ph = (t[inside] - ic[kk]) / T
    out[inside] = np.where(T <= max_stride_s, ph, np.nan)
    return out


def _phase_basis(ph: np.ndarray, n_harmonics: int) -> np.ndarray:
    w = 2 * np.pi * ph[:, None] * np.arange(1, n_harmonics + 1)[None, :]
    return np.concatenate([np.cos(w), np.sin(w)], axis=1)


def _phase_template(ph_pre, x_pre, n_harmonics: int = 3):
    """Least-squares zero-mean Fourier series in the stride phase of ``x_pre`` (K, 3); None
    when the window does not hold one stride's worth of phases."""
    ok = np.isfinite(ph_pre) & np.all(np.isfinite(x_pre), axis=1)
    if ok.sum() < 20 or np.ptp(ph_pre[ok]) < 0.9:
        return None
    B = _phase_basis(ph_pre[ok], n_harmonics)
    B1 = np.column_stack([np.ones(B.shape[0]), B])
    coef = np.linalg.lstsq(B1, x_pre[ok], rcond=None)[0]
    return coef[1:]


def _walking_direction(t, q_world_thigh, v_pre, ref_span, window_s: float, ic=None,
                       turn_deg=(6.0, 20.0)) -> np.ndarray:
    """(N, 2) horizontal unit walking direction per row.

    The direction of ``v_pre`` turned by the turn of the thigh's heading since
    ``ref_span`` (the rows ``v_pre`` came from). The heading is the thigh's anterior axis
    (segment y), horizontal, averaged over the last two whole strides before each row
    (initial contacts ``ic``: the hip rotation within the stride cancels; the trailing
    ``window_s`` where there are not two strides yet). A heading change below
    ``turn_deg[0]`` (deg) is taken for the IMU's slow heading drift (e.g. a magnetic
    disturbance) and not followed; above ``turn_deg[1]`` it is followed in full (a turn),
    with a linear ramp of the followed fraction in between (no jump).
    """
    y = quat_rotate(np.asarray(q_world_thigh, float), np.array([0.0, 1.0, 0.0]))[:, :2]
    y = np.where(np.isfinite(y), y, 0.0)
    c = np.cumsum(np.vstack([np.zeros((1, 2)), y]), axis=0)     # c[i] = sum of rows < i
    n = t.shape[0]
    lo = np.searchsorted(t, t - window_s)
    hi = np.arange(1, n + 1)
    if ic is not None and len(ic) >= 3:
        ic = np.sort(np.asarray(ic, float))
        k = np.searchsorted(ic, t, side="right") - 1            # last contact at or before each row
        two = k >= 2
        hi = np.where(two, np.searchsorted(t, ic[np.clip(k, 0, None)]), hi)
        lo = np.where(two, np.searchsorted(t, ic[np.clip(k - 2, 0, None)]), lo)
    m = c[hi] - c[lo]
    yaw_leg = np.arctan2(m[:, 1], m[:, 0])
    r0, r1 = np.searchsorted(t, ref_span[0]), np.searchsorted(t, ref_span[1])
    mr = c[max(r1, r0 + 1)] - c[r0]
    turn = np.angle(np.exp(1j * (yaw_leg - np.arctan2(mr[1], mr[0]))))      # wrapped to (-pi, pi]
    lo_rad, hi_rad = np.radians(turn_deg)
    w = np.clip((np.abs(turn) - lo_rad) / (hi_rad - lo_rad), 0.0, 1.0)
    yaw = np.arctan2(v_pre[1], v_pre[0]) + w * turn
    return np.column_stack([np.cos(yaw), np.sin(yaw)])


def cadence_speed(time_s, initial_contact_s, stride_length_m: float, max_stride_s: float = 2.5,
                  stance=None) -> np.ndarray:
    """(N,) horizontal hip speed, m/s: ``stride_length_m`` per stride of the instrumented leg.

    Each row's stride runs between the initial contacts around it (``stride_length_m /
    T``, ``T`` its duration, s). A stride longer than ``max_stride_s`` holds a pause (the
    subject stops and walks on): it still covers one stride length, half of it over the
    first half of the walking stride before it (the other leg's last step) and half over
    the last half of the walking stride after it (the first step), at those strides'
    speeds, and nothing in between. After the last contact the last stride's speed is
    kept for one stride (the recording ends within it), or for half a stride when
    ``stance`` shows the leg on the ground for a whole stride from the last contact on
    (the subject stopped: the other leg's last step). Rows with no stride around them
    (before the first contact, after the last stride, standing) have speed 0.

    Parameters
    ----------
    time_s : ndarray (N,)
        Row times, s (increasing).
    initial_contact_s : ndarray (K,)
        Initial contacts of the instrumented leg, s.
    stride_length_m : float
        Distance the hip covers per stride, m.
    max_stride_s : float
        A longer stride holds a pause, s.
    stance : ndarray (N,) bool, optional
        The instrumented leg is in stance, per row.
    """
    t = np.asarray(time_s, float)
    ic = np.sort(np.asarray(initial_contact_s, float))
    out = np.zeros(t.shape)
    if ic.shape[0] < 2:
        return out
    T = np.diff(ic)
    walk = T <= max_stride_s
    k = np.searchsorted(ic, t, side="right") - 1
    inside = (k >= 0) & (k < ic.shape[0] - 1)
    Tk = T[np.clip(k, 0, T.shape[0] - 1)]
    moving = inside & walk[np.clip(k, 0, T.shape[0] - 1)]
    out[moving] = stride_length_m / Tk[moving]
    # a pause: half a stride at each end, at the neighbouring walking strides' speeds
    for j in np.flatnonzero(~walk):
        before = T[j - 1] if j > 0 and walk[j - 1] else (T[j + 1] if j + 1 < T.shape[0] and walk[j + 1] else None)
        after = T[j + 1] if j + 1 < T.shape[0] and walk[j + 1] else before
        if before is None:
            continue
        r = k == j
        first = r & (t - ic[j] <= 0.5 * before)
        last = r & (ic[j + 1] - t < 0.5 * after) & ~first
        out[first] = stride_length_m / before
        out[last] = stride_length_m / after
    if walk[-1]:
        hold = T[-1]
        if stance is not None:
            st = np.asarray(stance, bool)
            run = (t >= ic[-1]) & (t <= ic[-1] + T[-1])
            if run.any() and t[run][-1] - ic[-1] >= 0.9 * T[-1] and st[run].all():
                hold = 0.5 * T[-1]                      # stopped: the other leg's last step
        last = (k == ic.shape[0] - 1) & (t - ic[-1] <= hold)
        out[last] = stride_length_m / T[-1]
    return out


def _straight_strides(tc, hc, ic, turn_deg: float, max_stride_s: float) -> np.ndarray:
    """The contacts of the whole strides after the last heading change (s; a subset of
    ``ic``, the last ones).

    A stride's chord is the camera hip's horizontal displacement between its two contacts
    (``tc`` (M,) s, ``hc`` (M, 3) m). Going back from the last stride, the strides are
    kept while each chord turns by at most ``turn_deg`` (deg) from the next one and no
    stride is longer than ``max_stride_s`` (a pause); where a turn is found, the stride
    after it is dropped too (it may hold the end of the turn, e.g. an about-turn, whose
    chord is short). An empty array when no whole stride is left."""
    ic = np.asarray(ic, float)
    if ic.shape[0] < 2:
        return ic[:0]
    e = np.column_stack([np.interp(ic, tc, hc[:, k]) for k in range(2)])
    c = np.diff(e, axis=0)
    yaw = np.arctan2(c[:, 1], c[:, 0])
    T = np.diff(ic)
    j = c.shape[0] - 1
    if T[j] > max_stride_s:
        return ic[:0]
    while j > 0:
        turn = abs(np.angle(np.exp(1j * (yaw[j] - yaw[j - 1]))))
        if T[j - 1] > max_stride_s or turn > np.radians(turn_deg):
            j += 1                                   # drop the stride after the change
            break
        j -= 1
    return ic[j:]


def _stance_gain(t, chain, u, stance, span, speed_m_s: float, limits=(0.7, 1.3)) -> float:
    """Step-length calibration against the camera: the pre-gap mean speed ``speed_m_s``
    over the mean hip speed the stance kinematics give over ``span`` (their displacement
    along ``u`` over the stance time), clipped to ``limits``; 1 without two stance rows.

    It absorbs what makes the pendulum's step systematically long or short: segment
    lengths, the mounting, an ankle that rolls over the foot within stance."""
    r = np.flatnonzero((t > span[0]) & (t <= span[1]))
    r = r[(r > 0)]
    r = r[stance[r] & stance[r - 1] & np.all(np.isfinite(chain[r]), axis=1) & np.all(np.isfinite(chain[r - 1]), axis=1)]
    if r.shape[0] < 10:
        return 1.0
    d = np.sum(-np.einsum("ij,ij->i", chain[r, :2] - chain[r - 1, :2], u[r]))
    dur = float(np.sum(t[r] - t[r - 1]))
    if not (d > 0 and dur > 0):
        return 1.0
    return float(np.clip(speed_m_s / (d / dur), *limits))


def bridge_camera_gaps(time_s, p_world_joints_m, q_world_thigh, q_world_shank, length_m, has_camera, stance,
                       params: HipGapParams | None = None, phase=None,
                       initial_contact_s=None) -> tuple[np.ndarray, np.ndarray]:
    """Replace the joints inside camera gaps (module docstring).

    Parameters
    ----------
    time_s : ndarray (N,)
        Row times, s (increasing).
    p_world_joints_m : ndarray (N, 3, 3)
        Fused hip, knee, ankle (world, m).
    q_world_thigh, q_world_shank : ndarray (N, 4)
        Fused segment orientations.
    length_m : (2,)
        Thigh and shank lengths, m.
    has_camera : ndarray (N,) bool
        The row has camera support (:func:`camera_support`).
    stance : ndarray (N,) bool
        The instrumented leg is in stance (:func:`legtrack.kinematics.stance.stance_mask`).
    params : HipGapParams, optional
    phase : ndarray (N,), optional
        Stride phase (:func:`gait_phase`): the hip's stride-locked oscillation before the
        gap (a 3-harmonic series in the phase) is carried through the gap (held rows: all
        axes; stance propagation: the height).
    initial_contact_s : ndarray (K,), optional
        Initial contacts (s): the mean velocity and position before the gap are taken over
        whole strides (between the first and last contact in ``pre_window_s``), and the
        walking direction is averaged over the last two strides, so the stride's sway and
        hip rotation cancel. Without them: a least-squares line over ``pre_window_s``.

    Returns
    -------
    p_world_joints_m : ndarray (N, 3, 3)
        The joints with the gaps bridged (a copy).
    method : ndarray (N,) int8
        Per row, the index into :data:`HIP_METHODS`.
    """
    p = params or HipGapParams()
    t = np.asarray(time_s, float)
    P0 = np.asarray(p_world_joints_m, float)
    P = P0.copy()
    hip = P[:, 0].copy()
    cam = np.asarray(has_camera, bool)
    st = np.asarray(stance, bool)
    method = np.zeros(t.shape[0], np.int8)
    N = t.shape[0]
    finite = np.all(np.isfinite(hip), axis=1)
    chain = None
    for i0, i1 in _runs(~cam):
        if i0 == 0 or t[i1 - 1] - t[i0] < p.min_gap_s:
            continue
        a = i0 - 1                                       # last row with the camera
        # the window before the gap: rows with the camera, and the rows of an earlier gap
        # as bridged (a short return of the camera between two gaps leaves few of its own)
        hb = P[:, 0]
        pre = (t >= t[a] - p.pre_window_s) & (t <= t[a]) & (cam | (method != CAMERA)) \
            & np.all(np.isfinite(hb), axis=1)
        if pre.sum() < 3:
            continue
        tp, hp = t[pre], hb[pre].copy()
        A = np.column_stack([np.ones_like(tp), tp - t[a]])
        coef = np.linalg.lstsq(A, hp, rcond=None)[0]    # (2, 3): mean at t_a, velocity
        v_pre = coef[1].copy()
        mean_pre = hp.mean(axis=0)
        span = (tp[0], tp[-1])
        if initial_contact_s is not None:
            icp = np.sort(np.asarray(initial_contact_s, float))
            icp = icp[(icp >= tp[0]) & (icp <= tp[-1])]
            if icp.shape[0] >= 2:
                h0 = np.array([np.interp(icp[0], tp, hp[:, k]) for k in range(3)])
                h1 = np.array([np.interp(icp[-1], tp, hp[:, k]) for k in range(3)])
                v_pre = (h1 - h0) / (icp[-1] - icp[0])
                whole = (tp >= icp[0]) & (tp < icp[-1])
                if whole.sum() >= 3:
                    mean_pre = hp[whole].mean(axis=0)
                span = (icp[0], icp[-1])
        v_pre[2] = 0.0
        # far anchor: settle_s after the return, while the camera stays; when the markers
        # are lost again sooner, the last row before that (the next gap starts from it)
        b = None
        if i1 < N:
            j = i1
            while j < N and cam[j] and t[j] - t[i1] < p.settle_s:
                j += 1
            if not (j < N and cam[j]):
                j -= 1
            while j >= i1 and not finite[j]:
                j -= 1
            if j >= i1:
                b = j
        stop = b if b is not None else N
        idx = np.arange(a, stop + (1 if b is not None else 0))
        tt = t[idx] - t[a]
        speed = float(np.hypot(v_pre[0], v_pre[1]))
        seg_st = st[idx]
        overground = speed >= p.inplace_speed_m_s and seg_st.any()
        if overground:
            if chain is None:
                chain = hip_ankle_vector(q_world_thigh, q_world_shank, length_m)
            u = _walking_direction(t, q_world_thigh, v_pre, span, p.pre_window_s, initial_contact_s, p.turn_deg)
            gain = 1.0
            stride_len = None
            if p.calibrate_step:
                c0 = a
                while c0 > 0 and cam[c0 - 1] and t[a] - t[c0 - 1] <= p.calibration_window_s:
                    c0 -= 1
                if initial_contact_s is not None:
                    icc = np.sort(np.asarray(initial_contact_s, float))
                    icc = icc[(icc >= t[c0]) & (icc <= t[a])]
                    ok_rows = cam[c0:a + 1] & finite[c0:a + 1]
                    tc_, hc_ = t[c0:a + 1][ok_rows], hip[c0:a + 1][ok_rows]
                    # whole strides only: the camera's and the stance kinematics' speeds over
                    # the same strides (a standing start in the window is no stride)
                    if icc.shape[0] >= p.calibration_strides + 1 and tc_.shape[0] > 3:
                        icc = _straight_strides(tc_, hc_, icc, p.turn_deg[1], p.max_stride_s)
                    if icc.shape[0] >= p.calibration_strides + 1 and tc_.shape[0] > 3:
                        e = np.column_stack([np.interp(icc, tc_, hc_[:, k]) for k in range(2)])
                        path_m = float(np.sum(np.hypot(*np.diff(e, axis=0).T)))
                        cspeed = path_m / (icc[-1] - icc[0])
                        gain = _stance_gain(t, chain, u, st, (icc[0], icc[-1]), cspeed)
                        stride_len = path_m / (icc.shape[0] - 1)
                        # the stride length must agree with the speed before the gap times the
                        # mean stride time (the path's speed with the speed before the gap);
                        # otherwise the stance pendulum
                        if not p.stride_check[0] <= cspeed / speed <= p.stride_check[1]:
                            stride_len = None
            prop = np.empty((idx.shape[0], 3))
            prop[0] = hip[a]
            prop[:, 2] = mean_pre[2]
            v = v_pre[:2].copy()
            cad = None
            if p.stride_length_from_camera and stride_len is not None and initial_contact_s is not None:
                cad = cadence_speed(t[idx], initial_contact_s, stride_len, p.max_stride_s, st[idx])
            st_start, st_disp = None, np.zeros(2)
            for k in range(1, idx.shape[0]):
                i = idx[k]
                dt = t[i] - t[i - 1]
                if cad is not None:                      # one calibrated stride per stride
                    d = min(cad[k], p.max_cadence_speed_m_s) * u[i] * dt
                elif st[i] and st[i - 1] and np.all(np.isfinite(chain[[i - 1, i]])):
                    d = -(chain[i, :2] - chain[i - 1, :2])
                    d = gain * (d @ u[i]) * u[i]         # along the walking direction only
                    if st_start is None:
                        st_start, st_disp = t[i - 1], np.zeros(2)
                    st_disp += d
                else:
                    if st_start is not None and t[i - 1] - st_start > 0.1:
                        v = st_disp / (t[i - 1] - st_start)
                        sp = float(np.hypot(*v))
                        if sp > p.max_speed_m_s:
                            v *= p.max_speed_m_s / sp
                    st_start = None
                    d = float(np.hypot(*v)) * u[i] * dt
                prop[k, :2] = prop[k - 1, :2] + d
            kind = STANCE
        else:
            tau = p.hold_tau_s
            prop = mean_pre[None, :] + v_pre[None, :] * (tau * (1.0 - np.exp(-tt / tau)))[:, None]
            kind = HELD
        if phase is not None:
            ph = np.asarray(phase, float)
            tmpl = _phase_template(ph[pre], hp - mean_pre)
            if tmpl is not None:
                ph_g = ph[idx]
                osc = np.zeros((idx.shape[0], 3))
                okp = np.isfinite(ph_g)
                osc[okp] = _phase_basis(ph_g[okp], tmpl.shape[0] // 2) @ tmpl
                if kind == STANCE:
                    osc[:, :2] = 0.0
                prop = prop + osc
        # from the last camera hip into the propagation
        w0 = np.exp(-tt / p.start_blend_s)[:, None]
        prop = prop + w0 * (hip[a] - prop[0])[None, :]
        if b is not None:
            err = hip[b] - prop[-1]
            bound = p.closure_max_m + p.closure_max_fraction * float(np.linalg.norm((hip[b] - hip[a])[:2]))
            if not np.linalg.norm(err[:2]) <= bound:
                # the propagation disagrees with the camera at the far anchor: it went wrong
                # (e.g. no stance where there was one); the plainer estimate is the straight
                # line between the two camera hips
                prop = hip[a][None, :] + (tt / tt[-1])[:, None] * (hip[b] - hip[a])[None, :]
                kind = LINEAR
            else:
                prop = prop + (tt / tt[-1])[:, None] * err[None, :]
        rows = idx[1:-1] if b is not None else idx[1:]
        shift = prop[1:-1] - hip[rows] if b is not None else prop[1:] - hip[rows]
        good = np.all(np.isfinite(shift), axis=1)
        P[rows[good]] = P0[rows[good]] + shift[good][:, None, :]
        method[rows] = np.where(cam[rows], BLEND, kind)
    return P, method


def bridge_fusion(session, result, params: HipGapParams | None = None, event_params=None,
                  camera_hip=None) -> dict:
    """:func:`bridge_camera_gaps` on a fusion result of ``session``.

    The camera support comes from the frames the fusion accepted
    (``result.diagnostics["camera"]``: ``time_s``, ``gate_open``), the stance from the shank
    gyroscope (:func:`legtrack.kinematics.stance.detect_gait_events`).

    Parameters
    ----------
    session : legtrack.io.Session
    result : legtrack.fusion.FusionResult
        ``mode="fusion"``.
    params : HipGapParams, optional
    event_params : legtrack.kinematics.stance.GaitEventParams, optional
    camera_hip : (ndarray (F,), ndarray (F, 3)), optional
        The camera's own hip per frame (times s, world m; ``CameraTrack.frame_times_s``
        and ``p_world_joints_m[:, 0]``): rows with the camera where the fused hip is more
        than ``camera_disagree_m`` from it are flagged (``camera_disagree``).

    Returns
    -------
    dict
        ``p_world_joints_m`` (N, 3, 3), ``method`` (N,) int8 (:data:`HIP_METHODS`),
        ``camera_less`` (N,) bool (made without the camera: every row of a gap of at
        least ``min_gap_s``, also one the bridge cannot take, e.g. at the start, where
        the fusion's estimate stays), ``events``
        (:class:`~legtrack.kinematics.stance.GaitEvents`), ``stance`` (N,) bool and
        ``gaps`` (list of ``(start_s, end_s, method name)``), ``camera_disagree`` (N,)
        bool (all False without ``camera_hip``).
    """
    p = params or HipGapParams()
    cfg = session.config
    rec = session.imu["shank"]
    rate = sagittal_rate(rec.gyr_rad_s, cfg.imus["shank"].q_segment_sensor)
    events = detect_gait_events(rec.time_s, rate, event_params)
    t = np.asarray(result.time_s, float)
    stance = stance_mask(t, events)
    cam_diag = (result.diagnostics or {}).get("camera") or {}
    tc = np.asarray(cam_diag.get("time_s", np.zeros(0)), float)
    ok = np.asarray(cam_diag.get("gate_open", np.zeros(0, bool)), bool)
    has_cam = camera_support(t, tc[ok] if ok.shape == tc.shape else tc, p.camera_support_s)
    joints, method = bridge_camera_gaps(t, result.p_world_joints_m, result.q_world_thigh, result.q_world_shank,
                                        (cfg.subject.thigh_length_m, cfg.subject.shank_length_m), has_cam,
                                        stance, p, phase=gait_phase(t, events.initial_contact_s),
                                        initial_contact_s=events.initial_contact_s)
    gaps = []
    for i0, i1 in _runs(method != CAMERA):
        kinds = [HIP_METHODS[k] for k in np.unique(method[i0:i1]) if k != BLEND]
        gaps.append((float(t[i0]), float(t[i1 - 1]), "+".join(kinds) or "blend"))
    camera_less = (method == STANCE) | (method == HELD) | (method == LINEAR)
    for i0, i1 in _runs(~has_cam):        # gaps left to the fusion (at the start: no anchor) count too
        if t[i1 - 1] - t[i0] >= p.min_gap_s:
            camera_less[i0:i1] = True
            if np.all(method[i0:i1] == CAMERA):
                gaps.append((float(t[i0]), float(t[i1 - 1]), "fusion (not bridged)"))
    gaps.sort()
    disagree = np.zeros(t.shape[0], bool)
    if camera_hip is not None:
        disagree = camera_disagreement(t, joints[:, 0], has_cam, *camera_hip, p)
    return {"p_world_joints_m": joints, "method": method, "camera_less": camera_less,
            "events": events, "stance": stance, "gaps": gaps, "camera_disagree": disagree}


def camera_disagreement(time_s, p_world_hip_m, has_camera, frame_time_s, p_world_camera_hip_m,
                        params: HipGapParams | None = None) -> np.ndarray:
    """(N,) bool: rows with the camera where the fused hip is more than
    ``params.camera_disagree_m`` (3D) from the camera's hip of the nearest frame (within
    ``params.camera_support_s``; frames without a hip are skipped).

    Parameters
    ----------
    time_s : ndarray (N,)
        Row times, s.
    p_world_hip_m : ndarray (N, 3)
        Fused hip, world, m.
    has_camera : ndarray (N,) bool
        :func:`camera_support` of the rows.
    frame_time_s : ndarray (F,)
        Camera frame times, s.
    p_world_camera_hip_m : ndarray (F, 3)
        The camera's hip per frame, world, m (NaN: not found).
    params : HipGapParams, optional
    """
    p = params or HipGapParams()
    t = np.asarray(time_s, float)
    tf = np.asarray(frame_time_s, float)
    hf = np.asarray(p_world_camera_hip_m, float)
    ok = np.isfinite(tf) & np.all(np.isfinite(hf), axis=1)
    out = np.zeros(t.shape[0], bool)
    if not ok.any():
        return out
    tf, hf = tf[ok], hf[ok]
    order = np.argsort(tf)
    tf, hf = tf[order], hf[order]
    k = np.clip(np.searchsorted(tf, t), 1, max(tf.shape[0] - 1, 1)) if tf.shape[0] > 1 else np.zeros(t.shape, int)
    if tf.shape[0] > 1:
        k = np.where(np.abs(t - tf[k - 1]) <= np.abs(t - tf[k]), k - 1, k)
    near = np.abs(t - tf[k]) <= p.camera_support_s
    d = np.linalg.norm(np.asarray(p_world_hip_m, float) - hf[k], axis=1)
    with np.errstate(invalid="ignore"):
        out = np.asarray(has_camera, bool) & near & (d > p.camera_disagree_m)
    return out


def flag_columns(bridge: dict) -> dict:
    """The bridge's per-row columns of ``fusion_flags_<mode>.csv``
    (:meth:`legtrack.fusion.FusionResult.write`'s ``extra_flag_columns``).

    Parameters
    ----------
    bridge : dict
        :func:`bridge_fusion` of the result.

    Returns
    -------
    dict
        ``hip_method`` ((N,) int, index into :data:`HIP_METHODS`), ``camera_less``
        ((N,) int, 1: the row's joints were made without the camera) and
        ``camera_disagree`` ((N,) int, 1: a row with the camera whose fused hip is far from
        the camera's, :func:`camera_disagreement`).
    """
    return {"hip_method": np.asarray(bridge["method"]), "camera_less": bridge["camera_less"].astype(int),
            "camera_disagree": np.asarray(bridge["camera_disagree"]).astype(int)}


def write_gap_files(out_dir, bridge: dict) -> dict:
    """Write ``gait_events.csv`` of the bridge into a results folder, atomically.

    The joints themselves are the result's (:func:`bridge_fusion`'s ``p_world_joints_m`` put
    into it before it is written), the per-row columns go into its flags file
    (:func:`flag_columns`).

    Parameters
    ----------
    out_dir : path
    bridge : dict
        :func:`bridge_fusion` of the result.

    Returns
    -------
    dict
        For ``run.json``: ``camera_gaps`` (``[{"start_s", "end_s", "method"}]``),
        ``camera_less_rows``, ``camera_disagree_rows`` and ``gait`` (:func:`legtrack.kinematics.stance.gait_parameters`).
    """
    write_gait_events_csv(Path(out_dir) / "gait_events.csv", bridge["events"])
    return {"camera_gaps": [{"start_s": a, "end_s": b, "method": m} for a, b, m in bridge["gaps"]],
            "camera_less_rows": int(bridge["camera_less"].sum()),
            "camera_disagree_rows": int(np.asarray(bridge["camera_disagree"]).sum()),
            "gait": gait_parameters(bridge["events"])}
