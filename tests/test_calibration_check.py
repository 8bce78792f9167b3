"""``legtrack calibrate check``: consistency of a session's frames, against known faults."""
from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from legtrack.calibration.check import CheckParams, check_session
from legtrack.calibration.synthetic import make_static_leg_session
from legtrack.cli.main import main
from legtrack.io import read_imu_csv, read_session, read_session_config, write_imu_csv, write_session_config


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return make_static_leg_session(tmp_path_factory.mktemp("chk") / "clean", seed=1)


def _items(rep):
    return {i.name: i for i in rep.items}


def test_clean_session_is_consistent(clean, capsys):
    path, truth = clean
    rep = check_session(read_session(path))
    it = _items(rep)
    assert rep.ok, [(i.name, i.message) for i in rep.items if i.status == "fail"]
    assert {"static.thigh", "magnetic.shank", "inclination.thigh", "image.shank", "length.thigh",
            "heading.imus", "heading.camera"} <= set(it)
    assert it["heading.camera"].status == "ok"  # the knee is bent 20 deg
    # the numbers behind it: IMU tilt exact, camera close
    assert rep.details["imu"]["thigh"]["inclination_deg"] == pytest.approx(8.0, abs=0.5)
    assert it["length.thigh"].value < 0.05
    assert it["image.thigh"].value < 2.0
    assert np.allclose(rep.details["camera"]["p_world_joints_m"], truth["joints_m"], atol=0.04)
    assert main(["calibrate", "check", str(path)]) == 0
    assert "consistent" in capsys.readouterr().out


@pytest.mark.parametrize("fault,failing,cause", [
    (dict(thigh_upside_down=True), "inclination.thigh", "upside down"),
    (dict(camera_rotation_error_deg=15.0, camera_rotation_error_axis=(0.0, 0.0, 1.0)), "image.thigh",
     "camera rotation"),
    (dict(camera_rotation_error_deg=35.0), "inclination.shank", "camera rotation"),
    (dict(thigh_length_written_m=0.55), "length.thigh", "subject.thigh_length_m"),
    (dict(shank_mag_heading_error_deg=40.0), "heading.imus", "magnetic disturbance"),
])
def test_faults_are_reported_with_their_cause(tmp_path, capsys, fault, failing, cause):
    path, _ = make_static_leg_session(tmp_path / "s", seed=2, **fault)
    rep = check_session(read_session(path))
    it = _items(rep)
    assert not rep.ok
    assert it[failing].status == "fail"
    assert cause in it[failing].cause
    if failing == "length.thigh":  # a wrong length breaks nothing else (camera and reference both see it)
        assert [i.name for i in rep.items if i.status == "fail"] == ["reference.length.thigh", "length.thigh"]
    assert main(["calibrate", "check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "INCONSISTENT" in out and "likely cause" in out


def test_wrong_world_field_dip_is_a_magnetic_problem(clean, tmp_path):
    path = Path(shutil.copytree(clean[0], tmp_path / "s"))
    cfg = read_session_config(path)
    write_session_config(path, replace(cfg, world=replace(cfg.world, magnetic_field_uT=np.array([40.0, 0.0, 10.0]))))
    it = _items(check_session(read_session(path)))
    assert it["magnetic.thigh"].status == "fail" and it["magnetic.shank"].status == "fail"
    assert "magnetic disturbance" in it["magnetic.thigh"].cause


def test_moving_leg_is_not_static(clean, tmp_path):
    path = Path(shutil.copytree(clean[0], tmp_path / "s"))
    rec = read_imu_csv(path / "imu/shank.csv")
    rng = np.random.default_rng(0)
    write_imu_csv(path / "imu/shank.csv", replace(rec, gyr_rad_s=rec.gyr_rad_s + rng.normal(0, 0.5, rec.gyr_rad_s.shape)))
    rep = check_session(read_session(path))
    assert _items(rep)["static.shank"].status == "fail"
    # a looser threshold accepts it: the threshold is what decides
    rep2 = check_session(read_session(path), CheckParams(max_gyro_std_rad_s=2.0))
    assert _items(rep2)["static.shank"].status == "ok"


def test_simulated_static_session_is_consistent(shared_dir, simulated):
    path = simulated("static", duration_s=3.0, realism="lab", seed=4)
    rep = check_session(read_session(path))
    assert rep.ok, [(i.name, i.message) for i in rep.items if i.status == "fail"]
    it = _items(rep)
    assert it["length.thigh"].status == "ok" and it["image.thigh"].status == "ok"


def test_session_without_camera_checks_the_imus_only(clean, tmp_path):
    path = Path(shutil.copytree(clean[0], tmp_path / "s"))
    write_session_config(path, replace(read_session_config(path), camera=None))
    rep = check_session(read_session(path))
    it = _items(rep)
    assert rep.ok and it["camera"].status == "skipped"
    assert it["heading.imus"].status == "ok" and "inclination.thigh" not in it


def test_json_report(clean, tmp_path, capsys):
    import json
    out = tmp_path / "check.json"
    assert main(["calibrate", "check", str(clean[0]), "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["ok"] is True
    names = [i["name"] for i in doc["items"]]
    assert "length.shank" in names
    assert len(doc["details"]["camera"]["p_world_joints_m"]) == 3


def test_check_detector_finds_the_markers(clean):
    """The check's blobs (the camera package's MarkerDetector) against the truth."""
    from legtrack.calibration.check import _blobs
    from legtrack.calibration.synthetic import project_world_points
    from legtrack.io.video import read_first_frame
    from legtrack.rotations import quat_rotate
    path, truth = clean
    frame = read_first_frame(path / "video.mp4")
    uv, area, _ = _blobs(frame, "green")
    assert len(uv) == 3
    q = [truth["q_world_thigh"], truth["q_world_thigh"], truth["q_world_shank"]]
    centres = np.array([j + quat_rotate(qq, [0, 0, -0.05]) for j, qq in zip(truth["joints_m"], q)])
    expect = project_world_points(centres, truth["q_world_camera"], truth["p_world_camera_m"], truth["K"],
                                  truth["distortion"])
    d = np.linalg.norm(uv[:, None] - expect[None], axis=-1).min(axis=0)
    assert np.all(d < 0.5)
    assert np.all((area > 150) & (area < 350))  # ~15 px squares


@pytest.mark.parametrize("vertical,heading,failing,cause", [
    ("y", 70.0, "reference.inclination.thigh", "q_world_reference"),
    ("z", 160.0, "reference.heading", "q_world_reference heading"),
])
def test_wrong_reference_pose_is_reported(clean, tmp_path, vertical, heading, failing, cause):
    from legtrack.calibration.frames import q_world_reference_from_heading
    path = Path(shutil.copytree(clean[0], tmp_path / "s"))
    cfg = read_session_config(path)
    q = q_world_reference_from_heading(vertical, heading)
    write_session_config(path, replace(cfg, reference=replace(cfg.reference, q_world_reference=q)))
    it = _items(check_session(read_session(path)))
    assert it[failing].status == "fail" and cause in it[failing].cause
    assert it["position.hip"].status == "fail"  # the hip moves with the wrong rotation about the reference origin


def test_reference_items_pass_on_the_true_pose(clean):
    it = _items(check_session(read_session(clean[0])))
    for name in ("reference.length.thigh", "reference.inclination.shank", "reference.heading", "position.hip"):
        assert it[name].status == "ok", it[name].message
    assert it["reference.inclination.thigh"].value < 0.5
    assert it["position.hip"].value < 0.05


def test_field_along_gravity_fails_the_magnetic_item_without_crashing(clean, tmp_path):
    path = Path(shutil.copytree(clean[0], tmp_path / "s"))
    rec = read_imu_csv(path / "imu/thigh.csv")
    write_imu_csv(path / "imu/thigh.csv", replace(rec, mag_uT=-4.0 * rec.acc_m_s2))
    rep = check_session(read_session(path))
    it = _items(rep)
    assert it["magnetic.thigh"].status == "fail" and not rep.ok
    assert "heading.imus" not in it  # no thigh heading to compare


def test_check_with_the_camera_detector_and_depth_model(clean):
    rep = check_session(read_session(clean[0]))
    assert rep.ok, [(i.name, i.message) for i in rep.items if i.status == "fail"]
    assert _items(rep)["length.thigh"].value < 0.1


def test_imus_without_magnetometers(clean, tmp_path):
    path = Path(shutil.copytree(clean[0], tmp_path / "s"))
    for seg in ("thigh", "shank"):
        rec = read_imu_csv(path / f"imu/{seg}.csv")
        write_imu_csv(path / f"imu/{seg}.csv", replace(rec, mag_uT=np.full_like(rec.mag_uT, np.nan)))
    rep = check_session(read_session(path))
    it = _items(rep)
    assert rep.ok
    assert it["magnetic.thigh"].status == "skipped" and "heading.imus" not in it
    assert it["inclination.thigh"].status == "ok" and "image.thigh" not in it  # image needs a full orientation
    assert it["heading.camera"].status == "skipped"
