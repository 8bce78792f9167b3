"""Tracking in a window around the predicted markers equals the whole-frame search."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from legtrack.camera.detect import MarkerDetector, _hist_threshold
from legtrack.camera.track import CameraParams, CameraTracker, iter_video_frames
from legtrack.io import read_session

SESSIONS = {
    # the hand hides hip and knee, blur, lighting drift, vignetting (lab preset)
    "lab_occlusions": dict(scenario="walk", duration_s=6.0, realism="lab", seed=1, static_s=1.5),
    # a green object in the background and dropout bursts
    "distractor": dict(scenario="walk", duration_s=5.0, realism="clean", seed=4, distractor=True, dropouts=True,
                       dropout_rate_hz=0.6, static_s=1.0),
    # fast running in front of a cluttered wall, with the distractor
    "fast_run_textured": dict(scenario="run", duration_s=4.0, realism="lab", seed=2, static_s=1.0, distractor=True,
                              background="textured"),
}


def _frames(path):
    s = read_session(path)
    return s, [f for _, f in iter_video_frames(s, len(s.frame_times_s))]


@pytest.mark.parametrize("name", sorted(SESSIONS))
def test_windowed_tracker_equals_the_whole_frame_search(name, shared_dir, simulated):
    s, frames = _frames(simulated(**SESSIONS[name]))
    cfg = s.config
    runs = {}
    lost = 0
    for window in (False, True):
        tr = CameraTracker(cfg.camera, cfg.markers, cfg.subject, CameraParams(search_window=window))
        runs[window] = [tr.process(f, t) for f, t in zip(frames, s.frame_times_s)]
        if window:
            # most frames were searched in a window, and some were searched whole again
            assert tr.n_window_frames > 0.3 * len(frames), (tr.n_window_frames, len(frames))
            lost = tr.n_window_frames_lost
    full, win = runs[False], runs[True]
    n_missing = 0
    for a, b in zip(full, win):
        assert a.status == b.status                               # same identities / same missing frames
        assert a.blob_of_marker.count(-1) == b.blob_of_marker.count(-1)
        np.testing.assert_array_equal(np.isnan(a.uv_px), np.isnan(b.uv_px))
        np.testing.assert_allclose(b.uv_px, a.uv_px, atol=1e-9, rtol=0)
        np.testing.assert_allclose(b.p_camera_joints_m, a.p_camera_joints_m, atol=1e-9, rtol=0)
        n_missing += a.status.count("ok") < 3
    assert n_missing > 0        # the sessions do lose markers (the comparison covers re-acquisition)
    if name == "lab_occlusions":  # and frames after a loss were searched in a window
        assert lost > 0, lost


def test_frame_threshold_from_block_means_is_exact(shared_dir, simulated):
    """The threshold of a windowed search (from 2x2 means of every 4th pixel) equals the one of
    the whole-frame search (from the half-resolution frame), to the grey level."""
    s, frames = _frames(simulated(**SESSIONS["fast_run_textured"]))
    det = MarkerDetector()
    for f in frames[::7]:
        H, W = f.shape[:2]
        small = cv2.resize(f, (W // 2, H // 2), interpolation=cv2.INTER_AREA)
        ds = cv2.transform(small, det._m)
        assert det.threshold(f) == _hist_threshold(np.ascontiguousarray(ds[::2, ::2]), det.params)


def test_a_window_finds_the_blobs_inside_it_and_nothing_cut_by_its_edge():
    from legtrack.camera.synth import render
    squares = [(200.3, 150.6, 14.0, 0.0), (330.8, 260.2, 14.0, 0.3), (450.1, 380.7, 14.0, 0.0)]
    frame = render((480, 640), squares)
    det = MarkerDetector()
    full = det.detect(frame)
    assert len(full) >= 3
    u, v = full.u_px[0], full.v_px[0]
    inside = det.detect(frame, (int(u) - 60, int(v) - 60, int(u) + 60, int(v) + 60))
    k = int(np.argmin(np.hypot(inside.u_px - u, inside.v_px - v)))
    assert abs(inside.u_px[k] - u) < 1e-9 and abs(inside.v_px[k] - v) < 1e-9
    assert inside.area_px[k] == full.area_px[0]
    # a window whose edge cuts the blob leaves it out
    cut = det.detect(frame, (int(u) - 60, int(v) - 60, int(u), int(v) + 60))
    assert not np.any(np.hypot(cut.u_px - u, cut.v_px - v) < 3)


def test_compiled_blob_masks_equal_the_opencv_ones(shared_dir, simulated):
    """The per-blob masks built in one numba call (chessboard distances) give exactly the blobs
    of the OpenCV dilations (textured wall, distractor, blur)."""
    from legtrack.camera import detect as D
    s, frames = _frames(simulated(**SESSIONS["fast_run_textured"]))
    compiled = MarkerDetector()
    opencv = MarkerDetector()
    opencv._use_numba = False          # the OpenCV/NumPy mask steps ...
    opencv._measure = D._measure_window  # ... with the same measurement kernel
    n = 0
    for f in frames[::3]:
        a, b = compiled.detect(f), opencv.detect(f)
        assert len(a) == len(b)
        n += len(a)
        for name in ("u_px", "v_px", "area_px", "n_thresholded_px", "contrast_dn", "noise_dn", "cov_px2", "bbox"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert n > 40


def test_compiled_frame_threshold_equals_the_histogram_rule():
    """The compiled threshold equals :func:`_hist_threshold` to the last bit (random images:
    narrow, wide, two-level and constant histograms)."""
    from legtrack.camera.detect import DetectParams, _hist_threshold_kernel
    rng = np.random.default_rng(5)
    for params in (DetectParams(), DetectParams(threshold_k_mad=3.0, min_contrast_dn=4.0)):
        for k in range(600):
            n = int(rng.integers(1, 4000))
            lo = int(rng.integers(0, 255))
            d = rng.integers(lo, int(rng.integers(lo + 1, 257)), size=n).astype(np.uint8)
            if k % 3 == 0:
                d[: n // 2] = rng.integers(0, 256)
            want = _hist_threshold(d, params)
            assert _hist_threshold_kernel(d, params.threshold_k_mad, params.min_contrast_dn) == want


def test_windows_that_overlap_are_searched_as_one():
    from legtrack.camera.detect import even_windows
    # rounded out to even pixels, clipped to the frame
    assert even_windows((3, 5, 101, 99), 640, 480) == [(2, 4, 102, 100)]
    assert even_windows([(-5, -3, 51, 51), (600, 400, 700, 500)], 640, 480) == [(0, 0, 52, 52), (600, 400, 640, 480)]
    # overlapping (or touching) windows become their bounding box, transitively
    got = even_windows([(0, 0, 50, 50), (200, 200, 260, 260), (40, 40, 120, 120), (120, 100, 210, 210)], 640, 480)
    assert got == [(0, 0, 260, 260)]
    assert even_windows([(0, 0, 50, 50), (60, 0, 100, 50)], 640, 480) == [(0, 0, 50, 50), (60, 0, 100, 50)]


def test_several_windows_find_each_blob_as_the_whole_frame_does():
    from legtrack.camera.synth import render
    squares = [(200.3, 150.6, 14.0, 0.0), (330.8, 260.2, 14.0, 0.3), (450.1, 380.7, 14.0, 0.0)]
    frame = render((480, 640), squares)
    det = MarkerDetector()
    full = det.detect(frame)
    wins = [(int(u) - 40, int(v) - 40, int(u) + 40, int(v) + 40) for u, v, _, _ in squares]
    got = det.detect(frame, wins)
    assert len(got) == len(full) == 3
    for k in range(3):
        j = int(np.argmin(np.hypot(got.u_px - full.u_px[k], got.v_px - full.v_px[k])))
        for name in ("u_px", "v_px", "area_px", "n_thresholded_px", "contrast_dn", "noise_dn", "cov_px2", "bbox"):
            np.testing.assert_array_equal(getattr(got, name)[j], getattr(full, name)[k])
    # a marker outside every window is not found
    assert len(det.detect(frame, wins[:2])) == 2


def test_the_half_frame_computed_beforehand_gives_the_same_blobs(shared_dir, simulated):
    """``detect`` with the frame's ``half_frame`` (as the video reader's thread computes it)
    equals ``detect`` alone, whole frame and windows (textured wall, distractor, blur)."""
    s, frames = _frames(simulated(**SESSIONS["fast_run_textured"]))
    det = MarkerDetector()
    rng = np.random.default_rng(3)
    n = 0
    for f in frames[::5]:
        H, W = f.shape[:2]
        half = det.half_frame(f)
        assert half[1] == det.threshold(f)
        u0, v0 = int(rng.integers(-10, W - 100)), int(rng.integers(-10, H - 100))
        wins = [(u0, v0, u0 + int(rng.integers(60, 300)), v0 + int(rng.integers(60, 300))), (0, 0, 90, 90)]
        for win in (None, wins):
            a, b = det.detect(f, win), det.detect(f, win, half)
            assert len(a) == len(b) and a.threshold_dn == b.threshold_dn
            n += len(a)
            for name in ("u_px", "v_px", "area_px", "n_thresholded_px", "contrast_dn", "noise_dn", "cov_px2", "bbox"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert n > 20


def test_compiled_binarisation_equals_opencvs_threshold_and_bounding_box():
    """``_binarize`` gives OpenCV's ``THRESH_BINARY`` image (fractional thresholds floored) and
    ``boundingRect(findNonZero)`` of it, on random images, sparse ones and empty ones."""
    from legtrack.camera.detect import _binarize
    rng = np.random.default_rng(11)
    for k in range(300):
        h, w = int(rng.integers(1, 60)), int(rng.integers(1, 80))
        ds = rng.integers(0, 256, size=(h, w)).astype(np.uint8)
        if k % 3 == 0:   # a few bright pixels on a dark image
            ds = (ds // 8).astype(np.uint8)
            for _ in range(int(rng.integers(0, 4))):
                ds[int(rng.integers(0, h)), int(rng.integers(0, w))] = 200
        t = float(rng.uniform(0, 254)) if k % 2 else float(rng.integers(0, 255))
        _, want = cv2.threshold(ds, t, 255, cv2.THRESH_BINARY)
        b, x0, y0, x1, y1 = _binarize(ds, t)
        np.testing.assert_array_equal(b, want)
        pts = cv2.findNonZero(want)
        if pts is None:
            assert x1 == -1
        else:
            bx, by, bw, bh = cv2.boundingRect(pts)
            assert (x0, y0, x1, y1) == (bx, by, bx + bw, by + bh)
