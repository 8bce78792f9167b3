"""The hip from the reprojection and the camera depths from the chain: variants on the tuning family.

    python bench/reprojection_tuning.py                    # the 8 cached tuning sessions of bench/validation.py
    python bench/reprojection_tuning.py --sessions 4
    python bench/reprojection_tuning.py --only 5 10 --names walk-lab-106   # some variants, some sessions

Each tuning session (``bench/validation.py``'s cache, simulated there when missing) is
tracked once by :func:`legtrack.camera.track_camera` (default preset; the camera joints are
kept in ``--work``), then :func:`legtrack.fusion.run_fusion` runs every variant of
:data:`VARIANTS` on the same camera joints. Figures: 3D RMSE (cm) against ``truth.npz`` over
the moving part (after ``static_s + ramp_s``); per cell (clean, lab) the median over the
sessions, and the project's tuning objective (median over all sessions of the mean of knee
and ankle). Tuning family only: nothing here looks at the validation family.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import sys
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import validation as V  # noqa: E402
from common import md_table  # noqa: E402
from fusion_tuning import _errors_cm  # noqa: E402

#: name -> FusionParams fields changed from the default.
VARIANTS = {
    "before (area depths, camera hip, refinement 3e-5)": {"hip_reprojection": False, "camera_depth_from_imu": "off",
                                                          "joint_refine_var_m2": 3e-5},
    "reprojection hip, area depths, refinement 3e-5": {"camera_depth_from_imu": "off", "joint_refine_var_m2": 3e-5},
    "+ chain depths per frame scale, refinement 3e-5": {"camera_depth_from_imu": "scale", "joint_refine_var_m2": 3e-5,
                                                        "camera_depth_tilt_from_gravity": False},
    "+ chain depths, refinement 3e-5": {"joint_refine_var_m2": 3e-5, "camera_depth_tilt_from_gravity": False},
    "+ chain depths, no refinement": {"joint_refine_var_m2": None, "camera_depth_tilt_from_gravity": False},
    "+ chain depths, refinement 3e-6": {"camera_depth_tilt_from_gravity": False},
    "+ mountings of a first run (scale depths)": {"camera_depth_prepass": "scale"},
    "+ mountings of a first run (area depths)": {"camera_depth_prepass": "off"},
    "+ mountings of a first run (scale depths), chain sd weights": {"camera_depth_prepass": "scale",
                                                                   "camera_chain_depth_sd_scale": 1.0},
    "+ half the mountings of a first run (scale depths)": {"camera_depth_prepass": "scale",
                                                           "camera_depth_prepass_gain": 0.5},
    "+ chain tilted by the standing gravity (default)": {},
}


def camera_joints(session_dir: Path, work: Path):
    """The session's camera joints (tracked once, then read from ``work``)."""
    from legtrack.camera.track import CameraParams, track_camera
    from legtrack.io import read_session
    f = work / f"{session_dir.name}.pkl"
    if f.is_file():
        with open(f, "rb") as fh:
            return pickle.load(fh)
    cam = track_camera(read_session(session_dir), CameraParams()).to_camera_joints()
    work.mkdir(parents=True, exist_ok=True)
    tmp = f.with_suffix(".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(cam, fh)
    tmp.replace(f)
    return cam


def evaluate(session_dir: Path, cam, variants: dict) -> dict:
    from legtrack.fusion import run_fusion
    from legtrack.fusion.params import FusionParams
    from legtrack.io import read_session
    from legtrack.rotations import quat_to_matrix
    from legtrack.simulate import read_truth
    truth = read_truth(session_dir)
    session = read_session(session_dir)
    R_cw = quat_to_matrix(truth.camera.q_world_camera).T
    t_from = float(truth.static_s) + float(truth.params.get("ramp_s", 0.0))
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for name, ov in variants.items():
            r = run_fusion(session, cam, "fusion", dataclasses.replace(FusionParams.default(), **ov))
            out[name] = _errors_cm(r.time_s, r.p_world_joints_m, truth, t_from, R_cw)
    return out


def table(rows: dict, variants: dict) -> str:
    body = []
    for name in variants:
        cells = []
        for real in ("clean", "lab"):
            sel = [r[name]["3d"] for n, r in rows.items() if f"-{real}-" in n]
            cells.append(" / ".join(f"{np.median([e[j] for e in sel]):.2f}" for j in (1, 2)) if sel else "-")
        obj = np.median([0.5 * (r[name]["3d"][1] + r[name]["3d"][2]) for r in rows.values()])
        body.append([name] + cells + [f"{obj:.2f}"])
    return md_table(["variant", "clean knee / ankle (median)", "lab knee / ankle (median)", "objective"], body)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=V.TUNING_SESSIONS, help="tuning sessions (default 8)")
    ap.add_argument("--cache", type=Path, default=V.default_cache(), help="bench/validation.py's session cache")
    ap.add_argument("--work", type=Path, default=Path("/tmp/legtrack-reprojection-tuning"),
                    help="where the camera joints are kept between runs")
    ap.add_argument("--json", type=Path, help="write the per-session figures here")
    ap.add_argument("--only", nargs="+", type=int, default=None, metavar="I",
                    help="run only these variants (indices into VARIANTS, from 0)")
    ap.add_argument("--names", nargs="+", default=None, help="only these sessions (e.g. walk-lab-106)")
    a = ap.parse_args(argv)
    variants = VARIANTS if a.only is None else {k: v for i, (k, v) in enumerate(VARIANTS.items()) if i in a.only}
    variety = V.simulator_variety("auto")
    root = V.cache_root(a.cache, variety, V.DURATION_S)
    specs = V.family_specs("tuning", V.FAMILY_SEEDS["tuning"][:a.sessions])
    rows = {}
    for spec in specs:
        if a.names and spec.name not in a.names:
            continue
        d = V.simulate_spec(spec, root, variety)
        rows[spec.name] = evaluate(d, camera_joints(d, a.work), variants)
        print(spec.name, " | ".join(f"{e['3d'][1]:.2f}/{e['3d'][2]:.2f}" for e in rows[spec.name].values()),
              flush=True)
    print(table(rows, variants))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
