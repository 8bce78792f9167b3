"""Measurements behind the figures of docs/model.md (orientation and joint errors, gate use, NIS).

    python bench/fusion_review.py --scenario walk --realism clean --seed 1 --preset paper
    python bench/fusion_review.py --preset paper-as-printed --seed 7
    python bench/fusion_review.py --preset default --set quat_nis_gate=inf --realism lab
    python bench/fusion_review.py --render --realism lab --seed 31 --set camera_depth_cov=False

Simulates a 10 s session (cached under ``--out``), runs IMU-only and fusion and prints, after
``static_s + ramp_s``: orientation RMSE (deg, thigh / shank segment frames), joint RMSE (cm,
knee / ankle), the fraction of IMU samples whose quaternion part of measurement 1 was used
(after the static start), the acceleration-gate open fraction, and the mean NIS of the knee
and camera updates. The camera is synthetic (``synthesize_camera_joints``, 1 px, 4 cm depth)
unless ``--render``: then the video is rendered and tracked (``legtrack.camera.track_camera``).
"""
from __future__ import annotations

import argparse
import dataclasses
import pickle
from pathlib import Path

import numpy as np

__all__ = ["measure", "preset", "main"]


def preset(name: str, overrides: dict | None = None):
    """``"default"``, ``"paper"`` or ``"paper-as-printed"`` (the paper's values used as printed:
    ``bias_psd = 0.045`` directly, ``R2 = 1e-4``, the default rate gate 20), with ``overrides`` applied."""
    from legtrack.fusion.params import FusionParams
    if name == "default":
        p = FusionParams.default()
    elif name == "paper":
        p = FusionParams.paper()
    elif name == "paper-as-printed":
        p = FusionParams.paper().with_(bias_psd_rad2_s3=0.045, knee_var_m2_s4=1e-4, quat_nis_gate=20.0)
    else:
        raise ValueError(f"unknown preset {name!r}")
    return p.with_(**(overrides or {}))


def _angle_deg(qa, qb):
    from legtrack.rotations import quat_conj, quat_mul
    dq = quat_mul(quat_conj(qa), qb)
    return np.degrees(2 * np.arccos(np.clip(np.abs(dq[:, 0]), 0.0, 1.0)))


def measure(session_dir, params, camera=None, modes=("imu", "fusion")) -> dict:
    """Errors and diagnostics of ``run_fusion`` on a simulated session (see the module doc).

    ``camera``: a ``CameraJoints`` or None (synthetic: 1 px, 4 cm depth, seed 0)."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth, synthesize_camera_joints
    from legtrack.fusion import run_fusion
    from legtrack.fusion.params import FusionGeometry
    truth, s = read_truth(session_dir), read_session(session_dir)
    if camera is None:
        camera = synthesize_camera_joints(truth, sigma_px=1.0, sigma_depth_m=0.04, seed=0)
    c = truth.camera
    geo = dataclasses.replace(FusionGeometry.from_session(s), q_world_camera=c.q_world_camera,
                              p_world_camera_m=c.p_world_camera_m)
    t_from = float(truth.static_s) + float(truth.params.get("ramp_s", 0.0))
    out = {}
    for mode in modes:
        r = run_fusion(s, camera, mode, params, geometry=geo)
        m = r.time_s >= t_from
        t = r.time_s[m]
        d = {"deg": [float(np.sqrt(np.mean(_angle_deg(q[m], truth.interp(n, t)) ** 2)))
                     for q, n in ((r.q_world_thigh, "q_world_thigh"), (r.q_world_shank, "q_world_shank"))]}
        e = r.p_world_joints_m[m] - truth.interp("p_world_joints_m", t)
        d["cm"] = (100 * np.sqrt(np.nanmean(np.sum(e ** 2, -1), 0))).tolist()
        g = r.diagnostics
        for seg in ("thigh", "shank"):
            gi = g[f"imu_{seg}"]
            mm = gi["time_s"] >= float(truth.static_s)
            d[f"quat_used_{seg}"] = float(np.mean(gi["gate_open"][mm]))
        acc = {}
        for seg in ("thigh", "shank"):
            rec = s.imu[seg]
            mm = rec.time_s >= float(truth.static_s)
            a = np.linalg.norm(rec.acc_m_s2[mm], axis=1)
            acc[seg] = round(float(np.mean(np.abs(a - geo.gravity_m_s2) <= params.acc_gate_m_s2)), 3)
        d["acc_gate_open"] = acc
        d["knee_nis_mean"] = float(np.nanmean(g["knee"]["nis"])) if len(g["knee"]["nis"]) else float("nan")
        if mode == "fusion":
            d["camera_nis_mean"] = float(np.nanmean(g["camera"]["nis"]))
        out[mode] = d
    return out


def _parse_set(items):
    import ast
    out = {}
    for it in items or []:
        k, v = it.split("=", 1)
        out[k] = float(v) if v in ("inf", "-inf") else ast.literal_eval(v) if v[:1] in "-.0123456789([" or v in (
            "None", "True", "False") else v
    return out


def main(argv=None) -> int:
    from legtrack.simulate import simulate_session
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="walk")
    ap.add_argument("--realism", default="clean")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--preset", default="default", choices=["default", "paper", "paper-as-printed"])
    ap.add_argument("--set", nargs="*", default=[], help="FusionParams overrides key=value")
    ap.add_argument("--render", action="store_true", help="render the video and track the camera")
    ap.add_argument("--out", type=Path, default=Path("/tmp/legtrack-review"))
    a = ap.parse_args(argv)
    tag = "r" if a.render else "nv"
    d = a.out / f"{tag}_{a.scenario}_{a.realism}_{a.seed}_{a.duration:g}"
    if not (d / "truth.npz").is_file():
        simulate_session(d, a.scenario, seed=a.seed, duration_s=a.duration, realism=a.realism,
                         render_video=a.render, variety="fixed")
    cam = None
    if a.render:
        pk = d / "camera_joints.pkl"
        if pk.is_file():
            cam = pickle.loads(pk.read_bytes())
        else:
            from legtrack.camera import track_camera
            from legtrack.io import read_session
            cam = track_camera(read_session(d)).to_camera_joints()
            pk.write_bytes(pickle.dumps(cam))
    res = measure(d, preset(a.preset, _parse_set(a.set)), cam)
    for mode, r in res.items():
        line = (f"{mode:6s} deg thigh/shank {r['deg'][0]:.2f} / {r['deg'][1]:.2f} | cm knee/ankle "
                f"{r['cm'][1]:.2f} / {r['cm'][2]:.2f} | q used th/sh {r['quat_used_thigh']:.3f} / "
                f"{r['quat_used_shank']:.3f} | acc gate open {r['acc_gate_open']} | knee NIS {r['knee_nis_mean']:.3f}")
        if "camera_nis_mean" in r:
            line += f" | camera NIS {r['camera_nis_mean']:.2f}"
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
