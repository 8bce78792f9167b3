"""The tracker's per-frame arithmetic around identification and the depth filter, compiled.

:class:`~legtrack.camera.track.CameraTracker` calls these kernels once a frame instead of
some hundred small NumPy operations on three markers (``CameraTracker(..., compiled=False)``
runs the readable NumPy steps instead; the tests compare the two frame by frame):

- :func:`measure_markers`: the assigned blobs' measurements, the border test, and the
  motion-blur correction of the area (with the markers' remembered sharp plateaus);
- :func:`tilt_and_area`: the normalised-image areas and the markers' tilt ``|n . r|`` from
  the previous frame's segments and, on sharp blobs, from their moments.

The depth filter's solve is compiled in :mod:`legtrack.camera.depth`; the joints'
covariances, which nothing of the next frame needs, :func:`track_camera
<legtrack.camera.track.track_camera>` computes for all frames at once after the loop.

Arrays are float64 and contiguous; missing markers are NaN rows. Units: pixels in, metres
and normalised-image units out, as named.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Columns of :func:`measure_markers`' float output, one row per marker.
M_U, M_V, M_AREA, M_THR, M_CONTRAST, M_ELONG, M_A_MEAS, M_AREA_SIG = range(8)
#: Columns of its int output: the marker is kept, is at the border, is motion-blurred.
F_OK, F_BORDER, F_BLURRED = range(3)


@njit(cache=True, error_model="numpy")
def measure_markers(u, v, area, n_thr, contrast, cov, idx, width_px, height_px, border_px, subpixel, t_s, fps,
                    last_uv, has_last, n_missing, last_t, vel, plateau_ref, prm):
    """One frame's marker measurements from the assigned candidates.

    Parameters
    ----------
    u, v, area, n_thr, contrast : ndarray (n,)
        The candidates' centroid (px), sub-pixel area (px^2), thresholded count, contrast (DN).
    cov : ndarray (n, 2, 2)
        Their second moments, px^2.
    idx : ndarray (3,) int64
        Candidate per marker, -1 if missing.
    width_px, height_px : float
    border_px : float
        NaN: no border test.
    subpixel : bool
        The area is the sub-pixel one (else the thresholded count, never blur-corrected).
    t_s, fps : float
    last_uv : ndarray (3, 2)
        Each marker's last centroid (px); ``has_last`` (3,) bool whether there is one.
    n_missing : ndarray (3,) int64
    last_t : ndarray (3,)
        When each was last seen (s).
    vel : ndarray (3, 2)
        Smoothed image velocity, px/s.
    plateau_ref : ndarray (3,)
        Each marker's contrast when sharp (EMA), NaN when none yet: updated in place.
    prm : ndarray (6,)
        ``sharp_elongation, plateau_memory, blur_min_speed_frac, blur_plateau_correction (0/1),
        area_sigma_per_elongation, area_rel_sigma``.

    Returns
    -------
    out : ndarray (3, 8)
        Columns ``M_*``: u, v, area, thresholded, contrast, elongation, area measured (after
        the blur correction), relative area sigma; NaN for markers left out.
    flags : ndarray (3, 3) int64
        Columns ``F_*``: kept, at the border, motion-blurred.
    """
    sharp_elong, memory, min_speed_frac, correct, per_elong, rel_sigma = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5]
    out = np.full((3, 8), np.nan)
    flags = np.zeros((3, 3), np.int64)
    for m in range(3):
        out[m, M_AREA_SIG] = rel_sigma
        i = idx[m]
        if i < 0:
            continue
        a, b, c = cov[i, 0, 0], cov[i, 0, 1], cov[i, 1, 1]
        mm, r = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
        lo = mm - r
        hi = mm + r
        elong = math.sqrt(max(hi, 1e-9) / max(lo, 1e-9))   # (max keeps a NaN, as np.maximum does)
        if not math.isnan(border_px):
            hu = math.sqrt(3.0 * max(a, 0.0))
            hv = math.sqrt(3.0 * max(c, 0.0))
            gap = min(min(min(u[i] - hu + 0.5, v[i] - hv + 0.5), width_px - 0.5 - (u[i] + hu)),
                      height_px - 0.5 - (v[i] + hv))
            if gap < border_px:
                flags[m, F_BORDER] = 1
                continue
        flags[m, F_OK] = 1
        out[m, M_U], out[m, M_V] = u[i], v[i]
        out[m, M_AREA], out[m, M_THR], out[m, M_CONTRAST], out[m, M_ELONG] = area[i], n_thr[i], contrast[i], elong
        out[m, M_A_MEAS] = area[i] if subpixel else n_thr[i]
        if not subpixel:
            continue
        # motion over the last frame interval, ending at this frame
        if has_last[m] and n_missing[m] == 0 and t_s > last_t[m]:
            dt = t_s - last_t[m]
            vu, vv = (u[i] - last_uv[m, 0]) / dt, (v[i] - last_uv[m, 1]) / dt
        else:
            vu, vv = vel[m, 0], vel[m, 1]
        speed = math.sqrt(vu * vu + vv * vv)
        if elong <= sharp_elong:  # a sharp marker: remember its plateau
            ref = plateau_ref[m]
            plateau_ref[m] = contrast[i] if math.isnan(ref) else (1 - memory) * ref + memory * contrast[i]
        elif speed / fps >= min_speed_frac * math.sqrt(max(area[i], 1.0)) and speed > 0:
            # elongated along its motion (the long axis within acos 0.7 of the velocity) AND fast:
            # motion blur, not a partly hidden marker nor one touching something
            theta = 0.5 * math.atan2(2.0 * b, a - c)      # the larger eigenvalue's eigenvector
            if abs(math.cos(theta) * vu + math.sin(theta) * vv) / speed >= 0.7:
                flags[m, F_BLURRED] = 1
                # motion blur longer than the plateau: the blob's own plateau is too low and its
                # area too large; use the plateau of the same marker when it was sharp
                ref = plateau_ref[m]
                if correct > 0 and not math.isnan(ref) and contrast[i] < ref:
                    out[m, M_A_MEAS] *= contrast[i] / ref
                out[m, M_AREA_SIG] += per_elong * (elong - 1.0)
    return out, flags


@njit(cache=True, error_model="numpy")
def tilt_and_area(ok, blurred, a_meas, area_px, rays, J, cov_px2, R, has_R, seg_of, tilt_correction, tilt_source,
                  moments_lo_px, moments_hi_px):
    """Normalised-image areas and the markers' tilt ``|n . r|``.

    Parameters
    ----------
    ok, blurred : ndarray (3,) bool
    a_meas, area_px : ndarray (3,)
        Area used for the depth (after the blur correction) and the blob's measured area, px^2.
    rays : ndarray (3, 3)
        ``(x', y', 1)`` per marker.
    J : ndarray (3, 2, 2)
        Pixel Jacobians ``d(x', y') / d(u, v)``.
    cov_px2 : ndarray (3, 2, 2)
        The markers' blob moments, px^2.
    R : ndarray (2, 3, 3)
        The previous frame's ``R_camera_segment`` (thigh, shank); ``has_R`` whether there is one.
    seg_of : ndarray (3,) int64
        Segment (0 thigh, 1 shank) each marker is on.
    tilt_correction : bool
    tilt_source : int
        0 ``"segment"``, 1 ``"moments"``, 2 ``"auto"`` (``DepthParams.tilt_source``).
    moments_lo_px, moments_hi_px : float
        The ``"auto"`` blend's ramp (``DepthParams.moments_side_px``).

    Returns
    -------
    area_norm : ndarray (3,)
        NaN where not ``ok``.
    cos_tilt : ndarray (3,)
    c_mom, w_seg : ndarray (3,)
        The tilt's parts: ``cos_tilt = c_mom + w_seg * (the segment's |n . r|)`` where the
        tilt is corrected (0 and 1 where the moments take no part), for a tilt recomputed
        later with another segment frame (the offline tilt).
    """
    area_norm = np.full(3, np.nan)
    cos_tilt = np.ones(3)
    c_mom = np.zeros(3)
    w_seg = np.ones(3)
    for m in range(3):
        if ok[m]:
            area_norm[m] = a_meas[m] * abs(J[m, 0, 0] * J[m, 1, 1] - J[m, 0, 1] * J[m, 1, 0])
    if not tilt_correction:
        return area_norm, cos_tilt, c_mom, w_seg
    if has_R:
        for m in range(3):
            if ok[m]:
                s = seg_of[m]
                d = R[s, 0, 2] * rays[m, 0] + R[s, 1, 2] * rays[m, 1] + R[s, 2, 2] * rays[m, 2]
                cos_tilt[m] = max(abs(d), 0.2)
    if tilt_source == 0:
        return area_norm, cos_tilt, c_mom, w_seg
    for m in range(3):
        if not ok[m] or blurred[m]:
            continue
        wm = 1.0
        if tilt_source == 2:
            if has_R:
                side = math.sqrt(max(area_px[m], 0.0))
                wm = min(max((side - moments_lo_px) / max(moments_hi_px - moments_lo_px, 1e-9), 0.0), 1.0)
            if not wm > 0:
                continue
        # Sigma_n = J Sigma_px J^T, then |n . r| as legtrack.camera.depth.cos_tilt_from_moments
        j00, j01, j10, j11 = J[m, 0, 0], J[m, 0, 1], J[m, 1, 0], J[m, 1, 1]
        s00, s01, s10, s11 = cov_px2[m, 0, 0], cov_px2[m, 0, 1], cov_px2[m, 1, 0], cov_px2[m, 1, 1]
        t00, t01 = j00 * s00 + j01 * s10, j00 * s01 + j01 * s11
        t10, t11 = j10 * s00 + j11 * s10, j10 * s01 + j11 * s11
        c00, c01 = t00 * j00 + t01 * j01, t00 * j10 + t01 * j11
        c10, c11 = t10 * j00 + t11 * j01, t10 * j10 + t11 * j11
        x, y = rays[m, 0], rays[m, 1]
        g00, g01, g11 = 1.0 + x * x, x * y, 1.0 + y * y
        det_c = c00 * c11 - c01 * c10
        det_g = g00 * g11 - g01 ** 2
        tr = (g11 * c00 + g00 * c11 - 2.0 * g01 * c01) / det_g
        dt = det_c / det_g
        lam = 0.5 * (tr + math.sqrt(max(tr * tr - 4.0 * dt, 0.0)))
        if not (det_c > 0 and lam > 0):
            continue
        cm = math.sqrt(det_c) / lam
        if not math.isfinite(cm):
            continue
        cm = min(max(cm, 0.2), math.sqrt(1.0 + (x * x + y * y)))
        cos_tilt[m] = wm * cm + (1.0 - wm) * cos_tilt[m]
        c_mom[m], w_seg[m] = wm * cm, 1.0 - wm
    return area_norm, cos_tilt, c_mom, w_seg
