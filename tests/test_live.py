"""Live tracking: the live rows equal the offline filter's (replay and LSL paths), stalls,
the appended CSV, the view, the CLI's errors."""
from __future__ import annotations

import threading
import time
import warnings

import numpy as np
import pytest

from legtrack.camera import CameraParams, track_camera
from legtrack.fusion import run_fusion
from legtrack.io import read_session
from legtrack.live import ROW_FLAGS, live_params
from legtrack.live.outputs import LIVE_COLUMNS, LiveCsvWriter, read_live_csv, row_values
from legtrack.live.runner import LiveOptions, run_live
from legtrack.live.sources import Clock, SessionImuReplay, VideoFileSource, lsl_available
from legtrack.live.timing import Latency
from legtrack.pipeline import _fusion_params

SESSION = dict(scenario="walk", duration_s=6.0, realism="lab", seed=1, static_s=1.5)


@pytest.fixture(scope="module")
def session_dir(simulated):
    return simulated(**SESSION)


@pytest.fixture(scope="module")
def offline(session_dir):
    """The offline filter-only output (no smoother, no joint refinement, the causal camera) of ``track``'s inputs,
    with the NumPy reference filter and the numba kernel."""
    session = read_session(session_dir)
    cam = track_camera(session, CameraParams(smooth_depth=False)).to_camera_joints()   # live: causal
    params = live_params(_fusion_params("default"), "fusion")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = run_fusion(session, cam, mode="fusion", params=params, backend="numpy")
        fast = run_fusion(session, cam, mode="fusion", params=params, backend="numba")
    return session, cam, ref, fast


def _run(session_dir, session, imu, tmp_path, clock, **kw):
    camera = VideoFileSource(session.video_path, clock, session.frame_times_s, size_wh=(640, 480))
    got = []
    summary = run_live(session.config, imu, camera, clock, tmp_path, LiveOptions(status_every_s=0.0, **kw),
                       console=lambda line: None, on_rows=got.extend)
    return got, summary


def _compare(rows, ref, fast, backend="numba"):
    """The live rows against the offline filter: to 1e-12 against the same backend's, to
    1e-9 against the other's."""
    if backend == "numba":
        ref, fast = fast, ref
    t = np.array([r.time_s for r in rows])
    assert np.all(np.diff(t) > 0)
    idx = np.searchsorted(ref.time_s, t)
    assert np.array_equal(ref.time_s[idx], t)
    assert len(rows) == len(ref.time_s)                 # every offline row, once
    p = np.array([r.p_world_joints_m for r in rows])
    assert np.all(np.isfinite(p))
    np.testing.assert_allclose(p, ref.p_world_joints_m[idx], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array([r.x for r in rows]), ref.x[idx], rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.array([r.q_world_shank for r in rows]), ref.q_world_shank[idx], rtol=0, atol=1e-12)
    np.testing.assert_allclose(p, fast.p_world_joints_m[idx], rtol=0, atol=1e-9)   # the other backend


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_live_replay_equals_offline_filter(session_dir, offline, tmp_path, backend):
    """A session folder replayed through the live loop (camera tracked frame by frame in
    the loop, every source waited for): the rows are the offline filter's (either backend),
    and joints_live.csv holds them to its 9 digits."""
    session, _, ref, fast = offline
    clock = Clock(speed=np.inf)
    rows, summary = _run(session_dir, session, SessionImuReplay(session, clock), tmp_path, clock, backend=backend)
    _compare(rows, ref, fast, backend)
    a = read_live_csv(tmp_path / "joints_live.csv")
    np.testing.assert_allclose(a[:, 1:10].reshape(-1, 3, 3), ref.p_world_joints_m, rtol=0, atol=2e-8)
    assert summary["counts"]["rows"] == len(ref.time_s)
    assert summary["counts"]["camera_frames"] == len(session.frame_times_s)
    assert (tmp_path / "live.json").is_file()


def test_live_lsl_equals_offline_filter(session_dir, offline, tmp_path):
    """The same session sent through two LSL streams (one per IMU, the samples stamped
    with their session times) and read back by the LSL source."""
    ok, why = lsl_available()
    if not ok:
        pytest.skip(f"the LSL path is not tested here: {why}")
    import pylsl

    from legtrack.live.sources import LslImuSource
    session, _, ref, fast = offline
    tag = f"legtrack-test-{time.monotonic_ns()}"
    outlets = []
    for seg in ("thigh", "shank"):
        info = pylsl.StreamInfo(f"{tag}-{seg}", "IMU", 9, 100.0, pylsl.cf_double64, f"{tag}-{seg}")
        outlets.append(pylsl.StreamOutlet(info, chunk_size=1, max_buffered=60))
    src = LslImuSource([f"{tag}-thigh", f"{tag}-shank"], timeout_s=10.0, processing_flags=0, idle_end_s=3.0)

    def send():
        time.sleep(0.3)
        for k, seg in enumerate(("thigh", "shank")):
            r = session.imu[seg]
            for i in range(r.time_s.shape[0]):
                outlets[k].push_sample(np.concatenate([r.gyr_rad_s[i], r.acc_m_s2[i], r.mag_uT[i]]).tolist(),
                                       float(r.time_s[i]))

    th = threading.Thread(target=send, daemon=True)
    th.start()
    clock = Clock(speed=np.inf)
    rows, _ = _run(session_dir, session, src, tmp_path, clock)
    th.join()
    _compare(rows, ref, fast)


class _StepClock(Clock):
    """A stream clock that advances by ``step_s`` at every reading (deterministic real time)."""

    def __init__(self, t0_s, step_s):
        super().__init__(t0_s, 1.0)
        self.t, self.step_s = t0_s, step_s

    def now(self):
        self.t += self.step_s
        return self.t


def test_stalled_imu_is_predicted_flagged_and_resumed(session_dir, offline, tmp_path):
    """The thigh IMU stalls for 0.6 s (its samples arrive in a burst when it comes back),
    the shank disconnects for 0.5 s: the console says so, rows are predicted and flagged
    through the thigh's stall, and the filter is back on the offline angles afterwards."""
    session, _, ref, _ = offline
    clock = _StepClock(0.0, 0.002)
    imu = SessionImuReplay(session, clock, stalls=[("thigh", 2.0, 2.6, "hold"), ("shank", 3.5, 4.0, "drop")])
    lines = []
    rows = []
    summary = run_live(session.config, imu, None, clock, tmp_path,
                       LiveOptions(mode="imu", status_every_s=0.0), console=lines.append, on_rows=rows.extend)
    text = "\n".join(lines)
    assert "thigh IMU: no data" in text and "thigh IMU: data again" in text
    assert "shank IMU: no data" in text and "shank IMU: data again" in text
    t = np.array([r.time_s for r in rows])
    fl = np.array([r.flags for r in rows])
    assert np.all(np.diff(t) > 0)
    pred = (fl & ROW_FLAGS["predicted"]) != 0
    assert pred.sum() >= 5 and np.all((t[pred] > 2.0) & (t[pred] < 2.8))
    assert np.any((fl & ROW_FLAGS["shank_stalled"]) != 0)
    assert summary["late_samples"]["thigh"] > 0
    assert np.all(np.isfinite(np.array([r.angles_deg for r in rows])))
    # after both stalls, the knee angle is back on the offline (uninterrupted) filter's
    from legtrack.kinematics.angles import angles_from_orientations
    off = angles_from_orientations(ref.q_world_thigh, ref.q_world_shank)
    late = t > 5.0
    idx = np.searchsorted(ref.time_s, t[late])
    knee_live = np.array([r.angles_deg[1] for r in rows])[late]
    err = np.abs(knee_live - off[idx, 1])
    assert np.median(err) < 3.0, np.median(err)
    csv = read_live_csv(tmp_path / "joints_live.csv")
    assert csv.shape[0] == len(rows)


def test_numba_backend_equals_numpy_through_a_gap_reset(offline):
    """The thigh IMU silent for 1.3 s (longer than ``imu_gap_reset_s``): both backends of
    LiveFusion re-initialise the thigh at its first sample after the gap (the same health
    log) and give the same rows, before and after it."""
    from legtrack.fusion import FusionGeometry
    from legtrack.fusion.layout import H_GAP
    from legtrack.live import LiveFusion
    session, _, _, _ = offline
    params = live_params(_fusion_params("default"), "imu")
    geo = FusionGeometry.from_session(session)
    engines = {b: LiveFusion(params, geo, session.config.imus, mode="imu", backend=b) for b in ("numpy", "numba")}
    ev = sorted((t, k, i) for k, seg in enumerate(("thigh", "shank")) for i, t in enumerate(session.imu[seg].time_s)
                if not (k == 0 and 2.0 < t < 3.3))
    rows = {b: [] for b in engines}
    for t, k, i in ev:
        r = session.imu[("thigh", "shank")[k]]
        for b, eng in engines.items():
            eng.push_imu(k, r.time_s[i], r.gyr_rad_s[i], r.acc_m_s2[i], r.mag_uT[i])
            rows[b] += eng.poll()
    for b, eng in engines.items():
        eng.end()
        rows[b] += eng.poll()
    a, b = rows["numpy"], rows["numba"]
    assert len(a) == len(b) > 400
    np.testing.assert_array_equal([r.time_s for r in a], [r.time_s for r in b])
    np.testing.assert_allclose(np.array([r.x for r in b]), np.array([r.x for r in a]), rtol=0, atol=1e-9)
    logs = {k: [(round(t, 9), s, f) for t, s, f in e.ekf.health_monitor.log] for k, e in engines.items()}
    assert logs["numba"] == logs["numpy"]
    assert any(s == 0 and f & H_GAP and 3.3 <= t < 3.32 for t, s, f in logs["numba"])


def test_live_fusion_rejects_an_unknown_backend(offline):
    from legtrack.fusion import FusionGeometry
    from legtrack.live import LiveFusion
    session = offline[0]
    with pytest.raises(ValueError, match="backend"):
        LiveFusion(live_params(_fusion_params("default"), "imu"), FusionGeometry.from_session(session), mode="imu",
                   backend="cuda")


def test_joints_live_csv_valid_to_last_complete_row(tmp_path):
    """Rows are on disk while the writer is open (flushed), and a partial last line (a
    crash in mid-write) is dropped by the reader."""
    from legtrack.live.engine import LiveRow
    rows = [LiveRow(0.01 * k, np.full((3, 3), 0.1 * k), np.array([1.0, 0, 0, 0]), np.array([1.0, 0, 0, 0]),
                    np.array([k, 2.0 * k]), k % 3, np.zeros(20)) for k in range(5)]
    w = LiveCsvWriter(tmp_path / "joints_live.csv", flush_s=0.0)
    w.write(rows)
    a = read_live_csv(tmp_path / "joints_live.csv")          # read while open: flushed
    np.testing.assert_allclose(a, row_values(rows))
    w.close()
    with open(tmp_path / "joints_live.csv", "a") as f:
        f.write("0.05,0.5,0.5")
    a = read_live_csv(tmp_path / "joints_live.csv")
    assert a.shape == (5, len(LIVE_COLUMNS))
    assert a[-1, -1] == 4 % 3


def test_latency_quantiles_match_numpy():
    rng = np.random.default_rng(3)
    d = rng.lognormal(np.log(2e-4), 0.8, 20000)
    lat = Latency()
    for v in d:
        lat.add(float(v))
    for q in (0.5, 0.99):
        assert abs(lat.quantile(q) / np.quantile(d, q) - 1) < 0.04
    assert lat.summary()["n"] == 20000


def test_view_draws_markers_leg_and_plot(session_dir, offline):
    from legtrack.io.video import read_first_frame
    from legtrack.live.view import LiveView
    session, cam, ref, _ = offline
    view = LiveView(session.config.camera, window_s=2.0)
    from legtrack.live.engine import LiveRow
    rows = [LiveRow(float(t), ref.p_world_joints_m[i], ref.q_world_thigh[i], ref.q_world_shank[i],
                    np.array([10.0 * np.sin(t), 40.0 * np.sin(t) ** 2]), 0, ref.x[i])
            for i, t in enumerate(ref.time_s[:300])]
    view.add_rows(rows)
    assert view.hist[-1][0] - view.hist[0][0] <= 2.0
    frame = read_first_frame(session.video_path)
    pic = view.compose(frame, None, 1.0, 0)
    assert pic.shape == (frame.shape[0] + 160, frame.shape[1], 3)
    assert np.count_nonzero(pic[frame.shape[0]:]) > 200          # the curves
    assert np.count_nonzero(np.any(pic[:frame.shape[0]] != frame, axis=2)) > 50   # markers, leg, text


def test_cli_live_errors(session_dir, tmp_path, capsys):
    from legtrack.cli.main import main
    assert main(["live", str(session_dir), "--imu", str(session_dir), "--out", str(tmp_path / "o"),
                 "--speed", "fast"]) == 2
    err = capsys.readouterr().err
    assert "--speed" in err and "Traceback" not in err
    assert main(["live", str(tmp_path / "nowhere"), "--imu", str(session_dir), "--out", str(tmp_path / "o")]) != 0
    err = capsys.readouterr().err
    assert "nowhere" in err and "Traceback" not in err
    assert main(["live", str(session_dir), "--imu", "lsl:no-such-stream-xyz", "--out", str(tmp_path / "o")]) != 0


def test_cli_live_replay_writes_rows(session_dir, offline, tmp_path):
    """``legtrack live`` end to end, IMU-only, as fast as possible."""
    from legtrack.cli.main import main
    session, _, ref, _ = offline
    assert main(["live", str(session_dir), "--imu", str(session_dir), "--out", str(tmp_path), "--speed", "max",
                 "--quiet"]) == 0
    a = read_live_csv(tmp_path / "joints_live.csv")
    assert a.shape[0] == len(ref.time_s)
    assert np.all(np.isnan(a[:, 1:10]))                   # no camera: no hip
    assert np.all(np.isfinite(a[:, 10:12]))


def test_lsl_outlet_publishes_rows():
    """``--lsl-out``: every row as one sample of the channels after ``time_s``, stamped with its time."""
    ok, why = lsl_available()
    if not ok:
        pytest.skip(f"the LSL outlet is not tested here: {why}")
    import pylsl

    from legtrack.live.engine import LiveRow
    from legtrack.live.outputs import LSL_OUT_CHANNELS, LslOutlet
    name = f"legtrack-test-out-{time.monotonic_ns()}"
    out = LslOutlet(name)
    info = pylsl.resolve_byprop("name", name, 1, 10.0)[0]
    assert info.channel_count() == len(LSL_OUT_CHANNELS) == len(LIVE_COLUMNS) - 1
    inlet = pylsl.StreamInlet(info, processing_flags=0)
    inlet.open_stream(timeout=10.0)
    time.sleep(0.5)
    rows = [LiveRow(100.0 + 0.01 * k, np.full((3, 3), 0.1 * k), np.array([1.0, 0, 0, 0]), np.array([0.0, 1, 0, 0]),
                    np.array([k, 2.0 * k]), k, np.zeros(20)) for k in range(20)]
    out.push(rows)
    got, stamps = [], []
    t_end = time.monotonic() + 10.0
    while len(got) < 20 and time.monotonic() < t_end:
        c, ts = inlet.pull_chunk(timeout=0.5)
        got += c
        stamps += ts
    np.testing.assert_allclose(np.array(got), row_values(rows)[:, 1:])
    np.testing.assert_allclose(stamps, [r.time_s for r in rows])


def test_rows_wait_one_second_at_most_for_the_first_camera_hip(offline):
    """A camera that sees no marker for the first 2.5 s: the rows are written without a hip
    (flag ``no_hip``) once they are 1 s older than the newest, then with the hip."""
    from legtrack.fusion import FusionGeometry
    from legtrack.live import LiveFusion
    session, cam, _, _ = offline
    eng = LiveFusion(live_params(_fusion_params("default"), "fusion"), FusionGeometry.from_session(session),
                     session.config.imus)
    ev = sorted([(t, k, i) for k, seg in enumerate(("thigh", "shank")) for i, t in enumerate(session.imu[seg].time_s)]
                + [(t, 2, i) for i, t in enumerate(cam.time_s)])
    rows, span = [], 0.0
    for t, k, i in ev:
        if t > 4.0:
            break
        if k < 2:
            r = session.imu[("thigh", "shank")[k]]
            eng.push_imu(k, r.time_s[i], r.gyr_rad_s[i], r.acc_m_s2[i], r.mag_uT[i])
        else:
            p = cam.p_camera_joints_m[i] if t > 2.5 else np.full((3, 3), np.nan)
            eng.push_camera(t, p, cam.cov_camera_joints_m2[i], cam.cov_depth_m2[i])
        got = eng.poll()
        rows += got
        if rows:
            span = max(span, t - rows[-1].time_s)
    fl = np.array([r.flags for r in rows])
    t = np.array([r.time_s for r in rows])
    no_hip = (fl & ROW_FLAGS["no_hip"]) != 0
    assert span < 1.2                                   # never more than the hold behind
    assert no_hip[t < 1.4].all() and not no_hip[t > 2.6].any()
    assert np.all(np.isfinite(np.array([r.p_world_joints_m for r in rows])[t > 2.6]))


def test_device_source_stamps_frames_at_grab(session_dir):
    """The capture-device source (here OpenCV opening the session's video as a stream):
    frames of the declared size, stamped on the source clock at grab time, increasing."""
    from legtrack.errors import InputError
    from legtrack.live.sources import DeviceSource
    session = read_session(session_dir)
    clock = Clock(t0_s=100.0, speed=1.0)
    src = DeviceSource(str(session.video_path), clock, (640, 480), 30.0)
    got = []
    t_end = time.monotonic() + 20.0
    while len(got) < 5 and time.monotonic() < t_end:
        got += src.read()
        time.sleep(0.01)
    src.close()
    assert len(got) >= 5
    t = np.array([g[0] for g in got])
    assert np.all(np.diff(t) > 0) and np.all(t >= 100.0)
    assert all(g[1].shape == (480, 640, 3) for g in got)
    bad = DeviceSource(str(session.video_path), clock, (320, 240), 30.0)     # not the declared size
    with pytest.raises(InputError, match="320x240"):
        for _ in range(200):
            bad.read()
            time.sleep(0.01)
    bad.close()


def test_cli_view_without_display_is_a_usage_error(session_dir, tmp_path, capsys, monkeypatch):
    import sys as _sys
    from legtrack.cli.main import main
    if not _sys.platform.startswith("linux"):
        pytest.skip("the display check is Linux's (DISPLAY / WAYLAND_DISPLAY)")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["live", str(session_dir), "--imu", str(session_dir), "--out", str(tmp_path), "--view"]) == 2
    assert "--view needs a display" in capsys.readouterr().err


def test_live_replay_equals_offline_filter_through_a_marker_loss(simulated, tmp_path):
    """With the markers hidden for 1 s the live rows are still the offline twin's: the batch
    driver's carried orientation (``camera_lost_orientation``) is off in ``live_params``."""
    session_dir = simulated(**{**SESSION, "seed": 2, "marker_loss_s": ((2.5, 3.6),)})
    session = read_session(session_dir)
    cam = track_camera(session, CameraParams(smooth_depth=False)).to_camera_joints()   # live: causal
    params = live_params(_fusion_params("default"), "fusion")
    assert params.camera_lost_orientation == "gd" and params.camera_pose_from_image == "off"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = run_fusion(session, cam, mode="fusion", params=params, backend="numpy")
        fast = run_fusion(session, cam, mode="fusion", params=params, backend="numba")
        carried = run_fusion(session, cam, mode="fusion", backend="numba",
                             params=params.with_(camera_lost_orientation="split"))
    # the loss is long enough for the carried orientation to act: the twin must not carry it
    assert np.max(np.abs(carried.q_world_shank - fast.q_world_shank)) > 1e-9
    clock = Clock(speed=np.inf)
    rows, _ = _run(session_dir, session, SessionImuReplay(session, clock), tmp_path, clock, backend="numba")
    _compare(rows, ref, fast, "numba")
