"""Mounting calibration (``legtrack.calibration.mounting``, ``legtrack calibrate mounting``)."""
from __future__ import annotations

import tomllib

import numpy as np
import pytest

from legtrack.calibration.mounting import MountingParams, calibrate_mounting, hinge_axis, segment_frame
from legtrack.rotations import quat_angle_rad, quat_from_rotvec, quat_rotate, quat_to_matrix


def _random_unit(rng):
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def test_hinge_axis_exact_on_a_synthetic_hinge():
    """w_shank = R (w_thigh + theta_dot j) in an ideal hinge: the fit returns j in both frames (up to sign)."""
    rng = np.random.default_rng(3)
    j_seg = np.array([0.0, 0.0, 1.0])
    R1 = quat_to_matrix(quat_from_rotvec(rng.standard_normal(3)))    # sensor -> segment
    R2 = quat_to_matrix(quat_from_rotvec(rng.standard_normal(3)))
    n = 3000
    t = np.arange(n) / 100.0
    w_thigh_seg = np.column_stack([0.8 * np.sin(1.3 * t), 0.5 * np.cos(0.7 * t), 2.0 * np.sin(5.2 * t)])
    theta = 0.6 * (1 - np.cos(5.2 * t))
    theta_dot = 0.6 * 5.2 * np.sin(5.2 * t)
    # shank frame = thigh frame rotated by theta about z: w_shank_seg = Rz(theta)^T w_thigh_seg + theta_dot z
    c, s = np.cos(theta), np.sin(theta)
    w_sh = np.column_stack([c * w_thigh_seg[:, 0] + s * w_thigh_seg[:, 1],
                            -s * w_thigh_seg[:, 0] + c * w_thigh_seg[:, 1], w_thigh_seg[:, 2] + theta_dot])
    g1 = w_thigh_seg @ R1        # segment -> sensor: R1^T v, row-wise
    g2 = w_sh @ R2
    h = hinge_axis(g1, g2)
    assert abs(h.j_thigh_sensor @ (R1.T @ j_seg)) == pytest.approx(1.0, abs=1e-8)
    assert abs(h.j_shank_sensor @ (R2.T @ j_seg)) == pytest.approx(1.0, abs=1e-8)
    assert h.residual_rad_s < 1e-6


def test_segment_frame_round_trip():
    """up and z built from a known mounting give that mounting back, with and without inclination."""
    rng = np.random.default_rng(8)
    for incl in (0.0, np.radians(7.0)):
        q = quat_from_rotvec(rng.standard_normal(3))
        up_seg = np.array([np.cos(incl), -np.sin(incl), 0.0])
        up_sensor = quat_rotate(np.array([q[0], -q[1], -q[2], -q[3]]), up_seg)
        z_sensor = quat_rotate(np.array([q[0], -q[1], -q[2], -q[3]]), np.array([0.0, 0.0, 1.0]))
        assert np.degrees(quat_angle_rad(segment_frame(up_sensor, z_sensor, incl), q)) < 1e-6


@pytest.fixture(scope="module")
def random_mount_session(simulated):
    return simulated("walk", duration_s=13.0, seed=5, render_video=False, mounting="random")


def test_random_mounting_found_from_short_walk(random_mount_session):
    """10 s of walking, mountings anywhere on the sphere: each found within 1.5 deg (clean data, standing knee
    flexion declared as the simulator's 3 deg)."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    s, tr = read_session(random_mount_session), read_truth(random_mount_session)
    res = calibrate_mounting(s.imu["thigh"], s.imu["shank"], 9.81, params=MountingParams(standing_knee_flexion_deg=3))
    for seg in ("thigh", "shank"):
        q_true = getattr(tr, f"q_segment_sensor_{seg}")
        assert np.degrees(quat_angle_rad(q_true, [1.0, 0.0, 0.0, 0.0])) > 20   # far from the written identity
        err = np.degrees(quat_angle_rad(res.q_segment_sensor[seg], q_true))
        assert err < 1.5, (seg, err)
    assert res.quality_label == "good"
    assert res.static_window_s[1] == pytest.approx(3.0, abs=0.3)   # the simulator stands for 3 s
    assert res.knee_flexion_deg[1] > 40


def test_cli_writes_mounting_and_keeps_unknown_keys(random_mount_session, tmp_path, capsys):
    import shutil

    from legtrack.cli.main import main
    from legtrack.simulate import read_truth
    d = tmp_path / "s"
    shutil.copytree(random_mount_session, d)
    text = (d / "session.toml").read_text()
    (d / "session.toml").write_text(text + "\n[lab]\noperator = \"A. N. Other\"\n")
    assert main(["calibrate", "mounting", str(d), "--standing-knee-deg", "3"]) == 0
    out = capsys.readouterr().out
    assert "hinge axis" in out and "quality" in out
    doc = tomllib.loads((d / "session.toml").read_text())
    assert doc["lab"]["operator"] == "A. N. Other"
    rec = doc["calibration"]["mounting"]
    assert rec["quality_label"] == "good" and len(rec["hinge_axis_thigh_sensor"]) == 3
    tr = read_truth(d)
    for seg in ("thigh", "shank"):
        err = np.degrees(quat_angle_rad(np.array(doc["imu"][seg]["q_segment_sensor"]),
                                        getattr(tr, f"q_segment_sensor_{seg}")))
        assert err < 1.5


def test_cli_bad_window_is_one_line_error(random_mount_session, capsys, monkeypatch):
    from legtrack.cli.main import main
    monkeypatch.setenv("LEGTRACK_NO_WARMUP", "1")    # no first-run compile notice in a cold cache
    assert main(["calibrate", "mounting", str(random_mount_session), "--static", "5:4", "--dry-run"]) != 0
    err = capsys.readouterr().err
    assert "--static" in err and "Traceback" not in err
    # a window with no still standing in it: the static check warns, the walk window is empty -> error
    assert main(["calibrate", "mounting", str(random_mount_session), "--static", "0:2", "--walk", "50:60",
                 "--dry-run"]) != 0
    err = capsys.readouterr().err
    assert "walking window" in err and len(err.strip().splitlines()) == 1


def test_standing_angles_from_camera_joints_known_pose():
    """Joints of a leg standing with the hip flexed 10 deg and the knee 4 deg (NED, facing north, left =
    west), walking afterwards: the medians in the static window, the camera's clock margin left out."""
    from legtrack.cli.calibrate_mounting import standing_angles_deg
    t = np.arange(0.0, 8.0, 1 / 30)
    hip = np.where(t < 3.0, 10.0, 10.0 + 25 * np.sin(2 * np.pi * (t - 3.0)))
    knee = np.where(t < 3.0, 4.0, 4.0 + 30 * (1 - np.cos(2 * np.pi * (t - 3.0))))
    a_thigh, a_shank = np.radians(hip), np.radians(hip - knee)      # segment angles from vertical, forward +
    p = np.zeros((t.size, 3, 3))
    p[:, 0] = [0.0, 0.0, -0.9]
    p[:, 1] = p[:, 0] + 0.42 * np.column_stack([np.sin(a_thigh), 0 * t, np.cos(a_thigh)])
    p[:, 2] = p[:, 1] + 0.43 * np.column_stack([np.sin(a_shank), 0 * t, np.cos(a_shank)])
    p[40:45, 2] = np.nan                                                   # missing frames are left out
    h, k, n = standing_angles_deg(t, p, (0.0, 3.0))
    assert h == pytest.approx(10.0, abs=1e-6) and k == pytest.approx(4.0, abs=1e-6)
    assert n == int(np.sum((t >= 0.5) & (t <= 2.5))) - 5
    assert np.isnan(standing_angles_deg(t, p * np.nan, (0.0, 3.0))[0])


def test_cli_takes_the_standing_pose_from_the_camera(simulated, tmp_path, capsys):
    """A session with video, no standing pose given: the camera-only joints give the simulator's standing
    knee (3 deg), printed and recorded, and the mounting is then found as with the pose declared."""
    import shutil

    from legtrack.cli.main import main
    from legtrack.simulate import read_truth
    d = tmp_path / "s"
    shutil.copytree(simulated("walk", duration_s=8.0, realism="clean", seed=1), d)
    assert main(["calibrate", "mounting", str(d)]) == 0
    out = capsys.readouterr().out
    assert "standing pose:" in out and "camera-only joints" in out, out
    rec = tomllib.loads((d / "session.toml").read_text())["calibration"]["mounting"]
    assert rec["standing_pose_source"].startswith("camera-only joints")
    assert rec["standing_knee_deg"] == pytest.approx(3.0, abs=0.7) and abs(rec["standing_hip_deg"]) < 1.5
    doc = tomllib.loads((d / "session.toml").read_text())
    tr = read_truth(d)
    for seg in ("thigh", "shank"):
        err = np.degrees(quat_angle_rad(np.array(doc["imu"][seg]["q_segment_sensor"]),
                                        getattr(tr, f"q_segment_sensor_{seg}")))
        assert err < 1.0, (seg, err)
    # given on the command line, the pose is taken as given
    assert main(["calibrate", "mounting", str(d), "--standing-knee-deg", "0", "--dry-run"]) == 0
    assert "(declared" in capsys.readouterr().out


def test_cli_refuses_a_poor_fit_unless_forced(shared_dir, tmp_path, capsys):
    """The real 9-axis Xsens pair (undocumented segments) fits the hinge model poorly (quality 0.00): the
    command exits 2 naming session.toml and the quality, leaves session.toml as it was; --force writes it."""
    from legtrack.cli.main import main
    x = shared_dir / "data" / "xsens"
    files = [x / "MT_012005D6_031-000_00B421AF.txt", x / "MT_012005D6_031-000_00B4227B.txt"]
    if not all(f.is_file() for f in files):
        pytest.skip(f"the 9-axis pair is not in {x}")
    d = tmp_path / "s"
    assert main(["import", "xsens", *map(str, files), "--thigh", "00B421AF", "--shank", "00B4227B", "--out", str(d),
                 "--side", "right", "--thigh-length", "0.42", "--shank-length", "0.43", "--thigh-knee=-0.2,0,0.06",
                 "--shank-knee", "0.2,0,0.06"]) == 0
    before = (d / "session.toml").read_bytes()
    capsys.readouterr()
    assert main(["calibrate", "mounting", str(d)]) == 2
    cap = capsys.readouterr()
    # the on-board orientations (written beside the IMU files by the import) put the axis far from the fit
    assert "on-board orientation check" in cap.out and "put the knee's axis" in cap.err
    err = cap.err
    assert "session.toml: calibration.mounting: mounting calibration quality 0.00 (poor" in err
    assert "--force" in err and "Traceback" not in err
    assert (d / "session.toml").read_bytes() == before
    assert not [p for p in d.iterdir() if p.name not in {"session.toml", "imu", "import_summary.md",
                                                         "import_summary.json"}]
    assert sorted(p.name for p in (d / "imu").iterdir()) == ["shank.csv", "shank_onboard.csv", "thigh.csv",
                                                             "thigh_onboard.csv"]
    assert main(["calibrate", "mounting", str(d), "--force"]) == 0
    assert "written because of --force" in capsys.readouterr().err
    doc = tomllib.loads((d / "session.toml").read_text())
    assert doc["calibration"]["mounting"]["quality_label"] == "poor"
    assert max(doc["calibration"]["mounting"]["onboard_axis_difference_deg"]) > 10
    assert doc["imu"]["thigh"]["q_segment_sensor"] != [1.0, 0.0, 0.0, 0.0]


def test_onboard_check_with_exact_orientations(random_mount_session):
    """The true sensor orientations as the 'on-board' ones (clean session, a hinge knee): the axis they give is
    the true hinge axis in both sensor frames, its difference from the calibration is the calibration's own axis
    error, nothing is off the hinge; a thigh mounting turned 5 deg about its long axis shows as 5 deg of knee
    rotation off the segments' z axis."""
    from dataclasses import replace

    from legtrack.calibration.mounting import onboard_hinge_check
    from legtrack.io import read_session
    from legtrack.rotations import quat_conj, quat_mul
    from legtrack.simulate import read_truth
    s, tr = read_session(random_mount_session), read_truth(random_mount_session)
    res = calibrate_mounting(s.imu["thigh"], s.imu["shank"], 9.81, params=MountingParams(standing_knee_flexion_deg=3))
    c = onboard_hinge_check(tr.time_s, tr.q_world_sensor_thigh, tr.time_s, tr.q_world_sensor_shank, res)
    z = np.array([0.0, 0.0, 1.0])
    for seg, j in (("thigh", c.j_thigh_sensor), ("shank", c.j_shank_sensor)):
        j_true = quat_rotate(quat_conj(getattr(tr, f"q_segment_sensor_{seg}")), z)
        assert np.degrees(np.arccos(min(1.0, j @ j_true))) < 1e-3
        j_cal = getattr(res.hinge, f"j_{seg}_sensor")
        assert c.axis_difference_deg[seg] == pytest.approx(np.degrees(np.arccos(min(1.0, j_cal @ j_true))), abs=1e-4)
    assert c.off_axis_deg[1] < 1e-6 and c.knee_off_hinge_deg[0] < 0.5
    assert 50 < c.rotation_range_deg < 90
    turned = dict(res.q_segment_sensor, thigh=quat_mul(quat_from_rotvec([np.radians(5.0), 0, 0]),
                                                       res.q_segment_sensor["thigh"]))
    c5 = onboard_hinge_check(tr.time_s, tr.q_world_sensor_thigh, tr.time_s, tr.q_world_sensor_shank,
                             replace(res, q_segment_sensor=turned))
    assert c5.knee_off_hinge_deg[0] == pytest.approx(5.0, abs=0.5)
