"""Small synthetic images of square markers with exactly known centres and areas.

For tests and benchmarks of the detector, independent of the session simulator: each
square's pixel coverage is computed by 16x16 point sampling per pixel, so the true area
and centre are known to ~1e-3 px. Coordinates are OpenCV ``(u, v)`` with pixel centres at integers.
"""
from __future__ import annotations

import cv2
import numpy as np

from .geometry import project

_SS = 16


def square_corners(u_px: float, v_px: float, side_px: float, angle_rad: float = 0.0) -> np.ndarray:
    """(4, 2) corners (u, v) of a square centred at (u, v), rotated by ``angle_rad``."""
    h = side_px / 2.0
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    base = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
    R = np.array([[c, -s], [s, c]])
    return base @ R.T + [u_px, v_px]


def coverage(shape_hw, polygons, samples: int = _SS) -> np.ndarray:
    """Fraction of each pixel covered by the union of convex ``polygons`` ((k, 2) u/v px, any winding).

    Each pixel is sampled on a ``samples x samples`` grid of sub-pixel centres (an unbiased
    midpoint rule), with point-in-convex-polygon tests. Returns (H, W) float32.
    """
    H, W = shape_hw
    cov = np.zeros((H, W), np.float32)
    offs = (np.arange(samples) + 0.5) / samples - 0.5
    for poly in polygons:
        poly = np.asarray(poly, float)
        u0 = max(int(np.floor(poly[:, 0].min())) - 1, 0)
        v0 = max(int(np.floor(poly[:, 1].min())) - 1, 0)
        u1 = min(int(np.ceil(poly[:, 0].max())) + 2, W)
        v1 = min(int(np.ceil(poly[:, 1].max())) + 2, H)
        if u1 <= u0 or v1 <= v0:
            continue
        us = (np.arange(u0, u1)[:, None] + offs[None, :]).ravel()
        vs = (np.arange(v0, v1)[:, None] + offs[None, :]).ravel()
        V, U = np.meshgrid(vs, us, indexing="ij")
        inside_pos = np.ones(U.shape, bool)
        inside_neg = np.ones(U.shape, bool)
        for i in range(len(poly)):
            a, b = poly[i], poly[(i + 1) % len(poly)]
            cr = (b[0] - a[0]) * (V - a[1]) - (b[1] - a[1]) * (U - a[0])
            inside_pos &= cr >= 0
            inside_neg &= cr <= 0
        inside = (inside_pos | inside_neg).astype(np.float32)
        ph, pw = v1 - v0, u1 - u0
        frac = inside.reshape(ph, samples, pw, samples).mean(axis=(1, 3))
        cov[v0:v1, u0:u1] = np.maximum(cov[v0:v1, u0:u1], frac)
    return cov


def render(shape_hw=(480, 640), squares=(), marker_bgr=(40, 175, 50), background_bgr=(120, 115, 110),
           texture_dn: float = 10.0, noise_dn: float = 2.0, blur_sigma_px: float = 0.0, gain: float = 1.0,
           vignetting: float = 0.0, seed: int = 0) -> np.ndarray:
    """Render square markers on a textured, noisy background.

    Parameters
    ----------
    shape_hw : (int, int)
    squares : sequence of (u_px, v_px, side_px, angle_rad)
    marker_bgr, background_bgr : BGR colours (0-255)
    texture_dn : float
        Amplitude of a smooth random background texture, grey levels.
    noise_dn : float
        Per-pixel Gaussian noise std (after blur), grey levels.
    blur_sigma_px : float
        Gaussian blur (optics, focus) applied before the noise.
    gain : float
        Global lighting factor (1 = nominal).
    vignetting : float
        Relative brightness loss at the image corners (0 = none, 0.3 = 30 %).
    seed : int

    Returns
    -------
    ndarray (H, W, 3) uint8, BGR
    """
    rng = np.random.default_rng(seed)
    H, W = shape_hw
    bg = np.empty((H, W, 3), np.float32)
    bg[:] = background_bgr
    if texture_dn > 0:
        t = rng.standard_normal((H // 16 + 2, W // 16 + 2, 3), dtype=np.float32)
        t = cv2.resize(t, (W, H), interpolation=cv2.INTER_CUBIC)
        bg += texture_dn * t
    polys = [square_corners(*sq) for sq in squares]
    c = coverage((H, W), polys)[..., None]
    img = bg * (1 - c) + np.asarray(marker_bgr, np.float32) * c
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma_px)
    if vignetting > 0:
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
        img *= (1 - vignetting * r2)[..., None]
    img *= gain
    if noise_dn > 0:
        img += noise_dn * rng.standard_normal(img.shape, dtype=np.float32)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def leg_markers_camera(t_s: np.ndarray, thigh_m: float = 0.42, shank_m: float = 0.43, depth_m: float = 2.2,
                       offsets_m=((0, 0, -0.07), (0, 0, -0.05), (0, 0, -0.04)), out_of_plane_rad: float = 0.08):
    """A simple swinging right leg seen from its lateral side, in the camera frame.

    The hip is at ``(0, -0.25, depth_m)``; the thigh and shank swing (hip +-25 deg, knee
    0-60 deg flexion at 1 Hz) in the image plane, tilted out of it by up to
    ``out_of_plane_rad``. Returns ``p_joints (N, 3, 3)``, ``p_markers (N, 3, 3)``,
    ``R_camera_thigh (N, 3, 3)``, ``R_camera_shank (N, 3, 3)``.
    """
    t = np.asarray(t_s, float)
    w = 2 * np.pi * 1.0
    hip_a = 0.45 * np.sin(w * t)
    knee_f = 0.5 * (1 - np.cos(w * t + 0.6))
    tilt = out_of_plane_rad * np.sin(0.5 * w * t)

    def R_seg(angle, tilt_):
        # segment x points up (distal -> proximal): camera -y; z (left of a right leg) = +z_camera
        ca, sa = np.cos(angle), np.sin(angle)
        ct, st = np.cos(tilt_), np.sin(tilt_)
        x = np.stack([-sa * ct, -ca * ct, st * np.ones_like(ca)], -1)
        z0 = np.stack([np.zeros_like(ca), np.zeros_like(ca), np.ones_like(ca)], -1)
        z = z0 - np.sum(z0 * x, -1, keepdims=True) * x
        z /= np.linalg.norm(z, axis=-1, keepdims=True)
        y = np.cross(z, x)
        return np.stack([x, y, z], -1)

    Rt = R_seg(hip_a, tilt)
    Rs = R_seg(hip_a - knee_f, tilt)
    hip = np.stack([np.zeros_like(t), np.full_like(t, -0.25), np.full_like(t, depth_m)], -1)
    knee = hip + Rt @ np.array([-thigh_m, 0.0, 0.0])
    ankle = knee + Rs @ np.array([-shank_m, 0.0, 0.0])
    pj = np.stack([hip, knee, ankle], 1)
    o = np.asarray(offsets_m, float)
    pm = np.stack([hip + Rt @ o[0], knee + Rt @ o[1], ankle + Rs @ o[2]], 1)
    return pj, pm, Rt, Rs


def render_leg_frame(cam, p_markers_m: np.ndarray, R_segments, side_m: float = 0.05, **render_kw) -> np.ndarray:
    """Render the three square markers (camera frame centres (3, 3), each with its segment
    rotation (3, 3, 3)) through the session camera (``project``: distortion included)."""
    polys = []
    h = side_m / 2
    sq = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
    for c, R in zip(p_markers_m, R_segments):
        pts = c + sq @ np.asarray(R).T
        polys.append(project(pts, cam))
    H, W = cam.height_px, cam.width_px
    render_kw = dict(render_kw)
    seed = render_kw.pop("seed", 0)
    squares = render_kw.pop("extra_squares", ())
    base = render((H, W), squares=squares, seed=seed, **render_kw)
    c = coverage((H, W), polys)[..., None]
    col = np.asarray(render_kw.get("marker_bgr", (40, 175, 50)), np.float32) * render_kw.get("gain", 1.0)
    img = base.astype(np.float32) * (1 - c) + col * c
    rng = np.random.default_rng(seed + 1)
    vv, uu = np.nonzero(c[..., 0] > 0)
    img[vv, uu] += render_kw.get("noise_dn", 2.0) * rng.standard_normal((vv.size, 3), dtype=np.float32) * c[vv, uu]
    return np.clip(np.round(img), 0, 255).astype(np.uint8)
