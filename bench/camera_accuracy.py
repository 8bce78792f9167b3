"""Camera-only accuracy on simulated sessions: ``python bench/camera_accuracy.py SESSION [...]``.

For each session (written by :func:`legtrack.simulate.simulate_session`, with its
``truth.npz``) runs :func:`track_camera` and prints, per joint (hip, knee, ankle):

- identity: fraction of the frames where the marker is visible in which it was found at
  its true place (within 3 px); ``wrong``: frames reported ``ok`` on a wrong blob or while
  the marker was not visible;
- centroid rms (px) against the true projected marker centre (visible, found frames);
- 2D: rms of the joint error in the camera's image plane (camera x, y), cm;
- depth: rms of the joint error along the optical axis (camera z), cm;
- depth bias: its mean, cm (a wrong segment length or a common area bias shows here);
- with ``--plain``: the same depth for the paper's measurement (thresholded pixel count,
  area model only).
"""
from __future__ import annotations

import argparse

import numpy as np


def evaluate(session_dir, params=None, track=None) -> dict:
    """Metrics of camera-only tracking of one simulated session (dict of (3,) arrays).

    ``track``: an already computed :class:`CameraTrack` of the session (else it is tracked
    with ``params``)."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    from legtrack.camera.track import CameraParams, track_camera
    s = read_session(session_dir, load_reference=False)
    truth = read_truth(session_dir)
    tr = track if track is not None else track_camera(s, params or CameraParams())
    ok = tr.status == "ok"
    vis = np.asarray(truth.visible, bool)
    duv = np.linalg.norm(tr.uv_px - truth.uv_px, axis=-1)
    good = ok & (duv < 3.0)
    ident = np.array([np.mean(good[vis[:, m], m]) if vis[:, m].any() else np.nan for m in range(3)])
    wrong = np.sum(ok & ((duv >= 3.0) | ~vis), axis=0)
    cen = np.sqrt(np.nanmean(np.where(ok & vis, duv, np.nan) ** 2, axis=0))
    err = tr.p_camera_joints_m - truth.p_camera_joints_m
    rms2d = np.sqrt(np.nanmean(np.sum(err[..., :2] ** 2, -1), axis=0))
    rmsz = np.sqrt(np.nanmean(err[..., 2] ** 2, axis=0))
    biasz = np.nanmean(err[..., 2], axis=0)
    return {"identity": ident, "wrong": wrong, "centroid_px": cen, "rms2d_m": rms2d, "rms_depth_m": rmsz,
            "bias_depth_m": biasz,
            "found": ok.mean(axis=0), "visible": vis.mean(axis=0), "track": tr}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/camera_accuracy.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("sessions", nargs="+")
    ap.add_argument("--plain", action="store_true", help="also the paper's thresholded pixel count, area model only")
    a = ap.parse_args(argv)
    from legtrack.camera.depth import DepthParams
    from legtrack.camera.track import CameraParams
    print("session | joint | visible | identity | wrong | centroid px | 2D cm | depth cm" +
          (" | plain depth cm" if a.plain else "") + " | depth bias cm")
    for sd in a.sessions:
        r = evaluate(sd)
        p = evaluate(sd, CameraParams(area_source="thresholded", depth=DepthParams(mode="area"))) if a.plain else None
        for m, name in enumerate(("hip", "knee", "ankle")):
            line = (f"{sd} | {name} | {r['visible'][m]:.3f} | {r['identity'][m]:.3f} | {int(r['wrong'][m])} | "
                    f"{r['centroid_px'][m]:.3f} | {100 * r['rms2d_m'][m]:.2f} | {100 * r['rms_depth_m'][m]:.2f}")
            if p is not None:
                line += f" | {100 * p['rms_depth_m'][m]:.2f}"
            print(line + f" | {100 * r['bias_depth_m'][m]:+.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
