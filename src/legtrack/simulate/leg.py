"""The simulated subject: joint angles over time -> segment, sensor and marker poses.

:class:`LegModel` is a pure function of time (given the scenario, the parameters and
the per-seed constants drawn once): evaluating it at any time vector gives the same
values, which is what makes the simulation chunked (bounded memory) and deterministic.

Angles and rates are analytic (see :mod:`.motion`); orientations and body angular
velocities come from :func:`.motion.chain`. Positions are analytic; the sensors' linear
accelerations are central second differences of the analytic positions with a step of
``ACC_STEP_S`` (truncation error ~1e-5 m/s^2 for these motions, see the tests).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..rotations import quat_conj, quat_mul, quat_rotate
from .motion import (Q_BODY_OSIM, Q_OSIM_SEG, GaitCycle, axis_quat, chain, default_gait_file, heading_quat,
                     smoothstep, von_mises)
from .params import SimParams

ACC_STEP_S = 2e-4
Q_MIRROR_BODY = axis_quat(1, np.pi)   # left leg: body mirror y -> -y is -Ry(pi)
Q_MIRROR_SEG = axis_quat(2, np.pi)    # and segment z -> -z is -Rz(pi)
ARM_MEAN_RAD = 0.3                    # the hanging arm points slightly forward (hand ahead of the hip)
HIP_WIDTH_M = 0.18                    # distance between the two hip joint centres
_NAMES = ("hip_flexion", "hip_adduction", "hip_rotation", "knee_angle", "ankle_angle", "pelvis_tilt",
          "tx", "ty", "tz", "pelvis_list", "pelvis_rotation")
# The right hip joint centre in OpenSim's pelvis frame (gait2392 / Rajagopal models, m): the
# hip moves with the pelvis rotation about the pelvis origin (SimParams.pelvis_3d).
P_PELVIS_HIP_OSIM = np.array([-0.0707, -0.0661, 0.0835])


@functools.lru_cache(maxsize=8)
def _gait_cycle(path: str) -> GaitCycle:
    """The recorded stride of ``path`` (read and fitted once per process)."""
    return GaitCycle.from_mot(path)


@dataclass(frozen=True)
class Mounting:
    """The TRUE placement of one IMU on its segment (what the lab does not know exactly).

    q_segment_sensor : (4,) true mounting rotation (misalignment included).
    p_segment_sensor_m : (3,) sensor origin in the segment frame (from the proximal joint), m.
    sta_gain_rad : (3,) soft-tissue rotation about the sensor x, y, z axes per unit
        normalised knee flexion (rad).
    sta_pos_gain_m : (3,) soft-tissue displacement per unit normalised knee flexion (m, segment frame).
    """

    q_segment_sensor: np.ndarray
    p_segment_sensor_m: np.ndarray
    sta_gain_rad: np.ndarray
    sta_pos_gain_m: np.ndarray


@dataclass
class LegState:
    """Kinematic state at N times (world frame NED unless named otherwise)."""

    t: np.ndarray
    q_world_seg: dict          # "thigh"/"shank" -> (N, 4)
    omega_seg: dict            # body-frame angular velocity (N, 3) rad/s
    p_joints: np.ndarray       # (N, 3, 3) hip, knee, ankle
    q_world_sensor: dict       # (N, 4)
    omega_sensor: dict         # (N, 3) in the sensor frame
    p_sensor: dict             # (N, 3)
    p_markers: np.ndarray      # (N, 3, 3)
    angles: dict               # name -> (N,) value (osim conventions, rad / m)


KNEE_NORM_RAD = 1.2   # normalising knee flexion for STA / skin motion (about the walking peak)


class LegModel:
    """The subject's motion for one scenario.

    Parameters
    ----------
    scenario : ``"walk"``, ``"run"`` or ``"static"``.
    params : SimParams
    mountings : dict segment -> :class:`Mounting` (true sensor placement)
    marker_offsets_m : (3, 3) true marker offsets (hip, knee, ankle) in their segment frame
        (from their own joint), before skin motion.
    sway_phase : (2,) random phases of the standing sway.
    variability_phase : (6,) random phases of the stride-to-stride variability (cadence, amplitude).
    """

    def __init__(self, scenario: str, params: SimParams, mountings: dict, marker_offsets_m: np.ndarray,
                 sway_phase=(0.0, 0.0), variability_phase=(0.0,) * 6):
        self.scenario, self.p = scenario, params
        self.var_phase = np.asarray(variability_phase, float)
        self.mountings = mountings
        self.marker_offsets_m = np.asarray(marker_offsets_m, float)
        self.sway_phase = np.asarray(sway_phase, float)
        self.q_world_body = heading_quat(params.heading_deg)
        self.left = params.side == "left"
        self.gait = None
        if scenario == "walk":
            if params.gait_file is None and not default_gait_file().is_file():
                import sys
                print(f"legtrack: warning: gait data not found at {default_gait_file()}: walking uses the "
                      "built-in normative stride (set LEGTRACK_GAIT_MOT for recorded gait)", file=sys.stderr)
                self.gait = GaitCycle.normative()
            else:
                self.gait = _gait_cycle(str(params.gait_file or default_gait_file()))
            self.tilt0 = self.gait.channels["pelvis_tilt"].a0
        else:
            self.tilt0 = np.radians(5.0)
        self.p_hip0_world = np.array([0.0, 0.0, -params.hip_height_m])
        self.speed_scale = params.walk_speed_scale
        self.overground_m_s = 0.0
        if scenario == "walk" and params.overground_speed_m_s > 0:
            self.speed_scale = 1.0
            self.period_s = self.gait.period_s
            self.speed_scale = params.overground_speed_m_s / self.belt_speed_m_s()
            self.overground_m_s = float(params.overground_speed_m_s)
        self.period_s = (self.gait.period_s / self.speed_scale if scenario == "walk"
                         else 2.0 / params.run_step_rate_hz)
        self.strike_phase = self._strike_phase() if scenario != "static" else 0.0

    # ---------------------------------------------------------------------------------------
    def neutral(self) -> dict:
        """Standing angles: thigh vertical, knee 3 deg flexed."""
        return {"hip_flexion": -self.tilt0, "hip_adduction": 0.0, "hip_rotation": 0.0,
                "knee_angle": np.radians(-3.0), "ankle_angle": 0.0, "pelvis_tilt": self.tilt0,
                "tx": 0.0, "ty": 0.0, "tz": 0.0, "pelvis_list": 0.0, "pelvis_rotation": 0.0}

    def _cycle(self, tau) -> dict:
        """Full-amplitude motion at motion time ``tau`` (s): name -> (value, d/dtau)."""
        p = self.p
        if self.scenario == "walk":
            out = {}
            for name, ch in (("hip_flexion", "hip_flexion_r"), ("hip_adduction", "hip_adduction_r"),
                             ("hip_rotation", "hip_rotation_r"), ("knee_angle", "knee_angle_r"),
                             ("ankle_angle", "ankle_angle_r"), ("pelvis_tilt", "pelvis_tilt"),
                             ("tx", "pelvis_tx"), ("ty", "pelvis_ty"), ("tz", "pelvis_tz")):
                v, d = self.gait.eval(ch, tau * self.speed_scale)
                out[name] = (v, d * self.speed_scale)
            for name, ch in (("pelvis_list", "pelvis_list"), ("pelvis_rotation", "pelvis_rotation")):
                if p.pelvis_3d and ch in self.gait.channels:
                    v, d = self.gait.eval(ch, tau * self.speed_scale)
                    out[name] = (v, d * self.speed_scale)
                else:
                    out[name] = (np.zeros_like(tau), np.zeros_like(tau))
            for name, scale in (("hip_adduction", p.hip_adduction_scale), ("hip_rotation", p.hip_rotation_scale),
                                ("pelvis_list", p.pelvis_list_scale), ("pelvis_rotation", p.pelvis_rotation_scale)):
                if scale != 1.0:                      # about the stride mean
                    v, d = out[name]
                    m = self._stride_mean(name)
                    out[name] = (m + scale * (v - m), scale * d)
            if not p.walk_surge:
                out["tx"] = (np.zeros_like(tau), np.zeros_like(tau))
            return out
        # Running in place: a parametric model (docs/simulator.md).
        f = p.run_step_rate_hz / 2.0                  # strides per second
        ph = tau * f
        H, K = np.radians(p.run_hip_flexion_deg), np.radians(p.run_knee_flexion_deg)
        vh, dh = von_mises(ph, 0.55, 2.0)
        vk, dk = von_mises(ph, 0.50, 2.2)
        va, da = von_mises(ph, 0.45, 2.0)
        k_base = np.radians(8.0)
        two = 2 * np.pi * 2 * ph
        one = 2 * np.pi * ph
        w2, w1 = 2 * np.pi * 2 * f, 2 * np.pi * f
        A, R, T = np.radians(p.run_hip_adduction_deg), np.radians(p.run_hip_rotation_deg), np.radians(p.run_pelvis_tilt_deg)
        PL, PR = np.radians(p.run_pelvis_list_deg) * p.pelvis_3d, np.radians(p.run_pelvis_rotation_deg) * p.pelvis_3d
        # pelvis rotation: the instrumented side forward with the hip flexion peak (phase 0.55);
        # obliquity: the instrumented side up in its stance (phase 0.05)
        rot, lst = 2 * np.pi * (ph - 0.55), 2 * np.pi * (ph - 0.05)
        return {
            "hip_flexion": (-self.tilt0 + H * vh, H * dh * f),
            "hip_adduction": (A * np.sin(one), A * w1 * np.cos(one)),
            "hip_rotation": (R * np.sin(one + 0.5), R * w1 * np.cos(one + 0.5)),
            "knee_angle": (-(k_base + (K - k_base) * vk), -(K - k_base) * dk * f),
            "ankle_angle": (-np.radians(25.0) * va + np.radians(5.0), -np.radians(25.0) * da * f),
            "pelvis_tilt": (self.tilt0 + T * np.sin(two), T * w2 * np.cos(two)),
            "pelvis_list": (-PL * np.cos(lst), PL * w1 * np.sin(lst)),
            "pelvis_rotation": (PR * np.cos(rot), -PR * w1 * np.sin(rot)),
            "tx": (0.01 * np.sin(two + 1.0), 0.01 * w2 * np.cos(two + 1.0)),
            "ty": (p.run_bounce_m * np.cos(two), -p.run_bounce_m * w2 * np.sin(two)),
            "tz": (0.01 * np.sin(one), 0.01 * w1 * np.cos(one)),
        }

    def _stride_mean(self, name: str) -> float:
        """Mean of a walking channel over the stride (its Fourier a0)."""
        ch = {"hip_adduction": "hip_adduction_r", "hip_rotation": "hip_rotation_r"}.get(name, name)
        return float(self.gait.channels[ch].a0) if ch in self.gait.channels else 0.0

    def _strike_phase(self) -> float:
        """Cycle phase of the instrumented foot's strike.

        Walking: the ankle's most anterior position relative to the hip (heel strike at the
        front of the step). Running in place: the first phase after the swing peak where the
        ankle is back within 1 cm of its lowest height (the foot lands under the hip).
        """
        ph = np.arange(1000) / 1000.0
        tau = ph * self.period_s
        cyc = self._cycle(tau)
        ang = {k: (v, d) for k, (v, d) in cyc.items()}
        q_th, _, q_sh, _ = self._segments(ang, len(ph), False)
        body = quat_conj(np.broadcast_to(self.q_world_body, q_th.shape))
        knee = quat_rotate(q_th, np.array([-self.p.thigh_length_m, 0.0, 0.0]))
        ankle = quat_rotate(body, knee + quat_rotate(q_sh, np.array([-self.p.shank_length_m, 0.0, 0.0])))
        if self.scenario == "walk":
            return float(ph[np.argmax(ankle[:, 0])])
        height = -ankle[:, 2]
        k_peak = int(np.argmax(height))
        order = (k_peak + np.arange(1000)) % 1000
        low = height[order] < height.min() + 0.01
        return float(ph[order[int(np.argmax(low))]])

    def _ankle_forward(self, ph) -> np.ndarray:
        """Ankle minus hip along the heading (m) at cycle phases ``ph`` (full amplitude, in place)."""
        cyc = self._cycle(np.asarray(ph, float) * self.period_s)
        q_th, _, q_sh, _ = self._segments(cyc, len(ph), False)
        body = quat_conj(np.broadcast_to(self.q_world_body, q_th.shape))
        knee = quat_rotate(q_th, np.array([-self.p.thigh_length_m, 0.0, 0.0]))
        ankle = quat_rotate(body, knee + quat_rotate(q_sh, np.array([-self.p.shank_length_m, 0.0, 0.0])))
        return ankle

    def belt_speed_m_s(self) -> float:
        """Mean backward speed of the ankle relative to the hip over the stance of the in-place
        gait (from its most anterior to its most posterior position): the speed at which the
        stance foot stays, on average, planted when the pelvis advances at it."""
        ph = np.arange(2000) / 2000.0
        x = self._ankle_forward(ph)[:, 0]
        i_ic, i_to = int(np.argmax(x)), int(np.argmin(x))
        dph = ((i_to - i_ic) % 2000) / 2000.0
        return float((x[i_ic] - x[i_to]) / (dph * self.period_s))

    def forward_m(self, t) -> np.ndarray:
        """Distance walked along the heading by ``t`` (overground walking; zeros otherwise), m.

        ``v * (integral of the motion envelope + envelope * (tau - (t - static_s)))``: the
        quintic ramp integrates in closed form; the second term follows the cadence warping.
        """
        t = np.asarray(t, float)
        if self.overground_m_s <= 0:
            return np.zeros(t.shape)
        t0, w = self.p.static_s, self.p.ramp_s
        if w > 0:
            u = np.clip((t - t0) / w, 0.0, 1.0)
            ramp = w * (2.5 * u ** 4 - 3.0 * u ** 5 + u ** 6) + np.maximum(t - t0 - w, 0.0)
        else:
            ramp = np.maximum(t - t0, 0.0)
        s, _ = smoothstep(t, t0, w)
        tau, _ = self.motion_time(t)
        return self.overground_m_s * (ramp + s * (tau - (t - t0)))

    @staticmethod
    def _shock(tau, f: float, decay: float) -> np.ndarray:
        """Unit shock shape: ``exp(-tau / decay) sin(2 pi f tau) (1 - exp(-4 f tau))^2`` (C1 at 0)."""
        return np.exp(-tau / decay) * np.sin(2 * np.pi * f * tau) * (1 - np.exp(-4 * f * tau)) ** 2

    def impact_offset(self, t, segment: str) -> np.ndarray:
        """Soft-tissue shock of a sensor after each foot strike, (N, 3) m in the segment frame.

        A damped oscillation (:meth:`_shock`) along the segment's x (axial) and 0.3 x that
        along y, ``tau`` = time since the last strike, scaled by the motion envelope and so
        that the axial acceleration it adds peaks at ``impact_*_m_s2``.
        """
        t = np.asarray(t, float)
        p = self.p
        peak = p.impact_shank_m_s2 if segment == "shank" else p.impact_thigh_m_s2
        out = np.zeros(t.shape + (3,))
        if peak <= 0 or self.scenario == "static":
            return out
        f = p.impact_freq_shank_hz if segment == "shank" else p.impact_freq_thigh_hz
        g = np.arange(0.0, 0.5, 1e-4)
        w = self._shock(g, f, p.impact_decay_s)
        A = peak / np.max(np.abs(np.diff(w, 2))) * 1e-8
        s, _ = smoothstep(t, p.static_s, p.ramp_s)
        tau = np.mod(self.motion_time(t)[0] - self.strike_phase * self.period_s, self.period_s)
        w = A * s * self._shock(tau, f, p.impact_decay_s)
        out[..., 0] = w
        out[..., 1] = 0.3 * w
        return out

    def angles(self, t, phase_shift: float = 0.0) -> dict:
        """Angles (rad) and pelvis translations (m) at session time ``t``, with rates.

        ``phase_shift`` (fraction of a cycle) gives the other leg (0.5).
        """
        t = np.asarray(t, float)
        neu = self.neutral()
        if self.scenario == "static":
            return {k: (np.full(t.shape, v), np.zeros(t.shape)) for k, v in neu.items()}
        s, ds = smoothstep(t, self.p.static_s, self.p.ramp_s)
        tau, dtau = self.motion_time(t)
        m, dm = self._amplitude(t)
        cyc = self._cycle(tau + phase_shift * self.period_s)
        out = {}
        for k in _NAMES:
            v, d = cyc[k]
            e = v - neu[k]
            out[k] = (neu[k] + s * m * e, (ds * m + s * dm) * e + s * m * d * dtau)
        return out

    # Stride-to-stride variability: smooth random modulations (periods 7, 13, 29 s) of the
    # cadence (phase warping) and of the amplitude, with relative std stride_time_cv and
    # stride_amp_cv. Analytic, so the derivatives stay exact.
    _VAR_PERIODS_S = np.array([7.0, 13.0, 29.0])

    def motion_time(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Warped motion time ``tau(t)`` (s since the end of the standing start) and ``dtau/dt``."""
        t = np.asarray(t, float)
        w = 2 * np.pi / self._VAR_PERIODS_S
        cv = self.p.stride_time_cv
        a = cv * np.sqrt(2.0 / 3.0) / w                   # std of dtau/dt - 1 is cv
        ph = np.multiply.outer(t, w) + self.var_phase[:3]
        tau = t - self.p.static_s + (np.sin(ph) - np.sin(self.var_phase[:3])) @ a
        return tau, 1.0 + np.cos(ph) @ (a * w)

    def _amplitude(self, t) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, float)
        w = 2 * np.pi / self._VAR_PERIODS_S * 1.37
        b = np.full(3, self.p.stride_amp_cv * np.sqrt(2.0 / 3.0))
        ph = np.multiply.outer(t, w) + self.var_phase[3:]
        return 1.0 + np.sin(ph) @ b, np.cos(ph) @ (b * w)

    # ---------------------------------------------------------------------------------------
    def _segments(self, ang: dict, n: int, left: bool):
        """Segment orientations and body angular velocities from angles."""
        pre = [self.q_world_body[0] if self.q_world_body.ndim == 2 else self.q_world_body]
        if left:
            pre.append(Q_MIRROR_BODY)
        pre.append(Q_BODY_OSIM)
        pelvis = [(2, *ang["pelvis_tilt"])]
        if self.p.pelvis_3d:       # OpenSim's pelvis: tilt about z, list about x, rotation about y
            pelvis += [(0, *ang["pelvis_list"]), (1, *ang["pelvis_rotation"])]
        thigh_f = pre + pelvis + [(2, *ang["hip_flexion"]), (0, *ang["hip_adduction"]), (1, *ang["hip_rotation"])]
        post = [Q_OSIM_SEG] + ([Q_MIRROR_SEG] if left else [])
        q_th, w_th = chain(thigh_f + post, n)
        q_sh, w_sh = chain(thigh_f + [(2, *ang["knee_angle"])] + post, n)
        return q_th, w_th, q_sh, w_sh

    def _hip(self, ang: dict, t) -> np.ndarray:
        p = self.p
        v = np.stack([ang["tx"][0], ang["ty"][0], ang["tz"][0]], axis=-1)  # osim axes
        if p.pelvis_3d:            # the hip joint centre turns with the pelvis about the pelvis origin
            n = v.shape[0]
            q_p, _ = chain([(2, ang["pelvis_tilt"][0], np.zeros(n)), (0, ang["pelvis_list"][0], np.zeros(n)),
                            (1, ang["pelvis_rotation"][0], np.zeros(n))], n)
            q_0 = axis_quat(2, np.full(n, self.neutral()["pelvis_tilt"]))
            hip = np.broadcast_to(P_PELVIS_HIP_OSIM, (n, 3))
            v = v + quat_rotate(q_p, hip) - quat_rotate(q_0, hip)
        if self.left:
            v[:, 2] *= -1.0
        v_body = v @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]).T
        if p.sway_m > 0:
            ph = self.sway_phase
            v_body = v_body + p.sway_m * np.stack([np.sin(2 * np.pi * 0.23 * t + ph[0]),
                                                   np.sin(2 * np.pi * 0.17 * t + ph[1]),
                                                   np.zeros_like(t)], axis=-1)
        v_body = v_body + np.multiply.outer(self.forward_m(t), np.array([1.0, 0.0, 0.0]))
        return self.p_hip0_world + quat_rotate(self.q_world_body, v_body)

    def lateral_sign(self) -> float:
        """Sign of the segment z coordinate of the lateral skin (-1 right leg, +1 left leg)."""
        return 1.0 if self.left else -1.0

    def positions(self, t, ang=None):
        """Joint, sensor and marker positions (no derivatives) at ``t``.

        Returns
        -------
        tuple
            ``(p_joints (N,3,3), q_world_seg {segment: (N,4)}, p_sensor {segment: (N,3)},
            p_markers (N,3,3), ang {name: (value, rate)}, (omega_thigh, omega_shank) (N,3) body
            frame, kn (N,) knee flexion / KNEE_NORM_RAD)``, world frame, metres.
        """
        t = np.asarray(t, float)
        n = t.shape[0]
        if ang is None:
            ang = self.angles(t)
        q_th, w_th, q_sh, w_sh = self._segments(ang, n, self.left)
        hip = self._hip(ang, t)
        L_t, L_s = self.p.thigh_length_m, self.p.shank_length_m
        knee = hip + quat_rotate(q_th, np.array([-L_t, 0.0, 0.0]))
        ankle = knee + quat_rotate(q_sh, np.array([-L_s, 0.0, 0.0]))
        joints = np.stack([hip, knee, ankle], axis=1)
        kn = -ang["knee_angle"][0] / KNEE_NORM_RAD              # normalised knee flexion
        hf = (ang["hip_flexion"][0] + ang["pelvis_tilt"][0]) / 0.4
        an = ang["ankle_angle"][0] / 0.25
        q = {"thigh": q_th, "shank": q_sh}
        origin = {"thigh": hip, "shank": knee}
        p_sensor = {}
        for seg, m in self.mountings.items():
            off = m.p_segment_sensor_m + kn[:, None] * m.sta_pos_gain_m + self.impact_offset(t, seg)
            p_sensor[seg] = origin[seg] + quat_rotate(q[seg], off)
        # Markers: offset + skin motion (in the segment frame; z mirrored for a left leg).
        p = self.p
        zs = -self.lateral_sign()  # +1 right, -1 left: skin direction patterns defined for a right leg
        skin = [p.skin_hip_m * np.stack([0.3 * hf, 1.0 * hf, 0.0 * hf], -1),
                p.skin_knee_m * np.stack([0.55 * kn, 0.8 * kn, -0.1 * zs * kn], -1),
                p.skin_ankle_m * np.stack([0.5 * an, 1.0 * an, 0.0 * an], -1)]
        mk = []
        for j, (seg, jp) in enumerate((("thigh", hip), (p.knee_marker_segment, knee), ("shank", ankle))):
            mk.append(jp + quat_rotate(q[seg], self.marker_offsets_m[j] + skin[j]))
        return joints, q, p_sensor, np.stack(mk, axis=1), ang, (w_th, w_sh), kn

    def state(self, t) -> LegState:
        """Full state incl. sensor orientations and angular velocities at ``t`` (N,)."""
        t = np.asarray(t, float)
        n = t.shape[0]
        ang = self.angles(t)
        joints, q, p_sensor, markers, ang, (w_th, w_sh), kn = self.positions(t, ang)
        dkn = -ang["knee_angle"][1] / KNEE_NORM_RAD
        q_ws, w_s = {}, {}
        for seg, m in self.mountings.items():
            g = m.sta_gain_rad
            f = [(0, g[0] * kn, g[0] * dkn), (1, g[1] * kn, g[1] * dkn), (2, g[2] * kn, g[2] * dkn)]
            q_seg_sensor, w_rel = chain([m.q_segment_sensor] + f, n)
            q_ws[seg] = quat_mul(q[seg], q_seg_sensor)
            w_seg = w_th if seg == "thigh" else w_sh
            # omega_sensor = R_sensor_seg omega_seg + omega_rel
            w_s[seg] = quat_rotate(quat_conj(q_seg_sensor), w_seg) + w_rel
        return LegState(t, q, {"thigh": w_th, "shank": w_sh}, joints, q_ws, w_s, p_sensor, markers,
                        {k: v[0] for k, v in ang.items()})

    def sensor_accel(self, t) -> dict:
        """World linear acceleration (N, 3) of each sensor origin (central 2nd difference)."""
        t = np.asarray(t, float)
        h = ACC_STEP_S
        pm = self.positions(t - h)[2]
        p0 = self.positions(t)[2]
        pp = self.positions(t + h)[2]
        return {seg: (pp[seg] - 2 * p0[seg] + pm[seg]) / (h * h) for seg in p0}

    # ---------------------------------------------------------------------------------------
    def other_leg(self, t):
        """The non-instrumented leg (render only): joints (N,3,3) and segment quaternions."""
        t = np.asarray(t, float)
        n = t.shape[0]
        ang = self.angles(t, phase_shift=0.5)
        q_th, _, q_sh, _ = self._segments(ang, n, not self.left)
        hip = self._hip(self.angles(t), t)
        side = 1.0 if self.left else -1.0  # the other hip is towards the subject's left for a right leg
        hip = hip + quat_rotate(self.q_world_body, np.array([0.0, side * HIP_WIDTH_M, 0.0]))
        knee = hip + quat_rotate(q_th, np.array([-self.p.thigh_length_m, 0.0, 0.0]))
        ankle = knee + quat_rotate(q_sh, np.array([-self.p.shank_length_m, 0.0, 0.0]))
        return np.stack([hip, knee, ankle], axis=1), q_th, q_sh, ang["ankle_angle"][0]

    def arm(self, t, ang=None):
        """Shoulder, elbow, fingertip (N, 3) of the arm on the instrumented side (render only).

        The arm swings opposite to the leg (upper-arm angle -0.7 x thigh angle walking), the
        elbow bent 10 deg walking, 55 deg running (upper arm -0.7 x (thigh - 35 deg)).
        """
        t = np.asarray(t, float)
        if ang is None:
            ang = self.angles(t)
        thigh = ang["hip_flexion"][0] + ang["pelvis_tilt"][0]
        hip = self._hip(ang, t)
        lat = 1.0 if self.left else -1.0  # towards the instrumented side, body y: right = +1
        lat = -lat
        run = self.scenario == "run"
        a_up = ARM_MEAN_RAD - 0.7 * thigh if not run else -0.7 * (thigh - np.radians(35.0))
        elbow_flex = np.radians(55.0 if run else 10.0)
        # body axes: x forward, y right, z down
        sh = np.stack([np.zeros_like(t), np.full_like(t, lat * 0.14), np.full_like(t, -0.50)], -1)
        up = np.stack([np.sin(a_up), np.zeros_like(t), np.cos(a_up)], -1)
        el = sh + 0.30 * up
        a_fo = a_up + elbow_flex
        fo = np.stack([np.sin(a_fo), np.zeros_like(t), np.cos(a_fo)], -1)
        tip = el + 0.45 * fo
        to_w = lambda v: hip + quat_rotate(self.q_world_body, v)  # noqa: E731
        return to_w(sh), to_w(el), to_w(tip)
