"""OpenSim-ready outputs: lab frame, TRC, C3D, .mot, OpenSense .sto.

Every file is read back twice: with legtrack's own readers (always) and with the
``opensim`` package (skipped with the reason where it cannot be imported), and checked
against the world-frame CSV files of the same run.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from legtrack.io.c3d import read_c3d
from legtrack.io.opensim import (KNEE_FLEXION_SIGN, LabFrame, OpenSimParams, coordinate_names, coordinates_deg,
                                 imu_names, read_mot, read_quaternion_sto, write_mot, write_quaternion_sto)
from legtrack.io.results import read_joints_csv, read_orientations_csv
from legtrack.io.trc import read_trc_points
from legtrack.kinematics.angles import read_angles_csv
from legtrack.kinematics.resample import interp_gapped
from legtrack.rotations import quat_angle_rad, quat_from_axis_angle, quat_mul

try:
    import opensim as osim
    osim.Logger.removeFileSink()  # no opensim.log in the working directory
    osim.Logger.setLevelString("warn")
    OSIM_SKIP = None
except Exception as e:  # noqa: BLE001 - any import failure means: not on this machine
    osim, OSIM_SKIP = None, f"the opensim package cannot be imported here ({type(e).__name__}: {e}); " \
                            f"install it with `pip install .[opensim]`"
needs_opensim = pytest.mark.skipif(osim is None, reason=OSIM_SKIP or "")


# ----------------------------------------------------------------------------- the frame, analytically

def test_c3d_resampling_does_not_bridge_a_gap():
    from legtrack.kinematics.opensim import resample_no_gaps
    t = np.r_[np.arange(10) * 0.01, 0.5 + np.arange(10) * 0.01]  # a 0.41 s gap
    x = t[:, None] * 2.0
    tn = np.arange(0, 60) * 0.01
    y = resample_no_gaps(t, x, tn, 100.0)
    inside = (tn > 0.09 + 1e-9) & (tn < 0.5 - 1e-9)
    assert np.all(np.isnan(y[inside])) and np.allclose(y[tn <= 0.09 + 1e-9], 2 * tn[tn <= 0.09 + 1e-9][:, None])
    assert np.allclose(y[(tn >= 0.5 - 1e-9) & (tn <= 0.59 + 1e-9)], 2 * tn[(tn >= 0.5 - 1e-9) & (tn <= 0.59 + 1e-9)][:, None])


def test_lab_frame_facing_north_and_east():
    f = LabFrame.from_heading_deg(0.0)
    assert np.allclose(f.R_lab_world, [[1, 0, 0], [0, 0, -1], [0, 1, 0]])
    # a point 1 m north, 2 m east, 3 m down: 1 m forward, 3 m down = y -3, 2 m to the right
    assert np.allclose(f.points([1.0, 2.0, 3.0]), [1.0, -3.0, 2.0])
    e = LabFrame.from_heading_deg(90.0)
    assert np.allclose(e.points([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0])  # east is forward
    assert np.allclose(e.points([-1.0, 0.0, 0.0]), [0.0, 0.0, 1.0])  # facing east, the right is south
    assert e.heading_deg == pytest.approx(90.0)


@settings(max_examples=60, deadline=None)
@given(st.floats(-179.9, 180.0))
def test_lab_frame_is_a_rotation_with_y_up(heading):
    f = LabFrame.from_heading_deg(heading)
    R = f.R_lab_world
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R @ [0, 0, -1.0], [0, 1, 0])  # world up is lab y
    assert f.heading_deg == pytest.approx(heading, abs=1e-9)
    from legtrack.rotations import quat_to_matrix
    assert np.allclose(quat_to_matrix(f.q_lab_world), R, atol=1e-12)


def test_standing_segment_is_the_opensim_default_pose():
    # conventions.md: a standing leg facing north has q_world_thigh = [0.5, 0.5, 0.5, -0.5]
    f = LabFrame.from_heading_deg(0.0)
    q = f.body_quaternions(np.array([[0.5, 0.5, 0.5, -0.5]]))
    assert np.allclose(q, [[1, 0, 0, 0]], atol=1e-12)
    # the same leg facing 70 deg east of north: still the default pose in a lab turned with it
    q_turn = quat_from_axis_angle([0, 0, 1.0], np.radians(70.0))
    q70 = LabFrame.from_heading_deg(70.0).body_quaternions(quat_mul(q_turn, [0.5, 0.5, 0.5, -0.5])[None])
    assert np.allclose(q70, [[1, 0, 0, 0]], atol=1e-12)


def test_coordinate_names_and_signs():
    a = np.array([[20.0, 60.0]])
    assert coordinate_names("right") == ("hip_flexion_r", "knee_angle_r")
    assert coordinate_names("left") == ("hip_flexion_l", "knee_angle_l")
    assert imu_names("left") == ("femur_l_imu", "tibia_l_imu")
    c = coordinates_deg(a, "right", "gait2392")
    assert c["hip_flexion_r"][0] == 20.0 and c["knee_angle_r"][0] == -60.0
    assert coordinates_deg(a, "left", "rajagopal2015")["knee_angle_l"][0] == 60.0
    with pytest.raises(ValueError):
        OpenSimParams(trc_units="cm")


def test_knee_sign_matches_the_gait2392_recording(shared_dir):
    """The OpenSim gait2354/2392 IK result in shared/data: knee_angle_r negative in flexion."""
    t, cols, head = read_mot(shared_dir / "data" / "gait" / "subject01_walk1_ik.mot")
    knee = cols["knee_angle_r"]
    assert knee.min() < -60.0 and knee.max() < 2.0  # swing flexion about -70 deg, never flexed positive
    assert KNEE_FLEXION_SIGN["gait2392"] == -1.0


# ----------------------------------------------------------------------------- storage round trips

def test_mot_and_sto_round_trip(tmp_path):
    t = np.array([0.0, 0.01, 0.02])
    cols = {"hip_flexion_r": np.array([1.5, np.nan, -3.25]), "knee_angle_r": np.array([-10.0, -20.0, 1e-7])}
    write_mot(tmp_path / "a.mot", t, cols, comments=["# made by a test"])
    t2, c2, head = read_mot(tmp_path / "a.mot")
    assert np.array_equal(t2, t) and head["inDegrees"] == "yes" and head["nRows"] == "3"
    assert np.allclose(c2["knee_angle_r"], cols["knee_angle_r"]) and np.isnan(c2["hip_flexion_r"][1])
    q = np.array([[1.0, 0, 0, 0], [np.nan] * 4, [0.5, 0.5, 0.5, 0.5]])
    write_quaternion_sto(tmp_path / "a.sto", t, {"femur_r_imu": q, "tibia_r_imu": q[::-1]})
    t3, q3, head = read_quaternion_sto(tmp_path / "a.sto")
    assert head["DataType"] == "Quaternion" and float(head["DataRate"]) == pytest.approx(100.0)
    assert np.allclose(q3["femur_r_imu"], q, equal_nan=True) and np.allclose(q3["tibia_r_imu"], q[::-1], equal_nan=True)


_finite_or_nan = st.one_of(st.floats(-1e6, 1e6, allow_nan=False), st.just(float("nan")))


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 6).flatmap(lambda n: st.tuples(
    st.lists(st.floats(1e-3, 10.0), min_size=n, max_size=n),
    st.lists(st.lists(_finite_or_nan, min_size=2, max_size=2), min_size=n, max_size=n),
    st.lists(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4), min_size=n, max_size=n))))
def test_storage_writers_and_readers_round_trip(tmp_path_factory, data):
    steps, cols, quats = data
    t = np.cumsum(steps)
    a = np.array(cols, float)
    d = tmp_path_factory.mktemp("rt")
    write_mot(d / "a.mot", t, {"hip_flexion_l": a[:, 0], "knee_angle_l": a[:, 1]})
    t2, c2, _ = read_mot(d / "a.mot")
    assert np.allclose(t2, t, rtol=1e-9) and np.allclose(c2["knee_angle_l"], a[:, 1], rtol=1e-9, equal_nan=True)
    q = np.array(quats, float)
    write_quaternion_sto(d / "a.sto", t, {"femur_l_imu": q})
    _, q2, _ = read_quaternion_sto(d / "a.sto")
    assert np.allclose(q2["femur_l_imu"], q, rtol=1e-9, atol=1e-12)


# ----------------------------------------------------------------------------- a tracked session

@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """A 3.5 s simulated walk (video, all modes) tracked with TRC in mm; the Rajagopal knee sign."""
    from legtrack.pipeline import track
    from legtrack.simulate import simulate_session
    root = tmp_path_factory.mktemp("osim")
    s = simulate_session(root / "s", scenario="walk", seed=3, duration_s=3.5, static_s=1.0, progress=False, variety="fixed")
    out = root / "r"
    run = track(s, out, progress=False, opensim=OpenSimParams(trc_units="mm", model="gait2392"))
    return s, out, run


def test_run_json_states_the_frame_and_files(tracked):
    s, out, run = tracked
    on_disk = json.loads((out / "run.json").read_text())
    osr = on_disk["opensim"]
    R = np.array(osr["frame"]["R_lab_world"])
    assert np.allclose(R @ R.T, np.eye(3)) and np.allclose(R[1], [0, 0, -1])
    # the simulator's subject faces 20 deg east of north (SimParams.heading_deg)
    assert osr["frame"]["heading_deg"] == pytest.approx(20.0, abs=3.0)
    assert "fusion" in osr["frame"]["source"]
    assert len(on_disk["parameters_sha256"]) == 64
    for mode in ("camera", "imu", "fusion"):
        for name in (f"joints_{mode}.trc", f"joints_{mode}.c3d", f"angles_{mode}.mot"):
            assert (out / name).is_file() and name in on_disk["modes"][mode]["files"]
    assert (out / "orientations_fusion.sto").is_file() and not (out / "orientations_camera.sto").exists()


def _frame(out) -> LabFrame:
    R = np.array(json.loads((out / "run.json").read_text())["opensim"]["frame"]["R_lab_world"])
    return LabFrame(R[0])


@pytest.mark.parametrize("mode", ["camera", "fusion"])
def test_trc_is_the_csv_in_the_lab_frame_in_mm(tracked, mode):
    s, out, _ = tracked
    t, p_world = read_joints_csv(out / f"joints_{mode}.csv")
    head = (out / f"joints_{mode}.trc").read_text().splitlines()[:3]
    assert "frame: OpenSim lab (x forward, y up, z right)" in head[0] and head[2].split("\t")[4] == "mm"
    t2, pts, rate = read_trc_points(out / f"joints_{mode}.trc")  # our reader converts mm -> m
    assert np.allclose(t2, t, atol=1e-8)
    p_lab = _frame(out).points(p_world)
    for k, j in enumerate(("hip", "knee", "ankle")):
        assert np.allclose(pts[j], p_lab[:, k], atol=1e-6, equal_nan=True)
    # y is up: the hip is above the knee, the knee above the ankle, when all are seen
    ok = np.all(np.isfinite(p_lab[:, :, 1]), axis=1)
    assert ok.sum() > 10
    assert np.all(p_lab[ok, 0, 1] > p_lab[ok, 1, 1]) and np.all(p_lab[ok, 1, 1] > p_lab[ok, 2, 1])


def test_c3d_is_the_csv_resampled_in_the_lab_frame(tracked):
    import ezc3d
    s, out, _ = tracked
    t, p_world = read_joints_csv(out / "joints_imu.csv")
    ref = read_c3d(out / "joints_imu.c3d")  # our reader: mm -> m, times from rate and first frame
    expect = interp_gapped(t, _frame(out).points(p_world), ref.time_s)
    assert np.allclose(ref.points_m, expect, atol=1e-6, equal_nan=True)
    assert ref.time_s[0] >= t[0] and ref.time_s[-1] <= t[-1] and len(ref.time_s) >= len(t) - 2
    c = ezc3d.c3d(str(out / "joints_imu.c3d"))
    assert c["parameters"]["POINT"]["UNITS"]["value"][0] == "mm"
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == pytest.approx(1.0 / np.median(np.diff(t)), rel=1e-6)
    assert c["header"]["points"]["frame_rate"] == pytest.approx(c["parameters"]["POINT"]["RATE"]["value"][0])
    assert "OpenSim lab" in c["parameters"]["LEGTRACK"]["FRAME"]["value"][0]


@pytest.mark.parametrize("mode", ["camera", "imu", "fusion"])
def test_mot_holds_our_angles_with_opensim_signs(tracked, mode):
    s, out, _ = tracked
    t, ang = read_angles_csv(out / f"angles_{mode}.csv")
    t2, cols, head = read_mot(out / f"angles_{mode}.mot")
    assert head["inDegrees"] == "yes" and list(cols) == ["hip_flexion_r", "knee_angle_r"]
    assert np.allclose(t2, t) and np.allclose(cols["hip_flexion_r"], ang[:, 0], atol=1e-6, equal_nan=True)
    assert np.allclose(cols["knee_angle_r"], -ang[:, 1], atol=1e-6, equal_nan=True)
    assert np.nanmin(cols["knee_angle_r"]) < -30.0  # the walk flexes the knee: negative in gait2392


def test_sto_is_the_orientation_csv_in_opensim_body_axes(tracked):
    s, out, _ = tracked
    t, q_th, q_sh = read_orientations_csv(out / "orientations_fusion.csv")
    t2, q, head = read_quaternion_sto(out / "orientations_fusion.sto")
    assert head["DataType"] == "Quaternion" and list(q) == ["femur_r_imu", "tibia_r_imu"]
    f = _frame(out)
    assert np.allclose(t2, t)
    ok = np.all(np.isfinite(q_th), axis=1)
    assert np.degrees(quat_angle_rad(q["femur_r_imu"][ok], f.body_quaternions(q_th)[ok])).max() < 1e-5
    # standing at the start: the OpenSim default pose (identity) within a few degrees
    assert np.degrees(quat_angle_rad(q["femur_r_imu"][5], [1, 0, 0, 0])) < 8.0


def test_left_leg_names_and_session_heading(tmp_path):
    from dataclasses import replace

    from legtrack.io import read_session_config, write_session_config
    from legtrack.pipeline import track
    from legtrack.simulate import simulate_session
    s = simulate_session(tmp_path / "s", scenario="walk", seed=4, duration_s=3.0, static_s=0.5, side="left",
                         heading_deg=-120.0, render_video=False, progress=False, variety="fixed")
    run = track(s, tmp_path / "r", modes=("imu",), progress=False)
    assert run["opensim"]["frame"]["heading_deg"] == pytest.approx(-120.0, abs=3.0)
    assert run["opensim"]["coordinates"] == ["hip_flexion_l", "knee_angle_l"]
    _, cols, _ = read_mot(tmp_path / "r" / "angles_imu.mot")
    assert list(cols) == ["hip_flexion_l", "knee_angle_l"]
    _, q, _ = read_quaternion_sto(tmp_path / "r" / "orientations_imu.sto")
    assert list(q) == ["femur_l_imu", "tibia_l_imu"]
    cfg = read_session_config(s)
    write_session_config(s, replace(cfg, extra={**cfg.extra, "opensim": {"heading_deg": 45.0}}))
    run = track(s, tmp_path / "r2", modes=("imu",), progress=False, opensim=OpenSimParams(trc_units="m"))
    assert run["opensim"]["frame"]["heading_deg"] == pytest.approx(45.0)
    assert "session.toml" in run["opensim"]["frame"]["source"]
    assert (tmp_path / "r2" / "joints_imu.trc").read_text().splitlines()[2].split("\t")[4] == "m"


def test_bad_opensim_heading_is_an_input_error(tmp_path):
    from legtrack.errors import InputError
    from legtrack.io.opensim import params_from_session
    with pytest.raises(InputError, match="key opensim.heading_deg: expected the subject's forward direction"):
        params_from_session({"opensim": {"heading_deg": "north"}}, "s/session.toml")
    assert params_from_session({"opensim": {"heading_deg": 10}}, "f").heading_deg == 10.0
    from legtrack.io import validate_session
    from legtrack.io.sample import write_sample_session
    root = write_sample_session(tmp_path / "s")
    with open(root / "session.toml", "a", encoding="utf-8") as f:
        f.write('\n[opensim]\nheading_deg = "north"\n')
    report = validate_session(root)
    assert any(p.where == "key opensim.heading_deg" for p in report.problems)


# ----------------------------------------------------------------------------- read back by OpenSim

@needs_opensim
@pytest.mark.parametrize("mode", ["camera", "fusion"])
def test_opensim_reads_the_trc(tracked, mode):
    s, out, _ = tracked
    table = osim.TimeSeriesTableVec3(str(out / f"joints_{mode}.trc"))
    assert list(table.getColumnLabels()) == ["hip", "knee", "ankle"]
    assert table.getTableMetaDataAsString("Units") == "mm"
    t, p_world = read_joints_csv(out / f"joints_{mode}.csv")
    p_lab_mm = _frame(out).points(p_world) * 1000.0
    assert table.getNumRows() == len(t)
    times = np.array(table.getIndependentColumn())
    assert np.allclose(times, t, atol=1e-8)
    for k, j in enumerate(("hip", "knee", "ankle")):
        col = table.getDependentColumn(j)
        got = np.array([[col[i][a] for a in range(3)] for i in range(table.getNumRows())])
        assert np.allclose(got, p_lab_mm[:, k], atol=1e-3, equal_nan=True)


@needs_opensim
def test_opensim_reads_the_mot_and_the_sto(tracked):
    s, out, _ = tracked
    table = osim.TimeSeriesTable(str(out / "angles_fusion.mot"))
    assert table.getTableMetaDataAsString("inDegrees") == "yes"
    assert list(table.getColumnLabels()) == ["hip_flexion_r", "knee_angle_r"]
    _, ang = read_angles_csv(out / "angles_fusion.csv")
    knee = np.array(table.getDependentColumn("knee_angle_r").to_numpy())
    assert np.allclose(knee, -ang[:, 1], atol=1e-6, equal_nan=True)
    q_table = osim.TimeSeriesTableQuaternion(str(out / "orientations_fusion.sto"))
    assert list(q_table.getColumnLabels()) == ["femur_r_imu", "tibia_r_imu"]
    _, q_th, q_sh = read_orientations_csv(out / "orientations_fusion.csv")
    f = _frame(out)
    want = f.body_quaternions(q_sh)
    for i in (0, q_table.getNumRows() // 2, q_table.getNumRows() - 1):
        e = q_table.getRowAtIndex(i).getElt(0, 1)
        got = np.array([e.get(k) for k in range(4)])
        assert np.degrees(quat_angle_rad(got, want[i])) < 1e-5


def _two_segment_model(side: str, thigh_m: float, shank_m: float):
    """Ground -> femur (pin about z at the origin) -> tibia (pin about z at the knee), OpenSim axes."""
    s = side[0]
    m = osim.Model()
    m.setName("legtrack_two_segments")
    femur = osim.Body(f"femur_{s}", 8.0, osim.Vec3(0, -thigh_m / 2, 0), osim.Inertia(0.1, 0.02, 0.1))
    tibia = osim.Body(f"tibia_{s}", 3.5, osim.Vec3(0, -shank_m / 2, 0), osim.Inertia(0.05, 0.01, 0.05))
    hip = osim.PinJoint(f"hip_{s}", m.getGround(), osim.Vec3(0), osim.Vec3(0), femur, osim.Vec3(0), osim.Vec3(0))
    knee = osim.PinJoint(f"knee_{s}", femur, osim.Vec3(0, -thigh_m, 0), osim.Vec3(0), tibia, osim.Vec3(0),
                         osim.Vec3(0))
    hip.updCoordinate().setName(f"hip_flexion_{s}")
    knee.updCoordinate().setName(f"knee_angle_{s}")
    for b in (femur, tibia):
        m.addBody(b)
    for j in (hip, knee):
        m.addJoint(j)
    return m, femur, tibia


@needs_opensim
def test_a_two_segment_model_driven_by_the_mot_reproduces_the_joint_centres(tracked):
    """OpenSim places the knee and ankle from the .mot coordinates (gait2392 signs: pin axes +z,
    knee negative in flexion); with the hip from the TRC they match legtrack's joint centres."""
    from legtrack.io import read_session_config
    s, out, _ = tracked
    cfg = read_session_config(s)
    model, femur, tibia = _two_segment_model("right", cfg.subject.thigh_length_m, cfg.subject.shank_length_m)
    state = model.initSystem()
    table = osim.TimeSeriesTable(str(out / "angles_fusion.mot"))
    hip_c, knee_c = model.getCoordinateSet().get("hip_flexion_r"), model.getCoordinateSet().get("knee_angle_r")
    _, pts, _ = read_trc_points(out / "joints_fusion.trc")
    err_knee, err_ankle = [], []
    for i in range(0, table.getNumRows(), 5):
        row = table.getRowAtIndex(i)
        h, k = row[0], row[1]
        if not (math.isfinite(h) and math.isfinite(k)):
            continue
        hip_c.setValue(state, math.radians(h), False)
        knee_c.setValue(state, math.radians(k))
        model.realizePosition(state)
        p_knee = tibia.getPositionInGround(state).to_numpy()
        p_ankle = tibia.findStationLocationInGround(state, osim.Vec3(0, -cfg.subject.shank_length_m, 0)).to_numpy()
        err_knee.append(pts["hip"][i] + p_knee - pts["knee"][i])
        err_ankle.append(pts["hip"][i] + p_ankle - pts["ankle"][i])
    err_knee, err_ankle = np.array(err_knee), np.array(err_ankle)
    assert len(err_knee) > 50
    rms_knee, rms_ankle = np.sqrt(np.mean(err_knee ** 2, 0)), np.sqrt(np.mean(err_ankle ** 2, 0))
    # in the sagittal (lab x-y) plane the model puts both joints where legtrack has them; a sign
    # error or a wrong axis would put them tens of centimetres away
    assert np.all(rms_knee[:2] < 0.005) and np.all(rms_ankle[:2] < 0.01)
    # across it (lab z) a planar model cannot follow the leg's few degrees of hip ad-/abduction
    assert rms_knee[2] < 0.04 and rms_ankle[2] < 0.06


@needs_opensim
def test_opensense_imu_inverse_kinematics_recovers_our_angles(tracked, tmp_path):
    """OpenSense (IMUPlacer + IMUInverseKinematicsTool) on orientations_fusion.sto, with no
    sensor-to-OpenSim rotation, gives back angles_fusion.mot: same names, frame and signs.

    IMUPlacer takes the first frame as the model's default pose (all coordinates 0), so
    OpenSense's angles are ours minus our first-frame angles.
    """
    from legtrack.io import read_session_config
    s, out, _ = tracked
    cfg = read_session_config(s)
    model, _, _ = _two_segment_model("right", cfg.subject.thigh_length_m, cfg.subject.shank_length_m)
    model.finalizeConnections()
    model.printToXML(str(tmp_path / "leg.osim"))
    sto = str(out / "orientations_fusion.sto")
    placer = osim.IMUPlacer()
    placer.set_model_file(str(tmp_path / "leg.osim"))
    placer.set_orientation_file_for_calibration(sto)
    placer.set_sensor_to_opensim_rotations(osim.Vec3(0, 0, 0))
    placer.run(False)
    placer.getCalibratedModel().printToXML(str(tmp_path / "leg_calibrated.osim"))
    ik = osim.IMUInverseKinematicsTool()
    ik.set_model_file(str(tmp_path / "leg_calibrated.osim"))
    ik.set_orientations_file(sto)
    ik.set_sensor_to_opensim_rotations(osim.Vec3(0, 0, 0))
    ik.set_results_directory(str(tmp_path / "ik"))
    t_ours, ours, _ = read_mot(out / "angles_fusion.mot")
    ik.set_time_range(0, float(t_ours[0]))
    ik.set_time_range(1, float(t_ours[-1]))
    ik.run(False)
    t_ik, got, head = read_mot(tmp_path / "ik" / "ik_orientations_fusion.mot")
    assert head["inDegrees"] == "yes" and np.allclose(t_ik, t_ours)
    for name in ("hip_flexion_r", "knee_angle_r"):
        want = ours[name] - ours[name][0]
        err = got[name] - want
        assert np.sqrt(np.nanmean(err ** 2)) < 0.5, name  # degrees
    assert np.nanmin(got["knee_angle_r"]) < -30.0  # OpenSense too sees the swing knee negative


def _planar_leg(heading_deg: float, n: int = 200):
    """Joint centres (world NED) of a leg swinging in the sagittal plane of a subject facing
    ``heading_deg``; and its thigh orientation ``q_world_thigh``."""
    from legtrack.rotations import matrix_to_quat
    a = np.radians(heading_deg)
    fwd, left = np.array([np.cos(a), np.sin(a), 0.0]), np.array([np.sin(a), -np.cos(a), 0.0])
    down = np.array([0.0, 0.0, 1.0])
    t = np.linspace(0, 2, n)
    hip_f, knee_f = np.radians(25) * np.sin(2 * np.pi * t), np.radians(30) * (1 - np.cos(2 * np.pi * t))
    d_thigh = np.cos(hip_f)[:, None] * down + np.sin(hip_f)[:, None] * fwd
    d_shank = np.cos(hip_f - knee_f)[:, None] * down + np.sin(hip_f - knee_f)[:, None] * fwd
    p = np.zeros((n, 3, 3))
    p[:, 0] = [0.0, 0.0, -0.9]
    p[:, 1] = p[:, 0] + 0.42 * d_thigh
    p[:, 2] = p[:, 1] + 0.43 * d_shank
    x = -d_thigh  # segment x: distal to proximal
    y = np.cross(left, x)  # anterior, so that z = x cross y = left
    q = matrix_to_quat(np.stack([x, y, np.broadcast_to(left, x.shape)], axis=-1))
    return t, p, q


@pytest.mark.parametrize("heading", [0.0, 37.0, -150.0])
def test_forward_direction_from_orientations_and_from_joints(heading):
    from legtrack.kinematics.opensim import lab_frame_for_run
    t, p, q = _planar_leg(heading)
    f, w = lab_frame_for_run({"imu": {"p_world_joints_m": p, "q_world_thigh": q}})
    assert f.heading_deg == pytest.approx(heading, abs=1e-6) and not w and "imu" in f.source
    f, w = lab_frame_for_run({"camera": {"p_world_joints_m": p}})
    assert f.heading_deg == pytest.approx(heading, abs=1e-6) and "joint centres" in f.source
    # in that frame the swing stays in the x-y plane and the knee goes forward with hip flexion
    p_lab = f.points(p)
    assert np.abs(p_lab[..., 2] - p_lab[:, :1, 2]).max() < 1e-9
    i = np.argmax(np.sin(2 * np.pi * t))
    assert p_lab[i, 1, 0] > p_lab[i, 0, 0] + 0.1


def test_a_straight_still_leg_gives_north_and_a_warning():
    from legtrack.kinematics.opensim import lab_frame_for_run
    p = np.broadcast_to(np.array([[0, 0, -0.9], [0, 0, -0.48], [0, 0, -0.05]]), (50, 3, 3)).copy()
    f, w = lab_frame_for_run({"camera": {"p_world_joints_m": p}})
    assert f.heading_deg == 0.0 and len(w) == 1 and "opensim.heading_deg" in w[0]
