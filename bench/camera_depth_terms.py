"""Camera-only joint depth error split into its terms: ``python bench/camera_depth_terms.py SESSION...``.

On simulated sessions (``truth.npz``) the camera is tracked once with the defaults (the
forward pass keeps the depth filter's record) and finished as ``track_camera`` finishes it.
Then the offline depth filter (the same filter and RTS smoother ``finish_track`` runs) is
run again over the stored measurements with one input at a time replaced by the truth, so
the change in the joint depth error is that input's share:

- ``rerun``: nothing replaced (the estimated tilt of the default finish: the offline yaw's
  lateral direction when it was used, else the optical-axis frame, blended with the blob
  moments' as ``CameraParams.offline_tilt_moments`` says; the offline process noise), the reference;
- ``tilt``: ``|n . r|`` from the true segment z axes (the marker's true normal);
- ``area``: the true projected areas ``A |n . r| / Z^2`` in place of the measured ones;
- ``area+tilt``: both, what is left is the distance equations, the centroids and the filter;
- ``+rays``: also the true rays (centroids);
- ``+dist``: also each frame's true marker-pair distances in place of the written constants
  (skin motion, a pair across the knee);
- ``offset``: the joints from the TRUE marker centres with the default's lateral direction
  against the true joints (the marker -> joint step alone).

Per joint (hip, knee, ankle), over the moving part, frames with an estimate, cm: joint
depth rms, and for the default its median bias and the spread about it
(``rms^2 = bias^2 + sd^2`` with the mean); also the true pair distances' spread about the
written one. ``--jobs N`` runs N sessions at once, ``--json FILE`` keeps the numbers.
"""
from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _rerun(cols, tracker, p, lat, pms, cos_true=None, area_true=None, rays_true=None, dist_true=None):
    """The offline filter (``finish_track``'s re-run) over the stored measurements with inputs
    replaced; the smoothed marker depths (F, 3)."""
    from legtrack.camera.smooth import smooth_depth_log
    from legtrack.camera.track import _refilter
    inputs = []
    for i, u in enumerate(tracker.depth_log):
        inp = u[2]
        if inp is not None and (rays_true is not None or area_true is not None):
            t_s, rays, area_norm, *rest = inp
            ok = np.isfinite(area_norm) & np.all(np.isfinite(rays), axis=1)
            if rays_true is not None:
                rays = np.where(ok[:, None], rays_true[i], np.nan)
            if area_true is not None:
                area_norm = np.where(ok, area_true[i], np.nan)
            inp = (t_s, rays, area_norm, *rest)
        inputs.append(inp)
    rec = _refilter(cols, tracker, pms, lat, p, inputs=inputs, tilts=cos_true, pair_distances_m=dist_true)
    have, xs, _ = smooth_depth_log(rec)
    return np.where(have[:, None], xs[:, :3], np.nan)


def terms(session_dir) -> dict:
    """The default's joint depth error and each replaced input's (dict of lists, m)."""
    from camera_error_budget import _truth_rotations
    from legtrack.camera import CameraParams
    from legtrack.camera import geometry as geo
    from legtrack.camera.track import finish_track, track_frames
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    s = read_session(session_dir, load_reference=False)
    truth = read_truth(session_dir)
    p = CameraParams()
    cols, tracker = track_frames(s, p)
    tr = finish_track(cols, tracker, p)
    F = len(tr.frame_times_s)
    moving = truth.frame_true_time_s >= float(truth.static_s)
    pm_t = truth.p_camera_markers_m
    z_t = pm_t[..., 2]
    rays_t = pm_t / z_t[..., None]
    R_cs = _truth_rotations(truth, s.config.camera)
    seg_of = [0 if s.config.markers.placement(n).segment == "thigh" else 1 for n in ("hip", "knee", "ankle")]
    n_t = np.stack([R_cs[:, seg_of[m], :, 2] for m in range(3)], 1)
    cos_t = np.abs(np.sum(n_t * rays_t, -1))
    area_t = tracker.marker_area_m2 * cos_t / z_t ** 2
    dist_t = np.stack([np.linalg.norm(pm_t[:, 0] - pm_t[:, 1], axis=-1),
                       np.linalg.norm(pm_t[:, 1] - pm_t[:, 2], axis=-1)], 1)
    used = bool(tracker.offline_yaw) and bool(np.isfinite(tracker.offline_yaw[0])) and tracker.depth_log_refined is not None
    lat = tracker.lateral.lateral_for_yaw(tracker.offline_yaw[0]) if used else None
    # the smoothed markers the default's tilt came from
    dep_d = np.asarray(tr.depth_m)
    pms = [np.where(np.isfinite(dep_d[i])[:, None], np.asarray(cols["rays"][i]) * dep_d[i][:, None], np.nan)
           for i in range(F)]
    off, seg, s_axis = tracker._offsets
    lat_j = np.zeros(3) if lat is None else lat

    def joints_of(depth):
        out = np.full((F, 3, 3), np.nan)
        for i in range(F):
            if np.isfinite(depth[i]).any():
                pm = depth[i][:, None] * np.asarray(cols["rays"][i])
                lat_i = lat_j if lat is not None else (tracker.depth_log[i][1] if tracker.depth_log[i][1] is not None
                                                       else None)
                out[i], _ = geo.joints_kernel(pm, off, seg, s_axis, lat_i is not None,
                                              np.zeros(3) if lat_i is None else lat_i, 2)
        return out

    def rms(e):
        return np.sqrt(np.nanmean(np.where(moving[:, None], e, np.nan) ** 2, 0)).tolist()

    zj_t = truth.p_camera_joints_m[..., 2]
    e_def = tr.p_camera_joints_m[..., 2] - zj_t
    em = np.where(moving[:, None], e_def, np.nan)
    out = {"session": str(session_dir).rstrip("/").split("/")[-1], "offline_tilt_used": used,
           "yaw_deg": float(np.degrees(tracker.offline_yaw[0])) if tracker.offline_yaw else float("nan"),
           "default": rms(e_def), "bias": np.nanmedian(em, 0).tolist(),
           "sd": np.nanstd(em, 0).tolist(),
           "marker_default": rms(dep_d - z_t),
           "dist_sd_m": [float(np.nanstd(dist_t[moving, k] - tracker.pair_distance_m[k])) for k in range(2)],
           "dist_bias_m": [float(np.nanmean(dist_t[moving, k] - tracker.pair_distance_m[k])) for k in range(2)]}
    runs = {"rerun": {}, "tilt": {"cos_true": cos_t}, "area": {"area_true": area_t},
            "area+tilt": {"cos_true": cos_t, "area_true": area_t},
            "+rays": {"cos_true": cos_t, "area_true": area_t, "rays_true": rays_t},
            "+dist": {"cos_true": cos_t, "area_true": area_t, "rays_true": rays_t, "dist_true": dist_t}}
    for name, kw in runs.items():
        z = _rerun(cols, tracker, p, lat, pms, **kw)
        z = np.where(np.isfinite(dep_d), z, np.nan)
        out[name] = rms(joints_of(z)[..., 2] - zj_t)
        out["marker_" + name] = rms(z - z_t)
    pj_off = joints_of(np.where(np.isfinite(dep_d), z_t, np.nan))
    # the true markers on their own rays: the joints_of() above takes the measured rays, so use the true markers
    pj_true_m = np.full((F, 3, 3), np.nan)
    for i in range(F):
        if np.isfinite(dep_d[i]).any():
            lat_i = lat_j if lat is not None else tracker.depth_log[i][1]
            pj_true_m[i], _ = geo.joints_kernel(pm_t[i], off, seg, s_axis, lat_i is not None,
                                                np.zeros(3) if lat_i is None else lat_i, 2)
    out["offset"] = rms(pj_true_m[..., 2] - zj_t)
    out["offset_measured_rays"] = rms(pj_off[..., 2] - zj_t)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/camera_depth_terms.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("sessions", nargs="+")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(terms, a.sessions))
    names = ["default", "rerun", "tilt", "area", "area+tilt", "+rays", "+dist", "offset"]
    print("| session | offline yaw deg | bias cm | sd cm | " + " | ".join(names) + " | pair distance sd mm (hk / ka) |")
    print("|" + " --- |" * (len(names) + 5))
    for r in res:
        f = lambda v: " / ".join(f"{100 * x:.2f}" for x in v)  # noqa: E731
        print(f"| {r['session']} | {r['yaw_deg']:+.1f}{'' if r['offline_tilt_used'] else ' (unused)'} | "
              f"{' / '.join(f'{100 * x:+.2f}' for x in r['bias'])} | {f(r['sd'])} | "
              + " | ".join(f(r[n]) for n in names)
              + f" | {1e3 * r['dist_sd_m'][0]:.1f} / {1e3 * r['dist_sd_m'][1]:.1f} |")
    # the summary rows of the same table: median, mean and worst over the sessions
    for label, stat in (("median", lambda d: np.median(d, 0)), ("mean", lambda d: d.mean(0)),
                        ("worst", lambda d: d.max(0))):
        cells = [" / ".join(f"{100 * v:.2f}" for v in stat(np.array([r[n] for r in res]))) for n in names]
        print(f"| **{label}** | | | | " + " | ".join(cells) + " | |")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
