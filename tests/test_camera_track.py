"""Camera-only tracking end to end: synthetic leg frames, simulated sessions, bad videos, outputs."""
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from legtrack.camera import CameraParams, CameraTracker, track_camera
from legtrack.camera.synth import leg_markers_camera, render_leg_frame
from legtrack.errors import InputError
from legtrack.io import read_session
from legtrack.io.model import CameraConfig, MarkerPlacement, MarkersConfig, Subject

OFFS = ((0, 0, -0.07), (0, 0, -0.05), (0, 0, -0.04))


def _cam():
    return CameraConfig(file="video.mp4", fps=30.0, width_px=640, height_px=480, fx_px=600.0, fy_px=600.0,
                        cx_px=319.5, cy_px=239.5, distortion=np.array([-0.08, 0.02, 0, 0, 0.0]),
                        q_world_camera=np.array([1.0, 0, 0, 0]), p_world_camera_m=np.zeros(3))


def _markers():
    return MarkersConfig("green", 0.05, *(MarkerPlacement(s, np.array(o, float))
                                          for s, o in zip(("thigh", "thigh", "shank"), OFFS)))


def test_streaming_tracker_on_synthetic_leg():
    """Own renderer (independent of the simulator): a swinging leg, knee marker hidden in frames 14-17."""
    cam, mk = _cam(), _markers()
    t = np.arange(28) / 30.0
    pj, pm, Rt, Rs = leg_markers_camera(t, offsets_m=OFFS)
    tr = CameraTracker(cam, mk, Subject())
    est, status = [], []
    for i in range(len(t)):
        p_draw = pm[i].copy()
        if 14 <= i < 18:
            p_draw[1] = [np.nan, np.nan, np.nan]
        rots = [Rt[i], Rt[i], Rs[i]]
        keep = [k for k in range(3) if np.all(np.isfinite(p_draw[k]))]
        img = render_leg_frame(cam, p_draw[keep], [rots[k] for k in keep], seed=i, blur_sigma_px=0.7)
        r = tr.process(img, t[i])
        est.append(r.p_camera_joints_m)
        status.append(r.status)
        if 14 <= i < 18:
            assert r.status[1] == "not_found"
            assert np.all(np.isnan(r.uv_px[1])) and np.all(np.isnan(r.p_camera_joints_m[1]))
        else:
            assert r.status == ("ok", "ok", "ok"), (i, r.status)
    est = np.array(est)
    err = est[5:] - pj[5:]
    assert np.sqrt(np.nanmean(err[..., :2] ** 2)) < 0.005
    # (2.1 cm: the depth scale now comes from the areas, which this renderer's 10 DN background
    # texture makes +-3.5 % noisy per marker; 1.7 cm with the lengths trusted)
    assert np.sqrt(np.nanmean(err[..., 2] ** 2)) < 0.025


def test_markers_found_again_after_seconds_without_any():
    """All markers hidden for 10 s while the depth filter carries a velocity (0.25 m/s, as a
    leg leaving the view towards the camera's axis has): the predicted areas come from the
    depths extrapolated over a few frames at most, not over the gap (2.5 m farther, a
    third of the area: the returning markers would be rejected for seconds)."""
    cam, mk = _cam(), _markers()
    t = np.arange(28) / 30.0
    pj, pm, Rt, Rs = leg_markers_camera(t, offsets_m=OFFS)
    tr = CameraTracker(cam, mk, Subject())
    for i in range(len(t)):
        tr.process(render_leg_frame(cam, pm[i], [Rt[i], Rt[i], Rs[i]], seed=i, blur_sigma_px=0.7), t[i])
    tr.depth.x[3:6] = 0.25
    empty = np.full((cam.height_px, cam.width_px, 3), 120, np.uint8)     # the view blocked
    for k, tk in enumerate(np.arange(1.0, 11.0, 0.25)):
        assert "ok" not in tr.process(empty, tk).status
    found = [tr.process(render_leg_frame(cam, pm[i], [Rt[i], Rt[i], Rs[i]], seed=50 + i, blur_sigma_px=0.7),
                        11.0 + t[i]).status for i in range(6)]
    assert all(s == ("ok", "ok", "ok") for s in found[1:]), found


def _truth(path):
    from legtrack.simulate import read_truth
    return read_truth(path)


def _metrics(tr, truth):
    ok = tr.status == "ok"
    vis = np.asarray(truth.visible, bool)
    duv = np.linalg.norm(tr.uv_px - truth.uv_px, axis=-1)
    ident = np.array([np.mean((ok[:, m] & (duv[:, m] < 3.0))[vis[:, m]]) for m in range(3)])
    wrong = np.sum(ok & ((duv >= 3.0) | ~vis))
    cen = np.sqrt(np.nanmean(np.where(ok & vis, duv, np.nan) ** 2))
    err = tr.p_camera_joints_m - truth.p_camera_joints_m
    rms2d = np.sqrt(np.nanmean(np.sum(err[..., :2] ** 2, -1), axis=0))
    rmsz = np.sqrt(np.nanmean(err[..., 2] ** 2, axis=0))
    return ident, wrong, cen, rms2d, rmsz


@pytest.fixture(scope="module")
def clean_walk(shared_dir, simulated):
    return simulated("walk", duration_s=8.0, realism="clean", seed=1)


@pytest.fixture(scope="module")
def clean_track(clean_walk):
    return track_camera(read_session(clean_walk))


@pytest.fixture(scope="module")
def short_walk(shared_dir, simulated):
    """Distractor and dropouts in one short session (also the template for the bad-video cases)."""
    return simulated("walk", duration_s=5.0, realism="clean", seed=4, distractor=True, dropouts=True,
                     dropout_rate_hz=0.6, static_s=1.0)


def test_clean_walk_accuracy(clean_walk, clean_track):
    tr = clean_track
    truth = _truth(clean_walk)
    ident, wrong, cen, rms2d, rmsz = _metrics(tr, truth)
    assert np.all(ident >= 0.99), ident
    assert wrong == 0
    assert cen <= 0.2, cen
    assert np.all(rms2d <= 0.010), rms2d
    assert np.all(rmsz <= 0.020), rmsz
    # world frame = camera frame mapped with the session's pose
    pw = truth.interp("p_world_joints_m", tr.frame_times_s) if hasattr(truth, "interp") else None
    if pw is not None:
        e = np.sqrt(np.nanmean(np.sum((tr.p_world_joints_m - pw) ** 2, -1), axis=0))
        assert np.all(e < 0.025), e
    cj = tr.to_camera_joints()
    assert cj.valid.all()
    ev = np.linalg.eigvalsh(cj.cov_camera_joints_m2[50, 1])
    assert ev[-1] > 4 * ev[0]  # depth is the uncertain direction


def test_simcheck_metrics_and_depth_bias(clean_walk, clean_track, capsys):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    from camera_accuracy import evaluate
    truth = _truth(clean_walk)
    r = evaluate(clean_walk, track=clean_track)
    ident, wrong, cen, rms2d, rmsz = _metrics(clean_track, truth)
    np.testing.assert_allclose(r["rms_depth_m"], rmsz)
    np.testing.assert_allclose(r["identity"], ident)
    e = clean_track.p_camera_joints_m[..., 2] - truth.p_camera_joints_m[..., 2]
    np.testing.assert_allclose(r["bias_depth_m"], np.nanmean(e, axis=0))
    # exact lengths, unbiased areas: no common depth bias beyond ~1 cm (the codec's, at the hip)
    assert np.all(np.abs(r["bias_depth_m"]) < 0.015), r["bias_depth_m"]
    assert np.all(r["bias_depth_m"] ** 2 < rmsz ** 2 + 1e-12)


def test_plain_pixel_count_is_worse(clean_walk, clean_track):
    """The paper's measurement (pixel count above half contrast, area model only) vs ours."""
    from legtrack.camera import DepthParams
    s = read_session(clean_walk)
    truth = _truth(clean_walk)
    plain = track_camera(s, CameraParams(area_source="thresholded", depth=DepthParams(mode="area")))
    ours = clean_track
    zp = np.sqrt(np.nanmean((plain.p_camera_joints_m[..., 2] - truth.p_camera_joints_m[..., 2]) ** 2, axis=0))
    zo = np.sqrt(np.nanmean((ours.p_camera_joints_m[..., 2] - truth.p_camera_joints_m[..., 2]) ** 2, axis=0))
    assert np.mean(zp) > 0.025 and np.all(zo < zp) and np.mean(zo) < np.mean(zp) / 2, (zp, zo)
    # the paper-like fusion of both models (thresholded count, no area-scale state) sits in between
    pp = track_camera(s, CameraParams.paper())
    zpp = np.sqrt(np.nanmean((pp.p_camera_joints_m[..., 2] - truth.p_camera_joints_m[..., 2]) ** 2, axis=0))
    assert np.mean(zo) < np.mean(zpp) < np.mean(zp), (zo, zpp, zp)


def test_distractor_and_dropouts(short_walk):
    path = short_walk
    s = read_session(path)
    tr = track_camera(s)
    truth = _truth(path)
    ident, wrong, cen, rms2d, rmsz = _metrics(tr, truth)
    vis = np.asarray(truth.visible, bool)
    assert (~vis).sum() > 0  # the dropouts happened
    assert np.all(ident >= 0.99), ident
    assert wrong == 0  # never a wrong blob, never a marker reported while dropped
    assert np.all(tr.status[~vis] != "ok")
    assert np.all(np.isnan(tr.p_world_joints_m[~vis]))
    assert np.all(rms2d <= 0.010) and np.all(rmsz <= 0.025), (rms2d, rmsz)
    # the joint-depth cross-covariance exported for the fusion
    cj = tr.to_camera_joints()
    C = cj.cov_depth_m2
    assert C.shape == (len(tr.frame_times_s), 3, 3)
    np.testing.assert_allclose(np.diagonal(C, axis1=1, axis2=2)[cj.valid],
                               cj.cov_camera_joints_m2[:, :, 2, 2][cj.valid], rtol=1e-12)
    for m in range(3):   # rows and columns of a missing joint are NaN, the rest is finite
        assert np.all(np.isnan(C[~cj.valid[:, m], m, :])) and np.all(np.isnan(C[~cj.valid[:, m], :, m]))
    full = cj.valid.all(axis=1)
    assert full.sum() > 50 and np.all(np.isfinite(C[full]))
    np.testing.assert_allclose(C[full], np.swapaxes(C[full], 1, 2), atol=1e-15)
    assert np.all(np.linalg.eigvalsh(C[full]) > 0)
    off = np.abs(C[full][:, [0, 1], [1, 2]])   # the distance constraints correlate neighbours
    assert np.median(off / np.sqrt(C[full][:, [0, 1], [0, 1]] * C[full][:, [1, 2], [1, 2]])) > 0.05


def test_marker_back_from_behind_the_arm_is_not_put_behind_the_leg(shared_dir, simulated):
    """Lab walk (seed 1, the simulator tests' session): the hand hides hip and knee; the hip
    reappears 30 % hidden while the knee is still missing, so no distance equation checks it."""
    path = simulated("walk", duration_s=6.0, realism="lab", seed=1, static_s=1.5)
    s, truth = read_session(path), _truth(path)
    worst = {}
    for ratio in (0.0, CameraParams().return_min_area_ratio):
        tr = track_camera(s, CameraParams(return_min_area_ratio=ratio))
        e = tr.p_camera_joints_m[..., 2] - truth.p_camera_joints_m[..., 2]
        worst[ratio] = np.nanmax(np.abs(e[:, 0]))
        _, wrong, _, _, rmsz = _metrics(tr, truth)
        assert wrong == 0
    assert worst[0.0] > 0.3                   # without the check: the hip 40+ cm behind the leg
    assert worst[CameraParams().return_min_area_ratio] < 0.12 and rmsz[0] < 0.03, (worst, rmsz)


def test_write_outputs(clean_walk, clean_track, tmp_path):
    from legtrack.camera.track import read_detections_csv
    from legtrack.io.results import read_joints_csv
    s = read_session(clean_walk)
    tr = clean_track
    tr.write(tmp_path)
    t, p = read_joints_csv(tmp_path / "joints_camera.csv")
    np.testing.assert_allclose(t, s.frame_times_s)
    np.testing.assert_allclose(p, tr.p_world_joints_m, atol=1e-8)
    d = read_detections_csv(tmp_path / "camera_detections.csv")
    assert len(d["frame"]) == 3 * len(t)
    assert set(d["status"]) <= {"ok", "not_found", "ambiguous", "rejected_shape", "out_of_view"}
    assert not [f for f in tmp_path.iterdir() if f.name.startswith(".")]  # no temporary files left


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_truncated_video(short_walk, tmp_path):
    d = _copy(short_walk, tmp_path / "s")
    v = d / "video.mp4"
    v.write_bytes(v.read_bytes()[: v.stat().st_size // 2])
    with pytest.raises(InputError) as e:
        track_camera(read_session(d))
    assert "video.mp4" in str(e.value) and "frame" in str(e.value)


def test_garbage_video(short_walk, tmp_path):
    d = _copy(short_walk, tmp_path / "s")
    (d / "video.mp4").write_bytes(np.random.default_rng(0).integers(0, 256, 50000, dtype=np.uint8).tobytes())
    with pytest.raises(InputError, match="video.mp4: frame 0"):
        track_camera(read_session(d))


def test_frame_count_mismatch(short_walk, tmp_path):
    from legtrack.io import read_frames_csv, write_frames_csv
    d = _copy(short_walk, tmp_path / "s")
    t = read_frames_csv(d / "frames.csv")
    n = len(t)
    write_frames_csv(d / "frames.csv", np.r_[t, t[-1] + (1 + np.arange(10)) / 30.0])
    out = tmp_path / "out"
    with pytest.raises(InputError) as e:
        track_camera(read_session(d)).write(out)
    msg = str(e.value)
    assert f"frame {n}: could not decode frame (video has {n} frames, frames.csv lists {n + 10})" in msg
    assert not out.exists()  # nothing half-written
    write_frames_csv(d / "frames.csv", t[:-5])
    with pytest.raises(InputError, match=f"frame {n - 5}: video has more frames than frames.csv lists"):
        track_camera(read_session(d))


def test_missing_video(short_walk, tmp_path):
    d = _copy(short_walk, tmp_path / "s")
    (d / "video.mp4").unlink()
    with pytest.raises(InputError, match="missing video file"):
        track_camera(read_session(d))


def test_overlay_cli(clean_walk, clean_track, tmp_path):
    import cv2
    from legtrack.cli.main import main
    res = tmp_path / "res"
    clean_track.write(res)
    out = tmp_path / "ov.mp4"
    assert main(["overlay", str(clean_walk), "--out", str(out), "--results", str(res), "--png", "100"]) == 0
    from legtrack.io.video import VideoReader
    with VideoReader(out) as v:
        n = v.count_frames()
    assert n == len(read_session(clean_walk).frame_times_s)
    img = cv2.imread(str(tmp_path / "ov_frame100.png"))
    assert img is not None and img.shape == (480, 640, 3)
    # a bad video gives a one-line error and no output file
    d = _copy(clean_walk, tmp_path / "s")
    (d / "video.mp4").write_bytes(b"not a video")
    out2 = tmp_path / "ov2.mp4"
    assert main(["overlay", str(d), "--out", str(out2)]) == 2
    assert not out2.exists() and not [f for f in tmp_path.iterdir() if f.name.startswith(".ov2")]


def test_wrong_frame_size(short_walk, tmp_path):
    import cv2
    d = _copy(short_walk, tmp_path / "s")
    w = cv2.VideoWriter(str(d / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (320, 240))
    for _ in range(3):
        w.write(np.zeros((240, 320, 3), np.uint8))
    w.release()
    with pytest.raises(InputError, match="frame 0: frame is 320x240 px, session.toml says 640x480"):
        track_camera(read_session(d))


def test_tracker_state_split_run_equals_one_run(short_walk):
    from legtrack.camera.track import iter_video_frames
    s = read_session(short_walk)
    cfg = s.config
    frames = [f for i, f in iter_video_frames(s, len(s.frame_times_s)) if i < 40]
    t = s.frame_times_s[:40]
    one = CameraTracker(cfg.camera, cfg.markers, cfg.subject)
    ref = [one.process(f, ti) for f, ti in zip(frames, t)]
    a = CameraTracker(cfg.camera, cfg.markers, cfg.subject)
    for f, ti in zip(frames[:20], t[:20]):
        a.process(f, ti)
    b = CameraTracker(cfg.camera, cfg.markers, cfg.subject)
    b.set_state(a.get_state())
    for k in range(20, 40):
        r = b.process(frames[k], t[k])
        assert r.status == ref[k].status
        np.testing.assert_allclose(r.p_camera_joints_m, ref[k].p_camera_joints_m, rtol=1e-9, atol=1e-12)


def test_without_frames_csv_times_come_from_fps(short_walk, tmp_path):
    d = _copy(short_walk, tmp_path / "s")
    toml = (d / "session.toml").read_text()
    (d / "session.toml").write_text("\n".join(l for l in toml.splitlines() if not l.startswith("frames =")) + "\n")
    (d / "frames.csv").unlink()
    s = read_session(d)
    assert s.frame_times_s is None
    tr = track_camera(s, CameraParams())
    cam = s.config.camera
    np.testing.assert_allclose(tr.frame_times_s, cam.t0_s + np.arange(len(tr.frame_times_s)) / cam.fps)
    assert np.mean(tr.status == "ok") > 0.9


def test_marker_like_distractor_next_to_the_knee():
    """A static square identical to the markers where the knee swings past: never a wrong label."""
    from legtrack.camera.geometry import project
    cam, mk = _cam(), _markers()
    t = np.arange(20) / 30.0
    pj, pm, Rt, Rs = leg_markers_camera(t, offsets_m=OFFS)
    uv = np.array([project(p, cam) for p in pm])
    distractor = (uv[:, 1, 0].max() + 5.0, uv[:, 1, 1].mean(), 13.5, 0.3)
    tr = CameraTracker(cam, mk, Subject())
    found = 0
    for i in range(len(t)):
        img = render_leg_frame(cam, pm[i], [Rt[i], Rt[i], Rs[i]], seed=i, extra_squares=[distractor])
        r = tr.process(img, t[i])
        for m in range(3):
            if r.status[m] == "ok":
                found += 1
                assert np.linalg.norm(r.uv_px[m] - uv[i, m]) < 1.0, (i, m)
    assert found >= 0.8 * 3 * len(t)


def test_frame_loop_runs_opencv_on_one_thread_and_restores_it(short_walk, tmp_path, monkeypatch):
    """``track_frames`` holds OpenCV's pool to one thread while it tracks (the same results as
    the default pool: OpenCV's calls are deterministic) and restores the caller's setting, also
    when the video breaks off with an InputError."""
    import cv2
    from legtrack.camera import track as T
    seen = []
    process = T.CameraTracker._process

    def spy(self, *a, **k):
        seen.append(cv2.getNumThreads())
        return process(self, *a, **k)

    monkeypatch.setattr(T.CameraTracker, "_process", spy)
    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        s = read_session(short_walk)
        cols, _ = T.track_frames(s)
        assert len(seen) == len(s.frame_times_s) and set(seen) == {1}
        assert cv2.getNumThreads() == 2
        # the same results as with the caller's pool
        monkeypatch.setattr(T, "opencv_threads", lambda n: __import__("contextlib").nullcontext())
        cols2, _ = T.track_frames(s)
        assert set(seen[len(s.frame_times_s):]) == {2}
        for k in ("uv", "dep", "pj"):
            np.testing.assert_array_equal(np.array(cols[k]), np.array(cols2[k]))
        monkeypatch.undo()
        d = _copy(short_walk, tmp_path / "s")
        v = d / "video.mp4"
        v.write_bytes(v.read_bytes()[: v.stat().st_size // 2])
        with pytest.raises(InputError):
            track_camera(read_session(d))
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)
