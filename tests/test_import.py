"""``legtrack import``: Xsens MT Manager exports, mapped CSV, lab marker files, atomic session writing."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from legtrack.cli.main import main
from legtrack.errors import InputError
from legtrack.io.imu_import import axes_matrix, imus_from_csv, imus_from_xsens, read_csv_mapping
from legtrack.io.optical import (joints_from_markers, parse_label_map, read_markers, read_nexus_csv, read_qualisys_tsv,
                                 write_nexus_csv, write_qualisys_tsv)
from legtrack.io.validate import validate_session
from legtrack.io.xsens import read_xsens_txt, unwrap_counter, write_xsens_txt
from legtrack.rotations import quat_angle_rad

ROOT = Path(__file__).resolve().parents[1]
LEG = ["--side", "right", "--thigh-length", "0.42", "--shank-length", "0.43", "--thigh-knee=-0.2,0,0.06",
       "--shank-knee", "0.2,0,0.06"]

# Every fixture of ../shared/data/xsens: what importing it as one IMU gives (None: it imports).
XSENS_FIXTURES = {
    "MT2022_ACC_00B42D4B.txt": "no gyroscope columns",
    "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt": "give the rate (--rate-hz)",
    "MT2022_ACC_GYRO_ROT_EULER_TAB_00B42D4F.txt": "give the rate (--rate-hz)",
    "MT2022_ACC_GYRO_ROT_MAT_COMMA_00B42D4B.txt": "give the rate (--rate-hz)",
    "MT2022_ACC_GYRO_ROT_MAT_SEMICOLON_00B42D4B.txt": "give the rate (--rate-hz)",
    "MT2022_ACC_GYRO_ROT_MAT_SPACE_00B42D4B.txt": "give the rate (--rate-hz)",
    "MT46_01-000_00B42D4D.txt": None,
    "MT46_01-000_00B42D4E.txt": None,
    "MT_01200312-002-000_00B474BA.txt": "no gyroscope columns",
    "MT_01200454_000-000_00B40DE4.txt": "give the rate (--rate-hz)",
    "MT_012005D6-000_sit_to_stand-000_00B421ED.txt": "no gyroscope columns",
    "MT_012005D6_009-001_00B4227C.txt": "no gyroscope columns",
    "MT_012005D6_009-001_00B4227D.txt": "no gyroscope columns",
    "MT_012005D6_031-000_00B421AF.txt": None,
    "MT_012005D6_031-000_00B4227B.txt": None,
    "test1_00B421E6.txt": None,
}


@pytest.fixture(scope="module")
def xsens_dir(shared_dir):
    d = shared_dir / "data" / "xsens"
    if not d.is_dir():
        pytest.skip(f"{d} not found")
    return d


def test_fixture_list_is_complete(xsens_dir):
    assert sorted(p.name for p in xsens_dir.glob("*.txt") if not p.name.startswith("LICENSE")) == \
        sorted(XSENS_FIXTURES)


@pytest.mark.parametrize("name", sorted(XSENS_FIXTURES))
def test_every_xsens_fixture_imports_or_says_why(xsens_dir, name):
    expected = XSENS_FIXTURES[name]
    x = read_xsens_txt(xsens_dir / name)
    if expected is None:
        imp = imus_from_xsens({"thigh": x})["thigh"]
        assert imp.summary["samples"] == len(x) - imp.summary["dropped_rows"] > 0
        assert abs(imp.summary["rate_hz"] - 100.0) < 1e-6
        assert np.all(np.diff(imp.recording.time_s) > 0)
        return
    with pytest.raises(InputError) as e:
        imus_from_xsens({"thigh": x})
    text = str(e.value)
    assert expected in text and "\n" not in text and str(xsens_dir / name) in text
    if "--rate-hz" in expected:   # with the rate given, it imports (NaN rows dropped)
        imp = imus_from_xsens({"thigh": x}, rate_hz=100.0)["thigh"]
        assert imp.summary["rate_hz"] == pytest.approx(100.0)
        if "NAN" in name:
            assert imp.summary["dropped_rows"] >= 1


def test_xsens_layouts_read_the_same_values(xsens_dir):
    """Tab, comma, semicolon and space exports of one recording hold the same numbers."""
    names = [f"MT2022_ACC_GYRO_ROT_MAT_{d}_00B42D4B.txt" for d in ("COMMA", "SEMICOLON", "SPACE")]
    xs = [read_xsens_txt(xsens_dir / n) for n in names]
    assert [x.delimiter for x in xs] == ["comma", "semicolon", "space"]
    for x in xs[1:]:
        np.testing.assert_array_equal(x.acc_m_s2, xs[0].acc_m_s2)
        np.testing.assert_array_equal(x.gyr_rad_s, xs[0].gyr_rad_s)
        np.testing.assert_array_equal(x.packet_counter, xs[0].packet_counter)


def test_xsens_orientation_columns_agree(xsens_dir):
    """The file with quaternion, Euler angles and matrix: all three give one orientation."""
    import legtrack.io.xsens as X
    x = read_xsens_txt(xsens_dir / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt")
    assert x.orientation_source == "quaternion"
    lines = (xsens_dir / "MT2022_ACC_GYRO_ROT_ALL_TAB_NAN_00B42D4B.txt").read_text().splitlines()
    cols = lines[12].split("\t")
    row = [float(v) for v in lines[13].split("\t")]
    rpy = np.array([[row[cols.index(c)] for c in X.EULER_COLUMNS]])
    R = np.array([[row[cols.index(f"Mat[{r}][{c}]")] for c in (1, 2, 3)] for r in (1, 2, 3)])
    from legtrack.rotations import matrix_to_quat
    q_e = X._euler_to_quat(rpy)[0]
    assert math.degrees(quat_angle_rad(q_e, x.q_frame_sensor[0])) < 0.01
    assert math.degrees(quat_angle_rad(matrix_to_quat(R), x.q_frame_sensor[0])) < 0.01


def test_unwrap_counter():
    np.testing.assert_array_equal(unwrap_counter(np.array([65534, 65535, 0, 2]), 65536), [65534, 65535, 65536, 65538])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(2, 60), start=st.integers(0, 65535), stf0=st.integers(0, 2**32 - 1),
       delim=st.sampled_from(["\t", ",", ";", " "]), use_stf=st.booleans(), data=st.data())
def test_xsens_round_trip_with_wraps_and_lost_packets(tmp_path_factory, n, start, stf0, delim, use_stf, data):
    rng = np.random.default_rng(n + start)
    step = np.array(data.draw(st.lists(st.integers(1, 4), min_size=n - 1, max_size=n - 1)), np.int64)
    k = np.concatenate([[0], np.cumsum(step)])           # packet numbers: steps > 1 are lost packets
    acc, gyr, mag = rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    p = tmp_path_factory.mktemp("xs") / "rt_00B40001.txt"
    write_xsens_txt(p, start + k, acc, gyr, mag, sample_time_fine=stf0 + 100 * k if use_stf else None,
                    update_rate_hz=100.0, delimiter=delim)
    x = read_xsens_txt(p)
    assert x.device_id == "00B40001"
    np.testing.assert_array_equal(x.packet_counter - x.packet_counter[0], k)
    imp = imus_from_xsens({"thigh": x}, field_uT=50.0)["thigh"]
    np.testing.assert_allclose(imp.recording.time_s, k / 100.0, atol=1e-9)   # gaps stay gaps
    np.testing.assert_allclose(imp.recording.acc_m_s2, acc, atol=5e-7)
    np.testing.assert_allclose(imp.recording.mag_uT, 50.0 * mag, atol=5e-5)
    assert imp.summary["lost_samples"] == int(np.sum(step - 1))
    assert imp.summary["gaps"] == int(np.sum(step > 1))


def _mutate(data, text: str, alphabet: str, most: int) -> str:
    """``text`` with 1..``most`` characters deleted, inserted or replaced (hypothesis draws)."""
    chars = list(text)
    for _ in range(data.draw(st.integers(1, most))):
        i = data.draw(st.integers(0, max(len(chars) - 1, 0)))
        op = data.draw(st.sampled_from(["del", "ins", "rep"]))
        ch = data.draw(st.sampled_from(list(alphabet)))
        if op == "ins" or not chars:
            chars.insert(i, ch)
        elif op == "del":
            del chars[i]
        else:
            chars[i] = ch
    return "".join(chars)


def _valid_xsens_text() -> str:
    rows = ["// Update Rate: 100.0Hz", "// DeviceId: 00B40002",
            "PacketCounter\tSampleTimeFine\tAcc_X\tAcc_Y\tAcc_Z\tGyr_X\tGyr_Y\tGyr_Z"]
    for i in range(6):
        rows.append(f"{65534 + i if i < 2 else i - 2:05d}\t\t0.1\t0.2\t9.8\t0.01\t0.02\t0.03")
    return "\n".join(rows) + "\n"


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_xsens_files_raise_input_error_only(tmp_path_factory, data):
    text = _mutate(data, _valid_xsens_text(), "0123456789.-eE\t,; \nNaXx/:", 6)
    p = tmp_path_factory.mktemp("fz") / "f.txt"
    p.write_text(text)
    try:
        imus_from_xsens({"thigh": read_xsens_txt(p)})
    except InputError as e:
        assert "\n" not in str(e)


# ---------------------------------------------------------------------------- generic CSV

def test_apdm_through_the_example_mapping(shared_dir):
    f = shared_dir / "data" / "xsens" / "apdm_format7.csv"
    imp = imus_from_csv({"thigh": f, "shank": f}, ROOT / "examples" / "apdm_format7.toml")
    row = [float(v) for v in f.read_text().splitlines()[3].split(",")]
    np.testing.assert_allclose(imp["shank"].recording.gyr_rad_s[0], row[18:21])
    np.testing.assert_allclose(imp["thigh"].recording.acc_m_s2[0], row[1:4])
    np.testing.assert_allclose(imp["thigh"].recording.mag_uT[0], row[7:10])
    assert imp["thigh"].recording.time_s[0] == 0.0
    assert imp["thigh"].summary["rate_hz"] == pytest.approx(128.0, rel=1e-3)


def test_csv_units_axes_and_fixed_rate(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text('[time]\nrate_hz = 50.0\n[sensor]\ngyr = { columns = ["gx", "gy", "gz"], unit = "deg/s" }\n'
                 'acc = { columns = ["ax", "ay", "az"], unit = "g" }\n'
                 'mag = { columns = ["mx", "my", "mz"], unit = "normalised" }\naxes = ["-y", "x", "z"]\n')
    f = tmp_path / "d.csv"
    f.write_text("gx,gy,gz,ax,ay,az,mx,my,mz\n90,0,0,0,0,1,1,0,0\n0,180,0,1,0,0,0,1,0\n")
    r = imus_from_csv({"thigh": f, "shank": f}, m, field_uT=50.0)["thigh"].recording
    np.testing.assert_allclose(r.time_s, [0.0, 0.02])
    # our x = -file y, our y = file x
    np.testing.assert_allclose(r.gyr_rad_s, [[0, math.pi / 2, 0], [-math.pi, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(r.acc_m_s2, [[0, 0, 9.80665], [0, 9.80665, 0]])
    np.testing.assert_allclose(r.mag_uT, [[0, 50, 0], [-50, 0, 0]])


def test_axes_matrix_is_a_rotation_and_rejects_reflections():
    R = axes_matrix(["-y", "x", "z"])
    np.testing.assert_array_equal(R @ np.array([1.0, 0, 0]), [0, 1, 0])   # a file x reads as our y
    with pytest.raises(InputError, match="reflection"):
        axes_matrix(["y", "x", "z"])
    with pytest.raises(InputError, match="once"):
        axes_matrix(["x", "x", "z"])


@pytest.mark.parametrize("body, where", [
    ('[time]\ncolumn = 1\nunit = "min"\n[sensor]\n', "key time.unit"),
    ('[time]\nrate_hz = -1\n', "key time.rate_hz"),
    ('[time]\nrate_hz = 1\n[sensor]\ngyr = { columns = [1, 2], unit = "rad/s" }\n', "key sensor.gyr.columns"),
    ('[time]\nrate_hz = 1\n[sensor]\ngyr = { columns = [1, 2, 3], unit = "rpm" }\n', "key sensor.gyr.unit"),
    ('[time]\nrate_hz = 1\n[sensor]\ngyr = { columns = [1, 2, 3], unit = "rad/s" }\n', "key thigh.acc"),
    ('tim = 1\n', "key tim"),
])
def test_bad_mappings_name_the_key(tmp_path, body, where):
    m = tmp_path / "m.toml"
    m.write_text(body)
    with pytest.raises(InputError) as e:
        read_csv_mapping(m)
    assert where in str(e.value) and str(m) in str(e.value)


# ---------------------------------------------------------------------------- optical reference

def test_label_map():
    assert parse_label_map("hip=RHJC,knee=RKNE+RKNM,ankle=RAJC") == \
        {"hip": ("RHJC",), "knee": ("RKNE", "RKNM"), "ankle": ("RAJC",)}
    for bad in ("hip=A,knee=B", "hip=A,knee=B,ankle=C,hip=D", "hip=A,knee=B+,ankle=C", "foot=A,hip=A,knee=B,ankle=C"):
        with pytest.raises(ValueError):
            parse_label_map(bad)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(2, 30), rate=st.sampled_from([50.0, 100.0, 120.0, 250.0]), data=st.data())
def test_nexus_round_trip(tmp_path_factory, n, rate, data):
    rng = np.random.default_rng(n)
    t = (data.draw(st.integers(0, 500)) + np.arange(n)) / rate
    pts = {"RHJC": rng.uniform(-2, 2, (n, 3)), "RKNE": rng.uniform(-2, 2, (n, 3)), "RKNM": rng.uniform(-2, 2, (n, 3))}
    lost = data.draw(st.integers(0, n - 1))
    pts["RKNE"][lost] = np.nan
    p = tmp_path_factory.mktemp("nx") / "trial.csv"
    write_nexus_csv(p, t, pts, rate_hz=rate)
    t2, pts2, rate2, unit = read_nexus_csv(p)
    assert unit == "mm" and rate2 == rate
    np.testing.assert_allclose(t2, t, atol=1e-9)
    for k in pts:
        np.testing.assert_allclose(pts2[k], pts[k], atol=1e-8, equal_nan=True)
    ref = joints_from_markers(p, t2, pts2, parse_label_map("hip=RHJC,knee=RKNE+RKNM,ankle=RKNM"))
    np.testing.assert_allclose(ref.points_m[:, 1], (pts["RKNE"] + pts["RKNM"]) / 2, atol=1e-8, equal_nan=True)
    assert np.isnan(ref.points_m[lost, 1]).all()


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_nexus_files_raise_input_error_only(tmp_path_factory, data):
    d = tmp_path_factory.mktemp("nf")
    p = d / "t.csv"
    write_nexus_csv(p, np.arange(4) / 100.0, {"A": np.ones((4, 3)), "B": np.zeros((4, 3))}, rate_hz=100.0)
    text = _mutate(data, p.read_text(), "0123456789.-,\nXYZm:a", 5)
    p.write_text(text)
    try:
        t, pts, _, _ = read_nexus_csv(p)
        joints_from_markers(p, t, pts, parse_label_map("hip=A,knee=A+B,ankle=B"))
    except InputError as e:
        assert "\n" not in str(e)


# A QTM 3D TSV export as QTM 2.x writes it ("include header" ticked), by hand: two markers, one lost
# (QTM's 0,0,0) at frame 102, exported from frame 101 on.
QTM_TSV = (
    "NO_OF_FRAMES\t3\nNO_OF_CAMERAS\t12\nNO_OF_MARKERS\t2\nFREQUENCY\t200\nNO_OF_ANALOG\t0\n"
    "ANALOG_FREQUENCY\t0\nDESCRIPTION\t--\nTIME_STAMP\t2022-06-02, 12:47:37.307\t15048.13469883\n"
    "DATA_INCLUDED\t3D\nEVENT\tstart\t101\t0.500\nMARKER_NAMES\tR_knee\tR_ankle\n"
    "TRAJECTORY_TYPES\tMeasured\tGap-filled\n"
    "Frame\tTime\tR_knee X\tR_knee Y\tR_knee Z\tR_ankle X\tR_ankle Y\tR_ankle Z\t\n"
    "101\t0.500\t120.500\t-35.250\t480.000\t130.000\t-40.000\t80.125\t\n"
    "102\t0.505\t121.000\t-35.000\t479.500\t0.000\t0.000\t0.000\t\n"
    "103\t0.510\t121.500\t-34.750\t479.000\t131.000\t-41.000\t80.000\t\n")


def test_qualisys_tsv_known_file(tmp_path):
    """A hand-written QTM export: times from the frames, mm -> m, the 0,0,0 gap code -> NaN, through
    read_markers (by suffix) and a label map."""
    p = tmp_path / "walk.tsv"
    p.write_text(QTM_TSV.replace("\n", "\r\n"))
    t, pts, rate, unit = read_markers(p)
    assert rate == 200.0 and unit == "mm" and list(pts) == ["R_knee", "R_ankle"]
    np.testing.assert_allclose(t, [0.5, 0.505, 0.51], atol=1e-12)
    np.testing.assert_allclose(pts["R_knee"][0], [0.1205, -0.03525, 0.48], atol=1e-12)
    np.testing.assert_allclose(pts["R_ankle"][2], [0.131, -0.041, 0.08], atol=1e-12)
    assert np.isnan(pts["R_ankle"][1]).all() and np.isfinite(pts["R_knee"][1]).all()
    ref = joints_from_markers(p, t, pts, parse_label_map("hip=R_knee,knee=R_knee+R_ankle,ankle=R_ankle"))
    np.testing.assert_allclose(ref.points_m[0, 1], [0.12525, -0.037625, 0.2800625], atol=1e-12)
    assert np.isnan(ref.points_m[1, 1]).all()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 25), rate=st.sampled_from([60.0, 100.0, 150.0, 200.0, 500.0]), data=st.data())
def test_qualisys_round_trip(tmp_path_factory, n, rate, data):
    """Every layout the writer makes (column row or not, Frame/Time or not, each gap code, trailing tabs, CRLF)
    reads back the written points to the written precision, and the lost frame as NaN."""
    rng = np.random.default_rng(n)
    column_row = data.draw(st.booleans())
    frame_time = column_row or data.draw(st.booleans())
    gap = data.draw(st.sampled_from(["zero", "null", "empty"]))
    start = data.draw(st.integers(0, 500)) if frame_time else 0
    t = (start + np.arange(n)) / rate
    pts = {"RHJC": rng.uniform(-2, 2, (n, 3)), "R KNE": rng.uniform(-2, 2, (n, 3)), "RKNM": rng.uniform(-2, 2, (n, 3))}
    lost = data.draw(st.integers(0, n - 1))
    pts["RKNM"][lost] = np.nan
    p = tmp_path_factory.mktemp("qtm") / "trial.tsv"
    write_qualisys_tsv(p, t, pts, rate_hz=rate, column_row=column_row, frame_time=frame_time, gap=gap, digits=4)
    text = p.read_text()
    if data.draw(st.booleans()):
        text = text.replace("\n", "\t\n")
    if data.draw(st.booleans()):
        text = text.replace("\n", "\r\n")
    p.write_text(text)
    t2, pts2, rate2, unit = read_qualisys_tsv(p)
    assert unit == "mm" and rate2 == rate and list(pts2) == list(pts)
    np.testing.assert_allclose(t2, t, atol=1e-9)
    for k in pts:
        np.testing.assert_allclose(pts2[k], pts[k], atol=0.6e-7, equal_nan=True)
    assert np.isnan(pts2["RKNM"][lost]).all()


@pytest.mark.parametrize("edit, where, expected", [
    (lambda s: s.replace("MARKER_NAMES\tR_knee\tR_ankle\n", ""), "line 12", "no MARKER_NAMES line in the 11"),
    (lambda s: s.replace("FREQUENCY\t200", "FREQUENCY\tfast"), "line 4", "FREQUENCY: expected the frame rate"),
    (lambda s: s.replace("FREQUENCY\t200\n", ""), "", "no FREQUENCY line"),
    (lambda s: s.replace("DATA_INCLUDED\t3D", "DATA_INCLUDED\t6D"), "line 9", "expected 3D"),
    (lambda s: s.replace("NO_OF_MARKERS\t2", "NO_OF_MARKERS\t3"), "line 3", "expected 2, the number of MARKER_NAMES"),
    (lambda s: s.replace("NO_OF_FRAMES\t3", "NO_OF_FRAMES\t4"), "line 1", "but 3 data rows follow"),
    (lambda s: s.replace("\tR_ankle\n", "\tR_knee\n"), "line 11", "duplicate marker name(s) R_knee"),
    (lambda s: s.replace("R_ankle Y", "R_ankle V"), "line 13", "no column 'R_ankle Y'"),
    (lambda s: s.replace("479.500", "479,500"), "line 15, column R_knee Z", "expected a number, got '479,500'"),
    (lambda s: s.replace("\t80.000\t", "\t80.000\t1\t"), "line 16", "9 columns: expected 8"),
    (lambda s: s.replace("103\t0.510", "102\t0.510"), "line 16, column Frame", "expected increasing frames"),
    (lambda s: s.replace("103\t0.510", "103\t0.610"), "line 16, column Time", "expected (Frame - 1) / FREQUENCY"),
    (lambda s: s.replace("101\t0.500", "\t0.500"), "line 14, column Frame", "empty cell"),
])
def test_qualisys_bad_input_names_file_line_expected(tmp_path, edit, where, expected):
    p = tmp_path / "bad.tsv"
    p.write_text(edit(QTM_TSV))
    with pytest.raises(InputError) as e:
        read_qualisys_tsv(p)
    prob = e.value.problems[0]
    assert prob.file == str(p) and prob.where == where and expected in prob.message, str(e.value)


def test_qualisys_without_column_row_counts_columns(tmp_path):
    """Older QTM: data right after MARKER_NAMES; 3M columns = no Frame/Time, 3M+2 = with; else refused."""
    head = "NO_OF_FRAMES\t2\nNO_OF_MARKERS\t1\nFREQUENCY\t100\nMARKER_NAMES\tA\n"
    p = tmp_path / "old.tsv"
    p.write_text(head + "1.0\t2.0\t3.0\n4.0\t5.0\t6.0\n")
    t, pts, _, _ = read_qualisys_tsv(p)
    np.testing.assert_allclose(t, [0.0, 0.01]) and np.testing.assert_allclose(pts["A"][1], [4e-3, 5e-3, 6e-3])
    p.write_text(head + "7\t0.06\t1.0\t2.0\t3.0\n8\t0.07\t4.0\t5.0\t6.0\n")
    np.testing.assert_allclose(read_qualisys_tsv(p)[0], [0.06, 0.07])
    p.write_text(head + "1.0\t2.0\t3.0\t4.0\n1.0\t2.0\t3.0\t4.0\n")
    with pytest.raises(InputError, match=r"line 5: 4 columns: expected 3 \(X, Y, Z of the 1 MARKER_NAMES\) or 5"):
        read_qualisys_tsv(p)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_qualisys_files_raise_input_error_only(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("qf") / "t.tsv"
    text = _mutate(data, QTM_TSV, "0123456789.-\t\nXYZ AFrameTimenull", 5)
    p.write_text(text)
    try:
        t, pts, _, _ = read_qualisys_tsv(p)
        joints_from_markers(p, t, pts, parse_label_map("hip=R_knee,knee=R_knee+R_ankle,ankle=R_ankle"))
    except InputError as e:
        assert "\n" not in str(e)


def test_trc_and_c3d_markers_with_a_label_map(tmp_path):
    from legtrack.io.c3d import write_c3d
    from legtrack.io.model import Reference
    from legtrack.io.trc import write_trc
    rng = np.random.default_rng(1)
    t = np.arange(5) / 100.0
    p = rng.normal(size=(5, 4, 3))
    write_trc(tmp_path / "a.trc", t, p, names=["Sub:RHJC", "RKNE", "RKNM", "RAJC"], units="mm")
    tt, pts, rate, _ = read_markers(tmp_path / "a.trc")
    ref = joints_from_markers(tmp_path / "a.trc", tt, pts, parse_label_map("hip=RHJC,knee=RKNE+RKNM,ankle=RAJC"))
    np.testing.assert_allclose(ref.points_m[:, 1], (p[:, 1] + p[:, 2]) / 2, atol=1e-6)
    write_c3d(tmp_path / "b.c3d", Reference(t, p[:, :3]), units="mm")
    tt, pts, rate, _ = read_markers(tmp_path / "b.c3d")
    assert rate == pytest.approx(100.0) and set(pts) == {"hip", "knee", "ankle"}
    np.testing.assert_allclose(pts["knee"], p[:, 1], atol=1e-5)
    with pytest.raises(InputError, match="no marker RKNE"):
        joints_from_markers(tmp_path / "b.c3d", tt, pts, parse_label_map("hip=hip,knee=RKNE,ankle=ankle"))


# ---------------------------------------------------------------------------- gyroscope units

def _rotating_sensor(n=2000, rate_hz=100.0):
    """A sensor swinging about its x axis, 1.5 rad amplitude at 0.8 Hz, with gravity along its z at rest:
    times, the exact rate (rad/s), the specific force (m/s^2, no body acceleration) and q_world_sensor."""
    from legtrack.rotations import quat_from_axis_angle, quat_rotate
    t = np.arange(n) / rate_hz
    w = 2 * np.pi * 0.8
    angle = 1.5 * np.sin(w * t)
    gyr = np.column_stack([1.5 * w * np.cos(w * t), np.zeros(n), np.zeros(n)])
    q = quat_from_axis_angle([1.0, 0.0, 0.0], angle)
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    acc = quat_rotate(conj, np.tile([0.0, 0.0, 9.81], (n, 1)))        # world up seen in the sensor frame
    return t, gyr, acc, q


def test_gyro_unit_checks_on_an_analytic_swing():
    """rad/s and deg/s told apart by each check; the orientation residual of the true unit is ~0 and of the
    wrong one rms(w) * (1 - pi/180) (or rms(w) * (180/pi - 1) the other way); no rotation: undecided."""
    from legtrack.io.gyro_units import accelerometer_rotation, check_gyro_unit, orientation_residuals
    t, gyr, acc, q = _rotating_sensor()
    rms = float(np.sqrt(np.mean(np.sum(gyr ** 2, axis=1))))
    r = orientation_residuals(t, gyr, q)
    assert r["rad/s"] < 0.01 * rms and r["deg/s"] == pytest.approx(rms * (1 - np.pi / 180), rel=0.01)
    r = orientation_residuals(t, np.degrees(gyr), q)
    assert r["deg/s"] < 0.01 * rms and r["rad/s"] == pytest.approx(rms * (180 / np.pi - 1), rel=0.01)
    a = accelerometer_rotation(t, gyr, acc)
    assert a["rho"] == pytest.approx(1.0, abs=0.05)
    a = accelerometer_rotation(t, np.degrees(gyr), acc)
    assert a["rho"] == pytest.approx(np.pi / 180, rel=0.05)
    for k, unit in ((1.0, "rad/s"), (180 / np.pi, "deg/s")):
        c = check_gyro_unit(t, gyr * k, acc, q)
        assert (c.unit, c.source, c.conflict) == (unit, "orientation", False)
        c = check_gyro_unit(t, gyr * k, acc)
        assert (c.unit, c.source) == (unit, "accelerometer")
    c = check_gyro_unit(t, gyr * 0.0 + 0.002, np.tile([0.0, 0.0, 9.81], (len(t), 1)))
    assert c.unit is None and "too little rotation" in c.detail
    c = check_gyro_unit(t[:20], np.full((20, 3), 40.0))
    assert (c.unit, c.source) == ("deg/s", "magnitude")
    # the orientation turns with the gyroscope read as rad/s, the accelerometer 57 times slower: a conflict
    from legtrack.rotations import quat_from_axis_angle, quat_rotate
    slow = quat_from_axis_angle([1.0, 0.0, 0.0], np.radians(1.5 * np.sin(2 * np.pi * 0.8 * t)))
    acc_slow = quat_rotate(slow * np.array([1.0, -1.0, -1.0, -1.0]), np.tile([0.0, 0.0, 9.81], (len(t), 1)))
    c = check_gyro_unit(t, gyr, acc_slow, q)
    assert c.conflict and c.unit is None and "disagree" in c.detail


def _xsens_in_deg_s(src: Path, dst: Path, header: str | None = None, column_units: str | None = None) -> None:
    """``src`` with its Gyr columns multiplied by 180/pi (6 decimals), optionally a ``//`` line or units in the
    Gyr column names."""
    lines = src.read_text().splitlines()
    h = next(i for i, ln in enumerate(lines) if not ln.startswith("//"))
    cols = lines[h].split("\t")
    gi = [cols.index(c) for c in ("Gyr_X", "Gyr_Y", "Gyr_Z")]
    for i in range(h + 1, len(lines)):
        cells = lines[i].split("\t")
        for j in gi:
            if cells[j].strip():
                cells[j] = f"{math.degrees(float(cells[j])):.6f}"
        lines[i] = "\t".join(cells)
    if column_units:
        lines[h] = "\t".join(f"{c} ({column_units})" if c.startswith("Gyr_") else c for c in cols)
    if header:
        lines.insert(1, "// " + header)
    dst.write_text("\n".join(lines) + "\n")


def test_xsens_gyroscope_in_deg_s_is_detected_and_converted(xsens_dir, tmp_path):
    """The real 9-axis pair rewritten in deg/s: detected from the on-board orientation, converted, equal to the
    rad/s import within the files' rounding; a header saying rad/s is refused (naming its line); --gyr-unit wins;
    a header or column names saying deg/s are read as such."""
    from legtrack.io.xsens import read_xsens_txt
    names = {"thigh": "MT_012005D6_031-000_00B421AF.txt", "shank": "MT_012005D6_031-000_00B4227B.txt"}
    ref = imus_from_xsens({s: read_xsens_txt(xsens_dir / n) for s, n in names.items()})
    for seg in ref:
        assert ref[seg].summary["gyr_unit"]["unit"] == "rad/s" and ref[seg].summary["gyr_unit"]["check"] == "rad/s"
    for n in names.values():
        _xsens_in_deg_s(xsens_dir / n, tmp_path / n)
    deg = {s: read_xsens_txt(tmp_path / n) for s, n in names.items()}
    got = imus_from_xsens(deg)
    for seg in names:
        u = got[seg].summary["gyr_unit"]
        assert (u["unit"], u["check_source"]) == ("deg/s", "orientation") and "converted" in u["how"]
        np.testing.assert_allclose(got[seg].recording.gyr_rad_s, ref[seg].recording.gyr_rad_s, atol=2e-8)
    forced = imus_from_xsens(deg, gyr_unit="rad/s")
    np.testing.assert_allclose(forced["thigh"].recording.gyr_rad_s, np.degrees(ref["thigh"].recording.gyr_rad_s),
                               atol=1e-6)
    wrong = tmp_path / "wrong_00B421AF.txt"
    _xsens_in_deg_s(xsens_dir / names["thigh"], wrong, header="Gyr unit: rad/s")
    with pytest.raises(InputError) as e:
        imus_from_xsens({"thigh": read_xsens_txt(wrong), "shank": deg["shank"]})
    prob = e.value.problems[0]
    assert prob.file == str(wrong) and prob.where == "line 2" and "stated in rad/s but its values are deg/s" in \
        prob.message and "--gyr-unit" in prob.message
    for kw, where in (({"header": "Angular velocity (Gyr) in deg/s"}, "line 2"),
                      ({"column_units": "deg/s"}, "line 6, column Gyr_X (deg/s)")):
        p = tmp_path / "said_00B421AF.txt"
        _xsens_in_deg_s(xsens_dir / names["thigh"], p, **kw)
        x = read_xsens_txt(p)
        assert x.gyr_unit == "deg/s" and x.columns[x.columns.index("Gyr_X")] == "Gyr_X"
        np.testing.assert_allclose(x.gyr_rad_s, read_xsens_txt(xsens_dir / names["thigh"]).gyr_rad_s, atol=2e-8)
        u = imus_from_xsens({"thigh": x, "shank": deg["shank"]})["thigh"].summary["gyr_unit"]
        assert u["unit"] == "deg/s" and u["how"] == f"stated at {where}, agreeing with the on-board orientation"
    code = main(["import", "xsens", *(str(tmp_path / n) for n in names.values()), "--thigh", "00B421AF",
                 "--shank", "00B4227B", "--out", str(tmp_path / "s"), *LEG])
    assert code == 0
    summary = (tmp_path / "s" / "import_summary.md").read_text()
    assert summary.count("gyroscope in deg/s (detected from the on-board orientation, converted to rad/s)") == 2
    p = tmp_path / "odd_00B421AF.txt"
    _xsens_in_deg_s(xsens_dir / names["thigh"], p, column_units="rpm")
    with pytest.raises(InputError, match=r"line \d+, column Gyr_X \(rpm\): unit 'rpm': expected rad/s or deg/s"):
        read_xsens_txt(p)


def test_simulated_walk_in_deg_s_detected_from_the_accelerometer(simulated, tmp_path):
    """No orientation columns: the simulator's walking written in deg/s is found from the accelerometer,
    written in rad/s it is confirmed; the values read back equal the simulator's."""
    from legtrack.io import read_session
    from legtrack.io.xsens import read_xsens_txt
    s = read_session(simulated("walk", duration_s=8.0, seed=2, render_video=False))
    for unit in ("deg/s", "rad/s"):
        exports = {}
        for seg in ("thigh", "shank"):
            r = s.imu[seg]
            p = tmp_path / f"{unit[:3]}_{seg}.txt"
            write_xsens_txt(p, np.arange(len(r.time_s)), r.acc_m_s2, r.gyr_rad_s, update_rate_hz=100.0,
                            gyr_unit=unit)
            exports[seg] = read_xsens_txt(p)
        got = imus_from_xsens(exports)
        for seg in got:
            u = got[seg].summary["gyr_unit"]
            assert (u["unit"], u["check"], u["check_source"]) == (unit, unit, "accelerometer"), u
            np.testing.assert_allclose(got[seg].recording.gyr_rad_s, s.imu[seg].gyr_rad_s, atol=2e-6)


def test_mapped_csv_whose_unit_contradicts_its_values_is_refused(simulated, tmp_path):
    from legtrack.io import read_session
    r = read_session(simulated("walk", duration_s=8.0, seed=2, render_video=False)).imu["thigh"]
    f = tmp_path / "walk.csv"
    rows = ["t,gx,gy,gz,ax,ay,az"] + [",".join(f"{v:.6f}" for v in (t, *g, *a))
                                      for t, g, a in zip(r.time_s, np.degrees(r.gyr_rad_s), r.acc_m_s2)]
    f.write_text("\n".join(rows) + "\n")
    m = tmp_path / "m.toml"
    body = ('[time]\ncolumn = "t"\n[sensor]\ngyr = {{ columns = ["gx", "gy", "gz"], unit = "{}" }}\n'
            'acc = {{ columns = ["ax", "ay", "az"], unit = "m/s^2" }}\n')
    m.write_text(body.format("rad/s"))
    with pytest.raises(InputError) as e:
        imus_from_csv({"thigh": f, "shank": f}, m)
    prob = e.value.problems[0]
    assert prob.file == str(m) and prob.where == "key sensor.gyr.unit" and "reads as deg/s" in prob.message
    m.write_text(body.format("deg/s"))
    got = imus_from_csv({"thigh": f, "shank": f}, m)["thigh"]
    assert got.summary["gyr_unit"]["check"] == "deg/s"
    np.testing.assert_allclose(got.recording.gyr_rad_s, r.gyr_rad_s, atol=1e-7)


def test_onboard_frame_found_when_the_header_does_not_name_it(xsens_dir, tmp_path):
    """The real 9-axis pair names no coordinate system: its on-board orientation fits the sensors' own gravity
    and field as NWU (within 2 deg), not as ENU (90 deg off in heading); the first-sample guess then agrees with
    the accelerometer + magnetometer orientation within 2 deg; the orientation series is written beside the IMU
    files and read back; a header naming ENU is obeyed."""
    from legtrack.imu.gradient_descent import initial_orientation
    from legtrack.io.session_import import ONBOARD_FILES, read_onboard, write_onboard_csv
    from legtrack.io.xsens import onboard_frame_errors_deg, read_xsens_txt
    x = read_xsens_txt(xsens_dir / "MT_012005D6_031-000_00B421AF.txt")
    assert not x.coordinate_system_stated
    err = onboard_frame_errors_deg(x)
    assert max(err["NWU"]) < 2.0 and err["ENU"][1] > 85 and err["NED"][0] > 175
    imp = imus_from_xsens({"thigh": x, "shank": read_xsens_txt(xsens_dir / "MT_012005D6_031-000_00B4227B.txt")})
    for seg, r in imp.items():
        assert r.summary["onboard_frame"]["name"] == "NWU"
        rec = r.recording
        q_mag = initial_orientation(rec.acc_m_s2[:50].mean(0), rec.mag_uT[:50].mean(0), [20.0, 0.0, 44.0])
        assert np.degrees(quat_angle_rad(q_mag, r.q_world_sensor_first)) < 2.0
        assert r.q_world_sensor_onboard.shape == (len(rec.time_s), 4)
        (tmp_path / "imu").mkdir(exist_ok=True)
        write_onboard_csv(tmp_path / ONBOARD_FILES[seg], rec.time_s, r.q_world_sensor_onboard)
        t, q = read_onboard(tmp_path, seg)
        np.testing.assert_allclose(t, rec.time_s) and np.testing.assert_allclose(q, r.q_world_sensor_onboard, atol=1e-8)
    p = tmp_path / "named_00B421AF.txt"
    lines = (xsens_dir / "MT_012005D6_031-000_00B421AF.txt").read_text().splitlines()
    p.write_text("\n".join(lines[:1] + ["// Coordinate system: ENU"] + lines[1:]) + "\n")
    named = imus_from_xsens({"thigh": read_xsens_txt(p), "shank": read_xsens_txt(p)})["thigh"]
    assert named.summary["onboard_frame"] == {"name": "ENU", "how": "stated in the header"}
    bad = tmp_path / ONBOARD_FILES["thigh"]
    bad.write_text("time_s,qw,qx,qy,qz\n0,1,0,0,0\n0.01,2,0,0,0\n")
    with pytest.raises(InputError, match=r"thigh_onboard.csv: line 3: quaternion norm 2: expected 1"):
        read_onboard(tmp_path, "thigh")


# ---------------------------------------------------------------------------- the command

def test_import_xsens_pair_writes_a_valid_session(xsens_dir, tmp_path, capsys):
    out = tmp_path / "s"
    code = main(["import", "xsens", str(xsens_dir / "MT_012005D6_031-000_00B421AF.txt"),
                 str(xsens_dir / "MT_012005D6_031-000_00B4227B.txt"), "--thigh", "00B421AF", "--shank", "_00b4227b",
                 "--out", str(out), *LEG])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "3369 samples, 100.00 Hz" in text and "valid" in text
    s = json.loads((out / "import_summary.json").read_text())
    assert s["imu"]["thigh"]["samples"] == 3369 and s["validate"] == []
    assert 40 < s["imu"]["thigh"]["field_median_uT"] < 50     # normalised ~0.94 x 48.3 uT
    assert not validate_session(out).problems
    r = subprocess.run([sys.executable, str(xsens_dir.parents[1] / "tools" / "spec_check.py"), str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout
    assert not list(tmp_path.glob(".s.import-*"))


def test_import_errors_leave_nothing_behind(xsens_dir, tmp_path, capsys):
    out = tmp_path / "s"
    files = [str(xsens_dir / "MT_012005D6_031-000_00B421AF.txt"), str(xsens_dir / "MT_012005D6_031-000_00B4227B.txt")]
    base = ["import", "xsens", *files, "--thigh", "00B421AF", "--shank", "00B4227B", "--out", str(out)]
    assert main(base + LEG[:2]) == 2                                 # lengths missing
    assert "key subject.thigh_length_m" in capsys.readouterr().err
    ref = tmp_path / "r.csv"
    write_nexus_csv(ref, np.arange(3) / 100.0, {"RHJC": np.zeros((3, 3))}, rate_hz=100.0)
    assert main(base + LEG + ["--reference", str(ref), "--labels", "hip=RHJC,knee=RKJC,ankle=RAJC",
                              "--reference-up", "z"]) == 2
    assert "no marker RAJC, RKJC" in capsys.readouterr().err
    assert main(base + LEG + ["--reference", str(ref)]) == 2
    assert "--reference-up" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.glob(".s.*"))
    assert main(base + LEG) == 0
    assert main(base + LEG) == 2 and "--force" in capsys.readouterr().err
    assert main(base + LEG + ["--force"]) == 0


def test_opensense_mapping_names_the_files(xsens_dir, tmp_path, capsys):
    code = main(["import", "xsens", "--opensense-mapping", str(xsens_dir / "myIMUMappings.xml"),
                 "--out", str(tmp_path / "s"), *LEG])
    err = capsys.readouterr().err
    assert code == 2 and "MT_012005D6_009-001_00B4227C.txt" in err and "no gyroscope columns" in err


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 40), delim=st.sampled_from([",", ";", "\t"]), t_unit=st.sampled_from(["s", "ms", "us"]),
       gyr_unit=st.sampled_from(["rad/s", "deg/s"]), acc_unit=st.sampled_from(["m/s^2", "g"]),
       mag_unit=st.sampled_from(["uT", "nT", "gauss"]), data=st.data())
def test_mapped_csv_round_trip(tmp_path_factory, n, delim, t_unit, gyr_unit, acc_unit, mag_unit, data):
    from legtrack.io.imu_import import ACC_UNITS, GYR_UNITS, MAG_UNITS, TIME_UNITS
    rng = np.random.default_rng(n)
    t = np.cumsum(rng.uniform(0.001, 0.05, n))
    si = {"gyr": rng.normal(size=(n, 3)), "acc": rng.normal(size=(n, 3)) * 10, "mag": rng.normal(size=(n, 3)) * 40}
    scale = {"gyr": GYR_UNITS[gyr_unit], "acc": ACC_UNITS[acc_unit], "mag": MAG_UNITS[mag_unit]}
    order = data.draw(st.permutations(list(range(10))))       # file column of t, gyr xyz, acc xyz, mag xyz
    raw = np.column_stack([t / TIME_UNITS[t_unit]] + [si[q] / scale[q] for q in ("gyr", "acc", "mag")])
    d = tmp_path_factory.mktemp("mc")
    names = [f"c{k}" for k in range(10)]
    file_cols = np.empty((n, 10))
    file_cols[:, order] = raw
    (d / "d.csv").write_text(delim.join(names) + "\n" + "\n".join(delim.join(repr(float(v)) for v in row)
                                                                     for row in file_cols) + "\n")
    cols = lambda a, b: "[" + ", ".join(f'"c{order[k]}"' for k in range(a, b)) + "]"  # noqa: E731
    (d / "m.toml").write_text(
        f'delimiter = "{delim}"\n[time]\ncolumn = "c{order[0]}"\nunit = "{t_unit}"\n[sensor]\n'
        f'gyr = {{ columns = {cols(1, 4)}, unit = "{gyr_unit}" }}\nacc = {{ columns = {cols(4, 7)}, unit = "{acc_unit}" }}\n'
        f'mag = {{ columns = {cols(7, 10)}, unit = "{mag_unit}" }}\n'.replace('"\t"', '"\\t"'))
    r = imus_from_csv({"thigh": d / "d.csv", "shank": d / "d.csv"}, d / "m.toml")["thigh"].recording
    np.testing.assert_allclose(r.time_s, t - t[0], atol=1e-9)
    np.testing.assert_allclose(r.gyr_rad_s, si["gyr"], rtol=1e-12)
    np.testing.assert_allclose(r.acc_m_s2, si["acc"], rtol=1e-12)
    np.testing.assert_allclose(r.mag_uT, si["mag"], rtol=1e-12)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzzed_mapped_csv_raise_input_error_only(tmp_path_factory, data):
    d = tmp_path_factory.mktemp("mf")
    (d / "m.toml").write_text('[time]\ncolumn = 1\nunit = "ms"\n[sensor]\ngyr = { columns = [2, 3, 4], unit = "deg/s" }\n'
                              'acc = { columns = [5, 6, 7], unit = "g" }\n')
    text = _mutate(data, "t,a,b,c,d,e,f\n0,1,2,3,4,5,6\n10,1,2,3,4,5,6\n20,1,2,3,4,5,6\n", "0123456789.-e,;\nNa x", 5)
    (d / "d.csv").write_text(text)
    try:
        imus_from_csv({"thigh": d / "d.csv", "shank": d / "d.csv"}, d / "m.toml")
    except InputError as e:
        assert "\n" not in str(e)


def _trc_y_up(tmp_path, t):
    """A TRC in mm, OpenSim's y up, the knee as the mean of two markers."""
    from legtrack.io.trc import write_trc
    hip, knee, ankle = np.array([0.1, 0.9, 0.2]), np.array([0.1, 0.48, 0.2]), np.array([0.1, 0.05, 0.2])
    side = np.array([0.0, 0.0, 0.05])                          # OpenSim z: to the right
    pts = np.stack([np.tile(p, (len(t), 1)) for p in (hip, knee + side, knee - side, ankle)], axis=1)
    write_trc(tmp_path / "trial.trc", t, pts, names=["RHJC", "RKNE", "RKNM", "RAJC"], units="mm")
    return tmp_path / "trial.trc", "hip=RHJC,knee=RKNE+RKNM,ankle=RAJC", "y", "(TRC)"


def _qualisys_z_up(tmp_path, t):
    """A QTM TSV in mm, z up, with the ankle marker lost at sample 50."""
    hip, knee, ankle = np.array([0.1, 0.2, 0.9]), np.array([0.1, 0.2, 0.48]), np.array([0.1, 0.2, 0.05])
    pts = {n: np.tile(p, (len(t), 1)) for n, p in (("RHJC", hip), ("RKJC", knee), ("RAJC", ankle))}
    pts["RAJC"][50] = np.nan
    write_qualisys_tsv(tmp_path / "trial.tsv", t, pts, rate_hz=100.0)
    return tmp_path / "trial.tsv", "hip=RHJC,knee=RKJC,ankle=RAJC", "z", "(Qualisys TSV)"


@pytest.mark.parametrize("make", [_trc_y_up, _qualisys_z_up])
def test_import_with_a_lab_reference(xsens_dir, tmp_path, capsys, make):
    """The xsens files found by --prefix with a reference (TRC y up, Qualisys z up): the summary names the
    format and the up axis; in the world the thigh and shank point down by their lengths; a lost marker is a
    lost joint in that sample only."""
    from legtrack.io import read_session
    t = np.arange(200) / 100.0
    ref, labels, up, fmt = make(tmp_path, t)
    out = tmp_path / "s"
    code = main(["import", "xsens", "--prefix", str(xsens_dir / "MT_012005D6_031-000"), "--thigh", "00B421AF",
                 "--shank", "00B4227B", "--out", str(out), *LEG, "--reference", str(ref), "--labels", labels,
                 "--reference-up", up])
    text = capsys.readouterr().out
    assert code == 0, text
    assert fmt in text and f"up axis {up}" in text
    s = read_session(out)
    w = s.reference.to_world(s.config.reference)[0]          # NED world: z down
    np.testing.assert_allclose(w[0] - w[1], [0.0, 0.0, -0.42], atol=1e-9)
    np.testing.assert_allclose(w[1] - w[2], [0.0, 0.0, -0.43], atol=1e-9)
    lost = ~np.isfinite(s.reference.points_m).all(axis=2)
    assert lost.sum() == (1 if up == "z" else 0) and (up != "z" or lost[50, 2])


@pytest.mark.parametrize("template", ["imu = 3\n", "[imu]\nthigh = \"x\"\n", "camera = []\n", "reference = 1\n",
                                      "[subject]\nside = 3\n", "not toml ["])
def test_bad_templates_are_input_errors(xsens_dir, tmp_path, capsys, template):
    (tmp_path / "t.toml").write_text(template)
    code = main(["import", "xsens", "--prefix", str(xsens_dir / "MT_012005D6_031-000"), "--thigh", "00B421AF",
                 "--shank", "00B4227B", "--out", str(tmp_path / "s"), "--template", str(tmp_path / "t.toml"),
                 "--thigh-length", "0.4", "--shank-length", "0.4", "--thigh-knee=-0.2,0,0", "--shank-knee", "0.2,0,0"])
    err = capsys.readouterr().err
    assert code == 2 and "internal error" not in err and err.count("\n") == 1, err
    assert not (tmp_path / "s").exists()


def test_import_csv_command_on_the_apdm_export(shared_dir, tmp_path, capsys):
    f = str(shared_dir / "data" / "xsens" / "apdm_format7.csv")
    out = tmp_path / "s"
    code = main(["import", "csv", "--mapping", str(ROOT / "examples" / "apdm_format7.toml"), "--thigh", f,
                 "--shank", f, "--out", str(out), *LEG, "--field-ut", "50", "--dip-deg", "60"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "128.00 Hz (mapping apdm_format7.toml)" in text and "legtrack validate: valid" in text
    from legtrack.io import read_session_config
    np.testing.assert_allclose(read_session_config(out).world.magnetic_field_uT,
                               [50 * math.cos(math.radians(60)), 0.0, 50 * math.sin(math.radians(60))])
