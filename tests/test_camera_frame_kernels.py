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

