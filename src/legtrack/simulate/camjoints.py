"""Camera measurements without rendering: true joints seen by the camera, plus noise."""
from __future__ import annotations

import numpy as np

from ..types import CameraJoints
from .render import Camera
from .truth import Truth


def synthesize_camera_joints(truth: Truth, camera_cfg=None, frame_times_s=None, sigma_px: float = 0.3,
                             sigma_depth_m: float = 0.01, seed: int = 0) -> CameraJoints:
    """Camera-frame joint and marker measurements from the truth, without rendering a video.

    The true marker and joint centres at ``frame_times_s`` (linear interpolation of the
    1 kHz truth; by default the session's frames, seen at ``truth.frame_true_time_s``) are mapped into the camera frame; each joint gets one noise draw, shared
    by its marker: across the image ``sigma_px * z / f`` (m), along the optical axis
    ``sigma_depth_m``. ``uv_px`` is the projection (with distortion) of the noisy marker
    centre. Markers the truth marks as not visible (dropout, occlusion, out of view) are
    NaN when ``frame_times_s`` are the session's frame times (then the positions are taken at
    the frames' true times, ``truth.frame_true_time_s``); at other times only markers outside
    the image are NaN.

    Parameters
    ----------
    truth : Truth
    camera_cfg : legtrack.io.CameraConfig, optional
        Default: the simulated camera at its TRUE pose (``truth.camera_true``; a session's
        written pose, ``truth.camera``, may carry a calibration error).
    frame_times_s : ndarray (F,), optional
        Default ``truth.frame_time_s``.
    sigma_px, sigma_depth_m : float
        1-sigma noise across the image (pixels) and in depth (m).
    seed : int

    Returns
    -------
    CameraJoints
        Camera frame (OpenCV axes), metres; covariance ``diag(sx^2, sy^2, sz^2)`` per joint.
    """
    cfg = truth.camera_true if camera_cfg is None else camera_cfg
    t = np.asarray(truth.frame_time_s if frame_times_s is None else frame_times_s, float)
    F = len(t)
    cam = Camera(cfg.K, cfg.distortion, cfg.q_world_camera, cfg.p_world_camera_m, cfg.width_px, cfg.height_px)
    # the session's own frames are seen at their TRUE times (camera_time_offset_s)
    own = frame_times_s is None or (len(truth.frame_time_s) == F and np.allclose(t, truth.frame_time_s, atol=1e-9))
    t_seen = truth.frame_true_time_s if own else t
    pj = cam.to_camera(truth.interp("p_world_joints_m", t_seen))     # (F, 3, 3)
    pm = cam.to_camera(truth.interp("p_world_markers_m", t_seen))
    rng = np.random.default_rng(seed)
    z = pj[..., 2:3]
    sig = np.concatenate([sigma_px * z / cfg.fx_px, sigma_px * z / cfg.fy_px,
                          np.full_like(z, sigma_depth_m)], axis=-1)   # (F, 3, 3)
    noise = sig * rng.standard_normal(pj.shape)
    pj_meas, pm_meas = pj + noise, pm + noise
    uv = cam.project_camera(pm_meas)
    if own:
        valid = truth.visible.copy()
    else:
        valid = np.ones((F, 3), bool)
    valid &= (pm[..., 2] > 0.05) & (uv[..., 0] >= -0.5) & (uv[..., 0] <= cfg.width_px - 0.5) & \
             (uv[..., 1] >= -0.5) & (uv[..., 1] <= cfg.height_px - 0.5)
    cov = np.zeros((F, 3, 3, 3))
    for k in range(3):
        cov[..., k, k] = sig[..., k] ** 2
    pj_meas[~valid] = np.nan
    pm_meas[~valid] = np.nan
    cov[~valid] = np.nan
    uv[~valid] = np.nan
    return CameraJoints(time_s=t, p_camera_joints_m=pj_meas, p_camera_markers_m=pm_meas,
                        cov_camera_joints_m2=cov, uv_px=uv)
