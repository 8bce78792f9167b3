"""Camera-only error budget per term: ``python bench/camera_error_budget.py SESSION [...]``.

Separates, on simulated sessions (``truth.npz``), what the camera-only joint error is made of.
Per joint (hip, knee, ankle), over the moving part (after ``static_s``), frames with an estimate:

- ``centroid px`` / ``centroid cm``: measured marker centroid against the true projected
  marker centre (``uv_px``), rms; the same at the marker's depth (``Z px / f``);
- ``area``: measured / true projected area (normalised image; the true one is
  ``A |n . r| / Z^2`` with the true normal), median and its spread (1.4826 MAD);
- ``cos``: the ``|n . r|`` the tracker used against the true one (median ratio);
- ``area depth``: rms of ``sqrt(A cos_used / a)`` (the per-frame area depth, no filter)
  against the true marker depth, and the same with the true ``|n . r|`` (``area depth,
  true cos``): the tilt term is their difference;
- ``marker depth``: the filter's marker depth against the true one (rms, bias);
- ``offset 2D`` / ``offset depth``: joint error from the marker -> joint step alone
  (the tracker's :func:`joints_from_markers` applied to the TRUE marker positions);
- ``2D`` / ``depth``: the tracker's joint error.

The pixel-size bound printed per joint: the depth error that a 1-pixel-wide band of edge
pixels quantised to 0/1 would give (binary count, ``sigma_a / a ~ sqrt(perimeter_px / 6) / a``)
and that the 0.15 px centroid noise gives through the distance equations.
"""
from __future__ import annotations

import argparse

import numpy as np


def _truth_rotations(truth, cam):
    """R_camera_segment (F, 2, 3, 3) for thigh, shank at the frames' true times."""
    from legtrack.rotations import quat_to_matrix
    idx = np.clip(np.searchsorted(truth.time_s, truth.frame_true_time_s), 0, len(truth.time_s) - 1)
    qc = getattr(truth, "q_world_camera_true", None)
    R_wc = quat_to_matrix(np.asarray(qc if qc is not None else cam.q_world_camera, float))
    out = []
    for q in (truth.q_world_thigh, truth.q_world_shank):
        R_ws = quat_to_matrix(np.asarray(q, float)[idx])
        out.append(np.einsum("ji,fjk->fik", R_wc, R_ws))
    return np.stack(out, 1)


def budget(session_dir, params=None) -> dict:
    """Per-term metrics of one simulated session (dict of (3,) arrays, SI units)."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    from legtrack.camera import geometry as geo
    from legtrack.camera.track import CameraParams, track_camera, MARKERS
    s = read_session(session_dir, load_reference=False)
    truth = read_truth(session_dir)
    p = params or CameraParams()
    tr = track_camera(s, p)
    cam = s.config.camera
    F = len(truth.frame_time_s)
    moving = truth.frame_true_time_s >= float(truth.static_s)
    ok = (tr.status == "ok") & np.asarray(truth.visible, bool) & moving[:, None]
    R_cs = _truth_rotations(truth, cam)
    seg_of = [0 if s.config.markers.placement(n).segment == "thigh" else 1 for n in MARKERS]
    pm_true = truth.p_camera_markers_m
    z_true = pm_true[..., 2]
    r_true = pm_true / z_true[..., None]
    n_true = np.stack([R_cs[:, seg_of[m], :, 2] for m in range(3)], 1)
    cos_true = np.abs(np.sum(n_true * r_true, -1))
    A = s.config.markers.side_m ** 2
    a_true = A * cos_true / z_true ** 2
    f_px = 0.5 * (cam.fx_px + cam.fy_px)
    # measured normalised area and the cos the tracker used (recomputed as the tracker does,
    # from the previous frame's estimated segment frames)
    a_meas = np.full((F, 3), np.nan)
    cos_used = np.full((F, 3), np.nan)
    off = np.full((F, 3, 3), np.nan)
    R_prev = None
    for k in range(F):
        okk = tr.status[k] == "ok"
        if okk.any():
            a_meas[k, okk] = tr.area_px[k, okk] * geo.area_scale(tr.uv_px[k, okk], cam)
            if R_prev is not None:
                for m in np.flatnonzero(okk):
                    r = tr.p_camera_markers_m[k, m] / tr.p_camera_markers_m[k, m, 2]
                    cos_used[k, m] = max(abs(float(R_prev[["thigh", "shank"][seg_of[m]]][:, 2] @ r)), 0.2)
        pj, R = geo.joints_from_markers(tr.p_camera_markers_m[k], s.config.markers, s.config.subject.side,
                                        p.lateral_faces_camera)
        if np.sum(okk[:2]) == 2 or np.sum(okk[1:]) == 2:
            R_prev = R
        pj_t, _ = geo.joints_from_markers(pm_true[k], s.config.markers, s.config.subject.side, p.lateral_faces_camera)
        off[k] = pj_t - truth.p_camera_joints_m[k]

    def rms(x, axis=0):
        return np.sqrt(np.nanmean(np.where(ok, x, np.nan) ** 2, axis=axis))

    def med(x):
        return np.nanmedian(np.where(ok, x, np.nan), axis=0)

    def spread(x):
        v = np.where(ok, x, np.nan)
        return 1.4826 * np.nanmedian(np.abs(v - np.nanmedian(v, 0)), 0)

    duv = np.linalg.norm(tr.uv_px - truth.uv_px, axis=-1)
    za_used = np.sqrt(A * cos_used / a_meas)
    za_true_cos = np.sqrt(A * cos_true / a_meas)
    err = tr.p_camera_joints_m - truth.p_camera_joints_m
    return {
        "centroid_px": rms(duv), "centroid_m": rms(duv * z_true / f_px),
        "area_ratio": med(a_meas / a_true), "area_ratio_spread": spread(a_meas / a_true),
        "cos_ratio": med(cos_used / cos_true), "cos_ratio_spread": spread(cos_used / cos_true),
        "area_depth_m": rms(za_used - z_true), "area_depth_true_cos_m": rms(za_true_cos - z_true),
        "marker_depth_m": rms(tr.depth_m - z_true), "marker_depth_bias_m": med(tr.depth_m - z_true),
        "offset_2d_m": rms(np.linalg.norm(off[..., :2], axis=-1)), "offset_depth_m": rms(off[..., 2]),
        "joint_2d_m": rms(np.linalg.norm(err[..., :2], axis=-1)), "joint_depth_m": rms(err[..., 2]),
        "z_m": med(z_true), "side_px": med(np.sqrt(a_true) * f_px), "cos_true": med(cos_true),
    }


COLUMNS = (("centroid px", "centroid_px", 1, 3), ("centroid cm", "centroid_m", 100, 2),
           ("area ratio", "area_ratio", 1, 4), ("area sd", "area_ratio_spread", 1, 4),
           ("cos used/true", "cos_ratio", 1, 3), ("cos sd", "cos_ratio_spread", 1, 3),
           ("area depth cm", "area_depth_m", 100, 2), ("area depth, true cos", "area_depth_true_cos_m", 100, 2),
           ("marker depth cm", "marker_depth_m", 100, 2), ("marker depth bias", "marker_depth_bias_m", 100, 2),
           ("offset 2D cm", "offset_2d_m", 100, 2), ("offset depth cm", "offset_depth_m", 100, 2),
           ("2D cm", "joint_2d_m", 100, 2), ("depth cm", "joint_depth_m", 100, 2),
           ("Z m", "z_m", 1, 2), ("side px", "side_px", 1, 1), ("true cos", "cos_true", 1, 3))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/camera_error_budget.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("sessions", nargs="+")
    a = ap.parse_args(argv)
    print("| session | joint | " + " | ".join(c[0] for c in COLUMNS) + " |")
    print("|" + " --- |" * (len(COLUMNS) + 2))
    for sd in a.sessions:
        r = budget(sd)
        for m, name in enumerate(("hip", "knee", "ankle")):
            cells = [f"{r[key][m] * sc:.{nd}f}" for _, key, sc, nd in COLUMNS]
            print(f"| {str(sd).rstrip('/').split('/')[-1]} | {name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
