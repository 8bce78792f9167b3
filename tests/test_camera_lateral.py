"""The segments' z axis from the plane the leg swings in (legtrack.camera.lateral), the segment
frame built on it, and the marker area next to a limb's edge (the detector's background ring)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from legtrack.camera import geometry as geo
from legtrack.camera.detect import DetectParams, MarkerDetector
from legtrack.camera.lateral import LateralEstimator, LateralParams
from legtrack.camera.synth import coverage, square_corners
from legtrack.rotations import matrix_to_quat, quat_from_axis_angle, quat_to_matrix

DOWN_W = np.array([0.0, 0.0, 1.0])     # world NED


def _camera_pose(pitch_deg=0.0):
    """Camera looking north (world x), pitched down by ``pitch_deg``: q_world_camera."""
    z = np.array([1.0, 0.0, 0.0])
    y = DOWN_W.copy()
    x = np.cross(y, z)
    R = np.column_stack([x, y, z])
    Rp = quat_to_matrix(quat_from_axis_angle(x, math.radians(pitch_deg)))
    return matrix_to_quat(Rp @ R), Rp @ R


def _swing(yaw_deg, n=240, fps=30.0, noise_depth=0.0, seed=0, pitch_deg=0.0, amp_deg=25.0):
    """Unit long axes (camera frame) of a thigh and a shank swinging in a sagittal plane whose
    direction of progression is the camera's x axis (east) turned ``yaw_deg`` about the vertical."""
    q, R_wc = _camera_pose(pitch_deg)
    w = quat_to_matrix(quat_from_axis_angle(DOWN_W, math.radians(yaw_deg))) @ np.array([0.0, 1.0, 0.0])
    up = -DOWN_W
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fps
    out = []
    for k, tk in enumerate(t):
        axes = []
        for phase, amp in ((0.0, amp_deg), (1.2, 1.6 * amp_deg)):
            th = math.radians(5.0 + amp * math.sin(2 * math.pi * 0.9 * tk + phase))
            xw = math.cos(th) * up + math.sin(th) * w
            xc = R_wc.T @ xw
            xc[2] += noise_depth * rng.standard_normal()
            axes.append(xc)
        out.append((tk, axes))
    lat_w = np.cross(w, DOWN_W)
    return q, R_wc, out, R_wc.T @ (lat_w / np.linalg.norm(lat_w))


@pytest.mark.parametrize("yaw_deg,pitch_deg", [(0.0, 0.0), (20.0, 0.0), (-25.0, 10.0), (12.0, -8.0)])
def test_lateral_direction_of_a_swinging_leg(yaw_deg, pitch_deg):
    """The yaw of the swing plane from the side view comes back; depth noise in the long axes
    (5 % of their length, 3 deg) does not bias it."""
    for sign in (1.0, -1.0):
        q, R_wc, frames, lat_true = _swing(yaw_deg, noise_depth=0.05, pitch_deg=pitch_deg)
        est = LateralEstimator(q, sign)
        for tk, axes in frames:
            est.update(tk, axes)
        lat = est.lateral_camera()
        want = lat_true if float(lat_true @ est.e1) * sign >= 0 else -lat_true
        assert math.degrees(math.acos(min(1.0, float(lat @ want)))) < 1.0, (lat, want)
        assert math.degrees(est.yaw_rad()) == pytest.approx(-yaw_deg if sign > 0 else -yaw_deg, abs=1.0) or \
            abs(math.degrees(est.yaw_rad())) == pytest.approx(abs(yaw_deg), abs=1.0)
        assert abs(float(lat @ (R_wc.T @ DOWN_W))) < 1e-9      # horizontal


def test_lateral_falls_back_to_the_horizontal_optical_axis():
    """Standing (no swing), or a pose that is not a side view: the optical axis (made
    horizontal), signed; a state round trip changes nothing."""
    q, R_wc, frames, _ = _swing(15.0, amp_deg=1.0, noise_depth=0.02)
    est = LateralEstimator(q, -1.0)
    for tk, axes in frames:
        est.update(tk, axes)
    assert np.isnan(est.yaw_rad())
    np.testing.assert_allclose(est.lateral_camera(), [0.0, 0.0, -1.0], atol=1e-12)
    q_down = matrix_to_quat(np.eye(3))          # optical axis = world down
    est2 = LateralEstimator(q_down, 1.0)
    est2.update(0.0, [np.array([0.0, 1.0, 0.0])])
    assert not est2.usable
    np.testing.assert_allclose(est2.lateral_camera(), [0.0, 0.0, 1.0])
    q, _, frames, _ = _swing(-18.0)
    a = LateralEstimator(q, 1.0)
    for tk, axes in frames[:100]:
        a.update(tk, axes)
    b = LateralEstimator(q, 1.0, LateralParams())
    b.set_state(a.get_state())
    for tk, axes in frames[100:]:
        a.update(tk, axes)
        b.update(tk, axes)
    np.testing.assert_array_equal(a.lateral_camera(), b.lateral_camera())


def test_segment_frame_on_the_lateral_direction():
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.standard_normal(3)
        lat = rng.standard_normal(3)
        lat /= np.linalg.norm(lat)
        R = geo.segment_rotation_camera(x, "left", True, lat)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 0], x / np.linalg.norm(x), atol=1e-12)
        # z is the lateral direction made orthogonal to x: in their plane, on lat's side
        assert abs(np.linalg.det(np.column_stack([R[:, 2], lat, x]))) < 1e-9
        assert R[:, 2] @ lat > 0
    # the true segment frame comes back when the lateral direction is the segment's z
    Rt = quat_to_matrix(matrix_to_quat(np.linalg.qr(rng.standard_normal((3, 3)))[0] *
                                       np.sign(np.linalg.det(np.linalg.qr(rng.standard_normal((3, 3)))[0]))))
    Rt = Rt if np.linalg.det(Rt) > 0 else -Rt
    np.testing.assert_allclose(geo.segment_rotation_camera(Rt[:, 0], "right", True, Rt[:, 2]), Rt, atol=1e-12)
    # joints from markers with the true frame: exact
    offs = np.array([[0.0, 0.005, 0.07], [0.01, 0.0, 0.05], [0.0, -0.004, 0.06]])
    from legtrack.io.model import MarkerPlacement, MarkersConfig
    mk = MarkersConfig("green", 0.05, *(MarkerPlacement("thigh", o) for o in offs))
    pj = np.array([[0.1, -0.3, 2.5], [0.0, 0.0, 2.5], [-0.1, 0.3, 2.5]])
    pj[1] = pj[0] - 0.42 * Rt[:, 0]
    pj[2] = pj[1] - 0.40 * Rt[:, 0]
    pm = pj + offs @ Rt.T
    est, _ = geo.joints_from_markers(pm, mk, "right", True, iterations=6, lateral_camera=Rt[:, 2])
    np.testing.assert_allclose(est, pj, atol=2e-4)


def _marker_on_limb(u, v, side_px, limb_px, seed=0):
    """A green square on a vertical limb stripe whose colour difference is 11 DN above the wall's."""
    H, W = 120, 160
    wall = np.float32([120, 115, 110])
    limb = np.float32([60, 140, 130])
    marker = np.float32([40, 175, 50])
    stripe = np.array([[u - limb_px / 2, 0.0], [u + limb_px / 2, 0.0], [u + limb_px / 2, H], [u - limb_px / 2, H]])
    cs = coverage((H, W), [stripe])[..., None]
    cm = coverage((H, W), [square_corners(u, v, side_px)])[..., None]
    img = wall * (1 - cs) + limb * cs
    img = img * (1 - cm) + marker * cm
    img += 1.0 * np.random.default_rng(seed).standard_normal(img.shape).astype(np.float32)
    return np.clip(np.round(img), 0, 255).astype(np.uint8), float(cm.sum())


def test_area_of_a_marker_near_the_edge_of_its_limb():
    """The background ring next to the blob: the limb's edge 8 px beyond the marker does not
    bias the area (a ring out to the window's edge fits two surfaces and does)."""
    new, old = [], []
    for k, (du, dv) in enumerate([(0.0, 0.0), (0.3, 0.6), (0.5, 0.25), (0.75, 0.8)]):
        img, a_true = _marker_on_limb(80.3 + du, 60.1 + dv, 10.0, 26.0, seed=k)
        for det, out in ((MarkerDetector(), new), (MarkerDetector(DetectParams(ring_gap_px=3, ring_width_px=0)), old)):
            b = det.detect(img)
            assert len(b) == 1
            out.append(b.area_px[0] / a_true)
    assert np.all(np.abs(np.array(new) - 1.0) < 0.015), new
    new, old = np.abs(np.array(new) - 1.0), np.abs(np.array(old) - 1.0)
    assert old.max() > 0.025 and old.mean() > 2 * new.mean(), (new, old)


def test_lateral_yaw_from_the_shank_on_simulated_running(tmp_path):
    """On the simulator's 3D running (pelvis rotation and hip rotation swing the thigh's plane
    with the stride), the swing-plane yaw from the shank's long axis alone comes back within
    2 deg of the camera's drawn yaw (wide tuning seed 113, yawed -18.2 deg): the default. The
    thigh's axes pull it off (measured -22.7 deg with both segments, the shank alone -17.7)."""
    from legtrack.simulate import read_truth, simulate_session
    out = tmp_path / "run"
    simulate_session(out, "run", seed=113, duration_s=10.0, realism="clean", render_video=False)
    tr = read_truth(out)
    drawn = json.loads(str(tr.params_json))["camera_yaw_deg"]
    pm = tr.p_camera_markers_m
    q = np.asarray(tr.q_world_camera_true, float)
    yaws = {}
    for segs in (LateralParams().segments, ("thigh", "shank")):
        est = LateralEstimator(q, 1.0, LateralParams(segments=segs))
        for k, t in enumerate(tr.frame_true_time_s):
            axes = {"thigh": pm[k, 0] - pm[k, 1], "shank": pm[k, 1] - pm[k, 2]}
            est.update(float(t), [axes[s] for s in segs])
        yaws[segs] = abs(math.degrees(est.yaw_rad()))
    assert LateralParams().segments == ("shank",)
    assert yaws[("shank",)] == pytest.approx(abs(drawn), abs=2.0), yaws
    assert abs(yaws[("thigh", "shank")] - abs(drawn)) > 3.0, yaws


def test_lateral_params_reject_unknown_segments():
    import pytest
    from legtrack.camera.lateral import LateralParams
    assert LateralParams().segments == ("shank",)
    LateralParams(segments=("thigh", "shank"))
    for bad in ((), ("shin",), ("shank", "shank")):
        with pytest.raises(ValueError, match="LateralParams.segments"):
            LateralParams(segments=bad)


def test_session_yaw_known_answer_and_guards():
    """The offline yaw: long axes swinging along a direction of progression yawed 17 deg give
    17 deg (noise-free, to 1e-9); depth scatter above the swing, or halves that disagree, give NaN."""
    import math
    from legtrack.camera.lateral import LateralEstimator, LateralParams
    q = np.array([0.5, 0.5, -0.5, -0.5])          # a camera looking horizontally (down = camera y)
    est = LateralEstimator(q, 1.0, LateralParams())
    assert est.usable
    psi = math.radians(17.0)
    t = np.arange(600) / 30.0
    swing = 0.4 * np.sin(2 * np.pi * 0.9 * t)
    w = est.e2 + math.tan(psi) * est.e1
    x = est.down_camera[None, :] + swing[:, None] * w[None, :]   # axes: down plus a swing along w
    got, info = est.session_yaw_rad(x, max_split_deg=4.0)
    assert abs(got - psi) < 1e-9, math.degrees(got)   # h1 = tan(psi) h2 exactly
    lat = est.lateral_for_yaw(got)
    assert abs(lat @ w) < 1e-9 and abs(lat @ est.down_camera) < 1e-9 and lat @ est.e1 > 0
    # depth noise larger than the swing: not clear
    rng = np.random.default_rng(0)
    noisy = x + 0.6 * rng.normal(size=(600, 1)) * est.e1[None, :]
    assert math.isnan(est.session_yaw_rad(noisy, 4.0)[0])
    # the yaw changes between the halves (10 deg against 24): not used
    w2 = est.e2 + math.tan(math.radians(24.0)) * est.e1
    w1 = est.e2 + math.tan(math.radians(10.0)) * est.e1
    x2 = est.down_camera[None, :] + swing[:, None] * np.where(t[:, None] < 10.0, w1[None, :], w2[None, :])
    psi2, info2 = est.session_yaw_rad(x2, 4.0)
    assert math.isnan(psi2) and abs(info2["psi_halves_deg"][0] - info2["psi_halves_deg"][1]) > 4.0
    assert np.isfinite(est.session_yaw_rad(x2, 30.0)[0])


@pytest.mark.parametrize("side", ["right", "left"])
@pytest.mark.parametrize("camera_yaw_deg", [20.0, -20.0])
def test_session_yaw_against_the_simulators_camera_pose(side, camera_yaw_deg):
    """The offline yaw from the true shank long axes of the simulator's running, seen from its
    camera pose (``legtrack.simulate.camera_pose``, turned ``camera_yaw_deg`` round the subject):
    ``psi = -sign * camera_yaw_deg`` (``sign`` the estimator's, +1 for a right leg whose lateral
    side faces the camera) within 4 deg, and the lateral direction for it is within 4 deg of the
    true shank z axis (the knee's flexion axis). Built from the simulator's geometry, not from the
    estimator's own basis."""
    from legtrack.simulate.camera_pose import camera_pose
    from legtrack.simulate.leg import LegModel
    from legtrack.simulate.params import SimParams

    p = SimParams(side=side, camera_yaw_deg=camera_yaw_deg)
    model = LegModel("run", p, {}, np.zeros((3, 3)))
    q_wc, _ = camera_pose(p, model)
    R_wc = quat_to_matrix(q_wc)
    t = np.arange(0.0, 10.0, 1.0 / 30.0)
    _, q_seg, *_ = model.positions(t)
    R_ws = quat_to_matrix(q_seg["shank"])                        # (N, 3, 3) world <- shank
    R_cs = np.einsum("ji,njk->nik", R_wc, R_ws)                  # camera <- shank
    x_axes, z_true = R_cs[:, :, 0], R_cs[:, :, 2].mean(axis=0)
    z_true /= np.linalg.norm(z_true)
    sign = 1.0 if side == "right" else -1.0
    est = LateralEstimator(q_wc, sign, LateralParams())
    psi, info = est.session_yaw_rad(x_axes, max_split_deg=4.0)
    assert math.degrees(psi) == pytest.approx(-sign * camera_yaw_deg, abs=4.0), (math.degrees(psi), info)
    lat = est.lateral_for_yaw(psi)
    assert math.degrees(math.acos(min(1.0, float(lat @ z_true)))) < 4.0, (lat, z_true)
    # the optical axis (no yaw) is 20 deg off: the test tells the two apart
    assert math.degrees(math.acos(min(1.0, float(est.lateral_for_yaw(float("nan")) @ z_true)))) > 12.0
