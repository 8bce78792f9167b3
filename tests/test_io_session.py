"""Session folders: write -> read round trips (config exact, data within %.9g) and key errors."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from hypothesis.extra.numpy import arrays

from legtrack.errors import InputError
from legtrack.io import (ImuRecording, Reference, read_frames_csv, read_imu_csv, read_session, read_session_config,
                         write_frames_csv, write_imu_csv, write_session, write_session_config)
from legtrack.io.sample import sample_config, sample_joints_m, write_sample_session
from legtrack.io.session_io import parse_session_toml
from legtrack.io.toml_write import dumps
from legtrack.rotations import quat_rotate


def _assert_config_equal(a, b):
    """Dataclass equality with arrays compared exactly."""
    if dataclasses.is_dataclass(a):
        assert type(a) is type(b)
        for f in dataclasses.fields(a):
            _assert_config_equal(getattr(a, f.name), getattr(b, f.name))
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _assert_config_equal(a[k], b[k])
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b, (a, b)


def _rec(n=20, mag=True, seed=0):
    rng = np.random.default_rng(seed)
    return ImuRecording(np.arange(n) * 0.01 + 0.5, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 9,
                        rng.normal(size=(n, 3)) * 40 if mag else np.full((n, 3), np.nan))


@pytest.mark.parametrize("camera, reference", [(True, "csv"), (False, "c3d"), (False, "trc"), (False, None)])
def test_session_folder_round_trip(tmp_path, camera, reference):
    cfg = sample_config(camera=camera, reference=reference)
    cfg = dataclasses.replace(cfg, extra={"recorder": {"software": "x", "version": 3}})
    imu = {"thigh": _rec(seed=1), "shank": _rec(seed=2, mag=False)}
    frames = np.arange(7) / 30.0 + 0.01
    ref = Reference(np.arange(20) * 0.01 + 0.5, np.random.default_rng(3).normal(size=(20, 3, 3)))
    root = write_session(tmp_path / "s", cfg, imu, frame_times_s=frames if camera else None,
                         reference=ref if reference else None)
    s = read_session(root)
    _assert_config_equal(s.config, cfg)
    for seg in ("thigh", "shank"):
        for name in ("time_s", "gyr_rad_s", "acc_m_s2"):
            np.testing.assert_allclose(getattr(s.imu[seg], name), getattr(imu[seg], name), rtol=5.1e-9)
    np.testing.assert_allclose(s.imu["thigh"].mag_uT, imu["thigh"].mag_uT, rtol=5.1e-9)
    assert not s.imu["shank"].has_mag and np.isnan(s.imu["shank"].mag_uT).all()
    assert ",,," in (root / "imu/shank.csv").read_text().splitlines()[1] + ","  # empty mag cells
    if camera:
        np.testing.assert_allclose(s.frame_times_s, frames, rtol=5.1e-9)
        assert s.video_path == root / "video.avi"
    else:
        assert s.frame_times_s is None and s.video_path is None
    if reference:
        np.testing.assert_allclose(s.reference.points_m, ref.points_m, atol=1e-6)
    else:
        assert s.reference is None


def test_sample_session_is_physically_consistent(tmp_path):
    """At rest: acc = +g along segment x (up), mag = earth field in the sensor frame, joints lengths."""
    from legtrack.io.sample import R_WORLD_SEGMENT
    from legtrack.rotations import matrix_to_quat, quat_conj
    s = read_session(write_sample_session(tmp_path / "s", duration_s=1.0, rate_hz=100.0, seed=4))
    q_ws = matrix_to_quat(R_WORLD_SEGMENT)
    for seg in ("thigh", "shank"):
        acc = s.imu[seg].acc_m_s2.mean(axis=0)
        np.testing.assert_allclose(acc, [9.81, 0, 0], atol=0.01)
        # specific force in the world = -gravity: rotate the measured acc to the world.
        np.testing.assert_allclose(quat_rotate(q_ws, acc), [0, 0, -9.81], atol=0.01)
        np.testing.assert_allclose(s.imu[seg].mag_uT.mean(axis=0),
                                   quat_rotate(quat_conj(q_ws), s.config.world.magnetic_field_uT), atol=0.2)
    j = sample_joints_m(s.config)
    assert np.linalg.norm(j[0] - j[1]) == pytest.approx(0.42) and j[2, 2] > j[0, 2]  # ankle below hip (z down)
    np.testing.assert_allclose(np.nanmean(s.reference.points_m, axis=0), j, atol=1e-3)


def test_written_quaternions_have_positive_w(tmp_path):
    cfg = sample_config(camera=True)
    cam = dataclasses.replace(cfg.camera, q_world_camera=-cfg.camera.q_world_camera)
    write_session_config(tmp_path, dataclasses.replace(cfg, camera=cam))
    back = read_session_config(tmp_path)
    assert back.camera.q_world_camera[0] > 0
    np.testing.assert_allclose(back.camera.q_world_camera, cfg.camera.q_world_camera)


unit = st.floats(-1, 1, allow_nan=False)
pos = st.floats(1e-6, 1e6, allow_nan=False)
any_finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=40, deadline=None)
@given(pos, pos, pos, arrays(np.float64, (3,), elements=any_finite),
       arrays(np.float64, (4,), elements=unit).filter(lambda q: np.linalg.norm(q) > 0.1),
       arrays(np.float64, (3,), elements=any_finite), st.text(max_size=20))
def test_config_floats_round_trip_exactly(tmp_path_factory, thigh, shank, g, field, q, lever, name):
    cfg = sample_config()
    q = q / np.linalg.norm(q)
    q = q if q[0] >= 0 else -q
    imus = dict(cfg.imus)
    imus["thigh"] = dataclasses.replace(imus["thigh"], q_segment_sensor=q, p_sensor_knee_m=lever)
    cfg = dataclasses.replace(cfg, name=name, subject=dataclasses.replace(cfg.subject, thigh_length_m=thigh,
                                                                           shank_length_m=shank),
                              world=dataclasses.replace(cfg.world, gravity_m_s2=g, magnetic_field_uT=field), imus=imus)
    d = tmp_path_factory.mktemp("cfg")
    write_session_config(d, cfg)
    back = read_session_config(d)
    assert back.subject.thigh_length_m == thigh and back.world.gravity_m_s2 == g and back.name == name
    np.testing.assert_array_equal(back.world.magnetic_field_uT, field)
    np.testing.assert_array_equal(back.imus["thigh"].p_sensor_knee_m, lever)
    np.testing.assert_allclose(back.imus["thigh"].q_segment_sensor, q, rtol=0, atol=1e-15)


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 8), st.just(3)), elements=st.floats(-1e6, 1e6)),
       st.booleans())
def test_imu_csv_round_trip(tmp_path_factory, x, mag):
    n = len(x)
    rec = ImuRecording(np.cumsum(np.full(n, 0.01)), x, -x, x * 2 if mag else np.full((n, 3), np.nan))
    p = tmp_path_factory.mktemp("imu") / "a.csv"
    write_imu_csv(p, rec)
    back = read_imu_csv(p)
    for name in ("time_s", "gyr_rad_s", "acc_m_s2", "mag_uT"):
        np.testing.assert_allclose(getattr(back, name), getattr(rec, name), rtol=5.1e-9, atol=1e-300)


def test_frames_csv_round_trip_and_errors(tmp_path):
    t = np.array([0.0166, 0.05, 0.0833])
    write_frames_csv(tmp_path / "frames.csv", t)
    assert (tmp_path / "frames.csv").read_text() == "frame,time_s\n0,0.0166\n1,0.05\n2,0.0833\n"
    np.testing.assert_array_equal(read_frames_csv(tmp_path / "frames.csv"), t)
    (tmp_path / "frames.csv").write_text("frame,time_s\n0,0.1\n2,0.2\n")
    with pytest.raises(InputError, match="line 3, column frame: expected frame number 1, got 2"):
        read_frames_csv(tmp_path / "frames.csv")
    (tmp_path / "frames.csv").write_text("frame,time_s\n0,0.1\n1,0.1\n")
    with pytest.raises(InputError, match="line 3, column time_s: duplicate timestamp 0.1 after 0.1: expected strictly"):
        read_frames_csv(tmp_path / "frames.csv")


def test_imu_reader_refuses_bad_time_keeps_nan_data(tmp_path):
    rec = _rec(n=5)
    gyr = rec.gyr_rad_s.copy()
    gyr[2] = np.nan
    write_imu_csv(tmp_path / "a.csv", ImuRecording(rec.time_s, gyr, rec.acc_m_s2, rec.mag_uT))
    assert np.isnan(read_imu_csv(tmp_path / "a.csv").gyr_rad_s[2]).all()
    t = rec.time_s.copy()
    t[3] = t[2]
    write_imu_csv(tmp_path / "a.csv", ImuRecording(t, rec.gyr_rad_s, rec.acc_m_s2, rec.mag_uT))
    with pytest.raises(InputError, match=r"a.csv: line 5, column time_s: duplicate timestamp 0.52 after 0.52"):
        read_imu_csv(tmp_path / "a.csv")


GOOD = dumps({"format": "legtrack-session/1", "subject": {"side": "left", "thigh_length_m": 0.4, "shank_length_m": 0.4},
              "world": {"gravity_m_s2": 9.8, "magnetic_field_uT": [20.0, 0.0, 40.0]},
              "imu": {s: {"file": f"{s}.csv", "q_segment_sensor": [1.0, 0.0, 0.0, 0.0],
                          "p_sensor_knee_m": [0.0, 0.0, 0.0]} for s in ("thigh", "shank")}})


def test_minimal_toml_parses_and_defaults():
    cfg = parse_session_toml(GOOD)
    assert cfg.name == "" and cfg.camera is None and cfg.markers is None and cfg.reference is None
    assert cfg.imus["shank"].acc_range_m_s2 is None and cfg.subject.side == "left"


@pytest.mark.parametrize("old, new, where, msg", [
    ('side = "left"', 'side = 3', "key subject.side", "expected a string, got 3"),
    ("thigh_length_m = 0.4", "thigh_length_m = -0.4", "key subject.thigh_length_m", "expected a positive length"),
    ("thigh_length_m = 0.4", "thigh_length_m = nan", "key subject.thigh_length_m", "expected a finite number"),
    ("gravity_m_s2 = 9.8", "gravity_m_s2 = [9.8]", "key world.gravity_m_s2", "expected a number"),
    ("magnetic_field_uT = [20.0, 0.0, 40.0]", "magnetic_field_uT = [20.0, 0.0]", "key world.magnetic_field_uT",
     "expected 3 numbers, got 2"),
    ("magnetic_field_uT = [20.0, 0.0, 40.0]", 'magnetic_field_uT = ["a", 0.0, 40.0]', "key world.magnetic_field_uT",
     "expected a list of 3 numbers"),
    ('file = "thigh.csv"', "file = 1979-05-27", "key imu.thigh.file", "expected a string"),
    ("q_segment_sensor = [1.0, 0.0, 0.0, 0.0]", "q_segment_sensor = [0.0, 0.0, 0.0, 0.0]",
     "key imu.thigh.q_segment_sensor", "expected a unit quaternion [w, x, y, z], norm is 0.000000"),
    ("[imu.shank]", "[imu.shin]", "key imu.shank.file", "missing required key"),
])
def test_toml_errors_name_the_key(old, new, where, msg):
    assert old in GOOD
    with pytest.raises(InputError) as e:
        parse_session_toml(GOOD.replace(old, new, 1), "s/session.toml")
    wheres = [(p.file, p.where) for p in e.value.problems]
    assert ("s/session.toml", where) in wheres, e.value.problems
    assert any(msg in p.message for p in e.value.problems if p.where == where), e.value.problems


def test_toml_collects_every_problem():
    text = GOOD.replace('side = "left"', 'side = "up"').replace("gravity_m_s2 = 9.8", "gravity_m_s2 = 0")
    text = text.replace("[imu.shank]", "[imu.shin]") + '\n[camera]\nfile = "v.mp4"\nfps = -1\n'
    with pytest.raises(InputError) as e:
        parse_session_toml(text, "t")
    wheres = [p.where for p in e.value.problems]
    for w in ("key subject.side", "key world.gravity_m_s2", "key imu.shank.file", "key camera.fps",
              "key camera.width_px", "key camera.q_world_camera", "key markers"):
        assert w in wheres, wheres
    problems: list = []
    assert parse_session_toml(text, "t", problems=problems) is None
    assert [p.where for p in problems] == wheres


def test_read_session_missing_files(tmp_path):
    with pytest.raises(InputError, match="session folder not found"):
        read_session(tmp_path / "none")
    with pytest.raises(InputError, match="missing file: every session folder needs a session.toml"):
        read_session(tmp_path)
    root = write_sample_session(tmp_path / "s", duration_s=0.2, camera=True)
    (root / "frames.csv").unlink()
    with pytest.raises(InputError, match=r"frames.csv: missing file \(named by key camera.frames"):
        read_session(root)
    (root / "imu/shank.csv").unlink()
    with pytest.raises(InputError, match=r"imu/shank.csv: missing file \(named by key imu.shank.file"):
        read_session(root)


@pytest.mark.parametrize("value", ["9" * 400, "-" + "9" * 400, "1e400", "inf", "nan"])
def test_toml_huge_and_non_finite_numbers(value):
    for old in ("gravity_m_s2 = 9.8", "magnetic_field_uT = [20.0, 0.0, 40.0]"):
        new = old.split(" = ")[0] + " = " + (value if "[" not in old else f"[{value}, 0.0, 0.0]")
        with pytest.raises(InputError, match="expected finite numbers|expected a finite number"):
            parse_session_toml(GOOD.replace(old, new))


def test_many_toml_problems_in_one_line():
    text = GOOD.replace("0.4", "-0.4").replace("9.8", "-1").replace('"left"', '"no"')
    with pytest.raises(InputError) as e:
        parse_session_toml(text, "t.toml")
    assert len(e.value.problems) == 4
    msg = str(e.value)
    assert "\n" not in msg and msg.count("t.toml: key") == 3
    assert msg.endswith("; and 1 more problem(s) (legtrack validate lists them all)")
