"""Depth of a marker tilted away from the camera: the area shrinks with ``|n . r|``, which
the blob's second moments give back (legtrack.camera.depth, "Tilt from the blob's shape")."""
from __future__ import annotations

import numpy as np
import pytest

from legtrack.camera import geometry as geo
from legtrack.camera.depth import area_depth_m, cos_tilt_from_moments
from legtrack.camera.detect import MarkerDetector
from legtrack.camera.synth import coverage
from legtrack.io.model import CameraConfig
from legtrack.rotations import quat_from_rotvec, quat_to_matrix

SIDE_M = 0.05


def _camera(distortion=(0.0, 0.0, 0.0, 0.0, 0.0)):
    return CameraConfig(file="video.mp4", fps=30.0, width_px=640, height_px=480, fx_px=600.0, fy_px=600.0,
                        cx_px=319.5, cy_px=239.5, distortion=np.array(distortion, float),
                        q_world_camera=np.array([1.0, 0.0, 0.0, 0.0]), p_world_camera_m=np.zeros(3))


def _tilted_square_image(cam, p_camera_m, rotvec, seed=0):
    """A green square of side SIDE_M centred at ``p_camera_m``, its plane turned by
    ``rotvec`` from facing the camera, rendered by exact pixel coverage (its outline sampled
    densely so that the lens is followed). Returns the BGR image and the plane's normal."""
    R = quat_to_matrix(quat_from_rotvec(np.asarray(rotvec, float)))
    e1, e2, n = R[:, 0], R[:, 1], R[:, 2]
    h = SIDE_M / 2
    corners = [(-h, -h), (h, -h), (h, h), (-h, h)]
    pts = []
    for k in range(4):      # 40 points per edge: a convex polygon close to the projected outline
        (a1, a2), (b1, b2) = corners[k], corners[(k + 1) % 4]
        for s in np.linspace(0.0, 1.0, 40, endpoint=False):
            pts.append(p_camera_m + ((1 - s) * a1 + s * b1) * e1 + ((1 - s) * a2 + s * b2) * e2)
    uv = geo.project(np.array(pts), cam)
    c = coverage((cam.height_px, cam.width_px), [uv])[..., None]
    rng = np.random.default_rng(seed)
    img = np.float32([120, 115, 110]) * (1 - c) + np.float32([40, 175, 50]) * c
    img += 1.5 * rng.standard_normal(img.shape).astype(np.float32)
    return np.clip(np.round(img), 0, 255).astype(np.uint8), n


def _depths(cam, p, rotvec):
    img, n = _tilted_square_image(cam, np.asarray(p, float), rotvec)
    b = MarkerDetector().detect(img)
    assert len(b) == 1
    uv = np.array([[b.u_px[0], b.v_px[0]]])
    xy = geo.undistort_normalized(uv, cam)
    J = geo.pixel_jacobian(uv, cam)
    cov_n = J @ b.cov_px2 @ np.swapaxes(J, 1, 2)
    a_n = b.area_px * geo.area_scale(uv, cam)
    r = np.array([xy[0, 0], xy[0, 1], 1.0])
    cos_m = cos_tilt_from_moments(cov_n, xy)[0]
    A = SIDE_M ** 2
    return (float(area_depth_m(a_n, A, 1.0)[0]), float(area_depth_m(a_n, A, cos_m)[0]),
            float(area_depth_m(a_n, A, abs(n @ r))[0]), cos_m, abs(n @ r))


@pytest.mark.parametrize("p,rotvec", [
    ((0.0, 0.0, 2.0), (0.0, np.radians(50), 0.0)),          # on axis, turned 50 deg about y
    ((0.0, 0.0, 2.0), (np.radians(35), 0.0, 0.0)),          # ... 35 deg about x
    ((0.6, -0.3, 2.5), (np.radians(30), np.radians(-25), 0.3)),   # off axis, tilted both ways
    ((-0.5, 0.4, 1.8), (0.0, 0.0, 0.0)),                    # off axis, square to the optical axis
])
def test_depth_of_a_tilted_marker_from_its_moments(p, rotvec):
    z_true = p[2]
    z_flat, z_mom, z_known, cos_m, cos_true = _depths(_camera(), p, rotvec)
    # the paper's model (marker square to the camera) is biased by 1 / sqrt(cos) ...
    if cos_true < 0.9:
        assert abs(z_flat - z_true) > 0.05 * z_true, (z_flat, z_true)
    # ... the moments recover |n . r| and with it the depth (the true normal: the bound)
    assert cos_m == pytest.approx(cos_true, abs=0.01)
    assert abs(z_mom - z_true) < 0.01 * z_true, (z_mom, z_known, z_true)
    assert abs(z_known - z_true) < 0.006 * z_true


def test_tilt_from_moments_through_lens_distortion():
    cam = _camera((-0.08, 0.02, 0.0, 0.0, 0.0))
    z_flat, z_mom, z_known, cos_m, cos_true = _depths(cam, (0.7, 0.35, 2.2), (np.radians(40), np.radians(20), 0.0))
    assert cos_m == pytest.approx(cos_true, abs=0.015)
    assert abs(z_mom - 2.2) < 0.012 * 2.2


def test_cos_tilt_from_moments_analytic():
    """The closed form on exact ellipses: ``Sigma = c (G - b b^T)`` for a given normal."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        xy = rng.uniform(-0.6, 0.6, 2)
        n = rng.normal(size=3)
        n[2] = -abs(n[2]) - 0.3
        n /= np.linalg.norm(n)
        B = np.hstack([np.eye(2), -xy[:, None]])
        b = B @ n
        G = np.eye(2) + np.outer(xy, xy)
        Sigma = 3e-5 * (G - np.outer(b, b))
        r = np.array([xy[0], xy[1], 1.0])
        got = cos_tilt_from_moments(Sigma[None], xy[None], min_cos=0.0)[0]
        assert got == pytest.approx(abs(n @ r), rel=1e-9)
    assert np.isnan(cos_tilt_from_moments(np.zeros((1, 2, 2)), np.zeros((1, 2)))[0])
