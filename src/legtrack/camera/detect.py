"""Colour-marker detection (paper section 3.1) with sub-pixel, contrast-normalised blobs.

Image coordinates: OpenCV ``(u, v)`` = (column, row), origin at the centre of the top-left
pixel. NumPy arrays are indexed ``[row, col]`` = ``[v, u]``.

Per frame:

1. Colour difference ``d = C - grey + 64`` (uint8, saturating), ``C`` the marker's colour
   channel, ``grey = 0.299 R + 0.587 G + 0.114 B`` (the paper's "subtract the grey frame").
   The +64 offset keeps negative differences (skin, red clothes) so that background noise
   is not half-rectified.
2. Whole-frame part at half resolution (``cv2.resize`` INTER_AREA on the BGR frame): a
   threshold ``T = median + max(min(k * 1.4826 * MAD, (top - median) / 2), min_contrast)``
   from the histogram of the frame's own difference image (every 2nd pixel; adapts to noise
   and to overall lighting; ``top`` its brightest value, so that a textured wall's spread
   cannot lift the threshold above a marker's plateau),
   then, on the bounding box of the pixels above it only, a 3x3 closing (merges a marker
   split by a highlight or a thin occluder) and connected components (``CCL_GRANA``).
3. Per blob, at full resolution in a window around it (the numba kernel
   :func:`_measure_window`, NumPy reference :func:`measure_window_reference`):
   a plane fitted to the background ring (shading, vignetting), the marker plateau (10 %
   trimmed mean of the eroded half-contrast mask), the coverage ``c = (d - bg) / (plateau - bg)``; the
   sub-pixel area is ``sum(c)`` over the blob's support (the half-contrast mask dilated by
   ``grow_px``; linear, not clipped: blur, chroma subsampling and
   compression move intensity around but conserve its integral, and noise averages out) and
   the centroid is the coverage-weighted mean. Because ``c`` is normalised by the blob's
   own contrast, a global lighting drift or a dim corner changes neither area nor centroid.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from numba import njit

from .._jit import inner

#: BGR channel index of each marker colour.
CHANNEL = {"blue": 0, "green": 1, "red": 2}
#: Offset added to the colour difference so that negative values survive in uint8.
D_OFFSET = 64.0
_GREY_BGR = np.array([0.114, 0.587, 0.299])


@dataclass(frozen=True)
class DetectParams:
    """Parameters of the marker detector.

    Attributes
    ----------
    color : str
        Marker colour: ``"green"``, ``"red"`` or ``"blue"``. Default ``"green"``.
    threshold_k_mad : float
        Threshold above the frame's median colour difference, in robust standard deviations
        (1.4826 MAD) of that difference. Default 8.
    min_contrast_dn : float
        Smallest threshold above the median, in grey levels (0-255) of the colour difference.
        Default 15.
    min_plateau_dn : float
        Blobs whose plateau is less than this above their background are dropped. Default 12.
    min_area_px : float
        Smallest blob area kept, full-resolution pixels. Default 6.
    max_area_px : float
        Largest blob area kept, pixels. Default 40000.
    margin_px : int
        Window margin around a blob's bounding box (full resolution), pixels. Default 8.
    max_blobs : int
        Most blobs measured per frame (largest first). Default 24.
    grow_px : int
        The summed support is the half-contrast mask dilated by this many pixels (to include
        the blur tails; more also sums more background texture). Default 2.
    ring_gap_px : int
        The background ring starts ``grow_px + ring_gap_px`` pixels from the thresholded
        blob (chessboard distance greater than that). Default 1.
    ring_width_px : int
        The ring is ``ring_width_px`` pixels wide (chessboard distance ``grow_px + ring_gap_px
        + 1`` to ``grow_px + ring_gap_px + ring_width_px``); 0 runs it to the window's edge
        (``margin_px``). A marker sits on a limb a few marker sides wide: a ring reaching
        past the limb's edge fits the plane to two surfaces (limb and wall, whose colour
        differences differ by 10-25 grey levels), and the background under the marker comes
        out too low by a few per cent of the contrast, summed over the support (measured
        with the true projected area, ``bench/camera_error_budget.py``, 11 px markers, MJPG,
        clean walk, tuning seed 100, knee / ankle: area ratio 1.039 / 1.042, sd 0.033 /
        0.020 with the ring at gap 3 to the window edge; 1.001 / 1.009, sd 0.015 / 0.017
        with gap 1, width 1). Default 1.
    """

    color: str = "green"
    threshold_k_mad: float = 8.0
    min_contrast_dn: float = 15.0
    min_plateau_dn: float = 12.0
    min_area_px: float = 6.0
    max_area_px: float = 40000.0
    margin_px: int = 8
    max_blobs: int = 24
    grow_px: int = 2
    ring_gap_px: int = 1
    ring_width_px: int = 1

    def __post_init__(self):
        if self.color not in CHANNEL:
            raise ValueError(f"color must be one of {sorted(CHANNEL)}, got {self.color!r}")


@dataclass(frozen=True)
class Blobs:
    """Blobs found in one frame (``n`` of them), full-resolution pixel units.

    Attributes
    ----------
    u_px, v_px : ndarray (n,)
        Coverage-weighted centroid (column, row), pixels.
    area_px : ndarray (n,)
        Sub-pixel, contrast-normalised area, pixels^2.
    n_thresholded_px : ndarray (n,)
        Plain count of the blob's pixels above half its contrast (the paper's thresholded
        area with the best threshold for this blob), for comparison.
    contrast_dn : ndarray (n,)
        Plateau minus background of the colour difference, grey levels.
    background_dn : ndarray (n,)
        Background level at the centroid (difference image, includes the +64 offset).
    noise_dn : ndarray (n,)
        Robust std of the background ring, grey levels.
    cov_px2 : ndarray (n, 2, 2)
        Coverage-weighted second central moments ``[[uu, uv], [uv, vv]]``, pixels^2
        (a square of side s has ``s^2/12`` on the diagonal).
    bbox : ndarray (n, 4) int
        ``u0, v0, u1, v1`` (inclusive-exclusive) of the measurement window.
    threshold_dn : float
        The frame's threshold (difference image units, with offset), for diagnostics.
    """

    u_px: np.ndarray
    v_px: np.ndarray
    area_px: np.ndarray
    n_thresholded_px: np.ndarray
    contrast_dn: np.ndarray
    background_dn: np.ndarray
    noise_dn: np.ndarray
    cov_px2: np.ndarray
    bbox: np.ndarray
    threshold_dn: float = float("nan")

    def __len__(self) -> int:
        return int(self.u_px.shape[0])

    @functools.cached_property
    def elongation(self) -> np.ndarray:
        """(n,) ratio of the larger to the smaller principal std (1 for a square; computed once)."""
        if len(self) == 0:
            return np.zeros(0)
        a, b, c = self.cov_px2[:, 0, 0], self.cov_px2[:, 0, 1], self.cov_px2[:, 1, 1]
        m, r = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)     # eigenvalues m -+ r of [[a, b], [b, c]]
        return np.sqrt(np.maximum(m + r, 1e-9) / np.maximum(m - r, 1e-9))

    @property
    def side_from_moments_px(self) -> np.ndarray:
        """(n,) side of the square with the same second moments (``sqrt(12 * sqrt(det))``)."""
        if len(self) == 0:
            return np.zeros(0)
        det = np.maximum(np.linalg.det(self.cov_px2), 0.0)
        return np.sqrt(12.0 * np.sqrt(det))

    @staticmethod
    def empty(threshold_dn: float = float("nan")) -> "Blobs":
        z = np.zeros(0)
        return Blobs(z, z, z, z, z, z, z, np.zeros((0, 2, 2)), np.zeros((0, 4), int), threshold_dn)

    def select(self, idx) -> "Blobs":
        idx = np.asarray(idx, int)
        return Blobs(self.u_px[idx], self.v_px[idx], self.area_px[idx], self.n_thresholded_px[idx],
                     self.contrast_dn[idx], self.background_dn[idx], self.noise_dn[idx], self.cov_px2[idx],
                     self.bbox[idx], self.threshold_dn)


def difference_matrix(color: str) -> np.ndarray:
    """The 1x4 ``cv2.transform`` matrix giving ``C - grey + 64`` from a BGR pixel."""
    m = -_GREY_BGR.copy()
    m[CHANNEL[color]] += 1.0
    return np.array([[m[0], m[1], m[2], D_OFFSET]], np.float32)


def colour_difference(frame_bgr: np.ndarray, color: str) -> np.ndarray:
    """Colour-difference image ``C - grey + 64`` (uint8, saturated), shape (H, W)."""
    return cv2.transform(frame_bgr, difference_matrix(color))


def _hist_threshold(d_small: np.ndarray, p: DetectParams) -> float:
    h = cv2.calcHist([d_small], [0], None, [256], [0, 256]).ravel()
    c = np.cumsum(h)
    n = c[-1]
    med = float(np.searchsorted(c, 0.5 * n))
    dev = np.abs(np.arange(256) - med)
    order = np.argsort(dev, kind="stable")
    cd = np.cumsum(h[order])
    mad = float(dev[order][np.searchsorted(cd, 0.5 * n)])
    # On a textured, colourful wall the MAD measures the wall, not the noise, and k MAD can
    # rise above the markers' own contrast. The threshold never exceeds half-way to the
    # frame's brightest difference (a marker's plateau when one is in view), so a marker
    # stays above it; where the MAD rule is lower (plain walls) it is unchanged.
    top = float(np.nonzero(h)[0][-1])
    return med + max(min(p.threshold_k_mad * 1.4826 * mad, 0.5 * (top - med)), p.min_contrast_dn)


@njit(cache=True, nogil=True)
def _hist_threshold_kernel(d_small, k_mad, min_contrast_dn):
    """:func:`_hist_threshold` in one compiled pass (the same threshold, to the last bit):
    the histogram of ``d_small`` (uint8, any shape), its median bin, the smallest distance
    from it holding half the pixels (the MAD), its brightest bin."""
    h = np.zeros(256, np.int64)
    for x in d_small.ravel():
        h[x] += 1
    n = d_small.size
    half = 0.5 * n
    c = 0
    med = 0
    for i in range(256):
        c += h[i]
        if c >= half:
            med = i
            break
    c = h[med]
    mad = 0
    while c < half:
        mad += 1
        if med - mad >= 0:
            c += h[med - mad]
        if med + mad <= 255:
            c += h[med + mad]
    top = 255
    while top > 0 and h[top] == 0:
        top -= 1
    return med + max(min(k_mad * 1.4826 * mad, 0.5 * (top - med)), min_contrast_dn)


# ----------------------------------------------------------------------------------------
# Per-window measurement: NumPy reference and numba kernel (must agree, see tests).
# ----------------------------------------------------------------------------------------

_NOUT = 12  # u, v, area, contrast, bg, noise, muu, muv, mvv, ncore, ok, n_half


def _shift_and(mask: np.ndarray, dilate: bool) -> np.ndarray:
    """One 3x3 dilation (or erosion; outside the window counts as False) of a bool mask."""
    h, w = mask.shape
    out = np.zeros_like(mask) if dilate else mask.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            sh = np.zeros_like(mask)
            ys0, ys1 = max(0, -dy), h - max(0, dy)
            xs0, xs1 = max(0, -dx), w - max(0, dx)
            sh[ys0:ys1, xs0:xs1] = mask[ys0 + dy:ys1 + dy, xs0 + dx:xs1 + dx]
            if dilate:
                out |= sh
            else:
                out &= sh
    return out


def measure_window_reference(d: np.ndarray, ring: np.ndarray, own: np.ndarray, near: np.ndarray,
                             erode: int, grow: int) -> np.ndarray:
    """Measure one blob in a window (readable NumPy version of :func:`_measure_window`).

    Parameters
    ----------
    d : ndarray (h, w) float64
        Colour difference in the window.
    ring : ndarray (h, w) bool
        Background pixels (outside the dilated blob and outside other blobs).
    own : ndarray (h, w) bool
        Thresholded pixels of this blob.
    near : ndarray (h, w) bool
        Where this blob's pixels may be (its dilated mask, minus other blobs).
    erode : int
        Erosion (3x3 steps) of the half-contrast mask giving the plateau core.
    grow : int
        Dilation (3x3 steps) of the half-contrast mask giving the summed support (blur tails).

    Returns
    -------
    ndarray (12,)
        ``u, v`` (window coordinates, px), area (px^2), contrast, background at the centroid,
        background noise std, second moments ``uu, uv, vv`` (px^2), core pixel count, ok flag,
        count of pixels above half the contrast (a plain thresholded area).

    Notes
    -----
    Every mask that decides which pixels count is relative to the blob's own contrast (half
    of its plateau), so a global gain (lighting drift, vignetting) changes nothing.
    """
    out = np.full(_NOUT, np.nan)
    h, w = d.shape
    vv, uu = np.nonzero(ring)
    if vv.size < 8 or not own.any():
        out[10] = 0.0
        return out
    vals = d[vv, uu]
    A = np.column_stack([np.ones(vv.size), uu.astype(float), vv.astype(float)])
    coef = np.linalg.solve(A.T @ A, A.T @ vals)          # background plane bg = a + b u + c v
    res = vals - A @ coef
    mad = 1.4826 * np.median(np.abs(res - np.median(res)))
    keep = np.abs(res) <= max(3.0 * mad, 0.5)           # one robust refit without outliers
    if keep.sum() >= 8:
        Ak = A[keep]
        coef = np.linalg.solve(Ak.T @ Ak, Ak.T @ vals[keep])
        res = vals[keep] - Ak @ coef
    noise = np.sqrt(np.mean(res ** 2))
    V, U = np.mgrid[0:h, 0:w].astype(float)
    r = d - (coef[0] + coef[1] * U + coef[2] * V)
    p_hi = np.percentile(r[own], 90.0)
    core = (r > 0.5 * p_hi) & near
    for _ in range(erode):
        core = _shift_and(core, False)
    ncore = int(core.sum())
    plateau = _trimmed_mean(r[core]) if ncore >= 3 else p_hi
    if not plateau > 0:
        out[10] = 0.0
        return out
    support = (r > 0.5 * plateau) & near
    n_half = float(support.sum())
    for _ in range(grow):
        support = _shift_and(support, True)
    support &= near
    c = np.where(support, r / plateau, 0.0)             # coverage, linear (not clipped)
    area = c.sum()
    wgt = np.maximum(c, 0.0)
    sw = wgt.sum()
    cu = (wgt * U).sum() / sw
    cv = (wgt * V).sum() / sw
    muu = (wgt * (U - cu) ** 2).sum() / sw
    muv = (wgt * (U - cu) * (V - cv)).sum() / sw
    mvv = (wgt * (V - cv) ** 2).sum() / sw
    bg = coef[0] + coef[1] * cu + coef[2] * cv
    out[:] = (cu, cv, area, plateau, bg, noise, muu, muv, mvv, ncore, 1.0, n_half)
    return out


@inner()
def _sort_in_place(a, n):
    """Heapsort ``a[:n]`` (float64) ascending, NaN last: ``np.sort``'s values, written out so
    that numba compiles a loop instead of its generic sort."""
    for start in range(n // 2 - 1, -1, -1):
        _sift_down(a, start, n)
    for end in range(n - 1, 0, -1):
        t = a[0]
        a[0] = a[end]
        a[end] = t
        _sift_down(a, np.int64(0), end)


@inner()
def _sift_down(a, i, n):
    while True:
        c = 2 * i + 1
        if c >= n:
            return
        if c + 1 < n and _less(a[c], a[c + 1]):
            c += 1
        if not _less(a[i], a[c]):
            return
        t = a[i]
        a[i] = a[c]
        a[c] = t
        i = c


@inner()
def _less(x, y):
    # the order of np.sort: NaN after every number
    return x < y or (y != y and x == x)


@inner()
def _median_sorted(b, n):
    """``np.median`` of the sorted ``b[:n]`` (n >= 1)."""
    h = n // 2
    if n % 2 == 1:
        return b[h]
    return (b[h - 1] + b[h]) / 2


@inner()
def _percentile90_sorted(b, n):
    """``np.percentile(b[:n], 90)`` (linear interpolation, NaN if any is NaN) of the sorted ``b[:n]``."""
    if b[n - 1] != b[n - 1]:
        return np.nan
    if n == 1:
        return b[0] if math.isfinite(b[0]) else np.nan
    rank = 1 + (n - 1) * (90.0 / 100.0)
    f = math.floor(rank)
    m = rank - f
    k = int(f - 1)
    return b[k] * (1 - m) + b[k + 1] * m


@njit(cache=True)
def _trimmed_mean(a):
    # mean of the values between the 10th and 90th percentile (integer DN would quantise a median)
    n = a.shape[0]
    b = a.copy()
    _sort_in_place(b, n)
    k = int(0.1 * n)
    s = 0.0
    for i in range(k, n - k):
        s += b[i]
    return s / (n - 2 * k)


@inner()
def _morph(mask, dilate):
    h, w = mask.shape
    out = mask.copy()
    for y in range(h):
        for x in range(w):
            v = mask[y, x]
            for dy in range(-1, 2):
                for dx in range(-1, 2):
                    yy, xx = y + dy, x + dx
                    inside = 0 <= yy < h and 0 <= xx < w
                    if dilate:
                        if inside and mask[yy, xx]:
                            v = True
                    else:
                        if not inside or not mask[yy, xx]:
                            v = False
            out[y, x] = v
    return out


@inner()
def _solve3(M, b):
    # Cramer's rule for the 3x3 normal equations.
    a, bb, c = M[0, 0], M[0, 1], M[0, 2]
    d, e, f = M[1, 0], M[1, 1], M[1, 2]
    g, hh, i = M[2, 0], M[2, 1], M[2, 2]
    det = a * (e * i - f * hh) - bb * (d * i - f * g) + c * (d * hh - e * g)
    x = np.empty(3)
    x[0] = (b[0] * (e * i - f * hh) - bb * (b[1] * i - f * b[2]) + c * (b[1] * hh - e * b[2])) / det
    x[1] = (a * (b[1] * i - f * b[2]) - b[0] * (d * i - f * g) + c * (d * b[2] - b[1] * g)) / det
    x[2] = (a * (e * b[2] - b[1] * hh) - bb * (d * b[2] - b[1] * g) + b[0] * (d * hh - e * g)) / det
    return x


@inner()
def _plane_fit(d, ring, keepmask_use, coef_prev, thresh):
    h, w = d.shape
    M = np.zeros((3, 3))
    b = np.zeros(3)
    n = 0
    for y in range(h):
        for x in range(w):
            if ring[y, x]:
                if keepmask_use:
                    rr = d[y, x] - (coef_prev[0] + coef_prev[1] * x + coef_prev[2] * y)
                    if abs(rr) > thresh:
                        continue
                fx, fy = float(x), float(y)
                M[0, 0] += 1.0
                M[0, 1] += fx
                M[0, 2] += fy
                M[1, 1] += fx * fx
                M[1, 2] += fx * fy
                M[2, 2] += fy * fy
                b[0] += d[y, x]
                b[1] += fx * d[y, x]
                b[2] += fy * d[y, x]
                n += 1
    M[1, 0] = M[0, 1]
    M[2, 0] = M[0, 2]
    M[2, 1] = M[1, 2]
    return _solve3(M, b), n


@njit(cache=True)
def _measure_window(d, ring, own, near, erode, grow):
    out = np.full(_NOUT, np.nan)
    h, w = d.shape
    nring = np.int64(0)   # (a literal 0 would compile second copies of the helpers)
    nown = np.int64(0)
    for y in range(h):
        for x in range(w):
            if ring[y, x]:
                nring += 1
            if own[y, x]:
                nown += 1
    if nring < 8 or nown == 0:
        out[10] = 0.0
        return out
    coef, _ = _plane_fit(d, ring, np.bool_(False), np.zeros(3), 0.0)
    res = np.empty(nring)
    k = 0
    for y in range(h):
        for x in range(w):
            if ring[y, x]:
                res[k] = d[y, x] - (coef[0] + coef[1] * x + coef[2] * y)
                k += 1
    srt = res.copy()
    _sort_in_place(srt, nring)
    med = _median_sorted(srt, nring)
    for k in range(nring):
        srt[k] = abs(res[k] - med)
    _sort_in_place(srt, nring)
    mad = 1.4826 * _median_sorted(srt, nring)
    thr = max(3.0 * mad, 0.5)
    nkeep = 0
    for k in range(nring):
        if abs(res[k]) <= thr:
            nkeep += 1
    if nkeep >= 8:
        coef2, _ = _plane_fit(d, ring, np.bool_(True), coef, thr)
        ss = 0.0
        for y in range(h):
            for x in range(w):
                if ring[y, x]:
                    rr = d[y, x] - (coef[0] + coef[1] * x + coef[2] * y)
                    if abs(rr) <= thr:
                        r2 = d[y, x] - (coef2[0] + coef2[1] * x + coef2[2] * y)
                        ss += r2 * r2
        coef = coef2
        noise = np.sqrt(ss / nkeep)
    else:
        ss = 0.0
        for k in range(nring):
            ss += res[k] ** 2
        noise = np.sqrt(ss / nring)
    r = np.empty((h, w))
    for y in range(h):
        for x in range(w):
            r[y, x] = d[y, x] - (coef[0] + coef[1] * x + coef[2] * y)
    ov = np.empty(nown)
    k = 0
    for y in range(h):
        for x in range(w):
            if own[y, x]:
                ov[k] = r[y, x]
                k += 1
    _sort_in_place(ov, nown)
    p_hi = _percentile90_sorted(ov, nown)
    core = np.zeros((h, w), np.bool_)
    for y in range(h):
        for x in range(w):
            core[y, x] = near[y, x] and r[y, x] > 0.5 * p_hi
    for _ in range(erode):
        core = _morph(core, np.bool_(False))
    ncore = 0
    for y in range(h):
        for x in range(w):
            if core[y, x]:
                ncore += 1
    if ncore >= 3:
        cv_ = np.empty(ncore)
        k = 0
        for y in range(h):
            for x in range(w):
                if core[y, x]:
                    cv_[k] = r[y, x]
                    k += 1
        plateau = _trimmed_mean(cv_)
    else:
        plateau = p_hi
    if not plateau > 0:
        out[10] = 0.0
        return out
    support = np.zeros((h, w), np.bool_)
    n_half = 0.0
    for y in range(h):
        for x in range(w):
            support[y, x] = near[y, x] and r[y, x] > 0.5 * plateau
            if support[y, x]:
                n_half += 1.0
    for _ in range(grow):
        support = _morph(support, np.bool_(True))
    for y in range(h):
        for x in range(w):
            support[y, x] = support[y, x] and near[y, x]
    area = 0.0
    sw = 0.0
    su = 0.0
    sv = 0.0
    for y in range(h):
        for x in range(w):
            if support[y, x]:
                c = r[y, x] / plateau
                area += c
                if c > 0:
                    sw += c
                    su += c * x
                    sv += c * y
    cu = su / sw
    cv = sv / sw
    muu = 0.0
    muv = 0.0
    mvv = 0.0
    for y in range(h):
        for x in range(w):
            if support[y, x]:
                c = r[y, x] / plateau
                if c > 0:
                    du = x - cu
                    dv = y - cv
                    muu += c * du * du
                    muv += c * du * dv
                    mvv += c * dv * dv
    out[0] = cu
    out[1] = cv
    out[2] = area
    out[3] = plateau
    out[4] = coef[0] + coef[1] * cu + coef[2] * cv
    out[5] = noise
    out[6] = muu / sw
    out[7] = muv / sw
    out[8] = mvv / sw
    out[9] = ncore
    out[10] = 1.0
    out[11] = n_half
    return out


@njit(cache=True, nogil=True)
def _block_means_4(frame):
    """The frame's half-resolution (2x2 mean, OpenCV's INTER_AREA rounding) pixels at every 2nd
    row and column: ``cv2.resize(frame, (W/2, H/2), INTER_AREA)[::2, ::2]`` exactly, at a
    sixteenth of the cost (the frame's threshold is estimated on these pixels)."""
    H, W = frame.shape[0] // 4, frame.shape[1] // 4
    out = np.empty((H, W, 3), np.uint8)
    for i in range(H):
        for j in range(W):
            for c in range(3):
                out[i, j, c] = (np.int32(frame[4 * i, 4 * j, c]) + frame[4 * i, 4 * j + 1, c]
                                + frame[4 * i + 1, 4 * j, c] + frame[4 * i + 1, 4 * j + 1, c] + 2) >> 2
    return out


@inner()
def _chessboard_distance(mask, cap):
    """Chessboard (L-infinity) distance of every pixel to the nearest True of ``mask`` within the
    window, capped at ``cap + 1``: ``dist <= n`` is ``cv2.dilate(mask, 3x3, iterations=n)``."""
    h, w = mask.shape
    far = cap + 1
    d = np.empty((h, w), np.int32)
    for y in range(h):
        for x in range(w):
            if mask[y, x]:
                d[y, x] = 0
                continue
            v = far
            if y > 0:
                v = min(v, d[y - 1, x] + 1)
                if x > 0:
                    v = min(v, d[y - 1, x - 1] + 1)
                if x < w - 1:
                    v = min(v, d[y - 1, x + 1] + 1)
            if x > 0:
                v = min(v, d[y, x - 1] + 1)
            d[y, x] = v
    for y in range(h - 1, -1, -1):
        for x in range(w - 1, -1, -1):
            v = d[y, x]
            if y < h - 1:
                v = min(v, d[y + 1, x] + 1)
                if x > 0:
                    v = min(v, d[y + 1, x - 1] + 1)
                if x < w - 1:
                    v = min(v, d[y + 1, x + 1] + 1)
            if x < w - 1:
                v = min(v, d[y, x + 1] + 1)
            d[y, x] = v
    return d


@njit(cache=True, nogil=True)
def _measure_blob(d8, labc, k, u0, v0, xo, yo, lh, lw, x0c, y0c, T, grow, gap, width):
    """One blob's masks and measurement in its window (the compiled form of the NumPy/OpenCV
    steps in :meth:`MarkerDetector.detect` with ``use_numba=False``; the same masks).

    ``d8`` (h, w) uint8: colour difference in the window at ``(u0, v0)``; the labels are those
    of a searched ``(lh, lw)`` part of the half-resolution grid with origin ``(xo, yo)``, of
    which ``labc`` holds the labelled crop at ``(x0c, y0c)`` (0 elsewhere); ``k``: this blob's
    label. Returns :func:`_measure_window`'s 12 values; ``out[10] == -1`` when the blob has no
    pixel above the threshold in its window.
    """
    h, w = d8.shape
    ch, cw = labc.shape
    # the half-resolution labels upsampled (nearest) to the window: this blob's and the others'
    other = np.zeros((h, w), np.bool_)
    mine = np.zeros((h, w), np.bool_)
    any_other = False
    for y in range(h):
        cy = min(max((v0 + y) // 2 - yo, 0), lh - 1) - y0c
        if cy < 0 or cy >= ch:
            continue
        for x in range(w):
            cx = min(max((u0 + x) // 2 - xo, 0), lw - 1) - x0c
            if cx < 0 or cx >= cw:
                continue
            q = labc[cy, cx]
            if q == k:
                mine[y, x] = True
            elif q != 0:
                other[y, x] = True
                any_other = True
    if any_other:
        dist = _chessboard_distance(other, np.int64(3))
        for y in range(h):
            for x in range(w):
                other[y, x] = dist[y, x] <= 3
    dist = _chessboard_distance(mine, np.int64(2))
    own = np.zeros((h, w), np.bool_)
    n_own = 0
    for y in range(h):
        for x in range(w):
            if dist[y, x] <= 2 and not other[y, x] and float(d8[y, x]) > T:
                own[y, x] = True
                n_own += 1
    if n_own == 0:
        out = np.full(_NOUT, np.nan)
        out[10] = -1.0
        return out
    # near: within grow + 2 of the blob; ring: between grow + gap (exclusive) and grow + gap +
    # width (inclusive; to the window's edge when width is 0); neither on another blob
    dist = _chessboard_distance(own, max(grow + gap + width, grow + 2) if width > 0 else max(grow + gap, grow + 2))
    near = np.zeros((h, w), np.bool_)
    ring = np.zeros((h, w), np.bool_)
    df = np.empty((h, w))
    for y in range(h):
        for x in range(w):
            df[y, x] = d8[y, x]
            if not other[y, x]:
                e = dist[y, x]
                near[y, x] = e <= grow + 2
                ring[y, x] = e > grow + gap and (width <= 0 or e <= grow + gap + width)
    erode = 2 if n_own >= 64 else 1
    return _measure_window(df, ring, own, near, erode, grow)


@njit(cache=True, nogil=True)
def _binarize(ds, thresh):
    """``cv2.threshold(ds, thresh, 255, THRESH_BINARY)`` of a uint8 image (255 where ``ds >
    floor(thresh)``, OpenCV's integer rule; ``0 <= thresh < 255``) and the bounding box ``x0,
    y0, x1, y1`` (inclusive-exclusive) of its set pixels, ``x1 == -1`` when there are none:
    one pass for OpenCV's threshold, ``findNonZero`` and ``boundingRect``."""
    h, w = ds.shape
    t = np.uint8(math.floor(thresh))
    on = np.uint8(255)
    off = np.uint8(0)
    b = np.empty((h, w), np.uint8)
    x0, y0, x1, y1 = w, h, -1, -1
    for y in range(h):
        row = ds[y]
        out = b[y]
        acc = off
        for x in range(w):   # a loop the compiler vectorises
            v = on if row[x] > t else off
            out[x] = v
            acc |= v
        if acc:
            if y0 == h:
                y0 = y
            y1 = y + 1
            lo = 0
            while out[lo] == 0:
                lo += 1
            hi = w - 1
            while out[hi] == 0:
                hi -= 1
            x0 = min(x0, lo)
            x1 = max(x1, hi + 1)
    return b, x0, y0, x1, y1


#: Half-resolution pixels a blob must keep from the edge of a search window (the closing,
#: the measurement margin and the 3-pixel dilation of neighbouring blobs) to be measured
#: exactly as in a whole-frame search.
WINDOW_INTERIOR_HALF_PX = 8

_K3 = np.ones((3, 3), np.uint8)


def even_windows(window_px, width_px: int, height_px: int) -> list:
    """Search windows rounded out to even pixels and clipped to the frame, those that overlap
    (or touch) once rounded replaced by their bounding box, until none does.

    Parameters
    ----------
    window_px : (int, int, int, int) or sequence of them
        ``u0, v0, u1, v1`` (pixels, inclusive-exclusive).
    width_px, height_px : int

    Returns
    -------
    list of (int, int, int, int)
        Disjoint windows, in the order of their first member.
    """
    wins = [window_px] if np.ndim(window_px) == 1 else list(window_px)
    out = []
    for w in wins:
        u0, v0, u1, v1 = (int(x) for x in w)
        out.append([max(0, u0 - (u0 % 2)), max(0, v0 - (v0 % 2)),
                    min(width_px, u1 + (u1 % 2)), min(height_px, v1 + (v1 % 2))])
    merged = True
    while merged and len(out) > 1:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                if a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                    out[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return [tuple(w) for w in out]


class MarkerDetector:
    """Finds marker-coloured blobs in BGR frames (stateless apart from its parameters).

    Parameters
    ----------
    params : DetectParams
    use_numba : bool
        Use the compiled kernel (default) or the NumPy reference.
    """

    def __init__(self, params: DetectParams = DetectParams(), use_numba: bool = True):
        self.params = params
        self._m = difference_matrix(params.color)
        self._measure = _measure_window if use_numba else measure_window_reference
        self._use_numba = use_numba

    def threshold(self, frame_bgr: np.ndarray) -> float:
        """The frame's threshold (difference-image units, with the offset), as :meth:`detect` uses it
        (compiled and OpenCV steps that release the GIL: it can run in a reader thread)."""
        H, W = frame_bgr.shape[:2]
        if H % 4 == 0 and W % 4 == 0:
            return self._threshold_of(cv2.transform(_block_means_4(frame_bgr), self._m))
        small = cv2.resize(frame_bgr, (W // 2, H // 2), interpolation=cv2.INTER_AREA)
        return self._threshold_of(np.ascontiguousarray(cv2.transform(small, self._m)[::2, ::2]))

    def _threshold_of(self, d_small: np.ndarray) -> float:
        # the compiled form of _hist_threshold (the tests compare them)
        return float(_hist_threshold_kernel(d_small, float(self.params.threshold_k_mad),
                                            float(self.params.min_contrast_dn)))

    def half_frame(self, frame_bgr: np.ndarray) -> tuple:
        """The whole-frame part of :meth:`detect`: the half-resolution colour difference
        ``(H/2, W/2)`` uint8 and the frame's threshold (:meth:`threshold`), ``(d_half, T)``.

        Computed beforehand (OpenCV and compiled steps that release the GIL: e.g. on the video
        reader's thread, beside the decoding) and handed to :meth:`detect`, it gives the same
        blobs; a window's part of it is the window's own half-resolution image exactly (even
        window corners, INTER_AREA's 2x2 means).
        """
        H, W = frame_bgr.shape[:2]
        ds = cv2.transform(cv2.resize(frame_bgr, (W // 2, H // 2), interpolation=cv2.INTER_AREA), self._m)
        return ds, self._threshold_of(np.ascontiguousarray(ds[::2, ::2]))

    def detect(self, frame_bgr: np.ndarray, window_px=None, half=None) -> Blobs:
        """Blobs of one frame, or of windows of it.

        Parameters
        ----------
        frame_bgr : ndarray (H, W, 3) uint8
            The frame as OpenCV decodes it (BGR).
        window_px : (int, int, int, int) or sequence of them, optional
            Search only ``u0, v0, u1, v1`` (pixels, inclusive-exclusive; rounded out to even
            pixels), or only several such windows (windows that overlap once rounded are
            searched as their bounding box, so that no blob is found twice). The threshold
            still comes from the whole frame, and every blob found farther than
            :data:`WINDOW_INTERIOR_HALF_PX` (half-resolution pixels) inside a window's edges
            is measured exactly as a whole-frame search measures it; blobs nearer the edge
            (cut by it) are left out. Needs H and W divisible by 4 (else the whole frame is
            searched).
        half : (ndarray, float), optional
            The frame's :meth:`half_frame`, when already computed (e.g. by the video reader's
            thread); the same blobs either way.

        Returns
        -------
        Blobs
            In a whole-frame search, in the raster order of the blobs' labels; from several
            windows, window after window.
        """
        p = self.params
        if frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3 or frame_bgr.dtype != np.uint8:
            raise ValueError(f"expected an (H, W, 3) uint8 BGR frame, got {frame_bgr.shape} {frame_bgr.dtype}")
        H, W = frame_bgr.shape[:2]
        if window_px is not None and H % 4 == 0 and W % 4 == 0:
            T = self.threshold(frame_bgr) if half is None else float(half[1])
            rows = []
            k = WINDOW_INTERIOR_HALF_PX
            for u0, v0, u1, v1 in even_windows(window_px, W, H):
                if u1 - u0 < 8 or v1 - v0 < 8:
                    continue
                if half is None:
                    ds = cv2.transform(cv2.resize(frame_bgr[v0:v1, u0:u1], ((u1 - u0) // 2, (v1 - v0) // 2),
                                                  interpolation=cv2.INTER_AREA), self._m)
                else:
                    ds = half[0][v0 // 2:v1 // 2, u0 // 2:u1 // 2]
                xo, yo = u0 // 2, v0 // 2
                # half-resolution limits a measured blob must stay within (the frame's edges are exact)
                edge = (xo + k if u0 > 0 else -1, yo + k if v0 > 0 else -1,
                        xo + ds.shape[1] - k if u1 < W else 1 << 30, yo + ds.shape[0] - k if v1 < H else 1 << 30)
                rows += self._search(frame_bgr, ds, T, xo, yo, edge)
        else:
            ds, T = self.half_frame(frame_bgr) if half is None else (half[0], float(half[1]))
            rows = self._search(frame_bgr, ds, T, 0, 0, None)
        if not rows:
            return Blobs.empty(T)
        a = np.array(rows).T.copy()          # (14, n): each quantity contiguous, as the kernels take it
        cov = np.empty((a.shape[1], 2, 2))
        cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 0], cov[:, 1, 1] = a[7], a[8], a[8], a[9]
        return Blobs(a[0], a[1], a[2], a[3], a[4], a[5], a[6], cov, a[10:14].T.astype(int), T)

    def _search(self, frame_bgr: np.ndarray, ds: np.ndarray, T: float, xo: int, yo: int, edge) -> list:
        """Measured blobs (rows of 14 values) of the half-resolution difference image ``ds``
        whose origin is ``(xo, yo)`` on the frame's half-resolution grid; with ``edge``
        (half-resolution limits), only the blobs within them."""
        p = self.params
        H, W = frame_bgr.shape[:2]
        # (a window of the half frame is a strided view: made contiguous, so that one signature of
        # the kernel is compiled, not a second one for the strided layout)
        b, bx0, by0, bx1, by1 = _binarize(np.ascontiguousarray(ds), min(T, 254.0))
        if bx1 < 0:
            return []
        # the rest only on the bounding box of the thresholded pixels (usually the leg)
        lh, lw = b.shape
        x0c, y0c = max(bx0 - 2, 0), max(by0 - 2, 0)
        x1c, y1c = min(bx1 + 2, lw), min(by1 + 2, lh)
        bc = cv2.morphologyEx(b[y0c:y1c, x0c:x1c], cv2.MORPH_CLOSE, _K3)
        n, labc, st, _ = cv2.connectedComponentsWithStatsWithAlgorithm(bc, 8, cv2.CV_32S, cv2.CCL_GRANA)
        if n <= 1:
            return []
        st = st.copy()
        st[:, 0] += x0c + xo
        st[:, 1] += y0c + yo
        ids = np.arange(1, n)
        areas = st[1:, cv2.CC_STAT_AREA] * 4.0
        ok = (areas >= p.min_area_px * 0.5) & (areas <= p.max_area_px * 2)
        if edge is not None:
            ok &= ((st[1:, 0] >= edge[0]) & (st[1:, 1] >= edge[1]) & (st[1:, 0] + st[1:, 2] <= edge[2])
                   & (st[1:, 1] + st[1:, 3] <= edge[3]))
        ids = ids[ok]
        if ids.size > p.max_blobs:
            ids = ids[np.argsort(-areas[ok], kind="stable")[:p.max_blobs]]
        rows = []
        M = p.margin_px
        lab = None
        for k in ids:
            x0, y0, w, h = st[k, 0], st[k, 1], st[k, 2], st[k, 3]
            u0, v0 = max(0, 2 * x0 - M), max(0, 2 * y0 - M)
            u1, v1 = min(W, 2 * (x0 + w) + M), min(H, 2 * (y0 + h) + M)
            win = frame_bgr[v0:v1, u0:u1]
            d = cv2.transform(win, self._m)
            if self._use_numba:
                res = _measure_blob(d, labc, int(k), int(u0), int(v0), int(xo), int(yo), lh, lw, x0c, y0c, float(T),
                                    int(p.grow_px), int(p.ring_gap_px), int(p.ring_width_px))
                if res[10] == -1.0:
                    continue
                if res[10] != 1.0 or res[3] < p.min_plateau_dn or not (p.min_area_px <= res[2] <= p.max_area_px):
                    continue
                rows.append((res[0] + u0, res[1] + v0, res[2], res[11], res[3], res[4], res[5], res[6], res[7],
                             res[8], u0, v0, u1, v1))
                continue
            if lab is None:  # labels on the searched part of the half-resolution grid, origin (xo, yo)
                lab = np.zeros((lh, lw), np.int32)
                lab[y0c:y1c, x0c:x1c] = labc
            # upsampled (nearest) to the window
            ys = np.arange(v0, v1) // 2 - yo
            xs = np.arange(u0, u1) // 2 - xo
            lab_w = lab[np.clip(ys, 0, lab.shape[0] - 1)][:, np.clip(xs, 0, lab.shape[1] - 1)]
            other = ((lab_w != k) & (lab_w != 0)).astype(np.uint8)
            if other.any():
                other = cv2.dilate(other, _K3, iterations=3)
            hi = (d > T) & (other == 0)
            own = (hi & (cv2.dilate((lab_w == k).astype(np.uint8), _K3, iterations=2) > 0))
            if not own.any():
                continue
            own8 = own.astype(np.uint8)
            near = (cv2.dilate(own8, _K3, iterations=p.grow_px + 2) > 0) & (other == 0)
            ring = (cv2.dilate(own8, _K3, iterations=p.grow_px + p.ring_gap_px) == 0) & (other == 0)
            if p.ring_width_px > 0:
                ring &= cv2.dilate(own8, _K3, iterations=p.grow_px + p.ring_gap_px + p.ring_width_px) > 0
            nthr = float(own.sum())
            erode = 2 if nthr >= 64 else 1
            res = self._measure(np.ascontiguousarray(d, dtype=np.float64), ring, own, near, erode, p.grow_px)
            if res[10] != 1.0 or res[3] < p.min_plateau_dn or not (p.min_area_px <= res[2] <= p.max_area_px):
                continue
            rows.append((res[0] + u0, res[1] + v0, res[2], res[11], res[3], res[4], res[5], res[6], res[7], res[8],
                         u0, v0, u1, v1))
        return rows
