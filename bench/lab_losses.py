"""Why the fusion loses to a single-sensor mode on a lab session: the written camera pose or another cause.

    python bench/lab_losses.py                                     # the validation family's lost lab comparisons
    python bench/lab_losses.py --names walk-lab-906 run-lab-903 --results bench/validation_results.json
    python bench/lab_losses.py --family tuning --names walk-lab-102 --set hip_acc_psd_m2_s3=0.01

A diagnosis (docs/model.md, section 7d): nothing is chosen on the validation family. For each
session of a cached ``bench/validation.py`` family (default: the lab sessions whose lost
comparisons ``--results`` lists) the fusion is run twice on the same tracked camera joints
(``bench/clean_fusion_budget.py``'s cache): with the camera pose as written in
``session.toml``, with the TRUE pose of ``truth.npz``, and with the true pose and the true
subject model (segment lengths and marker offsets, also written with errors in ``lab``).
Beside them

- **floor**: the hip error a *perfect* camera would have with the written pose,
  ``c_w + R_w R^T (p - c) - p`` (``bench/camera_pose_errors.py``), over the same rows; the
  camera's absolute position is observable from no data (docs/model.md, section 6b), so a
  fused joint carries about this much whatever the fusion does;
- **subject floor**: the smallest mean error of the per-frame reprojection hips through the
  TRUE chain with the true pose, over the sets of markers seen in >= 10 % of the frames: the
  depth bias the written segment lengths and marker offsets leave (the image's separations
  scale with them), which no data corrects;
- **calibration floor**: the same through the true chain with the written pose and subject
  model: what the image gives a fusion whose orientations were exact, with the calibration as
  written (the pose's and the subject model's errors may cancel in part);
- **IMU-only**: the IMU-only mode (hip from the reference, i.e. exact) on the same rows;
- the knee's and the ankle's error split term by term (``clean_fusion_budget.budget``) for
  each run, and the per-frame reprojection hips (the hip smoother's measurements).

All figures are 3D RMSE (cm) over the rows with the camera (within 0.1 s of an accepted
frame) of the moving part. A floor is what the fusion carries if it is exact otherwise (its own
errors may happen to cancel part of it). A lost comparison is **unreachable** when a floor is
at or above the other mode's figure (the calibration floor decides; the pose's and the
subject model's alone say what reaches it), else **the pose's** when the true pose wins it,
**the subject model's** when the true pose and subject model win it, else **the fusion's own**
(the terms say which).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import validation as V  # noqa: E402
from clean_fusion_budget import (KNEE_TERMS, TERMS, _heading_split, _parse_set, _rms_cm, budget,  # noqa: E402
                                 tracked_sessions)
from common import BENCH_DIR, md_table  # noqa: E402

__all__ = ["RUNS", "diagnose", "lost_comparisons", "main", "pose_floor_cm", "subject_floor_cm", "true_sessions",
           "verdict"]

#: A set of markers seen in fewer than this fraction of the frames does not set the subject floor.
MIN_PATTERN_FRACTION = 0.1
#: The sessions with a lost lab comparison in bench/validation_results.md (wide, rows with the camera).
DEFAULT_NAMES = ("walk-lab-902", "run-lab-903", "walk-lab-906", "run-lab-907", "walk-lab-910", "walk-lab-922")


def pose_floor_cm(truth, t_s, rows) -> dict:
    """What the written pose alone costs a perfect camera's joints at times ``t_s`` over ``rows``.

    Returns ``{"hip": cm, "knee": cm, "ankle": cm, "hip_mean": cm}`` (3D RMSE; ``hip_mean``:
    the length of the mean hip error, the part no motion can reveal).
    """
    from legtrack.rotations import quat_to_matrix
    written, true = truth.camera, truth.camera_true
    R, c = quat_to_matrix(np.asarray(true.q_world_camera, float)), np.asarray(true.p_world_camera_m, float)
    R_w, c_w = quat_to_matrix(np.asarray(written.q_world_camera, float)), np.asarray(written.p_world_camera_m, float)
    P = truth.interp("p_world_joints_m", t_s)
    out = {}
    for j, name in enumerate(("hip", "knee", "ankle")):
        e = c_w + (P[:, j] - c) @ R @ R_w.T - P[:, j]
        out[name] = _rms_cm(e, rows)
        if name == "hip":
            out["hip_mean"] = float(100 * np.linalg.norm(e[rows].mean(axis=0))) if np.any(rows) else float("nan")
    return out


def _imu_only_cm(session, params, t_s, rows) -> dict:
    """The IMU-only mode's knee and ankle, and its segments' heading and tilt terms (as the
    budget's), over ``rows`` of the fusion's output times ``t_s``, cm."""
    from legtrack.fusion import run_fusion
    from legtrack.fusion.params import FusionGeometry
    from legtrack.rotations import quat_rotate
    from legtrack.simulate import read_truth
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_fusion(session, None, "imu", params)
    truth = read_truth(session.root)
    P = truth.interp("p_world_joints_m", r.time_s)
    J = r.p_world_joints_m
    if not np.allclose(r.time_s, t_s):
        raise RuntimeError("the IMU-only rows are not the fusion's (the thigh IMU's samples)")
    out = {name: _rms_cm(J[:, j] - P[:, j], rows) for j, name in ((1, "knee"), (2, "ankle"))}
    L_w = FusionGeometry.from_session(session).length_m
    for s, (seg, q) in enumerate((("thigh", r.q_world_thigh), ("shank", r.q_world_shank))):
        q_true = truth.interp(f"q_world_{seg}", r.time_s)
        v_true = quat_rotate(q_true, np.broadcast_to([-L_w[s], 0.0, 0.0], (q.shape[0], 3)))
        e_head, e_tilt = _heading_split(q, q_true, v_true)
        out[f"{seg} heading"], out[f"{seg} tilt"] = _rms_cm(e_head, rows), _rms_cm(e_tilt, rows)
    return out


def lost_comparisons(record: dict) -> list:
    """``[(joint, against, fusion_cm, other_cm)]``: the comparisons a lab session's record loses
    (fusion 3D against camera-only on hip / knee / ankle and IMU-only on knee / ankle, rows with
    the camera), as ``bench/validation.py`` judges them."""
    f = record["figures_in_view"]
    out = []
    for joint in ("hip", "knee", "ankle"):
        for mode in ("camera", "imu"):
            if mode == "imu" and joint == "hip":
                continue
            a, b = V._num(f["fusion"][joint]["3d"]), V._num(f[mode][joint]["3d"])
            if not a < b:
                out.append((joint, mode, a, b))
    return out


def subject_floor_cm(per_frame: dict, min_fraction: float = MIN_PATTERN_FRACTION) -> float:
    """The written subject model's floor: the smallest length of the mean per-frame hip error
    (``clean_fusion_budget.budget``'s ``hip_per_frame[...]``, through the true chain and the
    true pose) over the sets of markers seen in at least ``min_fraction`` of the frames, cm.
    A bias every such set shares is a depth no data corrects (the image's separations scale
    with the written lengths and offsets)."""
    sets = per_frame["by_markers"]
    n = sum(v["frames"] for v in sets.values())
    out = [float(np.linalg.norm(v["bias_cam_cm"])) for v in sets.values() if n and v["frames"] >= min_fraction * n]
    return min(out) if out else float("nan")


def verdict(calibration_floor_cm: float, true_pose_cm: float, true_all_cm: float, other_cm: float,
            pose_floor_cm: float = float("nan"), subject_floor_cm: float = float("nan")) -> str:
    """What a lost comparison is lost to (module doc).

    ``"unreachable: ..."`` when the floor of the calibration as written (pose and subject
    model together) is at or above the other mode's figure ``other_cm``, with what alone
    reaches it (``"pose"``, ``"subject"``, ``"pose, subject"``, or ``"pose and subject
    together"`` when neither alone does); else ``"pose"`` (the true pose wins it),
    ``"subject"`` (the true pose and subject model win it) or ``"other"`` (the fusion's own).
    """
    if calibration_floor_cm >= other_cm:
        alone = [n for n, f in (("pose", pose_floor_cm), ("subject", subject_floor_cm)) if f >= other_cm]
        return "unreachable: " + (", ".join(alone) if alone else "pose and subject together")
    if true_pose_cm < other_cm:
        return "pose"
    return "subject" if true_all_cm < other_cm else "other"


def true_sessions(session, truth) -> dict:
    """``{"true pose": session, "true pose and subject": session}``: ``session`` with its
    written camera pose replaced by the true one, then also its segment lengths and marker
    offsets (the subject model a lab calibration writes with errors)."""
    cfg = session.config
    true = truth.camera_true
    cam = dataclasses.replace(cfg.camera, q_world_camera=np.asarray(true.q_world_camera, float),
                              p_world_camera_m=np.asarray(true.p_world_camera_m, float))
    s_pose = dataclasses.replace(session, config=dataclasses.replace(cfg, camera=cam))
    subject = dataclasses.replace(cfg.subject, thigh_length_m=float(truth.thigh_length_m),
                                  shank_length_m=float(truth.shank_length_m))
    markers = dataclasses.replace(cfg.markers, **{
        j: dataclasses.replace(cfg.markers.placement(j), offset_m=np.asarray(truth.marker_offsets_m[k], float))
        for k, j in enumerate(("hip", "knee", "ankle"))})
    s_all = dataclasses.replace(session, config=dataclasses.replace(cfg, camera=cam, subject=subject, markers=markers))
    return {"true pose": s_pose, "true pose and subject": s_all}


#: The runs of :func:`diagnose`, in table order.
RUNS = ("written", "true pose", "true pose and subject")


def diagnose(session_dir: Path, cam, params) -> dict:
    """The runs' budgets (:data:`RUNS`), the floor and the IMU-only figures of one session
    (module doc)."""
    from legtrack.io import read_session
    from legtrack.simulate import read_truth
    session = read_session(session_dir)
    truth = read_truth(session_dir)
    b_w = budget(session_dir, cam, params, session=session)
    runs = {"written": b_w}
    for label, s in true_sessions(session, truth).items():
        runs[label] = budget(session_dir, cam, params, session=s)
    rows = b_w["_rows"]["camera"]
    return {"name": session_dir.name, **runs,
            "floor": pose_floor_cm(truth, b_w["_time_s"], rows),
            "imu": _imu_only_cm(session, params, b_w["_time_s"], rows)}


def _terms_cell(b: dict, key: str, names) -> str:
    return " / ".join(f"{b[key][n]['rms']['camera']:.2f}" for n in names)


def main(argv=None) -> int:
    from legtrack.fusion.params import FusionParams
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", type=Path, default=V.default_cache(), help="bench/validation.py's session cache")
    ap.add_argument("--work", type=Path, default=Path("/tmp/legtrack-clean-budget"),
                    help="where the tracked camera joints are kept between runs")
    ap.add_argument("--family", choices=("tuning", "validation"), default="validation",
                    help="the family the sessions are read from (validation: to diagnose, never to choose)")
    ap.add_argument("--names", nargs="+", default=None,
                    help="these sessions (default: those with a lost comparison in --results, else "
                         f"{' '.join(DEFAULT_NAMES)})")
    ap.add_argument("--results", type=Path, default=BENCH_DIR / "validation_results.json",
                    help="a bench/validation.py results .json: which comparisons were lost, and the "
                         "camera-only figures")
    ap.add_argument("--set", nargs="+", default=None, metavar="FIELD=VALUE", help="FusionParams fields changed")
    ap.add_argument("--json", type=Path, help="write the per-session figures here")
    a = ap.parse_args(argv)
    root = V.cache_root(a.cache, V.simulator_variety("auto"), V.DURATION_S) / a.family
    records = {}
    if a.results and a.results.is_file():
        records = {s["name"]: s for s in json.loads(a.results.read_text())["sessions"]
                   if s.get("family") == a.family and s.get("status") == "done"}
    lost = {n: lost_comparisons(r) for n, r in records.items() if "-lab-" in n and "disturbed" not in n}
    names = a.names or [n for n in sorted(lost) if lost[n]] or list(DEFAULT_NAMES)
    params = dataclasses.replace(FusionParams.default(), **_parse_set(a.set))
    out = []
    for d, cam in tracked_sessions(root, names, a.work):
        res = diagnose(d, cam, params)
        out.append(res)
        knees = " / ".join(f"{res[run]['knee']['camera']:.2f}" for run in RUNS)
        print(f"{d.name}: knee {knees} ({', '.join(RUNS)}), IMU-only {res['imu']['knee']:.2f}, pose floor (hip) "
              f"{res['floor']['hip']:.2f} cm", flush=True)
    body = []
    for res in out:
        name = res["name"]
        comps = lost.get(name) or [(j, "imu", float("nan"), float("nan")) for j in ("knee", "ankle")]
        for joint, mode, f_rec, o_rec in comps:
            fig = [res[run][joint]["camera"] if joint != "hip" else res[run]["terms"]["hip"]["rms"]["camera"]
                   for run in RUNS]
            other = res["imu"][joint] if mode == "imu" else o_rec
            floor = res["floor"][joint if mode == "camera" else "hip"]
            sub = subject_floor_cm(res["true pose"]["hip_per_frame"]["true chain"])
            both = subject_floor_cm(res["written"]["hip_per_frame"]["true chain"])
            body.append([name, f"{joint} vs {mode}", f"{f_rec:.2f} / {o_rec:.2f}"] + [f"{x:.2f}" for x in fig]
                        + [f"{other:.2f}", f"{floor:.2f} ({res['floor']['hip_mean']:.2f})", f"{sub:.2f}", f"{both:.2f}",
                           verdict(both, fig[1], fig[2], other, floor, sub)])
    print("\nLost comparisons (3D RMSE cm, rows with the camera; recorded: --results' fusion / other mode)")
    print(md_table(["session", "comparison", "recorded"] + [f"fusion, {r}" for r in RUNS]
                   + ["other mode here", "pose floor: hip (mean)", "subject floor", "calibration floor", "verdict"],
                   body))
    for key, names_, label in (("knee_terms", KNEE_TERMS, "knee"), ("terms", TERMS, "ankle")):
        body = []
        for res in out:
            for run in RUNS:
                b = res[run]
                body.append([res["name"], run, f"{b[label]['camera']:.2f}", _terms_cell(b, key, names_)])
        print(f"\nThe {label}'s terms, rows with the camera (3D RMSE cm: {' / '.join(names_)})")
        print(md_table(["session", "run", label, "terms"], body))
    body = []
    segs = ("thigh heading", "thigh tilt", "shank heading", "shank tilt")
    for res in out:
        body.append([res["name"], "IMU-only"] + [f"{res['imu'][k]:.2f}" for k in segs])
        for run in RUNS:
            body.append([res["name"], f"fusion, {run}"]
                        + [f"{res[run]['terms'][k]['rms']['camera']:.2f}" for k in segs])
    print("\nThe segments' orientation terms, IMU-only against the fusion (3D RMSE cm at the segment's far end)")
    print(md_table(["session", "mode"] + list(segs), body))
    body = []
    for res in out:
        for run in RUNS:
            hp = res[run]["hip_per_frame"]
            by = hp["true chain"]["by_markers"]
            body.append([res["name"], run] + [f"{hp[k]['rms']:.2f} (depth {hp[k]['depth']:.2f}, bias camera "
                                               f"{', '.join(f'{x:+.1f}' for x in (hp[k]['bias_cam_cm'] or []))})"
                                               for k in ("fused chain", "true chain")]
                        + ["; ".join(f"{k} {v['frames']}: {v['bias_cam_cm'][2]:+.1f}" for k, v in by.items())])
    print("\nPer-frame reprojection hips (the smoother's measurements), cm; bias in the true camera frame "
          "(x, y, depth); by the markers seen: frames and depth bias through the true chain")
    print(md_table(["session", "run", "fused chain", "true chain", "true chain by markers"], body))
    if a.json:
        clean = [{k: ({kk: vv for kk, vv in v.items() if not kk.startswith("_")} if isinstance(v, dict) else v)
                  for k, v in r.items()} for r in out]
        a.json.write_text(json.dumps(clean, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
