"""The fused hip when the camera's labels shift: a missed knee marker whose centroid the
camera calls the ankle's (docs/model.md, section 7c). The reprojection then scales the hip's
depth by ~2; the depth gate drops those frames (filter, hip smoother, joint refinement)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from legtrack.fusion import FusionGeometry, FusionParams, run_fusion
from legtrack.types import CameraJoints


def _shift_labels(cam: CameraJoints, rows) -> CameraJoints:
    """``cam`` with, on ``rows``, the knee missed and its measurement in the ankle's slot."""
    arrs = [np.array(a, float) for a in (cam.p_camera_joints_m, cam.p_camera_markers_m, cam.cov_camera_joints_m2,
                                         cam.uv_px)]
    for a in arrs:
        a[rows, 2] = a[rows, 1]
        a[rows, 1] = np.nan
    cov_z = None if cam.cov_depth_m2 is None else np.array(cam.cov_depth_m2, float)
    if cov_z is not None:
        cov_z[rows, 2] = cov_z[rows, 1]
        cov_z[rows, 1] = np.nan
    return CameraJoints(cam.time_s, *arrs, cov_z)


@pytest.fixture(scope="module")
def shifted(simulated):
    """Clean 8 s walk in place, camera joints synthesised (0.3 px, 1 cm depth), bursts of 12
    frames (0.4 s, more than the smoother's rejections in a row) every 1.5 s with shifted
    labels; the true camera pose."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    path = simulated("walk", duration_s=8.0, realism="clean", seed=5, render_video=False, static_s=1.5)
    truth, session = read_truth(path), read_session(path)
    session = dataclasses.replace(session, config=dataclasses.replace(session.config, camera=truth.camera))
    cam = synthesize_camera_joints(truth, sigma_px=0.3, sigma_depth_m=0.01, seed=2)
    F = cam.time_s.shape[0]
    rows = np.zeros(F, bool)
    for f0 in range(75, F - 12, 45):
        rows[f0:f0 + 12] = True
    c = truth.camera
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=c.q_world_camera,
                              p_world_camera_m=c.p_world_camera_m)
    return session, truth, _shift_labels(cam, rows), geo


def _hip_rmse_cm(r, truth):
    t = r.time_s
    m = t >= float(truth.static_s) + 0.5
    e = r.p_world_joints_m[m, 0] - truth.interp("p_world_joints_m", t[m])[:, 0]
    return 100 * float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


def test_the_depth_gate_keeps_shifted_labels_out_of_the_hip(shifted):
    session, truth, cam, geo = shifted
    p = FusionParams.default()
    gated = _hip_rmse_cm(run_fusion(session, cam, "fusion", p, geometry=geo), truth)
    open_ = _hip_rmse_cm(run_fusion(session, cam, "fusion", p.with_(hip_depth_gate=np.inf), geometry=geo), truth)
    print(f"hip RMSE gated {gated:.2f} cm, open {open_:.2f} cm")
    assert gated < 1.0, gated            # the clean hip, as without the bursts
    assert open_ > 3 * gated, (open_, gated)
