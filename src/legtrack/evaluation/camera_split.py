"""The evaluation split by what the camera saw.

An overground walk that crosses the camera's view has the markers for a fraction of the
session; outside the view the hip is dead-reckoned (:mod:`legtrack.kinematics.hip_gap`).
The whole-session RMSE then mixes two different quantities: the accuracy of an estimate
with a camera measurement and the drift of one without. This module separates them:

- :func:`camera_rows`: which rows had the camera. The fusion's ``fusion_flags_fusion.csv``
  column ``camera_less`` (1: the row's hip, knee and ankle were estimated without the
  camera, every row of a camera gap of at least ``HipGapParams.min_gap_s``) when present;
  else the camera-only mode's ``joints_camera.csv`` (a frame with a hip within
  ``HipGapParams.camera_support_s`` of the row). Other modes' rows take the nearest
  flagged row (within ``camera_support_s``; farther: without the camera).
- :func:`split_stats`: per joint and mode, the RMSE over the rows with and without the camera.
- :func:`camera_less_stretches`: each stretch without the camera, its duration, the
  distance walked in it (horizontal path length of the reference hip) and the hip's
  horizontal error (drift) at its end and at its largest, in m and as % of the distance.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.results import read_flags_csv, read_joints_csv
from ..kinematics.hip_gap import HipGapParams, camera_support
from .metrics import interp_gapped, rmse_stats

#: Stretches shorter than this distance (m) get no "% of distance" (in place it means nothing).
MIN_PERCENT_DISTANCE_M = 0.5


def camera_rows(results_dir) -> tuple | None:
    """Which rows of a results folder had the camera.

    Parameters
    ----------
    results_dir : path

    Returns
    -------
    (time_s (R,), has_camera (R,) bool, source str) or None
        None when the folder has neither a fusion flags file with ``camera_less`` nor a
        ``joints_camera.csv``.
    """
    results_dir = Path(results_dir)
    fp = results_dir / "fusion_flags_fusion.csv"
    if fp.is_file():
        cols = read_flags_csv(fp)
        if "camera_less" in cols:
            return cols["time_s"], cols["camera_less"] < 0.5, "fusion_flags_fusion.csv camera_less"
    cp = results_dir / "joints_camera.csv"
    if cp.is_file():
        t, p = read_joints_csv(cp)
        ok = np.all(np.isfinite(p[:, 0]), axis=1)
        within = HipGapParams().camera_support_s
        return t, camera_support(t, t[ok], within), f"joints_camera.csv (a camera hip within {within:g} s)"
    return None


def has_camera_at(time_s, rows: tuple) -> np.ndarray:
    """(N,) bool: the flag of the nearest row of ``rows`` (:func:`camera_rows`) for each time;
    False farther than ``HipGapParams.camera_support_s`` from every row."""
    t = np.asarray(time_s, float)
    tr, has = np.asarray(rows[0], float), np.asarray(rows[1], bool)
    if tr.shape[0] == 0:
        return np.zeros(t.shape, bool)
    k = np.clip(np.searchsorted(tr, t), 1, max(tr.shape[0] - 1, 1)) if tr.shape[0] > 1 else np.zeros(t.shape, int)
    if tr.shape[0] > 1:
        k = np.where(np.abs(t - tr[k - 1]) <= np.abs(t - tr[k]), k - 1, k)
    return has[k] & (np.abs(t - tr[k]) <= HipGapParams().camera_support_s)


def split_stats(e_cam_m: np.ndarray, sel: np.ndarray, has_camera: np.ndarray, overall_joints, joints) -> dict:
    """RMSE statistics over the selected rows with and without the camera.

    Parameters
    ----------
    e_cam_m : ndarray (N, J, 3)
        Errors in the camera's axes, m.
    sel : ndarray (N,) bool
        Rows of the part (whole trial or moving part).
    has_camera : ndarray (N,) bool
    overall_joints : sequence of str
        Joints pooled into ``overall``.
    joints : sequence of str
        Names of the J joints.

    Returns
    -------
    dict
        ``{"with_camera": {"joints": {joint: stats}, "overall": stats, "overall_joints": [...]},
        "without_camera": {...}}`` (stats of :func:`legtrack.evaluation.metrics.rmse_stats`, cm).
    """
    out = {}
    idx = [list(joints).index(j) for j in overall_joints]
    for name, m in (("with_camera", sel & has_camera), ("without_camera", sel & ~has_camera)):
        out[name] = {"joints": {j: rmse_stats(e_cam_m[m, k]) for k, j in enumerate(joints)},
                     "overall": rmse_stats(e_cam_m[m][:, idx].reshape(-1, 3)),
                     "overall_joints": list(overall_joints)}
    return out


def _runs(mask: np.ndarray) -> list:
    m = np.concatenate([[False], np.asarray(mask, bool), [False]]).astype(np.int8)
    e = np.diff(m)
    return list(zip(np.flatnonzero(e == 1), np.flatnonzero(e == -1)))


def camera_less_stretches(rows: tuple, t_ref_s, p_ref_world_hip_m, hips: dict,
                          min_duration_s: float | None = None) -> list:
    """Each stretch without the camera: duration, distance walked, hip drift.

    Parameters
    ----------
    rows : tuple
        :func:`camera_rows`.
    t_ref_s : ndarray (M,)
        Reference times on the session clock, s.
    p_ref_world_hip_m : ndarray (M, 3)
        Reference hip, world (NED), m.
    hips : dict
        mode -> ``(time_s (N,), p_world_hip_m (N, 3))``: the modes whose hip is an estimate.
    min_duration_s : float, optional
        Shorter stretches are left out (s). Default ``HipGapParams.min_gap_s``.

    Returns
    -------
    list of dict
        ``start_s``, ``end_s``, ``duration_s`` (first and last row without the camera),
        ``distance_m`` (horizontal path length of the reference hip over the stretch's rows)
        and ``drift``: mode -> ``end_m`` (horizontal hip error at the stretch's last row
        with an estimate), ``max_m`` (largest over the stretch), ``end_percent``,
        ``max_percent`` (100 x / ``distance_m``; NaN below :data:`MIN_PERCENT_DISTANCE_M`).
        A mode without a finite hip in the stretch is left out of ``drift``.
    """
    min_s = HipGapParams().min_gap_s if min_duration_s is None else float(min_duration_s)
    tr, has = np.asarray(rows[0], float), np.asarray(rows[1], bool)
    t_ref = np.asarray(t_ref_s, float)
    h_ref = np.asarray(p_ref_world_hip_m, float)
    out = []
    for i0, i1 in _runs(~has):
        t0, t1 = float(tr[i0]), float(tr[i1 - 1])
        if t1 - t0 < min_s:
            continue
        href = interp_gapped(t_ref, h_ref, tr[i0:i1])
        steps = np.linalg.norm(np.diff(href[:, :2], axis=0), axis=1)
        dist = float(np.sum(steps[np.isfinite(steps)]))
        drift = {}
        for mode, (t, h) in hips.items():
            t = np.asarray(t, float)
            m = (t >= t0) & (t <= t1)
            if not m.any():
                continue
            d = np.linalg.norm((np.asarray(h, float)[m] - interp_gapped(t_ref, h_ref, t[m]))[:, :2], axis=1)
            ok = np.isfinite(d)
            if not ok.any():
                continue
            end, mx = float(d[ok][-1]), float(d[ok].max())
            pc = (lambda x: 100.0 * x / dist) if dist >= MIN_PERCENT_DISTANCE_M else (lambda x: float("nan"))
            drift[mode] = {"end_m": end, "max_m": mx, "end_percent": pc(end), "max_percent": pc(mx)}
        out.append({"start_s": t0, "end_s": t1, "duration_s": t1 - t0, "distance_m": dist, "drift": drift})
    return out
