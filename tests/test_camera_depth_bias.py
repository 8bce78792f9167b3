"""Systematic marker-depth bias of the camera tracker (docs/camera.md, "Depth bias").

Two checks against known answers:

- the depth filter alone, fed exact rays and unbiased (noisy) areas of a swinging leg: no
  common depth bias (with the area scale ``s`` loose at 1 %, the 2026-12-13 default, the
  filter drifted along the common scale direction ``s``/``b``/depths: -0.3 to -0.4 cm);
- the whole tracker on a short simulated clean walk, fed the RENDERED frames (through
  ``frame_callback``, before the codec, whose frozen +-1 % area error per marker and pose
  is a property of the video, not of the tracker): marker depth bias per marker against
  ``read_truth`` (before: -0.33 to -0.40 cm while walking, all three markers).
"""
from __future__ import annotations

import numpy as np
import pytest

from legtrack.camera.depth import DepthFilter, DepthParams


def _swinging_leg_bias(params: DepthParams, seconds: float = 8.0, seed: int = 0):
    from legtrack.camera.synth import leg_markers_camera
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * 30)) / 30.0
    _, pm, _, _ = leg_markers_camera(t, offsets_m=((0, 0, 0),) * 3, out_of_plane_rad=0.05)
    A = 0.05 ** 2
    D = (np.linalg.norm(pm[0, 0] - pm[0, 1]), np.linalg.norm(pm[0, 1] - pm[0, 2]))
    f = DepthFilter(params, D)
    err = []
    for i in range(len(t)):
        a = A / pm[i][:, 2] ** 2 * (1 + 0.03 * rng.normal(size=3))   # unbiased, 3 % noise
        f.update(t[i], pm[i] / pm[i][:, 2:3], a, np.ones(3), A)
        err.append(f.x[:3] - pm[i][:, 2])
    return np.mean(np.array(err)[60:], axis=0), f


def test_depth_filter_has_no_common_bias_on_a_moving_leg():
    bias, f = _swinging_leg_bias(DepthParams())
    assert np.all(np.abs(bias) < 0.0015), bias           # measured +0.08 / -0.02 / -0.05 cm
    assert abs(np.log(f.area_scale)) < 0.001, f.area_scale
    # the mechanism, for the record: with s loose (1 %) all three depths drift nearer together
    loose, f2 = _swinging_leg_bias(DepthParams(area_scale_log_sigma=0.01))
    assert np.all(loose < -0.0025), loose                 # measured -0.31 / -0.40 / -0.43 cm
    assert np.log(f2.area_scale) < -0.004            # measured -0.0056


@pytest.fixture(scope="module")
def rendered_walk(tmp_path_factory):
    """A 7 s clean walk (3 s standing) and its rendered frames, before the codec."""
    from legtrack.simulate import simulate_session
    out = tmp_path_factory.mktemp("depth_bias") / "walk"
    frames = []
    simulate_session(out, "walk", seed=5, duration_s=7.0, realism="clean", render_video=True,
                     frame_callback=lambda i, img: frames.append(img.copy()), variety="fixed")
    return out, frames


def test_tracker_marker_depths_unbiased_on_rendered_frames(rendered_walk):
    from legtrack.camera.track import CameraTracker
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    out, frames = rendered_walk
    s = read_session(out, load_reference=False)
    truth = read_truth(out)
    cfg = s.config
    tr = CameraTracker(cfg.camera, cfg.markers, cfg.subject)
    z = np.array([tr.process(f, float(t)).depth_m for f, t in zip(frames, s.frame_times_s)])
    err = z - truth.p_camera_markers_m[..., 2]
    t = truth.frame_time_s
    standing = np.mean(err[t < truth.static_s - 0.2], axis=0)
    walking = np.mean(err[t > truth.static_s + 1.0], axis=0)
    assert np.all(np.isfinite(err))
    # standing: the areas are exact to 0.1 % on the rendered frames (measured -0.03 / -0.02 / -0.01 cm)
    assert np.all(np.abs(standing) < 0.0015), standing
    # walking: what is left is the areas' +0.2-0.5 % while moving (measured -0.28 / -0.32 / -0.30 cm
    # with the one-pixel background ring and the lateral direction from the swing; -0.23 / -0.18 / -0.25
    # with the ring to the window's edge and the optical axis; -0.38 / -0.33 / -0.40 with the area
    # scale loose at 1 %)
    assert np.all(np.abs(walking) < 0.0035), walking
