"""Evaluate the fusion presets on simulated sessions (the numbers in docs/model.md).

    python bench/fusion_tuning.py --seeds 2 3 4 --duration 20 --out /tmp/fusion-eval

Simulates walk/run x clean/lab sessions without video, makes camera joints with
:func:`legtrack.simulate.synthesize_camera_joints` (``--sigma-px``, ``--sigma-depth``),
runs camera-only, IMU-only (hip from the reference, as the paper) and fusion, and prints
RMSE tables over the moving part of each session (after ``static_s + ramp_s``): 3D, and
in the camera frame the image-plane ("2D", the paper's X, Z) and depth ("Y") parts.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

__all__ = ["evaluate_session", "main"]


def _errors_cm(t, p, truth, t_from, R_cw):
    m = (t >= t_from) & np.all(np.isfinite(p.reshape(len(t), -1)), axis=1)
    e = p[m] - truth.interp("p_world_joints_m", t[m])           # (n, 3, 3) world
    e_c = e @ R_cw.T                                              # camera frame
    r3 = 100 * np.sqrt(np.mean(np.sum(e ** 2, axis=-1), axis=0))
    r2 = 100 * np.sqrt(np.mean(e_c[..., 0] ** 2 + e_c[..., 1] ** 2, axis=0))
    rz = 100 * np.sqrt(np.mean(e_c[..., 2] ** 2, axis=0))
    return {"3d": r3.tolist(), "2d": r2.tolist(), "depth": rz.tolist(), "n": int(m.sum())}


def evaluate_session(path, presets: dict, sigma_px: float = 1.0, sigma_depth_m: float = 0.04, seed: int = 0):
    """RMSE (cm) per joint (hip, knee, ankle) of camera-only, IMU-only and fusion per preset."""
    from legtrack.io import read_session
    from legtrack.rotations import quat_to_matrix
    from legtrack.simulate import read_truth, synthesize_camera_joints
    from legtrack.fusion import run_fusion
    from legtrack.fusion.params import FusionGeometry
    truth = read_truth(path)
    session = read_session(path)
    cam = synthesize_camera_joints(truth, sigma_px=sigma_px, sigma_depth_m=sigma_depth_m, seed=seed)
    c = truth.camera
    geo = dataclasses.replace(FusionGeometry.from_session(session), q_world_camera=c.q_world_camera,
                              p_world_camera_m=c.p_world_camera_m)
    R_wc = quat_to_matrix(c.q_world_camera)
    R_cw = R_wc.T
    prm = truth.params
    t_from = float(truth.static_s) + float(prm.get("ramp_s", 0.0))
    out = {"camera": _errors_cm(cam.time_s, cam.p_camera_joints_m @ R_wc.T + c.p_world_camera_m, truth, t_from,
                                R_cw)}
    for name, p in presets.items():
        for mode in ("imu", "fusion"):
            r = run_fusion(session, cam, mode, p, geometry=geo)
            d = _errors_cm(r.time_s, r.p_world_joints_m, truth, t_from, R_cw)
            g = r.diagnostics
            d["gate_open_thigh"] = float(np.mean(g["imu_thigh"]["gate_open"]))
            d["gate_open_shank"] = float(np.mean(g["imu_shank"]["gate_open"]))
            out[f"{mode}/{name}"] = d
    return out


def main(argv=None) -> int:
    from legtrack.simulate import simulate_session
    from legtrack.fusion.params import FusionParams
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[2, 3, 4])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--scenarios", nargs="+", default=["walk", "run"])
    ap.add_argument("--realisms", nargs="+", default=["clean", "lab"])
    ap.add_argument("--sigma-px", type=float, default=1.0)
    ap.add_argument("--sigma-depth", type=float, default=0.04)
    ap.add_argument("--out", type=Path, default=Path("/tmp/legtrack-fusion-eval"))
    a = ap.parse_args(argv)
    presets = {"default": FusionParams.default(), "paper": FusionParams.paper()}
    rows = []
    for scn in a.scenarios:
        for real in a.realisms:
            for seed in a.seeds:
                d = a.out / f"{scn}_{real}_{seed}_{a.duration:g}"
                if not (d / "truth.npz").exists():
                    simulate_session(d, scenario=scn, seed=seed, duration_s=a.duration, realism=real,
                                     render_video=False)
                res = evaluate_session(d, presets, a.sigma_px, a.sigma_depth, seed)
                rows.append({"scenario": scn, "realism": real, "seed": seed, **res})
    (a.out / "results.json").write_text(json.dumps(rows, indent=1))
    print(f"RMSE in cm over the moving part; camera noise {a.sigma_px} px / {a.sigma_depth * 100:g} cm depth; "
          f"seeds {a.seeds}, {a.duration:g} s sessions. Columns: knee 3D, ankle 3D | knee 2D, ankle 2D | "
          f"knee depth, ankle depth (camera frame)")
    keys = ["camera"] + [f"{m}/{p}" for p in presets for m in ("imu", "fusion")]
    for scn in a.scenarios:
        for real in a.realisms:
            sel = [r for r in rows if r["scenario"] == scn and r["realism"] == real]
            print(f"\n{scn} {real}")
            for k in keys:
                v = {q: np.mean([r[k][q] for r in sel], axis=0) for q in ("3d", "2d", "depth")}
                print(f"  {k:15s} {v['3d'][1]:6.2f} {v['3d'][2]:6.2f} | {v['2d'][1]:6.2f} {v['2d'][2]:6.2f} | "
                      f"{v['depth'][1]:6.2f} {v['depth'][2]:6.2f}   hip 3D {v['3d'][0]:5.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
