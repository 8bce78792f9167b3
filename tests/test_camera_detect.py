"""Marker detection against synthetic frames with exactly known squares."""
import numpy as np
import pytest

from legtrack.camera.detect import DetectParams, MarkerDetector, measure_window_reference, _measure_window
from legtrack.camera.synth import coverage, render, square_corners


def _squares(rng, n=3, side=(9.0, 16.0)):
    while True:
        sq = [(rng.uniform(40, 600), rng.uniform(40, 440), rng.uniform(*side), rng.uniform(0, 1.5)) for _ in range(n)]
        P = np.array([s[:2] for s in sq])
        D = np.linalg.norm(P[:, None] - P[None], axis=-1) + 1e3 * np.eye(n)
        if D.min() > 60:
            return sq


def _errors(det, cfgs, n_img=12, seed=0):
    rng = np.random.default_rng(seed)
    du, da, dt = [], [], []
    for k in range(n_img):
        sq = _squares(rng)
        img = render(squares=sq, seed=k, **cfgs)
        b = det.detect(img)
        assert len(b) == 3
        for (u, v, s, _) in sq:
            i = np.argmin((b.u_px - u) ** 2 + (b.v_px - v) ** 2)
            du.append([b.u_px[i] - u, b.v_px[i] - v])
            da.append(b.area_px[i] / s ** 2 - 1)
            dt.append(b.n_thresholded_px[i] / s ** 2 - 1)
    return np.array(du), np.array(da), np.array(dt)


def test_synthetic_coverage_is_exact():
    s = 12.3
    c = coverage((60, 60), [square_corners(30.2, 29.7, s, 0.4)])
    assert c.sum() == pytest.approx(s * s, rel=2e-3)
    V, U = np.mgrid[0:60, 0:60]
    assert (c * U).sum() / c.sum() == pytest.approx(30.2, abs=5e-3)


def test_centroid_and_area_clean():
    du, da, _ = _errors(MarkerDetector(), dict(texture_dn=0.0, noise_dn=2.0))
    assert np.sqrt(np.mean(du ** 2)) < 0.03
    assert abs(np.mean(da)) < 0.005 and np.std(da) < 0.01


def test_centroid_with_noise_blur_texture_vignetting():
    du, da, dt = _errors(MarkerDetector(), dict(texture_dn=4.0, noise_dn=3.0, blur_sigma_px=1.0, vignetting=0.3))
    assert np.sqrt(np.mean(du ** 2)) < 0.2  # target: <= 0.2 px rms with noise and blur
    assert abs(np.mean(da)) < 0.02 and np.std(da) < 0.03
    # the plain thresholded count is biased by the blur; the sub-pixel area is not
    assert abs(np.mean(dt)) > 3 * abs(np.mean(da))


def test_lighting_drift_does_not_change_area():
    rng = np.random.default_rng(3)
    det = MarkerDetector()
    from legtrack.camera.detect import colour_difference
    rel_sub, rel_thr, rel_fixed = [], [], []
    for k in range(6):
        sq = _squares(rng)
        ia = render(squares=sq, seed=k, blur_sigma_px=1.0, noise_dn=1.0, texture_dn=0, gain=1.0)
        ib = render(squares=sq, seed=k, blur_sigma_px=1.0, noise_dn=1.0, texture_dn=0, gain=0.9)
        a, b = det.detect(ia), det.detect(ib)
        oa, ob = np.argsort(a.u_px), np.argsort(b.u_px)
        rel_sub.append(b.area_px[ob] / a.area_px[oa] - 1)
        rel_thr.append(b.n_thresholded_px[ob] / a.n_thresholded_px[oa] - 1)
        T = a.threshold_dn  # one global threshold kept while the light dims by 10 %
        rel_fixed.append((colour_difference(ib, "green") > T).sum() / (colour_difference(ia, "green") > T).sum() - 1)
    assert np.max(np.abs(rel_sub)) < 0.01
    assert np.mean(np.abs(rel_thr)) > 2 * np.mean(np.abs(rel_sub))      # half-contrast pixel count
    assert np.mean(np.abs(rel_fixed)) > 5 * np.mean(np.abs(rel_sub))    # fixed-threshold pixel count


@pytest.mark.parametrize("color,bgr", [("red", (40, 50, 190)), ("blue", (185, 60, 40))])
def test_other_colours(color, bgr):
    det = MarkerDetector(DetectParams(color=color))
    sq = [(100.3, 200.6, 12.0, 0.2), (400.0, 100.0, 14.0, 0.0)]
    b = det.detect(render(squares=sq, marker_bgr=bgr, texture_dn=0.0))
    assert len(b) == 2
    o = np.argsort(b.u_px)
    assert np.allclose(b.u_px[o], [100.3, 400.0], atol=0.05)
    # a green square is not a red/blue marker
    assert len(det.detect(render(squares=sq, marker_bgr=(40, 175, 50), texture_dn=0.0))) == 0


def test_numba_kernel_agrees_with_reference():
    rng = np.random.default_rng(7)
    for k in range(5):
        sq = _squares(rng)
        img = render(squares=sq, seed=k, blur_sigma_px=0.8, noise_dn=3.0)
        a = MarkerDetector(use_numba=True).detect(img)
        b = MarkerDetector(use_numba=False).detect(img)
        assert len(a) == len(b) == 3
        np.testing.assert_allclose(a.u_px, b.u_px, atol=1e-9)
        np.testing.assert_allclose(a.area_px, b.area_px, rtol=1e-9)
        np.testing.assert_allclose(a.cov_px2, b.cov_px2, rtol=1e-7, atol=1e-9)
    # and on a raw random window with an explicit mask
    d = rng.normal(64, 2, (24, 26))
    d[8:16, 9:18] += 50
    own = d > 90
    ring = np.ones_like(own)
    ring[5:19, 6:21] = False
    near = ~ring
    np.testing.assert_allclose(_measure_window(d, ring, own, near, 2, 2),
                               measure_window_reference(d, ring, own, near, 2, 2), rtol=1e-9)


def test_empty_and_bad_frames():
    det = MarkerDetector()
    assert len(det.detect(render(squares=(), texture_dn=0.0))) == 0
    with pytest.raises(ValueError):
        det.detect(np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError):
        DetectParams(color="purple")


def test_a_colourful_wall_does_not_lift_the_threshold_above_the_markers():
    # Blocks whose colour difference (G - grey) spreads by +-12 grey levels: the MAD rule
    # alone (median + 8 x 1.4826 x MAD ~ median + 70) would sit above a marker 50 levels over
    # the wall; the threshold is capped half-way to the frame's brightest difference.
    rng = np.random.default_rng(3)
    h, w, v = 480, 640, 100.0
    delta = rng.uniform(-12.0, 12.0, size=(h // 16, w // 16)) / 0.413     # G - grey = 0.413 (G - R), R = B
    img = np.empty((h, w, 3))
    img[..., 0] = img[..., 2] = v
    img[..., 1] = v + np.kron(delta, np.ones((16, 16)))
    centres = [(200.0, 150.0), (420.0, 260.0), (300.0, 380.0)]
    for u, vv in centres:
        img[int(vv) - 6:int(vv) + 6, int(u) - 6:int(u) + 6, 1] = v + 50.0 / 0.413
    frame = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    det = MarkerDetector()
    blobs = det.detect(frame)
    d = frame[..., 1].astype(float) * 0.413 - 0.413 * frame[..., 2]
    mad = np.median(np.abs(d - np.median(d)))
    assert 8 * 1.4826 * mad > 50.0                     # the MAD rule alone would miss them
    assert len(blobs.u_px) == 3
    got = sorted(zip(blobs.u_px, blobs.v_px))
    for (u, vv), (gu, gv) in zip(sorted((u - 0.5, vv - 0.5) for u, vv in centres), got):
        assert abs(gu - u) < 0.75 and abs(gv - vv) < 0.75   # the ring's plane fit sees block edges
    np.testing.assert_allclose(blobs.area_px, 144.0, rtol=0.2)  # a step in the wall under the ring biases the area
