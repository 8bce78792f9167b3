"""The evaluation split by what the camera saw: known offsets inside and outside a flagged stretch."""
from __future__ import annotations

import json

import numpy as np
import pytest

from legtrack.evaluation import evaluate
from legtrack.evaluation.camera_split import camera_less_stretches, camera_rows, has_camera_at
from legtrack.fusion.faults import FLAG_NAMES
from legtrack.io.csvio import write_numeric_csv
from legtrack.io.results import read_flags_csv, write_joints_csv

from test_evaluation import leg_motion, make_session

SPEED_M_S = 1.0
GAP_S = (2.0, 4.0)          # the stretch without the camera
IN_VIEW_M, OUT_M = 0.01, 0.05


def walking(t):
    """The leg of :func:`leg_motion` carried north at SPEED_M_S after 1 s."""
    p, _, _ = leg_motion(t)
    p = p.copy()
    p[:, :, 0] += (SPEED_M_S * np.clip(t - 1.0, 0.0, None))[:, None]
    return p


def write_flags(path, t, camera_less):
    n = len(t)
    cols = [t, np.zeros(n)] + [np.zeros(n)] * len(FLAG_NAMES) + [np.where(camera_less, 1, 0), camera_less,
                                                                  np.zeros(n)]
    write_numeric_csv(path, ("time_s", "flags") + FLAG_NAMES + ("hip_method", "camera_less", "camera_disagree"),
                      np.column_stack(cols).astype(float), int_columns=tuple(range(1, len(cols))))


@pytest.fixture
def folders(tmp_path):
    t_ref = np.arange(0, 6.0 + 1e-9, 0.01)
    sess = make_session(tmp_path / "sess", t_ref, walking(t_ref))
    res = tmp_path / "res"
    res.mkdir()
    t = np.arange(0.005, 5.9, 0.01)
    p_true = walking(t)
    gap = (t >= GAP_S[0]) & (t <= GAP_S[1])
    # fusion: 1 cm north with the camera, 5 cm north without (the hip and the chain with it)
    off = np.where(gap, OUT_M, IN_VIEW_M)
    p_f = p_true.copy()
    p_f[:, :, 0] += off[:, None]
    write_joints_csv(res / "joints_fusion.csv", t, p_f)
    write_flags(res / "fusion_flags_fusion.csv", t, gap)
    # camera: exact where it sees, nothing in the gap
    p_c = p_true.copy()
    p_c[gap] = np.nan
    write_joints_csv(res / "joints_camera.csv", t, p_c)
    return sess, res, t, gap


def test_rmse_with_and_without_the_camera(folders):
    sess, res, t, gap = folders
    r = evaluate(sess, res)
    sp = r.camera_split
    assert sp["source"].startswith("fusion_flags_fusion.csv")
    for part in ("all", "moving"):
        w = sp["position"][part]["with_camera"]["fusion"]
        wo = sp["position"][part]["without_camera"]["fusion"]
        for j in ("hip", "knee", "ankle"):
            assert w["joints"][j]["norm"] == pytest.approx(100 * IN_VIEW_M, abs=1e-3)
            assert wo["joints"][j]["norm"] == pytest.approx(100 * OUT_M, abs=1e-3)
            assert wo["joints"][j]["n"] == int(gap.sum())
        assert w["overall"]["norm"] == pytest.approx(100 * IN_VIEW_M, abs=1e-3)
        # the camera has no estimate without the camera
        assert sp["position"][part]["without_camera"]["camera"]["joints"]["knee"]["n"] == 0
    # the whole-trial figure is unchanged: the RMS of both
    n_in, n_out = int((~gap).sum()), int(gap.sum())
    whole = np.sqrt((n_in * IN_VIEW_M ** 2 + n_out * OUT_M ** 2) / (n_in + n_out)) * 100
    assert r.position["all"]["fusion"]["joints"]["knee"]["norm"] == pytest.approx(whole, abs=1e-3)


def test_stretch_duration_distance_and_drift(folders):
    sess, res, t, gap = folders
    r = evaluate(sess, res)
    st = r.camera_split["stretches"]
    assert len(st) == 1
    s = st[0]
    assert s["start_s"] == pytest.approx(t[gap][0]) and s["end_s"] == pytest.approx(t[gap][-1])
    assert s["duration_s"] == pytest.approx(t[gap][-1] - t[gap][0])
    assert s["distance_m"] == pytest.approx(SPEED_M_S * s["duration_s"], rel=1e-6)
    d = s["drift"]["fusion"]
    assert d["end_m"] == pytest.approx(OUT_M, abs=1e-6) and d["max_m"] == pytest.approx(OUT_M, abs=1e-6)
    assert d["end_percent"] == pytest.approx(100 * OUT_M / s["distance_m"], rel=1e-6)
    assert "camera" not in s["drift"]          # no camera estimate inside the stretch
    assert r.camera_split["without_camera_s"] == pytest.approx(s["duration_s"])
    paths = r.write(res)
    doc = json.loads(paths["json"].read_text())
    assert doc["camera_split"]["stretches"][0]["drift"]["fusion"]["end_m"] == pytest.approx(OUT_M, abs=1e-6)
    assert doc["position"]["all"]["fusion"]["joints"]["hip"]["n"] == len(t)   # the old keys stay
    md = paths["md"].read_text()
    assert "## With and without the camera" in md and "5.00 (" in md and "1.00 (" in md
    from legtrack.report.html import markdown_to_html
    page = markdown_to_html(md, shift=1)                    # what report.html embeds
    assert "With and without the camera" in page and "<table" in page and "hip drift at the end" in page


def test_without_fusion_flags_the_camera_mode_says_which_rows(folders):
    sess, res, t, gap = folders
    (res / "fusion_flags_fusion.csv").unlink()
    rows = camera_rows(res)
    assert rows[2].startswith("joints_camera.csv")
    # a camera frame within 0.1 s supports a row: the gap's first and last 0.1 s count as with the camera
    t_seen = t[~gap]
    dist = np.min(np.abs(t[:, None] - t_seen[None, :]), axis=1)
    inner = gap & (dist > 0.1)
    clear = np.abs(dist - 0.1) > 1e-6             # rows exactly 0.1 s away: either, by rounding
    assert 0 < inner.sum() < gap.sum()
    np.testing.assert_array_equal(rows[1][clear], ~inner[clear])
    inner = ~rows[1]
    r = evaluate(sess, res)
    wo = r.camera_split["position"]["all"]["without_camera"]["fusion"]["joints"]["hip"]
    assert wo["norm"] == pytest.approx(100 * OUT_M, abs=1e-3) and wo["n"] == int(inner.sum())


def test_no_split_without_flags_or_camera(folders):
    sess, res, t, gap = folders
    (res / "fusion_flags_fusion.csv").unlink()
    (res / "joints_camera.csv").unlink()
    r = evaluate(sess, res)
    assert r.camera_split == {}
    assert "With and without the camera" not in r.to_markdown()


def test_nearest_row_and_short_stretches():
    rows = (np.array([0.0, 0.1, 0.2, 0.3]), np.array([True, False, False, True]), "x")
    np.testing.assert_array_equal(has_camera_at([0.04, 0.06, 0.29, 0.6], rows), [True, False, True, False])
    # a stretch shorter than min_gap_s (0.3 s) is no stretch; one in place gets no percentage
    t = np.arange(0, 3.0, 0.01)
    has = ~((t > 0.5) & (t < 0.7)) & ~((t > 1.0) & (t < 2.0))
    href = np.zeros((len(t), 3))
    st = camera_less_stretches((t, has, ""), t, href, {"fusion": (t, href + [0.02, 0.0, 0.0])})
    assert len(st) == 1 and st[0]["distance_m"] == 0.0
    assert st[0]["drift"]["fusion"]["end_m"] == pytest.approx(0.02)
    assert np.isnan(st[0]["drift"]["fusion"]["end_percent"])


def test_read_flags_csv_refuses_other_files(tmp_path):
    from legtrack.errors import InputError
    p = tmp_path / "x.csv"
    p.write_text("time_s,hip_x_m\n0,1\n")
    with pytest.raises(InputError, match="time_s,flags"):
        read_flags_csv(p)
