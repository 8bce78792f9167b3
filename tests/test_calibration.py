"""Rotations to the world: pendulum/compass lines, a static IMU on the camera, the reference heading; CLI."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from legtrack.calibration import frames as F
from legtrack.calibration.synthetic import look_at_q_world_camera, make_static_leg_session, project_world_points
from legtrack.cli.main import main
from legtrack.io import ImuRecording, read_session, read_session_config, write_imu_csv
from legtrack.io.model import ReferenceConfig
from legtrack.rotations import (quat_angle_rad, quat_conj, quat_from_axis_angle, quat_mul, quat_rotate,
                                quat_to_matrix)

K = np.array([[600.0, 0, 320.0], [0, 600.0, 240.0], [0, 0, 1]])
DIST = np.array([-0.2, 0.05, 0.001, -0.0005, 0.0])


def _scene():
    """A camera 1.5 m up, facing heading 35 deg, pitched 20 deg down, rolled 5 deg; lines 3 m ahead."""
    fwd = np.array([np.cos(np.radians(35)), np.sin(np.radians(35)), 0.0])
    q = look_at_q_world_camera(fwd * np.cos(np.radians(20)) + np.array([0, 0, np.sin(np.radians(20))]))
    q = quat_mul(q, quat_from_axis_angle([0, 0, 1.0], np.radians(5)))
    p_cam = np.array([0.0, 0.0, -1.5])
    right = quat_rotate(q, [1.0, 0, 0])
    right[2] = 0
    c0 = p_cam + 3.0 * fwd + np.array([0, 0, 1.0])
    return q, p_cam, fwd, right, c0


def _lines(q, p_cam, right, c0, offsets=(-1.0, 0.0, 1.0), length=1.2, compass_len=1.0):
    pend = []
    for off in offsets:
        top = c0 + off * right + np.array([0, 0, -0.9])
        pend.append(project_world_points([top, top + [0, 0, length]], q, p_cam, K, DIST).ravel())
    tail = c0 + np.array([-compass_len / 2, 0, 0.4])
    comp = project_world_points([tail, tail + [compass_len, 0, 0]], q, p_cam, K, DIST).ravel()
    return pend, [comp]


def test_lines_noise_free_recover_the_rotation():
    q, p_cam, fwd, right, c0 = _scene()
    pend, comp = _lines(q, p_cam, right, c0, offsets=(-0.8, 0.8))
    res = F.q_world_camera_from_lines(pend, comp, K, DIST)
    assert np.degrees(quat_angle_rad(res.q_world_camera, q)) < 0.5
    assert np.degrees(quat_angle_rad(res.q_world_camera, q)) < 1e-3  # exact up to undistortion
    assert np.allclose(res.down_camera, quat_rotate(quat_conj(q), [0, 0, 1.0]), atol=1e-6)
    assert res.pendulum_residual_deg.max() < 1e-3


def test_lines_with_pixel_noise_within_two_degrees():
    q, p_cam, fwd, right, c0 = _scene()
    pend, comp = _lines(q, p_cam, right, c0)
    rng = np.random.default_rng(7)
    err = []
    for _ in range(40):
        P = [x + rng.normal(0, 0.5, x.shape) for x in pend]
        C = [x + rng.normal(0, 0.5, x.shape) for x in comp]
        err.append(np.degrees(quat_angle_rad(F.q_world_camera_from_lines(P, C, K, DIST).q_world_camera, q)))
    assert np.max(err) < 2.0
    assert np.mean(err) < 1.0
    assert np.mean(err) > 0.01  # the noise does act


def test_more_points_along_a_line_average_the_marking_error():
    q, p_cam, fwd, right, c0 = _scene()
    rng = np.random.default_rng(3)

    def marked(n_points):
        pend = []
        for off in (-1.0, 0.0, 1.0):
            top = c0 + off * right + np.array([0, 0, -0.9])
            pts = top + np.linspace(0, 1.2, n_points)[:, None] * np.array([0, 0, 1.0])
            pend.append(project_world_points(pts, q, p_cam, K, DIST).ravel())
        tail = c0 + np.array([-0.5, 0, 0.4])
        comp = project_world_points(tail + np.linspace(0, 1.0, n_points)[:, None] * [1.0, 0, 0], q, p_cam, K, DIST)
        return pend, [comp.ravel()]

    errs = {}
    for n in (2, 10):
        pend, comp = marked(n)
        e = []
        for _ in range(150):
            P = [x + rng.normal(0, 1.0, x.shape) for x in pend]
            C = [x + rng.normal(0, 1.0, x.shape) for x in comp]
            e.append(np.degrees(quat_angle_rad(F.q_world_camera_from_lines(P, C, K, DIST).q_world_camera, q)))
        errs[n] = np.mean(e)
    assert errs[10] < 0.85 * errs[2]  # theory (line-fit slope variance): about 0.72


def test_endpoint_order_gives_the_sign():
    q, p_cam, fwd, right, c0 = _scene()
    pend, comp = _lines(q, p_cam, right, c0)
    flipped = [np.concatenate([x[2:], x[:2]]) for x in pend]
    d, _ = F.direction_from_parallel_lines(flipped, K, DIST)
    assert np.allclose(d, -quat_rotate(quat_conj(q), [0, 0, 1.0]), atol=1e-6)
    north_back = F.horizontal_direction_from_line(np.concatenate([comp[0][2:], comp[0][:2]]), K, DIST,
                                                  quat_rotate(quat_conj(q), [0, 0, 1.0]))
    assert np.allclose(north_back, -quat_rotate(quat_conj(q), [1.0, 0, 0]), atol=1e-6)


def test_degenerate_lines_raise_clear_errors():
    q, p_cam, fwd, right, c0 = _scene()
    pend, comp = _lines(q, p_cam, right, c0)
    with pytest.raises(ValueError, match="line endpoints identical"):
        F.line_plane_normal([100, 100, 100, 100], K, DIST)
    with pytest.raises(ValueError, match="at least two places"):
        F.direction_from_parallel_lines(pend[:1], K, DIST)
    with pytest.raises(ValueError, match="one plane through the camera"):
        F.direction_from_parallel_lines([pend[0], pend[0] + 0.01], K, DIST)
    with pytest.raises(ValueError, match="parallel"):
        F.q_world_from_down_north([0, 0, 1.0], [0, 0, 2.0])
    # A level camera at the compass's height sees it edge-on: its plane is horizontal.
    q_level = look_at_q_world_camera([1.0, 0, 0])
    line = project_world_points([[2.0, -0.3, 0.0], [2.5, 0.3, 0.0]], q_level, np.zeros(3), K, DIST).ravel()
    with pytest.raises(ValueError, match="edge-on"):
        F.horizontal_direction_from_line(line, K, DIST, [0, 1.0, 0])


def _imu_on_camera(q_world_camera, q_camera_imu, noise, n=300, seed=0):
    q_world_imu = quat_mul(q_world_camera, q_camera_imu)
    rng = np.random.default_rng(seed)
    m_world = np.array([20.0, 0.0, 44.0])
    acc = quat_rotate(quat_conj(q_world_imu), [0, 0, -9.81])
    mag = quat_rotate(quat_conj(q_world_imu), m_world)
    t = np.arange(n) / 100.0
    return ImuRecording(t, noise * rng.normal(0, 0.01, (n, 3)), acc + noise * rng.normal(0, 0.05, (n, 3)),
                        mag + noise * rng.normal(0, 1.0, (n, 3))), m_world


@pytest.mark.parametrize("noise,tol_deg", [(0.0, 0.5), (1.0, 2.0)])
def test_static_imu_on_the_camera(noise, tol_deg):
    q, *_ = _scene()
    q_ci = quat_from_axis_angle([0.3, -1.0, 0.2], 1.1)
    rec, m_world = _imu_on_camera(q, q_ci, noise)
    st = F.static_imu(rec, 2.0)
    q_wi = F.q_world_sensor_from_static(st.acc_m_s2, st.mag_uT, m_world)
    q_wc = quat_mul(q_wi, quat_conj(q_ci))
    assert np.degrees(quat_angle_rad(q_wc, q)) < tol_deg
    if noise == 0:
        assert np.degrees(quat_angle_rad(q_wc, q)) < 1e-6


def test_field_dip_does_not_change_the_imu_rotation():
    q, *_ = _scene()
    rec, m_world = _imu_on_camera(q, np.array([1.0, 0, 0, 0]), 0.0)
    st = F.static_imu(rec, 2.0)
    a = F.q_world_sensor_from_static(st.acc_m_s2, st.mag_uT, m_world)
    b = F.q_world_sensor_from_static(st.acc_m_s2, st.mag_uT, [20.0, 0.0, 10.0])  # a wrong dip in session.toml
    assert np.degrees(quat_angle_rad(a, b)) < 1e-6
    with pytest.raises(ValueError, match="parallel"):
        F.q_world_sensor_from_static(st.acc_m_s2, -st.acc_m_s2, m_world)


def test_camera_position_from_a_point_at_a_known_distance():
    q, p_cam, *_ = _scene()
    point = np.array([2.0, 1.5, 0.3])
    uv = project_world_points(point, q, p_cam, K, DIST)[0]
    p = F.camera_position_from_point(uv, np.linalg.norm(point - p_cam), K, DIST, q, point)
    assert np.allclose(p, p_cam, atol=1e-6)


@pytest.mark.parametrize("vertical,heading_axis,heading", [("z", None, 0.0), ("z", None, 70.0), ("y", "x", -30.0),
                                                          ("-z", "y", 120.0), ("y", "-z", 10.0)])
def test_reference_from_vertical_and_heading(vertical, heading_axis, heading):
    q = F.q_world_reference_from_heading(vertical, heading, heading_axis)
    R = quat_to_matrix(q)
    assert np.linalg.det(R) == pytest.approx(1.0)
    iv, sv = F.parse_axis(vertical)
    up_ref = np.zeros(3)
    up_ref[iv] = sv
    assert np.allclose(R @ up_ref, [0, 0, -1.0], atol=1e-12)
    if heading_axis is None:
        ih, sh = next(i for i in range(3) if i != iv), 1.0
    else:
        ih, sh = F.parse_axis(heading_axis)
    e = np.zeros(3)
    e[ih] = sh
    h = np.radians(heading)
    assert np.allclose(R @ e, [np.cos(h), np.sin(h), 0.0], atol=1e-12)
    assert F.heading_deg_of(R @ e) == pytest.approx(((heading + 180) % 360) - 180)


def test_equation_27_composes_through_the_world():
    q_wr = F.q_world_reference_from_heading("z", 70.0)
    q_ws = quat_from_axis_angle([1.0, 2.0, -0.5], 0.8)
    v = np.array([0.3, -0.2, 0.9])
    v_reference = quat_to_matrix(q_wr).T @ quat_to_matrix(q_ws) @ v   # q_reference_sensor = conj(q_wr) q_ws
    ref = ReferenceConfig("reference.trc", q_wr, np.array([0.5, -1.0, 0.2]))
    assert np.allclose(ref.to_world(v_reference), quat_rotate(q_ws, v) + [0.5, -1.0, 0.2])
    assert np.allclose(ref.to_world(np.tile(v_reference, (4, 3, 1)))[3, 2], quat_rotate(q_ws, v) + [0.5, -1.0, 0.2])
    with pytest.raises(ValueError, match="horizontal"):
        F.q_world_reference_from_heading("z", 0.0, "-z")
    with pytest.raises(ValueError, match="axis"):
        F.parse_axis("w")


# --------------------------------------------------------------------------- CLI

@pytest.fixture(scope="module")
def _session_template(tmp_path_factory):
    return make_static_leg_session(tmp_path_factory.mktemp("tmpl") / "s", noise=False)


@pytest.fixture()
def session(_session_template, tmp_path):
    """A fresh copy of one synthetic static session (made once per module)."""
    import shutil
    src, truth = _session_template
    return Path(shutil.copytree(src, tmp_path / "s")), truth


def _run(argv, capsys):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def _one_error_line(err: str) -> bool:
    """Exactly one ``error:`` line, no traceback (warnings may precede it)."""
    return sum("error:" in line for line in err.splitlines()) == 1 and "Traceback" not in err


def test_cli_camera_world_from_lines_writes_session(session, capsys):
    path, truth = session
    q, pc = truth["q_world_camera"], truth["p_world_camera_m"]
    K_s, D_s = truth["K"], truth["distortion"]
    fwd = quat_rotate(q, [0, 0, 1.0])
    right = quat_rotate(q, [1.0, 0, 0])
    c0 = pc + 2.5 * fwd
    args = ["calibrate", "camera-world", str(path)]
    for off in (-0.6, 0.6):
        top = c0 + off * right + np.array([0, 0, -0.5])
        uv = project_world_points([top, top + [0, 0, 0.9]], q, pc, K_s, D_s).ravel()
        args += ["--pendulum", ",".join(f"{x:.4f}" for x in uv)]
    tail = c0 + np.array([0, 0, 0.6]) - 0.4 * np.array([1.0, 0, 0])
    uv = project_world_points([tail, tail + [0.8, 0, 0]], q, pc, K_s, D_s).ravel()
    args += ["--compass", ",".join(f"{x:.4f}" for x in uv)]
    # position from the hip marker (detected automatically) at its true distance; the marker centre
    # sits 5 cm lateral of the hip joint (world origin), removed with the thigh IMU's orientation.
    hip_marker = truth["joints_m"][0] + quat_rotate(truth["q_world_thigh"], [0, 0, -0.05])
    args += ["--hip-distance-m", f"{np.linalg.norm(hip_marker - pc):.6f}"]

    # the written rotation starts wrong
    cfg0 = read_session_config(path)
    from dataclasses import replace

    from legtrack.io import write_session_config
    write_session_config(path, replace(cfg0, camera=replace(cfg0.camera, q_world_camera=np.array([1.0, 0, 0, 0]))))
    rc, out, err = _run(args, capsys)
    assert rc == 0, err
    cfg = read_session_config(path)
    assert np.degrees(quat_angle_rad(cfg.camera.q_world_camera, q)) < 0.5
    assert np.linalg.norm(cfg.camera.p_world_camera_m - pc) < 0.02  # marker-centroid pixel, 2 m away
    assert "hip marker offset" in out
    assert cfg.extra["calibration"]["camera_world"]["method"] == "lines"
    assert "hip marker detected" in out


def test_cli_camera_world_from_imu(session, capsys, tmp_path):
    path, truth = session
    q_ci = quat_from_axis_angle([0.0, 1.0, 0.0], np.pi / 2)
    rec, _ = _imu_on_camera(truth["q_world_camera"], q_ci, 1.0)
    write_imu_csv(tmp_path / "cam_imu.csv", rec)
    from dataclasses import replace

    from legtrack.io import write_session_config
    write_session_config(path, replace(read_session_config(path), extra={}))  # intrinsics never calibrated
    rc, out, err = _run(["calibrate", "camera-world", str(path), "--imu", str(tmp_path / "cam_imu.csv"),
                         "--q-camera-imu=" + ",".join(str(x) for x in q_ci), "--position=1,2,-1.5"], capsys)
    assert rc == 0, err
    cfg = read_session_config(path)
    assert np.degrees(quat_angle_rad(cfg.camera.q_world_camera, truth["q_world_camera"])) < 2.0
    assert np.allclose(cfg.camera.p_world_camera_m, [1, 2, -1.5])
    assert "warning: no [calibration.intrinsics] record" in err


@pytest.mark.parametrize("extra,msg", [
    (["--pendulum", "10,10,10,10", "--pendulum", "300,10,300,400", "--compass", "1,2,3,4"], "line endpoints identical"),
    (["--pendulum", "100,10,100,400", "--compass", "1,2,300,4"], "at least two places"),
    (["--pendulum", "100,10,100,400", "--pendulum", "100,20,100,300", "--compass", "1,2,300,4"],
     "one plane through the camera"),
    (["--pendulum", "100,10,100"], "pixel pairs"),
    (["--compass", "1,2,300,4"], "--pendulum"),
    ([], "give the camera's view"),
    (["--imu", "x.csv"], "--q-camera-imu"),
])
def test_cli_camera_world_degenerate_input_one_line(session, capsys, extra, msg):
    path, _ = session
    rc, out, err = _run(["calibrate", "camera-world", str(path)] + extra, capsys)
    assert rc == 2
    assert msg in err
    assert _one_error_line(err)


def test_cli_reference_world_origin_at_hip(session, capsys):
    path, truth = session
    from dataclasses import replace

    from legtrack.io import write_session_config
    cfg = read_session_config(path)  # start uncalibrated
    write_session_config(path, replace(cfg, reference=replace(cfg.reference, q_world_reference=np.array([1.0, 0, 0, 0]),
                                                              p_world_reference_m=np.zeros(3))))
    rc, out, err = _run(["calibrate", "reference-world", str(path), "--vertical-axis", "z", "--heading-deg", "70",
                         "--origin-hip"], capsys)
    assert rc == 0, err
    s = read_session(path)
    R = quat_to_matrix(s.config.reference.q_world_reference)
    assert np.allclose(R, truth["R_world_reference"], atol=1e-9)
    assert np.allclose(s.config.reference.p_world_reference_m, truth["p_world_reference_m"], atol=1e-6)
    assert np.allclose(s.reference.to_world(s.config.reference)[0], truth["joints_m"], atol=1e-6)


def test_cli_intrinsics_writes_camera_section(session, capsys, tmp_path):
    from legtrack.simulate.checkerboard import CheckerboardCamera, CheckerboardParams, render_checkerboard_video
    path, _ = session
    cam = CheckerboardCamera()  # fx 610 px (the same camera as the intrinsics tests: its rays are cached)
    v = render_checkerboard_video(tmp_path / "b.mp4", n_frames=12, n_duplicates=1, camera=cam, seed=11,
                                  params=CheckerboardParams(supersample=2))
    rc, out, err = _run(["calibrate", "intrinsics", str(v.path), "--session", str(path), "--out",
                         str(tmp_path / "k.toml")], capsys)
    assert rc == 0, err
    assert "RMS reprojection error" in out
    cfg = read_session_config(path)
    assert abs(cfg.camera.fx_px / 610.0 - 1) < 0.01 and cfg.camera.fx_px != 600.0  # 600: the value before
    assert cfg.extra["calibration"]["intrinsics"]["board"] == "9x6"
    assert (tmp_path / "k.toml").is_file()
    # too few views: one line, exit 2
    few = render_checkerboard_video(tmp_path / "few.mp4", n_frames=2, n_duplicates=0, camera=cam, seed=12,
                                    params=CheckerboardParams(supersample=2))
    rc, out, err = _run(["calibrate", "intrinsics", str(few.path), "--session", str(path)], capsys)
    assert rc == 2 and "found the board in 2 frames; need at least 8 views with varied tilt" in err
    assert _one_error_line(err)
    rc, out, err = _run(["calibrate", "intrinsics", str(few.path), "--board", "9by6"], capsys)
    assert rc == 2 and "--board" in err


def test_cli_lines_file_errors_name_the_key(session, capsys, tmp_path):
    path, _ = session
    f = tmp_path / "lines.toml"
    f.write_text("pendulum = [[100, 10, 100, 400], [300, 10, 300]]\ncompass = [1, 2, 300, 4]\n")
    rc, out, err = _run(["calibrate", "camera-world", str(path), "--lines", str(f)], capsys)
    assert rc == 2 and "key pendulum[1]" in err and _one_error_line(err)
    f.write_text("pendulum = [[100, 10, 100, 400]\n")
    rc, out, err = _run(["calibrate", "camera-world", str(path), "--lines", str(f)], capsys)
    assert rc == 2 and "not valid TOML" in err


def test_cli_reference_world_needs_a_reference_section(session, capsys):
    path, _ = session
    from dataclasses import replace

    from legtrack.io import write_session_config
    write_session_config(path, replace(read_session_config(path), reference=None))
    rc, out, err = _run(["calibrate", "reference-world", str(path), "--heading-deg", "10"], capsys)
    assert rc == 2 and "no [reference] section" in err
    rc, out, err = _run(["calibrate", "camera-world", str(path), "--imu", "x.csv", "--q-camera-imu", "1,0,0,0",
                         "--position", "1,2"], capsys)
    assert rc == 2 and ("x.csv" in err or "--position" in err)


def test_cli_imu_with_field_parallel_to_gravity_is_one_line(session, capsys, tmp_path):
    path, truth = session
    rec, _ = _imu_on_camera(truth["q_world_camera"], np.array([1.0, 0, 0, 0]), 0.0)
    from dataclasses import replace
    write_imu_csv(tmp_path / "imu.csv", replace(rec, mag_uT=-3.0 * rec.acc_m_s2))  # field straight down
    rc, out, err = _run(["calibrate", "camera-world", str(path), "--imu", str(tmp_path / "imu.csv"),
                         "--q-camera-imu", "1,0,0,0"], capsys)
    assert rc == 2 and "parallel" in err and _one_error_line(err)


def test_cli_intrinsics_refuses_another_resolution(session, capsys, tmp_path):
    from legtrack.simulate.checkerboard import CheckerboardCamera, CheckerboardParams, render_checkerboard_video
    path, _ = session
    cam = CheckerboardCamera(width_px=320, height_px=240, fx_px=300.0, fy_px=300.0, cx_px=160.0, cy_px=120.0,
                             distortion=(0.0, 0.0, 0.0, 0.0, 0.0))
    v = render_checkerboard_video(tmp_path / "small.mp4", n_frames=10, n_duplicates=0, camera=cam, seed=13,
                                  params=CheckerboardParams(supersample=2))
    before = (path / "session.toml").read_text()
    rc, out, err = _run(["calibrate", "intrinsics", str(v.path), "--session", str(path)], capsys)
    assert rc == 2 and "calibrate at the recording resolution" in err
    assert (path / "session.toml").read_text() == before  # nothing written


def _floor_board_scene(north_offset_m=0.15):
    """A 9x6 board (5 cm squares) lying level, long axis north, 1.3 m ahead of a camera 1.2 m up."""
    from legtrack.simulate.checkerboard import CheckerboardCamera, CheckerboardParams, render_checkerboard
    cam = CheckerboardCamera()
    h = np.radians(20)
    fwd = np.array([np.cos(h), np.sin(h), 0.0])
    q = look_at_q_world_camera(fwd * np.cos(np.radians(40)) + [0, 0, np.sin(np.radians(40))])
    q = quat_mul(q, quat_from_axis_angle([0, 0, 1.0], np.radians(4)))  # a little roll
    p_cam = np.array([0.0, 0.0, -1.2])
    F_ = np.array([0.0, 0.0, 0.0]) + 1.3 * fwd  # board centre on the floor (z = 0)
    origin = F_ - np.array([4 * 0.05, 2.5 * 0.05, 0.0])  # board axes = world axes (x north, z down)
    R_cw = quat_to_matrix(q).T
    img = render_checkerboard(R_cw, R_cw @ (origin - p_cam), cam, CheckerboardParams(square_m=0.05, supersample=2))
    north_px = project_world_points(F_ + [north_offset_m, 0, 0], q, p_cam, cam.K, np.array(cam.distortion))[0]
    return img, q, cam, north_px


def test_floor_board_recovers_the_rotation():
    import cv2
    img, q, cam, north_px = _floor_board_scene()
    ok, c = cv2.findChessboardCorners(img, (9, 6))
    assert ok
    c = cv2.cornerSubPix(img, c, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3))
    r = F.q_world_camera_from_floor_board(c, 9, 6, 0.05, cam.K, np.array(cam.distortion), north_px)
    assert np.degrees(quat_angle_rad(r.q_world_camera, q)) < 0.5
    assert r.distance_m == pytest.approx(1.2, abs=0.01)
    # the north pixel decides the sign of the board's axis
    _, _, _, south_px = _floor_board_scene(-0.15)
    r2 = F.q_world_camera_from_floor_board(c, 9, 6, 0.05, cam.K, np.array(cam.distortion), south_px)
    assert np.degrees(quat_angle_rad(r2.q_world_camera, q)) > 179.0


def test_cli_camera_world_from_floor_board(session, capsys, tmp_path):
    import cv2
    from dataclasses import replace

    from legtrack.io import write_session_config
    path, _ = session
    img, q, cam, north_px = _floor_board_scene()
    cfg = read_session_config(path)
    write_session_config(path, replace(cfg, camera=replace(cfg.camera, fx_px=cam.fx_px, fy_px=cam.fy_px,
                                                           cx_px=cam.cx_px, cy_px=cam.cy_px,
                                                           distortion=np.array(cam.distortion))))
    cv2.imwrite(str(tmp_path / "floor.png"), img)
    rc, out, err = _run(["calibrate", "camera-world", str(path), "--floor-board", str(tmp_path / "floor.png"),
                         "--square-m", "0.05", "--north-pixel", f"{north_px[0]:.1f},{north_px[1]:.1f}",
                         "--overlay", str(tmp_path / "check.png")], capsys)
    assert rc == 0, err
    ov = cv2.imread(str(tmp_path / "check.png"))
    assert ov.shape == (480, 640, 3) and np.abs(ov.astype(int) - img[..., None]).max() > 100  # lines drawn
    assert np.degrees(quat_angle_rad(read_session_config(path).camera.q_world_camera, q)) < 0.5
    rc, out, err = _run(["calibrate", "camera-world", str(path), "--floor-board", str(tmp_path / "floor.png")], capsys)
    assert rc == 2 and "--north-pixel" in err


def test_cli_reference_heading_from_imus(session, capsys):
    path, truth = session
    rc, out, err = _run(["calibrate", "reference-world", str(path), "--vertical-axis", "z", "--heading-from-imus",
                         "--origin-hip"], capsys)
    assert rc == 0, err
    cfg = read_session_config(path)
    R = quat_to_matrix(cfg.reference.q_world_reference)
    ang = np.degrees(np.arccos(np.clip((np.trace(R.T @ truth["R_world_reference"]) - 1) / 2, -1, 1)))
    assert ang < 1.0  # noise-free IMUs: exact up to the reference's rounding
    assert cfg.extra["calibration"]["reference_world"]["heading_from_imus"] is True
    with pytest.raises(SystemExit) as e:  # neither heading option: argparse's usage error
        main(["calibrate", "reference-world", str(path)])
    assert e.value.code == 2
    assert "--heading-deg" in capsys.readouterr().err


def test_reference_heading_from_imus_needs_a_bent_knee():
    J = np.array([[0, 0, 0.9], [0, 0, 0.48], [0, 0, 0.05]])  # straight leg, reference z up
    with pytest.raises(ValueError, match="bent"):
        F.reference_heading_from_imus(J, [1.0, 0, 0, 0], [1.0, 0, 0, 0])


def test_cli_camera_position_from_a_given_hip_pixel(session, capsys):
    path, truth = session
    q, pc = truth["q_world_camera"], truth["p_world_camera_m"]
    hip_marker = truth["joints_m"][0] + quat_rotate(truth["q_world_thigh"], [0, 0, -0.05])
    uv = project_world_points(hip_marker, q, pc, truth["K"], truth["distortion"])[0]
    rc, out, err = _run(["calibrate", "camera-world", str(path), "--lines", str(_lines_file(path, truth)),
                         "--hip-pixel", f"{uv[0]:.3f},{uv[1]:.3f}", "--hip-distance-m",
                         f"{np.linalg.norm(hip_marker - pc):.6f}"], capsys)
    assert rc == 0, err
    assert "detected" not in out
    assert np.linalg.norm(read_session_config(path).camera.p_world_camera_m - pc) < 0.005


def _lines_file(path, truth):
    """Exact pendulum/compass marks for the synthetic session's camera, as a lines TOML."""
    q, pc, K_s, D_s = truth["q_world_camera"], truth["p_world_camera_m"], truth["K"], truth["distortion"]
    fwd, right = quat_rotate(q, [0, 0, 1.0]), quat_rotate(q, [1.0, 0, 0])
    c0 = pc + 2.5 * fwd
    pend = [project_world_points([c0 + o * right - [0, 0, 0.5], c0 + o * right + [0, 0, 0.5]], q, pc, K_s, D_s)
            .ravel().tolist() for o in (-0.6, 0.6)]
    tail = c0 + np.array([-0.4, 0, 0.6])
    comp = project_world_points([tail, tail + [0.8, 0, 0]], q, pc, K_s, D_s).ravel().tolist()
    f = path / "lines.toml"
    f.write_text(f"pendulum = {pend}\ncompass = [{comp}]\n")
    return f


def test_a_short_pendulum_line_does_not_spoil_two_long_ones():
    """Planes are weighted by the lines' angular length: a short (imprecise) line adds little."""
    q, p_cam, fwd, right, c0 = _scene()
    rng = np.random.default_rng(5)

    def line(off, length):
        top = c0 + off * right + np.array([0, 0, -0.9])
        return project_world_points([top, top + [0, 0, length]], q, p_cam, K, DIST).ravel()

    comp = _lines(q, p_cam, right, c0)[1]
    long2 = [line(-1.0, 1.2), line(1.0, 1.2)]
    short = line(0.0, 0.15)
    errs = {}
    for name, pend in (("two", long2), ("three", long2 + [short])):
        e = []
        for _ in range(200):
            P = [x + rng.normal(0, 1.0, x.shape) for x in pend]
            C = [x + rng.normal(0, 1.0, x.shape) for x in comp]
            e.append(np.degrees(quat_angle_rad(F.q_world_camera_from_lines(P, C, K, DIST).q_world_camera, q)))
        errs[name] = np.mean(e)
    assert errs["three"] < 1.1 * errs["two"]
