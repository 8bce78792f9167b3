"""The compiled camera path (windowed search, compiled hypothesis search) equals the readable
reference (whole-frame search, identification in Python) frame by frame."""
from __future__ import annotations

import numpy as np
import pytest

from legtrack.camera.identify import Assignment, MarkerIdentifier
from legtrack.camera.track import CameraParams, CameraTracker, iter_video_frames
from legtrack.io import read_session

SESSIONS = {
    # the hand hides hip and knee, blur, lighting drift, vignetting (lab preset)
    "lab_occlusions": dict(scenario="walk", duration_s=6.0, realism="lab", seed=1, static_s=1.5),
    # fast running in front of a cluttered wall, with a green distractor and dropout bursts
    "fast_run_distractor": dict(scenario="run", duration_s=4.0, realism="lab", seed=3, static_s=1.0, distractor=True,
                                background="textured", dropouts=True, dropout_rate_hz=0.8),
}


@pytest.mark.parametrize("name", sorted(SESSIONS))
def test_compiled_tracker_equals_the_reference(name, shared_dir, simulated):
    s = read_session(simulated(**SESSIONS[name]))
    cfg = s.config
    frames = [f for _, f in iter_video_frames(s, len(s.frame_times_s))]
    fast = CameraTracker(cfg.camera, cfg.markers, cfg.subject)
    ref = CameraTracker(cfg.camera, cfg.markers, cfg.subject, CameraParams(search_window=False))
    ref.identifier.use_numba = False
    compared = {"assignments": 0, "lost": 0}
    original = fast.identifier._assign_compiled

    def both(blobs, preds):       # every assignment of the fast tracker, also by the reference code
        a = original(blobs, preds)
        b = fast.identifier.assign_reference(blobs, preds)
        assert (a.blob, a.reason, a.local) == (b.blob, b.reason, b.local)
        assert abs(a.cost - b.cost) <= 1e-9 * max(1.0, abs(b.cost))
        compared["assignments"] += 1
        compared["lost"] += any(p.n_missing > 0 for p in preds)
        return a

    fast.identifier._assign_compiled = both
    n_missing = 0
    for f, t in zip(frames, s.frame_times_s):
        a, b = fast.process(f, float(t)), ref.process(f, float(t))
        assert a.status == b.status
        np.testing.assert_array_equal(np.isnan(a.uv_px), np.isnan(b.uv_px))
        np.testing.assert_allclose(a.uv_px, b.uv_px, atol=1e-9, rtol=0)
        np.testing.assert_allclose(a.p_camera_joints_m, b.p_camera_joints_m, atol=1e-9, rtol=0)
        np.testing.assert_allclose(a.depth_m, b.depth_m, atol=1e-9, rtol=0)
        n_missing += a.status.count("ok") < 3
    assert n_missing > 5 and compared["lost"] > 5, (n_missing, compared)  # losses and re-acquisitions covered
    assert fast.n_window_frames_lost > 0                                   # windows while a marker was lost


def _ident():
    from legtrack.camera.identify import IdentifyParams
    return MarkerIdentifier(IdentifyParams(), 600.0, 0.05 ** 2, (0.42, 0.40), (640, 480))


def test_compiled_identification_equals_the_reference_on_random_scenes():
    """Random blobs around a leg and random predictions (fresh, stale, lost, no depth yet):
    the compiled hypothesis search gives the reference's blobs, reasons, cost and locality."""
    from legtrack.camera.detect import Blobs
    from legtrack.camera.identify import MarkerPrediction
    rng = np.random.default_rng(5)
    ident = _ident()
    leg = np.array([[320.0, 150.0], [335.0, 265.0], [330.0, 375.0]])
    seen = set()
    for _ in range(400):
        n = int(rng.integers(0, 9))
        keep = rng.random(3) < 0.8
        uv = np.r_[leg[keep] + rng.normal(0, 4, (int(keep.sum()), 2)), rng.uniform([0, 0], [640, 480], (n, 2))]
        k = uv.shape[0]
        area = np.r_[rng.normal(190, 25, int(keep.sum())), rng.uniform(20, 600, n)]
        cov = np.zeros((k, 2, 2))
        e = rng.uniform(1.0, 3.5, k)
        cov[:, 0, 0], cov[:, 1, 1] = area / 12 * e, area / 12 / e
        blobs = Blobs(uv[:, 0], uv[:, 1], area, area, np.full(k, 60.0), np.full(k, 64.0), np.full(k, 2.0), cov,
                      np.c_[uv - 10, uv + 10].astype(int), 90.0)
        preds = []
        for m in range(3):
            kind = rng.integers(0, 4)
            if kind == 0:
                preds.append(MarkerPrediction())
            else:
                nm = 0 if kind == 1 else int(rng.integers(1, 14))
                preds.append(MarkerPrediction(leg[m] + rng.normal(0, 6, 2), nm,
                                              None if rng.random() < 0.2 else float(rng.normal(190, 20)),
                                              float(rng.uniform(0, 20)), 0.15 if nm >= 3 else None,
                                              float(rng.uniform(0, 5))))
        a: Assignment = ident.assign(blobs, preds)
        b: Assignment = ident.assign_reference(blobs, preds)
        assert (a.blob, a.reason, a.local) == (b.blob, b.reason, b.local)
        assert abs(a.cost - b.cost) <= 1e-9 * max(1.0, abs(b.cost))
        seen.update(b.reason)
        seen.add(("local", b.local))
    assert {"ok", "not_found", "rejected_shape", ("local", True), ("local", False)} <= seen, seen
