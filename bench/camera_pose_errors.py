"""What the written camera pose alone does to the hip (docs/model.md, section 6b, "What the
written pose costs").

    python bench/camera_pose_errors.py [--family validation] [--variety wide] [--results RESULTS.json]

For every lab (and disturbed) session of a cached ``bench/validation.py`` family, the
written pose (``session.toml``) against the true one (``truth.npz``): the rotation error as
a rotation vector in the camera frame (x: pitch about the horizontal image axis, y: about the
vertical image axis, the heading, z: roll about the optical axis), the position error, and the
hip error the written pose alone causes to a perfect camera over the moving part,

    e(t) = c_w + R_w R^T (p(t) - c) - p(t)       (R, c true; R_w, c_w written)

split into its parts: each rotation component applied about the camera's centre, the
translation ``c_w - c``; then what is left if the rotation were known exactly and removed
about the camera's centre (the written position kept: ``c_w - c``) or about the standing
target (the standing hip kept where the written pose puts it). With ``--results`` (a
``bench/validation.py`` results .json) the fusion's hip 3D RMSE is shown beside; with
``--tracked`` (its ``--workdir``'s ``results`` folder) the fusion's batch estimate of the
correction (``run.json`` ``camera_pose_correction_deg.image_estimate``) against the true
correction ``c`` (``R_true = R_written R(c)``). RMS cm, deg.

    python bench/validation.py --variety wide --workdir W ...
    python bench/camera_pose_errors.py --results OUT.json --tracked W/results
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import validation  # noqa: E402


def _rotvec_camera(R_true, R_written):
    """Rotation vector ``w`` (camera frame, rad) with ``R_written = R_true R(w)``."""
    from legtrack.rotations import matrix_to_quat, quat_to_rotvec
    return quat_to_rotvec(matrix_to_quat(R_true.T @ R_written))


def pose_errors(session_dir: Path) -> dict:
    """The written pose's errors and the hip errors they cause (module doc), cm and deg."""
    from legtrack.io.session_io import read_session_config
    from legtrack.rotations import quat_from_rotvec, quat_to_matrix
    from legtrack.simulate import read_truth
    truth = read_truth(session_dir)
    cam = read_session_config(session_dir).camera
    true = truth.camera_true                      # the pose the frames were taken from
    R = quat_to_matrix(np.asarray(true.q_world_camera, float))
    c = np.asarray(true.p_world_camera_m, float)
    R_w = quat_to_matrix(np.asarray(cam.q_world_camera, float))
    c_w = np.asarray(cam.p_world_camera_m, float)
    w = _rotvec_camera(R, R_w)
    t = np.asarray(truth.time_s, float)
    p = np.asarray(truth.p_world_joints_m, float)[:, 0]
    moving = t >= float(truth.static_s)
    X = (p - c) @ R                                           # the hip in the true camera frame
    X0 = X[~moving].mean(axis=0) if np.any(~moving) else X[0]

    def rms(e):
        return float(100 * np.sqrt(np.mean(np.sum(e[moving] ** 2, axis=1))))

    total = c_w + X @ R_w.T - p
    parts = {}
    for k, name in enumerate(("pitch", "heading", "roll")):
        wk = np.zeros(3)
        wk[k] = w[k]
        Rk = R @ quat_to_matrix(quat_from_rotvec(wk))
        parts[name] = rms(c + X @ Rk.T - p)
    parts["translation"] = rms(np.broadcast_to(c_w - c, p.shape))
    # the rotation known and removed about the standing target: c' = c_w + (R_w - R) X0
    c_t = c_w + (R_w - R) @ X0
    return {"rotvec_camera_deg": np.degrees(w).tolist(), "correction_true_deg": (-np.degrees(w)).tolist(), "angle_deg": float(np.degrees(np.linalg.norm(w))),
            "position_error_cm": float(100 * np.linalg.norm(c_w - c)), "distance_m": float(np.linalg.norm(X0)),
            "hip_total_cm": rms(total), "hip_parts_cm": parts,
            "hip_rotation_removed_about_camera_cm": parts["translation"],
            "hip_rotation_removed_about_target_cm": rms(np.broadcast_to(c_t - c, p.shape))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--family", default="validation", choices=tuple(validation.FAMILY_SEEDS))
    ap.add_argument("--variety", default="wide", choices=("wide", "fixed"))
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--results", type=Path, default=None, help="a bench/validation.py results .json")
    ap.add_argument("--tracked", type=Path, default=None,
                    help="a bench/validation.py --workdir's results folder (run.json per session)")
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    a = ap.parse_args(argv)
    root = validation.cache_root(a.cache or validation.default_cache(), a.variety, validation.DURATION_S) / a.family
    fig = {}
    if a.results is not None:
        for r in json.loads(a.results.read_text())["sessions"]:
            fig[r["name"]] = r["figures"]["fusion"]["hip"]["3d"]
    rows = []
    print("session | rotation (pitch, heading, roll) deg | position cm | D m | hip from the pose: total | "
          "pitch | heading | roll | translation | rotation removed about camera / about target | fusion hip")
    for d in sorted(p for p in root.iterdir() if "lab" in p.name and not p.name.endswith("-novideo")
                    and (p / ".complete").is_file()):
        e = pose_errors(d)
        e["session"] = d.name
        rows.append(e)
        pp = e["hip_parts_cm"]
        print(f"{d.name} | {', '.join(f'{x:+.2f}' for x in e['rotvec_camera_deg'])} | {e['position_error_cm']:.1f} | "
              f"{e['distance_m']:.2f} | {e['hip_total_cm']:.2f} | {pp['pitch']:.2f} | {pp['heading']:.2f} | "
              f"{pp['roll']:.2f} | {pp['translation']:.2f} | {e['hip_rotation_removed_about_camera_cm']:.2f} / "
              f"{e['hip_rotation_removed_about_target_cm']:.2f} | {fig.get(d.name, float('nan')):.2f}")
    if a.tracked is not None:
        print("\nsession | true correction (pitch, heading, roll) deg | estimated | sd | estimated - true")
        for e in rows:
            run = a.tracked / a.family / e["session"] / "run.json"
            est = (json.loads(run.read_text())["modes"]["fusion"].get("camera_pose_correction_deg") or {}).get(
                "image_estimate") if run.is_file() else None
            if not est:
                continue
            t, c = np.array(e["correction_true_deg"]), np.array(est["pitch_heading_roll_deg"])
            e["image_estimate"] = est
            print(f"{e['session']} | {', '.join(f'{x:+.2f}' for x in t)} | {', '.join(f'{x:+.2f}' for x in c)} | "
                  f"{', '.join(f'{x:.2f}' for x in est['sd_deg'])} | {', '.join(f'{x:+.2f}' for x in c - t)}")
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
