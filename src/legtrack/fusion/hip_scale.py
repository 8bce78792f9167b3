"""The depth scale of the reprojection hips from the camera's own hip depths (docs/model.md,
section 7e).

The reprojection hip of a frame (:mod:`legtrack.fusion.reprojection`) takes its depth from the
image separations of the markers and their known 3D separations through the chain, i.e. from
the *written* segment lengths and marker offsets: if they are ``(1 + rho_r)`` times the true
ones, the whole solution is ``(1 + rho_r)`` times the true hip in the camera frame (a scene
scaled about the camera centre reprojects identically). The camera's own hip depth (the
marker's area, smoothed offline) has a session scale error ``rho_a`` of its own. Per frame

    d_k = z_r,k / z_a,k - 1  ~  rho_r - rho_a + n_k

so the session mean ``d`` sees the difference of the two scale errors, and with the priors
``rho_r ~ N(0, sigma_r^2)`` (how well the subject model is written) and ``rho_a ~ N(0,
sigma_a^2)`` (the area depth's common error), independent, the posterior mean of ``rho_r`` is

    rho_r^ = sigma_r^2 / (sigma_r^2 + sigma_a^2 + v) d,       v = var(d) from the data,

and the reprojection hips are divided by ``1 + rho_r^`` (moved along their rays about the
camera centre: their image points, hence all the image-plane information, are unchanged).
``v``: the frame residuals are correlated over time (the smoothed area depths, the chain's
slow orientation errors), so ``d`` is the median of the block means over ``block_s`` and ``v``
``pi / 2`` times their variance over the number of blocks (the median's variance for normal
blocks, while the residuals' correlation time is well below ``block_s``; longer correlations
make ``v`` too small: 2x at a correlation time of ``block_s``, docs/model.md section 7e). The median, not the mean: the standing start's blocks differ from the moving part's
by ~0.6 % on the tuning sessions (docs/model.md, section 7e), and a few frames of another
kind must not set the session's scale.

Each set of markers seen (hip and knee, knee and ankle, all three, ...) has its own offsets
and segments in the separation, hence its own ``rho_r``: ``d`` is taken per set with enough
blocks, the other frames (one marker, or a rare set) take the estimate of all frames with two
markers or more.
"""
from __future__ import annotations

import numpy as np

__all__ = ["DepthScale", "reprojection_depth_scale", "marker_patterns"]


class DepthScale:
    """The result of :func:`reprojection_depth_scale`.

    Attributes
    ----------
    factor : (F,) the factor each frame's reprojection hip (camera frame) is multiplied by,
        ``1 / (1 + rho_r^)``; 1 where nothing is estimated.
    by_pattern : dict
        ``{pattern code: {"frames", "blocks", "d", "var_d", "rho", "var_rho"}}`` per set of
        markers estimated on its own, and ``-1`` for the pooled estimate (all frames with >= 2
        markers): the mean residual ``d`` and its variance, the posterior mean of ``rho_r`` and
        its variance ``sigma_r^2 (sigma_a^2 + v) / (sigma_r^2 + sigma_a^2 + v)``.
    """

    def __init__(self, factor, by_pattern):
        self.factor = factor
        self.by_pattern = by_pattern


def marker_patterns(uv_px) -> np.ndarray:
    """``(F,)`` int: the set of markers seen in each frame as a bit code (hip 1, knee 2, ankle 4)
    from the centroids ``uv_px (F, 3, 2)`` (NaN = missing)."""
    seen = np.all(np.isfinite(np.asarray(uv_px, float)), axis=-1)
    return (seen * np.array([1, 2, 4])).sum(axis=1).astype(np.int64)


def _estimate(t, d, block_s):
    """Median of the block means of ``d`` over blocks of ``block_s``, its variance
    (``pi / 2`` times that of the mean, the median's for normal blocks; inf with fewer than two
    blocks) and the number of blocks."""
    blk = np.floor((t - t[0]) / block_s).astype(np.int64)
    keys, inv = np.unique(blk, return_inverse=True)
    means = np.bincount(inv, weights=d) / np.bincount(inv)
    n = keys.shape[0]
    if n < 2:
        return float(np.median(means)), np.inf, n
    return float(np.median(means)), float(0.5 * np.pi * means.var(ddof=1) / n), n


def reprojection_depth_scale(time_s, z_reprojection_m, z_camera_m, patterns, scale_sigma: float,
                             camera_scale_sigma: float, block_s: float = 1.0, min_blocks: int = 3,
                             min_frames: int = 30) -> DepthScale:
    """The per-frame factor of the reprojection hips' camera-frame positions (module doc).

    Parameters
    ----------
    time_s : (F,) frame times, s.
    z_reprojection_m : (F,) the reprojection hip's depth (camera z), m; NaN where none.
    z_camera_m : (F,) the camera's own hip depth, m; NaN where none.
    patterns : (F,) int, the markers seen (:func:`marker_patterns`).
    scale_sigma : float
        Prior sd of the reprojection's relative scale error ``rho_r`` (the written lengths and
        marker offsets); 0: no correction (factor 1).
    camera_scale_sigma : float
        Prior sd of the camera's hip-depth relative scale error ``rho_a`` over the session.
    block_s : float
        Block length of the mean's variance, s.
    min_blocks : int
        A set of markers with fewer blocks than this takes the pooled estimate.
    min_frames : int
        ... or with fewer frames than this (three isolated frames make three "blocks" and a
        variance of two degrees of freedom).

    Returns
    -------
    DepthScale
    """
    t = np.asarray(time_s, float)
    zr = np.asarray(z_reprojection_m, float)
    za = np.asarray(z_camera_m, float)
    pat = np.asarray(patterns, np.int64)
    F = t.shape[0]
    factor = np.ones(F)
    out: dict = {}
    if not scale_sigma > 0:
        return DepthScale(factor, out)
    two = np.isin(pat, (3, 5, 6, 7))                                   # two markers or more
    with np.errstate(invalid="ignore", divide="ignore"):
        both = np.isfinite(t) & np.isfinite(zr) & np.isfinite(za) & (za > 0) & (zr > 0) & two
        d = zr / za - 1.0
    s2r, s2a = float(scale_sigma) ** 2, float(camera_scale_sigma) ** 2

    def rho(sel):
        dm, v, n = _estimate(t[sel], d[sel], block_s)
        if np.isfinite(v):
            r, vr = s2r / (s2r + s2a + v) * dm, s2r * (s2a + v) / (s2r + s2a + v)
        else:
            r, vr = 0.0, s2r
        return {"frames": int(sel.sum()), "blocks": int(n), "d": dm, "var_d": v, "rho": float(r),
                "var_rho": float(vr)}

    if not np.any(both):
        return DepthScale(factor, out)
    out[-1] = pooled = rho(both)
    factor[:] = 1.0 / (1.0 + pooled["rho"])
    for p in np.unique(pat[both]):
        sel = both & (pat == p)
        est = rho(sel)
        if est["blocks"] >= min_blocks and est["frames"] >= min_frames:
            out[int(p)] = est
            factor[pat == p] = 1.0 / (1.0 + est["rho"])
    return DepthScale(factor, out)
