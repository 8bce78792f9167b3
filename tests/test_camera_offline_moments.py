"""The offline tilt's moments blend and the per-marker process noise of the depth filter.

Known answers:

- ``moments_weights``: for white noise of a known sigma about a slow swing, the weight is
  ``s^2 / (s^2 + sigma^2)`` (the robust second-difference scatter recovers sigma within
  10 %); a noiseless series weighs 1; a marker with too few moments, or none, weighs 0;
- ``DepthFilter``'s process noise with one sigma per marker: equal sigmas give the scalar
  case's ``Q`` to the bit, different ones the analytic blocks ``q_i dt^4 / 4``,
  ``q_i dt^3 / 2``, ``q_i dt^2`` with no coupling between markers.
"""
from __future__ import annotations

import numpy as np
import pytest

from legtrack.camera.depth import DepthFilter, DepthParams
from legtrack.camera.track import moments_weights


@pytest.mark.parametrize("sigma", [0.003, 0.01, 0.03])
def test_moments_weight_from_white_noise(sigma):
    rng = np.random.default_rng(7)
    t = np.arange(600) / 30.0
    truth = 0.95 + 0.02 * np.sin(2 * np.pi * 0.9 * t)          # |n . r| swinging with the stride
    c = truth[:, None] + sigma * rng.standard_normal((600, 3))
    c[100:140, 2] = np.nan                                       # a gap: runs across it are left out
    s = 0.04
    w = moments_weights(c, s)
    # the swing's own curvature adds (2 pi 0.9 / 30)^2 * 0.02 / sqrt(6) ~ 7e-5: negligible
    sd = np.sqrt(s ** 2 * (1.0 - w) / w)
    np.testing.assert_allclose(sd, sigma, rtol=0.1)
    np.testing.assert_allclose(w, s ** 2 / (s ** 2 + sigma ** 2), rtol=0.05)


def test_moments_weight_limits():
    c = np.full((200, 3), 0.97)
    c[:, 1] = np.nan                      # no moments (blurred or missing throughout)
    c[::2, 2] = np.nan                    # never three consecutive frames
    w = moments_weights(c, 0.04)
    np.testing.assert_array_equal(w, [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(moments_weights(np.full((2, 3), 0.9), 0.04), [0.0, 0.0, 0.0])


def test_per_marker_process_noise():
    dt = 1 / 30
    F1, Q1 = DepthFilter(DepthParams(depth_accel_sigma_m_s2=4.0), (0.4, 0.4))._transition(dt)
    F3, Q3 = DepthFilter(DepthParams(depth_accel_sigma_m_s2=(4.0, 4.0, 4.0)), (0.4, 0.4))._transition(dt)
    np.testing.assert_array_equal(F1, F3)
    np.testing.assert_array_equal(Q1, Q3)
    sig = np.array([2.0, 10.0, 30.0])
    _, Q = DepthFilter(DepthParams(depth_accel_sigma_m_s2=tuple(sig)), (0.4, 0.4))._transition(dt)
    q = sig ** 2
    np.testing.assert_allclose(np.diag(Q)[:3], q * dt ** 4 / 4, rtol=1e-12)
    np.testing.assert_allclose(np.diag(Q)[3:6], q * dt ** 2, rtol=1e-12)
    np.testing.assert_allclose(np.diag(Q[:3, 3:6]), q * dt ** 3 / 2, rtol=1e-12)
    np.testing.assert_allclose(Q[:3, 3:6], Q[3:6, :3].T, rtol=0, atol=0)
    off = Q[:6, :6].copy()
    for i in range(3):
        for j in (i, i + 3):
            off[i, j] = off[j, i] = off[i + 3, j] = off[j, i + 3] = 0.0
    assert not off.any()                   # no coupling between markers
    ev = np.linalg.eigvalsh(Q[:6, :6])                 # rank 3: one white acceleration per marker
    assert np.all(ev >= -1e-12 * ev.max()) and np.sum(ev > 1e-9 * ev.max()) == 3
