"""Where the fused ankle's error comes from on clean sessions: the chain's terms against the truth.

    python bench/clean_fusion_budget.py                          # the tuning family's cached clean sessions
    python bench/clean_fusion_budget.py --names walk-clean-100 run-clean-101 --set hip_acc_psd_m2_s3=0.01
    python bench/clean_fusion_budget.py --family validation --names run-lab-923   # a diagnosis

The fused ankle is ``hip + R_thigh [-L_thigh, 0, 0] + R_shank [-L_shank, 0, 0]`` plus the
joint refinement's correction (docs/model.md, section 7). Against ``truth.npz`` its error is
the sum of

- **hip**: the smoothed hip minus the true hip joint centre; beside it the per-frame
  reprojection hips (the smoother's measurements, section 7a) through the fused chain and
  through the *true* chain (what the image alone leaves), at the frame times;
- **thigh / shank orientation**: ``(R_est - R_true) [-L, 0, 0]``, split into the turn about
  the world vertical (**heading**) and the rest (**tilt**);
- **thigh / shank length**: ``R_true [-(L_written - L_true), 0, 0]``;
- **definition**: ``R_true [-L_true, 0, 0]`` minus the true joint-centre difference (zero when
  the simulator's joints are the chain's);
- **refinement**: the joint refinement's correction (refined minus chain).

Per term the 3D RMSE over the moving part (after ``static_s + ramp_s``) and over rows within
0.1 s of an accepted camera frame, its camera-frame depth part, and the ankle's RMSE with that
term removed (``without``: the total minus the term; the terms are correlated, so the
``without`` column, not the terms' own RMSE, says what removing one would gain). The camera
joints are tracked once by :func:`legtrack.camera.track_camera` (default preset) and kept in
``--work`` (as ``bench/reprojection_tuning.py``). Tuning family by default: a figure of the
tuning family is not a result (docs/benchmarks.md); ``--family validation --names ...``
diagnoses a validation session (nothing is chosen on it; docs/model.md, section 7c).
"""
from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import validation as V  # noqa: E402
from common import md_table  # noqa: E402
from reprojection_tuning import camera_joints  # noqa: E402

__all__ = ["KNEE_TERMS", "TERMS", "budget", "main", "tracked_sessions"]

#: The additive terms of the ankle's error, in table order.
TERMS = ("hip", "thigh heading", "thigh tilt", "thigh length", "shank heading", "shank tilt", "shank length",
         "definition", "refinement")
#: The additive terms of the knee's error, in table order.
KNEE_TERMS = ("hip", "thigh heading", "thigh tilt", "thigh length", "definition", "refinement")
#: A row is "with the camera" within this time of an accepted camera frame, s (as the evaluation).
CAMERA_NEAR_S = 0.1


def _heading_split(q_est, q_true, v_true):
    """``(e_heading, e_tilt)`` (N, 3) of the vector error ``R_est v - R_true v``: the part from
    the error rotation's twist about the world vertical (z, NED down), and the rest."""
    from legtrack.rotations import quat_conj, quat_mul, quat_rotate
    dq = quat_mul(q_est, quat_conj(q_true))                     # world-frame error rotation
    twist = np.zeros_like(dq)
    twist[:, 0], twist[:, 3] = dq[:, 0], dq[:, 3]
    twist /= np.linalg.norm(twist, axis=1, keepdims=True)
    e_total = quat_rotate(dq, v_true) - v_true
    e_head = quat_rotate(twist, v_true) - v_true
    return e_head, e_total - e_head


def _rms_cm(e, sel, R_cw=None):
    if not np.any(sel):
        return float("nan")
    x = e[sel] if R_cw is None else (e[sel] @ R_cw.T)[:, 2:3]
    return float(100 * np.sqrt(np.mean(np.sum(x ** 2, axis=-1))))


def budget(session_dir: Path, cam, params=None, geometry=None, session=None) -> dict:
    """The ankle's error terms (module doc) of one session: ``{"terms": {name: {...}}, ...}``.

    ``knee_terms`` holds the knee's own split (hip, thigh heading / tilt / length, its
    definition and refinement). ``session`` (a :class:`legtrack.io.Session` of ``session_dir``,
    e.g. with its ``session.toml`` values replaced by the truth) replaces the one read from
    ``session_dir``, ``geometry`` (a :class:`legtrack.fusion.params.FusionGeometry`) its geometry.
    """
    from legtrack.fusion import run_fusion
    from legtrack.fusion.params import FusionGeometry, FusionParams
    from legtrack.fusion.reprojection import hip_reprojection_frames
    from legtrack.fusion.chain import hip_camera_frames
    from legtrack.io import read_session
    from legtrack.rotations import quat_rotate, quat_to_matrix
    from legtrack.simulate import read_truth
    params = params if params is not None else FusionParams.default()
    truth = read_truth(session_dir)
    session = read_session(session_dir) if session is None else session
    geo = FusionGeometry.from_session(session) if geometry is None else geometry
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = run_fusion(session, cam, "fusion", params, geometry=geo)
    t = r.time_s
    R_cw = quat_to_matrix(truth.camera.q_world_camera).T
    t_from = float(truth.static_s) + float(truth.params.get("ramp_s", 0.0))
    P = truth.interp("p_world_joints_m", t)
    qt_true = truth.interp("q_world_thigh", t)
    qs_true = truth.interp("q_world_shank", t)
    L_w = np.asarray(geo.length_m, float)
    L_t = np.array([truth.thigh_length_m, truth.shank_length_m])
    joints = r.p_world_joints_m
    hip = joints[:, 0]
    terms = {"hip": hip - P[:, 0]}
    chain = hip.copy()
    for s, (name, q_est, q_tr) in enumerate((("thigh", r.q_world_thigh, qt_true), ("shank", r.q_world_shank, qs_true))):
        ax_w = np.broadcast_to([-L_w[s], 0.0, 0.0], (t.shape[0], 3))
        v_true_w = quat_rotate(q_tr, ax_w)
        chain = chain + quat_rotate(q_est, ax_w)
        terms[f"{name} heading"], terms[f"{name} tilt"] = _heading_split(q_est, q_tr, v_true_w)
        terms[f"{name} length"] = quat_rotate(q_tr, np.broadcast_to([-(L_w[s] - L_t[s]), 0.0, 0.0], ax_w.shape))
    v_def = (quat_rotate(qt_true, np.broadcast_to([-L_t[0], 0.0, 0.0], (t.shape[0], 3)))
             + quat_rotate(qs_true, np.broadcast_to([-L_t[1], 0.0, 0.0], (t.shape[0], 3))))
    terms["definition"] = v_def - (P[:, 2] - P[:, 0])
    terms["refinement"] = joints[:, 2] - chain
    knee_chain = hip + quat_rotate(r.q_world_thigh, np.broadcast_to([-L_w[0], 0.0, 0.0], (t.shape[0], 3)))
    knee_terms = {k: terms[k] for k in ("hip", "thigh heading", "thigh tilt", "thigh length")}
    knee_terms["definition"] = (quat_rotate(qt_true, np.broadcast_to([-L_t[0], 0.0, 0.0], (t.shape[0], 3)))
                                - (P[:, 1] - P[:, 0]))
    knee_terms["refinement"] = joints[:, 1] - knee_chain
    knee_total = joints[:, 1] - P[:, 1]
    total = joints[:, 2] - P[:, 2]
    ok = np.all(np.isfinite(total), axis=1) & (t >= t_from)
    cd = r.diagnostics["camera"]
    t_acc = np.sort(np.asarray(cd["time_s"], float)[np.asarray(cd["gate_open"], bool)])
    near = np.zeros_like(ok)
    if t_acc.shape[0]:
        k = np.clip(np.searchsorted(t_acc, t), 1, t_acc.shape[0]) - 1
        d = np.minimum(np.abs(t - t_acc[k]), np.abs(t - t_acc[np.minimum(k + 1, t_acc.shape[0] - 1)]))
        near = d <= CAMERA_NEAR_S
    rows = {"moving": ok, "camera": ok & near}
    out = {"name": session_dir.name, "rows_camera_fraction": float(rows["camera"].sum() / max(1, ok.sum())),
           "ankle": {k: _rms_cm(total, m) for k, m in rows.items()},
           "ankle_depth": {k: _rms_cm(total, m, R_cw) for k, m in rows.items()},
           "knee": {k: _rms_cm(joints[:, 1] - P[:, 1], m) for k, m in rows.items()},
           "terms": {}}
    resid = total - sum(terms.values())
    out["closure_cm"] = _rms_cm(resid, ok)
    for name, e in terms.items():
        out["terms"][name] = {"rms": {k: _rms_cm(e, m) for k, m in rows.items()},
                              "depth": {k: _rms_cm(e, m, R_cw) for k, m in rows.items()},
                              "without": {k: _rms_cm(total - e, m) for k, m in rows.items()}}
    out["knee_closure_cm"] = _rms_cm(knee_total - sum(knee_terms.values()), ok)
    out["knee_terms"] = {name: {"rms": {k: _rms_cm(e, m) for k, m in rows.items()},
                                "depth": {k: _rms_cm(e, m, R_cw) for k, m in rows.items()},
                                "without": {k: _rms_cm(knee_total - e, m) for k, m in rows.items()}}
                         for name, e in knee_terms.items()}
    out["_rows"] = rows                       # (N,) masks and times, not written to --json
    out["_time_s"] = t
    # the smoother's measurements: per-frame reprojection hips through the fused and the true chains
    cfg = session.config
    tf = np.asarray(cam.time_s, float)
    tf_ok = (tf >= t_from) & (tf <= t[-1])
    H_f = truth.interp("p_world_joints_m", tf)[:, 0]
    qtf, qsf = truth.interp("q_world_thigh", tf), truth.interp("q_world_shank", tf)
    _, p_prior, _ = hip_camera_frames(cam, geo.q_world_camera, geo.p_world_camera_m)
    per_frame = {}
    for label, (tq, qa, qb) in {"fused chain": (t, r.q_world_thigh, r.q_world_shank),
                                "true chain": (tf, qtf, qsf)}.items():
        _, p_r, _ = hip_reprojection_frames(cam, cfg.camera, cfg.markers, geo.q_world_camera, geo.p_world_camera_m,
                                            qa, qb, tq, L_w, params.hip_centroid_sigma_px,
                                            params.hip_reprojection_chain_var_m2, params.hip_offset_var_m2, p_prior,
                                            params.hip_depth_prior_sigma_m, depth_gate=params.hip_depth_gate)
        e = p_r - H_f
        m = tf_ok & np.all(np.isfinite(e), axis=1)
        per_frame[label] = {"rms": _rms_cm(e, m), "depth": _rms_cm(e, m, R_cw),
                            "bias_cam_cm": (100 * np.mean(e[m] @ R_cw.T, axis=0)).tolist() if m.any() else None,
                            "by_markers": {}}
        seen = np.all(np.isfinite(np.asarray(cam.uv_px, float)), axis=-1)          # (F, 3) hip, knee, ankle
        for pattern in sorted({tuple(r) for r in seen[m].tolist()}, reverse=True):
            mm = m & np.all(seen == np.array(pattern, bool), axis=1)
            key = "+".join(j for j, on in zip(("hip", "knee", "ankle"), pattern) if on)
            per_frame[label]["by_markers"][key] = {"frames": int(mm.sum()),
                                                   "bias_cam_cm": (100 * np.mean(e[mm] @ R_cw.T, axis=0)).tolist()}
    out["hip_per_frame"] = per_frame
    return out


def tracked_sessions(root: Path, names, work: Path):
    """``(session_dir, camera_joints)`` of each of ``names`` under ``root``, the camera joints
    tracked once and kept in ``work`` (``reprojection_tuning.camera_joints``)."""
    for name in names:
        d = root / name
        yield d, camera_joints(d, work)


def _parse_set(items):
    out = {}
    for it in items or ():
        k, v = it.split("=", 1)
        try:
            out[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            out[k] = v
    return out


def main(argv=None) -> int:
    from legtrack.fusion.params import FusionParams
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cache", type=Path, default=V.default_cache(), help="bench/validation.py's session cache")
    ap.add_argument("--work", type=Path, default=Path("/tmp/legtrack-clean-budget"),
                    help="where the camera joints are kept between runs")
    ap.add_argument("--names", nargs="+", default=None, help="these sessions (default: the family's cached clean ones)")
    ap.add_argument("--family", choices=("tuning", "validation"), default="tuning",
                    help="the family the sessions are read from (validation: to diagnose, never to choose)")
    ap.add_argument("--set", nargs="+", default=None, metavar="FIELD=VALUE", help="FusionParams fields changed")
    ap.add_argument("--json", type=Path, help="write the per-session figures here")
    a = ap.parse_args(argv)
    root = V.cache_root(a.cache, V.simulator_variety("auto"), V.DURATION_S) / a.family
    names = a.names or sorted(p.name for p in root.iterdir() if "-clean-" in p.name and (p / "truth.npz").is_file())
    params = dataclasses.replace(FusionParams.default(), **_parse_set(a.set))
    rows = []
    for d, cam in tracked_sessions(root, names, a.work):
        b = budget(d, cam, params)
        rows.append(b)
        print(f"{d.name}: ankle {b['ankle']['camera']:.2f} cm with the camera ({100 * b['rows_camera_fraction']:.0f} % "
              f"of the moving rows), closure {b['closure_cm']:.1e} cm", flush=True)
    for which in ("camera", "moving"):
        head = ["term"] + [r["name"] for r in rows]
        body = [["ankle (total)"] + [f"{r['ankle'][which]:.2f} (depth {r['ankle_depth'][which]:.2f})" for r in rows]]
        for term in TERMS:
            body.append([term] + [f"{r['terms'][term]['rms'][which]:.2f} (depth {r['terms'][term]['depth'][which]:.2f},"
                                  f" without {r['terms'][term]['without'][which]:.2f})" for r in rows])
        for label in ("fused chain", "true chain"):
            body.append([f"hip per frame, {label}"] + [f"{r['hip_per_frame'][label]['rms']:.2f} (depth "
                                                       f"{r['hip_per_frame'][label]['depth']:.2f})" for r in rows])
        print(f"\nRows {'with the camera' if which == 'camera' else 'of the moving part'}: 3D RMSE, cm")
        print(md_table(head, body))
    if a.json:
        a.json.write_text(json.dumps([{k: v for k, v in r.items() if not k.startswith("_")} for r in rows], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
