"""Gait events from the shank gyroscope and the hip through camera gaps (simulator ground truth)."""
from __future__ import annotations

import dataclasses
import re
import warnings

import numpy as np
import pytest

from legtrack.kinematics.hip_gap import (BLEND, CAMERA, HELD, STANCE, bridge_camera_gaps, bridge_fusion,
                                         camera_support, gait_phase)
from legtrack.kinematics.stance import (GaitEvents, detect_gait_events, gait_parameters, read_gait_events_csv,
                                        sagittal_rate, stance_mask, write_gait_events_csv)


def _events(path):
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    tr, s = read_truth(path), read_session(path)
    r = s.imu["shank"]
    ev = detect_gait_events(r.time_s, sagittal_rate(r.gyr_rad_s, s.config.imus["shank"].q_segment_sensor))
    return tr, s, ev


def _fused_with_synthetic_camera(path, seed):
    """``(truth, session, fusion result)``: the fusion of a simulated session with camera
    measurements synthesised from its truth (the true camera pose)."""
    from legtrack.fusion import FusionGeometry, run_fusion
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    tr, s = read_truth(path), read_session(path)
    cj = synthesize_camera_joints(tr, seed=seed)
    geo = dataclasses.replace(FusionGeometry.from_session(s), q_world_camera=tr.camera.q_world_camera,
                              p_world_camera_m=tr.camera.p_world_camera_m)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_fusion(s, cj, mode="fusion", geometry=geo)
    return tr, s, res


def _errors_ms(est, true, lo, hi):
    true = true[(true >= lo) & (true <= hi)]
    est = est[(est >= lo - 0.15) & (est <= hi + 0.15)]
    return np.array([1e3 * (est[np.argmin(np.abs(est - x))] - x) for x in true]), true.shape[0], \
        int(((est >= lo) & (est <= hi)).sum())


@pytest.mark.parametrize("scenario", ["walk", "run"])
def test_gait_events_match_the_true_contacts(simulated, scenario):
    path = simulated(scenario, duration_s=9.0, seed=3, render_video=False, static_s=1.0)
    tr, _, ev = _events(path)
    lo, hi = tr.static_s + 1.3, 8.7
    for est, true in ((ev.initial_contact_s, tr.initial_contact_s), (ev.toe_off_s, tr.toe_off_s)):
        err, n_true, n_est = _errors_ms(est, true, lo, hi)
        assert n_true >= 4
        assert n_est == n_true                       # none missed, none extra
        assert np.median(np.abs(err)) <= 20.0


def test_gait_events_of_a_left_leg(simulated):
    """Segment z points to the subject's left on either leg: a left shank swings forward
    with the same sign of its z rate as a right one (a flipped sign puts every initial
    contact near the true toe-off, about 0.4 s off)."""
    path = simulated("walk", duration_s=9.0, seed=3, render_video=False, static_s=1.0, side="left")
    tr, s, ev = _events(path)
    assert s.config.subject.side == "left"
    for est, true in ((ev.initial_contact_s, tr.initial_contact_s), (ev.toe_off_s, tr.toe_off_s)):
        err, n_true, n_est = _errors_ms(est, true, tr.static_s + 1.3, 8.7)
        assert n_true >= 4 and n_est == n_true
        assert np.median(np.abs(err)) <= 20.0


def test_standing_has_no_events_and_no_stance(simulated):
    path = simulated("static", duration_s=6.0, seed=2, render_video=False, sway_m=0.003)
    tr, s, ev = _events(path)
    assert ev.initial_contact_s.size == 0 and ev.toe_off_s.size == 0
    assert not stance_mask(s.imu["shank"].time_s, ev).any()


def test_gait_parameters_and_events_file(tmp_path):
    ic = np.array([1.0, 2.1, 3.1, 4.3])
    to = np.array([1.6, 2.75, 3.7, 4.9])
    g = gait_parameters(GaitEvents(ic, to))
    T = np.diff(ic)
    S = to[:3] - ic[:3]
    assert g["strides"] == 3
    assert g["stride_time_s"]["mean"] == pytest.approx(T.mean())
    assert g["stride_time_s"]["sd"] == pytest.approx(np.std(T, ddof=1))
    assert g["stance_percent"]["mean"] == pytest.approx(np.mean(100 * S / T))
    assert g["cadence_steps_min"]["mean"] == pytest.approx(np.mean(120 / T))
    write_gait_events_csv(tmp_path / "gait_events.csv", GaitEvents(ic, to))
    back = read_gait_events_csv(tmp_path / "gait_events.csv")
    np.testing.assert_allclose(back.initial_contact_s, ic, atol=1e-4)
    np.testing.assert_allclose(back.toe_off_s, to, atol=1e-4)
    lines = (tmp_path / "gait_events.csv").read_text().splitlines()
    assert lines[0] == "time_s,event,stride" and lines[-1].endswith("toe_off,")   # after the last stride


def test_stance_propagation_follows_a_planted_foot():
    """An inverted pendulum of length 0.9 m over a foot planted for 60 % of each 1 s stride,
    the hip advancing at 1.2 m/s: bridged from the stance kinematics alone (no far anchor),
    the horizontal drift stays within 1 % of the distance; the fusion's own wander is gone."""
    from legtrack.rotations import quat_from_two_vectors
    dt, v, L = 0.01, 1.2, 0.9
    t = np.arange(0, 14, dt)
    k = np.floor(t)                                    # stride index; stance from k to k + 0.6
    a_x = v * (k + 0.3)                                # the planted ankle, mid-stance under the hip
    hip = np.column_stack([v * t, np.zeros_like(t), np.zeros_like(t)])
    dx = hip[:, 0] - a_x
    vec = np.column_stack([-dx, np.zeros_like(t), np.sqrt(L ** 2 - dx ** 2)])    # hip -> ankle, length L
    hip[:, 2] = -vec[:, 2]
    q_th = quat_from_two_vectors(np.broadcast_to([-1.0, 0.0, 0.0], vec.shape), vec / L)
    joints = np.stack([hip, hip + 0.5 * vec, hip + vec], axis=1)
    fused = joints + np.array([0.0, 0.3, 0.0]) * np.clip(t - 5, 0, None)[:, None, None]   # a wandering fusion
    cam = t < 5.0
    st = (t - k) < 0.6
    out, method = bridge_camera_gaps(t, fused, q_th, q_th, (L, 0.0), cam, st)
    gap = ~cam
    assert set(np.unique(method[gap])) == {STANCE} and np.all(method[cam] == CAMERA)
    drift = np.linalg.norm(out[gap, 0, :2] - hip[gap, :2], axis=1)
    assert drift.max() < 0.01 * v * (t[-1] - 5.0)
    assert np.linalg.norm(fused[gap, 0, :2] - hip[gap, :2], axis=1).max() > 2.0


def _pendulum_walk(yaw_rad):
    """The planted-foot pendulum of the test above (1.2 m/s along x, 0.9 m, 1 s strides),
    with the thigh's heading turned by ``yaw_rad`` (N,) about the vertical."""
    from legtrack.rotations import quat_from_axis_angle, quat_from_two_vectors, quat_mul
    dt, v, L = 0.01, 1.2, 0.9
    t = np.arange(0, 14, dt)
    k = np.floor(t)
    hip = np.column_stack([v * t, np.zeros_like(t), np.zeros_like(t)])
    dx = hip[:, 0] - v * (k + 0.3)
    vec = np.column_stack([-dx, np.zeros_like(t), np.sqrt(L ** 2 - dx ** 2)])
    hip[:, 2] = -vec[:, 2]
    q_th = quat_from_two_vectors(np.broadcast_to([-1.0, 0.0, 0.0], vec.shape), vec / L)
    q_th = quat_mul(quat_from_axis_angle(np.broadcast_to([0.0, 0.0, 1.0], vec.shape), yaw_rad), q_th)
    joints = np.stack([hip, hip + 0.5 * vec, hip + vec], axis=1)
    return t, joints, q_th, (t - k) < 0.6, v, L


def test_a_short_return_of_the_camera_between_two_gaps():
    """The markers come back for 0.2 s between a 1 s gap and one that runs to the end: the
    first gap's bridge ends at the last camera row before the second, which starts from
    it; the two shifts do not add up (the fusion wanders at 0.3 m/s in both; added, the
    second gap's hip would carry the first's wander again: metres)."""
    t, joints, q_th, st, v, L = _pendulum_walk(np.zeros(1400))
    cam = (t < 5.0) | ((t >= 6.0) & (t < 6.2))
    wander = np.where(cam, 0.0, 0.3 * (t - 5.0))
    fused = joints + np.array([0.0, 1.0, 0.0]) * wander[:, None, None]
    out, method = bridge_camera_gaps(t, fused, q_th, q_th, (L, 0.0), cam, st)
    assert np.all(method[~cam] == STANCE)
    drift = np.linalg.norm(out[~cam, 0, :2] - joints[~cam, 0, :2], axis=1)
    assert drift.max() < 0.01 * v * (t[-1] - 5.0)


def test_a_bridge_that_misses_the_camera_is_rejected():
    """A stance propagation with the leg three times too long walks three times too far
    in a 5 s gap: it misses the camera hip at the far anchor by metres, and the gap gets
    the straight line between the two camera hips instead, flagged ``linear``; with the
    right length it is kept."""
    from legtrack.kinematics.hip_gap import LINEAR
    t, joints, q_th, st, v, L = _pendulum_walk(np.zeros(1400))
    cam = (t < 5.0) | (t >= 10.0)
    fused = joints.copy()
    fused[~cam] += np.array([0.0, 0.3, 0.0]) * (t[~cam] - 5.0)[:, None, None]
    out, method = bridge_camera_gaps(t, fused, q_th, q_th, (L, 0.0), cam, st)
    assert np.all(method[~cam] == STANCE)
    out3, method3 = bridge_camera_gaps(t, fused, q_th, q_th, (3 * L, 0.0), cam, st)
    assert np.all(method3[~cam] == LINEAR)
    err = np.linalg.norm(out3[~cam, 0, :2] - joints[~cam, 0, :2], axis=1)
    assert err.max() < 0.02                 # the hip walks straight at a constant speed


def test_rows_where_the_fused_hip_leaves_the_camera_are_flagged():
    from legtrack.kinematics.hip_gap import camera_disagreement
    t = np.arange(0.0, 4.0, 0.01)
    tf = np.arange(0.0, 4.0, 1 / 30)
    hip_cam = np.column_stack([0.5 * tf, np.zeros_like(tf), np.full_like(tf, -0.9)])
    hip_cam[(tf > 3.0) & (tf < 3.3)] = np.nan                   # frames without a hip
    fused = np.column_stack([0.5 * t, np.zeros_like(t), np.full_like(t, -0.9)])
    off = (t >= 1.0) & (t < 1.5)
    fused[off, 1] += 0.5
    has_cam = t < 3.8
    d = camera_disagreement(t, fused, has_cam, tf, hip_cam)
    np.testing.assert_array_equal(d, off)
    assert not camera_disagreement(t, fused, np.zeros_like(has_cam), tf, hip_cam).any()


def test_overground_gap_one_stride_after_a_standing_start(simulated):
    """The subject stands for 3 s, starts walking and leaves the view within a stride
    (the markers are lost to the end): no whole stride with the camera to calibrate the
    step on, so the stance kinematics are used as they are; the horizontal
    drift stays within 5 % of the distance walked (a step calibrated against the speed of
    the standing start is cut by 30 %: a third of the distance)."""
    path = simulated("walk", duration_s=12.0, seed=6, render_video=False, overground_speed_m_s=0.9,
                     marker_loss_s=((5.3, 12.0),))
    tr, s, res = _fused_with_synthetic_camera(path, seed=6)
    br = bridge_fusion(s, res)
    t = res.time_s
    gap = t >= 5.5
    assert np.all(br["method"][gap] == STANCE)
    hip = tr.interp("p_world_joints_m", t)[:, 0, :2]
    walked = np.linalg.norm(hip[gap][-1] - hip[gap][0])
    drift = np.linalg.norm(br["p_world_joints_m"][gap, 0, :2] - hip[gap], axis=1)
    assert walked > 5.0 and drift.max() < 0.05 * walked


def test_walking_direction_ignores_heading_drift_and_follows_turns():
    """The fused thigh heading drifts by 4 deg over a 9 s gap (a magnetic disturbance) while
    the hip walks straight: the bridged hip stays within 1 % of the distance (following
    the drifted heading puts it 2.4 % sideways); a 90 deg turn of the heading is
    followed in full."""
    from legtrack.kinematics.hip_gap import HipGapParams, _walking_direction
    t0 = 5.0
    drift = np.radians(4.0) * np.clip(t0 - np.arange(0, 14, 0.01), None, 0) / -9.0
    t, joints, q_th, st, v, L = _pendulum_walk(drift)
    cam = t < t0
    out, method = bridge_camera_gaps(t, joints, q_th, q_th, (L, 0.0), cam, st)
    gap = ~cam
    assert np.all(method[gap] == STANCE)
    err = out[gap, 0, :2] - joints[gap, 0, :2]
    assert np.abs(err[:, 1]).max() < 0.01 * v * (t[-1] - t0)
    out_follow, _ = bridge_camera_gaps(t, joints, q_th, q_th, (L, 0.0), cam, st, HipGapParams(turn_deg=(0.0, 1e-6)))
    assert np.abs(out_follow[gap, 0, 1] - joints[gap, 0, 1]).max() > 0.02 * v * (t[-1] - t0)
    turn = np.radians(90.0) * np.clip(t - 7.0, 0.0, 1.0)
    _, _, q_turn, _, _, _ = _pendulum_walk(turn)
    u = _walking_direction(t, q_turn, np.array([v, 0.0, 0.0]), (2.0, t0), 3.0)
    np.testing.assert_allclose(u[-1], [0.0, 1.0], atol=1e-3)
    np.testing.assert_allclose(u[t < 7.0], np.tile([1.0, 0.0], ((t < 7.0).sum(), 1)), atol=1e-3)


def test_held_hip_meets_the_camera_without_a_jump():
    t = np.arange(0, 12, 0.01)
    hip = np.column_stack([0.02 * np.sin(2 * np.pi * t), np.zeros_like(t), np.full_like(t, -0.9)])
    joints = np.stack([hip, hip + [0, 0, 0.4], hip + [0, 0, 0.8]], axis=1)
    fused = joints.copy()
    cam = (t < 4) | (t >= 9)
    fused[~cam] += np.linspace(0, 0.5, (~cam).sum())[:, None, None]     # the wander to remove
    q = np.tile([1.0, 0, 0, 0], (t.shape[0], 1))
    ph = np.mod(t, 1.0)
    out, method = bridge_camera_gaps(t, fused, q, q, (0.4, 0.4), cam, np.zeros_like(cam), phase=ph)
    gap = ~cam
    assert np.all(method[gap] == HELD) and np.any(method == BLEND)
    err = np.linalg.norm(out[gap] - joints[gap], axis=-1)
    assert err.max() < 0.01                                              # the stride-locked swing is kept
    step = np.linalg.norm(np.diff(out[:, 0], axis=0), axis=1)
    assert step.max() < 0.01                                            # no jump anywhere (1 cm in 10 ms)
    np.testing.assert_allclose(gait_phase(np.array([0.5, 1.25]), np.array([0.0, 1.0, 1.5])), [0.5, 0.5])
    assert camera_support(np.array([0.0, 0.5]), np.array([0.05]), 0.1).tolist() == [True, False]


def test_walking_in_place_through_marker_loss(simulated):
    path = simulated("walk", duration_s=14.0, seed=4, render_video=False, static_s=1.0, marker_loss_s=((6.0, 10.0),))
    tr, s, res = _fused_with_synthetic_camera(path, seed=4)
    assert np.all(tr.not_visible_reason[(tr.frame_true_time_s >= 6.0) & (tr.frame_true_time_s < 10.0)] == 4)
    br = bridge_fusion(s, res)
    t = res.time_s
    gap = (t >= 6.2) & (t < 9.85)       # rows within 0.1 s of a frame have the camera
    assert br["camera_less"][gap].all() and not br["camera_less"][(t < 5.9) | (t > 10.6)].any()
    pt = tr.interp("p_world_joints_m", t)
    e = np.linalg.norm(br["p_world_joints_m"] - pt, axis=-1)[gap]
    e0 = np.linalg.norm(res.p_world_joints_m - pt, axis=-1)[gap]
    rmse = np.sqrt(np.mean(e ** 2, axis=0))
    assert np.all(rmse[1:] <= 0.05) and np.sqrt(np.mean(e0[:, 2] ** 2)) > rmse[2]


def test_overground_simulation_walks_with_a_planted_stance_foot(simulated):
    from legtrack.simulate import read_truth
    path = simulated("walk", duration_s=9.0, seed=5, render_video=False, static_s=1.0, overground_speed_m_s=1.3)
    tr = read_truth(path)
    t = tr.time_s
    hip = tr.p_world_joints_m[:, 0]
    m = (t >= 4.0) & (t <= 8.0)
    speed = np.linalg.norm(hip[m][-1, :2] - hip[m][0, :2]) / (t[m][-1] - t[m][0])
    assert speed == pytest.approx(1.3, rel=0.05)
    ic, to = tr.initial_contact_s, tr.toe_off_s
    ankle = tr.p_world_joints_m[:, 2, :2]
    for a in ic[ic > 3.0][:3]:                        # over each stance the ankle ends where it started
        b = to[to > a][0]
        moved = np.linalg.norm(ankle[np.searchsorted(t, b)] - ankle[np.searchsorted(t, a)])
        assert moved < 0.1


@pytest.mark.parametrize("args, words", [
    (["--marker-loss", "12-22"], "expected START:END"),
    (["--marker-loss", "22:12"], "END must be after START"),
    (["--overground", "fast"], "expected a speed in m/s"),
])
def test_simulate_cli_refuses_bad_gap_and_speed_options(tmp_path, args, words):
    import os
    import subprocess
    import sys
    env = dict(os.environ)
    env.pop("LEGTRACK_DEBUG", None)
    r = subprocess.run([sys.executable, "-m", "legtrack.cli.main", "simulate", "walk", "--out", str(tmp_path / "s"),
                        "--no-video", "--duration", "2", *args], capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode != 0 and "Traceback" not in r.stdout + r.stderr
    assert words in r.stdout + r.stderr
    assert not (tmp_path / "s" / "session.toml").exists()


def test_cadence_speed_is_one_stride_length_per_stride():
    """1.2 m per stride: 1 s strides give 1.2 m/s, 1.5 s strides 0.8 m/s; a 3 s stride (3.5
    to 6.5 s) holds a pause: the first half of the stride before it at its speed (0.8 m/s
    to 4.25 s), nothing, the last half of the stride after it (1.2 m/s from 6.0 s), one
    stride length in all; before the first contact 0; after the last contact one stride
    (1 s) at the last stride's speed, then 0."""
    from legtrack.kinematics.hip_gap import cadence_speed
    ic = np.array([1.0, 2.0, 3.5, 6.5, 7.5])
    t = np.array([0.5, 1.0, 1.9, 2.0, 3.4, 4.0, 5.0, 6.1, 6.9, 7.6, 8.4, 8.6, 10.1])
    np.testing.assert_allclose(cadence_speed(t, ic, 1.2, max_stride_s=2.5),
                               [0.0, 1.2, 1.2, 0.8, 0.8, 0.8, 0.0, 1.2, 1.2, 1.2, 1.2, 0.0, 0.0])
    assert not cadence_speed(t, ic[:1], 1.2).any()
    tt = np.arange(0.0, 12.0, 0.001)
    v = cadence_speed(tt, ic, 1.2)
    paused = (tt >= 3.5) & (tt < 6.5)
    assert abs(np.sum(v[paused]) * 0.001 - 1.2) < 0.01       # the paused stride keeps its length
    # the leg on the ground for a whole stride after the last contact: the subject stopped,
    # half a stride (the other leg's last step), then 0
    stopped = cadence_speed(tt, ic, 1.2, stance=tt >= 7.5)
    assert abs(np.sum(stopped[tt >= 7.5]) * 0.001 - 0.6) < 0.01
    walking = cadence_speed(tt, ic, 1.2, stance=(tt >= 7.5) & (tt < 8.1))
    assert abs(np.sum(walking[tt >= 7.5]) * 0.001 - 1.2) < 0.01


def _planted_pendulum(t, x, moving, ph, L=1.0, v=1.2, sign=1.0):
    """Joints and thigh orientation of a planted-foot pendulum (contacts at whole ``ph``,
    leg ``L`` m, sweeping ``v`` m per unit phase, towards ``sign`` x): the hip at ``x`` (N,)
    along world x."""
    from legtrack.rotations import quat_from_two_vectors
    k = np.floor(ph)
    dx = np.where(moving, v * (ph - (k + 0.3)), 0.0)
    hip = np.column_stack([x, np.zeros_like(t), np.zeros_like(t)])
    vec = np.column_stack([-sign * dx, np.zeros_like(t), np.sqrt(L ** 2 - dx ** 2)])
    q_th = quat_from_two_vectors(np.broadcast_to([-1.0, 0.0, 0.0], vec.shape), vec / L)
    return hip, np.stack([hip, hip + 0.5 * vec, hip + vec], axis=1), q_th


def test_overground_stride_length_survives_an_about_turn_before_the_gap():
    """1.2 m/s, 1 s strides, an about-turn at 4.3 s (the end of a walkway), markers lost from
    7.5 s to the end: the stride length is taken over the strides after the turn (the
    straight chord over the 8 s window, across the turn, collapses to 0.12 m per stride),
    so the hip is within 2 % of the 5.4 m walked at the end."""
    dt, v = 0.01, 1.2
    t = np.arange(0, 12, dt)
    sig = np.where(t < 4.3, 1.0, -1.0)
    x = np.cumsum(sig * v * dt)
    x -= x[0]
    hip, joints, q_th = _planted_pendulum(t, x, np.ones(t.shape, bool), t, sign=sig)
    cam, st, ic = t < 7.5, (t - np.floor(t)) < 0.6, np.arange(1.0, 12.0)
    out, method = bridge_camera_gaps(t, joints, q_th, q_th, (1.0, 0.0), cam, st, initial_contact_s=ic)
    assert np.all(method[~cam] == STANCE)
    walked = v * (t[-1] - 7.5)
    assert np.linalg.norm(out[-1, 0, :2] - hip[-1, :2]) < 0.02 * walked


def test_overground_hip_stops_with_the_subject():
    """Walking at 1.2 m/s, the last initial contact at 8 s, standing from 8.5 s (the leg
    stays on the ground), markers lost from 6 s to the end: the hip stops half a stride
    after the last contact (within 5 cm at the end), not a whole 2.5 s later (3 m on)."""
    dt, v = 0.01, 1.2
    t = np.arange(0, 12, dt)
    tstop = 8.5
    moving = t < tstop
    hip, joints, q_th = _planted_pendulum(t, v * np.minimum(t, tstop), moving, t)
    cam = t < 6.0
    st = ((t - np.floor(t)) < 0.6) | ~moving
    out, method = bridge_camera_gaps(t, joints, q_th, q_th, (1.0, 0.0), cam, st, initial_contact_s=np.arange(1.0, 9.0))
    assert np.all(method[~cam] == STANCE)
    assert abs(out[-1, 0, 0] - hip[-1, 0]) < 0.05


def test_overground_pause_inside_the_gap_keeps_its_stride():
    """Walking to 8.5 s (last contact 8 s), standing 8.5-11 s, walking on (contacts 11.5,
    12.5, ...), markers lost from 6 s to the end: the paused stride still covers one stride
    length (the stop step and the first step), the hip is within 5 cm of the truth at the
    end (speed 0 over the whole paused stride loses 1.2 m)."""
    dt, v = 0.01, 1.2
    t = np.arange(0, 16, dt)
    moving = (t < 8.5) | (t >= 11.0)
    x = np.concatenate([[0.0], np.cumsum(np.where(moving, v, 0.0)[1:] * dt)])
    ph = np.where(t < 8.5, t, np.where(t >= 11.0, t - 2.5, 8.5))
    hip, joints, q_th = _planted_pendulum(t, x, moving, ph)
    cam = t < 6.0
    st = ((ph - np.floor(ph)) < 0.6) | ~moving
    ic = np.concatenate([np.arange(1.0, 9.0), np.arange(11.5, 16.0)])
    out, method = bridge_camera_gaps(t, joints, q_th, q_th, (1.0, 0.0), cam, st, initial_contact_s=ic)
    assert np.all(method[~cam] == STANCE)
    assert abs(out[-1, 0, 0] - hip[-1, 0]) < 0.05


def test_overground_running_faster_than_the_pendulum_bound():
    """Running at 4 m/s (2.8 m strides of 0.7 s), markers lost from 5 s to the end: the
    cadence speed is not cut to the pendulum's 2.5 m/s bound (the hip within 1 % of the
    distance; with the cadence bound at 2.5 m/s it falls 38 % behind)."""
    from legtrack.kinematics.hip_gap import HipGapParams
    dt, v, T = 0.005, 4.0, 0.7
    t = np.arange(0, 12, dt)
    hip, joints, q_th = _planted_pendulum(t, v * t, np.ones(t.shape, bool), t / T, L=1.0, v=v * T * 0.2)
    ph = t / T
    cam, st, ic = t < 5.0, (ph - np.floor(ph)) < 0.35, T * np.arange(1, 18)
    walked = v * (t[-1] - 5.0)
    out, method = bridge_camera_gaps(t, joints, q_th, q_th, (1.0, 0.0), cam, st, initial_contact_s=ic)
    assert np.all(method[~cam] == STANCE)
    assert np.linalg.norm(out[-1, 0, :2] - hip[-1, :2]) < 0.01 * walked
    slow, _ = bridge_camera_gaps(t, joints, q_th, q_th, (1.0, 0.0), cam, st, HipGapParams(max_cadence_speed_m_s=2.5),
                                 initial_contact_s=ic)
    assert hip[-1, 0] - slow[-1, 0, 0] > 0.3 * walked


@pytest.mark.parametrize("kw, words", [
    (dict(max_stride_s=-1.0), "max_stride_s must be > 0"),
    (dict(max_stride_s=float("nan")), "max_stride_s must be > 0"),
    (dict(max_cadence_speed_m_s=0.0), "max_cadence_speed_m_s must be > 0"),
    (dict(closure_max_m=-0.1), "closure_max_m must be >= 0"),
    (dict(calibration_strides=0), "calibration_strides must be an integer >= 1"),
    (dict(turn_deg=(20.0, 6.0)), "turn_deg must be (low, high)"),
    (dict(stride_check=(0.7,)), "stride_check must be (low, high)"),
])
def test_hip_gap_params_refuse_bad_values(kw, words):
    from legtrack.kinematics.hip_gap import HipGapParams
    with pytest.raises(ValueError, match=re.escape(words)):
        HipGapParams(**kw)
    HipGapParams()                                   # the defaults are valid


def test_overground_stride_length_does_not_follow_the_swing_amplitude():
    """A planted-foot pendulum (1.2 m per 1 s stride, 1 m long) whose leg sweeps 10 % further
    from 6 s on (the stance foot slides: a swing the hip does not follow, as the lab
    preset's stride-amplitude variability), markers lost from 5 s to the end: with the
    initial contacts the hip advances one camera-calibrated stride per stride, within
    0.5 % of the distance; the stance pendulum scaled before the gap walks 10 % too far
    once the sweep has grown (more than 5 %)."""
    from legtrack.kinematics.hip_gap import HipGapParams
    from legtrack.rotations import quat_from_two_vectors
    dt, v, L = 0.01, 1.2, 1.0
    t = np.arange(0, 14, dt)
    k = np.floor(t)
    hip = np.column_stack([v * t, np.zeros_like(t), np.zeros_like(t)])
    amp = 1.0 + 0.1 * np.clip(t - 6.0, 0.0, 1.0)
    dx = amp * (hip[:, 0] - v * (k + 0.3))
    vec = np.column_stack([-dx, np.zeros_like(t), np.sqrt(L ** 2 - dx ** 2)])
    q_th = quat_from_two_vectors(np.broadcast_to([-1.0, 0.0, 0.0], vec.shape), vec / L)
    joints = np.stack([hip, hip + 0.5 * vec, hip + vec], axis=1)
    cam, st, ic = t < 5.0, (t - k) < 0.6, np.arange(1.0, 14.0)
    gap = ~cam
    walked = v * (t[-1] - 5.0)
    out, method = bridge_camera_gaps(t, joints, q_th, q_th, (L, 0.0), cam, st, initial_contact_s=ic)
    assert np.all(method[gap] == STANCE)
    drift = np.linalg.norm(out[gap, 0, :2] - hip[gap, :2], axis=1)
    assert drift.max() < 0.005 * walked
    old, _ = bridge_camera_gaps(t, joints, q_th, q_th, (L, 0.0), cam, st, HipGapParams(stride_length_from_camera=False),
                                initial_contact_s=ic)
    assert np.linalg.norm(old[gap, 0, :2] - hip[gap, :2], axis=1).max() > 0.05 * walked
