"""Camera-only depth with and without the offline smoother: ``python bench/camera_smoother.py SESSION...``.

For each simulated session (``truth.npz`` beside it) the camera is tracked twice,
once (the forward pass), then finished as ``CameraParams(smooth_depth=False)`` (the causal
filter, as ``legtrack live``), ``smooth_depth`` alone (the RTS backward pass after the last
frame, ``offline_tilt=False``) and the default (smoothed, with the offline tilt),
optionally with further ``--variant NAME=FIELD:VALUE,...`` offline settings of
``CameraParams`` (a tuple as ``4/25/25``); per joint (hip, knee,
ankle), over the moving part (after the standing start), frames with an estimate, cm:

- ``depth``: joint depth (camera z) rms against the truth, per variant;
- ``bias``: its median;
- ``sd``: the median of the tracker's own 1 sigma of the marker depth (the filter's, the
  smoother's): what the depth model predicts for its own error;
- the per-frame figure the pixel size allows (docs/camera.md, "Yawed cameras": a binary
  count of a blob of side ``s`` px has ``sigma_a / a ~ sqrt(4 s / 12) / s^2``, ``s / 2``
  through 4:2:0 chroma; depth ``Z sigma_a / (2 a)``), and the tracking time per frame.

``--jobs N`` tracks N sessions at once; ``--json FILE`` keeps the numbers.
"""
from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np


def _parse_variant(text: str):
    name, _, spec = text.partition("=")
    kw = {}
    for item in filter(None, spec.split(",")):
        k, _, v = item.partition(":")
        kw[k] = {"true": True, "false": False}.get(v.lower(), v)
        if isinstance(kw[k], str) and "/" in v:   # a tuple: 4/25/25
            kw[k] = tuple(float(x) for x in v.split("/"))
        elif isinstance(kw[k], str):
            try:
                kw[k] = float(v)
            except ValueError:
                pass
    return name, kw


def pixel_bound_m(session_dir) -> dict:
    """Per-frame depth error the pixel size allows (median depth and marker side over all frames)."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    truth = read_truth(session_dir)
    cfg = read_session(session_dir, load_reference=False).config
    f_px = float(np.sqrt(cfg.camera.fx_px * cfg.camera.fy_px))
    z = float(np.median(truth.p_camera_markers_m[..., 2]))
    side_px = f_px * cfg.markers.side_m / z
    sim = json.loads(str(truth.params_json)) if getattr(truth, "params_json", None) is not None else {}
    codec = str(sim.get("video_codec", "?"))
    sub = side_px if codec.upper() == "FFV1" else side_px / 2      # 4:2:0 chroma halves the colour resolution
    rel = np.sqrt(4 * sub / 12) / sub ** 2
    return {"z_m": z, "side_px": side_px, "codec": codec, "yaw_deg": float(sim.get("camera_yaw_deg", np.nan)),
            "sigma_a_rel": rel, "depth_m": z * rel / 2}


def evaluate(session_dir, variants=()) -> dict:
    """Track once (the forward pass keeps the depth filter's record), then finish the track
    causal, smoothed (the defaults) and with each variant's offline settings."""
    import dataclasses
    from legtrack.camera import CameraParams
    from legtrack.camera.track import finish_track, track_frames
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    s = read_session(session_dir, load_reference=False)
    truth = read_truth(session_dir)
    moving = truth.frame_true_time_s >= float(truth.static_s)
    zt = truth.p_camera_joints_m[..., 2]
    zm = truth.p_camera_markers_m[..., 2]
    out = {"session": str(session_dir).rstrip("/").split("/")[-1], "bound": pixel_bound_m(session_dir)}
    t0 = time.process_time()
    cols, tracker = track_frames(s, CameraParams())
    out["cpu_s_forward"] = time.process_time() - t0
    # the simulator's yaw (positive: towards the subject's front) in the estimator's convention
    # (LateralEstimator: the slope of the depth component on the in-image one), as it estimates it
    out["yaw_deg_estimator"] = -tracker.lateral.sign * out["bound"]["yaw_deg"]
    runs = [("causal", {"smooth_depth": False}), ("smoothed", {"offline_tilt": False}), ("default", {})]
    for name, kw in runs + list(variants):
        p = dataclasses.replace(CameraParams(), **kw)
        t0 = time.process_time()
        tr = finish_track(cols, tracker, p)
        dt = time.process_time() - t0
        e = np.where(moving[:, None], tr.p_camera_joints_m[..., 2] - zt, np.nan)
        em = np.where(moving[:, None], tr.depth_m - zm, np.nan)
        e2 = np.where(moving[:, None, None], tr.p_camera_joints_m[..., :2] - truth.p_camera_joints_m[..., :2], np.nan)
        out[name] = {"depth_m": np.sqrt(np.nanmean(e ** 2, 0)).tolist(),
                     "bias_m": np.nanmedian(e, 0).tolist(),
                     "marker_depth_m": np.sqrt(np.nanmean(em ** 2, 0)).tolist(),
                     "sd_m": np.nanmedian(np.where(moving[:, None], tr.depth_sigma_m, np.nan), 0).tolist(),
                     "2d_m": np.sqrt(np.nanmean(np.sum(e2 ** 2, -1), 0)).tolist(),
                     "cpu_s_offline": dt, "frames": len(tr.frame_times_s),
                     "yaw_deg": (float(np.degrees(tracker.offline_yaw[0])) if tracker.offline_yaw else float("nan")),
                     "offline": (None if not tracker.offline_yaw or name != "default" else
                                 {k: (list(v) if isinstance(v, tuple) else v) for k, v in tracker.offline_yaw[1].items()}),
                     "offline_used": (tracker.depth_log_refined is not None and name == "default"
                                      and bool(tracker.offline_yaw) and bool(np.isfinite(tracker.offline_yaw[0])))}
        tracker.depth_log_refined = None
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/camera_smoother.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("sessions", nargs="+")
    ap.add_argument("--variant", action="append", default=[], help="NAME=FIELD:VALUE,... (CameraParams fields)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    variants = [_parse_variant(v) for v in a.variant]
    names = ["causal", "smoothed", "default"] + [n for n, _ in variants]
    with ProcessPoolExecutor(a.jobs) as ex:
        res = list(ex.map(evaluate, a.sessions, [variants] * len(a.sessions)))
    print("| session | Z m | side px | codec | yaw deg, estimator's convention: -sign x camera_yaw_deg (offline estimate) | per-frame bound cm | " + " | ".join(f"{n} depth cm" for n in names)
          + " | smoothed sd cm | smoothed bias cm | " + " | ".join(f"{n} 2D cm" for n in names) + " |")
    print("|" + " --- |" * (7 + 2 * len(names) + 2))
    for r in res:
        b = r["bound"]
        cells = [" / ".join(f"{100 * v:.2f}" for v in r[n]["depth_m"]) for n in names]
        cells2 = [" / ".join(f"{100 * v:.2f}" for v in r[n]["2d_m"]) for n in names]
        print(f"| {r['session']} | {b['z_m']:.2f} | {b['side_px']:.1f} | {b['codec']} | {r['yaw_deg_estimator']:+.1f} ({r['default']['yaw_deg']:+.1f}{'' if r['default']['offline_used'] else ', unused'}) | {100 * b['depth_m']:.1f} | "
              + " | ".join(cells) + " | " + " / ".join(f"{100 * v:.2f}" for v in r["smoothed"]["sd_m"]) + " | "
              + " / ".join(f"{100 * v:+.2f}" for v in r["smoothed"]["bias_m"]) + " | " + " | ".join(cells2) + " |")
    for n in names:
        d = np.array([r[n]["depth_m"] for r in res])
        print(f"{n}: depth median {' / '.join(f'{100 * v:.2f}' for v in np.median(d, 0))}, "
              f"worst {' / '.join(f'{100 * v:.2f}' for v in d.max(0))} cm; "
              f"offline CPU {1e3 * np.median([r[n]['cpu_s_offline'] / r[n]['frames'] for r in res]):.3f} ms/frame, "
              f"forward {1e3 * np.median([r['cpu_s_forward'] / r[n]['frames'] for r in res]):.2f} ms/frame (medians)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
