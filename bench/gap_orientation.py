"""Bench: what the fused orientation does through 10 s of marker loss, against the truth.

The sessions of ``bench/gait_hip.py``'s in-place design (34 s, every marker hidden 12-22 s,
camera measurements synthesised from the truth, ``variety="fixed"``), tracked in fusion mode
(``legtrack.kinematics.hip_gap.bridge_fusion`` on top, as ``legtrack track`` writes them).
Per session and per segment, against ``truth.npz``:

- the segment's orientation error (world-frame rotation ``q_true q_est^*``) split into tilt
  (its horizontal part, deg) and heading (about the vertical, deg): RMS over the 3 s before the
  loss and over the loss, and the mean over the loss's last second;
- the long axis (proximal -> distal joint) direction error at the loss's end, deg (what places
  the knee and the ankle);
- the ankle's gap error split into the hip's, the thigh vector's and the shank vector's (RMS of
  each 3D error over the loss, cm);
- the gyro-bias state's error at the loss's end (deg/s), and how often eq. 14's gate is open
  in the loss.

Variants (``--variants``): ``gd`` (measurement 1 from the raw samples in the loss, the paper),
``gyro`` (no quaternion update in the loss: the gyro, the bias and the knee constraint alone),
``true_bias`` (``gd`` with the true gyro bias removed from both IMUs' samples: what the bias
costs), ``knee_off`` (``gd`` with the knee constraint weighted 1e6 times less: what
measurement 2 does), ``true_lever`` (``gd`` with the true lever arms ``p_sensor_knee_m`` instead of
the written ones, 5 mm off in ``lab``), ``split`` (the default: the split filter's orientation carried with its offset,
docs/model.md "Without the camera").

Run: ``PYTHONPATH=src python bench/gap_orientation.py --scenario run --realism lab --seeds 10
--out bench/gap_orientation_results_run_lab.json``
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

G0, G1 = 12.0, 22.0
VARIANTS = ("gd", "gyro", "true_bias", "knee_off", "true_lever", "split")


def _errors_deg(q_est, q_true):
    """``(N, 3)`` world-frame rotation vector from the estimate to the truth, deg."""
    from legtrack.rotations import quat_conj, quat_mul, quat_to_rotvec
    return np.degrees(quat_to_rotvec(quat_mul(q_true, quat_conj(q_est))))


def _axis_deg(q_est, q_true):
    from legtrack.rotations import quat_rotate
    a = np.array([-1.0, 0.0, 0.0])
    c = np.sum(quat_rotate(q_est, a) * quat_rotate(q_true, a), axis=-1)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def _rms(x, axis=None):
    return float(np.sqrt(np.mean(np.square(x)))) if axis is None else np.sqrt(np.mean(np.square(x), axis=axis))


def session(seed, tmp, scenario, realism, variants=VARIANTS):
    from legtrack.fusion import FusionGeometry, FusionParams, run_fusion
    from legtrack.io import read_session
    from legtrack.kinematics.hip_gap import bridge_fusion
    from legtrack.simulate import read_truth, simulate_session, synthesize_camera_joints
    import legtrack.fusion.batch as fusion_batch
    path = simulate_session(Path(tmp) / f"{scenario}{realism}{seed}", scenario, seed=seed, duration_s=34.0,
                            realism=realism, render_video=False, marker_loss_s=((G0, G1),), variety="fixed")
    tr = read_truth(path)
    cj = synthesize_camera_joints(tr, seed=seed)
    out = {"seed": seed}
    m1 = fusion_batch.measurement1_inputs
    for name in variants:
        s = read_session(path)
        geo = dataclasses.replace(FusionGeometry.from_session(s), q_world_camera=tr.camera.q_world_camera,
                                  p_world_camera_m=tr.camera.p_world_camera_m)
        params = FusionParams(camera_lost_orientation="split" if name == "split" else "gd")
        if name == "knee_off":
            params = params.with_(knee_var_fusion_m2_s4=1e6)
        if name == "true_lever":
            geo = dataclasses.replace(geo, p_sensor_knee_m=_true_lever_arms(tr))
        if name == "true_bias":
            for seg in ("thigh", "shank"):
                r = s.imu[seg]
                r.gyr_rad_s[:] = r.gyr_rad_s - tr.interp(f"gyr_bias_{seg}_rad_s", r.time_s)
        if name == "gyro":
            def no_quaternion(recs, p, g):
                inputs, p = m1(recs, p, g)
                new = []
                for r, (gy, a, m) in zip(recs, inputs):
                    a = a.copy()
                    a[(r.time_s >= G0 + p.camera_lost_s) & (r.time_s < G1)] = np.nan
                    new.append((gy, a, m))
                return new, p
            fusion_batch.measurement1_inputs = no_quaternion
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = run_fusion(s, cj, mode="fusion", geometry=geo, params=params)
        finally:
            fusion_batch.measurement1_inputs = m1
        br = bridge_fusion(s, res)
        t = res.time_s
        gap, pre, end = (t >= G0) & (t < G1), (t >= G0 - 3) & (t < G0), (t >= G1 - 1) & (t < G1)
        pj = br["p_world_joints_m"]
        pt = tr.interp("p_world_joints_m", t)
        row = {"gap_rmse_cm": _rmse3(pj[gap] - pt[gap]).tolist()}
        # ankle error = hip error + thigh vector error + shank vector error
        row["ankle_parts_cm"] = {"hip": _rms(np.linalg.norm(pj[gap, 0] - pt[gap, 0], axis=1)) * 100,
                                 "thigh": _rms(np.linalg.norm((pj[gap, 1] - pj[gap, 0]) - (pt[gap, 1] - pt[gap, 0]),
                                                              axis=1)) * 100,
                                 "shank": _rms(np.linalg.norm((pj[gap, 2] - pj[gap, 1]) - (pt[gap, 2] - pt[gap, 1]),
                                                              axis=1)) * 100}
        diag1 = res.diagnostics
        for k, seg in enumerate(("thigh", "shank")):
            qt = tr.interp(f"q_world_{seg}", t)
            q = getattr(res, f"q_world_{seg}")
            d = _errors_deg(q, qt)
            tilt = np.linalg.norm(d[:, :2], axis=1)
            b = res.x[:, 10 * k + 3:10 * k + 6] - tr.interp(f"gyr_bias_{seg}_rad_s", t)
            if name == "true_bias":
                b = res.x[:, 10 * k + 3:10 * k + 6]
            d1 = diag1[f"imu_{seg}"]
            tg = (d1["time_s"] >= G0 + 0.5) & (d1["time_s"] < G1)
            row[seg] = {"tilt_pre_rms_deg": _rms(tilt[pre]), "tilt_gap_rms_deg": _rms(tilt[gap]),
                        "tilt_end_deg": float(np.mean(tilt[end])),
                        "heading_pre_mean_deg": float(np.mean(d[pre, 2])),
                        "heading_end_mean_deg": float(np.mean(d[end, 2])),
                        "heading_drift_deg": float(np.mean(d[end, 2]) - np.mean(d[pre, 2])),
                        "axis_end_deg": float(np.mean(_axis_deg(q[end], qt[end]))),
                        "axis_pre_deg": float(np.mean(_axis_deg(q[pre], qt[pre]))),
                        "bias_err_end_deg_s": np.degrees(np.mean(b[end], axis=0)).tolist(),
                        "gate_open_gap_percent": float(100 * np.mean(d1["gate_open"][tg])) if "gate_open" in d1 else None}
        out[name] = row
        print(seed, name, json.dumps(_short(row)), flush=True)
    return out


def _true_lever_arms(tr):
    """``(2, 3)`` the knee in each true sensor frame (m), as the simulator computes it before
    adding the tape-measurement error."""
    from legtrack.rotations import quat_conj, quat_rotate
    out = []
    for seg in ("thigh", "shank"):
        knee = np.array([-tr.thigh_length_m, 0.0, 0.0]) if seg == "thigh" else np.zeros(3)
        out.append(quat_rotate(quat_conj(getattr(tr, f"q_segment_sensor_{seg}")),
                               knee - getattr(tr, f"p_segment_sensor_{seg}_m")))
    return np.array(out)


def _rmse3(e):
    return np.sqrt(np.mean(np.sum(e ** 2, axis=-1), axis=0)) * 100


def _short(row):
    r = {"gap_cm": np.round(row["gap_rmse_cm"], 2).tolist(),
         "ankle_parts_cm": {k: round(v, 2) for k, v in row["ankle_parts_cm"].items()}}
    for seg in ("thigh", "shank"):
        x = row[seg]
        r[seg] = {"tilt_end": round(x["tilt_end_deg"], 2), "head_drift": round(x["heading_drift_deg"], 2),
                  "axis_end": round(x["axis_end_deg"], 2), "gate%": None if x["gate_open_gap_percent"] is None
                  else round(x["gate_open_gap_percent"], 1)}
    return r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=1)
    ap.add_argument("--scenario", default="run", choices=("walk", "run"))
    ap.add_argument("--realism", default="lab", choices=("clean", "lab"))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    variants = a.variants.split(",")
    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    tic = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [session(s, tmp, a.scenario, a.realism, variants) for s in seeds]
    summary = {}
    for v in variants:
        g = np.array([r[v]["gap_rmse_cm"] for r in rows])
        summary[v] = {"gap_rmse_cm_mean": g.mean(0).tolist(), "gap_rmse_cm_max": g.max(0).tolist(),
                      "sessions_ankle_over_5cm": int(np.sum(g[:, 2] > 5.0))}
        for seg in ("thigh", "shank"):
            for key in ("tilt_end_deg", "heading_drift_deg", "axis_end_deg"):
                vals = np.array([r[v][seg][key] for r in rows])
                summary[v][f"{seg}_{key}_median"] = float(np.median(np.abs(vals)))
                summary[v][f"{seg}_{key}_max"] = float(np.max(np.abs(vals)))
        for part in ("hip", "thigh", "shank"):
            summary[v][f"ankle_part_{part}_cm_mean"] = float(np.mean([r[v]["ankle_parts_cm"][part] for r in rows]))
        print(v, json.dumps({k: (np.round(x, 2).tolist() if isinstance(x, list) else round(x, 2)) for k, x in
                             summary[v].items()}), flush=True)
    report = {"seeds": seeds, "scenario": a.scenario, "realism": a.realism, "gap_s": [G0, G1], "rows": rows,
              "summary": summary, "elapsed_s": time.time() - tic}
    if a.out:
        Path(a.out).write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
