"""Render the camera's view: a lab background (plain or cluttered), leg silhouettes, green square markers.

Geometry is 3D: every outline (tapered capsules for thigh and shank, a foot, the trunk,
the swinging arm, the 4 corners of each marker square) is a set of world points projected
with ``cv2.projectPoints`` (pinhole + OpenCV distortion), so markers are seen in
perspective. Pixel convention: ``(u, v) = (column, row)``, origin at the centre of the
top-left pixel (OpenCV's).

Markers (convex quadrilaterals) are filled with their exact pixel coverage
(:func:`polygon_coverage`, exact analytic areas), so the pixel
value is the fraction of the pixel covered and the rendered area is the polygon's area
(a rasteriser's fill, which also sets the boundary pixels, made markers ~3.5 % too large).
Silhouettes use OpenCV's anti-aliased fill. Motion blur averages ``blur_subframes``
renders spread over the exposure. Then lighting gain (slow drift), vignetting and Gaussian
pixel noise are applied, in that order, and the frame is rounded to 8 bits (BGR).
"""
from __future__ import annotations

import cv2
import numpy as np

from ..rotations import quat_rotate, quat_to_matrix

SS = 4          # supersampling factor per axis
SHIFT = 4       # fractional bits for cv2.fillPoly

# BGR colours (0-255). All non-marker colours have green - grey < 0 (the paper's detector
# thresholds green minus grey), so only markers and the distractor are "green".
COLOR_MARKER = np.array([50.0, 185.0, 45.0])
COLOR_GLARE = np.array([215.0, 226.0, 221.0])
COLOR_DISTRACTOR = np.array([55.0, 175.0, 60.0])
COLOR_NEAR_LEG = np.array([70.0, 42.0, 36.0])
COLOR_FAR_LEG = np.array([58.0, 40.0, 38.0])
COLOR_SHOE = np.array([30.0, 30.0, 32.0])
COLOR_TRUNK = np.array([95.0, 82.0, 128.0])
COLOR_SKIN = np.array([120.0, 150.0, 198.0])


def capsule_outline(length_m: float, r_prox_m: float, r_dist_m: float, n_arc: int = 7) -> np.ndarray:
    """Outline (K, 2) of a tapered capsule in a segment's (x, y) plane.

    The proximal joint is at (0, 0), the distal one at (-length, 0); x points proximally.
    """
    a_d = np.linspace(np.pi / 2, 3 * np.pi / 2, n_arc)
    a_p = np.linspace(-np.pi / 2, np.pi / 2, n_arc)
    dist = np.stack([-length_m + r_dist_m * np.cos(a_d), r_dist_m * np.sin(a_d)], -1)
    prox = np.stack([r_prox_m * np.cos(a_p), r_prox_m * np.sin(a_p)], -1)
    return np.concatenate([dist, prox])


# Foot outline in the shank frame (x up, y anterior), ankle joint at the origin, neutral.
FOOT_XY = np.array([[0.02, -0.045], [-0.055, -0.07], [-0.085, -0.04], [-0.085, 0.17], [-0.06, 0.19],
                    [-0.035, 0.12], [0.0, 0.05]])


def segment_points(p_origin, q_world_seg, xy, z: float = 0.0) -> np.ndarray:
    """World points (N, K, 3) of a planar outline ``xy`` (K, 2) in a segment frame at height z."""
    loc = np.concatenate([xy, np.full((len(xy), 1), z)], axis=1)          # (K, 3)
    n = p_origin.shape[0]
    q = np.repeat(q_world_seg[:, None, :], len(xy), axis=1)
    return p_origin[:, None, :] + quat_rotate(q, np.broadcast_to(loc, (n,) + loc.shape))


def foot_points(p_ankle, q_world_shank, ankle_angle_rad) -> np.ndarray:
    """The foot outline rotated by the ankle angle (dorsiflexion positive = toe up)."""
    th = -np.asarray(ankle_angle_rad)[:, None]
    c, s = np.cos(th), np.sin(th)
    x = c * FOOT_XY[None, :, 0] - s * FOOT_XY[None, :, 1]
    y = s * FOOT_XY[None, :, 0] + c * FOOT_XY[None, :, 1]
    loc = np.stack([x, y, np.zeros_like(x)], -1)
    q = np.repeat(q_world_shank[:, None, :], loc.shape[1], axis=1)
    return p_ankle[:, None, :] + quat_rotate(q, loc)


def limb_points(p_a, p_b, r_a: float, r_b: float, toward_camera, n_arc: int = 7) -> np.ndarray:
    """Capsule (N, K, 3) from ``p_a`` to ``p_b`` in the plane facing ``toward_camera`` (3,)."""
    d = p_b - p_a
    L = np.linalg.norm(d, axis=-1, keepdims=True)
    ex = -d / L                                       # from b to a, like a segment's x
    ey = np.cross(toward_camera, ex)
    ey /= np.linalg.norm(ey, axis=-1, keepdims=True)
    out = []
    for k in range(p_a.shape[0]):
        xy = capsule_outline(float(L[k, 0]), r_a, r_b, n_arc)
        out.append(p_a[k] + xy[:, :1] * ex[k] + xy[:, 1:] * ey[k])
    return np.stack(out)


def marker_corners(p_centre, q_world_seg, side_m: float) -> np.ndarray:
    """The 4 corners (N, 4, 3) of a square marker in its segment's x-y plane."""
    h = side_m / 2
    loc = np.array([[h, h, 0.0], [-h, h, 0.0], [-h, -h, 0.0], [h, -h, 0.0]])
    n = p_centre.shape[0]
    q = np.repeat(q_world_seg[:, None, :], 4, axis=1)
    return p_centre[:, None, :] + quat_rotate(q, np.broadcast_to(loc, (n, 4, 3)))


class Camera:
    """Pinhole + OpenCV distortion; ``project(p_world)`` -> ``(uv (...,2), z_cam (...))``."""

    def __init__(self, K, dist, q_world_camera, p_world_camera_m, width_px: int, height_px: int):
        self.K = np.asarray(K, float)
        self.dist = np.asarray(dist, float)
        self.R_wc = quat_to_matrix(q_world_camera)
        self.p_wc = np.asarray(p_world_camera_m, float)
        self.w, self.h = int(width_px), int(height_px)

    def to_camera(self, p_world) -> np.ndarray:
        return (np.asarray(p_world, float) - self.p_wc) @ self.R_wc

    def project_camera(self, pc) -> np.ndarray:
        shp = pc.shape[:-1]
        pts = np.ascontiguousarray(pc.reshape(-1, 3), dtype=np.float64)
        if pts.shape[0] == 0:
            return np.zeros(shp + (2,))
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.dist)
        return uv.reshape(shp + (2,))

    def project(self, p_world):
        pc = self.to_camera(p_world)
        return self.project_camera(pc), pc[..., 2]


def make_background(width: int, height: int, horizon_v: float, rng: np.random.Generator) -> np.ndarray:
    """A textured (not green) lab background: wall with panels and a tiled floor. float32 BGR."""
    H, W = height, width
    # low-frequency luminance texture
    small = rng.standard_normal((H // 16 + 2, W // 16 + 2)).astype(np.float32)
    tex = cv2.resize(small, (W, H), interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur(rng.standard_normal((H, W)).astype(np.float32), (0, 0), 1.2)
    lum = 1.0 + 0.05 * tex + 0.04 * fine
    v = np.arange(H)[:, None]
    u = np.arange(W)[None, :]
    img = np.empty((H, W, 3), np.float32)
    wall = np.array([172.0, 184.0, 196.0], np.float32)
    floor = np.array([112.0, 118.0, 124.0], np.float32)
    is_floor = (v > horizon_v)
    img[:] = np.where(is_floor[..., None], floor, wall)
    # wall panels: darker vertical strips and a skirting board; floor tile lines
    panel = ((u % 160) < 3) & ~is_floor
    img[np.broadcast_to(panel, (H, W))] *= 0.82
    skirting = (v > horizon_v - 10) & (v <= horizon_v)
    img[np.broadcast_to(skirting, (H, W))] = np.array([150.0, 150.0, 160.0], np.float32)
    tiles = is_floor & (((u + (v - horizon_v) * 1.7).astype(int) % 110) < 2)
    img[np.broadcast_to(tiles, (H, W))] *= 0.85
    # a poster (blue/red, not green)
    img[60:150, 40:120] = np.array([150.0, 90.0, 70.0], np.float32)
    img[75:135, 55:105] = np.array([60.0, 60.0, 170.0], np.float32)
    return img * lum[..., None]


def _non_green(bgr: np.ndarray, margin: float = 6.0) -> np.ndarray:
    """Colours (..., 3) with their green lowered to ``margin`` below their grey (not marker-like)."""
    b, g, r = bgr[..., 0], bgr[..., 1], bgr[..., 2]
    g_max = (0.299 * r + 0.114 * b - margin) / 0.413        # g <= grey - margin
    return np.stack([b, np.minimum(g, np.maximum(g_max, 0.0)), r], -1)


def make_textured_background(width: int, height: int, horizon_v: float, rng: np.random.Generator) -> np.ndarray:
    """A cluttered lab background (``SimParams.background = "textured"``), float32 BGR.

    On top of :func:`make_background`: a brick wall section, posters and shelves (random
    rectangles of random colours, some with stripes and print-like detail), wooden floor
    planks with grain, and fine luminance texture; all drawn from ``rng`` (a new scene per
    seed). No colour is marker-like: green stays at least 6 grey levels below grey, as in a
    lab whose walls were checked for green objects, but edges, texture and chroma raise the
    colour-difference image's noise as a real wall does.
    """
    H, W = height, width
    img = make_background(W, H, horizon_v, rng)
    v = np.arange(H)[:, None].astype(np.float32)
    u = np.arange(W)[None, :].astype(np.float32)
    hv = int(np.clip(horizon_v, 1, H - 1))
    # brick section on the wall
    bx0 = int(rng.uniform(0, W * 0.5)); bx1 = int(min(W, bx0 + rng.uniform(W * 0.3, W * 0.7)))
    bh, bw = rng.uniform(9, 16), rng.uniform(22, 40)
    row = np.floor(v / bh)
    mortar = ((v % bh) < 1.5) | (((u + (row % 2) * bw / 2) % bw) < 1.5)
    brick_col = _non_green(np.array([70.0, 85.0, 150.0]) + rng.normal(0, 12, 3))
    brick_var = 1.0 + 0.12 * np.sin(row * 12.9898 + np.floor((u + (row % 2) * bw / 2) / bw) * 78.233)
    brick = np.where(mortar[..., None], np.float32(175.0), brick_col * brick_var[..., None])
    region = np.zeros((H, W), bool)
    region[:hv - 10, bx0:bx1] = True
    img[region] = brick[region]
    # posters, boxes and shelves
    for _ in range(int(rng.integers(25, 45))):
        w = int(rng.uniform(8, 130)); h = int(rng.uniform(6, 110))
        x0 = int(rng.uniform(-w / 2, W - w / 2)); y0 = int(rng.uniform(-h / 2, H - h / 2))
        xa, xb, ya, yb = max(x0, 0), min(x0 + w, W), max(y0, 0), min(y0 + h, H)
        if xb <= xa or yb <= ya:
            continue
        col = _non_green(rng.uniform(15, 240, 3))
        img[ya:yb, xa:xb] = col
        kind = rng.integers(0, 3)
        if kind == 1:   # stripes
            per = rng.uniform(3, 14)
            col2 = _non_green(rng.uniform(15, 240, 3))
            sub = ((np.arange(ya, yb)[:, None] + 0 * np.arange(xa, xb)[None, :]) % per) < per / 2
            img[ya:yb, xa:xb][sub] = col2
        elif kind == 2:  # print-like detail: small dark marks
            k = int(rng.integers(5, 30))
            for _ in range(k):
                mx, my = int(rng.uniform(xa, xb)), int(rng.uniform(ya, yb))
                img[my:my + int(rng.uniform(1, 4)), mx:mx + int(rng.uniform(2, 10))] = _non_green(rng.uniform(5, 90, 3))
    # wooden floor planks with grain
    plank = rng.uniform(18, 30)
    along = u + (v - hv) * rng.uniform(0.8, 2.0)
    grain = 0.9 + 0.08 * np.sin(v * 0.9 + 3.0 * np.sin(along * 0.05)) + 0.05 * np.sin(along * 0.31)
    wood = _non_green(np.array([60.0, 95.0, 140.0]) + rng.normal(0, 10, 3))
    seams = (along % (plank * 3)) < 1.5
    floor = np.where(seams[..., None], np.float32(40.0), wood * grain[..., None])
    img[hv:] = floor[hv:]
    # fine luminance texture (plaster, fabric)
    fine = cv2.GaussianBlur(rng.standard_normal((H, W)).astype(np.float32), (0, 0), 0.7)
    img *= (1.0 + 0.07 * fine)[..., None]
    return np.clip(img, 0.0, 255.0).astype(np.float32)


def vignette_map(width: int, height: int, strength: float) -> np.ndarray:
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    r2 = ((u - (width - 1) / 2) ** 2 + (v - (height - 1) / 2) ** 2) / (((width - 1) / 2) ** 2 + ((height - 1) / 2) ** 2)
    return (1.0 - strength * r2).astype(np.float32)[..., None]


def polygon_coverage(uv: np.ndarray, shape_hw) -> np.ndarray:
    """Exact fraction (H, W) float32 of each pixel covered by the convex polygon ``uv`` (K, 2).

    Pixel ``(v, u)`` is the square ``[u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]``. With
    ``A(x, y)`` the polygon's area in the quadrant ``u <= x, v <= y`` (computed exactly
    by Green's theorem, ``A = sum of the integrals of u dv`` over the polygon's edges clipped
    to the quadrant plus ``x`` times the polygon's chord on the line ``u = x`` below ``y``),
    a pixel's coverage is the second difference of ``A`` at its four corners. Exact to
    rounding (float64), any winding, no boundary-pixel bias (unlike a rasteriser's fill).
    """
    return polygon_coverages([uv], [shape_hw])[0]


def polygon_coverages(uvs, shapes_hw) -> list:
    """:func:`polygon_coverage` of each convex polygon ``uvs[m]`` (K, 2) over its own
    ``shapes_hw[m]``, the polygons of one K computed together (one set of array operations on
    a grid of the largest shape; each pixel's value is the same as alone, bit for bit).

    Returns
    -------
    list of ndarray
        Per polygon its (H, W) float32 coverage.
    """
    uvs = [np.asarray(uv, float) for uv in uvs]
    if len({uv.shape for uv in uvs}) > 1:
        return [polygon_coverages([uv], [shp])[0] for uv, shp in zip(uvs, shapes_hw)]
    oriented = []
    for uv in uvs:              # orient so that the integral of u dv is positive
        a, b = uv, np.roll(uv, -1, axis=0)
        oriented.append(uv[::-1] if np.sum((a[:, 0] + b[:, 0]) * (b[:, 1] - a[:, 1])) < 0 else uv)
    a = np.stack(oriented)                          # (M, K, 2)
    b = np.roll(a, -1, axis=1)
    H = max(int(shp[0]) for shp in shapes_hw)
    W = max(int(shp[1]) for shp in shapes_hw)
    xs = np.arange(W + 1) - 0.5                     # pixel corner columns
    ys = np.arange(H + 1) - 0.5                     # pixel corner rows
    du, dv = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]   # (M, K)

    def t_range(p0, d, bound):
        """Parameter interval [lo, hi] (M, K, n) of the edges where p0 + t d <= bound."""
        with np.errstate(divide="ignore", invalid="ignore"):
            tb = (bound[None, None, :] - p0[..., None]) / d[..., None]
        lo = np.where(d[..., None] < 0, tb, 0.0)
        hi = np.where(d[..., None] > 0, tb, 1.0)
        flat = (d[..., None] == 0)
        inside = p0[..., None] <= bound[None, None, :]
        lo = np.where(flat, np.where(inside, 0.0, 1.0), lo)
        hi = np.where(flat, np.where(inside, 1.0, 0.0), hi)
        return np.clip(lo, 0.0, 1.0), np.clip(hi, 0.0, 1.0)

    ulo, uhi = t_range(a[..., 0], du, xs)           # (M, K, W+1)
    vlo, vhi = t_range(a[..., 1], dv, ys)           # (M, K, H+1)
    t0 = np.maximum(ulo[:, :, None, :], vlo[:, :, :, None])    # (M, K, H+1, W+1)
    t1 = np.minimum(uhi[:, :, None, :], vhi[:, :, :, None])
    t1 = np.maximum(t1, t0)
    u_mid = a[..., 0, None, None] + 0.5 * (t0 + t1) * du[..., None, None]
    A = np.sum(u_mid * (t1 - t0) * dv[..., None, None], axis=1)   # (M, H+1, W+1)
    # the chord of the polygon on u = x: [c_lo, c_hi]
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = (xs[None, None, :] - a[..., 0, None]) / du[..., None]  # (M, K, W+1)
    hit = (du[..., None] != 0) & (tx >= 0) & (tx <= 1)
    vc = a[..., 1, None] + tx * dv[..., None]
    c_lo = np.min(np.where(hit, vc, np.inf), axis=1)          # (M, W+1)
    c_hi = np.max(np.where(hit, vc, -np.inf), axis=1)
    chord = np.clip(np.minimum(c_hi[:, None, :], ys[None, :, None]) - c_lo[:, None, :], 0.0, None)
    chord = np.where(np.isfinite(chord), chord, 0.0)
    A += xs[None, None, :] * chord
    cov = A[:, 1:, 1:] - A[:, :-1, 1:] - A[:, 1:, :-1] + A[:, :-1, :-1]
    cov = np.clip(cov, 0.0, 1.0).astype(np.float32)
    return [np.ascontiguousarray(cov[m, :int(shp[0]), :int(shp[1])]) for m, shp in enumerate(shapes_hw)]


def coverage_box(uv: np.ndarray, shape_hw):
    """The block ``(u0, u1, v0, v1)`` of an image of ``shape_hw`` that :func:`fill_coverage`
    blends polygon ``uv`` (K, 2) into (its bounding box, a pixel wider, clipped to the image),
    or ``None`` when it draws nothing (a coordinate not finite, or the box outside)."""
    H, W = int(shape_hw[0]), int(shape_hw[1])
    if not np.all(np.isfinite(uv)):
        return None
    u0 = int(np.floor(uv[:, 0].min() - 1)); u1 = int(np.ceil(uv[:, 0].max() + 2))
    v0 = int(np.floor(uv[:, 1].min() - 1)); v1 = int(np.ceil(uv[:, 1].max() + 2))
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, W), min(v1, H)
    if u1 <= u0 or v1 <= v0:
        return None
    return u0, u1, v0, v1


def exact_coverages(uvs, shape_hw) -> list:
    """For each convex polygon of ``uvs``: ``(box, coverage)``, what :func:`fill_coverage`
    computes for it (``exact=True``) in an image of ``shape_hw``, all computed together
    (:func:`polygon_coverages`); ``None`` for one that draws nothing. Pass each as
    ``fill_coverage(..., coverage=...)``."""
    boxes = [coverage_box(uv, shape_hw) for uv in uvs]
    todo = [k for k, bx in enumerate(boxes) if bx is not None]
    covs = polygon_coverages([np.asarray(uvs[k], float) - [boxes[k][0], boxes[k][2]] for k in todo],
                             [(boxes[k][3] - boxes[k][2], boxes[k][1] - boxes[k][0]) for k in todo]) if todo else []
    out = [None] * len(uvs)
    for k, c in zip(todo, covs):
        out[k] = (boxes[k], c)
    return out


def fill_coverage(img: np.ndarray, uv: np.ndarray, color: np.ndarray, exact: bool = True,
                  coverage=False) -> None:
    """Blend ``color`` into ``img`` (float32 H x W x 3) over polygon ``uv`` (K, 2), in place.

    ``exact``: the alpha of each pixel is the convex polygon's coverage of the pixel
    (:func:`polygon_coverage`; used for markers, whose centroids and areas are measured).
    Otherwise OpenCV's anti-aliased fill at native resolution (silhouettes, any polygon;
    its edges are approximate, which is harmless there). ``coverage``: with ``exact``, the
    polygon's entry of :func:`exact_coverages` for this image's shape, computed beforehand.
    """
    if img.strides[1:] != (3 * img.itemsize, img.itemsize):
        raise ValueError("fill_coverage: img must have contiguous pixels of 3 channels (an H x W x 3 array or a "
                         "block of one)")
    if exact and coverage is not False:
        if coverage is None:
            return
        (u0, u1, v0, v1), cov = coverage
    else:
        box = coverage_box(uv, img.shape[:2])
        if box is None:
            return
        u0, u1, v0, v1 = box
    h, w = v1 - v0, u1 - u0
    if exact:
        if coverage is False:
            cov = polygon_coverage(uv - [u0, v0], (h, w))
        a = np.repeat(cov, 3, axis=1)
    else:
        ss = (uv - [u0, v0]) * (1 << SHIFT)
        a8 = np.zeros((h, w), np.uint8)
        cv2.fillPoly(a8, [np.round(ss).astype(np.int32).reshape(-1, 1, 2)], 255, lineType=cv2.LINE_AA, shift=SHIFT)
        a = np.repeat(a8, 3, axis=1).astype(np.float32)
        a *= np.float32(1.0 / 255.0)
    # (h, w * 3) views, each pixel's alpha repeated over its channels and the colour tiled along
    # the row: contiguous inner loops (a broadcast over a trailing axis of 3 runs numpy's inner
    # loop once per pixel, several times slower); the same operations on the same values.
    sub = img[v0:v1, u0:u1].reshape(h, w * 3)
    row = np.empty((w, 3), np.float32)
    row[:] = color
    blend = np.subtract(row.reshape(w * 3), sub)
    blend *= a
    sub += blend


def polygon_overlap_fraction(poly_a: np.ndarray, polys_b) -> float:
    """Fraction of convex polygon ``poly_a`` (K, 2) covered by the convex polygons ``polys_b``."""
    pa = np.ascontiguousarray(poly_a, np.float32)
    area = abs(cv2.contourArea(pa))
    if area <= 0:
        return 0.0
    cov = 0.0
    for pb in polys_b:
        pb = np.ascontiguousarray(pb, np.float32)
        hull = cv2.convexHull(pb)
        inter, _ = cv2.intersectConvexConvex(pa, hull.reshape(-1, 2))
        cov += max(float(inter), 0.0)
    return min(cov / area, 1.0)
