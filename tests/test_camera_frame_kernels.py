"""The tracker's compiled per-frame steps (legtrack.camera.frame_kernels) equal the NumPy
reference (``CameraTracker(..., compiled=False)``) frame by frame."""
from __future__ import annotations

import numpy as np
import pytest

from legtrack.camera import frame_kernels as fk
from legtrack.camera import track as track_mod
from legtrack.camera.track import CameraTracker, iter_video_frames
from legtrack.io import read_session

SESSIONS = {
    # the hand hides hip and knee, blur, lighting drift, vignetting (lab preset)
    "lab_occlusions": dict(scenario="walk", duration_s=6.0, realism="lab", seed=1, static_s=1.5),
    # fast running in front of a cluttered wall, with a green distractor: motion blur
    "fast_run_textured": dict(scenario="run", duration_s=4.0, realism="lab", seed=2, static_s=1.0, distractor=True,
                              background="textured"),
}

FIELDS = ("uv_px", "area_px", "thresholded_px", "contrast_dn", "elongation", "depth_m", "depth_sigma_m",
          "p_camera_markers_m", "p_camera_joints_m", "cov_camera_joints_m2", "cov_depth_m2")


@pytest.mark.parametrize("name", sorted(SESSIONS))
def test_compiled_frame_steps_equal_the_numpy_reference(name, shared_dir, simulated, monkeypatch):
    s = read_session(simulated(**SESSIONS[name]))
    cfg = s.config
    flags_seen = np.zeros(3, int)
    original = fk.measure_markers

    def counting(*args):
        out, flags = original(*args)
        flags_seen[:] += flags.sum(axis=0)
        return out, flags

    monkeypatch.setattr(track_mod.fk, "measure_markers", counting)
    fast = CameraTracker(cfg.camera, cfg.markers, cfg.subject)
    ref = CameraTracker(cfg.camera, cfg.markers, cfg.subject, compiled=False)
    n_missing = 0
    for (_, f), t in zip(iter_video_frames(s, len(s.frame_times_s)), s.frame_times_s):
        a, b = fast.process(f, float(t)), ref.process(f, float(t))
        assert a.status == b.status and a.blob_of_marker == b.blob_of_marker
        for k in FIELDS:
            x, y = getattr(a, k), getattr(b, k)
            np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=k)
            np.testing.assert_allclose(x, y, atol=1e-9, rtol=0, err_msg=k)
        assert (np.isnan(a.nis) and np.isnan(b.nis)) or abs(a.nis - b.nis) <= 1e-9 * max(1.0, abs(b.nis))
        np.testing.assert_allclose(fast._plateau_ref, ref._plateau_ref, atol=1e-9, rtol=0)
        n_missing += a.status.count("ok") < 3
    assert n_missing > 0                              # losses and returns are covered
    assert flags_seen[fk.F_OK] > 0
    if name == "fast_run_textured":
        assert flags_seen[fk.F_BLURRED] > 10, flags_seen  # the motion-blur correction is covered



def test_measure_markers_equals_the_reference_on_random_candidates(shared_dir, simulated):
    """Random candidate sets and tracker states, NaN and zero areas, NaN and degenerate blob
    moments, blobs across the border, both area sources: the kernel equals the NumPy step."""
    import dataclasses

    from legtrack.camera.depth import DepthParams
    from legtrack.camera.detect import Blobs
    from legtrack.camera.track import CameraParams

    cfg = read_session(simulated(**SESSIONS["lab_occlusions"])).config
    W, H = cfg.camera.width_px, cfg.camera.height_px
    rng = np.random.default_rng(0)
    n_nan_moments = 0
    for trial in range(300):
        src = str(rng.choice(["subpixel", "thresholded"]))
        border = [None, 1.0, 5.0][int(rng.integers(0, 3))]
        params = CameraParams(area_source=src, border_px=border, depth=dataclasses.replace(DepthParams()))
        tr = CameraTracker(cfg.camera, cfg.markers, cfg.subject, params, compiled=False)
        n = int(rng.integers(0, 5))
        u, v = rng.uniform(-2, W + 2, n), rng.uniform(-2, H + 2, n)
        area = rng.choice([0.0, np.nan, 1.0, 50.0, 300.0], n) if rng.random() < 0.3 else rng.uniform(0, 400, n)
        A = rng.normal(size=(n, 2, 2)) * rng.uniform(0.5, 6, (n, 1, 1))
        cov = A @ np.swapaxes(A, 1, 2)
        if n and rng.random() < 0.2:
            cov[0] = np.diag([rng.uniform(0, 5), 0.0])
        if n and rng.random() < 0.2:
            cov[-1] = np.nan
            n_nan_moments += 1
        blobs = Blobs(u, v, area, rng.uniform(0, 400, n), rng.uniform(-5, 80, n), np.zeros(n), np.ones(n), cov,
                      np.zeros((n, 4), int), 10.0)
        idx = np.array([rng.integers(-1, n) if n else -1 for _ in range(3)], np.int64)
        tr._has_last[:] = rng.random(3) < 0.7
        tr._last_uv[:] = np.where(tr._has_last[:, None], rng.uniform(0, W, (3, 2)), np.nan)
        tr._last_t[:] = np.where(tr._has_last | (rng.random(3) < 0.5), rng.uniform(0, 1, 3), np.nan)
        tr._n_missing[:] = rng.integers(0, 3, 3)
        tr._vel[:] = rng.normal(size=(3, 2)) * rng.choice([0, 100, 2000])
        tr._plateau_ref[:] = np.where(rng.random(3) < 0.5, rng.uniform(0, 80, 3), np.nan)
        t_s = float(rng.uniform(0, 1.2))
        plateau0 = tr._plateau_ref.copy()
        ref = tr._measure_reference(blobs, idx.copy(), t_s)
        plateau_ref = tr._plateau_ref.copy()
        tr._plateau_ref[:] = plateau0
        out, flags = fk.measure_markers(blobs.u_px, blobs.v_px, blobs.area_px, blobs.n_thresholded_px,
                                        blobs.contrast_dn, blobs.cov_px2, idx, float(W), float(H),
                                        float("nan") if border is None else float(border), src == "subpixel", t_s,
                                        float(cfg.camera.fps), tr._last_uv, tr._has_last, tr._n_missing,
                                        tr._last_t, tr._vel, tr._plateau_ref, tr._measure_prm)
        got = [flags[:, 0] == 1, flags[:, 1] == 1, flags[:, 2] == 1, out[:, :2], *[out[:, k] for k in range(2, 8)]]
        names = "ok at_border blurred uv area thr contrast elong a_meas area_sig".split()
        for name, a, b in zip(names, ref, got):
            a, b = np.asarray(a, float), np.asarray(b, float)
            np.testing.assert_array_equal(np.isnan(a), np.isnan(b), err_msg=f"trial {trial}: {name}")
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=f"trial {trial}: {name}")
        np.testing.assert_allclose(plateau_ref, tr._plateau_ref, rtol=1e-12, err_msg=f"trial {trial}: plateau")
    assert n_nan_moments > 20
