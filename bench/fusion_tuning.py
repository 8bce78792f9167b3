"""Choose fusion parameters on the tuning family only; then report the validation family once.

    python bench/fusion_tuning.py                       # 16 tuning sessions, all 24 validation sessions
    python bench/fusion_tuning.py --tuning-sessions 24 --duration 20

The families are those of ``bench/validation.py`` (tuning seeds 100-149, validation seeds
900-923, dealt in turn to walk/run x clean/lab), simulated without video
(``legtrack simulate --no-video``, cached beside the validation sessions); the camera's
joints come from :func:`legtrack.simulate.synthesize_camera_joints` (``--sigma-px``,
``--sigma-depth``), so that a candidate costs a fraction of a second per session.

The search is one pass of coordinate descent from ``FusionParams.default()`` over
:data:`GRID` (fusion-mode fields only; each field in turn: every listed value tried with the
others held, the best kept). The objective is the median over the TUNING sessions of the fusion's mean knee and
ankle 3D RMSE over the moving part (after ``static_s + ramp_s``). Only when the choice is
made are the validation sessions simulated and run, with the default and the chosen
parameters, and their figures printed; nothing computed on them feeds back into the
choice. A figure of the tuning family is not a result (docs/benchmarks.md).

``evaluate_session`` (camera-only, IMU-only with the hip from the reference, and fusion on
one session) gives RMSE over the moving part: 3D, and in the camera frame the image-plane
("2D", the paper's X, Z) and depth ("Y") parts.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import validation as V  # noqa: E402
from common import md_table  # noqa: E402

__all__ = ["GRID", "evaluate_session", "choose", "main"]

#: The fields searched and the values tried (the default's value is always a candidate too).
#: Only fields that act in fusion mode alone: the IMU-only mode (and its orientation filter,
#: whose fields such as ``rate_psd_rad2_s3`` and ``knee_var_m2_s4`` the fusion shares) is
#: tuned and judged on its own benchmarks.
GRID = {
    "camera_cov_scale": (0.5, 1.0, 2.0),
    "camera_var_floor_m2": (1e-4, 3e-4, 1e-3),
    "joint_refine_var_m2": (1e-5, 3e-5, 1e-4),
    "knee_var_fusion_m2_s4": (0.3, 1.0, 3.0),
}


def _errors_cm(t, p, truth, t_from, R_cw):
    m = (t >= t_from) & np.all(np.isfinite(p.reshape(len(t), -1)), axis=1)
    e = p[m] - truth.interp("p_world_joints_m", t[m])           # (n, 3, 3) world
    e_c = e @ R_cw.T                                              # camera frame
    r3 = 100 * np.sqrt(np.mean(np.sum(e ** 2, axis=-1), axis=0))
    r2 = 100 * np.sqrt(np.mean(e_c[..., 0] ** 2 + e_c[..., 1] ** 2, axis=0))
    rz = 100 * np.sqrt(np.mean(e_c[..., 2] ** 2, axis=0))
    return {"3d": r3.tolist(), "2d": r2.tolist(), "depth": rz.tolist(), "n": int(m.sum())}


def evaluate_session(path, presets: dict, sigma_px: float = 1.0, sigma_depth_m: float = 0.04, seed: int = 0,
                     modes=("imu", "fusion")):
    """RMSE (cm) per joint (hip, knee, ankle) of camera-only and of ``modes`` (IMU-only, fusion) per preset."""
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
        for mode in modes:
            r = run_fusion(session, cam, mode, p, geometry=geo)
            d = _errors_cm(r.time_s, r.p_world_joints_m, truth, t_from, R_cw)
            g = r.diagnostics
            d["gate_open_thigh"] = float(np.mean(g["imu_thigh"]["gate_open"]))
            d["gate_open_shank"] = float(np.mean(g["imu_shank"]["gate_open"]))
            out[f"{mode}/{name}"] = d
    return out


def objective(rows: list, key: str) -> float:
    """Median over sessions of the mean of knee and ankle 3D RMSE (cm) of result ``key``."""
    return float(np.median([0.5 * (r[key]["3d"][1] + r[key]["3d"][2]) for r in rows]))


def choose(paths: dict, base, sigma_px: float, sigma_depth_m: float, log=print):
    """One pass of coordinate descent over :data:`GRID` on the sessions ``paths`` (spec -> folder).

    Returns ``(chosen FusionParams, trail)``; ``trail`` lists every candidate with its objective.
    """
    def score(p):
        rows = [evaluate_session(d, {"c": p}, sigma_px, sigma_depth_m, s.seed, modes=("fusion",))
                for s, d in paths.items()]
        return objective(rows, "fusion/c")

    best, best_score = base, score(base)
    trail = [{"params": {}, "objective_cm": best_score}]
    log(f"  default: {best_score:.3f} cm")
    for field, values in GRID.items():
        for v in values:
            if getattr(best, field) == v:
                continue
            cand = dataclasses.replace(best, **{field: v})
            sc = score(cand)
            trail.append({"params": {field: v}, "objective_cm": sc})
            log(f"  {field} = {v:g}: {sc:.3f} cm{'  <- better' if sc < best_score else ''}")
            if sc < best_score:
                best, best_score = cand, sc
    return best, trail


def family_table(rows: list, keys: list) -> list:
    """``[cell, key, knee 3D median / worst, ankle ..., hip ...]`` rows over ``rows``."""
    out = []
    for scn, real in V.CELLS:
        sel = [r for r in rows if r["scenario"] == scn and r["realism"] == real]
        if not sel:
            continue
        for k in keys:
            cells = []
            for j in (1, 2, 0):
                v = np.array([r[k]["3d"][j] for r in sel])
                cells.append(f"{np.median(v):.2f} / {v.max():.2f}")
            out.append([f"{real} {scn} ({len(sel)})", k] + cells)
    return out


def main(argv=None) -> int:
    from legtrack.fusion.params import FusionParams
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tuning-sessions", type=int, default=16, help="the first N tuning seeds (default 16)")
    ap.add_argument("--validation-sessions", type=int, default=len(V.FAMILY_SEEDS["validation"]),
                    help="the first N validation seeds (default all 24)")
    ap.add_argument("--duration", type=float, default=V.DURATION_S)
    ap.add_argument("--sigma-px", type=float, default=1.0)
    ap.add_argument("--sigma-depth", type=float, default=0.04)
    ap.add_argument("--variety", choices=("auto", "wide", "fixed"), default="auto")
    ap.add_argument("--cache", type=Path, default=None, help="session cache (default: bench/validation.py's)")
    ap.add_argument("--jobs", type=int, default=2, help="simulations at once (default 2)")
    ap.add_argument("--out", type=Path, default=None, help="write the results (JSON) here")
    a = ap.parse_args(argv)
    var = V.simulator_variety(a.variety)
    root = V.cache_root(a.cache or V.default_cache(), var, a.duration)
    base = FusionParams.default()
    t_specs = V.family_specs("tuning", V.FAMILY_SEEDS["tuning"][:a.tuning_sessions], a.duration)
    print(f"tuning family: {len(t_specs)} sessions (seeds {t_specs[0].seed}-{t_specs[-1].seed}), "
          f"{a.duration:g} s without video; camera noise {a.sigma_px} px / {a.sigma_depth * 100:g} cm depth")
    t_paths = V.simulate_all(t_specs, root, var, a.jobs, video=False)
    chosen, trail = choose(t_paths, base, a.sigma_px, a.sigma_depth)
    changed = {f: getattr(chosen, f) for f in GRID if getattr(chosen, f) != getattr(base, f)}
    print("chosen on the tuning family: " + (", ".join(f"{k} = {v:g}" for k, v in changed.items())
                                             or "the defaults (no candidate was better)"))
    presets = {"default": base, "chosen": chosen}
    keys = ["camera", "imu/default", "fusion/default", "fusion/chosen"]
    tables = {}
    # the choice is final here: the validation family is simulated and run only now
    v_specs = V.family_specs("validation", V.FAMILY_SEEDS["validation"][:a.validation_sessions], a.duration)
    v_paths = V.simulate_all(v_specs, root, var, a.jobs, video=False)
    for fam, paths in (("tuning", t_paths), ("validation", v_paths)):
        rows = []
        for s, d in paths.items():
            res = evaluate_session(d, presets, a.sigma_px, a.sigma_depth, s.seed)
            rows.append({"scenario": s.scenario, "realism": s.realism, "seed": s.seed,
                         **{k: v for k, v in res.items() if k != "imu/chosen"}})
        tables[fam] = rows
        print(f"\n{fam} family: 3D RMSE (cm) over the moving part, median / worst over the sessions"
              + (" (a figure of this family is not a result)" if fam == "tuning" else ""))
        print(md_table(["cell (sessions)", "mode/params", "knee", "ankle", "hip"], family_table(rows, keys)))
        print(f"objective (median of knee+ankle mean): default {objective(rows, 'fusion/default'):.3f} cm, "
              f"chosen {objective(rows, 'fusion/chosen'):.3f} cm")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"grid": {k: list(v) for k, v in GRID.items()}, "trail": trail,
                                     "chosen": changed, "simulator": var or "plain", "duration_s": a.duration,
                                     "tables": tables}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
