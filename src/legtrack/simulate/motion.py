"""Leg kinematics for the simulator: joint-angle trajectories and the two-segment chain.

Every trajectory is an analytic function of time (a truncated Fourier series, smooth
envelopes), evaluated together with its exact time derivative, so the simulated gyro is
the exact angular velocity of each frame (no numerical differentiation of orientation).

Frames (see ``docs/simulator.md``):

- ``world``: NED. ``body``: the subject's heading frame, x forward, y to the subject's
  right, z down (a NED frame turned by ``heading_deg`` about down).
- ``osim``: OpenSim's lab axes, x forward, y up, z right; the gait data's joint angles are
  rotations about these axes (hip: flexion about z, adduction about x, rotation about y;
  knee about z, negative = flexion; pelvis tilt about z).
- segment frames (spec): x from the distal to the proximal joint, y anterior, z = x cross y.

All functions broadcast over a time vector ``t`` (N,) in seconds (session clock).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.opensim import R_SEGMENT_BODY
from ..io.opensim import read_mot as read_storage
from ..rotations import quat_conj, quat_mul, quat_rotate, matrix_to_quat

# OpenSim lab axes -> body axes (x fwd, y right, z down): v_body = R_BODY_OSIM @ v_osim.
R_BODY_OSIM = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
# Segment frame -> OpenSim segment axes: seg x (proximal) = osim y (up), seg y = osim x, seg z = -osim z
# (the inverse of the OpenSim body axes in the segment frame).
R_OSIM_SEG = R_SEGMENT_BODY.T
Q_BODY_OSIM = matrix_to_quat(R_BODY_OSIM)
Q_OSIM_SEG = matrix_to_quat(R_OSIM_SEG)
AXES = np.eye(3)

#: Gait channels read from the OpenSim file, degrees or metres.
GAIT_CHANNELS = ("hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r",
                 "pelvis_tilt", "pelvis_tx", "pelvis_ty", "pelvis_tz")
#: Read when present (the three-dimensional pelvis, ``SimParams.pelvis_3d``); zero otherwise.
OPTIONAL_GAIT_CHANNELS = ("pelvis_list", "pelvis_rotation")


def default_gait_file() -> Path:
    """``$LEGTRACK_GAIT_MOT`` or ``<repo>/../shared/data/gait/subject01_walk1_ik.mot``."""
    env = os.environ.get("LEGTRACK_GAIT_MOT")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[4] / "shared" / "data" / "gait" / "subject01_walk1_ik.mot"


# --------------------------------------------------------------------------------------------
# Periodic signals
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Fourier:
    """``x(t) = a0 + sum_k a_k cos(k w t) + b_k sin(k w t)`` with ``w = 2 pi / period_s``."""

    period_s: float
    a0: float
    a: np.ndarray  # (K,)
    b: np.ndarray  # (K,)

    def eval(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Value and time derivative at ``t`` (N,)."""
        t = np.asarray(t, float)
        w = 2.0 * np.pi / self.period_s
        k = np.arange(1, len(self.a) + 1)
        ph = np.multiply.outer(t, k * w)  # (N, K)
        c, s = np.cos(ph), np.sin(ph)
        x = self.a0 + c @ self.a + s @ self.b
        dx = (-s @ (self.a * k * w)) + c @ (self.b * k * w)
        return x, dx

    @classmethod
    def fit(cls, samples: np.ndarray, period_s: float, n_harmonics: int) -> "Fourier":
        """Fit to ``samples`` taken uniformly over one period (the end sample excluded)."""
        n = len(samples)
        F = np.fft.rfft(samples) / n
        K = min(n_harmonics, (n - 1) // 2)
        return cls(period_s, float(F[0].real), 2.0 * F[1:K + 1].real.copy(), -2.0 * F[1:K + 1].imag.copy())


def read_mot(path: str | Path) -> tuple[np.ndarray, dict]:
    """Read an OpenSim ``.mot`` file: returns ``time_s`` (N,) and ``{column: values (N,)}``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), "", "gait file not found (the walking scenario is driven by real gait data; "
                         "set LEGTRACK_GAIT_MOT or SimParams.gait_file)")
    t, cols, _ = read_storage(path)
    return t, {"time": t, **cols}


@dataclass(frozen=True)
class GaitCycle:
    """One stride of real walking as periodic Fourier series (angles rad, translations m).

    The recorded stride (0.4-1.6 s) stops a little short of a full cycle (the knee is at
    -63 deg at the end, -55 deg at the start, both extending). The cycle is closed without
    changing any recorded sample: the period is extended by the gap ``delta`` that best
    matches a linear extrapolation of the end onto the start (least squares over the joint
    angles, about 0.04 s), and the gap is bridged with a cubic Hermite from the last sample
    (value, velocity) to the first one (value, velocity) one period later. The uniform
    resampling of that closed curve is fitted with ``n_harmonics`` Fourier terms. The pelvis'
    mean forward speed is removed first (treadmill walking); translations are centred.
    """

    period_s: float
    channels: dict  # name -> Fourier
    gap_s: float = 0.0

    @classmethod
    def from_mot(cls, path, n_harmonics: int = 10) -> "GaitCycle":
        from scipy.interpolate import CubicSpline

        t, cols = read_mot(path)
        missing = [c for c in GAIT_CHANNELS if c not in cols]
        if missing:
            raise InputError(str(path), "line header", f"missing gait column(s) {', '.join(missing)}")
        if len(t) < 8 or np.any(np.diff(t) <= 0):
            raise InputError(str(path), "column time", "expected at least 8 rows of increasing time")
        t = t - t[0]
        dt = float(np.median(np.diff(t)))
        data = {}
        for c in GAIT_CHANNELS + OPTIONAL_GAIT_CHANNELS:
            x = np.asarray(cols[c], float) if c in cols else np.zeros(len(t))
            if c == "pelvis_tx":                       # treadmill: remove the mean forward speed
                x = x - np.polyfit(t, x, 1)[0] * t
            data[c] = x if c.startswith("pelvis_t") and c != "pelvis_tilt" else np.radians(x)
        spl = {c: CubicSpline(t, x) for c, x in data.items()}
        # the gap: least squares  (x0 - x_end) ~ v_end * delta  over the joint angles
        ang = ("hip_flexion_r", "hip_adduction_r", "hip_rotation_r", "knee_angle_r", "ankle_angle_r")
        v_end = np.array([spl[c](t[-1], 1) for c in ang])
        jump = np.array([data[c][0] - data[c][-1] for c in ang])
        delta = float(np.clip(v_end @ jump / max(v_end @ v_end, 1e-12), dt, 0.2))
        T = float(t[-1] + delta)
        n = int(round(T / dt))
        tu = np.arange(n) * (T / n)
        ch = {}
        for c, x in data.items():
            xu = spl[c](np.minimum(tu, t[-1]))
            gap = tu > t[-1]
            if np.any(gap):                            # cubic Hermite across the gap
                u = (tu[gap] - t[-1]) / delta
                p0, p1 = float(x[-1]), float(x[0])
                m0, m1 = float(spl[c](t[-1], 1)) * delta, float(spl[c](0.0, 1)) * delta
                h00, h10 = 2 * u ** 3 - 3 * u ** 2 + 1, u ** 3 - 2 * u ** 2 + u
                h01, h11 = -2 * u ** 3 + 3 * u ** 2, u ** 3 - u ** 2
                xu[gap] = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
            if c in ("pelvis_tx", "pelvis_ty", "pelvis_tz"):
                xu = xu - xu.mean()
            ch[c] = Fourier.fit(xu, T, n_harmonics)
        return cls(T, ch, delta)

    @classmethod
    def normative(cls, period_s: float = 1.1, n_harmonics: int = 8) -> "GaitCycle":
        """A textbook normal stride, used when the recorded gait file is not available.

        Sagittal key points (percent of the stride from heel strike, degrees) read off the
        normative curves of Winter (*Biomechanics and Motor Control of Human Movement*,
        4th ed., 2009, ch. 10) and Perry & Burnfield (*Gait Analysis*, 2010): hip flexion
        25 at heel strike, -10 at 50 %, 28 at 85 %; knee flexion 5, 18 in loading response,
        5 at mid stance, 62 at 72 % (peak swing); ankle 0, -5, 10, -15 at toe-off. Frontal
        and transverse angles are small sinusoids (+-4 deg), the pelvis bounces +-1.5 cm
        twice a stride. Each channel is a periodic cubic spline through its key points,
        fitted with ``n_harmonics`` Fourier terms. The same channels and signs as
        :meth:`from_mot` (``knee_angle_r`` negative = flexion).
        """
        from scipy.interpolate import CubicSpline

        keys = {
            "hip_flexion_r": ([0, 10, 30, 50, 60, 75, 85, 100], [25, 22, 5, -10, -5, 20, 28, 25]),
            "knee_angle_r": ([0, 15, 40, 60, 72, 85, 95, 100], [-5, -18, -5, -40, -62, -35, -5, -5]),
            "ankle_angle_r": ([0, 8, 45, 62, 75, 100], [0, -5, 10, -15, -2, 0]),
        }
        n = 200
        tu = np.arange(n) * (period_s / n)
        ph = tu / period_s
        ch = {}
        for c, (pct, deg) in keys.items():
            spl = CubicSpline(np.asarray(pct, float) / 100.0, np.radians(deg), bc_type="periodic")
            ch[c] = Fourier.fit(spl(ph), period_s, n_harmonics)
        sines = {"hip_adduction_r": np.radians(4.0) * np.sin(2 * np.pi * ph),
                 "hip_rotation_r": np.radians(4.0) * np.sin(2 * np.pi * ph + 1.0),
                 "pelvis_tilt": np.radians(5.0) + np.radians(1.5) * np.sin(4 * np.pi * ph),
                 "pelvis_list": np.radians(3.5) * np.sin(2 * np.pi * ph + 0.3),
                 "pelvis_rotation": np.radians(4.5) * np.sin(2 * np.pi * ph - 1.2),
                 "pelvis_tx": 0.01 * np.sin(4 * np.pi * ph),
                 "pelvis_ty": -0.015 * np.cos(4 * np.pi * ph),
                 "pelvis_tz": 0.02 * np.sin(2 * np.pi * ph)}
        for c, x in sines.items():
            ch[c] = Fourier.fit(x, period_s, n_harmonics)
        return cls(period_s, ch, 0.0)

    def eval(self, name: str, t) -> tuple[np.ndarray, np.ndarray]:
        return self.channels[name].eval(t)


# --------------------------------------------------------------------------------------------
# Smooth envelopes
# --------------------------------------------------------------------------------------------

def smoothstep(t, t0: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Quintic 0 -> 1 ramp over ``[t0, t0 + width]`` (C2) and its derivative."""
    t = np.asarray(t, float)
    if width <= 0:
        s = (t >= t0).astype(float)
        return s, np.zeros_like(t)
    u = np.clip((t - t0) / width, 0.0, 1.0)
    s = u ** 3 * (10 - 15 * u + 6 * u * u)
    ds = 30 * u ** 2 * (1 - u) ** 2 / width
    return s, ds


def von_mises(phase, centre: float, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """Periodic bump ``exp(kappa (cos(2 pi (phase - centre)) - 1))`` (peak 1) and d/dphase."""
    a = 2 * np.pi * (np.asarray(phase, float) - centre)
    v = np.exp(kappa * (np.cos(a) - 1.0))
    return v, v * (-kappa * np.sin(a) * 2 * np.pi)


# --------------------------------------------------------------------------------------------
# Rotation chains with exact angular velocity
# --------------------------------------------------------------------------------------------

def axis_quat(axis: int, angle) -> np.ndarray:
    """Quaternions (N, 4) of rotations by ``angle`` (N,) about basis axis ``axis``."""
    angle = np.asarray(angle, float)
    q = np.zeros(angle.shape + (4,))
    q[..., 0] = np.cos(0.5 * angle)
    q[..., 1 + axis] = np.sin(0.5 * angle)
    return q


def chain(factors, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Compose a chain of rotations and its body-frame angular velocity.

    Parameters
    ----------
    factors : list
        Each item is a constant quaternion (4,) or ``(axis, angle (N,), rate (N,))``: a
        rotation by ``angle`` rad about basis axis ``axis`` (0, 1, 2) of the frame before it.
        The chain is ``q = f_1 * f_2 * ... * f_n`` (maps the last frame to the first).
    n : int
        Number of time samples.

    Returns
    -------
    q : ndarray (N, 4)
        The composed rotation.
    omega_last : ndarray (N, 3)
        Angular velocity of the last frame relative to the first, in the last frame (rad/s):
        ``omega = sum_i conj(q_after_i) * e_i * rate_i`` with ``q_after_i`` the product of
        the factors after ``i``.
    """
    q_after = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    omega = np.zeros((n, 3))
    for f in reversed(factors):
        if isinstance(f, tuple):
            axis, ang, rate = f
            e = np.broadcast_to(AXES[axis], (n, 3))
            omega += quat_rotate(quat_conj(q_after), e) * np.asarray(rate, float)[:, None]
            q_after = quat_mul(axis_quat(axis, ang), q_after)
        else:
            q_after = quat_mul(np.broadcast_to(np.asarray(f, float), (n, 4)), q_after)
    return q_after, omega


def heading_quat(heading_deg: float) -> np.ndarray:
    """``q_world_body``: a turn by ``heading_deg`` about world down (0 = facing north)."""
    return axis_quat(2, np.radians(heading_deg))
